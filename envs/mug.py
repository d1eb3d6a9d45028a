"""The mug shared by PickNPlace and Pouring (Im2Flow2Act suite, SPEC.md §4): constants, MJCF, pose helpers.

The mug is a free body: a box 7 × 7 × 9 cm (0.15 kg; a box so that MJX collides it cheaply with the
table plane and the capsule finger pads) with a C-shaped handle of three thin capsules on its local
+x face (visual / ray-traced only, ``class="visual"``). It is grasped by its two handle-free faces
(local ±y). Its randomisation range (SPEC.md §4, PickNPlace's): x ∈ [0.42, 0.76], y ∈ [−0.10, 0.02],
yaw ∈ [−π, π), resting upright on the table.

Eq. 5's subgoal for both tasks (:meth:`MugState.subgoal`, the arm tasks' shared
:func:`envs.arm_env.grasp_subgoal`; ours): ``subgoal="lift"`` (the default) — the mug lifted ≥ ``lift_height``
above its resting height with the tcp within ``grasp_radius`` of its centre; ``subgoal="grasp"`` — both finger
pads touch the mug box (MJX contact distance < ``contact_distance`` on each pad–box pair), on opposite sides
of its centre along the closing axis (:func:`envs.arm_env.pads_opposed`), with the tcp within ``grasp_radius``:
the grasp before the lift (:class:`envs.arm_env.GraspTaskConfig` says why it exists). With
``grasp_max_tilt_deg`` > 0 either test holds on a mug lifted less than ``grasp_tilt_lift`` (5 cm) only while it
stands within that tilt of upright (its body z axis against the world's): a mug tipped onto its side and held
there, or raised a little, is not a grasp; with ``grasp_tilt_latch`` (the default) a mug once tipped while down
is not grasped again in that episode, however high it is raised.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.arm_env import PAD_GEOMS, GraspTaskConfig, flow_gate_open, grasp_subgoal, tipped_latches

MUG_HALF = (0.035, 0.035, 0.045)  # box half sizes (m)
MUG_X = (0.42, 0.76)
MUG_Y = (-0.10, 0.02)
MUG_MASS = 0.15  # kg
MUG_RGBA = "0.85 0.25 0.2 1"
HANDLE_RADIUS = 0.007
HANDLE_REACH = 0.027  # handle outer bar distance from the +x face (m)
HANDLE_HALF_SPAN = 0.025  # handle bars at local z = ±this (m)
MUG_BODY = "mug"
MUG_JOINT = "mug"
MUG_GEOMS = ("mug_body", "mug_handle_top", "mug_handle_bottom", "mug_handle_side")
"""The mug's geoms: the box first (the one that collides), then the three handle capsules."""

# Corner signs of the box, [8, 3].
CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float32)


def mug_xml(pos: tuple[float, float, float] = (0.6, 0.0, MUG_HALF[2])) -> str:
    """MJCF ``<body>`` of the mug (free joint ``"mug"``, geoms :data:`MUG_GEOMS`) at ``pos`` (m)."""
    hx, hy, hz = MUG_HALF
    bar = HANDLE_HALF_SPAN
    xo = hx + HANDLE_REACH
    r = HANDLE_RADIUS
    return f"""
    <body name="{MUG_BODY}" pos="{pos[0]} {pos[1]} {pos[2]}">
      <freejoint name="{MUG_JOINT}"/>
      <inertial pos="0 0 0" mass="{MUG_MASS}" diaginertia="1.6e-4 1.6e-4 1.2e-4"/>
      <geom name="{MUG_GEOMS[0]}" type="box" size="{hx} {hy} {hz}" rgba="{MUG_RGBA}"/>
      <geom name="{MUG_GEOMS[1]}" class="visual" type="capsule" size="{r}"
            fromto="{hx} 0 {bar} {xo} 0 {bar}" rgba="{MUG_RGBA}"/>
      <geom name="{MUG_GEOMS[2]}" class="visual" type="capsule" size="{r}"
            fromto="{hx} 0 {-bar} {xo} 0 {-bar}" rgba="{MUG_RGBA}"/>
      <geom name="{MUG_GEOMS[3]}" class="visual" type="capsule" size="{r}"
            fromto="{xo} 0 {-bar} {xo} 0 {bar}" rgba="{MUG_RGBA}"/>
    </body>"""


def mug_contact_pairs() -> tuple[tuple[str, str], ...]:
    """The mug's collision pairs: box–table and box–finger pads."""
    box = MUG_GEOMS[0]
    return ((box, "table"), ("pad_left", box), ("pad_right", box))


