"""How well any flow generator could do (issue 5's ADE / δ-flow targets): the expert's flow from a reset against
its flow from the same reset moved by an amount the generator's picture cannot see.

    python experiments/flow_floor.py --tasks folding opening --inits 32 --perturbations 4 --eps 0.001 \\
        --env-overrides folding:grid=5 folding:subgoal=grasp --out floor.json

The generator sees the first frame as a 64 × 64 picture (`GeneratorConfig.image_size`): about 7.5 px of the
480 × 480 image a pixel, several millimetres of the table. Two resets whose objects differ by ``--eps`` (1 mm,
and 1 mrad of yaw) look the same to it, so the spread of the expert's flows between them is error that no
generator conditioned on that picture can remove: a floor under the ADE it can reach. For each task, ``--inits``
random initial states (`sample_init`; its discrete entries, such as Folding's layout and Opening's variant, are
kept) are each rolled out by the scripted expert (`envs.scripted_expert`), then again from ``--perturbations``
copies whose continuous entries are moved by ``eps`` × N(0, 1) (m, rad), tracking the same keypoints (the base
reset's, in their bodies' frames) with the same policy key. The base flow, with the paper's motion filter
applied as `gfrl build-demos` does, is the reference; each perturbed flow is scored against it by the very
metrics of `gfrl eval-generator` (:func:`gfrl_jax.generator.train.flow_metrics`: ADE / FDE on the reference's
visible points, δ-flow errors with the reference's mask, "same mask"), over the pairs whose two rollouts both
succeed. Read a task's ADE here beside the generator's (RESULTS.md, issue 5): where the two are close, the
generator is at the floor and more training will not lower it.
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import tyro

import gfrl_jax  # noqa: F401  (XLA flags first)


@dataclasses.dataclass(frozen=True)
class Args:
    tasks: tuple[str, ...] = ("folding",)
    """Tasks of `envs.TASKS` with a scripted expert."""
    inits: int = 32
    """Random initial states per task."""
    perturbations: int = 4
    """Moved copies of each initial state."""
    eps: float = 1e-3
    """Standard deviation of the move of every continuous entry of the initial state (m or rad)."""
    seed: int = 0
    env_overrides: tuple[str, ...] = ()
    """``TASK:field=value`` (one task) or ``field=value`` (every task), as `gfrl build-demos --env-overrides`."""
    out: str = ""
    """Optional JSON path."""


def task_overrides(task: str, overrides: tuple[str, ...]) -> dict:
    """The ``envs.make`` overrides of ``task`` from ``--env-overrides`` entries (``TASK:field=value`` applies to
    that task only)."""
    from gfrl_jax.run import parse_overrides

    mine = []
    for o in overrides:
        head, sep, rest = o.partition(":")
        if sep and "=" not in head:
            if head == task:
                mine.append(rest)
        else:
            mine.append(o)
    return parse_overrides(tuple(mine))


def discrete_entries(inits: np.ndarray) -> np.ndarray:
    """``[P]`` bool: the entries of the initial states ``[B, P]`` that are whole numbers in every sample (a
    layout, a variant): kept when an initial state is moved."""
    return np.all(inits == np.round(inits), axis=0)


def floor_metrics(task: str, inits: int, perturbations: int, eps: float, seed: int, overrides: dict) -> dict:
    """The expert's flow from each of ``inits`` random resets against its flow from ``perturbations`` moved
    copies (module docstring): :func:`gfrl_jax.generator.train.aggregate` of the pairs whose rollouts both
    succeed, plus the counts and the compile / run times."""
    import envs
    from envs.prior import zero_prior
    from gfrl_jax.demos import moving_keypoints
    from gfrl_jax.generator.train import aggregate, flow_metrics
    from gfrl_jax.rollout import episode_from

    env = envs.make(task, **{**overrides, "num_keypoints": 128})
    policy = envs.scripted_expert(env)
    prior = zero_prior(env.episode_length + 1)

    def rollout(init, key, kp):  # as `gfrl build-demos`' (`gfrl_jax.rollout.episode`), from an explicit init
        k_reset, k_pol = jax.random.split(key)
        state = env.reset_to(k_reset, init, prior, keypoints=kp)
        state, flow = episode_from(env, policy, state, k_pol, env.keypoints)
        return flow, state.metrics["episode_success"], state.info["kp"]

    key = jax.random.PRNGKey(seed)
    k_init, k_roll, k_move = jax.random.split(key, 3)
    init = jax.vmap(env.sample_init)(jax.random.split(k_init, inits))
    keys = jax.random.split(k_roll, inits)
    t0 = time.time()
    # the base reset's keypoints (sampled on the visible object, as a rollout without them would), then one
    # compiled rollout for the base and every moved copy alike
    kp = jax.jit(jax.vmap(lambda i, k: env.reset_to(jax.random.split(k)[0], i, prior).info["kp"]))(init, keys)
    moved = jax.jit(jax.vmap(rollout))
    flow, success, _ = jax.device_get(moved(init, keys, kp))
    compile_and_base_s = time.time() - t0
    moving, _ = moving_keypoints(np.asarray(flow, np.float32), float(env.config.motion_threshold_px))
    ref = np.asarray(flow, np.float32).copy()
    ref[..., 2] *= moving[:, None, :]
    keep = ~discrete_entries(np.asarray(init))
    parts: dict[str, list[np.ndarray]] = {}
    both = []
    t1 = time.time()
    for p in range(perturbations):
        noise = jax.random.normal(jax.random.fold_in(k_move, p), init.shape) * eps * jnp.asarray(keep, jnp.float32)
        flow_p, success_p, _ = jax.device_get(moved(init + noise, keys, kp))
        m = jax.device_get(flow_metrics(jnp.asarray(flow_p[..., :2], jnp.float32), jnp.asarray(ref),
                                        env.config.flow_scale))
        for k, v in m.items():
            parts.setdefault(k, []).append(np.asarray(v))
        both.append((success > 0.5) & (success_p > 0.5))
    ok = np.concatenate(both)
    per_example = {k: np.concatenate(v)[ok] for k, v in parts.items()}
    result = aggregate(per_example, np.zeros(int(ok.sum()), np.int32), (task,))
    result = {k: v for k, v in result.items() if not k.startswith(f"{task}/")}  # one task: the same numbers
    result.update(task=task, inits=inits, perturbations=perturbations, eps=eps, env_overrides=overrides,
                  base_success=float(np.mean(success > 0.5)), pairs_kept=int(ok.sum()), pairs=int(ok.size),
                  moved_entries=[int(i) for i in np.flatnonzero(keep)], flow_scale=float(env.config.flow_scale),
                  compile_and_base_s=round(compile_and_base_s, 1), moved_s=round(time.time() - t1, 1))
    return result


def main(a: Args) -> list[dict]:
    import envs

    for t in a.tasks:
        if t not in envs.TASKS:
            raise ValueError(f"unknown task {t!r}; valid: {', '.join(envs.TASKS)}")
    if a.inits < 1 or a.perturbations < 1 or not a.eps > 0:
        raise ValueError(f"--inits and --perturbations must be >= 1 and --eps > 0, got {a.inits}, "
                         f"{a.perturbations}, {a.eps}")
    rows = []
    for t in a.tasks:
        rows.append(floor_metrics(t, a.inits, a.perturbations, a.eps, a.seed, task_overrides(t, a.env_overrides)))
        r = rows[-1]
        print(f"{t}: {r['pairs_kept']} of {r['pairs']} pairs, ADE {r['ade_px']:.2f} px, FDE {r['fde_px']:.2f} px, "
              f"δ_tr (same mask) {r['delta_tr_px_same_mask']:.2f} px, R_δ (same mask) {r['r_delta_same_mask']:.3f}",
              flush=True)
    print(f"\n{len(rows)} tasks, eps {a.eps:g} (m, rad), {jax.devices()[0].device_kind}")
    print("| task | pairs | ADE (px) | FDE (px) | δ_tr error, same mask (px) | δ_rot error, same mask (px²) | "
          "R_δ, same mask |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['pairs_kept']} / {r['pairs']} | {r['ade_px']:.2f} | {r['fde_px']:.2f} | "
              f"{r['delta_tr_px_same_mask']:.2f} | {r['delta_rot_px2_same_mask']:.1f} | "
              f"{r['r_delta_same_mask']:.3f} |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"args": dataclasses.asdict(a), "device": jax.devices()[0].device_kind,
                       "date": time.strftime("%Y-%m-%d"), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
