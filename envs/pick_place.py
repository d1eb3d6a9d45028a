"""PickNPlace (Im2Flow2Act suite, SPEC.md §4): pick a mug up and set it down on a plate.

Objects. The mug (:mod:`envs.mug`, shared with Pouring) is a free body: a box body 7 × 7 × 9 cm
(0.15 kg; a box so that MJX collides it cheaply with the table plane and the capsule finger pads)
with a C-shaped handle of three thin capsules on its local +x face (visual / ray-traced only). The
plate is a thin 16 × 16 × 0.6 cm slab on a mocap body (per-env position through ``mocap_pos``); it
does not collide, so the mug is set down on the table through it. Collisions: mug–table, left pad–mug, right pad–mug.

Randomisation vector ``init [5]`` = (mug x, mug y, mug yaw, plate x, plate y):
mug x ∈ [0.42, 0.76], y ∈ [−0.10, 0.02], yaw ∈ [−π, π); plate x ∈ [0.42, 0.65], y ∈ [0.24, 0.32];
mug and plate at least 0.15 m apart (xy). Fixed-shape rejection sampling: 8 candidate pairs are
drawn and the first valid one kept (the one farthest apart if none is valid).

Metrics (eq. 5):
  * ``success``: mug centre within 0.10 m of the plate centre (xy) and the mug's lowest corner
    < 0.03 m above the table (set down, not held in the air) (SPEC), and, ours, the mug was picked:
    the grasp subgoal below held at some step of the episode up to this one (``state.info["subgoal_any"]``;
    ``require_pick=False`` drops it). Without it the agent learns to slide the mug across the table onto
    the plate: the H100 runs of 2026-12-14 (RESULTS.md) reached 90–98 % success with the subgoal held at
    0.1 % of their training steps (the scripted expert: 31 %), so eq. 5's flow term, which needs the subgoal,
    never acted;
  * ``subgoal`` (grasp): the mug is lifted ≥ 2 cm above its resting height while the tcp is
    within 5 cm of the mug's grasp point (its body centre); ``subgoal="grasp"``: both finger pads on the
    mug, on opposite sides of it, instead of the lift (:mod:`envs.mug`);
  * ``d_grip``: distance from the tcp to the grasp point (m).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs import mug
from envs.arm_env import ArmEnv, GraspTaskConfig
from envs.flow_env import subgoal_reached
from envs.mug import MUG_HALF, MUG_X, MUG_Y  # noqa: F401  (re-exported: PickNPlace's mug range)
from envs.prior import PriorBank

PLATE_X = (0.42, 0.65)
PLATE_Y = (0.24, 0.32)
MIN_SEPARATION = 0.15
_CANDIDATES = 8


@dataclasses.dataclass(frozen=True)
class PickPlaceConfig(GraspTaskConfig):
    """PickNPlace settings: the grasping arm tasks' :class:`~envs.arm_env.GraspTaskConfig` (the arm's settings and
    the grasp subgoal: ``lift_height``, ``grasp_radius``, ``subgoal``, ``contact_distance``) plus the task
    thresholds.

    Attributes:
      success_radius: mug–plate xy distance for success (m; SPEC: 0.10).
      success_height: mug bottom height bound for success (m; SPEC: 0.03).
      require_pick: success also needs the grasp subgoal to have held earlier in the episode (ours; the
        module docstring says why). False: SPEC's placement test alone.
    """

    success_radius: float = 0.10
    success_height: float = 0.03
    require_pick: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("success_radius", "success_height"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


def default_config() -> PickPlaceConfig:
    """The PickNPlace defaults."""
    return PickPlaceConfig()


class PickPlace(ArmEnv):
    """PickNPlace on the UR5e-like arm (see the module docstring); ``PickPlace(config, bank=None)``."""

    name = "pick_place"
    init_size = 5
    object_body = mug.MUG_BODY
    object_geoms = mug.MUG_GEOMS

    def __init__(self, config: PickPlaceConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        self._mug = mug.MugState(self._mj_model)
        self._plate_mocap = int(self._mj_model.body_mocapid[self._mj_model.body("plate").id])

    def objects_xml(self) -> str:
        return mug.mug_xml() + """
    <body name="plate" mocap="true" pos="0.5 0.28 0">
      <geom name="plate" class="visual" type="box" size="0.08 0.08 0.003" pos="0 0 0.003"
            rgba="0.95 0.95 0.92 1"/>
    </body>"""

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        return mug.mug_contact_pairs()

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[5]`` = (mug x, mug y, mug yaw, plate x, plate y), see the module docstring."""
        return mug.sample_mug_and_target(key, PLATE_X, PLATE_Y, MIN_SEPARATION, _CANDIDATES)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        d = self._mug.place(d, init[0], init[1], init[2])
        plate = jnp.stack([init[3], init[4], jnp.float32(0.0)])
        return d.replace(mocap_pos=d.mocap_pos.at[self._plate_mocap].set(plate))

    def mug_pose(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """``(position [3], rotation [3, 3])`` of the mug body (privileged; for metrics and the expert)."""
        return self._mug.pose(d)

    def plate_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` plate centre (privileged)."""
        return d.mocap_pos[self._plate_mocap]

    def flow_gate(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """The mug's flow gate (:meth:`envs.mug.MugState.flow_gate`)."""
        return self._mug.flow_gate(self._config, d, info)  # type: ignore[arg-type]

    def task_latches(self, d: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        """The mug's latches (:meth:`envs.mug.MugState.latches`)."""
        return self._mug.latches(self._config, d)  # type: ignore[arg-type]

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: PickPlaceConfig = self._config  # type: ignore[assignment]
        pos, rot = self.mug_pose(d)
        bottom = mug.lowest_corner(pos, rot)
        near = jnp.linalg.norm(pos[:2] - self.plate_pos(d)[:2]) < cfg.success_radius
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - pos)
        subgoal = self._mug.subgoal(cfg, d, pos, d_grip, self.closing_axis(d), info)
        success = near & (bottom < cfg.success_height)
        if cfg.require_pick:
            success = success & subgoal_reached(info, subgoal)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
