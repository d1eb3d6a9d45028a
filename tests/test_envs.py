"""Contract tests of the arm tasks (envs/): registry, brax Env interface, shapes, rewards, NaN handling,
the prior bank and the scripted expert. One env and one set of jitted functions for the whole module."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402  (sets the CPU XLA flag before JAX computes anything)
from envs.prior import PriorBank  # noqa: E402
from gfrl_jax import flow as gflow  # noqa: E402

B = 8
N = 32
METRIC_KEYS = ("success", "subgoal", "d_grip", "nan", "reward/approach", "reward/subgoal", "reward/flow",
               "reward/success", "reward/total")


@pytest.fixture(scope="module")
def env():
    return envs.make("pick_place", num_keypoints=N)


@pytest.fixture(scope="module")
def fns(env):
    policy = envs.scripted_expert(env)
    return {
        "reset": jax.jit(jax.vmap(env.reset)),
        "step": jax.jit(jax.vmap(env.step)),
        "policy": jax.jit(jax.vmap(policy)),
        "keypoints": jax.jit(jax.vmap(env.keypoints)),
    }


@pytest.fixture(scope="module")
def state0(fns):
    return fns["reset"](jax.random.split(jax.random.PRNGKey(0), B))


@pytest.fixture(scope="module")
def expert_steps(env, fns, state0):
    """Full expert episodes of the B envs (Python loop over the shared jitted step): the last state, the rewards
    ``[L, B]`` and every metric ``[L + 1, B]`` (index t: after t steps)."""
    state, rewards, metrics = state0, [], [jax.device_get(state0.metrics)]
    keys = jax.random.split(jax.random.PRNGKey(1), env.episode_length)
    for t in range(env.episode_length):
        state = fns["step"](state, fns["policy"](state, jax.random.split(keys[t], B)))
        rewards.append(np.asarray(state.reward))
        metrics.append(jax.device_get(state.metrics))
    return state, np.stack(rewards), {k: np.stack([np.asarray(m[k]) for m in metrics]) for k in metrics[0]}


@pytest.fixture(scope="module")
def expert_run(expert_steps):
    """The last state, the rewards ``[L, B]`` and the subgoal flags ``[L + 1, B]`` of :func:`expert_steps`."""
    state, rewards, metrics = expert_steps
    return state, rewards, metrics["subgoal"]


# ---- registry -----------------------------------------------------------------------------------------
def test_registry_names():
    assert envs.TASKS == envs.ALL_TASKS and len(envs.ALL_TASKS) == 10
    assert envs.SUITES["im2flow2act"] + envs.SUITES["metaworld"] == envs.TASKS
    with pytest.raises(ValueError, match="pick_place"):
        envs.make("no_such_task")
    with pytest.raises(ValueError, match="single embodiment"):
        envs.embodiment_overrides("assembly", "floating")
    assert envs.embodiment_overrides("pouring", "floating") == {"embodiment": "floating"}


def test_bad_overrides_raise():
    with pytest.raises(ValueError, match="num_keypoints"):
        envs.make("pick_place", not_a_field=1)
    with pytest.raises(ValueError, match=r"\(32, 64, 128\)"):
        envs.make("pick_place", num_keypoints=50)
    with pytest.raises(ValueError, match="flow_scale"):
        envs.make("pick_place", flow_scale=-1.0)
    with pytest.raises(ValueError, match="episode_length"):
        envs.make("pick_place", episode_length=0)
    cfg = envs.default_config("pick_place")
    assert cfg.episode_length == 100 and cfg.num_keypoints == 128 and cfg.lookahead_k == 4


# ---- contract -----------------------------------------------------------------------------------------
def test_reset_contract(env, fns, state0):
    assert env.backend == "mjx" and env.action_size == 7
    assert env.observation_size == 31 + 5 * env.config.lookahead_k
    assert state0.obs.shape == (B, env.observation_size)
    assert np.all(np.isfinite(np.asarray(state0.obs)))
    info = state0.info
    t = env.episode_length + 1
    assert info["step"].dtype == jnp.int32 and np.all(np.asarray(info["step"]) == 0)
    assert info["init"].shape == (B, env.init_size)
    assert info["prior"].centroid.shape == (B, t, 2) and info["prior"].rotation.shape == (B, t)
    assert info["kp"].local.shape == (B, N, 3)
    assert info["kp_uv0"].shape == (B, N, 2) and info["kp_vis0"].shape == (B, N)
    assert info["centroid3d0"].shape == (B, 3)
    assert info["target_pos"].shape == (B, 3) and info["target_rot"].shape == (B, 3, 3)
    assert np.all(np.asarray(info["demo_index"]) == -1)
    for k in METRIC_KEYS:
        assert state0.metrics[k].shape == (B,), k
    kp = fns["keypoints"](state0)
    assert kp.shape == (B, N, 3)
    # Without noise the first-frame keypoints are the tracked ones; the mug is in view.
    np.testing.assert_allclose(np.asarray(kp[..., :2]), np.asarray(info["kp_uv0"]), atol=1e-4)
    assert np.asarray(kp[..., 2]).mean() > 0.5
    assert np.all((np.asarray(kp[..., :2]) > 0) & (np.asarray(kp[..., :2]) < 480))


def test_random_inits_within_ranges(state0):
    init = np.asarray(state0.info["init"])
    assert np.all((init[:, 0] >= 0.42) & (init[:, 0] <= 0.76) & (init[:, 1] >= -0.10) & (init[:, 1] <= 0.02))
    assert np.all((init[:, 3] >= 0.42) & (init[:, 3] <= 0.65) & (init[:, 4] >= 0.24) & (init[:, 4] <= 0.32))
    assert np.all(np.hypot(init[:, 0] - init[:, 3], init[:, 1] - init[:, 4]) >= 0.15)
    assert len(np.unique(init[:, 0])) == B  # different keys -> different inits
    mug = np.asarray(state0.pipeline_state.qpos)[:, -7:-5]
    np.testing.assert_allclose(mug, init[:, :2], atol=1e-6)


def test_same_key_same_state(fns, state0):
    again = fns["reset"](jax.random.split(jax.random.PRNGKey(0), B))
    for a, b in zip(jax.tree_util.tree_leaves(state0), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_step_contract_and_observation_layout(env, fns, state0):
    action = jax.random.uniform(jax.random.PRNGKey(3), (B, 7), minval=-1.0, maxval=1.0)
    s = fns["step"](state0, action)
    obs = np.asarray(s.obs)
    assert obs.shape == (B, env.observation_size) and np.all(np.isfinite(obs))
    r = np.asarray(s.reward)
    assert np.all((r >= 0) & (r <= 1))
    np.testing.assert_allclose(r, np.asarray(s.metrics["reward/total"]), atol=1e-6)
    assert np.all(np.asarray(s.info["step"]) == 1) and np.all(np.asarray(s.done) == 0)
    k = env.config.lookahead_k
    d = s.pipeline_state
    np.testing.assert_allclose(obs[:, 12:15], np.asarray(d.site_xpos[:, env.tcp_id]), atol=1e-6)
    np.testing.assert_allclose(obs[:, 27 + 5 * k:30 + 5 * k], np.asarray(s.info["centroid3d0"]), atol=1e-6)
    np.testing.assert_allclose(obs[:, -1], 1.0 / env.episode_length, atol=1e-7)
    # The target moved by the scaled (clipped) action displacement.
    np.testing.assert_allclose(np.asarray(s.info["target_pos"] - state0.info["target_pos"]),
                               np.asarray(action[:, :3]) * env.config.pos_scale, atol=1e-5)
    # Eq. 4 against the zero prior, recomputed from the observed δ-flow in the observation.
    tr = obs[:, 24:26] * env.config.image_size
    rot = obs[:, 26] * env.config.rot_obs_scale
    want = 1.0 - np.clip((tr**2).sum(-1) + rot**2, 0, env.config.flow_scale) / env.config.flow_scale
    np.testing.assert_allclose(np.asarray(s.metrics["reward/delta"]), want, atol=1e-4)
    # Eq. 5 from the logged terms.
    hybrid = gflow.hybrid_reward(s.metrics["d_grip"], s.metrics["subgoal"], s.metrics["success"],
                                 s.metrics["reward/delta"])
    np.testing.assert_allclose(np.asarray(hybrid), r, atol=1e-6)


def test_nan_marks_done_and_stays_finite(fns, state0):
    qpos = state0.pipeline_state.qpos.at[0, 0].set(jnp.nan)
    bad = state0.replace(pipeline_state=state0.pipeline_state.replace(qpos=qpos))
    s = fns["step"](bad, jnp.zeros((B, 7)))
    nan = np.asarray(s.metrics["nan"])
    assert nan[0] == 1 and np.all(nan[1:] == 0)
    assert np.asarray(s.done)[0] == 1 and np.all(np.asarray(s.done)[1:] == 0)
    assert np.asarray(s.info["truncation"])[0] == 0 and np.asarray(s.reward)[0] == 0
    assert np.all(np.isfinite(np.asarray(s.obs)))
    assert np.all(np.isfinite(np.asarray(s.pipeline_state.qpos)))


# ---- the scripted expert ------------------------------------------------------------------------------
def test_expert_solves_pick_place(env, expert_run):
    state, rewards, _ = expert_run
    success = np.asarray(state.metrics["success"])
    assert success.sum() >= 7, success
    assert np.all(np.asarray(state.done) == 1) and np.all(np.asarray(state.info["truncation"]) == 1)
    assert np.all(np.asarray(state.metrics["nan"]) == 0)
    assert np.all((rewards >= 0) & (rewards <= 1))
    # The grasp subgoal was passed through: the reward rose above the approach-only bound α.
    assert np.all(rewards.max(0) > env.config.alpha)
    assert np.all(np.isfinite(np.asarray(state.obs)))
    # every success was picked first: the grasp subgoal latched in the episode (require_pick)
    assert np.all(np.asarray(state.info["subgoal_any"])[success > 0.5] == 1)


def test_pick_place_success_needs_a_pick(env, state0):
    """A mug resting on the plate counts only if the grasp subgoal held earlier in the episode (require_pick);
    SPEC's placement test alone (require_pick=False) accepts a mug slid there."""
    d0 = jax.tree_util.tree_map(lambda x: x[0], state0.pipeline_state)
    init = jnp.array([0.50, 0.28, 0.3, 0.50, 0.28], jnp.float32)  # mug centre on the plate centre
    d = mjx.kinematics(env.mjx_model, env.place(d0, init))
    never, picked = {"subgoal_any": jnp.float32(0.0)}, {"subgoal_any": jnp.float32(1.0)}
    s_never, sub, _ = env.task_metrics(d, never)
    s_picked, _, _ = env.task_metrics(d, picked)
    assert float(sub) == 0.0 and float(s_never) == 0.0 and float(s_picked) == 1.0
    spec_only = envs.make("pick_place", num_keypoints=N, require_pick=False)
    assert float(spec_only.task_metrics(d, never)[0]) == 1.0
    far = mjx.kinematics(env.mjx_model, env.place(d0, init.at[0].set(0.70).at[1].set(-0.05)))
    assert float(env.task_metrics(far, picked)[0]) == 0.0  # picked but not on the plate


