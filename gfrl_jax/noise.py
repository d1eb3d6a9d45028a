"""Tracking noise for the robustness ablation (paper Table 4 and appendix, Fig. "noise").

The paper perturbs flow trajectories "cumulatively ... and deviate[s] endpoints, using the addition
of Brownian motion (i.e. Gaussian random walk) and Brownian bridge (i.e. trajectories with
predefined perturbed endpoints), with separate controllable standard deviations". Its settings are
Gauss x1, Gauss x4, Gauss x2 + Drift x1 and Gauss x2 + Drift x2 of unpublished base scales; the
scales here are in pixels and ours to choose.

The noise is generated online, one step at a time, with O(N) state, so it can run inside an
environment's ``step``. With ``t`` the step about to be observed and ``H`` the horizon, the offset
added to the true ``uv`` of each keypoint is

  ``offset(t) = σ_j ε_t  +  W_t  +  D t / H + B_t``

* jitter: ``ε_t ~ N(0, I)`` i.i.d. each step, ``σ_j = jitter_px``;
* random walk: ``W_0 = 0``, ``W_{t+1} = W_t + σ_w ε``, so ``Var W_t = t σ_w²`` (``σ_w = walk_px``);
* drift: an endpoint ``D ~ N(0, σ_d² I)`` drawn at reset plus a Brownian bridge ``B`` pinned to 0 at
  both ends, ``B_0 = 0``, ``B_{t+1} = B_t − B_t / (H − t) + σ_d sqrt((H − t − 1)/(H − t)) ε``, which
  gives ``Var B_t = σ_d² t (H − t) / H`` and ``B_H = 0`` exactly (``σ_d = drift_px``). So the drift
  term is 0 at ``t = 0`` and exactly ``D`` at ``t = H``. For ``t ≥ H`` the bridge stays at 0.

The walk and drift terms are exactly 0 at ``t = 0`` (the first frame is the reference of δ-flow);
jitter is not.
"""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class TrackingNoise:
    """Noise model scales, in pixels (static config).

    Attributes:
      jitter_px: σ of per-step i.i.d. Gaussian jitter.
      walk_px: σ of the per-step increment of a Gaussian random walk.
      drift_px: σ of the Brownian-bridge endpoint drift: the endpoint ``D ~ N(0, σ²)`` and the
        per-step σ of the bridge fluctuations between 0 and ``D``.
    """

    jitter_px: float = 0.0
    walk_px: float = 0.0
    drift_px: float = 0.0

    @property
    def enabled(self) -> bool:
        """True when any scale is nonzero."""
        return bool(self.jitter_px or self.walk_px or self.drift_px)


@flax.struct.dataclass
class NoiseState:
    """Per-keypoint noise state at the step about to be observed.

    Attributes:
      walk: ``[N, 2]`` random walk ``W_t`` (pixels).
      bridge: ``[N, 2]`` Brownian bridge ``B_t`` (pixels).
      drift_end: ``[N, 2]`` endpoint drift ``D`` (pixels), fixed for the episode.
    """

    walk: jax.Array
    bridge: jax.Array
    drift_end: jax.Array


def noise_init(key: jax.Array, num_points: int, cfg: TrackingNoise) -> NoiseState:
    """Noise state for a new episode: ``W_0 = B_0 = 0`` and ``D ~ N(0, drift_px² I)``, each ``[N, 2]``."""
    zeros = jnp.zeros((num_points, 2), jnp.float32)
    drift_end = cfg.drift_px * jax.random.normal(key, (num_points, 2)) if cfg.drift_px else zeros
    return NoiseState(walk=zeros, bridge=zeros, drift_end=drift_end)


def noise_step(
    state: NoiseState,
    key: jax.Array,
    t: jax.Array | int,
    horizon: int,
    cfg: TrackingNoise,
) -> tuple[NoiseState, jax.Array]:
    """Offset for step ``t`` and the state for step ``t + 1`` (see the module docstring).

    Args:
      state: the state for step ``t`` (from :func:`noise_init` at ``t = 0``).
      key: PRNG key for this step.
      t: the step index about to be observed, ``0 .. horizon`` (may be traced).
      horizon: ``H`` (static int > 0), the step at which the drift reaches ``drift_end``.
      cfg: noise scales (static).

    Returns:
      ``(next_state, offset)``, ``offset [N, 2]`` to add to the true ``uv`` at step ``t``.
    """
    k_jit, k_walk, k_bridge = jax.random.split(key, 3)
    shape = state.walk.shape
    tf = jnp.asarray(t, jnp.float32)
    h = float(horizon)

    offset = state.walk + state.bridge + state.drift_end * (tf / h)
    if cfg.jitter_px:
        offset = offset + cfg.jitter_px * jax.random.normal(k_jit, shape)

    walk = state.walk
    if cfg.walk_px:
        walk = walk + cfg.walk_px * jax.random.normal(k_walk, shape)

    bridge = state.bridge
    if cfg.drift_px:
        left = h - tf  # steps to the pin
        active = left > 0
        safe_left = jnp.where(active, left, 1.0)
        std = cfg.drift_px * jnp.sqrt(jnp.maximum(left - 1.0, 0.0) / safe_left)
        stepped = bridge - bridge / safe_left + std * jax.random.normal(k_bridge, shape)
        bridge = jnp.where(active, stepped, 0.0)

    return NoiseState(walk=walk, bridge=bridge, drift_end=state.drift_end), offset
