"""What `grasp_max_tilt_deg` would have paid in saved rollouts of the mug tasks (issue 3, Pouring's toppled-mug
grasp; `envs.arm_env.GraspTaskConfig`).

    python experiments/upright_grasp.py results/*pouring*subgoal-grasp*/rollout_*.npz --limit 30 --out upright.json

For each rollout (`gfrl render --rollout-out` or `experiments/demo_conditioned.py --rollout`: the scene's qpos
per step and the env's metrics) it rebuilds the task's scene on the host (MuJoCo, no JAX program), runs
`mj_forward` on every step and takes the mug's lift above its rest (its centre's height less `MUG_HALF[2]`, as
the env's) and its tilt (its body z axis against the world's up). The option's subgoal is the recorded one
(`subgoal` metric, the rollout's own settings) and `upright_or_lifted` (`grasp_tilt_lift`: `--tilt-lift`), the
same conjunction the env computes, so the table gives, per rollout: the steps at which the recorded subgoal
held, those it keeps under each `--limit` with the test at each step alone (`grasp_tilt_latch=False`) and with
the episode's latch (the default: none after the mug first stood tilted past the limit below `--tilt-lift`), the
largest tilt while held below `--tilt-lift`, and whether the mug was ever lifted past it while held. The rollout
itself would change under the new reward; this measures only which of the recorded grasps it would stop paying.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    rollouts: tyro.conf.Positional[tuple[str, ...]]
    """Rollout `.npz` files of a mug task (pick_place or pouring)."""
    limit: tuple[float, ...] = (30.0,)
    """`grasp_max_tilt_deg` values to apply (degrees, > 0)."""
    tilt_lift: float = 0.05
    """`grasp_tilt_lift` (m): the lift above its rest from which the mug may tilt."""
    out: str = ""
    """Optional JSON path."""


def rollout_rows(path: str, limits: tuple[float, ...], tilt_lift: float = 0.05) -> dict:
    """One rollout's lift, tilt and subgoal per step, and the counts of the module docstring."""
    import jax.numpy as jnp
    import mujoco

    import envs
    from envs import mug
    from envs.arm_env import upright_or_lifted
    from gfrl_jax.render import load_rollout

    r = load_rollout(path)
    if r["task"] not in ("pick_place", "pouring"):
        raise ValueError(f"{path}: a mug task's rollout (pick_place or pouring), got {r['task']!r}")
    env = envs.make(r["task"], **r["env_overrides"])
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    body = m.body(mug.MUG_BODY).id
    qpos = np.asarray(r["poses"]["qpos"])
    if "subgoal" not in r["metrics"]:
        return {"rollout": path, "skipped": "no subgoal metric (a rollout saved before metrics were)"}
    held = np.asarray(r["metrics"]["subgoal"]) > 0.5
    lift, up_z = [], []
    for t in range(qpos.shape[0]):
        d.qpos[:] = qpos[t]
        mujoco.mj_forward(m, d)
        lift.append(float(d.xpos[body][2]) - mug.MUG_HALF[2])
        up_z.append(float(d.xmat[body].reshape(3, 3)[2, 2]))
    lift, up_z = np.asarray(lift), np.asarray(up_z)
    tilt = np.degrees(np.arccos(np.clip(up_z, -1.0, 1.0)))
    down = lift < tilt_lift
    kept, kept_latched = {}, {}
    for lim in limits:
        cfg = dataclasses.replace(env.config, grasp_max_tilt_deg=lim, grasp_tilt_lift=tilt_lift)
        ok = np.asarray(upright_or_lifted(cfg, jnp.asarray(lift), jnp.asarray(up_z)))
        tipped = np.maximum.accumulate(~ok)  # `grasp_tilt_latch`: tipped while down at this step or before
        kept[f"{lim:g}"] = int((held & ok).sum())
        kept_latched[f"{lim:g}"] = int((held & ok & ~tipped).sum())
    return {"rollout": path, "task": r["task"], "member": r.get("member"), "success": bool(r.get("success")),
            "steps": int(held.size), "held": int(held.sum()), "kept": kept, "kept_latched": kept_latched,
            "max_tilt_held_low_deg": round(float(tilt[held & down].max()), 1) if (held & down).any() else None,
            "max_tilt_deg": round(float(tilt.max()), 1), "max_lift_cm": round(100 * float(lift.max()), 1),
            "raised_while_held": bool((held & ~down).any())}


def main(a: Args) -> list[dict]:
    if not a.rollouts:
        raise ValueError("give one or more rollout .npz files")
    if not a.limit or min(a.limit) <= 0:
        raise ValueError(f"--limit values must be > 0 degrees, got {a.limit}")
    if not a.tilt_lift > 0:
        raise ValueError(f"--tilt-lift must be > 0 m, got {a.tilt_lift}")
    rows = [rollout_rows(p, a.limit, a.tilt_lift) for p in a.rollouts]
    for row in rows:
        if "skipped" in row:
            print(f"skipped {row['rollout']}: {row['skipped']}")
    rows = [row for row in rows if "skipped" not in row]
    heads = " | ".join(f"kept at {lim:g}° (latched)" for lim in a.limit)
    print(f"| rollout | success | steps held | {heads} | max tilt held below {100 * a.tilt_lift:g} cm (°) | "
          f"max tilt (°) | max lift (cm) | held above {100 * a.tilt_lift:g} cm |")
    print("|---|---|---|" + "---|" * len(a.limit) + "---|---|---|---|")
    for row in rows:
        kept = " | ".join(f"{row['kept'][f'{lim:g}']} ({row['kept_latched'][f'{lim:g}']})" for lim in a.limit)
        print(f"| {row['rollout']} | {row['success']} | {row['held']} | {kept} | {row['max_tilt_held_low_deg']} | "
              f"{row['max_tilt_deg']} | {row['max_lift_cm']} | {row['raised_while_held']} |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"limits": list(a.limit), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
