"""DoorClose (MetaWorld v3 ``door-close-v3``, SPEC.md §5): push the open door of a safe shut.

MetaWorld facts (``SawyerDoorCloseEnvV3``, envs/sawyer_door_close_v3.py, sawyer_door_pull.xml and
objects/assets/doorlockB.xml; /work/notes/metaworld_facts.md §B2):

* Limits: ``hand_low`` (−0.5, 0.40, 0.05), ``hand_high`` (0.5, 1, 0.5), ``hand_init`` (−0.5, 0.6, 0.2).
* Randomisation: the door body (the safe's frame) uniform in (0, 0.85, 0.15) … (0.1, 0.95, 0.15); the target is
  door + (0.2, −0.2, 0) (≈ where the handle is with the door shut); the door starts open, hinge at −1.5708 rad
  (swung 90° towards the robot). MetaWorld's goal_low / goal_high only bound its goal space: unused.
* The door (``door_link``) hangs at (−0.185, −0.1, 0) in the safe's frame on the hinge ``doorjoint`` about z,
  range [−2, 0] (0 shut), damping 2, armature 0.001, mass 2.23; its panel is a box of half sizes
  (0.18, 0.01, 0.123) centred at (0.185, 0, 0); its handle (MetaWorld's four cylinders) stands out on the −y
  face, 0.31–0.46 m from the hinge.
* Success: ‖handle − target‖ ≤ 0.08, the handle being the frame of MetaWorld's re-centred handle mesh,
  (0.3757, −0.1071, 0) in ``door_link`` (site ``handle`` here); reached at about q ≥ −0.18 rad.
* Observation slots: obs[4:7] the handle position, obs[7:11] a scipy (x, y, z, w) quaternion of the handle,
  obs[11:18] = 0. The goal (obs[36:39]) is the target.

Objects.

* The safe (``doorlockB``), a mocap body at the door position (per-env pose through ``mocap_pos``; no joint):
  MetaWorld's collision boxes (side walls, top and bottom slabs, back wall) as visual geoms. Ours: the safe does
  not collide; nothing of the task touches it (the door stops at its hinge limit, as in MetaWorld).
* The door, a world body placed by two slides ``door_x`` / ``door_y`` (armature ``PLACE_ARMATURE``, damping
  ``PLACE_DAMPING``; the approach of :mod:`envs.opening`: MJX 3.17 leaves a jointed child of a moved mocap body
  at the model pose) and then the hinge ``doorjoint`` (MetaWorld's). The expert's push and the door hitting its
  stop move the placement by ≤ 0.13 mm over an episode (125 expert episodes; with armature = damping = 10⁵ it
  was 1 mm). The hinge limit keeps MetaWorld's (MuJoCo's default) softness: swept shut at the expert's speed the
  door passes its stop by ≤ 0.083 rad for a moment and settles within 0.006 rad of it. MetaWorld's z range is a
  single value, 0.15: the door's height is that of the model (the init's z is that constant).
* Geoms: the panel box ``door_panel`` (MetaWorld's), the handle stem ``door_handle_stem`` (MetaWorld's stem
  cylinder as a capsule, radius 0.013) and grip ``door_handle_bar`` (its thicker grip cylinder as a capsule,
  radius 0.023, stretched over the thinner grip's length 0.306 … 0.456 m); the rosette and the thin grip are
  visual capsules (ours: capsule ≈ cylinder, cheap in MJX). Inertia (ours; MetaWorld's comes from meshes): the
  panel box's, mass 2.23, at the panel centre.

Collisions (7 pairs): the two finger pads with the panel (capsule–box), the stem and the grip
(capsule–capsule); the palm with the panel.

Randomisation vector ``init [3]`` = MetaWorld's rand vec: the door (safe) position (x, y, z), z = 0.15.

Metrics (eq. 5):
  * ``success``: ‖handle − target‖ ≤ ``success_distance`` (MetaWorld's test, 0.08 m);
  * ``subgoal`` (ours: contact): a finger pad or the palm touches the door (MJX contact distance below
    ``contact_distance`` on one of the pairs);
  * ``d_grip``: distance from the tcp to the handle (m).

Observation quaternion (ours): MetaWorld reports the orientation of the handle mesh's principal axes, which the
facts do not give; here it is the door link's (a rotation by the hinge angle about z), (x, y, z, w) order.

Camera: ``corner`` (MetaWorld's, low at the front left). It faces the handle side of the door, open and shut:
keypoints chosen on the open door stay 89 % visible once it is shut (``corner2``: 7 %, ``corner3``: 15 %,
``topview``: 46 %; the others see the inner face, which ends inside the safe; 8 resets, 128 keypoints). The door,
open and shut, is in view over the whole randomisation range (tests/test_door_close.py).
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

# MetaWorld's ranges and reset values (sawyer_door_close_v3.py).
HAND_LOW = (-0.5, 0.40, 0.05)
HAND_HIGH = (0.5, 1.0, 0.5)
HAND_INIT = (-0.5, 0.6, 0.2)
DOOR_LOW = (0.0, 0.85, 0.15)
DOOR_HIGH = (0.1, 0.95, 0.15)
TARGET_OFFSET = (0.2, -0.2, 0.0)  # target = door + this
DOOR_OPEN = -1.5708  # hinge angle at reset (rad)
DOOR_MODEL = (0.0, 0.9, 0.15)  # the door body's model position (the placement slides' zero)

# The door (sawyer_door_pull.xml, doorlockB.xml), in the safe's frame / the door link's frame.
HINGE_OFFSET = (-0.185, -0.1, 0.0)  # door_link in the safe
HINGE_RANGE = (-2.0, 0.0)
HINGE_DAMPING = 2.0
HINGE_ARMATURE = 0.001
DOOR_MASS = 2.23
PANEL_POS = (0.185, 0.0, 0.0)
PANEL_HALF = (0.18, 0.01, 0.123)
HANDLE_POS = (0.3757, -0.1071, 0.0)  # MetaWorld's re-centred handle mesh frame (the observed handle)
STEM_RADIUS = 0.013
STEM_FROMTO = (0.325, -0.018, 0.0, 0.325, -0.112, 0.0)  # MetaWorld's: centre (0.325, −0.065), half 0.047, along y
BAR_RADIUS = 0.023
BAR_FROMTO = (0.306, -0.12, 0.0, 0.456, -0.12, 0.0)  # ours: the thick grip's radius over the thin grip's length
ROSETTE = (0.028, (0.325, 0.006, 0.0, 0.325, -0.018, 0.0))  # visual: radius, fromto
THIN_BAR = (0.019, (0.306, -0.12, 0.0, 0.456, -0.12, 0.0))  # visual
# The safe's boxes (half sizes, position) in its frame.
SAFE_BOXES = (
    ((0.016, 0.106, 0.15), (-0.204, 0.0, 0.0)),
    ((0.016, 0.106, 0.15), (0.204, 0.0, 0.0)),
    ((0.188, 0.106, 0.012), (0.0, 0.0, 0.138)),
    ((0.189, 0.106, 0.012), (0.0, 0.0, -0.138)),
    ((0.188, 0.012, 0.126), (0.0, 0.094, 0.0)),
)

PLACE_ARMATURE = 1.0e4  # ours: placement slides' armature (kg) and damping (N s/m); see the module docstring
PLACE_DAMPING = 1.0e6
DOOR_BODY = "door_link"
SAFE_BODY = "doorlockB"
PANEL_GEOM = "door_panel"
STEM_GEOM = "door_handle_stem"
BAR_GEOM = "door_handle_bar"
DOOR_GEOMS = (PANEL_GEOM, STEM_GEOM, BAR_GEOM)
DOOR_RGBA = "0.62 0.64 0.68 1"
HANDLE_RGBA = "0.2 0.2 0.22 1"
SAFE_RGBA = "0.45 0.47 0.52 1"


@dataclasses.dataclass(frozen=True)
class DoorCloseConfig(MetaWorldTaskConfig):
    """DoorClose settings: :class:`~envs.metaworld.base.MetaWorldTaskConfig` with MetaWorld's door-close-v3 values
    plus the task thresholds.

    Attributes:
      success_distance: handle–target distance at or below which the door counts as shut (m; MetaWorld's 0.08).
      contact_distance: contact distance below which a hand geom touches the door (m; ours: 2 mm).
    """

    hand_low: tuple[float, float, float] = HAND_LOW
    hand_high: tuple[float, float, float] = HAND_HIGH
    hand_init: tuple[float, float, float] = HAND_INIT
    camera: str = "corner"
    success_distance: float = 0.08
    contact_distance: float = 0.002

    def __post_init__(self) -> None:
        super().__post_init__()
        positive_fields(self, ("success_distance", "contact_distance"))


def default_config() -> DoorCloseConfig:
    """The DoorClose defaults."""
    return DoorCloseConfig()


def door_inertia() -> tuple[float, float, float]:
    """Diagonal inertia (kg m²) of the panel box of mass ``DOOR_MASS`` about its centre."""
    a, b, c = (2.0 * h for h in PANEL_HALF)
    k = DOOR_MASS / 12.0
    return k * (b * b + c * c), k * (a * a + c * c), k * (a * a + b * b)


def sample_door(key: jax.Array) -> jax.Array:
    """``[3]`` the door (safe) position, uniform in MetaWorld's box."""
    return jax.random.uniform(key, (3,), minval=jnp.asarray(DOOR_LOW), maxval=jnp.asarray(DOOR_HIGH))


def target_of(door: jax.Array) -> jax.Array:
    """``[3]`` MetaWorld's target for the door position ``door [3]``."""
    return door + jnp.asarray(TARGET_OFFSET, jnp.float32)


def handle_world(door: np.ndarray, q: float) -> np.ndarray:
    """``[3]`` NumPy: the handle position for the door at ``door [3]`` with hinge angle ``q`` (for tests)."""
    c, s = np.cos(q), np.sin(q)
    hx, hy, hz = HANDLE_POS
    return np.asarray(door) + np.asarray(HINGE_OFFSET) + np.array([c * hx - s * hy, s * hx + c * hy, hz])


class DoorClose(MetaWorldEnv):
    """MetaWorld's door-close-v3 on the mocap hand (see the module docstring); ``DoorClose(config, bank=None)``."""

    name = "door_close"
    init_size = 3
    object_body = DOOR_BODY
    object_geoms = (*DOOR_GEOMS, "door_rosette", "door_thin_bar")

    def __init__(self, config: DoorCloseConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        m = self._mj_model
        self._place_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ("door_x", "door_y")], np.int32)
        self._hinge_qadr = int(m.jnt_qposadr[m.joint("doorjoint").id])
        self._door_dadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in ("door_x", "door_y", "doorjoint")],
                                   np.int32)
        self._safe_mocap = int(m.body_mocapid[m.body(SAFE_BODY).id])
        self._handle_site = int(m.site("handle").id)
        hand = (*mw_scene.PAD_GEOMS, mw_scene.PALM_GEOM)
        self._pair_geoms = tuple((int(m.geom(a).id), int(m.geom(b).id)) for a, b in self.contact_pairs()
                                 if a in hand)

    # ---- task hooks -------------------------------------------------------------------------------
    def objects_xml(self) -> str:
        safe = "\n".join(f'      <geom class="visual" type="box" size="{_f(*h)}" pos="{_f(*p)}" rgba="{SAFE_RGBA}"/>'
                         for h, p in SAFE_BOXES)
        hinge = np.asarray(DOOR_MODEL) + np.asarray(HINGE_OFFSET)
        place = "\n".join(f'      <joint name="door_{n}" type="slide" axis="{_f(*a)}" armature="{PLACE_ARMATURE:g}" '
                          f'damping="{PLACE_DAMPING:g}" limited="false"/>'
                          for n, a in (("x", (1, 0, 0)), ("y", (0, 1, 0))))
        return f"""
    <body name="{SAFE_BODY}" mocap="true" pos="{_f(*DOOR_MODEL)}">
{safe}
    </body>
    <body name="{DOOR_BODY}" pos="{_f(*hinge)}" gravcomp="1">
{place}
      <joint name="doorjoint" type="hinge" axis="0 0 1" range="{_f(*HINGE_RANGE)}" damping="{HINGE_DAMPING}"
             armature="{HINGE_ARMATURE}"/>
      <inertial pos="{_f(*PANEL_POS)}" mass="{DOOR_MASS}" diaginertia="{_f(*door_inertia())}"/>
      <geom name="{PANEL_GEOM}" type="box" size="{_f(*PANEL_HALF)}" pos="{_f(*PANEL_POS)}" rgba="{DOOR_RGBA}"/>
      <geom name="{STEM_GEOM}" type="capsule" size="{STEM_RADIUS}" fromto="{_f(*STEM_FROMTO)}"
            rgba="{HANDLE_RGBA}"/>
      <geom name="{BAR_GEOM}" type="capsule" size="{BAR_RADIUS}" fromto="{_f(*BAR_FROMTO)}" rgba="{HANDLE_RGBA}"/>
      <geom name="door_rosette" class="visual" type="capsule" size="{ROSETTE[0]}" fromto="{_f(*ROSETTE[1])}"
            rgba="{HANDLE_RGBA}"/>
      <geom name="door_thin_bar" class="visual" type="capsule" size="{THIN_BAR[0]}" fromto="{_f(*THIN_BAR[1])}"
            rgba="{HANDLE_RGBA}"/>
      <site name="handle" pos="{_f(*HANDLE_POS)}" size="0.005" rgba="1 0 0 1"/>
    </body>"""

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        pads = tuple((p, g) for g in DOOR_GEOMS for p in mw_scene.PAD_GEOMS)
        return (*pads, (mw_scene.PALM_GEOM, PANEL_GEOM))

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[3]`` the door position, uniform in MetaWorld's box (module docstring)."""
        return sample_door(key).astype(jnp.float32)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        offset = init[0:2] - jnp.asarray(DOOR_MODEL[:2], jnp.float32)
        qpos = d.qpos.at[self._place_qadr].set(offset).at[self._hinge_qadr].set(DOOR_OPEN)
        qvel = d.qvel.at[self._door_dadr].set(0.0)
        safe = jnp.concatenate([init[0:2], jnp.asarray(DOOR_MODEL[2:], jnp.float32)])
        return d.replace(qpos=qpos, qvel=qvel, mocap_pos=d.mocap_pos.at[self._safe_mocap].set(safe))

    def object_slots(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[14]`` = handle xyz, door-link quaternion (x, y, z, w), zeros (module docstring)."""
        w, x, y, z = (d.xquat[self._body_id][i] for i in range(4))
        return jnp.concatenate([self.handle_pos(d), jnp.stack([x, y, z, w]), jnp.zeros(7, jnp.float32)])

    def goal(self, info: dict[str, Any]) -> jax.Array:
        """``[3]`` MetaWorld's target, door + (0.2, −0.2, 0)."""
        return target_of(info["init"][0:3])

    # ---- privileged state (metrics, tests) ------------------------------------------------------------
    def handle_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the handle (site ``handle``, MetaWorld's observed handle point)."""
        return d.site_xpos[self._handle_site]

    def hinge_angle(self, d: mjx.Data) -> jax.Array:
        """The door's hinge angle (rad; 0 shut, −1.5708 at reset)."""
        return d.qpos[self._hinge_qadr]

    def placement(self, d: mjx.Data) -> jax.Array:
        """``[2]`` the placement slides' offsets from the model door position (m)."""
        return d.qpos[self._place_qadr]

    def hand_door_distance(self, d: mjx.Data) -> jax.Array:
        """The smallest MJX contact distance (m) between a hand geom (pads, palm) and the door (1 when none)."""
        return contact_distance(d, self._pair_geoms)

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: DoorCloseConfig = self._config  # type: ignore[assignment]
        handle = self.handle_pos(d)
        success = jnp.linalg.norm(handle - self.goal(info)) <= cfg.success_distance
        subgoal = self.hand_door_distance(d) < cfg.contact_distance
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - handle)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