# ---- the prior bank and reset_to ----------------------------------------------------------------------
def test_bank_reset_carries_demo(env, state0):
    t = env.episode_length + 1
    rng = np.random.default_rng(0)
    d = 3
    prior = gflow.DeltaFlow(centroid=jnp.asarray(rng.normal(size=(d, t, 2)), jnp.float32),
                            translation=jnp.asarray(rng.normal(size=(d, t, 2)), jnp.float32),
                            rotation=jnp.asarray(rng.normal(size=(d, t)), jnp.float32))
    bank = PriorBank(init=jnp.asarray(state0.info["init"][:d]), prior=prior,
                     subgoal_t=jnp.asarray([5, -1, 40], jnp.int32))
    benv = env.with_bank(bank)
    assert env.bank is None and benv.bank is bank
    s = jax.jit(jax.vmap(benv.reset))(jax.random.split(jax.random.PRNGKey(5), 4))
    idx = np.asarray(s.info["demo_index"])
    assert np.all((idx >= 0) & (idx < d))
    np.testing.assert_allclose(np.asarray(s.info["init"]), np.asarray(bank.init)[idx])
    np.testing.assert_allclose(np.asarray(s.info["prior"].rotation), np.asarray(prior.rotation)[idx])
    # "subgoal" time alignment's anchor: the demo's recorded first subgoal frame, else its prior's motion onset
    onset = np.asarray(gflow.motion_onset(prior.vector(), env.config.onset_px, env.config.onset_channels))
    want = np.where(np.array([5, -1, 40])[idx] >= 0, np.array([5, -1, 40])[idx], onset[idx])
    np.testing.assert_array_equal(np.asarray(s.info["prior_anchor"]), want)
    # The look-ahead prior in the observation is frames 1..k of the demo's prior.
    k = env.config.lookahead_k
    np.testing.assert_allclose(np.asarray(s.obs[:, 27:27 + 2 * k]).reshape(4, k, 2),
                               np.asarray(prior.centroid)[idx, 1:k + 1] / env.config.image_size, atol=1e-6)
    with pytest.raises(ValueError, match="frames"):
        env.with_bank(PriorBank(init=bank.init, prior=jax.tree_util.tree_map(lambda x: x[:, :5], prior)))


