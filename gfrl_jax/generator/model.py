"""The flow generator: a small rectified-flow transformer over keypoint trajectories (paper Sec. 3.1, ours).

The paper generates object flow with AnimateDiff on Stable Diffusion, fine-tuned from pretrained weights, and
decodes the flow video into tracks. Here (ours) a compact model is trained from scratch on the simulator's
demonstration flows and samples in a fixed number of steps inside the compiled RL loop:

* One token per keypoint (any N: 32, 64 and 128 run with the same weights; the model is permutation-equivariant
  over keypoints). Token i carries its noisy trajectory ``x_i [F − 1, 2]`` (displacements from its initial point
  at the F − 1 output frames after frame 0, in px / ``traj_scale_px``), the fixed 2-D sinusoidal encoding of its
  initial point ``(u, v) / image_px`` (:func:`~gfrl_jax.generator.layers.sinusoidal_2d`), each through a Dense
  layer, summed; with ``object_crop`` also the same encoding of its place in the crop
  (:func:`~gfrl_jax.generator.frame.crop_coordinates`).
* Conditioning: the first frame (:mod:`gfrl_jax.generator.frame`) cut into ``patch_size`` patches by a small
  convolutional stem, with the same sinusoidal encoding of the patch centres and ``image_layers`` transformer
  blocks; with ``object_crop`` also the object crop of the same frame
  (:func:`~gfrl_jax.generator.frame.crop_window`), encoded the same way by an encoder of its own, its patch
  tokens beside the frame's; the task text (:class:`~gfrl_jax.generator.text.TextEncoder`). Keypoint tokens
  read the patch and word tokens by cross-attention; a pooled vector (time embedding + mean image token + mean
  word token, with ``pool="attention"`` also a learned query's attention read of all condition tokens) drives
  adaptive LayerNorm with zero-initialised gates (DiT's adaLN-Zero) in every block.
* Objective (ours): rectified flow / flow matching. ``x_t = (1 − t) x₀ + t x₁`` with ``x₀ ~ N(0, I)`` the
  noise and ``x₁`` the data, ``t ~ U[0, 1]``, and the network predicts the velocity ``x₁ − x₀``. Chosen over
  ε-prediction diffusion because its straight paths sample well with few deterministic Euler steps (a fixed
  cost inside the RL loop) and it needs no noise schedule.

Output frames (ours): the model predicts F frames evenly spaced over the T + 1 of a flow, including the first
and the last (F = 21 of T + 1 = 101: every 5th step); :func:`~gfrl_jax.generator.sampling.sample` interpolates
them linearly back to every frame. Demonstration flows are smooth at that scale (an agent step is 0.1 s).
"""

from __future__ import annotations

import dataclasses
import functools

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax.generator import frame as gframe
from gfrl_jax.generator import text as gtext
from gfrl_jax.generator.layers import MLP, SelfBlock, key_mask, sinusoidal_2d, timestep_embedding

SAMPLERS = ("euler", "heun")
LOSS_MASKS = ("all", "visible")
POOLS = ("mean", "attention")
STEMS = ("patch", "conv")
DTYPES = ("float32", "bfloat16")
SUMMARY_DIMS = 3  # the rigid motion summary per output frame: translation (2) and rotation (1)
STEM_CHANNELS = 16  # ours: the frame has 3 channels of simple geometry; 16 keeps the patch layer at 16 p² d weights


