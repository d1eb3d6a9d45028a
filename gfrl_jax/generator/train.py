"""Training and evaluation of the flow generator (rectified flow, :mod:`gfrl_jax.generator.model`).

Training (:func:`train_generator`): AdamW on the flow-matching loss

    ``L = Σ w (v_θ(x_t, t | kp0, image, text) − (x₁ − x₀))² / (2 Σ w)``,  ``x_t = (1 − t) x₀ + t x₁``,

with ``x₁`` the example's normalised trajectories (:func:`~gfrl_jax.generator.sampling.encode_targets`),
``x₀ ~ N(0, I)``, ``t ~ U[0, 1]`` and ``w`` the loss weights (the config's ``loss_mask``), i.e. a mean over the
supervised coordinates; plus, with ``summary_weight`` > 0 (ours, off by default), that weight times the motion
summary head's squared error against :func:`rigid_summary` of ``x₁`` (translation and rotation angle per output
frame, eqs. 1–2). A step draws ``batch`` training examples on device (uniformly; or, with ``task_balance`` > 0
(ours), first a task, weighted towards tasks with fewer examples, then one of its examples:
:func:`draw_examples`), a random phrasing of each one's task (:data:`~gfrl_jax.generator.text.INSTRUCTIONS`)
with each word hidden with probability ``word_dropout`` (ours, 0.25: an augmentation for unseen paraphrases,
RESULTS.md) and (ours) a random subset of
32, 64 or 128 of its keypoints (``point_counts``; the others are hidden from self-attention and the loss), so
one model serves every N of the envs. Steps run as compiled ``lax.scan`` chunks of ``log_every``; between chunks
the host logs ``metrics.csv``, advances the tqdm bar, and every ``ckpt_every`` steps writes an orbax checkpoint
of the whole :class:`TrainState` (step, parameters, EMA parameters, optimiser state, key) and
``loss_curve.png``. The batch of step s is drawn from ``fold_in(key, s)``, so a resumed run continues exactly as
the uninterrupted run would have (same batches, same parameters); rows of ``metrics.csv`` logged after the
checkpoint are dropped.

Evaluation (:func:`evaluate_generator`, :func:`flow_metrics`) on one split of the data, generated vs the
expert's true flow, in px of the 480 × 480 image:

* ``ade_px``: per example, the mean over frames 1 … T and points visible in the true flow of
  ``‖uv_gen − uv_true‖``; then the mean over examples that have a visible point. ``fde_px``: the same at frame T
  only. ``ade_all_px`` / ``fde_all_px``: over every point (the simulator's true (u, v) exists when occluded).
* ``delta_tr_px`` / ``delta_rot_px2``: the δ-flow (:func:`gfrl_jax.flow.delta_flow`, eqs. 1–2) errors as the
  envs see them: the true flow's δ-flow with its visibility mask (the demo-conditioned prior,
  :func:`gfrl_jax.demos.prior_from_flow`) against the generated flow's with every point visible; per example
  the mean over frames 1 … T of ``‖δ_tr,gen − δ_tr,true‖`` (px) and ``|δ_rot,gen − δ_rot,true|`` (px²), then
  the mean over examples. ``*_same_mask``: the generated δ-flow taken with the true mask too (the model's error
  alone, without the difference between the two masks).
* ``r_delta``: the flow-matching reward of eq. 4 (:func:`gfrl_jax.flow.flow_matching_reward`, scale ``C``) that
  the expert's own motion would earn with the generated flow as its prior: per example the mean over frames
  1 … T of ``1 − clip(‖T_true − T_gen‖² / C, 0, 1)`` with the two δ-flows of ``delta_tr_px``; 1 is a perfect
  prior. ``r_delta_no_rot``: the same with the rotation entry left out of both vectors, so the difference is
  what the rotation channel (px², eq. 2) costs. ``r_delta_same_mask``: the generated δ-flow taken with the true
  mask, as an env would score a generated flow on the points it sees at each step.
* ``rot_sign_agree``: per example, over frames 1 … T whose true rotation has ``|δ_rot| ≥ ROT_SIGN_MIN_PX2``, the
  fraction where the generated rotation (every point, as ``delta_rot_px2``) has the same sign; the mean over examples
  that have such a frame. A generator that turns the object the wrong way, or predicts a task's mean turn when
  its direction varies by scene, scores about 0.5; the no-motion reference scores 0.
* ``static/*``: the same metrics for a reference that predicts no motion (every point stays at its first-frame
  position), so a figure can be read against the error of not generating at all.
* ``oracle/*``: the same metrics for the true (u, v) of every point taken as the generated flow: a perfect
  generator. Its ADE is 0; its δ-flow errors and ``r_delta`` < 1 are what the difference between the masks alone
  costs (the generator predicts every point, the envs observe the visible ones), a ceiling for any generator.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import os
import time
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from gfrl_jax import flow as gflow
from gfrl_jax.generator import text as gtext
from gfrl_jax.generator.data import EMBODIMENTS, GeneratorData
from gfrl_jax.generator.model import FlowGenerator, GeneratorConfig, init_params, param_count
from gfrl_jax.generator.sampling import encode_targets, sample_batches
from gfrl_jax.generator.text import DEFAULT_WORD_DROPOUT

CSV_FIELDS = ("step", "loss", "grad_norm", "lr", "steps_per_s", "elapsed_s")
METRIC_KEYS = ("ade_px", "fde_px", "ade_all_px", "fde_all_px", "delta_tr_px", "delta_rot_px2",
               "delta_tr_px_same_mask", "delta_rot_px2_same_mask", "r_delta", "r_delta_no_rot",
               "r_delta_same_mask", "rot_sign_agree")
ROT_SIGN_MIN_PX2 = 25.0
"""Frames whose true δ-flow rotation is at least this large (px², eq. 2) count for ``rot_sign_agree``."""
COUNTED = {"ade_px": "ade_count", "fde_px": "fde_count", "rot_sign_agree": "rot_sign_count"}
"""Metrics averaged only over the examples whose count (second name) is positive."""
REFERENCES = {
    "static/": lambda true: true[:, :1, :, :2],  # no motion: every point stays where it starts
    "oracle/": lambda true: true[..., :2],  # a perfect generator: the true (u, v) of every point
}
"""The reference predictors :func:`evaluate_generator` scores beside the model, by metric prefix (module
docstring): each maps the true flows ``[B, T + 1, N, 3]`` to its flows, ``[B, T + 1, N, 2]`` or broadcastable."""
EMA_WARMUP = 10.0
TARGET_CHUNK = 2048


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Optimisation settings (hashable: they key the compiled training chunk).

    Attributes:
      steps: total optimiser steps (the learning-rate schedule's length).
      batch: examples per step.
      lr: peak learning rate of AdamW.
      weight_decay: AdamW's decoupled weight decay.
      warmup: linear warm-up steps (clamped to ``steps // 2``), then cosine decay to ``lr · final_lr_frac``.
      final_lr_frac: the schedule's end value as a fraction of ``lr``.
      clip: global gradient-norm clip.
      ema_decay: decay of the parameters' exponential moving average (evaluated and shipped; 0 = off), with
        the usual warm-up ``min(decay, (1 + s) / (10 + s))``.
      point_counts: keypoint subset sizes drawn per example (capped at the data's N); empty: all points.
      word_dropout: probability that each word of an example's instruction is hidden from the text encoder
        (ours; at least one word is always kept). An augmentation for unseen paraphrases: the model cannot
        lean on one word or one phrasing's exact words. 0 = off (runs saved before the field existed).
      task_balance: how a step's examples are spread over the data's tasks (ours): a task is drawn with
        probability ∝ ``n_k^(1 − task_balance)`` (``n_k``: its training examples), then one of its examples
        uniformly. 0: every example equally likely (the default, and runs saved before the field existed);
        1: every task equally likely, so a task with few examples is drawn as often as one with many.
      text_dropout: probability that an example's whole instruction is hidden (ours; as classifier-free
        guidance's condition dropout, without the guidance). Word dropout always keeps a word, so a model trained
        with it alone never sees a blank or an unfamiliar instruction, and measured (RESULTS.md, issue 5) the
        18 000-step generator then folds Folding's cloth along a random diagonal: its read of the layout in the
        picture goes through the word tokens. 0 = off (the default, and runs saved before the field existed);
        not yet measured in training.
    """

    steps: int = 20000
    batch: int = 128
    lr: float = 3e-4
    weight_decay: float = 0.01
    warmup: int = 500
    final_lr_frac: float = 0.1
    clip: float = 1.0
    ema_decay: float = 0.999
    point_counts: tuple[int, ...] = (32, 64, 128)
    word_dropout: float = DEFAULT_WORD_DROPOUT
    task_balance: float = 0.0
    text_dropout: float = 0.0

    def __post_init__(self) -> None:
        for name in ("steps", "batch"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if not float(self.lr) > 0 or not float(self.clip) > 0:
            raise ValueError(f"lr and clip must be > 0, got {self.lr!r}, {self.clip!r}")
        if not 0.0 <= float(self.ema_decay) < 1.0 or not 0.0 <= float(self.final_lr_frac) <= 1.0:
            raise ValueError(f"ema_decay must be in [0, 1) and final_lr_frac in [0, 1]; got {self.ema_decay!r}, "
                             f"{self.final_lr_frac!r}")
        if self.warmup < 0 or float(self.weight_decay) < 0:
            raise ValueError(f"warmup and weight_decay must be >= 0, got {self.warmup!r}, {self.weight_decay!r}")
        if any((not isinstance(c, int)) or c <= 0 for c in self.point_counts):
            raise ValueError(f"point_counts must be positive ints, got {self.point_counts!r}")
        if not 0.0 <= float(self.word_dropout) < 1.0:
            raise ValueError(f"word_dropout must be in [0, 1), got {self.word_dropout!r}")
        if not 0.0 <= float(self.text_dropout) < 1.0:
            raise ValueError(f"text_dropout must be in [0, 1), got {self.text_dropout!r}")
        if not 0.0 <= float(self.task_balance) <= 1.0:
            raise ValueError(f"task_balance must be in [0, 1] (0: examples uniformly, 1: tasks uniformly), got "
                             f"{self.task_balance!r}")


@flax.struct.dataclass
class TrainState:
    """Everything a training run carries between steps (and checkpoints).

    Attributes:
      step: int32 optimiser steps done.
      params: the generator's parameters.
      ema: their exponential moving average.
      opt_state: AdamW's state.
      key: the run's PRNG key (step s draws from ``fold_in(key, s)``).
    """

    step: jax.Array
    params: Any
    ema: Any
    opt_state: Any
    key: jax.Array


@flax.struct.dataclass
class DeviceData:
    """The training split on device, in the model's layout.

    Attributes:
      image: ``[D, S, S, 3]`` float16 first frames.
      kp0: ``[D, N, 2]`` initial keypoints (px).
      target: ``[D, N, F − 1, 2]`` normalised trajectories ``x₁``.
      weight: ``[D, N, F − 1]`` loss weights.
      task: ``[D]`` int32 task index.
      text_ids: ``[K, R, W, G]`` token ids of each task's training phrasings.
      text_count: ``[K]`` phrasings per task.
      task_rows: ``[D]`` int32 row indices sorted by task (stable), so task k's rows are
        ``task_rows[task_start[k] : task_start[k] + task_size[k]]``.
      task_start: ``[K]`` int32 first position of each task in ``task_rows``.
      task_size: ``[K]`` int32 training examples per task.
    """

    image: jax.Array
    kp0: jax.Array
    target: jax.Array
    weight: jax.Array
    task: jax.Array
    text_ids: jax.Array
    text_count: jax.Array
    task_rows: jax.Array
    task_start: jax.Array
    task_size: jax.Array


def _check_data(cfg: GeneratorConfig, data: GeneratorData) -> None:
    if data.horizon != cfg.horizon:
        raise ValueError(f"the data's flows have T = {data.horizon} steps, the config's horizon is {cfg.horizon}")
    if data.image.shape[1:3] != (cfg.image_size, cfg.image_size):
        raise ValueError(f"the data's frames are {data.image.shape[1:3]}, the config's image_size is "
                         f"{cfg.image_size}; rebuild the dataset with image_size={cfg.image_size}")
    if data.image.shape[-1] != cfg.image_channels:
        raise ValueError(f"the data's frames have {data.image.shape[-1]} channels, the config takes "
                         f"{cfg.image_channels}; rebuild the dataset with object_crop={cfg.object_crop}")


def device_data(cfg: GeneratorConfig, data: GeneratorData) -> DeviceData:
    """The training split of ``data`` on device (:class:`DeviceData`)."""
    _check_data(cfg, data)
    train = data.select("train")
    if train.size == 0:
        raise ValueError("the data's training split is empty")
    targets, weights = [], []
    for s in range(0, train.size, TARGET_CHUNK):  # chunks: the float32 flows of all frames need not fit at once
        x1, w = encode_targets(cfg, jnp.asarray(train.flow[s:s + TARGET_CHUNK], jnp.float32))
        targets.append(x1)
        weights.append(w)
    target, weight = jnp.concatenate(targets), jnp.concatenate(weights)
    ids, count = data.text_table(cfg.max_words, cfg.grams, cfg.text_buckets)
    task = np.asarray(train.task, np.int32)
    size = np.bincount(task, minlength=len(data.tasks)).astype(np.int32)
    start = (np.cumsum(size) - size).astype(np.int32)
    return DeviceData(image=jnp.asarray(train.image, jnp.float16), kp0=jnp.asarray(train.kp0, jnp.float32),
                      target=target, weight=weight, task=jnp.asarray(task),
                      text_ids=jnp.asarray(ids), text_count=jnp.asarray(count),
                      task_rows=jnp.asarray(np.argsort(task, kind="stable").astype(np.int32)),
                      task_start=jnp.asarray(start), task_size=jnp.asarray(size))


def schedule(opt: OptimConfig) -> optax.Schedule:
    """Linear warm-up to ``lr``, then cosine decay to ``lr · final_lr_frac`` at ``steps``."""
    warmup = min(opt.warmup, opt.steps // 2)
    return optax.warmup_cosine_decay_schedule(0.0, opt.lr, warmup, max(opt.steps, warmup + 1),
                                              opt.lr * opt.final_lr_frac)


def optimizer(opt: OptimConfig) -> optax.GradientTransformation:
    """Gradient clipping, then AdamW on :func:`schedule`."""
    return optax.chain(optax.clip_by_global_norm(opt.clip),
                       optax.adamw(schedule(opt), weight_decay=opt.weight_decay))


def init_state(cfg: GeneratorConfig, opt: OptimConfig, key: jax.Array) -> TrainState:
    """A fresh :class:`TrainState` from ``key``."""
    k_init, k_run = jax.random.split(key)
    params = init_params(cfg, k_init)
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, ema=jax.tree_util.tree_map(jnp.copy, params),
                      opt_state=optimizer(opt).init(params), key=k_run)


def _point_subset(key: jax.Array, b: int, n: int, counts: tuple[int, ...]) -> jax.Array:
    """``[B, N]`` bool: a uniformly random subset of ``min(c, N)`` points per example, c drawn from ``counts``."""
    if not counts:
        return jnp.ones((b, n), bool)
    k_c, k_p = jax.random.split(key)
    sizes = jnp.minimum(jnp.asarray(counts, jnp.int32), n)[jax.random.randint(k_c, (b,), 0, len(counts))]
    rank = jnp.argsort(jnp.argsort(jax.random.uniform(k_p, (b, n)), axis=1), axis=1)
    return rank < sizes[:, None]


def draw_examples(key: jax.Array, dd: DeviceData, b: int, task_balance: float) -> jax.Array:
    """``[B]`` int32 training rows of one batch (:class:`OptimConfig` ``task_balance``): uniformly over the rows
    when it is 0 (a static value, so such runs keep their draws), else a task with probability
    ``∝ n_k^(1 − task_balance)`` (tasks without examples never), then a uniform row of that task."""
    if task_balance == 0:
        return jax.random.randint(key, (b,), 0, dd.task.shape[0])
    k_task, k_row = jax.random.split(key)
    n = dd.task_size.astype(jnp.float32)
    logits = jnp.where(n > 0, (1.0 - task_balance) * jnp.log(jnp.maximum(n, 1.0)), -jnp.inf)
    task = jax.random.categorical(k_task, logits, shape=(b,))
    pos = jnp.floor(jax.random.uniform(k_row, (b,)) * dd.task_size[task]).astype(jnp.int32)
    pos = jnp.minimum(pos, dd.task_size[task] - 1)  # u·n rounds to n only at u → 1 in float32
    return dd.task_rows[dd.task_start[task] + pos]


def drop_words(key: jax.Array, ids: jax.Array, rate: float) -> jax.Array:
    """``ids`` ``[B, W, G]`` with each present word zeroed (padding) with probability ``rate``; an example
    whose every word would go keeps them all."""
    present = ids[..., 0] > 0
    kept = present & (jax.random.uniform(key, present.shape) >= rate)
    kept = jnp.where(jnp.any(kept, axis=-1, keepdims=True), kept, present)
    return ids * kept[..., None].astype(ids.dtype)


def drop_texts(key: jax.Array, ids: jax.Array, rate: float) -> jax.Array:
    """``ids`` ``[B, W, G]`` with each example's whole instruction zeroed (padding: no words) with probability
    ``rate`` (``OptimConfig.text_dropout``)."""
    kept = jax.random.uniform(key, ids.shape[:1]) >= rate
    return ids * kept[:, None, None].astype(ids.dtype)


def rigid_summary(x: jax.Array, kp0: jax.Array, weight: jax.Array,
                  traj_scale_px: float) -> tuple[jax.Array, jax.Array]:
    """The rigid motion summary of normalised trajectories per output frame (the auxiliary target of
    ``GeneratorConfig.summary_weight``; ours, the quantities of eqs. 1–2 in the model's units).

    With ``r_i = kp0_i / traj_scale_px`` and, per frame, weights ``w_i`` and centroid ``c = Σ w r / Σ w``: the
    translation ``τ = Σ w x / Σ w`` (eq. 1) and the least-squares small-angle rotation of the displacements
    about the centroid, ``θ = Σ w (r − c) × (x − τ) / Σ w |r − c|²`` (2-D cross product ``a_u b_v − a_v b_u``;
    eq. 2's rotation has the opposite sign). A rigid in-plane turn by angle ``a`` (from the u axis towards the
    v axis) with shift ``s`` gives ``τ = s`` and ``θ = sin a`` exactly. ``θ`` is kept scale-free rather than as a
    displacement (``θ ρ``): on the Pouring demos ``τ`` reaches 2.2 (220 px) while ``θ ρ`` stays below 0.2, and
    the head would then learn the carry alone (``θ`` is about 0.55 rms at the pour).

    Args:
      x: ``[B, N, F − 1, 2]`` displacements from each point's initial position (``traj_scale_px`` px units).
      kp0: ``[B, N, 2]`` initial points (px).
      weight: ``[B, N, F − 1]`` point weights (0: not counted).

    Returns:
      ``summary [B, F − 1, 3]`` (``τ_u, τ_v, θ``) and ``valid [B, F − 1]`` (1 where some point counts and
      they are not all at one place; the summary is 0 elsewhere).
    """
    # eqs. 1–2 on the positions in the model's units, frame 0 the initial points (weight 1, so w^t = weight^t)
    r = kp0 / traj_scale_px  # [B, N, 2]
    points = jnp.concatenate([r[:, None], r[:, None] + jnp.moveaxis(x, 2, 1)], axis=1)  # [B, F, N, 2]
    w = jnp.moveaxis(weight, 2, 1)  # [B, F-1, N]
    df = gflow.delta_flow(points, jnp.concatenate([jnp.ones_like(w[:, :1]), w], axis=1))
    tau, rot = df.translation[:, 1:], df.rotation[:, 1:]  # eq. 2's rotation: −Σ w (r − c) × (x − τ) / Σ w
    c = (df.centroid - df.translation)[:, 1:]  # the reference centroid per frame [B, F-1, 2]
    sw = jnp.sum(w, axis=-1)
    spread = jnp.sum(w * jnp.sum(jnp.square(r[:, None] - c[:, :, None]), axis=-1), axis=-1)  # Σ w |r − c|²
    valid = (sw > 0) & (spread > 1e-12)
    theta = -rot * sw / jnp.where(valid, spread, 1.0)
    summary = jnp.concatenate([tau, theta[..., None]], axis=-1)
    return jnp.where(valid[..., None], summary, 0.0), valid.astype(x.dtype)


def loss_fn(params, cfg: GeneratorConfig, opt: OptimConfig, dd: DeviceData, key: jax.Array) -> jax.Array:
    """The flow-matching loss (module docstring) of one random batch of ``opt.batch`` examples; with
    ``cfg.summary_weight`` > 0 plus that weight times the summary head's squared error against
    :func:`rigid_summary` of the example's flow (all its points), halved and averaged like the flow loss."""
    k_idx, k_phr, k_pts, k_t, k_noise = jax.random.split(key, 5)
    b = opt.batch
    idx = draw_examples(k_idx, dd, b, opt.task_balance)
    task = dd.task[idx]
    phrasing = jax.random.randint(k_phr, (b,), 0, dd.text_count[task])
    x1, w_all = dd.target[idx], dd.weight[idx]
    keep = _point_subset(k_pts, b, x1.shape[1], opt.point_counts)
    w = w_all * keep[..., None]
    t = jax.random.uniform(k_t, (b,))
    x0 = jax.random.normal(k_noise, x1.shape)
    tt = t[:, None, None, None]
    xt = (1.0 - tt) * x0 + tt * x1
    text = dd.text_ids[task, phrasing]
    if opt.word_dropout > 0:  # a static config value; its key is folded in so the other draws stay as they were
        text = drop_words(jax.random.fold_in(k_phr, 1), text, opt.word_dropout)
    if opt.text_dropout > 0:  # static too, with a key of its own
        text = drop_texts(jax.random.fold_in(k_phr, 2), text, opt.text_dropout)
    kp0, image = dd.kp0[idx], dd.image[idx].astype(jnp.float32)
    head = cfg.summary_weight > 0  # static: the config is hashed into the jit
    out = FlowGenerator(cfg).apply(params, xt, t, kp0, image, text, keep, with_summary=head)
    v, pred = out if head else (out, None)
    err = jnp.sum(jnp.square(v - (x1 - x0)), axis=-1)  # [B, N, F-1]
    loss = jnp.sum(w * err) / (2.0 * jnp.maximum(jnp.sum(w), 1.0))
    if head:
        target, valid = rigid_summary(x1, kp0, w_all, cfg.traj_scale_px)
        s_err = jnp.sum(jnp.square(pred - target), axis=-1)  # [B, F-1]
        loss = loss + cfg.summary_weight * jnp.sum(valid * s_err) / (2.0 * jnp.maximum(jnp.sum(valid), 1.0))
    return loss


CHUNK_COMPILER_OPTIONS = {"xla_backend_optimization_level": 3}
"""XLA's default backend optimisation, given to the training chunk's compile so that it holds even where
``XLA_FLAGS`` lowers it for the whole process (the test suite does, tests/conftest.py: most of its programs run a
few steps, and compile a third sooner unoptimised). The chunk is the one program here that runs thousands of times:
on the 2-core CPU (2026-12-24) a tiny generator trained at 6.3 steps/s unoptimised and 47.7 optimised, and its
first chunk (compile included) took 17.2 s and 26.5 s. On the GPU it is XLA's default anyway (the H200 run of
2026-12-24 20:48 UTC trained with it at 113 steps/s)."""


@functools.lru_cache(maxsize=8)
def chunk_fn(cfg: GeneratorConfig, opt: OptimConfig, length: int):
    """Jitted ``fn(state, dd) -> (state, metrics)``: ``length`` training steps in a ``lax.scan``; ``metrics``
    holds the chunk's mean ``loss`` and ``grad_norm`` and the last step's ``lr``. Cached per arguments."""
    tx, sched = optimizer(opt), schedule(opt)

    def chunk(state: TrainState, dd: DeviceData):
        def step(state: TrainState, _):
            key = jax.random.fold_in(state.key, state.step)
            loss, grads = jax.value_and_grad(loss_fn)(state.params, cfg, opt, dd, key)
            updates, opt_state = tx.update(grads, state.opt_state, state.params)
            params = optax.apply_updates(state.params, updates)
            s = state.step.astype(jnp.float32)
            decay = jnp.minimum(opt.ema_decay, (1.0 + s) / (EMA_WARMUP + s))
            ema = jax.tree_util.tree_map(lambda e, p: decay * e + (1.0 - decay) * p, state.ema, params)
            new = state.replace(step=state.step + 1, params=params, ema=ema, opt_state=opt_state)
            return new, {"loss": loss, "grad_norm": optax.global_norm(grads), "lr": sched(state.step)}

        state, m = jax.lax.scan(step, state, None, length=length)
        return state, {"loss": jnp.mean(m["loss"]), "grad_norm": jnp.mean(m["grad_norm"]), "lr": m["lr"][-1]}

    return jax.jit(chunk, donate_argnums=0, compiler_options=CHUNK_COMPILER_OPTIONS)


def _ckpt_manager(run_dir: str):
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(os.path.abspath(os.path.join(run_dir, "checkpoints")),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True))


