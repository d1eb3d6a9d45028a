"""Print a training run's held-out evaluation curve as a table: one row per evaluated chunk, one column per member.

    python experiments/run_table.py runs/pick_place-2026...            # eval/success, in %
    python experiments/run_table.py RUN_DIR --metric eval/subgoal --scale 1

Reads `metrics.csv` of a `gfrl train` run folder (written after every chunk, so it works on a run still going).
A member is one (sweep value, seed) pair; its column is headed `value/seed` when the run swept a hyperparameter,
and `Baseline/seed` (e.g. `GenFlowRL/0`) for a `demo_conditioned.py --together` run, whose members are baselines.
The last line gives, per member, the first wall-clock time (s, compilation included) its metric reached
`--target` (or `-` if it never did).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os

import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    run_dir: tyro.conf.Positional[str]
    """A `gfrl train` run folder (holding metrics.csv)."""
    metric: str = "eval/success"
    """Column of metrics.csv to tabulate."""
    scale: float = 100.0
    """Multiply values by this (100: fractions as %)."""
    target: float = 0.95
    """Report the first wall-clock time each member's (unscaled) metric reached this."""


def read_rows(run_dir: str, metric: str = "") -> list[dict[str, str]]:
    """The rows of a run folder's metrics.csv; exits with a message if it is missing or lacks ``metric``."""
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        raise SystemExit(f"no metrics.csv in {run_dir!r}: pass a `gfrl train` run folder")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if metric and rows and metric not in rows[0]:
        raise SystemExit(f"metric {metric!r} not in metrics.csv; columns: {', '.join(rows[0])}")
    return rows


def baseline_label(sweep_value: str) -> str:
    """A `--together` member's zipped sweep value (``beta=0.75;rnd_coef=0``) → its baseline's name (``GenFlowRL``,
    `gfrl_jax.config.BASELINES`); any other value unchanged."""
    from gfrl_jax.config import BASELINE_LABELS, BASELINES, parse_sweep

    try:
        kv = parse_sweep(sweep_value)
    except ValueError:  # a plain value ("0.25")
        return sweep_value
    if set(kv) != {"beta", "rnd_coef"}:  # other names swept: not a baseline alone
        return sweep_value
    key = (kv["beta"][0], kv["rnd_coef"][0])
    names = [n for n, v in BASELINES.items() if v == key]
    return BASELINE_LABELS[names[0]] if names else sweep_value


def load(run_dir: str, metric: str) -> tuple[list[str], list[tuple[int, int, float]], dict]:
    """Return (member labels, [(chunk, env_steps, wall_s)], {(chunk, member): value}) for evaluated chunks."""
    rows = read_rows(run_dir, metric)
    labels: dict[int, str] = {}
    values: dict[tuple[int, int], float] = {}
    chunks: dict[int, tuple[int, int, float]] = {}
    for r in rows:
        v = r.get(metric, "")
        if v in ("", "nan"):
            continue
        m, c = int(r["member"]), int(r["chunk"])
        sv = r.get("sweep_value", "")
        if m not in labels:
            labels[m] = f"{baseline_label(sv)}/{r['seed']}" if sv not in ("", None) else f"seed {r['seed']}"
        values[(c, m)] = float(v)
        chunks[c] = (c, int(float(r["env_steps"])), float(r["wall_s"]))
    return [labels[m] for m in sorted(labels)], [chunks[c] for c in sorted(chunks)], values


def main(a: Args) -> str:
    labels, chunks, values = load(a.run_dir, a.metric)
    members = range(len(labels))
    lines = [
        "| chunk | env steps / member | wall (s) | " + " | ".join(labels) + " |",
        "|---|---|---|" + "---|" * len(labels),
    ]
    first: dict[int, float] = {}
    for c, steps, wall in chunks:
        cells = []
        for m in members:
            v = values.get((c, m), math.nan)
            cells.append("-" if math.isnan(v) else f"{v * a.scale:.1f}")
            if v >= a.target and m not in first:
                first[m] = wall
        lines.append(f"| {c} | {steps / 1e6:.2f}M | {wall:.0f} | " + " | ".join(cells) + " |")
    lines.append(
        f"first wall (s) with {a.metric} >= {a.target}: "
        + ", ".join(f"{labels[m]}: {first[m]:.0f}" if m in first else f"{labels[m]}: -" for m in members)
    )
    out = "\n".join(lines)
    print(out)
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
