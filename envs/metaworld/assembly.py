"""Assembly (MetaWorld v3 ``assembly-v3``, SPEC.md §5): pick the round nut up by its handle and drop it over the peg.

MetaWorld facts (``SawyerNutAssemblyEnvV3``, envs/sawyer_assembly_peg_v3.py and objects/assets/assembly_peg.xml;
/work/notes/metaworld_facts.md §B1): hand limits (−0.5, 0.40, 0.05) … (0.5, 1, 0.5), hand start (0, 0.6, 0.2),
action repeat 3 in the baselines' protocol; the nut starts at the fixed (0, 0.6, 0.02) (obj_low = obj_high),
the goal (the peg top) is uniform in x ∈ [−0.1, 0.1], y ∈ [0.75, 0.85], z = 0.1.

Objects.

* The nut (``RoundNut``), a free body in MetaWorld's frame: its origin is the ring centre, its local −y the
  handle direction, and it starts turned 90° about z (quat (0.7071, 0, 0, 0.7071)) so the handle points to
  world +x. MetaWorld's handle: a box of half sizes (0.019, 0.038, 0.016) (0.04 kg) centred 0.13 m from the ring
  centre (site ``RoundNut-8``). MetaWorld's ring is 8 tangential capsules (radius 0.019, half-length 0.015,
  0.02 kg each) on a circle of radius 0.048, a hole of radius 0.029. Ours: ``RING_CAPSULES`` = 4 capsules of
  MetaWorld's radius at MetaWorld's 0.048 from the centre, meeting at the corners (half-length 0.048): a square
  ring with the same tube, the same hole at its sides (inscribed radius 0.029; a threaded peg of radius 0.02 can
  then sit at most 0.013 m off the ring centre, inside the 0.02 success radius) and the same ring mass (0.16 kg).
  Measured (CPU, one shared core, 16 envs, ``mjx.step``, interleaved best of 7): 4 capsules 8.5k physics
  steps/s, 8 (MetaWorld's) 3.4k, 8 with half of them on the table 4.7k, 6 4.2k (CoffeePush: 8.0k); on a quieter
  core the final scene ran 14.3k (CoffeePush 14.3k, LeverPull 32k). The expert succeeds with 4 or 8 alike (16/16
  episodes each). The rod joining ring and handle (MetaWorld's cylinder, radius 0.012,
  0.02 kg) is a visual capsule here (ours: it touches nothing in the task). Site ``RoundNut`` marks the ring
  centre. Total mass 0.22 kg, as MetaWorld's.
* The peg, a mocap body (per-env position through ``mocap_pos``) at MetaWorld's ``target − (0, 0, 0.05)``: a
  capsule of radius 0.02 whose top is the goal (z 0.1) (ours: MetaWorld's peg is a cylinder of radius 0.02,
  half-height 0.05; a capsule collides cheaply with the ring capsules in MJX, and its round top guides the
  ring on). Site ``pegTop`` marks the goal.

Collisions (``contact_pairs``): the two finger pads with the handle box (capsule–box), each ring capsule with
the peg (capsule–capsule) and with the table plane (capsule–plane): 10 pairs. Nothing else of the task collides
(ours: the handle never reaches the table, its bottom is 4 mm above it with the nut at rest, as in MetaWorld).

Randomisation vector ``init [6]`` = MetaWorld's rand vec: (nut x, y, z, goal x, y, z); the nut is always
(0, 0.6, 0.02), the goal uniform in MetaWorld's box. MetaWorld redraws while the nut and goal are closer than
0.1 m in xy; that never happens (goal y ≥ 0.75, nut y = 0.6), so the sampling is exact by construction.

Observation slots (MetaWorld's ``_get_pos_objects`` / ``_get_quat_objects``): obs[4:7] the handle site
``RoundNut-8``, obs[7:11] the nut body quaternion in MuJoCo's wxyz order ((0.7071, 0, 0, 0.7071) at rest),
obs[11:18] zeros. Goal = the peg top.

Camera (ours): MetaWorld's ``corner3``. It sees the nut over the whole task at every corner of the goal range
(tests/test_assembly.py projects the nut at rest, lifted 0.2 m and on the peg); over 8 expert episodes with 64
keypoints it showed as much motion as ``corner`` and more than ``corner2``, with the steadiest visibility (the hand
and peg hide least of the nut): keypoint-centroid motion 70–90 px, visible fraction 0.75 on average (min 0.62),
against corner 74–90 px, 0.81 (min 0.45) and corner2 52–66 px, 0.70 (min 0.55).

Metrics (eq. 5):
  * ``success`` (MetaWorld's ``_reward_pos``): the ring centre (site ``RoundNut``) within
    ``success_radius`` = 0.02 m of the peg top in xy and below it (target z − ring z > 0);
  * ``subgoal`` (grasp, ours): both finger pads touch the handle box (MJX contact distance below
    ``contact_distance`` on both pad–handle pairs); MetaWorld's own grasp flag is a caging reward ≥ 0.5;
  * ``d_grip``: distance from the tcp to the handle site (MetaWorld's caging target) (m).

Measured (CPU): the scripted expert (envs/experts/assembly.py) succeeds in 100.0 % of 1000 random resets (final
step and any step), 0 NaN episodes, within 100 agent steps (experiments/expert_success.py, 333 s on a shared core);
first success at agent step 34–37 (16 episodes); with action noise N(0, 0.1²) 32/32, N(0, 0.3²) 19/32.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.flow_env import contact_distance
from envs.metaworld import scene as mw_scene
from envs.metaworld.base import MetaWorldEnv, MetaWorldTaskConfig
from envs.mjcf import numbers as _f
from envs.prior import PriorBank

# MetaWorld's ranges (sawyer_assembly_peg_v3.py).
HAND_LOW = (-0.5, 0.40, 0.05)
HAND_HIGH = (0.5, 1.0, 0.5)
HAND_INIT = (0.0, 0.6, 0.2)
NUT_START = (0.0, 0.6, 0.02)
GOAL_LOW = (-0.1, 0.75, 0.1)
GOAL_HIGH = (0.1, 0.85, 0.1)
PEG_DROP = 0.05  # peg body below the target (MetaWorld: peg.pos = target − (0, 0, 0.05))

# The nut (assembly_peg.xml), in its own frame: ring centre at the origin, handle along −y.
NUT_QUAT = (float(np.cos(np.pi / 4)), 0.0, 0.0, float(np.sin(np.pi / 4)))  # 90° about z: handle to world +x
# Ours: 4 ring capsules (a square ring) instead of MetaWorld's 8 (radius 0.019, half-length 0.015, 0.02 kg each) —
# same tube radius, hole (inscribed radius 0.029) and ring mass (0.16 kg); 2.5x faster physics (module docstring).
RING_CAPSULES = 4
RING_RADIUS = 0.048  # distance of the capsule centres from the ring centre (MetaWorld's)
RING_TUBE = 0.019  # capsule radius (MetaWorld's)
RING_HALF = float(RING_RADIUS * np.tan(np.pi / RING_CAPSULES))  # capsule half-length: neighbours meet at the corners
RING_MASS = 0.16 / RING_CAPSULES  # per capsule (MetaWorld's ring: 8 x 0.02 kg)
HANDLE_OFFSET = 0.13  # handle centre (site RoundNut-8) from the ring centre along −y
HANDLE_HALF = (0.019, 0.038, 0.016)
HANDLE_MASS = 0.04
ROD_OFFSET = 0.10
ROD_RADIUS = 0.012
ROD_HALF = 0.05
ROD_MASS = 0.02
PEG_RADIUS = 0.02
NUT_RGBA = "0.72 0.55 0.2 1"
PEG_RGBA = "0.3 0.35 0.75 1"

NUT_BODY = "RoundNut"
HANDLE_GEOM = "nut_handle"
RING_GEOMS = tuple(f"nut_ring{k}" for k in range(RING_CAPSULES))
PEG_GEOM = "peg"


@dataclasses.dataclass(frozen=True)
class AssemblyConfig(MetaWorldTaskConfig):
    """Assembly settings: :class:`~envs.metaworld.base.MetaWorldTaskConfig` with MetaWorld's assembly-v3 values
    plus the task thresholds.

    Attributes:
      success_radius: ring-centre–peg xy distance below which the nut is on the peg (m; MetaWorld's 0.02).
      contact_distance: pad–handle contact distance below which a pad touches the handle (m; ours: 2 mm).
    """

    action_repeat: int = 3
    hand_low: tuple[float, float, float] = HAND_LOW
    hand_high: tuple[float, float, float] = HAND_HIGH
    hand_init: tuple[float, float, float] = HAND_INIT
    camera: str = "corner3"
    success_radius: float = 0.02
    contact_distance: float = 0.002

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("success_radius", "contact_distance"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


def default_config() -> AssemblyConfig:
    """The Assembly defaults."""
    return AssemblyConfig()


def _ring_xml() -> str:
    """The ring's capsules: centres on the circle of radius ``RING_RADIUS``, axes tangential."""
    out = []
    for k, name in enumerate(RING_GEOMS):
        th = 2.0 * np.pi * k / RING_CAPSULES
        c = RING_RADIUS * np.array([np.cos(th), np.sin(th), 0.0])
        t = RING_HALF * np.array([-np.sin(th), np.cos(th), 0.0])
        out.append(f'      <geom name="{name}" type="capsule" size="{RING_TUBE}" fromto="{_f(*(c - t), *(c + t))}" '
                   f'mass="{RING_MASS}" rgba="{NUT_RGBA}"/>')
    return "\n".join(out)


def sample_goal(key: jax.Array) -> jax.Array:
    """``[3]`` the peg top, uniform in MetaWorld's goal box."""
    return jax.random.uniform(key, (3,), minval=jnp.asarray(GOAL_LOW), maxval=jnp.asarray(GOAL_HIGH))


class Assembly(MetaWorldEnv):
    """MetaWorld's assembly-v3 on the mocap hand (see the module docstring); ``Assembly(config, bank=None)``."""

    name = "assembly"
    init_size = 6
    object_body = NUT_BODY
    object_geoms = (HANDLE_GEOM, *RING_GEOMS)

    def __init__(self, config: AssemblyConfig | None = None, bank: PriorBank | None = None):
        super().__init__(config if config is not None else default_config(), bank)
        m = self._mj_model
        joint = m.joint(NUT_BODY).id
        self._nut_qadr = int(m.jnt_qposadr[joint])
        self._nut_dadr = int(m.jnt_dofadr[joint])
        self._peg_mocap = int(m.body_mocapid[m.body("peg").id])
        self._ring_site = int(m.site("RoundNut").id)
        self._handle_site = int(m.site("RoundNut-8").id)
        self._handle_geom = int(m.geom(HANDLE_GEOM).id)
        self._pad_geoms = tuple(int(m.geom(p).id) for p in mw_scene.PAD_GEOMS)

    # ---- task hooks -------------------------------------------------------------------------------
    def objects_xml(self) -> str:
        hx, hy, hz = HANDLE_HALF
        peg_z = np.array(GOAL_LOW) - np.array([0.0, 0.0, PEG_DROP])
        top = GOAL_LOW[2] - peg_z[2]  # peg top above the peg body
        return f"""
    <body name="{NUT_BODY}" pos="{_f(*NUT_START)}" quat="{_f(*NUT_QUAT)}">
      <freejoint name="{NUT_BODY}"/>
{_ring_xml()}
      <geom name="{HANDLE_GEOM}" type="box" size="{_f(hx, hy, hz)}" pos="{_f(0, -HANDLE_OFFSET, 0)}"
            mass="{HANDLE_MASS}" rgba="{NUT_RGBA}"/>
      <geom name="nut_rod" class="visual" type="capsule" size="{ROD_RADIUS}"
            fromto="{_f(0, -ROD_OFFSET + ROD_HALF, 0, 0, -ROD_OFFSET - ROD_HALF, 0)}" mass="{ROD_MASS}"
            rgba="{NUT_RGBA}"/>
      <site name="RoundNut" pos="0 0 0" size="0.005"/>
      <site name="RoundNut-8" pos="{_f(0, -HANDLE_OFFSET, 0)}" size="0.005"/>
    </body>
    <body name="peg" mocap="true" pos="{_f(*peg_z)}">
      <geom name="{PEG_GEOM}" type="capsule" size="{PEG_RADIUS}"
            fromto="{_f(0, 0, -PEG_DROP, 0, 0, top - PEG_RADIUS)}" rgba="{PEG_RGBA}"/>
      <site name="pegTop" pos="{_f(0, 0, top)}" size="0.005" rgba="1 0 0 1"/>
    </body>"""

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        pads = tuple((p, HANDLE_GEOM) for p in mw_scene.PAD_GEOMS)
        return (pads + tuple((g, PEG_GEOM) for g in RING_GEOMS) + tuple((g, "table") for g in RING_GEOMS))

    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[6]`` = (nut xyz, goal xyz): the fixed nut start and a uniform goal (module docstring)."""
        return jnp.concatenate([jnp.asarray(NUT_START, jnp.float32), sample_goal(key)]).astype(jnp.float32)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        nut = jnp.concatenate([init[0:3], jnp.asarray(NUT_QUAT, jnp.float32)])
        qpos = d.qpos.at[self._nut_qadr:self._nut_qadr + 7].set(nut)
        qvel = d.qvel.at[self._nut_dadr:self._nut_dadr + 6].set(0.0)
        peg = init[3:6] - jnp.asarray([0.0, 0.0, PEG_DROP], jnp.float32)
        return d.replace(qpos=qpos, qvel=qvel, mocap_pos=d.mocap_pos.at[self._peg_mocap].set(peg))

    def object_slots(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[14]`` = handle site xyz, nut body quat (wxyz), zeros (module docstring)."""
        return jnp.concatenate([d.site_xpos[self._handle_site], d.xquat[self._body_id], jnp.zeros(7, jnp.float32)])

    def goal(self, info: dict[str, Any]) -> jax.Array:
        """``[3]`` the peg top (MetaWorld's ``_target_pos``)."""
        return info["init"][3:6]

    # ---- privileged state (metrics, tests) ------------------------------------------------------------
    def ring_centre(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the ring centre (site ``RoundNut``)."""
        return d.site_xpos[self._ring_site]

    def handle_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the handle centre (site ``RoundNut-8``)."""
        return d.site_xpos[self._handle_site]

    def pad_handle_distances(self, d: mjx.Data) -> jax.Array:
        """``[2]`` MJX contact distances (m) of the right / left pad to the handle box (smallest over each pair's
        contacts)."""
        return jnp.stack([contact_distance(d, [(pad, self._handle_geom)]) for pad in self._pad_geoms])

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: AssemblyConfig = self._config  # type: ignore[assignment]
        target = self.goal(info)
        ring = self.ring_centre(d)
        success = (jnp.linalg.norm(ring[:2] - target[:2]) < cfg.success_radius) & (target[2] - ring[2] > 0)
        subgoal = jnp.all(self.pad_handle_distances(d) < cfg.contact_distance)
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - self.handle_pos(d))
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip
