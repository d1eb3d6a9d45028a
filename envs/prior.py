"""The flow-prior bank a demo-conditioned env draws from at reset (paper Sec. 3.2, the oracle setting).

A bank holds D demonstrations: each one's initial-state vector (the task's randomisation ``init``) and
the δ-flow (eqs. 1–2) of its object keypoints, ``T = episode_length + 1`` frames (frame t ↔ the
observation after t agent steps). ``reset`` draws one uniformly, starts from its ``init`` and carries
its prior in ``state.info["prior"]``; the reward (eq. 4) compares the observed δ-flow with it.

Where the bank also holds the demo's keypoints (``kp_*``: the object points whose flow the prior is, with the
motion filter's mask), ``reset`` tracks those same points, so eq. 4 compares the flow of one set of points, as the
paper does (the generator is conditioned on the keypoints it is scored on). For a rigid object any sample of its
points gives the same δ-flow; for the cloth, whose motion filter keeps only the folded part, a fresh sample of the
whole cloth does not (`experiments/flow_tempo.py --task folding`: RESULTS.md).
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
      kp_local: ``[D, N, 3]`` float32 the demo's keypoints in the frames of their bodies (m), or None (not
        recorded: the env samples fresh keypoints at reset).
      kp_body: ``[D, N]`` int32 each keypoint's body as an index into the env's object bodies
        (:attr:`envs.flow_env.FlowTaskEnv.object_body_ids`, the same for every embodiment), or None.
      kp_valid: ``[D, N]`` bool: the point is on the object and passed the motion filter (the points the prior
        was computed from), or None.
      object_prior: :class:`DeltaFlow` with leading dims ``[D, G]``: the δ-flow of each object body's keypoints
        apart (:func:`gfrl_jax.flow.object_delta_flow`, G the env's object bodies), or None (not loaded: the env's
        ``flow_objects="each"`` needs it).
    """

    init: jax.Array
    prior: DeltaFlow
    subgoal_t: jax.Array | None = None
    kp_local: jax.Array | None = None
    kp_body: jax.Array | None = None
    kp_valid: jax.Array | None = None
    object_prior: DeltaFlow | None = None

    @property
    def has_keypoints(self) -> bool:
        """Whether the bank holds the demos' keypoints (static)."""
        return self.kp_local is not None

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

    @property
    def num_objects(self) -> int:
        """G, the objects of :attr:`object_prior` (static; 0 without one)."""
        return 0 if self.object_prior is None else int(self.object_prior.rotation.shape[1])

    def take_object_prior(self, index: jax.Array) -> DeltaFlow:
        """Demo ``index``'s per-object prior, fields ``[G, T, …]`` (a bank with an :attr:`object_prior`)."""
        if self.object_prior is None:
            raise ValueError("this PriorBank holds no per-object prior: load it with "
                             "gfrl_jax.demos.load_bank(path, split, num_keypoints, per_object=True)")
        return jax.tree_util.tree_map(lambda x: x[index], self.object_prior)

    def take_keypoints(self, index: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(local [N, 3], object body index [N], valid [N])`` of demo ``index``'s keypoints (a bank with
        :attr:`has_keypoints`)."""
        if not self.has_keypoints:
            raise ValueError("this PriorBank holds no keypoints (a dataset built before they were recorded)")
        return self.kp_local[index], self.kp_body[index], self.kp_valid[index]


def zero_prior(horizon: int) -> DeltaFlow:
    """A prior of ``horizon`` frames with every field 0 (no demonstration attached)."""
    return DeltaFlow(
        centroid=jnp.zeros((horizon, 2), jnp.float32),
        translation=jnp.zeros((horizon, 2), jnp.float32),
        rotation=jnp.zeros((horizon,), jnp.float32),
    )
