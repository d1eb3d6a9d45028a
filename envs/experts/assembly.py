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
GRASP_Z_TOL = 0.05  # MetaWorld's
LIFT_Z_TOL = 0.04  # MetaWorld's
GRIP_Z_TOL = 0.12  # MetaWorld's


def expert(env: Assembly, noise: float = 0.0) -> Policy:
    """Assembly demonstrator, MetaWorld's stateless phase logic (first match wins), on ``env.metaworld_obs``:

    1. hand xy farther than ``XY_TOL`` from W → go above W by ``HOVER``;
    2. hand xy within ``XY_TOL`` of P → go to P − ``DROP`` (down over the peg);
    3. hand z farther than ``GRASP_Z_TOL`` from W → go to W + ``GRASP_HEIGHT`` (descend to the handle);
    4. hand z farther than ``LIFT_Z_TOL`` from P → straight up to P's height;
    5. otherwise → go to P.

    Gripper ``GRIP`` (closing) once the hand is over W within ``XY_TOL`` and within ``GRIP_Z_TOL`` of it in z,
    else 0 (open). Action ``GAIN · (to − hand)`` (the env clips it), plus N(0, noise²), clipped to [−1, 1].
    """
    shift = jnp.asarray(GRASP_SHIFT)
    above = jnp.asarray(ABOVE_PEG)

    def policy(state: State, key: jax.Array) -> jax.Array:
        obs = env.metaworld_obs(state.pipeline_state, state.info)
        hand, handle, goal = obs[0:3], obs[4:7], obs[36:39]
        w = handle + shift
        p = goal + above
        far_w = jnp.linalg.norm(hand[:2] - w[:2]) > XY_TOL
        at_p = jnp.linalg.norm(hand[:2] - p[:2]) <= XY_TOL
        high_w = jnp.abs(hand[2] - w[2]) > GRASP_Z_TOL
        low_p = jnp.abs(hand[2] - p[2]) > LIFT_Z_TOL
        to = jnp.where(far_w, w + jnp.array([0.0, 0.0, HOVER]),
                       jnp.where(at_p, p - jnp.array([0.0, 0.0, DROP]),
                                 jnp.where(high_w, w + jnp.array([0.0, 0.0, GRASP_HEIGHT]),
                                           jnp.where(low_p, jnp.stack([hand[0], hand[1], p[2]]), p))))
        grip = jnp.where(far_w | (jnp.abs(hand[2] - w[2]) > GRIP_Z_TOL), 0.0, GRIP)
        action = jnp.concatenate([GAIN * (to - hand), grip[None]])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy
