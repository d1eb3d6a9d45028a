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
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    run_dirs: tyro.conf.Positional[tuple[str, ...]]
    """`gfrl train` run folders (each holding metrics.csv)."""
    labels: tuple[str, ...] = ()
    """One label per run (default: the folder names)."""
    metric: str = "eval/success"
    """Column of metrics.csv to compare."""
    scale: float = 100.0
    """Multiply values by this (100: fractions as %)."""
    columns: tuple[str, ...] = ("subgoal", "eval/subgoal_any", "train/success")
    """Columns to average over every chunk and member of each run ('' entries skipped)."""
    out: str = ""
    """PNG path of the curves ('' : none)."""
    title: str = ""


def read_rows(run_dir: str) -> list[dict[str, str]]:
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        raise SystemExit(f"no metrics.csv in {run_dir!r}: pass `gfrl train` run folders")
    with open(path) as f:
        return list(csv.DictReader(f))


def curve(rows: list[dict[str, str]], metric: str) -> dict[int, np.ndarray]:
    """``{env_steps: values over members}`` of the chunks where ``metric`` was logged."""
    if rows and metric not in rows[0]:
        raise SystemExit(f"metric {metric!r} not in metrics.csv; columns: {', '.join(rows[0])}")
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


def plot(curves: dict[str, dict[int, np.ndarray]], metric: str, scale: float, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, c in curves.items():
        xs = np.array(sorted(c)) / 1e6
        mean = np.array([c[x].mean() for x in sorted(c)]) * scale
        std = np.array([c[x].std() for x in sorted(c)]) * scale
        ax.plot(xs, mean, label=label)
        ax.fill_between(xs, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("env steps per seed (M)")
    ax.set_ylabel(f"{metric} × {scale:g}" if scale != 1 else metric)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(a: Args) -> str:
    if not a.run_dirs:
        raise SystemExit("pass at least one run folder")
    if a.labels and len(a.labels) != len(a.run_dirs):
        raise SystemExit(f"--labels: {len(a.labels)} labels for {len(a.run_dirs)} runs")
    labels = a.labels or tuple(os.path.basename(os.path.normpath(d)) for d in a.run_dirs)
    rows = {lab: read_rows(d) for lab, d in zip(labels, a.run_dirs, strict=True)}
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
        plot(curves, a.metric, a.scale, a.out, a.title)
        print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
