"""How often eq. 5's subgoal and success tests hold by chance under exploration noise (issue 3, Pouring).

    python experiments/subgoal_events.py --task pouring --num-envs 64 --episodes 8
    python experiments/subgoal_events.py --task pick_place --subgoals lift grasp --out events.json
    python experiments/subgoal_events.py --task pouring --policy hover --std 0.4   # a policy that learned the approach

Rolls out AR(1)-correlated Gaussian actions (clipped to [−1, 1]; ρ = `--noise-corr`, stationary std `--std`: the
agent's early exploration under the `h100` preset), either alone (`--policy noise`) or added to a policy that has
learned the approach and nothing else (`--policy hover`, mug tasks: the tcp driven to the mug's centre, privileged,
no rotation, the gripper commanded open: where the H100 Pouring runs stalled), and counts, per test, the share of
agent steps at which it holds and the share of episodes in which it held at some step (with `--env-overrides
grasp_max_tilt_deg=...` also the `tipped` latch: the share of steps after, and of episodes with, a tipping). Every
subgoal test of `--subgoals` is evaluated on the same trajectories (the test does not change the physics), next to
the task's success test. A subgoal that never holds by chance gives the agent nothing to learn from before it
grasps; a success that holds by chance (as PickNPlace's pick-and-drop) does.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    task: str = "pouring"
    """A task with a ``subgoal`` setting (pick_place, pouring, opening)."""
    subgoals: tuple[str, ...] = ("lift", "grasp")
    """Subgoal tests to count (the task config's ``subgoal`` values); empty: the task's own test alone (for a task
    without a ``subgoal`` setting, e.g. pivoting)."""
    num_envs: int = 64
    episodes: int = 8
    """Episodes per env."""
    noise_corr: float = 0.9
    """AR(1) ρ of the actions (the h100 preset's `explore_noise_corr`); 0: i.i.d."""
    std: float = 1.0
    """Stationary standard deviation of the actions before clipping."""
    policy: str = "noise"
    """noise (the actions are the noise) or hover (the noise added to the approach-only policy; mug tasks)."""
    seed: int = 0
    env_overrides: tuple[str, ...] = ()
    """`envs.make` overrides for every test's env, as `gfrl train --env-overrides` (e.g. ``grasp_max_tilt_deg=30``:
    then the episodes' ``"tipped"`` latch is counted too, as a row of its own)."""
    out: str = ""
    """Optional JSON path."""


def main(a: Args) -> dict:
    import envs

    if a.task not in envs.TASKS:
        raise ValueError(f"unknown task {a.task!r}; valid tasks: {', '.join(envs.TASKS)}")
    if not 0.0 <= a.noise_corr < 1.0:
        raise ValueError(f"--noise-corr must be in [0, 1), got {a.noise_corr}")
    if not a.std > 0 or a.num_envs < 1 or a.episodes < 1:
        raise ValueError("--std must be > 0, --num-envs and --episodes >= 1")
    if a.policy not in ("noise", "hover"):
        raise ValueError(f"--policy must be noise or hover, got {a.policy!r}")
    names = a.subgoals or ("default",)
    # a bad value stops here, naming the valid ones
    from gfrl_jax.run import parse_overrides

    over = parse_overrides(a.env_overrides)
    tests = ([envs.make(a.task, **{**over, "subgoal": s}) for s in a.subgoals] if a.subgoals
             else [envs.make(a.task, **over)])
    env = tests[0]
    if a.policy == "hover" and not hasattr(env, "mug_pose"):
        raise ValueError(f"--policy hover needs a mug task (pick_place, pouring), got {a.task!r}")
    horizon, n_act = env.episode_length, env.action_size
    rho, innov = a.noise_corr, a.std * math.sqrt(1.0 - a.noise_corr ** 2)

    def episode(key):
        k0, k1, k2 = jax.random.split(key, 3)
        state = env.reset(k0)

        def body(carry, k):
            state, a_prev = carry
            noise = rho * a_prev + innov * jax.random.normal(k, (n_act,))
            act = noise
            if a.policy == "hover":  # tcp to the mug centre in one step where it can, no turn, fingers open
                d = state.pipeline_state
                to_mug = env.mug_pose(d)[0] - d.site_xpos[env.tcp_id]
                mean = jnp.concatenate([jnp.clip(to_mug / env.config.pos_scale, -1.0, 1.0), jnp.zeros(3),
                                        -jnp.ones(1)])
                act = mean + noise
            state = env.step(state, jnp.clip(act, -1.0, 1.0))
            d = state.pipeline_state
            subs = jnp.stack([t.task_metrics(d, state.info)[1] for t in tests])
            return (state, noise), (subs, state.metrics["success"], state.info.get("tipped", jnp.zeros(())))

        a0 = a.std * jax.random.normal(k1, (n_act,))
        _, (subs, succ, tipped) = jax.lax.scan(body, (state, a0), jax.random.split(k2, horizon))
        return subs, succ, tipped  # [H, S], [H], [H]

    run = jax.jit(jax.vmap(episode))
    t0 = time.time()
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.episodes * a.num_envs).reshape(a.episodes, a.num_envs, 2)
    subs, succ, tipped = [], [], []
    for i in range(a.episodes):
        s, c, tip = run(keys[i])
        subs.append(np.asarray(s))
        succ.append(np.asarray(c))
        tipped.append(np.asarray(tip))
    wall = time.time() - t0
    subs = np.concatenate(subs)  # [E, H, S]
    succ = np.concatenate(succ)  # [E, H]
    tipped = np.concatenate(tipped)  # [E, H]
    steps = subs.shape[0] * subs.shape[1]
    rows = {s: {"step_share": float(subs[..., i].mean()), "episode_share": float(subs[..., i].max(1).mean())}
            for i, s in enumerate(names)}
    rows["success"] = {"step_share": float(succ.mean()), "episode_share": float(succ.max(1).mean())}
    if "tipped" in jax.eval_shape(env.reset, jax.random.PRNGKey(0)).info:  # the latch of `grasp_tilt_latch`
        rows["tipped"] = {"step_share": float(tipped.mean()), "episode_share": float(tipped.max(1).mean())}
    where = f"{wall:.0f} s on {jax.devices()[0].device_kind}"
    print(f"| task | test | agent steps | share of steps holding | share of episodes holding at some step |  "
          f"({a.task}, policy {a.policy}, AR(1) ρ = {a.noise_corr}, std {a.std}, {where})")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        label = name if name in ("success", "tipped") else f"subgoal={name}"
        print(f"| {a.task} | {label} | {steps} | {r['step_share']:.2e} | {r['episode_share']:.3f} |")
    out = {"task": a.task, "env_overrides": list(a.env_overrides), "policy": a.policy, "noise_corr": a.noise_corr,
           "std": a.std, "num_envs": a.num_envs,
           "episodes": a.episodes, "agent_steps": steps, "seed": a.seed, "tests": rows, "wall_s": round(wall, 1),
           "device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=2)
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
