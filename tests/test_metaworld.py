"""The MetaWorld-suite task contract (envs.SUITES["metaworld"]), shared by its five tasks: jitted reset/step,
MetaWorld's 4-D action and 39-D observation (layout, previous frame, goal), the project convention's sizes,
finite observations, reward in [0, 1] equal to eq. 5 of its logged terms, 0/1 metrics, the any-step success
protocol, same key -> same state, keypoints in view of the task camera, NaN handling, and a scripted-expert
episode that succeeds. One env and one set of jitted functions per task (CI time)."""

import importlib.util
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
# Tasks of the suite that exist so far (each added here once its module and expert land).
SUITE = tuple(t for t in envs.SUITES["metaworld"] if importlib.util.find_spec(f"envs.metaworld.{t}") is not None)
METRIC_KEYS = ("success", "subgoal", "d_grip", "nan", "success_any", "episode_success", "reward/total")
MIN_EXPERT_SUCCESS = 3  # of B fixed-key episodes; the >= 90 % figure over 1000 resets is experiments/expert_success.py


@pytest.fixture(scope="module", params=SUITE)
def task(request):
    name = request.param
    env = envs.make(name, num_keypoints=N)
    policy = envs.scripted_expert(env)
    fns = {
        "reset": jax.jit(jax.vmap(env.reset)),
        "step": jax.jit(jax.vmap(env.step)),
        "policy": jax.jit(jax.vmap(policy)),
        "mw_obs": jax.jit(jax.vmap(lambda s: env.metaworld_obs(s.pipeline_state, s.info))),
        "keypoints": jax.jit(jax.vmap(env.keypoints)),
    }
    state0 = fns["reset"](jax.random.split(jax.random.PRNGKey(0), B))
    state, rewards, mw = state0, [], [np.asarray(fns["mw_obs"](state0))]
    keys = jax.random.split(jax.random.PRNGKey(1), env.episode_length)
    for t in range(env.episode_length):
        state = fns["step"](state, fns["policy"](state, jax.random.split(keys[t], B)))
        rewards.append(np.asarray(state.reward))
        if t < 2:
            mw.append(np.asarray(fns["mw_obs"](state)))
    return {"name": name, "env": env, "fns": fns, "state0": state0, "final": state, "rewards": np.stack(rewards),
            "mw": mw}


def test_registered(task):
    assert task["name"] in envs.TASKS and task["name"] in envs.SUITES["metaworld"]
    cfg = envs.default_config(task["name"])
    assert cfg.episode_length == 100 and cfg.success_any and cfg.action_scale == 0.01 and cfg.frame_skip == 5
    assert cfg.action_repeat == (3 if task["name"] == "assembly" else 2)


def test_reset_contract(task):
    env, state0 = task["env"], task["state0"]
    assert env.backend == "mjx" and env.action_size == 4
    assert env.observation_size == 16 + 5 * env.config.lookahead_k
    assert state0.obs.shape == (B, env.observation_size)
    assert np.all(np.isfinite(np.asarray(state0.obs)))
    assert state0.info["init"].shape == (B, env.init_size)
    for k in METRIC_KEYS:
        assert state0.metrics[k].shape == (B,), k
    assert np.all(np.asarray(state0.metrics["success"]) == 0), "a task must not start solved"
    # the first frame's tracked keypoints (env.keypoints at reset; tracking noise is off by default): no second
    # compile of the tracking code
    uv, vis = np.asarray(state0.info["kp_uv0"]), np.asarray(state0.info["kp_vis0"])
    assert uv.shape == (B, N, 2)
    assert vis.mean() > 0.5, "the object must be in view of the task camera at reset"
    assert np.all((uv > 0) & (uv < env.config.image_size))


def test_metaworld_observation(task):
    env, state0 = task["env"], task["state0"]
    mw0, mw1, mw2 = task["mw"]
    assert mw0.shape == (B, 39) and np.all(np.isfinite(mw0))
    d = state0.pipeline_state
    np.testing.assert_allclose(mw0[:, 0:3], np.asarray(d.xpos[:, env.hand_body_id]), atol=1e-6)  # hand xyz
    np.testing.assert_allclose(mw0[:, 3], 1.0, atol=1e-3)  # gripper open at reset
    np.testing.assert_array_equal(mw0[:, 18:36], mw0[:, 0:18])  # previous = current at reset
    np.testing.assert_allclose(mw0[:, 36:39], np.asarray(jax.vmap(env.goal)(state0.info)), atol=1e-6)
    assert not np.allclose(mw2[:, 0:18], mw1[:, 0:18])  # the expert moved something
    # after step 2 the "previous" frame is that of the MetaWorld step before the last: between mw1 and mw2
    assert np.all(np.abs(mw2[:, 18:21] - mw1[:, 0:3]) <= np.abs(mw2[:, 0:3] - mw1[:, 0:3]) + 1e-6)


