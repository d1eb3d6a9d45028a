"""How a generator's per-scene errors split into modes, and whether a scene's failure is its own or the noise's.

Reads the per-example tables of ``gfrl eval-generator`` (``eval_<tag>_examples.csv``) for the same scenes scored
with different sampler seeds (``--seed``), or at other settings, and prints, per table, the mean ADE, the share of
scenes above ``--threshold`` px (the "failed" mode, e.g. Folding's fold along the wrong diagonal) and the mean ADE
of the rest; then, over the tables given as ``--seeds``, how many scenes fail in k of them (a failure in every seed
is the scene's, one in a single seed the sample's), each table's share per conditioning instruction (its
``instruction`` column), and how the failure rate over those seeds goes with each ``init_j`` column (the scene's
initial state: Pearson correlation with the value and its absolute value, and the rate per ``--bins`` quantile bin
of it).

    d=results/cpu_2026-12-24_folding_generator_errors
    python experiments/example_modes.py --seeds $d/eval_heldout_examples.csv $d/eval_heldout_seed{1,2,3}_examples.csv \
        --others $d/eval_heldout_temperature0_examples.csv --task folding --init-names x y yaw layout --json modes.json
"""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np


def load(path: str, task: str | None) -> dict[str, np.ndarray]:
    """The table's ``row``, ``ade_px`` (NaN where empty), ``init_j`` and ``instruction`` (when present) columns, for
    ``task``'s rows (all: None)."""
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if task is None or r["task"] == task]
    if not rows:
        raise SystemExit(f"{path}: no rows" + (f" of task {task!r}" if task else ""))
    out = {"row": np.array([int(r["row"]) for r in rows])}
    if "instruction" in rows[0]:
        out["instruction"] = np.array([r["instruction"] for r in rows])
    for k in rows[0]:
        if k == "ade_px" or k.startswith("init_"):
            out[k] = np.array([float(r[k]) if r[k] else np.nan for r in rows])
    return out


def summary(t: dict[str, np.ndarray], threshold: float) -> dict[str, float]:
    ade = t["ade_px"]
    ok = np.isfinite(ade)
    fail = ade[ok] > threshold
    return {"scenes": int(ok.sum()), "ade_px": float(np.mean(ade[ok])), "failed_share": float(np.mean(fail)),
            "ade_px_rest": float(np.mean(ade[ok][~fail])) if (~fail).any() else float("nan"),
            "ade_px_failed": float(np.mean(ade[ok][fail])) if fail.any() else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", nargs="+", required=True, help="per-example CSVs of the same scenes, other seeds")
    ap.add_argument("--others", nargs="*", default=[], help="more CSVs of the same scenes, summarised only")
    ap.add_argument("--task", default=None, help="only this task's rows (default: all)")
    ap.add_argument("--threshold", type=float, default=40.0, help="ADE (px) above which a scene counts as failed")
    ap.add_argument("--bins", type=int, default=4, help="quantile bins of each init column")
    ap.add_argument("--init-names", nargs="*", default=[], help="names of init_0, init_1, ... in the printout")
    ap.add_argument("--json", default=None, help="also write the figures here")
    a = ap.parse_args()
    if a.threshold <= 0 or a.bins < 1:
        raise SystemExit("--threshold must be > 0 and --bins >= 1")
    tables = {p: load(p, a.task) for p in a.seeds + a.others}
    first = tables[a.seeds[0]]
    for p, t in tables.items():
        if not np.array_equal(t["row"], first["row"]):
            raise SystemExit(f"{p} holds other scenes than {a.seeds[0]}: give tables of the same evaluation set")
    result: dict = {"threshold_px": a.threshold, "tables": {p: summary(t, a.threshold) for p, t in tables.items()}}
    for p, t in tables.items():  # per instruction, where the table names them (eval-generator since 2026-12-24)
        if "instruction" in t:
            result["tables"][p]["per_instruction"] = {
                text: summary({"ade_px": t["ade_px"][t["instruction"] == text]}, a.threshold)
                for text in sorted(set(t["instruction"]))}
    print(f"{'table':<70} {'scenes':>6} {'ADE':>7} {'failed':>7} {'ADE rest':>9} {'ADE failed':>10}")
    for p, s in result["tables"].items():
        print(f"{p[-70:]:<70} {s['scenes']:>6} {s['ade_px']:>7.2f} {s['failed_share']:>7.3f} "
              f"{s['ade_px_rest']:>9.2f} {s['ade_px_failed']:>10.2f}")
    for p, s in result["tables"].items():
        for text, q in s.get("per_instruction", {}).items():
            print(f"  {p[-40:]:<40} {text[:60]!r:<62} {q['scenes']:>4} {q['ade_px']:>7.2f} "
                  f"{q['failed_share']:>7.3f}")
    fails = np.stack([tables[p]["ade_px"] > a.threshold for p in a.seeds])  # NaN compares False
    count = fails.sum(0)
    k_of = {int(k): int(np.sum(count == k)) for k in range(len(a.seeds) + 1)}
    result["failed_in_k_seeds"] = k_of
    print(f"\nscenes failed in k of the {len(a.seeds)} seeds: " + ", ".join(f"k={k}: {n}" for k, n in k_of.items()))
    rate = count / len(a.seeds)
    result["init"] = {}
    for j in range(sum(k.startswith("init_") for k in first)):
        v = first[f"init_{j}"]
        ok = np.isfinite(v)
        if ok.sum() < 2 or np.std(v[ok]) == 0 or np.std(rate[ok]) == 0:
            continue
        name = a.init_names[j] if j < len(a.init_names) else f"init_{j}"
        values = np.unique(v[ok])
        if len(values) <= a.bins:  # a discrete column (a layout): one bin per value
            per_bin = [(float(u), float(u), int(np.sum(v[ok] == u)), float(np.mean(rate[ok][v[ok] == u])))
                       for u in values]
        else:
            edges = np.unique(np.quantile(v[ok], np.linspace(0, 1, a.bins + 1)))
            which = np.clip(np.searchsorted(edges, v[ok], side="right") - 1, 0, len(edges) - 2)
            per_bin = [(float(edges[b]), float(edges[b + 1]), int(np.sum(which == b)),
                        float(np.mean(rate[ok][which == b]))) for b in range(len(edges) - 1) if np.any(which == b)]
        entry = {"corr": float(np.corrcoef(rate[ok], v[ok])[0, 1]),
                 "corr_abs": float(np.corrcoef(rate[ok], np.abs(v[ok]))[0, 1]) if np.std(np.abs(v[ok])) else None,
                 "bins": per_bin}
        result["init"][name] = entry
        bins = "; ".join(f"[{lo:+.3g}, {hi:+.3g}] n={n}: {r:.2f}" for lo, hi, n, r in per_bin)
        ca = "-" if entry["corr_abs"] is None else f"{entry['corr_abs']:+.2f}"
        print(f"failure rate vs {name}: corr {entry['corr']:+.2f}, vs |{name}| {ca}; {bins}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
