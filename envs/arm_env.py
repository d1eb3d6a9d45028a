"""The arm tasks' embodiment (the Im2Flow2Act suite): a brax ``Env`` over the MJX table scene.

The keypoint flow, the reward, reset and the step skeleton are shared with the MetaWorld suite in
:class:`envs.flow_env.FlowTaskEnv`; this module adds the robot. One agent step (paper Sec. 3.3; 0.1 s of
simulated time as in the original suite):

Embodiments (``config.embodiment``): ``"arm"``, the UR5e-like arm that RL trains; ``"floating"``, the
same gripper on six joints with no arm (3 slides, 3 hinges; the second demonstrator, Im2Flow2Act's
"sphere agent" in spirit): the target tcp pose of step 1 below becomes its joint targets directly,
so the scripted experts, which command only that target pose, drive both bodies. In the floating
embodiment the arm-joint slots of the observation hold the six hand joints.

1. ``action [7] ∈ [−1, 1]``: ``a[0:3] · pos_scale`` moves the target tcp position (world frame,
   clipped to the workspace box), ``a[3:6] · rot_scale`` is an axis-angle (world frame) applied to
   the target tcp rotation, ``a[6]`` is the gripper (−1 open … +1 closed).
2. Arm: on-device DLS IK (:func:`envs.ik.dls_ik`, warm-started from the previous joint targets)
   turns the target pose into the six arm position targets; the two finger targets both come
   from ``a[6]``. Floating: the six hand joints' targets put the tcp at the target pose directly.
3. ``n_substeps`` MJX physics steps.
4. Keypoint tracking, δ-flow and the hybrid reward (:mod:`envs.flow_env`).

Observation (``observation_size = 31 + 5 k`` floats; k = ``lookahead_k``; 51 for k = 4): 22 robot
features, then the flow features of :mod:`envs.flow_env` (offsets there start at 22):

====================  =====  ====================================================================
slice                 size   content (normalisation)
====================  =====  ====================================================================
``[0:6]``             6      arm joint angles (rad)
``[6:12]``            6      arm joint velocities × 0.1 (rad/s)
``[12:15]``           3      tcp position (m, world)
``[15:21]``           6      tcp rotation, first two columns of the rotation matrix
``[21]``              1      gripper opening (0 closed … 1 open)
``[22:31+5k]``        9+5k   flow features: observed centroid and δ-flow, k prior frames ahead,
                             first-frame 3-D centroid, phase (:mod:`envs.flow_env`)
====================  =====  ====================================================================

No privileged object state enters the observation (Sec. 3.3): the object is seen only through
its keypoints. Per-env parameters live in ``state.info`` (see :meth:`FlowTaskEnv.reset_to`); the arm
adds ``target_pos [3]`` and ``target_rot [3, 3]``, the commanded tcp pose.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import ik, physics, scene
from envs.flow_env import (
    VALID_NUM_KEYPOINTS,
    FlowTaskConfig,
    FlowTaskEnv,
    nested_config,
    pad_contact_distances,
    positive_fields,
    sanitize,
)

PAD_GEOMS = ("pad_left", "pad_right")
"""The finger pads' geoms (the gripper's only colliding parts)."""

GRASP_SUBGOALS = ("lift", "grasp")
"""Valid ``subgoal`` tests of the grasping arm tasks (:class:`GraspTaskConfig`)."""

FLOW_GATES = ("subgoal", "lift", "no_drag")
"""Valid ``flow_gate`` settings of the grasping arm tasks (:class:`GraspTaskConfig`): where eq. 5's flow term acts."""

__all__ = ["FLOW_GATES", "GRASP_SUBGOALS", "PAD_GEOMS", "VALID_NUM_KEYPOINTS", "ArmEnv", "ArmTaskConfig",
           "GraspTaskConfig", "axis_angle_to_matrix", "flow_gate_open", "grasp_subgoal", "orthonormalize",
           "pads_opposed", "sanitize", "tilt_latched", "tipped_latches", "upright_or_lifted"]


