"""Camera projection against a NumPy pinhole reference and MuJoCo's own renderer."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from gfrl_jax.camera import pixel_rays, project

SPHERES = np.array([[0.0, 0.0, 0.05], [0.15, -0.1, 0.02], [-0.12, 0.14, 0.1], [0.05, 0.2, 0.18], [-0.2, -0.15, 0.03]])
SIZES = [(320, 240), (180, 260)]  # (width, height), non-square both ways


def _look_at_xyaxes(pos, target, roll_deg):
    fwd = np.asarray(target, float) - pos
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(-fwd, x)  # camera +y (image up), with camera +z = -fwd
    r = np.deg2rad(roll_deg)
    x, y = np.cos(r) * x + np.sin(r) * y, -np.sin(r) * x + np.cos(r) * y
    return " ".join(f"{v:.6f}" for v in np.concatenate([x, y]))


def _xml() -> str:
    pos = np.array([0.9, 0.35, 0.6])
    spheres = "\n".join(
        f'<geom name="s{i}" type="sphere" size="0.012" pos="{p[0]} {p[1]} {p[2]}" rgba="{i % 2} 0.3 0.8 1"/>'
        for i, p in enumerate(SPHERES)
    )
    return f"""
<mujoco>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" pos="0 0 -0.05" rgba="0.8 0.8 0.8 1"/>
    {spheres}
    <camera name="fixed" pos="{pos[0]} {pos[1]} {pos[2]}"
            xyaxes="{_look_at_xyaxes(pos, (0.0, 0.03, 0.07), 17.0)}" fovy="50"/>
    <body name="rig" pos="-0.1 -0.9 0.5">
      <joint name="slide" type="slide" axis="1 0.3 0.2"/>
      <geom type="box" size="0.01 0.01 0.01" contype="0" conaffinity="0" rgba="1 1 1 0"/>
      <camera name="moving" pos="0 0 0.1" euler="75 10 -8" fovy="38"/>
    </body>
  </worldbody>
