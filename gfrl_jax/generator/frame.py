"""The generator's first-frame image: a small depth + segmentation picture ray-cast on device from the task camera.

The paper conditions its flow generator on the first RGB frame (SPEC.md §1, item 2). A photographic image is
neither needed nor cheap inside a compiled RL loop, so (ours) the simulator renders what the image is used for,
the layout of the scene, by casting one ``mjx.ray`` per pixel from the task camera at every reset:

====  ====================================================================================================
ch.   content (float32)
====  ====================================================================================================
0     normalised depth: the first hit's distance along the camera's viewing axis (the ``depth`` of
      :func:`gfrl_jax.project`), mapped ``clip((z − DEPTH_NEAR) / (DEPTH_FAR − DEPTH_NEAR), 0, 1)``; a ray that
      hits nothing reads 1
1     object mask: 1 where the first hit is one of the task's ``object_geoms`` (the tracked object)
2     other mask: 1 where the first hit is any other geom that is not background (the robot, a plate, a
      bowl, a cabinet, a wall: everything the flow depends on besides the object itself)
====  ====================================================================================================

Background = the static geoms of the world body (body 0: the table plane and the table boxes of both scenes),
given by :func:`background_geoms`; rays that hit the background or nothing have both masks 0.

Pixel convention: pixel ``(row i, column j)`` of the ``size × size`` image is the ray through the pixel centre
``(u, v) = (j + 0.5, i + 0.5)`` of a ``size``-pixel camera image (:func:`gfrl_jax.pixel_rays`, the inverse of
:func:`gfrl_jax.project`), i.e. through ``((j + 0.5) · 480 / size, (i + 0.5) · 480 / size)`` in the 480-px
coordinates of the flows; the same grid that ``mujoco.Renderer(model, size, size)`` renders. Geoms whose
alpha is 0 are invisible to ``mjx.ray`` (and to the renderer). Depth range (ours, measured on camera 0 of the
Im2Flow2Act scene: the table is seen from 0.61 m at the bottom row to 2.2 m at the top row): DEPTH_NEAR = 0.3 m,
DEPTH_FAR = 2.5 m. Checked against the host: ``mujoco.mj_ray`` through the same pixels and the segmentation
renderer (``mujoco.Renderer``) agree with every pixel's class at 32 × 32 on PickNPlace (tests/test_generator.py).

Object crop (``GeneratorConfig.object_crop``, ours): a second ``size × size`` picture with the same channels,
ray-cast through a square window of the 480-px image around the initial keypoints (:func:`crop_window`: the
keypoints' bounding box, its longer side × ``CROP_MARGIN``, at least ``2 · CROP_MIN_HALF_PX`` wide), stacked
after the full frame's channels (``[size, size, 6]``). At 64 px the full frame gives the mug about 10 × 10
pixels and its handle one or two, too few to read the mug's yaw, which decides which way Pouring's expert tilts
it. Measured (RESULTS.md, issue 5, ``experiments/tilt_probe.py``): a small CNN predicts the tilt direction of
held-out scenes at 0.93 from the crop and 0.62 from the frame (the majority rate 0.61). The crop samples the
object at about 1.5–2 px of the 480-px image per pixel, for ``size²`` more rays per reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from gfrl_jax import keypoints as gkp
from gfrl_jax.camera import pixel_rays

DEPTH_NEAR = 0.3
DEPTH_FAR = 2.5
NUM_CHANNELS = 3
CROP_MARGIN = 1.4  # the crop window's side / the keypoints' bounding-box side (the longer one)
CROP_MIN_HALF_PX = 24.0  # the crop window's smallest half side (px of the 480-px image)
# Per-geom class of the lookup table built by :func:`_geom_classes`.
_BACKGROUND, _OBJECT, _OTHER = 0, 1, 2


def background_geoms(model: mujoco.MjModel | mjx.Model) -> tuple[int, ...]:
    """The static scenery of a scene: ids of the geoms on the world body (body 0), e.g. the table plane."""
    return tuple(int(i) for i in np.flatnonzero(np.asarray(model.geom_bodyid) == 0))


def _geom_classes(ngeom: int, object_geoms: tuple[int, ...], background: tuple[int, ...]) -> np.ndarray:
    """``[ngeom + 1]`` int32 class per geom id, the last entry (index −1) for a miss (background)."""
    cls = np.full(ngeom + 1, _OTHER, np.int32)
    cls[list(background)] = _BACKGROUND
    cls[list(object_geoms)] = _OBJECT
    cls[-1] = _BACKGROUND
    return cls


def pixel_grid(size: int) -> np.ndarray:
    """``[size, size, 2]`` float32 pixel centres ``(u, v) = (j + 0.5, i + 0.5)`` of a ``size``-px image."""
    c = np.arange(size, dtype=np.float32) + 0.5
    u, v = np.meshgrid(c, c, indexing="xy")
    return np.stack([u, v], axis=-1)


def crop_window(kp_uv0: jax.Array) -> jax.Array:
    """``[3]`` float32 ``(u_c, v_c, half)``: the object crop's square window (module docstring) around the
    keypoints ``kp_uv0 [N, 2]`` (px of the 480-px image): the bounding-box centre and half the longer side
    × ``CROP_MARGIN``, at least ``CROP_MIN_HALF_PX``."""
    kp = jnp.asarray(kp_uv0, jnp.float32)
    lo, hi = jnp.min(kp, axis=0), jnp.max(kp, axis=0)
    half = jnp.maximum(0.5 * CROP_MARGIN * jnp.max(hi - lo), CROP_MIN_HALF_PX)
    return jnp.concatenate([0.5 * (lo + hi), half[None]])


def crop_coordinates(kp_uv0: jax.Array) -> jax.Array:
    """``[N, 2]``: the keypoints ``kp_uv0 [N, 2]`` (px) in the unit square of the object crop taken around all
    N of them (:func:`crop_window`), the inverse of the window mapping of :func:`render_frame`: crop pixel
    ``(j + 0.5, i + 0.5)`` of a ``size``-px crop sits at ``((j + 0.5) / size, (i + 0.5) / size)``. Training's
    point subsets only mask rows, so over all rows the window stays that of the rendered crop."""
    kp = jnp.asarray(kp_uv0, jnp.float32)
    w = crop_window(kp)
    return 0.5 + 0.5 * (kp - w[:2]) / w[2]


def render_frame(
    mx: mjx.Model,
    dx: mjx.Data,
    camera: int,
    object_geoms: tuple[int, ...],
    size: int = 64,
    background: tuple[int, ...] | None = None,
    window: jax.Array | None = None,
    image_px: int = 480,
) -> jax.Array:
    """Ray-casts the ``size × size`` depth + segmentation image of camera ``camera`` (module docstring).

    Pure and jittable; vmap it over envs (``dx``). Cost: ``size²`` calls of ``mjx.ray``, each testing every
    visible geom of the scene.

    Args:
      mx: MJX model.
      dx: MJX data after forward kinematics (reads ``cam_xpos``, ``cam_xmat``, ``geom_xpos``, ``geom_xmat``).
      camera: camera id (static int), e.g. ``env.camera_id``.
      object_geoms: the tracked object's geom ids (static tuple), e.g. ``env._geom_ids``.
      size: image side in pixels (static).
      background: static ids of the background geoms; None: those of the world body, as
        :func:`background_geoms` (``mx`` must then be concrete, not traced, as ``mjx.ray`` needs anyway).
      window: None for the whole camera image, or ``(u_c, v_c, half) [3]`` (:func:`crop_window`): the square
        ``[u_c ± half] × [v_c ± half]`` of the ``image_px``-px image, ``size`` pixels a side.
      image_px: the side of the camera image the window is given in.

    Returns:
      ``[size, size, 3]`` float32: normalised depth, object mask, other mask (values in [0, 1]).
    """
    uv = pixel_grid(size).reshape(-1, 2)
    if window is None:
        origin, dirs = pixel_rays(mx, dx, camera, uv, size, size)
    else:
        w = jnp.asarray(window, jnp.float32)
        uv = w[:2] + (uv * (2.0 / size) - 1.0) * w[2]  # pixel centres in image_px px (crop_coordinates⁻¹)
        origin, dirs = pixel_rays(mx, dx, camera, uv, image_px, image_px)
    dist, gid = gkp._cast(mx, dx, origin, dirs)  # [S², ]
    hit = gid >= 0
    axis = -dx.cam_xmat[camera].reshape(3, 3)[:, 2]  # the viewing direction (camera −z) in world coordinates
    z = dist * (dirs @ axis)  # distance along the viewing axis
    depth = jnp.where(hit, jnp.clip((z - DEPTH_NEAR) / (DEPTH_FAR - DEPTH_NEAR), 0.0, 1.0), 1.0)
    if background is None:
        background = background_geoms(mx)
    classes = jnp.asarray(_geom_classes(int(mx.ngeom), tuple(object_geoms), tuple(background)))
    cls = classes[jnp.where(hit, gid, -1)]
    img = jnp.stack([depth, (cls == _OBJECT).astype(jnp.float32), (cls == _OTHER).astype(jnp.float32)], axis=-1)
    return img.reshape(size, size, NUM_CHANNELS).astype(jnp.float32)


def env_frame(env, d: mjx.Data, size: int = 64, crop_kp: jax.Array | None = None) -> jax.Array:
    """:func:`render_frame` of an env's task camera (``env.camera_id``), tracked object (its ``object_geoms``)
    and world-body background, for its data ``d`` (``state.pipeline_state``); pure, vmap it over envs.

    ``crop_kp``: None gives ``[size, size, 3]``; the initial keypoints ``[N, 2]`` (px of 480) give
    ``[size, size, 6]``, the full frame's channels then the object crop's around them (:func:`crop_window`)."""
    background = background_geoms(env.mj_model)
    full = render_frame(env.mjx_model, d, env.camera_id, env._geom_ids, size, background)
    if crop_kp is None:
        return full
    crop = render_frame(env.mjx_model, d, env.camera_id, env._geom_ids, size, background, crop_window(crop_kp))
    return jnp.concatenate([full, crop], axis=-1)
