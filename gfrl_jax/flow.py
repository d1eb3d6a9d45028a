"""δ-flow and the hybrid flow-matching reward (paper Sec. 3.2, eqs. 1, 2, 4 and 5).

An object-centric flow is ``[..., T, N, 2]`` pixel positions of N keypoints over T frames (plus a
visibility mask). δ-flow condenses each frame into three numbers (eqs. 1–2): the translation of
the keypoint centroid and a mean 2-D cross product that measures rotation about it. The reward
compares the observed (robot) δ-flow with the generated one (eq. 4) and sits inside a hybrid,
state-aware reward (eq. 5). All functions are pure, jittable and vmappable; every hyperparameter
(``scale``, ``alpha``, ``beta``, ``tau``) may be a traced value.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

_EPS = 1e-8


@flax.struct.dataclass
class DeltaFlow:
    """δ-flow of a keypoint trajectory (eqs. 1–2), frame 0 as the reference.

    Attributes:
      centroid: ``[..., T, 2]`` keypoint centroid ``P̄^t`` (pixels).
      translation: ``[..., T, 2]`` ``δ_tr^t = P̄^t − P̄^1`` (pixels).
      rotation: ``[..., T]`` ``δ_rot^t = mean_i (P_i^t − P̄^t) × (P_i^1 − P̄^1)`` (px², or a mean
        ``sin θ`` when built with ``normalize_rotation=True``).
    """

    centroid: jax.Array
    translation: jax.Array
    rotation: jax.Array

    def vector(self) -> jax.Array:
        """``[..., T, 3]`` = (translation x, translation y, rotation): the vector ``T^t`` of eq. 4."""
        return jnp.concatenate([self.translation, self.rotation[..., None]], axis=-1)


def _cross2(a: jax.Array, b: jax.Array) -> jax.Array:
    """Scalar 2-D cross product ``a_x b_y − a_y b_x`` over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def delta_flow(
    points: jax.Array,
    visible: jax.Array | None = None,
    *,
    normalize_rotation: bool = False,
) -> DeltaFlow:
    """δ-flow of keypoint trajectories (paper eqs. 1–2).

    Args:
      points: ``[..., T, N, 2]`` pixel positions; frame 0 is the reference ``P^1`` of the paper.
      visible: ``[..., T, N]`` bool or float mask, or None (every point counts).
      normalize_rotation: divide each point's cross product by
        ``|P^t − P̄^t| |P^0 − c^t| + eps``, so that ``rotation`` is a mean ``sin θ`` (an option of
        ours; the default is the paper's unnormalised px² form).

    Mask semantics: at frame t point i has weight ``w_i^t = vis_i^t * vis_i^0``, so a frame and its
    reference are averaged over the same points:

      ``P̄^t = Σ_i w P_i^t / Σ_i w``, reference ``c^t = Σ_i w P_i^0 / Σ_i w``,
      ``translation^t = P̄^t − c^t``, ``rotation^t = Σ_i w (P_i^t − P̄^t) × (P_i^0 − c^t) / Σ_i w``.

    If ``Σ_i w = 0`` at a frame, its centroid is the plain mean of all its points and its translation
    and rotation are 0. With ``visible=None`` (or all ones) this is exactly eqs. 1–2.

    Returns:
      A :class:`DeltaFlow` with ``centroid [..., T, 2]``, ``translation [..., T, 2]``,
      ``rotation [..., T]``.
    """
    points = jnp.asarray(points)
    ref = points[..., :1, :, :]  # [..., 1, N, 2]
    if visible is None:
        w = jnp.ones(points.shape[:-1], points.dtype)
    else:
        vis = jnp.asarray(visible).astype(points.dtype)
        w = vis * vis[..., :1, :]  # [..., T, N]
    sw = jnp.sum(w, axis=-1)  # [..., T]
    any_w = sw > 0
    denom = jnp.where(any_w, sw, 1.0)[..., None]  # [..., T, 1]

    centroid_w = jnp.sum(w[..., None] * points, axis=-2) / denom  # [..., T, 2]
    ref_c = jnp.sum(w[..., None] * ref, axis=-2) / denom  # [..., T, 2]
    centroid = jnp.where(any_w[..., None], centroid_w, jnp.mean(points, axis=-2))

    a = points - centroid_w[..., None, :]  # current, about its centroid   [..., T, N, 2]
    b = ref - ref_c[..., None, :]  # reference, about its centroid [..., T, N, 2]
    cross = _cross2(a, b)  # [..., T, N]
    if normalize_rotation:
        na = jnp.linalg.norm(a, axis=-1)
        nb = jnp.linalg.norm(b, axis=-1)
        cross = cross / (na * nb + _EPS)
    rotation = jnp.sum(w * cross, axis=-1) / denom[..., 0]

    translation = jnp.where(any_w[..., None], centroid_w - ref_c, 0.0)
    rotation = jnp.where(any_w, rotation, 0.0)
    return DeltaFlow(centroid=centroid, translation=translation, rotation=rotation)


