"""Speed benchmark of one task on the device it runs on (BENCHMARKS.md records its output).

Measures, for the same env and the same number of envs:
- `physics`: raw physics steps/s of the scene (the floor: no IK, keypoints or rewards; `envs.physics.step`, the
  envs' own step: `mjx.step` less its zero tendon-armature terms), and the equivalent env steps/s
  (physics steps / n_substeps), two ways:
  * at rest: every env from its reset state with the reset's controls held (the robot and objects stay still);
  * replayed: the same envs driven by the controls (and mocap targets) that `env.step` applied in the `env`
    rollout, so the physics follows the env's own trajectories without the env's IK, keypoints or rewards.
    MJX's constraint solver stops early once it has converged (its iterations are a `while_loop`, run until
    every env of the batch has converged), so moving arms and contacts cost more solver iterations than a
    scene at rest: the replay is the floor of the env's physics, and the difference `env` − replay is the
    env's own work;
- `env`: `env.step` env steps/s with random actions (physics + IK + keypoint tracking + δ-flow reward);
- `train`: env steps/s of the compiled training chunk (acting, env step, replay insert, updates), and its compile
  time; the ratio train / env is the issue's "training throughput ≥ 60 % of physics-only" figure;
- `train (generated prior)`, with `--generator-dir`: the same chunk in the language-conditioned setting
  (`--prior generator`: every reset samples the flow prior from the first frame), and its ratio to `train`
  (issue 5: "keeps ≥ 50 % of the demo-conditioned loop's env steps/s"). `--generator-dir untrained` times the
  default architecture with its initial weights (timing does not depend on the weights).

    python experiments/benchmark.py --num-envs 2048 --out bench.json
    python experiments/benchmark.py --preset quick --num-envs 16      # CPU smoke run
    python experiments/benchmark.py --tasks pick_place pouring opening folding pivoting --num-envs 4096 --env-only
                                                                      # issue 3: physics / env.step per task
    python experiments/benchmark.py --num-envs 6144 --env-only --env-overrides check_visibility=false
                                                                      # what the occlusion rays cost
    python experiments/benchmark.py --num-envs 2048 --num-seeds 3 --compute-dtype bfloat16
                                                                      # the agent's GEMMs in bfloat16
    python experiments/benchmark.py --num-envs 2048 --generator-dir untrained
                                                                      # issue 5: generated vs demo priors

Time-to-success is measured by full training runs (`experiments/demo_conditioned.py`, or `gfrl train
--stop-at-success` with `experiments/run_table.py`), not here.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    tasks: tuple[str, ...] = ("pick_place",)
    """Tasks to measure, one after another (envs.TASKS)."""
    env_only: bool = False
    """Measure physics and env.step only (no training chunk)."""
    preset: str = "h100"
    """Training preset whose agent / batch settings the `train` figure uses."""
    num_envs: int = 2048
    num_seeds: int = 1
    """Members vmapped in the training measurement (env steps/s counts all of them); the env and physics figures
    are measured at num_envs × num_seeds envs, the batch the training chunk steps."""
    steps: int = 100
    """Vector steps per timed env/physics rollout."""
    repeats: int = 3
    """Timed repetitions (after one compile call); the best is reported."""
    train_chunks: int = 3
    """Timed training chunks (after one compile chunk)."""
    num_demos: int = 256
    """Demos built for the training measurement if none exist yet (the prior only shapes rewards here)."""
    env_overrides: tuple[str, ...] = ()
    """`envs.make` overrides as field=value (JSON values), for the env, physics and train figures alike; e.g.
    `check_visibility=false` or `ik_iterations=1` to see what the occlusion rays or the IK cost."""
    compute_dtype: str = ""
    """The agent networks' precision for the `train` figure ("float32", "bfloat16"); '' : the preset's."""
    generator_dir: str = ""
    """Also time the training chunk with generated priors from this `gfrl train-generator` run folder ("untrained":
    the default architecture's initial weights); '': demo priors only."""
    reset_batch: int = 0
    """With --generator-dir: envs of the generated-prior chunk reset at once (`TrainConfig.reset_batch`; 0: the
    automatic 512 a batch; ≥ --num-envs: all at once, as the 2026-12-21 figures in BENCHMARKS.md)."""
    out: str = ""
    """Write the results as JSON here."""


def _time(fn, *args, repeats: int):
    t0 = time.time()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.time() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.time()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.time() - t0)
    return compile_s, best, out


