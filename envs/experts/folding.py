"""Folding scripted expert (phase machine; see :mod:`envs.experts`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.experts.common import Policy, down_rot, finish_action, p_law, yaw_of
from envs.folding import HANDLE_Z, LAYOUT_DIAGONAL, Folding
from envs.ik import rotation_error

# Folding phase starts (agent steps): approach, descend, close, lift, carry, lower, open, retreat.
FOLDING_PHASES = (0, 14, 22, 27, 32, 56, 66, 71)
HOVER_Z = 0.12
GRASP_Z = HANDLE_Z
LIFT_Z = 0.12
PLACE_Z = HANDLE_Z + 0.005
RETREAT_Z = 0.22
CARRY_SPEED = 0.75  # fraction of the full per-step displacement while carrying
LIFT_SPEED = 0.5  # ... while lifting the handle (a gentle start of the pull on the cloth)


def expert(env: Folding, noise: float = 0.0) -> Policy:
    """Folding demonstrator: approach above the handle with the fingers closing on its faces that face
    the fold diagonal, descend, close, lift, carry the handle corner over the cloth to above the opposite
    corner, lower, open, retreat (phases ``FOLDING_PHASES``). ``noise`` adds N(0, noise²) to every
    action component (then clipped)."""
    cfg = env.config
    p_approach, p_descend, p_close, p_lift, p_carry, p_lower, p_open, p_retreat = FOLDING_PHASES

    def policy(state: State, key: jax.Array) -> jax.Array:
        d = state.pipeline_state
        t = state.info["step"]
        target_pos = state.info["target_pos"]
        target_rot = state.info["target_rot"]
        handle = env.handle_pos(d)
        corner = env.corner_pos(d)
        fold_to = env.target_pos(d)
        # Fingers close on the two handle faces that face the fold diagonal (the carry direction: the
        # cloth's drag then presses the handle against a pad): closing direction = the layout's
        # nominal diagonal, tool yaw = diagonal − π/2 modulo π, the one nearest the current yaw.
        yaw_cur = yaw_of(target_rot)
        nominal = jnp.where(state.info["init"][3] > 0.5, LAYOUT_DIAGONAL[1], LAYOUT_DIAGONAL[0])
        delta = jnp.mod(nominal - 0.5 * jnp.pi - yaw_cur + 0.5 * jnp.pi, jnp.pi) - 0.5 * jnp.pi
        yaw_goal = jnp.where(t < p_close, yaw_cur + delta, yaw_cur)
        # Put the corner (not the tcp) over the fold target.
        hand_offset = jnp.clip((target_pos - corner)[:2], -0.03, 0.03)
        over_target = fold_to[:2] + hand_offset

        def goal(xy, z):
            return jnp.concatenate([xy, jnp.reshape(z, (1,))])

        goals = jnp.stack([
            goal(handle[:2], HOVER_Z),                  # approach
            goal(handle[:2], GRASP_Z),                  # descend
            goal(target_pos[:2], GRASP_Z),              # close
            goal(target_pos[:2], LIFT_Z),               # lift
            goal(over_target, LIFT_Z),                  # carry
            goal(over_target, PLACE_Z),                 # lower
            goal(target_pos[:2], target_pos[2]),        # open
            goal(target_pos[:2], RETREAT_Z),            # retreat
        ])
        phase = jnp.sum(t >= jnp.asarray(FOLDING_PHASES)) - 1
        closed = (phase >= 2) & (phase <= 5)
        speed = jnp.where(phase == 4, CARRY_SPEED, jnp.where(phase == 3, LIFT_SPEED, 1.0))
        pos_a = p_law(goals[phase], target_pos, cfg.pos_scale, speed)
        rot_a = jnp.clip(rotation_error(target_rot, down_rot(yaw_goal)) / cfg.rot_scale, -1.0, 1.0)
        return finish_action(pos_a, rot_a, closed, noise, key)

    return policy
