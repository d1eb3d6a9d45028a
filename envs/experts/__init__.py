"""Scripted experts: privileged phase-machine demonstrators used to build the flow datasets.

``scripted_expert(env, noise=0.0) -> policy``; ``policy(state, key) -> action [7]`` is pure and
jittable. It reads privileged state (object poses from ``state.pipeline_state``, the IK target
from ``state.info``) and steers the target tcp pose towards a phase-dependent goal with a
saturated proportional law, ``a = clip((goal − target) / scale, −1, 1)``. Because it commands the
target tcp pose and never the joints, the same expert drives every embodiment (the arm through its
IK, the floating gripper directly). One module per task, ``envs.experts.<task>``, each with
``expert(env, noise=0.0)``; ``noise`` adds N(0, noise²) to every action component (then clipped).

The MetaWorld suite's experts return MetaWorld's 4-D action and read MetaWorld's 39-D observation
(``env.metaworld_obs(d, info)``, whatever the env's convention), as MetaWorld's own scripted policies do: the
same phase logic would run on MetaWorld itself.
"""

from __future__ import annotations

import importlib

from envs.experts.common import Policy
from envs.flow_env import FlowTaskEnv

# task name -> module holding its `expert(env, noise)`
_EXPERTS: dict[str, str] = {
    "pick_place": "envs.experts.pick_place",
    "pouring": "envs.experts.pouring",
    "opening": "envs.experts.opening",
    "folding": "envs.experts.folding",
    "pivoting": "envs.experts.pivoting",
    "assembly": "envs.experts.assembly",
    "door_close": "envs.experts.door_close",
    "coffee_push": "envs.experts.coffee_push",
    "lever_pull": "envs.experts.lever_pull",
    "stick_pull": "envs.experts.stick_pull",
}


def scripted_expert(env: FlowTaskEnv, noise: float = 0.0) -> Policy:
    """The task's scripted demonstrator, ``policy(state, key) -> action [action_size]``."""
    if env.name not in _EXPERTS:
        raise ValueError(f"no scripted expert for task {env.name!r}; available: {', '.join(_EXPERTS)}")
    return importlib.import_module(_EXPERTS[env.name]).expert(env, noise)


__all__ = ["Policy", "scripted_expert"]