def bench_env(env, num_envs: int, steps: int, repeats: int) -> dict:
    from envs import physics

    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    state = jax.jit(jax.vmap(env.reset))(keys)

    def controls(d):
        """What an agent step's actuation writes into the data: joint targets and mocap targets."""
        return d.ctrl, d.mocap_pos, d.mocap_quat

    @jax.jit
    def env_rollout(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1, maxval=1)
            s = jax.vmap(env.step)(s, a)
            return s, controls(s.pipeline_state)

        s, ctrl = jax.lax.scan(body, state, jax.random.split(key, steps))
        return s.obs, ctrl

    mx = env.mjx_model
    n_sub = int(env.config.n_substeps)
    data = state.pipeline_state

    @jax.jit
    def physics_rollout(d):
        def body(d, _):
            return jax.vmap(lambda x: physics.step(mx, x))(d), None

        d, _ = jax.lax.scan(body, d, None, length=steps * n_sub)
        return d.qpos

    @jax.jit
    def physics_replay(d, ctrl):
        def agent_step(x, c):  # one env's agent step: set its controls, n_substeps of physics (as env.step)
            x = x.replace(ctrl=c[0], mocap_pos=c[1], mocap_quat=c[2])
            return jax.lax.fori_loop(0, n_sub, lambda _, y: physics.step(mx, y), x)

        def body(d, c):
            return jax.vmap(agent_step)(d, c), None

        d, _ = jax.lax.scan(body, d, ctrl)
        return d.qpos

    c_env, t_env, (_, ctrl) = _time(env_rollout, state, jax.random.PRNGKey(1), repeats=repeats)
    c_phys, t_phys, _ = _time(physics_rollout, data, repeats=repeats)
    c_rep, t_rep, _ = _time(physics_replay, data, ctrl, repeats=repeats)
    phys_sps = num_envs * steps * n_sub / t_phys
    return {
        "num_envs": num_envs,
        "n_substeps": n_sub,
        "physics_steps_per_s": phys_sps,
        "physics_env_steps_per_s": phys_sps / n_sub,
        "physics_replay_env_steps_per_s": num_envs * steps / t_rep,
        "env_steps_per_s": num_envs * steps / t_env,
        "compile_env_s": c_env,
        "compile_physics_s": c_phys,
        "compile_physics_replay_s": c_rep,
    }


def bench_train(cfg, train_chunks: int) -> dict:
    """The training chunk of `gfrl train` itself (`gfrl_jax.run.program`: the same compiled program and device
    layout as a run of `cfg`), timed over `train_chunks` chunks after the one that compiles."""
    from gfrl_jax import run as grun
    from gfrl_jax.config import steps_per_chunk

    demo_path = grun.ensure_demos(cfg)
    prog = grun.program(cfg, demo_path)
    env = prog.env
    desc, hps, keys = grun.members(cfg)
    t0 = time.time()
    runner = prog.layout.place(prog.init(keys, hps))
    jax.block_until_ready(runner)
    warm_s = time.time() - t0
    chunk = prog.chunk
    t0 = time.time()
    runner, m = chunk(runner, hps)
    jax.block_until_ready(m)
    compile_chunk_s = time.time() - t0
    times = []
    for _ in range(train_chunks):
        t0 = time.time()
        runner, m = chunk(runner, hps)
        jax.block_until_ready(m)
        times.append(time.time() - t0)
    per = steps_per_chunk(cfg, env.episode_length) * len(desc)
    best = min(times)
    return {
        "members": len(desc),
        "num_envs_per_member": cfg.num_envs,
        "updates_per_step": cfg.updates_per_step,
        "batch_size": cfg.batch_size,
        "train_env_steps_per_s": per / best,
        "chunk_s": best,
        "compile_init_s": warm_s,
        "compile_chunk_s": compile_chunk_s,
        "train_nan": float(jnp.sum(m["train/nan"])),
    }


ENV_HEADER = ("| device | task | envs | scene | physics steps/s (rest) | physics env steps/s (rest) | physics env "
              "steps/s (replayed) | env.step env steps/s | compile physics / replay / env (s) |\n"
              "|---|---|---|---|---|---|---|---|---|")
TRAIN_HEADER = ("| device | task | envs | physics steps/s (rest) | physics env steps/s (rest / replayed) | env.step "
                "env steps/s | train env steps/s | train / physics (rest / replayed) | train / env.step | compile "
                "env / chunk (s) |\n|---|---|---|---|---|---|---|---|---|---|")