def save_checkpoint(run_dir: str, state: TrainState) -> int:
    """Writes ``state`` as the checkpoint of its step; returns the step."""
    import orbax.checkpoint as ocp

    step = int(jax.device_get(state.step))
    mgr = _ckpt_manager(run_dir)
    mgr.save(step, args=ocp.args.StandardSave(state))
    mgr.wait_until_finished()
    mgr.close()
    return step


def latest_step(run_dir: str) -> int | None:
    """The step of ``run_dir``'s latest checkpoint (None: none yet)."""
    mgr = _ckpt_manager(run_dir)
    step = mgr.latest_step()
    mgr.close()
    return step


def restore_checkpoint(run_dir: str, template: TrainState) -> TrainState:
    """The latest checkpoint of ``run_dir`` in the structure of ``template``."""
    import orbax.checkpoint as ocp

    mgr = _ckpt_manager(run_dir)
    step = mgr.latest_step()
    if step is None:
        mgr.close()
        raise FileNotFoundError(f"no generator checkpoint in {run_dir}/checkpoints")
    state = mgr.restore(step, args=ocp.args.StandardRestore(template))
    mgr.close()
    return state


def _run_config(cfg: GeneratorConfig, opt: OptimConfig, seed: int, data: GeneratorData) -> dict:
    return {"generator": dataclasses.asdict(cfg), "optim": dataclasses.asdict(opt), "seed": seed,
            "data": {"sources": list(data.sources), "source_env": list(data.source_env), "tasks": list(data.tasks),
                     "train": int(np.sum(data.split == 0)), "heldout": int(np.sum(data.split == 1)),
                     "num_points": data.num_points}}