def test_brax_training_wrapper(env):
    from brax.envs.wrappers import training

    wrapped = training.wrap(env, episode_length=env.episode_length, action_repeat=1)
    s = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(7), 2))
    s = jax.jit(wrapped.step)(s, jnp.zeros((2, env.action_size)))
    assert s.obs.shape == (2, env.observation_size)
    assert np.all(np.isfinite(np.asarray(s.obs)))
    assert np.all(np.asarray(s.info["steps"]) == 1)


def test_trainer_reward_matches_env_reward(env, expert_run, expert_steps):
    """The trainer recomputes eq. 5 from the env's signals (so C, α, β, τ can be swept); at the env's own
    hyperparameters it must equal the env's reward, and flow_err2 must reproduce eq. 4's R_δ."""
    from gfrl_jax.config import TrainConfig
    from gfrl_jax.train import HParams, task_reward, task_reward_terms

    state, _, _ = expert_run
    c = env.config
    hp = HParams.from_config(TrainConfig(), flow_scale=c.flow_scale, alpha=c.alpha, beta=c.beta, tau=c.tau)
    np.testing.assert_allclose(np.asarray(task_reward(state.metrics, hp)), np.asarray(state.reward), atol=1e-6)
    # the terms the trainer logs, over the whole episode ([L, B]): the env's own at the env's hyperparameters,
    # the member's at another β (a PSR member of a --together run, whose env carries the sweep's base β)
    _, rewards, steps = expert_steps
    steps = {k: v[1:] for k, v in steps.items()}
    terms = task_reward_terms(steps, hp)
    for k in ("reward/approach", "reward/subgoal", "reward/flow", "reward/success", "reward/total", "reward/delta"):
        np.testing.assert_allclose(np.asarray(terms[k]), steps[k], atol=1e-6, err_msg=k)
    carry = steps["subgoal"] * (1 - steps["success"])
    assert carry.sum() > 0 and steps["reward/flow"][carry > 0].max() > 0.1
    psr = task_reward_terms(steps, hp.replace(beta=jax.numpy.float32(0.0)))
    np.testing.assert_array_equal(np.asarray(psr["reward/flow"]), 0.0)
    np.testing.assert_allclose(np.asarray(psr["reward/total"]), rewards - steps["reward/flow"], atol=1e-6)
    r_delta = 1.0 - np.clip(np.asarray(state.metrics["flow_err2"]) / c.flow_scale, 0.0, 1.0)
    np.testing.assert_allclose(r_delta, np.asarray(state.metrics["reward/delta"]), atol=1e-6)
    # C's per-episode factor (flow_scale_ref_px, off here: 1); the trainer's C is the member's × it
    np.testing.assert_array_equal(np.asarray(state.metrics["flow/scale_factor"]), 1.0)
    half = task_reward_terms({**state.metrics, "flow/scale_factor": jnp.full_like(state.reward, 0.5)}, hp)
    want_h = 1.0 - np.clip(np.asarray(state.metrics["flow_err2"]) / (0.5 * c.flow_scale), 0.0, 1.0)
    np.testing.assert_allclose(np.asarray(half["reward/delta"]), want_h * np.asarray(state.metrics["flow_gate"]),
                               atol=1e-6)
    # a different C changes the flow term only where the subgoal holds without success
    hp2 = hp.replace(flow_scale=jax.numpy.float32(c.flow_scale / 10))
    m = np.asarray(state.metrics["subgoal"]) * (1 - np.asarray(state.metrics["success"]))
    same = np.isclose(np.asarray(task_reward(state.metrics, hp2)), np.asarray(state.reward))
    assert np.all(same[m == 0])
    # λ of eq. 4's rotation channel: flow_err2 is the channels' sum at the env's λ = 1; a member's λ reweights it
    met = {k: np.asarray(v) for k, v in state.metrics.items()}
    np.testing.assert_allclose(met["flow_err2"], met["flow_err2_tr"] + met["flow_err2_rot"], rtol=1e-5, atol=1e-3)
    hp3 = hp.replace(rot_weight=jax.numpy.float32(0.01))
    r3 = 1.0 - np.clip((met["flow_err2_tr"] + 0.01 * met["flow_err2_rot"]) / c.flow_scale, 0.0, 1.0)
    want = np.where(met["success"] > 0.5, 1.0, np.where(
        met["subgoal"] > 0.5, c.alpha + c.beta * r3, c.alpha * (1.0 - np.tanh(c.tau * met["d_grip"]))))
    np.testing.assert_allclose(np.asarray(task_reward(state.metrics, hp3)), want, rtol=1e-5, atol=1e-6)
    # the flow gate (`flow_gate="lift"` tasks; 1 in this env): where it is 0 the subgoal pays α alone
    assert np.all(met["flow_gate"] == 1.0)
    gate = (np.arange(met["flow_gate"].size).reshape(met["flow_gate"].shape) % 2).astype(np.float32)
    want_g = np.where(met["success"] > 0.5, 1.0, np.where(
        met["subgoal"] > 0.5, c.alpha + c.beta * gate * r3, c.alpha * (1.0 - np.tanh(c.tau * met["d_grip"]))))
    np.testing.assert_allclose(np.asarray(task_reward({**state.metrics, "flow_gate": jnp.asarray(gate)}, hp3)),
                               want_g, rtol=1e-5, atol=1e-6)
    # a soft gate (gate_floor): where the gate is shut the flow term keeps that share of R_δ; 1 undoes the gate
    for floor in (0.3, 1.0):
        want_f = np.where(met["success"] > 0.5, 1.0, np.where(
            met["subgoal"] > 0.5, c.alpha + c.beta * (gate + (1.0 - gate) * floor) * r3,
            c.alpha * (1.0 - np.tanh(c.tau * met["d_grip"]))))
        got = task_reward({**state.metrics, "flow_gate": jnp.asarray(gate)}, hp3.replace(gate_floor=jnp.float32(floor)))
        np.testing.assert_allclose(np.asarray(got), want_f, rtol=1e-5, atol=1e-6)
    # the held share (subgoal_share): while the subgoal holds β pays s + (1 − s) × the gated R_δ
    share = 0.2
    want_s = np.where(met["success"] > 0.5, 1.0, np.where(
        met["subgoal"] > 0.5, c.alpha + c.beta * (share + (1.0 - share) * gate * r3),
        c.alpha * (1.0 - np.tanh(c.tau * met["d_grip"]))))
    got = task_reward({**state.metrics, "flow_gate": jnp.asarray(gate)}, hp3.replace(subgoal_share=jnp.float32(share)))
    np.testing.assert_allclose(np.asarray(got), want_s, rtol=1e-5, atol=1e-6)


