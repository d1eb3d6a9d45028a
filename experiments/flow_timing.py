"""How much of a generator's keypoint error is timing: ADE after re-timing the generated flow.

``gfrl eval-generator`` scores a generated flow frame by frame against the expert's (ADE, px at 480 × 480). A flow
with the right path but the wrong tempo (the fold starting 10 frames late) scores as badly there as one with a
wrong path, though the δ-flow reward under ``time_alignment=subgoal|progress`` forgives the first. This samples the
generator on a dataset's held-out split and reports, per task, with the error of frame pairs over the points
visible in the true frame (as ADE):

- ``ade_px``: as eval-generator (generated frame t against true frame t);
- ``shift_ade_px``: the best single shift s in [-``--max-shift``, ``--max-shift``] frames (generated frame
  clip(t - s) against true frame t) and the mean best shift ``shift_frames`` (> 0: the generated flow is early);
- ``end_along_px`` / ``end_across_px``: the generated end centroid (of the points visible in the last true
  frame) against the true one, along the true centroid's travel ``end_travel_px`` (< 0: the flow stops short)
  and across it (absolute); ``end_spread_ratio``, the median over scenes of the generated end's RMS radius about
  its centroid over the true end's (< 1: the generated points bunch together); ``end_px`` / ``end_matched_px``,
  the end error point by point and after the best one-to-one matching of the end points (the shape without the
  correspondence);
- ``warp_ade_px``: the best monotone re-timing, any non-decreasing map t -> i(t) of true to generated frames
  (dynamic programming over the frame-pair costs; every shift is one), the floor any time alignment can reach
  with this path. So warp_ade_px <= shift_ade_px <= ade_px.

If ``warp_ade_px`` is far below ``ade_px``, the error is the tempo; if close, the path. Then, per task, the
error by frame (frame t against frame t, visible-weighted over the scenes; every ``--frame-every`` frames printed,
all of them in the JSON's ``error_by_frame_px``): where along the motion the error arises.

    python experiments/flow_timing.py \
        --generator-dir results/h200_2026-12-24_generator_6datasets_18000_steps/gen_export \
        --demos /tmp/fold/folding768.npz --max-examples 128 --json timing.json
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import numpy as np


def frame_costs(gen: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``gen [T + 1, N, 2]``, ``true [T + 1, N, 3]`` -> ``cost [T, T]``, the mean px error of generated frame i
    (rows) against true frame t (columns) over the points visible in true frame t, frames 1..T; and the visible
    counts ``[T]`` of the true frames (cost 0 where none is visible)."""
    g, t = gen[1:].astype(np.float64), true[1:].astype(np.float64)
    vis = t[..., 2] > 0.5  # [T, N]
    err = np.linalg.norm(g[:, None] - t[None, :, :, :2], axis=-1)  # [T_gen, T_true, N]
    count = vis.sum(axis=1)
    cost = (err * vis[None]).sum(-1) / np.maximum(count, 1)[None]
    return cost, count


def shift_ade(cost: np.ndarray, count: np.ndarray, max_shift: int) -> tuple[float, int]:
    """The lowest visible-weighted ADE over shifts s (generated frame clip(t - s) at true frame t), and its s."""
    n = len(count)
    best = (np.inf, 0)
    for s in range(-max_shift, max_shift + 1):
        i = np.clip(np.arange(n) - s, 0, n - 1)
        ade = float((cost[i, np.arange(n)] * count).sum() / max(count.sum(), 1))
        best = min(best, (ade, s), key=lambda b: (b[0], abs(b[1])))
    return best


def warp_ade(cost: np.ndarray, count: np.ndarray) -> float:
    """The lowest visible-weighted ADE over non-decreasing maps t -> i(t) (generated frame i at true frame t)."""
    w = cost * count[None]  # [T_gen, T_true]
    d = w[:, 0].copy()
    for t in range(1, w.shape[1]):
        d = np.minimum.accumulate(d) + w[:, t]
    return float(d.min() / max(count.sum(), 1))


