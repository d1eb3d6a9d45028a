"""CoffeePush-specific checks (the shared contract is tests/test_metaworld.py): MetaWorld's randomisation and its
resampling rule against a NumPy rejection sampler, the placement of the mug and the machine, the observation slots
and goal, scipy's quaternion convention, the success test and the pad-contact subgoal on hand-made states against
NumPy / MuJoCo references, and the mug in view of the task camera at the extremes of the range. Host MuJoCo and
small jitted functions only: no physics step is compiled here."""

import itertools
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import envs  # noqa: E402
from envs.metaworld import coffee_push as cp  # noqa: E402
from envs.metaworld import geometry  # noqa: E402
from envs.metaworld import scene as mw_scene  # noqa: E402

IMAGE = 480


@pytest.fixture(scope="module")
def env():
    return envs.make("coffee_push", num_keypoints=32)


@pytest.fixture(scope="module")
def metrics_fn(env):
    """Jitted ``(d, init) -> (success, subgoal, d_grip, pad_gaps [2], slots [14], goal [3])``."""
    def fn(d, init):
        info = {"init": init}
        s, g, dg = env.task_metrics(d, info)
        return s, g, dg, env.pad_gaps(d), env.object_slots(d, info), env.goal(info)
    return jax.jit(fn)


def _host_data(env, init, mug=None, quat=None, hand=None, fingers=None) -> mujoco.MjData:
    """MuJoCo data of the reset for ``init [6]`` (the env's ``place``), optionally with the mug at ``mug`` /
    ``quat`` (wxyz), the hand at ``hand`` and the finger joints at ``fingers``; kinematics and cameras done (no
    collision: MJX's contact layout need not fit MuJoCo's)."""
    d = env.place(env._data0, jnp.asarray(init, jnp.float32))
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = np.asarray(d.qpos)
    data.mocap_pos[:] = np.asarray(d.mocap_pos)
    data.mocap_quat[:] = np.asarray(d.mocap_quat)
    q = m.joint("mug").qposadr[0]
    if mug is not None:
        data.qpos[q:q + 3] = mug
    if quat is not None:
        data.qpos[q + 3:q + 7] = quat
    if hand is not None:
        data.qpos[m.joint("hand").qposadr[0]:][:3] = hand
    if fingers is not None:
        for j, v in zip(mw_scene.FINGER_JOINTS, fingers, strict=True):
            data.qpos[m.joint(j).qposadr[0]] = v
    mujoco.mj_kinematics(m, data)
    mujoco.mj_comPos(m, data)
    mujoco.mj_camlight(m, data)
    return data


def _numpy_rand_vec(rng: np.random.Generator, n: int) -> np.ndarray:
    """MetaWorld's reset loop: draw (mug, goal) uniformly, redraw while ‖mug_xy − goal_xy‖ < 0.15."""
    out = []
    lo, hi = np.array(cp.MUG_LOW + cp.GOAL_LOW), np.array(cp.MUG_HIGH + cp.GOAL_HIGH)
    while len(out) < n:
        v = rng.uniform(lo, hi)
        if np.linalg.norm(v[0:2] - v[3:5]) >= 0.15:
            out.append(v)
    return np.array(out)


def test_config_values():
    cfg = envs.default_config("coffee_push")
    assert cfg.hand_low == (-0.5, 0.40, 0.05) and cfg.hand_high == (0.5, 1.0, 0.5)
    assert cfg.hand_init == (0.0, 0.4, 0.2) and cfg.action_repeat == 2 and cfg.success_radius == 0.07
    with pytest.raises(ValueError, match="success_radius"):
        cp.CoffeePushConfig(success_radius=0.0)
    with pytest.raises(ValueError, match="camera"):
        cp.CoffeePushConfig(camera="nope")


