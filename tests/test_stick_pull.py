"""StickPull specifics (the shared contract is tests/test_metaworld.py): the randomisation against MetaWorld's boxes,
the success test on hand-made states against a NumPy reference written from MetaWorld's definition
(``evaluate_state`` / ``_stick_is_inserted``), the observation slots and goal (the reset insertion site at
MetaWorld's measured (0.2, 0.6, 0.132) among them), the reset placement and the slide limits, and stick and
thermos in view of the task camera at the extreme inits and thermos positions. One env, one compiled
``mjx.forward`` over a batch of hand-made states (no ``step`` compile)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import itertools  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402
from envs.metaworld import stick_pull as sp  # noqa: E402
from gfrl_jax import keypoints as gkp  # noqa: E402
from gfrl_jax.camera import project  # noqa: E402

# Hand-made states: thermos slide offsets, stick centre relative to the insertion site, stick yaw, goal xy.
SLIDES = ((0.0, 0.09), (0.2, -0.05), (0.15, -0.1), (-0.2, 0.2))
STICK_REL = ((-0.06, -0.01, 0.0), (-0.045, -0.01, 0.0), (0.0, -0.02, 0.0), (0.0, -0.05, 0.0), (0.0, -0.01, 0.065),
             (-0.3, 0.0, -0.112))
YAWS = (0.0, 0.3)
GOALS = ((0.4, 0.5), (0.45, 0.45), (0.35, 0.55))


def yaw_quat(yaw: float) -> np.ndarray:
    """(w, x, y, z) of a rotation by ``yaw`` about z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def reference(slides, stick_rel, yaw, goal) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """NumPy, from MetaWorld's definitions: insertion site, stick centre, stick end and ``success``."""
    ins = np.array([0.2 + slides[0], 0.6 + slides[1] - 0.09, 0.132])
    stick = ins + np.asarray(stick_rel)
    end = stick + 0.05 * np.array([np.cos(yaw), np.sin(yaw), 0.0])
    target = np.array([goal[0], goal[1], 0.02])
    inserted = end[0] >= ins[0] and abs(end[1] - ins[1]) <= 0.04 and abs(end[2] - ins[2]) <= 0.06
    return ins, stick, end, bool(np.linalg.norm(ins - target) <= 0.12 and inserted)


@pytest.fixture(scope="module")
def probe():
    env = envs.make("stick_pull", num_keypoints=32)
    cases = list(itertools.product(SLIDES, STICK_REL, YAWS, GOALS))
    # view cases: the stick at the corners of its range (at rest), the thermos at its reset and travel extremes
    for sx, sy in itertools.product((sp.STICK_LOW[0], sp.STICK_HIGH[0]), (sp.STICK_LOW[1], sp.STICK_HIGH[1])):
        for slides in ((0.0, 0.09), (0.2, -0.15), (0.2, 0.0), (0.1, -0.15)):
            cases.append((slides, (sx, sy), None, (0.4, 0.5)))
    init, qs = [], []
    for slides, rel, yaw, goal in cases:
        if yaw is None:  # a view case: the stick at rest where MetaWorld puts it
            stick, quat = np.array([rel[0], rel[1], 0.02]), yaw_quat(0.0)
        else:
            _, stick, _, _ = reference(slides, rel, yaw, goal)
            quat = yaw_quat(yaw)
        init.append([stick[0], stick[1], 0.0005, goal[0], goal[1], 0.02])
        qs.append(np.concatenate([stick, quat, slides]))
    init, qs = jnp.asarray(np.array(init), jnp.float32), jnp.asarray(np.array(qs), jnp.float32)

    @jax.jit
    @jax.vmap
    def look(init, q):
        d = env.place(env._data0, init)
        qpos = d.qpos.at[env._stick_qadr:env._stick_qadr + 7].set(q[:7]).at[env._slide_qadr].set(q[7:9])
        d = mjx.forward(env.mjx_model, d.replace(qpos=qpos))
        info = {"init": init}
        success, subgoal, d_grip = env.task_metrics(d, info)
        corners = []
        for g in env._geom_ids:
            size = jnp.asarray(env.mj_model.geom_aabb[g][3:])
            centre = jnp.asarray(env.mj_model.geom_aabb[g][:3])
            local = centre + jnp.asarray(list(itertools.product((-1.0, 1.0), repeat=3))) * size
            corners.append(d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T)
        uv, depth = project(env.mjx_model, d, env.camera_id, jnp.concatenate(corners), 480, 480)
        return {"success": success, "subgoal": subgoal, "d_grip": d_grip, "slots": env.object_slots(d, info),
                "goal": env.goal(info), "ins": env.insertion_pos(d), "end": env.stick_end(d), "uv": uv,
                "depth": depth}

    return {"env": env, "cases": cases, "out": jax.tree_util.tree_map(np.asarray, look(init, qs))}


def test_sample_init_is_metaworlds_boxes():
    env = envs.make("stick_pull", num_keypoints=32)
    x = np.asarray(jax.vmap(env.sample_init)(jax.random.split(jax.random.PRNGKey(0), 4000)))
    lo = np.asarray((*sp.STICK_LOW, *sp.GOAL_LOW))
    hi = np.asarray((*sp.STICK_HIGH, *sp.GOAL_HIGH))
    assert x.shape == (4000, 6) and np.all(x >= lo - 1e-6) and np.all(x <= hi + 1e-6)
    for k in range(6):
        span = hi[k] - lo[k]
        assert x[:, k].min() < lo[k] + 0.02 * span and x[:, k].max() > hi[k] - 0.02 * span
    # MetaWorld redraws while ‖stick_xy − goal_xy‖ < 0.1: never needed
    assert np.linalg.norm(x[:, 0:2] - x[:, 3:5], axis=1).min() >= 0.35 - 1e-6


def test_reset_layout_and_limits():
    env = envs.make("stick_pull", num_keypoints=32)
    init = jnp.asarray([-0.03, 0.61, 0.0004, 0.41, 0.47, 0.0200], jnp.float32)
    d = jax.jit(env.place)(env._data0, init)
    qpos = np.asarray(d.qpos)
    # the stick flat at (x, y, 0.02), the thermos slides at MetaWorld's reset (0, 0.09)
    np.testing.assert_allclose(qpos[env._stick_qadr:env._stick_qadr + 7], (-0.03, 0.61, 0.02, 1, 0, 0, 0), atol=1e-6)
    np.testing.assert_allclose(qpos[env._slide_qadr], sp.THERMOS_RESET, atol=1e-7)
    np.testing.assert_allclose(np.asarray(env.goal({"init": init})), (0.41, 0.47, 0.02), atol=1e-6)
    m = env.mj_model
    for j in ("obj_slidex", "obj_slidey"):  # MetaWorld's limited ±0.2 slides
        assert m.jnt_limited[m.joint(j).id] and np.allclose(m.jnt_range[m.joint(j).id], (-0.2, 0.2))
    assert np.isclose(m.body(sp.THERMOS_BODY).mass[0], sp.THERMOS_MASS)
    assert np.isclose(m.body(sp.STICK_BODY).mass[0], sp.STICK_MASS)


def test_success_matches_reference(probe):
    out, cases = probe["out"], probe["cases"]
    n = len(SLIDES) * len(STICK_REL) * len(YAWS) * len(GOALS)
    want = []
    for i, (slides, rel, yaw, goal) in enumerate(cases[:n]):
        ins, stick, end, ok = reference(slides, rel, yaw, goal)
        np.testing.assert_allclose(out["ins"][i], ins, atol=1e-5)
        np.testing.assert_allclose(out["end"][i], end, atol=1e-5)
        want.append(ok)
    want = np.array(want)
    np.testing.assert_array_equal(out["success"][:n] > 0.5, want)
    assert 0 < want.sum() < n


def test_slots_and_goal(probe):
    out, cases = probe["out"], probe["cases"]
    for i, (slides, rel, yaw, goal) in enumerate(cases):
        slots = out["slots"][i]
        np.testing.assert_allclose(out["goal"][i], (goal[0], goal[1], 0.02), atol=1e-6)
        w, x, y, z = yaw_quat(0.0 if yaw is None else yaw)
        np.testing.assert_allclose(slots[3:7], (x, y, z, w), atol=1e-5)  # scipy order
        np.testing.assert_allclose(slots[7:10], out["ins"][i], atol=1e-6)
        np.testing.assert_array_equal(slots[10:], 0.0)
        if yaw is not None:
            np.testing.assert_allclose(slots[0:3], reference(slides, rel, yaw, goal)[1], atol=1e-5)
    assert np.all(out["subgoal"] == 0)  # nothing is held in these states


def test_objects_in_view(probe):
    assert probe["env"].config.camera == "corner3"
    n = len(SLIDES) * len(STICK_REL) * len(YAWS) * len(GOALS)
    uv, depth = probe["out"]["uv"][n:], probe["out"]["depth"][n:]
    assert np.all(depth > 0)
    assert np.all((uv > 0) & (uv < 480)), (uv.min(), uv.max())


def test_tracked_objects_choose_the_keypoints_geoms():
    """``tracked`` picks the geoms keypoints are chosen on: the stick alone, or the stick, thermos body and loop
    (the default); every keypoint then rides one of the chosen bodies."""
    with pytest.raises(ValueError, match="tracked must be one of"):
        envs.config("stick_pull", tracked="thermos")
    default = envs.make("stick_pull", num_keypoints=32)
    stick = envs.make("stick_pull", num_keypoints=32, tracked="stick")
    m = stick.mj_model
    assert stick._geom_ids == (m.geom(sp.STICK_GEOM).id,)
    assert stick.object_body_ids == (m.body(sp.STICK_BODY).id,)
    assert default._geom_ids == tuple(m.geom(g).id for g in sp.TRACKED["stick_thermos"])
    assert default.object_body_ids == (m.body(sp.STICK_BODY).id, m.body(sp.THERMOS_BODY).id)
    init = jnp.asarray([-0.03, 0.61, 0.0004, 0.41, 0.47, 0.0200], jnp.float32)
    bodies = {}
    for name, env in (("stick", stick), ("stick_thermos", default)):
        @jax.jit
        def choose(init, env=env):  # kinematics is all the keypoint rays need (and compiles in a second)
            d = mjx.kinematics(env.mjx_model, env.place(env._data0, init))
            return gkp.select_keypoints(env.mjx_model, d, env.camera_id, env._geom_ids, jax.random.PRNGKey(0), 32, 16)

        kp = choose(init)
        assert np.all(np.asarray(kp.valid)), name
        bodies[name] = set(np.asarray(kp.body).tolist())
    assert bodies["stick"] == {m.body(sp.STICK_BODY).id}
    assert bodies["stick_thermos"] == {m.body(sp.STICK_BODY).id, m.body(sp.THERMOS_BODY).id}


def test_flow_objects_each_sums_each_objects_error():
    """``flow_objects="each"``: after a step that moves the stick and the thermos, the env's eq. 4 error is the
    sum over the two objects of each one's δ-flow error against its own prior (eqs. 1–2 in NumPy from the
    tracked keypoints), and R_δ is eq. 4 of that sum, with C scaled by ``flow_scale_ref_px``: the all-point prior
    moves 300 px, so at a reference of 150 px C is 4 × ``flow_scale``."""
    from envs.prior import PriorBank
    from gfrl_jax.flow import DeltaFlow

    env = envs.make("stick_pull", num_keypoints=32, flow_objects="each", check_visibility=False, rot_weight=0.5,
                    flow_scale_ref_px=150.0)
    t_len = env.episode_length + 1
    rng = np.random.default_rng(0)
    obj_prior = DeltaFlow(centroid=jnp.zeros((1, 2, t_len, 2)),
                          translation=jnp.asarray(rng.normal(size=(1, 2, t_len, 2)) * 20, jnp.float32),
                          rotation=jnp.asarray(rng.normal(size=(1, 2, t_len)) * 50, jnp.float32))
    ramp = jnp.stack([3.0 * jnp.arange(t_len), jnp.zeros(t_len)], -1)[None]  # 0 … 300 px along u
    prior = DeltaFlow(centroid=jnp.zeros((1, t_len, 2)), translation=ramp, rotation=jnp.zeros((1, t_len)))
    init = jnp.asarray([[-0.03, 0.61, 0.0004, 0.41, 0.47, 0.0200]], jnp.float32)
    bank = PriorBank(init=init, prior=prior, object_prior=obj_prior)
    env = env.with_bank(bank)

    @jax.jit
    def run(key):
        s = env.reset(key)
        d = s.pipeline_state  # the stick lifted and shifted, the thermos slid: both objects move in the image
        qpos = d.qpos.at[env._stick_qadr:env._stick_qadr + 3].add(jnp.asarray([0.05, -0.03, 0.08]))
        qpos = qpos.at[env._slide_qadr].set(jnp.asarray([0.1, -0.05]))
        s = env.step(s.replace(pipeline_state=d.replace(qpos=qpos)), jnp.zeros(4))
        return s.info, s.metrics, env.keypoints(s)

    info, metrics, kp = jax.tree_util.tree_map(np.asarray, run(jax.random.PRNGKey(0)))
    groups = np.asarray(env.object_body_index(jnp.asarray(info["kp"].body)))
    assert set(groups.tolist()) == {0, 1}  # keypoints on the stick and on the thermos
    frame = int(metrics["flow/frame"])
    uv0, vis0, uv, vis = info["kp_uv0"], info["kp_vis0"], kp[:, :2], kp[:, 2] > 0.5
    tr2 = rot2 = 0.0
    for g in (0, 1):
        w = vis0 & vis & (groups == g)
        c, c0 = uv[w].mean(0), uv0[w].mean(0)
        a, b = uv[w] - c, uv0[w] - c0
        rot = np.mean(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        want = np.asarray(obj_prior.vector()[0, g, frame])
        tr2 += np.sum((c - c0 - want[:2]) ** 2)
        rot2 += (rot - want[2]) ** 2
    assert tr2 > 100  # the move is seen
    np.testing.assert_allclose(metrics["flow_err2_tr"], tr2, rtol=1e-3)
    np.testing.assert_allclose(metrics["flow_err2_rot"], rot2, rtol=1e-3, atol=1e-2)
    np.testing.assert_allclose(metrics["flow_err2"], tr2 + 0.5 * rot2, rtol=1e-3)
    np.testing.assert_allclose(metrics["flow/scale_factor"], (300.0 / 150.0) ** 2, rtol=1e-6)
    c_eff = 4.0 * env.config.flow_scale
    np.testing.assert_allclose(metrics["reward/delta"],
                               metrics["flow_gate"] * max(0.0, 1 - (tr2 + 0.5 * rot2) / c_eff), atol=1e-4)
