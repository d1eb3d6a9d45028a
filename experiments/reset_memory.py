"""What a reset of many envs needs in temporary memory, all at once or in batches (`TrainConfig.reset_batch`).

A language-conditioned reset (`env.with_generator`) ray-casts each env's first frame and samples the flow
generator; vmapped over every env of every member at once its temporaries grow with the env count, and 3 seeds ×
2048 Folding envs asked the H100 for a 65 GiB buffer (RESULTS.md, issue 5). This compiles
`gfrl_jax.train.batched_reset` over `--num-envs` keys for each `--batches` value (0: a vmap over all of them; B:
`lax.map` over batches of B) and reports XLA's own temporary-buffer size of the compiled program
(`compiled.memory_analysis().temp_size_in_bytes`, the figure an out-of-memory error is about), its compile
seconds, the median seconds of a call, and the largest difference of the batched states from the all-at-once
ones (the same keys give the same states).

    python experiments/reset_memory.py --task folding --env-overrides grid=5 subgoal=grasp surface=blend \\
        --generator-dir results/h100_2026-12-24_generator_6datasets_blend_42000_steps/gen_export \\
        --num-envs 512 --batches 0 64 128 256 --out $OUT/reset_memory.json
    python experiments/reset_memory.py --no-generator --num-envs 4096 --batches 0 512    # the plain reset

Without `--generator-dir` the generator's default architecture is used untrained (the shapes, hence the memory,
of `gfrl train-generator`'s default).
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax
import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    task: str = "folding"
    env_overrides: tuple[str, ...] = ()
    """`field=value` env overrides, as `gfrl train --env-overrides`."""
    generator_dir: str = ""
    """A `gfrl train-generator` run or export folder; empty: the default architecture, untrained."""
    generator: bool = True
    """`--no-generator`: the plain reset (random init, zero prior)."""
    num_envs: int = 512
    batches: tuple[int, ...] = (0, 64, 128, 256)
    """`reset_batch` values to compile (0: all envs at once)."""
    repeats: int = 3
    """Calls per program after its compile (the first is dropped from the median)."""
    seed: int = 0
    out: str = ""
    """Also write the rows as JSON here."""


def main(args: Args) -> list[dict]:
    import envs
    from gfrl_jax.run import parse_overrides
    from gfrl_jax.train import batched_reset

    if args.task not in envs.TASKS:
        raise SystemExit(f"--task: one of {', '.join(envs.TASKS)}; got {args.task!r}")
    if args.num_envs < 1 or not args.batches or min(args.batches) < 0:
        raise SystemExit(f"--num-envs >= 1 and --batches >= 0 (0: all at once); got {args.num_envs}, {args.batches}")
    env = envs.make(args.task, **parse_overrides(args.env_overrides))
    label = "reset"
    if args.generator:
        from gfrl_jax.generator import model as gmodel
        from gfrl_jax.generator.prior import PriorGenerator

        if args.generator_dir:
            from gfrl_jax.generator.train import load_generator

            params, gcfg = load_generator(args.generator_dir)
        else:
            gcfg = gmodel.GeneratorConfig()
            params = gmodel.init_params(gcfg, jax.random.PRNGKey(args.seed))
        env = env.with_generator(PriorGenerator.for_task(params, gcfg, args.task))
        label = "reset+generator"
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.num_envs)
    print(f"{jax.devices()[0].device_kind}; {args.task} {' '.join(args.env_overrides)}: {label} of "
          f"{args.num_envs} envs", flush=True)

    rows, reference = [], None
    for b in sorted(set(args.batches), key=lambda b: (b != 0, b)):  # all-at-once first: the reference states
        t0 = time.perf_counter()
        compiled = jax.jit(batched_reset(env.reset, b)).lower(keys).compile()
        compile_s = time.perf_counter() - t0
        mem = compiled.memory_analysis()
        times, state = [], None
        for _ in range(max(args.repeats, 2)):
            t = time.perf_counter()
            state = jax.block_until_ready(compiled(keys))
            times.append(time.perf_counter() - t)
        paths = jax.tree_util.tree_leaves_with_path(state)
        leaves = [np.asarray(x, np.float64).reshape(args.num_envs, -1) for _, x in paths]
        if reference is None:
            reference = leaves
        per_leaf = [np.max(np.abs(x - r), axis=1, initial=0.0)  # [E] each
                    for x, r in zip(leaves, reference, strict=True)]
        diff = max((float(d.max(initial=0.0)) for d in per_leaf), default=0.0)
        worst = sorted(((float(d.max(initial=0.0)), int(np.sum(d > 1e-3)), jax.tree_util.keystr(p))
                        for d, (p, _) in zip(per_leaf, paths, strict=True)), reverse=True)[:5]
        envs_off = int(np.sum(np.max(np.stack([d > 1e-3 for d in per_leaf]), axis=0))) if per_leaf else 0
        row = {"reset_batch": b, "temp_mib": round(mem.temp_size_in_bytes / 2**20, 1),
               "temp_mb_per_env": round(mem.temp_size_in_bytes / 1e6 / (b if 0 < b < args.num_envs
                                                                         else args.num_envs), 2),
               "compile_s": round(compile_s, 1), "call_s": round(float(np.median(times[1:])), 4),
               "max_abs_diff": diff, "envs_differing": envs_off,
               "worst_leaves": [{"leaf": n, "max_abs_diff": d, "envs_over_1e-3": c} for d, c, n in worst if d > 0]}
        rows.append(row)
        print(f"  reset_batch {b}: temp {row['temp_mib']} MiB, compile {row['compile_s']} s, call {row['call_s']} s, "
              f"max |Δ| {diff:.3g}, {envs_off} envs differ by > 1e-3", flush=True)
        for d, c, n in worst:
            if d > 0:
                print(f"    {n}: max |Δ| {d:.3g}, {c} envs > 1e-3", flush=True)

    print("\n| reset_batch | temporaries (MiB) | per env in a batch (MB) | compile (s) | call (s) | max abs diff | "
          "envs differing > 1e-3 |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        name = "0 (all at once)" if r["reset_batch"] == 0 else str(r["reset_batch"])
        print(f"| {name} | {r['temp_mib']} | {r['temp_mb_per_env']} | {r['compile_s']} | {r['call_s']:.3f} | "
              f"{r['max_abs_diff']:.3g} | {r['envs_differing']} / {args.num_envs} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": jax.devices()[0].device_kind, "label": label, "args": dataclasses.asdict(args),
                       "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
