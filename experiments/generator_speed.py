"""What the flow generator costs at reset (issue 5: "sampling flows for 4096 envs at reset takes ≤ 1 s").

For each batch size B this times three jitted, vmapped functions over B envs, each compiled once and then called
`--repeats` times (the median of the calls after the first, each ended by `block_until_ready`):

- `sampler`: the generator alone (:func:`gfrl_jax.generator.sampling.sample`) on B stored first frames,
  keypoints and instructions: the model's cost;
- `reset+generator`: the language-conditioned env's reset (`env.with_generator`): a random initial state, the
  keypoints chosen and tracked, the first frame ray-cast on device, the flow sampled and turned into the δ-flow
  prior, all in one program, as the training loop runs it;
- `reset`: the same env's reset with no generator (random init, zero prior), so `reset+generator − reset` is
  what generating adds.

Timing does not depend on the weights, so without `--generator-dir` the default architecture is used untrained
(its shapes are those of `gfrl train-generator`'s default). Compile seconds (trace + lower + compile) are
reported beside each.

    python experiments/generator_speed.py --num-envs 256 1024 4096
    python experiments/generator_speed.py --generator-dir runs/gen --num-envs 4096 --out $OUT/gen_speed.json
    python experiments/generator_speed.py --num-envs 4096 --sample-average 1 4    # what averaging 4 samples costs
    python experiments/generator_speed.py --num-envs 4096 --no-object-crop        # without the object crop
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    task: str = "pick_place"
    num_envs: tuple[int, ...] = (256, 1024, 4096)
    """Batch sizes B to time."""
    generator_dir: str = ""
    """A `gfrl train-generator` run folder; empty: the default architecture, untrained."""
    object_crop: bool = True
    """Untrained architecture only: with the object crop (`GeneratorConfig.object_crop`, the default: twice the
    rays); `--no-object-crop` times the frame alone."""
    num_keypoints: int = 128
    sample_average: tuple[int, ...] = (1,)
    """K values to time: samples averaged into each flow (`GeneratorConfig.sample_average`; K × the sampler)."""
    repeats: int = 5
    """Calls per function after its compile (the first is dropped from the median)."""
    seed: int = 0
    out: str = ""
    """Also write the rows as JSON here."""


def _time(fn, *args, repeats: int) -> tuple[float, float]:
    """``(compile seconds, median seconds of a call after the first)`` of ``jax.jit(fn)(*args)``."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(max(repeats, 2)):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t)
    return compile_s, float(np.median(times[1:]))


def main(args: Args) -> list[dict]:
    import envs
    from gfrl_jax.generator import model as gmodel
    from gfrl_jax.generator.frame import env_frame
    from gfrl_jax.generator.prior import PriorGenerator
    from gfrl_jax.generator.sampling import sample

    if not args.num_envs or min(args.num_envs) < 1:
        raise SystemExit(f"--num-envs: positive batch sizes, got {args.num_envs}")
    if not args.sample_average or min(args.sample_average) < 1:
        raise SystemExit(f"--sample-average: positive sample counts, got {args.sample_average}")
    if args.task not in envs.TASKS:
        raise SystemExit(f"--task: one of {', '.join(envs.TASKS)}; got {args.task!r}")
    if args.generator_dir:
        from gfrl_jax.generator.train import load_generator

        params, cfg = load_generator(args.generator_dir)
    else:
        cfg = gmodel.GeneratorConfig(object_crop=args.object_crop)
        params = gmodel.init_params(cfg, jax.random.PRNGKey(args.seed))
    env = envs.make(args.task, num_keypoints=args.num_keypoints)
    gen = PriorGenerator.for_task(params, cfg, args.task)
    print(f"{jax.devices()[0].device_kind}; {args.task}, N = {args.num_keypoints}, "
          f"{gmodel.param_count(params) / 1e6:.2f} M parameters, {cfg.sample_steps} {cfg.sampler} steps",
          flush=True)

    rows = []
    for b in args.num_envs:
        keys = jax.random.split(jax.random.PRNGKey(args.seed), b)
        # stored inputs for the sampler alone: the first frames and keypoints of b plain resets
        state = jax.jit(jax.vmap(env.reset))(keys)
        kp0 = state.info["kp_uv0"]
        image = jax.jit(jax.vmap(lambda d, k: env_frame(env, d, cfg.image_size, k if cfg.object_crop else None)))(
            state.pipeline_state, kp0)
        text = jnp.broadcast_to(gen.text_ids[0], (b, *gen.text_ids.shape[1:]))

        c_reset, s_reset = _time(jax.vmap(env.reset), keys, repeats=args.repeats)
        print(f"  B = {b}: reset {s_reset:.4f} s (compile {c_reset:.1f} s)", flush=True)
        for k in args.sample_average:
            cfg_k = dataclasses.replace(cfg, sample_average=k)
            lenv = env.with_generator(dataclasses.replace(gen, cfg=cfg_k))

            def sampler(image, kp0, text, key, cfg_k=cfg_k):
                return sample(params, cfg_k, image, kp0, text, key)

            row = {"num_envs": b, "sample_average": k, "reset_s": round(s_reset, 4),
                   "reset_compile_s": round(c_reset, 1)}
            for name, fn, fargs in (
                ("sampler", sampler, (image, kp0, text, jax.random.PRNGKey(1))),
                ("reset+generator", jax.vmap(lenv.reset), (keys,)),
            ):
                c, s = _time(fn, *fargs, repeats=args.repeats)
                row[f"{name}_s"], row[f"{name}_compile_s"] = round(s, 4), round(c, 1)
                print(f"  B = {b}, K = {k}: {name} {s:.4f} s (compile {c:.1f} s)", flush=True)
            row["generator_adds_s"] = round(row["reset+generator_s"] - row["reset_s"], 4)
            rows.append(row)

    print("\n| envs | samples averaged | sampler (s) | reset + generator (s) | reset alone (s) | generator adds (s) | "
          "compiles (s) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['num_envs']} | {r['sample_average']} | {r['sampler_s']:.3f} | {r['reset+generator_s']:.3f} | "
              f"{r['reset_s']:.3f} | {r['generator_adds_s']:.3f} | {r['sampler_compile_s']} / "
              f"{r['reset+generator_compile_s']} / {r['reset_compile_s']} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": jax.devices()[0].device_kind, "args": dataclasses.asdict(args), "rows": rows}, f,
                      indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
