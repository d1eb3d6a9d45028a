"""CoffeePush scripted expert on MetaWorld's 39-D observation (phase logic of MetaWorld's
``SawyerCoffeePushV3Policy``, tuned to the mocap hand; see :mod:`envs.experts`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.experts.common import Policy
from envs.metaworld.coffee_push import CoffeePush

GAIN = 25.0  # MetaWorld's move(): action = gain × (to − from), clipped to [−1, 1]
HAND_DROP = 0.055  # hand height above the mug base when straddling it (the pads cover the whole mug)
HOVER = 0.15  # hand height above the mug base while aligning over it
ALIGN = 0.008  # hand–mug xy error below which the hand descends (m)
LOW = 0.012  # hand height error that counts as "down" (m)
GRIP_CLOSE = 1.0  # gripper effort while the fingers close on the mug
GRIP_HOLD = 0.04  # gripper effort once the pads touch it: ≈ 10 N per pad (kp 400 × 0.024 m past contact)
TOUCH_OPENING = 0.8  # obs[3] below which the pads are about to touch the mug
HELD_OPENING = (0.4, 0.7)  # obs[3] in this range: the fingers have closed on the mug (fully closed: 0.28)
DRAG_SPEED = 0.5  # action bound while dragging the mug
HELD_RADIUS = 0.03  # hand–mug xy distance that still counts as holding it (m)
HELD_HEIGHT = 0.03  # hand height above the straddling height that still counts as holding it (m)
CLEAR = 0.12  # hand height above the mug base at which the open pads clear the mug top (m)
NUDGE = 0.02  # low hand: xy errors below this are corrected in place, larger ones by rising first (m)


def expert(env: CoffeePush, noise: float = 0.0) -> Policy:
    """CoffeePush demonstrator: hover over the mug, descend until the pads straddle it, close, then drag it along
    the table to the goal (stateless phases from the observation, as MetaWorld's policies). ``noise`` adds
    N(0, noise²) to the action, then it is clipped to [−1, 1]."""

    def policy(state: State, key: jax.Array) -> jax.Array:
        obs = env.metaworld_obs(state.pipeline_state, state.info)
        hand, opening, mug, goal = obs[0:3], obs[3], obs[4:7], obs[36:39]
        down = mug + jnp.array([0.0, 0.0, HAND_DROP])
        xy_err = jnp.linalg.norm(hand[:2] - mug[:2])
        closed_on_mug = (opening > HELD_OPENING[0]) & (opening < HELD_OPENING[1])
        held = closed_on_mug & (xy_err < HELD_RADIUS) & (hand[2] - down[2] < HELD_HEIGHT)
        aligned = xy_err < ALIGN
        is_low = jnp.abs(hand[2] - down[2]) < LOW
        above = jnp.concatenate([mug[:2], (mug[2] + HOVER)[None]])
        drag = goal + jnp.array([0.0, 0.0, HAND_DROP])  # along the table (the goal z is the table top)
        # Misaligned: low and near, correct xy at this height; low and far, rise straight up (never sweep the mug
        # with the pads); high, fly over the mug.
        high = hand[2] > mug[2] + CLEAR
        level = jnp.concatenate([mug[:2], hand[2:3]])
        rise = jnp.concatenate([hand[:2], (mug[2] + HOVER)[None]])
        target = jnp.where(held, drag,
                           jnp.where(aligned, down,
                                     jnp.where(high, above, jnp.where(xy_err < NUDGE, level, rise))))
        effort = jnp.where(opening < TOUCH_OPENING, GRIP_HOLD, GRIP_CLOSE)
        grip = jnp.where(held | (aligned & is_low), effort, -1.0)
        limit = jnp.where(held, DRAG_SPEED, 1.0)
        action = jnp.concatenate([jnp.clip(GAIN * (target - hand), -limit, limit), grip[None]])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy
