"""DrQv2-style actor-critic for low-dimensional inputs (GenFlowRL Sec. 3.3, Table of hyperparameters).

GenFlowRL optimises its flow-conditioned policy on the hybrid reward (eq. 5) with DrQv2. With a
low-dimensional policy input DrQv2 reduces to n-step DDPG with a twin-Q minimum and a scheduled
exploration σ (SPEC.md §3):

* exploration: ``a = clamp(μ(s) + σ ε, −1+1e-6, 1−1e-6)``, ε ~ N(0, I) (DrQv2's ``TruncatedNormal``
  sampled without noise clip), σ = ``linear(std_init → std_final)`` over ``std_schedule_steps`` env steps;
* critic target ``y = R_n + γ_n · min(Q1', Q2')(s', a')`` with ``a' = clamp(μ(s') + clip(σ ε, ±c))``,
  ``c = std_clip = 0.3``, and ``γ_n`` = ``NStepBatch.discount`` (γ^m × non-terminal flags);
* critic loss ``mean((Q1 − y)²) + mean((Q2 − y)²)``;
* actor loss ``−mean(min(Q1, Q2)(s, clamp(μ(s) + clip(σ ε, ±c))))``, through the *updated* critic;
* soft target update ``θ' ← θ' + τ (θ − θ')`` of the critic (trunk included), once per update.

The clamp to ``[−1+1e-6, 1−1e-6]`` is straight-through (DrQv2's ``TruncatedNormal._clamp``): the value
is clamped, the gradient passes as if it were not. Both optimisers are Adam through
``optax.inject_hyperparams``, so the learning rate lives in the optimiser state and may be a traced
scalar per ``init`` call (``jax.vmap(agent.init)(keys, lrs)`` sweeps it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from gfrl_jax.agent.networks import Actor, Critic
from gfrl_jax.agent.replay import NStepBatch

__all__ = [
    "Agent",
    "AgentConfig",
    "AgentParams",
    "AgentState",
    "NStepBatch",
    "linear_schedule",
    "make_agent",
    "policy_sample",
]

COMPUTE_DTYPES = ("float32", "bfloat16")
ACTION_EPS = 1e-6  # DrQv2's TruncatedNormal keeps samples inside [−1 + eps, 1 − eps]


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """DrQv2 hyperparameters (GenFlowRL's Table of hyperparameters; DrQv2's defaults otherwise)."""

    hidden_dim: int = 1024
    """Width of the two hidden layers of the actor MLP and of each Q head."""
    feature_dim: int = 50
    """Output width of the Linear → LayerNorm → tanh trunk."""
    lr: float = 1e-4
    """Adam learning rate (actor and critic); the default of ``Agent.init``'s ``lr``."""
    gamma: float = 0.99
    """Discount γ; the replay sampler applies it (n-step returns), the agent only reads batch.discount."""
    n_step: int = 3
    """n of the n-step returns (used by the replay sampler)."""
    tau: float = 0.01
    """Soft target update rate of the critic, applied after every update."""
    std_init: float = 1.0
    """Exploration σ at env step 0."""
    std_final: float = 0.1
    """Exploration σ after ``std_schedule_steps`` env steps."""
    std_schedule_steps: int = 3_000_000
    """Env (agent) steps over which σ decays linearly: DrQv2's ``linear(1.0, 0.1, 3e6)``. A training run may
    vary it between members (``--sweep std_schedule_steps=...``, `gfrl_jax.train.HParams`)."""
    std_clip: float = 0.3
    """Clip of the target-policy and actor-loss noise σ ε."""
    batch_size: int = 256
    """Transitions per update (DrQv2: 256; with thousands of envs, larger)."""
    compute_dtype: str = "float32"
    """Precision of the networks' linear layers: "float32" (DrQv2) or "bfloat16" (ours, for the GPU's tensor cores;
    parameters, LayerNorm, Q values, losses and Adam stay float32; see `gfrl_jax.agent.networks`)."""

    def __post_init__(self) -> None:
        checks = [
            (self.hidden_dim >= 1, f"hidden_dim must be >= 1, got {self.hidden_dim}"),
            (self.feature_dim >= 1, f"feature_dim must be >= 1, got {self.feature_dim}"),
            (self.lr > 0, f"lr must be > 0, got {self.lr}"),
            (0.0 < self.gamma <= 1.0, f"gamma must lie in (0, 1], got {self.gamma}"),
            (self.n_step >= 1, f"n_step must be >= 1, got {self.n_step}"),
            (0.0 < self.tau <= 1.0, f"tau must lie in (0, 1], got {self.tau}"),
            (self.std_init >= 0, f"std_init must be >= 0, got {self.std_init}"),
            (self.std_final >= 0, f"std_final must be >= 0, got {self.std_final}"),
            (self.std_schedule_steps >= 1, f"std_schedule_steps must be >= 1, got {self.std_schedule_steps}"),
            (self.std_clip >= 0, f"std_clip must be >= 0, got {self.std_clip}"),
            (self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}"),
            (self.compute_dtype in COMPUTE_DTYPES,
             f"compute_dtype must be one of {', '.join(COMPUTE_DTYPES)}, got {self.compute_dtype!r}"),
        ]
        errors = [msg for ok, msg in checks if not ok]
        if errors:
            raise ValueError("invalid AgentConfig: " + "; ".join(errors))