def test_rotation_weight_reweights_eq4_in_the_env(expert_run):
    """The env's own λ (``rot_weight``): eq. 4's numerator is Δtr² + λ Δrot² against the aligned prior frame, the
    channels are logged unweighted, and R_δ follows (eagerly on one expert end state, no second compile)."""
    state, _, _ = expert_run
    one = jax.tree_util.tree_map(lambda x: x[0], state)
    horizon = one.info["prior"].rotation.shape[-1]
    prior = gflow.DeltaFlow(centroid=jnp.zeros((horizon, 2)), translation=jnp.zeros((horizon, 2)),
                            rotation=jnp.full((horizon,), 40.0))
    observed = gflow.DeltaFlow(centroid=jnp.zeros(2), translation=jnp.asarray([3.0, 4.0]), rotation=jnp.asarray(0.0))
    info = {**one.info, "prior": prior}
    for lam in (1.0, 0.01, 0.0):
        wenv = envs.make("pick_place", num_keypoints=N, rot_weight=lam, flow_scale=2500.0)
        _, m = wenv._reward(one.pipeline_state, info, observed, one.info["kp_vis0"], jnp.int32(50))
        np.testing.assert_allclose(float(m["flow_err2_tr"]), 25.0, rtol=1e-6)
        np.testing.assert_allclose(float(m["flow_err2_rot"]), 1600.0, rtol=1e-6)
        np.testing.assert_allclose(float(m["flow_err2"]), 25.0 + lam * 1600.0, rtol=1e-6)
        np.testing.assert_allclose(float(m["reward/delta"]), 1.0 - min((25.0 + lam * 1600.0) / 2500.0, 1.0),
                                   rtol=1e-6)
    with pytest.raises(ValueError, match="rot_weight must be >= 0"):
        envs.make("pick_place", num_keypoints=N, rot_weight=-1.0)


