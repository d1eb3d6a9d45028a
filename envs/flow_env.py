"""The embodiment-independent base of every task: keypoint flow tracking and the δ-flow hybrid reward.

Both task suites share this pipeline; they differ only in the robot and how an action drives it:
:class:`envs.arm_env.ArmEnv` (the Im2Flow2Act suite: a UR5e-like arm with on-device IK, or the floating
gripper) and :class:`envs.metaworld.base.MetaWorldEnv` (the MetaWorld suite: a Sawyer-like hand on a mocap
weld). After the embodiment's control and physics (:meth:`FlowTaskEnv._actuate`), one agent step:

1. tracks the object keypoints chosen at reset (projection + occlusion rays,
   :func:`gfrl_jax.keypoints.track`) and adds tracking noise if configured;
2. computes the observed δ-flow of the two frames ``[uv⁰, uvᵗ]`` (eqs. 1–2) and compares it with the prior
   frame of step t (eq. 4): frame t, or with ``time_alignment="subgoal"`` the prior replayed from its anchor
   (the demo's first subgoal frame, else the prior's motion onset) at the agent's first subgoal step
   (:func:`gfrl_jax.flow.prior_frame`); a generated prior whose points are kept is taken over the same points as
   the observed δ-flow (:meth:`FlowTaskEnv._prior_at`);
3. computes the hybrid reward (eq. 5) from the task's ``success``, ``subgoal`` and ``d_grip``.

The flow part of every observation (``flow_obs_size = 9 + 5 k`` floats; k = ``lookahead_k``), after the
embodiment's own robot features:

====================  =====  ====================================================================
offset                size   content (normalisation)
====================  =====  ====================================================================
``0``                 2      observed keypoint centroid ``P̄ᵗ`` / image_size
``2``                 3      observed δ-flow ``T_Rᵗ``: translation / image_size, rotation / rot_obs_scale
``5``                 2k     prior centroids ``P̄_G^{a+1:a+k}`` / image_size (a: the prior frame of step t;
                             indices clamped)
``5 + 2k``            3k     prior δ-flows ``T_G^{a+1:a+k}`` (same scaling as ``T_R``), k rows of 3
``5 + 5k``            3      3-D centroid of the object's keypoints in the first frame (m, world)
``8 + 5k``            1      phase t / episode_length
====================  =====  ====================================================================

Done: ``done = 1`` at ``step == episode_length`` (``info["truncation"] = 1``) or when the physics produced a
non-finite ``qpos``/``qvel`` (``metrics["nan"] = 1``, truncation 0; the state is rolled back to the previous
step's data with non-finite entries zeroed, the reward is 0 and the observation finite). Success does not end
the episode. There is no auto-reset.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs.prior import PriorBank, zero_prior
from gfrl_jax import flow as gflow
from gfrl_jax import keypoints as gkp
from gfrl_jax import noise as gnoise
from gfrl_jax.flow import DeltaFlow

VALID_NUM_KEYPOINTS = (32, 64, 128)


def positive_fields(cfg: Any, names: tuple[str, ...], kind: str = "number") -> None:
    """Raise ValueError naming the field unless every ``cfg.<name>`` is a positive int (``kind="int"``) or a
    number > 0 (``kind="number"``)."""
    for name in names:
        v = getattr(cfg, name)
        if kind == "int":
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        elif not float(v) > 0:
            raise ValueError(f"{name} must be > 0, got {v!r}")


def nested_config(cfg: Any, name: str, cls: type) -> None:
    """Turn ``cfg.<name>``, given as a mapping (a JSON ``--env-overrides 'scene={"iterations": 3}'``), into a
    ``cls``: the task's own default of that field (``type(cfg)``'s, e.g. Folding's CG scene) with those fields
    replaced (lists become tuples); raise ValueError naming ``cls``'s fields for an unknown key, and for a value
    that is neither a ``cls`` nor a mapping."""
    v = getattr(cfg, name)
    if isinstance(v, cls):
        return
    fields = sorted(f.name for f in dataclasses.fields(cls))
    if not isinstance(v, dict):
        raise ValueError(f"{name} must be a {cls.__name__} or a mapping of its fields ({', '.join(fields)}), "
                         f"got {v!r}")
    unknown = sorted(set(v) - set(fields))
    if unknown:
        raise ValueError(f"unknown {name} field(s) {unknown}; valid: {', '.join(fields)}")
    values = {k: tuple(x) if isinstance(x, list) else x for k, x in v.items()}
    base = next(f.default for f in dataclasses.fields(type(cfg)) if f.name == name)
    base = base if isinstance(base, cls) else cls()
    object.__setattr__(cfg, name, dataclasses.replace(base, **values))


FLOW_OBJECTS = ("together", "each")
"""Valid :attr:`FlowTaskConfig.flow_objects`: one δ-flow of all keypoints (eq. 2), or one per object."""


@dataclasses.dataclass(frozen=True)
class FlowTaskConfig:
    """Settings of the keypoint flow and the reward, shared by every task of both suites.

    Attributes:
      episode_length: agent steps per episode (the prior has episode_length + 1 frames).
      num_keypoints: N, keypoints tracked on the object; one of 32, 64, 128 (the paper: 128).
      keypoint_grid: lattice size of the keypoint selection (the paper: 32 × 32).
      lookahead_k: k, prior frames t+1 … t+k in the observation (Sec. 3.3; unpublished, ours: 4).
      flow_scale: C of eq. 4 in px² (unpublished; ours: 2500 px², i.e. a δ-flow 50 px off scores 0).
      flow_scale_ref_px: 0 (default): C is ``flow_scale`` px² in every episode. > 0 (ours): C is scaled per
        episode by ``(M / flow_scale_ref_px)²``, M the prior's largest centroid translation from its first frame
        (px, at least 1; :func:`gfrl_jax.flow.motion_scale_factor`), so that one C is the same share of the
        task's image motion on any camera: with ``flow_scale=10000, flow_scale_ref_px=300`` PickNPlace's demos
        (~300 px of motion) keep C ≈ 10 000 and Assembly's (~84 px from a camera 1.9 m away) get C ≈ 800
        (`experiments/camera_sensitivity.py --episodes`, RESULTS.md). The rotation channel is scaled with the
        translation's (λ unchanged). The factor is ``metrics["flow/scale_factor"]``.
      rot_weight: λ on eq. 4's squared rotation error (ours; :func:`gfrl_jax.flow.flow_error2`): 1, the paper's
        plain norm; 1 / r² scores a turn by its keypoints' arc in px; 0 ignores rotation.
      alpha, beta, tau: eq. 5 weights (paper: 0.25, 0.75, 10).
      image_size: the camera image side in px (the paper: 480); keypoints live in these pixels.
      check_visibility: cast occlusion rays when tracking (an occluded keypoint is not visible).
      noise: tracking noise added to the observed keypoints (Table 4); off by default.
      rot_obs_scale: δ-flow rotation divisor in the observation (px²).
      success_any: the episode counts as a success if any step succeeds (MetaWorld's protocol); False: if
        its last step does (the Im2Flow2Act suite's). ``metrics["episode_success"]`` follows it.
      time_alignment: which prior frame eq. 4 and the look-ahead use at step t (unpublished, ours;
        :func:`gfrl_jax.flow.prior_frame`): ``"episode"``, frame t; ``"subgoal"``, the prior replayed from its
        anchor (the demo's first subgoal frame where the bank records it, else the prior's motion onset) at the
        agent's first subgoal step; ``"progress"``, from the same step a pointer into the prior that never goes
        back, never falls behind that replayed clock, and may run up to ``progress_window`` frames a step ahead,
        to the frame the observed δ-flow fits best (:func:`gfrl_jax.flow.progress_candidates`).
      onset_px: the motion-onset threshold of ``"subgoal"`` alignment, px (:func:`gfrl_jax.flow.motion_onset`).
      onset_channels: which of eq. 4's channels the onset reads, ``"translation"`` (default since 2026-12-24;
        a generated prior's rotation channel reads sampling noise over a still object) or ``"all"`` (before).
        Only priors without a recorded subgoal frame use it: the language-conditioned setting's.
      progress_window: the most prior frames ``"progress"`` alignment's pointer may run ahead in one agent step.
      gate_floor: the share of eq. 5's flow term kept where the task's flow gate is shut (ours; the grasping
        tasks' ``flow_gate="lift"`` / ``"no_drag"``, :class:`envs.arm_env.GraspTaskConfig`): 0 (default), the gate
        as set; 1, no gate. A soft gate: a drag earns ``gate_floor`` R_δ, a lift all of R_δ.
      subgoal_share: the share of eq. 5's β paid for holding the subgoal itself, whatever R_δ (ours;
        :func:`gfrl_jax.flow.held_flow_term`): 0 (default), the paper's eq. 5; the flow term is then
        β (share + (1 − share) R_δ).
      motion_threshold_px: the moving filter of a demo's flow (`gfrl_jax.keypoints.motion_filter`, applied by
        `gfrl build-demos`): a keypoint counts only if it moves at least this far from its first frame (px; the
        paper's 50 at 480 × 480, for Im2Flow2Act's camera). A task whose object moves less in its camera sets a
        lower one (CoffeePush), or no keypoint survives and eq. 4 pays R_δ = 1 whatever the agent does.
      flow_objects: how eq. 4 scores a flow whose keypoints lie on several objects (ours; one of
        :data:`FLOW_OBJECTS`): ``"together"`` (default, the paper's eq. 2), one δ-flow of all the keypoints;
        ``"each"``, a δ-flow per object (the bodies of :attr:`FlowTaskEnv.object_body_ids`,
        :func:`gfrl_jax.flow.object_delta_flow`) and eq. 4's squared error summed over them, so that an object
        with few keypoints is matched as closely as one with many. Needs a demo bank loaded with its per-object
        priors (``gfrl_jax.demos.load_bank(..., per_object=True)``); the time alignment and the observation keep
        the all-point δ-flow. Objects are bodies: Folding's cloth, a body per particle, would count each particle
        as an object (not meant for it).
    """

    episode_length: int = 100
    num_keypoints: int = 128
    keypoint_grid: int = 32
    lookahead_k: int = 4
    flow_scale: float = gflow.DEFAULT_FLOW_SCALE
    flow_scale_ref_px: float = 0.0
    rot_weight: float = 1.0
    alpha: float = 0.25
    beta: float = 0.75
    tau: float = 10.0
    image_size: int = 480
    check_visibility: bool = True
    noise: gnoise.TrackingNoise = gnoise.TrackingNoise()
    rot_obs_scale: float = 1000.0
    success_any: bool = False
    time_alignment: str = "episode"
    onset_px: float = 4.0
    onset_channels: str = "translation"
    progress_window: int = 4
    gate_floor: float = 0.0
    subgoal_share: float = 0.0
    motion_threshold_px: float = 50.0
    flow_objects: str = "together"

    def __post_init__(self) -> None:
        if self.flow_objects not in FLOW_OBJECTS:
            raise ValueError(f"flow_objects must be one of {', '.join(FLOW_OBJECTS)}, got {self.flow_objects!r}")
        if self.onset_channels not in gflow.ONSET_CHANNELS:
            raise ValueError(f"onset_channels must be one of {', '.join(gflow.ONSET_CHANNELS)}, "
                             f"got {self.onset_channels!r}")
        if self.time_alignment not in gflow.TIME_ALIGNMENTS:
            raise ValueError(f"time_alignment must be one of {', '.join(gflow.TIME_ALIGNMENTS)}, "
                             f"got {self.time_alignment!r}")
        positive_fields(self, ("episode_length", "keypoint_grid", "lookahead_k", "image_size", "progress_window"),
                        "int")
        if self.num_keypoints not in VALID_NUM_KEYPOINTS:
            raise ValueError(f"num_keypoints must be one of {VALID_NUM_KEYPOINTS}, got {self.num_keypoints!r}")
        positive_fields(self, ("flow_scale", "rot_obs_scale", "onset_px", "motion_threshold_px"))
        for name in ("alpha", "beta", "tau", "rot_weight", "flow_scale_ref_px"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("gate_floor", "subgoal_share"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not isinstance(self.noise, gnoise.TrackingNoise):
            raise ValueError(f"noise must be a gfrl_jax.noise.TrackingNoise, got {type(self.noise).__name__}")


def contact_distance(d: mjx.Data, pairs: Any) -> jax.Array:
    """Smallest MJX contact distance (m) over the contacts between any geom pair of ``pairs`` (``(a, b)`` geom
    ids, either order), 1.0 when none of them is in the contact list. Reads MJX's contact array (``d._impl``:
    ``Data.contact`` is deprecated in MJX 3.17)."""
    contact = d._impl.contact
    g0, g1 = contact.geom[:, 0], contact.geom[:, 1]
    mask = jnp.zeros(g0.shape, bool)
    for a, b in pairs:
        mask = mask | ((g0 == a) & (g1 == b)) | ((g0 == b) & (g1 == a))
    return jnp.min(jnp.where(mask, contact.dist, 1.0))


def pad_contact_distances(d: mjx.Data, pairs: Any) -> jax.Array:
    """``[P]`` :func:`contact_distance` of each ``(pad geom, object geom)`` pair of ``pairs`` on its own (the grasp
    tests: every pad on the object)."""
    return jnp.stack([contact_distance(d, [pair]) for pair in pairs])


def subgoal_reached(info: dict[str, Any], subgoal: jax.Array) -> jax.Array:
    """bool: the subgoal holds now or held at an earlier step of this episode (``info["subgoal_any"]``, latched by
    :meth:`FlowTaskEnv.step`): the "picked before placed" part of a success test (PickNPlace, Folding)."""
    return (info["subgoal_any"] > 0.5) | jnp.asarray(subgoal, bool)


def latch_update(info: dict[str, Any], now: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """``{name: max(info[name], now[name])}``: the episode's latches (:meth:`FlowTaskEnv.task_latches`) after a
    step whose conditions are ``now``."""
    return {k: jnp.maximum(info[k], v) for k, v in now.items()}


def sanitize(tree: Any) -> Any:
    """Zeroes every non-finite entry of the floating leaves of a pytree."""
    def fix(x):
        if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating):
            return jnp.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        return x
    return jax.tree_util.tree_map(fix, tree)


class FlowTaskEnv(Env):
    """Base class of every task (brax ``Env``, backend "mjx").

    A task provides (class attributes / methods): ``name``, ``init_size`` (P), ``object_body`` and
    ``object_geoms`` (the tracked object), :meth:`objects_xml`, :meth:`contact_pairs`, :meth:`sample_init`,
    :meth:`place` and :meth:`task_metrics`, and may override :meth:`flow_gate` (where eq. 5's flow term acts)
    and :meth:`task_latches` (conditions held for the rest of an episode once met). An embodiment provides
    :meth:`_build_model`, :meth:`_initial_data`, :meth:`_robot_info`, :meth:`_actuate`, :meth:`_robot_obs`,
    ``robot_obs_size`` and ``action_size``. The scene must have a camera ``camera_name`` and a site ``"tcp"`` (the grasp
    centre).

    Construction: ``Task(config, bank=None)``. With a :class:`~envs.prior.PriorBank`, ``reset`` draws a demo
    uniformly (its ``init`` and prior); without, it samples a random init and a zero prior.
    :meth:`with_bank` returns a copy with another bank (the compiled scene is shared).
    """

    name: str = "task"
    init_size: int = 0
    object_body: str = ""
    object_geoms: tuple[str, ...] = ()
    camera_name: str = "task"
    robot_obs_size: int = 0

    # ---- task hooks -------------------------------------------------------------------------------
    def objects_xml(self) -> str:
        """MJCF ``<body>`` elements of the task objects."""
        raise NotImplementedError

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        """Geom-name pairs allowed to collide."""
        raise NotImplementedError

    def sample_init(self, key: jax.Array) -> jax.Array:
        """A random randomisation vector ``[P]`` (float32)."""
        raise NotImplementedError

    def place(self, d: mjx.Data, init: jax.Array) -> mjx.Data:
        """Writes the objects' initial state for ``init [P]`` into ``d`` (qpos / qvel / mocap)."""
        raise NotImplementedError

    def task_metrics(self, d: mjx.Data, info: dict[str, Any]) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(success, subgoal, d_grip)`` float32 scalars of eq. 5 for the data ``d``."""
        raise NotImplementedError

    def task_latches(self, d: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        """Named float32 0/1 conditions of the data ``d`` that the episode latches (``info[name]``: the condition
        at the reset, then its maximum over the steps so far, this step's included, set before
        :meth:`task_metrics` reads it): none here; the mug tasks' ``"tipped"`` (:meth:`envs.mug.MugState.latches`).
        The keys must not depend on ``d`` (the episode's state keeps one structure)."""
        del d, info
        return {}

    def flow_gate(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """float32 scalar in {0, 1}: whether eq. 5's flow term may act in the data ``d`` (it acts where this and
        the subgoal hold, before success). 1 here (the paper's eq. 5); the grasping arm tasks gate it with
        ``flow_gate="lift"`` or ``"no_drag"`` (:class:`envs.arm_env.GraspTaskConfig`)."""
        del d, info
        return jnp.ones((), jnp.float32)

    # ---- embodiment hooks ---------------------------------------------------------------------------
    def _build_model(self) -> mujoco.MjModel:
        """The compiled scene: robot + the task's objects and contact pairs."""
        raise NotImplementedError

    def _initial_data(self, model: mujoco.MjModel) -> mujoco.MjData:
        """Host-side data of the robot's home pose, forward kinematics done (objects at their model pose)."""
        raise NotImplementedError

    def _robot_info(self, d: mjx.Data, info: dict[str, Any]) -> dict[str, Any]:
        """Entries of ``state.info`` the embodiment carries, at reset (after :meth:`place` and forward; ``info``
        holds the task's entries)."""
        raise NotImplementedError

    def _actuate(self, d: mjx.Data, info: dict[str, Any], action: jax.Array) -> tuple[mjx.Data, dict[str, Any]]:
        """Control and physics of one agent step for ``action`` (clipped to [−1, 1]); returns the data after
        the physics and the updated robot entries of ``info``."""
        raise NotImplementedError

    def _robot_obs(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[robot_obs_size]`` robot features that open the observation."""
        raise NotImplementedError

    # ---- construction -----------------------------------------------------------------------------
    def __init__(self, config: FlowTaskConfig, bank: PriorBank | None = None):
        self._config = config
        model = self._build_model()
        self._mj_model = model
        self._mjx_model = mjx.put_model(model)
        self._camera_id = int(model.camera(self.camera_name).id)
        self._tcp_id = int(model.site("tcp").id)
        self._body_id = int(model.body(self.object_body).id)
        self._geom_ids = tuple(int(model.geom(g).id) for g in self.object_geoms)
        # the bodies of the object's geoms, in the order of first appearance over `object_geoms`: the same
        # objects in every embodiment's scene, so a demo's keypoints (stored as indices into this list) carry over
        self._object_bodies = tuple(dict.fromkeys(int(model.geom_bodyid[g]) for g in self._geom_ids))
        self._object_body_table = np.zeros(model.nbody, np.int32)  # body id -> index into _object_bodies
        self._object_body_table[list(self._object_bodies)] = np.arange(len(self._object_bodies))
        self._data0 = mjx.put_data(model, self._initial_data(model))
        self._bank: PriorBank | None = None
        self._generator: Any = None
        self._set_bank(bank)

    def _set_bank(self, bank: PriorBank | None) -> None:
        if bank is not None:
            t = self._config.episode_length + 1
            if bank.has_keypoints:
                n, n_bank = self._config.num_keypoints, bank.kp_local.shape[1]
                if n_bank != n:  # its prior is the δ-flow of all its points: eq. 4 would compare two sets
                    raise ValueError(f"the bank's demos have {n_bank} keypoints (its prior is their δ-flow); the env "
                                     f"tracks num_keypoints = {n}: load it with gfrl_jax.demos.load_bank(path, "
                                     f"split, num_keypoints={n})")
                top = int(np.max(np.asarray(bank.kp_body))) if bank.size else 0
                if top >= len(self._object_bodies):
                    raise ValueError(f"bank.kp_body indexes object body {top}; {type(self).__name__} has "
                                     f"{len(self._object_bodies)} object bodies (a dataset of another task?)")
            if bank.init.ndim != 2 or bank.init.shape[1] != self.init_size:
                raise ValueError(f"bank.init must be [D, {self.init_size}], got {tuple(bank.init.shape)}")
            if bank.horizon != t or bank.prior.centroid.shape != (bank.size, t, 2):
                raise ValueError(f"bank.prior must have T = episode_length + 1 = {t} frames, "
                                 f"got centroid {tuple(bank.prior.centroid.shape)}")
            if self._config.flow_objects == "each":
                if bank.object_prior is None:
                    raise ValueError('flow_objects="each" scores each object\'s δ-flow against the demo\'s: load the '
                                     "bank with gfrl_jax.demos.load_bank(path, split, num_keypoints, per_object=True)")
                if bank.num_objects > len(self._object_bodies):
                    raise ValueError(f"the bank's per-object prior has {bank.num_objects} objects; "
                                     f"{type(self).__name__} has {len(self._object_bodies)} object bodies")
        self._bank = bank

    def with_bank(self, bank: PriorBank | None) -> FlowTaskEnv:
        """A shallow copy of this env that draws from ``bank`` at reset (None: random inits)."""
        env = object.__new__(type(self))
        env.__dict__.update(self.__dict__)
        env._set_bank(bank)
        return env

    def with_generator(self, generator: Any) -> FlowTaskEnv:
        """A shallow copy of this env in the language-conditioned setting: ``reset`` draws a random init and
        ``generator.points(env, d, kp_uv0 [N, 2], key) -> [T + 1, N, 2]`` (a
        :class:`gfrl_jax.generator.prior.PriorGenerator`) generates the keypoints' flow from the first frame; its
        δ-flow is the prior, taken each step over the observed points when ``generator.observed_mask``
        (:meth:`_prior_at`); no bank."""
        if self._config.flow_objects == "each":
            raise ValueError('flow_objects="each" needs a demo bank\'s per-object prior; a generated prior is one '
                             'δ-flow of all the keypoints: use flow_objects="together" with a generator')
        env = object.__new__(type(self))
        env.__dict__.update(self.__dict__)
        env._set_bank(None)
        env._generator = generator
        return env

    @property
    def generator(self) -> Any:
        return self._generator

    # ---- properties -------------------------------------------------------------------------------
    @property
    def object_body_ids(self) -> tuple[int, ...]:
        """Body ids of the object's geoms, in order of first appearance over ``object_geoms``; a demo dataset
        stores its keypoints' bodies as indices into this tuple (:func:`object_body_index`)."""
        return self._object_bodies

    def object_body_index(self, body: jax.Array) -> jax.Array:
        """``[...]`` int32 index into :attr:`object_body_ids` of body ids ``body [...]`` (0 for a body that is
        not the object's, as :func:`gfrl_jax.keypoints.select_keypoints`' fallback is the first geom's body)."""
        return jnp.asarray(self._object_body_table)[jnp.asarray(body)]

    @property
    def config(self) -> FlowTaskConfig:
        return self._config

    @property
    def bank(self) -> PriorBank | None:
        return self._bank

    @property
    def episode_length(self) -> int:
        return self._config.episode_length

    @property
    def flow_obs_size(self) -> int:
        return 9 + 5 * self._config.lookahead_k

    @property
    def observation_size(self) -> int:
        return self.robot_obs_size + self.flow_obs_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    @property
    def camera_id(self) -> int:
        return self._camera_id

    @property
    def tcp_id(self) -> int:
        """Site id of the tcp (grasp centre)."""
        return self._tcp_id

    def closing_axis(self, d: mjx.Data) -> jax.Array:
        """``[3]`` the gripper's closing axis in the world: the tcp site's y axis, from the right pad towards the
        left one (the grasp tests' :func:`envs.arm_env.pads_opposed`)."""
        return d.site_xmat[self._tcp_id].reshape(3, 3)[:, 1]

    @property
    def object_body_id(self) -> int:
        return self._body_id

    # ---- keypoints and flow -----------------------------------------------------------------------
    def keypoints_world(self, d: mjx.Data, kp: gkp.Keypoints, init: jax.Array) -> jax.Array:
        """``[N, 3]`` world positions (m) of the keypoints ``kp`` in ``d``, for the episode of ``init [P]``: each
        rides its body rigidly (:func:`gfrl_jax.keypoints.keypoints_world`); a deformable object's env may blend
        several bodies (:meth:`envs.folding.Folding.keypoints_world`)."""
        del init
        return gkp.keypoints_world(d, kp)

    def _track(self, d: mjx.Data, kp: gkp.Keypoints, init: jax.Array) -> jax.Array:
        s = self._config.image_size
        return gkp.track(self._mjx_model, d, self._camera_id, self._geom_ids, kp, s, s,
                         self._config.check_visibility, world=self.keypoints_world(d, kp, init))

    def keypoints(self, state: State) -> jax.Array:
        """``[N, 3]`` (u, v, visible) of the object keypoints in the current state, noise-free."""
        return self._track(state.pipeline_state, state.info["kp"], state.info["init"])

    def _observe(self, d: mjx.Data, info: dict[str, Any], t: jax.Array, key: jax.Array,
                 noise_state: gnoise.NoiseState) -> tuple[jax.Array, jax.Array, gnoise.NoiseState]:
        """Tracked (and noised) ``uv [N, 2]``, ``visible [N]`` at step t and the next noise state."""
        obs_kp = self._track(d, info["kp"], info["init"])
        uv, vis = obs_kp[:, :2], obs_kp[:, 2] > 0.5
        cfg = self._config
        if cfg.noise.enabled:
            noise_state, offset = gnoise.noise_step(noise_state, key, t, cfg.episode_length, cfg.noise)
            uv = uv + offset
        return uv, vis, noise_state

    def _observed_flow(self, uv0: jax.Array, vis0: jax.Array, uv: jax.Array, vis: jax.Array) -> DeltaFlow:
        """δ-flow (eqs. 1–2) of the two frames ``[uv⁰, uvᵗ]``; fields of frame t (``centroid [2]`` …)."""
        f = gflow.delta_flow(jnp.stack([uv0, uv]), jnp.stack([vis0, vis]))
        return jax.tree_util.tree_map(lambda x: x[1], f)

    @staticmethod
    def _prior_at(info: dict[str, Any], frames: jax.Array, vis: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The prior's centroids ``[M, 2]`` and δ-flow vectors ``[M, 3]`` at the frames ``frames [M]`` (int).

        A bank's (or an all-point generated) prior is read as stored. With the generated points kept
        (``info["prior_uv"] [T + 1, N, 2]``, :class:`gfrl_jax.generator.prior.PriorGenerator`'s
        ``observed_mask``) each frame's δ-flow (eqs. 1–2) is taken over the points the observed δ-flow of this step
        uses: visible in the first frame (``info["kp_vis0"]``) and now (``vis [N]``)."""
        if "prior_uv" not in info:
            prior: DeltaFlow = info["prior"]
            return prior.centroid[frames], prior.vector()[frames]
        uv = info["prior_uv"]
        m, n = frames.shape[0], uv.shape[1]
        points = jnp.stack([jnp.broadcast_to(uv[0], (m, n, 2)), uv[frames]], axis=1)  # [M, 2, N, 2]
        mask = jnp.broadcast_to(jnp.stack([info["kp_vis0"], vis]), (m, 2, n))
        f = gflow.delta_flow(points, mask)
        return f.centroid[:, 1], f.vector()[:, 1]

    def _flow_obs(self, info: dict[str, Any], observed: DeltaFlow, vis: jax.Array, t: jax.Array) -> jax.Array:
        """``[flow_obs_size]`` flow features (module docstring); ``vis [N]``: this step's keypoint visibility."""
        cfg = self._config
        s = float(cfg.image_size)
        horizon = info["prior"].rotation.shape[-1]
        idx = jnp.minimum(self._prior_frame(info, t, info["subgoal_t"]) + 1 + jnp.arange(cfg.lookahead_k),
                          horizon - 1)
        centroid, vec = self._prior_at(info, idx, vis)
        ahead_c = centroid / s  # [k, 2]
        ahead_f = jnp.concatenate([vec[:, :2] / s, vec[:, 2:] / cfg.rot_obs_scale], axis=-1)  # [k, 3]
        parts = [
            observed.centroid / s,
            observed.translation / s,
            observed.rotation[None] / cfg.rot_obs_scale,
            ahead_c.reshape(-1),
            ahead_f.reshape(-1),
            info["centroid3d0"],
            (t / cfg.episode_length)[None],
        ]
        return jnp.concatenate([jnp.asarray(p, jnp.float32).reshape(-1) for p in parts])

    def _obs(self, d: mjx.Data, info: dict[str, Any], observed: DeltaFlow, vis: jax.Array, t: jax.Array
             ) -> jax.Array:
        """``[observation_size]``: the robot features, then the flow features; non-finite entries zeroed."""
        obs = jnp.concatenate([jnp.asarray(self._robot_obs(d, info), jnp.float32).reshape(-1),
                               self._flow_obs(info, observed, vis, t)])
        return jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)

    def _prior_frame(self, info: dict[str, Any], t: jax.Array, subgoal_t: jax.Array) -> jax.Array:
        """The prior frame of step t under the config's time alignment (:func:`gfrl_jax.flow.prior_frame`;
        ``"progress"``: the frame its pointer chose at step t, ``info["prior_t"]``)."""
        if self._config.time_alignment == "progress":
            return info["prior_t"]
        horizon = info["prior"].rotation.shape[-1]
        return gflow.prior_frame(t, subgoal_t, info["prior_anchor"], horizon, self._config.time_alignment)

    @staticmethod
    def _first_subgoal(info: dict[str, Any], subgoal: jax.Array, t: jax.Array) -> jax.Array:
        """``info["subgoal_t"]`` after step t: the first step at which the subgoal held, −1 while it has not."""
        held = jnp.asarray(subgoal) != 0
        return jnp.where(info["subgoal_t"] >= 0, info["subgoal_t"], jnp.where(held, t, -1)).astype(jnp.int32)

    def _reward(self, d: mjx.Data, info: dict[str, Any], observed: DeltaFlow, vis: jax.Array, t: jax.Array,
                uv: jax.Array | None = None) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Eq. 4 against the prior frame of step t (the config's time alignment; :meth:`_prior_at` with this
        step's visibility ``vis [N]``), then eq. 5; returns ``(reward, metrics)``. With ``flow_objects="each"``
        eq. 4's squared error is summed over the objects' own δ-flows (:func:`gfrl_jax.flow.object_flow_error2`),
        each against the demo's at the same frame, from this step's tracked ``uv [N, 2]`` (required there)."""
        cfg = self._config
        success, subgoal, d_grip = self.task_metrics(d, info)
        subgoal_t = self._first_subgoal(info, subgoal, t)
        observed_vec = jnp.concatenate([observed.translation, observed.rotation[None]])
        if cfg.time_alignment == "progress":  # the best-fitting of the pointer's next frames
            horizon = info["prior"].rotation.shape[-1]
            cands = gflow.progress_candidates(t, subgoal_t, info["prior_anchor"], info["prior_t"], horizon,
                                              cfg.progress_window)
            vecs = self._prior_at(info, cands, vis)[1]  # [W + 1, 3]
            pick = jnp.argmin(gflow.flow_error2(observed_vec, vecs, cfg.rot_weight))
            frame, generated = cands[pick], vecs[pick]
        else:
            frame = self._prior_frame(info, t, subgoal_t)
            generated = self._prior_at(info, jnp.reshape(frame, (1,)), vis)[1][0]
        gate = self.flow_gate(d, info)  # 1 unless the task gates the flow term (flow_gate="lift" / "no_drag")
        # eq. 4 needs an observed point: where no keypoint is visible both in the first frame and now, the
        # observed δ-flow is 0 by convention (gflow.delta_flow), and so is a generated prior's over the same (empty)
        # set of points; that step earns R_δ = 0, else an agent that hides the object behind the arm is paid in
        # full (measured: language-conditioned Pivoting, RESULTS.md, issue 5)
        unseen = ~jnp.any(jnp.logical_and(jnp.asarray(info["kp_vis0"]) > 0, jnp.asarray(vis) > 0))
        if cfg.flow_objects == "each":
            if uv is None:
                raise ValueError('_reward: flow_objects="each" needs the tracked uv of the step')
            obj_prior: DeltaFlow = info["object_prior"]
            groups = self.object_body_index(info["kp"].body)  # [N] each keypoint's object
            obj = gflow.object_delta_flow(jnp.stack([info["kp_uv0"], uv]), jnp.stack([info["kp_vis0"], vis]),
                                          groups, obj_prior.rotation.shape[0])
            err2_tr, err2_rot = gflow.object_flow_error2(obj.vector()[:, 1], obj_prior.vector()[:, frame])  # [G, 3]
        else:
            diff = observed_vec - generated  # T_R − T_G of eq. 4 at the scored frame, (Δδ_tr px, Δδ_rot px²)
            err2_tr, err2_rot = jnp.sum(diff[:2] ** 2), jnp.square(diff[2])  # its two channels, unweighted
        scale_factor = gflow.motion_scale_factor(info["prior"].translation, cfg.flow_scale_ref_px)
        r_delta = jnp.where(unseen, 0.0, gflow.soft_gate(gate, cfg.gate_floor) * gflow.reward_from_error2(
            err2_tr + cfg.rot_weight * err2_rot, cfg.flow_scale * scale_factor))
        terms = gflow.reward_terms(d_grip, subgoal, success, gflow.held_flow_term(r_delta, cfg.subgoal_share),
                                   cfg.alpha, cfg.beta, cfg.tau)
        # where along the prior the object is while eq. 5's flow term acts (the time-alignment diagnostic; against
        # the all-point prior, also where a generated prior is scored on the observed points)
        carry = ((jnp.asarray(subgoal) != 0) & (jnp.asarray(success) == 0) & (gate > 0.5)).astype(jnp.float32)
        err_aligned, err_best, offset = gflow.frame_match(observed_vec, info["prior"].vector(), frame)
        metrics = {
            "success": jnp.asarray(success, jnp.float32),
            "subgoal": jnp.asarray(subgoal, jnp.float32),
            "d_grip": jnp.asarray(d_grip, jnp.float32),
            "reward/delta": jnp.asarray(r_delta, jnp.float32),  # eq. 4's R_δ × the (soft) flow gate (no share)
            "flow_gate": jnp.asarray(gate, jnp.float32),
            "flow/unseen": unseen.astype(jnp.float32),  # 1 where no tracked keypoint is visible (R_δ = 0 there)
            # ‖T_R − T_G‖² of eq. 4 before scaling (λ-weighted, gflow.flow_error2), and its two channels unweighted:
            # flow_err2 = flow_err2_tr + λ flow_err2_rot, so a trainer can recompute R_δ for a traced (swept) C and λ
            "flow_err2": (err2_tr + cfg.rot_weight * err2_rot).astype(jnp.float32),
            "flow_err2_tr": err2_tr.astype(jnp.float32),
            "flow_err2_rot": err2_rot.astype(jnp.float32),
            # C's factor of this episode (config.flow_scale_ref_px; 1 when off): the trainer's C is its member's × it
            "flow/scale_factor": jnp.asarray(scale_factor, jnp.float32),
            # × carry, so that a mean over steps divided by the mean of flow/carry is the mean over carry steps
            # (the trainer logs that ratio): eq. 4's error at the aligned frame, at the best frame, and the offset
            "flow/carry": carry,
            "flow/frame": jnp.asarray(frame, jnp.float32),  # the prior frame eq. 4 used (the step's info["prior_t"])
            "flow/carry_err_aligned": jnp.asarray(err_aligned * carry, jnp.float32),
            "flow/carry_err_best": jnp.asarray(err_best * carry, jnp.float32),
            "flow/carry_offset": jnp.asarray(offset * carry, jnp.float32),
            # eq. 4's error against the frame it scored, split by channel: the centroid translation ‖Δδ_tr‖ (px)
            # and the rotation |Δδ_rot| (px², eq. 2's unnormalised cross product), and R_δ itself
            "flow/carry_err_tr": jnp.asarray(jnp.sqrt(err2_tr) * carry, jnp.float32),
            "flow/carry_err_rot": jnp.asarray(jnp.sqrt(err2_rot) * carry, jnp.float32),
            "flow/carry_r_delta": jnp.asarray(r_delta * carry, jnp.float32),
            **{k: jnp.asarray(v, jnp.float32) for k, v in terms.items()},
        }
        return metrics["reward/total"], metrics

    # ---- brax Env -----------------------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        """A new episode: with a bank a uniformly drawn demo (its init and prior), else a random init."""
        k_pick, k_init, k_rest = jax.random.split(rng, 3)
        if self._generator is not None:
            return self.reset_to(k_rest, self.sample_init(k_init), None)
        if self._bank is not None:
            return self.reset_demo(k_rest, jax.random.randint(k_pick, (), 0, self._bank.size, dtype=jnp.int32))
        prior = zero_prior(self._config.episode_length + 1)
        return self.reset_to(k_rest, self.sample_init(k_init), prior)

    def reset_demo(self, rng: jax.Array, index: jax.Array | int) -> State:
        """The episode of the bank's demo ``index`` (int32, may be traced): its init and prior, its own keypoints
        where the bank holds them, its per-object prior under ``flow_objects="each"``."""
        if self._bank is None:
            raise ValueError("reset_demo: this env has no demo bank (env.with_bank)")
        index = jnp.asarray(index, jnp.int32)
        init, prior, prior_subgoal_t = self._bank.take(index)
        kp = None
        if self._bank.has_keypoints:  # the demo's own points (static branch: the bank's fields)
            n = self._config.num_keypoints
            local, body_index, valid = self._bank.take_keypoints(index)
            kp = gkp.Keypoints(local=local[:n], valid=valid[:n],
                               body=jnp.asarray(self._object_bodies, jnp.int32)[body_index[:n]])
        obj = self._bank.take_object_prior(index) if self._config.flow_objects == "each" else None
        return self.reset_to(rng, init, prior, index, prior_subgoal_t, keypoints=kp, object_prior=obj)

    def reset_to(self, rng: jax.Array, init: jax.Array, prior: DeltaFlow | None,
                 demo_index: jax.Array | int = -1, prior_subgoal_t: jax.Array | int = -1,
                 keypoints: gkp.Keypoints | None = None, object_prior: DeltaFlow | None = None) -> State:
        """An episode from an explicit ``init [P]`` and ``prior`` (a :class:`DeltaFlow` of T = L + 1 frames;
        None with a generator attached: the generated prior of this first frame, :meth:`with_generator`).
        ``keypoints``: the points to track (``[N]`` fields, the demo's own; :meth:`reset` passes a bank's),
        else N are sampled on the object's visible surface (:func:`gfrl_jax.keypoints.select_keypoints`).
        ``object_prior``: with ``flow_objects="each"``, the demo's per-object prior (fields ``[G, T, …]``,
        :meth:`envs.prior.PriorBank.take_object_prior`), in ``info["object_prior"]``; None there only for an env
        without a bank (random inits, zero priors).

        ``state.info``: ``step`` (int32), ``init [P]``, ``prior``, ``kp`` (:class:`Keypoints`),
        ``kp_uv0 [N, 2]``, ``kp_vis0 [N]`` (first-frame tracked keypoints, noised if configured),
        ``centroid3d0 [3]``, ``noise`` (the tracking-noise state), ``rng``, ``demo_index`` (int32, −1 without
        a demo), ``truncation`` (float32), ``success_any`` and ``subgoal_any`` (float32, success / subgoal latched
        over the steps so far; a task's :meth:`task_metrics` reads the previous step's latch, e.g. PickNPlace's
        "picked before placed" test), ``subgoal_t`` (int32, the first step at which the subgoal held, −1 while
        it has not), ``prior_anchor`` (int32, the prior frame paired with it under ``"subgoal"`` time alignment:
        ``prior_subgoal_t`` when given (≥ 0), else the prior's :func:`gfrl_jax.flow.motion_onset`),
        ``prior_t`` (int32, the prior frame eq. 4 used at this step; the pointer of ``"progress"`` alignment),
        ``prior_uv [T, N, 2]`` (only with a generator whose ``observed_mask`` is on: the generated points, scored
        on each step's observed mask, :meth:`_prior_at`), the embodiment's entries (:meth:`_robot_info`) and the
        task's latches (:meth:`task_latches`; float32).

        ``state.metrics``: ``success``, ``subgoal``, ``d_grip`` (eq. 5's signals of this step), ``success_any``
        (latched), ``episode_success`` (the config's protocol: ``success_any`` or ``success``), ``nan``,
        ``flow_err2`` (= ``flow_err2_tr`` + λ ``flow_err2_rot``), ``reward/*`` (the terms of eq. 5), ``flow/frame``
        (the prior frame used) and ``flow/carry*`` (the time-alignment diagnostic: :meth:`_reward`,
        :func:`gfrl_jax.flow.frame_match`).
        """
        cfg = self._config
        t_frames = cfg.episode_length + 1
        generate = prior is None
        if generate:
            if self._generator is None:
                raise ValueError("reset_to: prior is None but no generator is attached (env.with_generator)")
            prior = zero_prior(t_frames)  # replaced below, once the first frame's keypoints are tracked
        if prior.rotation.shape != (t_frames,):
            raise ValueError(f"prior must have T = episode_length + 1 = {t_frames} frames, "
                             f"got rotation {tuple(prior.rotation.shape)}")
        if cfg.flow_objects == "each" and object_prior is None:
            if self._bank is not None:
                raise ValueError('reset_to: flow_objects="each" needs the demo\'s object_prior '
                                 "(PriorBank.take_object_prior)")
            object_prior = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (len(self._object_bodies),) + x.shape),
                                                  zero_prior(t_frames))
        k_kp, k_noise0, k_noise, k_next = jax.random.split(rng, 4)
        init = jnp.asarray(init, jnp.float32)
        d = self.place(self._data0, init)
        # Position stage only (kinematics, collision, constraint rows): reset reads poses and contacts, never
        # accelerations, and `mjx.step` recomputes the whole forward pass from qpos/qvel; skipping the velocity,
        # actuation and solver stages leaves the rollouts unchanged and cuts the reset's program by ~18 %
        # (`experiments/program_size.py`: 16,855 → 13,878 StableHLO ops for PickNPlace), in the chunk and the
        # evaluation alike.
        d = mjx.fwd_position(self._mjx_model, d)
        if keypoints is None:
            kp = gkp.select_keypoints(self._mjx_model, d, self._camera_id, self._geom_ids, k_kp,
                                      cfg.num_keypoints, cfg.keypoint_grid, cfg.image_size, cfg.image_size)
        else:
            kp = jax.tree_util.tree_map(jnp.asarray, keypoints)
        world = self.keypoints_world(d, kp, init)
        w = kp.valid.astype(jnp.float32)
        centroid3d0 = jnp.sum(world * w[:, None], axis=0) / jnp.maximum(jnp.sum(w), 1.0)
        info: dict[str, Any] = {
            "step": jnp.zeros((), jnp.int32),
            "init": init,
            "prior": jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), prior),
            "kp": kp,
            "centroid3d0": centroid3d0,
            "demo_index": jnp.asarray(demo_index, jnp.int32),
            "truncation": jnp.zeros((), jnp.float32),
            "subgoal_any": jnp.zeros((), jnp.float32),
            "subgoal_t": jnp.asarray(-1, jnp.int32),
            "prior_t": jnp.zeros((), jnp.int32),
        }
        if cfg.flow_objects == "each":
            info["object_prior"] = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), object_prior)
        info.update(self._robot_info(d, info))
        info.update(self.task_latches(d, info))
        noise_state = gnoise.noise_init(k_noise0, cfg.num_keypoints, cfg.noise)
        t = jnp.zeros((), jnp.int32)
        uv0, vis0, noise_state = self._observe(d, info, t, k_noise, noise_state)
        info.update(kp_uv0=uv0, kp_vis0=vis0, noise=noise_state, rng=k_next)
        if generate:  # language-conditioned: the prior generated from this first frame
            uv_gen = jnp.asarray(self._generator.points(self, d, uv0, jax.random.fold_in(rng, 7)), jnp.float32)
            info["prior"] = gflow.delta_flow(uv_gen)
            if self._generator.observed_mask:
                info["prior_uv"] = uv_gen
        # the prior frame paired with the agent's first subgoal step ("subgoal" time alignment): the demo's own
        # first subgoal frame where the bank records it, else the prior's motion onset
        onset = gflow.motion_onset(info["prior"].vector(), cfg.onset_px, cfg.onset_channels)
        prior_subgoal_t = jnp.asarray(prior_subgoal_t, jnp.int32)
        info["prior_anchor"] = jnp.where(prior_subgoal_t >= 0, prior_subgoal_t, onset)
        observed = self._observed_flow(uv0, vis0, uv0, vis0)
        _, metrics = self._reward(d, info, observed, vis0, t, uv=uv0)
        info["prior_t"] = metrics["flow/frame"].astype(jnp.int32)
        metrics["nan"] = jnp.zeros((), jnp.float32)
        info["success_any"] = metrics["success"]
        info["subgoal_any"] = metrics["subgoal"]
        info["subgoal_t"] = self._first_subgoal(info, metrics["subgoal"], t)
        metrics["success_any"] = metrics["episode_success"] = metrics["success"]
        obs = self._obs(d, info, observed, vis0, t)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=d, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One agent step (module docstring); pure, jittable, vmappable."""
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        d, robot = self._actuate(state.pipeline_state, dict(state.info), a)
        return self.advance(state, d, robot)

    def advance(self, state: State, d: mjx.Data, robot: dict[str, Any] | None = None) -> State:
        """The rest of :meth:`step` once the physics has given the next data ``d``: track the keypoints, score
        eqs. 4–5, update the latches and the observation. ``robot``: the embodiment's info entries of the step
        (:meth:`_actuate`'s; None keeps the state's). A replay of recorded states (`experiments/replay_reward.py`)
        calls it with each recorded ``d`` (after ``mjx.forward``) to score them under another reward setting."""
        cfg = self._config
        info = dict(state.info)
        d0: mjx.Data = state.pipeline_state
        robot = {} if robot is None else robot
        bad = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))
        d = sanitize(jax.tree_util.tree_map(lambda new, old: jnp.where(bad, old, new), d, d0))

        t = info["step"] + 1
        k_noise, k_next = jax.random.split(info["rng"])
        info.update(robot, step=t, rng=k_next)
        info.update(latch_update(info, self.task_latches(d, info)))
        uv, vis, noise_state = self._observe(d, info, t, k_noise, info["noise"])
        info["noise"] = noise_state
        observed = sanitize(self._observed_flow(info["kp_uv0"], info["kp_vis0"], uv, vis))
        reward, metrics = self._reward(d, info, observed, vis, t, uv=uv)
        metrics = sanitize(metrics)
        info["prior_t"] = metrics["flow/frame"].astype(jnp.int32)
        metrics["nan"] = bad.astype(jnp.float32)
        info["success_any"] = metrics["success_any"] = jnp.maximum(info["success_any"], metrics["success"])
        info["subgoal_any"] = jnp.maximum(info["subgoal_any"], metrics["subgoal"])
        info["subgoal_t"] = self._first_subgoal(info, metrics["subgoal"], t)
        metrics["episode_success"] = metrics["success_any"] if cfg.success_any else metrics["success"]
        reward = jnp.where(bad, 0.0, reward)
        at_end = t >= cfg.episode_length
        info["truncation"] = (at_end & ~bad).astype(jnp.float32)
        done = (at_end | bad).astype(jnp.float32)
        obs = self._obs(d, info, observed, vis, t)
        return state.replace(pipeline_state=d, obs=obs, reward=reward, done=done, metrics=metrics, info=info)