@flax.struct.dataclass
class AgentParams:
    """Flax parameter pytrees of the actor, the critic and the critic's soft target copy."""

    actor: dict
    critic: dict
    critic_target: dict


@flax.struct.dataclass
class AgentState:
    """Everything an update changes: parameters, the two Adam states (each holding its learning rate in
    ``.hyperparams["learning_rate"]``) and the number of updates done (int32 scalar)."""

    params: AgentParams
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    update_step: jax.Array


class Agent(NamedTuple):
    """The pure functions of a DrQv2 agent, built by ``make_agent``.

    * ``init(key, lr=cfg.lr) -> AgentState``; ``lr`` a scalar that may be traced.
    * ``act(params, obs [..., O], key, std, deterministic=False) -> action [..., A]`` in [−1, 1];
      ``deterministic`` (static) returns the tanh mean μ(s), otherwise DrQv2's truncated-normal sample.
    * ``stddev(env_steps, duration=None) -> std``: the linear σ schedule of the config, over ``duration`` env
      steps when given (float32 scalar).
    * ``update(state, batch, key, std) -> (state, metrics)``: one critic step, one actor step and a soft
      target update; ``metrics`` maps ``"train/..."`` names to float32 scalars.
    """

    init: Callable[..., AgentState]
    act: Callable[..., jax.Array]
    stddev: Callable[..., jax.Array]
    update: Callable[[AgentState, NStepBatch, jax.Array, jax.Array], tuple[AgentState, dict[str, jax.Array]]]


def linear_schedule(step: jax.Array, init: jax.Array, final: jax.Array, duration: jax.Array) -> jax.Array:
    """DrQv2's ``linear(init, final, duration)``: ``(1 − f) init + f final`` with ``f = clip(step / duration,
    0, 1)``. Every argument may be traced (so σ endpoints can be swept); returns a float32 scalar or an
    array of ``step``'s shape."""
    frac = jnp.clip(jnp.asarray(step, jnp.float32) / jnp.asarray(duration, jnp.float32), 0.0, 1.0)
    return (1.0 - frac) * jnp.asarray(init, jnp.float32) + frac * jnp.asarray(final, jnp.float32)


def _straight_through_clamp(x: jax.Array) -> jax.Array:
    """Clamp to ``[−1+1e-6, 1−1e-6]`` in value, identity in gradient (DrQv2's ``TruncatedNormal._clamp``)."""
    clamped = jnp.clip(x, -1.0 + ACTION_EPS, 1.0 - ACTION_EPS)
    return x + jax.lax.stop_gradient(clamped - x)


def policy_sample(mu: jax.Array, key: jax.Array, std: jax.Array, clip: float | jax.Array | None = None) -> jax.Array:
    """Sample DrQv2's ``TruncatedNormal(mu, std).sample(clip)``: ``clamp(mu + clip(std ε, ±clip))``.

    ``mu [..., A]``; ``ε = jax.random.normal(key, mu.shape)``; ``clip=None`` leaves the noise unclipped
    (exploration), a number clips it (target policy smoothing and the actor loss). The clamp to
    ``[−1+1e-6, 1−1e-6]`` is straight-through, so ``∂a/∂mu = 1``.
    """
    noise = jnp.asarray(std, mu.dtype) * jax.random.normal(key, mu.shape, mu.dtype)
    if clip is not None:
        noise = jnp.clip(noise, -clip, clip)
    return _straight_through_clamp(mu + noise)


def explore_action(mu: jax.Array, noise: jax.Array, std: jax.Array) -> jax.Array:
    """The exploring action ``clamp(mu + std · noise)`` for a given unit-variance ``noise`` (``[..., A]``, like
    ``mu``): ``policy_sample(mu, key, std)`` is ``explore_action(mu, jax.random.normal(key, mu.shape), std)``."""
    return _straight_through_clamp(mu + jnp.asarray(std, mu.dtype) * noise.astype(mu.dtype))


def correlated_noise(prev: jax.Array, key: jax.Array, rho: jax.Array) -> jax.Array:
    """One step of exploration noise that is correlated in time (ours; DrQv2 draws it i.i.d., ``rho = 0``).

    The AR(1) (discretised Ornstein–Uhlenbeck) process ``ε_t = ρ ε_{t−1} + √(1 − ρ²) z_t``, ``z_t ~ N(0, I)``
    drawn as ``jax.random.normal(key, prev.shape)``: every ``ε_t`` is N(0, 1) when ``ε_0`` is, and
    corr(ε_t, ε_{t+s}) = ρ^s, so an excursion lasts about (1 + ρ) / (1 − ρ) steps (19 at ρ = 0.9) instead of one,
    long enough to close the gripper and lift in one go. ``rho = 0`` gives ``z_t`` exactly (DrQv2's draws).
    Colored exploration noise for off-policy RL: Eberhard et al., "Pink Noise Is All You Need", ICLR 2023.
    """
    rho = jnp.asarray(rho, prev.dtype)
    z = jax.random.normal(key, prev.shape, prev.dtype)
    return rho * prev + jnp.sqrt(1.0 - rho * rho) * z


def _global_norm(tree) -> jax.Array:
    return optax.global_norm(tree).astype(jnp.float32)


