"""Flow targets and the fixed-step sampler of the flow generator (rectified flow, :mod:`.model`).

Trajectory layout: the model works on ``x [B, N, F − 1, 2]``, keypoint i's displacement from its initial point
``kp0_i`` at the predicted frames ``frame_times(cfg)[1:]`` divided by ``traj_scale_px`` (frame 0 is always 0,
so it is not modelled). :func:`encode_targets` maps a flow ``[..., T + 1, N, 3]`` to that layout;
:func:`decode_uv` maps it back to pixel trajectories of all T + 1 frames by linear interpolation in time, with
frame 0 equal to ``kp0`` exactly.

:func:`sample` integrates the learned velocity from noise (t = 0) to data (t = 1) in ``steps`` fixed Euler or
Heun steps of a ``lax.scan``: pure, jittable (``cfg`` and ``steps`` static), vmappable, and deterministic given
its key. The condition (image and text encoders) is computed once, outside the scan.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax.generator.model import FlowGenerator, GeneratorConfig, frame_times, interp_matrix


def encode_targets(cfg: GeneratorConfig, flow: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Training targets of flows ``[..., T + 1, N, 3]`` (u, v, visible; px of ``cfg.image_px``).

    Returns:
      ``x1``: ``[..., N, F − 1, 2]`` normalised displacements (layout in the module docstring); non-finite
      entries are 0.
      ``weight``: ``[..., N, F − 1]`` float32 loss weights: with ``cfg.loss_mask == "all"`` 1 wherever the
      target is finite, with ``"visible"`` also only where the target's visible flag is 1.
    """
    flow = jnp.asarray(flow, jnp.float32)
    if flow.shape[-3] != cfg.horizon + 1:
        raise ValueError(f"flow must have T + 1 = {cfg.horizon + 1} frames, got shape {tuple(flow.shape)}")
    idx = frame_times(cfg)[1:]
    uv = flow[..., :2]
    disp = (uv[..., idx, :, :] - uv[..., :1, :, :]) / cfg.traj_scale_px  # [..., F-1, N, 2]
    finite = jnp.all(jnp.isfinite(disp), axis=-1)  # [..., F-1, N]
    weight = finite.astype(jnp.float32)
    if cfg.loss_mask == "visible":
        weight = weight * (flow[..., 2][..., idx, :] > 0.5)
    x1 = jnp.where(finite[..., None], disp, 0.0)
    return jnp.swapaxes(x1, -3, -2), jnp.swapaxes(weight, -2, -1)


def decode_uv(cfg: GeneratorConfig, x: jax.Array, kp0: jax.Array) -> jax.Array:
    """``[..., T + 1, N, 2]`` px trajectories from normalised displacements ``x [..., N, F − 1, 2]`` and the
    initial points ``kp0 [..., N, 2]`` (px): ``kp0 + traj_scale_px · x``, frame 0 = ``kp0``, linear in time
    between the predicted frames."""
    disp = jnp.swapaxes(jnp.asarray(x, jnp.float32), -3, -2) * cfg.traj_scale_px  # [..., F-1, N, 2]
    disp = jnp.concatenate([jnp.zeros_like(disp[..., :1, :, :]), disp], axis=-3)  # [..., F, N, 2]
    full = jnp.einsum("tf,...fnc->...tnc", jnp.asarray(interp_matrix(cfg)), disp)
    return jnp.asarray(kp0, jnp.float32)[..., None, :, :] + full


