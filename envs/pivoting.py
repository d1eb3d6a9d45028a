"""Pivoting (new in GenFlowRL, SPEC.md §4): stand a block lying on the table upright against a wall.

The paper (Supp. "Tasks Descriptions"): "contact with the peg without grasping, and pivot it to stand up by
interacting with the wall". Everything below except that sentence is ours.

Objects (ours). The block is a free box 8 × 16 × 4 cm (x × y × z of its own frame, 0.2 kg), lying on its
large face with its long axis (local y) perpendicular to the wall and its local +y end facing it. The wall
is a vertical plane on a mocap body (its normal points to −y, towards the robot side of the table, and
everything at y > wall y is solid); a plane keeps the contacts cheap (box–plane) and lets the per-env wall
position be a ``mocap_pos``. It is drawn as a 0.7 × 0.3 m panel standing on the table, lit by a
directional light from the robot side (render only: camera 0 sees the wall at a grazing angle, and the scene's
top light and headlight leave it black). The wall sits at
+y of the block so that camera 0 (at y ≈ 0.03, looking along −x) sees the pivot side-on, in the image
plane, and never through the wall. Collisions: block–table, block–wall, left pad–block, right pad–block.

The pivot (what the scripted expert does, and what makes the geometry clean): the block is pushed along its
long axis until its near end face is flat against the wall; the closed fingers (a blunt pusher) then drag its
far end face upwards by friction while pressing it towards the wall. The block turns about its near top edge
(which stays on the wall) while its near bottom edge slides on the table, i.e. its near end face moves like
a ladder sliding down the wall; past ≈ 76° its centre of mass is on the wall side of the bottom edge and it
settles standing on its (8 × 4 cm) near end face with its former top face against the wall, stable on its
own (it can only tip away from the wall beyond 14°).

Randomisation vector ``init [4]`` = (block x, gap, block yaw, wall y), all ours, inside camera 0's view
(tests/test_pivoting.py projects the extremes): block centre x ∈ [0.45, 0.65] (the position along the
wall); gap ∈ [0.01, 0.06] m, the distance from the wall to the block's nearest point; yaw ∈ [−π/12, π/12]
about the wall normal; wall y ∈ [0.14, 0.22]. The block centre y follows from the gap, yaw and wall:
``wall_y − gap − (hy cos|yaw| + hx sin|yaw|)``.

Metrics (eq. 5; unpublished, ours):
  * ``success``: an instantaneous test (the base class keeps no per-task counter): the block's long axis
    within 15° of vertical, its lowest corner < 1 cm above the table (standing, not held up), its highest
    point on the wall side ≥ wall − 2 cm (standing against the wall), at rest (centre speed < 0.05 m/s,
    angular speed < 0.5 rad/s) and no finger pad touching it (released: it stands on its own). Measured:
    a block left in this state stays there (the settled expert episodes keep success to step 100);
  * ``subgoal`` (contact): a finger pad touches the block (MJX contact distance < 2 mm on a pad–block pair);
  * ``d_grip``: distance from the tcp to the pushing point, the centre of the block's far end face (m).

Measured (CPU, 2026-12-13): the scripted expert (envs/experts/pivoting.py) succeeds in 100.0 % of 1000 random
resets (final step and any step), 0 NaN episodes (experiments/expert_success.py, 85 s); once reached, success
holds to step 100. Physics at 16 envs: 1.9e4 steps/s vs PickNPlace's 2.3e4 on the same (shared) CPU: nv 14 as
PickNPlace, one more contact pair (block–wall, box–plane).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.arm_env import ArmEnv, ArmTaskConfig
from envs.flow_env import contact_distance
from envs.prior import PriorBank

BLOCK_HALF = (0.04, 0.08, 0.02)  # half sizes (m) along the block's x (width), y (long axis), z (thickness)
BLOCK_MASS = 0.2  # kg
BLOCK_X = (0.45, 0.65)
GAP = (0.01, 0.06)
YAW = (-np.pi / 12, np.pi / 12)
WALL_Y = (0.14, 0.22)
WALL_X = 0.55  # centre of the drawn wall panel (the collision plane is infinite)
WALL_HALF = (0.35, 0.15)  # drawn half width (x) and half height (z) of the wall panel (m)
PADS = ("pad_left", "pad_right")
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float32)


@dataclasses.dataclass(frozen=True)
class PivotingConfig(ArmTaskConfig):
    """Pivoting settings: the shared :class:`~envs.arm_env.ArmTaskConfig` plus the task thresholds (all ours).

    Attributes:
      upright_angle: largest angle of the block's long axis from vertical that counts as upright (rad).
      floor_height: the block's lowest corner must be below this height (m).
      wall_distance: the block's highest point on the wall side must be within this of the wall (m).
      rest_speed: largest speed of the block centre at rest (m/s).
      rest_spin: largest angular speed of the block at rest (rad/s).
      contact_distance: pad–block contact distance below which the pad touches the block (m).
    """

    upright_angle: float = float(np.deg2rad(15.0))
    floor_height: float = 0.01
    wall_distance: float = 0.02
    rest_speed: float = 0.05
    rest_spin: float = 0.5
    contact_distance: float = 0.002

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("floor_height", "wall_distance", "rest_speed", "rest_spin", "contact_distance"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < float(self.upright_angle) < 0.5 * np.pi:
            raise ValueError(f"upright_angle must be in (0, pi/2) rad, got {self.upright_angle!r}")


def default_config() -> PivotingConfig:
    """The Pivoting defaults."""
    return PivotingConfig()


def wall_quat() -> np.ndarray:
    """``[4]`` (w, x, y, z) of the wall body: +90° about x, so the plane normal (local z) is world −y."""
    return np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0], np.float32)


class Pivoting(ArmEnv):
    """Pivoting on the UR5e-like arm (see the module docstring); ``Pivoting(config, bank=None)``."""

    name = "pivoting"
    init_size = 4
    object_body = "block"
    object_geoms = ("block",)

    def __init__(self, config: PivotingConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        m = self._mj_model
        self._block_qadr = int(m.jnt_qposadr[m.joint("block").id])
        self._block_dadr = int(m.jnt_dofadr[m.joint("block").id])
        self._wall_mocap = int(m.body_mocapid[m.body("wall").id])
        self._block_geom = int(m.geom("block").id)
        self._pad_geoms = tuple(int(m.geom(p).id) for p in PADS)

    def objects_xml(self) -> str:
        hx, hy, hz = BLOCK_HALF
        ixx = BLOCK_MASS / 3.0 * (hy * hy + hz * hz)
        iyy = BLOCK_MASS / 3.0 * (hx * hx + hz * hz)
        izz = BLOCK_MASS / 3.0 * (hx * hx + hy * hy)
        q = " ".join(f"{v:.8f}" for v in wall_quat())
        return f"""
    <body name="block" pos="0.55 0 {hz}">
      <freejoint name="block"/>
      <inertial pos="0 0 0" mass="{BLOCK_MASS}" diaginertia="{ixx:.6g} {iyy:.6g} {izz:.6g}"/>
      <geom name="block" type="box" size="{hx} {hy} {hz}" rgba="0.2 0.45 0.8 1"/>
    </body>
    <light name="wall_light" pos="0.55 -0.8 0.6" dir="0 1 -0.4" directional="true" diffuse="0.45 0.45 0.45"
           specular="0 0 0" castshadow="false"/>
    <body name="wall" mocap="true" pos="{WALL_X} {WALL_Y[0]} {WALL_HALF[1]}" quat="{q}">
      <geom name="wall" type="plane" size="{WALL_HALF[0]} {WALL_HALF[1]} 0.05" rgba="0.8 0.8 0.75 1"/>
    </body>"""

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        return (("block", "table"), ("block", "wall"), ("pad_left", "block"), ("pad_right", "block"))

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[4]`` = (block x, gap, block yaw, wall y), see the module docstring."""
        k_x, k_gap, k_yaw, k_wall = jax.random.split(key, 4)
        x = jax.random.uniform(k_x, (), minval=BLOCK_X[0], maxval=BLOCK_X[1])
        gap = jax.random.uniform(k_gap, (), minval=GAP[0], maxval=GAP[1])
        yaw = jax.random.uniform(k_yaw, (), minval=YAW[0], maxval=YAW[1])
        wall = jax.random.uniform(k_wall, (), minval=WALL_Y[0], maxval=WALL_Y[1])
        return jnp.stack([x, gap, yaw, wall]).astype(jnp.float32)

    @staticmethod
    def block_centre_y(init: jax.Array) -> jax.Array:
        """Block centre y of ``init [4]``: its nearest point ``gap`` from the wall."""
        hx, hy, _ = BLOCK_HALF
        extent = hy * jnp.cos(jnp.abs(init[2])) + hx * jnp.sin(jnp.abs(init[2]))
        return init[3] - init[1] - extent

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        yaw = init[2]
        block = jnp.stack([init[0], self.block_centre_y(init), jnp.float32(BLOCK_HALF[2]),
                           jnp.cos(0.5 * yaw), 0.0 * yaw, 0.0 * yaw, jnp.sin(0.5 * yaw)])
        qpos = d.qpos.at[self._block_qadr:self._block_qadr + 7].set(block)
        qvel = d.qvel.at[self._block_dadr:self._block_dadr + 6].set(0.0)
        wall = jnp.stack([jnp.float32(WALL_X), init[3], jnp.float32(WALL_HALF[1])])
        return d.replace(qpos=qpos, qvel=qvel, mocap_pos=d.mocap_pos.at[self._wall_mocap].set(wall))

    # ---- privileged state (metrics and the expert) -----------------------------------------------
    def block_pose(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """``(centre [3], rotation [3, 3])`` of the block (privileged)."""
        return d.xpos[self._body_id], d.xmat[self._body_id].reshape(3, 3)

    def wall_y(self, d: mjx.Data) -> jax.Array:
        """The wall plane's y (privileged)."""
        return d.mocap_pos[self._wall_mocap, 1]

    def block_corners(self, d: mjx.Data) -> jax.Array:
        """``[8, 3]`` world corners of the block."""
        pos, rot = self.block_pose(d)
        return pos + (_CORNERS * np.asarray(BLOCK_HALF, np.float32)) @ rot.T

    def push_point(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the pushing point: centre of the block's far end face (its local −y face)."""
        pos, rot = self.block_pose(d)
        return pos - BLOCK_HALF[1] * rot[:, 1]

    def pad_contact(self, d: mjx.Data) -> jax.Array:
        """Smallest distance (m) of the pad–block contacts (large when no pad is near the block)."""
        return contact_distance(d, [(pad, self._block_geom) for pad in self._pad_geoms])

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: PivotingConfig = self._config  # type: ignore[assignment]
        _, rot = self.block_pose(d)
        corners = self.block_corners(d)
        upright = jnp.abs(rot[2, 1]) >= np.cos(cfg.upright_angle)
        on_table = jnp.min(corners[:, 2]) < cfg.floor_height
        at_wall = jnp.max(corners[:, 1]) >= self.wall_y(d) - cfg.wall_distance
        v = d.qvel[self._block_dadr:self._block_dadr + 6]
        at_rest = (jnp.linalg.norm(v[:3]) < cfg.rest_speed) & (jnp.linalg.norm(v[3:]) < cfg.rest_spin)
        touching = self.pad_contact(d) < cfg.contact_distance
        success = upright & on_table & at_wall & at_rest & ~touching
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - self.push_point(d))
        return success.astype(jnp.float32), touching.astype(jnp.float32), d_grip
