"""Size of the compiled programs, in StableHLO operations (a device-independent proxy of compile time).

Counts, per task, the ops of a vmapped `env.reset`, `env.step` and the raw physics step (`envs.physics.step`:
`mjx.step`, less its zero tendon-armature terms where a scene has tendons) (lowering only: nothing is compiled,
so it runs in seconds on a CPU), and with `--chunk PRESET` the training chunk and the evaluation program of that
preset (as `gfrl train` lowers them). XLA's compile time grows with these counts on every backend, so a
change that shrinks them shortens the minutes a GPU run spends compiling.

    python experiments/program_size.py --tasks pick_place pouring
    python experiments/program_size.py --tasks pick_place --chunk quick
"""

from __future__ import annotations

import dataclasses
import re
import time

import jax
import jax.numpy as jnp
import tyro

import gfrl_jax  # noqa: F401  (XLA flags first)


@dataclasses.dataclass(frozen=True)
class Args:
    tasks: tuple[str, ...] = ("pick_place",)
    """Tasks to measure (envs.TASKS)."""
    num_keypoints: int = 128
    """N keypoints (32, 64 or 128)."""
    chunk: str = ""
    """Also lower the training chunk and evaluation of this preset (quick, default, h100) on the first task."""
    num_envs: int = 4
    """Batch of the vmapped env functions (op counts do not depend on it)."""


def count_ops(lowered) -> int:
    """StableHLO operations (`%x = ...` lines) of a lowered program, private functions included."""
    return len(re.findall(r"^\s*%\S+ = ", lowered.as_text(), re.M))


def env_sizes(task: str, num_keypoints: int, num_envs: int) -> dict:
    import envs
    from envs import physics

    env = envs.make(task, num_keypoints=num_keypoints)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    reset = jax.jit(jax.vmap(env.reset))
    state = jax.eval_shape(reset, keys)
    action = jax.ShapeDtypeStruct((num_envs, env.action_size), jnp.float32)
    return {
        "task": task,
        "reset": count_ops(reset.lower(keys)),
        "step": count_ops(jax.jit(jax.vmap(env.step)).lower(state, action)),
        "physics_step": count_ops(
            jax.jit(jax.vmap(lambda d: physics.step(env.mjx_model, d))).lower(state.pipeline_state)),
    }


def train_sizes(task: str, preset_name: str) -> dict:
    from gfrl_jax import run as grun
    from gfrl_jax.config import preset

    cfg = dataclasses.replace(preset(preset_name), task=task, num_envs=4, eval_episodes=4, batch_size=32,
                              replay_capacity=4 * 200)
    demo_path = grun.ensure_demos(cfg)
    prog = grun.program(cfg, demo_path)
    _, hps, keys = grun.members(cfg)
    runner = jax.eval_shape(prog.init, keys, hps)
    t0 = time.perf_counter()
    chunk = prog.chunk.lower(runner, hps)
    t1 = time.perf_counter()
    evaluate = prog.evaluate.lower(runner.agent.params, keys, hps)
    t2 = time.perf_counter()
    # lowering = Python tracing + vmap's batching + StableHLO emission: the "lower" of a run's compile_s, paid
    # on every run, also when the persistent cache then serves the compiled executable
    return {"chunk": count_ops(chunk), "evaluate": count_ops(evaluate), "lower_chunk_s": t1 - t0,
            "lower_evaluate_s": t2 - t1}


def main(a: Args) -> list[dict]:
    rows = [env_sizes(t, a.num_keypoints, a.num_envs) for t in a.tasks]
    print("| task | env.reset | env.step | physics step |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['reset']} | {r['step']} | {r['physics_step']} |")
    if a.chunk:
        t = train_sizes(a.tasks[0], a.chunk)
        rows[0].update(t)
        print(f"\n{a.tasks[0]}, preset {a.chunk}: training chunk {t['chunk']} ops (lowered in "
              f"{t['lower_chunk_s']:.1f} s), evaluation {t['evaluate']} ops ({t['lower_evaluate_s']:.1f} s)")
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
