"""Building blocks of the flow generator: fixed sinusoidal encodings and pre-LayerNorm transformer blocks."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

# Time is scaled by this before its sinusoidal embedding (t ∈ [0, 1] spans the usual 1000 diffusion steps).
TIME_SCALE = 1000.0
MAX_PERIOD = 10000.0


def sinusoidal_2d(uv: jax.Array, num_freqs: int) -> jax.Array:
    """Fixed 2-D Fourier features of points in the unit square: ``[..., 2] → [..., 4 num_freqs]``.

    For each axis ``a`` (u then v) and ``k = 0 … num_freqs − 1``: ``sin(2ᵏ π a)``, ``cos(2ᵏ π a)``; the finest
    wavelength is ``2^(2 − num_freqs)`` of the image side (10 frequencies: 1/256, ≈ 2 px at 480 px). Keypoints
    and image patches are encoded with the same basis, so attention can match a keypoint to its patch.

    Args:
      uv: ``[..., 2]`` coordinates divided by the image side (so in [0, 1] inside the image).
      num_freqs: frequencies per axis (static).
    """
    freqs = jnp.pi * (2.0 ** jnp.arange(num_freqs, dtype=jnp.float32))  # [F]
    ang = jnp.asarray(uv, jnp.float32)[..., None] * freqs  # [..., 2, F]
    feats = jnp.concatenate([jnp.sin(ang), jnp.cos(ang)], axis=-1)  # [..., 2, 2F]
    return feats.reshape(*feats.shape[:-2], 4 * num_freqs)


def timestep_embedding(t: jax.Array, dim: int) -> jax.Array:
    """Transformer-style embedding of the flow time ``t ∈ [0, 1]``: ``[...] → [..., dim]`` (``dim`` even).

    ``[cos(s fᵢ), sin(s fᵢ)]`` with ``s = TIME_SCALE · t`` and ``fᵢ = MAX_PERIOD^(−i / (dim / 2))``.
    """
    half = dim // 2
    freqs = jnp.exp(-jnp.log(MAX_PERIOD) * jnp.arange(half, dtype=jnp.float32) / half)
    ang = TIME_SCALE * jnp.asarray(t, jnp.float32)[..., None] * freqs
    return jnp.concatenate([jnp.cos(ang), jnp.sin(ang)], axis=-1)


class MLP(nn.Module):
    """``Dense(ratio · d) → GELU → Dense(d)``."""

    d_model: int
    ratio: int = 4
    dtype: jnp.dtype = jnp.float32
    zero_out: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = nn.gelu(nn.Dense(self.ratio * self.d_model, dtype=self.dtype, name="fc1")(x))
        init = nn.initializers.zeros if self.zero_out else nn.initializers.lecun_normal()
        return nn.Dense(self.d_model, dtype=self.dtype, kernel_init=init, name="fc2")(x)


def key_mask(mask: jax.Array | None) -> jax.Array | None:
    """Attention mask ``[..., 1, 1, K]`` (every head and query) from a key mask ``[..., K]``; None passes."""
    return None if mask is None else jnp.asarray(mask, bool)[..., None, None, :]


class SelfBlock(nn.Module):
    """Pre-LayerNorm transformer block: ``x + Attn(LN x)``, then ``x + MLP(LN x)``; ``mask [..., L]`` keys."""

    d_model: int
    heads: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        h = nn.LayerNorm(dtype=self.dtype, name="ln1")(x)
        x = x + nn.MultiHeadDotProductAttention(self.heads, dtype=self.dtype, name="attn")(h, h, mask=key_mask(mask))
        return x + MLP(self.d_model, dtype=self.dtype, name="mlp")(nn.LayerNorm(dtype=self.dtype, name="ln2")(x))
