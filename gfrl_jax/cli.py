"""The `gfrl` command: build-demos, train, eval, render, train-generator, eval-generator, export-generator (a thin
tyro layer over the config tree).

    gfrl build-demos --task pick_place --num-demos 2048
    gfrl train --task pick_place --preset quick            # any TrainConfig field: --num-envs, --beta, ...
    gfrl train --preset h100 --num-seeds 3 --sweep beta=0,0.75
    gfrl train --run-dir runs/x --resume
    gfrl eval --run-dir runs/x --episodes 512
    gfrl render --run-dir runs/x --out rollout.mp4
    gfrl render --run-dir runs/x --rollout-out roll.npz   # no OpenGL needed; then: gfrl render --rollout roll.npz
    gfrl train-generator --demos data/pick_place_arm.npz data/pouring_floating.npz --run-dir runs/gen
    gfrl eval-generator --run-dir runs/gen --demos data/pick_place_arm.npz [--paraphrase]
    gfrl export-generator --run-dir runs/gen --out gen_weights     # the EMA weights alone, to carry elsewhere
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Literal

import tyro

from gfrl_jax.config import PRESETS, TASK_CHOICES, TrainConfig, merge_overrides, preset
from gfrl_jax.flow import DEFAULT_FLOW_SCALE
from gfrl_jax.generator.model import GeneratorConfig
from gfrl_jax.generator.text import DEFAULT_WORD_DROPOUT

COMMANDS = ("build-demos", "train", "eval", "render", "train-generator", "eval-generator", "export-generator")


@dataclasses.dataclass(frozen=True)
class BuildDemosArgs:
    """Roll the scripted expert out on device and write a demonstration flow dataset (.npz)."""

    task: str = "pick_place"
    """Task name, one of envs.TASKS."""
    num_demos: int = 2048
    """Random resets to roll out (only successful demos are kept)."""
    out: str = ""
    """Output path; empty: data/<task>_<embodiment>.npz."""
    seed: int = 0
    heldout_fraction: float = 0.25
    """Fraction of demos held out for evaluation."""
    embodiment: str = "arm"
    """Demonstrating body: arm, or floating (the gripper with no arm; its flows condition the arm's RL)."""
    batch: int = 256
    """Demos rolled out per compiled batch."""
    env_overrides: tuple[str, ...] = ()
    """Task config overrides, ``field=value`` (JSON values), as `gfrl train --env-overrides` (e.g. ``subgoal=grasp``);
    recorded in the dataset, and a run with other overrides refuses it."""


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """Evaluate a trained run on held-out demos."""

    run_dir: str
    """Run folder written by `gfrl train`."""
    episodes: int = 512
    """Parallel evaluation episodes per member."""
    seed: int = 123
    paraphrase: bool = False
    """A language-conditioned run (`--prior generator`): generate its priors from the task's held-out paraphrases
    instead of the instructions it was trained with (eval_paraphrase.json)."""


@dataclasses.dataclass(frozen=True)
class RenderArgs:
    """Write a video of an evaluation rollout from the task camera, with observed and prior flows drawn.

    On a machine without OpenGL (the GPU machine): `--rollout-out X.npz` writes the rollout only; then, where
    MuJoCo can render, `gfrl render --rollout X.npz` makes the video from it."""

    run_dir: str = ""
    """Run folder written by `gfrl train` (not with --rollout)."""
    out: str = ""
    """Video path (.mp4 or .gif); empty: <run_dir>/rollout_member<M>.mp4."""
    member: int = 0
    """Which member (seed / swept value) of the run."""
    seed: int = 0
    """Picks the held-out demo."""
    expert: bool = False
    """Render the scripted expert instead of the learned policy."""
    rollout_out: str = ""
    """Write the rollout (scene poses, keypoints, prior flow; .npz) here instead of rendering a video."""
    rollout: str = ""
    """Render this saved rollout (.npz from --rollout-out) instead of rolling out a run."""
    tries: int = 1
    """Roll out this many held-out episodes side by side and keep the first that succeeds (the first if none does;
    the share that succeeded is printed): a video of what a policy that succeeds in some episodes does."""


@dataclasses.dataclass(frozen=True)
class TrainGeneratorArgs:
    """Train the flow generator (rectified flow over keypoint trajectories) on demo flow datasets."""

    demos: tuple[str, ...]
    """Demo datasets written by `gfrl build-demos` (any tasks and embodiments, same episode length)."""
    run_dir: str = "runs/generator"
    steps: int = 20000
    batch: int = 128
    lr: float = 3e-4
    seed: int = 0
    resume: bool = False
    """Continue the run in run_dir from its last checkpoint."""
    log_every: int = 100
    ckpt_every: int = 1000
    max_wall_s: float = 0.0
    """Stop (checkpointed) once this many seconds have passed, compilation included; --resume later continues
    to --steps exactly as an unbroken run. 0: no limit."""
    word_dropout: float = DEFAULT_WORD_DROPOUT
    """Chance of hiding each instruction word from the text encoder in training (paraphrase augmentation)."""
    task_balance: float = 0.0
    """How a batch spreads over the demos' tasks: a task is drawn with probability ∝ n^(1 − task_balance) (n: its
    examples), then one of its examples. 0: examples uniformly; 1: tasks uniformly."""
    text_dropout: float = 0.0
    """Chance of hiding an example's whole instruction in training (a blank text; condition dropout)."""
    generator: GeneratorConfig = dataclasses.field(default_factory=GeneratorConfig)


@dataclasses.dataclass(frozen=True)
class ExportGeneratorArgs:
    """Write a trained generator's EMA weights alone (`gfrl_jax.generator.export`): a folder that `--generator-dir`
    and `gfrl eval-generator` read as the run itself, without the checkpoints' optimiser state and raw parameters."""

    run_dir: str
    """Run folder written by `gfrl train-generator`."""
    out: str
    """Folder to write (config.json, weights.npz, and the run's summary and evaluations)."""
    half: bool = False
    """Store the weights as float16 (half the size; read back as float32)."""


@dataclasses.dataclass(frozen=True)
class EvalGeneratorArgs:
    """Score a trained generator on held-out initial states: ADE / FDE (px at 480 × 480) and δ-flow errors, as
    means (``eval_<tag>.json``) and per example (``eval_<tag>_examples.csv``)."""

    run_dir: str
    """Run folder written by `gfrl train-generator` (or its `gfrl export-generator` folder)."""
    demos: tuple[str, ...]
    """Demo datasets to evaluate on (their held-out split)."""
    paraphrase: bool = False
    """Condition on the held-out paraphrases of each task's instruction (never trained on)."""
    split: str = "heldout"
    png: str = ""
    """Figure of generated vs true tracks; empty: <out_dir>/flows_<tag>.png (flows_<tag>_worst.png with --scenes
    worst), the tag as the JSON's (see :func:`eval_tag`)."""
    out_dir: str = ""
    """Folder of the evaluation's files; empty: the run folder (where a later evaluation with the same tag, say on
    other demos, replaces them: give a folder of its own to keep a run folder's recorded figures)."""
    seed: int = 0
    flow_scale: float = DEFAULT_FLOW_SCALE
    """C of eq. 4 (px²) for the r_delta metrics: the envs' flow_scale."""
    sample_steps: int = 0
    """Euler steps of the sampler; 0: the trained model's own (its config's sample_steps)."""
    temperature: float = -1.0
    """Scale of the sampler's initial noise (0: a deterministic sample from the noise mean); < 0: the trained
    model's own (its config's sample_temperature)."""
    sample_average: int = 0
    """Average this many samples per example into one flow; 0: the trained model's own (sample_average)."""
    scenes: Literal["first", "worst"] = "first"
    """The figure's scenes: first (the first of each task, then the next ones) or worst (each task's highest
    ADE, then the next highest)."""
    instruction: str = ""
    """Condition every example on this text instead of its task's phrasings (e.g. another task's, or none: a
    space); empty: the task's own. Not with --paraphrase."""


def eval_tag(a: EvalGeneratorArgs) -> str:
    """The name of an evaluation's files, ``eval_<tag>.json``, ``eval_<tag>_examples.csv`` and ``flows_<tag>.png``
    in the run folder: the split, then each sampler option that differs from the model's own, so runs with other
    settings do not overwrite each other (``heldout``, ``heldout_paraphrase_average4``,
    ``train_temperature0.5_steps20``)."""
    tag = a.split + ("_paraphrase" if a.paraphrase else "")
    if a.temperature >= 0:
        tag += f"_temperature{a.temperature:g}"
    if a.sample_average:
        tag += f"_average{a.sample_average}"
    if a.sample_steps:
        tag += f"_steps{a.sample_steps}"
    if a.instruction:  # the text's words, joined, kept short enough for a file name
        tag += "_text-" + ("-".join("".join(c for c in w if c.isalnum()) for w in a.instruction.split())[:48]
                           or "none")
    return tag


def eval_paths(a: EvalGeneratorArgs) -> tuple[str, str, str]:
    """``(json, examples_csv, png)`` paths of an evaluation: ``eval_<tag>.json``, ``eval_<tag>_examples.csv`` and
    ``flows_<tag>[_worst].png`` (or ``--png``) in ``--out-dir``, else the run folder."""
    tag, folder = eval_tag(a), a.out_dir or a.run_dir
    png = a.png or os.path.join(folder, f"flows_{tag}{'_worst' if a.scenes == 'worst' else ''}.png")
    return os.path.join(folder, f"eval_{tag}.json"), os.path.join(folder, f"eval_{tag}_examples.csv"), png


def _split_preset(argv: list[str]) -> tuple[str, list[str]]:
    name, rest, i = "default", [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--preset":
            if i + 1 >= len(argv):
                raise SystemExit(f"--preset needs a value: one of {', '.join(PRESETS)}")
            name, i = argv[i + 1], i + 2
            continue
        if a.startswith("--preset="):
            name = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    return name, rest


def _task_arg(argv: list[str]) -> str | None:
    """The value of `--task X` / `--task=X` in `argv` (the last one given, as tyro takes it), None without one."""
    task = None
    for i, a in enumerate(argv):
        if a == "--task" and i + 1 < len(argv):
            task = argv[i + 1]
        elif a.startswith("--task="):
            task = a.split("=", 1)[1]
    return task


def train_config(argv: list[str]) -> TrainConfig:
    """`gfrl train`'s config from its arguments: the preset (`--preset`, default "default") for the task, with the
    task's measured reward choices (:data:`gfrl_jax.config.TASK_CHOICES`) over it, then every flag given. With
    `--resume` and a `--run-dir` holding a run, the run's saved config (its `config.json`) is the base instead of
    the preset, so `gfrl train --run-dir X --resume` continues X as it was started; flags given go over it, and
    `gfrl_jax.run.train` refuses any that would change how it learns (`RESUME_MAY_CHANGE`)."""
    name, rest = _split_preset(argv)
    task = _task_arg(rest)
    # the task's preset from the start, so that `gfrl train --task T --help` shows the defaults T's run will use
    base = preset(name, task) if task in TASK_CHOICES else preset(name)
    cfg = tyro.cli(type(base), default=base, args=rest, prog="gfrl train")
    if cfg.resume and cfg.run_dir and os.path.exists(os.path.join(cfg.run_dir, "config.json")):
        from gfrl_jax.evaluate import load_config

        saved, _ = load_config(cfg.run_dir)
        saved = dataclasses.replace(saved, resume=True, run_dir=cfg.run_dir)
        print(f"[gfrl] resuming {cfg.run_dir} with the config it was started with (its config.json)"
              + ("; --preset is not applied" if name != "default" else ""))
        return tyro.cli(type(base), default=saved, args=rest, prog="gfrl train")
    if TASK_CHOICES.get(cfg.task):  # a flag given still wins (tyro parsed it over the task's preset)
        if cfg.env_overrides != base.env_overrides:  # --env-overrides given: the task's other items stay
            cfg = dataclasses.replace(cfg, env_overrides=merge_overrides(base.env_overrides, cfg.env_overrides))
        shown = [f"{k}={' '.join(v) if k == 'env_overrides' else f'{v:g}'}"
                 for k, v in ((k, getattr(cfg, k)) for k in TASK_CHOICES[cfg.task])]
        print(f"[gfrl] {cfg.task}: its choices (gfrl_jax.config.TASK_CHOICES) over preset {name!r}: "
              + ", ".join(shown) + " (a flag given wins)")
    return cfg


def _print_table(rows: list[dict], keys: list[str]) -> None:
    widths = [max(len(k), *(len(f"{r.get(k, '')}") for r in rows)) for k in keys]
    print("  ".join(k.ljust(w) for k, w in zip(keys, widths, strict=True)))
    for r in rows:
        print("  ".join(f"{r.get(k, '')}".ljust(w) for k, w in zip(keys, widths, strict=True)))


def _check_paths(paths: tuple[str, ...]) -> None:
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        raise FileNotFoundError(f"no demo dataset at {', '.join(missing)}; write one with "
                                "`gfrl build-demos --task TASK [--embodiment floating]`")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        print(f"commands: {', '.join(COMMANDS)}   (gfrl COMMAND --help for its options)")
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        print(f"gfrl: unknown command {cmd!r}; valid commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    try:
        from gfrl_jax._xla import enable_compile_cache

        enable_compile_cache()  # $GFRL_JAX_CACHE, default ~/.cache/gfrl_jax/xla; "off" disables
        if cmd == "build-demos":
            a = tyro.cli(BuildDemosArgs, args=rest, prog="gfrl build-demos")
            from gfrl_jax.demos import build_demos, load_demos
            from gfrl_jax.run import parse_overrides

            path = build_demos(a.task, a.num_demos, a.out, a.seed, a.batch, a.heldout_fraction, a.embodiment,
                               env_overrides=parse_overrides(a.env_overrides))
            data, meta = load_demos(path)
            print(f"wrote {path}: {len(data['init'])} demos ({int((data['split'] == 1).sum())} held out), "
                  f"expert success {meta['expert_success_rate']:.3f}")
        elif cmd == "train":
            cfg = train_config(rest)
            from gfrl_jax.run import train

            s = train(cfg)
            sub = s.get("eval_subgoal_any") or [float("nan")] * len(s["eval_success"])
            rows = [{**m, "eval/success": f"{x:.3f}", "eval/subgoal_any": f"{g:.3f}"}
                    for m, x, g in zip(s["members"], s["eval_success"], sub, strict=False)]
            _print_table(rows, ["member", "seed", "sweep", "value", "eval/success", "eval/subgoal_any"])
            print(json.dumps({k: s[k] for k in ("compile_s", "train_env_steps_per_s", "time_to", "wall_s",
                                                 "run_dir")}, default=str))
            mean = sum(s["eval_success"]) / max(len(s["eval_success"]), 1)
            print(f"success rate (held-out, {s['eval_episodes']} episodes per member): {mean:.3f}")
        elif cmd == "eval":
            a = tyro.cli(EvalArgs, args=rest, prog="gfrl eval")
            from gfrl_jax.evaluate import evaluate_run

            out = evaluate_run(a.run_dir, a.episodes, a.seed, a.paraphrase)
            rows = [{k: (f"{v:.3f}" if isinstance(v, float) else v) for k, v in m.items()} for m in out["members"]]
            _print_table(rows, ["member", "seed", "value", "eval/success", "eval/success_any", "eval/subgoal_any",
                                "eval/return"])
        elif cmd == "train-generator":
            a = tyro.cli(TrainGeneratorArgs, args=rest, prog="gfrl train-generator")
            from gfrl_jax.generator.data import build_dataset
            from gfrl_jax.generator.train import train_generator

            _check_paths(a.demos)
            data = build_dataset(list(a.demos), a.generator.image_size, object_crop=a.generator.object_crop)
            s = train_generator(a.generator, data, a.run_dir, a.steps, a.batch, a.lr, a.resume, seed=a.seed,
                                log_every=a.log_every, ckpt_every=a.ckpt_every, max_wall_s=a.max_wall_s,
                                word_dropout=a.word_dropout, task_balance=a.task_balance,
                                text_dropout=a.text_dropout)
            s.pop("state")
            print(json.dumps(s, default=str))
        elif cmd == "eval-generator":
            a = tyro.cli(EvalGeneratorArgs, args=rest, prog="gfrl eval-generator")
            from gfrl_jax.generator.data import build_dataset
            from gfrl_jax.generator.train import evaluate_generator, load_generator

            _check_paths(a.demos)
            params, gcfg = load_generator(a.run_dir, sample_average=a.sample_average,
                                          sample_temperature=a.temperature if a.temperature >= 0 else None)
            data = build_dataset(list(a.demos), gcfg.image_size, object_crop=gcfg.object_crop)
            out_json, examples, png = eval_paths(a)
            if a.out_dir:
                os.makedirs(a.out_dir, exist_ok=True)
            res = evaluate_generator(params, gcfg, data, a.split, a.paraphrase, png, seed=a.seed,
                                     steps=a.sample_steps or None, flow_scale=a.flow_scale, examples_csv=examples,
                                     scenes=a.scenes, instruction=a.instruction or None)
            with open(out_json, "w") as f:
                json.dump(res, f, indent=2)
            rows = [{"metric": k, "value": f"{v:.3f}" if isinstance(v, float) else v} for k, v in res.items()]
            _print_table(rows, ["metric", "value"])
            print(f"results: {out_json}; per example: {examples}; figure: {png}")
        elif cmd == "export-generator":
            a = tyro.cli(ExportGeneratorArgs, args=rest, prog="gfrl export-generator")
            from gfrl_jax.generator.export import export_generator

            path = export_generator(a.run_dir, a.out, half=a.half)
            print(f"wrote {path} ({os.path.getsize(path) / 2**20:.1f} MiB); use it as --generator-dir {a.out}")
        else:
            a = tyro.cli(RenderArgs, args=rest, prog="gfrl render")
            from gfrl_jax.render import render_run, render_saved

            if bool(a.run_dir) == bool(a.rollout):
                raise ValueError("pass exactly one of --run-dir (roll out a trained run) and --rollout (render a "
                                 "rollout file written by --rollout-out)")
            if a.rollout:
                render_saved(a.rollout, a.out)
            else:
                render_run(a.run_dir, a.out, a.member, a.seed, a.expert, a.rollout_out, a.tries)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"gfrl {cmd}: error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        from gfrl_jax.run import OutOfDeviceMemory

        if not isinstance(e, OutOfDeviceMemory):
            raise
        print(f"gfrl {cmd}: error: {e} (XLA: {str(e.__cause__).splitlines()[0][:300]})", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
