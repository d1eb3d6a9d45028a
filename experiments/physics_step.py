"""`envs.physics.step` against `mjx.step`: speed and bit-identity, per scene (BENCHMARKS.md "Per-task physics cost").

    python experiments/physics_step.py                                   # Folding 5 × 5, 7 × 7 and 9 × 9, 16 envs (CPU)
    python experiments/physics_step.py --scenes folding:7 pick_place --num-envs 4096     # one GPU

For each scene (``TASK`` or ``folding:GRID``) three steps drive the same vmapped envs from their resets for
``--steps`` physics steps, the controls jittered by the same Gaussian noise (σ 0.05) every step so the bodies
move: ``mjx.step``; ``mjx.step`` with only the zero tendon-armature terms skipped (the first of
``envs.physics``' two shortcuts); and ``envs.physics.step`` (both: the armature terms skipped and site-only
tendons' kinematics from static masks). The timed rollouts alternate between them (best of ``--repeats`` each,
compilation excluded), and the table gives physics steps/s of each, ``physics.step``'s speed-up over the other
two, and the largest |Δ| of ``qpos`` and ``qvel`` against ``mjx.step`` over the whole rollout (the same
arithmetic: 0, or float rounding where XLA fuses the programs differently). Where the scene's tendons are
site-only, it also times the tendon kinematics alone, MJX's ``smooth.tendon`` against ``site_tendon``.
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import tyro

import gfrl_jax  # noqa: F401  (XLA flags first)


@dataclasses.dataclass(frozen=True)
class Args:
    scenes: tuple[str, ...] = ("folding:5", "folding:7", "folding:9")
    """``TASK`` (an ``envs.TASKS`` name) or ``folding:GRID``."""
    num_envs: int = 16
    steps: int = 200
    repeats: int = 4
    out: str = ""


def parse_scene(scene: str) -> tuple[str, dict]:
    """``"folding:9"`` → ``("folding", {"grid": 9})``; raises naming the valid tasks and grids."""
    import envs
    from envs.folding import VALID_GRIDS

    task, _, grid = scene.partition(":")
    if task not in envs.TASKS:
        raise ValueError(f"scene {scene!r}: unknown task {task!r}; valid: {', '.join(envs.TASKS)}")
    if not grid:
        return task, {}
    if task != "folding" or not grid.isdigit() or int(grid) not in VALID_GRIDS:
        raise ValueError(f"scene {scene!r}: ':GRID' is for folding only, GRID one of "
                         f"{', '.join(map(str, VALID_GRIDS))}")
    return task, {"grid": int(grid)}


def make_env(scene: str):
    import envs

    task, overrides = parse_scene(scene)
    return envs.make(task, **overrides)


def measure(scene: str, a: Args) -> dict:
    from mujoco import mjx

    from envs import physics

    env = make_env(scene)
    m = env.mjx_model
    d0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), a.num_envs)).pipeline_state
    noise = jax.random.split(jax.random.PRNGKey(1), a.steps)

    def rollout(step):
        @jax.jit
        def run(d):
            def body(d, k):
                d = d.replace(ctrl=d.ctrl + 0.05 * jax.random.normal(k, d.ctrl.shape))
                return jax.vmap(lambda x: step(m, x))(d), None

            d, _ = jax.lax.scan(body, d, noise)
            return d.qpos, d.qvel

        t0 = time.time()
        compiled = run.lower(d0).compile()
        return compiled, time.time() - t0

    steps = {"plain": mjx.step, "armature": lambda m, d: physics.step(m, d, site_tendons=False),
             "fast": physics.step}
    compiled = {k: rollout(fn) for k, fn in steps.items()}
    out = {k: jax.block_until_ready(c(d0)) for k, (c, _) in compiled.items()}
    times = {k: [] for k in steps}
    for _ in range(a.repeats):
        for name, (fn, _) in compiled.items():
            t0 = time.time()
            jax.block_until_ready(fn(d0))
            times[name].append(time.time() - t0)
    sps = {k: a.num_envs * a.steps / min(v) for k, v in times.items()}
    qa, va = out["plain"]
    qb, vb = out["fast"]
    tendon_ms = tendon_kinematics(m, d0, a) if physics.site_only_tendons(m) else None
    return {"scene": scene, "nv": int(m.nv), "ntendon": int(m.ntendon), "shortcut": physics.zero_tendon_armature(m),
            "site_tendons": physics.site_only_tendons(m),
            "mjx_step_steps_per_s": sps["plain"], "armature_only_steps_per_s": sps["armature"],
            "physics_step_steps_per_s": sps["fast"], "speedup": sps["fast"] / sps["plain"],
            "speedup_over_armature_only": sps["fast"] / sps["armature"],
            "compile_s": {"mjx.step": compiled["plain"][1], "armature only": compiled["armature"][1],
                          "physics.step": compiled["fast"][1]},
            "max_abs_dqpos": float(jnp.abs(qa - qb).max()), "max_abs_dqvel": float(jnp.abs(va - vb).max()),
            "tendon_kinematics_ms": tendon_ms}


def tendon_kinematics(m, d0, a: Args) -> dict:
    """Milliseconds a call, for all ``--num-envs`` envs, of MJX's ``smooth.tendon`` and of
    ``envs.physics.site_tendon`` alone (best of ``--repeats``; ``--steps`` calls in one scan, the sites nudged
    each call so that none is hoisted out of the loop)."""
    from mujoco import mjx
    from mujoco.mjx._src import smooth

    from envs import physics

    d0 = jax.jit(jax.vmap(lambda x: smooth.com_pos(m, mjx.kinematics(m, x))))(d0)

    def time_it(fn):
        @jax.jit
        def run(d):
            def body(c, i):
                y = jax.vmap(lambda z: fn(m, z))(d.replace(site_xpos=d.site_xpos + 1e-6 * i))
                return c + y._impl.ten_J.sum() + y.ten_length.sum(), None

            return jax.lax.scan(body, 0.0, jnp.arange(float(a.steps)))[0]

        jax.block_until_ready(run(d0))
        best = float("inf")
        for _ in range(a.repeats):
            t0 = time.time()
            jax.block_until_ready(run(d0))
            best = min(best, time.time() - t0)
        return 1e3 * best / a.steps

    return {"mjx_tendon": time_it(smooth.tendon), "site_tendon": time_it(physics.site_tendon)}


def main(a: Args) -> list[dict]:
    for s in a.scenes:  # bad names stop before the first compile
        parse_scene(s)
    rows = [measure(s, a) for s in a.scenes]
    device = jax.devices()[0].device_kind
    print(f"\n{a.num_envs} envs × {a.steps} physics steps, {device}, {time.strftime('%Y-%m-%d')}\n")
    print("| scene | nv | tendons | shortcuts (armature, site tendons) | mjx.step steps/s | armature only steps/s "
          "| physics.step steps/s | speed-up over mjx.step / armature only | max abs Δqpos / Δqvel |")
    print("|---|---|---|---|---|---|---|---|---|")
    yes = {True: "yes", False: "no"}
    for r in rows:
        print(f"| {r['scene']} | {r['nv']} | {r['ntendon']} | {yes[r['shortcut']]}, {yes[r['site_tendons']]} | "
              f"{r['mjx_step_steps_per_s']:.0f} | {r['armature_only_steps_per_s']:.0f} | "
              f"{r['physics_step_steps_per_s']:.0f} | {r['speedup']:.2f}× / {r['speedup_over_armature_only']:.2f}× | "
              f"{r['max_abs_dqpos']:.1g} / {r['max_abs_dqvel']:.1g} |")
    for r in rows:
        if r["tendon_kinematics_ms"]:
            t = r["tendon_kinematics_ms"]
            ratio = t["mjx_tendon"] / t["site_tendon"]
            print(f"{r['scene']}: tendon kinematics alone, {a.num_envs} envs: MJX's smooth.tendon "
                  f"{t['mjx_tendon']:.3f} ms, site_tendon {t['site_tendon']:.3f} ms ({ratio:.2f}×)")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"device": device, "date": time.strftime("%Y-%m-%d"), "args": dataclasses.asdict(a),
                       "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
