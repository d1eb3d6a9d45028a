"""Flax modules of the DrQv2-style actor and twin critic (GenFlowRL Sec. 3.3, SPEC.md §3).

GenFlowRL trains its flow-conditioned policy with DrQv2 (Yarats et al., 2022). Its policy input is a
low-dimensional vector (robot state, observed and generated δ-flow, centroids), so there is no conv
encoder and no random-shift augmentation: the observation goes straight into DrQv2's "trunk"
``Linear → LayerNorm → tanh`` (``feature_dim`` features). The actor and the critic each own a trunk;
inside the critic one trunk feeds both Q heads, as in DrQv2.

Initialisation follows DrQv2's ``utils.weight_init``: orthogonal weights (gain 1) and zero biases for
every linear layer (`gfrl_jax.agent.init.orthogonal`: Flax's, vmap-safe on XLA:CPU); LayerNorm starts at scale 1,
bias 0. LayerNorm uses ε = 1e-5 (PyTorch's default,
which DrQv2 inherits) rather than Flax's 1e-6.

Precision (``dtype``, our option; ``AgentConfig.compute_dtype``): the linear layers compute in ``dtype`` (float32 by
default, as DrQv2; bfloat16 halves the cost of the GEMMs on a GPU's tensor cores), while parameters, LayerNorm,
each head's output layer (so the actions and Q values) and so every loss and gradient stay float32.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from gfrl_jax.agent.init import orthogonal

LAYER_NORM_EPS = 1e-5


def _dense(features: int, dtype: jnp.dtype, name: str | None = None) -> nn.Dense:
    """A linear layer with DrQv2's initialisation (orthogonal kernel, zero bias), float32 parameters, computing
    in ``dtype``."""
    return nn.Dense(
        features,
        kernel_init=orthogonal(scale=1.0),
        bias_init=nn.initializers.zeros,
        dtype=dtype,
        param_dtype=jnp.float32,
        name=name,
    )


class Trunk(nn.Module):
    """DrQv2's trunk: ``tanh(LayerNorm(W x + b))``.

    Maps ``obs [..., O]`` to ``features [..., feature_dim]`` in (−1, 1) (float32; the linear layer computes in
    ``dtype``).
    """

    feature_dim: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        h = _dense(self.feature_dim, self.dtype, name="linear")(obs).astype(jnp.float32)
        h = nn.LayerNorm(epsilon=LAYER_NORM_EPS, dtype=jnp.float32, name="norm")(h)
        return jnp.tanh(h)


class MLP(nn.Module):
    """``Linear → ReLU → Linear → ReLU → Linear``: the two-hidden-layer head of DrQv2's actor and critic.

    The hidden layers compute in ``dtype``; the output layer always computes in float32, so a Q value of ~50
    is not rounded to bfloat16's 8 significant bits (steps of 0.25) before it enters the TD loss. The output
    layer is a ``hidden_dim × out_dim`` GEMV, a negligible share of the cost.
    """

    hidden_dim: int
    out_dim: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = nn.relu(_dense(self.hidden_dim, self.dtype, name="hidden_0")(x))
        x = nn.relu(_dense(self.hidden_dim, self.dtype, name="hidden_1")(x))
        return _dense(self.out_dim, jnp.float32, name="out")(x.astype(jnp.float32))


class Actor(nn.Module):
    """Deterministic part of DrQv2's policy: the tanh mean ``μ(s)``.

    ``__call__(obs [..., O]) -> mu [..., A]`` with ``mu = tanh(MLP(trunk(obs)))`` in (−1, 1). The
    exploration σ is not learned: it comes from the linear schedule (see ``drqv2.linear_schedule``) and
    is added by the caller (DrQv2's ``TruncatedNormal(mu, std)``).
    """

    action_size: int
    feature_dim: int = 50
    hidden_dim: int = 1024
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        h = Trunk(self.feature_dim, self.dtype, name="trunk")(obs)
        return jnp.tanh(MLP(self.hidden_dim, self.action_size, self.dtype, name="policy")(h))


class Critic(nn.Module):
    """DrQv2's twin critic: one shared trunk, two Q heads.

    ``__call__(obs [..., O], action [..., A]) -> (q1 [...], q2 [...])`` with
    ``q_k = MLP_k(concat(trunk(obs), action))``.
    """

    feature_dim: int = 50
    hidden_dim: int = 1024
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = Trunk(self.feature_dim, self.dtype, name="trunk")(obs)
        ha = jnp.concatenate([h, action.astype(h.dtype)], axis=-1)
        q1 = MLP(self.hidden_dim, 1, self.dtype, name="q1")(ha)[..., 0]
        q2 = MLP(self.hidden_dim, 1, self.dtype, name="q2")(ha)[..., 0]
        return q1, q2
