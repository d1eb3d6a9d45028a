"""Keypoint selection, rigid tracking, occlusion and the motion filter, in a small MJX scene."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from gfrl_jax.camera import project
from gfrl_jax.keypoints import (
    Keypoints,
    keypoints_world,
    motion_filter,
    object_bbox_uv,
    select_keypoints,
    track,
    visibility,
)

W, H = 160, 120
BOX_HALF = np.array([0.05, 0.04, 0.05])
KNOB_POS, KNOB_R = np.array([0.0, 0.0, 0.065]), 0.02
NUM, GRID = 48, 16
CAM_POS = np.array([0.6, 0.05, 0.35])


def _look_at_xyaxes(pos, target):
    fwd = np.asarray(target, float) - pos
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(-fwd, x)
    return " ".join(f"{v:.6f}" for v in np.concatenate([x, y]))


XML = f"""
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" rgba="0.8 0.8 0.8 1"/>
    <geom name="occluder" type="box" pos="0.3 0.03 0.2" size="0.005 0.008 0.03" rgba="0 1 0 1"/>
    <camera name="cam" pos="{CAM_POS[0]} {CAM_POS[1]} {CAM_POS[2]}"
            xyaxes="{_look_at_xyaxes(CAM_POS, (0.0, 0.0, 0.05))}" fovy="45"/>
    <body name="obj" pos="0 0 0.05">
      <freejoint/>
      <geom name="box" type="box" size="{BOX_HALF[0]} {BOX_HALF[1]} {BOX_HALF[2]}" rgba="1 0 0 1"/>
      <geom name="knob" type="sphere" size="{KNOB_R}" pos="{KNOB_POS[0]} {KNOB_POS[1]} {KNOB_POS[2]}"
            rgba="0 0 1 1"/>
    </body>
    <body name="buried" pos="0 0.1 -0.3">
      <geom name="buried" type="sphere" size="0.02" rgba="1 1 0 1"/>
    </body>
  </worldbody>
</mujoco>"""


class Scene:
    def __init__(self):
        self.m = mujoco.MjModel.from_xml_string(XML)
        self.mx = mjx.put_model(self.m)
        gid = functools.partial(mujoco.mj_name2id, self.m, mujoco.mjtObj.mjOBJ_GEOM)
        self.obj_geoms = (gid("box"), gid("knob"))
        self.buried = gid("buried")
        self.body = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, "obj")
        self.d0, self.dx0 = self.data(np.array([0.0, 0.0, 0.05]), np.array([1.0, 0, 0, 0]))

    def data(self, pos, quat):
        d = mujoco.MjData(self.m)
        d.qpos[:3] = pos
        d.qpos[3:7] = quat / np.linalg.norm(quat)
        mujoco.mj_forward(self.m, d)
        return d, mjx.put_data(self.m, d)


@pytest.fixture(scope="module")
def scene():
    return Scene()


@pytest.fixture(scope="module")
def select(scene):
    return jax.jit(
        lambda dx, key: select_keypoints(
            scene.mx, dx, 0, scene.obj_geoms, key, num_points=NUM, grid=GRID, width=W, height=H
        )
    )


@pytest.fixture(scope="module")
def kp(scene, select):
    return select(scene.dx0, jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def moved(scene):
    """The object shifted and turned so that the occluder hides part of it."""
    ang = 0.5
    quat = np.array([np.cos(ang / 2), 0.3 * np.sin(ang / 2), 0.0, np.sin(ang / 2)])
    return scene.data(np.array([0.02, 0.06, 0.07]), quat)


def _surface_distance(local: np.ndarray) -> np.ndarray:
    """Distance of body-frame points to the surface of the union of box and knob (float64)."""
    q = np.abs(local) - BOX_HALF
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(np.max(q, axis=-1), 0.0)
    d_box = outside + inside  # signed distance to the box
    d_knob = np.linalg.norm(local - KNOB_POS, axis=-1) - KNOB_R
    sdf_union = np.minimum(d_box, d_knob)
    return np.abs(sdf_union)


def _to_body(d, body, world):
    return (np.asarray(world, np.float64) - d.xpos[body]) @ d.xmat[body].reshape(3, 3)


def _ref_visible(scene, d, points, tol=2e-3):
    """Reference occlusion test with MuJoCo's C ray caster."""
    out = []
    geomid = np.zeros(1, np.int32)
    for p in np.asarray(points, np.float64):
        vec = p - d.cam_xpos[0]
        rng = np.linalg.norm(vec)
        dist = mujoco.mj_ray(scene.m, d, d.cam_xpos[0], vec / rng, None, 1, -1, geomid)
        out.append(int(geomid[0]) in scene.obj_geoms and dist >= rng - tol)
    return np.array(out)


