"""Scripted experts: privileged phase-machine demonstrators used to build the flow datasets.

``scripted_expert(env, noise=0.0) -> policy``; ``policy(state, key) -> action [7]`` is pure and
jittable. It reads privileged state (object poses from ``state.pipeline_state``, the IK target
from ``state.info``) and steers the target tcp pose towards a phase-dependent goal with a
saturated proportional law, ``a = clip((goal − target) / scale, −1, 1)``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs import scene
from envs.arm_env import ArmEnv
from envs.ik import rotation_error
from envs.pick_place import MUG_HALF, PickPlace

Policy = Callable[[State, jax.Array], jax.Array]

# PickNPlace phase starts (agent steps): approach, descend, close, lift, carry, lower, open, retreat.
PICK_PLACE_PHASES = (0, 16, 24, 29, 35, 58, 67, 72)
HOVER_Z = 0.16
GRASP_Z = MUG_HALF[2]
PLACE_Z = MUG_HALF[2] + 0.008
RETREAT_Z = 0.25
CARRY_SPEED = 0.75  # fraction of the full per-step displacement while carrying


def _yaw_of(rot: jax.Array) -> jax.Array:
    """Yaw of a pointing-down tool rotation (its y axis = (−sin ψ, cos ψ, 0))."""
    return jnp.arctan2(-rot[0, 1], rot[1, 1])


def _down_rot(yaw: jax.Array) -> jax.Array:
    """``Rz(yaw) @ R_DOWN`` (tool pointing down, fingers closing along (−sin ψ, cos ψ, 0))."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rz = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ jnp.asarray(scene.R_DOWN)


def pick_place_expert(env: PickPlace, noise: float = 0.0) -> Policy:
    """PickNPlace demonstrator: approach above the mug with the fingers across its handle-free faces,
    descend, close, lift, carry above the plate, lower, open, retreat (phases ``PICK_PLACE_PHASES``).
    ``noise`` adds N(0, noise²) to every action component (then clipped)."""
    cfg = env.config
    p_approach, p_descend, p_close, p_lift, p_carry, p_lower, p_open, p_retreat = PICK_PLACE_PHASES

    def policy(state: State, key: jax.Array) -> jax.Array:
        d = state.pipeline_state
        t = state.info["step"]
        target_pos = state.info["target_pos"]
        target_rot = state.info["target_rot"]
        mug_pos, mug_rot = env.mug_pose(d)
        plate = env.plate_pos(d)
        tcp = d.site_xpos[env.tcp_id]
        # The mug yaw modulo π closest to the current tool yaw: fingers close along the mug's y axis.
        yaw_cur = _yaw_of(target_rot)
        mug_yaw = jnp.arctan2(mug_rot[1, 0], mug_rot[0, 0])
        delta = jnp.mod(mug_yaw - yaw_cur + 0.5 * jnp.pi, jnp.pi) - 0.5 * jnp.pi
        aligning = t < p_close
        yaw_goal = jnp.where(aligning, yaw_cur + delta, yaw_cur)
        # The mug's offset in the hand, to put the mug (not the tcp) over the plate.
        hand_offset = jnp.clip((tcp - mug_pos)[:2], -0.03, 0.03)
        over_plate = plate[:2] + jnp.where(t >= p_carry, hand_offset, 0.0)

        def goal(xy, z):
            return jnp.concatenate([xy, jnp.reshape(z, (1,))])

        goals = jnp.stack([
            goal(mug_pos[:2], HOVER_Z),                 # approach
            goal(mug_pos[:2], GRASP_Z),                 # descend
            goal(target_pos[:2], GRASP_Z),              # close
            goal(target_pos[:2], HOVER_Z),              # lift
            goal(over_plate, HOVER_Z),                  # carry
            goal(over_plate, PLACE_Z),                  # lower
            goal(target_pos[:2], target_pos[2]),        # open
            goal(target_pos[:2], RETREAT_Z),            # retreat
        ])
        phase = jnp.sum(t >= jnp.asarray(PICK_PLACE_PHASES)) - 1
        closed = (phase >= 2) & (phase <= 5)
        # Carry with the mug at a reduced speed so that it does not slip out of the grasp.
        speed = jnp.where(phase == 4, CARRY_SPEED, 1.0)
        pos_a = jnp.clip((goals[phase] - target_pos) / cfg.pos_scale, -speed, speed)
        rot_a = jnp.clip(rotation_error(target_rot, _down_rot(yaw_goal)) / cfg.rot_scale, -1.0, 1.0)
        action = jnp.concatenate([pos_a, rot_a, jnp.where(closed, 1.0, -1.0)[None]])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy


_EXPERTS: dict[str, Callable[..., Policy]] = {"pick_place": pick_place_expert}


def scripted_expert(env: ArmEnv, noise: float = 0.0) -> Policy:
    """The task's scripted demonstrator, ``policy(state, key) -> action [action_size]``."""
    if env.name not in _EXPERTS:
        raise ValueError(f"no scripted expert for task {env.name!r}; available: {', '.join(_EXPERTS)}")
    return _EXPERTS[env.name](env, noise)
