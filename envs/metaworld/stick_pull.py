"""StickPull (MetaWorld v3 ``stick-pull-v3``, SPEC.md §5): pick a stick up, thread it through the handle loop of a
thermos and drag the thermos to the goal with it.

MetaWorld facts (``SawyerStickPullEnvV3``, envs/sawyer_stick_pull_v3.py, stick.xml and thermos.xml;
/work/notes/metaworld_facts.md §B5):

* Limits: ``hand_low`` (−0.5, 0.35, 0.05), ``hand_high`` (0.5, 1, 0.5), ``hand_init`` (0, 0.6, 0.2).
* Randomisation: the stick xy uniform in (−0.1, 0.55) … (0.0, 0.65) (z drawn in [0, 0.001], replaced by 0.02),
  the goal xy uniform in (0.35, 0.45) … (0.45, 0.55) (z drawn in [0.0199, 0.0201], replaced by 0.02). MetaWorld
  redraws while the stick and goal are closer than 0.1 m in xy: impossible (stick x ≤ 0, goal x ≥ 0.35), so the
  plain uniform draw is exact.
* The stick: a free box of half sizes (0.05, 0.02, 0.02) (long axis x), 0.02 kg, site ``stick_end`` at
  (+0.05, 0, 0), resting at z = 0.02. The thermos: body ``object`` fixed at (0.2, 0.6, 0) carrying an inner
  body on the slides ``obj_slidex`` / ``obj_slidey`` (range ±0.2, limited, damping 1; reset at (0, 0.09), so
  the thermos stands at (0.2, 0.69)), mass 3.27: a cylinder of radius 0.06 over z 0.04 … 0.24, a base, a cap,
  and a handle loop on its −y side (an outer vertical bar at y −0.135, z 0.064 … 0.2, and horizontal bars at
  z 0.069 and 0.195 spanning y −0.13 … −0.05; the opening, along x, is about 7 cm in y by 11.6 cm in z).
  Site ``insertion`` at (0, −0.09, 0.132) in the inner body, the loop's centre: (0.2, 0.6, 0.132) after reset.
* Success: ‖insertion − target‖ ≤ 0.12 (3-D; the handle stays at z 0.132 and the target is at z 0.02, so this
  needs an xy error ≤ 0.043) AND the stick is inserted: stick_end_x ≥ insertion_x,
  |stick_end_y − insertion_y| ≤ 0.04, |stick_end_z − insertion_z| ≤ 0.06.
* Observation slots: obs[4:7] the stick body position, obs[7:11] its scipy (x, y, z, w) quaternion
  ((0, 0, 0, 1) at rest), obs[11:14] the insertion site, obs[14:18] = 0. The goal (obs[36:39]) is the target.

A consequence of MetaWorld's layout: the slide limit keeps the insertion site at x ≤ 0.4, so a target with
x > 0.4 + 0.043 cannot be reached: 6.9 % of MetaWorld's goals (63 of 1000 random resets), which caps any policy at
≈ 93 % (MetaWorld's own scripted policy: 18 of 20). ``thermos_travel`` changes the limit (default MetaWorld's
0.2; 0.25 makes every goal reachable).

Objects (ours where marked).

* The stick: MetaWorld's box (``stick_geom``) and site.
* The thermos: MetaWorld's fixed body and slides. Collision geoms (capsules ≈ cylinders and thin boxes, cheap in
  MJX): the cylinder as a vertical capsule ``thermos_body`` (radius 0.06, z 0.04 … 0.24 at its tips); each loop
  bar as a capsule of radius 0.005 (MetaWorld's bars are boxes 1 cm thick in z or y and 2 cm in x) whose inner
  faces are MetaWorld's: ``thermos_loop_outer`` (vertical, y −0.135), ``thermos_loop_top`` (z 0.195) and
  ``thermos_loop_bottom`` (z 0.069). Base and cap are visual. Ours: the slides also get a dry friction
  ``SLIDE_FRICTIONLOSS`` (the thermos standing on the table): with MetaWorld's damping 1 alone a pushed 3.27 kg
  thermos coasts with a 3.3 s time constant, so no push could stop it at the goal; MetaWorld's own policy is
  slow and succeeds on 18 of 20 resets.

Collisions (9 pairs): the stick with the table (box–plane), the two finger pads, the loop's outer bar and the
thermos body (box–capsule); the two pads with the loop's top and outer bars (capsule–capsule: the hand pushes the
thermos in +x through them while the stick in the loop pulls it in −y). Ours, for speed: the stick does not
collide with the loop's top and bottom bars (box–capsule pairs are the costly ones: with them the scene runs
4.9k instead of 6.7k physics steps/s at 16 envs on the CPU); the success test's |Δz| ≤ 0.06 is the loop's own
height (±0.058), and a stick held in the hand meets the top bar only after the pads do. The pads do not touch the
thermos body (the expert never reaches it; 2 pairs saved).

Randomisation vector ``init [6]`` = MetaWorld's rand vec: (stick x, y, z, goal x, y, z); the stick is placed at
(x, y, 0.02), flat, and the target is (goal x, goal y, 0.02), as MetaWorld does.

Metrics (eq. 5):
  * ``success``: MetaWorld's test above (``success_distance`` 0.12, ``insert_y`` 0.04, ``insert_z`` 0.06);
  * ``subgoal`` (MetaWorld's reward-side grasp, with contacts for its tcp test): both pads touch the stick (MJX
    contact distance below ``contact_distance``) and the stick is lifted: z > 0.02 + ``lift_height``;
  * ``d_grip``: distance from the tcp to the stick centre (MetaWorld's ``tcp_to_stick``) (m).

Camera: ``corner3`` (MetaWorld's, high over the front right); stick and thermos are in view over the whole
randomisation range and the thermos over its whole travel (tests/test_stick_pull.py; ``corner`` puts the thermos
at the image edge). Keypoints chosen at reset (19 % on the stick) stay 96 % visible with the thermos dragged to
(0.4, 0.46) and the stick in its loop, and move by 87 px on average (8 resets, 128 keypoints).

Keypoints (``tracked``, ours; the paper does not say which objects its StickPull flow follows): by default on the
stick, the thermos body and its loop (``"stick_thermos"``), or on the stick alone (``"stick"``). Neither trained a
success on the H100, nor did the default with a δ-flow per object (``flow_objects="each"``; RESULTS.md, issue 4,
2026-12-25). With the thermos tracked, its points are most of the
centroid of eq. 2 and move only once the stick drags it, so a stick carried along its path without the thermos
leaves ~57 px of the prior's translation unmatched. With the stick alone, a stick held up along the camera ray
(0.46 m over the table, the thermos never touched) matches the 2-D flow to 11 px and earns eq. 5's flow term
(~0.99 a step) instead of success (1).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.flow_env import contact_distance, positive_fields
from envs.metaworld import scene as mw_scene
from envs.metaworld.base import MetaWorldEnv, MetaWorldTaskConfig
from envs.mjcf import numbers as _f
from envs.prior import PriorBank

# MetaWorld's ranges and reset values (sawyer_stick_pull_v3.py).
HAND_LOW = (-0.5, 0.35, 0.05)
HAND_HIGH = (0.5, 1.0, 0.5)
HAND_INIT = (0.0, 0.6, 0.2)
STICK_LOW = (-0.1, 0.55, 0.0)
STICK_HIGH = (0.0, 0.65, 0.001)
GOAL_LOW = (0.35, 0.45, 0.0199)
GOAL_HIGH = (0.45, 0.55, 0.0201)
REST_Z = 0.02  # stick and target z (MetaWorld's stick_init_pos z)

# The stick (stick.xml).
STICK_HALF = (0.05, 0.02, 0.02)
STICK_MASS = 0.02
STICK_END = (0.05, 0.0, 0.0)
# The thermos (thermos.xml), in the inner body's frame.
THERMOS_BASE = (0.2, 0.6, 0.0)  # body "object"
THERMOS_RESET = (0.0, 0.09)  # slide positions at reset
THERMOS_TRAVEL = 0.2  # slide range ±
THERMOS_MASS = 3.27
SLIDE_DAMPING = 1.0
SLIDE_FRICTIONLOSS = 20.0  # ours (N), see the module docstring
BODY_RADIUS = 0.06
BODY_Z = (0.04, 0.24)
INSERTION = (0.0, -0.09, 0.132)
BAR_RADIUS = 0.005
OUTER_BAR = (0.0, -0.135, 0.064, 0.0, -0.135, 0.2)  # fromto, tips included (MetaWorld: z 0.132 ± 0.068)
TOP_BAR = (0.0, -0.13, 0.195, 0.0, -0.05, 0.195)  # MetaWorld: y −0.09 ± 0.04
BOTTOM_BAR = (0.0, -0.13, 0.069, 0.0, -0.05, 0.069)

STICK_BODY = "stick"
STICK_GEOM = "stick_geom"
THERMOS_BODY = "thermos"
BODY_GEOM = "thermos_body"
LOOP_GEOMS = ("thermos_loop_outer", "thermos_loop_top", "thermos_loop_bottom")
STICK_RGBA = "0.15 0.3 0.5 1"
THERMOS_RGBA = "0.2 0.55 0.3 1"
METAL_RGBA = "0.7 0.7 0.72 1"
TRACKED = {"stick": (STICK_GEOM,), "stick_thermos": (STICK_GEOM, BODY_GEOM, *LOOP_GEOMS)}
"""The geoms keypoints are chosen on, by :attr:`StickPullConfig.tracked`."""


@dataclasses.dataclass(frozen=True)
class StickPullConfig(MetaWorldTaskConfig):
    """StickPull settings: :class:`~envs.metaworld.base.MetaWorldTaskConfig` with MetaWorld's stick-pull-v3 values
    plus the task thresholds.

    Attributes:
      success_distance: insertion-site–target distance for success (m; MetaWorld's 0.12, 3-D).
      insert_y, insert_z: stick-end–insertion-site bounds of "inserted" in y and z (m; MetaWorld's 0.04, 0.06).
      thermos_travel: range ± of the thermos slides (m; MetaWorld's 0.2).
      contact_distance: contact distance below which a pad touches the stick (m; ours: 2 mm).
      lift_height: stick lift above its rest height that counts as grasped (m; MetaWorld's reward-side 0.01).
      tracked: what the keypoints are chosen on, one of ``TRACKED`` (ours; the paper does not say): ``"stick"``,
        the stick alone, or ``"stick_thermos"``, the stick, the thermos body and its loop (module docstring,
        "Keypoints").
    """

    hand_low: tuple[float, float, float] = HAND_LOW
    hand_high: tuple[float, float, float] = HAND_HIGH
    hand_init: tuple[float, float, float] = HAND_INIT
    camera: str = "corner3"
    success_distance: float = 0.12
    insert_y: float = 0.04
    insert_z: float = 0.06
    thermos_travel: float = THERMOS_TRAVEL
    contact_distance: float = 0.002
    lift_height: float = 0.01
    tracked: str = "stick_thermos"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.tracked not in TRACKED:
            raise ValueError(f"tracked must be one of {tuple(TRACKED)}, got {self.tracked!r}")
        positive_fields(self, ("success_distance", "insert_y", "insert_z", "thermos_travel", "contact_distance",
                               "lift_height"))
        if self.camera not in mw_scene.CAMERAS:
            raise ValueError(f"camera must be one of {tuple(mw_scene.CAMERAS)}, got {self.camera!r}")
        if not THERMOS_RESET[1] < self.thermos_travel:
            raise ValueError(f"thermos_travel must exceed the reset slide position {THERMOS_RESET[1]}, "
                             f"got {self.thermos_travel!r}")


def default_config() -> StickPullConfig:
    """The StickPull defaults."""
    return StickPullConfig()


def sample_rand_vec(key: jax.Array) -> jax.Array:
    """``[6]`` MetaWorld's rand vec (stick xyz, goal xyz), uniform in its boxes (module docstring)."""
    lo = jnp.asarray((*STICK_LOW, *GOAL_LOW), jnp.float32)
    hi = jnp.asarray((*STICK_HIGH, *GOAL_HIGH), jnp.float32)
    return jax.random.uniform(key, (6,), minval=lo, maxval=hi)


def is_inserted(stick_end: jax.Array, handle: jax.Array, insert_y: float = 0.04, insert_z: float = 0.06) -> jax.Array:
    """MetaWorld's ``_stick_is_inserted`` for ``stick_end [3]`` and the insertion site ``handle [3]`` (bool)."""
    return ((stick_end[0] >= handle[0]) & (jnp.abs(stick_end[1] - handle[1]) <= insert_y)
            & (jnp.abs(stick_end[2] - handle[2]) <= insert_z))


class StickPull(MetaWorldEnv):
    """MetaWorld's stick-pull-v3 on the mocap hand (see the module docstring); ``StickPull(config, bank=None)``."""

    name = "stick_pull"
    init_size = 6
    object_body = STICK_BODY
    object_geoms = TRACKED["stick_thermos"]

    def __init__(self, config: StickPullConfig | None = None, bank: PriorBank | None = None):
        config = config if config is not None else default_config()
        self.object_geoms = TRACKED[config.tracked]
        super().__init__(config, bank)
        m = self._mj_model
        free = m.joint(STICK_BODY).id
        self._stick_qadr = int(m.jnt_qposadr[free])
        self._stick_dadr = int(m.jnt_dofadr[free])
        slides = [m.joint(j).id for j in ("obj_slidex", "obj_slidey")]
        self._slide_qadr = np.array([m.jnt_qposadr[j] for j in slides], np.int32)
        self._slide_dadr = np.array([m.jnt_dofadr[j] for j in slides], np.int32)
        self._stick_end = int(m.site("stick_end").id)
        self._insertion = int(m.site("insertion").id)
        self._stick_geom = int(m.geom(STICK_GEOM).id)
        self._pad_geoms = tuple(int(m.geom(p).id) for p in mw_scene.PAD_GEOMS)

    # ---- task hooks -------------------------------------------------------------------------------
    def objects_xml(self) -> str:
        cfg: StickPullConfig = self._config  # type: ignore[assignment]
        travel = cfg.thermos_travel
        slides = "\n".join(
            f'        <joint name="{n}" type="slide" axis="{a}" range="{-travel:g} {travel:g}" limited="true" '
            f'damping="{SLIDE_DAMPING:g}" frictionloss="{SLIDE_FRICTIONLOSS:g}"/>'
            for n, a in (("obj_slidex", "1 0 0"), ("obj_slidey", "0 1 0")))
        loop = "\n".join(f'        <geom name="{g}" type="capsule" size="{BAR_RADIUS}" fromto="{_f(*ft)}" '
                         f'rgba="{METAL_RGBA}"/>' for g, ft in zip(LOOP_GEOMS, (OUTER_BAR, TOP_BAR, BOTTOM_BAR),
                                                                   strict=True))
        r = BODY_RADIUS
        return f"""
    <body name="{STICK_BODY}" pos="{_f(-0.05, 0.6, REST_Z)}">
      <freejoint name="{STICK_BODY}"/>
      <geom name="{STICK_GEOM}" type="box" size="{_f(*STICK_HALF)}" mass="{STICK_MASS}" rgba="{STICK_RGBA}"/>
      <site name="stick_end" pos="{_f(*STICK_END)}" size="0.008" rgba="0 0.8 0 1"/>
    </body>
    <body name="object" pos="{_f(*THERMOS_BASE)}">
      <body name="{THERMOS_BODY}">
{slides}
        <inertial pos="0 0 0.14" mass="{THERMOS_MASS}" diaginertia="0.014 0.014 0.006"/>
        <geom name="{BODY_GEOM}" type="capsule" size="{r}" fromto="{_f(0, 0, BODY_Z[0] + r, 0, 0, BODY_Z[1] - r)}"
              rgba="{THERMOS_RGBA}"/>
        <geom class="visual" type="cylinder" size="0.062 0.02" pos="0 0 0.02" rgba="{METAL_RGBA}"/>
        <geom class="visual" type="cylinder" size="0.05 0.03" pos="0 0 0.255" rgba="{METAL_RGBA}"/>
{loop}
        <site name="insertion" pos="{_f(*INSERTION)}" size="0.005" rgba="1 0 0 1"/>
      </body>
    </body>"""

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        stick = tuple((STICK_GEOM, g) for g in ("table", *mw_scene.PAD_GEOMS, LOOP_GEOMS[0], BODY_GEOM))
        pads = tuple((p, g) for g in LOOP_GEOMS[:2] for p in mw_scene.PAD_GEOMS)
        return stick + pads

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[6]`` = MetaWorld's rand vec (stick xyz, goal xyz), see the module docstring."""
        return sample_rand_vec(key)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        stick = jnp.concatenate([init[0:2], jnp.asarray([REST_Z, 1.0, 0.0, 0.0, 0.0], jnp.float32)])
        qpos = d.qpos.at[self._stick_qadr:self._stick_qadr + 7].set(stick)
        qpos = qpos.at[self._slide_qadr].set(jnp.asarray(THERMOS_RESET, jnp.float32))
        qvel = d.qvel.at[self._stick_dadr:self._stick_dadr + 6].set(0.0).at[self._slide_dadr].set(0.0)
        return d.replace(qpos=qpos, qvel=qvel)

    def object_slots(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[14]`` = stick xyz, stick quaternion (x, y, z, w), insertion site xyz, zeros (module docstring)."""
        w, x, y, z = (d.xquat[self._body_id][i] for i in range(4))
        return jnp.concatenate([d.xpos[self._body_id], jnp.stack([x, y, z, w]), self.insertion_pos(d),
                                jnp.zeros(4, jnp.float32)])

    def goal(self, info: dict[str, Any]) -> jax.Array:
        """``[3]`` MetaWorld's target, (goal x, goal y, 0.02)."""
        init = info["init"]
        return jnp.stack([init[3], init[4], jnp.float32(REST_Z)])

    # ---- privileged state (metrics, tests) ------------------------------------------------------------
    def insertion_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the loop centre (site ``insertion``)."""
        return d.site_xpos[self._insertion]

    def stick_end(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the stick's +x end (site ``stick_end``)."""
        return d.site_xpos[self._stick_end]

    def thermos_offset(self, d: mjx.Data) -> jax.Array:
        """``[2]`` the thermos slides' positions (m)."""
        return d.qpos[self._slide_qadr]

    def pad_stick_distances(self, d: mjx.Data) -> jax.Array:
        """``[2]`` MJX contact distances (m) of the right / left pad to the stick (smallest over each pair's
        contacts; 1 when none)."""
        return jnp.stack([contact_distance(d, [(pad, self._stick_geom)]) for pad in self._pad_geoms])

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: StickPullConfig = self._config  # type: ignore[assignment]
        handle = self.insertion_pos(d)
        near = jnp.linalg.norm(handle - self.goal(info)) <= cfg.success_distance
        success = near & is_inserted(self.stick_end(d), handle, cfg.insert_y, cfg.insert_z)
        stick = d.xpos[self._body_id]
        lifted = stick[2] > REST_Z + cfg.lift_height
        subgoal = jnp.all(self.pad_stick_distances(d) < cfg.contact_distance) & lifted
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - stick)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