def end_offset(gen: np.ndarray, true: np.ndarray) -> tuple[float, float, float, float] | None:
    """Where the generated flow ends against the true one: over the points visible in the last true frame, the
    true centroid's travel d from frame 0 (px), the generated end centroid's offset from the true end along d
    (< 0: short of it, > 0: past it) and across it (its absolute value), and the generated end's spread about its
    centroid over the true one's (RMS radius ratio; < 1: the points bunch together); None if no point is visible
    at the end."""
    vis = true[-1, :, 2] > 0.5
    if not vis.any():
        return None
    c0, c_true, c_gen = (np.mean(x[vis], axis=0) for x in (true[0, :, :2], true[-1, :, :2], gen[-1]))
    spread_true = np.sqrt(np.mean(np.sum((true[-1, vis, :2] - c_true) ** 2, axis=-1)))
    spread_gen = np.sqrt(np.mean(np.sum((gen[-1, vis] - c_gen) ** 2, axis=-1)))
    spread = float(spread_gen / spread_true) if spread_true > 1e-6 else float("nan")
    d = c_true - c0
    travel = float(np.linalg.norm(d))
    off = c_gen - c_true
    if travel < 1e-6:
        return 0.0, 0.0, float(np.linalg.norm(off)), spread
    u = d / travel
    return travel, float(off @ u), float(abs(off[0] * u[1] - off[1] * u[0])), spread


