"""The flow-prior bank a demo-conditioned env draws from at reset (paper Sec. 3.2, the oracle setting).

A bank holds D demonstrations: each one's initial-state vector (the task's randomisation ``init``) and
the δ-flow (eqs. 1–2) of its object keypoints, ``T = episode_length + 1`` frames (frame t ↔ the
observation after t agent steps). ``reset`` draws one uniformly, starts from its ``init`` and carries
its prior in ``state.info["prior"]``; the reward (eq. 4) compares the observed δ-flow with it.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from gfrl_jax.flow import DeltaFlow


@flax.struct.dataclass
class PriorBank:
    """D demonstrations of one task.

    Attributes:
      init: ``[D, P]`` float32 randomisation vectors (the task's ``init`` layout).
      prior: :class:`DeltaFlow` with leading dim D: centroid ``[D, T, 2]``, translation ``[D, T, 2]``,
        rotation ``[D, T]``.
      subgoal_t: ``[D]`` int32 first frame at which the demo's subgoal held (−1: not recorded; the env then
        anchors "subgoal" time alignment at the prior's motion onset), or None (none recorded).
    """

    init: jax.Array
    prior: DeltaFlow
    subgoal_t: jax.Array | None = None

    @property
    def size(self) -> int:
        """D, the number of demonstrations (static)."""
        return int(self.init.shape[0])

    @property
    def horizon(self) -> int:
        """T, frames per prior (static)."""
        return int(self.prior.rotation.shape[-1])

    def take(self, index: jax.Array) -> tuple[jax.Array, DeltaFlow, jax.Array]:
        """``(init [P], prior DeltaFlow [T], subgoal_t [])`` of demo ``index`` (int32 scalar, may be traced)."""
        subgoal_t = jnp.asarray(-1, jnp.int32) if self.subgoal_t is None else self.subgoal_t[index]
        return self.init[index], jax.tree_util.tree_map(lambda x: x[index], self.prior), subgoal_t


def zero_prior(horizon: int) -> DeltaFlow:
    """A prior of ``horizon`` frames with every field 0 (no demonstration attached)."""
    return DeltaFlow(
        centroid=jnp.zeros((horizon, 2), jnp.float32),
        translation=jnp.zeros((horizon, 2), jnp.float32),
        rotation=jnp.zeros((horizon,), jnp.float32),
    )
