"""Eq. 5 of a saved rollout's states, scored again under other reward settings (any task; CPU is enough).

    python experiments/replay_reward.py \
        results/h100_2026-12-25_stick_pull_genflowrl_tracked-stick_12.3M/rollout_genflowrl.npz \
        --demos data/stick_pull_arm.npz --own-demos data/stick_pull_arm_tracked-stick.npz \
        --settings tracked=stick_thermos "tracked=stick_thermos flow_objects=each" --expert

A trained policy learns what its reward pays; this asks what another reward would have paid the same behaviour.
The rollout's recorded states (``qpos``, mocap) are set one step at a time into an env built with the rollout's
env overrides plus a setting's (``field=value`` words, `gfrl train --env-overrides`), after ``mjx.forward``, and
:meth:`envs.flow_env.FlowTaskEnv.advance` scores them: the keypoints tracked, eqs. 4–5, the latches. The episode
starts from held-out demo ``demo_index`` of ``--demos`` (the rollout's own; its initial state is checked against
the rollout's), with that demo's prior and keypoints, so a setting may track other objects than the run did
(StickPull's ``tracked``), provided the dataset was built with them.

The first row replays the rollout under its own overrides (no setting): its return should match the recorded
one, up to the velocities the replay sets to 0 (a check of the replay itself). ``--expert`` adds, per setting,
the scripted expert's own episode on the same demo, stepped in the env: what the reward pays doing the task.
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import tyro
from rollout_metrics import joint_rows, joint_slices  # experiments/rollout_metrics.py (this script's folder)


@dataclasses.dataclass(frozen=True)
class Args:
    rollout: tyro.conf.Positional[str]
    """A rollout `.npz` with per-step metrics (`demo_conditioned.py --rollout`, `gfrl render --rollout-out`)."""
    demos: str
    """The demo dataset whose held-out demo `demo_index` the rollout ran on (same task, same inits: a dataset
    built as the run's was, e.g. by `gfrl_jax.demos.build_demos(task, 2048, path, seed=0)`)."""
    own_demos: str = ""
    """The dataset of the first row, the rollout under its own overrides ("": `--demos`); a run whose overrides
    change the dataset (StickPull's ``tracked``) was trained on one of its own."""
    settings: tuple[str, ...] = ()
    """Reward settings to score the rollout under, each one string of space-separated `field=value` env overrides
    over the rollout's own (e.g. ``"tracked=stick_thermos flow_objects=each"``)."""
    split: str = "heldout"
    """Which split of `--demos` `demo_index` counts in (the rollouts of `gfrl_jax.render` use held-out demos)."""
    expert: bool = False
    """Also step the scripted expert on the same demo under each setting."""
    atol: float = 2e-3
    """Largest difference (m) between the rollout's first qpos and the demo's reset state that counts as the same
    initial state."""
    joints: tuple[str, ...] = ()
    """Joints of the task's scene whose positions at the last step to add as columns, for the rollout and the
    expert (`experiments/rollout_metrics.py --joints`: a free joint's xyz; m or rad)."""
    out: str = ""
    """Optional JSON path for the table."""


def settings_overrides(base: dict, setting: str) -> dict:
    """The env overrides of one setting: the rollout's ``base`` with the setting's ``field=value`` words over it."""
    from gfrl_jax.run import parse_overrides

    return {**base, **parse_overrides(tuple(setting.split()))}


def episode_row(rewards: np.ndarray, metrics: dict[str, np.ndarray]) -> dict:
    """Summary of one scored episode: eq. 5's return over steps 1 … T, mean R_δ over the steps the flow term
    acted (subgoal held, no success), the steps with the subgoal and with success."""
    carry = (metrics["subgoal"] > 0.5) & (metrics["success"] < 0.5)
    return {"return": round(float(np.sum(rewards)), 1),
            "r_delta_carry": round(float(metrics["reward/delta"][carry].mean()), 3) if carry.any() else None,
            "subgoal_steps": int((metrics["subgoal"] > 0.5).sum()),
            "success_steps": int((metrics["success"] > 0.5).sum())}


SUMMARY_METRICS = ("subgoal", "success", "reward/delta")
"""The per-step metrics :func:`episode_row` reads."""


def _record(state) -> tuple:
    """What a scored step keeps: eq. 5's reward, :data:`SUMMARY_METRICS` and the scene's ``qpos``."""
    return state.reward, {k: state.metrics[k] for k in SUMMARY_METRICS}, state.pipeline_state.qpos


def final_joints(qpos: np.ndarray, slices: dict[str, slice]) -> dict[str, list[float]]:
    """Each named joint's position at the last row of ``qpos [T, nq]``, rounded to mm / mrad
    (:func:`rollout_metrics.joint_rows` of that row)."""
    return joint_rows(qpos, slices, [len(qpos) - 1])[0]


def replay(env, state, qpos: np.ndarray, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> tuple:
    """Rewards ``[T]``, :data:`SUMMARY_METRICS` ``[T]`` and ``qpos [T, nq]`` of the recorded ``qpos [T + 1, nq]``
    and mocap poses of steps 1 … T scored from ``state`` (the episode's reset) by
    :meth:`~envs.flow_env.FlowTaskEnv.advance`, velocities 0 and ``mjx.forward`` each: one compiled scan."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    def body(state, pose):
        q, mp, mq = pose
        d = state.pipeline_state.replace(qpos=q, qvel=jnp.zeros_like(state.pipeline_state.qvel), mocap_pos=mp,
                                         mocap_quat=mq)
        state = env.advance(state, mjx.forward(env.mjx_model, d))
        return state, _record(state)

    _, out = jax.jit(lambda s, poses: jax.lax.scan(body, s, poses))(state, (qpos[1:], mocap_pos[1:], mocap_quat[1:]))
    return jax.tree_util.tree_map(np.asarray, out)


def expert_episode(env, state, key) -> tuple:
    """Rewards ``[T]``, :data:`SUMMARY_METRICS` ``[T]`` and ``qpos [T, nq]`` of the scripted expert's episode from
    ``state`` (``envs.scripted_expert``, :func:`gfrl_jax.rollout.episode_from`)."""
    import jax

    import envs
    from gfrl_jax.rollout import episode_from

    policy = envs.scripted_expert(env)
    _, out = jax.jit(lambda s, k: episode_from(env, policy, s, k, _record))(state, key)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[1:], out)  # frame 0 is the reset


def main(a: Args) -> list[dict]:
    import jax

    import envs
    from gfrl_jax.demos import load_bank
    from gfrl_jax.render import describe_rollout, load_rollout

    r = load_rollout(a.rollout)
    if not r["metrics"]:
        raise ValueError(f"{a.rollout} holds no per-step metrics (written before 2026-12-23): nothing to compare")
    if r["demo_index"] < 0:
        raise ValueError(f"{a.rollout} ran on no demo (demo_index {r['demo_index']})")
    poses = r["poses"]
    qpos, mocap_pos, mocap_quat = (np.asarray(poses[k], np.float32) for k in ("qpos", "mocap_pos", "mocap_quat"))
    base = dict(r.get("env_overrides") or {})
    print(describe_rollout(r))
    recorded = float(np.sum(r["metrics"]["reward/total"][1:]))
    rows = []
    for setting in ("", *a.settings):
        t0 = time.time()
        over = settings_overrides(base, setting)
        cfg = envs.config(r["task"], **over)
        path = (a.own_demos or a.demos) if not setting else a.demos
        bank, _ = load_bank(path, a.split, cfg.num_keypoints, cfg.flow_objects == "each")
        if not 0 <= r["demo_index"] < bank.size:
            raise ValueError(f"demo_index {r['demo_index']} is not in the {a.split} split of {path} "
                             f"({bank.size} demos)")
        env = envs.make(r["task"], **over).with_bank(bank)
        slices = joint_slices(env.mj_model, a.joints)
        key = jax.random.PRNGKey(0)
        state = jax.jit(env.reset_demo)(key, r["demo_index"])
        gap = float(np.max(np.abs(np.asarray(state.pipeline_state.qpos) - qpos[0])))
        if gap > a.atol:
            raise ValueError(f"the rollout's first state differs from demo {r['demo_index']} of {path} "
                             f"({a.split}) by {gap:.4f} in qpos: another dataset than the run's")

        rewards, metrics, q = replay(env, state, qpos, mocap_pos, mocap_quat)
        row = {"setting": setting or "(the run's own)", "policy": "rollout",
               **episode_row(np.asarray(rewards), metrics), **final_joints(q, slices),
               "seconds": round(time.time() - t0, 1)}
        if not setting:
            row["recorded_return"] = round(recorded, 1)
        rows.append(row)
        if a.expert:
            t0 = time.time()
            state = jax.jit(env.reset_demo)(key, r["demo_index"])
            rewards, metrics, q = expert_episode(env, state, key)
            rows.append({"setting": setting or "(the run's own)", "policy": "expert",
                         **episode_row(np.asarray(rewards), metrics), **final_joints(q, slices),
                         "seconds": round(time.time() - t0, 1)})
    head = ["setting", "policy", "return", "recorded return", "mean R_δ while the flow term acts", "subgoal steps",
            "success steps", *[f"{n} at the end (m)" for n in a.joints]]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        cells = [row["setting"], row["policy"], row["return"], row.get("recorded_return", "–"), row["r_delta_carry"],
                 row["subgoal_steps"], row["success_steps"], *[row[n] for n in a.joints]]
        print("| " + " | ".join("–" if c is None else str(c) for c in cells) + " |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"rollout": a.rollout, "demos": a.demos, "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