def test_sample_init_matches_metaworld(env):
    n = 4000
    vec = np.asarray(jax.jit(jax.vmap(env.sample_init))(jax.random.split(jax.random.PRNGKey(0), n)))
    assert vec.shape == (n, 6) and vec.dtype == np.float32
    lo, hi = np.array(cp.MUG_LOW + cp.GOAL_LOW), np.array(cp.MUG_HIGH + cp.GOAL_HIGH)
    assert np.all(vec >= lo - 1e-7) and np.all(vec <= hi + 1e-7)
    assert np.all(np.linalg.norm(vec[:, 0:2] - vec[:, 3:5], axis=1) >= cp.MIN_SEPARATION)
    ref = _numpy_rand_vec(np.random.default_rng(0), 20000)
    se = np.sqrt(vec.var(0) / n + ref.var(0) / len(ref))
    np.testing.assert_array_less(np.abs(vec.mean(0) - ref.mean(0)), 5 * se + 1e-6)
    # the rejection rule shapes the distribution: the mug sits lower in y than uniform (mean 0.6)
    assert ref[:, 1].mean() < 0.597 and abs(vec[:, 1].mean() - ref[:, 1].mean()) < 0.002


def test_place_slots_and_goal(env, metrics_fn):
    init = np.array([0.07, 0.58, 0.001, -0.03, 0.72, -0.001])
    data = _host_data(env, init)
    m = env.mj_model
    np.testing.assert_allclose(data.mocap_pos[m.body_mocapid[m.body("coffee_machine").id]],
                               init[3:6] + np.array(cp.MACHINE_OFFSET), atol=1e-6)
    np.testing.assert_allclose(data.site_xpos[m.site("coffee_goal").id], init[3:6], atol=1e-6)
    np.testing.assert_allclose(data.xpos[m.body("mug").id], init[0:3], atol=1e-6)
    _, _, _, _, slots, goal = metrics_fn(mjx.put_data(m, data), jnp.asarray(init, jnp.float32))
    slots = np.asarray(slots)
    np.testing.assert_allclose(slots[0:3], init[0:3], atol=1e-6)
    np.testing.assert_allclose(slots[3:7], [0, 0, 0, 1], atol=1e-6)  # upright: scipy's (x, y, z, w)
    np.testing.assert_array_equal(slots[7:], 0.0)
    np.testing.assert_allclose(np.asarray(goal), init[3:6], atol=1e-6)
    # a tilted mug: scipy's quaternion of the body frame
    q = Rotation.from_euler("xyz", [0.4, -0.3, 2.5])
    wxyz = np.roll(q.as_quat(), 1)
    data = _host_data(env, init, quat=wxyz)
    slots = np.asarray(metrics_fn(mjx.put_data(m, data), jnp.asarray(init, jnp.float32))[4])
    want = Rotation.from_matrix(data.xmat[m.body("mug").id].reshape(3, 3)).as_quat()
    np.testing.assert_allclose(slots[3:7], want, atol=1e-5)


def test_scipy_quaternion_convention():
    rots = Rotation.random(64, random_state=1)
    special = Rotation.from_rotvec(np.pi * np.eye(3)) * Rotation.from_rotvec([[0.0, 0.0, 0.3]] * 3)
    mats = np.concatenate([rots.as_matrix(), special.as_matrix(), np.eye(3)[None]]).astype(np.float32)
    got = np.asarray(jax.jit(jax.vmap(geometry.scipy_quat_xyzw))(jnp.asarray(mats)))
    want = Rotation.from_matrix(mats.astype(np.float64)).as_quat()
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_success_against_reference(env, metrics_fn):
    init = np.array([-0.08, 0.6, 0.0, 0.02, 0.73, 0.0005])
    goal = init[3:6]
    rng = np.random.default_rng(2)
    m = env.mj_model
    for r in (0.0, 0.03, 0.0695, 0.0705, 0.1, 0.2):
        u = rng.normal(size=3)
        u[2] = abs(u[2]) * 0.2
        mug = goal + r * u / np.linalg.norm(u)
        data = _host_data(env, init, mug=mug)
        s, _, dg, _, _, _ = metrics_fn(mjx.put_data(m, data), jnp.asarray(init, jnp.float32))
        want = np.linalg.norm(data.xpos[m.body("mug").id] - goal) <= 0.07  # MetaWorld: ‖obj − target‖ ≤ 0.07
        assert float(s) == float(want), r
        tcp = data.site_xpos[m.site("tcp").id]
        np.testing.assert_allclose(float(dg), np.linalg.norm(tcp - (mug + [0, 0, cp.GRASP_HEIGHT])), atol=1e-5)
    # the start is never solved: the mug is >= 0.15 from the goal in xy
    assert float(metrics_fn(mjx.put_data(m, _host_data(env, init)), jnp.asarray(init, jnp.float32))[0]) == 0.0