def save_untrained(run_dir: str, cfg: GeneratorConfig | None = None, seed: int = 0) -> str:
    """Writes a run folder holding an untrained generator (its initial weights; ``cfg`` None: the default
    architecture) that :func:`load_generator` and ``--prior generator`` read like a trained one: for speed
    measurements, whose timing does not depend on the weights. Returns ``run_dir``."""
    cfg = GeneratorConfig() if cfg is None else cfg
    opt = OptimConfig()
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"generator": dataclasses.asdict(cfg), "optim": dataclasses.asdict(opt), "seed": seed,
                   "untrained": True}, f, indent=2)
    save_checkpoint(run_dir, init_state(cfg, opt, jax.random.PRNGKey(seed)))
    return run_dir


def _configs_from_json(saved: dict) -> tuple[GeneratorConfig, OptimConfig]:
    optim = dict(saved["optim"])
    optim["point_counts"] = tuple(optim["point_counts"])
    optim.setdefault("word_dropout", 0.0)  # runs saved before word dropout existed trained without it
    optim.setdefault("task_balance", 0.0)  # and before the task-balanced draw, drew examples uniformly
    optim.setdefault("text_dropout", 0.0)  # and before the instruction dropout, always saw an instruction
    generator = dict(saved["generator"])
    generator.setdefault("pool", "mean")  # runs saved before the attention pool existed pooled by the mean
    generator.setdefault("summary_weight", 0.0)  # and before the summary head, trained without one
    generator.setdefault("object_crop", False)  # and before the object crop, saw the frame alone
    generator.setdefault("stem", "patch")  # and before the conv stem, cut patches
    return GeneratorConfig(**generator), OptimConfig(**optim)


