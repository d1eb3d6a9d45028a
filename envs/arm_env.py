"""The base of every arm task: a brax ``Env`` over the MJX table scene with keypoint flow rewards.

One agent step (paper Sec. 3.3; 0.1 s of simulated time as in the original suite):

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
4. The object keypoints chosen at reset are tracked (projection + occlusion rays,
   :func:`gfrl_jax.keypoints.track`), tracking noise is added if configured, the observed δ-flow
   of the two frames ``[uv⁰, uvᵗ]`` (eqs. 1–2) is compared with the prior frame t (eq. 4) and
   the hybrid reward (eq. 5) is computed from the task's ``success``, ``subgoal`` and ``d_grip``.

Observation (``observation_size = 31 + 5 k`` floats; k = ``lookahead_k``; 51 for k = 4):

====================  =====  ====================================================================
slice                 size   content (normalisation)
====================  =====  ====================================================================
``[0:6]``             6      arm joint angles (rad)
``[6:12]``            6      arm joint velocities × 0.1 (rad/s)
``[12:15]``           3      tcp position (m, world)
``[15:21]``           6      tcp rotation, first two columns of the rotation matrix
``[21]``              1      gripper opening (0 closed … 1 open)
``[22:24]``           2      observed keypoint centroid ``P̄ᵗ`` / image_size
``[24:27]``           3      observed δ-flow ``T_Rᵗ``: translation / image_size, rotation / rot_obs_scale
``[27:27+2k]``        2k     prior centroids ``P̄_G^{t+1:t+k}`` / image_size (frame indices clamped)
``[27+2k:27+5k]``     3k     prior δ-flows ``T_G^{t+1:t+k}`` (same scaling as ``T_R``), k rows of 3
``[27+5k:30+5k]``     3      3-D centroid of the object's keypoints in the first frame (m, world)
``[30+5k]``           1      phase t / episode_length
====================  =====  ====================================================================

No privileged object state enters the observation (Sec. 3.3): the object is seen only through
its keypoints. Per-env parameters live in ``state.info`` (see :meth:`ArmEnv.reset_to`).

Done: ``done = 1`` at ``step == episode_length`` (``info["truncation"] = 1``) or when the physics
produced a non-finite ``qpos``/``qvel`` (``metrics["nan"] = 1``, truncation 0; the state is rolled
back to the previous step's data with non-finite entries zeroed, the reward is 0 and the
observation finite). Success does not end the episode. There is no auto-reset.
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

from envs import ik, scene
from envs.prior import PriorBank, zero_prior
from gfrl_jax import flow as gflow
from gfrl_jax import keypoints as gkp
from gfrl_jax import noise as gnoise
from gfrl_jax.flow import DeltaFlow

VALID_NUM_KEYPOINTS = (32, 64, 128)


@dataclasses.dataclass(frozen=True)
class ArmTaskConfig:
    """Settings shared by every arm task (a task's config subclasses this).

    Attributes:
      episode_length: agent steps per episode (the prior has episode_length + 1 frames).
      num_keypoints: N, keypoints tracked on the object; one of 32, 64, 128 (the paper: 128).
      keypoint_grid: lattice size of the keypoint selection (the paper: 32 × 32).
      lookahead_k: k, prior frames t+1 … t+k in the observation (Sec. 3.3; unpublished, ours: 4).
      flow_scale: C of eq. 4 in px² (unpublished; ours: 2500 px², i.e. a δ-flow 50 px off scores 0).
      alpha, beta, tau: eq. 5 weights (paper: 0.25, 0.75, 10).
      image_size: the camera image side in px (the paper: 480); keypoints live in these pixels.
      check_visibility: cast occlusion rays when tracking (an occluded keypoint is not visible).
      noise: tracking noise added to the observed keypoints (Table 4); off by default.
      pos_scale: tcp displacement per unit action (m per agent step).
      rot_scale: tcp rotation per unit action (rad per agent step).
      n_substeps: physics steps per agent step (0.1 s at the default timestep 0.01 s).
      ik_iterations: DLS iterations per agent step.
      ik_damping: DLS damping λ (m).
      rot_obs_scale: δ-flow rotation divisor in the observation (px²).
      workspace_low, workspace_high: box the target tcp position is clipped to (m).
      scene: physics settings of the MJCF scene.
      embodiment: the body in the scene, ``"arm"`` or ``"floating"`` (module docstring).
    """

    episode_length: int = 100
    num_keypoints: int = 128
    keypoint_grid: int = 32
    lookahead_k: int = 4
    flow_scale: float = 2500.0
    alpha: float = 0.25
    beta: float = 0.75
    tau: float = 10.0
    image_size: int = 480
    check_visibility: bool = True
    noise: gnoise.TrackingNoise = gnoise.TrackingNoise()
    pos_scale: float = 0.04
    rot_scale: float = 0.2
    n_substeps: int = 10
    ik_iterations: int = 3
    ik_damping: float = 0.05
    rot_obs_scale: float = 1000.0
    workspace_low: tuple[float, float, float] = (0.25, -0.35, 0.03)
    workspace_high: tuple[float, float, float] = (0.85, 0.45, 0.45)
    scene: scene.SceneConfig = scene.SceneConfig()
    embodiment: str = "arm"

    def __post_init__(self) -> None:
        def positive_int(name: str) -> None:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"{name} must be a positive int, got {v!r}")

        for name in ("episode_length", "keypoint_grid", "lookahead_k", "image_size", "n_substeps",
                     "ik_iterations"):
            positive_int(name)
        if self.num_keypoints not in VALID_NUM_KEYPOINTS:
            raise ValueError(f"num_keypoints must be one of {VALID_NUM_KEYPOINTS}, got {self.num_keypoints!r}")
        for name in ("flow_scale", "pos_scale", "rot_scale", "rot_obs_scale", "ik_damping"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("alpha", "beta", "tau"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.noise, gnoise.TrackingNoise):
            raise ValueError(f"noise must be a gfrl_jax.noise.TrackingNoise, got {type(self.noise).__name__}")
        if any(lo >= hi for lo, hi in zip(self.workspace_low, self.workspace_high, strict=True)):
            raise ValueError("workspace_low must be < workspace_high in every axis")
        if self.embodiment not in scene.EMBODIMENTS:
            raise ValueError(f"embodiment must be one of {scene.EMBODIMENTS}, got {self.embodiment!r}")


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


def _sanitize(tree: Any) -> Any:
    """Zeroes every non-finite entry of the floating leaves of a pytree."""
    def fix(x):
        if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating):
            return jnp.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        return x
    return jax.tree_util.tree_map(fix, tree)


class ArmEnv(Env):
    """Base class of the arm tasks (brax ``Env``, backend "mjx").

    A task subclass provides, as class attributes / methods:
      ``name``, ``init_size`` (P), ``object_body`` and ``object_geoms`` (the tracked object),
      :meth:`objects_xml`, :meth:`contact_pairs`, :meth:`sample_init`, :meth:`place` and
      :meth:`task_metrics`.

    Construction: ``Task(config, bank=None)``. With a :class:`~envs.prior.PriorBank`, ``reset``
    draws a demo uniformly (its ``init`` and prior); without, it samples a random init and a zero
    prior. :meth:`with_bank` returns a copy with another bank (the compiled scene is shared).
    """

    name: str = "arm"
    init_size: int = 0
    object_body: str = ""
    object_geoms: tuple[str, ...] = ()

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

    # ---- construction -----------------------------------------------------------------------------
    def __init__(self, config: ArmTaskConfig, bank: PriorBank | None = None):
        self._config = config
        model = scene.build_model(self.objects_xml(), self.contact_pairs(), config.scene, config.embodiment)
        self._mj_model = model
        self._mjx_model = mjx.put_model(model)
        self._camera_id = int(model.camera("task").id)
        self._floating = config.embodiment == "floating"
        aq, ad, fq, fd = scene.arm_indices(model)
        self._arm_qadr, self._arm_dadr, self._finger_qadr = aq, ad, fq
        self._tcp_id = int(model.site("tcp").id)
        self._body_id = int(model.body(self.object_body).id)
        self._geom_ids = tuple(int(model.geom(g).id) for g in self.object_geoms)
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
        self._data0 = mjx.put_data(model, data)
        self._bank: PriorBank | None = None
        self._set_bank(bank)

    def _set_bank(self, bank: PriorBank | None) -> None:
        if bank is not None:
            t = self._config.episode_length + 1
            if bank.init.ndim != 2 or bank.init.shape[1] != self.init_size:
                raise ValueError(f"bank.init must be [D, {self.init_size}], got {tuple(bank.init.shape)}")
            if bank.horizon != t or bank.prior.centroid.shape != (bank.size, t, 2):
                raise ValueError(f"bank.prior must have T = episode_length + 1 = {t} frames, "
                                 f"got centroid {tuple(bank.prior.centroid.shape)}")
        self._bank = bank

    def with_bank(self, bank: PriorBank | None) -> ArmEnv:
        """A shallow copy of this env that draws from ``bank`` at reset (None: random inits)."""
        env = object.__new__(type(self))
        env.__dict__.update(self.__dict__)
        env._set_bank(bank)
        return env

    # ---- properties -------------------------------------------------------------------------------
    @property
    def config(self) -> ArmTaskConfig:
        return self._config

    @property
    def bank(self) -> PriorBank | None:
        return self._bank

    @property
    def episode_length(self) -> int:
        return self._config.episode_length

    @property
    def observation_size(self) -> int:
        return 31 + 5 * self._config.lookahead_k

    @property
    def action_size(self) -> int:
        return 7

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

    @property
    def object_body_id(self) -> int:
        return self._body_id

    @property
    def home_qpos(self) -> np.ndarray:
        """``[6]`` arm angles (floating: hand joints, zeros) of the reset pose (tcp at ``scene.HOME_TCP``, pointing
        down)."""
        return self._home

    @property
    def embodiment(self) -> str:
        return self._config.embodiment

    # ---- keypoints and flow -----------------------------------------------------------------------
    def _track(self, d: mjx.Data, kp: gkp.Keypoints) -> jax.Array:
        s = self._config.image_size
        return gkp.track(self._mjx_model, d, self._camera_id, self._geom_ids, kp, s, s,
                         self._config.check_visibility)

    def keypoints(self, state: State) -> jax.Array:
        """``[N, 3]`` (u, v, visible) of the object keypoints in the current state, noise-free."""
        return self._track(state.pipeline_state, state.info["kp"])

    def _observe(self, d: mjx.Data, info: dict[str, Any], t: jax.Array, key: jax.Array,
                 noise_state: gnoise.NoiseState) -> tuple[jax.Array, jax.Array, gnoise.NoiseState]:
        """Tracked (and noised) ``uv [N, 2]``, ``visible [N]`` at step t and the next noise state."""
        obs_kp = self._track(d, info["kp"])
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

    def _obs(self, d: mjx.Data, info: dict[str, Any], observed: DeltaFlow, t: jax.Array) -> jax.Array:
        cfg = self._config
        s = float(cfg.image_size)
        rot = d.site_xmat[self._tcp_id].reshape(3, 3)
        grip = jnp.mean(d.qpos[self._finger_qadr]) / scene.FINGER_OPEN
        prior: DeltaFlow = info["prior"]
        horizon = prior.rotation.shape[-1]
        idx = jnp.minimum(t + 1 + jnp.arange(cfg.lookahead_k), horizon - 1)
        ahead_c = prior.centroid[idx] / s  # [k, 2]
        ahead_f = jnp.concatenate([prior.translation[idx] / s, prior.rotation[idx, None] / cfg.rot_obs_scale],
                                  axis=-1)  # [k, 3]
        arm_q, arm_v = d.qpos[self._arm_qadr], 0.1 * d.qvel[self._arm_dadr]
        parts = [
            arm_q,
            arm_v,
            d.site_xpos[self._tcp_id],
            rot[:, 0],
            rot[:, 1],
            grip[None],
            observed.centroid / s,
            observed.translation / s,
            observed.rotation[None] / cfg.rot_obs_scale,
            ahead_c.reshape(-1),
            ahead_f.reshape(-1),
            info["centroid3d0"],
            (t / cfg.episode_length)[None],
        ]
        obs = jnp.concatenate([jnp.asarray(p, jnp.float32).reshape(-1) for p in parts])
        return jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)

    def _reward(self, d: mjx.Data, info: dict[str, Any], observed: DeltaFlow, t: jax.Array
                ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Eq. 4 against prior frame ``min(t, T − 1)``, then eq. 5; returns ``(reward, metrics)``."""
        cfg = self._config
        prior: DeltaFlow = info["prior"]
        generated = prior.vector()[jnp.minimum(t, prior.rotation.shape[-1] - 1)]
        observed_vec = jnp.concatenate([observed.translation, observed.rotation[None]])
        r_delta = gflow.flow_matching_reward(observed_vec, generated, cfg.flow_scale)
        success, subgoal, d_grip = self.task_metrics(d, info)
        terms = gflow.reward_terms(d_grip, subgoal, success, r_delta, cfg.alpha, cfg.beta, cfg.tau)
        metrics = {
            "success": jnp.asarray(success, jnp.float32),
            "subgoal": jnp.asarray(subgoal, jnp.float32),
            "d_grip": jnp.asarray(d_grip, jnp.float32),
            "reward/delta": jnp.asarray(r_delta, jnp.float32),
            # ‖T_R − T_G‖² of eq. 4 before scaling: lets a trainer recompute R_δ for a traced (swept) C
            "flow_err2": jnp.sum((observed_vec - generated) ** 2).astype(jnp.float32),
            **{k: jnp.asarray(v, jnp.float32) for k, v in terms.items()},
        }
        return metrics["reward/total"], metrics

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

    # ---- brax Env -----------------------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        """A new episode: with a bank a uniformly drawn demo (its init and prior), else a random init."""
        k_pick, k_init, k_rest = jax.random.split(rng, 3)
        if self._bank is not None:
            index = jax.random.randint(k_pick, (), 0, self._bank.size, dtype=jnp.int32)
            init, prior = self._bank.take(index)
            return self.reset_to(k_rest, init, prior, index)
        prior = zero_prior(self._config.episode_length + 1)
        return self.reset_to(k_rest, self.sample_init(k_init), prior)

    def reset_to(self, rng: jax.Array, init: jax.Array, prior: DeltaFlow,
                 demo_index: jax.Array | int = -1) -> State:
        """An episode from an explicit ``init [P]`` and ``prior`` (a :class:`DeltaFlow` of T = L + 1 frames).

        ``state.info``: ``step`` (int32), ``init [P]``, ``prior``, ``kp`` (:class:`Keypoints`),
        ``kp_uv0 [N, 2]``, ``kp_vis0 [N]`` (first-frame tracked keypoints, noised if configured),
        ``centroid3d0 [3]``, ``target_pos [3]``, ``target_rot [3, 3]``, ``noise`` (the tracking-noise
        state), ``rng``, ``demo_index`` (int32, −1 without a demo), ``truncation`` (float32).
        """
        cfg = self._config
        t_frames = cfg.episode_length + 1
        if prior.rotation.shape != (t_frames,):
            raise ValueError(f"prior must have T = episode_length + 1 = {t_frames} frames, "
                             f"got rotation {tuple(prior.rotation.shape)}")
        k_kp, k_noise0, k_noise, k_next = jax.random.split(rng, 4)
        init = jnp.asarray(init, jnp.float32)
        d = self.place(self._data0, init)
        d = mjx.forward(self._mjx_model, d)
        kp = gkp.select_keypoints(self._mjx_model, d, self._camera_id, self._geom_ids, k_kp,
                                  cfg.num_keypoints, cfg.keypoint_grid, cfg.image_size, cfg.image_size)
        world = gkp.keypoints_world(d, kp)
        w = kp.valid.astype(jnp.float32)
        centroid3d0 = jnp.sum(world * w[:, None], axis=0) / jnp.maximum(jnp.sum(w), 1.0)
        info: dict[str, Any] = {
            "step": jnp.zeros((), jnp.int32),
            "init": init,
            "prior": jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), prior),
            "kp": kp,
            "centroid3d0": centroid3d0,
            "target_pos": d.site_xpos[self._tcp_id],
            "target_rot": d.site_xmat[self._tcp_id].reshape(3, 3),
            "demo_index": jnp.asarray(demo_index, jnp.int32),
            "truncation": jnp.zeros((), jnp.float32),
        }
        noise_state = gnoise.noise_init(k_noise0, cfg.num_keypoints, cfg.noise)
        t = jnp.zeros((), jnp.int32)
        uv0, vis0, noise_state = self._observe(d, info, t, k_noise, noise_state)
        info.update(kp_uv0=uv0, kp_vis0=vis0, noise=noise_state, rng=k_next)
        observed = self._observed_flow(uv0, vis0, uv0, vis0)
        _, metrics = self._reward(d, info, observed, t)
        metrics["nan"] = jnp.zeros((), jnp.float32)
        obs = self._obs(d, info, observed, t)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=d, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One agent step (module docstring); pure, jittable, vmappable."""
        cfg = self._config
        info = dict(state.info)
        d0: mjx.Data = state.pipeline_state
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        target_pos = jnp.clip(info["target_pos"] + cfg.pos_scale * a[:3],
                              jnp.asarray(cfg.workspace_low), jnp.asarray(cfg.workspace_high))
        target_rot = orthonormalize(axis_angle_to_matrix(cfg.rot_scale * a[3:6]) @ info["target_rot"])
        finger = scene.FINGER_OPEN * 0.5 * (1.0 - a[6])
        fingers = jnp.stack([finger, finger])
        if self._floating:
            q_arm = self._hand_targets(d0, target_pos, target_rot)
        else:
            q_arm = ik.dls_ik(self._mjx_model, d0, d0.ctrl[:6], target_pos, target_rot, self._arm,
                              cfg.ik_iterations, cfg.ik_damping)

        def physics(_, d):
            return mjx.step(self._mjx_model, d)

        d = jax.lax.fori_loop(0, cfg.n_substeps, physics, d0.replace(ctrl=jnp.concatenate([q_arm, fingers])))
        bad = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))
        d = _sanitize(jax.tree_util.tree_map(lambda new, old: jnp.where(bad, old, new), d, d0))

        t = info["step"] + 1
        k_noise, k_next = jax.random.split(info["rng"])
        info.update(target_pos=target_pos, target_rot=target_rot, step=t, rng=k_next)
        uv, vis, noise_state = self._observe(d, info, t, k_noise, info["noise"])
        info["noise"] = noise_state
        observed = _sanitize(self._observed_flow(info["kp_uv0"], info["kp_vis0"], uv, vis))
        reward, metrics = self._reward(d, info, observed, t)
        metrics = _sanitize(metrics)
        metrics["nan"] = bad.astype(jnp.float32)
        reward = jnp.where(bad, 0.0, reward)
        at_end = t >= cfg.episode_length
        info["truncation"] = (at_end & ~bad).astype(jnp.float32)
        done = (at_end | bad).astype(jnp.float32)
        obs = self._obs(d, info, observed, t)
        return state.replace(pipeline_state=d, obs=obs, reward=reward, done=done, metrics=metrics, info=info)
