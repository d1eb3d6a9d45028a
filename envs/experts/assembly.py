"""Assembly scripted expert: MetaWorld's assembly-v3 policy (sawyer_assembly_v3_policy.py) on the 39-D observation,
tuned to our hand (see :mod:`envs.experts`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.experts.common import Policy
from envs.metaworld.assembly import Assembly

GAIN = 10.0  # MetaWorld's p
GRIP = 0.6  # MetaWorld's closing effort
GRASP_SHIFT = (-0.02, 0.0, 0.0)  # W = handle + this: the hand holds the handle 2 cm toward the ring (MetaWorld's)
ABOVE_PEG = (0.12, 0.0, 0.14)  # P = goal + this: the ring centre 1 cm in +x of the peg, raised (MetaWorld's)
HOVER = 0.1  # approach height above W (MetaWorld's)
GRASP_HEIGHT = 0.03  # hand above W when grasping (MetaWorld's)
DROP = 0.2  # P − DROP: where the hand goes once over the peg (MetaWorld's)
XY_TOL = 0.02  # MetaWorld's
HOLD_Z_TOL = 0.05  # the handle is in the hand when within this of W in z (MetaWorld's grasp-phase test)
LIFT_Z_TOL = 0.04  # MetaWorld's
CLOSE_Z_TOL = 0.01  # ours: close only once the hand is this close to its grasp height (pads over the whole handle)
CLOSED = 0.45  # ours: gripper distance (obs[3]) below which the fingers hold the handle (0.5 = pads on its faces)


def expert(env: Assembly, noise: float = 0.0, peg_offset: float | jax.Array = 0.0,
           ring_hover: float | jax.Array = -1.0) -> Policy:
    """Assembly demonstrator, MetaWorld's stateless phase logic (first match wins) on ``env.metaworld_obs``, with
    the grasp test tuned to our hand (ours: MetaWorld closes and lifts on height alone; our pads then pinch only
    the top of the handle and the nut twists out):

    1. hand xy farther than ``XY_TOL`` from W → go above W by ``HOVER``, open;
    2. handle held and hand xy within ``XY_TOL`` of P → go to P − ``DROP`` (down over the peg);
    3. handle not held (gripper distance ≥ ``CLOSED`` or W farther than ``HOLD_Z_TOL`` in z) → go to
       W + ``GRASP_HEIGHT``, closing (``GRIP``) only within ``CLOSE_Z_TOL`` of that height, else open;
    4. hand z farther than ``LIFT_Z_TOL`` from P → straight up to P's height;
    5. otherwise → go to P.

    Action ``GAIN · (to − hand)`` (the env clips it), plus N(0, noise²), clipped to [−1, 1].

    ``peg_offset`` (m, may be traced) moves P along world y, so that the ring comes down beside the peg instead of
    over it (`experiments/flow_tempo.py --peg-offsets`: what eq. 4 pays a near miss); 0 is MetaWorld's policy.
    ``ring_hover`` (m, may be traced; < 0: off, MetaWorld's policy) stops phase 2's descent with the hand
    ``GRASP_HEIGHT + ring_hover`` above the peg top, so that the ring, hanging about ``GRASP_HEIGHT`` below the
    hand, is held about ``ring_hover`` over the peg instead of set on it (`flow_tempo.py --ring-hovers`: what
    eq. 4 pays a ring held over the peg).
    """
    shift = jnp.asarray(GRASP_SHIFT)
    above = jnp.asarray(ABOVE_PEG) + jnp.asarray(peg_offset, jnp.float32) * jnp.array([0.0, 1.0, 0.0])
    up = jnp.array([0.0, 0.0, 1.0])

    def policy(state: State, key: jax.Array) -> jax.Array:
        obs = env.metaworld_obs(state.pipeline_state, state.info)
        hand, opening, handle, goal = obs[0:3], obs[3], obs[4:7], obs[36:39]
        w = handle + shift
        p = goal + above
        far_w = jnp.linalg.norm(hand[:2] - w[:2]) > XY_TOL
        held = (opening < CLOSED) & (jnp.abs(hand[2] - w[2]) < HOLD_Z_TOL)
        at_p = held & (jnp.linalg.norm(hand[:2] - p[:2]) <= XY_TOL)
        low_p = jnp.abs(hand[2] - p[2]) > LIFT_Z_TOL
        grasp = w + GRASP_HEIGHT * up
        drop = p - DROP * up
        hover_z = jnp.maximum(drop[2], goal[2] + GRASP_HEIGHT + ring_hover)
        drop = jnp.where(jnp.asarray(ring_hover) >= 0.0, drop.at[2].set(hover_z), drop)
        to = jnp.where(far_w, w + HOVER * up,
                       jnp.where(at_p, drop,
                                 jnp.where(~held, grasp,
                                           jnp.where(low_p, jnp.stack([hand[0], hand[1], p[2]]), p))))
        closing = held | (~far_w & (jnp.abs(hand[2] - grasp[2]) < CLOSE_Z_TOL))
        grip = jnp.where(closing, GRIP, 0.0)
        action = jnp.concatenate([GAIN * (to - hand), grip[None]])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy
