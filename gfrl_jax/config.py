"""One frozen dataclass tree for a training run, and its named presets.

The config is the single source of truth of a run (STYLE.md §8): the CLI (`gfrl train`) is a thin tyro layer
over :class:`TrainConfig`, presets are functions returning configs, and derived values (buffer steps, number of
chunks) come from pure functions below, never written back onto the config.

Static vs traced: shapes (number of envs, buffer size, keypoints, horizon) are static fields; the scalar
hyperparameters that can be swept with `vmap` inside one compiled program are listed in :data:`SWEEPABLE`
(the learning rate, the flow-matching scale C of eq. 4, and the reward weights α, β, τ of eq. 5).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

from gfrl_jax.agent.drqv2 import AgentConfig
from gfrl_jax.agent.rnd import RNDConfig
from gfrl_jax.flow import DEFAULT_FLOW_SCALE, TIME_ALIGNMENTS

BASELINES = {"genflowrl": (0.75, 0.0), "psr": (0.0, 0.0), "rnd": (0.0, 0.1)}
"""The paper's compared methods as (β of eq. 5, `rnd.coef`): GenFlowRL, the pure sparse reward (PSR) and sparse
reward + RND novelty; a `--sweep "beta=...;rnd_coef=..."` over them trains every baseline in one program."""
BASELINE_LABELS = {"genflowrl": "GenFlowRL", "psr": "PSR", "rnd": "RND"}
"""Display names of :data:`BASELINES` (tables and plots)."""

GENERATOR_RESET_BATCH = 512
"""Envs of a member a language-conditioned reset handles at once by default (`TrainConfig.reset_batch`): its
temporaries grow 11.4 MB an env on the H100 (Folding, `experiments/reset_memory.py`), so 512 at a time keep a
member's reset at 5.6 GiB whatever `num_envs` is (3 vmapped seeds: ~17 GB), for 12 ms more a reset of 2048 envs."""

SWEEPABLE = ("lr", "flow_scale", "rot_weight", "alpha", "beta", "tau", "rnd_coef", "std_schedule_steps",
             "explore_std_max", "explore_noise_corr", "gate_floor", "subgoal_share")
"""Scalar hyperparameters that `--sweep NAME=v1,v2,...` may vmap over in one program (`rnd_coef` is
`rnd.coef`; `std_schedule_steps` is `agent.std_schedule_steps`, the env steps per member over which the
exploration σ decays)."""


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Where the demonstration flows (the demo-conditioned prior, the paper's oracle setting) come from."""

    path: str = ""
    """`.npz` flow dataset written by `gfrl build-demos`; empty: `data/<task>_<embodiment>.npz`, built on first use."""
    num_demos: int = 2048
    """Expert rollouts to attempt when the dataset is built on first use (only successful ones are kept)."""
    heldout_fraction: float = 0.25
    """Fraction of demos (by initial state) kept out of training and used for evaluation."""
    embodiment: Literal["arm", "floating"] = "arm"
    """Body that performed the demonstrations: the arm's own expert, or the floating gripper (cross-embodiment)."""


@dataclasses.dataclass(frozen=True)
class DistributedConfig:
    """Several hosts (`jax.distributed.initialize`); leave empty on one host. Every host runs the same `gfrl train`
    command with its own `process_id`; the run then uses the devices of all hosts (`parallel` must not be none)."""

    coordinator: str = ""
    """`host:port` of process 0, reachable from every host; "auto" lets JAX detect the cluster (SLURM, Open MPI,
    cloud TPU); empty: one host, no initialisation."""
    num_processes: int = 1
    """Hosts taking part (with an explicit coordinator)."""
    process_id: int = 0
    """This host's index in [0, num_processes)."""

    def __post_init__(self):
        if self.num_processes < 1 or not 0 <= self.process_id < self.num_processes:
            raise ValueError(f"distributed: need num_processes >= 1 and 0 <= process_id < num_processes, got "
                             f"num_processes={self.num_processes}, process_id={self.process_id}")

    @property
    def enabled(self) -> bool:
        return bool(self.coordinator)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A demo-conditioned GenFlowRL training run (DrQv2-style agent on the δ-flow hybrid reward)."""

    task: str = "pick_place"
    """Task name, one of `envs.TASKS`."""
    num_envs: int = 1024
    """Parallel environments per seed."""
    num_seeds: int = 1
    """Independent seeds trained together in one vmapped program."""
    seed: int = 0
    """Base seed; seed i of the run uses `jax.random.fold_in(PRNGKey(seed), i)`."""
    total_env_steps: int = 20_000_000
    """Agent (env) steps per seed, summed over its parallel envs."""
    episodes_per_chunk: int = 2
    """Synchronous episodes (each `episode_length` vector steps) per compiled `lax.scan` chunk."""
    updates_per_step: int = 1
    """Gradient updates per vector env step (DrQv2: one update every 2 agent steps of one env)."""
    batch_size: int = 4096
    """Replay batch per update (DrQv2: 256 for one env; larger here, with thousands of envs)."""
    replay_capacity: int = 4_000_000
    """Transitions kept in the on-device replay buffer per seed (DrQv2: 1e6)."""
    replay_dtype: Literal["float32", "bfloat16"] = "float32"
    """Storage dtype of observations in the replay buffer."""
    eval_every: int = 2
    """Evaluate every this many chunks (and at the end)."""
    eval_episodes: int = 512
    """Parallel evaluation episodes per seed, reset from held-out demos."""
    eval_in_background: bool = False
    """Compile the evaluation program in a second thread once the first training chunk has compiled, while
    training goes on, instead of before the first evaluation: its compile time (~1 min on the H100) leaves the
    wall clock. Evaluations due before it is ready are skipped (the curve starts a few chunks later); the
    training itself is unchanged. The last chunk always evaluates."""
    checkpoint_every: int = 4
    """Save an orbax checkpoint every this many chunks (and at the end)."""
    checkpoint_replay: bool = True
    """Include the replay buffer in checkpoints, so `--resume` loses nothing (costs disk)."""
    stop_at_success: float = 0.0
    """Stop early once every seed's eval success reaches this (0: never, run to total_env_steps)."""
    max_wall_s: float = 0.0
    """Stop (evaluate, checkpoint) before a chunk that would end past this wall-clock budget, compile included
    (0: none): after each chunk, the run stops if the time so far plus that chunk's own time reaches the budget, so
    a run ends within it (give the last evaluation and checkpoint a few seconds more). The budget is per call: a
    `--resume`d run gets it afresh, while its logged `wall_s` and `time_to` go on from the earlier calls' total."""
    # Reward and env knobs (passed to `envs.make`); the first five are sweepable.
    lr: float = 1e-4
    """Adam learning rate (sweepable)."""
    flow_scale: float = DEFAULT_FLOW_SCALE
    """C of eq. 4, in px² at 480×480 (sweepable)."""
    rot_weight: float = 1.0
    """λ on eq. 4's squared rotation error (ours; sweepable; `gfrl_jax.flow.flow_error2`): 1 (default), the paper's
    plain norm, where eq. 2's unnormalised rotation makes a 1° turn of PickNPlace's mug cost as much as an 18 px
    shift; 1 / r² (r: the keypoints' radius about their centroid, px) scores a turn by the arc its keypoints
    travel; 0 ignores rotation. Swept, each member's λ sets its reward; the `progress` alignment's choice of prior
    frame and the logged `reward/delta` use this base value."""
    alpha: float = 0.25
    """α of eq. 5 (sweepable)."""
    beta: float = 0.75
    """β of eq. 5; β = 0 gives the pure sparse reward baseline (PSR) (sweepable)."""
    tau: float = 10.0
    """τ of eq. 5 (sweepable)."""
    explore_std_max: float = 0.0
    """Mixed exploration across a member's envs (ours, after PQL, Li et al. 2023; sweepable): env i of E acts with
    σ_i = max(σ(t), explore_std_max · i / (E − 1)), so a spread of envs keeps exploring after DrQv2's schedule
    σ(t) has decayed. 0 (default): every env uses σ(t), DrQv2 exactly."""
    explore_noise_corr: float = 0.0
    """ρ ∈ [0, 1) of temporally correlated exploration noise (ours; sweepable): each env's unit noise ε follows
    ε_t = ρ ε_{t−1} + √(1 − ρ²) z_t (AR(1), `drqv2.correlated_noise`), action = clamp(μ(s) + σ_i ε_t), so a
    push in one direction lasts ~(1 + ρ) / (1 − ρ) steps. 0 (default): i.i.d. noise, DrQv2 exactly."""
    gate_floor: float = 0.0
    """A soft flow gate (ours; sweepable; `gfrl_jax.flow.soft_gate`): the share of eq. 5's flow term β R_δ kept
    where a grasping task's `flow_gate` ("lift" / "no_drag", `--env-overrides flow_gate=...`) is shut, in [0, 1].
    0 (default): the gate as set; 1: no gate (eq. 5 as published). Tasks without a gate ignore it."""
    subgoal_share: float = 0.0
    """The share of eq. 5's β paid for holding the subgoal itself (ours; sweepable; `gfrl_jax.flow.held_flow_term`),
    in [0, 1]: while the subgoal holds the flow term is β (s + (1 − s) R_δ). 0 (default): eq. 5 as published, in
    which the subgoal's α equals the approach term's best, so a grasp earns more than hovering at the object
    only through R_δ, and a flow gate that shuts R_δ on the table leaves closing the gripper unpaid."""
    time_alignment: Literal["episode", "subgoal", "progress"] = "episode"
    """Which prior frame eq. 4 compares step t with (unpublished, ours; `gfrl_jax.flow.prior_frame`): `episode`,
    frame t of the demo's clock; `subgoal`, the prior replayed from the demo's first subgoal frame (else its motion
    onset) at the agent's first subgoal step, so that a grasp made later than the demo's still earns the flow
    term; `progress`, from the same step a pointer into the prior that never goes back, never falls behind that
    replayed clock and may run up to `progress_window` frames a step ahead (an env field, 4; set it with
    `--env-overrides progress_window=W`) to the frame the observed δ-flow fits best, so a carry faster than the
    demo's is paid too (`gfrl_jax.flow.progress_candidates`)."""
    lookahead_k: int = 4
    """k of the policy's look-ahead generated centroids and δ-flows (Sec. 3.3)."""
    num_keypoints: int = 128
    """N keypoints tracked on the object (32, 64 or 128)."""
    env_overrides: tuple[str, ...] = ()
    """Further `envs.make` overrides as `field=value` strings, each value read as JSON where it is one
    (`episode_length=50`, `require_pick=false`); a nested physics config takes a JSON object of its fields,
    `scene={"iterations": 3}` (the others keep the task's defaults: Folding's scene is CG at 20 iterations, the rest
    Newton at 5)."""
    sweep: str = ""
    """`NAME=v1,v2,...`: vmap over a scalar hyperparameter (one of lr, flow_scale, rot_weight, alpha, beta, tau,
    rnd_coef, std_schedule_steps, explore_std_max, explore_noise_corr, gate_floor, subgoal_share), each value
    trained with every seed. Several names joined by `;` are zipped, not crossed:
    `"beta=0.75,0,0;rnd_coef=0,0,0.1"` is three settings (GenFlowRL, PSR, RND), so every baseline of the paper
    trains in one program. A program with any rnd_coef > 0 carries the RND network for every member; members with
    rnd_coef = 0 get no bonus from it."""
    agent: AgentConfig = dataclasses.field(default_factory=AgentConfig)
    """DrQv2 agent hyperparameters (batch_size here overrides agent.batch_size)."""
    demos: DemoConfig = dataclasses.field(default_factory=DemoConfig)
    """Demonstration flow dataset."""
    prior: Literal["demos", "generator"] = "demos"
    """Where each episode's flow prior comes from: a demonstration's (demo-conditioned, Table 2's first row) or
    the trained flow generator's, sampled from a random initial state's first frame and the task text
    (language-conditioned, its second row)."""
    generator_dir: str = ""
    """`gfrl train-generator` run folder, or its `gfrl export-generator` folder (prior = generator)."""
    generator_paraphrase: bool = False
    """With prior = generator: condition on the task's held-out paraphrases instead of its training instructions."""
    generator_samples: int = 0
    """With prior = generator: samples averaged into each reset's flow (the generator's `sample_average`; fewer
    errors at K times the sampler's cost); 0: the trained generator's own setting."""
    generator_observed_mask: bool = True
    """With prior = generator: score the generated prior on each step's observed keypoints
    (`PriorGenerator.observed_mask`); False: on every generated point."""
    reset_batch: int = 0
    """Envs of a member reset together (ours): each episode's reset of `num_envs` envs and the evaluation's of
    `eval_episodes` run as a `jax.lax.map` over batches of this many (`gfrl_jax.train.batched_reset`), which bounds
    the reset's temporary memory, the batches running one after another (once an episode of 100 steps). 0
    (default): automatic (`reset_batch_size`), all envs at once (a vmap) for demo priors, whose reset is cheap, and
    `GENERATOR_RESET_BATCH` (512) for prior = generator, whose reset ray-casts each env's first frame and samples
    the generator: 11.4 MB of temporaries an env for Folding on the H100, 13.1 MB on the CPU
    (`experiments/reset_memory.py`), so 3 seeds × 2048 Folding envs at once asked the H100 for 65 GiB and did not
    fit; batches of 512 add 12 ms to a reset of 2048 envs there (BENCHMARKS.md). The vmapped seeds multiply it:
    a batch is `reset_batch` envs of every member. The states are those of a reset of each batch alone, which
    agree with an all-at-once reset to rounding; rounding can flip a discrete choice (a cloth keypoint's body),
    as another `num_envs` already does, so the runs differ as runs of other seeds do."""
    rnd: RNDConfig = dataclasses.field(default_factory=RNDConfig)
    """Random network distillation novelty bonus (the RND baseline; off unless rnd.coef > 0)."""
    parallel: Literal["none", "seeds", "data"] = "none"
    """How a run spreads over several devices (`gfrl_jax.parallel`): none (one device); seeds (the members, seeds
    × swept values, are split over the devices, each device training its own members); data (every member's envs,
    replay buffer, update batch and evaluation episodes are split over the devices, gradients averaged)."""
    num_devices: int = 0
    """Devices to spread over when parallel is not none (0: every device JAX sees, `jax.devices()`)."""
    distributed: DistributedConfig = dataclasses.field(default_factory=DistributedConfig)
    """Several hosts: `jax.distributed.initialize` settings."""
    run_dir: str = ""
    """Run folder (config.json, metrics.csv, TensorBoard, checkpoints, curve PNG); empty: runs/<task>-<time>."""
    resume: bool = False
    """Continue the run in `run_dir` from its last checkpoint."""

    def __post_init__(self):
        checks = {
            "num_envs": self.num_envs >= 1,
            "num_seeds": self.num_seeds >= 1,
            "total_env_steps": self.total_env_steps >= 1,
            "episodes_per_chunk": self.episodes_per_chunk >= 1,
            "updates_per_step": self.updates_per_step >= 0,
            "batch_size": self.batch_size >= 1,
            "eval_every": self.eval_every >= 1,
            "eval_episodes": self.eval_episodes >= 1,
            "checkpoint_every": self.checkpoint_every >= 1,
            "lr": self.lr > 0,
            "flow_scale": self.flow_scale > 0,
            "rot_weight": self.rot_weight >= 0,
            "alpha": self.alpha >= 0,
            "beta": self.beta >= 0,
            "tau": self.tau > 0,
            "lookahead_k": self.lookahead_k >= 1,
            "stop_at_success": 0.0 <= self.stop_at_success <= 1.0,
            "max_wall_s": self.max_wall_s >= 0.0,
            "num_devices": self.num_devices >= 0,
            "explore_std_max": self.explore_std_max >= 0.0,
            "explore_noise_corr": 0.0 <= self.explore_noise_corr < 1.0,
            "gate_floor": 0.0 <= self.gate_floor <= 1.0,
            "subgoal_share": 0.0 <= self.subgoal_share <= 1.0,
            "reset_batch": isinstance(self.reset_batch, int) and self.reset_batch >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(
                f"invalid TrainConfig values: {', '.join(f'{k}={getattr(self, k)!r}' for k in bad)} "
                "(counts must be >= 1, lr/flow_scale/tau > 0, rot_weight/alpha/beta/explore_std_max >= 0, "
                "stop_at_success, gate_floor and subgoal_share in [0, 1], explore_noise_corr in [0, 1), "
                "reset_batch an int >= 0, 0: automatic)"
            )
        if self.num_keypoints not in (32, 64, 128):
            raise ValueError(f"num_keypoints must be one of 32, 64, 128, got {self.num_keypoints}")
        if self.parallel not in ("none", "seeds", "data"):
            raise ValueError(f"parallel must be one of none, seeds, data; got {self.parallel!r}")
        if self.distributed.enabled and self.parallel == "none":
            raise ValueError("a multi-host run (distributed.coordinator set) needs parallel=seeds or parallel=data")
        if self.time_alignment not in TIME_ALIGNMENTS:
            raise ValueError(f"time_alignment must be one of {', '.join(TIME_ALIGNMENTS)}, got {self.time_alignment!r}")
        if self.prior not in ("demos", "generator"):
            raise ValueError(f"prior must be 'demos' or 'generator', got {self.prior!r}")
        if self.prior == "generator" and not self.generator_dir:
            raise ValueError("prior='generator' needs generator_dir: a `gfrl train-generator` run folder")
        if not isinstance(self.generator_samples, int) or self.generator_samples < 0:
            raise ValueError(f"generator_samples must be an int >= 0 (0: the generator's own), "
                             f"got {self.generator_samples!r}")
        if self.replay_capacity < self.num_envs * 8:
            raise ValueError(
                f"replay_capacity={self.replay_capacity} must hold at least 8 steps of every env "
                f"(>= {self.num_envs * 8} for num_envs={self.num_envs})"
            )
        parse_sweep(self.sweep)

    @property
    def num_members(self) -> int:
        """Members of the run's one program: every seed × every swept setting (zipped names count as one)."""
        return self.num_seeds * (len(next(iter(parse_sweep(self.sweep).values()), ())) or 1)

    @property
    def reset_batch_size(self) -> int:
        """Envs of a member reset together (`reset_batch`, 0 resolved): `GENERATOR_RESET_BATCH` for prior =
        generator, else 0 (all at once)."""
        if self.reset_batch:
            return self.reset_batch
        return GENERATOR_RESET_BATCH if self.prior == "generator" else 0

    @property
    def rnd_enabled(self) -> bool:
        """Whether the program carries RND (`rnd.coef > 0`, or a swept `rnd_coef` value > 0)."""
        return self.rnd.enabled or any(v > 0 for v in parse_sweep(self.sweep).get("rnd_coef", ()))


_SWEEP_MIN = {"rnd_coef": 0.0, "explore_std_max": 0.0, "std_schedule_steps": 1.0, "explore_noise_corr": 0.0,
              "rot_weight": 0.0, "gate_floor": 0.0, "subgoal_share": 0.0}
"""The smallest valid value of a swept name, where there is one."""
_SWEEP_BELOW = {"explore_noise_corr": 1.0}
"""A bound every swept value of the name must stay below."""
_SWEEP_MAX = {"gate_floor": 1.0, "subgoal_share": 1.0}
"""The largest valid value of a swept name, where there is one."""


def parse_sweep(sweep: str) -> dict[str, tuple[float, ...]]:
    """`"beta=0,0.75"` → `{"beta": (0.0, 0.75)}`; `"beta=0.75,0;rnd_coef=0,0.1"` → both names, zipped (equal
    lengths); `""` → `{}`. Raises ValueError naming the valid names."""
    out: dict[str, tuple[float, ...]] = {}
    for group in filter(None, (g.strip() for g in sweep.split(";"))):
        name, sep, values = group.partition("=")
        name = name.strip()
        if not sep or name not in SWEEPABLE:
            raise ValueError(f"--sweep must be NAME=v1,v2,... (several zipped with ';') with NAME one of "
                             f"{', '.join(SWEEPABLE)}; got {sweep!r}")
        if name in out:
            raise ValueError(f"--sweep names {name} twice: {sweep!r}")
        try:
            vals = tuple(float(v) for v in values.split(",") if v.strip())
        except ValueError as e:
            raise ValueError(f"--sweep values must be numbers, got {values!r}") from e
        if not vals:
            raise ValueError(f"--sweep {name}= needs at least one value")
        if name in _SWEEP_MIN and min(vals) < _SWEEP_MIN[name]:
            raise ValueError(f"--sweep {name} values must be >= {_SWEEP_MIN[name]:g}, got {values!r}")
        if name in _SWEEP_BELOW and max(vals) >= _SWEEP_BELOW[name]:
            raise ValueError(f"--sweep {name} values must be < {_SWEEP_BELOW[name]:g}, got {values!r}")
        if name in _SWEEP_MAX and max(vals) > _SWEEP_MAX[name]:
            raise ValueError(f"--sweep {name} values must be <= {_SWEEP_MAX[name]:g}, got {values!r}")
        out[name] = vals
    if len({len(v) for v in out.values()}) > 1:
        raise ValueError("--sweep names zipped with ';' need the same number of values each, got "
                         + ", ".join(f"{k}: {len(v)}" for k, v in out.items()))
    return out


def replay_steps(cfg: TrainConfig) -> int:
    """Vector steps the replay buffer holds (capacity is in transitions, shared by `num_envs` envs)."""
    return cfg.replay_capacity // cfg.num_envs


def steps_per_chunk(cfg: TrainConfig, episode_length: int) -> int:
    """Env steps per seed in one compiled chunk."""
    return cfg.episodes_per_chunk * episode_length * cfg.num_envs


def num_chunks(cfg: TrainConfig, episode_length: int) -> int:
    """Chunks needed for `total_env_steps` (the warm-up episode of random actions counts too)."""
    return max(1, math.ceil(cfg.total_env_steps / steps_per_chunk(cfg, episode_length)))


TASK_CHOICES: dict[str, dict[str, Any]] = {
    # eq. 4's λ: at λ = 1 a 1° turn of the mug in the hand costs as much as an 18 px shift; with 0.001 all three
    # seeds reached 95 % held-out success in 455 s on the H100 (RESULTS.md issue 2)
    "pick_place": {"rot_weight": 0.001},
    # eq. 4's C: the pushed mug moves few pixels, so at C = 10 000 a hand stopped at the mug earns 73.2 of the
    # expert's 78.5; at 625, 30.6 (RESULTS.md issue 4, session 39); 99.6 / 98.4 % held out on the H200
    "coffee_push": {"flow_scale": 625.0},
    # corner3 sees 10 cm as ~27 px, so at C = 10 000 a ring set 10–14 cm from the peg earns the expert's return;
    # at 625 those rollouts earn 28–32 of the expert's 87.1; with the objects' 3-D state in the observation
    # (project_state) all three seeds reach 100 % held out on the H200 (RESULTS.md issue 4, session 58); either
    # alone stays at 0 % (C = 625 with the default observation through 10.65M env steps, session 59)
    "assembly": {"flow_scale": 625.0, "env_overrides": ("convention=project_state",)},
    # the same C and observation, and one δ-flow per object (stick and thermos), which no longer pays a stick held
    # along the camera ray as success: 99.6 % held out on the H200 (RESULTS.md issue 4, session 58)
    "stick_pull": {"flow_scale": 625.0, "env_overrides": ("convention=project_state", "flow_objects=each")},
}
"""The training choices measured per task (unpublished details of the paper, our choices): eq. 4's λ and C, and
env overrides (``field=value``, as `--env-overrides` takes them). :func:`preset` applies them when it is given the
task; a flag given on the command line (`--rot-weight`, `--flow-scale`) still wins, and an `--env-overrides`
item wins over the task's item of the same field (:func:`merge_overrides`), the task's other items kept. Tasks not
listed keep the preset's values; where a choice was tried without reaching the task's target (Pouring's λ and held
share) it is a flag in README's task table, not a default."""


def override_field(item: str) -> str:
    """The field an env override ``"field=value"`` sets."""
    return item.partition("=")[0].strip()


def merge_overrides(base: tuple[str, ...], given: tuple[str, ...]) -> tuple[str, ...]:
    """``base``'s env overrides whose field ``given`` does not set, then ``given``: the overrides given win field by
    field (``("convention=project_state", "flow_objects=each")`` with ``("flow_objects=together",)`` →
    ``("convention=project_state", "flow_objects=together")``)."""
    named = {override_field(o) for o in given}
    return tuple(o for o in base if override_field(o) not in named) + tuple(given)


def preset(name: str, task: str | None = None) -> TrainConfig:
    """Named presets: `quick` (minutes on a 2-core CPU), `default` (the paper's and DrQv2's values), `h100` (the
    benchmarked GPU run: 3 seeds × 2048 envs, lr 3e-4, subgoal time alignment, C = 10 000 px², and PQL-style mixed
    plus AR(1)-correlated exploration noise; README "Design choices"). With ``task``, the preset is for that task,
    with its measured reward choices (:data:`TASK_CHOICES`) over the preset's values."""
    presets = {
        "quick": TrainConfig(
            num_envs=16,
            total_env_steps=16 * 100 * 4,
            episodes_per_chunk=1,
            batch_size=256,
            replay_capacity=16 * 100 * 8,
            eval_every=2,
            eval_episodes=32,
            checkpoint_every=2,
            agent=AgentConfig(hidden_dim=256, std_schedule_steps=16 * 100 * 4),
            demos=DemoConfig(num_demos=64),
            num_keypoints=32,
        ),
        "default": TrainConfig(),
        "h100": TrainConfig(
            num_envs=2048,
            num_seeds=3,
            lr=3e-4,  # swept on the H100 (RESULTS.md): 1e-4 0.56, 3e-4 0.93, 1e-3 0.88 held-out success at 344 s
            total_env_steps=30_000_000,
            episodes_per_chunk=4,
            updates_per_step=2,
            batch_size=4096,
            replay_capacity=4_000_000,
            eval_every=1,
            eval_episodes=512,
            eval_in_background=True,
            # every 4 chunks (~100 s on the H100): a device call cut short by its time limit keeps all but the
            # last few chunks for `--resume` (the replay, GBs at this size, is not saved; a resume refills it)
            checkpoint_every=4,
            checkpoint_replay=False,
            agent=AgentConfig(std_schedule_steps=5_000_000),
            # the PickNPlace GPU runs' choices (RESULTS.md, 2026-12-22): with these and `--rot-weight 0.001` all 3
            # seeds reached 95 % held-out success in 455 s on the H100, and PSR (β = 0) with them in 463 s
            time_alignment="subgoal",
            flow_scale=10_000.0,
            explore_std_max=0.5,
            explore_noise_corr=0.9,
        ),
    }
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(presets)}")
    if task is None:
        return presets[name]
    return dataclasses.replace(presets[name], task=task, **TASK_CHOICES.get(task, {}))


PRESETS = ("quick", "default", "h100")
