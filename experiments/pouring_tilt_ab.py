"""Short Pouring-only generator runs side by side: which architecture starts to learn the mug's tilt (issue 5)?

Pouring's tilt direction is set by the mug's yaw and shows in the object crop, not in the 64-px frame
(`experiments/tilt_probe.py`), yet the generators trained so far turn every mug the same way
(`experiments/pouring_tilt.py`). Learning the direction comes late in training, after the mug's 220-px
translation, so this script compares architectures by how far they have come after a short schedule on the CPU:
for each pooling (`GeneratorConfig.pool`) and seed it trains a generator on the first `--train-demos` training
demos of a Pouring demo file (batch 16, peak lr 3e-4 after 100 warm-up steps, no EMA, no word dropout: a short
run is scored on its own weights), samples one flow for up to 128 of those training demos and 128 held-out ones
(key 1, each task's first phrasing), and reports:

- `rot_corr`: the correlation of the generated mean δ-flow rotation over the pour (eq. 2, frames 80 … T)
  with the expert's (1: the model follows the tilt; 0: it ignores it);
- `sign_agree`, `gen_positive`, `true_positive`: how often the signs agree, and how often each turns positive;
- `track_err_px`: the mean keypoint error at 480 × 480 over all T + 1 frames.

`final_loss` is the training loss, which includes the summary head's term when it has one.

    python experiments/pouring_tilt_ab.py --demos data/pouring_arm.npz --pools attention --summary-weights 0 1 \
        --seeds 0 1 2
    python experiments/pouring_tilt_ab.py --demos data/pouring_arm.npz --pools mean attention --summary-weights 0

Runs go to `<--run-root>/<pool>_crop<0|1>[_summary<w>]_seed<s>` (an existing run there is reused, not
retrained). `--summary-weights` defaults to the generator's default (0: no motion summary head, as every run
before the head did; 1 trains with it, the default from 2026-12-18 to 2026-12-20).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from pouring_tilt import mean_rotation, print_table  # the sibling script (run from the repo root as above)

from gfrl_jax import demos as gdemos
from gfrl_jax.generator.data import build_dataset
from gfrl_jax.generator.model import POOLS, GeneratorConfig
from gfrl_jax.generator.sampling import jitted_sampler
from gfrl_jax.generator.train import load_generator, train_generator


@dataclasses.dataclass(frozen=True)
class Args:
    demos: str
    """A Pouring demo file (`gfrl build-demos --task pouring`) with train and held-out demos."""
    pools: tuple[str, ...] = ("mean", "attention")
    """`GeneratorConfig.pool` values to compare."""
    seeds: tuple[int, ...] = (0, 1)
    summary_weights: tuple[float, ...] = (GeneratorConfig.summary_weight,)
    """`GeneratorConfig.summary_weight` values to compare (0: no motion summary head, as before it existed)."""
    object_crop: bool = True
    """Condition on the object crop (`GeneratorConfig.object_crop`)."""
    train_demos: int = 383
    """Train on the first this many training demos."""
    steps: int = 1000
    from_frame: int = 80
    """First frame of the pour over which the rotation is averaged."""
    run_root: str = "runs/pouring_tilt_ab"
    out: str = ""
    """Also write the table as JSON here."""


def main(args: Args) -> list[dict]:
    bad = [p for p in args.pools if p not in POOLS]
    if bad:
        raise SystemExit(f"--pools: each one of {POOLS}, got {bad}")
    _, meta = gdemos.load_demos(args.demos)
    if meta["task"] != "pouring":
        raise SystemExit(f"--demos: a Pouring demo file is needed, {args.demos} is {meta['task']!r}")
    data = build_dataset([args.demos], 64, progress=False, object_crop=args.object_crop)
    held = np.flatnonzero(data.split == 1)[:128]
    train = np.flatnonzero(data.split == 0)[:args.train_demos]
    if held.size < 2 or train.size < 2:
        raise SystemExit(f"{args.demos} needs at least 2 train and 2 held-out demos")
    split = np.ones_like(data.split)
    split[train] = 0  # the training rows beyond --train-demos are left out of training
    data = dataclasses.replace(data, split=split)
    ids, _ = data.text_table(GeneratorConfig.max_words, GeneratorConfig.grams, GeneratorConfig.text_buckets)

    rows = []
    for pool, weight, seed in itertools.product(args.pools, args.summary_weights, args.seeds):
        name = f"{pool}_crop{int(args.object_crop)}" + (f"_summary{weight:g}" if weight else "") + f"_seed{seed}"
        run_dir = os.path.join(args.run_root, name)
        t0 = time.time()
        if not os.path.exists(os.path.join(run_dir, "summary.json")):
            cfg = GeneratorConfig(object_crop=args.object_crop, pool=pool, summary_weight=weight)
            train_generator(cfg, data, run_dir, args.steps, 16, 3e-4, False, progress=False, seed=seed,
                            log_every=50, ckpt_every=args.steps, word_dropout=0.0, warmup=100, ema_decay=0.0)
        with open(os.path.join(run_dir, "summary.json")) as f:
            loss = json.load(f)["loss_last"]
        params, cfg = load_generator(run_dir)
        sampler = jitted_sampler(cfg)
        for split_name, r in (("train", train[:128]), ("heldout", held)):
            uv = np.asarray(sampler(params, jnp.asarray(data.image[r], jnp.float32), jnp.asarray(data.kp0[r]),
                                    jnp.asarray(ids[data.task[r], 0]), jax.random.PRNGKey(1)))
            flow = data.flow[r].astype(np.float32)
            true = mean_rotation(flow[..., :2], flow[..., 2] > 0.5, args.from_frame)
            gen = mean_rotation(uv, None, args.from_frame)
            rows.append({"pool": pool, "crop": args.object_crop, "summary_weight": weight, "seed": seed,
                         "split": split_name,
                         "final_loss": round(float(loss), 4),
                         "rot_corr": round(float(np.corrcoef(true, gen)[0, 1]), 2),
                         "sign_agree": round(float(np.mean(np.sign(true) == np.sign(gen))), 2),
                         "gen_positive": round(float(np.mean(gen > 0)), 2),
                         "true_positive": round(float(np.mean(true > 0)), 2),
                         "track_err_px": round(float(np.mean(np.linalg.norm(uv - flow[..., :2], axis=-1))), 2)})
        print(f"{run_dir}: {time.time() - t0:.0f} s", flush=True)
    print_table(f"{args.demos}: Pouring-only generators, {args.steps} steps at batch 16", rows)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"demos": args.demos, "steps": args.steps, "train_demos": args.train_demos, "rows": rows}, f,
                      indent=1)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
