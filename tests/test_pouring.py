"""Pouring-specific checks (the shared contract is tests/test_tasks.py): the randomisation ranges, the scene (visual
mocap bowl, the mug's three contact pairs), the success / subgoal / d_grip metrics on hand-made states against a
NumPy reference of the documented test, no solved start, camera-0 coverage and the expert's tilt geometry. No env
step is compiled here (kinematics only)."""

import math
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402
from envs import mug, pouring, scene  # noqa: E402
from envs.arm_env import axis_angle_to_matrix  # noqa: E402
from envs.experts import pouring as pouring_expert  # noqa: E402
from envs.experts.common import down_rot  # noqa: E402
from gfrl_jax import project  # noqa: E402

IMAGE = 480
FULL_VIEW_Y = 0.24  # bowl y up to which the whole bowl is in view for every bowl x (measured)


@pytest.fixture(scope="module")
def env():
    return envs.make("pouring", num_keypoints=32)


@pytest.fixture(scope="module")
def home_data(env):
    """Host ``MjData`` with the arm at its home pose (tool pointing down at ``scene.HOME_TCP``), after forward."""
    m = env.mj_model
    data = mujoco.MjData(m)
    arm_q, _, _, _ = scene.arm_indices(m)
    data.qpos[arm_q] = env.home_qpos
    mujoco.mj_forward(m, data)
    return data


@pytest.fixture(scope="module")
def metrics_fn(env, home_data):
    """Jitted, vmapped ``(mug qpos [7], bowl xy [2], tcp [3]) -> (success, subgoal, d_grip)`` on kinematics data."""
    mx, d0 = env.mjx_model, mjx.put_data(env.mj_model, home_data)
    qadr = int(env.mj_model.jnt_qposadr[env.mj_model.joint(mug.MUG_JOINT).id])
    bowl_mocap = int(env.mj_model.body_mocapid[env.mj_model.body("bowl").id])

    def one(mug_qpos, bowl_xy, tcp):
        d = d0.replace(qpos=d0.qpos.at[qadr:qadr + 7].set(mug_qpos),
                       mocap_pos=d0.mocap_pos.at[bowl_mocap].set(jnp.concatenate([bowl_xy, jnp.zeros(1)])))
        d = mjx.kinematics(mx, d)
        d = d.replace(site_xpos=d.site_xpos.at[env.tcp_id].set(tcp))  # a hand-made tcp position
        return env.task_metrics(d, {})

    return jax.jit(jax.vmap(one))


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    """``[B, 3, 3]`` rotation matrices of unit quaternions ``q [B, 4]`` (w, x, y, z)."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternion product ``a ⊗ b`` (w, x, y, z) through MuJoCo."""
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, np.float64), np.asarray(b, np.float64))
    return out


def _reference(mug_qpos: np.ndarray, bowl_xy: np.ndarray, tcp: np.ndarray, cfg: pouring.PouringConfig):
    """NumPy version of the documented Pouring metrics (envs/pouring.py module docstring)."""
    pos, rot = mug_qpos[:, :3], _quat_to_mat(mug_qpos[:, 3:])
    corners = mug.CORNER_SIGNS * np.asarray(mug.MUG_HALF)  # [8, 3] in the mug frame
    lowest = pos[:, 2] + np.min(np.einsum("bj,cj->bc", rot[:, 2, :], corners), axis=1)
    d_grip = np.linalg.norm(tcp - pos, axis=1)
    held = d_grip < cfg.grasp_radius
    success = ((np.abs(pos[:, 0] - bowl_xy[:, 0]) < cfg.success_dx)
               & (np.linalg.norm(pos[:, :2] - bowl_xy, axis=1) < cfg.success_radius)
               & (rot[:, 2, 2] < math.cos(math.radians(cfg.min_tilt_deg)))
               & (lowest > cfg.min_height) & held)
    subgoal = (pos[:, 2] - mug.MUG_HALF[2] >= cfg.lift_height) & held
    return success, subgoal, d_grip


def test_config_validation():
    with pytest.raises(ValueError, match="min_tilt_deg"):
        pouring.PouringConfig(min_tilt_deg=0.0)
    with pytest.raises(ValueError, match="min_tilt_deg"):
        pouring.PouringConfig(min_tilt_deg=180.0)
    for name in ("success_dx", "success_radius", "min_height", "lift_height", "grasp_radius"):
        with pytest.raises(ValueError, match=name):
            pouring.PouringConfig(**{name: 0.0})


