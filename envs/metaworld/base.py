"""The MetaWorld suite's embodiment: a Sawyer-like hand on a mocap weld, MetaWorld's action and observation.

One agent step (the video-reward baselines' protocol, /work/shared/SPEC.md §5):

1. ``action [4] ∈ [−1, 1]``, MetaWorld's meaning and scale: ``a[0:3] · action_scale`` (1/100 m per unit)
   moves the mocap, clipped to the task's ``hand_low`` … ``hand_high`` box; ``a[3]`` is the gripper effort
   (ctrl (a₃, −a₃) on the two claws: +1 closes, −1 opens).
2. That MetaWorld step — mocap move, then ``frame_skip`` (5) physics steps of 0.0025 s — is repeated
   ``action_repeat`` times with the same action (2; 3 for Assembly).
3. Keypoint tracking, δ-flow and the hybrid reward (:mod:`envs.flow_env`).

Conventions (``config.convention``):

* ``"project"`` (default): ``[hand xyz (3), hand velocity × 0.1 (3), gripper opening (1)]``, then the flow
  features of :mod:`envs.flow_env` (``observation_size = 16 + 5 k``). No privileged object state.
* ``"project_state"``: the project's observation, then MetaWorld's 14 object slots and goal xyz (goal zeros when
  ``partially_observable``): ``observation_size = 33 + 5 k``. The paper's DrQv2 policy sees the camera image as
  well as the keypoints, so the peg, the thermos's loop or the door are in its view in 3-D; the project's
  observation holds their 2-D flow only, which leaves depth to the flow (RESULTS.md, issue 4: Assembly's ring slid
  along the table and StickPull's stick held along the camera ray). This convention gives the policy the objects'
  and goal's 3-D state instead of an image (ours; the reward is unchanged).
* ``"metaworld"``: MetaWorld v3's 39-D observation, ``[hand xyz, gripper distance, object slots (14),
  the previous MetaWorld step's 18 values, goal xyz]`` (goal zeros when ``partially_observable``), so that
  code written for MetaWorld (scripted policies, observation parsers) runs unchanged. The hand xyz is the
  hand body's position; the gripper distance is ``clip(‖claw_r − claw_l‖ / 0.1, 0, 1)``; the object slots
  are the task's (:meth:`MetaWorldEnv.object_slots`). With action repeat, "previous" is the MetaWorld step
  before the last one, as a repeat wrapper around MetaWorld would see it. The reset observation has
  previous = current, as in MetaWorld.

Success protocol: ``success_any`` (default on, MetaWorld's): an episode succeeds if any step does
(``metrics["episode_success"]``); the per-step ``metrics["success"]`` enters eq. 5.

A task subclass adds to the hooks of :class:`~envs.flow_env.FlowTaskEnv`: :meth:`MetaWorldEnv.object_slots`
(the 14 object values of the 39-D observation) and :meth:`MetaWorldEnv.goal` (its goal xyz). Static parts
whose pose is randomised per env (a peg, a door's safe, a coffee machine) must be mocap bodies or
world bodies placed by joints, not children of a moved mocap body (see :mod:`envs.opening`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from envs import physics
from envs.flow_env import FlowTaskConfig, FlowTaskEnv, nested_config, positive_fields, sanitize
from envs.metaworld import scene as mw_scene

CONVENTIONS = ("project", "project_state", "metaworld")
"""The observation conventions (module docstring)."""
STATE_OBS_SIZE = 17
"""What ``"project_state"`` appends to the project's observation: 14 object slots and the goal xyz."""


