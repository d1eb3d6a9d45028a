"""Random network distillation (RND; Burda et al., 2019): the novelty bonus baseline of the paper's MetaWorld
comparison (PSR, RND, VIPER, Diffusion Reward).

A fixed, randomly initialised *target* network f maps a normalised observation to ``out_dim`` features; a
*predictor* f̂ of the same shape is trained to match it on the observations the agent visits. The intrinsic
reward of a next observation s' is the prediction error, scaled by a running standard deviation of that error
so that its size does not drift while the predictor learns::

    x = clip((s' − μ_obs) / σ_obs, −5, 5)
    e(s') = ‖f̂(x) − f(x)‖² / out_dim
    r_int(s') = e(s') / sqrt(Var[e] + 1e-8)

and the agent learns from ``r + coef · r_int`` (β = 0 in eq. 5 for the pure RND baseline: the sparse reward
plus novelty). As in RND, μ_obs and σ_obs are running moments of the visited observations, and Var[e] a running
variance of the raw errors; all three are updated from each batch of fresh observations (Chan et al.'s parallel
merge of moments). The predictor takes one Adam step per vector env step on that batch.

Networks (ours, RND's spirit at low dimension): ``Linear(hidden) → ReLU → Linear(hidden) → ReLU →
Linear(out_dim)`` for both; the target's extra depth of the original (for pixels) is not needed here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from gfrl_jax.agent.init import orthogonal

OBS_CLIP = 5.0


@dataclasses.dataclass(frozen=True)
class RNDConfig:
    """RND settings; ``coef = 0`` turns RND off (the default: GenFlowRL and PSR runs carry no RND state)."""

    coef: float = 0.0
    """Weight of the normalised intrinsic reward added to the task reward (ours for the baseline: 0.1, so that
    a novelty of one running std is worth 1/10 of success)."""
    hidden_dim: int = 256
    out_dim: int = 64
    lr: float = 1e-4
    """Adam learning rate of the predictor."""

    def __post_init__(self) -> None:
        if not self.coef >= 0:
            raise ValueError(f"rnd.coef must be >= 0, got {self.coef}")
        for name in ("hidden_dim", "out_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"rnd.{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"rnd.lr must be > 0, got {self.lr}")

    @property
    def enabled(self) -> bool:
        return self.coef > 0


class _Net(nn.Module):
    hidden_dim: int
    out_dim: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        init = orthogonal(scale=2.0**0.5)
        x = nn.relu(nn.Dense(self.hidden_dim, kernel_init=init)(x))
        x = nn.relu(nn.Dense(self.hidden_dim, kernel_init=init)(x))
        return nn.Dense(self.out_dim, kernel_init=orthogonal(scale=1.0))(x)


@flax.struct.dataclass
class Moments:
    """Running mean / variance of a quantity over ``count`` samples (``mean``, ``var`` of any shape)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def zeros(cls, shape: tuple[int, ...]) -> Moments:
        return cls(jnp.zeros(shape, jnp.float32), jnp.ones(shape, jnp.float32), jnp.asarray(1e-4, jnp.float32))

    def update(self, x: jax.Array, axis_name: str | None = None) -> Moments:
        """Merge the batch ``x [B, ...]`` (Chan et al.'s parallel formula). With ``axis_name`` the batch is the
        union of every shard's ``x`` along that named axis (data-parallel training; equal shard sizes)."""
        if axis_name is None:
            b_mean, b_var = jnp.mean(x, axis=0), jnp.var(x, axis=0)
            b_count = jnp.asarray(x.shape[0], jnp.float32)
        else:
            b_mean = jax.lax.pmean(jnp.mean(x, axis=0), axis_name)
            b_var = jax.lax.pmean(jnp.mean(jnp.square(x - b_mean), axis=0), axis_name)
            b_count = jax.lax.psum(jnp.asarray(x.shape[0], jnp.float32), axis_name)
        total = self.count + b_count
        delta = b_mean - self.mean
        mean = self.mean + delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta ** 2 * self.count * b_count / total
        return Moments(mean, m2 / total, total)


@flax.struct.dataclass
class RNDState:
    target: dict
    predictor: dict
    opt: optax.OptState
    obs: Moments
    err: Moments


class RND(NamedTuple):
    """Pure RND functions: ``init(key) -> RNDState``, ``bonus(state, obs [B, O]) -> [B]`` (normalised
    intrinsic reward), ``update(state, obs [B, O]) -> (state, metrics)``."""

    init: Callable[[jax.Array], RNDState]
    bonus: Callable[[RNDState, jax.Array], jax.Array]
    update: Callable[[RNDState, jax.Array], tuple[RNDState, dict[str, jax.Array]]]


def make_rnd(obs_size: int, cfg: RNDConfig, axis_name: str | None = None) -> RND:
    """The RND functions for observations ``[O]``. ``axis_name`` (data-parallel training): moments, predictor
    gradients and the loss are merged over that named axis, so every shard keeps the same RND state."""
    net = _Net(cfg.hidden_dim, cfg.out_dim)
    tx = optax.adam(cfg.lr)

    def init(key: jax.Array) -> RNDState:
        k_t, k_p = jax.random.split(key)
        dummy = jnp.zeros((1, obs_size), jnp.float32)
        target = net.init(k_t, dummy)
        predictor = net.init(k_p, dummy)
        return RNDState(target, predictor, tx.init(predictor), Moments.zeros((obs_size,)), Moments.zeros(()))

    def _normalise(state: RNDState, obs: jax.Array) -> jax.Array:
        x = (obs.astype(jnp.float32) - state.obs.mean) / jnp.sqrt(state.obs.var + 1e-8)
        return jnp.clip(x, -OBS_CLIP, OBS_CLIP)

    def _error(predictor: dict, state: RNDState, x: jax.Array) -> jax.Array:
        return jnp.mean((net.apply(predictor, x) - jax.lax.stop_gradient(net.apply(state.target, x))) ** 2, -1)

    def bonus(state: RNDState, obs: jax.Array) -> jax.Array:
        err = _error(state.predictor, state, _normalise(state, obs))
        return err / jnp.sqrt(state.err.var + 1e-8)

    def update(state: RNDState, obs: jax.Array) -> tuple[RNDState, dict[str, jax.Array]]:
        state = state.replace(obs=state.obs.update(obs.astype(jnp.float32), axis_name))
        x = _normalise(state, obs)

        def loss_fn(p):
            e = _error(p, state, x)
            return jnp.mean(e), e

        (loss, err), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.predictor)
        if axis_name is not None:
            grads, loss = jax.lax.pmean((grads, loss), axis_name)
        upd, opt = tx.update(grads, state.opt, state.predictor)
        state = state.replace(predictor=optax.apply_updates(state.predictor, upd), opt=opt,
                              err=state.err.update(jax.lax.stop_gradient(err), axis_name))
        return state, {"train/rnd_loss": loss}

    return RND(init=init, bonus=bonus, update=update)
