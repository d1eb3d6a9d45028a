"""The on-device n-step replay buffer against a slow NumPy reference (gfrl_jax/agent/replay.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gfrl_jax.agent.replay import (
    NStepBatch,
    ReplayState,
    Transition,
    nstep_gather,
    replay_bytes_per_step,
    replay_init,
    replay_insert,
    replay_sample,
    sample_indices,
)

E, O, A = 3, 2, 2
GAMMA = 0.9  # far from 1 so that a wrong power of γ shows


def random_history(rng: np.random.Generator, steps: int, num_envs: int = E) -> dict[str, np.ndarray]:
    """``steps`` vector steps with terminations (discount 0, boundary 1) and truncations (boundary 1)."""
    u = rng.uniform(size=(steps, num_envs))
    terminal = u < 0.15
    truncated = (u >= 0.15) & (u < 0.3)
    return {
        "obs": rng.normal(size=(steps, num_envs, O)).astype(np.float32),
        "action": rng.uniform(-1, 1, size=(steps, num_envs, A)).astype(np.float32),
        "reward": rng.normal(size=(steps, num_envs)).astype(np.float32),
        "discount": np.where(terminal, 0.0, 1.0).astype(np.float32),
        "boundary": (terminal | truncated).astype(np.float32),
        "next_obs": rng.normal(size=(steps, num_envs, O)).astype(np.float32),
    }


def transition(hist: dict[str, np.ndarray], g: int) -> Transition:
    return Transition(**{k: jnp.asarray(v[g]) for k, v in hist.items()})


_insert = jax.jit(replay_insert)


def fill(capacity: int, hist: dict[str, np.ndarray], dtype=jnp.float32) -> ReplayState:
    state = replay_init(capacity, E, O, A, dtype)
    for g in range(hist["reward"].shape[0]):
        state = _insert(state, transition(hist, g))
    return state


def poison_unfilled(state: ReplayState) -> ReplayState:
    """Write NaN into every slot that was never filled, so reading one shows in the outputs."""
    filled = np.arange(state.capacity) < int(state.size)  # before wrap-around slots fill in order

    def poison(x):
        if x.dtype == jnp.bool_:
            return x
        mask = jnp.asarray(filled).reshape((-1,) + (1,) * (x.ndim - 1))
        return jnp.where(mask, x, jnp.nan)

    return state.replace(data=jax.tree.map(poison, state.data))


def reference_nstep(hist, steps: int, g0: int, e: int, n: int, gamma: float):
    """Slow n-step return: stop after the first boundary or at the newest stored step."""
    ret, disc, last = 0.0, 1.0, g0
    for i in range(n):
        g = g0 + i
        if g > steps - 1:
            break
        ret += gamma**i * float(hist["reward"][g, e])
        disc *= gamma * float(hist["discount"][g, e])
        last = g
        if hist["boundary"][g, e]:
            break
    return ret, disc, hist["next_obs"][last, e]


CASES = [  # (capacity, steps inserted, n_step)
    (8, 5, 3),  # partly filled
    (8, 8, 3),  # exactly full, no wrap yet
    (8, 21, 3),  # wrapped around twice
    (8, 21, 1),  # one-step returns
    (8, 2, 3),  # fewer steps than n: the window is cut at the head
]


@pytest.mark.parametrize("capacity,steps,n", CASES)
def test_sample_matches_numpy_reference(capacity, steps, n):
    rng = np.random.default_rng(capacity * 100 + steps * 10 + n)
    hist = random_history(rng, steps)
    state = fill(capacity, hist)
    if steps < capacity:
        state = poison_unfilled(state)
    size = min(steps, capacity)
    assert int(state.size) == size and int(state.insert_pos) == steps % capacity

    key = jax.random.PRNGKey(steps)
    batch_size = 4096
    batch = jax.jit(replay_sample, static_argnums=(2, 3))(state, key, batch_size, n, GAMMA)
    t, e = jax.jit(sample_indices, static_argnums=(2, 3))(state, key, batch_size, n)
    t, e = np.asarray(t), np.asarray(e)
    for name in ("obs", "action", "reward", "discount", "next_obs"):
        assert getattr(batch, name).dtype == jnp.float32
        assert np.all(np.isfinite(np.asarray(getattr(batch, name)))), name

    # Map each physical slot back to the global step stored there (the newest `size` steps).
    first = steps - size
    g0 = np.array([next(g for g in range(first, steps) if g % capacity == ti) for ti in t])
    j = g0 - first
    last_start = max(size - n, 0)
    assert j.min() >= 0 and j.max() <= last_start, "a window crosses the write head"
    # Uniform over every valid (start, env) pair: all appear, none far from the mean count.
    counts = np.zeros((last_start + 1, E))
    np.add.at(counts, (j, e), 1)
    assert counts.min() > 0.6 * counts.mean() and counts.max() < 1.4 * counts.mean()

    ref = [reference_nstep(hist, steps, g0[b], e[b], n, GAMMA) for b in range(batch_size)]
    np.testing.assert_allclose(batch.reward, [r[0] for r in ref], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(batch.discount, [r[1] for r in ref], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(batch.next_obs, np.stack([r[2] for r in ref]))
    np.testing.assert_array_equal(batch.obs, hist["obs"][g0, e])
    np.testing.assert_array_equal(batch.action, hist["action"][g0, e])


def test_discount_cases_by_hand():
    """A terminal cuts and zeroes the bootstrap, a truncation cuts but keeps γ^m, none gives γ^n."""
    hist = {
        "obs": np.zeros((4, 1, O), np.float32),
        "action": np.zeros((4, 1, A), np.float32),
        "reward": np.array([[1.0], [2.0], [4.0], [8.0]], np.float32),
        "discount": np.array([[1.0], [1.0], [0.0], [1.0]], np.float32),
        "boundary": np.array([[0.0], [1.0], [1.0], [0.0]], np.float32),
        "next_obs": np.arange(8, dtype=np.float32).reshape(4, 1, 2),
    }
    state = replay_init(4, 1, O, A)
    for g in range(4):
        state = replay_insert(state, Transition(**{k: jnp.asarray(v[g]) for k, v in hist.items()}))
    b = nstep_gather(state, jnp.array([0, 1, 2]), jnp.array([0, 0, 0]), 3, 0.5)
    # t=0: truncation at step 1 → m=2, R = 1 + 0.5·2, discount 0.25, next_obs of step 1
    # t=1: truncation at step 1 → m=1, R = 2, discount 0.5
    # t=2: terminal at step 2 → m=1, R = 4, discount 0
    np.testing.assert_allclose(b.reward, [2.0, 2.0, 4.0])
    np.testing.assert_allclose(b.discount, [0.25, 0.5, 0.0])
    np.testing.assert_array_equal(b.next_obs, hist["next_obs"][[1, 1, 2], 0])


def test_jit_vmap_over_two_buffers():
    rng = np.random.default_rng(7)
    steps, capacity, n = 11, 6, 3
    hists = [random_history(rng, steps), random_history(rng, steps)]
    stacked = {k: np.stack([h[k] for h in hists], axis=1) for k in hists[0]}  # [T, 2, E, ...]

    @jax.jit
    def build_and_sample(keys):
        init = jax.vmap(lambda _: replay_init(capacity, E, O, A))(jnp.arange(2))

        def body(state, tr):
            return jax.vmap(replay_insert)(state, tr), None

        trs = Transition(**{k: jnp.asarray(v) for k, v in stacked.items()})
        state, _ = jax.lax.scan(body, init, trs)
        return state, jax.vmap(lambda s, k: replay_sample(s, k, 64, n, GAMMA))(state, keys)

    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    state, batch = build_and_sample(keys)
    assert batch.obs.shape == (2, 64, O) and batch.reward.shape == (2, 64)
    for s in range(2):
        single = fill(capacity, hists[s])
        expect = replay_sample(single, keys[s], 64, n, GAMMA)
        got = jax.tree.map(lambda x, s=s: x[s], batch)
        for name in NStepBatch.__dataclass_fields__:
            np.testing.assert_allclose(getattr(got, name), getattr(expect, name), rtol=1e-6, atol=1e-6)
    assert not np.allclose(batch.obs[0], batch.obs[1])


def test_bfloat16_storage_and_memory():
    rng = np.random.default_rng(1)
    hist = random_history(rng, 5)
    state = fill(8, hist, dtype=jnp.bfloat16)
    assert state.data.obs.dtype == jnp.bfloat16 and state.data.next_obs.dtype == jnp.bfloat16
    key = jax.random.PRNGKey(0)
    batch = replay_sample(state, key, 32, 1, GAMMA)
    t, e = sample_indices(state, key, 32, 1)
    assert batch.obs.dtype == jnp.float32
    rounded = np.asarray(jnp.asarray(hist["obs"]).astype(jnp.bfloat16).astype(jnp.float32))
    np.testing.assert_array_equal(batch.obs, rounded[np.asarray(t), np.asarray(e)])
    for dtype in (jnp.float32, jnp.bfloat16):
        s = replay_init(8, E, O, A, dtype)
        total = sum(x.nbytes for x in jax.tree.leaves(s.data))
        assert total == 8 * E * replay_bytes_per_step(O, A, dtype)
    assert replay_bytes_per_step(96, 7, jnp.float32) == 805
    assert replay_bytes_per_step(96, 7, jnp.bfloat16) == 421


def test_init_rejects_bad_sizes():
    with pytest.raises(ValueError, match="capacity_steps"):
        replay_init(0, E, O, A)
    with pytest.raises(ValueError, match="floating"):
        replay_init(4, E, O, A, dtype=jnp.int32)


def test_termination_without_boundary_flag_still_ends_the_window():
    state = replay_init(4, 1, O, A)
    for r, d in [(1.0, 0.0), (5.0, 1.0), (7.0, 1.0)]:  # step 0 terminates, but boundary is left at 0
        state = replay_insert(
            state,
            Transition(
                obs=jnp.zeros((1, O)),
                action=jnp.zeros((1, A)),
                reward=jnp.array([r]),
                discount=jnp.array([d]),
                boundary=jnp.zeros(1),
                next_obs=jnp.full((1, O), r),
            ),
        )
    assert bool(state.data.boundary[0, 0]) and not bool(state.data.boundary[1, 0])
    b = nstep_gather(state, jnp.array([0, 1]), jnp.array([0, 0]), 3, 0.5)
    np.testing.assert_allclose(b.reward, [1.0, 5.0 + 0.5 * 7.0])
    np.testing.assert_allclose(b.discount, [0.0, 0.25])  # t=1: cut at the head after m=2 steps
    np.testing.assert_array_equal(b.next_obs[:, 0], [1.0, 7.0])
