"""DoorClose scripted expert on MetaWorld's 39-D observation, in the spirit of MetaWorld's door-close-v3 policy
(sawyer_door_close_v3_policy.py: come round behind the open door above the handle, then sweep to the goal) but
pushing the panel near its middle, where our thin capsule pads cannot slip past its end (see :mod:`envs.experts`).

The door's pose is read from the observation alone: the safe is ``goal − TARGET_OFFSET`` (MetaWorld's target
rule), the hinge is ``HINGE_OFFSET`` from it, and the hinge angle is the bearing of the observed handle about the
hinge minus the handle's bearing in the door frame.

Measured (experiments/expert_success.py, CPU): 1000 / 1000 random resets succeed (168.5 s); over 125 of them the
first success comes at agent step 22–27 (median 25) of 100.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs.experts.common import Policy
from envs.metaworld import door_close as dc
from envs.metaworld import scene as mw_scene

GAIN = 25.0  # MetaWorld's p
GRIP = -1.0  # ours: open (MetaWorld's 1.0 closes); the push target assumes the open pads' spread
PUSH_HEIGHT = 0.24  # hand z while pushing: the pads (z 0.195 … 0.285) overlap the panel above the handle (ours)
PUSH_RADIUS = 0.2  # hand distance from the hinge along the panel (m; ours: clear of the handle, ≥ 0.297)
APPROACH_GAP = -0.05  # hand offset from the panel's mid-plane (door-frame y) before the push (ours)
PAD_AXIS = mw_scene.PAD_FACE + mw_scene.PAD_RADIUS  # open pads' axes at hand y ± this
# Push target in the shut door's frame: the leading (+y) pad 2 mm short of the panel's handle-side face.
SHUT_GAP = -(dc.PANEL_HALF[1] + mw_scene.PAD_RADIUS + 0.002 + PAD_AXIS)
PUSH_WINDOW_Y = (-0.09, 0.0)  # door-frame y of the hand that counts as "behind the door, pushing" (ours)
PUSH_WINDOW_X = (0.1, 0.3)
Z_TOL = 0.03
HANDLE_BEARING = float(np.arctan2(dc.HANDLE_POS[1], dc.HANDLE_POS[0]))


def door_frame(handle: jax.Array, goal: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(hinge [3], ex [2], ey [2])``: the hinge position and the door frame's x / y axes in the world xy plane,
    from the observed ``handle [3]`` and ``goal [3]``."""
    hinge = goal - jnp.asarray(dc.TARGET_OFFSET) + jnp.asarray(dc.HINGE_OFFSET)
    rel = handle[:2] - hinge[:2]
    q = jnp.arctan2(rel[1], rel[0]) - HANDLE_BEARING
    c, s = jnp.cos(q), jnp.sin(q)
    return hinge, jnp.stack([c, s]), jnp.stack([-s, c])


def expert(env: dc.DoorClose, noise: float = 0.0) -> Policy:
    """DoorClose demonstrator (stateless, from ``env.metaworld_obs``):

    1. unless the hand is behind the door (door-frame x in ``PUSH_WINDOW_X``, y in ``PUSH_WINDOW_Y``, z within
       ``Z_TOL`` of ``PUSH_HEIGHT``): go to the approach point, ``PUSH_RADIUS`` along the panel and
       ``APPROACH_GAP`` off it on the handle side, at ``PUSH_HEIGHT`` (from the start at x = −0.5 the hand rises
       first, so its pads pass over the handle);
    2. otherwise go to the push target, where the leading pad rests 2 mm short of the shut panel: the pads sweep
       the door shut.

    Gripper ``GRIP`` throughout; action ``GAIN · (to − hand)`` (the env clips it), plus N(0, noise²), clipped.
    """
    shut = jnp.array([PUSH_RADIUS, SHUT_GAP])

    def policy(state: State, key: jax.Array) -> jax.Array:
        obs = env.metaworld_obs(state.pipeline_state, state.info)
        hand, handle, goal = obs[0:3], obs[4:7], obs[36:39]
        hinge, ex, ey = door_frame(handle, goal)
        rel = hand[:2] - hinge[:2]
        lx, ly = jnp.dot(rel, ex), jnp.dot(rel, ey)
        behind = ((lx > PUSH_WINDOW_X[0]) & (lx < PUSH_WINDOW_X[1]) & (ly > PUSH_WINDOW_Y[0]) & (ly < PUSH_WINDOW_Y[1])
                  & (jnp.abs(hand[2] - PUSH_HEIGHT) < Z_TOL))
        approach = hinge[:2] + PUSH_RADIUS * ex + APPROACH_GAP * ey
        push = hinge[:2] + shut
        to = jnp.concatenate([jnp.where(behind, push, approach), jnp.full((1,), PUSH_HEIGHT)])
        action = jnp.concatenate([GAIN * (to - hand), jnp.full((1,), GRIP)])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy
