"""Scripted experts: privileged phase-machine demonstrators used to build the flow datasets.

``scripted_expert(env, noise=0.0) -> policy``; ``policy(state, key) -> action [7]`` is pure and
jittable. It reads privileged state (object poses from ``state.pipeline_state``, the IK target
from ``state.info``) and steers the target tcp pose towards a phase-dependent goal with a
saturated proportional law, ``a = clip((goal − target) / scale, −1, 1)``. Because it commands the
target tcp pose and never the joints, the same expert drives every embodiment (the arm through its
IK, the floating gripper directly). One module per task, ``envs.experts.<task>``, each with
``expert(env, noise=0.0)``; ``noise`` adds N(0, noise²) to every action component (then clipped).
"""

from __future__ import annotations

import importlib

from envs.arm_env import ArmEnv
from envs.experts.common import Policy

# task name -> module holding its `expert(env, noise)`
_EXPERTS: dict[str, str] = {
    "pick_place": "envs.experts.pick_place",
    "pouring": "envs.experts.pouring",
    "opening": "envs.experts.opening",
    "folding": "envs.experts.folding",
    "pivoting": "envs.experts.pivoting",
}


def scripted_expert(env: ArmEnv, noise: float = 0.0) -> Policy:
    """The task's scripted demonstrator, ``policy(state, key) -> action [action_size]``."""
    if env.name not in _EXPERTS:
        raise ValueError(f"no scripted expert for task {env.name!r}; available: {', '.join(_EXPERTS)}")
    return importlib.import_module(_EXPERTS[env.name]).expert(env, noise)


__all__ = ["Policy", "scripted_expert"]