def test_env_reward_with_gate_floor_and_held_share(env, expert_run):
    """The env's own reward under the flow term's two knobs (ours), eagerly on one expert end state: the flow gate
    shut (``flow_gate="lift"`` with the mug at rest), `gate_floor` g and `subgoal_share` s give α + β (s + (1 − s)
    g R_δ) where the subgoal holds, the same as the trainer's recomputed reward; `reward/delta` logs g R_δ."""
    from gfrl_jax.config import TrainConfig
    from gfrl_jax.train import HParams, task_reward

    state, _, _ = expert_run
    one = jax.tree_util.tree_map(lambda x: x[0], state)
    d = one.pipeline_state
    qpos = np.asarray(d.qpos).copy()
    qpos[-7:] = [0.6, -0.05, 0.045, 1.0, 0.0, 0.0, 0.0]  # the mug resting on the table: the lift gate is shut
    d_f = mjx.kinematics(env.mjx_model, d.replace(qpos=jnp.asarray(qpos, d.qpos.dtype)))  # one scene for all
    horizon = one.info["prior"].rotation.shape[-1]
    prior = gflow.DeltaFlow(centroid=jnp.zeros((horizon, 2)), translation=jnp.zeros((horizon, 2)),
                            rotation=jnp.zeros((horizon,)))
    observed = gflow.DeltaFlow(centroid=jnp.zeros(2), translation=jnp.asarray([30.0, 40.0]), rotation=jnp.asarray(0.0))
    info = {**one.info, "prior": prior}
    r_delta = 1.0 - 2500.0 / 10000.0  # a 50 px δ-flow error at C = 10 000
    for floor, share in ((0.0, 0.0), (0.2, 0.0), (0.0, 0.25), (0.2, 0.25)):
        wenv = envs.make("pick_place", num_keypoints=N, flow_scale=10000.0, subgoal="lift", flow_gate="lift",
                         gate_floor=floor, subgoal_share=share)
        r, m = wenv._reward(d_f, info, observed, one.info["kp_vis0"], jnp.int32(50))
        assert float(m["flow_gate"]) == 0.0
        np.testing.assert_allclose(float(m["reward/delta"]), floor * r_delta, rtol=1e-6, atol=1e-7)
        c = wenv.config
        for sub in (0.0, 1.0):  # the env's reward at its own subgoal flag, and eq. 5's held branch by hand
            met = {**m, "subgoal": jnp.float32(sub), "success": jnp.float32(0.0)}
            hp = HParams.from_config(TrainConfig(), flow_scale=10000.0, rot_weight=c.rot_weight, alpha=c.alpha,
                                     beta=c.beta, tau=c.tau, gate_floor=floor, subgoal_share=share)
            want = (c.alpha + c.beta * (share + (1 - share) * floor * r_delta) if sub else
                    c.alpha * (1 - np.tanh(c.tau * float(m["d_grip"]))))
            np.testing.assert_allclose(float(task_reward(met, hp)), want, rtol=1e-5, atol=1e-6)
        assert float(m["subgoal"]) == 0.0 and float(m["success"]) == 0.0  # the mug at rest, open fingers
        np.testing.assert_allclose(float(r), c.alpha * (1 - np.tanh(c.tau * float(m["d_grip"]))), rtol=1e-5, atol=1e-6)
        # the env's own held branch: the same state with its subgoal made to hold (a grasp on the table)
        held_metrics = wenv.task_metrics(d_f, info)
        wenv.task_metrics = lambda dd, ii, hm=held_metrics: (hm[0], jnp.float32(1.0), hm[2])
        r_held, _ = wenv._reward(d_f, info, observed, one.info["kp_vis0"], jnp.int32(50))
        np.testing.assert_allclose(float(r_held), c.alpha + c.beta * (share + (1 - share) * floor * r_delta),
                                   rtol=1e-5, atol=1e-6)


