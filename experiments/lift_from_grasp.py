"""From a grasp, does exploration noise lift the mug, and what does eq. 4 pay for it? (issue 3, Pouring)

On the H100 Pouring's agents learned the grasp under ``subgoal="grasp"`` and then dragged the mug along the table
(RESULTS.md, issue 3), while PickNPlace's learned to lift it. This script asks what exploration finds after the
grasp. The scripted expert drives each episode (the demos' own inits and priors, a `gfrl build-demos` dataset as in
`experiments/flow_tempo.py`) until eq. 5's subgoal first holds; from the next step on, the action is "hold"
(no motion, the gripper commanded closed: the last action entry +1) plus AR(1)-correlated Gaussian noise on every
entry (ρ = `--noise-corr`, stationary std from `--stds`: the agent's exploration under the `h100` preset), clipped
to [−1, 1]. Per std it reports:

- the episodes that reached the grasp (the expert's part);
- grasp retention: the share of the post-grasp steps with the subgoal still held;
- the share of episodes whose mug rose ≥ 2, 5 and 10 cm above its resting height at some post-grasp step with the
  subgoal held, and the mean of the episodes' highest such lift (cm);
- the mean R_δ (eq. 4, recomputed from the env's ‖T_R − T_G‖² for each C of `--scales`) over the post-grasp steps
  with the subgoal held, for all of them and for those with the mug ≥ 5 cm up (what a lift earns against a hold),
  0 where the task's flow gate is closed (`--env-overrides subgoal=grasp flow_gate=lift`: the mug under 2 cm up);
- the demos' own pace after their grasp (:func:`demo_pace`): how soon the prior runs away from a mug that waits.

    python experiments/lift_from_grasp.py --task pouring --stds 0 0.25 0.5
    python experiments/lift_from_grasp.py --task pick_place --stds 0 0.5 --out lift_pick_place.json
    python experiments/lift_from_grasp.py --task pouring --env-overrides subgoal=grasp flow_gate=lift --rot-weight 0.02

A lift that noise finds often, and that eq. 4 pays more than the hold, is a gradient the agent can climb; one it
finds rarely, or pays no more, is not.
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from flow_tempo import expert_replay_bank  # a sibling script: the demos an expert replay runs on

from gfrl_jax import flow as gflow

LIFTS_CM = (2.0, 5.0, 10.0)
"""Lift thresholds reported (cm above the mug's resting height)."""
PACE_STEPS = (5, 10, 15, 20, 30)
"""Steps after the demos' grasp at which their carry's image displacement is reported (:func:`demo_pace`)."""


@dataclasses.dataclass(frozen=True)
class Args:
    task: str = "pouring"
    """A mug task: pouring or pick_place."""
    stds: tuple[float, ...] = (0.0, 0.25, 0.5)
    """Stationary std of the post-grasp noise (0: hold still)."""
    noise_corr: float = 0.9
    """AR(1) ρ of the noise (the h100 preset's `explore_noise_corr`); 0: i.i.d."""
    scales: tuple[float, ...] = (2500.0, 10000.0)
    """C of eq. 4 (px²) to report R_δ for."""
    episodes: int = 64
    env_overrides: tuple[str, ...] = ("subgoal=grasp",)
    """`envs.make` overrides, ``field=value`` (the demos dataset is the one built under them)."""
    demos: str = ""
    """A `gfrl build-demos` dataset (default: the one `experiments/demo_conditioned.py` would use; built with 64
    demos if missing)."""
    rot_weight: float = 0.001
    time_alignment: str = "subgoal"
    seed: int = 0
    out: str = ""
    """Optional JSON path."""


def demo_pace(path: str, offsets: tuple[int, ...] = PACE_STEPS) -> dict[int, float]:
    """How fast the demos carry after their grasp: the mean keypoint's image displacement from the first frame
    (px), ``offsets`` agent steps after each demo's first subgoal frame (``subgoal_t``), averaged over the
    demos. Points without a finite image position are left out."""
    d = np.load(path)
    xy = d["flow"][..., :2].astype(np.float64)  # [D, T, N, 2]
    xy[~np.isfinite(xy) | (np.abs(xy) > 1e4)] = np.nan
    disp = np.linalg.norm(np.nanmean(xy, axis=2) - np.nanmean(xy[:, :1], axis=2), axis=-1)  # [D, T]
    last = xy.shape[1] - 1
    return {k: float(np.nanmean([disp[i, min(int(t) + k, last)] for i, t in enumerate(d["subgoal_t"])]))
            for k in offsets}


def check_args(a: Args) -> None:
    """Stops on bad input, naming what is valid."""
    if a.task not in ("pouring", "pick_place"):
        raise ValueError(f"--task must be a mug task, pouring or pick_place; got {a.task!r}")
    if not a.stds or any(s < 0 for s in a.stds):
        raise ValueError(f"--stds must be one or more numbers >= 0, got {a.stds}")
    if not 0.0 <= a.noise_corr < 1.0:
        raise ValueError(f"--noise-corr must be in [0, 1), got {a.noise_corr}")
    if not a.scales or any(c <= 0 for c in a.scales):
        raise ValueError(f"--scales must be one or more numbers > 0, got {a.scales}")
    if a.episodes < 1 or a.rot_weight < 0:
        raise ValueError("--episodes must be >= 1 and --rot-weight >= 0")


def main(a: Args) -> list[dict]:
    import envs
    from envs.mug import MUG_HALF

    check_args(a)
    bank, overrides, path = expert_replay_bank(a.task, a.demos, a.env_overrides)
    env = envs.make(a.task, time_alignment=a.time_alignment, rot_weight=a.rot_weight, **overrides).with_bank(bank)
    expert = envs.scripted_expert(env)
    horizon, n_act = env.episode_length, env.action_size
    hold = jnp.zeros(n_act).at[-1].set(1.0)

    @jax.jit
    def rollout(keys, std):
        rho = jnp.float32(a.noise_corr)
        innov = std * jnp.sqrt(1.0 - rho ** 2)

        def one(key):
            k_reset, k0, k_act = jax.random.split(key, 3)
            state = env.reset(k_reset)

            def body(carry, k):
                s, noise, grasped = carry
                k_exp, k_noise = jax.random.split(k)
                noise = rho * noise + innov * jax.random.normal(k_noise, (n_act,))
                act = jnp.where(grasped, jnp.clip(hold + noise, -1.0, 1.0), expert(s, k_exp))
                s = env.step(s, act)
                m = s.metrics
                lift = env.mug_pose(s.pipeline_state)[0][2] - MUG_HALF[2]
                out = (grasped, m["subgoal"] > 0.5, m["success"] > 0.5, lift, m["flow_err2"], m["flow_gate"])
                return (s, noise, grasped | (m["subgoal"] > 0.5)), out

            noise0 = std * jax.random.normal(k0, (n_act,))
            _, outs = jax.lax.scan(body, (state, noise0, jnp.bool_(False)), jax.random.split(k_act, horizon))
            return outs

        return jax.vmap(one)(keys)

    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.episodes)
    rows = []
    t0 = time.time()
    for std in a.stds:
        after, held, success, lift, err2, gate = (np.asarray(x) for x in rollout(keys, jnp.float32(std)))
        on = after & held & ~success  # post-grasp steps where eq. 5's flow term acts
        lifted_cm = np.where(on, 100.0 * lift, -np.inf).max(axis=1)  # [E] highest lift while held
        reached = after.any(axis=1)
        row = {"std": float(std), "grasp_reached": float(reached.mean()),
               "retention": float(held[after].mean()) if after.any() else float("nan"),
               "success": float(success.any(axis=1).mean()),
               "mean_max_lift_cm": float(lifted_cm[reached & np.isfinite(lifted_cm)].mean())
               if np.isfinite(lifted_cm).any() else float("nan")}
        for h in LIFTS_CM:
            row[f"lifted_{h:g}cm"] = float((lifted_cm >= h).mean())
        up = on & (100.0 * lift >= 5.0)
        for c in a.scales:
            r = gate * np.asarray(gflow.reward_from_error2(err2, c))  # 0 where the flow gate is closed (flow_gate=lift)
            row[f"r_delta_C{c:g}"] = float(r[on].mean()) if on.any() else float("nan")
            row[f"r_delta_C{c:g}_up5cm"] = float(r[up].mean()) if up.any() else float("nan")
        rows.append(row)
    wall = time.time() - t0
    where = f"{a.episodes} episodes, ρ = {a.noise_corr}, {' '.join(a.env_overrides)}, λ = {a.rot_weight}, " \
            f"{jax.devices()[0].device_kind}, {wall:.0f} s"
    lifts = " | ".join(f"lifted ≥ {h:g} cm, % of episodes" for h in LIFTS_CM)
    scales = " | ".join(f"R_δ C = {c:g}: held / ≥ 5 cm up" for c in a.scales)
    print(f"{a.task} after the expert's grasp, hold + noise ({where})\n")
    print(f"| noise std | grasp reached % | retention % | {lifts} | mean highest lift (cm) | {scales} |")
    print("|" + "---|" * (5 + len(LIFTS_CM) + len(a.scales)))
    for r in rows:
        cells = [f"{r['std']:g}", f"{100 * r['grasp_reached']:.1f}", f"{100 * r['retention']:.1f}"]
        cells += [f"{100 * r[f'lifted_{h:g}cm']:.1f}" for h in LIFTS_CM]
        cells.append(f"{r['mean_max_lift_cm']:.1f}")
        cells += [f"{r[f'r_delta_C{c:g}']:.3f} / {r[f'r_delta_C{c:g}_up5cm']:.3f}" for c in a.scales]
        print("| " + " | ".join(cells) + " |")
    pace = demo_pace(path)
    print("\nThe demos' pace after their grasp (mean keypoint's image displacement from the first frame, px): "
          + ", ".join(f"{v:.0f} at +{k}" for k, v in pace.items()))
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"task": a.task, "args": dataclasses.asdict(a), "rows": rows, "demo_pace_px": pace,
                       "wall_s": round(wall, 1),
                       "device": jax.devices()[0].device_kind,
                       "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
