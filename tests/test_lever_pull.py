"""LeverPull-specific checks (the shared contract is tests/test_metaworld.py): MetaWorld's randomisation, the
placement of the base and the lever, the hinge's sign and range (ours) against MetaWorld's kinematics, the
observation slots (scipy quaternion of MetaWorld's objGeom frame) and goal, the success test and the hand-contact
subgoal on hand-made states against NumPy / MuJoCo references, no hand–lever overlap at reset, and the lever in
view of the task camera at the extremes of the range. Host MuJoCo and small jitted functions only: no physics step
is compiled here."""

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
from envs.metaworld import lever_pull as lp  # noqa: E402
from envs.metaworld import scene as mw_scene  # noqa: E402

IMAGE = 480
CORNERS = list(itertools.product(*zip(lp.BASE_LOW[:2], lp.BASE_HIGH[:2], strict=True)))


@pytest.fixture(scope="module")
def env():
    return envs.make("lever_pull", num_keypoints=32)


@pytest.fixture(scope="module")
def metrics_fn(env):
    """Jitted ``(d, init) -> (success, subgoal, d_grip, gaps [4], slots [14], goal [3])``."""
    def fn(d, init):
        info = {"init": init}
        s, g, dg = env.task_metrics(d, info)
        return s, g, dg, env.hand_lever_gaps(d), env.object_slots(d, info), env.goal(info)
    return jax.jit(fn)


def _host_data(env, init, angle=0.0, hand=None) -> mujoco.MjData:
    """MuJoCo data of the reset for ``init [3]`` (the env's ``place``) with the lever at ``angle`` and the hand at
    ``hand``; kinematics and cameras done (no collision)."""
    d = env.place(env._data0, jnp.asarray(init, jnp.float32))
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = np.asarray(d.qpos)
    data.mocap_pos[:] = np.asarray(d.mocap_pos)
    data.mocap_quat[:] = np.asarray(d.mocap_quat)
    data.qpos[m.joint("lever_axis").qposadr[0]] = angle
    if hand is not None:
        data.qpos[m.joint("hand").qposadr[0]:][:3] = hand
    mujoco.mj_kinematics(m, data)
    mujoco.mj_comPos(m, data)
    mujoco.mj_camlight(m, data)
    return data


def _metaworld_ball(base: np.ndarray, q_mw: float) -> np.ndarray:
    """MetaWorld's leverStart for its hinge qpos ``q_mw``: (0, −0.2, 0) in lever_link1, rotated by q_mw about +x,
    lever_link1 at base + (0.12, 0, 0.25)."""
    return base + np.array([0.12, 0.0, 0.25]) + Rotation.from_rotvec([q_mw, 0.0, 0.0]).apply([0.0, -0.2, 0.0])


def test_config_values():
    cfg = envs.default_config("lever_pull")
    assert cfg.hand_low == (-0.5, 0.40, -0.15) and cfg.hand_high == (0.5, 1.0, 0.5)
    assert cfg.hand_init == (0.0, 0.4, 0.2) and cfg.action_repeat == 2 and cfg.success_angle == np.pi / 24
    with pytest.raises(ValueError, match="success_angle"):
        lp.LeverPullConfig(success_angle=0.5)
    with pytest.raises(ValueError, match="camera"):
        lp.LeverPullConfig(camera="nope")


def test_hinge_range_holds_the_success_window(env):
    m = env.mj_model
    j = m.joint("lever_axis")
    lo, hi = m.jnt_range[j.id]
    assert m.jnt_limited[j.id] and lo == 0.0 and hi == pytest.approx(7 * np.pi / 12)
    assert lo < 0.5 * np.pi - np.pi / 24 and 0.5 * np.pi + np.pi / 24 < hi
    assert hi > 1.68  # MetaWorld's scripted policy's largest angle
    np.testing.assert_allclose(m.jnt_axis[j.id], [-1, 0, 0])
    assert m.body_mass[m.body(lp.LINK_BODY).id] == pytest.approx(0.004)
    assert m.dof_damping[j.dofadr[0]] == 2.0
    # the palm constants used by push_hand are the scene's palm
    palm = m.geom(mw_scene.PALM_GEOM).id
    np.testing.assert_allclose(m.geom_size[palm, :2], [lp.PALM_RADIUS, lp.PALM_HALF])
    np.testing.assert_allclose(m.geom_pos[palm], [0, 0, lp.PALM_HEIGHT])