def end_matching(gen: np.ndarray, true: np.ndarray) -> tuple[float, float] | None:
    """The end error over the points visible in the last true frame, point by point (each generated point against
    its own true point, px) and after the best one-to-one matching of the generated end points to the true ones
    (scipy's linear_sum_assignment on the distances): if the second is far below the first, the generated end
    has the expert's shape with the points in other places of it. None if no point is visible at the end."""
    from scipy.optimize import linear_sum_assignment

    vis = true[-1, :, 2] > 0.5
    if not vis.any():
        return None
    g, t = gen[-1, vis].astype(np.float64), true[-1, vis, :2].astype(np.float64)
    dist = np.linalg.norm(g[:, None] - t[None], axis=-1)
    rows, cols = linear_sum_assignment(dist)
    return float(np.mean(np.diag(dist))), float(np.mean(dist[rows, cols]))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--generator-dir", required=True, help="gfrl train-generator run or export-generator folder")
    ap.add_argument("--demos", nargs="+", required=True, help="gfrl build-demos datasets (their held-out split)")
    ap.add_argument("--split", default="heldout", choices=("heldout", "train"))
    ap.add_argument("--max-examples", type=int, default=0, help="first K of the split; 0: all")
    ap.add_argument("--max-shift", type=int, default=20, help="frames each way for shift_ade_px")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sample-steps", type=int, default=0, help="Euler steps of the sampler; 0: the model's own")
    ap.add_argument("--frame-every", type=int, default=10, help="frames between the printed error_by_frame_px")
    ap.add_argument("--json", default="", help="also write the table here")
    args = ap.parse_args(argv)
    missing = [p for p in [args.generator_dir, *args.demos] if not os.path.exists(p)]
    if missing:
        raise SystemExit(f"not found: {missing} (--generator-dir: a generator folder; --demos: .npz datasets)")
    if args.max_shift < 0 or args.max_examples < 0 or args.sample_steps < 0 or args.batch < 1 or args.frame_every < 1:
        raise SystemExit("--max-shift, --max-examples and --sample-steps must be >= 0, --batch and --frame-every >= 1")
    from gfrl_jax.generator.data import build_dataset
    from gfrl_jax.generator.sampling import sample_batches
    from gfrl_jax.generator.train import load_generator

    params, cfg = load_generator(args.generator_dir)
    data = build_dataset(list(args.demos), cfg.image_size, object_crop=cfg.object_crop)
    sel = data.select(args.split)
    if args.max_examples:
        sel = sel.subset(np.arange(min(args.max_examples, sel.size)))
    text, _ = sel.example_text(cfg.max_words, cfg.grams, cfg.text_buckets)
    rows: dict[str, list[tuple[float, float, int, float]]] = {}
    frames: dict[str, list[np.ndarray]] = {}  # per task: [2, T] (error x visible count, visible count) a scene
    ends: dict[str, list[tuple[float, ...]]] = {}  # per task: end_offset and end_matching of each scene
    batches = sample_batches(params, cfg, sel.image, sel.kp0, text, args.batch, args.seed, args.sample_steps or None)
    for batch_rows, n, uv in batches:
        gen = np.asarray(jax.device_get(uv[:n]), np.float32)
        for k, r in enumerate(np.asarray(batch_rows)[:n]):
            true = np.asarray(sel.flow[r], np.float32)
            cost, vis = frame_costs(gen[k], true)
            if vis.sum() == 0:
                continue
            ade = float(np.diag(cost) @ vis / vis.sum())
            s_ade, s = shift_ade(cost, vis, args.max_shift)
            task = sel.tasks[int(sel.task[r])]
            rows.setdefault(task, []).append((ade, s_ade, s, warp_ade(cost, vis)))
            end = end_offset(gen[k], true)
            if end is not None:  # then end_matching has points too
                ends.setdefault(task, []).append((*end, *end_matching(gen[k], true)))
            frames.setdefault(task, []).append(np.stack([np.diag(cost) * vis, vis]))
    table = {}
    print(f"{'task':<12} {'n':>4} {'ade_px':>8} {'shift_ade_px':>13} {'shift_frames':>13} {'warp_ade_px':>12}")
    for task, vals in rows.items():
        a = np.asarray(vals, np.float64)
        table[task] = {"examples": len(a), "ade_px": a[:, 0].mean(), "shift_ade_px": a[:, 1].mean(),
                       "shift_frames": a[:, 2].mean(), "warp_ade_px": a[:, 3].mean()}
        t = table[task]
        print(f"{task:<12} {len(a):>4} {t['ade_px']:>8.2f} {t['shift_ade_px']:>13.2f} {t['shift_frames']:>13.1f} "
              f"{t['warp_ade_px']:>12.2f}")
        f = np.sum(frames[task], axis=0)
        t["error_by_frame_px"] = (f[0] / np.maximum(f[1], 1)).tolist()  # frames 1..T
        e = np.asarray(ends.get(task, [(np.nan,) * 6]), np.float64)
        t.update(end_travel_px=e[:, 0].mean(), end_along_px=e[:, 1].mean(), end_across_px=e[:, 2].mean(),
                 end_spread_ratio=float(np.nanmedian(e[:, 3])), end_px=e[:, 4].mean(), end_matched_px=e[:, 5].mean())
    print("end centroid (px): the true travel, the generated end's offset along it (< 0: short) and across it;"
          " the end's spread, generated / true (median)")
    for task, t in table.items():
        print(f"{task:<12} travel {t['end_travel_px']:6.1f}  along {t['end_along_px']:+6.1f}  "
              f"across {t['end_across_px']:5.1f}  spread {t['end_spread_ratio']:.2f}  end error {t['end_px']:5.1f}"
              f"  matched {t['end_matched_px']:5.1f}")
    every = args.frame_every
    print(f"error by frame (px), frames {every}, {2 * every}, ...:")
    for task, t in table.items():
        print(f"{task:<12} " + " ".join(f"{e:5.1f}" for e in t["error_by_frame_px"][every - 1::every]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"generator_dir": args.generator_dir, "demos": args.demos, "split": args.split,
                       "sample_steps": args.sample_steps or cfg.sample_steps,
                       "max_shift": args.max_shift, "seed": args.seed, "tasks": table}, f, indent=2)


if __name__ == "__main__":
    main()
