"""The DrQv2-style agent (gfrl_jax/agent/drqv2.py) against NumPy references and a tiny learning problem."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gfrl_jax.agent.drqv2 import (
    AgentConfig,
    AgentState,
    NStepBatch,
    correlated_noise,
    explore_action,
    linear_schedule,
    make_agent,
)

O, A, B = 5, 3, 16
CFG = AgentConfig(hidden_dim=16, feature_dim=8, lr=1e-2, std_clip=0.3)


# ----------------------------------------------------------------------------- NumPy reference networks
def np_dense(p, x):
    return x @ np.asarray(p["kernel"], np.float64) + np.asarray(p["bias"], np.float64)


def np_trunk(p, x):
    h = np_dense(p["linear"], x)
    h = (h - h.mean(-1, keepdims=True)) / np.sqrt(h.var(-1, keepdims=True) + 1e-5)
    return np.tanh(h * np.asarray(p["norm"]["scale"]) + np.asarray(p["norm"]["bias"]))


def np_mlp(p, x):
    x = np.maximum(np_dense(p["hidden_0"], x), 0.0)
    x = np.maximum(np_dense(p["hidden_1"], x), 0.0)
    return np_dense(p["out"], x)


def np_actor(params, obs):
    p = params["params"]
    return np.tanh(np_mlp(p["policy"], np_trunk(p["trunk"], obs)))


def np_critic(params, obs, action):
    p = params["params"]
    ha = np.concatenate([np_trunk(p["trunk"], obs), action], axis=-1)
    return np_mlp(p["q1"], ha)[..., 0], np_mlp(p["q2"], ha)[..., 0]


def np_policy_sample(mu, eps, std, clip):
    return np.clip(mu + np.clip(std * eps, -clip, clip), -1 + 1e-6, 1 - 1e-6)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def agent():
    return make_agent(O, A, CFG)


@pytest.fixture(scope="module")
def update(agent):
    return jax.jit(agent.update)


@pytest.fixture(scope="module")
def batch():
    rng = np.random.default_rng(0)
    return NStepBatch(
        obs=jnp.asarray(rng.normal(size=(B, O)), jnp.float32),
        action=jnp.asarray(rng.uniform(-1, 1, size=(B, A)), jnp.float32),
        reward=jnp.asarray(rng.normal(size=B), jnp.float32),
        discount=jnp.asarray(rng.choice([0.0, 0.99**3, 0.99], size=B), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(B, O)), jnp.float32),
    )


@pytest.fixture(scope="module")
def state(agent):
    """A fresh state whose target critic differs from the critic, and whose actor saturates one action
    dimension (so the clamp to [−1+1e-6, 1−1e-6] matters in the target action)."""
    s = agent.init(jax.random.PRNGKey(0))
    target = jax.tree.map(lambda x: x + 0.05 * jnp.ones_like(x), s.params.critic_target)
    actor = jax.tree.map(lambda x: x, s.params.actor)
    out = actor["params"]["policy"]["out"]
    out["bias"] = jnp.array([3.0, -3.0, 0.0], jnp.float32)
    return s.replace(params=s.params.replace(critic_target=target, actor=actor))


# ----------------------------------------------------------------------------- tests
def test_config_validation():
    with pytest.raises(ValueError, match="gamma"):
        AgentConfig(gamma=1.5)
    with pytest.raises(ValueError, match="tau.*std_clip"):
        AgentConfig(tau=0.0, std_clip=-1.0)
    with pytest.raises(ValueError, match="obs_size"):
        make_agent(0, A, CFG)
    with pytest.raises(ValueError, match="compute_dtype must be one of float32, bfloat16"):
        AgentConfig(compute_dtype="float16")


def test_bfloat16_compute_matches_float32_reference(agent):
    """compute_dtype="bfloat16": the same float32 parameters (same init as float32), outputs float32 and within
    bfloat16 rounding of the float64 NumPy networks."""
    import dataclasses

    ag16 = make_agent(O, A, dataclasses.replace(CFG, compute_dtype="bfloat16"))
    s16, s32 = ag16.init(jax.random.PRNGKey(0)), agent.init(jax.random.PRNGKey(0))
    for a, b in zip(jax.tree.leaves(s16.params), jax.tree.leaves(s32.params), strict=True):
        assert a.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(B, O)), jnp.float32)
    mu = ag16.act(s16.params, obs, jax.random.PRNGKey(0), 0.0, deterministic=True)
    assert mu.dtype == jnp.float32
    want = np_actor(jax.device_get(s16.params.actor), np.asarray(obs, np.float64))
    err = np.abs(np.asarray(mu) - want).max()
    assert 0 < err < 3e-2, err  # nonzero: the layers really ran in bfloat16


def test_bfloat16_keeps_q_values_float32():
    """Under bfloat16 compute the critic's output layer runs in float32: Q values near 50 (γ = 0.99 returns of
    rewards in [0, 1]) are not rounded to bfloat16's grid there (steps of 0.25), so TD errors below 0.25 exist."""
    from gfrl_jax.agent.networks import Critic

    critic = Critic(feature_dim=16, hidden_dim=32, dtype=jnp.bfloat16)
    obs = jnp.asarray(np.random.default_rng(2).normal(size=(64, O)), jnp.float32)
    act = jnp.asarray(np.random.default_rng(3).uniform(-1, 1, size=(64, A)), jnp.float32)
    params = critic.init(jax.random.PRNGKey(0), obs, act)
    params["params"]["q1"]["out"]["bias"] = jnp.full((1,), 50.0, jnp.float32)
    q1, _ = critic.apply(params, obs, act)
    assert q1.dtype == jnp.float32
    frac = np.asarray(q1, np.float64) / 0.25
    assert np.abs(frac - np.round(frac)).max() > 1e-3  # off the bfloat16 grid of [32, 64)


