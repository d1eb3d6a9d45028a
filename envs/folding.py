"""Folding (Im2Flow2Act suite, SPEC.md §4): fold a square cloth diagonally by its handled corner.

Objects. The cloth is a ``grid × grid`` lattice of particles spanning a 0.324 m square (the original:
9 × 9 at 4.05 cm; our default is 7 × 7 at 5.4 cm, see Cost below). MJX has no flex, so each particle is
a body with three slide joints (x, y, z; it never rotates), a sphere of radius 8 mm (the original's)
that collides with the table, a flat visual disc (radius 0.72 × spacing, so the discs cover the cloth;
what the camera and the keypoints see) and ``CLOTH_MASS / grid²`` of mass (the original: 81 × 1.5 g).
Neighbours (4-connected) are joined by limited spatial tendons: a link may slacken but never stretch
beyond the lattice spacing, so the cloth bends and folds freely (no bending or shear stiffness; ours).
The particles do not collide with one another (ours: the pairs would cost more than the rest of the
scene), so a folded layer lies in, not on, the layer below. Particle (0, 0), the handle corner, also
carries the handle: an upright 3 × 3 × 4.5 cm box (z ∈ [0.01, 0.055]) of 0.1 kg (the original: a
15 × 1 × 9 cm plate of 0.1 kg on a free body pinned to the corner); as the particle never rotates the
box keeps its world yaw of π/4, i.e. its faces face the two layouts' nominal fold diagonals. Measured:
an upright 20 g capsule slipped down out of the closed pads when lifted (MuJoCo's soft-contact
regularisation grows with the inverse mass); at 0.1 kg it held but was squeezed out sideways (round on
round pads) during the carry; the box holds.
The cloth is placed through the particles' slide joints (``qpos`` = lattice position − model position;
MJX does not carry jointed children of a mocap body). Collisions: every particle–table (sphere–plane,
1 contact each), left pad–handle, right pad–handle (capsule–box).

Frames. The cloth frame has its origin at the handle corner particle, and the cloth spans ``[0, L]²``
along its +x and +y axes (L = ``CLOTH_SIDE``), so the fold diagonal from particle (0, 0) to particle
(grid − 1, grid − 1) points along ``φ = yaw + π/4`` (world).

Randomisation vector ``init [4]`` = (cloth centre x, cloth centre y, yaw offset δ, layout):
layout ∈ {0, 1} (equal odds), centre x ∈ [0.52, 0.58], y ∈ [0.02, 0.08], δ ∈ [−π/8, π/8] (the original's
yaw range). Layout 0 puts the handle at the cloth's near corner on the +y side (fold diagonal towards
+x, −y: ``φ = −π/4 + δ``), layout 1 at the near corner on the −y side (towards +x, +y: ``φ = π/4 + δ``):
the original's two layouts likewise put the handle at a near corner, on the +y or on the −y side, at yaws
0 and π/2 (±π/8). The positions are ours (the original's handle ranges would put parts of the cloth
outside camera 0): over the whole range every particle, on the table or 0.15 m above it, projects inside
the 480 × 480 image (tests/test_folding.py), and the far corner stays at x ≤ 0.79, within the arm's reach
with the tool pointing down.

Metrics (eq. 5; the original has no success test, SPEC.md §4, so all three are ours):
  * ``success``: the handle corner (particle (0, 0)) lies within ``fold_radius`` = 0.05 m (xy) of the
    opposite corner (particle (grid − 1, grid − 1), where it is now), it is set down (its centre below
    ``set_down_height`` = 0.04 m; at rest 0.008 m) and the xy convex hull of all particles covers at most
    ``area_ratio`` = 0.65 of the flat cloth's L² (a diagonal fold halves it: the expert's folds measure
    0.47–0.50). Release is not required: a corner still held at the table counts (the handle cannot
    be set down much lower than it is held, and the flow prior, not the success test, asks for the
    retreat), and (``require_pick``) the subgoal below held at some step of the episode up to this one
    (``state.info["subgoal_any"]``): a handle pushed along the table onto the corner does not count;
  * ``subgoal`` (handle grasped): the handle corner lifted ≥ ``lift_height`` = 0.02 m above its resting
    height while the tcp is within ``grasp_radius`` = 0.04 m of the handle centre; ``subgoal="grasp"``: both
    finger pads touch the handle box (contact distance < ``contact_distance``), on opposite sides of its centre
    (:func:`envs.arm_env.pads_opposed`), with the tcp within
    ``grasp_radius``, before any lift (as the mug tasks', :mod:`envs.mug` says why; with it ``require_pick``
    asks for a grasp at some step);
  * ``d_grip``: distance from the tcp to the handle centre (m).

Cost, and the default grid (ours). Measured on the shared 2-core CPU at 16 envs, Newton solver with 5
iterations as in every task (experiments/benchmark.py's two rollouts):

================  ===================  ==================  =====  ========  ===============
scene             physics steps/s      env.step steps/s    nv     contacts  constraint rows
================  ===================  ==================  =====  ========  ===============
PickNPlace        21 190               1 655               14     8         32
Folding 9 × 9     253                  21                  251    85        484
Folding 7 × 7     545                  53                  155    53        296
Folding 5 × 5     2 139                200                 83     29        156
================  ===================  ==================  =====  ========  ===============

At 9 × 9 a step costs 84 PickNPlace steps (1000 expert episodes: ≈ 80 min on this CPU): MJX's Newton
Hessian, the implicit integrator's factorisation and the tendon terms are dense in nv, so the cost grows
like nv² × rows, 4× less at 7 × 7. The default 7 × 7 (5.4 cm spacing) still folds like a cloth at 2.2× the
speed of 9 × 9; ``grid=9`` (and 5) stay selectable, and the expert folds all three (16 of 16 random resets
each). MJX computes the tendon-armature terms although the armature is zero; ``envs.physics.step`` skips
them, 1.28× (7 × 7) and 1.24× (9 × 9) faster physics on the CPU (the table above predates it). The solver
(``scene={"solver": ..., "iterations": ...}``; CPU, 16 expert episodes, ``experiments/folding_solver.py``):
CG at 5 iterations lets the links stretch and the grasp slip (0 of 16 folds; at 10, 9 of 16), but CG at 20
or 30 iterations folds 16 of 16 with Newton's link overstretch (0.05 mm mean) and the final cloth within
0.8 mm (mean) of Newton's, at 1.4–1.6× the expert's env steps/s (64 episodes: 64 of 64 each, 1.64×). So
Folding's default scene is CG at 20 iterations (``FoldingConfig.scene``; every other task keeps Newton at 5);
``scene={"solver": "newton", "iterations": 5}`` restores Newton. On the H100 (2048 expert envs) CG is 1.47×
Newton's env steps/s with the same folds (``experiments/folding_solver.py``, BENCHMARKS.md). Fewer Newton or line-search
iterations (3 / 4) do not speed the CPU up beyond its noise, and a 0.02 s timestep halves the physics but
the expert's grasp then never holds (BENCHMARKS.md, "Per-task physics cost"); under CG at 5 × 5 likewise (2026-12-23:
0.0125 s × 8 folds 25 of 32, 0.0167 s × 6 none: the contacts' time constant is kept ≥ 2 timesteps, so they
soften). ``envs.physics.step`` takes the cloth's site-only tendons' kinematics from static masks (2.1–2.3× less
time for that part, within the CPU's noise on the whole step). On one H100 at 4096 envs the
7 × 7 scene runs 9.0e3 env steps/s (Newton, before the tendon shortcut), 1/20 of PickNPlace. Opt-in,
``table_contact="limit"`` holds each particle on the table by a limit on its z slide (1 constraint row) instead of
its sphere–table contact (4 rows of a friction pyramid and a collision test): the expert still folds every
episode, at 1.37× (5 × 5), 1.67× (7 × 7) and 1.21× (9 × 9) its CPU env steps/s (2026-12-23, BENCHMARKS.md); no
table friction.

Measured (CPU): the scripted expert (envs/experts/folding.py) folds the default 7 × 7 cloth in 100.0 % of
1000 random resets (final step and any step), 0 NaN episodes, both with Newton (2026-12-13, 2468 s) and with
the CG default (2026-12-22, 926 s, 112 expert env steps/s: ``experiments/expert_success.py --task folding
--episodes 1000 --chunk 50``); with the floating gripper 125 of 125 (Newton) and 64 of 64 (CG). Random actions
(16 envs × 100 steps, Newton): no NaN.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.arm_env import PAD_GEOMS, ArmEnv, GraspTaskConfig, flow_gate_open, grasp_subgoal
from envs.flow_env import subgoal_reached
from envs.prior import PriorBank
from envs.scene import SceneConfig
from gfrl_jax import keypoints as gkp

VALID_GRIDS = (5, 7, 9)
TABLE_CONTACTS = ("contact", "limit")
SURFACES = ("particle", "blend")  # FoldingConfig.surface
HANDLE_POINT_Z = 0.010  # m above the particle's centre: keypoints higher than this are the handle's (surface="blend")
CLOTH_SIDE = 0.324  # m; the original's 9 × 9 at 4.05 cm
CLOTH_MASS = 0.1215  # kg; the original's 81 particles × 1.5 g
PARTICLE_RADIUS = 0.008  # m (the original's)
PARTICLE_DAMPING = 0.01  # N s / m on each slide joint (ours: calms the light particles)
DISC_SCALE = 0.72  # visual disc radius / spacing (> 1/√2: the discs cover the lattice cells)
DISC_HALF_THICKNESS = 0.002  # m; the discs' top is flush with the spheres' top
HANDLE_HALF = (0.015, 0.015, 0.0225)  # m; an upright box on the corner particle, z ∈ [0.01, 0.055]
# The particle bodies never rotate, so the handle keeps this world yaw: its faces face the two layouts'
# nominal fold diagonals (±π/4), which the expert closes the fingers along.
HANDLE_YAW = np.pi / 4
HANDLE_MASS = 0.1  # kg (the original's handle: 0.1 kg)
HANDLE_Z = 0.0325  # m: handle centre above the table when the cloth lies flat
DEFAULT_ORIGIN = (0.4, -0.16)  # m; the handle corner in the model (every reset moves it)
CENTRE_X = (0.52, 0.58)
CENTRE_Y = (0.02, 0.08)
YAW_RANGE = np.pi / 8
# World angle of the fold diagonal (handle -> opposite corner) at δ = 0, per layout.
LAYOUT_DIAGONAL = (-np.pi / 4, np.pi / 4)
HULL_DIRECTIONS = 512  # support directions of the convex-hull area (see hull_area)


@dataclasses.dataclass(frozen=True)
class FoldingConfig(GraspTaskConfig):
    """Folding settings: the grasping arm tasks' :class:`~envs.arm_env.GraspTaskConfig` (the arm's settings and the
    grasp subgoal on the handle: ``lift_height``, ``grasp_radius`` 0.04 here, ``subgoal``, ``contact_distance``)
    plus the cloth and the thresholds.

    Attributes:
      grid: particles per cloth side, one of ``VALID_GRIDS``; the side stays 0.324 m.
      fold_radius: handle corner – opposite corner xy distance for success (m; ours).
      set_down_height: the handle corner's centre must be below this for success (m; ours).
      area_ratio: convex-hull area of the folded cloth / L² for success (ours; a diagonal fold: 0.5).
      grasp_radius: tcp – handle-centre distance that counts as grasped (m; ours: 0.04).
      require_pick: success also needs the subgoal (handle grasped and lifted) to have held earlier in the
        episode, so that a handle dragged over the table by a push does not count (ours; as PickNPlace's).
      scene: the shared physics settings, with Folding's own solver: conjugate gradient, 20 iterations (the
        other tasks: Newton, 5). Measured on the CPU: the expert's folds, link overstretch and final cloth are
        Newton's at 1.6× its speed (module docstring, Cost); ``scene={"solver": "newton", "iterations": 5}``
        restores Newton.
      table_contact: how the particles rest on the table (ours). ``"contact"`` (default): a sphere–plane contact
        pair per particle, with friction (a pyramidal cone: 4 constraint rows each, every step). ``"limit"``: a
        lower limit on each particle's z slide at the table instead (1 row each, no collision test, no
        friction): a cheaper cloth; ``cloth_damping`` then stands in for the table's friction.
      cloth_damping: viscous damping of each particle's x and y slides (N s / m; ``PARTICLE_DAMPING``, 0.01,
        by default; the z slide keeps 0.01).
      surface: how a keypoint on the cloth moves (ours; :meth:`Folding.keypoints_world`). ``"particle"``
        (default): it rides the particle whose disc its camera ray hit, so all points of a particle share one
        track and the flow is piecewise constant over the lattice's cells. ``"blend"``: the cloth's surface is
        the bilinear patch of the particle lattice: a point moves with the bilinear blend of its cell's four
        corner particles, at its place on the flat cloth at reset (a point on a disc's rim past the lattice's
        edge with the nearest edge point), a continuous flow as a tracked real cloth gives. Points on the
        handle (more than ``HANDLE_POINT_Z`` above their particle's centre) ride the corner particle rigidly
        either way.
        Measured (RESULTS.md, issue 5): the best predictor blind to which particle a point is on lands
        10.0 px ADE from a held-out scene's "particle" flow and 4.7 px from its "blend" flow.
    """

    scene: SceneConfig = SceneConfig(solver="cg", iterations=20)
    grid: int = 7
    fold_radius: float = 0.05
    set_down_height: float = 0.04
    area_ratio: float = 0.65
    grasp_radius: float = 0.04
    require_pick: bool = True
    table_contact: str = "contact"
    cloth_damping: float = PARTICLE_DAMPING
    surface: str = "particle"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.table_contact not in TABLE_CONTACTS:
            raise ValueError(f"table_contact must be one of {TABLE_CONTACTS}, got {self.table_contact!r}")
        if self.surface not in SURFACES:
            raise ValueError(f"surface must be one of {SURFACES}, got {self.surface!r}")
        if not float(self.cloth_damping) >= 0:
            raise ValueError(f"cloth_damping must be >= 0, got {self.cloth_damping!r}")
        if self.flow_gate == "no_drag":
            raise ValueError('flow_gate must be "subgoal" or "lift" for folding ("no_drag" is the mug tasks\'), '
                             f"got {self.flow_gate!r}")
        if self.grasp_max_tilt_deg:
            raise ValueError("grasp_max_tilt_deg must be 0 for folding (the upright test is the mug tasks'), got "
                             f"{self.grasp_max_tilt_deg!r}")
        if self.grid not in VALID_GRIDS:
            raise ValueError(f"grid must be one of {VALID_GRIDS}, got {self.grid!r}")
        for name in ("fold_radius", "set_down_height"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < float(self.area_ratio) < 1.0:
            raise ValueError(f"area_ratio must be in (0, 1), got {self.area_ratio!r}")


def default_config() -> FoldingConfig:
    """The Folding defaults."""
    return FoldingConfig()


def hull_area(points: jax.Array, num_directions: int = HULL_DIRECTIONS) -> jax.Array:
    """Area of the convex hull of ``points [P, 2]`` (m²), fixed-shape and jittable.

    For ``num_directions`` unit directions u_k spread evenly over the circle, the support point
    ``argmax_i ⟨p_i, u_k⟩`` is a hull vertex and the sequence of support points walks the hull
    counter-clockwise (repeats add nothing); the shoelace formula over it gives the area. Exact
    when every hull vertex is the support point of some u_k, i.e. when each hull angle's exterior
    angle exceeds 2π / num_directions; otherwise a sliver is missed (an underestimate).
    """
    theta = jnp.arange(num_directions, dtype=points.dtype) * (2.0 * jnp.pi / num_directions)
    dirs = jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1)  # [K, 2]
    idx = jnp.argmax(points @ dirs.T, axis=0)  # [K]
    v = points[idx]  # [K, 2]
    w = jnp.roll(v, -1, axis=0)
    return 0.5 * jnp.sum(v[:, 0] * w[:, 1] - v[:, 1] * w[:, 0])


class Folding(ArmEnv):
    """Folding on the UR5e-like arm (see the module docstring); ``Folding(config, bank=None)``."""

    name = "folding"
    init_size = 4
    object_body = "cloth_0_0"

    def __init__(self, config: FoldingConfig | None = None, bank: PriorBank | None = None):
        config = config if config is not None else default_config()
        n = config.grid
        self._grid = n
        self._spacing = CLOTH_SIDE / (n - 1)
        cells = [(i, j) for i in range(n) for j in range(n)]
        self.object_geoms = (("handle",) + tuple(f"cloth_disc_{i}_{j}" for i, j in cells)
                             + tuple(f"cloth_ball_{i}_{j}" for i, j in cells))
        super().__init__(config, bank)
        model = self._mj_model
        self._particle_ids = np.array([model.body(f"cloth_{i}_{j}").id for i, j in cells], np.int32)
        table = np.full(model.nbody, -1, np.int32)
        table[self._particle_ids] = np.arange(len(cells), dtype=np.int32)
        self._particle_table = table  # body id -> particle index (row-major over (i, j)), -1: not a particle
        self._far_id = int(model.body(f"cloth_{n - 1}_{n - 1}").id)
        self._handle_geom = int(model.geom("handle").id)
        self._pad_pairs = tuple((int(model.geom(pad).id), self._handle_geom) for pad in PAD_GEOMS)
        ij = np.array(cells, np.float32) * self._spacing
        self._lattice_local = jnp.asarray(ij)  # [grid², 2] (i s, j s)
        default = np.concatenate([ij + np.asarray(DEFAULT_ORIGIN, np.float32),
                                  np.full((len(cells), 1), PARTICLE_RADIUS, np.float32)], axis=1)
        self._lattice_default = jnp.asarray(default)  # [grid², 3] body positions in the model
        joints = [model.body_jntadr[b] + a for b in self._particle_ids for a in range(3)]
        self._cloth_qadr = np.array([model.jnt_qposadr[jn] for jn in joints], np.int32)
        self._cloth_dadr = np.array([model.jnt_dofadr[jn] for jn in joints], np.int32)

    # ---- scene --------------------------------------------------------------------------------------
    def objects_xml(self) -> str:
        """The particle bodies (world children at the lattice's default placement), then the tendons.

        The tendons are a top-level MJCF section: the text closes ``<worldbody>``, adds ``<tendon>``
        and reopens ``<worldbody>`` (MuJoCo merges repeated sections).
        """
        n, s, r = self._grid, self._spacing, PARTICLE_RADIUS
        xy_damping = self.config.cloth_damping
        # "limit": the particle's centre stays ≥ r above the table (its z slide is 0 at rest on it)
        z_limit = ' limited="true" range="0 1"' if self.config.table_contact == "limit" else ""
        mass = CLOTH_MASS / (n * n)
        disc = DISC_SCALE * s
        hx, hy, hz = HANDLE_HALF
        bodies = []
        for i in range(n):
            for j in range(n):
                extra = ""
                body_mass = mass
                if i == 0 and j == 0:
                    body_mass = mass + HANDLE_MASS
                    extra = (f'\n      <geom name="handle" class="visual" type="box" size="{hx} {hy} {hz}" '
                             f'pos="0 0 {HANDLE_Z - r:.5f}" euler="0 0 {HANDLE_YAW:.6f}" rgba="0.15 0.3 0.75 1"/>')
                x, y = DEFAULT_ORIGIN[0] + i * s, DEFAULT_ORIGIN[1] + j * s
                bodies.append(f"""
    <body name="cloth_{i}_{j}" pos="{x:.5f} {y:.5f} {r}">
      <inertial pos="0 0 0" mass="{body_mass:.6f}" diaginertia="1e-7 1e-7 1e-7"/>
      <joint name="cloth_{i}_{j}_x" type="slide" axis="1 0 0" damping="{xy_damping}"/>
      <joint name="cloth_{i}_{j}_y" type="slide" axis="0 1 0" damping="{xy_damping}"/>
      <joint name="cloth_{i}_{j}_z" type="slide" axis="0 0 1" damping="{PARTICLE_DAMPING}"{z_limit}/>
      <geom name="cloth_ball_{i}_{j}" class="visual" type="sphere" size="{r}" rgba="0.85 0.8 0.7 1"/>
      <geom name="cloth_disc_{i}_{j}" class="visual" type="ellipsoid" size="{disc:.5f} {disc:.5f} {DISC_HALF_THICKNESS}"
            pos="0 0 {r - DISC_HALF_THICKNESS:.5f}" rgba="{_disc_rgba(i, j)}"/>
      <site name="cloth_site_{i}_{j}"/>{extra}
    </body>""")
        links = []
        for i in range(n):
            for j in range(n):
                for di, dj in ((1, 0), (0, 1)):
                    if i + di < n and j + dj < n:
                        links.append(f'    <spatial limited="true" range="0 {s:.6f}">'
                                     f'<site site="cloth_site_{i}_{j}"/><site site="cloth_site_{i + di}_{j + dj}"/>'
                                     "</spatial>")
        return "".join(bodies) + "\n  </worldbody>\n  <tendon>\n" + "\n".join(links) + "\n  </tendon>\n  <worldbody>"

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        n = self._grid
        balls = () if self.config.table_contact == "limit" else tuple(
            (f"cloth_ball_{i}_{j}", "table") for i in range(n) for j in range(n))
        return balls + (("pad_left", "handle"), ("pad_right", "handle"))

    # ---- randomisation -------------------------------------------------------------------------------
    def sample_init(self, key: jax.Array) -> jax.Array:
        """``[4]`` = (centre x, centre y, yaw offset, layout), see the module docstring."""
        k_x, k_y, k_yaw, k_layout = jax.random.split(key, 4)
        cx = jax.random.uniform(k_x, (), minval=CENTRE_X[0], maxval=CENTRE_X[1])
        cy = jax.random.uniform(k_y, (), minval=CENTRE_Y[0], maxval=CENTRE_Y[1])
        yaw = jax.random.uniform(k_yaw, (), minval=-YAW_RANGE, maxval=YAW_RANGE)
        layout = jax.random.bernoulli(k_layout).astype(jnp.float32)
        return jnp.stack([cx, cy, yaw, layout]).astype(jnp.float32)

    @staticmethod
    def diagonal_angle(init: jax.Array) -> jax.Array:
        """World angle φ (rad) of the fold diagonal (handle corner -> opposite corner) of ``init [4]``."""
        base = jnp.where(init[3] > 0.5, LAYOUT_DIAGONAL[1], LAYOUT_DIAGONAL[0])
        return base + init[2]

    def lattice(self, init: jax.Array) -> jax.Array:
        """``[grid², 3]`` flat-cloth particle centres (world, m) for ``init [4]``, row-major over (i, j).

        The cloth frame: origin at the handle corner, rotated by ``φ − π/4`` about z, so that particle
        (i, j) sits at ``origin + R (i s, j s)`` and the diagonal points along φ.
        """
        yaw = self.diagonal_angle(init) - 0.25 * jnp.pi
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        rot = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
        half = jnp.full((2,), 0.5 * CLOTH_SIDE, jnp.float32)
        origin = init[:2] - rot @ half
        xy = origin + self._lattice_local @ rot.T
        return jnp.concatenate([xy, jnp.full((xy.shape[0], 1), PARTICLE_RADIUS, xy.dtype)], axis=-1)

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        offset = (self.lattice(init) - self._lattice_default).reshape(-1)  # slide-joint displacements
        qpos = d.qpos.at[self._cloth_qadr].set(offset)
        qvel = d.qvel.at[self._cloth_dadr].set(0.0)
        return d.replace(qpos=qpos, qvel=qvel)

    # ---- keypoints ----------------------------------------------------------------------------------
    def keypoints_world(self, d: mjx.Data, kp: gkp.Keypoints, init: jax.Array) -> jax.Array:
        """``[N, 3]`` world positions (m) of the keypoints: rigid on their particles (``surface="particle"``), or
        on the cloth's bilinear surface (``"blend"``, :class:`FoldingConfig`).

        Blend: a point's offset from its particle (``kp.local``, world axes: the particles never rotate) turned
        into the cloth frame of ``init`` (yaw ``φ − π/4``) over the spacing gives its lattice place
        ``(a, b) = (i, j) + offset``, fixed for the episode, and ``p = Σ w_c x_c + (0, 0, local_z)`` over its
        cell's four corner particles ``x_c`` with the bilinear weights of its place in the cell. A point on an edge
        disc's rim, past the lattice, takes its nearest place on the lattice's edge and keeps its rest offset
        from it (world axes: it translates with the edge, as a rigid rim). On the flat cloth at reset the lattice
        is affine, so ``p`` is the rigid point exactly (tested).
        """
        rigid = gkp.keypoints_world(d, kp)
        if self.config.surface == "particle":
            return rigid
        n = self._grid
        index = jnp.asarray(self._particle_table)[kp.body]  # [N]
        yaw = self.diagonal_angle(init) - 0.25 * jnp.pi
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        x, y = kp.local[:, 0], kp.local[:, 1]
        off = jnp.stack([c * x + s * y, -s * x + c * y], axis=-1) / self._spacing  # [N, 2] cells
        ab = jnp.stack([index // n, index % n], axis=-1).astype(jnp.float32) + off
        ab_in = jnp.clip(ab, 0.0, n - 1.0)  # a rim point past the edge: its nearest place on the lattice
        ij0 = jnp.minimum(jnp.floor(ab_in), n - 2).astype(jnp.int32)  # [N, 2]
        f = ab_in - ij0
        fa, fb = f[:, 0:1], f[:, 1:2]
        p = self.particles(d)  # [grid², 3]
        base = ij0[:, 0] * n + ij0[:, 1]
        centre = ((1 - fa) * (1 - fb) * p[base] + fa * (1 - fb) * p[base + n]
                  + (1 - fa) * fb * p[base + 1] + fa * fb * p[base + n + 1])
        past = (ab - ab_in) * self._spacing  # [N, 2] cloth frame (m); the rim's offset, carried unturned
        rim = jnp.stack([c * past[:, 0] - s * past[:, 1], s * past[:, 0] + c * past[:, 1], kp.local[:, 2]], axis=-1)
        blended = centre + rim
        keep_rigid = (index < 0) | (kp.local[:, 2] > HANDLE_POINT_Z)
        return jnp.where(keep_rigid[:, None], rigid, blended)

    # ---- privileged state (metrics and the expert) ----------------------------------------------------
    @property
    def grid(self) -> int:
        return self._grid

    def particles(self, d: mjx.Data) -> jax.Array:
        """``[grid², 3]`` particle centres (world, m), row-major over (i, j)."""
        return d.xpos[self._particle_ids]

    def handle_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` centre of the handle box (the grasp point)."""
        return d.geom_xpos[self._handle_geom]

    def corner_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` centre of the handle corner particle (0, 0)."""
        return d.xpos[self._body_id]

    def target_pos(self, d: mjx.Data) -> jax.Array:
        """``[3]`` centre of the opposite corner particle (grid − 1, grid − 1), the fold target."""
        return d.xpos[self._far_id]

    def flow_gate(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``flow_gate="lift"``: 1 while the handled corner is ≥ ``lift_height`` above its rest (the lift of
        ``subgoal="lift"``), else 0."""
        return flow_gate_open(self._config, self.corner_pos(d)[2] - PARTICLE_RADIUS)  # type: ignore[arg-type]

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        cfg: FoldingConfig = self._config  # type: ignore[assignment]
        corner = self.corner_pos(d)
        near = jnp.linalg.norm(corner[:2] - self.target_pos(d)[:2]) < cfg.fold_radius
        down = corner[2] < cfg.set_down_height
        folded = hull_area(self.particles(d)[:, :2]) <= cfg.area_ratio * CLOTH_SIDE ** 2
        success = near & down & folded
        handle = self.handle_pos(d)
        d_grip = jnp.linalg.norm(d.site_xpos[self._tcp_id] - handle)
        subgoal = grasp_subgoal(cfg, d, self._pad_pairs, corner[2] - PARTICLE_RADIUS, d_grip, handle,
                                self.closing_axis(d))
        if cfg.require_pick:
            success = success & subgoal_reached(info, subgoal)
        return success.astype(jnp.float32), subgoal.astype(jnp.float32), d_grip


def _disc_rgba(i: int, j: int) -> str:
    """A two-tone check pattern (visual only: it makes the cloth's motion readable in renders)."""
    return "0.85 0.78 0.62 1" if (i + j) % 2 == 0 else "0.78 0.68 0.5 1"
