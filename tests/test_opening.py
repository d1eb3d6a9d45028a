"""Opening-specific checks (the shared contract is tests/test_tasks.py): the randomisation ranges, the drawer placement
against a NumPy reference of the cabinet frame, the parked variants, camera-0 visibility over the whole range, and the
success / grasp metrics on hand-made states against host-side references (MuJoCo's own contact distances for the
pads). Host MuJoCo and small jitted functions only: no physics step is compiled here."""

import itertools
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402
from envs import opening, scene  # noqa: E402

IMAGE = 480


@pytest.fixture(scope="module")
def env():
    return envs.make("opening", num_keypoints=32)


def _host_data(env, init) -> mujoco.MjData:
    """MuJoCo data at reset for ``init [5]`` (the env's ``place`` applied, then ``mj_forward``)."""
    d = env.place(env._data0, jnp.asarray(init, jnp.float32))
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = np.asarray(d.qpos)
    data.ctrl[:] = np.asarray(d.ctrl)
    data.mocap_pos[:] = np.asarray(d.mocap_pos)
    data.mocap_quat[:] = np.asarray(d.mocap_quat)
    mujoco.mj_forward(m, data)
    return data


def _project(data: mujoco.MjData, cam: int, pts: np.ndarray) -> np.ndarray:
    """NumPy pinhole projection ``[..., 2]`` (MuJoCo's camera convention, fovy 42.5°, 480 × 480)."""
    rot = data.cam_xmat[cam].reshape(3, 3)
    local = (pts - data.cam_xpos[cam]) @ rot
    f = 0.5 * IMAGE / np.tan(0.5 * np.deg2rad(scene.CAMERA_FOVY))
    return np.stack([0.5 * IMAGE + f * local[..., 0] / -local[..., 2],
                     0.5 * IMAGE - f * local[..., 1] / -local[..., 2]], axis=-1)


