"""The host driver of a training run: builds what it needs, compiles once, then loops over compiled chunks.

Between chunks the host only logs, evaluates and checkpoints (STYLE.md §4, §11). All members of a run (seeds ×
values of one swept hyperparameter) are one vmapped program. A run folder holds:

- `config.json` — the full `TrainConfig` (and the members' seeds / hyperparameters),
- `metrics.csv` — one row per chunk and member (`train/*`, `reward/*`, `flow/carry*`, `eval/*`, `timing/*`),
- `tb/` — the same scalars for TensorBoard,
- `checkpoints/` — orbax checkpoints of every member's agent (and replay, unless disabled),
- `curve.png` — eval success against env steps, mean ± std over seeds per swept value,
- `summary.json` — final eval results, compile times (`compile_s`: init, lower — tracing the chunk —, chunk,
  eval — tracing and compiling it —; loaded from the persistent cache when it holds them), env steps/s.
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax import demos as gdemos
from gfrl_jax import parallel as gpar
from gfrl_jax.config import TrainConfig, num_chunks, parse_sweep, steps_per_chunk
from gfrl_jax.train import HParams, make_trainer


def parse_overrides(items: tuple[str, ...]) -> dict[str, Any]:
    """``("field=value", ...)`` → ``{field: value}``, each value parsed as JSON when it is (``false``, ``3``,
    ``[1, 2]``), else kept as a string."""
    out = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep:
            raise ValueError(f"env override {item!r} must look like field=value")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def env_overrides(cfg: TrainConfig) -> dict[str, Any]:
    """The `envs.make` overrides a run implies (reward constants, look-ahead, keypoints, user extras)."""
    ov = dict(
        flow_scale=cfg.flow_scale,
        rot_weight=cfg.rot_weight,
        alpha=cfg.alpha,
        beta=cfg.beta,
        tau=cfg.tau,
        lookahead_k=cfg.lookahead_k,
        num_keypoints=cfg.num_keypoints,
        time_alignment=cfg.time_alignment,
        gate_floor=cfg.gate_floor,
        subgoal_share=cfg.subgoal_share,
    )
    ov.update(parse_overrides(cfg.env_overrides))
    return ov


def ensure_demos(cfg: TrainConfig, progress: bool = True) -> str:
    """Path of the run's demo dataset, building it with the scripted expert on first use ("" for a
    language-conditioned run: its priors come from the generator)."""
    if cfg.prior == "generator":
        return ""
    import envs

    envs.config(cfg.task, **env_overrides(cfg))  # a bad task or override stops before any build
    path = cfg.demos.path or gdemos.default_path(cfg.task, cfg.demos.embodiment)
    overrides = gdemos.recorded_overrides(parse_overrides(cfg.env_overrides))
    if not os.path.exists(path):
        print(f"[gfrl] no demo dataset at {path}: building {cfg.demos.num_demos} expert demos (first use)")
        gdemos.build_demos(
            cfg.task,
            cfg.demos.num_demos,
            path,
            seed=cfg.seed,
            heldout_fraction=cfg.demos.heldout_fraction,
            embodiment=cfg.demos.embodiment,
            progress=progress,
            env_overrides=overrides,
        )
        return path
    meta = gdemos.read_meta(path)
    built = meta.get("env_overrides")  # absent in datasets written before it was recorded
    if built is not None and gdemos.recorded_overrides(built) != overrides:  # older datasets recorded reward knobs
        raise ValueError(f"{path} was built with env overrides {built}, this run has {overrides}: the demos' "
                         "subgoal frames may not match this env. Pass --demos.path NEW.npz (built on first use) "
                         "or remove the file")
    import envs

    want = float(envs.config(cfg.task, **parse_overrides(cfg.env_overrides)).motion_threshold_px)
    have = meta.get("motion_threshold_px", 50.0)  # datasets written before it was per task: the paper's 50 px
    if float(have) != want:
        raise ValueError(f"{path} was built with a {have:g} px moving filter, {cfg.task}'s is {want:g} px "
                         "(FlowTaskConfig.motion_threshold_px): its flows keep other keypoints. Remove the file "
                         "(it is rebuilt on first use) or pass --demos.path NEW.npz")
    attempted = meta.get("attempted")
    if progress:
        print(f"[gfrl] demos: {path} ({attempted if attempted is not None else '?'} expert resets, built "
              f"{meta.get('created', '?')} on {meta.get('device', '?')})")
        if attempted is not None and attempted != cfg.demos.num_demos:
            print(f"[gfrl] warning: {path} was built from {attempted} expert resets, the config asks for "
                  f"{cfg.demos.num_demos} (demos.num_demos only sizes a dataset built on first use): this run uses "
                  f"the file's. Remove it or pass --demos.path NEW.npz to build {cfg.demos.num_demos}")
    return path


def make_envs(cfg: TrainConfig, demo_path: str):
    """(train env drawing train demos, eval env drawing held-out demos); with ``cfg.prior == "generator"`` one
    language-conditioned env for both (random initial states, generated priors)."""
    import envs

    ov = env_overrides(cfg)
    if cfg.prior == "generator":  # language-conditioned: random inits, priors generated at every reset
        from gfrl_jax.generator.prior import PriorGenerator
        from gfrl_jax.generator.train import load_generator

        params, gcfg = load_generator(cfg.generator_dir, sample_average=cfg.generator_samples)
        gen = PriorGenerator.for_task(params, gcfg, cfg.task, cfg.generator_paraphrase,
                                      observed_mask=cfg.generator_observed_mask)
        env = envs.make(cfg.task, **ov).with_generator(gen)
        return env, env
    per_object = envs.config(cfg.task, **ov).flow_objects == "each"  # each object's own prior too
    train_bank, _ = gdemos.load_bank(demo_path, "train", cfg.num_keypoints, per_object)  # the points the env tracks
    held_bank, _ = gdemos.load_bank(demo_path, "heldout", cfg.num_keypoints, per_object)
    return envs.make(cfg.task, bank=train_bank, **ov), envs.make(cfg.task, bank=held_bank, **ov)


class Program(NamedTuple):
    """The compiled functions of a run (over all members, laid out on devices by `layout`) and the envs they
    close over."""

    env: Any
    eval_env: Any
    trainer: Any
    init: Any
    chunk: Any
    evaluate: Any
    layout: gpar.Layout


def program_key(cfg: TrainConfig) -> TrainConfig:
    """The part of a config that determines the compiled program (run bookkeeping fields cleared)."""
    return dataclasses.replace(cfg, run_dir="", resume=False, total_env_steps=1, stop_at_success=0.0, eval_every=1,
                               checkpoint_every=1, checkpoint_replay=True, max_wall_s=0.0,
                               eval_in_background=False)


@functools.lru_cache(maxsize=4)
def _program(key_cfg: TrainConfig, demo_path: str, emulate_shards: int) -> Program:
    layout = gpar.make_layout(key_cfg, key_cfg.num_members, emulate_shards)  # checks the split before building anything
    env, eval_env = make_envs(key_cfg, demo_path)
    sharded = layout.num_shards > 1
    trainer = make_trainer(key_cfg, env, eval_env, num_shards=layout.num_shards,
                           data_axis=gpar.DATA_AXIS if sharded else None)
    init, chunk, evaluate = gpar.compile_program(layout, trainer.init, trainer.chunk, trainer.evaluate)
    return Program(env, eval_env, trainer, init, chunk, evaluate, layout)


def program(cfg: TrainConfig, demo_path: str, emulate_shards: int = 0) -> Program:
    """Build (or reuse, within one process: resuming or evaluating the same run compiles nothing new) a program.

    `emulate_shards = n` builds the data-parallel program of `n` shards on one device (`gfrl_jax.parallel`), the
    single-device reference of a `parallel="data"` run over `n` devices."""
    return _program(program_key(cfg), demo_path, emulate_shards)


def members(cfg: TrainConfig) -> tuple[list[dict[str, Any]], HParams, jax.Array]:
    """Members of a run: every seed × every swept setting (zipped names count as one setting). Returns
    descriptions, stacked HParams, keys [M]. A description's `value` is the swept value (one name), or
    `"beta=0.75;rnd_coef=0"` (zipped names)."""
    sweep = parse_sweep(cfg.sweep)
    names = list(sweep)
    settings = [dict(zip(names, vs, strict=True)) for vs in zip(*sweep.values(), strict=True)] or [{}]
    desc, hps, keys = [], [], []
    base = jax.random.PRNGKey(cfg.seed)
    for extra in settings:
        value = (next(iter(extra.values())) if len(extra) == 1 else
                 ";".join(f"{k}={v:g}" for k, v in extra.items()) if extra else None)
        for s in range(cfg.num_seeds):
            desc.append({"member": len(desc), "seed": s, "sweep": ";".join(names), "value": value,
                         **HParams.values(cfg, **extra)})
            hps.append(HParams.from_config(cfg, **extra))
            keys.append(jax.random.fold_in(base, s))
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *hps)
    return desc, stacked, jnp.stack(keys)


SUCCESS_THRESHOLDS = (0.9, 0.95)
"""Held-out success levels whose first crossing (every member at or above it) a run records as ``time_to``."""


def mark_thresholds(hit: dict[float, dict[str, Any]], lowest: float, thresholds: tuple[float, ...], env_steps: int,
                    wall_s: float) -> None:
    """Records in ``hit`` (``{threshold: {"env_steps", "wall_s"}}``) each of ``thresholds`` not yet in it that the
    lowest member's evaluation success ``lowest`` now reaches, at this chunk's ``env_steps`` and ``wall_s``: the
    "time to" rule, shared by the training loop and :meth:`RunLogger.resume_from`."""
    for thr in thresholds:
        if thr not in hit and lowest >= thr:
            hit[thr] = {"env_steps": env_steps, "wall_s": wall_s}


def thresholds_met(rows: list[dict[str, Any]], members: Any, thresholds: tuple[float, ...] = SUCCESS_THRESHOLDS
                   ) -> dict[float, dict[str, Any]]:
    """The "time to" of ``members`` (member indices) from a run's ``metrics.csv`` rows: ``{threshold: {"env_steps",
    "wall_s"}}`` of the first evaluated chunk where every one of them has ``eval/success`` ≥ the threshold (the
    rule of :func:`mark_thresholds`). A run's ``summary.json`` records it for all its members; a subset (one
    baseline of a ``--together`` run) has its own."""
    want = {str(int(m)) for m in members}
    by_chunk: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        if str(r["member"]) in want:
            by_chunk.setdefault(int(float(r["chunk"])), []).append(r)
    hit: dict[float, dict[str, Any]] = {}
    for c in sorted(by_chunk):
        chunk_rows = by_chunk[c]
        vals = [r.get("eval/success") for r in chunk_rows]
        if len(chunk_rows) < len(want) or any(v in (None, "", "nan") for v in vals):
            continue
        mark_thresholds(hit, min(float(v) for v in vals), thresholds, int(float(chunk_rows[0]["env_steps"])),
                        float(chunk_rows[0]["wall_s"]))
    return hit


def read_metrics(run_dir: str) -> list[dict[str, Any]]:
    """The rows of a run folder's ``metrics.csv`` (values as strings)."""
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        return list(csv.DictReader(f))


