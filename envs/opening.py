"""Opening (Im2Flow2Act suite, SPEC.md §4): pull a drawer out of a cabinet by its handle.

Frames. The cabinet frame has its origin at the centre of the cabinet's back face, at the height of the
drawer's centre (= the handle bar's axis); its local +x is the drawer's pull direction (the outward
normal of the drawer front), +z is up. SPEC's cabinet pose is this frame: ``x, y`` its origin, ``z`` its
height above the table (so ``z`` is the height of the handle bar and of the drawer front's centre), and
the yaw the angle of the pull direction u = (cos yaw, sin yaw, 0) from world +x. yaw ∈ [3π/8, π/2] makes
the front face the middle of the table (world +y), turned up to 22.5° towards camera 0; the pull runs
towards the robot's workspace (ours: the original's asset frame is unpublished).

Objects (one variant in use per episode, three in the model). Each variant is a cabinet and a drawer:

* the cabinet, a mocap body (per-env pose through ``mocap_pos``/``mocap_quat``), visual only: a top,
  two sides and the panel below the drawer, ``CABINET_DEPTH`` = 0.30 m deep, reaching ``SINK`` = 0.25 m
  below its origin so that it always stands in the table (the part below z = 0 is hidden by the table);
* the drawer, a body whose first four joints place it in the cabinet frame (slides along world x, y, z
  and a hinge about z, held still, see below) and whose fifth joint is the drawer slide along u
  (range [0, ``DRAWER_TRAVEL`` = 0.20] m, damping ``DRAWER_DAMPING``). Its front panel protrudes
  ``FRONT_THICKNESS`` from the cabinet; the handle is a horizontal capsule bar along the front,
  ``HANDLE_STANDOFF`` = 6 cm proud of it on two posts (the gap lets a finger pad pass behind the bar).
  Sides and bottom are drawn inside the cabinet.

Variants (``VARIANTS``): front width × height 0.14 × 0.08 / 0.16 × 0.09 / 0.18 × 0.10 m, handle bars
0.08 / 0.10 / 0.12 m long, red / blue / green fronts in light-wood / white / grey cabinets (ours).

Why joints and not a mocap parent: MJX 3.17's kinematics writes the mocap poses after the body-tree
pass, so children of a mocap body stay attached to the mocap body's *model* pose (checked: a slide-jointed
child of a moved mocap body does not follow it). The drawer is therefore a world child placed by four
joints of armature ``PLACE_ARMATURE`` and damping ``PLACE_DAMPING`` with gravity compensation: the only
forces on them are the finger-pad contacts (a few N), which move them by ≤ 0.16 mm (1000 expert episodes
per embodiment) and ≤ 0.08 mrad (32 episodes) over an episode. The cabinet has no joints: its pose is exact.

Inactive variants are parked where they neither show nor disturb the keypoint selection: the detector
box of :func:`gfrl_jax.keypoints.object_bbox_uv` spans every listed geom, so a parked drawer is put on
the camera rays of the active one, ``PARK_SCALE`` = 3 times as far from the camera (its handle on the ray
through the active handle, same yaw). It then projects inside the active drawer's image at a third of
its size, and lies below the table (z < −0.44 m), which hides it from the rays and the renderer.

Collisions: the two finger pads with each variant's handle bar (6 capsule pairs); nothing else of the
task collides (the cabinet and the drawer body are visual).

Randomisation vector ``init [5]`` = (x, y, z, yaw, variant): x ∈ [0.45, 0.62], y ∈ [−0.40, −0.32],
z ∈ [0.05, 0.18], yaw ∈ [3π/8, π/2] uniform; variant ∈ {0, 1, 2} uniform (stored as a float). The home tcp
(0.55, −0.02, 0.18) lies inside the handles' range: in 3.5 % of uniform draws the open finger pads at the
home pose would cut the handle bar at reset (measured, 20 000 draws). Fixed-shape rejection sampling (ours):
8 candidates are drawn and the first whose bar is ≥ ``RESET_CLEARANCE`` = 1.5 cm from both pads at the home
pose is kept (the clearest one if none is); this removes 9 % of the box, all at z ≥ 0.127 (measured).
Camera 0 sees the drawer front, handle and posts of every variant at every corner of the range with the
drawer closed (the cabinet's back part may leave the image on the left); pulled out by the expert's 0.14 m,
a lower front corner of the nearest, lowest drawers can leave the bottom edge by ≤ 30 px
(tests/test_opening.py; ≈ 0.1 % of random inits at 0.13 m). The cabinet frame is its back face because with
the origin at the front, y ≤ −0.32 would be out of view of camera 0 (the image's left edge is at
y ≈ −0.27 for x = 0.5, z = 0.1).

Metrics (eq. 5):
  * ``success``: the handle bar's centre moved ≥ 0.10 m from its rest position (SPEC);
  * ``subgoal`` (ours): ``subgoal="contact"`` (the default): a finger pad touches the active handle bar
    (capsule surface distance ≤ ``contact_tolerance``); ``subgoal="grasp"``: both pads touch it, on opposite sides
    of the bar centre along the closing axis (:func:`envs.arm_env.pads_opposed`), and the tcp is within
    ``grasp_radius`` of the bar centre (a hooking pad sits ~5 cm from the tcp, so contact has no tcp
    radius). Contact is the default because the drawer opens without a grasp: the scripted expert with its
    gripper held open (hooking the bar between the open fingers) opens 200 / 200 drawers
    (``experiments/expert_success.py --task opening --open-gripper``, CPU, 2026-12-14). The grasp test never
    holds on that motion, so under ``"grasp"`` a policy that hooks would never reach the subgoal and eq. 5's
    flow term would never act, as happened to PickNPlace's sliding before ``require_pick``. Under
    ``"contact"`` the subgoal holds at 5.4 % of the hooking expert's steps and 78.0 % of the grasping
    expert's. (Im2Flow2Act's own demonstrator is a sphere, which has no fingers to grasp with.)
  * ``d_grip``: distance from the tcp to the bar centre (m).

The object keypoints lie on the drawer front, the handle bar and its posts (``object_geoms`` lists
those of all three variants; only the active one is in view); ``object_body`` is variant 0's drawer.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs import scene
from envs.arm_env import ArmEnv, ArmTaskConfig, pads_opposed
from envs.mjcf import numbers as _f
from envs.prior import PriorBank

# Randomisation ranges (SPEC.md §4).
CABINET_X = (0.45, 0.62)
CABINET_Y = (-0.40, -0.32)
CABINET_Z = (0.05, 0.18)
CABINET_YAW = (3.0 * np.pi / 8.0, np.pi / 2.0)
NUM_VARIANTS = 3

# Geometry (m), all ours.
CABINET_DEPTH = 0.30  # back face -> front opening, along u
FRONT_THICKNESS = 0.015
HANDLE_STANDOFF = 0.06  # drawer front's outer face -> handle bar axis
HANDLE_RADIUS = 0.008
POST_RADIUS = 0.006
DRAWER_DEPTH = 0.24
DRAWER_TRAVEL = 0.20  # slide range [0, DRAWER_TRAVEL]
WALL = 0.015  # cabinet panel thickness
GAP = 0.004  # clearance between the drawer front and the cabinet opening
SINK = 0.25  # the cabinet reaches this far below its origin (into the table)
HANDLE_OFFSET = CABINET_DEPTH + FRONT_THICKNESS + HANDLE_STANDOFF  # cabinet origin -> bar axis along u

# Dynamics, ours.
DRAWER_MASS = 0.5
DRAWER_DAMPING = 3.0  # N s / m on the slide
PLACE_ARMATURE = 1.0e4  # placement joints (kg or kg m²): contact forces of a few N barely move them
PLACE_DAMPING = 1.0e4
PARK_SCALE = 3.0
RESET_CLEARANCE = 0.015  # min surface distance of the handle bar from the open pads at the home pose (m)
_CANDIDATES = 8


@dataclasses.dataclass(frozen=True)
class DrawerVariant:
    """One drawer-and-cabinet variant: front ``width`` × ``height`` (m), handle bar ``handle_length`` (m),
    RGBA colours of the front and of the cabinet."""

    width: float
    height: float
    handle_length: float
    front_rgba: tuple[float, float, float, float]
    cabinet_rgba: tuple[float, float, float, float]


VARIANTS = (
    DrawerVariant(0.14, 0.08, 0.08, (0.78, 0.22, 0.20, 1.0), (0.82, 0.70, 0.52, 1.0)),
    DrawerVariant(0.16, 0.09, 0.10, (0.20, 0.40, 0.75, 1.0), (0.90, 0.90, 0.88, 1.0)),
    DrawerVariant(0.18, 0.10, 0.12, (0.25, 0.60, 0.35, 1.0), (0.45, 0.45, 0.48, 1.0)),
)
HANDLE_RGBA = (0.15, 0.15, 0.17, 1.0)
PLACE_JOINTS = ("x", "y", "z", "yaw")  # joint name suffixes, in chain order; then "slide"


@dataclasses.dataclass(frozen=True)
class OpeningConfig(ArmTaskConfig):
    """Opening settings: the shared :class:`~envs.arm_env.ArmTaskConfig` plus the task thresholds.

    Attributes:
      success_distance: handle displacement from its rest position for success (m; SPEC: 0.10).
      grasp_radius: tcp–handle-centre distance that can count as grasped (m; ours: 0.04; ``subgoal="grasp"``).
      contact_tolerance: pad–bar surface distance that counts as touching (m; ours: 0.004).
      subgoal: eq. 5's subgoal: ``"contact"`` (a pad on the bar; default) or ``"grasp"`` (both pads).
    """

    success_distance: float = 0.10
    grasp_radius: float = 0.04
    contact_tolerance: float = 0.004
    subgoal: Literal["contact", "grasp"] = "contact"

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("success_distance", "grasp_radius", "contact_tolerance"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.subgoal not in ("contact", "grasp"):
            raise ValueError(f"subgoal must be 'contact' or 'grasp', got {self.subgoal!r}")
        if not self.success_distance < DRAWER_TRAVEL:
            raise ValueError(f"success_distance must be < the drawer travel {DRAWER_TRAVEL}, "
                             f"got {self.success_distance!r}")


def default_config() -> OpeningConfig:
    """The Opening defaults."""
    return OpeningConfig()


def _cabinet_xml(k: int, v: DrawerVariant) -> str:
    """Variant k's cabinet: a mocap body in the cabinet frame (module docstring), visual panels."""
    hw, hh = 0.5 * v.width + GAP, 0.5 * v.height + GAP  # half sizes of the opening
    top = hh + WALL
    side_z = 0.5 * (top - SINK)
    side_h = 0.5 * (top + SINK)
    low_h = 0.5 * (SINK - hh)
    rgba = _f(*v.cabinet_rgba)
    return f"""
    <body name="cabinet{k}" mocap="true" pos="{_f(0, 0, -1 - k)}">
      <geom name="cabinet{k}_top" class="visual" type="box" pos="{_f(0.5 * CABINET_DEPTH, 0, hh + 0.5 * WALL)}"
            size="{_f(0.5 * CABINET_DEPTH, hw + WALL, 0.5 * WALL)}" rgba="{rgba}"/>
      <geom name="cabinet{k}_left" class="visual" type="box" pos="{_f(0.5 * CABINET_DEPTH, hw + 0.5 * WALL, side_z)}"
            size="{_f(0.5 * CABINET_DEPTH, 0.5 * WALL, side_h)}" rgba="{rgba}"/>
      <geom name="cabinet{k}_right" class="visual" type="box"
            pos="{_f(0.5 * CABINET_DEPTH, -hw - 0.5 * WALL, side_z)}"
            size="{_f(0.5 * CABINET_DEPTH, 0.5 * WALL, side_h)}" rgba="{rgba}"/>
      <geom name="cabinet{k}_lower" class="visual" type="box"
            pos="{_f(CABINET_DEPTH - 0.5 * WALL, 0, -hh - low_h)}" size="{_f(0.5 * WALL, hw, low_h)}" rgba="{rgba}"/>
    </body>"""


def _drawer_xml(k: int, v: DrawerVariant) -> str:
    """Variant k's drawer: four placement joints, the slide, the front, the handle bar, posts, sides, bottom."""
    front_x = CABINET_DEPTH + FRONT_THICKNESS
    bar_x = front_x + HANDLE_STANDOFF
    hl = 0.5 * v.handle_length
    post_y = hl - POST_RADIUS
    box_x = CABINET_DEPTH - 0.5 * DRAWER_DEPTH
    inner_w, inner_h = 0.5 * v.width - 0.01, 0.5 * v.height - 0.01
    place = "\n".join(
        f'      <joint name="drawer{k}_{n}" type="{"hinge" if n == "yaw" else "slide"}" '
        f'axis="{_f(*axis)}" armature="{PLACE_ARMATURE:g}" damping="{PLACE_DAMPING:g}" limited="false"/>'
        for n, axis in zip(PLACE_JOINTS, ((1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1)), strict=True))
    front = _f(*v.front_rgba)
    return f"""
    <body name="drawer{k}" pos="0 0 0" gravcomp="1">
{place}
      <joint name="drawer{k}_slide" type="slide" axis="1 0 0" range="0 {DRAWER_TRAVEL}" damping="{DRAWER_DAMPING}"/>
      <inertial pos="{_f(box_x, 0, 0)}" mass="{DRAWER_MASS}" diaginertia="0.003 0.003 0.004"/>
      <geom name="drawer{k}_front" class="visual" type="box" pos="{_f(CABINET_DEPTH + 0.5 * FRONT_THICKNESS, 0, 0)}"
            size="{_f(0.5 * FRONT_THICKNESS, 0.5 * v.width, 0.5 * v.height)}" rgba="{front}"/>
      <geom name="drawer{k}_handle" type="capsule" size="{HANDLE_RADIUS}"
            fromto="{_f(bar_x, -hl, 0, bar_x, hl, 0)}" rgba="{_f(*HANDLE_RGBA)}"/>
      <geom name="drawer{k}_post_left" class="visual" type="capsule" size="{POST_RADIUS}"
            fromto="{_f(front_x, post_y, 0, bar_x, post_y, 0)}" rgba="{_f(*HANDLE_RGBA)}"/>
      <geom name="drawer{k}_post_right" class="visual" type="capsule" size="{POST_RADIUS}"
            fromto="{_f(front_x, -post_y, 0, bar_x, -post_y, 0)}" rgba="{_f(*HANDLE_RGBA)}"/>
      <geom name="drawer{k}_side_left" class="visual" type="box" pos="{_f(box_x, inner_w, 0)}"
            size="{_f(0.5 * DRAWER_DEPTH, 0.005, inner_h)}" rgba="{front}"/>
      <geom name="drawer{k}_side_right" class="visual" type="box" pos="{_f(box_x, -inner_w, 0)}"
            size="{_f(0.5 * DRAWER_DEPTH, 0.005, inner_h)}" rgba="{front}"/>
      <geom name="drawer{k}_bottom" class="visual" type="box" pos="{_f(box_x, 0, -inner_h)}"
            size="{_f(0.5 * DRAWER_DEPTH, inner_w, 0.005)}" rgba="{front}"/>
    </body>"""


def _segment_distance(p0: jax.Array, p1: jax.Array, q0: jax.Array, q1: jax.Array) -> jax.Array:
    """Shortest distance between the segments ``p0 p1`` and ``q0 q1`` (each ``[3]``), clamped closest points."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = jnp.dot(d1, d1), jnp.dot(d2, d2), jnp.dot(d2, r)
    c, b = jnp.dot(d1, r), jnp.dot(d1, d2)
    denom = a * e - b * b
    s = jnp.where(denom > 1e-12, jnp.clip((b * f - c * e) / jnp.maximum(denom, 1e-12), 0.0, 1.0), 0.0)
    t = (b * s + f) / jnp.maximum(e, 1e-12)
    # t outside [0, 1]: clamp it and recompute s for the clamped t.
    t_c = jnp.clip(t, 0.0, 1.0)
    s = jnp.where(t == t_c, s, jnp.clip((b * t_c - c) / jnp.maximum(a, 1e-12), 0.0, 1.0))
    return jnp.linalg.norm((p0 + s * d1) - (q0 + t_c * d2))


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """``[4]`` (w, x, y, z) quaternion of a rotation by ``yaw`` about world z."""
    return jnp.stack([jnp.cos(0.5 * yaw), 0.0 * yaw, 0.0 * yaw, jnp.sin(0.5 * yaw)])


def pull_axis(init: jax.Array) -> jax.Array:
    """``[3]`` unit pull direction u of the drawer for ``init [5]``."""
    return jnp.stack([jnp.cos(init[3]), jnp.sin(init[3]), 0.0 * init[3]])


def handle_rest(init: jax.Array) -> jax.Array:
    """``[3]`` world position of the handle bar's centre with the drawer closed, for ``init [5]``."""
    return init[:3] + HANDLE_OFFSET * pull_axis(init)


def variant_poses(init: jax.Array) -> jax.Array:
    """``[NUM_VARIANTS, 4]`` cabinet-frame poses (x, y, z, yaw) of every variant: the drawn one at the
    init pose, the others parked on its camera rays ``PARK_SCALE`` times as far (module docstring)."""
    cam = jnp.asarray(scene.CAMERA_POS, jnp.float32)
    u = pull_axis(init)
    parked = cam + PARK_SCALE * (handle_rest(init) - cam) - HANDLE_OFFSET * u
    active = jnp.arange(NUM_VARIANTS) == jnp.round(init[4]).astype(jnp.int32)
    pos = jnp.where(active[:, None], init[None, :3], parked[None])
    return jnp.concatenate([pos, jnp.broadcast_to(init[3], (NUM_VARIANTS, 1))], axis=1)


class Opening(ArmEnv):
    """Opening on the UR5e-like arm (see the module docstring); ``Opening(config, bank=None)``."""

    name = "opening"
    init_size = 5
    object_body = "drawer0"
    object_geoms = tuple(f"drawer{k}_{g}" for k in range(NUM_VARIANTS)
                         for g in ("front", "handle", "post_left", "post_right"))

    def __init__(self, config: OpeningConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        m = self._mj_model
        self._cabinet_mocap = np.array([m.body_mocapid[m.body(f"cabinet{k}").id] for k in range(NUM_VARIANTS)],
                                       np.int32)
        # qpos / dof addresses [NUM_VARIANTS, 5]: the four placement joints, then the slide.
        names = [[f"drawer{k}_{n}" for n in (*PLACE_JOINTS, "slide")] for k in range(NUM_VARIANTS)]
        self._drawer_qadr = np.array([[m.jnt_qposadr[m.joint(n).id] for n in row] for row in names], np.int32)
        self._drawer_dadr = np.array([[m.jnt_dofadr[m.joint(n).id] for n in row] for row in names], np.int32)
        self._handle_ids = np.array([m.geom(f"drawer{k}_handle").id for k in range(NUM_VARIANTS)], np.int32)
        self._handle_half = np.array([m.geom_size[g][1] for g in self._handle_ids], np.float32)
        self._pad_ids = np.array([m.geom("pad_left").id, m.geom("pad_right").id], np.int32)
        self._pad_size = m.geom_size[self._pad_ids[0], :2].astype(np.float32)  # capsule radius, half-length
        # The open pads' segments at the home pose (the same in every embodiment): [2 pads, 2 ends, 3].
        pos = np.asarray(self._data0.geom_xpos)[self._pad_ids]
        axis = np.asarray(self._data0.geom_xmat)[self._pad_ids].reshape(-1, 3, 3)[:, :, 2] * self._pad_size[1]
        self._home_pads = np.stack([pos - axis, pos + axis], axis=1).astype(np.float32)

    def objects_xml(self) -> str:
        return "".join(_cabinet_xml(k, v) + _drawer_xml(k, v) for k, v in enumerate(VARIANTS))

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        return tuple((pad, f"drawer{k}_handle") for k in range(NUM_VARIANTS) for pad in ("pad_left", "pad_right"))

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[5]`` = (x, y, z, yaw, variant), see the module docstring (rejection sampling of the home clearance)."""
        k_pose, k_var = jax.random.split(key)
        lo = jnp.array([CABINET_X[0], CABINET_Y[0], CABINET_Z[0], CABINET_YAW[0]], jnp.float32)
        hi = jnp.array([CABINET_X[1], CABINET_Y[1], CABINET_Z[1], CABINET_YAW[1]], jnp.float32)
        pose = jax.random.uniform(k_pose, (_CANDIDATES, 4), minval=lo, maxval=hi)
        variant = jax.random.randint(k_var, (_CANDIDATES, 1), 0, NUM_VARIANTS).astype(jnp.float32)
        cand = jnp.concatenate([pose, variant], axis=1)
        clearance = jax.vmap(self.home_clearance)(cand)
        valid = clearance >= RESET_CLEARANCE
        i = jnp.where(jnp.any(valid), jnp.argmax(valid), jnp.argmax(clearance))
        return cand[i]

    def home_clearance(self, init: jax.Array) -> jax.Array:
        """Smallest surface distance (m) between the closed drawer's handle bar for ``init [5]`` and the open
        finger pads at the home pose."""
        centre = handle_rest(init)
        half = jnp.asarray(self._handle_half)[self.variant(init)]
        bar = half * jnp.stack([-jnp.sin(init[3]), jnp.cos(init[3]), 0.0 * init[3]])  # along the front
        pads = jnp.asarray(self._home_pads)
        dist = jnp.stack([_segment_distance(pads[i, 0], pads[i, 1], centre - bar, centre + bar) for i in range(2)])
        return jnp.min(dist) - (float(self._pad_size[0]) + HANDLE_RADIUS)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        poses = variant_poses(init)  # [V, 4]
        q = jnp.concatenate([poses, jnp.zeros((NUM_VARIANTS, 1), poses.dtype)], axis=1)  # slide closed
        qpos = d.qpos.at[self._drawer_qadr.reshape(-1)].set(q.reshape(-1))
        qvel = d.qvel.at[self._drawer_dadr.reshape(-1)].set(0.0)
        quat = jax.vmap(yaw_quat)(poses[:, 3])
        return d.replace(qpos=qpos, qvel=qvel,
                         mocap_pos=d.mocap_pos.at[self._cabinet_mocap].set(poses[:, :3]),
                         mocap_quat=d.mocap_quat.at[self._cabinet_mocap].set(quat))

    # ---- privileged state (metrics and the expert) --------------------------------------------------
    def variant(self, init: jax.Array) -> jax.Array:
        """The drawn variant index (int32 scalar) of ``init [5]``."""
        return jnp.clip(jnp.round(init[4]).astype(jnp.int32), 0, NUM_VARIANTS - 1)

    def handle_pos(self, d: mjx.Data, init: jax.Array) -> jax.Array:
        """``[3]`` world position of the active handle bar's centre."""
        return d.geom_xpos[self._handle_ids][self.variant(init)]

    def drawer_opening(self, d: mjx.Data, init: jax.Array) -> jax.Array:
        """The active drawer's slide position (m; 0 = closed)."""
        return d.qpos[self._drawer_qadr[:, 4]][self.variant(init)]

    def pad_handle_distances(self, d: mjx.Data, init: jax.Array) -> jax.Array:
        """``[2]`` surface distances (m) of the left / right finger pad capsules to the active handle bar."""
        v = self.variant(init)
        bar_c = self.handle_pos(d, init)
        bar_a = d.geom_xmat[self._handle_ids][v].reshape(3, 3)[:, 2] * jnp.asarray(self._handle_half)[v]

        def one(g):
            c = d.geom_xpos[g]
            a = d.geom_xmat[g].reshape(3, 3)[:, 2] * float(self._pad_size[1])
            return _segment_distance(c - a, c + a, bar_c - bar_a, bar_c + bar_a)

        return jnp.stack([one(int(g)) for g in self._pad_ids]) - (float(self._pad_size[0]) + HANDLE_RADIUS)

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: OpeningConfig = self._config  # type: ignore[assignment]
        init = info["init"]
        handle = self.handle_pos(d, init)
        success = jnp.linalg.norm(handle - handle_rest(init)) >= cfg.success_distance
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - handle)
        on_bar = self.pad_handle_distances(d, init) <= cfg.contact_tolerance
        if cfg.subgoal == "grasp":
            opposed = pads_opposed(d, (int(self._pad_ids[0]), int(self._pad_ids[1])), handle, self.closing_axis(d))
            subgoal = jnp.all(on_bar) & opposed & (d_grip < cfg.grasp_radius)
        else:
            subgoal = jnp.any(on_bar)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