@dataclasses.dataclass(frozen=True)
class GeneratorConfig:
    """Static settings of the flow generator (shapes, width, sampler); hashable, so a jit static argument.

    Attributes:
      horizon: T, agent steps of a flow (flows have T + 1 frames; the envs: 100).
      frames: F, output time samples evenly spaced over frames 0 … T, first and last included; ``horizon``
        must be a multiple of ``frames − 1`` (so every sample is a whole frame).
      image_size: side of the conditioning frame in px (:func:`~gfrl_jax.generator.frame.render_frame`).
      patch_size: image patch side in px; divides ``image_size``.
      image_px: side of the flows' pixel space (480, the paper's).
      d_model: token width.
      heads: attention heads (divides ``d_model``).
      layers: keypoint transformer blocks.
      image_layers, text_layers: transformer blocks of the image and text encoders.
      pos_freqs: frequencies per axis of the 2-D sinusoidal encoding.
      text_buckets, max_words, grams: the tokenizer's (:func:`~gfrl_jax.generator.text.tokenize`).
      traj_scale_px: displacements are divided by this (ours: 100 px puts the demonstration flows, whose
        displacements reach a few hundred px, at about the scale of the unit noise).
      sample_steps: integration steps of the sampler.
      sampler: ``"euler"`` (one network call per step) or ``"heun"`` (two, second order).
      sample_temperature: the sampler's initial noise is ``temperature · N(0, I)``: 1 samples the learned
        distribution, 0 integrates from the noise mean (deterministic). Measured (RESULTS.md, issue 5): lower
        temperatures raise the held-out errors (PickNPlace ADE 8.1 px at 1, 9.9 at 0.5, 13.6 at 0).
      sample_average: K, independent samples averaged into the returned flow (their mean track per point): a
        point estimate of lower error at K times the sampler's cost (measured: K = 4 cuts PickNPlace's held-out
        ADE from 8.2 to 7.2 px).
      loss_mask: ``"all"`` supervises every point at every frame (ours, default: the simulator's (u, v) is
        the true projection even where the point is occluded, and generated points count as visible, so every
        point must be predicted) or ``"visible"`` (only where the target flow's visible flag is 1, as with a
        video tracker's labels).
      dtype: computation dtype, ``"float32"`` or ``"bfloat16"`` (parameters stay float32).
      object_crop: also condition on the object crop (:mod:`~gfrl_jax.generator.frame`; images then have
        6 channels, the frame's then the crop's): the crop shows the object's shape and handle, which the
        64-px frame does not resolve. On by default (ours; ``False``: the runs saved before the option, and
        ``--generator.no-object-crop``): on the CPU three-task dataset (RESULTS.md, issue 5, 1 seed) it lowered
        held-out ADE by 0.9–1.4 px on PickNPlace, Pouring and Opening and raised R_δ on each; it costs one more
        ``image_size²`` ray cast per env at reset.
      pool: how the pooled vector that drives every block's adaLN summarises the condition tokens: ``"mean"``
        (the mean image, crop and word tokens; runs saved before this option) or ``"attention"`` (ours,
        default: also one learned query's cross-attention read of all of them, as CLIP's attention pooling; a
        global property such as which way the crop's mug will turn then reaches every keypoint token at once).
        Measured (RESULTS.md, issue 5; 3 paired seeds of short Pouring runs with the crop): held-out track error
        0.4–0.5 px lower in every pair, and the generated tilt follows the expert's more closely (rotation
        correlation 0.28 against 0.13).
      stem: how the image encoder turns pixels into its ``(image_size / patch_size)²`` tokens: ``"patch"`` (the
        default, the runs saved before this option: one 3 × 3 convolution, then one ``patch_size`` × ``patch_size``
        stride-``patch_size`` convolution) or ``"conv"`` (log2(``patch_size``) stride-2 3 × 3 convolutions,
        ``STEM_CHANNELS`` · 2^i channels, the last ``d_model``: the front of ``experiments/tilt_probe.py``'s
        small CNN, which reads Folding's layout from the 64 × 64 frame at 0.98 held out; needs ``patch_size`` a
        power of 2). Measured (RESULTS.md, issue 5, 2026-12-24): in the encoder probe (the encoder + a query)
        neither stem learned the layout in 1500 batches. Not yet trained into a generator.
      summary_weight: weight of an auxiliary training loss (ours; 0 = off, the default, no extra parameters, as
        the runs saved before this option): a small head on the pooled condition predicts the demo's rigid motion
        summary at the F − 1 output frames (centroid translation and least-squares in-plane rotation angle,
        :func:`~gfrl_jax.generator.train.rigid_summary`, the quantities eqs. 1–2 reward) from the frame, crop
        and text alone. It gives the condition encoder a direct gradient towards what the whole flow does (which
        way Pouring's mug turns), which the per-point flow loss supplies only weakly. Sampling does not use the
        head (2 Dense layers, 24 k parameters at the default widths). Measured (RESULTS.md, issue 5; 3 paired seeds of
        short Pouring runs with the crop): held-out track error 2.1 px lower on average (14.53 → 12.46 px), lower
        in every pair, and the generated tilt follows the expert's (rotation correlation 0.26 → 0.68) and
        starts to take the expert's sign (generated positive 0.99 → 0.81 of scenes, the expert's 0.64). Off by
        default since 2026-12-20: on the three-task dataset with the crop (RESULTS.md, issue 5; 2 seeds each)
        the head kept Pouring's track error 0.4–0.8 px lower but not its tilt sign (0.69–0.70 either way) nor
        its R_δ, and cost Opening 0.3–0.7 px of ADE and 0.04–0.05 of R_δ, and PickNPlace's paraphrases
        0.8–3.2 px of ADE.
    """

    horizon: int = 100
    frames: int = 21
    image_size: int = 64
    patch_size: int = 8
    image_px: int = 480
    d_model: int = 128
    heads: int = 4
    layers: int = 4
    image_layers: int = 1
    text_layers: int = 1
    pos_freqs: int = 10
    text_buckets: int = gtext.DEFAULT_BUCKETS
    max_words: int = gtext.DEFAULT_MAX_WORDS
    grams: int = gtext.DEFAULT_GRAMS
    traj_scale_px: float = 100.0
    sample_steps: int = 10
    sampler: str = "euler"
    sample_temperature: float = 1.0
    sample_average: int = 1
    loss_mask: str = "all"
    dtype: str = "float32"
    object_crop: bool = True
    pool: str = "attention"
    summary_weight: float = 0.0
    stem: str = "patch"

    def __post_init__(self) -> None:
        for name in ("horizon", "image_size", "patch_size", "image_px", "d_model", "heads", "layers", "pos_freqs",
                     "max_words", "grams", "sample_steps", "sample_average"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        for name in ("image_layers", "text_layers"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name} must be an int >= 0, got {v!r}")
        if not isinstance(self.frames, int) or self.frames < 2 or self.horizon % (self.frames - 1):
            valid = [f for f in range(2, self.horizon + 2) if self.horizon % (f - 1) == 0]
            raise ValueError(f"frames must be an int >= 2 with horizon % (frames - 1) == 0; for horizon "
                             f"{self.horizon} valid values are {valid}, got {self.frames!r}")
        if self.image_size % self.patch_size:
            raise ValueError(f"patch_size must divide image_size {self.image_size}; got {self.patch_size}")
        if self.d_model % self.heads or self.d_model % 2:
            raise ValueError(f"d_model must be even and a multiple of heads; got d_model {self.d_model}, "
                             f"heads {self.heads}")
        if not isinstance(self.text_buckets, int) or self.text_buckets < 2:
            raise ValueError(f"text_buckets must be an int >= 2, got {self.text_buckets!r}")
        if not float(self.traj_scale_px) > 0:
            raise ValueError(f"traj_scale_px must be > 0, got {self.traj_scale_px!r}")
        if not float(self.sample_temperature) >= 0:
            raise ValueError(f"sample_temperature must be >= 0, got {self.sample_temperature!r}")
        for name, valid in (("sampler", SAMPLERS), ("loss_mask", LOSS_MASKS), ("dtype", DTYPES), ("pool", POOLS),
                            ("stem", STEMS)):
            if getattr(self, name) not in valid:
                raise ValueError(f"{name} must be one of {valid}, got {getattr(self, name)!r}")
        if self.stem == "conv" and self.patch_size & (self.patch_size - 1):
            raise ValueError(f"stem 'conv' needs patch_size a power of 2 (2, 4, 8, ...), got {self.patch_size}")
        if not isinstance(self.object_crop, bool):
            raise ValueError(f"object_crop must be True or False, got {self.object_crop!r}")
        if not float(self.summary_weight) >= 0:
            raise ValueError(f"summary_weight must be >= 0 (0: no summary head), got {self.summary_weight!r}")

    @property
    def image_channels(self) -> int:
        """Channels of the conditioning image: the frame's 3, and with ``object_crop`` the crop's 3 after them."""
        return gframe.NUM_CHANNELS * (2 if self.object_crop else 1)

    @property
    def compute_dtype(self) -> jnp.dtype:
        return jnp.bfloat16 if self.dtype == "bfloat16" else jnp.float32


def frame_times(cfg: GeneratorConfig) -> np.ndarray:
    """``int [F]``: the flow frames the model predicts, ``0, T/(F−1), …, T``."""
    return np.arange(cfg.frames) * (cfg.horizon // (cfg.frames - 1))


def interp_matrix(cfg: GeneratorConfig) -> np.ndarray:
    """``float32 [T + 1, F]``: linear interpolation weights from the F predicted frames to all T + 1."""
    t = np.arange(cfg.horizon + 1, dtype=np.float64)
    w = np.zeros((cfg.horizon + 1, cfg.frames), np.float32)
    for f in range(cfg.frames):
        w[:, f] = np.interp(t, frame_times(cfg), np.eye(cfg.frames)[f])
    return w


@flax.struct.dataclass
class Condition:
    """The encoded conditioning of a batch (computed once per sample, reused at every sampler step).

    Attributes:
      tokens: ``[B, M, d]`` image patch tokens (the frame's, then the crop's with ``object_crop``) then word
        tokens (M = patches + max_words).
      mask: ``[B, M]`` bool, False for padding words.
      pooled: ``[B, d]`` mean image token (+ mean crop token) + mean word token (+ the attention pool's read of
        all tokens with ``pool="attention"``), through a Dense layer.
    """

    tokens: jax.Array
    mask: jax.Array
    pooled: jax.Array


class ImageEncoder(nn.Module):
    """First frame ``[B, H, W, C]`` → patch tokens ``[B, (H/p)², d]``: conv stem and patchify (``cfg.stem``),
    2-D position encoding of the patch centres, ``layers`` transformer blocks, LayerNorm."""

    cfg: GeneratorConfig

    @nn.compact
    def __call__(self, image: jax.Array) -> jax.Array:
        cfg, dt = self.cfg, self.cfg.compute_dtype
        x = jnp.asarray(image, dt)
        p = cfg.patch_size
        if cfg.stem == "conv":
            n = p.bit_length() - 1  # stride-2 layers: 2^n = p
            for i in range(n):
                last = i == n - 1
                x = nn.Conv(cfg.d_model if last else STEM_CHANNELS * 2 ** i, (3, 3), strides=(2, 2), dtype=dt,
                            name=f"conv{i}")(x)
                x = x if last else nn.gelu(x)
        else:
            x = nn.gelu(nn.Conv(STEM_CHANNELS, (3, 3), dtype=dt, name="stem")(x))
            x = nn.Conv(cfg.d_model, (p, p), strides=(p, p), padding="VALID", dtype=dt, name="patch")(x)
        side = cfg.image_size // p
        x = x.reshape(x.shape[0], side * side, cfg.d_model)
        centres = gframe.pixel_grid(side).reshape(-1, 2) / side  # patch centres in the unit square
        x = x + nn.Dense(cfg.d_model, dtype=dt, name="pos")(sinusoidal_2d(centres, cfg.pos_freqs))
        for i in range(cfg.image_layers):
            x = SelfBlock(cfg.d_model, cfg.heads, dtype=dt, name=f"block{i}")(x)
        return nn.LayerNorm(dtype=dt, name="norm")(x)


def _modulate(x: jax.Array, shift: jax.Array, scale: jax.Array) -> jax.Array:
    """adaLN: ``x (1 + scale) + shift`` with per-example ``shift, scale [B, d]`` broadcast over tokens."""
    return x * (1.0 + scale[:, None, :]) + shift[:, None, :]


class FlowBlock(nn.Module):
    """Keypoint block with adaLN-Zero: self-attention over keypoints, cross-attention to the condition tokens,
    MLP; each sub-layer's input modulated and its output gated by the pooled vector ``c``."""

    cfg: GeneratorConfig

    @nn.compact
    def __call__(self, x: jax.Array, c: jax.Array, cond: Condition, point_mask: jax.Array | None = None) -> jax.Array:
        cfg, dt = self.cfg, self.cfg.compute_dtype
        mod = nn.Dense(9 * cfg.d_model, dtype=dt, kernel_init=nn.initializers.zeros, name="ada")(nn.silu(c))
        s1, a1, g1, s2, a2, g2, s3, a3, g3 = jnp.split(mod, 9, axis=-1)
        h = _modulate(nn.LayerNorm(use_scale=False, use_bias=False, dtype=dt, name="ln1")(x), s1, a1)
        h = nn.MultiHeadDotProductAttention(cfg.heads, dtype=dt, name="self_attn")(h, h, mask=key_mask(point_mask))
        x = x + g1[:, None, :] * h
        h = _modulate(nn.LayerNorm(use_scale=False, use_bias=False, dtype=dt, name="ln2")(x), s2, a2)
        h = nn.MultiHeadDotProductAttention(cfg.heads, dtype=dt, name="cross_attn")(
            h, cond.tokens, mask=key_mask(cond.mask))
        x = x + g2[:, None, :] * h
        h = _modulate(nn.LayerNorm(use_scale=False, use_bias=False, dtype=dt, name="ln3")(x), s3, a3)
        return x + g3[:, None, :] * MLP(cfg.d_model, dtype=dt, name="mlp")(h)


class FlowGenerator(nn.Module):
    """The velocity network ``v(x_t, t | kp0, image, text)`` of rectified flow (module docstring).

    Methods (call through ``model.apply(params, ..., method=...)``):
      ``encode(image, text_ids) -> Condition``;
      ``velocity(x, t, kp0, cond, point_mask=None) -> v``;
      ``__call__(x, t, kp0, image, text_ids, point_mask=None) -> v`` (both; used by ``init`` and training).

    Shapes: ``image [B, S, S, C]`` (C = ``cfg.image_channels``), ``text_ids int32 [B, W, G]``,
    ``x [B, N, F − 1, 2]`` (normalised displacements at frames 1 … F − 1), ``t [B]`` in [0, 1],
    ``kp0 [B, N, 2]`` initial keypoints in px of ``image_px``; ``v`` has the shape of ``x`` (float32).
    ``point_mask [B, N]`` (bool, optional) hides keypoints from the others' self-attention: training uses it to
    present random subsets of 32 / 64 / 128 of a demo's points, so one model serves every N.
    """

    cfg: GeneratorConfig

    def setup(self) -> None:
        cfg, dt = self.cfg, self.cfg.compute_dtype
        self.image_encoder = ImageEncoder(cfg)
        if cfg.object_crop:
            self.crop_encoder = ImageEncoder(cfg)
        self.text_encoder = gtext.TextEncoder(cfg.text_buckets, cfg.d_model, cfg.heads, cfg.text_layers, dt)
        self.pool = nn.Dense(cfg.d_model, dtype=dt)
        if cfg.pool == "attention":
            self.pool_query = self.param("pool_query", nn.initializers.normal(1.0), (1, 1, cfg.d_model))
            self.pool_attn = nn.MultiHeadDotProductAttention(cfg.heads, dtype=dt)
        self.time_in = nn.Dense(cfg.d_model, dtype=dt)
        self.time_out = nn.Dense(cfg.d_model, dtype=dt)
        self.traj_in = nn.Dense(cfg.d_model, dtype=dt)
        self.point_in = nn.Dense(cfg.d_model, dtype=dt)
        if cfg.object_crop:
            self.crop_point_in = nn.Dense(cfg.d_model, dtype=dt)
        self.blocks = [FlowBlock(cfg) for _ in range(cfg.layers)]
        if cfg.summary_weight > 0:
            self.summary_hidden = nn.Dense(cfg.d_model, dtype=dt)
            self.summary_out = nn.Dense(SUMMARY_DIMS * (cfg.frames - 1), dtype=dt)
        self.final_ada = nn.Dense(2 * cfg.d_model, dtype=dt, kernel_init=nn.initializers.zeros)
        self.final_ln = nn.LayerNorm(use_scale=False, use_bias=False, dtype=dt)
        self.out = nn.Dense(2 * (cfg.frames - 1), dtype=dt, kernel_init=nn.initializers.zeros)

    def encode(self, image: jax.Array, text_ids: jax.Array) -> Condition:
        cfg = self.cfg
        if image.shape[-1] != cfg.image_channels:
            raise ValueError(f"image has {image.shape[-1]} channels; this generator takes {cfg.image_channels} "
                             f"(object_crop={cfg.object_crop})")
        c = gframe.NUM_CHANNELS
        img = self.image_encoder(image[..., :c])  # [B, P, d]
        image_mean = jnp.mean(img, axis=1)
        if cfg.object_crop:
            crop = self.crop_encoder(image[..., c:])  # [B, P, d]
            image_mean = image_mean + jnp.mean(crop, axis=1)
            img = jnp.concatenate([img, crop], axis=1)
        words, mask = self.text_encoder(text_ids)  # [B, W, d], [B, W]
        m = mask.astype(words.dtype)[..., None]
        text_mean = jnp.sum(words * m, axis=1) / jnp.maximum(jnp.sum(m, axis=1), 1.0)
        tokens = jnp.concatenate([img, words], axis=1)
        full = jnp.concatenate([jnp.ones(img.shape[:2], bool), mask], axis=1)
        summary = image_mean + text_mean
        if cfg.pool == "attention":
            query = jnp.broadcast_to(self.pool_query.astype(tokens.dtype), (tokens.shape[0], 1, cfg.d_model))
            summary = summary + self.pool_attn(query, tokens, mask=key_mask(full))[:, 0]
        return Condition(tokens=tokens, mask=full, pooled=self.pool(summary))

    def motion_summary(self, cond: Condition) -> jax.Array:
        """``[B, F − 1, 3]``: the predicted rigid motion summary (``summary_weight`` > 0 only; see
        :func:`~gfrl_jax.generator.train.rigid_summary`) from the pooled condition."""
        if self.cfg.summary_weight <= 0:
            raise ValueError("motion_summary needs a generator with summary_weight > 0")
        h = nn.gelu(self.summary_hidden(cond.pooled))
        return self.summary_out(h).reshape(-1, self.cfg.frames - 1, SUMMARY_DIMS).astype(jnp.float32)

    def velocity(self, x: jax.Array, t: jax.Array, kp0: jax.Array, cond: Condition,
                 point_mask: jax.Array | None = None) -> jax.Array:
        cfg, dt = self.cfg, self.cfg.compute_dtype
        b, n = x.shape[:2]
        temb = self.time_out(nn.silu(self.time_in(timestep_embedding(t, cfg.d_model).astype(dt))))
        c = temb + cond.pooled  # [B, d]
        pos = sinusoidal_2d(jnp.asarray(kp0, jnp.float32) / cfg.image_px, cfg.pos_freqs).astype(dt)
        h = self.traj_in(jnp.asarray(x, dt).reshape(b, n, -1)) + self.point_in(pos)  # [B, N, d]
        if cfg.object_crop:  # each point's place in the crop, in the basis of the crop's patch centres
            h = h + self.crop_point_in(sinusoidal_2d(jax.vmap(gframe.crop_coordinates)(kp0), cfg.pos_freqs).astype(dt))
        for block in self.blocks:
            h = block(h, c, cond, point_mask)
        shift, scale = jnp.split(self.final_ada(nn.silu(c)), 2, axis=-1)
        h = _modulate(self.final_ln(h), shift, scale)
        return self.out(h).reshape(x.shape).astype(jnp.float32)

    def __call__(self, x: jax.Array, t: jax.Array, kp0: jax.Array, image: jax.Array, text_ids: jax.Array,
                 point_mask: jax.Array | None = None, with_summary: bool = False):
        """``v``; with ``with_summary`` ``(v, motion_summary)`` from one encoding (training's auxiliary loss)."""
        cond = self.encode(image, text_ids)
        v = self.velocity(x, t, kp0, cond, point_mask)
        return (v, self.motion_summary(cond)) if with_summary else v


@functools.lru_cache(maxsize=8)
def _init_fn(cfg: GeneratorConfig, num_points: int):
    model = FlowGenerator(cfg)
    b = 1
    x = jnp.zeros((b, num_points, cfg.frames - 1, 2), jnp.float32)
    image = jnp.zeros((b, cfg.image_size, cfg.image_size, cfg.image_channels), jnp.float32)
    text_ids = jnp.zeros((b, cfg.max_words, cfg.grams), jnp.int32)

    def init(key: jax.Array) -> dict:
        rbg = jax.random.wrap_key_data(jnp.tile(jax.random.key_data(key), 2), impl="rbg")
        return model.init(rbg, x, jnp.zeros((b,)), jnp.zeros((b, num_points, 2)), image, text_ids,
                          with_summary=cfg.summary_weight > 0)  # the summary head's parameters too

    return jax.jit(init)


def init_params(cfg: GeneratorConfig, key: jax.Array, num_points: int = 32) -> dict:
    """Fresh parameters from a (threefry) ``key``, deterministic given it; independent of N (``num_points``
    only shapes the dummy input).

    Ours: the initialisers draw from an ``rbg`` key made of ``key``'s bits (XLA's RandomBitGenerator): one
    threefry computation per parameter made the jitted ``init`` take 8.7 s to compile on the CPU, ``rbg`` 3.5 s.
    """
    return _init_fn(cfg, num_points)(key)


def param_count(params) -> int:
    """Number of scalars in a parameter pytree."""
    return int(sum(np.prod(np.shape(p)) for p in jax.tree_util.tree_leaves(params)))
