"""The demo-conditioned experiment (Table 2, first row): GenFlowRL on each task, 3 seeds vmapped in one program, and
the pure sparse reward baseline (PSR: β = 0, no flow term) run the same way beside it, and for the MetaWorld suite
RND (PSR + a random-network-distillation novelty bonus); optionally with the flows of the floating demonstrator
instead of the arm's own expert (cross-embodiment, issue 3).

    python experiments/demo_conditioned.py --tasks pick_place --out-dir runs/demo_cond            # GPU: preset h100
    python experiments/demo_conditioned.py --tasks pick_place pouring --embodiment floating        # cross-embodiment
    python experiments/demo_conditioned.py --preset quick --tasks pick_place --out-dir /tmp/dc     # CPU smoke run
    python experiments/demo_conditioned.py --tasks pouring --together          # GenFlowRL + PSR in one program
    python experiments/demo_conditioned.py --tasks assembly --baselines genflowrl psr rnd --together   # all three
    python experiments/demo_conditioned.py --tasks pick_place --rot-weight 0.001 --rollout   # issue 2's GPU command
    python experiments/demo_conditioned.py --tasks pouring --env-overrides subgoal=grasp      # the grasp subgoal
    python experiments/demo_conditioned.py --tasks pivoting --together --max-wall-s 430 --resume   # a second call
    python experiments/demo_conditioned.py --tasks pouring --baselines genflowrl --num-seeds 2 \
        --sweep rot_weight=0.001,0.02        # 2 settings × 2 seeds: four members of one program

With `--prior generator --generator-dir DIR` the same runs take their priors from the flow generator instead
(Table 2's second row); `experiments/language_conditioned.py` drives that and sets the two rows side by side.

Like `gfrl train`, the script keeps JAX's persistent compilation cache (README; `GFRL_JAX_CACHE=off` for cold
compile times): a `--resume` call on the same machine loads the programs the first call compiled.

Each run stops early once every seed's held-out success reaches `--stop-at` (wall-clock to 90 % / 95 % and env
steps are recorded by the run itself) or at `--max-wall-s`. Prints one Markdown table row per run for RESULTS.md
and writes results.json.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import tyro

from gfrl_jax.config import BASELINE_LABELS as LABELS
from gfrl_jax.config import BASELINES  # name -> (β of eq. 5, RND coefficient)


@dataclasses.dataclass(frozen=True)
class Args:
    tasks: tuple[str, ...] = ("pick_place",)
    """Tasks to run (envs.TASKS)."""
    preset: str = "h100"
    out_dir: str = "runs/demo_conditioned"
    num_seeds: int = 3
    total_env_steps: int = 0
    """0: the preset's."""
    stop_at: float = 0.95
    max_wall_s: float = 600.0
    """Wall-clock budget per run, compilation included (issue 2's 10 minutes); 0: none."""
    baselines: tuple[str, ...] = ("genflowrl", "psr")
    """Which runs: genflowrl (β = 0.75), psr (β = 0) and/or rnd (β = 0 plus the RND bonus, coef 0.1)."""
    embodiment: str = "arm"
    """Body whose expert demonstrated the flows: arm, or floating (cross-embodiment)."""
    num_envs: int = 0
    """0: the preset's."""
    updates_per_step: int = -1
    """Agent updates per vectorised env step (`gfrl train --updates-per-step`); −1: the preset's (`h100`: 2). A task
    whose physics dominates the step can take more updates per env step for little wall-clock: on the H100 a
    Folding 5 × 5 step took ~0.34 s at 6 × 2048 envs (137 s a chunk of 400 steps), the agent's 2 updates of a
    rigid task's step ~8 ms (BENCHMARKS.md)."""
    together: bool = False
    """Run the baselines as members of one program (a zipped `--sweep beta=...;rnd_coef=...` of num_seeds seeds
    each) instead of one run each: one compile and one demo build for all, the same card and the same wall-clock
    for every baseline. With rnd among them every member carries the RND network (unused where rnd_coef = 0).
    Each member then gets 1 / len(baselines) of the env steps a run of its own would have had in the same time;
    `time to` is the whole program's (every member past the target); per-member first times:
    `experiments/run_table.py RUN_DIR`."""
    time_alignment: str = ""
    """Which prior frame eq. 4 compares step t with: episode, subgoal or progress (`gfrl train
    --time-alignment`); "": the preset's."""
    prior: str = "demos"
    """Where the flow prior comes from: demos (this row), or generator (Table 2's second row; use
    `experiments/language_conditioned.py`, which sets the next two fields and compares the rows)."""
    generator_dir: str = ""
    """`gfrl train-generator` run folder (prior = generator)."""
    generator_paraphrase: bool = False
    """With prior = generator: condition on each task's held-out paraphrases instead of its training instructions."""
    rot_weight: float | None = None
    """λ on eq. 4's rotation channel (`gfrl train --rot-weight`); None: the task's choice where it has one
    (`gfrl_jax.config.TASK_CHOICES`: PickNPlace 0.001), else the preset's (1, the paper's)."""
    subgoal_share: float | None = None
    """The held share s in [0, 1] (`gfrl train --subgoal-share`, `gfrl_jax.flow.held_flow_term`): while the subgoal
    holds, eq. 5's flow term is β (s + (1 − s) R_δ). None: the preset's (0, eq. 5 as published). Pouring's GPU runs
    with `flow_gate=lift` used 0.1 and 0.25 (RESULTS.md issue 3). Also for `--together`, whose members are the
    baselines (so no `--sweep`)."""
    gate_floor: float | None = None
    """The flow gate's floor in [0, 1] (`gfrl train --gate-floor`, `gfrl_jax.flow.soft_gate`); None: the preset's
    (0, a hard gate)."""
    env_overrides: tuple[str, ...] = ()
    """`envs.make` overrides for every run, ``field=value`` (`gfrl train --env-overrides`), e.g. ``subgoal=grasp``
    (the grasp-before-lift subgoal, envs/arm_env.py `GraspTaskConfig`), over the task's own
    (`gfrl_jax.config.TASK_CHOICES`: Assembly and StickPull `convention=project_state`, StickPull
    `flow_objects=each`), an item given winning over the task's item of its field (`convention=project` gives
    the plain observation back). The demos are built with them too, into a dataset of their own (e.g.
    `data/pouring_arm_subgoal-grasp.npz`), unless they change only the reward or the observation."""
    flow_scale: float | None = None
    """C of eq. 4 in px² (`gfrl train --flow-scale`); None: the task's choice where it has one
    (`gfrl_jax.config.TASK_CHOICES`: CoffeePush, Assembly and StickPull 625), else the preset's (`h100`: 10 000,
    PickNPlace's timing tolerance; the library default is 2500)."""
    resume: bool = False
    """Continue each run from its folder's last checkpoint (the same arguments as the call that started it, a
    fresh `--max-wall-s` for this call): a run longer than one device call, as two calls on one warm machine.
    Every run's folder must hold a checkpoint; this is checked before anything runs. Wall-clock and `time to`
    count all the calls (`gfrl_jax.run.train`)."""
    sweep: str = ""
    """A `gfrl train --sweep` inside each run (not with `--together`, whose members are the baselines), e.g.
    ``rot_weight=0.001,0.02``: every seed × setting is a member of the run's one program; the table row then lists
    success per member in the sweep's order (setting-major), and results.json each member's values."""
    rollout: bool = False
    """After each run, roll out each baseline's best member (the highest held-out success; ties go to success at
    some step, then the subgoal held, then the first) on a held-out demo (the first successful of `ROLLOUT_TRIES`
    held-out episodes, if any succeeds) and save it to <run_dir>/rollout_<baseline>.npz (with `--sweep`, one per
    setting: rollout_<baseline>_m<member>.npz). `gfrl render --rollout FILE` makes the video where OpenGL
    exists."""