def test_keypoints_on_surface_and_in_bbox(scene, kp):
    assert isinstance(kp, Keypoints)
    assert kp.local.shape == (NUM, 3) and kp.valid.shape == (NUM,) and kp.valid.dtype == bool
    assert bool(jnp.all(kp.valid))
    world = keypoints_world(scene.dx0, kp)
    assert np.max(_surface_distance(_to_body(scene.d0, scene.body, world))) < 1e-4
    box = np.asarray(object_bbox_uv(scene.mx, scene.dx0, 0, scene.obj_geoms, W, H))
    assert 0 <= box[0] < box[2] <= W and 0 <= box[1] < box[3] <= H
    uv, depth = project(scene.mx, scene.dx0, 0, world, W, H)
    uv = np.asarray(uv)
    assert np.all(np.asarray(depth) > 0)
    assert np.all(uv >= box[:2] - 1e-3) and np.all(uv <= box[2:] + 1e-3)
    # Without replacement: enough hits for 48 points out of 256 rays, so no duplicates.
    assert len(np.unique(np.asarray(kp.local).round(6), axis=0)) == NUM
    # Both geoms of the object get points (the knob sits on top, in view).
    dist_knob = np.abs(np.linalg.norm(np.asarray(kp.local) - KNOB_POS, axis=-1) - KNOB_R)
    assert 0 < np.sum(dist_knob < 1e-4) < NUM


def test_bbox_contains_all_surface_projections(scene):
    """Every visible surface point, found by dense C ray casting, projects inside the box."""
    box = np.asarray(object_bbox_uv(scene.mx, scene.dx0, 0, scene.obj_geoms, W, H))
    d = scene.d0
    geomid = np.zeros(1, np.int32)
    rot = d.cam_xmat[0].reshape(3, 3)
    f = 0.5 * H / np.tan(np.deg2rad(scene.m.cam_fovy[0]) / 2)
    hits = []
    for v in np.arange(0.5, H, 2.0):
        for u in np.arange(0.5, W, 2.0):
            ray = rot @ np.array([(u - W / 2) / f, -(v - H / 2) / f, -1.0])
            if mujoco.mj_ray(scene.m, d, d.cam_xpos[0], ray, None, 1, -1, geomid) >= 0:
                if int(geomid[0]) in scene.obj_geoms:
                    hits.append((u, v))
    hits = np.array(hits)
    assert len(hits) > 20
    assert np.all(hits >= box[:2] - 1e-3) and np.all(hits <= box[2:] + 1e-3)
    # And the box is not loose: the hits span most of it (the bound is an oriented box).
    assert np.all(hits.max(0) - hits.min(0) > 0.6 * (box[2:] - box[:2]))


def test_keypoints_move_rigidly(scene, kp, moved):
    d1, dx1 = moved
    world0 = np.asarray(keypoints_world(scene.dx0, kp), np.float64)
    world1 = np.asarray(keypoints_world(dx1, kp), np.float64)
    ref1 = np.asarray(kp.local, np.float64) @ d1.xmat[scene.body].reshape(3, 3).T + d1.xpos[scene.body]
    np.testing.assert_allclose(world1, ref1, atol=1e-5)
    assert np.max(np.abs(world1 - world0)) > 0.02
    # Pairwise distances are preserved, and the points still lie on the moved object's surface.
    pd0 = np.linalg.norm(world0[:, None] - world0[None], axis=-1)
    pd1 = np.linalg.norm(world1[:, None] - world1[None], axis=-1)
    np.testing.assert_allclose(pd1, pd0, atol=1e-5)
    assert np.max(_surface_distance(_to_body(d1, scene.body, world1))) < 1e-4
    # Projection after the move equals the camera reference on the recomputed world points.
    uv1, _ = project(scene.mx, dx1, 0, jnp.asarray(world1, jnp.float32), W, H)
    tr = jax.jit(lambda dx: track(scene.mx, dx, 0, scene.obj_geoms, kp, W, H))(dx1)
    np.testing.assert_allclose(tr[:, :2], uv1, atol=1e-3)