def test_shapes_range_and_deterministic_mean(agent, state):
    obs = jax.random.normal(jax.random.PRNGKey(1), (2, 4, O))
    key = jax.random.PRNGKey(2)
    a = agent.act(state.params, obs, key, 10.0)
    assert a.shape == (2, 4, A) and a.dtype == jnp.float32
    assert bool(jnp.all(jnp.abs(a) <= 1.0))
    assert bool(jnp.any(jnp.abs(a) > 0.99))  # σ = 10 saturates: the clamp is really exercised
    mean = agent.act(state.params, obs, key, 10.0, deterministic=True)
    np.testing.assert_allclose(mean, np_actor(state.params.actor, np.asarray(obs, np.float64)), atol=1e-5)
    # σ = 0 gives the mean too, and the stochastic draw is μ + σ ε before the clamp.
    np.testing.assert_allclose(agent.act(state.params, obs, key, 0.0), np.clip(mean, -1 + 1e-6, 1 - 1e-6))
    eps = jax.random.normal(key, mean.shape)
    expect = np.clip(np.asarray(mean) + 0.1 * np.asarray(eps), -1 + 1e-6, 1 - 1e-6)
    np.testing.assert_allclose(agent.act(state.params, obs, key, 0.1), expect, atol=1e-6)


def test_correlated_noise_matches_numpy_ar1_and_rho_zero_is_drqv2(agent, state):
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, O))
    key = jax.random.PRNGKey(3)
    mu = agent.act(state.params, obs, key, 0.0, deterministic=True)
    # ρ = 0: the same action as DrQv2's act from the same key, bit for bit
    eps0 = correlated_noise(jnp.full(mu.shape, 5.0), key, 0.0)
    np.testing.assert_array_equal(explore_action(mu, eps0, 0.3), agent.act(state.params, obs, key, 0.3))
    # one step against the NumPy AR(1) recursion with the same z
    prev = np.asarray(jax.random.normal(jax.random.PRNGKey(4), (4, A)))
    z = np.asarray(jax.random.normal(key, (4, A)))
    np.testing.assert_allclose(correlated_noise(jnp.asarray(prev), key, 0.8), 0.8 * prev + 0.6 * z, atol=1e-6)

    # the process's law: N(0, 1) at every step from an N(0, 1) start, lag-s autocorrelation ρ^s
    def run(rho, n_steps=64, n=4096):
        def step(e, k):
            e = correlated_noise(e, k, rho)
            return e, e

        e0 = jax.random.normal(jax.random.PRNGKey(5), (n,))
        _, path = jax.lax.scan(step, e0, jax.random.split(jax.random.PRNGKey(6), n_steps))
        return np.asarray(path, np.float64)  # [T, n]

    path = run(0.9)
    assert np.allclose(path.var(axis=1), 1.0, atol=0.1)
    for lag in (1, 5):
        corr = np.mean(path[lag:] * path[:-lag])
        assert corr == pytest.approx(0.9 ** lag, abs=0.03), lag
    assert abs(np.mean(run(0.0)[1:] * run(0.0)[:-1])) < 0.03


