"""Pouring scripted expert (phase machine; see :mod:`envs.experts`).

Phases (``POURING_PHASES``): approach, descend, close, lift are PickNPlace's (imported:
:func:`envs.experts.pick_place.mug_grasp_goals`, :func:`~envs.experts.pick_place.mug_grasp_yaw`); carry the mug
above the bowl at ``HOVER_Z``; pour: tilt the tool to ``TILT_GOAL`` (80°, 0.05 rad per step, reached at step
≈ 83) with the tcp at ``POUR_Z`` and hold it there to the end. Choices (ours; measured on the CPU, noise-free
expert episodes, success at the last step):

* The tilt axis is the tool's horizontal x axis, perpendicular to the fingers: the mug rolls onto the lower
  finger. About the finger axis the mug pivots between the capsule pads (7 of 16 episodes lost it when that
  axis was allowed too).
* The sign: the tool axis swings away from the arm's base, so the wrist moves inboard, behind the mug as
  camera 0 sees it. Swinging towards the base succeeds as often (250 of 250) but the wrist then hides the mug:
  tracked keypoints visible during the pour 51 % vs 71 % (10 % of the episodes drop below 3 % vs 49 %).
  Once past ``TILT_LOCK`` the current direction is kept, so the stateless choice cannot flip.
* Slow tilt, high pour: at 0.1 rad per step and ``POUR_Z`` = 0.13 m the folding arm shakes the mug out along
  the pads (80 % of 250 succeed); 0.05 rad per step at 0.16 m: 499 of 500.
* All three rotation components are servoed to the tilted frame, the rate bounded by ``TILT_SPEED`` with the
  direction kept (a per-component clip turned the tool about a wrong axis and flung the mug: 8 % lost).
* ``POUR_SHIFT``: the mug is held 5 cm to −y of the bowl centre (inside the 7.5 cm success radius), towards the
  image centre: episodes with a mug corner outside camera 0's image 25 % → 6 % (at most 17 px past the edge,
  bowls near the range's far corner).
* Measured (1000 resets): 99.9 % at the last step, 100 % at some step, no NaN. With action noise (250 each):
  91 % / 99.6 % at ``noise=0.05``, 32 % / 86 % at ``noise=0.1`` (the tilted mug creeps out along the pads;
  PickNPlace at ``noise=0.1``: 88 %).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.arm_env import axis_angle_to_matrix
from envs.experts.common import Policy, down_rot, finish_action
from envs.experts.pick_place import CARRY_SPEED, GRASP_PHASES, HOVER_Z, mug_grasp_goals, mug_grasp_yaw
from envs.ik import rotation_error
from envs.pouring import Pouring

# Phase starts (agent steps): approach, descend, close, lift (PickNPlace's), carry, pour (tilt and hold).
POURING_PHASES = (*GRASP_PHASES, 35, 55)
POUR_Z = 0.16  # tcp height while pouring (m): the tilted mug's lowest corner ≈ 6 cm above the rim
TILT_GOAL = math.radians(80.0)  # tool tilt from pointing down (rad); success needs the mug > 60°
TILT_SPEED = 0.25  # rotation-rate bound while tilting (× rot_scale per step: 0.05 rad)
POUR_SHIFT = (0.0, -0.05)  # mug centre − bowl centre while pouring (m): towards the image centre
OFFSET_LIMIT = 0.03  # bound on the mug-in-hand xy offset correction (m)
TILT_LOCK = 0.15  # past this tilt (rad) the current swing direction is kept
_UP = (0.0, 0.0, 1.0)


def level_frame(target_rot: jax.Array) -> jax.Array:
    """``[3, 3]`` the tool pointing straight down with its x axis along the horizontal projection of the x axis
    of ``target_rot [3, 3]`` (columns x, y, z)."""
    x = target_rot[:, 0] * jnp.array([1.0, 1.0, 0.0])
    x = x / (jnp.linalg.norm(x) + 1e-9)
    z = -jnp.asarray(_UP)
    return jnp.stack([x, jnp.cross(z, x), z], axis=1)


def tilt_axis(target_rot: jax.Array, direction: jax.Array) -> jax.Array:
    """``[3]`` unit tilt axis: ± the horizontal tool x axis of ``target_rot [3, 3]``, the sign making the tool axis
    swing towards the horizontal ``direction [3]`` (a rotation about ``a`` swings it towards ``ẑ × a``)."""
    x = level_frame(target_rot)[:, 0]
    return jnp.where(jnp.dot(jnp.cross(jnp.asarray(_UP), x), direction) >= 0.0, x, -x)


def expert(env: Pouring, noise: float = 0.0, tilt: float | jax.Array = TILT_GOAL,
           carry_z: float | jax.Array = HOVER_Z) -> Policy:
    """Pouring demonstrator (module docstring): grasp the mug as PickNPlace, carry it above the bowl, tilt it to
    ``TILT_GOAL`` at ``POUR_Z`` and hold. ``noise`` adds N(0, noise²) to every action component (then clipped).
    ``tilt`` (rad, may be traced): the tool tilt of the pour, ``TILT_GOAL`` for the demonstrations; less gives the
    same motion with a shallower pour (``experiments/flow_tempo.py --pour-tilts``: what eq. 4 pays for it).
    ``carry_z`` (m, may be traced): the tcp height of the lift and the carry, ``HOVER_Z`` for the demonstrations;
    the pour is lowered by as much. At the grasp height (``pick_place.GRASP_Z``) the mug is dragged along the
    table into the bowl's wall (``flow_tempo.py --carry-heights``: what eq. 4 pays for a drag)."""
    cfg = env.config
    p_carry, p_pour = POURING_PHASES[4], POURING_PHASES[5]
    flat = jnp.array([1.0, 1.0, 0.0])

    def policy(state: State, key: jax.Array) -> jax.Array:
        d = state.pipeline_state
        t = state.info["step"]
        target_pos = state.info["target_pos"]
        target_rot = state.info["target_rot"]
        mug_pos, mug_rot = env.mug_pose(d)
        bowl = env.bowl_pos(d)
        tcp = d.site_xpos[env.tcp_id]
        phase = jnp.sum(t >= jnp.asarray(POURING_PHASES)) - 1
        # Position: the mug (not the tcp) at the pouring point, corrected by the mug's offset in the hand.
        pour_xy = bowl[:2] + jnp.asarray(POUR_SHIFT)
        hand_offset = jnp.clip((tcp - mug_pos)[:2], -OFFSET_LIMIT, OFFSET_LIMIT)
        over_bowl = jnp.where(t >= p_carry, pour_xy + hand_offset, bowl[:2])
        carry = jnp.asarray(carry_z, jnp.float32)
        goals = jnp.concatenate([
            mug_grasp_goals(mug_pos, target_pos, carry),
            jnp.stack([jnp.concatenate([over_bowl, carry[None]]),                      # carry
                       jnp.concatenate([over_bowl, (carry + POUR_Z - HOVER_Z)[None]])]),  # pour
        ])
        speed = jnp.where(phase == 4, CARRY_SPEED, 1.0)
        pos_a = jnp.clip((goals[phase] - target_pos) / cfg.pos_scale, -speed, speed)
        # Rotation: pointing down at the grasp yaw until the pour, then the level frame tilted about the tilt
        # axis, the tool axis swinging away from the arm's base (radially outward; kept once tilting).
        level_a = jnp.clip(rotation_error(target_rot, down_rot(mug_grasp_yaw(t, target_rot, mug_rot)))
                           / cfg.rot_scale, -1.0, 1.0)
        tilt_now = jnp.arccos(jnp.clip(-target_rot[2, 2], -1.0, 1.0))
        direction = jnp.where(tilt_now > TILT_LOCK, target_rot[:, 2] * flat, bowl * flat)
        axis = tilt_axis(target_rot, direction)
        tilted = axis_angle_to_matrix(tilt * axis) @ level_frame(target_rot)
        tilt_a = rotation_error(target_rot, tilted) / cfg.rot_scale
        tilt_a = tilt_a * jnp.minimum(1.0, TILT_SPEED / (jnp.linalg.norm(tilt_a) + 1e-9))  # keeps the direction
        rot_a = jnp.where(t >= p_pour, tilt_a, level_a)
        closed = phase >= 2
        return finish_action(pos_a, rot_a, closed, noise, key)

    return policy
