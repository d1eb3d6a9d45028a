"""How far a world point moves in a task camera's image per 10 cm along world x, y and z, and how far apart given
points project: what a 2-D flow can tell apart in 3-D (any task; CPU is enough).

    python experiments/camera_sensitivity.py --task assembly \
        --points "-0.007,0.843,0.019" "-0.024,0.946,0.020" "-0.152,0.857,0.019"

A flow reward compares image positions only (eq. 4), so a motion along the camera's line of sight is paid like
none, and a motion the camera sees foreshortened is paid like a smaller one. Per point: its pixel position and
depth in the task camera (480 × 480, :func:`gfrl_jax.camera.project`), and the pixel distance it moves for
±5 cm along each world axis (central difference over 10 cm). Then, for each pair of points, their 3-D distance
against their image distance. ``--episodes N`` adds the scripted expert's own image motion: how far the tracked
keypoints' centroid gets from its first frame, the scale eq. 4's C is compared with. The camera is the task's
(``config.camera``; ``--env-overrides camera=...`` for another of the scene's cameras), placed as after a reset
(fixed cameras do not move).

    python experiments/camera_sensitivity.py --task lever_pull --episodes 16   # the expert's motion in px
"""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    task: str
    """A task name (`envs.TASKS`)."""
    points: tuple[str, ...] = ()
    """World points "x,y,z" (m); none: the tracked object's keypoint centroid at a reset (key 0)."""
    env_overrides: tuple[str, ...] = ()
    """`field=value` env overrides (e.g. ``camera=corner``)."""
    step: float = 0.1
    """Length (m) of the central difference along each axis."""
    episodes: int = 0
    """Also run this many scripted-expert episodes (`envs.scripted_expert`, random resets) and report how far the
    tracked keypoints' image centroid moves from its first frame (px): the task's motion that eq. 4's C is set
    against (√C px is the translation error at which eq. 4, 1 − clip(err² / C, 0, 1), reaches 0)."""
    out: str = ""
    """Optional JSON path."""


def parse_point(text: str) -> np.ndarray:
    """``"x,y,z"`` → ``[3]`` float64; anything else stops with the form expected."""
    parts = text.split(",")
    try:
        p = np.array([float(v) for v in parts], np.float64)
    except ValueError:
        p = np.zeros(0)
    if p.shape != (3,):
        raise ValueError(f"--points: {text!r} is not a world point; give x,y,z in metres, e.g. 0.0,0.6,0.02")
    return p


def axis_shifts(project, point: np.ndarray, step: float) -> list[float]:
    """Pixel distance between ``project(point ∓ step/2 · e_i)`` for each world axis i (x, y, z)."""
    out = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = 0.5 * step
        out.append(float(np.linalg.norm(project(point + e)[0] - project(point - e)[0])))
    return out


def centroid_motion(keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest and last distance (px) of the visible keypoints' centroid from its first frame, per episode, of
    ``keypoints [E, T + 1, N, 3]`` (u, v, visible): ‖eq. 2's translation‖ (:func:`gfrl_jax.flow.delta_flow`, both
    centroids over the points visible in frame t and in the first, the points eq. 4 compares); frames with none
    are skipped."""
    from gfrl_jax import flow as gflow

    kp = np.asarray(keypoints, np.float32)
    vis = kp[..., 2] > 0.5
    seen = (vis & vis[:, :1]).any(-1)  # [E, T + 1]
    tr = np.asarray(gflow.delta_flow(kp[..., :2], vis).translation, np.float64)
    dist = np.where(seen, np.linalg.norm(tr, axis=-1), np.nan)
    last = np.array([row[np.isfinite(row)][-1] for row in dist])
    return np.nanmax(dist, axis=1), last


def expert_motion(env, episodes: int) -> dict:
    """The scripted expert's keypoint-centroid motion (:func:`centroid_motion`) over ``episodes`` random resets
    (keys 1 … E), and its success rate (``metrics["episode_success"]``, the task's protocol)."""
    import jax

    import envs
    from gfrl_jax.rollout import episode

    policy = envs.scripted_expert(env)

    def one(key):
        final, kp = episode(env, policy, key, env.keypoints)
        return kp, final.metrics["episode_success"]

    keys = jax.random.split(jax.random.PRNGKey(1), episodes)
    kp, success = jax.jit(jax.vmap(one))(keys)
    peak, last = centroid_motion(np.asarray(kp))
    return {"episodes": episodes, "success": round(float(np.mean(np.asarray(success))), 3),
            "max_px": round(float(np.mean(peak)), 1), "last_px": round(float(np.mean(last)), 1),
            "max_px_range": [round(float(peak.min()), 1), round(float(peak.max()), 1)]}


def main(a: Args) -> dict:
    import jax
    import jax.numpy as jnp

    import envs
    from gfrl_jax import camera
    from gfrl_jax.run import parse_overrides

    if a.step <= 0:
        raise ValueError(f"--step must be > 0 m, got {a.step}")
    if a.episodes < 0:
        raise ValueError(f"--episodes must be >= 0, got {a.episodes}")
    env = envs.make(a.task, **parse_overrides(a.env_overrides))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    d, cam = state.pipeline_state, env.camera_id
    proj = jax.jit(lambda p: camera.project(env.mjx_model, d, cam, p))

    def project(p):
        uv, depth = proj(jnp.asarray(p, jnp.float32))
        return np.asarray(uv, np.float64), float(depth)

    if a.points:
        points = [parse_point(p) for p in a.points]
    else:
        points = [np.asarray(state.info["centroid3d0"], np.float64)]
    rows = []
    for p in points:
        uv, depth = project(p)
        rows.append({"point": np.round(p, 3).tolist(), "uv_px": np.round(uv, 1).tolist(), "depth_m": round(depth, 3),
                     "px_per_step": [round(s, 1) for s in axis_shifts(project, p, a.step)]})
    pairs = []
    for (i, p), (j, q) in itertools.combinations(enumerate(points), 2):
        pairs.append({"pair": [i, j], "distance_m": round(float(np.linalg.norm(p - q)), 3),
                      "image_px": round(float(np.linalg.norm(project(p)[0] - project(q)[0])), 1)})
    print(f"{a.task}, camera {env.camera_name!r}; px moved per {100 * a.step:g} cm along each world axis\n")
    print("| # | point (m) | uv (px) | depth (m) | x | y | z |")
    print("|---|---|---|---|---|---|---|")
    for i, r in enumerate(rows):
        shifts = " | ".join(map(str, r["px_per_step"]))
        print(f"| {i} | {r['point']} | {r['uv_px']} | {r['depth_m']} | {shifts} |")
    if pairs:
        print("\n| points | 3-D distance (m) | image distance (px) |\n|---|---|---|")
        for r in pairs:
            print(f"| {r['pair'][0]}–{r['pair'][1]} | {r['distance_m']} | {r['image_px']} |")
    result = {"task": a.task, "camera": env.camera_name, "step_m": a.step, "points": rows, "pairs": pairs}
    if a.episodes:
        m = expert_motion(env, a.episodes)
        result["expert"] = m
        print(f"\nthe scripted expert, {m['episodes']} episodes ({100 * m['success']:.0f} % success): the keypoint "
              f"centroid gets {m['max_px']} px from its first frame at most (range {m['max_px_range'][0]}–"
              f"{m['max_px_range'][1]}), {m['last_px']} px at the end")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