class RunLogger:
    """CSV + TensorBoard + learning-curve PNG of one run folder."""

    def __init__(self, run_dir: str, member_desc: list[dict[str, Any]], write: bool = True):
        self.run_dir, self.members, self.write = run_dir, member_desc, write
        self.csv_path = os.path.join(run_dir, "metrics.csv")
        self.rows: list[dict[str, Any]] = read_metrics(run_dir) if os.path.exists(self.csv_path) else []
        self.tb = None
        if write:  # only one process of a multi-host run writes the run folder's logs
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(os.path.join(run_dir, "tb"))

    def resume_from(self, chunk: int, thresholds: tuple[float, ...]) -> tuple[float, dict[float, dict[str, Any]]]:
        """Continue the log after checkpointed chunk ``chunk``: rows of later chunks (logged after the checkpoint,
        by a run that was killed) are dropped, since the resumed run repeats those chunks. Returns the wall-clock
        the earlier calls had spent by then (their last row's ``wall_s``) and the success thresholds already met
        (``{threshold: {"env_steps", "wall_s"}}``, from the evaluation rows: the first chunk where every member's
        ``eval/success`` was at least the threshold)."""
        self.rows = [r for r in self.rows if int(float(r["chunk"])) <= chunk]
        wall = max((float(r["wall_s"]) for r in self.rows), default=0.0)
        return wall, thresholds_met(self.rows, range(len(self.members)), thresholds)

    def log(self, chunk: int, env_steps: int, wall: float, metrics: dict[str, np.ndarray]) -> None:
        for m, d in enumerate(self.members):
            row = {"chunk": chunk, "env_steps": env_steps, "wall_s": round(wall, 2), "member": m,
                   "seed": d["seed"], "sweep_value": d["value"]}
            row.update({k: float(np.asarray(v)[m]) for k, v in sorted(metrics.items())})
            self.rows.append(row)
            if self.tb is not None:
                for k, v in row.items():
                    # NaN (a `flow/carry_*` mean in a chunk without carries) stays in the CSV, not TensorBoard
                    if "/" in k and np.isfinite(v):
                        self.tb.add_scalar(f"member{m}/{k}", v, env_steps)
        if not self.write:
            return
        keys = sorted({k for r in self.rows for k in r}, key=lambda k: (k.count("/") > 0, k))
        with open(self.csv_path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.rows)
        if self.tb is not None:
            self.tb.flush()

    def plot(self, metric: str = "eval/success") -> str:
        path = os.path.join(self.run_dir, "curve.png")
        if not self.write:
            return path
        curves = group_curves(self.rows, metric, lambda r: str(r["sweep_value"]))
        # no sweep: None in this call's rows, "" in rows read back from metrics.csv (a resumed run)
        curves = {(label if label not in ("None", "") else "mean over seeds"): c for label, c in curves.items()}
        plot_curves(curves, path, ylabel=metric, ylim=(-0.02, 1.02))
        return path


