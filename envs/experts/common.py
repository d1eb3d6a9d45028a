"""Pieces shared by the scripted experts: the policy type and pointing-down tool rotations."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs import scene

Policy = Callable[[State, jax.Array], jax.Array]
"""``policy(state, key) -> action [7]``: pure and jittable."""


def yaw_of(rot: jax.Array) -> jax.Array:
    """Yaw of a pointing-down tool rotation ``rot [3, 3]`` (its y axis = (−sin ψ, cos ψ, 0))."""
    return jnp.arctan2(-rot[0, 1], rot[1, 1])


def down_rot(yaw: jax.Array) -> jax.Array:
    """``Rz(yaw) @ R_DOWN`` (tool pointing down, fingers closing along (−sin ψ, cos ψ, 0))."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rz = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ jnp.asarray(scene.R_DOWN)


def p_law(goal: jax.Array, target: jax.Array, scale: float, limit: float | jax.Array = 1.0) -> jax.Array:
    """The saturated proportional law of every expert: ``clip((goal − target) / scale, −limit, limit)``."""
    return jnp.clip((goal - target) / scale, -limit, limit)


def finish_action(pos_a: jax.Array, rot_a: jax.Array, closed: jax.Array, noise: float, key: jax.Array) -> jax.Array:
    """``[7]`` action of every expert: position part, rotation part, gripper (+1 closed, −1 open), plus
    N(0, noise²) on every component when ``noise > 0``, clipped to [−1, 1]."""
    action = jnp.concatenate([pos_a, rot_a, jnp.where(closed, 1.0, -1.0)[None]])
    if noise > 0.0:
        action = action + noise * jax.random.normal(key, action.shape)
    return jnp.clip(action, -1.0, 1.0)