def sample_mug_and_target(key: jax.Array, target_x: tuple[float, float], target_y: tuple[float, float],
                          min_separation: float, candidates: int) -> jax.Array:
    """``[5]`` = (mug x, mug y, mug yaw, target x, target y): the mug uniform in :data:`MUG_X` × :data:`MUG_Y`
    with a uniform yaw in [−π, π), the target (plate, bowl) uniform in ``target_x`` × ``target_y``, at least
    ``min_separation`` apart in xy. Fixed-shape rejection sampling: ``candidates`` pairs are drawn and the
    first valid one kept (the one farthest apart if none is valid)."""
    k_mx, k_my, k_yaw, k_tx, k_ty = jax.random.split(key, 5)
    n = (candidates,)
    mx = jax.random.uniform(k_mx, n, minval=MUG_X[0], maxval=MUG_X[1])
    my = jax.random.uniform(k_my, n, minval=MUG_Y[0], maxval=MUG_Y[1])
    tx = jax.random.uniform(k_tx, n, minval=target_x[0], maxval=target_x[1])
    ty = jax.random.uniform(k_ty, n, minval=target_y[0], maxval=target_y[1])
    dist = jnp.hypot(mx - tx, my - ty)
    valid = dist >= min_separation
    i = jnp.where(jnp.any(valid), jnp.argmax(valid), jnp.argmax(dist))
    yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
    return jnp.stack([mx[i], my[i], yaw, tx[i], ty[i]]).astype(jnp.float32)


def upright_qpos(x: jax.Array, y: jax.Array, yaw: jax.Array) -> jax.Array:
    """``[7]`` free-joint qpos (position, quaternion w x y z) of the mug upright on the table at (x, y, yaw)."""
    zero = 0.0 * yaw
    return jnp.stack([x, y, jnp.float32(MUG_HALF[2]), jnp.cos(0.5 * yaw), zero, zero, jnp.sin(0.5 * yaw)])


class MugState:
    """Addresses of the mug in a compiled model; ``MugState(model)`` after the scene is built."""

    def __init__(self, model: mujoco.MjModel) -> None:
        joint = model.joint(MUG_JOINT).id
        self.qadr = int(model.jnt_qposadr[joint])
        self.dadr = int(model.jnt_dofadr[joint])
        self.body_id = int(model.body(MUG_BODY).id)
        box = int(model.geom(MUG_GEOMS[0]).id)
        self.pad_pairs = tuple((int(model.geom(pad).id), box) for pad in PAD_GEOMS)

    def subgoal(self, cfg: GraspTaskConfig, d: mjx.Data, pos: jax.Array, d_grip: jax.Array,
                closing_axis: jax.Array, info: dict) -> jax.Array:
        """bool: eq. 5's subgoal under ``cfg.subgoal`` (module docstring), for the mug at ``pos [3]``, the
        tcp–mug distance ``d_grip`` and the gripper's ``closing_axis [3]`` (the tcp site's y axis); its up axis
        is the body's z (``cfg.grasp_max_tilt_deg``). Under ``cfg.grasp_tilt_latch`` never once the episode's
        ``info["tipped"]`` latch (:meth:`latches`, this step's included) is set."""
        up_z = d.xmat[self.body_id].reshape(3, 3)[2, 2]
        return grasp_subgoal(cfg, d, self.pad_pairs, pos[2] - MUG_HALF[2], d_grip, pos, closing_axis, up_z,
                             info.get("tipped"))

    def latches(self, cfg: GraspTaskConfig, d: mjx.Data) -> dict[str, jax.Array]:
        """The mug's per-episode latches (:meth:`envs.flow_env.FlowTaskEnv.task_latches`): ``"tipped"`` under
        ``cfg.grasp_tilt_latch`` (:func:`envs.arm_env.tipped_latches`), else none."""
        pos, rot = self.pose(d)
        return tipped_latches(cfg, pos[2] - MUG_HALF[2], rot[2, 2])

    def flow_gate(self, cfg: GraspTaskConfig, d: mjx.Data, info: dict) -> jax.Array:
        """float32 0/1 of ``cfg.flow_gate`` (:func:`envs.arm_env.flow_gate_open`) for the mug: ``"lift"``, 1 while its
        centre is ≥ ``lift_height`` above its rest (the lift of ``subgoal="lift"``; a mug resting on the table in
        any pose stays below it); ``"no_drag"``, also while it is within ``drag_distance`` (xy) of its start
        (``info["init"][:2]``, the tasks' init vector)."""
        pos = self.pose(d)[0]
        return flow_gate_open(cfg, pos[2] - MUG_HALF[2], jnp.linalg.norm(pos[:2] - info["init"][:2]))

    def place(self, d: mjx.Data, x: jax.Array, y: jax.Array, yaw: jax.Array) -> mjx.Data:
        """``d`` with the mug upright at rest at (x, y, yaw) (:func:`upright_qpos`)."""
        qpos = d.qpos.at[self.qadr:self.qadr + 7].set(upright_qpos(x, y, yaw))
        qvel = d.qvel.at[self.dadr:self.dadr + 6].set(0.0)
        return d.replace(qpos=qpos, qvel=qvel)

    def pose(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """``(position [3], rotation [3, 3])`` of the mug body (privileged)."""
        return d.xpos[self.body_id], d.xmat[self.body_id].reshape(3, 3)


def lowest_corner(pos: jax.Array, rot: jax.Array) -> jax.Array:
    """Height (m) of the mug box's lowest corner for the body pose ``pos [3]``, ``rot [3, 3]``."""
    return pos[2] + jnp.min((CORNER_SIGNS * np.asarray(MUG_HALF, np.float32)) @ rot[2])
