"""Pinhole camera model of MuJoCo's renderer, in JAX.

Object-centric flow (paper Sec. 3.1, SPEC.md §1) is a set of 2-D image trajectories of object
keypoints. The paper gets them from a detector and a tracker on rendered video; here the
simulator knows the 3-D keypoints, so we project them through the same camera that
``mujoco.Renderer(model, height, width)`` renders with.

Conventions (those of MuJoCo's OpenGL renderer):

* ``dx.cam_xmat[camera]`` holds the camera axes in world coordinates as columns: local +x points
  right in the image, local +y up, and the camera looks along its local -z.
* ``mx.cam_fovy[camera]`` is the vertical field of view in degrees. Pixels are square, so the
  focal length in pixels is ``f = (height / 2) / tan(fovy / 2)`` on both axes and the
  horizontal field of view follows from the aspect ratio. The principal point is the image centre.
  Cameras defined through ``sensorsize``/``focal`` (MuJoCo's intrinsic model) are not supported:
  only ``fovy`` is read.
* Pixel coordinates ``uv = (u, v)``: ``u`` is the column (grows to the right), ``v`` the row (grows
  downward), and the centre of the top-left pixel is at ``(0.5, 0.5)``; the image spans
  ``[0, width] x [0, height]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

_MIN_DEPTH = 1e-6


def _focal_px(mx: mjx.Model, camera: int, height: int) -> jax.Array:
    """Focal length in pixels, ``(height / 2) / tan(fovy / 2)`` (square pixels)."""
    fovy = jnp.deg2rad(jnp.asarray(mx.cam_fovy)[camera])
    return 0.5 * height / jnp.tan(0.5 * fovy)


def project(
    mx: mjx.Model,
    dx: mjx.Data,
    camera: int,
    points: jax.Array,
    width: int = 480,
    height: int = 480,
) -> tuple[jax.Array, jax.Array]:
    """Projects world points into the pixel grid of camera ``camera``.

    Args:
      mx: MJX model (reads ``cam_fovy``).
      dx: MJX data after forward kinematics (reads ``cam_xpos``, ``cam_xmat``).
      camera: camera id, a static Python int.
      points: ``[..., 3]`` world coordinates (m).
      width, height: image size in pixels (static), as passed to ``mujoco.Renderer``.

    Returns:
      ``uv``: ``[..., 2]`` pixel coordinates (see the module docstring for the convention).
      ``depth``: ``[...]`` distance along the viewing axis (m), positive in front of the camera.
      Points at or behind the camera plane get finite but meaningless ``uv``; test ``depth > 0``.
    """
    pos = dx.cam_xpos[camera]
    rot = dx.cam_xmat[camera].reshape(3, 3)
    local = (jnp.asarray(points) - pos) @ rot  # [..., 3] = R^T (p - c), camera frame
    depth = -local[..., 2]
    safe = jnp.maximum(depth, _MIN_DEPTH)
    f = _focal_px(mx, camera, height)
    u = 0.5 * width + f * local[..., 0] / safe
    v = 0.5 * height - f * local[..., 1] / safe
    return jnp.stack([u, v], axis=-1), depth


def pixel_rays(
    mx: mjx.Model,
    dx: mjx.Data,
    camera: int,
    uv: jax.Array,
    width: int = 480,
    height: int = 480,
) -> tuple[jax.Array, jax.Array]:
    """World-space rays through pixel coordinates; the inverse of :func:`project`.

    Args:
      mx, dx, camera, width, height: as in :func:`project`.
      uv: ``[..., 2]`` pixel coordinates.

    Returns:
      ``origin``: ``[3]`` the camera centre in world coordinates.
      ``direction``: ``[..., 3]`` unit world-space directions; the point
      ``origin + s * direction`` projects to ``uv`` for every ``s > 0``.
    """
    uv = jnp.asarray(uv)
    f = _focal_px(mx, camera, height)
    x = (uv[..., 0] - 0.5 * width) / f
    y = -(uv[..., 1] - 0.5 * height) / f
    local = jnp.stack([x, y, -jnp.ones_like(x)], axis=-1)  # [..., 3] camera frame
    rot = dx.cam_xmat[camera].reshape(3, 3)
    direction = local @ rot.T  # R @ d
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    return dx.cam_xpos[camera], direction