def group_curves(rows: list[dict[str, Any]], metric: str, group_of: Callable[[dict[str, Any]], str | None]
                 ) -> dict[str, dict[int, np.ndarray]]:
    """Learning curves from metrics.csv rows (dicts, values as logged or as read back as strings): per label
    ``group_of(row)`` (None: the row is left out), ``{env_steps: metric values [members]}`` over the rows that
    logged ``metric`` (not empty, not NaN), for :func:`plot_curves`."""
    groups: dict[str, dict[int, list[float]]] = {}
    for r in rows:
        label = group_of(r)
        if label is None or str(r.get(metric, "")).lower() in ("", "nan", "none"):
            continue
        groups.setdefault(label, {}).setdefault(int(float(r["env_steps"])), []).append(float(r[metric]))
    return {label: {x: np.asarray(v) for x, v in sorted(g.items())} for label, g in groups.items()}


def plot_curves(curves: dict[str, dict[int, np.ndarray]], path: str, ylabel: str, xscale: float = 1.0,
                xlabel: str = "env steps per seed", yscale: float = 1.0, ylim: tuple[float, float] | None = None,
                title: str = "") -> str:
    """One PNG of learning curves: per label, the mean over members of ``{env_steps: values [members]}`` against
    env steps × ``xscale``, shaded ± one standard deviation (values × ``yscale``). Used by :class:`RunLogger` and
    ``experiments/compare_runs.py``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (label, c) in enumerate(curves.items()):
        xs = sorted(c)
        mean = np.array([c[x].mean() for x in xs]) * yscale
        std = np.array([c[x].std() for x in xs]) * yscale
        # line styles cycle with the colours, so that curves lying on each other stay visible
        ax.plot(np.asarray(xs) * xscale, mean, label=label, linestyle=("-", "--", ":", "-.")[i % 4], linewidth=1.8)
        ax.fill_between(np.asarray(xs) * xscale, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _ckpt_manager(run_dir: str):
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(
        os.path.abspath(os.path.join(run_dir, "checkpoints")),
        options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True),
    )


def save_checkpoint(run_dir: str, step: int, runner: Any, keep_replay: bool) -> None:
    import orbax.checkpoint as ocp

    state = runner if keep_replay else runner.replace(replay=None)
    mgr = _ckpt_manager(run_dir)
    mgr.save(step, args=ocp.args.StandardSave(state))
    mgr.wait_until_finished()
    mgr.close()


def restore_checkpoint(run_dir: str, template: Any, keep_replay: bool) -> tuple[int, Any]:
    import orbax.checkpoint as ocp

    mgr = _ckpt_manager(run_dir)
    step = mgr.latest_step()
    if step is None:
        raise FileNotFoundError(f"--resume: no checkpoint in {run_dir}/checkpoints")
    tmpl = template if keep_replay else template.replace(replay=None)
    restored = mgr.restore(step, args=ocp.args.StandardRestore(tmpl))
    mgr.close()
    if not keep_replay:  # the replay was not saved: continue with the fresh (empty) one
        restored = restored.replace(replay=template.replay)
    return step, restored


EVAL_GPU_COMPILER_OPTIONS = {"xla_gpu_autotune_level": 0}
"""XLA options of the evaluation's compile on a GPU: no autotuning of its GEMMs. Measured on an H200
(2026-12-13, BENCHMARKS.md): compiled behind the running training, the evaluation took 257 s with XLA's default
autotuning, whose timing runs queue behind the training's kernels, and 60 s without it; the evaluation itself ran
in about 1.7 s a time either way (`env.step` throughput moved by 2 %). The training chunk keeps autotuning: without
it the chunk's agent updates ran 3× slower (58k against 181k env steps/s)."""


def compile_programs(prog: Program, runner: Any, hps: HParams, eval_in_background: bool,
                     pool: concurrent.futures.Executor, train: bool = True
                     ) -> tuple[Any, concurrent.futures.Future, dict[str, float]]:
    """Ahead-of-time compile a run's training chunk (here) and its evaluation (in `pool`).

    Returns the chunk executable (None with ``train=False``: a finished run that only evaluates again, whose chunk
    is lowered, for the evaluation's cache key below, but not compiled), a future of `(evaluation executable, its
    trace + compile seconds)` and the seconds spent lowering and compiling the chunk (`{"lower": s, "chunk": s}`).

    The chunk is traced and lowered first; the evaluation is traced, lowered and compiled in the pool only after
    that. Tracing both at once numbers their private functions in a racy order, which changes the program text,
    and so the persistent-cache key, from one run to the next; while the pool traces, the caller only compiles
    and runs executables. XLA compiles outside the GIL. Two GPU compiles at once slow each other about as much as
    they overlap (H100: chunk 81 s + eval 54 s one after the other, 136 s + 97 s side by side), so by default the
    evaluation is prepared beside the chunk's compile (a gain on a CPU, where each compile is single-threaded);
    with `eval_in_background` it starts after the chunk's compile, behind the running training. The evaluation
    is lowered from the parameters' shapes and shardings, since the chunk donates the runner, and on a GPU it is
    compiled with `EVAL_GPU_COMPILER_OPTIONS`.
    """
    t0 = time.time()
    lowered_chunk = prog.chunk.lower(runner, hps)
    times = {"lower": time.time() - t0}
    n_members = jax.tree_util.tree_leaves(hps)[0].shape[0]
    eval_keys0 = jax.random.split(jax.random.PRNGKey(0), n_members)
    params_spec = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding),
                                         runner.agent.params)

    options = EVAL_GPU_COMPILER_OPTIONS if jax.default_backend() == "gpu" else None

    def compile_eval() -> tuple[Any, float]:
        t = time.time()
        return prog.evaluate.lower(params_spec, eval_keys0, hps).compile(compiler_options=options), time.time() - t

    warm = None if eval_in_background else pool.submit(compile_eval)
    t0 = time.time()
    run_chunk = lowered_chunk.compile() if train else None
    times["chunk"] = time.time() - t0
    if warm is None:
        warm = pool.submit(compile_eval)
    return run_chunk, warm, times


