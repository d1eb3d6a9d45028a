"""Which way does the generated mug tilt? Pouring's δ-flow rotation sign against the mug's yaw (issue 5).

Pouring's expert tilts the mug about the tool's horizontal axis, which the grasp yaw sets (the mug's yaw modulo
π, `envs/experts/pick_place.mug_grasp_yaw`), so the direction the mug turns in camera 0's image is a function of
the mug's initial yaw. This script tells whether a trained generator has learned that function: for every
held-out (or, with `--split train`, training) Pouring demo it takes the mean δ-flow rotation (eq. 2, px²) over
the pour (frames `--from-frame` … T) of the expert's true flow and of one generated flow, and tabulates, per bin
of the mug's yaw modulo π (`init[:, 2]`, `envs/pouring.py`), the fraction of demos that turn positive in each
and how often the signs agree.

    python experiments/pouring_tilt.py --run-dir runs/gen --demos demos/pouring_arm.npz
    python experiments/pouring_tilt.py --run-dir runs/gen --demos demos/pouring_arm.npz --out $OUT/tilt.json

A generator that ignores the yaw turns every mug the same way (one column all 0 or all 1); a perfect one
follows the true column.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    run_dir: str
    """A `gfrl train-generator` run folder trained on Pouring."""
    demos: str
    """A Pouring demo file (`gfrl build-demos --task pouring`)."""
    split: str = "heldout"
    """The demos scored: "heldout" or "train" (does the model fit what it was trained on?)."""
    bins: int = 12
    """Bins of the mug's yaw modulo π."""
    from_frame: int = 80
    """First frame of the pour (the expert tilts from step 70 and holds from about 83)."""
    batch: int = 64
    seed: int = 0
    out: str = ""
    """Also write the table as JSON here."""


def mean_rotation(uv: np.ndarray, visible: np.ndarray | None, from_frame: int) -> np.ndarray:
    """``[B]`` mean δ-flow rotation (eq. 2, px²) over frames ``from_frame`` … T of flows ``uv [B, T + 1, N, 2]``."""
    import jax.numpy as jnp

    from gfrl_jax.flow import delta_flow

    rot = delta_flow(jnp.asarray(uv, jnp.float32), None if visible is None else jnp.asarray(visible)).rotation
    return np.asarray(rot)[:, from_frame:].mean(axis=1)


def print_table(title: str, rows: list[dict]) -> None:
    """``title``, then ``rows`` as a Markdown table (the first row's keys are the columns)."""
    cols = list(rows[0])
    print(title)
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for row in rows:
        print("| " + " | ".join(str(row[c]) for c in cols) + " |")


def main(args: Args) -> list[dict]:
    from gfrl_jax import demos as gdemos
    from gfrl_jax.generator.data import build_dataset
    from gfrl_jax.generator.sampling import sample_batches
    from gfrl_jax.generator.train import load_generator

    if args.split not in ("heldout", "train"):
        raise SystemExit(f"--split: heldout or train, got {args.split!r}")
    demo, meta = gdemos.load_demos(args.demos)
    if meta["task"] != "pouring":
        raise SystemExit(f"--demos: a Pouring demo file is needed, {args.demos} is {meta['task']!r}")
    params, cfg = load_generator(args.run_dir)
    if not 0 < args.from_frame <= cfg.horizon:
        raise SystemExit(f"--from-frame: in 1 … {cfg.horizon}, got {args.from_frame}")
    data = build_dataset([args.demos], cfg.image_size, progress=False, object_crop=cfg.object_crop)
    rows = np.flatnonzero(data.split == (1 if args.split == "heldout" else 0))
    if rows.size == 0:
        raise SystemExit(f"{args.demos} has no {args.split} demos")
    ids, count = data.text_table(cfg.max_words, cfg.grams, cfg.text_buckets)
    text = ids[data.task[rows], np.arange(rows.size) % count[data.task[rows]]]
    gen = [np.asarray(uv)[:n] for _, n, uv in sample_batches(params, cfg, data.image[rows], data.kp0[rows], text,
                                                            args.batch, args.seed)]
    flow = data.flow[rows].astype(np.float32)
    true_rot = mean_rotation(flow[..., :2], flow[..., 2] > 0.5, args.from_frame)
    gen_rot = mean_rotation(np.concatenate(gen), None, args.from_frame)
    yaw = np.mod(np.asarray(demo["init"])[rows, 2], np.pi)
    edges = np.linspace(0.0, np.pi, args.bins + 1)

    def summary(label: str, m: np.ndarray) -> dict:
        return {"yaw_deg": label, "demos": int(m.sum()),
                "true_positive": round(float(np.mean(true_rot[m] > 0)), 2),
                "generated_positive": round(float(np.mean(gen_rot[m] > 0)), 2),
                "sign_agree": round(float(np.mean(np.sign(true_rot[m]) == np.sign(gen_rot[m]))), 2),
                "true_px2": round(float(np.mean(true_rot[m])), 1),
                "generated_px2": round(float(np.mean(gen_rot[m])), 1)}

    bins = [(f"{np.degrees(lo):.0f}-{np.degrees(hi):.0f}", (yaw >= lo) & (yaw < hi))
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    table = [summary(label, m) for label, m in bins if m.any()] + [summary("all", np.ones(rows.size, bool))]
    print_table(f"{args.run_dir}: {args.split} Pouring, mean δ-flow rotation over frames "
                f"{args.from_frame}-{cfg.horizon}", table)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"run_dir": args.run_dir, "demos": args.demos, "split": args.split,
                       "from_frame": args.from_frame, "rows": table}, f, indent=1)
    return table


if __name__ == "__main__":
    main(tyro.cli(Args))