</mujoco>"""


@pytest.fixture(scope="module")
def scene():
    xml = _xml()
    m = mujoco.MjModel.from_xml_string(xml)
    datas = []
    for q in (0.0, 0.12):
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        datas.append(d)
    mx = mjx.put_model(m)
    dxs = [mjx.put_data(m, d) for d in datas]
    return xml, m, datas, mx, dxs


def _ref_project(m, d, cam, points, width, height):
    """Loop-based pinhole reference (OpenCV-style intrinsics built from fovy), float64."""
    f = 0.5 * height / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
    k = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    rot = d.cam_xmat[cam].reshape(3, 3)
    flip = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera (x right, y up, -z fwd) -> OpenCV (y down, z fwd)
    uv, depth = [], []
    for p in np.asarray(points, np.float64).reshape(-1, 3):
        pc = flip @ rot.T @ (p - d.cam_xpos[cam])
        h = k @ pc
        uv.append(h[:2] / h[2])
        depth.append(pc[2])
    return np.array(uv).reshape(points.shape[:-1] + (2,)), np.array(depth).reshape(points.shape[:-1])


@pytest.mark.parametrize("cam", [0, 1])
@pytest.mark.parametrize("size", SIZES + [(480, 480)])
def test_project_matches_numpy_reference(scene, cam, size):
    _, m, datas, mx, dxs = scene
    rng = np.random.default_rng(cam)
    pts = rng.uniform(-0.3, 0.3, size=(2, 5, 3)) + np.array([0.0, 0.0, 0.1])
    for d, dx in zip(datas, dxs, strict=True):
        uv, depth = project(mx, dx, cam, jnp.asarray(pts, jnp.float32), *size)
        ref_uv, ref_depth = _ref_project(m, d, cam, pts, *size)
        assert uv.shape == (2, 5, 2) and depth.shape == (2, 5)
        np.testing.assert_allclose(uv, ref_uv, rtol=1e-5, atol=2e-3)
        np.testing.assert_allclose(depth, ref_depth, rtol=1e-5, atol=1e-6)


def test_project_jit_vmap_over_data(scene):
    _, m, datas, mx, dxs = scene
    batched = jax.tree.map(lambda *x: jnp.stack(x), *dxs)
    pts = jnp.asarray(SPHERES, jnp.float32)
    f = jax.jit(jax.vmap(lambda dx: project(mx, dx, 1, pts, 320, 240)))
    uv, depth = f(batched)
    assert uv.shape == (2, len(SPHERES), 2)
    for i, d in enumerate(datas):
        ref_uv, ref_depth = _ref_project(m, d, 1, SPHERES, 320, 240)
        np.testing.assert_allclose(uv[i], ref_uv, rtol=1e-5, atol=2e-3)
        np.testing.assert_allclose(depth[i], ref_depth, rtol=1e-5, atol=1e-6)
    # The moving camera really moved between the two data.
    assert float(jnp.max(jnp.abs(uv[0] - uv[1]))) > 1.0


def test_behind_camera_is_finite_and_negative_depth(scene):
    _, m, datas, mx, dxs = scene
    c = datas[0].cam_xpos[0]
    back = datas[0].cam_xmat[0].reshape(3, 3)[:, 2]  # camera +z points backwards
    pts = jnp.asarray(np.stack([c + 0.5 * back, c, c + 0.3 * back + [0.1, 0, 0]]), jnp.float32)
    uv, depth = project(mx, dxs[0], 0, pts)
    assert np.all(np.isfinite(np.asarray(uv))) and np.all(np.isfinite(np.asarray(depth)))
    assert np.all(np.asarray(depth) <= 0.0)


@pytest.mark.parametrize("cam", [0, 1])
def test_pixel_rays_round_trip(scene, cam):
    _, m, datas, mx, dxs = scene
    w, h = 180, 260
    rng = np.random.default_rng(5)
    uv = jnp.asarray(rng.uniform([0, 0], [w, h], size=(3, 4, 2)), jnp.float32)
    origin, dirs = pixel_rays(mx, dxs[1], cam, uv, w, h)
    assert origin.shape == (3,) and dirs.shape == (3, 4, 3)
    np.testing.assert_allclose(jnp.linalg.norm(dirs, axis=-1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(origin, datas[1].cam_xpos[cam], rtol=1e-6)
    for s in (0.3, 1.7):
        back, depth = project(mx, dxs[1], cam, origin + s * dirs, w, h)
        np.testing.assert_allclose(back, uv, atol=2e-3)
        assert np.all(np.asarray(depth) > 0)
    # And the other way round: a point's ray points at it.
    pts = jnp.asarray(SPHERES, jnp.float32)
    puv, _ = project(mx, dxs[1], cam, pts, w, h)
    _, pd = pixel_rays(mx, dxs[1], cam, puv, w, h)
    want = (pts - origin) / jnp.linalg.norm(pts - origin, axis=-1, keepdims=True)
    np.testing.assert_allclose(pd, want, atol=1e-5)


_RENDER_SCRIPT = textwrap.dedent(
    """
    import os, sys
    os.environ["MUJOCO_GL"] = "osmesa"
    import mujoco, numpy as np
    xml_path, out_path = sys.argv[1], sys.argv[2]
    sizes = [tuple(int(v) for v in s.split("x")) for s in sys.argv[3:]]
    m = mujoco.MjModel.from_xml_path(xml_path)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    out = {}
    for w, h in sizes:
        r = mujoco.Renderer(m, height=h, width=w)
        try:
            r.enable_segmentation_rendering()
            r.update_scene(d, camera=0)
            out[f"{w}x{h}"] = r.render()[..., 0].copy()
        finally:
            r.close()
    np.savez(out_path, **out)
    """
)


@pytest.fixture(scope="module")
def segmentation(scene, tmp_path_factory):
    xml = scene[0]
    tmp = tmp_path_factory.mktemp("render")
    (tmp / "scene.xml").write_text(xml)
    (tmp / "render.py").write_text(_RENDER_SCRIPT)
    out = tmp / "seg.npz"
    env = dict(os.environ, MUJOCO_GL="osmesa")
    args = [str(tmp / "scene.xml"), str(out)] + [f"{w}x{h}" for w, h in SIZES]
    proc = subprocess.run(
        [sys.executable, str(tmp / "render.py"), *args], env=env, capture_output=True, text=True, timeout=120
    )
    if proc.returncode != 0 or not out.exists():
        pytest.skip(f"MuJoCo offscreen rendering (MUJOCO_GL=osmesa) unavailable: {proc.stderr[-500:]}")
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("size", SIZES)
def test_project_matches_mujoco_renderer(scene, segmentation, size):
    """Each sphere's segmentation-pixel centroid matches its projected centre (< 0.4 px)."""
    _, m, _, mx, dxs = scene
    w, h = size
    seg = segmentation[f"{w}x{h}"]
    assert seg.shape == (h, w)
    uv, depth = project(mx, dxs[0], 0, jnp.asarray(SPHERES, jnp.float32), w, h)
    for i in range(len(SPHERES)):
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"s{i}")
        rows, cols = np.nonzero(seg == gid)
        assert rows.size > 10, f"sphere {i} not visible"
        centroid = np.array([cols.mean() + 0.5, rows.mean() + 0.5])  # pixel centres at +0.5
        assert depth[i] > 0
        # Measured error here is under 0.2 px; 0.4 px also catches a half-pixel convention slip.
        np.testing.assert_allclose(uv[i], centroid, atol=0.4, err_msg=f"sphere {i}")
