"""Pivoting-specific checks (the shared contract is tests/test_tasks.py): the ranges of `sample_init` and the
placement it encodes, the block and the wall in camera 0's view over the whole randomisation range (lying at
reset and standing at the wall), and the success / subgoal / d_grip test on hand-made states against a
host-side NumPy + MuJoCo (C) reference. One jitted function (forward + metrics) for the module."""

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
from envs import pivoting as pv  # noqa: E402
from gfrl_jax import project  # noqa: E402

CORNERS = np.array(list(itertools.product((-1, 1), repeat=3)), np.float64) * np.asarray(pv.BLOCK_HALF)


@pytest.fixture(scope="module")
def env():
    return envs.make("pivoting", num_keypoints=32)


def quat_yaw_pitch(yaw: float, pitch: float) -> np.ndarray:
    """(w, x, y, z) of Rz(yaw) Rx(pitch)."""
    qz = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    qx = np.array([np.cos(pitch / 2), np.sin(pitch / 2), 0.0, 0.0])
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, qz, qx)
    return out


def rot_of(quat: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(quat, np.float64))
    return m.reshape(3, 3)


def test_config_validation():
    with pytest.raises(ValueError, match="upright_angle"):
        pv.PivotingConfig(upright_angle=2.0)
    with pytest.raises(ValueError, match="rest_speed"):
        pv.PivotingConfig(rest_speed=0.0)


def test_sample_init_ranges_and_placement(env):
    inits = np.asarray(jax.vmap(env.sample_init)(jax.random.split(jax.random.PRNGKey(0), 512)))
    for i, (lo, hi) in enumerate((pv.BLOCK_X, pv.GAP, pv.YAW, pv.WALL_Y)):
        assert np.all((inits[:, i] >= lo) & (inits[:, i] <= hi)), i
        assert inits[:, i].max() - inits[:, i].min() > 0.8 * (hi - lo), i  # the range is covered
    # The placement: the block lies flat, its nearest point `gap` from the wall (NumPy reference).
    d = env.place(mjx.put_data(env.mj_model, mujoco.MjData(env.mj_model)), jnp.asarray(inits[0]))
    q = np.asarray(d.qpos[env._block_qadr:env._block_qadr + 7], np.float64)
    corners = q[:3] + CORNERS @ rot_of(q[3:]).T
    np.testing.assert_allclose(corners[:, 2].min(), 0.0, atol=1e-6)
    np.testing.assert_allclose(inits[0, 3] - corners[:, 1].max(), inits[0, 1], atol=1e-6)
    np.testing.assert_allclose(np.asarray(d.mocap_pos[env._wall_mocap, 1]), inits[0, 3], atol=1e-7)


def standing_corners(x: float, wall_y: float) -> np.ndarray:
    """``[8, 3]`` corners of the block standing on its near end face against the wall (the goal)."""
    hx, hy, hz = pv.BLOCK_HALF
    centre = np.array([x, wall_y - hz, hy])
    return centre + CORNERS @ rot_of(quat_yaw_pitch(0.0, -0.5 * np.pi)).T


def test_in_view_over_the_range(env):
    m = env.mj_model
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    dx = mjx.put_data(m, data)
    points = []
    for x, gap, yaw, wall in itertools.product(pv.BLOCK_X, pv.GAP, pv.YAW, pv.WALL_Y):
        init = jnp.array([x, gap, yaw, wall], jnp.float32)
        y = float(env.block_centre_y(init))
        lying = np.array([x, y, pv.BLOCK_HALF[2]]) + CORNERS @ rot_of(quat_yaw_pitch(yaw, 0.0)).T
        points += [lying, standing_corners(x, wall)]
        # the wall behind the block, up to the standing block's height
        points.append(np.array([[x + sx * 0.1, wall, z] for sx in (-1, 1) for z in (0.0, 0.2)]))
    uv, depth = project(env.mjx_model, dx, env.camera_id, jnp.asarray(np.concatenate(points), jnp.float32))
    uv, depth = np.asarray(uv), np.asarray(depth)
    assert np.all(depth > 0)
    assert np.all((uv > 10) & (uv < env.config.image_size - 10)), (uv.min(0), uv.max(0))