@dataclasses.dataclass(frozen=True)
class ArmTaskConfig(FlowTaskConfig):
    """Settings shared by every arm task (a task's config subclasses this): the flow / reward settings of
    :class:`~envs.flow_env.FlowTaskConfig` plus the robot's.

    Attributes:
      pos_scale: tcp displacement per unit action (m per agent step).
      rot_scale: tcp rotation per unit action (rad per agent step).
      n_substeps: physics steps per agent step (0.1 s at the default timestep 0.01 s).
      ik_iterations: DLS iterations per agent step.
      ik_damping: DLS damping λ (m).
      workspace_low, workspace_high: box the target tcp position is clipped to (m).
      scene: physics settings of the MJCF scene.
      embodiment: the body in the scene, ``"arm"`` or ``"floating"`` (module docstring).
      pad_table_contact: also collide the two finger pads with the table (ours; off by default, as every
        measured run). Without it the pads pass through the table like the rest of the robot, and a policy
        can pinch an object top to bottom with the lower pad inside the table (the H100 Pouring policies
        turned the gripper so, RESULTS.md issue 3).
    """

    pos_scale: float = 0.04
    rot_scale: float = 0.2
    n_substeps: int = 10
    ik_iterations: int = 3
    ik_damping: float = 0.05
    workspace_low: tuple[float, float, float] = (0.25, -0.35, 0.03)
    workspace_high: tuple[float, float, float] = (0.85, 0.45, 0.45)
    scene: scene.SceneConfig = scene.SceneConfig()
    embodiment: str = "arm"
    pad_table_contact: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        nested_config(self, "scene", scene.SceneConfig)
        positive_fields(self, ("n_substeps", "ik_iterations"), "int")
        positive_fields(self, ("pos_scale", "rot_scale", "ik_damping"))
        if any(lo >= hi for lo, hi in zip(self.workspace_low, self.workspace_high, strict=True)):
            raise ValueError("workspace_low must be < workspace_high in every axis")
        if self.embodiment not in scene.EMBODIMENTS:
            raise ValueError(f"embodiment must be one of {scene.EMBODIMENTS}, got {self.embodiment!r}")