ROLLOUT_TRIES = 16
"""`--rollout` rolls out this many held-out episodes of a member side by side and saves the first successful one
(`gfrl_jax.render.make_rollout`), so that a seed at 50 % shows a success rather than, half the time, a failure."""


def baseline_time_to(run_dir: str, members: list[int]) -> dict[str, dict]:
    """``time_to`` (summary.json's format: ``{"0.95": {"env_steps", "wall_s"}}``) of ``members`` of a run, from
    its metrics.csv: a run's own summary counts all its members, so in a ``--together`` run one baseline's stuck
    seed would hide another's time."""
    from gfrl_jax.run import read_metrics, thresholds_met

    return {str(k): v for k, v in thresholds_met(read_metrics(run_dir), members).items()}


def rollout_members(summary: dict, members: list[int]) -> list[int]:
    """`--rollout`'s members: of each swept setting (the whole group without a sweep) the one with the highest
    held-out success, then (on a tie) success at some step, then the subgoal held at some step, the first of them
    on a full tie, so that a saved rollout shows what the best seed learned (a setting whose first seed learned
    nothing would otherwise show nothing; with every seed at 0 % the one that comes closest)."""
    def rank(i: int) -> tuple[float, ...]:
        return tuple(float(summary[k][i]) if k in summary else 0.0
                     for k in ("eval_success", "eval_success_any", "eval_subgoal_any"))

    best: dict = {}
    for i in members:
        v = summary["members"][i].get("value")
        if v not in best or rank(i) > rank(best[v]):
            best[v] = i
    return list(best.values())