def make_agent(obs_size: int, action_size: int, cfg: AgentConfig, axis_name: str | None = None) -> Agent:
    """Build the DrQv2 agent for a flat observation ``[O]`` and actions in ``[−1, 1]^A``.

    All returned functions are pure, jittable and vmappable (over seeds and over ``lr`` / ``std``).
    ``axis_name`` (data-parallel training, `gfrl_jax.parallel`): ``update`` averages both gradients and its
    metrics over that named axis (``lax.pmean``), so every shard of a member applies the same step from its own
    local batch, as one update on the union of the batches would (equal shard batch sizes).
    """

    def mean_over_shards(tree):
        return tree if axis_name is None else jax.lax.pmean(tree, axis_name)

    if obs_size < 1 or action_size < 1:
        raise ValueError(f"make_agent needs obs_size >= 1 and action_size >= 1, got {obs_size}, {action_size}")
    dtype = jnp.dtype(cfg.compute_dtype)
    actor = Actor(action_size=action_size, feature_dim=cfg.feature_dim, hidden_dim=cfg.hidden_dim, dtype=dtype)
    critic = Critic(feature_dim=cfg.feature_dim, hidden_dim=cfg.hidden_dim, dtype=dtype)

    def optimizer(lr) -> optax.GradientTransformation:
        return optax.inject_hyperparams(optax.adam, hyperparam_dtype=jnp.float32)(learning_rate=lr)

    # The learning rate used by `update` is read from the optimiser state, not from this instance.
    tx = optimizer(cfg.lr)

    def init(key: jax.Array, lr: jax.Array | float | None = None) -> AgentState:
        """Fresh parameters (orthogonal weights, zero biases) and Adam states with learning rate ``lr``."""
        lr = cfg.lr if lr is None else lr
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, obs_size), jnp.float32)
        act = jnp.zeros((1, action_size), jnp.float32)
        actor_params = actor.init(k_actor, obs)
        critic_params = critic.init(k_critic, obs, act)
        lr = jnp.asarray(lr, jnp.float32)
        params = AgentParams(
            actor=actor_params,
            critic=critic_params,
            critic_target=jax.tree.map(jnp.copy, critic_params),
        )
        return AgentState(
            params=params,
            actor_opt=optimizer(lr).init(actor_params),
            critic_opt=optimizer(lr).init(critic_params),
            update_step=jnp.zeros((), jnp.int32),
        )

    def act(
        params: AgentParams, obs: jax.Array, key: jax.Array, std: jax.Array, deterministic: bool = False
    ) -> jax.Array:
        """``obs [..., O] -> action [..., A]``: μ(s) if ``deterministic`` (a static bool) else
        ``clamp(μ(s) + σ ε)`` with unclipped noise, as DrQv2's ``act`` in training mode."""
        mu = actor.apply(params.actor, obs)
        if deterministic:
            return mu
        return policy_sample(mu, key, std, clip=None)

    def stddev(env_steps: jax.Array, duration: jax.Array | None = None) -> jax.Array:
        """σ at ``env_steps``: ``linear(std_init, std_final, duration)``, ``duration`` (may be traced: a member's
        swept value) defaulting to the config's ``std_schedule_steps``."""
        return linear_schedule(env_steps, cfg.std_init, cfg.std_final,
                               cfg.std_schedule_steps if duration is None else duration)

    def update(
        state: AgentState, batch: NStepBatch, key: jax.Array, std: jax.Array
    ) -> tuple[AgentState, dict[str, jax.Array]]:
        """One DrQv2 update on ``batch`` (fields ``[B, ...]``) with exploration σ = ``std``.

        ``key`` is split once, ``k_critic, k_actor = jax.random.split(key)``; each draws
        ``ε = jax.random.normal(k, [B, A])`` for ``policy_sample`` (target action, then actor-loss
        action). Order as in DrQv2: critic step (target from the target critic), actor step through
        the updated critic, then the soft target update.
        """
        params = state.params
        k_critic, k_actor = jax.random.split(key)
        std = jnp.asarray(std, jnp.float32)

        # Critic target: y = R_n + γ_n min(Q1', Q2')(s', μ(s') + clip(σ ε, ±c)).
        next_mu = actor.apply(params.actor, batch.next_obs)
        next_action = policy_sample(next_mu, k_critic, std, clip=cfg.std_clip)
        tq1, tq2 = critic.apply(params.critic_target, batch.next_obs, next_action)
        target_q = jax.lax.stop_gradient(batch.reward + batch.discount * jnp.minimum(tq1, tq2))

        def critic_loss_fn(critic_params):
            q1, q2 = critic.apply(critic_params, batch.obs, batch.action)
            loss = jnp.mean(jnp.square(q1 - target_q)) + jnp.mean(jnp.square(q2 - target_q))
            return loss, 0.5 * (jnp.mean(q1) + jnp.mean(q2))

        (critic_loss, q_mean), critic_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(params.critic)
        critic_grads = mean_over_shards(critic_grads)
        critic_updates, critic_opt = tx.update(critic_grads, state.critic_opt, params.critic)
        critic_params = optax.apply_updates(params.critic, critic_updates)

        # Actor: maximise min(Q1, Q2) of the freshly updated critic.
        def actor_loss_fn(actor_params):
            mu = actor.apply(actor_params, batch.obs)
            action = policy_sample(mu, k_actor, std, clip=cfg.std_clip)
            q1, q2 = critic.apply(critic_params, batch.obs, action)
            return -jnp.mean(jnp.minimum(q1, q2))

        actor_loss, actor_grads = jax.value_and_grad(actor_loss_fn)(params.actor)
        actor_grads = mean_over_shards(actor_grads)
        actor_updates, actor_opt = tx.update(actor_grads, state.actor_opt, params.actor)
        actor_params = optax.apply_updates(params.actor, actor_updates)

        critic_target = jax.tree.map(lambda tgt, new: tgt + cfg.tau * (new - tgt), params.critic_target, critic_params)
        new_state = AgentState(
            params=AgentParams(actor=actor_params, critic=critic_params, critic_target=critic_target),
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            update_step=state.update_step + 1,
        )
        metrics = {
            "train/critic_loss": critic_loss,
            "train/actor_loss": actor_loss,
            "train/q_mean": q_mean,
            "train/target_q": jnp.mean(target_q),
            "train/batch_reward": jnp.mean(batch.reward),
            "train/actor_std": std,
            "train/critic_grad_norm": _global_norm(critic_grads),
            "train/actor_grad_norm": _global_norm(actor_grads),
        }
        return new_state, mean_over_shards({k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()})

    return Agent(init=init, act=act, stddev=stddev, update=update)
