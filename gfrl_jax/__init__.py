"""gfrl_jax: GenFlowRL (ICCV 2025) in JAX/MJX.

The public flow-and-reward API (``../shared/API.md``)::

    import gfrl_jax as gf
    uv, depth = gf.project(mx, dx, camera, points)            # camera projection, 480×480 px by default
    df = gf.delta_flow(points_2d, visible)                     # eqs. 1–2 → DeltaFlow(centroid, translation, rotation)
    r_delta = gf.flow_matching_reward(obs_vec, gen_vec, C)     # eq. 4
    r = gf.hybrid_reward(d_grip, subgoal, success, r_delta)    # eq. 5

Environments live in the sibling package ``envs`` (``envs.make``, ``envs.TASKS``); training in
``gfrl_jax.run.train`` and the ``gfrl`` command.
"""

import gfrl_jax._xla  # noqa: F401  (first: XLA flags must precede the JAX backend start)
from gfrl_jax._xla import enable_compile_cache
from gfrl_jax.camera import pixel_rays, project
from gfrl_jax.flow import DeltaFlow, delta_flow, flow_matching_reward, hybrid_reward, reward_terms

__all__ = [
    "DeltaFlow",
    "delta_flow",
    "enable_compile_cache",
    "flow_matching_reward",
    "hybrid_reward",
    "pixel_rays",
    "project",
    "reward_terms",
]
__version__ = "0.1.0"
