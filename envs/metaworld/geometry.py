"""Geometry helpers of the MetaWorld tasks: scipy's quaternion convention (MetaWorld's observations) and
capsule / sphere surface distances (contact-state subgoals)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx


def scipy_quat_xyzw(mat: jax.Array) -> jax.Array:
    """``[4]`` (x, y, z, w) unit quaternion of the rotation matrix ``mat [3, 3]`` with scipy's sign convention
    (``Rotation.from_matrix(mat).as_quat()``, which MetaWorld's observations use): the component chosen by the
    largest of (m00, m11, m22, trace) is positive."""
    m = mat
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    # One candidate per choice (scipy's four branches), each [x, y, z, w].
    cands = jnp.stack([
        jnp.stack([1 - tr + 2 * m[0, 0], m[1, 0] + m[0, 1], m[2, 0] + m[0, 2], m[2, 1] - m[1, 2]]),
        jnp.stack([m[0, 1] + m[1, 0], 1 - tr + 2 * m[1, 1], m[2, 1] + m[1, 2], m[0, 2] - m[2, 0]]),
        jnp.stack([m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1 - tr + 2 * m[2, 2], m[1, 0] - m[0, 1]]),
        jnp.stack([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 1 + tr]),
    ])
    q = cands[jnp.argmax(jnp.stack([m[0, 0], m[1, 1], m[2, 2], tr]))]
    return q / jnp.linalg.norm(q)


def segment_distance(p0: jax.Array, p1: jax.Array, q0: jax.Array, q1: jax.Array) -> jax.Array:
    """Shortest distance (m) between the segments ``p0 p1`` and ``q0 q1`` (each end ``[3]``)."""
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    a, b, c = jnp.dot(u, u), jnp.dot(u, v), jnp.dot(v, v)
    dd, e = jnp.dot(u, w), jnp.dot(v, w)
    den = a * c - b * b
    s = jnp.clip(jnp.where(den > 1e-12, (b * e - c * dd) / jnp.maximum(den, 1e-12), 0.0), 0.0, 1.0)
    t = jnp.clip((b * s + e) / jnp.maximum(c, 1e-12), 0.0, 1.0)
    s = jnp.clip((b * t - dd) / jnp.maximum(a, 1e-12), 0.0, 1.0)  # best s for the clamped t
    return jnp.linalg.norm((p0 + s * u) - (q0 + t * v))


def capsule_gap(d: mjx.Data, g1: int, g2: int, size1: np.ndarray, size2: np.ndarray) -> jax.Array:
    """Surface distance (m, < 0 when they overlap) of the capsule geoms ``g1`` and ``g2`` with sizes
    ``(radius, half-length)``."""
    def ends(g, size):
        c = d.geom_xpos[g]
        a = d.geom_xmat[g].reshape(3, 3)[:, 2] * float(size[1])
        return c - a, c + a

    return segment_distance(*ends(g1, size1), *ends(g2, size2)) - float(size1[0]) - float(size2[0])