def test_visibility_matches_c_ray_caster(scene, kp, moved):
    d1, dx1 = moved
    vis_fn = jax.jit(lambda dx, p: visibility(scene.mx, dx, 0, p, scene.obj_geoms))
    # At selection time every chosen point is the first hit of its ray: all visible.
    world0 = keypoints_world(scene.dx0, kp)
    assert bool(jnp.all(vis_fn(scene.dx0, world0)))
    # Hand-made points in the rest pose: the front face (+x, towards the camera) behind the
    # occluder and beside it, and the back face (hidden by the box itself).
    c, occ = CAM_POS, np.array([0.3, 0.03, 0.2])
    s = (BOX_HALF[0] - c[0]) / (occ[0] - c[0])  # the camera→occluder line meets x = +half here
    behind = c + s * (occ - c)  # on the front face, straight behind the occluder's centre
    beside = np.array([BOX_HALF[0], -0.03, 0.05])
    back = np.array([-BOX_HALF[0], 0.0, 0.05])
    pts = np.stack([behind, beside, back])
    got = np.asarray(vis_fn(scene.dx0, jnp.asarray(pts, jnp.float32)))
    np.testing.assert_array_equal(got, [False, True, False])
    np.testing.assert_array_equal(got, _ref_visible(scene, scene.d0, pts))
    # After the move some keypoints hide behind the occluder or the box itself.
    world1 = np.asarray(keypoints_world(dx1, kp))
    got1 = np.asarray(vis_fn(dx1, jnp.asarray(world1)))
    np.testing.assert_array_equal(got1, _ref_visible(scene, d1, world1))
    assert 0 < got1.sum() < NUM