@dataclasses.dataclass(frozen=True)
class MetaWorldTaskConfig(FlowTaskConfig):
    """Settings shared by the MetaWorld tasks (a task's config subclasses this): the flow / reward settings of
    :class:`~envs.flow_env.FlowTaskConfig` plus the hand's.

    Attributes:
      convention: ``"project"``, ``"project_state"`` or ``"metaworld"`` observation (module docstring).
      action_repeat: MetaWorld steps per agent step (the baselines' protocol: 2; Assembly 3).
      frame_skip: physics steps per MetaWorld step (MetaWorld's 5).
      action_scale: mocap displacement per unit action per MetaWorld step (MetaWorld's 1/100 m).
      hand_low, hand_high: box the mocap is clipped to (MetaWorld's mocap_low / mocap_high = hand limits).
      hand_init: the hand's start position (MetaWorld's ``hand_init_pos`` of the task).
      camera: the task camera keypoints are projected from, one of the scene's cameras
        (``envs.metaworld.scene.CAMERAS``).
      success_any: an episode succeeds if any step succeeds (MetaWorld's protocol, the default here); False:
        the last step.
      partially_observable: zero the goal in the 39-D observation (MetaWorld's ML setting); the MT setting
        (False, the default) shows it, as MetaWorld's scripted policies need.
      scene: physics settings.
    """

    episode_length: int = 100
    convention: str = "project"
    action_repeat: int = 2
    frame_skip: int = 5
    action_scale: float = 0.01
    hand_low: tuple[float, float, float] = (-0.5, 0.40, 0.05)
    hand_high: tuple[float, float, float] = (0.5, 1.0, 0.5)
    hand_init: tuple[float, float, float] = (0.0, 0.6, 0.2)
    camera: str = "corner2"
    success_any: bool = True
    partially_observable: bool = False
    scene: mw_scene.MetaWorldSceneConfig = mw_scene.MetaWorldSceneConfig()

    def __post_init__(self) -> None:
        super().__post_init__()
        nested_config(self, "scene", mw_scene.MetaWorldSceneConfig)
        if self.convention not in CONVENTIONS:
            raise ValueError(f"convention must be one of {CONVENTIONS}, got {self.convention!r}")
        positive_fields(self, ("action_repeat", "frame_skip"), "int")
        positive_fields(self, ("action_scale",))
        if any(lo >= hi for lo, hi in zip(self.hand_low, self.hand_high, strict=True)):
            raise ValueError("hand_low must be < hand_high in every axis")
        if self.camera not in mw_scene.CAMERAS:
            raise ValueError(f"camera must be one of {tuple(mw_scene.CAMERAS)}, got {self.camera!r}")
        if not all(lo <= x <= hi for lo, x, hi in zip(self.hand_low, self.hand_init, self.hand_high, strict=True)):
            raise ValueError(f"hand_init {self.hand_init} must lie in the hand box {self.hand_low} … {self.hand_high}")

    @property
    def n_substeps(self) -> int:
        """Physics steps per agent step (``action_repeat × frame_skip``)."""
        return self.action_repeat * self.frame_skip


