"""How far the δ-flow of a demo's first n keypoints is from the δ-flow of all its keypoints (eqs. 1–2), and what
eq. 4 pays a perfect replay when the two are compared: the error `gfrl_jax.demos.load_bank` without
``num_keypoints`` made before 2026-12-23 (session 41) for an env tracking n < 128 points (the `quick` preset's 32).

    python experiments/keypoint_subset.py data/*.npz --num-keypoints 32 64 --out subset.json

Per dataset and n, over its first ``--demos`` demos and every frame: the mean and largest distance between the two
translations (px), the mean rotation difference (px²), and eq. 4's R_δ = 1 − clip(err² / C, 0, 1) of the
difference at each C (λ = 1), averaged over frames: 1 means the pairing cost nothing.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    datasets: tyro.conf.Positional[tuple[str, ...]]
    """Demo datasets (`gfrl build-demos`)."""
    num_keypoints: tuple[int, ...] = (32, 64)
    """The subsets' sizes n (the env's `num_keypoints`)."""
    scales: tuple[float, ...] = (2500.0, 10000.0)
    """Eq. 4's C (px²)."""
    demos: int = 64
    """Demos read from each dataset (the first ones)."""
    out: str = ""
    """Optional JSON path."""


def compare(flow: np.ndarray, n: int, scales: tuple[float, ...]) -> dict:
    """The first ``n`` points' δ-flow against all points' for flows ``[D, T, N, 3]``."""
    from gfrl_jax import flow as gflow
    from gfrl_jax.demos import prior_from_flow

    full, sub = prior_from_flow(flow), prior_from_flow(flow[:, :, :n])
    dtr = np.linalg.norm(np.asarray(full.translation - sub.translation), axis=-1)
    drot = np.abs(np.asarray(full.rotation - sub.rotation))
    err2 = dtr ** 2 + drot ** 2
    return {"n": n, "translation_px_mean": float(dtr.mean()), "translation_px_max": float(dtr.max()),
            "rotation_px2_mean": float(drot.mean()),
            "r_delta": {f"{c:g}": float(np.asarray(gflow.reward_from_error2(err2, c)).mean()) for c in scales}}


def main(a: Args) -> list[dict]:
    from gfrl_jax.demos import load_demos

    if not a.datasets:
        raise ValueError("give at least one demo dataset (`gfrl build-demos --out X.npz`)")
    rows = []
    for path in a.datasets:
        data, meta = load_demos(path)
        flow = data["flow"][: a.demos].astype(np.float32)
        for n in a.num_keypoints:
            if not 1 <= n <= flow.shape[2]:
                raise ValueError(f"--num-keypoints must be in [1, {flow.shape[2]}] for {path}, got {n}")
            rows.append({"dataset": path, "task": meta["task"], "demos": int(flow.shape[0]),
                         **compare(flow, n, a.scales)})
    head = ["dataset", "n", "translation difference, mean / max (px)", "rotation difference, mean (px²)",
            *[f"R_δ at C = {c:g}" for c in a.scales]]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print(f"| {r['dataset']} | {r['n']} | {r['translation_px_mean']:.2f} / {r['translation_px_max']:.1f} | "
              f"{r['rotation_px2_mean']:.1f} | " + " | ".join(f"{v:.3f}" for v in r["r_delta"].values()) + " |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
