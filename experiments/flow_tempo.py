"""How much timing error the flow-matching reward (eq. 4) tolerates, for a choice of its scale C.

The reward at step t compares the observed δ-flow with prior frame t (our time alignment, README). An agent that
performs the demonstrated motion late by d steps is compared with frames the demo reached earlier. This script
replays the scripted expert on the demos' own inits and priors (a `PriorBank` of a `gfrl build-demos` dataset),
late by `d` agent steps (zero actions for the first d steps, then the expert's phase clock shifted by d) and
optionally faster (`--speeds`: its phase clock runs s times as fast once it starts), and reports, per (delay,
speed), where eq. 5's flow term acts (subgoal held, not yet success):

- the expert's success rate (the late expert must still finish within the episode);
- the share of steps with the flow term active;
- the mean R_δ over those steps for each C in `--scales` (recomputed from the env's ‖T_R − T_G‖², eq. 4), 0 where
  the task's flow gate is closed (`--env-overrides flow_gate=lift`: the object on the table; the table gives the
  share of those steps with the gate open), so that it reads eq. 5's flow term over β on the subgoal's steps;
- the env's time-alignment diagnostic over the same steps (`flow/carry_*`, `gfrl_jax.flow.frame_match`): eq. 4's
  error at the aligned prior frame and at the best one, and how many frames ahead the best one lies. A late
  expert should read behind (< 0) and a fast one ahead (> 0), each with a small best-frame error: the reading
  that tells a training run's off-tempo carries from off-path ones.

    python experiments/flow_tempo.py --task pick_place --episodes 64 --delays 0 3 6 10 15
    python experiments/flow_tempo.py --task pouring --demos data/pouring_arm.npz
    python experiments/flow_tempo.py --task pick_place --time-alignment subgoal
    python experiments/flow_tempo.py --task pick_place --delays 0 10 --speeds 1 1.5 2
    python experiments/flow_tempo.py --task pick_place --delays 0 --carry-heights 0.16 0.1 0.07 \
        --time-alignment subgoal      # a carry lower than the demo's: off its path, what eq. 4 pays for it
    python experiments/flow_tempo.py --task pick_place --delays 0 --grasp-yaws 0 10 20 30 \
        --time-alignment subgoal      # fingers turned off the mug's faces: the mug turns in the hand
    python experiments/flow_tempo.py --task pouring --delays 0 --pour-tilts 80 60 40 0 \
        --time-alignment subgoal --rot-weight 0.001   # a shallower pour: what eq. 4 (with λ) still tells apart
    python experiments/flow_tempo.py --task pouring --delays 0 --carry-heights 0.16 0.1 0.045 \
        --env-overrides subgoal=grasp --time-alignment subgoal --rot-weight 0.001   # a drag (0.045) against lifts
    python experiments/flow_tempo.py --task pouring --delays 0 --carry-heights 0.16 0.1 0.045 \
        --env-overrides subgoal=grasp flow_gate=lift --time-alignment subgoal --rot-weight 0.02   # the drag unpaid

For PickNPlace and Pouring the table also gives the mug's turn over the carry steps (its rotation angle from the
reset about any axis, degrees, from the simulator), which eq. 2's rotation channel sees in projection, and its
mean height there (4.5 cm: resting on the table).

A C under which R_δ falls from ~1 at d = 0 to ~0 within a few steps asks the agent to match the demo's tempo
closely; a C under which it stays high at every delay rewards any motion alike.

The MetaWorld suite's experts are MetaWorld's stateless phase logic (no phase clock: `--delays` only, speed 1).
For them `--stall-after k` stops the hand k steps after the expert first reaches the subgoal (a zero
displacement, the expert's own grip: the object held where it is), the plateau a learning run can sit on; the
`return` columns (eq. 5's episode return at the paper's α, β, τ: success pays 1 a step, the flow term α + β R_δ)
then say by how much eq. 5 pays the expert more than the held-still agent:

    python experiments/flow_tempo.py --task assembly --delays 0 --stall-after -1 0 10 20 \
        --time-alignment subgoal --rot-weight 1 --scales 10000     # -1: no stall (the expert)
    python experiments/flow_tempo.py --task assembly --delays 0 --ring-hovers 0 2 5 10 \
        --time-alignment subgoal --rot-weight 1     # the ring carried to the peg and held over it, never dropped
    python experiments/flow_tempo.py --task assembly --delays 0 --carry-speeds 1 0.75 0.5 0.3 \
        --time-alignment subgoal --rot-weight 1     # a slower carry from the grasp on (the hand's steps scaled)
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import time
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from demo_conditioned import demos_path  # a sibling script: the dataset name of a run's env overrides


@dataclasses.dataclass(frozen=True)
class Args:
    task: str = "pick_place"
    demos: str = ""
    """A `gfrl build-demos` dataset (default: data/<task>_arm.npz, built with 64 demos if missing)."""
    episodes: int = 64
    delays: tuple[int, ...] = (0, 3, 6, 10, 15)
    """Agent steps by which the expert starts late."""
    speeds: tuple[float, ...] = (1.0,)
    """How fast the expert's phase clock runs once it starts (1: the demo's tempo; 2: every phase in half the
    steps, as far as the arm keeps up)."""
    carry_heights: tuple[float, ...] = ()
    """PickNPlace and Pouring: tcp heights (m) of the expert's lift and carry (the `carry_z` of
    `envs.experts.pick_place.expert` and `envs.experts.pouring.expert`, whose pour drops by as much); the demos'
    priors were made at 0.16 m, so a lower carry is off the demo's path, and 0.045 (the grasp height) drags the
    mug along the table. Empty: 0.16."""
    grasp_yaws: tuple[float, ...] = ()
    """PickNPlace only: degrees by which the expert's fingers are turned off the mug's faces before they close
    (`envs.experts.pick_place.expert`'s `grasp_yaw`), so that the grasp turns the mug in the hand. Empty: 0."""
    stall_after: tuple[int, ...] = ()
    """MetaWorld tasks only: agent steps after the expert's first subgoal step at which its hand stops (zero
    displacement, the expert's grip kept) for the rest of the episode; -1: never (the expert). Empty: -1."""
    peg_offsets: tuple[float, ...] = ()
    """Assembly only: cm by which the expert's drop point is moved along world y off the peg
    (`envs.experts.assembly.expert`'s `peg_offset`): the ring set down beside the peg, a near miss. Empty: 0."""
    carry_speeds: tuple[float, ...] = ()
    """MetaWorld tasks only: from the expert's first subgoal step on, its hand displacement (the action's xyz,
    after the expert's clip) is scaled by this, in (0, 1]: a slower carry along the expert's path (the grip
    kept). Empty: 1 (the expert)."""
    ring_hovers: tuple[float, ...] = ()
    """Assembly only: cm above the peg top at which the expert holds the ring instead of setting it on the peg
    (`envs.experts.assembly.expert`'s `ring_hover`): a ring carried to the peg and never dropped. Empty: the drop."""
    pour_tilts: tuple[float, ...] = ()
    """Pouring only: the tool tilt of the expert's pour in degrees (`envs.experts.pouring.expert`'s `tilt`; the
    demos' 80). Success needs the mug tilted > 60°. Empty: 80."""
    scales: tuple[float, ...] = (625.0, 2500.0, 10000.0)
    """Values of C (px²) to score the same rollouts with."""
    rot_weight: float = 1.0
    """λ on eq. 4's squared rotation error (`gfrl_jax.flow.flow_error2`; 1: the paper's); the R_δ columns use it,
    the error columns stay unweighted."""
    time_alignment: Literal["episode", "subgoal", "progress"] = "episode"
    """Which prior frame eq. 4 uses at step t: `episode` (frame t), `subgoal` (the prior replayed from the demo's
    first subgoal frame at the agent's first subgoal step; `gfrl_jax.flow.prior_frame`) or `progress` (from there,
    a pointer never behind that clock, running up to `--progress-window` frames a step ahead to the best fit;
    `gfrl_jax.flow.progress_candidates`)."""
    progress_window: int = 4
    """W of the `progress` alignment."""
    env_overrides: tuple[str, ...] = ()
    """`envs.make` overrides, ``field=value`` (e.g. ``subgoal=grasp``, under which a drag holds the subgoal and
    so gets eq. 5's flow term). The default dataset then is one built under them (`data/<task>_arm_<overrides>.npz`,
    64 demos if missing)."""
    seed: int = 0
    out: str = ""
    """Write the table's numbers as JSON here."""


def expert_replay_bank(task: str, demos: str, env_overrides: tuple[str, ...]
                       ) -> tuple[Any, dict[str, Any], str]:
    """The demos an expert replay runs on: ``(PriorBank of every demo of the dataset, the parsed env
    overrides, the dataset's path)``. The dataset is ``demos``, or the one `experiments/demo_conditioned.py`
    would use under ``env_overrides``, built with 64 demos if missing. A bad override stops first, naming the
    valid fields."""
    import envs
    from gfrl_jax.demos import build_demos, load_bank
    from gfrl_jax.run import parse_overrides

    overrides = parse_overrides(env_overrides)
    envs.config(task, **overrides)
    path = demos or demos_path(task, "arm", env_overrides) or os.path.join("data", f"{task}_arm.npz")
    if not os.path.exists(path):
        build_demos(task, 64, path, seed=0, batch=64, env_overrides=overrides)
    per_object = envs.config(task, **overrides).flow_objects == "each"
    bank, _ = load_bank(path, "all", overrides.get("num_keypoints"), per_object)  # the points the env tracks
    return bank, overrides, path


def main(a: Args) -> list[dict]:
    import envs
    from gfrl_jax import flow as gflow

    metaworld = a.task in envs.SUITES["metaworld"]
    if a.task not in envs.SUITES["im2flow2act"] and not metaworld:
        valid = ", ".join(envs.SUITES["im2flow2act"] + envs.SUITES["metaworld"])
        raise ValueError(f"--task must be one of {valid}; got {a.task!r}")
    if metaworld and any(v != 1.0 for v in a.speeds):
        raise ValueError(f"--speeds is for the Im2Flow2Act suite's phase-timed experts; {a.task}'s expert has no "
                         f"phase clock (speed 1 only), got {a.speeds}")
    if a.stall_after and not metaworld:
        raise ValueError(f"--stall-after is for the MetaWorld suite ({', '.join(envs.SUITES['metaworld'])}), "
                         f"got --task {a.task}")
    if a.carry_speeds and not metaworld:
        raise ValueError(f"--carry-speeds is for the MetaWorld suite ({', '.join(envs.SUITES['metaworld'])}), "
                         f"got --task {a.task}")
    if any(not 0.0 < v <= 1.0 for v in a.carry_speeds):
        raise ValueError(f"--carry-speeds must be in (0, 1], got {a.carry_speeds}")
    if a.peg_offsets and a.task != "assembly":
        raise ValueError(f"--peg-offsets is for --task assembly only, got --task {a.task}")
    if any(not -10.0 <= o <= 10.0 for o in a.peg_offsets):
        raise ValueError(f"--peg-offsets must be in [-10, 10] cm, got {a.peg_offsets}")
    if a.ring_hovers and a.task != "assembly":
        raise ValueError(f"--ring-hovers is for --task assembly only, got --task {a.task}")
    if any(not 0.0 <= r <= 20.0 for r in a.ring_hovers):
        raise ValueError(f"--ring-hovers must be in [0, 20] cm, got {a.ring_hovers}")
    if any(k < -1 for k in a.stall_after):
        raise ValueError(f"--stall-after must be >= 0 steps, or -1 for no stall; got {a.stall_after}")
    if any(d < 0 for d in a.delays) or any(c <= 0 for c in a.scales) or a.rot_weight < 0:
        raise ValueError("--delays and --rot-weight must be >= 0 and --scales > 0")
    if any(v <= 0 for v in a.speeds):
        raise ValueError(f"--speeds must be > 0, got {a.speeds}")
    if a.grasp_yaws and a.task != "pick_place":
        raise ValueError(f"--grasp-yaws is for --task pick_place only, got --task {a.task}")
    if a.carry_heights and a.task not in ("pick_place", "pouring"):
        raise ValueError(f"--carry-heights is for --task pick_place or pouring, got --task {a.task}")
    if a.pour_tilts and a.task != "pouring":
        raise ValueError(f"--pour-tilts is for --task pouring only, got --task {a.task}")
    if any(not 0.0 <= x <= 90.0 for x in a.pour_tilts):
        raise ValueError(f"--pour-tilts must be in [0, 90] degrees, got {a.pour_tilts}")
    if any(not -45.0 <= y <= 45.0 for y in a.grasp_yaws):
        raise ValueError(f"--grasp-yaws must be in [-45, 45] degrees (the mug's faces repeat every 90), "
                         f"got {a.grasp_yaws}")
    if any(not 0.045 <= h <= 0.3 for h in a.carry_heights):
        raise ValueError(f"--carry-heights must be in [0.045, 0.3] m (0.045: the grasp height, where the mug's "
                         f"centre rests), got {a.carry_heights}")
    bank, overrides, path = expert_replay_bank(a.task, a.demos, a.env_overrides)
    env = envs.make(a.task, time_alignment=a.time_alignment, progress_window=a.progress_window,
                    rot_weight=a.rot_weight, **overrides).with_bank(bank)
    horizon = env.episode_length
    from envs.experts import assembly as asm_expert
    from envs.experts import pick_place as pp_expert
    from envs.experts import pouring as pour_expert

    heights = a.carry_heights or (pp_expert.HOVER_Z,)
    yaws = a.grasp_yaws or (0.0,)
    tilts = a.pour_tilts or (float(np.rad2deg(pour_expert.TILT_GOAL)),)
    stalls = a.stall_after or (-1,)
    offsets = a.peg_offsets or (0.0,)
    hovers = a.ring_hovers or (-1.0,)  # -1: no hover (the expert's drop)
    carries = a.carry_speeds or (1.0,)
    asm = a.task == "assembly"
    never = horizon + 1  # a first-subgoal step that never comes

    pp, pour = a.task == "pick_place", a.task == "pouring"  # the expert knobs of the task (others: None)

    def mug_rot(s):
        """``[3, 3]`` the mug's orientation (the identity for tasks without a mug, whose turn reads 0)."""
        return env.mug_pose(s.pipeline_state)[1] if pp or pour else jnp.eye(3)

    def mug_z(s):
        """The mug centre's height (m; resting on the table it is 0.045); Assembly: the ring centre's height over
        the peg top (negative once on the peg); 0 for the other tasks."""
        if asm:
            return env.ring_centre(s.pipeline_state)[2] - env.goal(s.info)[2]
        return env.mug_pose(s.pipeline_state)[0][2] if pp or pour else jnp.float32(0.0)

    def mug_turn(s, rot0):
        """The mug's rotation angle from its reset orientation ``rot0 [3, 3]`` (rad)."""
        return jnp.arccos(jnp.clip(0.5 * (jnp.trace(mug_rot(s) @ rot0.T) - 1.0), -1.0, 1.0))

    @jax.jit
    def rollout(keys, delay, speed, height, yaw, tilt, stall, offset, hover, carry_speed):
        if pp:
            policy = pp_expert.expert(env, carry_z=height, grasp_yaw=jnp.deg2rad(yaw))
        elif pour:
            policy = pour_expert.expert(env, tilt=jnp.deg2rad(tilt), carry_z=height)
        elif asm:
            policy = asm_expert.expert(env, peg_offset=offset / 100.0, ring_hover=hover / 100.0)
        else:
            policy = envs.scripted_expert(env)

        def one(key):
            k_reset, k_act = jax.random.split(key)
            state = env.reset(k_reset)
            rot0 = mug_rot(state)

            def body(carry, k):
                s, t_sub = carry
                clock = jnp.floor((s.info["step"] - delay) * speed).astype(jnp.int32)
                late = s.replace(info={**s.info, "step": clock})
                act = jnp.where(s.info["step"] >= delay, policy(late, k), 0.0)
                if metaworld:  # [dx, dy, dz, grip]: a stalled hand keeps its place and the expert's grip
                    still = (stall >= 0) & (s.info["step"] >= t_sub + jnp.maximum(stall, 0))
                    act = jnp.where(s.info["step"] >= t_sub, act.at[:3].multiply(carry_speed), act)
                    act = jnp.where(still, act.at[:3].set(0.0), act)
                s = env.step(s, act)
                m = s.metrics
                t_sub = jnp.where((m["subgoal"] > 0.5) & (t_sub == never), s.info["step"], t_sub)
                turn = mug_turn(s, rot0)
                diag = jnp.stack([m["flow/carry_err_aligned"], m["flow/carry_err_best"], m["flow/carry_offset"],
                                  m["flow/carry_err_tr"], m["flow/carry_err_rot"], jnp.rad2deg(turn),
                                  100.0 * mug_z(s)])
                stage = jnp.stack([m["d_grip"], m["subgoal"], m["success"]])
                return (s, t_sub), (m["subgoal"] * (1.0 - m["success"]), m["flow_err2"], m["flow_gate"], diag, stage)

            (state, _), (active, err2, gate, diag, stage) = jax.lax.scan(body, (state, jnp.int32(never)),
                                                                         jax.random.split(k_act, horizon))
            return state.metrics["episode_success"], active, err2, gate, diag, stage

        return jax.vmap(one)(keys)

    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.episodes)
    rows = []
    t0 = time.time()
    for h, y, p, o, r_h, cs, k, d, v in itertools.product(heights, yaws, tilts, offsets, hovers, carries, stalls,
                                                          a.delays, a.speeds):
        success, active, err2, gate, diag, stage = (np.asarray(x) for x in rollout(
            keys, jnp.int32(d), jnp.float32(v), jnp.float32(h), jnp.float32(y), jnp.float32(p), jnp.int32(k),
            jnp.float32(o), jnp.float32(r_h), jnp.float32(cs)))
        on = active > 0.5
        row = {"carry_height": float(h) if pp or pour else None, "grasp_yaw": float(y) if pp else None,
               "pour_tilt": float(p) if pour else None, "stall_after": int(k) if metaworld else None,
               "peg_offset": float(o) if asm else None, "ring_hover": float(r_h) if asm and r_h >= 0 else None,
               "carry_speed": float(cs) if metaworld else None,
               "delay": int(d), "speed": float(v),
               "success": float(success.mean()), "active_steps": float(on.mean()),
               "gate_open": float(gate[on].mean()) if on.any() else float("nan")}
        for c in a.scales:
            r = gate * np.asarray(gflow.reward_from_error2(err2, c))  # eq. 4's R_δ where the gate is open, else 0
            row[f"r_delta_C{c:g}"] = float(r[on].mean()) if on.any() else float("nan")
            # eq. 5 summed over the episode (undiscounted), the paper's α, β, τ
            reward = gflow.hybrid_reward(stage[..., 0], stage[..., 1] > 0.5, stage[..., 2] > 0.5, r)
            row[f"return_C{c:g}"] = float(np.asarray(reward).sum(axis=1).mean())
        # each logged × carry (the env's carry: the flow term acting, gate open; the turn is not logged so, but is
        # read on the same steps): read on the carry steps
        carry = on & (gate > 0.5)
        for i, name in enumerate(("err_aligned", "err_best", "offset", "err_tr", "err_rot", "mug_turn_deg",
                                  "mug_z_cm")):
            row[name] = float(diag[..., i][carry].mean()) if carry.any() else float("nan")
        rows.append(row)
    head = ("| carry height (m) | grasp yaw (°) | pour tilt (°) | peg offset (cm) | ring hover (cm) "
            "| carry speed | stall after (steps) "
            "| delay (steps) | speed "
            "| expert success % | flow term active, % of steps | flow gate open, % of those | ") + (
        " | ".join(f"mean R_δ / eq. 5 return, C = {c:g} px²" for c in a.scales))
    head += (" | error at aligned frame | at best frame | best frame ahead by | aligned error: translation (px)"
             " | rotation (px²) | mug turn (°) | mug height (cm; Assembly: ring over the peg top) |")
    window = f" (window {a.progress_window})" if a.time_alignment == "progress" else ""
    print(f"{a.task}, {a.episodes} episodes, time alignment {a.time_alignment}{window}, λ = {a.rot_weight:g}, "
          f"{jax.devices()[0].device_kind}, {time.time() - t0:.0f} s")
    print(head)
    print("|---|---|---|---|---|---|---|---|---|---|---|---|" + "---|" * (len(a.scales) + 7))
    for r in rows:
        knobs = " | ".join("–" if r[k] is None else ("none" if k == "stall_after" and r[k] < 0 else f"{r[k]:{f}}")
                           for k, f in (("carry_height", ".3g"), ("grasp_yaw", "g"), ("pour_tilt", "g"),
                                        ("peg_offset", "g"), ("ring_hover", "g"), ("carry_speed", "g"),
                                        ("stall_after", "d")))
        print(f"| {knobs} | {r['delay']} | {r['speed']:g} | {100 * r['success']:.1f} | "
              f"{100 * r['active_steps']:.1f} | {100 * r['gate_open']:.1f} | "
              + " | ".join(f"{r[f'r_delta_C{c:g}']:.3f} / {r[f'return_C{c:g}']:.1f}" for c in a.scales)
              + f" | {r['err_aligned']:.1f} | {r['err_best']:.1f} | {r['offset']:+.1f} | {r['err_tr']:.1f}"
              f" | {r['err_rot']:.1f} | {r['mug_turn_deg']:.1f} | {r['mug_z_cm']:.1f} |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"task": a.task, "episodes": a.episodes, "time_alignment": a.time_alignment,
                       "rot_weight": a.rot_weight, "progress_window": a.progress_window,
                       "env_overrides": list(a.env_overrides), "demos": path,
                       "date": time.strftime("%Y-%m-%d"), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