def test_subgoal_pad_contact_against_mujoco(env, metrics_fn):
    init = np.array([0.0, 0.6, 0.0, 0.0, 0.75, 0.0])
    m = env.mj_model
    mug_geom = m.geom("mug_body").id
    pads = [m.geom(p).id for p in mw_scene.PAD_GEOMS]
    hand = np.array([0.0, 0.6, 0.055])
    # finger positions (r_close, l_close): open; closed onto the mug (pressed in by 1 mm); one pad only; offset hand
    cases = [((0.0, 0.0), hand), ((0.017, -0.017), hand), ((0.017, 0.0), hand), ((0.010, -0.010), hand),
             ((0.017, -0.017), hand + [0.03, 0.0, 0.0])]
    # subgoal="contact" (either pad on the mug) in an env of the same scene
    contact_env = envs.make("coffee_push", num_keypoints=32, subgoal="contact")
    contact_fn = jax.jit(lambda d, init: contact_env.task_metrics(d, {"init": init})[1])
    seen, seen_contact = [], []
    for fingers, h in cases:
        data = _host_data(env, init, hand=h, fingers=fingers)
        _, sub, _, gaps, _, _ = metrics_fn(mjx.put_data(m, data), jnp.asarray(init, jnp.float32))
        want = np.array([mujoco.mj_geomDistance(m, data, p, mug_geom, 1.0, None) for p in pads])
        np.testing.assert_allclose(np.asarray(gaps), want, atol=2e-4)
        assert float(sub) == float(np.all(want <= env.config.contact_tolerance)), fingers
        seen.append(float(sub))
        sub_contact = float(contact_fn(mjx.put_data(m, data), jnp.asarray(init, jnp.float32)))
        assert sub_contact == float(np.any(want <= env.config.contact_tolerance)), fingers
        seen_contact.append(sub_contact)
    assert seen == [0.0, 1.0, 0.0, 0.0, 0.0]
    assert seen_contact[:3] == [0.0, 1.0, 1.0]  # one pad on the mug: contact, not a grasp
    with pytest.raises(ValueError, match="grasp.*contact"):
        envs.make("coffee_push", subgoal="push")


def _project(m: mujoco.MjModel, data: mujoco.MjData, cam: int, pts: np.ndarray) -> np.ndarray:
    """NumPy pinhole projection ``[..., 2]`` (MuJoCo's camera convention, 480 × 480)."""
    rot = data.cam_xmat[cam].reshape(3, 3)
    local = (pts - data.cam_xpos[cam]) @ rot
    f = 0.5 * IMAGE / np.tan(0.5 * np.deg2rad(m.cam_fovy[cam]))
    return np.stack([0.5 * IMAGE + f * local[..., 0] / -local[..., 2],
                     0.5 * IMAGE - f * local[..., 1] / -local[..., 2]], axis=-1)


def test_mug_in_view_at_extremes(env):
    m = env.mj_model
    cam = m.camera(env.config.camera).id
    signs = np.array(list(itertools.product((-1, 1), repeat=3)), float)
    corners = list(itertools.product(*zip(cp.MUG_LOW[:2], cp.MUG_HIGH[:2], strict=True)))
    goals = list(itertools.product(*zip(cp.GOAL_LOW[:2], cp.GOAL_HIGH[:2], strict=True)))
    for mug_xy in corners + goals:  # the mug at the corners of its start range and of the goal range
        init = np.array([*mug_xy, 0.0, *goals[0], 0.0]) if mug_xy in corners else np.array([0, 0.6, 0, *mug_xy, 0])
        data = _host_data(env, init, mug=np.array([*mug_xy, 0.0]))
        pts = []
        for name in cp.MUG_GEOMS:
            g = m.geom(name).id
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            pts.append((c + signs * h) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
        uv = _project(m, data, cam, np.concatenate(pts))
        assert np.all((uv > 0) & (uv < IMAGE)), (mug_xy, uv.min(0), uv.max(0))