def load_generator(run_dir: str, ema: bool = True, sample_average: int = 0,
                   sample_temperature: float | None = None) -> tuple[Any, GeneratorConfig]:
    """``(params, cfg)`` of the latest checkpoint of a training run (the EMA parameters unless ``ema=False``), or
    of a folder written by :func:`~gfrl_jax.generator.export.export_generator` (EMA weights only).

    ``sample_average`` (> 0) and ``sample_temperature`` (not None) replace the saved config's sampler settings
    (:class:`~gfrl_jax.generator.model.GeneratorConfig`); they do not touch the weights."""
    from gfrl_jax.generator import export

    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir!r} is not a generator folder (from `gfrl train-generator` or "
                                f"`gfrl export-generator`): no config.json")
    with open(path) as f:
        saved = json.load(f)
    cfg, opt = _configs_from_json(saved)
    if sample_average:
        cfg = dataclasses.replace(cfg, sample_average=sample_average)
    if sample_temperature is not None:
        cfg = dataclasses.replace(cfg, sample_temperature=sample_temperature)
    if export.is_exported(run_dir):
        if not ema:
            raise ValueError(f"{run_dir!r} is an export: it holds the EMA weights only (ema=True)")
        return export.read_weights(run_dir, init_params(cfg, jax.random.PRNGKey(0))), cfg
    state = restore_checkpoint(run_dir, init_state(cfg, opt, jax.random.PRNGKey(saved["seed"])))
    return (state.ema if ema else state.params), cfg