def test_initialisation_is_orthogonal_with_zero_bias(agent):
    s = agent.init(jax.random.PRNGKey(5))
    k = np.asarray(s.params.critic["params"]["q1"]["hidden_1"]["kernel"])  # square [H, H]
    np.testing.assert_allclose(k.T @ k, np.eye(k.shape[0]), atol=1e-5)
    k = np.asarray(s.params.actor["params"]["trunk"]["linear"]["kernel"])  # [O, F], O < F: orthonormal rows
    np.testing.assert_allclose(k @ k.T, np.eye(O), atol=1e-5)
    for leaf_path, leaf in jax.tree_util.tree_leaves_with_path(s.params):
        if "bias" in jax.tree_util.keystr(leaf_path):
            assert not np.any(np.asarray(leaf)), jax.tree_util.keystr(leaf_path)
    np.testing.assert_array_equal(
        s.params.critic_target["params"]["q2"]["out"]["kernel"], s.params.critic["params"]["q2"]["out"]["kernel"]
    )


def test_stddev_schedule(agent):
    steps = jnp.array([0, 1_500_000, 3_000_000, 10**9])
    np.testing.assert_allclose(jax.jit(agent.stddev)(steps), [1.0, 0.55, 0.1, 0.1], rtol=1e-6)
    assert agent.stddev(0).shape == () and agent.stddev(0).dtype == jnp.float32
    # endpoints may be traced (a sweep over schedules)
    sweep = jax.vmap(lambda lo: linear_schedule(50, 1.0, lo, 100))(jnp.array([0.1, 0.3]))
    np.testing.assert_allclose(sweep, [0.55, 0.65], rtol=1e-6)


