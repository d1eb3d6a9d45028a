"""StickPull scripted expert on MetaWorld's 39-D observation, in the spirit of MetaWorld's stick-pull-v3 policy
(sawyer_stick_pull_v3_policy.py: grasp the stick, line it up with the handle loop, push it through, then drag the
thermos to the goal) but direct: MetaWorld's moves one axis group at a time with 2 cm tolerances and takes 92–483
steps; this one must finish within 200 (see :mod:`envs.experts`).

All targets are set for the stick, not the hand: the hand goes to ``stick target − (stick − hand)``, so a stick
that shifted in the grip is still put where it must be. The thermos only moves when pushed: in +x by the finger
pads against the loop's top and outer bars, in −y by the stick against the outer bar; the expert pushes until
the insertion site is at the goal (its x capped at the slide limit).

Measured (experiments/expert_success.py, CPU, 1000 random resets): 93.8 % succeed (162 s), the first success at
agent step 40–62 (median 46) of 100. Every reset whose goal is reachable succeeds (937 / 937); the 62 failures
are all goals with x > 0.443, out of reach behind MetaWorld's slide limit (:mod:`envs.metaworld.stick_pull`).
With ``thermos_travel=0.25`` all 1000 succeed (first success at step 40–57).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.experts.common import Policy
from envs.metaworld import scene as mw_scene
from envs.metaworld import stick_pull as sp

GAIN = 25.0  # MetaWorld's p
DRAG_GAIN = 10.0  # ours: gentler while the thermos is pushed, so that it stops where the push stops
DRAG_SPEED = 0.6  # ours: |action| cap (x, y) while pushing: the pushed thermos coasts ≤ 1.2 cm on its friction
GRIP = 0.7  # MetaWorld's closing effort
GRASP_DX = -0.01  # the hand grasps the stick this far behind its centre (x; ours)
GRASP_Z = 0.06  # hand z when grasping: pads z 0.015 … 0.105 over the 4 cm stick (ours)
HOVER_Z = 0.1  # hand z while it lines up over the stick (ours)
XY_TOL = 0.012  # hand–grasp-point xy distance before descending (ours)
CLOSE_Z_TOL = 0.008  # close once within this of GRASP_Z (ours)
HELD_OPENING = 0.7  # gripper distance (obs[3]) below which the fingers hold the stick (0.52 on its 4 cm)
HELD_TOL = 0.03  # the stick is held if within this of where the grasp put it relative to the hand
Y_SHIFT = -0.01  # stick centre y − insertion y while entering the loop (ours: 1 cm off the outer bar)
PRE_GAP = 0.03  # stick end this far before the loop plane when lining up
ALIGN_Y, ALIGN_Z = 0.012, 0.015  # line-up tolerances before entering
ENTER_ZONE = -0.04  # stick end − insertion x beyond which a lined-up stick enters
INSERTED = 0.01  # stick end past the loop plane by this: drag
PAD_REACH = sp.BAR_RADIUS + mw_scene.PAD_RADIUS  # pad axis behind the loop plane when the pads touch the top bar
PULL_Y = -((sp.INSERTION[1] - sp.OUTER_BAR[1]) - sp.BAR_RADIUS - sp.STICK_HALF[1])  # stick y − insertion y on the bar


def expert(env: sp.StickPull, noise: float = 0.0) -> Policy:
    """StickPull demonstrator (stateless, from ``env.metaworld_obs``); ``e`` = stick end x − insertion x:

    1. stick not held (gripper distance ≥ ``HELD_OPENING`` or the stick away from where the grasp puts it): go
       over the grasp point (``GRASP_DX`` behind the stick centre) at ``HOVER_Z``, then down to ``GRASP_Z`` and
       close (``GRIP``) there;
    2. held, and ``e < ENTER_ZONE`` or (``e < 0.005`` and not lined up): carry the stick to ``PRE_GAP`` before the
       loop, at the loop's height, ``Y_SHIFT`` off its centre;
    3. otherwise push in +x until the pads, on the loop's bars, have brought the insertion site to the goal x
       (capped at the slide limit); once ``e > INSERTED`` also pull the stick to ``PULL_Y`` from the goal y, so
       that it drags the outer bar until the insertion site is at the goal y.

    Action ``GAIN · (to − hand)`` (the env clips it), plus N(0, noise²), clipped to [−1, 1].
    """
    x_max = sp.THERMOS_BASE[0] + env.config.thermos_travel + sp.INSERTION[0]
    held_rel = jnp.array([-GRASP_DX, 0.0, sp.REST_Z - GRASP_Z])
    half = sp.STICK_END[0]

    def policy(state: State, key: jax.Array) -> jax.Array:
        obs = env.metaworld_obs(state.pipeline_state, state.info)
        hand, opening, stick, ins, goal = obs[0:3], obs[3], obs[4:7], obs[11:14], obs[36:39]
        rel = stick - hand
        held = (opening < HELD_OPENING) & (jnp.linalg.norm(rel - held_rel) < HELD_TOL)

        # 1. grasp
        grasp = stick + jnp.array([GRASP_DX, 0.0, 0.0])
        over = jnp.linalg.norm(hand[:2] - grasp[:2]) <= XY_TOL
        to_grasp = jnp.stack([grasp[0], grasp[1], jnp.where(over, GRASP_Z, HOVER_Z)])
        close = over & (jnp.abs(hand[2] - GRASP_Z) < CLOSE_Z_TOL)

        # 2. line up; 3. push and drag (stick targets)
        e = stick[0] + half - ins[0]
        lined = (jnp.abs(stick[1] - ins[1] - Y_SHIFT) < ALIGN_Y) & (jnp.abs(stick[2] - ins[2]) < ALIGN_Z)
        line_up = (e < ENTER_ZONE) | ((e < 0.005) & ~lined)
        pre = jnp.stack([ins[0] - PRE_GAP - half, ins[1] + Y_SHIFT, ins[2]])
        pull_y = jnp.where(e > INSERTED, goal[1] + PULL_Y, ins[1] + Y_SHIFT)
        push_x = jnp.minimum(goal[0], x_max) - PAD_REACH  # hand x
        drag = jnp.stack([push_x + rel[0], pull_y, ins[2]])
        to_held = jnp.where(line_up, pre, drag) - rel

        pushing = held & ~line_up
        to = jnp.where(held, to_held, to_grasp)
        move = jnp.where(pushing, jnp.clip(DRAG_GAIN * (to - hand), -DRAG_SPEED, DRAG_SPEED), GAIN * (to - hand))
        grip = jnp.where(held | close, GRIP, -1.0)
        action = jnp.concatenate([move, grip[None]])
        if noise > 0.0:
            action = action + noise * jax.random.normal(key, action.shape)
        return jnp.clip(action, -1.0, 1.0)

    return policy