def test_sample_init_matches_metaworld(env):
    n = 4000
    vec = np.asarray(jax.jit(jax.vmap(env.sample_init))(jax.random.split(jax.random.PRNGKey(0), n)))
    assert vec.shape == (n, 3) and vec.dtype == np.float32
    assert np.all(vec >= np.array(lp.BASE_LOW) - 1e-7) and np.all(vec <= np.array(lp.BASE_HIGH) + 1e-7)
    np.testing.assert_allclose(vec.mean(0), [0.0, 0.75, 0.0], atol=0.003)  # uniform: the box centre
    np.testing.assert_allclose(vec[:, :2].std(0), [0.2 / np.sqrt(12), 0.1 / np.sqrt(12)], rtol=0.05)


@pytest.mark.parametrize("angle", [0.0, 0.5, -0.5, 1.0, np.pi / 2, 1.7])
def test_kinematics_and_slots_match_metaworld(env, metrics_fn, angle):
    base = np.array([0.06, 0.72, 0.0])
    m = env.mj_model
    data = _host_data(env, base, angle)
    np.testing.assert_allclose(data.mocap_pos[m.body_mocapid[m.body("lever").id]], base, atol=1e-6)
    np.testing.assert_allclose(data.xpos[m.body(lp.LINK_BODY).id], base + [0.12, 0, 0.25], atol=1e-6)
    want_ball = _metaworld_ball(base, -angle)  # ours: angle = +q; MetaWorld's: angle = −q
    np.testing.assert_allclose(data.site_xpos[m.site("leverStart").id], want_ball, atol=1e-6)
    _, _, _, _, slots, goal = metrics_fn(mjx.put_data(m, data), jnp.asarray(base, jnp.float32))
    slots = np.asarray(slots)
    np.testing.assert_allclose(slots[0:3], want_ball, atol=1e-6)
    rot = Rotation.from_rotvec([-angle, 0.0, 0.0]) * Rotation.from_quat(lp.OBJGEOM_QUAT_XYZW)
    np.testing.assert_allclose(slots[3:7], Rotation.from_matrix(rot.as_matrix()).as_quat(), atol=1e-4)
    np.testing.assert_array_equal(slots[7:], 0.0)
    np.testing.assert_allclose(np.asarray(goal), base + [0.12, 0, 0.45], atol=1e-6)
    if angle == 0.0:
        np.testing.assert_allclose(slots[3:7], [0.6628, -0.2473, 0.2471, 0.6622], atol=1e-4)  # MetaWorld's rest
    if angle == np.pi / 2:
        np.testing.assert_allclose(slots[0:3], np.asarray(goal), atol=1e-6)  # the ball at the target
    # MetaWorld's measured sign check: q_mw = +0.5 puts leverStart at z 0.154, −0.5 at 0.346
    if abs(angle) == 0.5:
        assert slots[2] == pytest.approx(0.154 if angle < 0 else 0.346, abs=1e-3)


def test_success_against_reference(env, metrics_fn):
    base = np.array([-0.04, 0.77, 0.0])
    m = env.mj_model
    half, tol = 0.5 * np.pi, np.pi / 24
    for angle in (0.0, 1.2, half - tol - 1e-3, half - tol + 1e-3, half, half + tol - 1e-3, half + tol + 1e-3, 1.8):
        data = _host_data(env, base, angle)
        s = float(metrics_fn(mjx.put_data(m, data), jnp.asarray(base, jnp.float32))[0])
        q_mw = -data.qpos[m.joint("lever_axis").qposadr[0]]  # MetaWorld's qpos for the same lever pose
        assert s == float(abs(-q_mw - half) <= tol), angle  # MetaWorld: lever_angle = −qpos