@dataclasses.dataclass(frozen=True)
class GraspTaskConfig(ArmTaskConfig):
    """An arm task whose eq. 5 subgoal is a grasp (PickNPlace, Pouring, Folding's handle): the arm's settings plus
    the grasp test of :func:`grasp_subgoal` (ours).

    Attributes:
      lift_height: lift of the object above its rest that counts as grasped (m; 0.02; ``subgoal="lift"``).
      grasp_radius: tcp–grasp-point distance that counts as grasped / held (m; the mug tasks 0.05).
      subgoal: ``"lift"`` (default: lifted with the tcp near) or ``"grasp"`` (both pads touching the object,
        on opposite sides of it (:func:`pads_opposed`), with the tcp near, before any lift). Why the second
        exists: on the H100 (RESULTS.md, issue 3, 2026-12-22) Pouring's agents never learned to close the
        gripper in 17–19M env steps a seed. PickNPlace learned the same grasp from the same chance lift rate
        (3.3e-4 of steps) because its chance pick-and-drops also met its success test (6e-4 of steps, reward
        1), which Pouring's never does by chance. ``"grasp"`` rewards the closing itself.
      contact_distance: pad–object contact distance below which a pad touches it (m; 0.002, as Pivoting;
        ``subgoal="grasp"``).
      flow_gate: where eq. 5's flow term β R_δ acts (ours). ``"subgoal"`` (default, the paper's): wherever the
        subgoal holds. ``"lift"``: only while the object is also lifted ≥ ``lift_height`` above its rest (the
        lift measure of ``subgoal="lift"``); the subgoal's α is paid as before. Meant with ``subgoal="grasp"``.
        Why it exists: the flow is 2-D, seen from one camera, and a mug slid along the table away from the
        camera moves in the image as a lifted one does. On the H100 (RESULTS.md, issue 3, 2026-12-22) Pouring's
        agents under ``subgoal="grasp"`` grasped in every episode and then dragged the mug along the table on
        the demo's image path (R_δ 0.65–0.69 at C = 10 000) instead of lifting it; the demos' flow never shows
        the object resting on the table after the grasp, so the gate pays the flow only off the table.
        ``"no_drag"`` (the mug tasks): the flow term acts unless the object is down (lifted < ``lift_height``)
        and slid ≥ ``drag_distance`` in xy from where it started; a grasp held in place keeps it, as the demo's
        own first post-grasp frames do, so the closing itself stays paid (under ``"lift"`` a grasp on the table
        earns α alone, the same as a perfect approach).
      drag_distance: xy displacement from the start (m) beyond which a down object counts as dragged
        (``flow_gate="no_drag"``; 0.02).
      grasp_max_tilt_deg: 0 (default): the subgoal holds in any pose of the object. > 0 (the mug tasks): until
        the object is lifted ``grasp_tilt_lift`` above its rest, the subgoal holds only if its up axis is within
        this many degrees of the world's up; higher, any tilt (a pour). Ours. Why it exists: on the H100
        (RESULTS.md, issue 3, 2026-12-23) two Pouring seeds at λ = 0.3 tipped the mug onto its side and held it
        there (and then a few cm up) in a grasp that ``subgoal="grasp"`` and the held share ``subgoal_share``
        paid every step; the demos grasp the mug upright and tilt it only high above the table.
      grasp_tilt_lift: the lift above its rest (m; 0.05, the height of Pouring's bowl rim, where a pour begins)
        from which ``grasp_max_tilt_deg`` lets the object tilt. A mug tipped on the table and raised a few cm,
        as those seeds' was, stays below it.
      grasp_tilt_latch: with ``grasp_max_tilt_deg`` > 0: True (default), once the object has stood tilted past
        the limit while lifted less than ``grasp_tilt_lift``, the subgoal holds at no later step of the episode
        (the latch ``info["tipped"]``, :meth:`envs.mug.MugState.latches`), so a mug tipped over on the table
        and then raised past ``grasp_tilt_lift`` on its side is not a grasp either; False: the test at each step
        alone (a tipped mug raised past ``grasp_tilt_lift`` counts).
    """

    lift_height: float = 0.02
    grasp_radius: float = 0.05
    subgoal: Literal["lift", "grasp"] = "lift"
    contact_distance: float = 0.002
    flow_gate: Literal["subgoal", "lift", "no_drag"] = "subgoal"
    drag_distance: float = 0.02
    grasp_max_tilt_deg: float = 0.0
    grasp_tilt_lift: float = 0.05
    grasp_tilt_latch: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        positive_fields(self, ("lift_height", "grasp_radius", "contact_distance", "drag_distance",
                               "grasp_tilt_lift"))
        if not 0.0 <= float(self.grasp_max_tilt_deg) < 180.0:
            raise ValueError(f"grasp_max_tilt_deg must be in [0, 180) (0: any tilt), got {self.grasp_max_tilt_deg!r}")
        if self.subgoal not in GRASP_SUBGOALS:
            raise ValueError(f"subgoal must be one of {GRASP_SUBGOALS}, got {self.subgoal!r}")
        if self.flow_gate not in FLOW_GATES:
            raise ValueError(f"flow_gate must be one of {FLOW_GATES}, got {self.flow_gate!r}")


