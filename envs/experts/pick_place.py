"""PickNPlace scripted expert (phase machine; see :mod:`envs.experts`).

Its grasp phases (approach, descend, close, lift: :func:`mug_grasp_yaw`, :func:`mug_grasp_goals`) are shared
with the Pouring expert, which grasps the same mug (:mod:`envs.mug`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.experts.common import Policy, down_rot, finish_action, yaw_of
from envs.ik import rotation_error
from envs.mug import MUG_HALF
from envs.pick_place import PickPlace

# PickNPlace phase starts (agent steps): approach, descend, close, lift, carry, lower, open, retreat.
PICK_PLACE_PHASES = (0, 16, 24, 29, 35, 58, 67, 72)
GRASP_PHASES = PICK_PLACE_PHASES[:4]  # approach, descend, close, lift: the mug grasp
HOVER_Z = 0.16
GRASP_Z = MUG_HALF[2]
PLACE_Z = MUG_HALF[2] + 0.008
RETREAT_Z = 0.25
CARRY_SPEED = 0.75  # fraction of the full per-step displacement while carrying


def _goal(xy: jax.Array, z: jax.Array | float) -> jax.Array:
    """``[3]`` tcp goal from ``xy [2]`` and a height ``z`` (m)."""
    return jnp.concatenate([xy, jnp.reshape(z, (1,))])


def mug_grasp_yaw(t: jax.Array, target_rot: jax.Array, mug_rot: jax.Array,
                  offset: float | jax.Array = 0.0) -> jax.Array:
    """Tool yaw goal of the grasp: before the close phase, the mug yaw modulo π closest to the current
    tool yaw (the fingers then close along the mug's handle-free local y axis), plus ``offset`` (rad; 0 for
    the demonstrations); from then on the current yaw (held). ``target_rot``, ``mug_rot``: ``[3, 3]``."""
    yaw_cur = yaw_of(target_rot)
    mug_yaw = jnp.arctan2(mug_rot[1, 0], mug_rot[0, 0]) + offset
    delta = jnp.mod(mug_yaw - yaw_cur + 0.5 * jnp.pi, jnp.pi) - 0.5 * jnp.pi
    return jnp.where(t < GRASP_PHASES[2], yaw_cur + delta, yaw_cur)


def mug_grasp_goals(mug_pos: jax.Array, target_pos: jax.Array, lift_z: float | jax.Array = HOVER_Z) -> jax.Array:
    """``[4, 3]`` tcp goals of the grasp phases :data:`GRASP_PHASES`: above the mug at ``HOVER_Z``,
    down to its centre height, stay (the fingers close), lift to ``lift_z`` (m; ``HOVER_Z`` by default)."""
    return jnp.stack([
        _goal(mug_pos[:2], HOVER_Z),                 # approach
        _goal(mug_pos[:2], GRASP_Z),                 # descend
        _goal(target_pos[:2], GRASP_Z),              # close
        _goal(target_pos[:2], lift_z),               # lift
    ])


def expert(env: PickPlace, noise: float = 0.0, carry_z: float | jax.Array = HOVER_Z,
           grasp_yaw: float | jax.Array = 0.0) -> Policy:
    """PickNPlace demonstrator: approach above the mug with the fingers across its handle-free faces,
    descend, close, lift, carry above the plate, lower, open, retreat (phases ``PICK_PLACE_PHASES``).
    ``noise`` adds N(0, noise²) to every action component (then clipped). ``carry_z`` (m, may be traced) is the
    tcp height of the lift and the carry: ``HOVER_Z`` for the demonstrations; lower values give the same motion
    with a low carry (``experiments/flow_tempo.py --carry-heights``: what eq. 4 pays a carry off the demo's path).
    ``grasp_yaw`` (rad, may be traced) turns the fingers by that much off the mug's faces before they close, so
    that closing them turns the mug in the hand, as a grasp found by RL may (``flow_tempo.py --grasp-yaws``)."""
    cfg = env.config
    p_carry = PICK_PLACE_PHASES[4]

    def policy(state: State, key: jax.Array) -> jax.Array:
        d = state.pipeline_state
        t = state.info["step"]
        target_pos = state.info["target_pos"]
        target_rot = state.info["target_rot"]
        mug_pos, mug_rot = env.mug_pose(d)
        plate = env.plate_pos(d)
        tcp = d.site_xpos[env.tcp_id]
        yaw_goal = mug_grasp_yaw(t, target_rot, mug_rot, grasp_yaw)
        # The mug's offset in the hand, to put the mug (not the tcp) over the plate.
        hand_offset = jnp.clip((tcp - mug_pos)[:2], -0.03, 0.03)
        over_plate = plate[:2] + jnp.where(t >= p_carry, hand_offset, 0.0)
        goals = jnp.concatenate([
            mug_grasp_goals(mug_pos, target_pos, carry_z),
            jnp.stack([
                _goal(over_plate, carry_z),                  # carry
                _goal(over_plate, PLACE_Z),                  # lower
                _goal(target_pos[:2], target_pos[2]),        # open
                _goal(target_pos[:2], RETREAT_Z),            # retreat
            ]),
        ])
        phase = jnp.sum(t >= jnp.asarray(PICK_PLACE_PHASES)) - 1
        closed = (phase >= 2) & (phase <= 5)
        # Carry with the mug at a reduced speed so that it does not slip out of the grasp.
        speed = jnp.where(phase == 4, CARRY_SPEED, 1.0)
        pos_a = jnp.clip((goals[phase] - target_pos) / cfg.pos_scale, -speed, speed)
        rot_a = jnp.clip(rotation_error(target_rot, down_rot(yaw_goal)) / cfg.rot_scale, -1.0, 1.0)
        return finish_action(pos_a, rot_a, closed, noise, key)

    return policy