class MetaWorldEnv(FlowTaskEnv):
    """Base class of the MetaWorld tasks (brax ``Env``, backend "mjx"); see the module docstring."""

    name: str = "metaworld"
    robot_obs_size: int = 7

    # ---- task hooks (besides FlowTaskEnv's) -----------------------------------------------------------
    def object_slots(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[14]`` MetaWorld's object slots: ``[pos (3), quat (4)]`` of up to two objects, zero-padded (the
        quaternion order of the MetaWorld task: wxyz or xyzw)."""
        raise NotImplementedError

    def goal(self, info: dict[str, Any]) -> jax.Array:
        """``[3]`` the goal position of MetaWorld's observation (``_target_pos``) for this episode."""
        raise NotImplementedError

    def extra_xml(self) -> str:
        """Top-level MJCF sections the task needs besides its bodies (default none)."""
        return ""

    # ---- embodiment ---------------------------------------------------------------------------------
    @property
    def camera_name(self) -> str:  # type: ignore[override]
        return self._config.camera

    def _build_model(self) -> mujoco.MjModel:
        cfg = self._config
        return mw_scene.build_model(self.objects_xml(), self.contact_pairs(), cfg.hand_init, cfg.scene,
                                    self.extra_xml())

    def _initial_data(self, model: mujoco.MjModel) -> mujoco.MjData:
        self._hand = mw_scene.hand_indices(model)
        data = mujoco.MjData(model)
        data.qpos[self._hand["qpos"]] = (*self._config.hand_init, 1.0, 0.0, 0.0, 0.0)
        data.mocap_pos[self._hand["mocap"]] = self._config.hand_init
        data.qpos[self._hand["finger_qpos"]] = 0.0  # open
        data.ctrl[:] = (-1.0, 1.0)  # MetaWorld's reset command: open
        mujoco.mj_forward(model, data)
        return data

    def _robot_info(self, d: mjx.Data, info: dict[str, Any]) -> dict[str, Any]:
        return {"prev_frame": self._frame(d, info)}

    def _gripper_distance(self, d: mjx.Data) -> jax.Array:
        claws = d.xpos[self._hand["claws"]]
        return jnp.clip(jnp.linalg.norm(claws[0] - claws[1]) / 0.1, 0.0, 1.0)

    def _frame(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[18]`` MetaWorld's per-step values: hand xyz, gripper distance, the 14 object slots."""
        hand = d.xpos[self._hand["hand"]]
        return jnp.concatenate([hand, self._gripper_distance(d)[None],
                                jnp.asarray(self.object_slots(d, info), jnp.float32)]).astype(jnp.float32)

    def _actuate(self, d0: mjx.Data, info: dict[str, Any], a: jax.Array) -> tuple[mjx.Data, dict[str, Any]]:
        """Module docstring, steps 1–2; also returns the frame before the last MetaWorld step."""
        cfg = self._config
        lo, hi = jnp.asarray(cfg.hand_low), jnp.asarray(cfg.hand_high)
        m = self._hand["mocap"]
        ctrl = jnp.stack([a[3], -a[3]])

        def mw_step(_, carry):
            d, _prev = carry
            prev = self._frame(d, info)
            mocap = jnp.clip(d.mocap_pos[m] + cfg.action_scale * a[:3], lo, hi)
            d = d.replace(mocap_pos=d.mocap_pos.at[m].set(mocap), ctrl=ctrl)
            d = jax.lax.fori_loop(0, cfg.frame_skip, lambda _, x: physics.step(self._mjx_model, x), d)
            return d, prev

        d, prev = jax.lax.fori_loop(0, cfg.action_repeat, mw_step, (d0, info["prev_frame"]))
        return d, {"prev_frame": prev}

    def _robot_obs(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        hand = self._hand["hand"]
        vel = d.qvel[self._hand["dof"][:3]]
        return jnp.concatenate([d.xpos[hand], 0.1 * vel, self._gripper_distance(d)[None]])

    def _observed_goal(self, info: dict[str, Any]) -> jax.Array:
        """``[3]`` the goal as the observation shows it: zeros when ``partially_observable``."""
        goal = jnp.asarray(self.goal(info), jnp.float32)
        return jnp.zeros_like(goal) if self._config.partially_observable else goal

    def metaworld_obs(self, d: mjx.Data, info: dict[str, Any]) -> jax.Array:
        """``[39]`` MetaWorld's observation of ``d`` (module docstring), whatever the convention."""
        return jnp.concatenate([self._frame(d, info), info["prev_frame"], self._observed_goal(info)])

    def _obs(self, d: mjx.Data, info: dict[str, Any], observed, vis: jax.Array, t: jax.Array) -> jax.Array:
        convention = self._config.convention
        if convention == "metaworld":
            return sanitize(self.metaworld_obs(d, info))
        obs = super()._obs(d, info, observed, vis, t)
        if convention == "project_state":
            state = jnp.concatenate([jnp.asarray(self.object_slots(d, info), jnp.float32),
                                     self._observed_goal(info)])
            obs = jnp.concatenate([obs, sanitize(state)])
        return obs

    # ---- properties -------------------------------------------------------------------------------
    @property
    def config(self) -> MetaWorldTaskConfig:
        return self._config

    @property
    def observation_size(self) -> int:
        convention = self._config.convention
        if convention == "metaworld":
            return 39
        return self.robot_obs_size + self.flow_obs_size + (STATE_OBS_SIZE if convention == "project_state" else 0)

    @property
    def action_size(self) -> int:
        return 4

    @property
    def hand_mocap(self) -> int:
        """Index of the hand's mocap body in ``d.mocap_pos``."""
        return int(self._hand["mocap"])

    @property
    def hand_body_id(self) -> int:
        return int(self._hand["hand"])
