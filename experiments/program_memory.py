"""Device memory a training run's compiled programs need, from XLA's own figures, without running them.

Builds the run's programs as `gfrl train` does (the same flags, after `--`), lowers the training chunk and the
evaluation from the runner's shapes alone (`jax.eval_shape`: no replay buffer is allocated, no env is stepped),
compiles them for the backend JAX runs on, and reports each compiled program's `memory_analysis()`: its arguments
(the runner: agent, replay buffer, keys), outputs, the part of the outputs that reuses the donated arguments, and
its temporaries; `peak ≈ arguments + outputs − aliased + temporaries`. Once per `--reset-batch` value
(`TrainConfig.reset_batch`; ≥ the run's `num_envs`: every env at once), so a run's fit can be checked before a
device call, and a reset batch picked:

    python experiments/program_memory.py --reset-batch 2048 512 -- --preset h100 --task folding --prior generator \\
        --generator-dir results/h100_2026-12-24_generator_6datasets_blend_42000_steps/gen_export \\
        --env-overrides grid=5 subgoal=grasp surface=blend --rot-weight 0.001

On the CPU this compiles for the CPU: XLA's GPU programs fuse and schedule differently, so the GPU's figures
differ (the language-conditioned reset's temporaries: 13.1 MB an env on the CPU, 11.4 on the H100; BENCHMARKS.md),
while the arguments (the replay buffer above all) are the same bytes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax

GIB = 2**30


def analyse(compiled) -> dict:
    """GiB of a compiled program's arguments, outputs, aliased outputs and temporaries, and their peak."""
    m = compiled.memory_analysis()
    row = {"arguments_gib": m.argument_size_in_bytes / GIB, "outputs_gib": m.output_size_in_bytes / GIB,
           "aliased_gib": m.alias_size_in_bytes / GIB, "temporaries_gib": m.temp_size_in_bytes / GIB}
    row["peak_gib"] = row["arguments_gib"] + row["outputs_gib"] - row["aliased_gib"] + row["temporaries_gib"]
    return {k: round(v, 3) for k, v in row.items()}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--reset-batch", type=int, nargs="+", default=[0],
                   help="TrainConfig.reset_batch values (0: automatic; >= num_envs: every env at once)")
    p.add_argument("--no-eval", action="store_true", help="the training chunk only")
    p.add_argument("--out", default="", help="also write the rows as JSON here")
    p.add_argument("train_args", nargs="*", help="`gfrl train` flags, after --")
    a = p.parse_args(argv)
    if min(a.reset_batch) < 0:
        raise SystemExit(f"--reset-batch: values >= 0 (0: automatic), got {a.reset_batch}")

    from gfrl_jax import run as grun
    from gfrl_jax.cli import train_config

    base = train_config(a.train_args)
    device = jax.devices()[0].device_kind
    n_members = base.num_members
    print(f"{device}; {base.task}, {n_members} member(s) × {base.num_envs} envs, replay {base.replay_capacity} "
          f"a member, prior {base.prior}", flush=True)
    rows = []
    for b in a.reset_batch:
        cfg = dataclasses.replace(base, reset_batch=b)
        prog = grun.program(cfg, grun.ensure_demos(cfg))
        _, hps, keys = grun.members(cfg)
        runner = jax.eval_shape(prog.init, keys, hps)
        t0 = time.perf_counter()
        chunk = prog.chunk.lower(runner, hps).compile()
        row = {"reset_batch": cfg.reset_batch_size, "compile_chunk_s": round(time.perf_counter() - t0, 1),
               "chunk": analyse(chunk)}
        if not a.no_eval:
            t0 = time.perf_counter()
            row["evaluate"] = analyse(prog.evaluate.lower(runner.agent.params, keys, hps).compile())
            row["compile_eval_s"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        print(f"  reset_batch {b} ({row['reset_batch'] or 'every env at once'}): chunk {row['chunk']}"
              + (f"; evaluation {row['evaluate']}" if "evaluate" in row else ""), flush=True)

    print("\n| reset batch | program | arguments (GiB) | outputs (GiB) | aliased (GiB) | temporaries (GiB) | "
          "peak (GiB) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        name = str(r["reset_batch"]) if 0 < r["reset_batch"] < base.num_envs else "all at once"
        for prog_name in ("chunk", "evaluate"):
            if prog_name in r:
                m = r[prog_name]
                print(f"| {name} | {prog_name} | {m['arguments_gib']:.2f} | {m['outputs_gib']:.2f} | "
                      f"{m['aliased_gib']:.2f} | {m['temporaries_gib']:.2f} | {m['peak_gib']:.2f} |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"device": device, "train_args": a.train_args, "members": n_members,
                       "num_envs": base.num_envs, "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main()