def past_budget(elapsed_s: float, chunk_s: float, max_wall_s: float) -> bool:
    """Whether a run with `max_wall_s` of budget (0: none) should stop after a chunk: `elapsed_s` seconds have
    passed in this call and the next chunk, about as long as the last (`chunk_s`), would end at or past it."""
    return max_wall_s > 0 and elapsed_s + chunk_s >= max_wall_s


RESUME_MAY_CHANGE = frozenset({"resume", "run_dir", "max_wall_s", "total_env_steps", "stop_at_success", "eval_every",
                               "eval_in_background", "checkpoint_every", "distributed", "reset_batch"})
"""`TrainConfig` fields a `--resume` may give anew (budgets, bookkeeping, where to stop, how many envs reset at
once: states equal to rounding, another memory footprint, so a run stopped by running out of memory resumes with
a smaller `--reset-batch`); any other field must equal the saved run's, or the resumed chunks would learn under
another config than the first ones."""


def resume_mismatch(saved: dict[str, Any], cfg: TrainConfig) -> list[str]:
    """The fields (dotted for nested configs) where ``cfg`` differs from ``saved``, a run's `config.json`
    "config", beyond :data:`RESUME_MAY_CHANGE`, as ``"name: saved -> given"``. A field the saved file lacks (a
    run written by older code) is not compared."""
    given = json.loads(json.dumps(dataclasses.asdict(cfg), default=str))

    def diff(a: dict[str, Any], b: dict[str, Any], prefix: str) -> list[str]:
        out = []
        for k in a.keys() & b.keys():
            name = prefix + k
            if not prefix and k in RESUME_MAY_CHANGE:
                continue
            if isinstance(a[k], dict) and isinstance(b[k], dict):
                out += diff(a[k], b[k], name + ".")
            elif a[k] != b[k]:
                out.append(f"{name}: {a[k]!r} -> {b[k]!r}")
        return sorted(out)

    return diff(saved, given, "")