def reference_metrics(env, cfg, qpos_block, qvel_block, wall_y):
    """Host-side reference of `task_metrics`: NumPy on the pose, MuJoCo (C) collision for the pad contact."""
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[env._arm_qadr] = env.home_qpos
    data.qpos[env._finger_qadr] = 0.0
    data.qpos[env._block_qadr:env._block_qadr + 7] = qpos_block
    data.qvel[env._block_dadr:env._block_dadr + 6] = qvel_block
    data.mocap_pos[env._wall_mocap] = [pv.WALL_X, wall_y, pv.WALL_HALF[1]]
    mujoco.mj_forward(m, data)
    rot = rot_of(qpos_block[3:])
    corners = qpos_block[:3] + CORNERS @ rot.T
    pads = {m.geom(p).id for p in pv.PADS}
    block = m.geom("block").id
    con = data.contact
    touching = any(
        {int(g1), int(g2)} & pads and block in (g1, g2) and dist < cfg.contact_distance
        for g1, g2, dist in zip(con.geom1[: data.ncon], con.geom2[: data.ncon], con.dist[: data.ncon], strict=True)
    )
    success = (abs(rot[2, 1]) >= np.cos(cfg.upright_angle) and corners[:, 2].min() < cfg.floor_height
               and corners[:, 1].max() >= wall_y - cfg.wall_distance
               and np.linalg.norm(qvel_block[:3]) < cfg.rest_speed and np.linalg.norm(qvel_block[3:]) < cfg.rest_spin
               and not touching)
    push = qpos_block[:3] - pv.BLOCK_HALF[1] * rot[:, 1]
    d_grip = np.linalg.norm(data.site_xpos[env.tcp_id] - push)
    return float(success), float(touching), d_grip, data


def hand_made_cases(env):
    """(name, block qpos [7], block qvel [6], wall y) of lying, standing, tilted, lifted, moving, touched blocks."""
    hx, hy, hz = pv.BLOCK_HALF
    wall = 0.2
    x = 0.55
    lying = np.array([x, wall - 0.03 - hy, hz, *quat_yaw_pitch(0.0, 0.0)])

    def standing(tilt=0.0, dist=0.0, lift=0.0, at_x=x, wall_y=wall):
        q = quat_yaw_pitch(0.0, -0.5 * np.pi + tilt)
        corners = CORNERS @ rot_of(q).T
        centre = np.array([at_x, wall_y - dist - corners[:, 1].max(), lift - corners[:, 2].min()])
        return np.concatenate([centre, q])

    # A standing block under the home tcp: its top face meets the fingers' pads.
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[env._arm_qadr] = env.home_qpos
    data.qpos[env._finger_qadr] = 0.0
    mujoco.mj_forward(m, data)
    pad_bottom = min(data.geom_xpos[m.geom(p).id][2] for p in pv.PADS) - 0.02 - 0.01
    tcp = data.site_xpos[env.tcp_id]
    under = standing(at_x=tcp[0], wall_y=tcp[1] + hz)
    under[2] += pad_bottom - 2 * hy + 0.004
    still = np.zeros(6)
    return [
        ("lying", lying, still, wall),
        ("standing", standing(), still, wall),
        ("tilted 10 deg", standing(tilt=np.deg2rad(10.0), dist=0.005), still, wall),
        ("tilted 20 deg", standing(tilt=np.deg2rad(20.0), dist=0.005), still, wall),
        ("5 cm from the wall", standing(dist=0.05), still, wall),
        ("lifted 3 cm", standing(lift=0.03), still, wall),
        ("moving", standing(), np.array([0.0, -0.1, 0.0, 0.0, 0.0, 0.0]), wall),
        ("spinning", standing(), np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]), wall),
        ("touched by a pad", under, still, tcp[1] + hz),
    ]


def test_metrics_match_reference(env):
    cfg = env.config
    cases = hand_made_cases(env)
    q = jnp.asarray(np.stack([c[1] for c in cases]), jnp.float32)
    v = jnp.asarray(np.stack([c[2] for c in cases]), jnp.float32)
    w = jnp.asarray(np.array([c[3] for c in cases]), jnp.float32)
    d0 = mjx.put_data(env.mj_model, mujoco.MjData(env.mj_model))
    d0 = d0.replace(qpos=d0.qpos.at[env._arm_qadr].set(env.home_qpos))

    @jax.jit
    @jax.vmap
    def metrics(qb, vb, wall_y):
        d = d0.replace(qpos=d0.qpos.at[env._block_qadr:env._block_qadr + 7].set(qb),
                       qvel=d0.qvel.at[env._block_dadr:env._block_dadr + 6].set(vb),
                       mocap_pos=d0.mocap_pos.at[env._wall_mocap].set(
                           jnp.stack([jnp.float32(pv.WALL_X), wall_y, jnp.float32(pv.WALL_HALF[1])])))
        return env.task_metrics(mjx.forward(env.mjx_model, d), {})

    success, subgoal, d_grip = (np.asarray(a) for a in metrics(q, v, w))
    expected = {"standing": 1.0, "tilted 10 deg": 1.0}
    for i, (name, qb, vb, wall_y) in enumerate(cases):
        ref_s, ref_g, ref_d, _ = reference_metrics(env, cfg, qb, vb, wall_y)
        assert success[i] == ref_s == expected.get(name, 0.0), name
        assert subgoal[i] == ref_g, name
        np.testing.assert_allclose(d_grip[i], ref_d, atol=1e-4, err_msg=name)
    assert subgoal[-1] == 1.0 and subgoal[:-1].sum() == 0.0
