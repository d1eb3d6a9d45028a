"""RND (gfrl_jax.agent.rnd): running moments against NumPy, the bonus formula against a NumPy reference of the
same networks, and the predictor learning what it is shown (the bonus of a visited batch falls)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from gfrl_jax.agent.rnd import OBS_CLIP, Moments, RNDConfig, make_rnd  # noqa: E402


def test_moments_match_numpy():
    rng = np.random.default_rng(0)
    a, b = rng.normal(2.0, 3.0, (50, 3)), rng.normal(-1.0, 0.5, (70, 3))
    m = Moments.zeros((3,)).update(jnp.asarray(a, jnp.float32)).update(jnp.asarray(b, jnp.float32))
    allx = np.concatenate([a, b])
    np.testing.assert_allclose(np.asarray(m.mean), allx.mean(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(m.var), allx.var(0), rtol=1e-3)


def _mlp(params, x):
    p = params["params"]
    for name in ("Dense_0", "Dense_1"):
        x = np.maximum(x @ np.asarray(p[name]["kernel"]) + np.asarray(p[name]["bias"]), 0.0)
    return x @ np.asarray(p["Dense_2"]["kernel"]) + np.asarray(p["Dense_2"]["bias"])


def test_bonus_matches_numpy_and_falls_with_training():
    cfg = RNDConfig(coef=0.1, hidden_dim=32, out_dim=8, lr=1e-3)
    rnd = make_rnd(5, cfg)
    state = rnd.init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 5)) * 4.0 + 1.0
    state, _ = rnd.update(state, obs)
    bonus = np.asarray(rnd.bonus(state, obs))
    x = (np.asarray(obs) - np.asarray(state.obs.mean)) / np.sqrt(np.asarray(state.obs.var) + 1e-8)
    x = np.clip(x, -OBS_CLIP, OBS_CLIP)
    err = np.mean((_mlp(state.predictor, x) - _mlp(state.target, x)) ** 2, -1)
    np.testing.assert_allclose(bonus, err / np.sqrt(float(state.err.var) + 1e-8), rtol=1e-3, atol=1e-6)
    update = jax.jit(rnd.update)
    raw0 = float(np.mean(err))
    for _ in range(200):
        state, m = update(state, obs)
    assert float(m["train/rnd_loss"]) < 0.2 * raw0  # the predictor learned the visited batch
    novel = jax.random.normal(jax.random.PRNGKey(2), (64, 5)) * 4.0 - 6.0
    assert float(jnp.mean(rnd.bonus(state, novel))) > float(jnp.mean(rnd.bonus(state, obs)))


def test_config_validation():
    with pytest.raises(ValueError, match="rnd.coef"):
        RNDConfig(coef=-1.0)
    assert not RNDConfig().enabled and RNDConfig(coef=0.1).enabled
