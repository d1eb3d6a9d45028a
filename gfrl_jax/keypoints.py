"""Object keypoints: selection, tracking and the motion filter (paper appendix "Flow Post Processing").

The paper detects the object's box in the first frame (Grounding DINO), samples a uniform
32 x 32 grid of keypoints inside it, keeps the ones on the object (SAM filter) and that move
(motion filter, 50 px at 480 x 480), tracks them with CoTracker and samples 128 of them.

In simulation we know the scene, so the detector, SAM and the tracker become geometry:

* the "detector box" is the image box of the object's geoms (:func:`object_bbox_uv`);
* the on-object filter casts a camera ray through each grid pixel (``mujoco.mjx.ray``) and keeps
  rays whose first hit is one of the object's geoms (:func:`select_keypoints`);
* each hit point is stored in the frame of the body its geom belongs to, so the pose of that
  body carries it (:func:`keypoints_world`): one body for a rigid object, one per particle for
  the particle cloth, the moving part for an articulated object; tracking is projection plus an
  occlusion test (:func:`track`);
* :func:`motion_filter` is the paper's moving filter on a 2-D trajectory.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from gfrl_jax.camera import pixel_rays, project

# Corner signs of a box, [8, 3].
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float32)


@flax.struct.dataclass
class Keypoints:
    """Keypoints fixed on an object's bodies.

    Attributes:
      local: ``[N, 3]`` positions in the frame of body ``body[i]`` (m).
      valid: ``[N]`` bool; all False when the ray casting found no surface point of the object
        (then ``local`` is zeros).
      body: ``[N]`` int32 body id carrying each point (the body of the geom its ray hit; the
        first object geom's body when nothing was hit).
    """

    local: jax.Array
    valid: jax.Array
    body: jax.Array


def _is_object_geom(geom_id: jax.Array, geom_ids: tuple[int, ...]) -> jax.Array:
    """``[...]`` bool: ``geom_id`` is one of the static ``geom_ids``."""
    hit = jnp.zeros(jnp.shape(geom_id), bool)
    for g in geom_ids:
        hit = hit | (geom_id == g)
    return hit


def object_bbox_uv(
    mx: mjx.Model,
    dx: mjx.Data,
    camera: int,
    geom_ids: tuple[int, ...],
    width: int = 480,
    height: int = 480,
) -> jax.Array:
    """The object's 2-D box in the image, the stand-in for the paper's detector box.

    Each listed geom's oriented bounding box (MuJoCo's ``geom_aabb``: centre and half sizes in the
    geom frame, valid for every geom type including meshes) is placed in the world by
    ``geom_xpos``/``geom_xmat``; its 8 corners are projected and the min/max taken over all corners
    of all geoms, clipped to ``[0, width] x [0, height]``. Corners behind the camera are not
    treated specially (the object is assumed in front of it).

    Args:
      mx, dx: MJX model and data (after forward kinematics).
      camera: camera id (static int).
      geom_ids: the object's geom ids (static tuple).
      width, height: image size (static).

    Returns:
      ``[4]`` = ``(u_min, v_min, u_max, v_max)`` in pixels.
    """
    ids = np.asarray(geom_ids, np.int32)
    aabb = jnp.asarray(mx.geom_aabb)[ids]  # [G, 6] = centre (3), half size (3), geom frame
    local = aabb[:, None, :3] + _CORNERS[None] * aabb[:, None, 3:]  # [G, 8, 3]
    rot = dx.geom_xmat[ids].reshape(-1, 3, 3)  # [G, 3, 3]
    world = jnp.einsum("gij,gkj->gki", rot, local) + dx.geom_xpos[ids][:, None, :]
    uv, _ = project(mx, dx, camera, world.reshape(-1, 3), width, height)
    lo = jnp.min(uv, axis=0)
    hi = jnp.max(uv, axis=0)
    size = jnp.array([width, height], uv.dtype)
    return jnp.concatenate([jnp.clip(lo, 0.0, size), jnp.clip(hi, 0.0, size)])


def _cast(mx: mjx.Model, dx: mjx.Data, origin: jax.Array, dirs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``mjx.ray`` vmapped over unit ``dirs [R, 3]`` from one origin: ``dist [R]`` (m), ``geom [R]``.

    ``mjx.ray`` (mujoco-mjx 3.17) indexes ``mat_rgba`` even in a model without materials, which
    fails on the empty array; such a model gets one dummy opaque material row (never referenced,
    since every ``geom_matid`` is then −1).
    """
    if jnp.shape(mx.mat_rgba)[0] == 0:
        mx = mx.replace(mat_rgba=jnp.ones((1, 4), jnp.float32))
    return jax.vmap(lambda d: mjx.ray(mx, dx, origin, d))(dirs)


