"""MJCF builder for the Im2Flow2Act-style table scene: a UR5e-like arm, a parallel-jaw gripper, camera 0.

Everything task-independent lives here; a task adds its objects as MJCF snippets (``objects_xml``)
and the collision pairs it needs (``contact_pairs``).

Robot. A 6-DoF arm made of capsules with the UR5e's published kinematics (DH: d1 0.1625,
a2 −0.425, a3 −0.3922, d4 0.1333, d5 0.0997, d6 0.0996) and link masses (3.761, 8.058, 2.846,
1.37, 1.3, 0.365 kg), base at the world origin, standing on the table edge. At q = 0 the arm
lies along +x. All arm bodies use ``gravcomp`` (the real UR5e's controller compensates gravity),
joint-position actuators with implicit damping and armature. A parallel-jaw gripper sits on the
flange: two slide-jointed fingers, each with its own position actuator, both driven from the
single gripper command (``ctrl[6:8]`` always equal). The grasp-centre site is ``"tcp"``, 0.12 m
from the flange along the tool axis (a short gripper: it keeps x = 0.76 reachable with the
tool pointing down), between the finger pads.

Camera 0 (``"task"``): position (1.2178, 0.0298, 0.5278) (the original's), looking at
``CAMERA_TARGET`` = (0.5, 0.05, 0.05) (our choice; measured: the PickNPlace regions, mug
x ∈ [0.42, 0.76], y ∈ [−0.10, 0.02] and plate x ∈ [0.42, 0.65], y ∈ [0.24, 0.32], up to 0.15 m above
the table, project inside the 480 × 480 image), fovy 42.5°, world z up in the image.

Contacts (speed, as MuJoCo Playground prunes them): every geom has contype = conaffinity = 0, so
nothing collides by default; only the explicit ``<pair>`` elements the task lists do (finger
pads–object, object–table). The arm, palm and finger bodies go through everything. The table
top is the plane z = 0 (a large visual box below it is drawn for the renderer only).

Physics: timestep 0.01 s, implicitfast, Newton solver with 5 iterations / 8 line-search
iterations, Euler damping disabled; one agent step = 10 physics steps = 0.1 s (measured stable in
tests/test_envs.py: no NaN over full expert episodes).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from envs import mjcf

CAMERA_POS = (1.2178, 0.0298, 0.5278)
CAMERA_TARGET = (0.5, 0.05, 0.05)
CAMERA_FOVY = 42.5

ARM_JOINTS = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)
FINGER_JOINTS = ("finger_left", "finger_right")
# Joint limits used by the IK (the physics joints are unlimited: fewer constraint rows). The elbow
# and wrist_2 ranges keep the solution on one branch (elbow up, wrist inboard of the tcp), away from
# the elbow-straight and wrist singularities.
ARM_RANGE = np.array(
    [[-np.pi, np.pi], [-np.pi, 0.3], [0.05, 3.0], [-2 * np.pi, 2 * np.pi], [0.1, np.pi - 0.1],
     [-2 * np.pi, 2 * np.pi]],
    np.float32,
)
FINGER_OPEN = 0.06  # finger slide (m) when fully open; 0 = closed (pads touching)
FINGER_RANGE = (0.0, FINGER_OPEN + 0.005)  # slide limits with ``SceneConfig.finger_limits`` (m; soft, as MuJoCo's)
TCP_OFFSET = 0.12  # flange -> tcp along the tool axis (m)
# The gripper pointing straight down, fingers closing along world y: columns = tool x, y, z axes.
R_DOWN = np.diag(np.array([-1.0, 1.0, -1.0], np.float32))
HOME_TCP = (0.55, -0.02, 0.18)
EMBODIMENTS = ("arm", "floating")
# The floating demonstrator's joints (slides about the home flange point, then yaw / pitch / roll) and gains.
HAND_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_yaw", "hand_pitch", "hand_roll")
HAND_KP = (3000.0, 3000.0, 3000.0, 100.0, 100.0, 100.0)
HAND_KV = (150.0, 150.0, 150.0, 4.0, 4.0, 4.0)


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Physics settings of the scene.

    Attributes:
      timestep: physics step (s).
      iterations: constraint-solver iterations.
      ls_iterations: line-search iterations.
      solver: constraint solver, one of ``mjcf.VALID_SOLVERS``: ``"newton"`` (the default; MuJoCo's) or
        ``"cg"`` (conjugate gradient: no dense Hessian or Cholesky factorisation in each iteration, so much
        cheaper per iteration where ``nv`` is large, as in Folding; it needs more iterations for stiff
        constraints; BENCHMARKS.md, "Per-task physics cost").
      arm_kp: position gains of the six arm actuators (N m / rad).
      arm_kv: velocity gains (N m s / rad), integrated implicitly (implicitfast).
      finger_kp: finger position gain (N / m); the squeeze force is ``finger_kp * slide``.
      finger_force: finger force limit (N).
      finger_limits: limit each finger slide to ``FINGER_RANGE`` (ours; off by default, as in every measured
        run). The fingers do not collide with each other, so without limits a finger pushed hard enough slides
        through and past the other (on the H100 Pouring's agents crossed them to rest both pads on the mug's
        top: RESULTS.md, issue 3). MuJoCo's limits are soft and a finger is light (0.05 kg): a push of twice
        the actuator's force limit still takes a slide 1.1 cm past 0, short of the 2 cm at which the pads cross
        (tests/test_mug.py). It adds two limit rows per env to the constraint solver.
    """

    timestep: float = 0.01
    iterations: int = 5
    ls_iterations: int = 8
    solver: str = "newton"
    arm_kp: tuple[float, ...] = (2000.0, 2000.0, 1500.0, 500.0, 500.0, 500.0)
    arm_kv: tuple[float, ...] = (200.0, 200.0, 150.0, 30.0, 30.0, 30.0)
    finger_kp: float = 400.0
    finger_force: float = 30.0
    finger_limits: bool = False

    def __post_init__(self) -> None:
        mjcf.check_solver_options(self)
        for name in ("finger_kp", "finger_force"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("arm_kp", "arm_kv"):
            v = tuple(getattr(self, name))
            if len(v) != 6 or not all(float(x) > 0 for x in v):
                raise ValueError(f"{name} must be 6 numbers > 0 (one per arm joint), got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)


def _look_at_xyaxes(pos: tuple[float, ...], target: tuple[float, ...]) -> str:
    """MuJoCo ``xyaxes`` of a camera at ``pos`` looking at ``target`` with world z up in the image."""
    f = np.asarray(target, np.float64) - np.asarray(pos, np.float64)
    f /= np.linalg.norm(f)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return " ".join(f"{v:.6f}" for v in (*right, *up))


def _gripper_inner_xml(finger_limits: bool) -> str:
    """Contents of the ``gripper`` body (shared by both embodiments): palm, ``tcp`` site, two slide fingers
    (unlimited, or limited to :data:`FINGER_RANGE` with ``finger_limits``)."""
    limit = (f'limited="true" range="{FINGER_RANGE[0]} {FINGER_RANGE[1]}"' if finger_limits else 'limited="false"')
    return f"""      <inertial pos="0 0 0.05" mass="0.5" diaginertia="0.001 0.001 0.001"/>
      <geom class="visual" type="box" size="0.03 0.08 0.015" pos="0 0 0.035"
            rgba="0.2 0.2 0.2 1"/>
      <site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.005" rgba="1 0 0 1"/>
      <body name="finger_left" pos="0 0.01 0.07" gravcomp="1">
        <inertial pos="0 0 0.03" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <joint name="finger_left" type="slide" axis="0 1 0" armature="0.05"
               damping="5" {limit}/>
        <geom class="visual" type="box" size="0.012 0.004 0.025" pos="0 0.012 0.005"/>
        <geom name="pad_left" class="pad" type="capsule" size="0.01"
              fromto="0 0 0.03 0 0 0.07"/>
      </body>
      <body name="finger_right" pos="0 -0.01 0.07" gravcomp="1">
        <inertial pos="0 0 0.03" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <joint name="finger_right" type="slide" axis="0 -1 0" armature="0.05"
               damping="5" {limit}/>
        <geom class="visual" type="box" size="0.012 0.004 0.025" pos="0 -0.012 0.005"/>
        <geom name="pad_right" class="pad" type="capsule" size="0.01"
              fromto="0 0 0.03 0 0 0.07"/>
      </body>"""


def _arm_xml(finger_limits: bool) -> str:
    """The UR5e-like arm and gripper as nested bodies (positions from the DH parameters)."""
    return f"""
    <body name="base" pos="0 0 0">
      <geom class="visual" type="capsule" size="0.06" fromto="0 0 0 0 0 0.09" rgba="0.3 0.3 0.3 1"/>
      <body name="shoulder" pos="0 0 0.1625" gravcomp="1">
        <inertial pos="0 0 0" mass="3.761" diaginertia="0.0102 0.0102 0.0066"/>
        <joint name="shoulder_pan" axis="0 0 1" armature="0.1" damping="5" limited="false"/>
        <geom class="visual" type="capsule" size="0.06" fromto="0 0 -0.06 0 0 0.06"/>
        <geom class="visual" type="capsule" size="0.06" fromto="0 -0.02 0 0 0.14 0"/>
        <body name="upper_arm" pos="0 0.138 0" gravcomp="1">
          <inertial pos="0.2125 0 0" mass="8.058" diaginertia="0.0151 0.1338 0.1338"/>
          <joint name="shoulder_lift" axis="0 1 0" armature="0.1" damping="5" limited="false"/>
          <geom class="visual" type="capsule" size="0.054" fromto="0 0 0 0.425 0 0"/>
          <body name="forearm" pos="0.425 -0.131 0" gravcomp="1">
            <inertial pos="0.196 0 0" mass="2.846" diaginertia="0.0041 0.0393 0.0393"/>
            <joint name="elbow" axis="0 1 0" armature="0.1" damping="3" limited="false"/>
            <geom class="visual" type="capsule" size="0.045" fromto="0 0.13 0 0 -0.02 0"/>
            <geom class="visual" type="capsule" size="0.038" fromto="0 0 0 0.3922 0 0"/>
            <body name="wrist_1" pos="0.3922 0 0" gravcomp="1">
              <inertial pos="0 0.06 0" mass="1.37" diaginertia="0.0022 0.0022 0.0022"/>
              <joint name="wrist_1" axis="0 1 0" armature="0.05" damping="2" limited="false"/>
              <geom class="visual" type="capsule" size="0.035" fromto="0 -0.01 0 0 0.126 0"/>
              <body name="wrist_2" pos="0 0.1263 0" gravcomp="1">
                <inertial pos="0 0 -0.05" mass="1.3" diaginertia="0.0021 0.0021 0.0021"/>
                <joint name="wrist_2" axis="0 0 1" armature="0.05" damping="2" limited="false"/>
                <geom class="visual" type="capsule" size="0.035" fromto="0 0 0.02 0 0 -0.1"/>
                <body name="wrist_3" pos="0 0 -0.0997" gravcomp="1">
                  <inertial pos="0 0.07 0" mass="0.365" diaginertia="0.0003 0.0003 0.0003"/>
                  <joint name="wrist_3" axis="0 1 0" armature="0.05" damping="2" limited="false"/>
                  <geom class="visual" type="capsule" size="0.032" fromto="0 0 0 0 0.0996 0"/>
                  <body name="gripper" pos="0 0.0996 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
{_gripper_inner_xml(finger_limits)}
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def _floating_xml(finger_limits: bool) -> str:
    """The floating demonstrator: the same gripper on six joints (slides x, y, z about the home flange point, then
    hinges yaw z, pitch y, roll x), no arm. At q = 0 the tcp is at ``HOME_TCP`` pointing down."""
    flange = np.asarray(HOME_TCP) - R_DOWN[:, 2] * TCP_OFFSET
    inertial = '<inertial pos="0 0 0" mass="0.2" diaginertia="0.001 0.001 0.001"/>'
    return f"""
    <body name="hand_x" pos="{' '.join(f'{v:.6f}' for v in flange)}" gravcomp="1">
      {inertial}
      <joint name="hand_x" type="slide" axis="1 0 0" armature="0.05" limited="false"/>
      <body name="hand_y" gravcomp="1">
        {inertial}
        <joint name="hand_y" type="slide" axis="0 1 0" armature="0.05" limited="false"/>
        <body name="hand_z" gravcomp="1">
          {inertial}
          <joint name="hand_z" type="slide" axis="0 0 1" armature="0.05" limited="false"/>
          <body name="hand_yaw" gravcomp="1">
            {inertial}
            <joint name="hand_yaw" axis="0 0 1" armature="0.01" limited="false"/>
            <body name="hand_pitch" gravcomp="1">
              {inertial}
              <joint name="hand_pitch" axis="0 1 0" armature="0.01" limited="false"/>
              <body name="hand_roll" gravcomp="1">
                {inertial}
                <joint name="hand_roll" axis="1 0 0" armature="0.01" limited="false"/>
                <body name="gripper" quat="0 0 1 0" gravcomp="1">
{_gripper_inner_xml(finger_limits)}
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def build_xml(objects_xml: str, contact_pairs: tuple[tuple[str, str], ...], cfg: SceneConfig,
              embodiment: str = "arm") -> str:
    """The full MJCF text: robot + table + camera 0 + the task's objects.

    Args:
      objects_xml: ``<body>`` elements of the task objects (worldbody children).
      contact_pairs: ``(geom1, geom2)`` names that may collide (the only collisions of the scene).
      cfg: physics settings.
      embodiment: ``"arm"`` (the UR5e-like arm with the gripper on its flange) or ``"floating"`` (the same
        gripper on six hand joints, :func:`_floating_xml`); both have 6 + 2 position actuators.
    """
    if embodiment not in EMBODIMENTS:
        raise ValueError(f"unknown embodiment {embodiment!r}; valid: {', '.join(EMBODIMENTS)}")
    if embodiment == "arm":
        arm = _arm_xml(cfg.finger_limits)
        acts = "\n".join(
            f'    <position name="{j}" joint="{j}" kp="{kp}" kv="{kv}" ctrlrange="-6.3 6.3"/>'
            for j, kp, kv in zip(ARM_JOINTS, cfg.arm_kp, cfg.arm_kv, strict=True)
        )
    else:
        arm = _floating_xml(cfg.finger_limits)
        acts = "\n".join(
            f'    <position name="{j}" joint="{j}" kp="{kp}" kv="{kv}" ctrlrange="-20 20"/>'
            for j, kp, kv in zip(HAND_JOINTS, HAND_KP, HAND_KV, strict=True)
        )
    fingers = "\n".join(
        f'    <position name="{j}" joint="{j}" kp="{cfg.finger_kp}" kv="10" ctrlrange="0 {FINGER_OPEN}"'
        f' forcerange="-{cfg.finger_force} {cfg.finger_force}"/>'
        for j in FINGER_JOINTS
    )
    pairs = "\n".join(f'    <pair geom1="{a}" geom2="{b}" condim="3" friction="1.0 1.0 0.005 0.0001 0.0001"/>'
                      for a, b in contact_pairs)
    head = mjcf.preamble("gfrl_table", cfg.timestep, cfg.iterations, cfg.ls_iterations, "1.0 0.005 0.0001",
                          cfg.solver)
    return f"""{head}
  <worldbody>
    <light pos="0.5 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="table" type="plane" size="1.5 1.5 0.05" rgba="0.55 0.42 0.3 1"/>
    <camera name="task" pos="{' '.join(map(str, CAMERA_POS))}"
            xyaxes="{_look_at_xyaxes(CAMERA_POS, CAMERA_TARGET)}" fovy="{CAMERA_FOVY}"/>
{arm}
{objects_xml}
  </worldbody>
  <contact>
{pairs}
  </contact>
  <actuator>
{acts}
{fingers}
  </actuator>
</mujoco>
"""


def build_model(objects_xml: str, contact_pairs: tuple[tuple[str, str], ...],
                cfg: SceneConfig = SceneConfig(), embodiment: str = "arm") -> mujoco.MjModel:
    """Compiles :func:`build_xml` into a ``mujoco.MjModel``."""
    return mujoco.MjModel.from_xml_string(build_xml(objects_xml, contact_pairs, cfg, embodiment))


def arm_indices(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(arm_qpos [6], arm_dofs [6], finger_qpos [2], finger_dofs [2])`` address arrays (int32); in the
    floating embodiment's model the "arm" joints are the six hand joints."""
    def addr(names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        ids = [model.joint(n).id for n in names if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) >= 0]
        return (np.array([model.jnt_qposadr[i] for i in ids], np.int32),
                np.array([model.jnt_dofadr[i] for i in ids], np.int32))
    aq, ad = addr(ARM_JOINTS)
    if len(aq) == 0:
        aq, ad = addr(HAND_JOINTS)
    fq, fd = addr(FINGER_JOINTS)
    return aq, ad, fq, fd


def home_qpos(model: mujoco.MjModel, tcp_pos: tuple[float, float, float] = HOME_TCP,
              iterations: int = 50) -> np.ndarray:
    """``[6]`` arm joint angles putting the tcp at ``tcp_pos`` pointing down (``R_DOWN``), host-side.

    A damped-least-squares solve on ``mujoco.MjData`` with MuJoCo's analytic site Jacobian, from an
    elbow-up seed; used once per model to build the home keyframe.
    """
    data = mujoco.MjData(model)
    aq, ad, _, _ = arm_indices(model)
    site = model.site("tcp").id
    q = np.array([-0.075, -1.686, 1.776, -1.66, 1.571, -1.645])  # elbow up, wrist inboard of the tcp
    target_rot = R_DOWN.astype(np.float64)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    for _ in range(iterations):
        data.qpos[aq] = q
        mujoco.mj_kinematics(model, data)
        rot = data.site_xmat[site].reshape(3, 3)
        err_p = np.asarray(tcp_pos) - data.site_xpos[site]
        err_r = 0.5 * sum(np.cross(rot[:, i], target_rot[:, i]) for i in range(3))
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        jac = np.concatenate([jacp[:, ad], jacr[:, ad]])
        err = np.concatenate([err_p, err_r])
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
    return q.astype(np.float32)
