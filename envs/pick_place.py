"""PickNPlace (Im2Flow2Act suite, SPEC.md §4): pick a mug up and set it down on a plate.

Objects. The mug is a free body: a box body 7 × 7 × 9 cm (0.15 kg; a box so that MJX collides it
cheaply with the table plane and the capsule finger pads) with a C-shaped handle of three thin
capsules on its local +x face (visual / ray-traced only). The plate is a thin 16 × 16 × 0.6 cm
slab on a mocap body (per-env position through ``mocap_pos``); it does not collide, so the mug is
set down on the table through it. Collisions: mug–table, left pad–mug, right pad–mug.

Randomisation vector ``init [5]`` = (mug x, mug y, mug yaw, plate x, plate y):
mug x ∈ [0.42, 0.76], y ∈ [−0.10, 0.02], yaw ∈ [−π, π); plate x ∈ [0.42, 0.65], y ∈ [0.24, 0.32];
mug and plate at least 0.15 m apart (xy). Fixed-shape rejection sampling: 8 candidate pairs are
drawn and the first valid one kept (the one farthest apart if none is valid).

Metrics (eq. 5):
  * ``success``: mug centre within 0.10 m of the plate centre (xy) and the mug's lowest corner
    < 0.03 m above the table (set down, not held in the air);
  * ``subgoal`` (grasp): the mug is lifted ≥ 2 cm above its resting height while the tcp is
    within 5 cm of the mug's grasp point (its body centre);
  * ``d_grip``: distance from the tcp to the grasp point (m).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.arm_env import ArmEnv, ArmTaskConfig
from envs.prior import PriorBank

MUG_HALF = (0.035, 0.035, 0.045)
MUG_X = (0.42, 0.76)
MUG_Y = (-0.10, 0.02)
PLATE_X = (0.42, 0.65)
PLATE_Y = (0.24, 0.32)
MIN_SEPARATION = 0.15
_CANDIDATES = 8
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float32)


@dataclasses.dataclass(frozen=True)
class PickPlaceConfig(ArmTaskConfig):
    """PickNPlace settings: the shared :class:`~envs.arm_env.ArmTaskConfig` plus the task thresholds.

    Attributes:
      success_radius: mug–plate xy distance for success (m; SPEC: 0.10).
      success_height: mug bottom height bound for success (m; SPEC: 0.03).
      lift_height: lift above the resting height that counts as grasped (m; ours: 0.02).
      grasp_radius: tcp–grasp-point distance that counts as grasped (m; ours: 0.05).
    """

    success_radius: float = 0.10
    success_height: float = 0.03
    lift_height: float = 0.02
    grasp_radius: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("success_radius", "success_height", "lift_height", "grasp_radius"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


def default_config() -> PickPlaceConfig:
    """The PickNPlace defaults."""
    return PickPlaceConfig()


class PickPlace(ArmEnv):
    """PickNPlace on the UR5e-like arm (see the module docstring); ``PickPlace(config, bank=None)``."""

    name = "pick_place"
    init_size = 5
    object_body = "mug"
    object_geoms = ("mug_body", "mug_handle_top", "mug_handle_bottom", "mug_handle_side")

    def __init__(self, config: PickPlaceConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        self._mug_qadr = int(self._mj_model.jnt_qposadr[self._mj_model.joint("mug").id])
        self._mug_dadr = int(self._mj_model.jnt_dofadr[self._mj_model.joint("mug").id])
        self._plate_mocap = int(self._mj_model.body_mocapid[self._mj_model.body("plate").id])

    def objects_xml(self) -> str:
        hx, hy, hz = MUG_HALF
        hz2 = 0.025
        xo = hx + 0.027
        return f"""
    <body name="mug" pos="0.6 0 {hz}">
      <freejoint name="mug"/>
      <inertial pos="0 0 0" mass="0.15" diaginertia="1.6e-4 1.6e-4 1.2e-4"/>
      <geom name="mug_body" type="box" size="{hx} {hy} {hz}" rgba="0.85 0.25 0.2 1"/>
      <geom name="mug_handle_top" class="visual" type="capsule" size="0.007"
            fromto="{hx} 0 {hz2} {xo} 0 {hz2}" rgba="0.85 0.25 0.2 1"/>
      <geom name="mug_handle_bottom" class="visual" type="capsule" size="0.007"
            fromto="{hx} 0 {-hz2} {xo} 0 {-hz2}" rgba="0.85 0.25 0.2 1"/>
      <geom name="mug_handle_side" class="visual" type="capsule" size="0.007"
            fromto="{xo} 0 {-hz2} {xo} 0 {hz2}" rgba="0.85 0.25 0.2 1"/>
    </body>
    <body name="plate" mocap="true" pos="0.5 0.28 0">
      <geom name="plate" class="visual" type="box" size="0.08 0.08 0.003" pos="0 0 0.003"
            rgba="0.95 0.95 0.92 1"/>
    </body>"""

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        return (("mug_body", "table"), ("pad_left", "mug_body"), ("pad_right", "mug_body"))

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[5]`` = (mug x, mug y, mug yaw, plate x, plate y), see the module docstring."""
        k_mx, k_my, k_yaw, k_px, k_py = jax.random.split(key, 5)
        n = (_CANDIDATES,)
        mx = jax.random.uniform(k_mx, n, minval=MUG_X[0], maxval=MUG_X[1])
        my = jax.random.uniform(k_my, n, minval=MUG_Y[0], maxval=MUG_Y[1])
        px = jax.random.uniform(k_px, n, minval=PLATE_X[0], maxval=PLATE_X[1])
        py = jax.random.uniform(k_py, n, minval=PLATE_Y[0], maxval=PLATE_Y[1])
        dist = jnp.hypot(mx - px, my - py)
        valid = dist >= MIN_SEPARATION
        i = jnp.where(jnp.any(valid), jnp.argmax(valid), jnp.argmax(dist))
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        return jnp.stack([mx[i], my[i], yaw, px[i], py[i]]).astype(jnp.float32)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        yaw = init[2]
        mug = jnp.stack([init[0], init[1], jnp.float32(MUG_HALF[2]),
                         jnp.cos(0.5 * yaw), 0.0 * yaw, 0.0 * yaw, jnp.sin(0.5 * yaw)])
        qpos = d.qpos.at[self._mug_qadr:self._mug_qadr + 7].set(mug)
        qvel = d.qvel.at[self._mug_dadr:self._mug_dadr + 6].set(0.0)
        plate = jnp.stack([init[3], init[4], jnp.float32(0.0)])
        return d.replace(qpos=qpos, qvel=qvel, mocap_pos=d.mocap_pos.at[self._plate_mocap].set(plate))

    def mug_pose(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """``(position [3], rotation [3, 3])`` of the mug body (privileged; for metrics and the expert)."""
        return d.xpos[self._body_id], d.xmat[self._body_id].reshape(3, 3)

    def plate_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` plate centre (privileged)."""
        return d.mocap_pos[self._plate_mocap]

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: PickPlaceConfig = self._config  # type: ignore[assignment]
        pos, rot = self.mug_pose(d)
        corners_z = pos[2] + (_CORNERS * np.asarray(MUG_HALF, np.float32)) @ rot[2]
        bottom = jnp.min(corners_z)
        near = jnp.linalg.norm(pos[:2] - self.plate_pos(d)[:2]) < cfg.success_radius
        success = near & (bottom < cfg.success_height)
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - pos)
        lifted = pos[2] - MUG_HALF[2] >= cfg.lift_height
        subgoal = lifted & (d_grip < cfg.grasp_radius)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
