"""The language-conditioned experiment (Table 2, second row; issue 5): GenFlowRL whose flow priors the trained
generator samples at every reset from a random initial state's first frame, its keypoints and the task text, 3
seeds vmapped in one program per task, evaluated on generated priors only; optionally again with the held-out
paraphrases of each instruction (`--paraphrase`: trained and evaluated on them; `--eval-paraphrase`: the runs
trained on the instructions evaluated once more on them, no training); then, beside the paper's rows, the gap
to our demo-conditioned result (issue 5's "within 5 points" on PickNPlace, Pouring and Opening).

    gfrl train-generator --demos data/pick_place_arm.npz data/pouring_arm.npz data/opening_arm.npz \\
        --run-dir runs/generator                                                                  # the generator
    python experiments/demo_conditioned.py --tasks pick_place pouring opening --baselines genflowrl \\
        --out-dir runs/demo_cond                                                                  # the first row
    python experiments/language_conditioned.py --generator-dir runs/generator --paraphrase \\
        --demo-results runs/demo_cond/results.json --out-dir runs/lang_cond                       # this row
    python -c "from gfrl_jax.generator.train import save_untrained; save_untrained('/tmp/g')"   # CPU smoke run:
    python experiments/language_conditioned.py --generator-dir /tmp/g --preset quick --num-seeds 1 \\
        --tasks pick_place --out-dir /tmp/lc                                    # an untrained generator, 1 seed
    python experiments/language_conditioned.py --generator-dir runs/generator --tasks pick_place \\
        --lang-results runs/lang_cond --demo-results runs/demo_cond runs/pick_place    # compare only, any folders

Without `--tasks` it runs every task of the Im2Flow2Act suite the generator was trained on (its `config.json`).
The runs themselves are `experiments/demo_conditioned.py`'s with `prior = generator`, so the preset, the budget
(`--max-wall-s`, `--stop-at`) and the alignment mean the same in both rows. Prints the runs' rows, then the
comparison table, and writes results.json (the runs) and comparison.json (the table) to `--out-dir`.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import tyro

# Table 2 of the paper, GenFlowRL's rows (success %; SPEC.md §6). Folding and Pivoting have no "within 5 points"
# target in issue 5; they are reported beside the paper all the same.
SUITE = ("pick_place", "pouring", "opening", "folding", "pivoting")
PAPER_DEMO = {"pick_place": 100.0, "pouring": 100.0, "opening": 100.0, "folding": 95.0, "pivoting": 90.0}
PAPER_LANGUAGE = {"pick_place": 95.0, "pouring": 95.0, "opening": 95.0, "folding": 80.0, "pivoting": 85.0}
WITHIN_TASKS = ("pick_place", "pouring", "opening")
WITHIN_POINTS = 5.0
EVAL_PARAPHRASE = "generator, paraphrases at evaluation"  # the prior label of `--eval-paraphrase` rows


@dataclasses.dataclass(frozen=True)
class Args:
    generator_dir: str
    """`gfrl train-generator` run folder whose latest checkpoint samples the priors."""
    tasks: tuple[str, ...] = ()
    """Tasks to run; (): every Im2Flow2Act-suite task in the generator's training data."""
    paraphrase: bool = False
    """Also run each task with its held-out paraphrases (`gfrl_jax.generator.text.HELDOUT_PARAPHRASES`)."""
    eval_paraphrase: bool = False
    """After training, evaluate each generated run once more with its priors generated from the held-out
    paraphrases (`gfrl eval --paraphrase`: no training on them, the policy and the generator both meet new words;
    one more compile and evaluation a task, no training), the table's "paraphrased at eval" column."""
    demo_results: tuple[str, ...] = ()
    """The demo-conditioned row to compare with (same preset): results.json files of
    `experiments/demo_conditioned.py`, or run folders (`gfrl train`'s, or one of results/; their summary.json and
    config.json), one or more; (): no comparison column."""
    lang_results: tuple[str, ...] = ()
    """Compare only, no training: the generated rows as results.json files or run folders of earlier calls (e.g.
    one call per task), tabled against ``--demo-results``; comparison.json goes to ``--out-dir``."""
    preset: str = "h100"
    out_dir: str = "runs/language_conditioned"
    num_seeds: int = 3
    total_env_steps: int = 0
    """0: the preset's."""
    stop_at: float = 0.95
    max_wall_s: float = 600.0
    """Wall-clock budget per run, compilation included; 0: none."""
    num_envs: int = 0
    """0: the preset's."""
    time_alignment: str = ""
    """episode, subgoal or progress; "": the preset's (use the demo-conditioned row's)."""
    rot_weight: float | None = None
    """λ on eq. 4's rotation channel; None: the preset's (as `demo_conditioned.py --rot-weight`)."""
    flow_scale: float | None = None
    """C of eq. 4 in px²; None: the preset's."""
    subgoal_share: float | None = None
    """The held share s in [0, 1]; None: the preset's (as `demo_conditioned.py --subgoal-share`)."""
    gate_floor: float | None = None
    """The flow gate's floor in [0, 1]; None: the preset's."""
    env_overrides: tuple[str, ...] = ()
    """`envs.make` overrides for every run (e.g. Pouring's ``subgoal=grasp flow_gate=lift``): give the
    demo-conditioned row's, so that the two rows differ only in the prior."""
    resume: bool = False
    """Continue runs of an earlier call cut by `--max-wall-s` (same arguments), as `demo_conditioned.py --resume`."""
    rollout: bool = False
    """Save a rollout of each run's best seed (generated prior, held-out initial state) for `gfrl render
    --rollout`, as `demo_conditioned.py --rollout`."""