def sample(
    params,
    cfg: GeneratorConfig,
    image: jax.Array,
    kp0: jax.Array,
    text_ids: jax.Array,
    key: jax.Array,
    steps: int | None = None,
) -> jax.Array:
    """Generates keypoint flows: ``uv [B, T + 1, N, 2]`` in px of ``cfg.image_px``.

    Args:
      params: the generator's parameters (:func:`~gfrl_jax.generator.model.init_params` or training).
      cfg: its config (static).
      image: ``[B, S, S, 3]`` first frames (:func:`~gfrl_jax.generator.frame.render_frame`).
      kp0: ``[B, N, 2]`` initial keypoints in px (e.g. ``state.info["kp_uv0"]``); any N.
      text_ids: ``int32 [B, W, G]`` task text (:func:`~gfrl_jax.generator.text.tokenize`).
      key: PRNG key of the initial noise ``x₀ ~ N(0, cfg.sample_temperature² I)`` of the whole batch (of all
        ``cfg.sample_average`` samples per example, whose tracks are averaged).
      steps: integration steps (static); None: ``cfg.sample_steps``.

    Returns:
      ``[B, T + 1, N, 2]``; frame 0 equals ``kp0``. The generated points all count as visible.
    """
    steps = cfg.sample_steps if steps is None else int(steps)
    if steps < 1:
        raise ValueError(f"sampler steps must be >= 1, got {steps}")
    model = FlowGenerator(cfg)
    cond = model.apply(params, image, text_ids, method=FlowGenerator.encode)
    kp0 = jnp.asarray(kp0, jnp.float32)
    k_avg = cfg.sample_average  # K samples per example as one batch of K·B (condition computed once, repeated)
    cond = jax.tree_util.tree_map(lambda c: jnp.concatenate([c] * k_avg, axis=0), cond)
    kp_rep = jnp.concatenate([kp0] * k_avg, axis=0)
    b, n = kp_rep.shape[:2]
    x0 = cfg.sample_temperature * jax.random.normal(key, (b, n, cfg.frames - 1, 2), jnp.float32)
    dt = 1.0 / steps

    def vel(x, t):
        return model.apply(params, x, jnp.full((b,), t, jnp.float32), kp_rep, cond, method=FlowGenerator.velocity)

    def step(x, i):
        t = i.astype(jnp.float32) * dt
        v = vel(x, t)
        if cfg.sampler == "heun":
            v = 0.5 * (v + vel(x + dt * v, t + dt))
        return x + dt * v, None

    x1, _ = jax.lax.scan(step, x0, jnp.arange(steps))
    x1 = jnp.mean(x1.reshape((k_avg, -1) + x1.shape[1:]), axis=0)  # decode_uv is linear: the mean track
    return decode_uv(cfg, x1, kp0)


@functools.lru_cache(maxsize=16)
def jitted_sampler(cfg: GeneratorConfig, steps: int | None = None):
    """``jax.jit`` of :func:`sample` for one config: ``fn(params, image, kp0, text_ids, key) -> uv``; cached per
    ``(cfg, steps)`` so that repeated callers share one compiled program per input shape."""
    return jax.jit(lambda params, image, kp0, text_ids, key: sample(params, cfg, image, kp0, text_ids, key, steps))


def sample_batches(
    params,
    cfg: GeneratorConfig,
    image: np.ndarray,
    kp0: np.ndarray,
    text_ids: np.ndarray,
    batch: int,
    seed: int = 0,
    steps: int | None = None,
) -> Iterator[tuple[int, int, jax.Array]]:
    """Samples flows for a host-side set of ``M`` examples in batches that share one compiled program.

    ``image [M, H, W, C]``, ``kp0 [M, N, 2]``, ``text_ids [M, L]``: the conditions (NumPy; each batch is copied to
    the device as it is sampled, so ``M`` can exceed device memory). The last batch is padded with copies of the
    last example (one input shape, one compile); the noise of batch j is ``fold_in(PRNGKey(seed), j)``.

    Yields:
      ``(rows, n, uv)``: ``rows [batch]``, the (padded) example indices of the batch; ``uv [batch, T + 1, N, 2]``
      on the device, the flows of those examples, of which the first ``n`` are distinct.
    """
    size = len(image)
    if size == 0:
        raise ValueError("sample_batches needs at least one example")
    batch = max(1, min(int(batch), size))
    sampler = jitted_sampler(cfg, steps)
    for j, start in enumerate(range(0, size, batch)):
        rows = np.arange(start, start + batch).clip(max=size - 1)
        uv = sampler(params, jnp.asarray(image[rows], jnp.float32), jnp.asarray(kp0[rows]),
                     jnp.asarray(text_ids[rows]), jax.random.fold_in(jax.random.PRNGKey(seed), j))
        yield rows, min(batch, size - start), uv


def as_flow(uv: jax.Array) -> jax.Array:
    """``[..., T + 1, N, 3]``: generated ``uv [..., T + 1, N, 2]`` with the visible flag 1 (the flow format)."""
    uv = jnp.asarray(uv)
    return jnp.concatenate([uv, jnp.ones_like(uv[..., :1])], axis=-1)


__all__ = ["as_flow", "decode_uv", "encode_targets", "jitted_sampler", "sample", "sample_batches"]
