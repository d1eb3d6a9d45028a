"""LeverPull scripted expert on MetaWorld's 39-D observation (phase logic of MetaWorld's
``SawyerLeverPullV3Policy``, tuned to the mocap hand; see :mod:`envs.experts`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.experts.common import Policy
from envs.metaworld.lever_pull import HINGE_OFFSET, TARGET_OFFSET, LeverPull, ball_of, push_hand, push_normal

GAIN = 25.0  # MetaWorld's move(): action = gain × (to − from), clipped to [−1, 1]
BACKOFF = 0.04  # approach point behind the contact point, against the push direction (m)
DESCEND = 0.03  # hand this far above the approach point: go straight down first (m)
ENGAGE_LATERAL = 0.015  # hand–contact-point error across the push direction that counts as in place (m)
ENGAGE_BEHIND = (-0.06, 0.01)  # hand–contact-point error along the push direction that counts as in place (m)
LEAD = 0.3  # the push target runs this far ahead of the lever along its arc (rad)
FINAL_ANGLE = 0.5 * jnp.pi  # the push target's angle stops here (MetaWorld's success angle)
PUSH_SPEED = 0.6  # action bound while pushing


def lever_angle_of(ball: jax.Array, goal: jax.Array) -> jax.Array:
    """The lever angle (rad) from the observed ball ``[3]`` and goal ``[3]`` (the hinge is 0.2 below the goal)."""
    hinge = goal - (jnp.asarray(TARGET_OFFSET) - jnp.asarray(HINGE_OFFSET))
    return jnp.arctan2(ball[2] - hinge[2], hinge[1] - ball[1])


def expert(env: LeverPull, noise: float = 0.0) -> Policy:
    """LeverPull demonstrator: go down, then under the handle ball (behind it along its direction of travel), then
    push it up along its arc with the palm's +y end to the vertical (stateless phases from the observation, as
    MetaWorld's policies). ``noise`` adds N(0, noise²) to the action, then it is clipped to [−1, 1]."""

    def policy(state: State, key: jax.Array) -> jax.Array:
        obs = env.metaworld_obs(state.pipeline_state, state.info)
        hand, ball, goal = obs[0:3], obs[4:7], obs[36:39]
        angle = lever_angle_of(ball, goal)
        n = push_normal(angle)
        contact = push_hand(ball, angle)
        err = hand - contact
        along = jnp.dot(err, n)
        lateral = jnp.linalg.norm(err - along * n)
        engaged = (lateral < ENGAGE_LATERAL) & (along > ENGAGE_BEHIND[0]) & (along < ENGAGE_BEHIND[1])
        ahead = jnp.minimum(angle + LEAD, FINAL_ANGLE)
        hinge = goal - (jnp.asarray(TARGET_OFFSET) - jnp.asarray(HINGE_OFFSET))
        push = push_hand(ball_of(hinge, ahead), ahead)
        approach = contact - BACKOFF * n
        down = jnp.concatenate([hand[:2], approach[2:3]])
        target = jnp.where(engaged, push, jnp.where(hand[2] > approach[2] + DESCEND, down, approach))
        limit = jnp.where(engaged, PUSH_SPEED, 1.0)
        action = jnp.concatenate([jnp.clip(GAIN * (target - hand), -limit, limit), jnp.ones(1)])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy
