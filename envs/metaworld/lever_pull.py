"""LeverPull (MetaWorld v3 ``lever-pull-v3``, SPEC.md §5): push a lever's handle up until the lever stands
vertical.

MetaWorld facts (``SawyerLeverPullEnvV3``, sawyer_lever_pull.xml, lever.xml; /work/notes/metaworld_facts.md §B4):

* Limits: ``hand_low`` (−0.5, 0.40, −0.15), ``hand_high`` (0.5, 1, 0.5), ``hand_init`` (0, 0.4, 0.2).
* Randomisation: the lever base uniform in (−0.1, 0.7, 0) … (0.1, 0.8, 0); the hinge sits at base + (0.12, 0,
  0.25), the handle ball (site ``leverStart``) 0.2 m from it, pointing to −y (towards the robot) at rest:
  base + (0.12, −0.2, 0.25); the target ``_target_pos`` is the ball with the lever vertical, base + (0.12, 0, 0.45).
* The lever link: 4 g (four geoms of 1 g), hinge ``LeverAxis`` about x, damping 2, armature 0.001; hub, rod
  (radius 0.012) and handle ball (radius 0.03). The base (5.66 kg) is static.
* Success: |lever_angle − π/2| ≤ π/24 with MetaWorld's lever_angle = −qpos(LeverAxis) (its hinge axis is +x, so
  raising the handle is a negative q).
* Observation slots: obs[4:7] = site ``leverStart`` (the ball centre), obs[7:11] = the scipy (x, y, z, w)
  quaternion of geom ``objGeom`` (the handle mesh, MetaWorld's measured rest value (0.6628, −0.2473, 0.2471,
  0.6622)); obs[11:18] = 0. The goal (obs[36:39]) is the target.

Hinge (ours). MetaWorld's joint range [0, 1.57] lies on the wrong side of its own success angle (q ≈ −π/2): its
soft limit gives way to the mocap-driven arm pushing the 4 g lever, and its scripted policy drives q to −1.52 …
−1.68. Here the hinge ``lever_axis`` turns about −x, so that the lever angle is ``+q`` (the same link rotation as
MetaWorld's at the same lever angle), and its range is [0, π/2 + ``HINGE_MARGIN``] = [0, 7π/12]: the handle
cannot drop below horizontal (MetaWorld's can, into its range, but at rest it barely does: gravity's ≈ 3 mN·m
against damping 2 turns it < 0.01 rad in a 500-step episode, computed) and it may overshoot the success window
(π/2 ± π/24) by 7.5° before the stop, past MetaWorld's policy's largest angle (1.68 rad).

Objects.

* The base, a mocap body ``lever`` at the init position (per-env pose through ``mocap_pos``; no joint), visual
  only: MetaWorld's box, drum and foot. Ours: it does not collide; the task does not need it (the lever link
  stands 0.12 m beside it in x and the hand works in front of the link).
* The lever link ``lever_link1``, a world body placed by two slides ``lever_x`` / ``lever_y`` (armature
  ``PLACE_ARMATURE``, damping ``PLACE_DAMPING``; the approach of :mod:`envs.opening`: MJX 3.17 leaves a jointed
  child of a moved mocap body at the model pose) and then the hinge. The expert's push moves the placement by
  ≤ 0.013 mm over an episode (16 episodes, measured). The base's z range is the single value 0, so the hinge
  height is the model's. Geoms, 1 g each as in MetaWorld: the hub (an ellipsoid disc standing in
  for MetaWorld's cylinder, radius 0.038, half-width 0.016; MJX casts rays at ellipsoids, not at cylinders), the
  rod ``lever_rod`` (MetaWorld's cylinder as a capsule of radius 0.012 over the same length), the handle ball
  ``lever_handle`` (MetaWorld's sphere, radius 0.03) and the axle (capsule, visual). A visual box
  ``lever_objgeom`` carries MetaWorld's ``objGeom`` frame (its rest orientation above) for the observation.

Collisions (4 pairs, ours): the hand's palm with the handle ball and the rod (MetaWorld pushes the lever up with
the gripper base, the "shoulder" hand + (0, 0.055, 0.07) of its reward; our palm's +y end sits at hand + (0,
0.05, 0.065)), and the two finger pads with the handle ball.

Randomisation vector ``init [3]`` = MetaWorld's rand vec: the base position (x, y, z), z = 0.

Metrics (eq. 5):
  * ``success``: |lever_angle − π/2| ≤ ``success_angle`` (MetaWorld's test, π/24);
  * ``subgoal`` (ours: the hand pushes the lever): the palm or a pad within ``contact_tolerance`` of the handle
    ball or the rod (capsule / sphere surface distances);
  * ``d_grip``: distance from the tcp to where the tcp is when the palm's +y end touches the ball from behind
    its direction of travel (:func:`push_tcp`; m).

Camera: ``corner2`` (MetaWorld's). The lever link is in view over the whole randomisation range, at rest,
vertical and at the stop (tests/test_lever_pull.py). Ours, measured over 8 expert episodes (32 keypoints): a mean
81 % of the keypoints stay visible (``corner``: 78 %, ``corner3``: 69 %; the pushing hand hides the rest); the
ball's rest-to-vertical path spans 72 px (``corner``: 96, ``corner3``: 107).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.flow_env import positive_fields
from envs.metaworld import scene as mw_scene
from envs.metaworld.base import MetaWorldEnv, MetaWorldTaskConfig
from envs.metaworld.geometry import scipy_quat_xyzw, segment_distance
from envs.mjcf import numbers as _f
from envs.prior import PriorBank

# MetaWorld's randomisation and reset values (§B4).
BASE_LOW = (-0.1, 0.7, 0.0)
BASE_HIGH = (0.1, 0.8, 0.0)
HINGE_OFFSET = (0.12, 0.0, 0.25)  # hinge (lever_link1) − base
LEVER_RADIUS = 0.2  # hinge → handle-ball centre (m)
TARGET_OFFSET = (0.12, 0.0, 0.45)  # target − base: the ball with the lever vertical
BASE_MODEL = (0.0, 0.75, 0.0)  # the base's model position (the placement slides' zero)

# The lever link (MetaWorld's lever.xml); the hinge is ours (module docstring).
HINGE_MARGIN = np.pi / 12.0
HINGE_RANGE = (0.0, 0.5 * np.pi + HINGE_MARGIN)
HINGE_DAMPING = 2.0
HINGE_ARMATURE = 0.001
GEOM_MASS = 0.001
BALL_RADIUS = 0.03
ROD_RADIUS = 0.012
ROD_FROMTO = (0.0, -0.003, 0.0, 0.0, -0.179, 0.0)  # MetaWorld's cylinder: radius 0.012, half 0.1 at y −0.091
# MetaWorld's objGeom frame in the link at rest, (x, y, z, w) as its observation reports it.
OBJGEOM_QUAT_XYZW = (0.6628, -0.2473, 0.2471, 0.6622)
# The scene's palm capsule (envs.metaworld.scene): radius, half-length along y, height above the hand centre.
PALM_RADIUS = 0.02
PALM_HALF = 0.05
PALM_HEIGHT = 0.065
PLACE_ARMATURE = 1.0e4  # ours: placement slides' armature (kg) and damping (N s/m), as in envs.opening
PLACE_DAMPING = 1.0e6

LINK_BODY = "lever_link1"
BALL_GEOM = "lever_handle"
ROD_GEOM = "lever_rod"
LEVER_GEOMS = ("lever_hub", ROD_GEOM, BALL_GEOM, "lever_axle")
LEVER_RGBA = "0.85 0.2 0.15 1"
BASE_RGBA = "0.35 0.35 0.38 1"


@dataclasses.dataclass(frozen=True)
class LeverPullConfig(MetaWorldTaskConfig):
    """LeverPull settings: :class:`~envs.metaworld.base.MetaWorldTaskConfig` with MetaWorld's lever-pull values.

    Attributes:
      success_angle: |lever angle − π/2| bound for success (rad; MetaWorld's π/24).
      contact_tolerance: hand–lever surface distance that counts as touching (m; ours: 0.004).
    """

    hand_low: tuple[float, float, float] = (-0.5, 0.40, -0.15)
    hand_high: tuple[float, float, float] = (0.5, 1.0, 0.5)
    hand_init: tuple[float, float, float] = (0.0, 0.4, 0.2)
    action_repeat: int = 2
    camera: str = "corner2"
    success_angle: float = np.pi / 24.0
    contact_tolerance: float = 0.004

    def __post_init__(self) -> None:
        super().__post_init__()
        positive_fields(self, ("success_angle", "contact_tolerance"))
        if not 0.5 * np.pi + self.success_angle <= HINGE_RANGE[1]:
            raise ValueError(f"success_angle must keep the success window inside the hinge range {HINGE_RANGE}, "
                             f"got {self.success_angle!r}")


def default_config() -> LeverPullConfig:
    """The LeverPull defaults."""
    return LeverPullConfig()


def hinge_of(base: jax.Array) -> jax.Array:
    """``[3]`` the hinge position for the base position ``base [3]``."""
    return base + jnp.asarray(HINGE_OFFSET, base.dtype)


def target_of(base: jax.Array) -> jax.Array:
    """``[3]`` MetaWorld's target (the ball with the lever vertical) for the base position ``base [3]``."""
    return base + jnp.asarray(TARGET_OFFSET, base.dtype)


def ball_of(hinge: jax.Array, angle: jax.Array) -> jax.Array:
    """``[3]`` the handle-ball centre at the lever angle ``angle`` (rad; 0 at rest, π/2 vertical)."""
    return hinge + LEVER_RADIUS * jnp.stack([0.0 * angle, -jnp.cos(angle), jnp.sin(angle)])


def push_normal(angle: jax.Array) -> jax.Array:
    """``[3]`` unit direction the ball moves in as the lever angle grows (the arc's tangent)."""
    return jnp.stack([0.0 * angle, jnp.sin(angle), jnp.cos(angle)])


def push_hand(ball: jax.Array, angle: jax.Array) -> jax.Array:
    """``[3]`` the hand position at which the palm's +y end touches the ball ``ball [3]`` from behind its
    direction of travel at ``angle`` (the palm capsule of :mod:`envs.metaworld.scene`)."""
    end = ball - (BALL_RADIUS + PALM_RADIUS) * push_normal(angle)
    return end - jnp.array([0.0, PALM_HALF, PALM_HEIGHT])


def push_tcp(ball: jax.Array, angle: jax.Array) -> jax.Array:
    """``[3]`` the tcp position of :func:`push_hand` (the point ``d_grip`` measures to)."""
    return push_hand(ball, angle) - jnp.array([0.0, 0.0, mw_scene.TCP_DROP])


def sample_base(key: jax.Array) -> jax.Array:
    """``[3]`` MetaWorld's rand vec: the base position, uniform in ``BASE_LOW`` … ``BASE_HIGH``."""
    return jax.random.uniform(key, (3,), minval=jnp.asarray(BASE_LOW), maxval=jnp.asarray(BASE_HIGH))


def _quat_wxyz_from_xyzw(q: tuple[float, float, float, float]) -> np.ndarray:
    v = np.array([q[3], q[0], q[1], q[2]], np.float64)
    return v / np.linalg.norm(v)


class LeverPull(MetaWorldEnv):
    """MetaWorld's lever-pull on the mocap hand (see the module docstring); ``LeverPull(config, bank=None)``."""

    name = "lever_pull"
    init_size = 3
    object_body = LINK_BODY
    object_geoms = LEVER_GEOMS

    def __init__(self, config: LeverPullConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        m = self._mj_model
        self._place_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ("lever_x", "lever_y")], np.int32)
        self._hinge_qadr = int(m.jnt_qposadr[m.joint("lever_axis").id])
        self._lever_dadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in ("lever_x", "lever_y", "lever_axis")],
                                    np.int32)
        self._base_mocap = int(m.body_mocapid[m.body("lever").id])
        self._ball_site = int(m.site("leverStart").id)
        self._objgeom = int(m.geom("lever_objgeom").id)
        self._palm = int(m.geom(mw_scene.PALM_GEOM).id)
        self._pads = tuple(int(m.geom(g).id) for g in mw_scene.PAD_GEOMS)
        self._ball = int(m.geom(BALL_GEOM).id)
        self._rod = int(m.geom(ROD_GEOM).id)
        self._sizes = {g: np.asarray(m.geom_size[g, :2], np.float32)
                       for g in (self._palm, *self._pads, self._rod)}

    # ---- scene ----------------------------------------------------------------------------------------
    def objects_xml(self) -> str:
        hinge = np.asarray(BASE_MODEL) + np.asarray(HINGE_OFFSET)
        place = "\n".join(f'      <joint name="lever_{n}" type="slide" axis="{_f(*a)}" armature="{PLACE_ARMATURE:g}" '
                          f'damping="{PLACE_DAMPING:g}" limited="false"/>'
                          for n, a in (("x", (1, 0, 0)), ("y", (0, 1, 0))))
        c, b = LEVER_RGBA, BASE_RGBA
        return f"""
    <body name="lever" mocap="true" pos="{_f(*BASE_MODEL)}">
      <geom class="visual" type="box" size="0.041 0.083 0.125" pos="0 0 0.125" rgba="{b}"/>
      <geom class="visual" type="cylinder" size="0.083 0.041" pos="0 0 0.25" quat="0.7071 0 0.7071 0" rgba="{b}"/>
      <geom class="visual" type="box" size="0.05 0.092 0.013" pos="0 0 0.013" rgba="{b}"/>
    </body>
    <body name="{LINK_BODY}" pos="{_f(*hinge)}">
{place}
      <joint name="lever_axis" type="hinge" axis="-1 0 0" range="{HINGE_RANGE[0]:.10g} {HINGE_RANGE[1]:.10g}"
             damping="{HINGE_DAMPING}" armature="{HINGE_ARMATURE}"/>
      <geom name="lever_hub" class="visual" type="ellipsoid" size="0.016 0.038 0.038" mass="{GEOM_MASS}"
            rgba="{c}"/>
      <geom name="{ROD_GEOM}" type="capsule" size="{ROD_RADIUS}" fromto="{_f(*ROD_FROMTO)}" mass="{GEOM_MASS}"
            rgba="{c}"/>
      <geom name="{BALL_GEOM}" type="sphere" size="{BALL_RADIUS}" pos="0 {-LEVER_RADIUS} 0" mass="{GEOM_MASS}"
            rgba="0.15 0.15 0.15 1"/>
      <geom name="lever_axle" class="visual" type="capsule" size="0.016" fromto="-0.055 0 0 0.005 0 0"
            mass="{GEOM_MASS}" rgba="{c}"/>
      <geom name="lever_objgeom" class="visual" type="box" size="0.001 0.001 0.001" pos="0 {-LEVER_RADIUS} 0"
            quat="{_f(*_quat_wxyz_from_xyzw(OBJGEOM_QUAT_XYZW))}" mass="0" rgba="0 0 0 0"/>
      <site name="leverStart" pos="0 {-LEVER_RADIUS} 0" size="0.005" rgba="0 1 0 1"/>
    </body>"""

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        palm = mw_scene.PALM_GEOM
        return ((palm, BALL_GEOM), (palm, ROD_GEOM), *((p, BALL_GEOM) for p in mw_scene.PAD_GEOMS))

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[3]`` the base position, uniform in MetaWorld's box (module docstring)."""
        return sample_base(key).astype(jnp.float32)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        offset = init[0:2] - jnp.asarray(BASE_MODEL[:2], init.dtype)
        qpos = d.qpos.at[self._place_qadr].set(offset).at[self._hinge_qadr].set(0.0)
        qvel = d.qvel.at[self._lever_dadr].set(0.0)
        base = jnp.concatenate([init[0:2], jnp.asarray(BASE_MODEL[2:], init.dtype)])
        return d.replace(qpos=qpos, qvel=qvel, mocap_pos=d.mocap_pos.at[self._base_mocap].set(base))

    # ---- MetaWorld's observation ---------------------------------------------------------------------
    def ball_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the handle-ball centre (MetaWorld's site ``leverStart``)."""
        return d.site_xpos[self._ball_site]

    def lever_angle(self, d: mjx.Data) -> jax.Array:
        """MetaWorld's lever angle (rad; −qpos of its hinge = +qpos of ours): 0 at rest, π/2 vertical."""
        return d.qpos[self._hinge_qadr]

    def placement(self, d: mjx.Data) -> jax.Array:
        """``[2]`` the placement slides' offsets from the model base position (m)."""
        return d.qpos[self._place_qadr]

    def object_slots(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[14]`` = ball xyz, objGeom quaternion (x, y, z, w), zeros (module docstring)."""
        quat = scipy_quat_xyzw(d.geom_xmat[self._objgeom].reshape(3, 3))
        return jnp.concatenate([self.ball_pos(d), quat, jnp.zeros(7, jnp.float32)])

    def goal(self, info: dict[str, Any]) -> jax.Array:
        """``[3]`` MetaWorld's target, base + (0.12, 0, 0.45)."""
        return target_of(info["init"][0:3])

    # ---- metrics --------------------------------------------------------------------------------------
    def _segment(self, d: mjx.Data, g: int) -> tuple[jax.Array, jax.Array]:
        c = d.geom_xpos[g]
        a = d.geom_xmat[g].reshape(3, 3)[:, 2] * float(self._sizes[g][1])
        return c - a, c + a

    def hand_lever_gaps(self, d: mjx.Data) -> jax.Array:
        """``[4]`` surface distances (m): palm–ball, palm–rod, right pad–ball, left pad–ball (the contact pairs)."""
        ball = d.geom_xpos[self._ball]
        rod = self._segment(d, self._rod)
        gaps = []
        for g, other in ((self._palm, None), (self._palm, rod), (self._pads[0], None), (self._pads[1], None)):
            seg = self._segment(d, g)
            if other is None:
                gap = segment_distance(*seg, ball, ball) - BALL_RADIUS
            else:
                gap = segment_distance(*seg, *other) - ROD_RADIUS
            gaps.append(gap - float(self._sizes[g][0]))
        return jnp.stack(gaps)

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: LeverPullConfig = self._config  # type: ignore[assignment]
        angle = self.lever_angle(d)
        success = jnp.abs(angle - 0.5 * jnp.pi) <= cfg.success_angle
        subgoal = jnp.min(self.hand_lever_gaps(d)) <= cfg.contact_tolerance
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - push_tcp(self.ball_pos(d), angle))
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
