"""CoffeePush (MetaWorld v3 ``coffee-push-v3``, SPEC.md §5): push a mug across the table to the goal under the
spout of a coffee machine.

MetaWorld facts (``SawyerCoffeePushEnvV3``; /work/notes/metaworld_facts.md §B3):

* Limits: ``hand_low`` (−0.5, 0.40, 0.05), ``hand_high`` (0.5, 1, 0.5), ``hand_init`` (0, 0.4, 0.2).
* Randomisation: the mug start uniform in (−0.1, 0.55, −0.001) … (0.1, 0.65, 0.001), the mug goal uniform in
  (−0.05, 0.7, −0.001) … (0.05, 0.75, 0.001), the pair redrawn while ‖mug_xy − goal_xy‖ < 0.15; the machine
  body stands at goal + (0, 0.22, 0), so the goal is under its spout.
* Success: ‖mug − goal‖ ≤ 0.07 (3-D), the mug being its body ``obj``'s frame origin (the base).
* Observation slots: obs[4:7] = the mug body position, obs[7:11] = the scipy (x, y, z, w) quaternion of the mug
  (``(0, 0, 0, 1)`` upright); obs[11:18] = 0. The goal (obs[36:39]) is the mug goal.

Objects.

* The mug, a free body ``mug`` whose frame origin is MetaWorld's ``obj`` (the base): a vertical capsule
  ``mug_body`` of radius 0.028 spanning z 0.002 … 0.068 above the origin (MetaWorld's cylinder, radius 0.028,
  half-height 0.033 at z 0.035; capsule ≈ cylinder: MJX collides capsules cheaply and casts rays at them), a
  C-shaped handle of three thin visual capsules on its +x side (ours, for looks) where MetaWorld's handle
  cylinder is (x 0.034, z 0.042),
  and a foot ``mug_foot_x`` / ``mug_foot_y``: two crossed horizontal capsules (radius ``FOOT_RADIUS``, reaching
  ``FOOT_REACH`` from the axis) whose bottoms are the cylinder's base (z 0.002). Ours: the capsule alone is
  nearly a sphere (its straight part is 1.2 cm long) and would roll; the crossed foot gives it a flat four-point
  stand (plane–capsule contacts, two each). Mass 0.11 kg (MetaWorld's 0.1 + 0.01).
* The coffee machine, a mocap body ``coffee_machine`` at goal + (0, 0.22, 0) (per-env pose through
  ``mocap_pos``; no joint): MetaWorld's boxes (main box, upper box, spout frame) and, as visual capsules
  (ours: capsule ≈ cylinder), its spout and button. Only the main box ``machine_body`` collides, with the mug:
  it stops a mug pushed 9.4 cm past the goal (ours; this pair costs ≈ 10 % of the CPU physics speed, measured
  at 16 envs). MetaWorld's button slide and small spout cylinder are left out (coffee-push never presses it).

Collisions (5 pairs): the mug body with the two finger pads, with MetaWorld's pad contact (condim 4, friction
``PAD_FRICTION``: sliding 2, torsional 0.1; the scene's default pad pairs are condim 3), the mug body with the
machine's main box, the two foot capsules with the table plane. Why condim 4 (measured, same expert, same 64
keys): with condim-3 pad pairs (no torsional friction about the pad–mug normal) the expert solves 53 of 64
resets, with condim 4 64 of 64.

Randomisation vector ``init [6]`` = MetaWorld's rand vec: (mug x, mug y, mug z, goal x, goal y, goal z).
Branch-free resampling (ours, for a fixed shape): ``CANDIDATES`` vectors are drawn and the first one with
‖mug_xy − goal_xy‖ ≥ 0.15 kept (the farthest apart if none is). One draw is valid with probability ≈ 0.41
(measured, 10⁶ draws), so the fallback is taken with probability ≈ 0.59³² ≈ 6 · 10⁻⁸ and the kept vector follows
MetaWorld's rejection-sampled distribution. The mug is placed upright at rest at (x, y, z); its base is 2 mm
above its frame origin as in MetaWorld, so it drops 1–3 mm onto the table.

Metrics (eq. 5):
  * ``success``: ‖mug − goal‖ ≤ ``success_radius`` (MetaWorld's test);
  * ``subgoal`` (ours; ``CoffeePushConfig.subgoal``): ``"grasp"`` (default), the mug is held between the
    fingers: both finger pads within ``contact_tolerance`` of the mug body's surface (capsule–capsule surface
    distance; ≤ 0 when pressed in); ``"contact"``: either pad within it (the pads are the hand's only geoms that
    collide with the mug, so this is the hand touching it);
  * ``d_grip``: distance from the tcp to the grasp point ``GRASP_HEIGHT`` above the mug base (m; ours, the
    point between the pads when they straddle the mug low, as MetaWorld's policy grasps it).

Camera: ``corner2`` (MetaWorld's; fovy 60). The mug is in view over the whole randomisation range, start and
goal (tests/test_coffee_push.py). Ours, measured over 8 expert episodes (32 keypoints): a mean 89 % of the
keypoints stay visible (``corner``: 68 %, ``corner3``: 86 %; the hand hides the rest); the mug's longest path
(start corner to the opposite goal corner) spans 55 px (``corner``: 35, ``corner3``: 79).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.flow_env import positive_fields
from envs.metaworld import scene as mw_scene
from envs.metaworld.base import MetaWorldEnv, MetaWorldTaskConfig
from envs.metaworld.geometry import capsule_gap, scipy_quat_xyzw
from envs.mjcf import numbers as _f
from envs.prior import PriorBank

# MetaWorld's randomisation (§B3).
MUG_LOW = (-0.1, 0.55, -0.001)
MUG_HIGH = (0.1, 0.65, 0.001)
GOAL_LOW = (-0.05, 0.7, -0.001)
GOAL_HIGH = (0.05, 0.75, 0.001)
MIN_SEPARATION = 0.15  # ‖mug_xy − goal_xy‖ of a kept draw (m)
MACHINE_OFFSET = (0.0, 0.22, 0.0)  # coffee machine body − goal
SUBGOALS = ("grasp", "contact")  # CoffeePushConfig.subgoal
CANDIDATES = 32

# Mug geometry (m): MetaWorld's cylinder radius 0.028 over z 0.002 … 0.068 above the body origin.
MUG_RADIUS = 0.028
MUG_BOTTOM = 0.002
MUG_TOP = 0.068
MUG_MASS = 0.11
FOOT_RADIUS = 0.004
FOOT_REACH = 0.022  # foot capsule end (surface) from the mug axis
GRASP_HEIGHT = 0.01  # grasp point above the mug base (ours)
MUG_RGBA = "0.92 0.92 0.88 1"

# Coffee machine (MetaWorld's boxes, relative to the machine body).
MACHINE_HALF = (0.1, 0.098, 0.115)
MACHINE_RGBA = "0.25 0.25 0.28 1"

# MetaWorld's pad contact: sliding 2, torsional 0.1, rolling 0.002 (condim 4).
PAD_FRICTION = (2.0, 2.0, 0.1, 0.002, 0.002)

MUG_GEOMS = ("mug_body", "mug_handle_top", "mug_handle_bottom", "mug_handle_side")


@dataclasses.dataclass(frozen=True)
class CoffeePushConfig(MetaWorldTaskConfig):
    """CoffeePush settings: :class:`~envs.metaworld.base.MetaWorldTaskConfig` with MetaWorld's coffee-push values.

    Attributes:
      success_radius: mug–goal distance for success (m; MetaWorld's 0.07).
      contact_tolerance: pad–mug surface distance that counts as touching (m; ours: 0.004).
      motion_threshold_px: the demos' moving filter (ours: 15 px, not the paper's 50). In MetaWorld's corner2 view
        the pushed mug's keypoints move 25–42 px (10th–90th percentile of their largest displacement, 64 expert
        demos, 2026-12-23), so at 50 px none survived and the flow term paid R_δ = 1 to any agent at the mug.
      subgoal: eq. 5's subgoal (ours): ``"grasp"`` (default: both pads on the mug, how MetaWorld's policy holds
        it) or ``"contact"`` (either pad on it: the mug is being pushed). Learned policies push the mug with
        one pad rather than hold it (RESULTS.md, issue 4: the grasp subgoal held in ≤ 1.2 % of their steps), so
        under ``"grasp"`` eq. 5's flow term seldom acts on them; ``"contact"`` lets δ-flow shape the push.
    """

    hand_low: tuple[float, float, float] = (-0.5, 0.40, 0.05)
    hand_high: tuple[float, float, float] = (0.5, 1.0, 0.5)
    hand_init: tuple[float, float, float] = (0.0, 0.4, 0.2)
    action_repeat: int = 2
    camera: str = "corner2"
    success_radius: float = 0.07
    contact_tolerance: float = 0.004
    motion_threshold_px: float = 15.0
    subgoal: Literal["grasp", "contact"] = "grasp"

    def __post_init__(self) -> None:
        super().__post_init__()
        positive_fields(self, ("success_radius", "contact_tolerance"))
        if self.subgoal not in SUBGOALS:
            raise ValueError(f"subgoal must be one of {SUBGOALS}, got {self.subgoal!r}")


def default_config() -> CoffeePushConfig:
    """The CoffeePush defaults."""
    return CoffeePushConfig()


def _mug_xml() -> str:
    r, z0, z1 = MUG_RADIUS, MUG_BOTTOM + MUG_RADIUS, MUG_TOP - MUG_RADIUS
    fz, fl = MUG_BOTTOM + FOOT_RADIUS, FOOT_REACH - FOOT_RADIUS
    hr, hx0, hx1, hz0, hz1 = 0.005, MUG_RADIUS - 0.004, MUG_RADIUS + 0.018, 0.024, 0.058
    return f"""
    <body name="mug" pos="0 0.6 0">
      <freejoint name="mug"/>
      <inertial pos="0.003 0 0.036" mass="{MUG_MASS}" diaginertia="6e-5 6e-5 4.5e-5"/>
      <geom name="mug_body" type="capsule" size="{r}" fromto="{_f(0, 0, z0, 0, 0, z1)}" rgba="{MUG_RGBA}"/>
      <geom name="mug_handle_top" class="visual" type="capsule" size="{hr}" fromto="{_f(hx0, 0, hz1, hx1, 0, hz1)}"
            rgba="{MUG_RGBA}"/>
      <geom name="mug_handle_bottom" class="visual" type="capsule" size="{hr}"
            fromto="{_f(hx0, 0, hz0, hx1, 0, hz0)}" rgba="{MUG_RGBA}"/>
      <geom name="mug_handle_side" class="visual" type="capsule" size="{hr}" fromto="{_f(hx1, 0, hz0, hx1, 0, hz1)}"
            rgba="{MUG_RGBA}"/>
      <geom name="mug_foot_x" type="capsule" size="{FOOT_RADIUS}" fromto="{_f(-fl, 0, fz, fl, 0, fz)}"
            rgba="{MUG_RGBA}"/>
      <geom name="mug_foot_y" type="capsule" size="{FOOT_RADIUS}" fromto="{_f(0, -fl, fz, 0, fl, fz)}"
            rgba="{MUG_RGBA}"/>
    </body>"""


def _machine_xml() -> str:
    hx, hy, hz = MACHINE_HALF
    c = MACHINE_RGBA
    return f"""
    <body name="coffee_machine" mocap="true" pos="{_f(0, 0.72 + MACHINE_OFFSET[1], 0)}">
      <geom name="machine_body" type="box" size="{_f(hx, hy, hz)}" pos="{_f(0, 0, hz)}" rgba="{c}"/>
      <geom class="visual" type="box" size="0.1 0.098 0.07" pos="0 0 0.3" rgba="{c}"/>
      <geom class="visual" type="box" size="0.031 0.05 0.035" pos="0.069 -0.133 0.3" rgba="{c}"/>
      <geom class="visual" type="box" size="0.031 0.05 0.035" pos="-0.069 -0.133 0.3" rgba="{c}"/>
      <geom class="visual" type="box" size="0.1 0.05 0.018" pos="0 -0.133 0.352" rgba="{c}"/>
      <geom class="visual" type="box" size="0.1 0.05 0.018" pos="0 -0.133 0.248" rgba="{c}"/>
      <geom class="visual" type="capsule" size="0.016 0.025" pos="0 -0.141 0.168" rgba="0.6 0.6 0.62 1"/>
      <geom class="visual" type="capsule" size="0.02 0.008" pos="0 -0.19 0.3" quat="0.7071 0.7071 0 0"
            rgba="0.8 0.15 0.15 1"/>
      <site name="coffee_goal" pos="{_f(*(-v for v in MACHINE_OFFSET))}" size="0.01" rgba="0 1 0 0.4"/>
    </body>"""


def sample_rand_vec(key: jax.Array, candidates: int = CANDIDATES) -> jax.Array:
    """``[6]`` MetaWorld's rand vec (mug xyz, goal xyz), uniform in the boxes ``MUG_LOW`` … ``GOAL_HIGH`` and
    rejection-sampled to ``‖mug_xy − goal_xy‖ ≥ MIN_SEPARATION`` over ``candidates`` fixed draws (module
    docstring)."""
    lo = jnp.asarray(MUG_LOW + GOAL_LOW, jnp.float32)
    hi = jnp.asarray(MUG_HIGH + GOAL_HIGH, jnp.float32)
    cand = jax.random.uniform(key, (candidates, 6), minval=lo, maxval=hi)
    dist = jnp.linalg.norm(cand[:, 0:2] - cand[:, 3:5], axis=-1)
    valid = dist >= MIN_SEPARATION
    i = jnp.where(jnp.any(valid), jnp.argmax(valid), jnp.argmax(dist))
    return cand[i]


class CoffeePush(MetaWorldEnv):
    """MetaWorld's coffee-push on the mocap hand (see the module docstring); ``CoffeePush(config, bank=None)``."""

    name = "coffee_push"
    init_size = 6
    object_body = "mug"
    object_geoms = MUG_GEOMS

    def __init__(self, config: CoffeePushConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        m = self._mj_model
        joint = m.joint("mug")
        self._mug_qpos = int(joint.qposadr[0])
        self._mug_dof = int(joint.dofadr[0])
        self._mug_id = int(m.body("mug").id)
        self._machine_mocap = int(m.body_mocapid[m.body("coffee_machine").id])
        self._mug_geom = int(m.geom("mug_body").id)
        self._pad_ids = tuple(int(m.geom(g).id) for g in mw_scene.PAD_GEOMS)
        self._mug_size = np.asarray(m.geom_size[self._mug_geom, :2], np.float32)
        self._pad_size = np.asarray(m.geom_size[self._pad_ids[0], :2], np.float32)

    # ---- scene ----------------------------------------------------------------------------------------
    def objects_xml(self) -> str:
        return _mug_xml() + _machine_xml()

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        return (("mug_body", "machine_body"), ("mug_foot_x", "table"), ("mug_foot_y", "table"))

    def extra_xml(self) -> str:
        """The pad–mug pairs with MetaWorld's pad contact (condim 4: torsional friction, module docstring)."""
        pairs = "\n".join(
            f'    <pair geom1="mug_body" geom2="{p}" condim="4" friction="{_f(*PAD_FRICTION)}" solref="0.01 1" '
            'solimp="0.95 0.99 0.01"/>' for p in mw_scene.PAD_GEOMS)
        return f"  <contact>\n{pairs}\n  </contact>"

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[6]`` = (mug x, y, z, goal x, y, z), MetaWorld's rand vec (module docstring)."""
        return sample_rand_vec(key)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        pose = jnp.concatenate([init[0:3], jnp.array([1.0, 0.0, 0.0, 0.0], init.dtype)])
        qpos = d.qpos.at[self._mug_qpos:self._mug_qpos + 7].set(pose)
        qvel = d.qvel.at[self._mug_dof:self._mug_dof + 6].set(0.0)
        machine = init[3:6] + jnp.asarray(MACHINE_OFFSET, init.dtype)
        return d.replace(qpos=qpos, qvel=qvel, mocap_pos=d.mocap_pos.at[self._machine_mocap].set(machine))

    # ---- MetaWorld's observation ---------------------------------------------------------------------
    def mug_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the mug's frame origin (its base; MetaWorld's body ``obj``)."""
        return d.xpos[self._mug_id]

    def object_slots(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        quat = scipy_quat_xyzw(d.xmat[self._mug_id].reshape(3, 3))
        return jnp.concatenate([self.mug_pos(d), quat, jnp.zeros(7, jnp.float32)])

    def goal(self, info: dict[str, Any]) -> jax.Array:
        return info["init"][3:6]

    # ---- metrics --------------------------------------------------------------------------------------
    def pad_gaps(self, d: mjx.Data) -> jax.Array:
        """``[2]`` surface distances (m) of the right / left finger pads to the mug body."""
        return jnp.stack([capsule_gap(d, p, self._mug_geom, self._pad_size, self._mug_size) for p in self._pad_ids])

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: CoffeePushConfig = self._config  # type: ignore[assignment]
        mug = self.mug_pos(d)
        success = jnp.linalg.norm(mug - self.goal(info)) <= cfg.success_radius
        touching = self.pad_gaps(d) <= cfg.contact_tolerance
        subgoal = jnp.all(touching) if cfg.subgoal == "grasp" else jnp.any(touching)
        grasp_point = mug + jnp.array([0.0, 0.0, GRASP_HEIGHT])
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - grasp_point)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