def select_keypoints(
    mx: mjx.Model,
    dx: mjx.Data,
    camera: int,
    geom_ids: tuple[int, ...],
    key: jax.Array,
    num_points: int = 128,
    grid: int = 32,
    width: int = 480,
    height: int = 480,
) -> Keypoints:
    """Chooses ``num_points`` keypoints on the object's visible surface in the current frame.

    The paper's grid-in-box sampling and SAM filter (appendix "Flow Post Processing"):
    a uniform ``grid x grid`` lattice of pixel centres inside :func:`object_bbox_uv`
    (``u_j = u_min + (j + 0.5) (u_max − u_min) / grid``, likewise v); a camera ray through each;
    the rays whose first hit is one of ``geom_ids`` are kept (on-object filter) and each hit
    point is lifted into the frame of the body owning the geom it hit (``mx.geom_bodyid``).

    Sampling (fixed output shape): with ``K`` hits, if ``K ≥ num_points`` the points are drawn
    without replacement; otherwise every hit is used once (in random order) and the remaining
    ``num_points − K`` slots are drawn with replacement from the hits. With ``K = 0`` every point
    is invalid and ``local`` is zeros.

    Args:
      mx, dx: MJX model and data (after forward kinematics).
      camera: camera id (static int).
      geom_ids: the object's geom ids (static tuple; they may belong to several bodies).
      key: PRNG key for the sampling.
      num_points: N, the number of keypoints (static; the paper samples 128).
      grid: lattice size per axis (static; the paper uses 32).
      width, height: image size (static).

    Returns:
      :class:`Keypoints` with ``local [N, 3]``, ``valid [N]`` and ``body [N]``.
    """
    box = object_bbox_uv(mx, dx, camera, geom_ids, width, height)
    frac = (jnp.arange(grid, dtype=jnp.float32) + 0.5) / grid
    us = box[0] + frac * (box[2] - box[0])
    vs = box[1] + frac * (box[3] - box[1])
    uv = jnp.stack(jnp.meshgrid(us, vs, indexing="xy"), axis=-1).reshape(-1, 2)  # [G, 2]
    origin, dirs = pixel_rays(mx, dx, camera, uv, width, height)
    dist, gid = _cast(mx, dx, origin, dirs)
    hit = _is_object_geom(gid, geom_ids) & (dist >= 0)  # [G]
    world = origin + dist[:, None] * dirs  # [G, 3]
    fallback = int(np.asarray(mx.geom_bodyid)[geom_ids[0]])
    body = jnp.where(hit, jnp.asarray(mx.geom_bodyid)[jnp.maximum(gid, 0)], fallback).astype(jnp.int32)  # [G]
    rot = dx.xmat[body].reshape(-1, 3, 3)
    local = jnp.einsum("gji,gj->gi", rot, world - dx.xpos[body])  # R^T (p - x) per hit

    n_grid = grid * grid
    k_perm, k_rep = jax.random.split(key)
    # A random order of the hits first, misses last: a draw without replacement.
    score = jnp.where(hit, jax.random.uniform(k_perm, (n_grid,)), 2.0)
    order = jnp.argsort(score)  # [G]
    num_hits = jnp.sum(hit)
    slot = jnp.arange(num_points)
    unique_idx = order[jnp.minimum(slot, n_grid - 1)]
    logits = jnp.where(hit | (num_hits == 0), 0.0, -jnp.inf)
    repeat_idx = jax.random.categorical(k_rep, logits, shape=(num_points,))
    idx = jnp.where(slot < num_hits, unique_idx, repeat_idx)  # [N]

    any_hit = num_hits > 0
    valid = jnp.broadcast_to(any_hit, (num_points,))
    local = jnp.where(any_hit, local[idx], 0.0)
    return Keypoints(local=local, valid=valid, body=jnp.where(any_hit, body[idx], fallback).astype(jnp.int32))


def keypoints_world(dx: mjx.Data, kp: Keypoints) -> jax.Array:
    """``[N, 3]`` world positions of the keypoints under their bodies' current poses."""
    rot = dx.xmat[kp.body].reshape(-1, 3, 3)
    return jnp.einsum("nij,nj->ni", rot, kp.local) + dx.xpos[kp.body]


def visibility(
    mx: mjx.Model,
    dx: mjx.Data,
    camera: int,
    world_points: jax.Array,
    geom_ids: tuple[int, ...],
    tol: float = 2e-3,
) -> jax.Array:
    """``[N]`` bool: nothing stands between the camera and each point.

    A ray from the camera centre towards each point must first hit one of ``geom_ids`` at a
    distance ``≥ |point − camera| − tol``. Occlusion by another geom (gripper, arm) or by another
    part of the object itself gives False, as does a miss.

    Args:
      mx, dx, camera: as in :func:`gfrl_jax.camera.project`.
      world_points: ``[N, 3]`` world positions (m), e.g. from :func:`keypoints_world`.
      geom_ids: the object's geom ids (static tuple).
      tol: slack (m) for the ray hitting the surface slightly before the point.
    """
    origin = dx.cam_xpos[camera]
    vec = world_points - origin
    rng = jnp.linalg.norm(vec, axis=-1)
    dirs = vec / jnp.maximum(rng, 1e-9)[:, None]
    dist, gid = _cast(mx, dx, origin, dirs)
    return _is_object_geom(gid, geom_ids) & (dist >= rng - tol)


def track(
    mx: mjx.Model,
    dx: mjx.Data,
    camera: int,
    geom_ids: tuple[int, ...],
    kp: Keypoints,
    width: int = 480,
    height: int = 480,
    check_visibility: bool = True,
    world: jax.Array | None = None,
) -> jax.Array:
    """The simulator's tracker: ``[N, 3]`` = (u, v, visible) of the keypoints at this step.

    ``visible = valid & (visibility(...) if check_visibility) & depth > 0 & 0 ≤ u < width
    & 0 ≤ v < height``, as a float 0/1 (the flow format ``[T, N, 3]`` of SPEC.md §1).

    Args:
      mx, dx, camera, width, height: as in :func:`gfrl_jax.camera.project`.
      geom_ids: the object's geoms (static).
      kp: keypoints from :func:`select_keypoints`.
      check_visibility: cast occlusion rays (static); False skips them (cheaper).
      world: ``[N, 3]`` the points' world positions (m) when they are not their bodies' rigid points, e.g. a
        cloth's surface blended over several particles (:meth:`envs.folding.Folding.keypoints_world`); None:
        :func:`keypoints_world`. The occlusion ray is cast to the rigid point on the body's geom either way, the
        surface the renderer draws.
    """
    rigid = keypoints_world(dx, kp)
    world = rigid if world is None else world
    uv, depth = project(mx, dx, camera, world, width, height)
    vis = kp.valid & (depth > 0)
    vis = vis & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    if check_visibility:
        vis = vis & visibility(mx, dx, camera, rigid, geom_ids)
    return jnp.concatenate([uv, vis[:, None].astype(uv.dtype)], axis=-1)


def motion_filter(uv: jax.Array, threshold_px: float = 50.0) -> jax.Array:
    """The paper's moving filter: ``[..., N]`` bool, True for points that move enough.

    A point is kept when its largest displacement from frame 0 over the trajectory is
    ``≥ threshold_px`` (the paper: 50 px at 480 x 480).

    Args:
      uv: ``[..., T, N, 2]`` pixel trajectories (a trailing visibility channel is ignored when
        the last axis is 3).
      threshold_px: threshold in pixels; may be traced.
    """
    uv = jnp.asarray(uv)[..., :2]
    disp = jnp.linalg.norm(uv - uv[..., :1, :, :], axis=-1)  # [..., T, N]
    return jnp.max(disp, axis=-2) >= threshold_px