def test_expert_records_its_first_subgoal_step(expert_run):
    state, _, subgoals = expert_run
    held = subgoals > 0.5
    want = np.where(held.any(axis=0), held.argmax(axis=0), -1)
    np.testing.assert_array_equal(np.asarray(state.info["subgoal_t"]), want)
    assert np.all(want > 0)  # the expert grasps in every episode, after the approach


def test_subgoal_time_alignment_pairs_the_grasp_with_the_anchor(env, expert_run):
    """Eq. 4's prior frame at step t: t with "episode" alignment; anchor + t − t_s after the first subgoal step
    t_s, min(t, anchor) before it, with "subgoal" alignment (checked against the NumPy rule through the env's own
    reward, eagerly on one expert end state, without compiling a second env)."""
    state, _, _ = expert_run
    senv = envs.make("pick_place", num_keypoints=N, time_alignment="subgoal")
    one = jax.tree_util.tree_map(lambda x: x[0], state)
    horizon = env.episode_length + 1
    ramp = np.arange(horizon, dtype=np.float32)
    prior = gflow.DeltaFlow(centroid=jnp.zeros((horizon, 2)), translation=jnp.asarray(np.stack([ramp, -ramp], -1)),
                            rotation=jnp.asarray(3.0 * ramp))
    observed = gflow.DeltaFlow(centroid=jnp.zeros(2), translation=jnp.asarray([4.0, -2.0]), rotation=jnp.asarray(9.0))
    t = jnp.int32(80)
    vis = one.info["kp_vis0"]  # this step's visibility: unused by a stored (bank) prior

    def err2(frame):
        return float(np.sum((np.array([4.0, -2.0, 9.0]) - np.array([frame, -frame, 3.0 * frame])) ** 2))

    for t_s, anchor in ((75, 10), (40, 10), (-1, 30), (20, 90)):
        info = {**one.info, "prior": prior, "subgoal_t": jnp.int32(t_s), "prior_anchor": jnp.int32(anchor)}
        _, m = senv._reward(one.pipeline_state, info, observed, vis, t)
        first = t_s if t_s >= 0 else (80 if float(m["subgoal"]) > 0.5 else -1)
        frame = min(anchor + 80 - first, horizon - 1) if first >= 0 else min(80, anchor)
        np.testing.assert_allclose(float(m["flow_err2"]), err2(frame), rtol=1e-5)
        _, m_ep = env._reward(one.pipeline_state, info, observed, vis, t)
        np.testing.assert_allclose(float(m_ep["flow_err2"]), err2(80), rtol=1e-5)
    # "progress": the best of lo … lo + W, lo = max(pointer, anchor + t − t_s) (before the first subgoal: as
    # "subgoal"); the observed vector fits frame 3 best
    penv = envs.make("pick_place", num_keypoints=N, time_alignment="progress", progress_window=4)
    for t_s, anchor, pointer, want in ((40, 10, 0, 50), (40, 10, 60, 60), (79, 0, 0, 3), (77, 0, 1, 3),
                                       (-1, 30, 5, 30)):
        info = {**one.info, "prior": prior, "subgoal_t": jnp.int32(t_s), "prior_anchor": jnp.int32(anchor),
                "prior_t": jnp.int32(pointer)}
        _, m = penv._reward(one.pipeline_state, info, observed, vis, t)
        if t_s < 0 and float(m["subgoal"]) > 0.5:  # the end state holds the subgoal: t is its first step
            want = min(range(max(pointer, anchor), max(pointer, anchor) + 5), key=err2)
        assert int(m["flow/frame"]) == want
        np.testing.assert_allclose(float(m["flow_err2"]), err2(want), rtol=1e-5)
    with pytest.raises(ValueError, match="time_alignment must be one of episode, subgoal, progress"):
        envs.make("pick_place", num_keypoints=N, time_alignment="demo")
    with pytest.raises(ValueError, match="progress_window"):
        envs.make("pick_place", num_keypoints=N, time_alignment="progress", progress_window=0)