def test_select_keypoints_keys(scene, select, kp):
    again = select(scene.dx0, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(again.local, kp.local)
    other = select(scene.dx0, jax.random.PRNGKey(1))
    assert not np.allclose(other.local, kp.local)
    keys = jax.random.split(jax.random.PRNGKey(2), 3)
    batched = jax.jit(jax.vmap(select, in_axes=(None, 0)))(scene.dx0, keys)
    assert batched.local.shape == (3, NUM, 3)
    np.testing.assert_allclose(batched.local[1], select(scene.dx0, keys[1]).local, atol=1e-6)


def test_zero_hits_gives_invalid_finite_points(scene):
    kp0 = select_keypoints(
        scene.mx,
        scene.dx0,
        0,
        (scene.buried,),
        jax.random.PRNGKey(0),
        num_points=8,
        grid=4,
        width=W,
        height=H,
    )
    assert kp0.local.shape == (8, 3)
    assert not bool(jnp.any(kp0.valid))
    assert bool(jnp.all(jnp.isfinite(kp0.local)))
    tr = track(scene.mx, scene.dx0, 0, (scene.buried,), kp0, W, H)
    np.testing.assert_array_equal(tr[:, 2], 0.0)


def test_few_hits_sample_with_replacement_covering_every_hit(scene):
    grid, num = 3, 16
    kp3 = select_keypoints(
        scene.mx,
        scene.dx0,
        0,
        scene.obj_geoms,
        jax.random.PRNGKey(4),
        num_points=num,
        grid=grid,
        width=W,
        height=H,
    )
    # Reference: the same 3 x 3 lattice cast with MuJoCo's C ray caster.
    d = scene.d0
    box = np.asarray(object_bbox_uv(scene.mx, scene.dx0, 0, scene.obj_geoms, W, H), np.float64)
    rot = d.cam_xmat[0].reshape(3, 3)
    f = 0.5 * H / np.tan(np.deg2rad(scene.m.cam_fovy[0]) / 2)
    geomid = np.zeros(1, np.int32)
    hits = []
    for j in range(grid):
        for i in range(grid):
            u = box[0] + (i + 0.5) / grid * (box[2] - box[0])
            v = box[1] + (j + 0.5) / grid * (box[3] - box[1])
            ray = rot @ np.array([(u - W / 2) / f, -(v - H / 2) / f, -1.0])
            ray /= np.linalg.norm(ray)
            dist = mujoco.mj_ray(scene.m, d, d.cam_xpos[0], ray, None, 1, -1, geomid)
            if dist >= 0 and int(geomid[0]) in scene.obj_geoms:
                hits.append(_to_body(d, scene.body, d.cam_xpos[0] + dist * ray))
    hits = np.array(hits)
    assert 0 < len(hits) < num
    assert bool(jnp.all(kp3.valid))
    local = np.asarray(kp3.local)
    # Every point is one of the hits, and every hit is used.
    dmat = np.linalg.norm(local[:, None] - hits[None], axis=-1)
    assert np.max(np.min(dmat, axis=1)) < 1e-4
    assert np.max(np.min(dmat, axis=0)) < 1e-4


def test_track_flags_and_vmap(scene, kp, moved):
    d1, dx1 = moved
    far, dx_far = scene.data(np.array([0.0, 3.0, 0.05]), np.array([1.0, 0, 0, 0]))  # out of the image
    batched = jax.tree.map(lambda *x: jnp.stack(x), scene.dx0, dx1, dx_far)
    fn = jax.jit(jax.vmap(lambda dx: track(scene.mx, dx, 0, scene.obj_geoms, kp, W, H)), donate_argnums=())
    out = np.asarray(fn(batched))
    assert out.shape == (3, NUM, 3)
    np.testing.assert_array_equal(out[0, :, 2], 1.0)
    world1 = np.asarray(keypoints_world(dx1, kp))
    np.testing.assert_array_equal(out[1, :, 2], _ref_visible(scene, d1, world1).astype(np.float32))
    np.testing.assert_array_equal(out[2, :, 2], 0.0)
    assert np.all(np.isfinite(out))
    no_vis = jax.jit(lambda dx: track(scene.mx, dx, 0, scene.obj_geoms, kp, W, H, check_visibility=False))
    np.testing.assert_array_equal(no_vis(dx1)[:, 2], 1.0)  # in view, occlusion not checked
    np.testing.assert_array_equal(no_vis(dx_far)[:, 2], 0.0)


def _ref_motion_filter(uv, thr):
    t_len, n = uv.shape[-3], uv.shape[-2]
    lead = uv.shape[:-3]
    out = np.zeros(lead + (n,), bool)
    for idx in np.ndindex(lead):
        for i in range(n):
            m = 0.0
            for t in range(t_len):
                m = max(m, float(np.hypot(*(uv[idx + (t, i)] - uv[idx + (0, i)]))))
            out[idx + (i,)] = m >= thr
    return out


def test_motion_filter_matches_reference():
    rng = np.random.default_rng(0)
    uv = np.cumsum(rng.normal(scale=12.0, size=(2, 3, 10, 9, 2)), axis=-3).astype(np.float32)
    uv[0, 0, :, 0] = uv[0, 0, 0, 0]  # static point
    uv[0, 0, 5, 1] = uv[0, 0, 0, 1] + np.array([30.0, 40.0])  # exactly 50 px once
    uv[0, 0, 6:, 1] = uv[0, 0, 0, 1]
    uv[0, 0, 1:5, 1] = uv[0, 0, 0, 1]
    got = np.asarray(motion_filter(jnp.asarray(uv)))
    np.testing.assert_array_equal(got, _ref_motion_filter(uv, 50.0))
    assert not got[0, 0, 0] and got[0, 0, 1]
    assert 0 < got.sum() < got.size
    # A visibility channel is ignored; a traced threshold works under jit and vmap.
    with_vis = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,), np.float32)], -1)
    np.testing.assert_array_equal(motion_filter(jnp.asarray(with_vis)), got)
    thr = jnp.array([10.0, 60.0])
    swept = jax.jit(jax.vmap(motion_filter, in_axes=(None, 0)))(jnp.asarray(uv), thr)
    np.testing.assert_array_equal(swept[1], _ref_motion_filter(uv, 60.0))
    np.testing.assert_array_equal(swept[0], _ref_motion_filter(uv, 10.0))


def test_demo_moving_keypoints_name_the_demos_left_without_motion():
    """`gfrl_jax.demos.moving_keypoints`: the moving filter per demo, and which demos keep no keypoint that both
    moves and is seen in the first frame (the flow term of such a demo pays R_δ = 1 whatever the agent does)."""
    from gfrl_jax.demos import moving_keypoints

    flow = np.zeros((3, 5, 4, 3), np.float32)
    flow[..., 2] = 1.0
    flow[0, 3:, 1, 0] = 60.0  # demo 0: keypoint 1 moves 60 px
    flow[1, 2:, 2, 1] = 30.0  # demo 1: only 30 px
    flow[2, 4, 0, 0] = 80.0  # demo 2: keypoint 0 moves, but is not seen in the first frame
    flow[2, 0, 0, 2] = 0.0
    moving, still = moving_keypoints(flow, 50.0)
    np.testing.assert_array_equal(moving, _ref_motion_filter(flow[..., :2], 50.0))
    np.testing.assert_array_equal(still, [False, True, True])
    _, still = moving_keypoints(flow, 20.0)
    np.testing.assert_array_equal(still, [False, False, True])


TWO_BODY_XML = f"""
<mujoco>
  <worldbody>
    <camera name="cam" pos="{CAM_POS[0]} {CAM_POS[1]} {CAM_POS[2]}"
            xyaxes="{_look_at_xyaxes(CAM_POS, (0.0, 0.0, 0.05))}" fovy="45"/>
    <body name="left" pos="0 -0.05 0.05">
      <freejoint/>
      <geom name="left" type="box" size="0.03 0.03 0.03" rgba="1 0 0 1"/>
    </body>
    <body name="right" pos="0 0.05 0.05">
      <joint name="slide" type="slide" axis="1 0 0"/>
      <geom name="right" type="sphere" size="0.03" rgba="0 0 1 1"/>
    </body>
  </worldbody>
</mujoco>"""


def test_keypoints_follow_the_body_of_the_geom_they_hit():
    """An object of two independently moving bodies (a particle cloth, a drawer in a cabinet): each point is
    stored in its own hit body's frame and moves with that body only."""
    m = mujoco.MjModel.from_xml_string(TWO_BODY_XML)
    mx = mjx.put_model(m)
    geoms = (m.geom("left").id, m.geom("right").id)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    kp = select_keypoints(mx, mjx.put_data(m, d), 0, geoms, jax.random.PRNGKey(0), num_points=32, grid=16,
                          width=W, height=H)
    body = np.asarray(kp.body)
    assert set(body.tolist()) == {m.body("left").id, m.body("right").id}
    world0 = np.asarray(keypoints_world(mjx.put_data(m, d), kp))
    # Move only the right body (slide 0.04 m along x) and rotate the left one about z.
    d.qpos[m.jnt_qposadr[m.joint("slide").id]] = 0.04
    d.qpos[3:7] = [np.cos(0.3), 0.0, 0.0, np.sin(0.3)]
    mujoco.mj_forward(m, d)
    world1 = np.asarray(keypoints_world(mjx.put_data(m, d), kp))
    on_right = body == m.body("right").id
    shift = world1[on_right] - world0[on_right]
    np.testing.assert_allclose(shift, np.broadcast_to([0.04, 0, 0], shift.shape), atol=1e-5)
    rot = d.xmat[m.body("left").id].reshape(3, 3)
    ref_left = (world0[~on_right] - [0, -0.05, 0.05]) @ rot.T + d.xpos[m.body("left").id]
    np.testing.assert_allclose(world1[~on_right], ref_left, atol=1e-5)