def object_delta_flow(
    points: jax.Array,
    visible: jax.Array | None,
    group: jax.Array,
    num_groups: int,
) -> DeltaFlow:
    """δ-flow (eqs. 1–2) of each object's keypoints apart (ours: the per-object form of a scene's flow).

    Eq. 2 takes one centroid over every keypoint, so with two objects in view (StickPull's stick and thermos) the
    larger one's points dominate it, and a flow whose second object moves only when the task is done is matched by
    neither. Here the keypoints of object g (``group == g``) make a δ-flow of their own, by :func:`delta_flow`'s
    mask semantics; an object none of whose points count at a frame has 0 there.

    Args:
      points: ``[..., T, N, 2]`` pixel positions, frame 0 the reference.
      visible: ``[..., T, N]`` mask, or None (every point counts).
      group: ``[..., N]`` int, each keypoint's object in ``0 … num_groups − 1`` (a value outside counts nowhere).
      num_groups: G (static).

    Returns:
      A :class:`DeltaFlow` with fields ``[..., G, T, …]``: ``centroid [..., G, T, 2]``, ``rotation [..., G, T]``.
    """
    points = jnp.asarray(points)
    vis = jnp.ones(points.shape[:-1], bool) if visible is None else jnp.asarray(visible) > 0
    member = jnp.asarray(group)[..., None, :] == jnp.arange(num_groups)[:, None]  # [..., G, N]
    mask = vis[..., None, :, :] & member[..., :, None, :]  # [..., G, T, N]
    return delta_flow(jnp.broadcast_to(points[..., None, :, :, :], mask.shape + (2,)), mask)


def object_flow_error2(observed: jax.Array, generated: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Eq. 4's squared error of per-object δ-flow vectors ``[..., G, 3]`` (:func:`object_delta_flow`), summed over
    the G objects, by channel: ``(Σ_g ‖Δδ_tr,g‖², Σ_g Δδ_rot,g²)`` in px² and px⁴, each ``[...]``. Eq. 4's
    numerator is then ``tr + λ rot``, as :func:`flow_error2` gives it for one object."""
    d = jnp.asarray(observed) - jnp.asarray(generated)
    return jnp.sum(jnp.square(d[..., :2]), axis=(-2, -1)), jnp.sum(jnp.square(d[..., 2]), axis=-1)


def flow_error2(
    observed: jax.Array,
    generated: jax.Array,
    rot_weight: jax.Array | float = 1.0,
) -> jax.Array:
    """Eq. 4's numerator ``‖T_R − T_G‖²``, with an optional weight on the rotation channel (ours).

    ``Δδ_tr,x² + Δδ_tr,y² + λ Δδ_rot²``. ``λ = 1`` (default) is the paper's plain squared norm. Eq. 2's
    rotation is unnormalised (px², about ``r² sin θ`` for keypoints at radius r from their centroid), so with
    λ = 1 a turn of the object costs eq. 4 as much as a centroid shift of ``r² θ`` px: 18 px a degree for
    PickNPlace's mug (`experiments/rotation_scale.py`). ``λ = 1 / r²`` scores the turn by the arc ``r θ`` (px)
    its keypoints travel instead, in the translation's units; ``λ = 0`` ignores rotation.

    Args:
      observed, generated: ``[..., 3]`` δ-flow vectors (translation x, translation y, rotation); vectors of
        another length (e.g. ``[..., 2]`` translations alone) have no rotation channel and get the plain squared
        norm.
      rot_weight: ``λ >= 0``, a scalar or an array broadcastable to ``[...]``; may be traced.

    Returns:
      ``[...]`` in px².
    """
    d = jnp.asarray(observed) - jnp.asarray(generated)
    if d.shape[-1] != 3:
        return jnp.sum(jnp.square(d), axis=-1)
    return jnp.sum(jnp.square(d[..., :2]), axis=-1) + rot_weight * jnp.square(d[..., 2])


def flow_matching_reward(
    observed: jax.Array,
    generated: jax.Array,
    scale: jax.Array | float,
    rot_weight: jax.Array | float = 1.0,
) -> jax.Array:
    """Dense δ-flow matching reward, paper eq. 4.

    ``R_δ^t = 1 − clip(‖T_R^t − T_G^t‖² / C, 0, 1)`` (the norm weighted as :func:`flow_error2` says).

    Args:
      observed: ``[..., 3]`` observed (robot) δ-flow vector ``T_R^t`` (see :meth:`DeltaFlow.vector`).
      generated: ``[..., 3]`` generated δ-flow vector ``T_G^t``.
      scale: ``C > 0``, a scalar or an array broadcastable to ``[...]``; may be traced.
      rot_weight: ``λ`` of :func:`flow_error2` (1: the paper's eq. 4); may be traced.

    Returns:
      ``[...]`` reward in ``[0, 1]``; 1 for a perfect match.
    """
    return reward_from_error2(flow_error2(observed, generated, rot_weight), scale)


def reward_from_error2(err2: jax.Array, scale: jax.Array | float) -> jax.Array:
    """Eq. 4 from its numerator: ``1 − clip(err2 / C, 0, 1)`` for a squared δ-flow error ``err2 [...]`` (px², as
    :func:`flow_error2` gives it) and ``C > 0`` (may be traced). NumPy arrays in give the same values."""
    return 1.0 - jnp.clip(jnp.asarray(err2) / scale, 0.0, 1.0)


def motion_scale_factor(translation: jax.Array, ref_px: float) -> jax.Array:
    """C's per-episode factor (ours; ``FlowTaskConfig.flow_scale_ref_px``): ``(max(M, 1) / ref_px)²`` with M the
    largest ‖δ_tr^t‖ of a prior's translation ``[..., T, 2]`` (px), so that ``C · factor`` is the same share of
    the prior's image motion whatever the camera; ``1`` (shape ``[...]``) when ``ref_px`` (a static float) is 0."""
    translation = jnp.asarray(translation, jnp.float32)
    if ref_px <= 0:
        return jnp.ones(translation.shape[:-2], jnp.float32)
    motion = jnp.max(jnp.linalg.norm(translation, axis=-1), axis=-1)
    return jnp.square(jnp.maximum(motion, 1.0) / ref_px)


def soft_gate(gate: jax.Array, floor: jax.Array | float) -> jax.Array:
    """The weight of eq. 5's flow term under a task's flow gate (ours): ``gate + (1 − gate) · floor``, i.e. 1
    where the 0/1 ``gate [...]`` is open and ``floor`` (in [0, 1]; may be traced) where it is shut. ``floor = 0``:
    the gate as set; 1: no gate (the paper's eq. 5)."""
    gate = jnp.asarray(gate, jnp.float32)
    return gate + (1.0 - gate) * floor


def held_flow_term(r_delta: jax.Array, share: jax.Array | float) -> jax.Array:
    """What eq. 5's β multiplies while the subgoal holds, with a share of it paid for the hold itself (ours):
    ``share + (1 − share) · r_delta``, in [0, 1] for ``r_delta`` (eq. 4's R_δ, gated) and ``share`` in [0, 1]
    (may be traced). 0: the paper's eq. 5, where the subgoal pays α, no more than the approach term's
    supremum α(1 − tanh(τ · 0)), so a grasp is paid only through R_δ; ``share > 0`` pays holding it β · share
    more than hovering at the object, whatever the flow gate says."""
    return share + (1.0 - share) * jnp.asarray(r_delta)


DEFAULT_FLOW_SCALE = 2500.0
"""C of eq. 4 in px² at 480 × 480 (unpublished; ours: a δ-flow 50 px off scores 0), the default everywhere."""

TIME_ALIGNMENTS = ("episode", "subgoal", "progress")
"""How eq. 4 pairs agent step t with a prior frame (unpublished; ours, :func:`prior_frame`)."""


ONSET_CHANNELS = ("translation", "all")
"""Which of eq. 4's channels :func:`motion_onset` reads (ours): the centroid's translation, or all three."""


def motion_onset(prior_vec: jax.Array, threshold: jax.Array | float, channels: str = "translation") -> jax.Array:
    """First frame at which the prior's object has started to move (ours, for :func:`prior_frame`).

    ``onset = min{t : ‖T_G^t‖ ≥ threshold}``, with ``channels="translation"`` (the default) the norm of the
    translation (px), with ``"all"`` that of eq. 4's whole vector (translation px and rotation px²), or the last
    frame ``T − 1`` when the prior never reaches it.

    Why translation by default (measured, RESULTS.md, issue 5; ``experiments/prior_onset.py``, 32 demos a
    task): a generated flow's rotation channel (the mean cross product of eq. 2, px²) reads a few px² of sampling
    noise over a still object, so with all channels the 9900-step generator's priors "started" 9.8 (Pivoting),
    11.2 (PickNPlace), 4.7 (Opening) and 20.7 (Pouring) frames before the demos' first subgoal frame on average;
    with the translation alone 0.8 frames after to 3.7 before, never more than 5 before. Demo priors are anchored
    at their recorded subgoal frame instead (:func:`prior_frame`).

    Args:
      prior_vec: ``[..., T, 3]`` prior δ-flow vectors (:meth:`DeltaFlow.vector`); frame 0 is 0 by construction.
      threshold: px (ours: 4 px at 480 × 480); may be traced.
      channels: one of :data:`ONSET_CHANNELS` (static).

    Returns:
      ``[...]`` int32 frame index in ``[0, T − 1]``.
    """
    if channels not in ONSET_CHANNELS:
        raise ValueError(f"channels must be one of {', '.join(ONSET_CHANNELS)}, got {channels!r}")
    prior_vec = jnp.asarray(prior_vec)
    if channels == "translation":
        prior_vec = prior_vec[..., :2]
    horizon = prior_vec.shape[-2]
    moved = jnp.linalg.norm(prior_vec, axis=-1) >= threshold  # [..., T]
    frames = jnp.arange(horizon, dtype=jnp.int32)
    return jnp.min(jnp.where(moved, frames, horizon - 1), axis=-1).astype(jnp.int32)


def prior_frame(t: jax.Array, subgoal_t: jax.Array, anchor: jax.Array, horizon: int,
                alignment: str = "episode") -> jax.Array:
    """Prior frame that eq. 4 compares agent step ``t`` with (the time alignment; unpublished, ours).

    - ``"episode"``: frame ``min(t, T − 1)``, the demo's own clock.
    - ``"subgoal"``: the prior is replayed from its anchor (the demo's first subgoal frame where the dataset
      records it, else the prior's :func:`motion_onset`) at the agent's first subgoal step ``t_s``: frame
      ``min(anchor + t − t_s, T − 1)`` once the subgoal has held (``subgoal_t = t_s ≥ 0``), and
      ``min(t, anchor)`` before it. A grasp made later (or earlier) than the demo's is then scored against the
      demo's motion after its own grasp, not against frames the demo reached while the agent was still
      approaching; holding the object still after the grasp is not rewarded, since the replayed prior moves on.

    Args:
      t: ``[...]`` int agent step.
      subgoal_t: ``[...]`` int first step at which the subgoal held, −1 while it has not.
      anchor: ``[...]`` int prior frame that the agent's first subgoal step is paired with.
      horizon: T, prior frames (static).
      alignment: one of :data:`TIME_ALIGNMENTS` (static).

    Returns:
      ``[...]`` int32 frame index in ``[0, T − 1]``.
    """
    t = jnp.asarray(t, jnp.int32)
    if alignment == "episode":
        return jnp.minimum(t, horizon - 1)
    if alignment == "progress":
        raise ValueError("the progress alignment's frame depends on the observed flow: use progress_candidates")
    if alignment != "subgoal":
        raise ValueError(f"alignment must be one of {', '.join(TIME_ALIGNMENTS)}; got {alignment!r}")
    subgoal_t = jnp.asarray(subgoal_t, jnp.int32)
    anchor = jnp.asarray(anchor, jnp.int32)
    frame = jnp.where(subgoal_t >= 0, anchor + t - subgoal_t, jnp.minimum(t, anchor))
    return jnp.clip(frame, 0, horizon - 1).astype(jnp.int32)


def progress_candidates(t: jax.Array, subgoal_t: jax.Array, anchor: jax.Array, pointer: jax.Array, horizon: int,
                        window: int) -> jax.Array:
    """Prior frames the ``"progress"`` time alignment may pair agent step ``t`` with (unpublished, ours).

    The ``"subgoal"`` alignment replays the prior at the demo's tempo from the agent's first subgoal step, so a
    carry faster than the demo's is compared with frames it has already left behind: `experiments/flow_tempo.py`
    finds the expert run 2× fast keeps 0.28 of its R_δ. ``"progress"`` keeps a pointer into the prior that never
    goes back and never falls behind that replayed clock ``c_t = anchor + t − t_s``, and may run up to ``window``
    frames ahead of where it is, to whichever frame the observed δ-flow fits best (eq. 4's error; the env picks
    it). Motion along the demo's path faster than the demo is then paid, while holding the object still is not:
    the clock pushes the pointer on, as under ``"subgoal"``, once it has caught up with the motion made.

    - before the first subgoal step (``subgoal_t < 0``): ``min(t, anchor)``, as ``"subgoal"`` (every candidate);
    - from it on: ``lo … lo + window``, ``lo = max(pointer, c_t)``, the pointer being the frame chosen at t − 1.

    Args:
      t: ``[...]`` int agent step.
      subgoal_t: ``[...]`` int first step at which the subgoal held (this step's included), −1 while it has not.
      anchor: ``[...]`` int prior frame of the demo's first subgoal (:func:`prior_frame`'s).
      pointer: ``[...]`` int frame chosen at the previous step.
      horizon: T, prior frames (static).
      window: W ≥ 1, the most frames the pointer may run ahead of ``lo`` in one step (static).

    Returns:
      ``[..., W + 1]`` int32 candidate frames in ``[0, T − 1]``, in increasing order (a tie in eq. 4's error goes
      to the first, the smallest advance).
    """
    if int(window) < 1:
        raise ValueError(f"window must be >= 1, got {window!r}")
    t, subgoal_t, anchor, pointer = (jnp.asarray(x, jnp.int32) for x in (t, subgoal_t, anchor, pointer))
    steps = jnp.arange(window + 1, dtype=jnp.int32)
    lo = jnp.maximum(pointer, anchor + t - subgoal_t)
    frames = jnp.where((subgoal_t < 0)[..., None], jnp.minimum(t, anchor)[..., None], lo[..., None] + steps)
    return jnp.clip(frames, 0, horizon - 1).astype(jnp.int32)


def frame_match(observed: jax.Array, prior: jax.Array, frame: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Where along the prior an observed δ-flow lies: a diagnostic of the time alignment (ours, not the paper's).

    Eq. 4 scores the observed vector against one prior frame, the aligned one (:func:`prior_frame`). If the
    agent moves the object along the demo's path but faster or slower, some other frame matches it better; if it
    takes another path, none does. This tells the two apart.

    Args:
      observed: ``[..., 3]`` observed δ-flow vector ``T_R^t`` (:meth:`DeltaFlow.vector`).
      prior: ``[..., F, 3]`` the prior's δ-flow vectors, every frame.
      frame: ``[...]`` int aligned frame in ``[0, F − 1]``.

    Returns:
      ``(err_aligned, err_best, offset)``, each ``[...]``: ``‖T_R − T_G(frame)‖`` and ``min_j ‖T_R − T_G(j)‖``
      (square roots of eq. 4's numerator, so px at 480 × 480 for the translation channels), and
      ``j* − frame`` as float frames (> 0: the observed motion is ahead of the aligned frame; on a tie, the
      first best frame).
    """
    observed = jnp.asarray(observed)
    prior = jnp.asarray(prior)
    err2 = jnp.sum(jnp.square(prior - observed[..., None, :]), axis=-1)  # [..., F]
    frame = jnp.asarray(frame, jnp.int32)
    aligned = jnp.take_along_axis(err2, frame[..., None], axis=-1)[..., 0]
    best = jnp.argmin(err2, axis=-1).astype(jnp.int32)
    return (jnp.sqrt(aligned), jnp.sqrt(jnp.min(err2, axis=-1)), (best - frame).astype(jnp.float32))


def _as_bool(x: jax.Array | bool | float) -> jax.Array:
    """Bool view of a flag given as bool or 0/1 float (any nonzero value is True)."""
    return jnp.asarray(x) != 0


def reward_terms(
    d_grip: jax.Array,
    subgoal: jax.Array,
    success: jax.Array,
    r_delta: jax.Array,
    alpha: jax.Array | float = 0.25,
    beta: jax.Array | float = 0.75,
    tau: jax.Array | float = 10.0,
) -> dict[str, jax.Array]:
    """The hybrid reward of eq. 5, split into its terms for logging one by one.

    Args:
      d_grip: ``[...]`` gripper–object distance (m).
      subgoal: ``[...]`` bool or 0/1 float: the subgoal (grasp or contact) is reached.
      success: ``[...]`` bool or 0/1 float: the task is completed.
      r_delta: ``[...]`` flow matching reward of eq. 4.
      alpha, beta, tau: eq. 5's weights (paper: 0.25, 0.75, 10); may be traced.

    Returns:
      A dict of ``[...]`` arrays (broadcast shape of the inputs):
      ``reward/approach`` = ``α(1 − tanh(τ d_grip))`` where neither subgoal nor success, else 0;
      ``reward/subgoal`` = ``α`` where subgoal and not success, else 0;
      ``reward/flow`` = ``β r_δ`` where subgoal and not success, else 0;
      ``reward/success`` = 1 where success, else 0;
      ``reward/total`` = their sum = :func:`hybrid_reward`.
    """
    d_grip = jnp.asarray(d_grip)
    r_delta = jnp.asarray(r_delta)
    succ = _as_bool(success)
    sub = _as_bool(subgoal) & ~succ
    approach_on = ~succ & ~sub
    shape = jnp.broadcast_shapes(d_grip.shape, r_delta.shape, succ.shape, sub.shape)
    dtype = jnp.result_type(d_grip.dtype, r_delta.dtype, jnp.float32)
    zero = jnp.zeros(shape, dtype)
    approach = jnp.where(approach_on, alpha * (1.0 - jnp.tanh(tau * d_grip)), zero)
    subgoal_term = jnp.where(sub, alpha + zero, zero)
    flow = jnp.where(sub, beta * r_delta, zero)
    success_term = jnp.where(succ, 1.0 + zero, zero)
    total = approach + subgoal_term + flow + success_term
    return {
        "reward/approach": approach,
        "reward/subgoal": subgoal_term,
        "reward/flow": flow,
        "reward/success": success_term,
        "reward/total": total,
    }


def hybrid_reward(
    d_grip: jax.Array,
    subgoal: jax.Array,
    success: jax.Array,
    r_delta: jax.Array,
    alpha: jax.Array | float = 0.25,
    beta: jax.Array | float = 0.75,
    tau: jax.Array | float = 10.0,
) -> jax.Array:
    """Hybrid state-aware reward, paper eq. 5.

    ``r = 1`` if success; else ``α + β R_δ`` if the subgoal is reached; else ``α(1 − tanh(τ d_grip))``.

    Args:
      d_grip: ``[...]`` gripper–object distance (m).
      subgoal: ``[...]`` bool or 0/1 float (nonzero counts as reached).
      success: ``[...]`` bool or 0/1 float.
      r_delta: ``[...]`` flow matching reward (eq. 4).
      alpha, beta, tau: weights (paper: 0.25, 0.75, 10); may be traced.

    Returns:
      ``[...]`` reward (broadcast shape of the inputs).
    """
    d_grip = jnp.asarray(d_grip)
    approach = alpha * (1.0 - jnp.tanh(tau * d_grip))
    staged = jnp.where(_as_bool(subgoal), alpha + beta * jnp.asarray(r_delta), approach)
    return jnp.where(_as_bool(success), jnp.ones_like(staged), staged)