def table_row(res: dict) -> str:
    """A Markdown row of ENV_HEADER (no training figure in ``res``) or TRAIN_HEADER."""
    e = res["env"]
    if "train" not in res:
        return (f"| {res['device']} | {res['task']} | {e['num_envs']} | nv {res['nv']}, {res['npair']} pairs | "
                f"{e['physics_steps_per_s']:.3g} | {e['physics_env_steps_per_s']:.3g} | "
                f"{e['physics_replay_env_steps_per_s']:.3g} | {e['env_steps_per_s']:.3g} | "
                f"{e['compile_physics_s']:.1f} / {e['compile_physics_replay_s']:.1f} / {e['compile_env_s']:.1f} |")
    t = res["train"]
    return (f"| {res['device']} | {res['task']} | {e['num_envs']} | {e['physics_steps_per_s']:.3g} | "
            f"{e['physics_env_steps_per_s']:.3g} / {e['physics_replay_env_steps_per_s']:.3g} | "
            f"{e['env_steps_per_s']:.3g} | {t['train_env_steps_per_s']:.3g} | {res['train_over_physics']:.2f} / "
            f"{res['train_over_physics_replay']:.2f} | {res['train_over_env']:.2f} | {e['compile_env_s']:.1f} / "
            f"{t['compile_chunk_s']:.1f} |")


def bench_demos_path(task: str, embodiment: str, num_demos: int) -> str:
    """The run's default dataset where one exists; else a small one of the benchmark's own
    (``data/<task>_<embodiment>_bench<N>.npz``), so that a later run does not take the benchmark's few demos for
    its default dataset (seen 2026-12-23: an Assembly run trained on the benchmark's 128)."""
    from gfrl_jax.demos import default_path

    path = default_path(task, embodiment)
    return path if os.path.exists(path) else path[:-len(".npz")] + f"_bench{num_demos}.npz"


def bench_task(a: Args, task: str) -> dict:
    import envs
    from gfrl_jax.config import merge_overrides, preset
    from gfrl_jax.run import parse_overrides

    base = preset(a.preset, task)  # the task's run (its choices, config.TASK_CHOICES; the same cost per step)
    env_over = merge_overrides(base.env_overrides, tuple(a.env_overrides))
    cfg = dataclasses.replace(base, num_envs=a.num_envs, num_seeds=a.num_seeds,
                              demos=dataclasses.replace(base.demos, num_demos=a.num_demos,
                                                        path=bench_demos_path(task, base.demos.embodiment,
                                                                              a.num_demos)),
                              replay_capacity=max(base.replay_capacity, a.num_envs * 200),
                              env_overrides=env_over)
    if a.compute_dtype:
        cfg = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, compute_dtype=a.compute_dtype))
    env = envs.make(task, num_keypoints=cfg.num_keypoints, lookahead_k=cfg.lookahead_k,
                    **parse_overrides(env_over))
    res = {"task": task, "device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d"),
           "jax": jax.__version__, "nv": int(env.mj_model.nv), "ngeom": int(env.mj_model.ngeom),
           "npair": int(env.mj_model.npair), "env_overrides": list(env_over),
           "compute_dtype": cfg.agent.compute_dtype}
    # the training chunk steps num_envs × num_seeds envs in one batch: the env and physics figures use that batch
    res["env"] = bench_env(env, a.num_envs * a.num_seeds, a.steps, a.repeats)
    e = res["env"]
    if a.env_only:
        print(table_row(res), flush=True)
        return res
    res["train"] = bench_train(cfg, a.train_chunks)
    t = res["train"]
    res["train_over_env"] = t["train_env_steps_per_s"] / e["env_steps_per_s"]
    res["train_over_physics"] = t["train_env_steps_per_s"] / e["physics_env_steps_per_s"]
    res["train_over_physics_replay"] = t["train_env_steps_per_s"] / e["physics_replay_env_steps_per_s"]
    print(table_row(res), flush=True)
    if a.generator_dir:
        gen_dir = a.generator_dir
        if gen_dir == "untrained":
            import tempfile

            from gfrl_jax.generator.train import save_untrained

            gen_dir = save_untrained(os.path.join(tempfile.mkdtemp(), "gen"))
        g = bench_train(dataclasses.replace(cfg, prior="generator", generator_dir=gen_dir,
                                             reset_batch=a.reset_batch), a.train_chunks)
        res["train_generated"] = g
        res["generated_over_demos"] = g["train_env_steps_per_s"] / t["train_env_steps_per_s"]
        print(f"| {res['device']} | {task} | {e['num_envs']} | generated prior ({a.generator_dir}) | train env "
              f"steps/s {g['train_env_steps_per_s']:.3g} | generated / demos {res['generated_over_demos']:.2f} | "
              f"compile chunk {g['compile_chunk_s']:.1f} s |", flush=True)
    return res


def main(a: Args) -> list[dict]:
    import envs

    for t in a.tasks:
        if t not in envs.TASKS:
            raise ValueError(f"unknown task {t!r}; valid tasks: {', '.join(envs.TASKS)}")
    out = []
    print(ENV_HEADER if a.env_only else TRAIN_HEADER, flush=True)
    for t in a.tasks:
        out.append(bench_task(a, t))
        if a.out:  # written after every task, so a cut-off run keeps what it measured
            with open(a.out, "w") as f:
                json.dump(out, f, indent=2)
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