def grasp_subgoal(cfg: GraspTaskConfig, d: mjx.Data, pad_pairs: Any, lift: jax.Array, d_grip: jax.Array,
                  center: jax.Array, closing_axis: jax.Array, up_z: jax.Array | None = None,
                  tipped: jax.Array | None = None) -> jax.Array:
    """bool: eq. 5's grasp subgoal under ``cfg.subgoal``: the tcp within ``grasp_radius`` of the grasp point
    (``d_grip``, m) and either the object lifted ``lift`` ≥ ``lift_height`` above its rest (m) or a grasp: every
    ``(pad geom, object geom)`` pair of ``pad_pairs`` in contact (distance < ``contact_distance``) with the pads
    on opposite sides of the grasp point ``center [3]`` along the gripper's ``closing_axis [3]`` (world; the tcp
    site's y axis, from the right pad towards the left one: :func:`pads_opposed`). With
    ``cfg.grasp_max_tilt_deg`` > 0 an object lifted less than ``grasp_tilt_lift`` must also stand within that
    tilt of upright (:func:`upright_or_lifted`): ``up_z`` is the world-z component of its up axis (cos of its
    tilt; required then); and under ``cfg.grasp_tilt_latch`` the episode's ``tipped`` latch
    (:func:`tipped_latches`, float32; required then) must be unset."""
    if cfg.subgoal == "grasp":
        touching = jnp.all(pad_contact_distances(d, pad_pairs) < cfg.contact_distance)
        held = touching & pads_opposed(d, (pad_pairs[0][0], pad_pairs[1][0]), center, closing_axis)
    else:
        held = lift >= cfg.lift_height
    if cfg.grasp_max_tilt_deg > 0:
        if up_z is None:
            raise ValueError("grasp_max_tilt_deg needs the object's up axis: the mug tasks (pick_place, pouring) "
                             "have it; set it to 0 for this task")
        held = held & upright_or_lifted(cfg, lift, up_z)
    if tilt_latched(cfg):
        if tipped is None:
            raise ValueError("grasp_tilt_latch needs the episode's info['tipped'] latch (FlowTaskEnv.task_latches)")
        held = held & (tipped < 0.5)
    return held & (d_grip < cfg.grasp_radius)


def tilt_latched(cfg: GraspTaskConfig) -> bool:
    """Whether ``cfg`` latches a tipped object for the episode: ``grasp_max_tilt_deg`` > 0 with
    ``grasp_tilt_latch``."""
    return cfg.grasp_max_tilt_deg > 0 and cfg.grasp_tilt_latch


def upright_or_lifted(cfg: GraspTaskConfig, lift: jax.Array, up_z: jax.Array) -> jax.Array:
    """bool: the object is lifted ≥ ``cfg.grasp_tilt_lift`` (m) above its rest, or its up axis (world-z component
    ``up_z``, the cos of its tilt) is within ``cfg.grasp_max_tilt_deg`` of the world's up
    (:class:`GraspTaskConfig`)."""
    return (lift >= cfg.grasp_tilt_lift) | (up_z >= float(np.cos(np.deg2rad(cfg.grasp_max_tilt_deg))))


def tipped_latches(cfg: GraspTaskConfig, lift: jax.Array, up_z: jax.Array) -> dict[str, jax.Array]:
    """The per-episode latch of ``cfg.grasp_tilt_latch`` (:meth:`envs.flow_env.FlowTaskEnv.task_latches`):
    ``{"tipped": float32 0/1}``, 1 where the object stands tilted past ``grasp_max_tilt_deg`` while lifted less
    than ``grasp_tilt_lift`` (not :func:`upright_or_lifted`); ``{}`` where the option or its latch is off."""
    if not tilt_latched(cfg):
        return {}
    return {"tipped": (~upright_or_lifted(cfg, lift, up_z)).astype(jnp.float32)}


def flow_gate_open(cfg: GraspTaskConfig, lift: jax.Array, slid: jax.Array | None = None) -> jax.Array:
    """float32 0/1: where eq. 5's flow term may act under ``cfg.flow_gate``: always for ``"subgoal"``; for
    ``"lift"`` while the object's lift above its rest ``lift`` (m, as :func:`grasp_subgoal`'s) is ≥
    ``cfg.lift_height``; for ``"no_drag"`` also while it is down but its xy displacement from its start ``slid``
    (m) is < ``cfg.drag_distance``."""
    up = jnp.asarray(lift) >= cfg.lift_height
    if cfg.flow_gate == "lift":
        return up.astype(jnp.float32)
    if cfg.flow_gate == "no_drag":
        if slid is None:
            raise ValueError('flow_gate="no_drag" needs the object\'s displacement from its start')
        return (up | (jnp.asarray(slid) < cfg.drag_distance)).astype(jnp.float32)
    return jnp.ones((), jnp.float32)