def test_project_state_convention(task):
    """``convention="project_state"``: the project's observation, then the 14 object slots and the goal (zeros when
    partially observable). One task (a second env's reset compile: CI time)."""
    if task["name"] != SUITE[0]:
        pytest.skip("checked on the suite's first task only")
    env = envs.make(task["name"], num_keypoints=N, convention="project_state", partially_observable=True)
    assert env.observation_size == task["env"].observation_size + 17
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), B))
    obs, base, mw0 = np.asarray(s.obs), np.asarray(task["state0"].obs), task["mw"][0]
    assert obs.shape == (B, env.observation_size)
    np.testing.assert_allclose(obs[:, :base.shape[1]], base, atol=1e-6)
    np.testing.assert_allclose(obs[:, base.shape[1]:-3], mw0[:, 4:18], atol=1e-6)
    np.testing.assert_array_equal(obs[:, -3:], 0.0)
    with pytest.raises(ValueError, match="project_state"):
        envs.make(task["name"], convention="state")


def test_step_contract(task):
    env, fns, state0 = task["env"], task["fns"], task["state0"]
    action = jax.random.uniform(jax.random.PRNGKey(3), (B, 4), minval=-1.0, maxval=1.0)
    s = fns["step"](state0, action)
    assert np.all(np.isfinite(np.asarray(s.obs)))
    r = np.asarray(s.reward)
    assert np.all((r >= 0) & (r <= 1))
    assert np.all(np.asarray(s.info["step"]) == 1) and np.all(np.asarray(s.done) == 0)
    hybrid = gflow.hybrid_reward(s.metrics["d_grip"], s.metrics["subgoal"], s.metrics["success"],
                                 s.metrics["reward/delta"], env.config.alpha, env.config.beta, env.config.tau)
    np.testing.assert_allclose(np.asarray(hybrid), r, atol=1e-6)
    for k in ("success", "subgoal", "success_any", "episode_success"):
        assert set(np.unique(np.asarray(s.metrics[k]))) <= {0.0, 1.0}, k
    # the mocap moved by MetaWorld's scale, action_repeat times, within the hand box
    m = env.hand_mocap
    lo, hi = np.asarray(env.config.hand_low), np.asarray(env.config.hand_high)
    want = np.asarray(state0.pipeline_state.mocap_pos[:, m])
    for _ in range(env.config.action_repeat):
        want = np.clip(want + 0.01 * np.asarray(action[:, :3]), lo, hi)
    np.testing.assert_allclose(np.asarray(s.pipeline_state.mocap_pos[:, m]), want, atol=1e-6)


def test_same_key_same_state(task):
    again = task["fns"]["reset"](jax.random.split(jax.random.PRNGKey(0), B))
    for a, b in zip(jax.tree_util.tree_leaves(task["state0"]), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_nan_marks_done(task):
    state0 = task["state0"]
    qpos = state0.pipeline_state.qpos.at[0, 0].set(jnp.nan)
    bad = state0.replace(pipeline_state=state0.pipeline_state.replace(qpos=qpos))
    s = task["fns"]["step"](bad, jnp.zeros((B, 4)))
    assert np.asarray(s.metrics["nan"])[0] == 1 and np.asarray(s.done)[0] == 1
    assert np.all(np.isfinite(np.asarray(s.obs)))


def test_expert_moves_its_keypoints_past_the_motion_filter(task):
    """The demos' moving filter (`FlowTaskConfig.motion_threshold_px`) must leave keypoints in a demo: in every
    expert episode that succeeds, some keypoint seen at reset ends at least the task's threshold from where it
    started (a lower bound on the filter's largest displacement). CoffeePush's mug moves 25-42 px in MetaWorld's
    view, so the paper's 50 px left its demos without a keypoint and eq. 4 paid R_δ = 1 to any agent."""
    fns, env = task["fns"], task["env"]
    start, end = np.asarray(fns["keypoints"](task["state0"])), np.asarray(fns["keypoints"](task["final"]))
    moved = np.linalg.norm(end[..., :2] - start[..., :2], axis=-1) * (start[..., 2] > 0.5)  # [B, N] px
    won = np.asarray(task["final"].metrics["episode_success"]) > 0.5
    threshold = env.config.motion_threshold_px
    assert np.all(moved.max(axis=1)[won] >= threshold), (moved.max(axis=1), threshold)


def test_expert_episode(task):
    state, rewards = task["final"], task["rewards"]
    won = np.asarray(state.metrics["episode_success"])  # any step (MetaWorld's protocol)
    assert won.sum() >= MIN_EXPERT_SUCCESS, won
    assert np.all(np.asarray(state.metrics["success_any"]) >= np.asarray(state.metrics["success"]))
    assert np.all(np.asarray(state.metrics["nan"]) == 0) and np.all(np.asarray(state.done) == 1)
    assert np.all((rewards >= 0) & (rewards <= 1))
    assert np.all(np.isfinite(np.asarray(state.obs)))
