"""Compare `gfrl train` runs: one learning-curve PNG (mean over members, shaded ± one standard deviation) and a
Markdown table, one column per run, of a metric against env steps.

    python experiments/compare_runs.py results/h100_2026-12-14_pick_place_genflowrl \\
        results/h100_2026-12-14_pick_place_psr --labels GenFlowRL PSR --out pick_place.png
    python experiments/compare_runs.py RUN_A RUN_B --metric subgoal --scale 100     # a training-step signal

Runs are matched on env steps per member (the chunk's `env_steps`); a cell is `mean ± std` over the run's members
(seeds), in the metric's units × `--scale`. `--columns` prints, per run, each named column of metrics.csv averaged
over all chunks and members (e.g. `subgoal`: the fraction of training steps at which eq. 5's subgoal held;
`eval/subgoal_any`: the share of evaluation episodes in which it held at some step). A column a run did not log
prints nan.

A `--together` run (its members the baselines, `experiments/demo_conditioned.py`) gives one curve per baseline
with `--split`, each labelled by its baseline (PSR, RND, …), so that runs made apart go into one PNG:

    python experiments/compare_runs.py results/RUN_GENFLOWRL results/RUN_PSR+RND --split \
        --labels GenFlowRL "" --out baselines.png
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import tyro
from run_table import baseline_label, read_rows  # experiments/run_table.py (this script's folder is on sys.path)

from gfrl_jax.run import plot_curves


@dataclasses.dataclass(frozen=True)
class Args:
    run_dirs: tyro.conf.Positional[tuple[str, ...]]
    """`gfrl train` run folders (each holding metrics.csv)."""
    labels: tuple[str, ...] = ()
    """One label per run (default, or an empty one: the folder's name)."""
    metric: str = "eval/success"
    """Column of metrics.csv to compare."""
    scale: float = 100.0
    """Multiply values by this (100: fractions as %)."""
    columns: tuple[str, ...] = ("subgoal", "eval/subgoal_any", "train/success")
    """Columns to average over every chunk and member of each run ('' entries skipped)."""
    out: str = ""
    """PNG path of the curves ('' : none)."""
    title: str = ""
    split: bool = False
    """Split each run whose members were swept (a `--together` run's baselines) into one curve per swept value,
    labelled by its baseline (`run_table.baseline_label`); a run without sweep values keeps its label."""


def split_rows(label: str, rows: list[dict[str, str]]) -> dict[str, list[dict[str, str]]]:
    """``{curve label: rows}``: one entry per distinct ``sweep_value`` of ``rows`` (labelled by its baseline, or the
    value itself when it names no baseline), or ``{label: rows}`` when no row has one."""
    values = list(dict.fromkeys(r.get("sweep_value", "") for r in rows))
    if values == [""]:
        return {label: rows}
    return {baseline_label(v) if v else label: [r for r in rows if r.get("sweep_value", "") == v] for v in values}


def curve(rows: list[dict[str, str]], metric: str) -> dict[int, np.ndarray]:
    """``{env_steps: values over members}`` of the chunks where ``metric`` was logged."""
    out: dict[int, list[float]] = {}
    for r in rows:
        v = r.get(metric, "")
        if v in ("", "nan"):
            continue
        out.setdefault(int(float(r["env_steps"])), []).append(float(v))
    return {k: np.asarray(v) for k, v in sorted(out.items())}


def column_mean(rows: list[dict[str, str]], column: str) -> float:
    vals = [float(r[column]) for r in rows if r.get(column, "") not in ("", "nan")]
    return float(np.mean(vals)) if vals else math.nan


def main(a: Args) -> str:
    if not a.run_dirs:
        raise SystemExit("pass at least one run folder")
    if a.labels and len(a.labels) != len(a.run_dirs):
        raise SystemExit(f"--labels: {len(a.labels)} labels for {len(a.run_dirs)} runs")
    labels = tuple((a.labels[i] if a.labels else "") or os.path.basename(os.path.normpath(d))
                   for i, d in enumerate(a.run_dirs))  # an empty label: the folder's name
    rows: dict[str, list[dict[str, str]]] = {}
    for lab, d in zip(labels, a.run_dirs, strict=True):
        parts = split_rows(lab, read_rows(d, a.metric)) if a.split else {lab: read_rows(d, a.metric)}
        if clash := set(parts) & set(rows):
            raise SystemExit(f"two curves named {sorted(clash)}: give distinct --labels")
        rows.update(parts)
    labels = tuple(rows)
    curves = {lab: curve(r, a.metric) for lab, r in rows.items()}
    steps = sorted({s for c in curves.values() for s in c})
    lines = ["| env steps / seed | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for s in steps:
        cells = []
        for lab in labels:
            v = curves[lab].get(s)
            cells.append("-" if v is None else f"{v.mean() * a.scale:.1f} ± {v.std() * a.scale:.1f}")
        lines.append(f"| {s / 1e6:.2f}M | " + " | ".join(cells) + " |")
    for col in (c for c in a.columns if c):
        lines.append(f"mean {col} over all chunks and members: "
                     + ", ".join(f"{lab}: {column_mean(r, col):.3g}" for lab, r in rows.items()))
    out = "\n".join(lines)
    print(out)
    if a.out:
        rate = a.metric.endswith(("success", "success_any", "subgoal_any"))  # a fraction: the axis 0–1 × scale
        plot_curves(curves, a.out, ylabel=f"{a.metric} × {a.scale:g}" if a.scale != 1 else a.metric, xscale=1e-6,
                    xlabel="env steps per seed (M)", yscale=a.scale, title=a.title,
                    ylim=(-0.02 * a.scale, 1.02 * a.scale) if rate else None)
        print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