def main(a: Args) -> list[dict]:
    import envs
    from gfrl_jax.config import merge_overrides, preset
    from gfrl_jax.run import parse_overrides, train

    for t in a.tasks:
        if t not in envs.TASKS:
            raise ValueError(f"unknown task {t!r}; valid tasks: {', '.join(envs.TASKS)}")
    for b in a.baselines:
        if b not in BASELINES:
            raise ValueError(f"unknown baseline {b!r}; valid: {', '.join(BASELINES)}")
    if len(set(a.baselines)) < len(a.baselines):
        raise ValueError(f"--baselines names a baseline twice: {', '.join(a.baselines)}")
    if a.prior not in ("demos", "generator"):
        raise ValueError(f"--prior must be demos or generator, got {a.prior!r}")
    preset(a.preset)  # an unknown preset stops here, before anything else
    tag = {"demos": a.embodiment, "generator": "paraphrase" if a.generator_paraphrase else "generator"}[a.prior]
    over = {"num_seeds": a.num_seeds, "stop_at_success": a.stop_at, "max_wall_s": a.max_wall_s, "prior": a.prior,
            "generator_dir": a.generator_dir, "generator_paraphrase": a.generator_paraphrase}
    if a.time_alignment:
        over["time_alignment"] = a.time_alignment
    if a.total_env_steps:
        over["total_env_steps"] = a.total_env_steps
    if a.num_envs:
        over["num_envs"] = a.num_envs
    if a.updates_per_step != -1:
        over["updates_per_step"] = a.updates_per_step
    if a.rot_weight is not None:
        if a.rot_weight < 0:
            raise ValueError(f"--rot-weight must be >= 0, got {a.rot_weight}")
        over["rot_weight"] = a.rot_weight
    for flag, value in (("subgoal-share", a.subgoal_share), ("gate-floor", a.gate_floor)):
        if value is not None:
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"--{flag} must be in [0, 1], got {value}")
            over[flag.replace("-", "_")] = value
    if a.flow_scale is not None:
        if not a.flow_scale > 0:
            raise ValueError(f"--flow-scale must be > 0 (px²), got {a.flow_scale}")
        over["flow_scale"] = a.flow_scale
    if a.sweep:
        from gfrl_jax.config import parse_sweep

        if a.together:
            raise ValueError("--sweep and --together both set the members of one program; give one of them")
        if {"beta", "rnd_coef"} & set(parse_sweep(a.sweep)):
            raise ValueError(f"--sweep may not name beta or rnd_coef (--baselines sets them); got {a.sweep!r}")
        over["sweep"] = a.sweep
    if a.resume:
        over["resume"] = True
    source = prior_label(a.prior, a.generator_paraphrase, a.embodiment)
    rows = []

    def report(task: str, name: str, s: dict, members: list[int]) -> None:
        beta, rnd_coef = BASELINES[name]
        if not members:
            raise RuntimeError(f"no member of the {task} run has {name}'s β = {beta}, rnd_coef = {rnd_coef}")
        pick = {k: [s[k][i] for i in members] for k in ("members", "eval_success", "eval_success_any",
                                                         "eval_subgoal_any")}
        if len(members) < len(s["members"]):  # one baseline of a --together run: the time to of its members only
            pick["time_to"] = baseline_time_to(s["run_dir"], members)
        succ, sub = np.array(pick["eval_success"]), np.array(pick["eval_subgoal_any"])
        rows.append({"task": task, "run": name, "beta": beta, "rnd_coef": rnd_coef, "embodiment": a.embodiment,
                     "prior": source, **s, **pick})
        print(f"| {task} | {name} | {source} | {s['device']} | {len(succ)} | {s['eval_episodes']} | "
              f"{' / '.join(f'{100 * x:.1f}' for x in succ)} | {100 * succ.mean():.1f} | {100 * sub.mean():.1f} | "
              f"{s['env_steps_per_member']:.3g} | {s['wall_s']:.0f} | {json.dumps(s['time_to'])} |", flush=True)
        save_rows()

    def save_rows() -> None:  # after each row, so that a call cut off later (its rollouts) keeps what it measured
        os.makedirs(a.out_dir, exist_ok=True)
        with open(os.path.join(a.out_dir, "results.json"), "w") as f:
            json.dump(rows, f, indent=2, default=str)

    def save_rollouts(task: str, s: dict, groups: dict[str, list[int]]) -> None:
        """`--rollout`: each baseline's best members (`rollout_members`) of one run, restored once and rolled out
        by one compiled program (`gfrl_jax.render.rollout_runs`)."""
        from gfrl_jax.render import rollout_runs, save_rollout

        best = {name: rollout_members(s, members) for name, members in groups.items()}
        order = [i for members in best.values() for i in members]
        done = dict(zip(order, rollout_runs(s["run_dir"], order, tries=ROLLOUT_TRIES), strict=True))
        for name, members in best.items():
            for i in members:
                fname = f"rollout_{name}_m{i}.npz" if len(members) > 1 else f"rollout_{name}.npz"
                r = done[i]
                path = save_rollout(os.path.join(s["run_dir"], fname), r)
                print(f"[demo_conditioned] {task} {name}: rollout of member {i} in {path} (success: {r['success']}; "
                      f"{100 * r['success_rate']:.0f} % of {ROLLOUT_TRIES} held-out episodes)", flush=True)

    def task_overrides(task: str, base=None) -> tuple[str, ...]:
        """The task's env overrides (config.TASK_CHOICES; ``base``: its preset, if already made), an
        `--env-overrides` item winning over its field's."""
        return merge_overrides((base if base is not None else preset(a.preset, task)).env_overrides,
                               tuple(a.env_overrides))

    def config(task: str, name: str, **extra):
        beta, rnd_coef = BASELINES[name]
        base = preset(a.preset, task)  # the task's choices (config.TASK_CHOICES) under the flags
        env_over = task_overrides(task, base)
        path = demos_path(task, a.embodiment, env_over) or base.demos.path
        fields = {"beta": beta, "run_dir": os.path.join(a.out_dir, f"{task}_{tag}_{name}"),
                  "rnd": dataclasses.replace(base.rnd, coef=rnd_coef),
                  "demos": dataclasses.replace(base.demos, embodiment=a.embodiment, path=path), **over,
                  "env_overrides": env_over, **extra}
        return dataclasses.replace(base, **fields)

    sweep = ";".join(f"{k}=" + ",".join(f"{BASELINES[b][i]:g}" for b in a.baselines)
                     for i, k in enumerate(("beta", "rnd_coef")))

    def together(task: str):
        """The one program of `--together`: every baseline a member group of the zipped sweep."""
        return config(task, "psr", sweep=sweep,
                      run_dir=os.path.join(a.out_dir, f"{task}_{tag}_{'+'.join(a.baselines)}"))

    # every run's config (TrainConfig validates its fields) and the env overrides (the task's config validates them)
    # are checked before the first run starts, so bad input stops at once rather than after an earlier task's run
    for task in a.tasks:
        envs.config(task, **parse_overrides(task_overrides(task)))
        for cfg in [together(task)] if a.together else [config(task, name) for name in a.baselines]:
            if a.resume and not os.path.isdir(os.path.join(cfg.run_dir, "checkpoints")):
                raise FileNotFoundError(f"--resume: {cfg.run_dir} holds no checkpoint; run once without --resume "
                                        "(the same other arguments) to start it")

    print("| task | run | prior | device | seeds | eval episodes | success % per seed | mean % | subgoal held, % "
          "of episodes | env steps / seed | wall s | time to |")
    for task in a.tasks:
        if a.together:  # one program: the baselines are members of a zipped (β, rnd_coef) sweep
            s = train(together(task))
            groups = {}
            for name in a.baselines:
                beta, rnd_coef = BASELINES[name]
                members = [i for i, m in enumerate(s["members"])
                           if abs(m["beta"] - beta) < 1e-6 and abs(m["rnd_coef"] - rnd_coef) < 1e-6]
                report(task, name, s, members)
                groups[name] = members
            path = baseline_curves(s["run_dir"], {LABELS[n]: m for n, m in groups.items()},
                                   title=f"{task}: held-out success, mean ± std over seeds")
            print(f"[demo_conditioned] {task}: learning curves of {', '.join(LABELS[n] for n in groups)} in {path}",
                  flush=True)
            if a.rollout:
                save_rollouts(task, s, groups)
            continue
        for name in a.baselines:
            s = train(config(task, name))
            members = list(range(len(s["members"])))
            report(task, name, s, members)
            if a.rollout:
                save_rollouts(task, s, {name: members})
    save_rows()
    return rows


def baseline_curves(run_dir: str, groups: dict[str, list[int]], metric: str = "eval/success", title: str = ""
                    ) -> str:
    """One PNG of a `--together` run's learning curves, one per baseline (``groups``: label -> its members), the
    mean over the group's members (seeds) of ``metric`` in metrics.csv against env steps, shaded ± one standard
    deviation; written as ``run_dir/baselines.png``. Returns its path."""
    from gfrl_jax.run import group_curves, plot_curves, read_metrics

    rows = read_metrics(run_dir)
    label_of = {m: label for label, members in groups.items() for m in members}
    curves = group_curves(rows, metric, lambda r: label_of.get(int(r["member"])))
    # only the env steps at which every member of the group was evaluated
    curves = {label: {x: v for x, v in curves.get(label, {}).items() if len(v) == len(groups[label])}
              for label in groups}
    return plot_curves(curves, os.path.join(run_dir, "baselines.png"), ylabel=f"{metric} (%)", xscale=1e-6,
                       xlabel="env steps per seed (M)", yscale=100.0, ylim=(-2.0, 102.0), title=title)


def demos_path(task: str, embodiment: str, env_overrides: tuple[str, ...]) -> str:
    """"" (the run's default dataset) without env overrides; with them, a dataset of their own beside the default
    (`data/pouring_arm_subgoal-grasp.npz`), built under them on first use. Overrides that change only the reward
    (`gfrl_jax.demos.REWARD_ONLY_OVERRIDES`, e.g. ``flow_gate=lift``) do not name a dataset of their own."""
    from gfrl_jax.demos import REWARD_ONLY_OVERRIDES, default_path

    env_overrides = tuple(o for o in env_overrides if o.partition("=")[0].strip() not in REWARD_ONLY_OVERRIDES)
    if not env_overrides:
        return ""
    suffix = "_".join("".join(c if c.isalnum() else "-" for c in o) for o in env_overrides)
    return default_path(task, embodiment)[:-len(".npz")] + f"_{suffix}.npz"


def prior_label(prior: str, paraphrase: bool = False, embodiment: str = "arm") -> str:
    """What conditioned the runs' flow priors, for tables: the demonstrating body (``prior`` "demos"), or the
    generator (``prior`` "generator", with the held-out paraphrases or the trained instructions)."""
    if prior == "generator":
        return "generator, paraphrases" if paraphrase else "generator"
    return f"demos ({embodiment})"


if __name__ == "__main__":
    from gfrl_jax import enable_compile_cache

    enable_compile_cache()  # as `gfrl train`: $GFRL_JAX_CACHE, default ~/.cache/gfrl_jax/xla; "off" disables
    main(tyro.cli(Args))