def _summary_wall(run_dir: str, default: float) -> float:
    """The ``wall_s`` of a run's summary.json (its end, a little past its last logged row), else ``default``."""
    try:
        with open(os.path.join(run_dir, "summary.json")) as f:
            return float(json.load(f)["wall_s"])
    except (OSError, KeyError, TypeError, ValueError):
        return default


class OutOfDeviceMemory(RuntimeError):
    """A run's program did not fit the device's memory; the message says what to lower (`out_of_memory_advice`)."""


def out_of_memory_advice(cfg: TrainConfig) -> str:
    """What to change when a run's program does not fit the device's memory (XLA's RESOURCE_EXHAUSTED)."""
    batch = cfg.reset_batch_size
    reset = f"{batch} envs of a member at a time" if 0 < batch < cfg.num_envs else "every env at once"
    return (f"out of device memory: {cfg.task}, {cfg.num_members} member(s) × {cfg.num_envs} envs, replay of "
            f"{cfg.replay_capacity} transitions a member ({cfg.replay_dtype}), resets {reset}. Lower "
            "--reset-batch (a language-conditioned reset needs ~11 MB of temporaries an env on the H100, "
            "BENCHMARKS.md), --num-envs or --num-seeds, --replay-capacity, or pass --replay-dtype bfloat16; a run "
            "with a checkpoint continues with --resume and a smaller --reset-batch")


