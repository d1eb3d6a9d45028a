"""The compiled training core: one DrQv2-style actor-critic learning from the δ-flow hybrid reward.

`make_trainer(cfg, env, eval_env)` returns pure functions (PureJaxRL style, STYLE.md §4) over one *member*
(one seed, one value of a swept hyperparameter); the host driver (`gfrl_jax.run`) vmaps them over members and
jits them once:

- `init(key, hp) -> RunnerState`
- `chunk(runner, hp) -> (runner, metrics)`: `cfg.episodes_per_chunk` episodes; every vector step acts, steps all
  envs, recomputes the reward, inserts into the on-device replay and runs `cfg.updates_per_step` updates. The
  member's first episode is DrQv2's seed frames: uniform random actions and no updates (with thousands of envs one
  episode holds far more than DrQv2's 4000 frames); the same compiled program serves it (a traced flag).
- `evaluate(params, key, hp) -> metrics`: deterministic rollouts from held-out demos.

Data-parallel training (`gfrl_jax.parallel`, `TrainConfig.parallel = "data"`): with `num_shards = D > 1` the
functions describe one *shard* of a member: `num_envs / D` envs with their own replay buffer (the same number of
vector steps), `batch_size / D` transitions per update and `eval_episodes / D` evaluation episodes. Gradients,
RND moments and every metric are averaged over the named axis `data_axis` (`lax.pmean`), so all shards of a member
hold the same parameters, and an update is the one of a global batch of `batch_size` stratified over shards. Shard
`i` draws its envs' randomness from `fold_in(key, i)`; its parameters from the member's key.

Episodes are synchronous: every env is reset together at the start of an episode (the task's horizon is a fixed
100 agent steps and success does not end an episode), so there is no per-step reset and no `lax.cond` that vmap
would turn into computing both branches. An env whose physics produced a NaN (`metrics["nan"]`) is restarted from
its own start state of that episode; its transition is stored as terminal with reward 0 and counted.

The reward stored in the replay is recomputed here from the env's signals, eq. 5 with R_δ of eq. 4:
`hybrid_reward(d_grip, subgoal, success, s + (1 − s) g (1 − clip(e / C', 0, 1)), α, β, τ)`, with
e = flow_err2_tr + λ flow_err2_rot, C' = C · the env's `flow/scale_factor` (1 unless its `flow_scale_ref_px` is set)
(g = flow_gate + (1 − flow_gate) · gate_floor, `flow_gate` the env's 0/1, 1 unless a grasping task's `flow_gate`
is "lift" or "no_drag"; s = subgoal_share, 0: eq. 5), so that C, λ, gate_floor, s, α, β, τ are traced per member
(a sweep is a vmap). With the member's values equal to the env's config this is exactly the env's own `reward`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from gfrl_jax import flow
from gfrl_jax import parallel as gpar
from gfrl_jax.agent import drqv2, replay
from gfrl_jax.agent import rnd as grnd
from gfrl_jax.config import SWEEPABLE, TrainConfig, replay_steps

Metrics = dict[str, jax.Array]


@flax.struct.dataclass
class HParams:
    """Scalar hyperparameters that may differ between vmapped members (all float32 scalars): one field per name of
    `config.SWEEPABLE`."""

    lr: jax.Array
    flow_scale: jax.Array
    rot_weight: jax.Array  # λ on eq. 4's squared rotation error (gfrl_jax.flow.flow_error2); 1: the paper
    alpha: jax.Array
    beta: jax.Array
    tau: jax.Array
    rnd_coef: jax.Array  # weight of the RND bonus (used only where the program carries RND: cfg.rnd_enabled)
    std_schedule_steps: jax.Array  # env steps of this member over which the exploration σ decays (DrQv2's linear)
    explore_std_max: jax.Array  # mixed exploration: env i of E keeps σ >= explore_std_max · i / (E − 1)
    explore_noise_corr: jax.Array  # ρ of the AR(1) exploration noise (drqv2.correlated_noise); 0: i.i.d., DrQv2
    gate_floor: jax.Array  # share of the flow term kept where the env's flow gate is shut (flow.soft_gate)
    subgoal_share: jax.Array  # share of β paid for holding the subgoal whatever R_δ (flow.held_flow_term)

    @staticmethod
    def values(cfg: TrainConfig, **swept: float) -> dict[str, float]:
        """The member's hyperparameters as Python floats: the config's, with ``swept`` ones replaced."""
        nested = {"rnd_coef": cfg.rnd.coef, "std_schedule_steps": cfg.agent.std_schedule_steps}  # in sub-configs
        base = {k: float(nested[k] if k in nested else getattr(cfg, k)) for k in SWEEPABLE}
        return {**base, **{k: float(v) for k, v in swept.items()}}

    @classmethod
    def from_config(cls, cfg: TrainConfig, **swept: float) -> HParams:
        return cls(**{k: jnp.asarray(v, jnp.float32) for k, v in cls.values(cfg, **swept).items()})


@flax.struct.dataclass
class RunnerState:
    """Everything a member carries between chunks. Env states are not carried: each episode starts by a reset."""

    agent: drqv2.AgentState
    replay: replay.ReplayState
    key: jax.Array
    env_steps: jax.Array  # int32 scalar, env steps of this member so far (all its envs)
    learn_from: jax.Array  # int32 scalar: act at random and skip updates while env_steps < learn_from
    rnd: Any = None  # grnd.RNDState when cfg.rnd_enabled (the RND baseline), else None


class Trainer(NamedTuple):
    init: Callable[[jax.Array, HParams], RunnerState]
    chunk: Callable[[RunnerState, HParams], tuple[RunnerState, Metrics]]
    evaluate: Callable[[drqv2.AgentParams, jax.Array, HParams], Metrics]
    agent: drqv2.Agent


def task_reward_terms(metrics: dict[str, jax.Array], hp: HParams) -> dict[str, jax.Array]:
    """Eq. 5's terms (:func:`gfrl_jax.flow.reward_terms`: ``reward/approach``, ``reward/subgoal``,
    ``reward/flow``, ``reward/success``, ``reward/total``) and eq. 4's gated ``reward/delta``, each `[E]`, from the
    env's signals and the member's hyperparameters (C, λ, α, β, τ, gate floor, subgoal share); R_δ = 0 at the
    steps the env marks ``flow/unseen`` (no tracked keypoint visible).

    The env reports the same keys under its own config; in a run of several members (a sweep, or ``--together``
    baselines, whose env carries the sweep's base β) those are not any member's, so the trainer logs these."""
    err2 = metrics["flow_err2_tr"] + hp.rot_weight * metrics["flow_err2_rot"]  # eq. 4's numerator, λ-weighted
    gate = flow.soft_gate(metrics["flow_gate"], hp.gate_floor)  # the env's flow gate (0/1), softened
    # the member's C × the episode's factor (the env's flow_scale_ref_px; 1 when off)
    r_delta = gate * flow.reward_from_error2(err2, hp.flow_scale * metrics["flow/scale_factor"])
    r_delta = jnp.where(metrics["flow/unseen"] > 0.5, 0.0, r_delta)  # no keypoint visible: R_δ = 0, as the env's
    terms = flow.reward_terms(
        metrics["d_grip"], metrics["subgoal"], metrics["success"], flow.held_flow_term(r_delta, hp.subgoal_share),
        hp.alpha, hp.beta, hp.tau,
    )
    return {**terms, "reward/delta": r_delta}


def task_reward(metrics: dict[str, jax.Array], hp: HParams) -> jax.Array:
    """Eq. 5 (hybrid reward) with eq. 4's R_δ, from the env's signals and the member's hyperparameters. `[E]`."""
    return task_reward_terms(metrics, hp)["reward/total"]


def carry_means(metrics: Metrics) -> Metrics:
    """The env's ``flow/carry_*`` metrics (each × the carry indicator ``flow/carry``: subgoal held, no success yet,
    where eq. 5's flow term acts) as means over the carry steps alone: the chunk's mean of each divided by the
    mean of ``flow/carry`` (NaN in a chunk without any carry step). ``flow/carry`` stays the share of steps."""
    out = dict(metrics)
    if "flow/carry" in out:
        share = out["flow/carry"]
        for k in out:
            if k.startswith("flow/carry_"):
                out[k] = jnp.where(share > 0, out[k] / jnp.where(share > 0, share, 1.0), jnp.nan)
    return out


def _tied_to(key: jax.Array, tree: Any) -> Any:
    """`tree` with the same values, every leaf made to depend on `key` (an exact zero from its bits is added).

    Used on the initial carry of a scan over env steps: under the members' vmap a leaf that does not depend on
    the member (zeros, the reset's constants) enters the scan unbatched, and `lax.scan`'s batching rule finds
    which carries are batched by a fixpoint that batches the whole body again each time one turns batched. The
    env step's body, and the physics loop inside it, were batched 5 times per trace (2 + 3 passes) instead of
    once, which made lowering a run's programs several seconds slower. A leaf tied to the member's key is
    batched from the start. The values do not change (x + 0, or x | False; −0.0 becomes +0.0)."""
    bits = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    zero = bits.reshape(-1)[0] & 0  # uint32 0

    def tie(x):
        x = jnp.asarray(x)
        return x | zero.astype(bool) if x.dtype == jnp.bool_ else x + zero.astype(x.dtype)

    return jax.tree_util.tree_map(tie, tree)


def _tree_where(mask: jax.Array, a: Any, b: Any) -> Any:
    """Per-env select between two batched pytrees (`mask [E]`)."""

    def sel(x, y):
        m = mask.reshape(mask.shape + (1,) * (x.ndim - 1))
        return jnp.where(m, x, y)

    return jax.tree_util.tree_map(sel, a, b)


def batched_reset(reset: Callable[[jax.Array], Any], batch: int) -> Callable[[jax.Array], Any]:
    """`keys [B, 2] -> env states [B, ...]` from one env's `reset(key)`: a vmap over all B at once when `batch` is 0
    or ≥ B, else a `lax.map` over B // batch vmapped batches of `batch` keys (the remainder vmapped after them),
    with the temporary memory of `batch` resets (`TrainConfig.reset_batch`): each env gets the state a reset of
    its batch alone gives (equal to an all-at-once reset's to rounding). B is static, so the choice is made at
    trace time. (`lax.map`'s own `batch_size` fails on the zero-sized leaves some env states carry, a
    `reshape(-1, ...)` of an empty array, hence the explicit shapes.)"""
    v_reset = jax.vmap(reset)

    def run(keys: jax.Array) -> Any:
        n = keys.shape[0]
        if batch <= 0 or batch >= n:
            return v_reset(keys)
        full = n // batch * batch
        mapped = jax.lax.map(v_reset, keys[:full].reshape(n // batch, batch, *keys.shape[1:]))
        mapped = jax.tree_util.tree_map(lambda x: x.reshape(full, *x.shape[2:]), mapped)
        if full == n:
            return mapped
        rest = v_reset(keys[full:])
        return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), mapped, rest)

    return run


def make_trainer(
    cfg: TrainConfig, env: Any, eval_env: Any, num_shards: int = 1, data_axis: str | None = None
) -> Trainer:
    """Build the pure training functions of one member (or, with `num_shards > 1`, of one data-parallel shard
    of a member, collectives over the named axis `data_axis`) for `env` (train bank) and `eval_env` (held-out)."""
    if num_shards > 1 and data_axis is None:
        raise ValueError("make_trainer: num_shards > 1 needs data_axis, the axis the shards are mapped over")
    gpar.check_data_split(cfg, num_shards)
    horizon = env.episode_length
    num_envs = cfg.num_envs // num_shards  # this shard's envs
    batch_size = cfg.batch_size // num_shards
    eval_episodes = cfg.eval_episodes // num_shards
    agent_cfg = drqv2.AgentConfig(**{**cfg.agent.__dict__, "batch_size": batch_size})
    agent = drqv2.make_agent(env.observation_size, env.action_size, agent_cfg, axis_name=data_axis)
    obs_dtype = jnp.bfloat16 if cfg.replay_dtype == "bfloat16" else jnp.float32
    capacity = replay_steps(cfg)  # vector steps: every shard keeps as many steps of its own envs
    rnd = grnd.make_rnd(env.observation_size, cfg.rnd, axis_name=data_axis) if cfg.rnd_enabled else None
    v_reset = batched_reset(env.reset, cfg.reset_batch_size)
    v_step = jax.vmap(env.step)
    seed_steps = cfg.num_envs * horizon  # DrQv2's seed frames: the first episode acts uniformly at random
    # i / (E − 1) for this shard's env i (cfg.explore_std_max: the mixed-exploration floor's spread over envs)
    env_spread = jnp.linspace(0.0, 1.0, num_envs, dtype=jnp.float32)

    def shard_mean(tree):
        return tree if data_axis is None else jax.lax.pmean(tree, data_axis)

    def shard_key(key: jax.Array) -> jax.Array:
        return key if data_axis is None else jax.random.fold_in(key, jax.lax.axis_index(data_axis))

    def init(key: jax.Array, hp: HParams) -> RunnerState:
        k_agent, k_run, k_rnd = jax.random.split(key, 3)
        k_run = shard_key(k_run)  # parameters are the member's; env randomness is the shard's own
        return RunnerState(
            agent=agent.init(k_agent, hp.lr),
            replay=replay.replay_init(capacity, num_envs, env.observation_size, env.action_size, obs_dtype),
            key=k_run,
            env_steps=jnp.zeros((), jnp.int32),
            learn_from=jnp.asarray(seed_steps, jnp.int32),
            rnd=rnd.init(k_rnd) if rnd is not None else None,
        )

    def run_episode(runner: RunnerState, hp: HParams) -> tuple[RunnerState, Metrics]:
        key, k_reset = jax.random.split(runner.key)
        start = v_reset(jax.random.split(k_reset, num_envs))
        learning = runner.env_steps >= runner.learn_from  # traced: the same program serves the seed episode

        def vector_step(carry, t):
            runner, env_state, prev_noise = carry
            key, k_act, k_rand, k_upd = jax.random.split(runner.key, 4)
            # the agent's σ schedule, with the member's (sweepable) duration; per env, the mixed-exploration floor
            std = agent.stddev(runner.env_steps, hp.std_schedule_steps)
            act_std = jnp.maximum(std, hp.explore_std_max * env_spread)[:, None]  # [E, 1]
            # ε_t [E, A], N(0, 1) per env and action dim, AR(1) in time with ρ = explore_noise_corr (0: i.i.d.,
            # the same draws as agent.act's)
            noise = drqv2.correlated_noise(prev_noise, k_act, hp.explore_noise_corr)
            mu = agent.act(runner.agent.params, env_state.obs, k_act, jnp.zeros(()), True)
            action = drqv2.explore_action(mu, noise, act_std)
            uniform = jax.random.uniform(k_rand, action.shape, minval=-1.0, maxval=1.0)
            action = jnp.where(learning, action, uniform)
            nxt = v_step(env_state, action)
            nan = nxt.metrics["nan"] > 0
            terms = task_reward_terms(nxt.metrics, hp)  # the member's eq. 5, [E] each
            task_r = jnp.where(nan, 0.0, terms["reward/total"])
            reward, rnd_state, rnd_metrics = task_r, runner.rnd, {}
            if rnd is not None:  # RND baseline: the novelty of s' under the current predictor, then one step on it
                bonus = rnd.bonus(runner.rnd, nxt.obs)
                reward = task_r + jnp.where(nan, 0.0, hp.rnd_coef * bonus)
                rnd_state, rnd_metrics = rnd.update(runner.rnd, nxt.obs)
                rnd_metrics["train/rnd_bonus"] = jnp.mean(bonus)
                rnd_metrics["train/reward_learned"] = jnp.mean(reward)  # eq. 5 + rnd_coef · bonus: what the agent sees
            last = t == horizon - 1
            tr = replay.Transition(
                obs=env_state.obs,
                action=action,
                reward=reward,
                discount=jnp.where(nan, 0.0, 1.0),
                boundary=jnp.where(last, 1.0, nxt.done),
                next_obs=nxt.obs,
            )
            buf = replay.replay_insert(runner.replay, tr)
            nxt = _tree_where(nan, start, nxt)
            agent_state, upd_metrics = runner.agent, {}
            if cfg.updates_per_step > 0:

                def one_update(a_state, k):
                    k_s, k_u = jax.random.split(k)
                    batch = replay.replay_sample(buf, k_s, batch_size, agent_cfg.n_step, agent_cfg.gamma)
                    return agent.update(a_state, batch, k_u, std)

                new_state, upd_metrics = jax.lax.scan(
                    one_update, agent_state, jax.random.split(k_upd, cfg.updates_per_step)
                )
                # no updates during the seed episode (computed and discarded: under vmap a cond would too)
                agent_state = jax.tree_util.tree_map(
                    lambda new, old: jnp.where(learning, new, old), new_state, agent_state
                )
                upd_metrics = jax.tree_util.tree_map(jnp.mean, upd_metrics)
            # the env's flow diagnostics, its eq. 5 terms replaced by the member's (the env's are under its own
            # config: in a sweep or a --together run not any member's), R_δ at the carry steps with them
            member_terms = dict(terms)
            if "flow/carry" in nxt.metrics:
                member_terms["flow/carry_r_delta"] = terms["reward/delta"] * nxt.metrics["flow/carry"]
            step_metrics = {
                k: jnp.mean(member_terms.get(k, v)) for k, v in nxt.metrics.items()
                if k.startswith(("reward/", "flow/")) or k == "subgoal"
            }
            step_metrics["train/reward"] = jnp.mean(task_r)  # the task's reward (eq. 5), without any RND bonus
            nan_count = jnp.sum(nan.astype(jnp.float32))
            step_metrics["train/success"] = jnp.mean(nxt.metrics["episode_success"]) * last
            step_metrics["train/std"] = std
            step_metrics["train/act_std"] = jnp.mean(act_std)  # σ(t) with the mixed-exploration floor, env mean
            # E[ε_t ε_{t−1}] over envs and action dims: ≈ ρ (explore_noise_corr); the first step's pairs ε_0 ε_1
            step_metrics["train/noise_corr"] = jnp.mean(noise * prev_noise)
            step_metrics.update(upd_metrics)
            step_metrics.update(rnd_metrics)
            step_metrics = shard_mean(step_metrics)
            step_metrics["train/nan"] = nan_count if data_axis is None else jax.lax.psum(nan_count, data_axis)
            runner = runner.replace(
                agent=agent_state, replay=buf, key=key, env_steps=runner.env_steps + cfg.num_envs, rnd=rnd_state
            )
            return (runner, nxt, noise), step_metrics

        runner = runner.replace(key=key)
        # ε_0 ~ N(0, I) [E, A], the AR(1) noise's stationary law (its own key: the other streams are unchanged)
        noise0 = jax.random.normal(jax.random.fold_in(k_reset, 1), (num_envs, env.action_size), jnp.float32)
        carry0 = (runner, *_tied_to(k_reset, (start, noise0)))
        (runner, _, _), metrics = jax.lax.scan(vector_step, carry0, jnp.arange(horizon))
        summary = {k: jnp.mean(v) for k, v in metrics.items()}
        summary["train/success"] = jnp.sum(metrics["train/success"])  # only the last step was non-zero
        summary["train/nan"] = jnp.sum(metrics["train/nan"])
        return runner, summary

    def chunk(runner: RunnerState, hp: HParams) -> tuple[RunnerState, Metrics]:
        runner, metrics = jax.lax.scan(lambda r, _: run_episode(r, hp), runner, None, length=cfg.episodes_per_chunk)
        out = {k: jnp.mean(v) for k, v in metrics.items()}
        out["train/nan"] = jnp.sum(metrics["train/nan"])
        return runner, carry_means(out)

    def evaluate(params: drqv2.AgentParams, key: jax.Array, hp: HParams) -> Metrics:
        k_reset, k_act = jax.random.split(shard_key(key))
        state = batched_reset(eval_env.reset, cfg.reset_batch_size)(jax.random.split(k_reset, eval_episodes))

        def body(carry, k):
            state, ret, any_success, closing = carry
            action = agent.act(params, state.obs, k, jnp.zeros(()), True)
            state = jax.vmap(eval_env.step)(state, action)
            ret = ret + task_reward(state.metrics, hp)
            any_success = jnp.maximum(any_success, state.metrics["success"])
            closing = closing + (action[:, -1] > 0).astype(jnp.float32)  # the gripper command (last dim) closes
            return (state, ret, any_success, closing), None

        zeros = jnp.zeros((eval_episodes,), jnp.float32)
        (state, ret, any_success, closing), _ = jax.lax.scan(
            body, _tied_to(k_act, (state, zeros, zeros, zeros)), jax.random.split(k_act, eval_env.episode_length)
        )
        return shard_mean({
            "eval/success": jnp.mean(state.metrics["episode_success"]),  # the task's protocol (config.success_any)
            "eval/success_last": jnp.mean(state.metrics["success"]),
            "eval/success_any": jnp.mean(any_success),
            "eval/return": jnp.mean(ret),
            "eval/subgoal": jnp.mean(state.metrics["subgoal"]),  # at the last step
            # share of episodes whose subgoal (grasp / contact) held at some step: a success without it was
            # reached some other way (a pushed mug), and the flow term of eq. 5 never acted in that episode
            "eval/subgoal_any": jnp.mean(state.info["subgoal_any"]),
            "eval/d_grip": jnp.mean(state.metrics["d_grip"]),
            # share of steps whose gripper command (the action's last dim on every task: −1 open … +1 closed)
            # closes: a seed that hovers at the object with this near 0 never tries the grasp
            "eval/grip_closing": jnp.mean(closing) / eval_env.episode_length,
        })

    return Trainer(init=init, chunk=chunk, evaluate=evaluate, agent=agent)