def test_sample_init_ranges(env):
    init = np.asarray(jax.jit(jax.vmap(env.sample_init))(jax.random.split(jax.random.PRNGKey(0), 4096)))
    assert init.shape == (4096, env.init_size) and init.dtype == np.float32
    for col, (lo, hi) in ((0, mug.MUG_X), (1, mug.MUG_Y), (2, (-np.pi, np.pi)), (3, pouring.BOWL_X),
                          (4, pouring.BOWL_Y)):
        assert init[:, col].min() >= lo and init[:, col].max() <= hi, col
        assert init[:, col].max() - init[:, col].min() > 0.9 * (hi - lo), col  # the whole range is used
    sep = np.hypot(init[:, 0] - init[:, 3], init[:, 1] - init[:, 4])
    assert sep.min() >= pouring.MIN_SEPARATION


def test_scene(env):
    m = env.mj_model
    bowl = m.body("bowl")
    assert m.body_mocapid[bowl.id] >= 0
    for name in pouring.BOWL_GEOMS:
        g = m.geom(name)
        assert g.bodyid[0] == bowl.id and g.contype[0] == 0 and g.conaffinity[0] == 0
        assert g.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    pairs = {frozenset((m.geom(int(a)).name, m.geom(int(b)).name))
             for a, b in zip(m.pair_geom1, m.pair_geom2, strict=True)}
    assert pairs == {frozenset(p) for p in mug.mug_contact_pairs()}
    assert env.object_geoms == mug.MUG_GEOMS and env.object_body_id == m.body(mug.MUG_BODY).id


def test_metrics_match_reference(env, metrics_fn):
    """Random hand-made states around the thresholds: mug tilted 0–120° about a random horizontal axis, the bowl
    and the tcp at random offsets from the mug."""
    cfg = env.config
    rng = np.random.default_rng(0)
    n = 512
    pos = np.stack([rng.uniform(0.45, 0.6, n), rng.uniform(0.1, 0.3, n), rng.uniform(0.04, 0.16, n)], -1)
    tilt = rng.uniform(0.0, math.radians(120.0), n)
    az = rng.uniform(-np.pi, np.pi, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    q_tilt = np.stack([np.cos(tilt / 2), np.sin(tilt / 2) * np.cos(az), np.sin(tilt / 2) * np.sin(az),
                       np.zeros(n)], -1)
    q_yaw = np.stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)], -1)
    quat = np.stack([_quat_mul(a, b) for a, b in zip(q_tilt, q_yaw, strict=True)])
    mug_qpos = np.concatenate([pos, quat], -1).astype(np.float32)
    bowl_xy = (pos[:, :2] + rng.uniform(-0.08, 0.08, (n, 2))).astype(np.float32)
    tcp = (pos + rng.normal(0.0, 0.03, (n, 3))).astype(np.float32)
    success, subgoal, d_grip = (np.asarray(x) for x in metrics_fn(jnp.asarray(mug_qpos), jnp.asarray(bowl_xy),
                                                                   jnp.asarray(tcp)))
    ref_s, ref_g, ref_d = _reference(mug_qpos.astype(np.float64), bowl_xy, tcp, cfg)
    np.testing.assert_allclose(d_grip, ref_d, atol=1e-5)
    # (fixed seed: no state lies within float32 rounding of a threshold)
    np.testing.assert_array_equal(success, ref_s.astype(np.float32))
    np.testing.assert_array_equal(subgoal, ref_g.astype(np.float32))
    assert 0.05 < ref_s.mean() < 0.5 and 0.2 < ref_g.mean() < 0.9  # both outcomes are exercised


def test_each_condition_matters(env, metrics_fn):
    """A nominal poured state succeeds; breaking any one condition of the documented test fails it."""
    t = math.radians(80.0)
    tilted = [math.cos(t / 2), math.sin(t / 2), 0.0, 0.0]
    base = dict(mug=[0.55, 0.2, 0.12, *tilted], bowl=[0.55, 0.25], tcp=[0.55, 0.2, 0.13])
    cases = [base,
             {**base, "mug": [0.55, 0.2, 0.12, *[math.cos(0.45), math.sin(0.45), 0.0, 0.0]]},  # tilt 51.6°
             {**base, "bowl": [0.63, 0.2]},                         # |dx| = 0.08
             {**base, "bowl": [0.55, 0.28]},                        # xy distance 0.08
             {**base, "mug": [0.55, 0.2, 0.08, *tilted], "tcp": [0.55, 0.2, 0.09]},  # lowest corner below the rim
             {**base, "tcp": [0.55, 0.2, 0.19]}]                    # not held (tcp 7 cm away)
    success, subgoal, _ = metrics_fn(jnp.asarray([c["mug"] for c in cases], jnp.float32),
                                     jnp.asarray([c["bowl"] for c in cases], jnp.float32),
                                     jnp.asarray([c["tcp"] for c in cases], jnp.float32))
    np.testing.assert_array_equal(np.asarray(success), [1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(subgoal), [1, 1, 1, 1, 1, 0])


def test_reset_not_solved(env, home_data, metrics_fn):
    init = jax.vmap(env.sample_init)(jax.random.split(jax.random.PRNGKey(1), 512))
    mug_qpos = jax.vmap(mug.upright_qpos)(init[:, 0], init[:, 1], init[:, 2])
    tcp = jnp.broadcast_to(jnp.asarray(home_data.site_xpos[env.tcp_id], jnp.float32), (512, 3))
    success, subgoal, _ = metrics_fn(mug_qpos, init[:, 3:5], tcp)
    assert np.all(np.asarray(success) == 0) and np.all(np.asarray(subgoal) == 0)


def test_in_view(env, home_data):
    """Camera 0 sees the mug over its whole range (upright, every box corner), the bowl centre over the bowl's whole
    range and the expert's pouring point (the mug centre at ``POUR_SHIFT`` from the bowl centre, at ``POUR_Z``);
    the whole bowl (rim and floor outline) where the bowl's y ≤ FULL_VIEW_Y (at the range's far corner part of the
    bowl leaves the image: envs/pouring.py module docstring)."""
    dx = mjx.put_data(env.mj_model, home_data)
    corners = mug.CORNER_SIGNS * np.asarray(mug.MUG_HALF)
    pts = [np.array([x, y, mug.MUG_HALF[2]]) + corners for x in mug.MUG_X for y in mug.MUG_Y]
    ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)
    rim = ring * pouring.BOWL_RIM_RADIUS / math.cos(math.pi / pouring.BOWL_SIDES) + [0.0, 0.0, pouring.BOWL_HEIGHT]
    outline = np.concatenate([rim, ring * pouring.BOWL_BOTTOM_RADIUS])
    pour = np.asarray([*pouring_expert.POUR_SHIFT, pouring_expert.POUR_Z])
    for x in pouring.BOWL_X:
        for y in pouring.BOWL_Y:
            centre = np.array([x, y, 0.0])
            pts += [centre[None], (centre + pour)[None]]
        pts.append(np.array([x, FULL_VIEW_Y, 0.0]) + outline)
        pts.append(np.array([x, pouring.BOWL_Y[0], 0.0]) + outline)
    uv, depth = project(env.mjx_model, dx, env.camera_id, jnp.asarray(np.concatenate(pts), jnp.float32))
    uv = np.asarray(uv)
    inside = np.all((uv > 0) & (uv < IMAGE), axis=1)
    assert np.all(np.asarray(depth) > 0)
    assert np.all(inside), uv[~inside]


def test_tilt_geometry():
    """The expert tilts about ± its horizontal tool x axis, swinging the tool axis towards the asked direction."""
    rng = np.random.default_rng(2)
    for yaw, az in rng.uniform(-np.pi, np.pi, (8, 2)):
        rot = down_rot(jnp.float32(yaw))
        direction = jnp.asarray([np.cos(az), np.sin(az), 0.0], jnp.float32)
        axis = np.asarray(pouring_expert.tilt_axis(rot, direction))
        np.testing.assert_allclose(np.linalg.norm(axis), 1.0, atol=1e-5)
        assert abs(axis[2]) < 1e-6 and abs(abs(axis @ np.asarray(rot[:, 0])) - 1.0) < 1e-5
        assert np.cross([0.0, 0.0, 1.0], axis) @ np.asarray(direction) >= 0.0
        level = np.asarray(pouring_expert.level_frame(rot))
        np.testing.assert_allclose(level, np.asarray(rot), atol=1e-5)
        tilted = np.asarray(axis_angle_to_matrix(jnp.asarray(pouring_expert.TILT_GOAL * axis)) @ level)
        np.testing.assert_allclose(math.acos(-tilted[2, 2]), pouring_expert.TILT_GOAL, atol=1e-4)
        np.testing.assert_allclose(tilted[:, 0], level[:, 0], atol=1e-5)  # the tool x axis stays put
