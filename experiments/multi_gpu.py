"""Issue 6's two measurements on the GPUs of one host: data-parallel throughput and the sharded seed sweep.

    python experiments/multi_gpu.py --out multi_gpu.json                        # all GPUs of the host, preset h100
    XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu \\
        python experiments/multi_gpu.py --preset quick --task lever_pull --num-envs 16 --num-envs-sweep 16 \\
        --seeds 4 --chunks 2                                                                     # CPU smoke run

Four `gfrl train` runs, each a full run through `gfrl_jax.run.train` (compilation included in its wall-clock):

1. `data, 1 device`: one member with `--num-envs` envs on the first device (`parallel=none`);
2. `data, n devices`: the same member with `parallel=data` over n devices (each holds num_envs / n envs);
   the figure is the ratio of the two runs' training env steps/s (chunk execution only; compiling is timed apart);
3. `sweep, 1 device`: `--seeds` seeds vmapped on one device, `--num-envs-sweep` envs each;
4. `sweep, n devices`: the same seeds with `parallel=seeds`; the figure is the ratio of the two wall-clocks.

Every run trains `--chunks` chunks of the preset's episodes and evaluates only at the end. Prints a Markdown table
for BENCHMARKS.md and writes the runs' summaries as JSON.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time

import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    task: str = "pick_place"
    preset: str = "h100"
    num_envs: int = 8192
    """Envs of the data-parallel member (split over the devices in run 2)."""
    seeds: int = 8
    """Seeds of the sweep (runs 3 and 4); must divide evenly over the devices."""
    num_envs_sweep: int = 2048
    """Envs per seed in the sweep."""
    chunks: int = 4
    """Chunks each run trains (the first compiles)."""
    num_devices: int = 0
    """Devices of the parallel runs (0: all)."""
    out: str = ""
    """Write the four summaries here (JSON)."""


def run_one(base, label: str, horizon: int, chunks: int, **over) -> dict:
    from gfrl_jax.config import steps_per_chunk
    from gfrl_jax.run import train

    over.setdefault("replay_capacity", max(base.replay_capacity, over["num_envs"] * 8))  # >= 8 steps of every env
    cfg = dataclasses.replace(base, **over)
    cfg = dataclasses.replace(cfg, total_env_steps=steps_per_chunk(cfg, horizon) * chunks,
                              run_dir=os.path.join(tempfile.mkdtemp(prefix="gfrl_mgpu_"), label))
    t0 = time.time()
    s = train(cfg, progress=False)
    s["label"], s["wall_s"] = label, round(time.time() - t0, 1)
    print(f"[multi_gpu] {label}: wall {s['wall_s']} s, train env steps/s {s['train_env_steps_per_s']}", flush=True)
    return s


def main(a: Args) -> list[dict]:
    import jax

    import envs
    from gfrl_jax.config import preset
    from gfrl_jax.run import ensure_demos

    if a.task not in envs.TASKS:
        raise ValueError(f"unknown task {a.task!r}; valid tasks: {', '.join(envs.TASKS)}")
    n = a.num_devices or len(jax.devices())
    if n < 2:
        raise SystemExit(f"multi_gpu.py needs at least 2 devices, JAX sees {jax.devices()}")
    base = dataclasses.replace(preset(a.preset, a.task), eval_every=10**6, checkpoint_every=10**6,
                               checkpoint_replay=False, num_devices=n)
    ensure_demos(base)
    horizon = envs.make(a.task).episode_length
    common = {"horizon": horizon, "chunks": a.chunks}
    runs = [
        run_one(base, "data_1dev", num_envs=a.num_envs, num_seeds=1, parallel="none", **common),
        run_one(base, f"data_{n}dev", num_envs=a.num_envs, num_seeds=1, parallel="data", **common),
        run_one(base, "sweep_1dev", num_envs=a.num_envs_sweep, num_seeds=a.seeds, parallel="none", **common),
        run_one(base, f"sweep_{n}dev", num_envs=a.num_envs_sweep, num_seeds=a.seeds, parallel="seeds", **common),
    ]
    if a.out:
        with open(a.out, "w") as f:
            json.dump(runs, f, indent=2, default=str)
    d1, dn, s1, sn = runs
    kind = jax.devices()[0].device_kind
    date = time.strftime("%Y-%m-%d")
    print(f"\n{base.episodes_per_chunk * horizon} vector steps per chunk, {a.chunks} chunks per run")
    print("| device | date | measurement | 1 device | n devices | ratio | target |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {n} × {kind} | {date} | data-parallel train env steps/s, {a.num_envs} envs | "
          f"{d1['train_env_steps_per_s']:.3g} | {dn['train_env_steps_per_s']:.3g} | "
          f"{dn['train_env_steps_per_s'] / d1['train_env_steps_per_s']:.2f}× | ≥ 1.8× |")
    print(f"| {n} × {kind} | {date} | {a.seeds}-seed sweep wall-clock (s), {a.num_envs_sweep} envs each | "
          f"{s1['wall_s']:.0f} | {sn['wall_s']:.0f} | {sn['wall_s'] / s1['wall_s']:.2f}× | ≤ 0.6× |")
    return runs


if __name__ == "__main__":
    main(tyro.cli(Args))