def pads_opposed(d: mjx.Data, pads: tuple[int, int], center: jax.Array, closing_axis: jax.Array) -> jax.Array:
    """bool: the left pad's centre (geom id ``pads[0]``) lies on the ``+closing_axis`` side of ``center [3]`` and
    the right pad's (``pads[1]``) on the other side: the object is between the pads, not beside two crossed
    fingers.

    Why (ours): the finger slides are unlimited by default (``SceneConfig.finger_limits``) and the fingers do not
    collide with each other, so a finger pushed hard enough slides past the other. On the H100 (RESULTS.md,
    issue 3, 2026-12-22) Pouring's agents under ``subgoal="grasp"`` learned to rest both pads, fingers crossed,
    on the mug's top face with the closing axis vertical: both pads touched the box and the tcp was at its
    centre, so the contact test alone held in 100 % of episodes while nothing could be lifted."""
    left = jnp.dot(d.geom_xpos[pads[0]] - center, closing_axis)
    right = jnp.dot(d.geom_xpos[pads[1]] - center, closing_axis)
    return (left > 0.0) & (right < 0.0)


def axis_angle_to_matrix(v: jax.Array) -> jax.Array:
    """Rodrigues: ``[3, 3]`` rotation of the axis-angle vector ``v [3]`` (rad); exact at 0."""
    theta2 = jnp.sum(v * v)
    theta = jnp.sqrt(theta2 + 1e-20)
    k = jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]], v.dtype)
    small = theta2 < 1e-12
    a = jnp.where(small, 1.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5, (1.0 - jnp.cos(theta)) / (theta2 + 1e-20))
    return jnp.eye(3, dtype=v.dtype) + a * k + b * (k @ k)


def orthonormalize(rot: jax.Array) -> jax.Array:
    """Gram–Schmidt on the first two columns of ``rot [3, 3]``; the third is their cross product."""
    x = rot[:, 0] / jnp.linalg.norm(rot[:, 0])
    y = rot[:, 1] - jnp.dot(x, rot[:, 1]) * x
    y = y / jnp.linalg.norm(y)
    return jnp.stack([x, y, jnp.cross(x, y)], axis=1)