def train(cfg: TrainConfig, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) a training run; returns its summary (also written to `summary.json`). A program that does
    not fit the device's memory raises :class:`OutOfDeviceMemory`, whose message says what to lower (the XLA
    error chained)."""
    try:
        return _train(cfg, progress)
    except Exception as e:  # jax.errors.JaxRuntimeError on the GPU; matched by XLA's status, not by type
        if "RESOURCE_EXHAUSTED" not in str(e):
            raise
        raise OutOfDeviceMemory(out_of_memory_advice(cfg)) from e


def _train(cfg: TrainConfig, progress: bool) -> dict[str, Any]:
    t_start = time.time()
    gpar.initialize_distributed(cfg.distributed)  # several hosts: before anything starts a JAX backend
    primary = gpar.is_primary()
    run_dir = cfg.run_dir or os.path.join("runs", f"{cfg.task}-{time.strftime('%Y%m%d-%H%M%S')}")
    cfg_path = os.path.join(run_dir, "config.json")
    if cfg.resume:
        if not os.path.exists(cfg_path):
            raise FileNotFoundError(f"--resume: no run at {run_dir} (missing config.json)")
        with open(cfg_path) as f:
            changed = resume_mismatch(json.load(f)["config"], cfg)
        if changed:
            raise ValueError(f"--resume: {run_dir} was started with another config; give the arguments it was "
                             f"started with (only {', '.join(sorted(RESUME_MAY_CHANGE - {'resume', 'run_dir'}))} "
                             "may change). Differs: " + "; ".join(changed))
    elif os.path.exists(os.path.join(run_dir, "checkpoints")):
        raise FileExistsError(f"{run_dir} already holds a run; pass --resume to continue it or pick another --run-dir")
    os.makedirs(run_dir, exist_ok=True)
    demo_path = ensure_demos(cfg, progress and primary)
    prog = program(cfg, demo_path)
    env, layout = prog.env, prog.layout
    desc, hps, keys = members(cfg)
    n_members = len(desc)
    if primary:
        with open(cfg_path, "w") as f:
            json.dump({"config": dataclasses.asdict(cfg), "members": desc, "demos": demo_path,
                       "devices": [str(d) for d in gpar.select_devices(cfg)]}, f, indent=2, default=str)

    logger = RunLogger(run_dir, desc, write=primary)
    horizon = env.episode_length
    n_chunks = num_chunks(cfg, horizon)
    per_chunk = steps_per_chunk(cfg, horizon)

    t0 = time.time()
    runner = prog.init(keys, hps)
    start_chunk, wall_before, hit = 0, 0.0, {}
    if cfg.resume:
        start_chunk, runner = restore_checkpoint(run_dir, runner, cfg.checkpoint_replay)
        wall_before, hit = logger.resume_from(start_chunk, SUCCESS_THRESHOLDS)
        print(f"[gfrl] resumed {run_dir} after chunk {start_chunk} ({wall_before:.0f} s of earlier calls)")
        if not cfg.checkpoint_replay:  # the replay was not checkpointed: the next episode refills it at random
            runner = runner.replace(learn_from=runner.env_steps + cfg.num_envs * env.episode_length)
    runner = layout.place(runner)  # fresh and restored states share one sharding: no recompile on resume
    jax.block_until_ready(runner)
    compile_s = {"init": time.time() - t0}

    pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
    run_chunk, warm, times = compile_programs(prog, runner, hps, cfg.eval_in_background, pool,
                                              train=start_chunk < n_chunks)
    compile_s.update(times)
    run_eval = None

    def eval_now(runner, chunk_idx):
        k = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 1), chunk_idx), n_members)
        return layout.to_host(run_eval(runner.agent.params, k, hps))

    bar = None
    if progress and primary:
        from tqdm import tqdm

        bar = tqdm(total=n_chunks * per_chunk, initial=start_chunk * per_chunk, unit="step", unit_scale=True,
                   desc=f"train {cfg.task} ×{n_members}")
    train_time, eval_res = 0.0, {}
    c = start_chunk - 1  # the last chunk done; the loop moves it on
    if start_chunk >= n_chunks:  # a finished run resumed (say, after a call cut off in its rollouts): nothing to
        # train; its final evaluation again, with the key of the chunk it ended on, so the summary is the run's own
        print(f"[gfrl] {run_dir} already ran its {n_chunks} chunks: evaluating its last checkpoint (chunk "
              f"{start_chunk}) again, nothing to train")
        run_eval, compile_s["eval"] = warm.result()
        eval_res = eval_now(runner, c)
        wall_before = _summary_wall(run_dir, wall_before)
    for c in range(start_chunk, n_chunks):
        tc = time.time()
        runner, metrics = run_chunk(runner, hps)
        metrics = layout.to_host(metrics)
        dt = time.time() - tc
        train_time += dt
        metrics["timing/chunk_s"] = np.full(n_members, dt)
        metrics["timing/env_steps_per_s"] = np.full(n_members, per_chunk * n_members / dt)
        out_of_time = past_budget(time.time() - t_start, dt, cfg.max_wall_s)
        last = c == n_chunks - 1 or out_of_time
        due = (c + 1) % cfg.eval_every == 0 or last
        if due and run_eval is None and (last or not cfg.eval_in_background or warm.done()):
            run_eval, compile_s["eval"] = warm.result()  # compiled beside the first chunk(s)
        if due and run_eval is not None:
            eval_res = eval_now(runner, c)
            metrics.update(eval_res)
            mark_thresholds(hit, float(np.min(eval_res["eval/success"])), SUCCESS_THRESHOLDS, (c + 1) * per_chunk,
                            round(wall_before + time.time() - t_start, 1))
        wall = wall_before + time.time() - t_start
        logger.log(c + 1, (c + 1) * per_chunk, wall, metrics)
        if (c + 1) % cfg.checkpoint_every == 0 or last:
            save_checkpoint(run_dir, c + 1, runner, cfg.checkpoint_replay)
        if bar is not None:
            post = {"succ": f"{np.mean(metrics['train/success']):.2f}", "R": f"{np.mean(metrics['train/reward']):.3f}",
                    "sub": f"{np.mean(metrics.get('subgoal', np.nan)):.3f}"}  # share of steps with eq. 5's subgoal held
            if eval_res:
                post["eval"] = "/".join(f"{s:.2f}" for s in np.asarray(eval_res["eval/success"]))
            bar.set_postfix(post)
            bar.update(per_chunk)
        if out_of_time:
            break
        if cfg.stop_at_success > 0 and eval_res and np.min(eval_res["eval/success"]) >= cfg.stop_at_success:
            save_checkpoint(run_dir, c + 1, runner, cfg.checkpoint_replay)
            break
    if bar is not None:
        bar.close()
    pool.shutdown(wait=True)
    logger.plot()
    done_chunks = c + 1 - start_chunk
    summary = {
        "task": cfg.task,
        "members": desc,
        "eval_success": [float(x) for x in np.asarray(eval_res.get("eval/success", []))],
        "eval_success_any": [float(x) for x in np.asarray(eval_res.get("eval/success_any", []))],
        # share of held-out episodes whose subgoal held at some step (a success without it was not a pick)
        "eval_subgoal_any": [float(x) for x in np.asarray(eval_res.get("eval/subgoal_any", []))],
        "eval_episodes": cfg.eval_episodes,
        "env_steps_per_member": int((c + 1) * per_chunk),
        "compile_s": {k: round(v, 2) for k, v in compile_s.items()},
        "train_env_steps_per_s": (per_chunk * n_members * done_chunks / train_time) if train_time > 0 else None,
        "time_to": {str(k): v for k, v in hit.items()},
        # the run's wall-clock over all its calls that trained (each one's compile included, the time between
        # calls not; a finished run's re-evaluation adds nothing); `wall_s_call`: this call's alone
        "wall_s": round(wall_before + (time.time() - t_start if done_chunks else 0.0), 1),
        "wall_s_call": round(time.time() - t_start, 1),
        "device": str(jax.devices()[0].device_kind),
        "parallel": cfg.parallel,
        "num_devices": len(gpar.select_devices(cfg)),
        "run_dir": run_dir,
    }
    if primary:
        with open(os.path.join(run_dir, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
    return summary
