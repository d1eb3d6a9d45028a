"""The task contract, shared by every Im2Flow2Act-suite task after PickNPlace (tests/test_envs.py covers
PickNPlace and the registry): jitted reset/step, shapes, finite observations, reward in [0, 1] and equal to eq. 5
of its logged terms, `success`/`subgoal` metrics, same key -> same state, keypoints [N, 3] in view, and a full
scripted-expert episode that succeeds without NaNs. One env and one set of jitted functions per task."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import envs  # noqa: E402
from gfrl_jax import flow as gflow  # noqa: E402

B = 4
N = 32
SUITE = ("pouring", "opening", "folding", "pivoting")
METRIC_KEYS = ("success", "subgoal", "d_grip", "nan", "reward/approach", "reward/subgoal", "reward/flow",
               "reward/success", "reward/total")
# Expert episodes (of B) that must succeed: the issue asks >= 90 % (Folding, Pivoting >= 80 %) of 1000 resets,
# measured by experiments/expert_success.py; here a fixed-key smoke check of the same expert.
MIN_EXPERT_SUCCESS = {"pouring": 3, "opening": 3, "folding": 3, "pivoting": 3}


@pytest.fixture(scope="module", params=SUITE)
def task(request):
    name = request.param
    env = envs.make(name, num_keypoints=N)
    policy = envs.scripted_expert(env)
    fns = {
        "reset": jax.jit(jax.vmap(env.reset)),
        "step": jax.jit(jax.vmap(env.step)),
        "policy": jax.jit(jax.vmap(policy)),
    }
    state0 = fns["reset"](jax.random.split(jax.random.PRNGKey(0), B))
    # Full expert episodes (Python loop over the shared jitted step).
    state, rewards = state0, []
    keys = jax.random.split(jax.random.PRNGKey(1), env.episode_length)
    for t in range(env.episode_length):
        state = fns["step"](state, fns["policy"](state, jax.random.split(keys[t], B)))
        rewards.append(np.asarray(state.reward))
    return {"name": name, "env": env, "fns": fns, "state0": state0, "final": state, "rewards": np.stack(rewards)}


def test_registered(task):
    assert task["name"] in envs.TASKS
    assert envs.default_config(task["name"]).episode_length == task["env"].episode_length


def test_reset_contract(task):
    env, state0 = task["env"], task["state0"]
    assert env.backend == "mjx" and env.action_size == 7
    assert env.observation_size == 31 + 5 * env.config.lookahead_k
    assert state0.obs.shape == (B, env.observation_size)
    assert np.all(np.isfinite(np.asarray(state0.obs)))
    info = state0.info
    assert info["init"].shape == (B, env.init_size)
    assert len(np.unique(np.asarray(info["init"])[:, 0])) == B  # different keys -> different inits
    assert info["kp"].local.shape == (B, N, 3) and info["kp"].body.shape == (B, N)
    for k in METRIC_KEYS:
        assert state0.metrics[k].shape == (B,), k
    assert np.all(np.asarray(state0.metrics["success"]) == 0), "a task must not start solved"
    # the first frame's tracked keypoints (env.keypoints at reset; tracking noise is off by default): no second
    # compile of the tracking code
    uv, vis = np.asarray(info["kp_uv0"]), np.asarray(info["kp_vis0"])
    assert uv.shape == (B, N, 2)
    assert vis.mean() > 0.5, "the object must be in view of camera 0 at reset"
    assert np.all((uv > 0) & (uv < env.config.image_size))


def test_same_key_same_state(task):
    again = task["fns"]["reset"](jax.random.split(jax.random.PRNGKey(0), B))
    for a, b in zip(jax.tree_util.tree_leaves(task["state0"]), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_step_contract(task):
    env, fns, state0 = task["env"], task["fns"], task["state0"]
    action = jax.random.uniform(jax.random.PRNGKey(3), (B, 7), minval=-1.0, maxval=1.0)
    s = fns["step"](state0, action)
    assert np.all(np.isfinite(np.asarray(s.obs)))
    r = np.asarray(s.reward)
    assert np.all((r >= 0) & (r <= 1))
    assert np.all(np.asarray(s.info["step"]) == 1) and np.all(np.asarray(s.done) == 0)
    hybrid = gflow.hybrid_reward(s.metrics["d_grip"], s.metrics["subgoal"], s.metrics["success"],
                                 s.metrics["reward/delta"], env.config.alpha, env.config.beta, env.config.tau)
    np.testing.assert_allclose(np.asarray(hybrid), r, atol=1e-6)
    for k in ("success", "subgoal"):
        assert set(np.unique(np.asarray(s.metrics[k]))) <= {0.0, 1.0}, k


def test_nan_marks_done(task):
    state0 = task["state0"]
    qpos = state0.pipeline_state.qpos.at[0, 0].set(jnp.nan)
    bad = state0.replace(pipeline_state=state0.pipeline_state.replace(qpos=qpos))
    s = task["fns"]["step"](bad, jnp.zeros((B, 7)))
    assert np.asarray(s.metrics["nan"])[0] == 1 and np.asarray(s.done)[0] == 1
    assert np.all(np.isfinite(np.asarray(s.obs)))


def test_expert_episode(task):
    env, state, rewards = task["env"], task["final"], task["rewards"]
    success = np.asarray(state.metrics["success"])
    assert success.sum() >= MIN_EXPERT_SUCCESS[task["name"]], success
    assert np.all(np.asarray(state.metrics["nan"]) == 0)
    assert np.all(np.asarray(state.done) == 1)
    assert np.all((rewards >= 0) & (rewards <= 1))
    # The subgoal was passed through on the way: the reward rose above the approach-only bound α.
    assert np.all(rewards.max(0) > env.config.alpha)
    assert np.all(np.isfinite(np.asarray(state.obs)))


def test_reset_position_stage_is_enough(task):
    """Reset runs only MJX's position stage (`mjx.fwd_position`): a step from it equals a step from the fully
    forwarded data (one task: the check costs a compile of the vmapped forward pass). Not bit for bit: the
    separately compiled forward pass recomputes the poses the step reads with other float rounding (~3e-8)."""
    if task["name"] != "pouring":
        pytest.skip("checked on one task")
    from mujoco import mjx

    env, fns, state0 = task["env"], task["fns"], task["state0"]
    full = jax.jit(jax.vmap(lambda d: mjx.forward(env.mjx_model, d)))(state0.pipeline_state)
    action = jax.random.uniform(jax.random.PRNGKey(5), (B, 7), minval=-1.0, maxval=1.0)
    a = fns["step"](state0, action)
    b = fns["step"](state0.replace(pipeline_state=full), action)
    assert np.abs(np.asarray(full.qacc)).max() > 1.0  # the forward pass did produce what reset skips
    for name, tol in (("qpos", 1e-6), ("qvel", 1e-5)):  # the contact solver amplifies the rounding in qvel
        np.testing.assert_allclose(np.asarray(getattr(a.pipeline_state, name)),
                                   np.asarray(getattr(b.pipeline_state, name)), rtol=0, atol=tol, err_msg=name)
    np.testing.assert_allclose(np.asarray(a.obs), np.asarray(b.obs), rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(a.reward), np.asarray(b.reward), rtol=0, atol=1e-6)