def generator_tasks(generator_dir: str) -> tuple[str, ...] | None:
    """The tasks a generator was trained on (its run's `config.json`), or None when the run does not say (an
    untrained generator from `gfrl_jax.generator.train.save_untrained`)."""
    path = os.path.join(generator_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{generator_dir!r} is not a `gfrl train-generator` run folder: no config.json")
    with open(path) as f:
        saved = json.load(f)
    tasks = saved.get("data", {}).get("tasks")
    return tuple(tasks) if tasks else None


SUBGOAL_TEST_OVERRIDES = frozenset({"subgoal", "contact_distance", "grasp_max_tilt_deg", "grasp_tilt_lift",
                                    "grasp_tilt_latch"})
"""Env settings a demo dataset records (they move its recorded subgoal frames) that change neither the scripted
expert's motion nor the scene: the first frames, keypoints and flows a generator trains on are the same under any
of them (with ``require_pick`` they can change which of the expert's episodes count as successes, not what any
episode looks like), so :func:`unseen_scenes` compares a run with the generator's datasets without them (a
generator trained on Pouring's default demos has seen the scenes of a ``subgoal=grasp`` run)."""


def scene_overrides(env_overrides: dict) -> dict:
    """The overrides of ``env_overrides`` that shape what a generator sees: those a dataset records
    (`gfrl_jax.demos.recorded_overrides`) less :data:`SUBGOAL_TEST_OVERRIDES`."""
    from gfrl_jax.demos import recorded_overrides

    return {k: v for k, v in recorded_overrides(env_overrides).items() if k not in SUBGOAL_TEST_OVERRIDES}


def unseen_scenes(generator_dir: str, tasks: tuple[str, ...], env_overrides: tuple[str, ...]) -> list[str]:
    """One line per task whose run's scene-shaping env overrides (:func:`scene_overrides`) match none of the
    generator's datasets of that task (its run's ``config.json``, ``data.source_env``, compared the same way;
    runs trained before it was recorded say nothing): e.g. a Folding run at ``grid=5`` on a generator that saw only
    7 × 7 cloths, or at ``table_contact=limit`` (other table physics, so slightly other flows) on one that saw the
    default. A warning, not a refusal."""
    from gfrl_jax.run import parse_overrides

    with open(os.path.join(generator_dir, "config.json")) as f:
        sources = json.load(f).get("data", {}).get("source_env")
    if not sources:
        return []
    run = scene_overrides(parse_overrides(env_overrides))
    out = []
    for task in tasks:
        seen = [scene_overrides(s.get("env_overrides") or {}) for s in sources if s.get("task") == task]
        if seen and run not in seen:
            out.append(f"{task}: this run's env overrides {run or '(none)'} match none of the generator's {task} "
                       f"datasets ({', '.join(str(o or '(none)') for o in seen)})")
    return out


def pick_tasks(requested: tuple[str, ...], trained: tuple[str, ...] | None) -> tuple[str, ...]:
    """The tasks to run: ``requested`` (each must be in the suite and, when known, in the generator's data), or
    the suite's tasks the generator was trained on."""
    for t in requested:
        if t not in SUITE:
            raise ValueError(f"task {t!r} is not in the Im2Flow2Act suite of Table 2; valid: {', '.join(SUITE)}")
        if trained is not None and t not in trained:
            raise ValueError(f"the generator was not trained on {t!r}; its tasks: {', '.join(trained)}")
    if requested:
        return requested
    if trained is None:
        raise ValueError("this generator run does not record its tasks (untrained?): name them with --tasks")
    tasks = tuple(t for t in SUITE if t in trained)
    if not tasks:
        raise ValueError(f"the generator was trained on none of the suite's tasks ({', '.join(trained)}); "
                         f"valid: {', '.join(SUITE)}")
    return tasks


def load_rows(path: str) -> list[dict]:
    """Rows as `demo_conditioned.py` writes them (task, run, prior, eval_success, ...) from ``path``: its
    results.json, a folder holding one, or a run folder (summary.json and config.json: a `gfrl train` run, or a
    copy of one under results/), whose members are grouped into their baselines (GenFlowRL: β > 0 and no RND
    bonus; PSR: β = 0; RND: an RND bonus) and whose prior comes from its config (runs whose config predates the
    recorded prior were demo-conditioned, with the arm's demos unless the config names another body); a run
    folder's eval_paraphrase.json (`gfrl eval --paraphrase`) adds rows with prior :data:`EVAL_PARAPHRASE`."""
    if os.path.isdir(path) and os.path.exists(os.path.join(path, "results.json")):
        path = os.path.join(path, "results.json")
    if os.path.isfile(path):
        with open(path) as f:
            rows = json.load(f)
        if not isinstance(rows, list):
            raise ValueError(f"{path}: not a results.json of experiments/demo_conditioned.py (a list of rows)")
        return rows
    summary, config = (os.path.join(path, n) for n in ("summary.json", "config.json"))
    if not (os.path.exists(summary) and os.path.exists(config)):
        raise FileNotFoundError(f"{path!r}: give a results.json, or a run folder with summary.json and config.json")
    with open(summary) as f:
        s = json.load(f)
    with open(config) as f:
        cfg = json.load(f).get("config", {})
    import demo_conditioned as dc

    prior = dc.prior_label(cfg.get("prior", "demos"), bool(cfg.get("generator_paraphrase")),
                           cfg.get("demos", {}).get("embodiment", "arm"))
    groups: dict[str, list[int]] = {}
    for m in s["members"]:
        run = "rnd" if m.get("rnd_coef", 0.0) > 0 else ("psr" if m["beta"] == 0 else "genflowrl")
        groups.setdefault(run, []).append(m["member"])
    rows = [{"task": s["task"], "run": run, "prior": prior, "eval_success": [s["eval_success"][i] for i in ms],
             "run_dir": path} for run, ms in groups.items()]
    again = os.path.join(path, "eval_paraphrase.json")  # `gfrl eval --paraphrase` of this run (--eval-paraphrase)
    if os.path.exists(again):
        with open(again) as f:
            by_member = {m["member"]: m["eval/success"] for m in json.load(f)["members"]}
        rows += [{"task": s["task"], "run": run, "prior": EVAL_PARAPHRASE, "run_dir": path,
                  "eval_success": [by_member[i] for i in ms]} for run, ms in groups.items()]
    return rows


def mean_success(rows: list[dict], task: str, prior: str) -> float | None:
    """Mean held-out success (%) over the seeds of ``task``'s GenFlowRL run in ``rows`` (results.json rows of
    `demo_conditioned.py`) whose prior is ``prior`` (`demo_conditioned.prior_label`: "demos (arm)", "generator",
    "generator, paraphrases"); None if there is none."""
    for r in rows:
        label = r.get("prior", f"demos ({r.get('embodiment', 'arm')})")  # rows written before the prior column
        if r["task"] == task and r["run"] == "genflowrl" and label == prior:
            return 100.0 * float(np.mean(r["eval_success"]))
    return None


def compare(lang_rows: list[dict], demo_rows: list[dict], tasks: tuple[str, ...]) -> list[dict]:
    """One row per task: the paper's two rows, ours demo-conditioned (the arm's demos) and with generated priors
    (trained instructions, paraphrases), the gap generated − demo in points, and issue 5's line read as "at most 5
    points below the demo-conditioned result" (None where the task has no such target or a run is missing)."""
    out = []
    for t in tasks:
        gen = mean_success(lang_rows, t, "generator")
        para = mean_success(lang_rows, t, "generator, paraphrases")
        para_eval = mean_success(lang_rows, t, EVAL_PARAPHRASE)
        demo = mean_success(demo_rows, t, "demos (arm)")
        gap = None if gen is None or demo is None else gen - demo
        within = None if gap is None or t not in WITHIN_TASKS else bool(gap >= -WITHIN_POINTS)
        out.append({"task": t, "paper_demo": PAPER_DEMO[t], "paper_language": PAPER_LANGUAGE[t], "generated": gen,
                    "paraphrased": para, "paraphrased_eval": para_eval, "demo": demo, "gap": gap, "within_5": within})
    return out


def table(rows: list[dict]) -> str:
    """The comparison as a Markdown table (success %, mean over seeds)."""
    def f(x, fmt="{:.1f}"):
        return "–" if x is None else fmt.format(x)

    lines = ["| task | paper, demo-cond. | paper, language-cond. | ours, demo-cond. | ours, generated | "
             "ours, paraphrased | ours, paraphrased at eval | generated − demo (points) | within 5 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        within = {None: "–", True: "yes", False: "no"}[r["within_5"]]
        lines.append(f"| {r['task']} | {f(r['paper_demo'], '{:.0f}')} | {f(r['paper_language'], '{:.0f}')} | "
                     f"{f(r['demo'])} | {f(r['generated'])} | {f(r['paraphrased'])} | "
                     f"{f(r.get('paraphrased_eval'))} | {f(r['gap'], '{:+.1f}')} | "
                     f"{within} |")
    return "\n".join(lines)


def main(a: Args) -> list[dict]:
    import demo_conditioned as dc

    tasks = pick_tasks(a.tasks, generator_tasks(a.generator_dir))
    demo_rows = [r for p in a.demo_results for r in load_rows(p)]
    if a.lang_results:
        if a.eval_paraphrase:
            raise ValueError("--eval-paraphrase evaluates the runs this call trains; with --lang-results give run "
                             "folders that hold an eval_paraphrase.json (`gfrl eval --run-dir RUN --paraphrase`)")
        return write_comparison(a.out_dir, [r for p in a.lang_results for r in load_rows(p)], demo_rows, tasks)
    for line in unseen_scenes(a.generator_dir, tasks, a.env_overrides):
        print(f"[language_conditioned] warning: {line}", flush=True)
    common = dict(tasks=tasks, preset=a.preset, num_seeds=a.num_seeds, total_env_steps=a.total_env_steps,
                  stop_at=a.stop_at, max_wall_s=a.max_wall_s, baselines=("genflowrl",), num_envs=a.num_envs,
                  time_alignment=a.time_alignment, prior="generator", generator_dir=a.generator_dir,
                  rot_weight=a.rot_weight, flow_scale=a.flow_scale, subgoal_share=a.subgoal_share,
                  gate_floor=a.gate_floor, env_overrides=a.env_overrides, resume=a.resume,
                  rollout=a.rollout)
    lang_rows = dc.main(dc.Args(out_dir=os.path.join(a.out_dir, "generated"), **common))
    if a.eval_paraphrase:
        lang_rows += [paraphrase_eval_row(r) for r in lang_rows if r["run"] == "genflowrl"]
    if a.paraphrase:
        lang_rows += dc.main(dc.Args(out_dir=os.path.join(a.out_dir, "paraphrased"), generator_paraphrase=True,
                                     **common))
    os.makedirs(a.out_dir, exist_ok=True)
    with open(os.path.join(a.out_dir, "results.json"), "w") as f:
        json.dump(lang_rows, f, indent=2, default=str)
    return write_comparison(a.out_dir, lang_rows, demo_rows, tasks)


def paraphrase_eval_row(row: dict) -> dict:
    """``row`` (a generated run's GenFlowRL row of `demo_conditioned.py`) evaluated again on as many episodes with
    its priors generated from the held-out paraphrases (`gfrl_jax.evaluate.evaluate_run(paraphrase=True)`), as a
    row of its own (prior :data:`EVAL_PARAPHRASE`); the run folder needs its checkpoints."""
    from gfrl_jax.evaluate import evaluate_run

    out = evaluate_run(row["run_dir"], row["eval_episodes"], paraphrase=True)
    by_member = {m["member"]: m for m in out["members"]}
    picked = [by_member[m["member"]] for m in row["members"]]
    new = {"task": row["task"], "run": row["run"], "prior": EVAL_PARAPHRASE, "run_dir": row["run_dir"],
           "eval_episodes": out["episodes"], "members": row["members"],
           "eval_success": [m["eval/success"] for m in picked],
           "eval_subgoal_any": [m["eval/subgoal_any"] for m in picked]}
    succ = 100 * np.asarray(new["eval_success"])
    print(f"[language_conditioned] {row['task']}: paraphrased at evaluation {' / '.join(f'{x:.1f}' for x in succ)}"
          f" % (mean {succ.mean():.1f}; trained instructions {100 * np.mean(row['eval_success']):.1f})", flush=True)
    return new


def write_comparison(out_dir: str, lang_rows: list[dict], demo_rows: list[dict], tasks: tuple[str, ...]) -> list[dict]:
    """The comparison table of ``tasks``: printed, and written to ``out_dir``/comparison.json."""
    rows = compare(lang_rows, demo_rows, tasks)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "comparison.json"), "w") as f:
        json.dump(rows, f, indent=2)
    print()
    print(table(rows), flush=True)
    return rows


if __name__ == "__main__":
    from gfrl_jax import enable_compile_cache

    enable_compile_cache()  # as `gfrl train`: $GFRL_JAX_CACHE, default ~/.cache/gfrl_jax/xla; "off" disables
    main(tyro.cli(Args))
