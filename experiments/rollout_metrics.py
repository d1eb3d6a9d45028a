"""What a saved rollout earned, step by step, and where its object was against the demo's: eq. 5's terms and
signals as the env computed them, and the object keypoints' image centroid against the prior's (any task, the
MetaWorld suite's included: no scene is rebuilt).

    python experiments/rollout_metrics.py \
        results/h200_2026-12-23_pouring_subgoal-grasp_lift-gate_share01_rotw01+03_short/rollout_genflowrl_m2.npz
    python experiments/rollout_metrics.py ROLLOUT.npz --steps 0 25 50 75 100 --out metrics.json
    python experiments/rollout_metrics.py ROLLOUT.npz --joints stick obj_slidex obj_slidey   # where things are (m)

Reads a rollout written by `gfrl render --rollout-out` or `experiments/demo_conditioned.py --rollout`. Per listed
step: how many tracked keypoints are visible (and were in the first frame: the points eq. 4 compares; with none the
env pays R_δ = 0 since 2026-12-24, ``flow/unseen``), the centroid of the visible tracked keypoints (u, v px at 480 ×
480) and its distance to the prior's centroid at the frame the reward compared it with (``flow/frame``, the env's
time alignment) and at the prior's last frame (where the demo leaves the object); then the recorded metrics:
``subgoal`` and ``success`` (0 / 1), ``d_grip`` (cm), eq. 5's ``reward/total`` and its flow term ``reward/flow``,
and eq. 4's ``reward/delta`` (R_δ). Rollouts saved before the metrics were (2026-12-23, session 41) have no metric
columns, and their prior frame is the step itself. ``--joints`` adds the saved positions of named joints of the
task's scene (a free joint's xyz, a slide's or hinge's value; m or rad): the 3-D state behind a 2-D match (the
scene is built once, for its joint table, with the rollout's env overrides).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import tyro

METRICS = ("subgoal", "success", "d_grip", "reward/total", "reward/flow", "reward/delta")
"""The recorded metrics the table shows (``d_grip`` in cm)."""


@dataclasses.dataclass(frozen=True)
class Args:
    rollout: tyro.conf.Positional[str]
    """A rollout `.npz` (`gfrl render --rollout-out`, `demo_conditioned.py --rollout`)."""
    steps: tuple[int, ...] = (0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
    """Steps to report (clipped to the rollout's length)."""
    joints: tuple[str, ...] = ()
    """Joints of the task's scene whose saved positions to add as columns (a free joint: its body's xyz)."""
    out: str = ""
    """Optional JSON path."""


def centroid(points: np.ndarray) -> np.ndarray | None:
    """Mean (u, v) of the visible rows of ``points [N, 3]`` (u, v, visible); None if none is visible."""
    vis = points[:, 2] > 0.5
    return points[vis, :2].mean(axis=0) if vis.any() else None


def seen_counts(keypoints: np.ndarray) -> np.ndarray:
    """``int [T + 1]``: per step, the keypoints of ``[T + 1, N, 3]`` (u, v, visible) visible then and in the
    first frame, the points eq. 4 compares (none: the env's ``flow/unseen``)."""
    vis = np.asarray(keypoints)[..., 2] > 0.5
    return (vis & vis[:1]).sum(axis=1)


def _dist(a: np.ndarray | None, b: np.ndarray | None) -> float | None:
    return None if a is None or b is None else round(float(np.linalg.norm(a - b)), 1)


def step_rows(r: dict, steps: tuple[int, ...]) -> list[dict]:
    """One row per listed step (clipped to the rollout) of a :func:`gfrl_jax.render.load_rollout` dict."""
    kp = np.asarray(r["keypoints"], np.float64)
    horizon = kp.shape[0] - 1
    if not steps or min(steps) < 0:
        raise ValueError(f"--steps must be non-negative steps of the rollout (0 … {horizon}), got {steps}")
    prior = None if r.get("prior") is None else np.asarray(r["prior"], np.float64)
    metrics = r.get("metrics") or {}
    last = None if prior is None else centroid(prior[-1])
    rows = []
    seen = seen_counts(kp)
    for t in sorted({min(s, horizon) for s in steps}):
        obs = centroid(kp[t])
        row = {"step": t, "visible": int(seen[t]),
               "centroid_px": None if obs is None else obs.round(1).tolist()}
        if prior is not None:
            f = int(round(float(metrics["flow/frame"][t]))) if "flow/frame" in metrics else t
            f = min(max(f, 0), prior.shape[0] - 1)
            row.update(prior_frame=f, to_prior_px=_dist(obs, centroid(prior[f])), to_prior_end_px=_dist(obs, last))
        for k in METRICS:
            if k in metrics:
                v = float(metrics[k][t])
                row[k] = round(100 * v, 1) if k == "d_grip" else round(v, 3)
        rows.append(row)
    return rows


def joint_slices(model, names: tuple[str, ...]) -> dict[str, slice]:
    """``qpos`` slice of each named joint of a ``mujoco.MjModel``: a free joint's position (3 entries), a ball
    joint's quaternion (4), a slide's or hinge's value (1). An unknown name stops with the scene's joint names."""
    import mujoco

    width = {mujoco.mjtJoint.mjJNT_FREE: 3, mujoco.mjtJoint.mjJNT_BALL: 4}
    known = [model.joint(j).name for j in range(model.njnt)]
    out = {}
    for n in names:
        if n not in known:
            raise ValueError(f"--joints: no joint {n!r} in the scene; its joints: {', '.join(known)}")
        j = model.joint(n)
        adr = int(j.qposadr[0])
        out[n] = slice(adr, adr + width.get(int(j.type[0]), 1))
    return out


def joint_rows(qpos: np.ndarray, slices: dict[str, slice], steps: list[int]) -> list[dict]:
    """Per step of ``steps``: each joint's position from a rollout's ``qpos [T + 1, nq]``, rounded to mm / mrad."""
    return [{n: np.round(np.asarray(qpos[t, sl], np.float64), 3).tolist() for n, sl in slices.items()}
            for t in steps]


def main(a: Args) -> list[dict]:
    from gfrl_jax.render import describe_rollout, load_rollout

    r = load_rollout(a.rollout)
    rows = step_rows(r, a.steps)
    if a.joints:
        import envs

        if "qpos" not in r["poses"]:
            raise ValueError(f"--joints: {a.rollout} saved no qpos")
        env = envs.make(r["task"], **(r.get("env_overrides") or {}))
        slices = joint_slices(env.mj_model, a.joints)
        for row, pos in zip(rows, joint_rows(r["poses"]["qpos"], slices, [row["step"] for row in rows]), strict=True):
            row.update(pos)
    shown = [k for k in METRICS if k in rows[0]]
    print(describe_rollout(r)
          + ("" if shown else " (saved without per-step metrics: the prior frame is the step)") + "\n")
    head = ["step", "visible", "object centroid (px)", "prior frame", "to the prior's (px)", "to the prior's last (px)",
            *[("d_grip (cm)" if k == "d_grip" else k) for k in shown], *[f"{n} (m)" for n in a.joints]]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        cells = [row["step"], row["visible"], row["centroid_px"], row.get("prior_frame", "–"),
                 row.get("to_prior_px", "–"), row.get("to_prior_end_px", "–"), *[row[k] for k in shown],
                 *[row[n] for n in a.joints]]
        print("| " + " | ".join("–" if c is None else str(c) for c in cells) + " |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"rollout": a.rollout, "task": r["task"], "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