def test_carry_diagnostic_follows_the_flow_term(env, expert_steps):
    """``flow/carry`` marks the steps where eq. 5's flow term acts (subgoal held, no success yet). On them the
    error at the aligned frame is √flow_err2 (a stored prior is read as stored), the best frame's is no larger,
    and with this env's zero prior (all frames alike) the first frame is the best: offset −min(t, T − 1)."""
    _, _, m = expert_steps
    carry = ((m["subgoal"] > 0.5) & (m["success"] < 0.5)).astype(np.float32)
    np.testing.assert_array_equal(m["flow/carry"], carry)
    assert 0.1 < carry.mean() < 0.9  # the expert carries the mug for part of each episode
    np.testing.assert_allclose(m["flow/carry_err_aligned"], np.sqrt(m["flow_err2"]) * carry, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(m["flow/carry_err_best"], m["flow/carry_err_aligned"], rtol=1e-5, atol=1e-4)
    t = np.arange(env.episode_length + 1)[:, None]
    np.testing.assert_array_equal(m["flow/carry_offset"], -np.minimum(t, env.episode_length) * carry)
    # the channel split of eq. 4's error: translation (px) and rotation (px²) make up flow_err2 between them
    np.testing.assert_allclose(m["flow/carry_err_tr"] ** 2 + m["flow/carry_err_rot"] ** 2, m["flow_err2"] * carry,
                               rtol=1e-4, atol=1e-2)
    assert float(np.max(m["flow/carry_err_tr"])) > 0 and float(np.max(m["flow/carry_err_rot"])) > 0
    r_delta = 1.0 - np.clip(m["flow_err2"] / env.config.flow_scale, 0.0, 1.0)  # eq. 4, NumPy
    np.testing.assert_allclose(m["flow/carry_r_delta"], r_delta * carry, rtol=1e-5, atol=1e-6)