def _geom_corners(m: mujoco.MjModel, data: mujoco.MjData, names) -> np.ndarray:
    """``[8 G, 3]`` world corners of the geoms' bounding boxes (``geom_aabb`` in the geom frame)."""
    out = []
    signs = np.array(list(itertools.product((-1, 1), repeat=3)), float)
    for n in names:
        g = m.geom(n).id
        c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        out.append((c + signs * h) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
    return np.concatenate(out)


def _visible_corners(m: mujoco.MjModel, data: mujoco.MjData, k: int) -> np.ndarray:
    """World corners of what the camera can see of drawer k: its front's outer face, the handle bar and posts."""
    g = m.geom(f"drawer{k}_front").id
    h = m.geom_size[g]
    face = np.array([(h[0], sy * h[1], sz * h[2]) for sy in (-1, 1) for sz in (-1, 1)])
    face = face @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
    return np.concatenate([face, _geom_corners(m, data, [f"drawer{k}_{n}" for n in ("handle", "post_left",
                                                                                     "post_right")])])


def _range_corners():
    """Every corner of the randomisation box (x, y, z, yaw) for every variant: ``[48, 5]``."""
    return np.array([(*c, v) for c in itertools.product(opening.CABINET_X, opening.CABINET_Y, opening.CABINET_Z,
                                                        opening.CABINET_YAW) for v in range(opening.NUM_VARIANTS)])


def test_config_validation():
    with pytest.raises(ValueError, match="success_distance"):
        envs.make("opening", success_distance=0.0)
    with pytest.raises(ValueError, match="drawer travel"):
        envs.make("opening", success_distance=0.5)
    with pytest.raises(ValueError, match="grasp_radius"):
        envs.make("opening", grasp_radius=-1.0)
    with pytest.raises(ValueError, match="subgoal must be 'contact' or 'grasp'"):
        envs.make("opening", subgoal="hook")


def test_sample_init_ranges(env):
    init = np.asarray(jax.jit(jax.vmap(env.sample_init))(jax.random.split(jax.random.PRNGKey(0), 512)))
    assert init.shape == (512, 5)
    for i, (lo, hi) in enumerate((opening.CABINET_X, opening.CABINET_Y, opening.CABINET_Z, opening.CABINET_YAW)):
        assert np.all((init[:, i] >= lo) & (init[:, i] <= hi)), i
        assert np.ptp(init[:, i]) > 0.9 * (hi - lo), i  # the whole range is drawn
    assert set(np.unique(init[:, 4])) == {0.0, 1.0, 2.0}
    # Rejection sampling: the handle bar clears the open pads at the home pose.
    clearance = np.asarray(jax.jit(jax.vmap(env.home_clearance))(jnp.asarray(init)))
    assert clearance.min() >= opening.RESET_CLEARANCE


def test_home_clearance_matches_kinematics(env):
    """``home_clearance`` (closed-form, used by ``sample_init``) equals the pad–bar distances of the reset state."""
    pads = jax.jit(env.pad_handle_distances)
    clearance = jax.jit(env.home_clearance)
    m = env.mj_model
    for init in _range_corners()[::3]:
        data = _host_data(env, init)
        want = np.asarray(pads(mjx.put_data(m, data), jnp.asarray(init, jnp.float32))).min()
        np.testing.assert_allclose(float(clearance(jnp.asarray(init, jnp.float32))), want, atol=1e-5)


def test_placement_matches_cabinet_frame(env):
    m = env.mj_model
    for init in _range_corners()[::5]:
        data = _host_data(env, init)
        x, y, z, yaw, v = init
        u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        k = int(v)
        origin = np.array([x, y, z])
        np.testing.assert_allclose(data.geom_xpos[m.geom(f"drawer{k}_handle").id],
                                   origin + opening.HANDLE_OFFSET * u, atol=1e-5)
        np.testing.assert_allclose(data.geom_xpos[m.geom(f"drawer{k}_front").id],
                                   origin + (opening.CABINET_DEPTH + 0.5 * opening.FRONT_THICKNESS) * u, atol=1e-5)
        np.testing.assert_allclose(data.xpos[m.body(f"cabinet{k}").id], origin, atol=1e-6)
        np.testing.assert_allclose(data.xmat[m.body(f"drawer{k}").id].reshape(3, 3)[:, 0], u, atol=1e-5)
        np.testing.assert_allclose(np.asarray(opening.handle_rest(jnp.asarray(init, jnp.float32))),
                                   origin + opening.HANDLE_OFFSET * u, atol=1e-5)
        cam = env.camera_id
        for j in set(range(opening.NUM_VARIANTS)) - {k}:
            parked = [f"drawer{j}_{g}" for g in ("front", "handle", "post_left", "post_right", "side_left",
                                                  "side_right", "bottom")]
            parked += [f"cabinet{j}_{g}" for g in ("top", "left", "right", "lower")]
            assert _geom_corners(m, data, parked)[:, 2].max() < -0.4  # under the table, out of every ray
            # on the camera ray through the active handle
            uv_a = _project(data, cam, data.geom_xpos[m.geom(f"drawer{k}_handle").id])
            uv_p = _project(data, cam, data.geom_xpos[m.geom(f"drawer{j}_handle").id])
            np.testing.assert_allclose(uv_p, uv_a, atol=0.05)


@pytest.mark.parametrize("pull", [0.0, 0.14])
def test_drawer_in_view_over_the_range(env, pull):
    """The active drawer's front face, handle and posts project inside the image at every corner of the range
    (closed, and pulled by the expert's 0.14 m: the last with a 32 px slack at the bottom edge for the nearest, lowest
    drawers);
    the parked variants stay inside the active one's detector box."""
    m = env.mj_model
    cam = env.camera_id
    for init in _range_corners():
        k = int(init[4])
        data = _host_data(env, init)
        data.qpos[env._drawer_qadr[k, 4]] = pull
        mujoco.mj_forward(m, data)
        uv = _project(data, cam, _visible_corners(m, data, k))
        bottom_slack = 32.0 if pull > 0 else 0.0
        assert uv[:, 0].min() > 0 and uv[:, 0].max() < IMAGE and uv[:, 1].min() > 0, init
        assert uv[:, 1].max() < IMAGE + bottom_slack, init
        if pull == 0.0:
            active = [f"drawer{k}_{g}" for g in ("front", "handle", "post_left", "post_right")]
            box = _project(data, cam, _geom_corners(m, data, active))
            every = _project(data, cam, _geom_corners(m, data, env.object_geoms))
            assert np.all(every.min(0) >= box.min(0) - 1.0) and np.all(every.max(0) <= box.max(0) + 1.0), init


def _segment_distance_ref(p0, p1, q0, q1, n=801):
    s = np.linspace(0.0, 1.0, n)
    a = p0 + s[:, None] * (p1 - p0)
    b = q0 + s[:, None] * (q1 - q0)
    return np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))


def test_segment_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    f = jax.jit(opening._segment_distance)
    for _ in range(20):
        p0, p1, q0, q1 = rng.normal(size=(4, 3)) * 0.05
        np.testing.assert_allclose(float(f(p0, p1, q0, q1)), _segment_distance_ref(p0, p1, q0, q1), atol=2e-4)
    # parallel segments
    p0, p1 = np.zeros(3), np.array([0.0, 0.0, 0.04])
    np.testing.assert_allclose(float(f(p0, p1, p0 + [0.03, 0, 0.01], p1 + [0.03, 0, 0.01])), 0.03, atol=1e-6)


def test_metrics_on_handmade_states(env):
    """``success`` = handle moved ≥ 0.10 m (NumPy reference from the host kinematics); ``subgoal`` needs a pad on the
    bar (``"contact"``, the default) or both, on opposite sides of it, and the tcp near the bar (``"grasp"``), the
    pad distances checked against MuJoCo's own pad–bar contact distances."""
    m = env.mj_model
    cfg = env.config
    assert cfg.subgoal == "contact"
    metrics = jax.jit(lambda d, init: env.task_metrics(d, {"init": init}))
    grasp_env = envs.make("opening", subgoal="grasp")
    grasp_metrics = jax.jit(lambda d, init: grasp_env.task_metrics(d, {"init": init}))
    pads = jax.jit(env.pad_handle_distances)
    init = np.array([0.52, -0.36, 0.10, 0.5 * np.pi, 1.0], np.float32)
    k = 1
    rest = init[:3] + opening.HANDLE_OFFSET * np.array([0.0, 1.0, 0.0])
    base = _host_data(env, init)
    for slide in (0.0, 0.05, 0.0995, 0.1005, 0.15):
        data = mujoco.MjData(m)
        data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = base.qpos, base.mocap_pos, base.mocap_quat
        data.qpos[env._drawer_qadr[k, 4]] = slide
        mujoco.mj_forward(m, data)
        moved = np.linalg.norm(data.geom_xpos[m.geom(f"drawer{k}_handle").id] - rest)
        success, subgoal, d_grip = metrics(mjx.put_data(m, data), jnp.asarray(init))
        assert float(success) == float(moved >= cfg.success_distance), slide
        assert float(subgoal) == 0.0
        np.testing.assert_allclose(float(d_grip), np.linalg.norm(data.site_xpos[env.tcp_id] -
                                                                  data.geom_xpos[m.geom(f"drawer{k}_handle").id]),
                                   atol=1e-5)
    # The tool pointing down (fingers along world y = the pull axis) with the tcp at the bar, by the host IK.
    # (finger slide, tcp lift): subgoal. Closed 6 cm above the bar: neither pad reaches it.
    # Fingers crossed ((0.006, -0.026): both pad centres 1.6 cm on the bar's +y side): both pads on the bar, so
    # contact holds, but the bar is not between them, so the grasp does not.
    cases = {(0.006, 0.0): 1.0, (0.06, 0.0): 0.0, (0.006, 0.06): 0.0, ((0.006, -0.026), 0.0): (1.0, 0.0)}
    for (finger, lift), want in cases.items():
        want_contact, want_grasp = want if isinstance(want, tuple) else (want, want)
        data = mujoco.MjData(m)
        data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = base.qpos, base.mocap_pos, base.mocap_quat
        tcp = (float(rest[0]), float(rest[1]), float(rest[2] + lift))
        data.qpos[env._arm_qadr] = scene.home_qpos(m, tcp, iterations=100)
        data.qpos[env._finger_qadr] = finger
        mujoco.mj_forward(m, data)
        dx = mjx.put_data(m, data)
        got = np.asarray(pads(dx, jnp.asarray(init)))
        for i, pad in enumerate(("pad_left", "pad_right")):
            pair = {m.geom(pad).id, m.geom(f"drawer{k}_handle").id}
            dist = [data.contact[c].dist for c in range(data.ncon) if {data.contact[c].geom1,
                                                                       data.contact[c].geom2} == pair]
            if dist:  # MuJoCo reports the pair within its margin: the surface distances agree
                np.testing.assert_allclose(got[i], min(dist), atol=5e-4)
            else:
                assert got[i] > 0.0
        assert float(metrics(dx, jnp.asarray(init))[1]) == want_contact, (finger, lift)
        assert float(grasp_metrics(dx, jnp.asarray(init))[1]) == want_grasp, (finger, lift)
        if want_grasp != want_contact:  # the crossed case: the NumPy side test on MuJoCo's kinematics agrees
            axis = data.site_xmat[env.tcp_id].reshape(3, 3)[:, 1]
            bar = data.geom_xpos[m.geom(f"drawer{k}_handle").id]
            side = [float(np.dot(data.geom_xpos[m.geom(p).id] - bar, axis)) for p in ("pad_left", "pad_right")]
            assert side[0] > 0 and side[1] > 0 and (got <= cfg.contact_tolerance).all()
    # The gripper open at the bar, shifted either way along the finger axis until one pad touches: contact, not a grasp.
    for shift in (-1.0, 1.0):
        data = mujoco.MjData(m)
        data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = base.qpos, base.mocap_pos, base.mocap_quat
        data.qpos[env._arm_qadr] = scene.home_qpos(m, (float(rest[0]), float(rest[1]), float(rest[2])), iterations=100)
        data.qpos[env._finger_qadr] = 0.06
        mujoco.mj_forward(m, data)
        gap = float(np.min(np.asarray(pads(mjx.put_data(m, data), jnp.asarray(init)))))
        tcp = (float(rest[0]), float(rest[1] + shift * (gap + 0.001)), float(rest[2]))
        data.qpos[env._arm_qadr] = scene.home_qpos(m, tcp, iterations=100)
        mujoco.mj_forward(m, data)
        dx = mjx.put_data(m, data)
        got = np.asarray(pads(dx, jnp.asarray(init)))
        assert (got <= cfg.contact_tolerance).sum() == 1, (shift, got)  # one pad on the bar, the other ~10 cm off
        assert float(metrics(dx, jnp.asarray(init))[1]) == 1.0, got
        assert float(grasp_metrics(dx, jnp.asarray(init))[1]) == 0.0, got
