"""The paper's ten manipulation tasks in MJX as brax environments, their registry and scripted experts.

Two suites (``envs.SUITES``): the Im2Flow2Act suite on the UR5e-like arm (:class:`envs.arm_env.ArmEnv`) and the
MetaWorld suite on a Sawyer-like mocap hand (:class:`envs.metaworld.base.MetaWorldEnv`, with
``convention="metaworld"`` for MetaWorld's own 39-D observation); both share the keypoint flow and reward
pipeline of :class:`envs.flow_env.FlowTaskEnv`.

``envs.make(name, bank=None, **overrides)`` builds a registered task from its frozen default config
with ``overrides`` replacing fields (``dataclasses.replace``); ``bank`` (an
:class:`envs.prior.PriorBank`) makes ``reset`` draw demonstrations (demo-conditioned setting);
``env.with_bank(bank)`` does the same on an existing env. ``envs.TASKS`` lists the registered
tasks; ``envs.ALL_TASKS`` the ten task names of the project (registered or not yet).
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

import gfrl_jax._xla  # noqa: E402,F401  (sets the CPU XLA flags before JAX starts; see its docstring)
from envs.arm_env import ArmEnv, ArmTaskConfig  # noqa: E402
from envs.experts import scripted_expert  # noqa: E402
from envs.flow_env import FlowTaskConfig, FlowTaskEnv  # noqa: E402
from envs.pick_place import PickPlace, PickPlaceConfig  # noqa: E402
from envs.prior import PriorBank  # noqa: E402

ALL_TASKS = ("pick_place", "pouring", "opening", "folding", "pivoting", "assembly", "door_close",
             "coffee_push", "lever_pull", "stick_pull")

# name -> (module, env class, config class); a task module is imported on first use.
_REGISTRY: dict[str, tuple[str, str, str]] = {
    "pick_place": ("envs.pick_place", "PickPlace", "PickPlaceConfig"),
    "pouring": ("envs.pouring", "Pouring", "PouringConfig"),
    "opening": ("envs.opening", "Opening", "OpeningConfig"),
    "folding": ("envs.folding", "Folding", "FoldingConfig"),
    "pivoting": ("envs.pivoting", "Pivoting", "PivotingConfig"),
    "assembly": ("envs.metaworld.assembly", "Assembly", "AssemblyConfig"),
    "door_close": ("envs.metaworld.door_close", "DoorClose", "DoorCloseConfig"),
    "coffee_push": ("envs.metaworld.coffee_push", "CoffeePush", "CoffeePushConfig"),
    "lever_pull": ("envs.metaworld.lever_pull", "LeverPull", "LeverPullConfig"),
    "stick_pull": ("envs.metaworld.stick_pull", "StickPull", "StickPullConfig"),
}
SUITES: dict[str, tuple[str, ...]] = {
    "im2flow2act": ("pick_place", "pouring", "opening", "folding", "pivoting"),
    "metaworld": ("assembly", "door_close", "coffee_push", "lever_pull", "stick_pull"),
}
TASKS: tuple[str, ...] = tuple(t for t in ALL_TASKS if t in _REGISTRY)


def _entry(name: str) -> tuple[type[FlowTaskEnv], type[FlowTaskConfig]]:
    _check_name(name)
    module, env_cls, cfg_cls = _REGISTRY[name]
    mod = importlib.import_module(module)
    return getattr(mod, env_cls), getattr(mod, cfg_cls)


def default_config(name: str) -> FlowTaskConfig:
    """The frozen default config of task ``name``."""
    return _entry(name)[1]()


def _check_name(name: str) -> None:
    if name not in _REGISTRY:
        extra = " (not implemented yet)" if name in ALL_TASKS else ""
        raise ValueError(f"unknown task {name!r}{extra}; valid tasks: {', '.join(TASKS)}")


def embodiment_overrides(name: str, embodiment: str) -> dict[str, Any]:
    """Config overrides for task ``name`` demonstrated by ``embodiment``. The arm tasks take ``"arm"`` or
    ``"floating"`` (``envs.scene.EMBODIMENTS``); a MetaWorld task has one body, its hand, and accepts only
    ``"arm"``, the project-wide name of "the RL body's own expert"."""
    fields = {f.name for f in dataclasses.fields(default_config(name))}
    if "embodiment" in fields:
        return {"embodiment": embodiment}
    if embodiment != "arm":
        raise ValueError(f"task {name!r} has a single embodiment (its hand): embodiment must be 'arm', got "
                         f"{embodiment!r}")
    return {}


def config(name: str, **overrides: Any) -> FlowTaskConfig:
    """Task ``name``'s default config with ``overrides``, validated, without building the scene; raises ValueError
    for unknown names / fields / values (what :func:`make` would refuse)."""
    _, factory = _entry(name)
    cfg = factory()
    fields = sorted(f.name for f in dataclasses.fields(cfg))
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"unknown override(s) {unknown} for task {name!r}; valid fields: {', '.join(fields)}")
    return dataclasses.replace(cfg, **overrides)


def make(name: str, bank: PriorBank | None = None, **overrides: Any) -> FlowTaskEnv:
    """Builds task ``name`` with config ``overrides``; raises ValueError for unknown names / fields / values."""
    cls, _ = _entry(name)
    return cls(config(name, **overrides), bank=bank)


__all__ = ["ALL_TASKS", "SUITES", "ArmEnv", "ArmTaskConfig", "FlowTaskConfig", "FlowTaskEnv", "PickPlace",
           "PickPlaceConfig", "PriorBank", "TASKS",
           "config", "default_config", "embodiment_overrides", "make", "scripted_expert"]
