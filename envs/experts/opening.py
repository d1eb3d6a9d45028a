"""Opening scripted expert (phase machine; see :mod:`envs.experts`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.experts.common import Policy, down_rot, finish_action, p_law, yaw_of
from envs.ik import rotation_error
from envs.opening import Opening, handle_rest, pull_axis

# Opening phase starts (agent steps): lift, approach, descend, close, pull, hold.
OPENING_PHASES = (0, 3, 15, 22, 28, 46)
HOVER = 0.08  # tcp height above the handle bar while approaching (m)
# The tcp stands this far out from the bar (along the pull axis) while descending, so that the open inner
# pad passes down between the drawer front and the bar; closing then centres the bar between the pads.
APPROACH_OFFSET = 0.035
PULL = 0.14  # tcp goal beyond the bar's rest position along the pull axis (m); success needs 0.10
PULL_SPEED = 0.5  # fraction of the full per-step displacement while pulling


def expert(env: Opening, noise: float = 0.0) -> Policy:
    """Opening demonstrator: rise straight up to the hover height (the handle may be near the home pose), turn
    the pointing-down tool so that the fingers close along the drawer's pull axis, hover over the point
    ``APPROACH_OFFSET`` in front of the handle bar, descend to the bar's height, close (the inner pad hooks behind
    the bar), pull ``PULL`` along the axis and hold (phases ``OPENING_PHASES``). ``noise`` adds N(0, noise²) to
    every action component (then clipped)."""
    cfg = env.config

    def policy(state: State, key: jax.Array) -> jax.Array:
        t = state.info["step"]
        target_pos = state.info["target_pos"]
        target_rot = state.info["target_rot"]
        init = state.info["init"]
        u = pull_axis(init)
        rest = handle_rest(init)
        up = jnp.array([0.0, 0.0, HOVER])
        beside = rest + APPROACH_OFFSET * u
        lift = jnp.concatenate([target_pos[:2], jnp.maximum(target_pos[2], rest[2] + HOVER)[None]])
        goals = jnp.stack([
            lift,                 # lift
            beside + up,          # approach
            beside,               # descend
            beside,               # close
            rest + PULL * u,      # pull
            rest + PULL * u,      # hold
        ])
        phase = jnp.sum(t >= jnp.asarray(OPENING_PHASES)) - 1
        closed = phase >= 3
        speed = jnp.where(phase == 4, PULL_SPEED, 1.0)
        pos_a = p_law(goals[phase], target_pos, cfg.pos_scale, speed)
        # Tool yaw ψ = yaw − π/2: the fingers close along (−sin ψ, cos ψ, 0) = u; kept while lifting.
        yaw_goal = jnp.where(phase == 0, yaw_of(target_rot), init[3] - 0.5 * jnp.pi)
        rot_a = jnp.clip(rotation_error(target_rot, down_rot(yaw_goal)) / cfg.rot_scale, -1.0, 1.0)
        return finish_action(pos_a, rot_a, closed, noise, key)

    return policy
