"""Pivoting scripted expert (phase machine; see :mod:`envs.experts` and the pivot in :mod:`envs.pivoting`).

Measured (experiments/expert_success.py, 1000 random resets, CPU): see the Pivoting module docstring. With the
default phases the block is pushed flat against the wall by step ~22, passes 85° at step 39–40 and the
success test holds from step ~52 (pads lifted off) to the end of the episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.arm_env import axis_angle_to_matrix
from envs.experts.common import Policy, down_rot, p_law, yaw_of
from envs.ik import rotation_error
from envs.pivoting import BLOCK_HALF, Pivoting

# Phase starts (agent steps): approach, descend, push, pivot, lift off, retreat.
PIVOTING_PHASES = (0, 12, 18, 26, 50, 56)
HOVER_Z = 0.10  # tcp height while moving behind the block (m)
PAD_TIP = 0.02  # tcp -> centre of the pads' lower hemispheres, along the tool axis (m)
PAD_RADIUS = 0.01
STANDOFF = 0.04  # tcp behind the far end face before the push (m)
PRESS = 0.012  # the pads' goal lies this deep inside the far end face (m): the normal force of the drag
PUSH_SPEED = 0.5  # fraction of the full per-step displacement while pushing and pivoting
PIVOT_LEAD = 0.2  # the pads' goal is the pushing point turned this far ahead about the wall edge (rad)
PIVOT_END = 0.5 * jnp.pi  # the block angle the pivot drives to (rad)
LIFT_OFF = 0.06  # tcp height above the block's top while lifting off and retreating (m)
RETREAT = 0.16  # retreat goal: this far from the block centre, away from the wall (m)


def expert(env: Pivoting, noise: float = 0.0) -> Policy:
    """Pivoting demonstrator: the closed fingers (a blunt pusher) go behind the block's far end face, push the
    block flat against the wall, then drag the far end face up about the block's top edge on the wall,
    pressing it towards the wall, until the block stands; lift off and retreat (phases ``PIVOTING_PHASES``).
    ``noise`` adds N(0, noise²) to every action component (then clipped)."""
    cfg = env.config
    _, hy, hz = BLOCK_HALF
    p_pivot = PIVOTING_PHASES[3]
    up = jnp.array([0.0, 0.0, 1.0])

    def policy(state: State, key: jax.Array) -> jax.Array:
        d = state.pipeline_state
        t = state.info["step"]
        target_pos = state.info["target_pos"]
        target_rot = state.info["target_rot"]
        pos, rot = env.block_pose(d)
        wall = env.wall_y(d)
        # The push direction: horizontal, towards the wall, normal to the block's x axis (which stays
        # horizontal while the block turns about it, so this is defined at every angle).
        toward = jnp.cross(up, rot[:, 0])
        toward = toward / jnp.maximum(jnp.linalg.norm(toward), 1e-6)
        far = env.push_point(d)
        # The pads lined up along the block's x axis: tool yaw = block yaw + π/2 (mod π, nearest).
        yaw_cur = yaw_of(target_rot)
        block_yaw = jnp.arctan2(rot[1, 0], rot[0, 0])
        delta = jnp.mod(block_yaw + 0.5 * jnp.pi - yaw_cur + 0.5 * jnp.pi, jnp.pi) - 0.5 * jnp.pi
        yaw_goal = jnp.where(t < p_pivot, yaw_cur + delta, yaw_cur)

        tip_z = PAD_TIP * up
        behind = far - STANDOFF * toward
        behind = behind.at[2].set(BLOCK_HALF[2])
        gap = wall - jnp.max(env.block_corners(d)[:, 1])
        push = far + (gap + PRESS - PAD_RADIUS) * toward
        push = push.at[2].set(BLOCK_HALF[2])
        # Pivot: the pads' goal is the pushing point (pressed in) turned PIVOT_LEAD further about the top edge
        # of the block's near end (on the wall), far end up (rotation about −(block x)).
        phi = jnp.arctan2(-rot[2, 1], jnp.dot(rot[:, 1], toward))
        edge = pos + rot @ jnp.array([0.0, hy, hz])
        tip = pos + rot @ jnp.array([0.0, -hy - PAD_RADIUS + PRESS, 0.0])
        turn = jnp.clip(PIVOT_END - phi, 0.0, PIVOT_LEAD)
        axis = -rot[:, 0]
        pivot = edge + axis_angle_to_matrix(turn * axis) @ (tip - edge)

        lift_z = jnp.max(env.block_corners(d)[:, 2], keepdims=True) + LIFT_OFF

        goals = jnp.stack([
            jnp.concatenate([behind[:2], jnp.array([HOVER_Z])]),    # approach
            behind + tip_z,                                         # descend
            push + tip_z,                                           # push
            pivot + tip_z,                                          # pivot
            jnp.concatenate([target_pos[:2], lift_z]),              # lift off
            jnp.concatenate([(pos - RETREAT * toward)[:2], lift_z]),  # retreat
        ])
        phase = jnp.sum(t >= jnp.asarray(PIVOTING_PHASES)) - 1
        speed = jnp.where((phase == 2) | (phase == 3), PUSH_SPEED, 1.0)
        goal = goals[phase]
        pos_a = p_law(goal, target_pos, cfg.pos_scale, speed)
        rot_a = p_law(rotation_error(target_rot, down_rot(yaw_goal)), 0.0, cfg.rot_scale)
        action = jnp.concatenate([pos_a, rot_a, jnp.ones((1,))])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy
