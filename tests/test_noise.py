"""Statistics of the tracking-noise model (paper Table 4) over many vmapped samples."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gfrl_jax.noise import NoiseState, TrackingNoise, noise_init, noise_step

SAMPLES, N, H = 3000, 4, 10
REL = 0.07  # variance estimates from 24k values: relative std error ~1%, so 7% is > 6 sigma


def _rollout(cfg: TrackingNoise, steps: int = H + 1, seed: int = 0):
    """Offsets ``[S, steps, N, 2]``, final states and drift ends, for SAMPLES independent episodes."""

    def episode(key):
        k0, k1 = jax.random.split(key)
        state = noise_init(k0, N, cfg)

        def body(s, inp):
            t, k = inp
            s, off = noise_step(s, k, t, H, cfg)
            return s, (off, s.bridge)

        ts = jnp.arange(steps)
        final, (offs, bridges) = jax.lax.scan(body, state, (ts, jax.random.split(k1, steps)))
        return offs, bridges, state.drift_end, final

    keys = jax.random.split(jax.random.PRNGKey(seed), SAMPLES)
    return jax.jit(jax.vmap(episode))(keys)


def _var(x, axis=(0, -2, -1)):
    return np.asarray(jnp.mean(jnp.square(x), axis=axis))  # zero-mean processes


def test_all_zero_config_gives_exact_zeros():
    cfg = TrackingNoise()
    assert not cfg.enabled
    offs, bridges, drift_end, final = _rollout(cfg)
    assert offs.shape == (SAMPLES, H + 1, N, 2)
    np.testing.assert_array_equal(offs, 0.0)
    np.testing.assert_array_equal(drift_end, 0.0)
    assert TrackingNoise(walk_px=1.0).enabled and TrackingNoise(drift_px=0.5).enabled


def test_jitter_std_and_independence():
    sigma = 1.5
    offs, *_ = _rollout(TrackingNoise(jitter_px=sigma))
    std_t = np.sqrt(_var(offs))  # per step
    np.testing.assert_allclose(std_t, sigma, rtol=REL / 2)
    # i.i.d. across steps: the correlation of consecutive steps is ~0.
    a, b = np.asarray(offs[:, 3]).ravel(), np.asarray(offs[:, 4]).ravel()
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.05


def test_random_walk_variance_grows_linearly():
    sigma = 2.0
    offs, *_ = _rollout(TrackingNoise(walk_px=sigma))
    np.testing.assert_array_equal(offs[:, 0], 0.0)  # the reference frame is untouched
    var_t = _var(offs)
    t = np.arange(H + 1)
    np.testing.assert_allclose(var_t[1:], t[1:] * sigma**2, rtol=REL)
    # Increments are independent: Var(W_t - W_s) = (t - s) σ².
    np.testing.assert_allclose(_var(offs[:, 9] - offs[:, 4]), 5 * sigma**2, rtol=REL)


def test_drift_endpoints_and_bridge_variance():
    sigma = 3.0
    offs, bridges, drift_end, _ = _rollout(TrackingNoise(drift_px=sigma))
    np.testing.assert_array_equal(offs[:, 0], 0.0)
    np.testing.assert_array_equal(offs[:, H], drift_end)  # exactly D at the horizon
    np.testing.assert_allclose(_var(drift_end, axis=None), sigma**2, rtol=REL)
    # bridges[:, t] is B_{t+1}: pinned to 0 at H, Var B_t = σ² t (H − t) / H.
    b = np.concatenate([np.zeros_like(bridges[:, :1]), np.asarray(bridges)], axis=1)[:, : H + 1]
    np.testing.assert_array_equal(b[:, H], 0.0)
    t = np.arange(H + 1)
    want = sigma**2 * t * (H - t) / H
    np.testing.assert_allclose(_var(b)[1:H], want[1:H], rtol=REL)
    # offset = D t / H + B_t, with B independent of D.
    resid = np.asarray(offs) - np.asarray(drift_end)[:, None] * (t / H)[None, :, None, None]
    np.testing.assert_allclose(resid, b, atol=1e-5)
    np.testing.assert_allclose(_var(offs)[1:], (sigma**2 * (t / H) ** 2 + want)[1:], rtol=REL)
    assert abs(np.corrcoef(np.asarray(b[:, 5]).ravel(), np.asarray(drift_end).ravel())[0, 1]) < 0.05


def test_bridge_stays_pinned_after_horizon():
    offs, bridges, drift_end, final = _rollout(TrackingNoise(drift_px=1.0, walk_px=0.0), steps=H + 4)
    assert isinstance(final, NoiseState)
    assert np.all(np.isfinite(np.asarray(offs)))
    np.testing.assert_array_equal(bridges[:, H - 1 :], 0.0)
    np.testing.assert_allclose(offs[:, H + 3], drift_end * (H + 3) / H, rtol=1e-6)


def test_combined_noise_and_traced_step():
    cfg = TrackingNoise(jitter_px=0.5, walk_px=1.0, drift_px=2.0)
    offs, *_ = _rollout(cfg, seed=3)
    # At t = 0 only the jitter is present.
    np.testing.assert_allclose(np.sqrt(_var(offs[:, 0], axis=None)), 0.5, rtol=REL)
    t = 6
    want = 0.25 + t * 1.0 + 4.0 * (t / H) ** 2 + 4.0 * t * (H - t) / H
    np.testing.assert_allclose(_var(offs[:, t], axis=None), want, rtol=REL)
    # noise_step under jit with a traced t, and the same key gives the same offset.
    state = noise_init(jax.random.PRNGKey(0), N, cfg)
    step = jax.jit(noise_step, static_argnames=("horizon", "cfg"))
    s1, o1 = step(state, jax.random.PRNGKey(1), jnp.asarray(0), horizon=H, cfg=cfg)
    _, o1b = step(state, jax.random.PRNGKey(1), jnp.asarray(0), horizon=H, cfg=cfg)
    np.testing.assert_array_equal(o1, o1b)
    assert o1.shape == (N, 2) and s1.walk.shape == (N, 2)
    _, o2 = step(state, jax.random.PRNGKey(2), jnp.asarray(0), horizon=H, cfg=cfg)
    assert not np.allclose(o1, o2)


@pytest.mark.parametrize("cfg", [TrackingNoise(jitter_px=1.0), TrackingNoise(walk_px=1.0, drift_px=1.0)])
def test_distinct_keys_distinct_noise(cfg):
    offs, *_ = _rollout(cfg, steps=3)
    assert not np.allclose(offs[0, 2], offs[1, 2])
