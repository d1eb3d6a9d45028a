"""Where a saved rollout's gripper and object were, step by step: the tcp in the tracked object's frame, the gripper's
closing axis and tool axis in the world, the finger opening, and the object's lift and tilt (what a learned policy
did, read from the saved file).

    python experiments/rollout_pose.py results/h100_2026-12-22_pouring_c10000_subgoal_explore05_corr09_rotw0001/\
rollout_genflowrl.npz
    python experiments/rollout_pose.py ROLLOUT.npz --steps 0 25 50 100 --out pose.json

Reads a rollout written by `gfrl render --rollout-out` or `experiments/demo_conditioned.py --rollout` (the scene's
qpos and mocap poses per step), rebuilds the task's scene on the host (MuJoCo, no JAX program) and runs
`mj_forward` on each listed step. Prints a Markdown table, one row a step. The finger opening is each finger's
slide (0 closed; ``envs.scene.FINGER_OPEN`` fully open); the closing axis is the tool's y axis (the fingers move
along it), the tool axis its z axis (down, (0, 0, −1), at the home pose). The object's lift is its body's height
over its height at step 0; its tilt the angle between its body z axis and the world's up (Pouring's mug stands at
0° and pours past ``envs.pouring.PouringConfig.min_tilt_deg``, 60°).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    rollout: tyro.conf.Positional[str]
    """A rollout `.npz` (`gfrl render --rollout-out`)."""
    steps: tuple[int, ...] = (0, 10, 20, 30, 50, 70, 100)
    """Steps to report (clipped to the rollout's length)."""
    out: str = ""
    """Optional JSON path."""


def main(a: Args) -> list[dict]:
    import mujoco

    import envs
    from envs import scene
    from gfrl_jax.render import describe_rollout, load_rollout

    r = load_rollout(a.rollout)
    env = envs.make(r["task"], **r["env_overrides"])
    m = env.mj_model
    d = mujoco.MjData(m)
    poses = r["poses"]
    qpos = np.asarray(poses["qpos"])
    horizon = qpos.shape[0] - 1
    if not a.steps or min(a.steps) < 0:
        raise ValueError(f"--steps must be non-negative steps of the rollout (0 … {horizon}), got {a.steps}")
    _, _, finger_q, _ = scene.arm_indices(m)
    body = env.object_body_id
    rows = []
    z0 = None
    for t in sorted({min(s, horizon) for s in a.steps}):
        d.qpos[:] = qpos[t]
        if "mocap_pos" in poses and m.nmocap:
            d.mocap_pos[:] = np.asarray(poses["mocap_pos"])[t]
            d.mocap_quat[:] = np.asarray(poses["mocap_quat"])[t]
        mujoco.mj_forward(m, d)
        tool = d.site_xmat[env.tcp_id].reshape(3, 3)
        obj_rot = d.xmat[body].reshape(3, 3)
        rel = obj_rot.T @ (d.site_xpos[env.tcp_id] - d.xpos[body])
        fingers = 100 * np.asarray(qpos[t][finger_q], np.float64)
        if z0 is None:  # the first listed step is the reference (step 0 unless --steps leaves it out)
            z0 = float(d.xpos[body][2])
        tilt = float(np.degrees(np.arccos(np.clip(obj_rot[2, 2], -1.0, 1.0))))
        rows.append({"step": t, "tcp_in_object_cm": (100 * rel).round(1).tolist(),
                     "closing_axis": tool[:, 1].round(2).tolist(), "tool_axis": tool[:, 2].round(2).tolist(),
                     "fingers_cm": fingers.round(1).tolist(),
                     "object_lift_cm": round(100 * (float(d.xpos[body][2]) - z0), 1),
                     "object_tilt_deg": round(tilt, 1)})
    print(describe_rollout(r) + "\n")
    print("| step | tcp in the object's frame (cm) | closing axis (world) | tool axis (world) | finger slides (cm) "
          "| object lift (cm) | object tilt (°) |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['step']} | {row['tcp_in_object_cm']} | {row['closing_axis']} | {row['tool_axis']} | "
              f"{row['fingers_cm']} | {row['object_lift_cm']} | {row['object_tilt_deg']} |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"rollout": a.rollout, "task": r["task"], "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