def test_update_matches_numpy_reference(agent, update, state, batch):
    key, std = jax.random.PRNGKey(11), 0.8
    new, metrics = update(state, batch, key, std)
    k_critic, k_actor = jax.random.split(key)
    obs, next_obs = np.asarray(batch.obs, np.float64), np.asarray(batch.next_obs, np.float64)
    action = np.asarray(batch.action, np.float64)
    p = state.params

    # critic target y = R + γ_n min(Q1', Q2')(s', clamp(μ(s') + clip(σ ε, ±0.3)))
    next_mu = np_actor(p.actor, next_obs)
    eps = np.asarray(jax.random.normal(k_critic, (B, A)), np.float64)
    next_a = np_policy_sample(next_mu, eps, std, 0.3)
    assert np.any(np.abs(next_mu + np.clip(std * eps, -0.3, 0.3)) > 1.0)  # the clamp is active
    tq1, tq2 = np_critic(p.critic_target, next_obs, next_a)
    y = np.asarray(batch.reward) + np.asarray(batch.discount) * np.minimum(tq1, tq2)
    q1, q2 = np_critic(p.critic, obs, action)
    np.testing.assert_allclose(metrics["train/target_q"], y.mean(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(metrics["train/critic_loss"], np.mean((q1 - y) ** 2) + np.mean((q2 - y) ** 2), rtol=1e-4)
    np.testing.assert_allclose(metrics["train/q_mean"], 0.5 * (q1.mean() + q2.mean()), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(metrics["train/batch_reward"], np.mean(batch.reward), rtol=1e-6)
    np.testing.assert_allclose(metrics["train/actor_std"], std)
    for k, v in metrics.items():
        assert v.shape == () and v.dtype == jnp.float32, k

    # actor loss −min(Q1, Q2)(s, clamp(μ(s) + clip(σ ε, ±0.3))) through the *updated* critic
    a = np_policy_sample(np_actor(p.actor, obs), np.asarray(jax.random.normal(k_actor, (B, A))), std, 0.3)
    ref_new = -np.mean(np.minimum(*np_critic(new.params.critic, obs, a)))
    ref_old = -np.mean(np.minimum(*np_critic(p.critic, obs, a)))
    assert abs(ref_new - ref_old) > 1e-3  # the check below can tell the two critics apart
    np.testing.assert_allclose(metrics["train/actor_loss"], ref_new, rtol=1e-4, atol=1e-5)
    assert int(new.update_step) == 1


def test_soft_target_update_moves_by_tau(update, state, batch):
    new, _ = update(state, batch, jax.random.PRNGKey(3), 0.5)
    tau = CFG.tau
    for old_t, new_t, new_c in zip(
        jax.tree.leaves(state.params.critic_target),
        jax.tree.leaves(new.params.critic_target),
        jax.tree.leaves(new.params.critic),
        strict=True,
    ):
        np.testing.assert_allclose(new_t, old_t + tau * (new_c - old_t), rtol=1e-6, atol=1e-7)
    moved = sum(
        float(jnp.sum(jnp.abs(n - o)))
        for n, o in zip(
            jax.tree.leaves(new.params.critic_target), jax.tree.leaves(state.params.critic_target), strict=True
        )
    )
    assert moved > 0.0


def test_vmap_init_over_keys_and_lrs(agent, batch):
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    lrs = jnp.array([0.0, 1e-3])
    states: AgentState = jax.jit(jax.vmap(agent.init))(keys, lrs)
    k0 = states.params.actor["params"]["policy"]["hidden_0"]["kernel"]
    assert not np.allclose(k0[0], k0[1])
    np.testing.assert_allclose(states.actor_opt.hyperparams["learning_rate"], lrs)
    np.testing.assert_allclose(states.critic_opt.hyperparams["learning_rate"], lrs)
    # the stored lr is the one used: lr 0 changes nothing, lr 1e-3 changes the weights
    new, metrics = jax.jit(jax.vmap(agent.update, in_axes=(0, None, 0, None)))(states, batch, keys, 0.3)
    assert metrics["train/critic_loss"].shape == (2,)
    for net in ("actor", "critic"):
        before, after = getattr(states.params, net), getattr(new.params, net)
        d = [
            np.abs(np.asarray(x) - np.asarray(y)).reshape(2, -1).max(1)
            for x, y in zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True)
        ]
        d = np.max(np.stack(d), axis=0)
        assert d[0] == 0.0 and d[1] > 1e-4, (net, d)
    default = agent.init(keys[0])
    np.testing.assert_allclose(default.actor_opt.hyperparams["learning_rate"], CFG.lr)


@pytest.mark.parametrize("compute_dtype", ["float32", "bfloat16"])
def test_learns_contextual_bandit(compute_dtype):
    """1-step problem, reward −‖a − f(s)‖², discount 0: the greedy action must approach f(s), at either
    precision of the linear layers."""
    obs_size, act_size, batch_size, n_updates = 4, 3, 256, 400
    cfg = AgentConfig(hidden_dim=64, feature_dim=16, lr=1e-3, compute_dtype=compute_dtype)
    ag = make_agent(obs_size, act_size, cfg)
    w = jax.random.normal(jax.random.PRNGKey(42), (obs_size, act_size))

    def f(obs):
        return 0.6 * jnp.tanh(obs @ w)

    def make_batch(key):
        k_o, k_a = jax.random.split(key)
        obs = jax.random.uniform(k_o, (batch_size, obs_size), minval=-1.0, maxval=1.0)
        action = jax.random.uniform(k_a, (batch_size, act_size), minval=-1.0, maxval=1.0)
        reward = -jnp.sum(jnp.square(action - f(obs)), axis=-1)
        return NStepBatch(obs, action, reward, jnp.zeros(batch_size), obs)

    test_obs = jax.random.uniform(jax.random.PRNGKey(7), (512, obs_size), minval=-1.0, maxval=1.0)

    def error(params):
        mu = ag.act(params, test_obs, jax.random.PRNGKey(0), 0.0, deterministic=True)
        return jnp.mean(jnp.sum(jnp.square(mu - f(test_obs)), axis=-1))

    @jax.jit
    def train(key):
        state = ag.init(key)

        def body(s, k):
            k_b, k_u = jax.random.split(k)
            s, m = ag.update(s, make_batch(k_b), k_u, 0.2)
            return s, m["train/critic_loss"]

        final, losses = jax.lax.scan(body, state, jax.random.split(key, n_updates))
        return error(state.params), error(final.params), losses

    before, after, losses = train(jax.random.PRNGKey(1))
    before, after = float(before), float(after)
    assert after < 0.2 * before and after < 0.05, (before, after)
    assert float(losses[-50:].mean()) < 0.5 * float(losses[:50].mean())


def test_orthogonal_init_under_vmap_matches_flax():
    """`agent.init.orthogonal` draws the same matrices as Flax's initialiser, one member at a time under vmap
    (batched QRs wedge XLA:CPU: gfrl_jax/agent/init.py)."""
    import flax.linen as nn

    from gfrl_jax.agent.init import orthogonal

    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    for shape in ((24, 16), (16, 16), (8, 40)):
        got = jax.jit(jax.vmap(lambda k, s=shape: orthogonal(0.5)(k, s)))(keys)
        want = jnp.stack([nn.initializers.orthogonal(scale=0.5)(k, shape) for k in keys])
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
        w = np.asarray(got[0])
        gram = w.T @ w if shape[0] >= shape[1] else w @ w.T  # orthonormal columns (rows) times scale²
        np.testing.assert_allclose(gram, 0.25 * np.eye(min(shape)), atol=1e-5)