def _read_rows(path: str, upto: int) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [r for r in csv.DictReader(f) if int(r["step"]) <= upto]


def _write_rows(path: str, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        w.writerows(rows)


def plot_loss(rows: list[dict], path: str) -> str:
    """``loss`` against ``step`` (log scale) from ``metrics.csv`` rows; writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([int(r["step"]) for r in rows], [float(r["loss"]) for r in rows])
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("flow-matching loss")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def train_generator(
    cfg: GeneratorConfig,
    data: GeneratorData,
    run_dir: str,
    steps: int = 20000,
    batch: int = 128,
    lr: float = 3e-4,
    resume: bool = False,
    progress: bool = True,
    seed: int = 0,
    log_every: int = 100,
    ckpt_every: int = 1000,
    max_wall_s: float = 0.0,
    **optim: Any,
) -> dict[str, Any]:
    """Trains (or resumes) a flow generator on the training split of ``data`` (module docstring).

    Args:
      cfg: the generator's config; ``data`` must match its horizon and image size.
      data: :class:`~gfrl_jax.generator.data.GeneratorData` (its ``split == 0`` rows train).
      run_dir: output folder: ``config.json``, ``metrics.csv``, ``loss_curve.png``, ``checkpoints/``,
        ``summary.json``.
      steps, batch, lr: optimiser steps, batch size and peak learning rate.
      resume: continue the run in ``run_dir`` from its latest checkpoint (the configs must match).
      progress: show a tqdm bar.
      seed: the run's seed (initialisation and every batch).
      log_every: steps per compiled chunk and ``metrics.csv`` row; divides ``steps`` and ``ckpt_every``.
      ckpt_every: steps between checkpoints (the last step is always checkpointed).
      max_wall_s: if > 0, stop after the first chunk that ends this many seconds after the call began
        (compilation included), checkpoint there and return; ``resume=True`` later continues to ``steps`` with
        the same schedule, bit for bit as an unbroken run. 0: no limit.
      optim: further :class:`OptimConfig` fields (``weight_decay``, ``warmup``, ``ema_decay``,
        ``point_counts``, ...).

    Returns:
      The summary (also ``summary.json``): steps (the run's target), ``steps_done`` and ``out_of_time``
      (stopped by ``max_wall_s`` before ``steps``), first and last logged loss, parameter count, seconds,
      steps/s after the first chunk, the first chunk's seconds (compile included), the run directory; and,
      not in the JSON, ``"state"``: the final :class:`TrainState`.
    """
    opt = OptimConfig(steps=steps, batch=batch, lr=lr, **optim)
    if log_every <= 0 or steps % log_every or ckpt_every <= 0 or ckpt_every % log_every:
        raise ValueError(f"log_every must divide steps ({steps}) and ckpt_every ({ckpt_every}); got {log_every}")
    if not max_wall_s >= 0.0:
        raise ValueError(f"max_wall_s must be >= 0 (0: no limit); got {max_wall_s!r}")
    cfg_path = os.path.join(run_dir, "config.json")
    run_cfg = _run_config(cfg, opt, seed, data)
    if resume:
        if not os.path.exists(cfg_path):
            raise FileNotFoundError(f"resume: no generator run at {run_dir} (missing config.json)")
        with open(cfg_path) as f:
            saved = json.load(f)
        old_cfg, old_opt = _configs_from_json(saved)
        if (old_cfg, old_opt, saved["seed"]) != (cfg, opt, seed):
            diff = [f"{k}: saved {v!r}, given {getattr(new, k)!r}" for old, new in ((old_cfg, cfg), (old_opt, opt))
                    for k, v in dataclasses.asdict(old).items() if v != dataclasses.asdict(new)[k]]
            if saved["seed"] != seed:
                diff.append(f"seed: saved {saved['seed']}, given {seed}")
            raise ValueError(f"resume: {run_dir} was trained with other settings ({'; '.join(diff)}); "
                             "pass the saved values to resume it")
    elif os.path.exists(os.path.join(run_dir, "checkpoints")):
        raise FileExistsError(f"{run_dir} already holds a generator run; pass resume=True or pick another run_dir")
    os.makedirs(run_dir, exist_ok=True)
    with open(cfg_path, "w") as f:
        json.dump(run_cfg, f, indent=2)

    t_start = time.time()
    dd = device_data(cfg, data)
    state = init_state(cfg, opt, jax.random.PRNGKey(seed))
    if resume:
        state = restore_checkpoint(run_dir, state)
    # Fresh and restored states committed to one device alike: a resumed run then reuses the compiled chunk.
    state = jax.device_put(state, jax.sharding.SingleDeviceSharding(jax.devices()[0]))
    start = int(jax.device_get(state.step))
    csv_path = os.path.join(run_dir, "metrics.csv")
    rows = _read_rows(csv_path, start)
    _write_rows(csv_path, rows)
    chunk = chunk_fn(cfg, opt, log_every)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, initial=start, desc="generator", unit="step")
    first_chunk_s, t_run, steps_run = None, None, 0
    step, out_of_time = start, False
    while step < steps and not out_of_time:
        t0 = time.time()
        state, m = chunk(state, dd)
        m = jax.device_get(m)
        step += log_every
        dt = time.time() - t0
        if first_chunk_s is None:
            first_chunk_s, t_run = dt, time.time()
        else:
            steps_run += log_every
        rate = steps_run / max(time.time() - t_run, 1e-9) if steps_run else log_every / dt
        rows.append({"step": step, "loss": float(m["loss"]), "grad_norm": float(m["grad_norm"]),
                     "lr": float(m["lr"]), "steps_per_s": round(rate, 2), "elapsed_s": round(time.time() - t_start, 2)})
        with open(csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=CSV_FIELDS).writerow(rows[-1])
        if bar is not None:
            bar.update(log_every)
            bar.set_postfix(loss=f"{float(m['loss']):.4f}")
        out_of_time = max_wall_s > 0 and step < steps and time.time() - t_start >= max_wall_s
        if step % ckpt_every == 0 or step >= steps or out_of_time:
            save_checkpoint(run_dir, state)
            plot_loss(rows, os.path.join(run_dir, "loss_curve.png"))
    if bar is not None:
        bar.close()
    summary = {
        "steps": steps,
        "steps_done": step,
        "out_of_time": out_of_time,
        "resumed_from": start if resume else None,
        "loss_first": float(rows[0]["loss"]) if rows else None,
        "loss_last": float(rows[-1]["loss"]) if rows else None,
        "params": param_count(state.params),
        "seconds": round(time.time() - t_start, 2),
        "first_chunk_s": None if first_chunk_s is None else round(first_chunk_s, 2),
        "steps_per_s": float(rows[-1]["steps_per_s"]) if rows else None,  # a resumed run reads rows back as text
        "run_dir": run_dir,
    }
    with open(os.path.join(run_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    summary["state"] = state
    return summary


# ---- evaluation -------------------------------------------------------------------------------------------------


def flow_metrics(gen_uv: jax.Array, true_flow: jax.Array,
                 flow_scale: jax.Array | float = gflow.DEFAULT_FLOW_SCALE) -> dict[str, jax.Array]:
    """Per-example errors of generated flows (module docstring): ``gen_uv [B, T + 1, N, 2]`` px against
    ``true_flow [B, T + 1, N, 3]`` (u, v, visible); ``flow_scale``: eq. 4's C (px², the envs' default). Returns
    ``[B]`` arrays for :data:`METRIC_KEYS`, plus the counts ``ade_count`` / ``fde_count`` of visible (frame,
    point) entries behind ``ade_px`` / ``fde_px`` and ``rot_sign_count`` of the frames behind ``rot_sign_agree``."""
    gen = jnp.asarray(gen_uv, jnp.float32)
    true = jnp.asarray(true_flow, jnp.float32)
    vis = (true[..., 2] > 0.5).astype(jnp.float32)  # [B, T+1, N]
    err = jnp.linalg.norm(gen - true[..., :2], axis=-1)  # [B, T+1, N]
    e, v = err[:, 1:], vis[:, 1:]
    ade_count, fde_count = jnp.sum(v, axis=(1, 2)), jnp.sum(v[:, -1], axis=1)
    out = {
        "ade_px": jnp.sum(e * v, axis=(1, 2)) / jnp.maximum(ade_count, 1.0),
        "fde_px": jnp.sum(e[:, -1] * v[:, -1], axis=1) / jnp.maximum(fde_count, 1.0),
        "ade_all_px": jnp.mean(e, axis=(1, 2)),
        "fde_all_px": jnp.mean(e[:, -1], axis=1),
        "ade_count": ade_count,
        "fde_count": fde_count,
    }
    ref = gflow.delta_flow(true[..., :2], vis)
    for suffix, mask in (("", None), ("_same_mask", vis)):
        g = gflow.delta_flow(gen, mask)
        out[f"delta_tr_px{suffix}"] = jnp.mean(jnp.linalg.norm(g.translation - ref.translation, axis=-1)[:, 1:], 1)
        out[f"delta_rot_px2{suffix}"] = jnp.mean(jnp.abs(g.rotation - ref.rotation)[:, 1:], axis=1)
        r = gflow.flow_matching_reward(ref.vector(), g.vector(), flow_scale)
        out[f"r_delta{suffix}"] = jnp.mean(r[:, 1:], axis=1)
        if mask is None:  # the prior as the language-conditioned env builds it (every generated point visible)
            r_tr = gflow.flow_matching_reward(ref.translation, g.translation, flow_scale)
            out["r_delta_no_rot"] = jnp.mean(r_tr[:, 1:], axis=1)
            turned = (jnp.abs(ref.rotation) >= ROT_SIGN_MIN_PX2)[:, 1:].astype(jnp.float32)
            same = (jnp.sign(g.rotation) == jnp.sign(ref.rotation))[:, 1:].astype(jnp.float32)
            out["rot_sign_count"] = jnp.sum(turned, axis=1)
            out["rot_sign_agree"] = jnp.sum(same * turned, axis=1) / jnp.maximum(out["rot_sign_count"], 1.0)
    return out


def aggregate(per_example: dict[str, np.ndarray], task: np.ndarray, tasks: tuple[str, ...]) -> dict[str, float]:
    """Means over examples of :func:`flow_metrics` output (those of :data:`COUNTED` only over examples whose
    count is positive), overall and per task (``"<task>/<metric>"``), plus ``examples``."""
    def means(rows: np.ndarray) -> dict[str, float]:
        out = {}
        for k in METRIC_KEYS:
            sel = rows
            if k in COUNTED:
                sel = rows & (per_example[COUNTED[k]] > 0)
            out[k] = float(np.mean(per_example[k][sel])) if sel.any() else float("nan")
        return out

    everything = np.ones(len(task), bool)
    result: dict[str, float] = {"examples": int(len(task)), **means(everything)}
    for k, name in enumerate(tasks):
        rows = task == k
        if rows.any():
            result.update({f"{name}/{m}": v for m, v in means(rows).items()})
    return result


def evaluate_generator(
    params,
    cfg: GeneratorConfig,
    data: GeneratorData,
    split: str = "heldout",
    paraphrase: bool = False,
    png_path: str | None = None,
    batch: int = 64,
    seed: int = 0,
    steps: int | None = None,
    max_examples: int | None = None,
    num_scenes: int = 4,
    flow_scale: float = gflow.DEFAULT_FLOW_SCALE,
    examples_csv: str | None = None,
    scenes: str = "first",
    instruction: str | None = None,
) -> dict[str, float]:
    """Generates a flow for every example of ``split`` and scores it against the true flow (module docstring).

    Example i of task k is conditioned on phrasing ``i mod R_k`` of the task's training instructions, or with
    ``paraphrase`` of its held-out paraphrases (never trained on). Batches of ``batch`` (the last padded) share
    one compiled sampler; the noise of batch j is ``fold_in(PRNGKey(seed), j)``. ``png_path``: also writes a
    figure of generated vs true tracks on ``num_scenes`` scenes (one of every task first, more scenes when there
    are more tasks). ``flow_scale``: eq. 4's C for ``r_delta`` (px²; pass the envs' ``FlowTaskConfig.flow_scale``
    when it is not the default). ``examples_csv``: also writes every example's errors (:func:`write_examples`), to
    tell a few failed scenes from an error spread over all of them. ``scenes``: which examples the figure shows,
    "first" (:func:`_scene_rows`) or "worst" (each task's highest ADE first, then the next highest; this keeps
    every generated flow on the host until the end, ~100 KB an example). ``instruction``: condition every
    example on this text instead (how much the flow depends on the words: another task's instruction, or a blank
    one; ``result["instruction"]`` records it); not with ``paraphrase``.

    Returns:
      :func:`aggregate`'s dict (px, px², eq. 4 reward), the same for the references of :data:`REFERENCES` under
      their prefixes (module docstring), plus ``paraphrase`` (0/1), ``sample_steps``,
      ``sample_temperature``, ``sample_average`` and ``flow_scale``.
    """
    _check_data(cfg, data)
    if scenes not in ("first", "worst"):
        raise ValueError(f"scenes must be 'first' or 'worst', got {scenes!r}")
    if not flow_scale > 0:
        raise ValueError(f"flow_scale (eq. 4's C, px²) must be > 0, got {flow_scale}")
    sel = data.select(split)
    if max_examples is not None:
        sel = sel.subset(np.arange(min(max_examples, sel.size)))
    if sel.size == 0:
        raise ValueError(f"the {split!r} split is empty")
    if instruction is not None and paraphrase:
        raise ValueError("give instruction or paraphrase, not both")
    text, phrasing = sel.example_text(cfg.max_words, cfg.grams, cfg.text_buckets, paraphrase=paraphrase)
    if instruction is not None:
        text = np.broadcast_to(gtext.tokenize(instruction, cfg.max_words, cfg.grams, cfg.text_buckets),
                               text.shape).copy()

    @jax.jit
    def metrics_fn(uv: jax.Array, true: jax.Array) -> dict[str, dict[str, jax.Array]]:
        refs = {p: flow_metrics(jnp.broadcast_to(f(true), uv.shape), true, flow_scale) for p, f in REFERENCES.items()}
        return {"": flow_metrics(uv, true, flow_scale), **refs}

    parts: dict[str, dict[str, list[np.ndarray]]] = {}
    keep_all = png_path is not None and scenes == "worst"  # the worst rows are known only at the end
    rows_shown = _scene_rows(sel.task, num_scenes) if png_path is not None and not keep_all else []
    gens: dict[int, np.ndarray] = {}
    for rows, n, uv in sample_batches(params, cfg, sel.image, sel.kp0, text, batch, seed, steps):
        s = int(rows[0])
        m = jax.device_get(metrics_fn(uv, jnp.asarray(sel.flow[rows], jnp.float32)))
        for prefix, values in m.items():
            for k, v in values.items():
                parts.setdefault(prefix, {}).setdefault(k, []).append(np.asarray(v)[:n])
        wanted = range(s, s + n) if keep_all else [i for i in rows_shown if s <= i < s + n]
        if wanted:  # one transfer per batch, of the flows the figure may show
            got = np.asarray(jax.device_get(uv[:n]), np.float16 if keep_all else np.float32)
            gens.update({i: got[i - s] for i in wanted})
    per_example = {k: np.concatenate(v) for k, v in parts[""].items()}
    result = aggregate(per_example, sel.task, sel.tasks)
    for prefix in REFERENCES:
        ref = aggregate({k: np.concatenate(v) for k, v in parts[prefix].items()}, sel.task, sel.tasks)
        result.update({f"{prefix}{k}": v for k, v in ref.items() if k != "examples"})
    if instruction is not None:
        result["instruction"] = instruction
    result.update(paraphrase=int(paraphrase), sample_steps=cfg.sample_steps if steps is None else int(steps),
                  sample_temperature=float(cfg.sample_temperature), sample_average=cfg.sample_average,
                  flow_scale=float(flow_scale))
    if png_path is not None:
        ade = np.where(per_example["ade_count"] > 0, per_example["ade_px"], np.nan)
        if keep_all:
            rows_shown = _worst_rows(sel.task, ade, num_scenes)
        plot_flows(sel, [np.asarray(gens[i], np.float32) for i in rows_shown], rows_shown, png_path, ade)
    if examples_csv is not None:
        table = gtext.phrasings(paraphrase)
        texts = ([instruction] * sel.size if instruction is not None else
                 [table[sel.tasks[int(k)]][int(r)] for k, r in zip(sel.task, phrasing, strict=True)])
        write_examples(examples_csv, per_example, sel, texts)
    return result


EXAMPLE_COLUMNS = ("ade_px", "fde_px", "delta_tr_px_same_mask", "delta_rot_px2_same_mask")


def write_examples(path: str, per_example: dict[str, np.ndarray], sel: GeneratorData,
                   instructions: list[str] | None = None) -> str:
    """One CSV row per evaluated example: its row in the split, task, demonstrating body, travel of its true
    flow (over the points visible in its last frame, the mean and the largest distance in px between a point's
    first and last position), the errors of :data:`EXAMPLE_COLUMNS` (``ade_px`` / ``fde_px`` empty where no
    point is visible) and, when ``sel.init`` is loaded, the scene's initial-state vector as ``init_0`` …
    ``init_{P-1}`` (empty past a task's own length; Folding's: centre x, centre y, yaw offset, layout), and the
    ``instruction`` each example was conditioned on when ``instructions`` (one per example) is given."""
    flow = np.asarray(sel.flow, np.float32)
    vis = flow[:, -1, :, 2] > 0.5
    travel = np.linalg.norm(flow[:, -1, :, :2] - flow[:, 0, :, :2], axis=-1)  # [D, N]
    mean_travel = np.where(vis.any(1), np.sum(travel * vis, 1) / np.maximum(vis.sum(1), 1), np.nan)
    max_travel = np.where(vis.any(1), np.max(np.where(vis, travel, 0.0), 1), np.nan)
    init = np.zeros((sel.size, 0), np.float32) if sel.init is None else np.asarray(sel.init, np.float32)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("row", "task", "embodiment", "mean_travel_px", "max_travel_px", *EXAMPLE_COLUMNS,
                    *(f"init_{j}" for j in range(init.shape[1])), *(("instruction",) if instructions else ())))
        for i in range(sel.size):
            errs = []
            for k in EXAMPLE_COLUMNS:
                empty = k in COUNTED and per_example[COUNTED[k]][i] <= 0
                errs.append("" if empty else f"{float(per_example[k][i]):.3f}")
            w.writerow((i, sel.tasks[int(sel.task[i])], EMBODIMENTS[int(sel.embodiment[i])],
                        f"{mean_travel[i]:.1f}", f"{max_travel[i]:.1f}", *errs,
                        *("" if np.isnan(v) else f"{float(v):.5g}" for v in init[i]),
                        *((instructions[i],) if instructions else ())))
    return path


def _scene_rows(task: np.ndarray, num_scenes: int) -> list[int]:
    """Example rows for the figure: the first of each task (every task, even past ``num_scenes``), then the next
    ones in order up to ``num_scenes``."""
    first = [int(np.flatnonzero(task == k)[0]) for k in np.unique(task)]
    rest = [i for i in range(len(task)) if i not in first]
    return (first + rest)[:max(num_scenes, len(first))]


def _worst_rows(task: np.ndarray, ade: np.ndarray, num_scenes: int) -> list[int]:
    """Example rows for the figure of the worst scenes: each task's highest ``ade`` (NaN: last), then the next
    highest over all tasks, up to ``num_scenes``."""
    order = np.argsort(np.where(np.isnan(ade), -np.inf, -ade), kind="stable")
    first = [int(next(i for i in order if task[i] == k)) for k in np.unique(task)]
    rest = [int(i) for i in order if i not in first]
    return (first + rest)[:max(num_scenes, len(first))]


def plot_flows(data: GeneratorData, gen_uv: list[np.ndarray], rows: list[int], path: str,
               ade: np.ndarray | None = None, max_tracks: int = 24) -> str:
    """A PNG of generated (red, dashed) vs true (green) keypoint tracks over each scene's first frame (depth in
    grey, object in blue) for the examples ``rows`` of ``data``; ``gen_uv[j]`` is the ``[T + 1, N, 2]`` px flow
    generated for ``rows[j]``; centroids drawn thick; ``ade`` (per example of ``data``, NaN where nothing is
    visible) goes into the titles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    px = 480.0
    fig, axes = plt.subplots(1, len(rows), figsize=(3.2 * len(rows), 3.4), squeeze=False)
    for ax, i, gen in zip(axes[0], rows, gen_uv, strict=True):
        img = np.asarray(data.image[i], np.float32)
        rgb = np.repeat(1.0 - 0.7 * img[..., :1], 3, axis=-1)
        rgb[..., 2] = np.maximum(rgb[..., 2], img[..., 1])
        ax.imshow(rgb, extent=(0, px, px, 0), interpolation="nearest")
        true = np.asarray(data.flow[i], np.float32)
        pts = np.linspace(0, true.shape[1] - 1, min(max_tracks, true.shape[1])).astype(int)
        for n in pts:
            ax.plot(true[:, n, 0], true[:, n, 1], color="tab:green", lw=0.8, alpha=0.8)
            ax.plot(gen[:, n, 0], gen[:, n, 1], color="tab:red", lw=0.8, ls="--", alpha=0.8)
        ax.plot(*true[..., :2].mean(axis=1).T, color="tab:green", lw=2.5, label="true")
        ax.plot(*gen.mean(axis=1).T, color="tab:red", lw=2.5, ls="--", label="generated")
        title = data.tasks[int(data.task[i])]
        if ade is not None:
            title += f"  ADE {float(ade[i]):.1f} px" if np.isfinite(ade[i]) else "  (no visible point)"
        ax.set_title(title, fontsize=9)
        ax.set_xlim(0, px)
        ax.set_ylim(px, 0)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