def test_subgoal_and_d_grip_against_mujoco(env, metrics_fn):
    base = np.array([0.0, 0.75, 0.0])
    m = env.mj_model
    pairs = [(mw_scene.PALM_GEOM, lp.BALL_GEOM), (mw_scene.PALM_GEOM, lp.ROD_GEOM),
             (mw_scene.PAD_GEOMS[0], lp.BALL_GEOM), (mw_scene.PAD_GEOMS[1], lp.BALL_GEOM)]
    seen = []
    for angle in (0.0, 0.8, np.pi / 2):
        hinge = base + np.array(lp.HINGE_OFFSET)
        ball = np.asarray(lp.ball_of(jnp.asarray(hinge), jnp.asarray(angle)))
        touch = np.asarray(lp.push_hand(jnp.asarray(ball), jnp.asarray(angle)))
        normal = np.asarray(lp.push_normal(jnp.asarray(angle)))
        for hand in (touch, touch - 0.02 * normal, touch + [0.0, 0.12, -0.1]):
            data = _host_data(env, base, angle, hand=hand)
            _, sub, dg, gaps, _, _ = metrics_fn(mjx.put_data(m, data), jnp.asarray(base, jnp.float32))
            want = np.array([mujoco.mj_geomDistance(m, data, m.geom(a).id, m.geom(b).id, 1.0, None)
                             for a, b in pairs])
            np.testing.assert_allclose(np.asarray(gaps), want, atol=2e-4)
            assert float(sub) == float(want.min() <= env.config.contact_tolerance)
            seen.append(float(sub))
            tcp = data.site_xpos[m.site("tcp").id]
            np.testing.assert_allclose(float(dg), np.linalg.norm(tcp - (touch - [0, 0, mw_scene.TCP_DROP])),
                                       atol=1e-5)
    assert seen[0::3] == [1.0] * 3 and seen[1::3] == [0.0] * 3  # touching at push_hand, not 2 cm behind it


def test_no_overlap_at_reset(env, metrics_fn):
    m = env.mj_model
    for xy in CORNERS:
        base = np.array([*xy, 0.0])
        data = _host_data(env, base)
        gaps = np.asarray(metrics_fn(mjx.put_data(m, data), jnp.asarray(base, jnp.float32))[3])
        assert gaps.min() > 0.003, (xy, gaps)


def _project(m: mujoco.MjModel, data: mujoco.MjData, cam: int, pts: np.ndarray) -> np.ndarray:
    """NumPy pinhole projection ``[..., 2]`` (MuJoCo's camera convention, 480 × 480)."""
    rot = data.cam_xmat[cam].reshape(3, 3)
    local = (pts - data.cam_xpos[cam]) @ rot
    f = 0.5 * IMAGE / np.tan(0.5 * np.deg2rad(m.cam_fovy[cam]))
    return np.stack([0.5 * IMAGE + f * local[..., 0] / -local[..., 2],
                     0.5 * IMAGE - f * local[..., 1] / -local[..., 2]], axis=-1)


def test_lever_in_view_at_extremes(env):
    m = env.mj_model
    cam = m.camera(env.config.camera).id
    signs = np.array(list(itertools.product((-1, 1), repeat=3)), float)
    for xy, angle in itertools.product(CORNERS, (0.0, np.pi / 2, lp.HINGE_RANGE[1])):
        data = _host_data(env, np.array([*xy, 0.0]), angle)
        pts = []
        for name in lp.LEVER_GEOMS:
            g = m.geom(name).id
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            pts.append((c + signs * h) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
        uv = _project(m, data, cam, np.concatenate(pts))
        assert np.all((uv > 0) & (uv < IMAGE)), (xy, angle, uv.min(0), uv.max(0))
