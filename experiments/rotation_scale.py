"""What an in-plane turn of the object is worth in eq. 4, against a shift of its centroid.

Eq. 2's rotation channel is unnormalised (SPEC.md §2): δ_rot = mean_i (P_i^t − P̄^t) × (P_i^1 − P̄^1), in px², about
r² sin θ for a turn by θ of points at mean squared radius r² about their centroid. Eq. 4 adds its squared error to
the translation channel's (px²), so how many pixels of centroid shift one degree of turn costs depends on how big
the object looks. This script takes the first frame's visible keypoints of every demo in a `gfrl build-demos`
dataset, turns them rigidly about their centroid by each angle in `--degrees` (in the image plane) and reports
|δ_rot| from `gfrl_jax.delta_flow` itself, i.e. the translation error in px that costs eq. 4 as much:

    python experiments/rotation_scale.py --demos data/pick_place_arm.npz --degrees 1 5 10 20
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax.numpy as jnp
import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    demos: str = "data/pick_place_arm.npz"
    """A `gfrl build-demos` dataset (its `flow` array: [D, T + 1, N, 3] = (u, v, visible) px at 480 × 480)."""
    degrees: tuple[float, ...] = (1.0, 5.0, 10.0, 20.0)
    """In-plane turns of the object to score."""
    out: str = ""
    """Write the numbers as JSON here."""


def turned_rotation(uv: np.ndarray, visible: np.ndarray, degrees: float) -> np.ndarray:
    """``|δ_rot|`` (px², eq. 2 via `gfrl_jax.delta_flow`) of each demo's first-frame points ``uv [D, N, 2]``
    (mask ``visible [D, N]``) turned rigidly by ``degrees`` about their visible centroid. Returns ``[D]``."""
    from gfrl_jax import flow as gflow

    w = visible.astype(np.float64)
    c = (uv * w[..., None]).sum(1) / np.maximum(w.sum(1), 1.0)[:, None]  # [D, 2]
    th = np.radians(degrees)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    turned = (uv - c[:, None]) @ rot.T + c[:, None]
    frames = jnp.asarray(np.stack([uv, turned], axis=1), jnp.float32)  # [D, 2, N, 2]
    vis = jnp.asarray(np.stack([visible, visible], axis=1))
    return np.abs(np.asarray(gflow.delta_flow(frames, vis).rotation[:, 1], np.float64))


def main(a: Args) -> list[dict]:
    if not a.degrees or any(not 0 < d <= 90 for d in a.degrees):
        raise ValueError(f"--degrees must be in (0, 90], got {a.degrees}")
    with np.load(a.demos, allow_pickle=True) as z:
        first = np.asarray(z["flow"][:, 0])  # [D, N, 3]
    uv, visible = first[..., :2].astype(np.float64), first[..., 2] > 0.5
    keep = visible.sum(1) >= 3
    uv, visible = uv[keep], visible[keep]
    w = visible.astype(np.float64)
    c = (uv * w[..., None]).sum(1) / w.sum(1)[:, None]
    r2 = (np.sum((uv - c[:, None]) ** 2, -1) * w).sum(1) / w.sum(1)  # [D] mean squared radius, px²
    rows = []
    for d in a.degrees:
        rot = turned_rotation(uv, visible, d)
        rows.append({"degrees": float(d), "rotation_px2_mean": float(rot.mean()),
                     "rotation_px2_p10": float(np.percentile(rot, 10)),
                     "rotation_px2_p90": float(np.percentile(rot, 90))})
    print(f"{a.demos}: {len(uv)} demos, visible keypoints in the first frame {visible.sum(1).mean():.0f} on average,"
          f" radius √(mean r²) {np.sqrt(r2.mean()):.1f} px")
    # |δ_rot| in px² costs eq. 4 as much as a centroid shift of the same number of px
    print("| in-plane turn (°) | |δ_rot| (px²) = equal-cost centroid shift (px), mean | 10th–90th percentile | "
          "mean r² sin θ |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['degrees']:g} | {r['rotation_px2_mean']:.1f} | {r['rotation_px2_p10']:.1f}–"
              f"{r['rotation_px2_p90']:.1f} | {r2.mean() * np.sin(np.radians(r['degrees'])):.1f} |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"demos": a.demos, "num_demos": int(len(uv)), "mean_r2_px2": float(r2.mean()),
                       "date": time.strftime("%Y-%m-%d"), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