class ArmEnv(FlowTaskEnv):
    """Base class of the arm tasks (brax ``Env``, backend "mjx"); the task hooks are those of
    :class:`~envs.flow_env.FlowTaskEnv`.

    Construction: ``Task(config, bank=None)``. With a :class:`~envs.prior.PriorBank`, ``reset``
    draws a demo uniformly (its ``init`` and prior); without, it samples a random init and a zero
    prior. :meth:`with_bank` returns a copy with another bank (the compiled scene is shared).
    """

    name: str = "arm"
    robot_obs_size: int = 22

    # ---- embodiment ---------------------------------------------------------------------------------
    def _build_model(self) -> mujoco.MjModel:
        cfg = self._config
        pairs = self.contact_pairs()
        if cfg.pad_table_contact:
            pairs = pairs + tuple((pad, "table") for pad in PAD_GEOMS)
        return scene.build_model(self.objects_xml(), pairs, cfg.scene, cfg.embodiment)

    def _initial_data(self, model: mujoco.MjModel) -> mujoco.MjData:
        self._floating = self._config.embodiment == "floating"
        aq, ad, fq, fd = scene.arm_indices(model)
        self._arm_qadr, self._arm_dadr, self._finger_qadr = aq, ad, fq
        data = mujoco.MjData(model)
        data.qpos[fq] = scene.FINGER_OPEN
        if self._floating:
            self._arm = None
            self._home = np.zeros((6,), np.float32)  # hand joints at the home pose
        else:
            self._arm = ik.ArmKinematics.from_model(model, "tcp", scene.ARM_JOINTS, scene.ARM_RANGE)
            self._home = scene.home_qpos(model)
        data.qpos[aq] = self._home
        data.ctrl[:6] = self._home
        data.ctrl[6:8] = scene.FINGER_OPEN
        mujoco.mj_forward(model, data)
        return data

    def _robot_info(self, d: mjx.Data, info: dict[str, Any]) -> dict[str, Any]:
        return {"target_pos": d.site_xpos[self._tcp_id], "target_rot": d.site_xmat[self._tcp_id].reshape(3, 3)}

    def _actuate(self, d0: mjx.Data, info: dict[str, Any], a: jax.Array) -> tuple[mjx.Data, dict[str, Any]]:
        """Module docstring, steps 1–3."""
        cfg = self._config
        target_pos = jnp.clip(info["target_pos"] + cfg.pos_scale * a[:3],
                              jnp.asarray(cfg.workspace_low), jnp.asarray(cfg.workspace_high))
        target_rot = orthonormalize(axis_angle_to_matrix(cfg.rot_scale * a[3:6]) @ info["target_rot"])
        finger = scene.FINGER_OPEN * 0.5 * (1.0 - a[6])
        fingers = jnp.stack([finger, finger])
        if self._floating:
            q_arm = self._hand_targets(d0, target_pos, target_rot)
        else:
            q_arm = ik.dls_ik(d0.ctrl[:6], target_pos, target_rot, self._arm,
                              cfg.ik_iterations, cfg.ik_damping)

        def substep(_, d):
            return physics.step(self._mjx_model, d)

        d = jax.lax.fori_loop(0, cfg.n_substeps, substep, d0.replace(ctrl=jnp.concatenate([q_arm, fingers])))
        return d, {"target_pos": target_pos, "target_rot": target_rot}

    def _robot_obs(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        rot = d.site_xmat[self._tcp_id].reshape(3, 3)
        grip = jnp.mean(d.qpos[self._finger_qadr]) / scene.FINGER_OPEN
        parts = [d.qpos[self._arm_qadr], 0.1 * d.qvel[self._arm_dadr], d.site_xpos[self._tcp_id], rot[:, 0],
                 rot[:, 1], grip[None]]
        return jnp.concatenate([jnp.asarray(p, jnp.float32).reshape(-1) for p in parts])

    # ---- properties -------------------------------------------------------------------------------
    @property
    def config(self) -> ArmTaskConfig:
        return self._config

    @property
    def action_size(self) -> int:
        return 7

    @property
    def home_qpos(self) -> np.ndarray:
        """``[6]`` arm angles (floating: hand joints, zeros) of the reset pose (tcp at ``scene.HOME_TCP``, pointing
        down)."""
        return self._home

    @property
    def embodiment(self) -> str:
        return self._config.embodiment

    def _hand_targets(self, d: mjx.Data, target_pos: jax.Array, target_rot: jax.Array) -> jax.Array:
        """Floating embodiment: ``[6]`` hand joint targets putting the tcp at ``target_pos`` / ``target_rot``.

        Slides: the flange point (TCP_OFFSET above the tcp along the tool axis) minus its home position.
        Hinges: ZYX Euler angles of ``target_rot @ R_DOWNᵀ = Rz(yaw) Ry(pitch) Rx(roll)``, yaw and roll unwrapped
        to the nearest turn of the current joint angle (no 2π spins); pitch is kept within (−π/2, π/2).
        """
        flange = target_pos - target_rot[:, 2] * scene.TCP_OFFSET
        home = jnp.asarray(scene.HOME_TCP, jnp.float32) - jnp.asarray(scene.R_DOWN[:, 2]) * scene.TCP_OFFSET
        m = target_rot @ jnp.asarray(scene.R_DOWN).T
        yaw = jnp.arctan2(m[1, 0], m[0, 0])
        pitch = jnp.arcsin(jnp.clip(-m[2, 0], -1.0, 1.0))
        roll = jnp.arctan2(m[2, 1], m[2, 2])
        cur = d.qpos[self._arm_qadr]

        def unwrap(angle, now):
            return now + jnp.mod(angle - now + jnp.pi, 2.0 * jnp.pi) - jnp.pi

        return jnp.concatenate([flange - home, jnp.stack([unwrap(yaw, cur[3]), pitch, unwrap(roll, cur[5])])])
