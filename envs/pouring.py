"""Pouring (Im2Flow2Act suite, SPEC.md §4): pick the mug up, carry it above a bowl and tilt it to pour.

Objects. The mug is PickNPlace's (:mod:`envs.mug`): a free box body 7 × 7 × 9 cm with a visual
handle; it is the tracked object. The bowl (ours: the original's shape is unpublished) is an
octagonal open bowl on a mocap body (per-env position through ``mocap_pos``): eight thin box walls
leaning outward (inner radius 4.5 cm at the floor, 7.5 cm at the rim, 5 cm high) and an octagonal
floor of two thin boxes; all visual / ray-traced only (``BOWL_GEOMS``, no collisions: the mug is
poured from above, so the bowl adds no contact pairs; measured on the CPU at 16 envs: physics and
``env.step`` steps/s equal to PickNPlace's within the run-to-run noise, although the ten geoms enter
every keypoint ray cast). Collisions: mug–table, left pad–mug, right pad–mug. No "liquid" (ours):
particles would need a hollow, many-geom mug and particle–mug contacts, not cheap in MJX.

Randomisation vector ``init [5]`` = (mug x, mug y, mug yaw, bowl x, bowl y):
mug x ∈ [0.42, 0.76], y ∈ [−0.10, 0.02], yaw ∈ [−π, π) (PickNPlace's); bowl x ∈ [0.42, 0.65],
y ∈ [0.15, 0.32] (SPEC); mug and bowl centres at least 0.15 m apart in xy (ours: as PickNPlace; the
mug then never starts over the bowl, whose rim radius is 0.075 m). Fixed-shape rejection sampling:
8 candidate pairs are drawn and the first valid one kept (the one farthest apart if none is valid).
Camera 0 (scene.py's) sees the mug over its whole range and the bowl centre over the bowl's; the
whole bowl is in the image for bowl y ≤ 0.24 (81 % of the range), at the range's far corner
(0.65, 0.32) about a third of its outline leaves the image (the SPEC range is kept).

Metrics (eq. 5):
  * ``success`` (SPEC + ours), all of:
      - ``|mug x − bowl x| < 0.07`` m (SPEC);
      - tilt > 60° (SPEC), the tilt being the angle between the mug's axis (its body z) and world
        up: ``R_mug[2, 2] < cos 60°``;
      - ours, "poured into the bowl": the mug centre within the bowl's rim radius 0.075 m of the
        bowl centre in xy, the mug box's lowest corner above the rim (z > 0.05 m: held above the
        bowl, not dropped into it or lying on the table) and the tcp within 5 cm of the mug centre
        (the mug is held);
  * ``subgoal`` (grasp, as PickNPlace): the mug is lifted ≥ 2 cm above its resting height while the
    tcp is within 5 cm of the mug's grasp point (its body centre); ``subgoal="grasp"``: both finger pads on
    the mug, on opposite sides of it, instead of the lift (:mod:`envs.mug` says why it exists);
  * ``d_grip``: distance from the tcp to the grasp point (m).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs import mug
from envs.arm_env import ArmEnv, GraspTaskConfig
from envs.prior import PriorBank

BOWL_X = (0.42, 0.65)
BOWL_Y = (0.15, 0.32)
MIN_SEPARATION = 0.15
_CANDIDATES = 8
BOWL_SIDES = 8
BOWL_BOTTOM_RADIUS = 0.045  # inner apothem of the octagon at the floor (m)
BOWL_RIM_RADIUS = 0.075  # inner apothem at the rim (m)
BOWL_HEIGHT = 0.05  # rim height above the table (m)
BOWL_WALL = 0.003  # wall and floor half thickness (m)
BOWL_RGBA = "0.25 0.45 0.75 1"
BOWL_GEOMS = tuple(f"bowl_wall{i}" for i in range(BOWL_SIDES)) + ("bowl_floor0", "bowl_floor1")


@dataclasses.dataclass(frozen=True)
class PouringConfig(GraspTaskConfig):
    """Pouring settings: the grasping arm tasks' :class:`~envs.arm_env.GraspTaskConfig` (the arm's settings and
    the grasp subgoal: ``lift_height``, ``grasp_radius``, ``subgoal``, ``contact_distance``) plus the task
    thresholds.

    Attributes:
      success_dx: bound on ``|mug x − bowl x|`` for success (m; SPEC: 0.07).
      min_tilt_deg: the mug's tilt from upright must exceed this (degrees, in (0, 180); SPEC: 60).
      success_radius: mug-centre–bowl-centre xy distance bound for success (m; ours: the rim radius 0.075).
      min_height: the mug's lowest corner must be above this height for success (m; ours: the rim, 0.05).
    """

    success_dx: float = 0.07
    min_tilt_deg: float = 60.0
    success_radius: float = BOWL_RIM_RADIUS
    min_height: float = BOWL_HEIGHT

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("success_dx", "success_radius", "min_height"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < float(self.min_tilt_deg) < 180.0:
            raise ValueError(f"min_tilt_deg must be in (0, 180) degrees, got {self.min_tilt_deg!r}")


def default_config() -> PouringConfig:
    """The Pouring defaults."""
    return PouringConfig()


def _axes(x: np.ndarray, y: np.ndarray) -> str:
    """MJCF ``xyaxes`` attribute text of the frame with x axis ``x [3]`` and y axis ``y [3]``."""
    return " ".join(f"{v:.6f}" for v in (*x, *y))


def bowl_xml() -> str:
    """MJCF ``<body>`` of the bowl: a mocap body at the table surface, geoms :data:`BOWL_GEOMS` (visual)."""
    lean = math.atan2(BOWL_RIM_RADIUS - BOWL_BOTTOM_RADIUS, BOWL_HEIGHT)  # wall angle from vertical
    slant_half = 0.5 * math.hypot(BOWL_RIM_RADIUS - BOWL_BOTTOM_RADIUS, BOWL_HEIGHT)
    width_half = BOWL_RIM_RADIUS * math.tan(math.pi / BOWL_SIDES)  # closes the rim; overlaps at the floor
    r_mid = 0.5 * (BOWL_RIM_RADIUS + BOWL_BOTTOM_RADIUS)
    walls = []
    for i in range(BOWL_SIDES):
        az = 2.0 * math.pi * i / BOWL_SIDES
        normal = np.array([math.cos(lean) * math.cos(az), math.cos(lean) * math.sin(az), -math.sin(lean)])
        tangent = np.array([-math.sin(az), math.cos(az), 0.0])
        # the wall's inner face on the line from the floor edge to the rim edge
        centre = np.array([r_mid * math.cos(az), r_mid * math.sin(az), 0.5 * BOWL_HEIGHT]) + BOWL_WALL * normal
        walls.append(f'      <geom name="{BOWL_GEOMS[i]}" class="visual" type="box" '
                     f'size="{BOWL_WALL} {width_half:.6f} {slant_half:.6f}" '
                     f'pos="{centre[0]:.6f} {centre[1]:.6f} {centre[2]:.6f}" xyaxes="{_axes(normal, tangent)}" '
                     f'rgba="{BOWL_RGBA}"/>')
    floor = []
    for j, name in enumerate(BOWL_GEOMS[BOWL_SIDES:]):
        # two squares, at 0 and 45° yaw, make the octagonal floor; the second is a little thinner so that
        # their top faces do not z-fight in the renderer
        half_z = BOWL_WALL * (1.0 - 0.2 * j)
        floor.append(f'      <geom name="{name}" class="visual" type="box" '
                     f'size="{BOWL_BOTTOM_RADIUS} {BOWL_BOTTOM_RADIUS} {half_z}" pos="0 0 {half_z}" '
                     f'euler="0 0 {j * math.pi / 4.0:.6f}" rgba="{BOWL_RGBA}"/>')
    body = "\n".join(walls + floor)
    return f"""
    <body name="bowl" mocap="true" pos="0.5 0.25 0">
{body}
    </body>"""


class Pouring(ArmEnv):
    """Pouring on the UR5e-like arm (see the module docstring); ``Pouring(config, bank=None)``."""

    name = "pouring"
    init_size = 5
    object_body = mug.MUG_BODY
    object_geoms = mug.MUG_GEOMS

    def __init__(self, config: PouringConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        self._mug = mug.MugState(self._mj_model)
        self._bowl_mocap = int(self._mj_model.body_mocapid[self._mj_model.body("bowl").id])

    def objects_xml(self) -> str:
        return mug.mug_xml() + bowl_xml()

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        return mug.mug_contact_pairs()

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[5]`` = (mug x, mug y, mug yaw, bowl x, bowl y), see the module docstring."""
        return mug.sample_mug_and_target(key, BOWL_X, BOWL_Y, MIN_SEPARATION, _CANDIDATES)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        d = self._mug.place(d, init[0], init[1], init[2])
        bowl = jnp.stack([init[3], init[4], jnp.float32(0.0)])
        return d.replace(mocap_pos=d.mocap_pos.at[self._bowl_mocap].set(bowl))

    def mug_pose(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """``(position [3], rotation [3, 3])`` of the mug body (privileged; for metrics and the expert)."""
        return self._mug.pose(d)

    def bowl_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` bowl centre on the table (privileged)."""
        return d.mocap_pos[self._bowl_mocap]

    def flow_gate(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """The mug's flow gate (:meth:`envs.mug.MugState.flow_gate`)."""
        return self._mug.flow_gate(self._config, d, info)  # type: ignore[arg-type]

    def task_latches(self, d: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        """The mug's latches (:meth:`envs.mug.MugState.latches`)."""
        return self._mug.latches(self._config, d)  # type: ignore[arg-type]

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: PouringConfig = self._config  # type: ignore[assignment]
        pos, rot = self.mug_pose(d)
        bowl = self.bowl_pos(d)
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - pos)
        held = d_grip < cfg.grasp_radius
        tilted = rot[2, 2] < math.cos(math.radians(cfg.min_tilt_deg))
        over_x = jnp.abs(pos[0] - bowl[0]) < cfg.success_dx
        over_bowl = jnp.linalg.norm(pos[:2] - bowl[:2]) < cfg.success_radius
        above = mug.lowest_corner(pos, rot) > cfg.min_height
        success = tilted & over_x & over_bowl & above & held
        subgoal = self._mug.subgoal(cfg, d, pos, d_grip, self.closing_axis(d), info)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
