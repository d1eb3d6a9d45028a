"""Videos of rollouts from the task camera with the observed and prior keypoint flows drawn on them.

The rollout runs on device (jitted); frames are rendered on the host with MuJoCo's renderer
(`MUJOCO_GL=egl` on a GPU machine, `osmesa` on a CPU one). Drawn on every frame: the observed keypoints of the
object (green, hidden ones grey), the demonstration's prior keypoints at the same step (red) and the two
centroid tracks so far (observed: green line, prior: red line).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax.rollout import episode


class Rollout(NamedTuple):
    """One recorded episode (:func:`rollout`). ``poses``: the scene pose per frame (qpos ``[T+1, nq]``, mocap_pos
    ``[T+1, nmocap, 3]``, mocap_quat ``[T+1, nmocap, 4]``: per-env objects such as the plate, bowl, wall and
    cabinets are mocap bodies); ``keypoints`` ``[T+1, N, 3]``; ``success``: the final state's (a scalar array);
    ``demo_index``: the held-out demo it ran on; ``try_index`` and ``success_rate``: which of the ``tries``
    episodes this is and the share of them that succeeded; ``metrics``: the env's ``state.metrics`` per frame (a
    dict of ``[T+1]`` arrays: eq. 5's terms, ``subgoal``, ``success``, ``flow/frame``, ...)."""

    poses: dict
    keypoints: np.ndarray
    success: np.ndarray
    demo_index: np.ndarray
    try_index: int
    success_rate: float
    metrics: dict


def make_rollout(env, policy: Callable, tries: int = 1) -> Callable[[Any, jax.Array], Rollout]:
    """``run(params, key) -> Rollout``: one compiled program for ``policy(params, state, key) -> action``, so that
    several members of a run (each its own ``params``) share one compile. With ``tries`` > 1 each call rolls
    ``tries`` episodes side by side (``jax.random.split(key, tries)``: other resets and held-out demos) and returns
    the first that succeeds at its last step (the first of them if none does), so that a video can show what a
    policy that succeeds in some episodes does. ``tries`` = 1 is the episode of ``key`` itself."""
    _check_tries(tries)

    def pose(s):
        d = s.pipeline_state
        return {"qpos": d.qpos, "mocap_pos": d.mocap_pos, "mocap_quat": d.mocap_quat}

    def one(params, key):
        state, (poses, kp, metrics) = episode(env, lambda s, k: policy(params, s, k), key,
                                              lambda s: (pose(s), env.keypoints(s), s.metrics))
        return poses, kp, state.metrics["episode_success"], state.info["demo_index"], metrics

    batched = jax.jit(jax.vmap(one, in_axes=(None, 0)))

    def run(params, key: jax.Array) -> Rollout:
        keys = key[None] if tries == 1 else jax.random.split(key, tries)
        out = jax.device_get(batched(params, keys))
        success = np.asarray(out[2]) > 0.5
        i = first_success(success)
        poses, kp, succ, demo_index, metrics = jax.tree_util.tree_map(lambda a: a[i], out)
        return Rollout(poses, kp, succ, demo_index, i, float(success.mean()), metrics)

    return run


def rollout(env, policy: Callable, key: jax.Array, tries: int = 1) -> Rollout:
    """One episode on device of ``policy(state, key) -> action`` (:func:`make_rollout` for several policies
    with one compile); with ``tries`` > 1 the first successful of that many side by side."""
    return make_rollout(env, lambda _, s, k: policy(s, k), tries)(None, key)


def _check_tries(tries) -> None:
    if not (isinstance(tries, int) and tries >= 1):
        raise ValueError(f"tries must be an int >= 1, got {tries!r}")


def first_success(success: np.ndarray) -> int:
    """The index of the first True of a ``[tries]`` bool array, 0 if none is."""
    success = np.asarray(success, bool)
    return int(np.argmax(success)) if success.any() else 0


def _disc(img: np.ndarray, u: float, v: float, r: int, color) -> None:
    h, w = img.shape[:2]
    x0, x1 = int(max(u - r, 0)), int(min(u + r + 1, w))
    y0, y1 = int(max(v - r, 0)), int(min(v + r + 1, h))
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    mask = (xx + 0.5 - u) ** 2 + (yy + 0.5 - v) ** 2 <= r * r
    img[y0:y1, x0:x1][mask] = color


def _polyline(img: np.ndarray, pts: np.ndarray, color) -> None:
    for a, b in zip(pts[:-1], pts[1:], strict=False):
        n = int(max(abs(b - a).max(), 1))
        for s in np.linspace(0.0, 1.0, n + 1):
            p = a + s * (b - a)
            _disc(img, p[0], p[1], 1, color)


def draw_flows(frame: np.ndarray, observed: np.ndarray, prior: np.ndarray | None, obs_track, prior_track, scale):
    """Draw keypoints `[N, 3]` (480-px units, scaled by `scale` to the frame) and centroid tracks in place."""
    if prior is not None:
        for u, v, vis in prior:
            if vis > 0.5:
                _disc(frame, u * scale, v * scale, 2, (230, 40, 40))
        if len(prior_track) > 1:
            _polyline(frame, np.asarray(prior_track) * scale, (230, 40, 40))
    for u, v, vis in observed:
        _disc(frame, u * scale, v * scale, 2, (40, 220, 60) if vis > 0.5 else (150, 150, 150))
    if len(obs_track) > 1:
        _polyline(frame, np.asarray(obs_track) * scale, (40, 220, 60))
    return frame


def render_video(env, poses: dict[str, np.ndarray] | np.ndarray, keypoints: np.ndarray,
                 prior_flow: np.ndarray | None, out_path: str, size: int = 480, fps: int = 10) -> str:
    """Render the frames of `poses` from the task camera with flows drawn; writes `.mp4` (or `.gif`).

    `poses`: as returned by :func:`rollout` (qpos `[T+1, nq]` and the mocap poses), or a bare qpos array (the
    mocap bodies then stay at their model poses)."""
    import imageio
    import mujoco

    model = env.mj_model
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, size, size)
    frames = []
    obs_track, prior_track = [], []
    scale = size / 480.0
    # A camera whose image "up" (its y axis) points below the horizon, as MetaWorld's corner views do, renders
    # upside down (in MetaWorld too); such videos are flipped after drawing so that the world's up is up.
    mujoco.mj_forward(model, data)
    upside_down = bool(data.cam_xmat[env.camera_id].reshape(3, 3)[2, 1] < 0)
    try:
        if not isinstance(poses, dict):
            poses = {"qpos": np.asarray(poses)}
        for t in range(len(poses["qpos"])):
            data.qpos[:] = poses["qpos"][t]
            if "mocap_pos" in poses and model.nmocap:
                data.mocap_pos[:] = poses["mocap_pos"][t]
                data.mocap_quat[:] = poses["mocap_quat"][t]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=env.camera_id)
            frame = renderer.render().copy()
            kp = keypoints[t]
            vis = kp[:, 2] > 0.5
            if vis.any():
                obs_track.append(kp[vis, :2].mean(0))
            pr = None
            if prior_flow is not None:
                pr = prior_flow[min(t, len(prior_flow) - 1)]
                pv = pr[:, 2] > 0.5
                if pv.any():
                    prior_track.append(pr[pv, :2].mean(0))
            frame = draw_flows(frame, kp, pr, obs_track, prior_track, scale)
            frames.append(frame[::-1, ::-1].copy() if upside_down else frame)
    finally:
        renderer.close()
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    if out_path.endswith(".mp4"):
        try:
            imageio.mimwrite(out_path, frames, fps=fps)
            return out_path
        except Exception as e:  # no ffmpeg backend: fall back to a GIF beside it
            print(f"[gfrl] mp4 writer unavailable ({type(e).__name__}: {e}); writing a GIF instead")
            out_path = out_path[:-4] + ".gif"
    write_gif(out_path, frames, fps)
    return out_path


def write_gif(path: str, frames: list[np.ndarray], fps: float) -> None:
    """A looping GIF of ``frames [H, W, 3] uint8`` at ``fps``. Pillow's writer takes each frame's duration in
    milliseconds (imageio's ``duration=1 / fps`` in seconds became 0 ms with Pillow ≥ 10, so viewers picked their
    own rate)."""
    import imageio.v3 as iio

    iio.imwrite(path, np.stack(frames), plugin="pillow", duration=int(round(1000.0 / fps)), loop=0)


def rollout_run(run_dir: str, member: int = 0, seed: int = 0, expert: bool = False, tries: int = 1) -> dict:
    """Roll out member `member` of a trained run (or the scripted expert) on a held-out demo, on device; no
    rendering. Returns what :func:`render_video` draws (``poses``, ``keypoints``, ``prior``: the demo's flow
    ``[T+1, N, 3]`` or None), the env it ran in (``env``), what rebuilds its scene elsewhere (``task``,
    ``env_overrides``), ``success`` (at the last step), ``demo_index``, ``member`` and ``expert``; with ``tries``
    > 1 the first successful of that many episodes (:func:`make_rollout`), and ``tries``, ``try_index`` and
    ``success_rate`` (the share of the tries that succeeded); ``metrics``, the env's per-frame metrics."""
    return rollout_runs(run_dir, [member], seed, expert, tries)[0]


def rollout_runs(run_dir: str, members: Sequence[int], seed: int = 0, expert: bool = False,
                 tries: int = 1) -> list[dict]:
    """:func:`rollout_run` of several members of one run: the run is restored once and the members share one
    compiled rollout (each with the same ``seed``, so the same resets and held-out demos), one dict each."""
    _check_tries(tries)  # before the restore, which takes a while
    members = [members] if isinstance(members, (int, np.integer)) else list(members)
    if not members:
        raise ValueError("members is empty; give at least one member index")
    import envs
    from gfrl_jax import demos as gdemos
    from gfrl_jax import run as grun
    from gfrl_jax.evaluate import restore_run

    cfg, prog, runner, _, desc, demo_path = restore_run(run_dir)
    eval_env = prog.eval_env
    for member in members:
        if not (isinstance(member, (int, np.integer)) and 0 <= member < len(desc)):
            raise ValueError(f"member must be an int in [0, {len(desc) - 1}] for this run, got {member!r}")
    members = [int(m) for m in members]
    if expert:
        expert_policy = envs.scripted_expert(eval_env)
        run = make_rollout(eval_env, lambda _, s, k: expert_policy(s, k), tries)
    else:
        run = make_rollout(eval_env, lambda p, s, k: prog.trainer.agent.act(p, s.obs, k, jnp.zeros(()), True), tries)
    bank = None
    out = []
    for member in members:
        params = None if expert else prog.layout.member_params(runner.agent.params, member)
        r = run(params, jax.random.PRNGKey(seed))
        prior = None
        if demo_path and int(r.demo_index) >= 0:
            if bank is None:
                data, _ = gdemos.load_demos(demo_path)
                bank = data["flow"][data["split"] == 1]
            prior = bank[int(r.demo_index)].astype(np.float32)
        out.append({"env": eval_env, "task": cfg.task, "env_overrides": grun.env_overrides(cfg), "poses": r.poses,
                    "keypoints": r.keypoints, "prior": prior, "success": bool(np.asarray(r.success) > 0.5),
                    "demo_index": int(r.demo_index), "member": member, "expert": expert, "tries": tries,
                    "try_index": r.try_index, "success_rate": r.success_rate,
                    "metrics": {k: np.asarray(v, np.float32) for k, v in r.metrics.items()}})
    return out


def save_rollout(path: str, r: dict) -> str:
    """Write a :func:`rollout_run` result to one ``.npz`` (tens of kB), for rendering on another machine
    (the GPU machine may have no OpenGL: roll out there, render here with :func:`render_saved`)."""
    if not path.endswith(".npz"):
        raise ValueError(f"a rollout file ends in .npz, got {path!r}")
    meta = {k: r[k] for k in ("task", "env_overrides", "success", "demo_index", "member", "expert", "tries",
                              "try_index", "success_rate") if k in r}
    arrays = {f"pose_{k}": np.asarray(v) for k, v in r["poses"].items()}
    arrays["keypoints"] = np.asarray(r["keypoints"])
    names = sorted(r.get("metrics") or {})
    if names:  # one [T+1, M] array; the names (which hold "/") in the meta
        meta["metric_names"] = names
        arrays["metrics"] = np.stack([np.asarray(r["metrics"][k], np.float32) for k in names], axis=-1)
    if r["prior"] is not None:
        arrays["prior"] = np.asarray(r["prior"])
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    np.savez_compressed(path, meta=np.asarray(json.dumps(meta, default=str)), **arrays)
    return path


def load_rollout(path: str) -> dict:
    """The dict :func:`save_rollout` wrote (``poses`` as a dict of arrays, ``prior`` None if none was saved,
    ``metrics`` the per-frame env metrics, empty for files written before they were saved)."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no rollout file at {path!r}; write one with `gfrl render --rollout-out X.npz`")
    with np.load(path) as z:
        if "meta" not in z.files or "keypoints" not in z.files:
            raise ValueError(f"{path!r} is not a rollout file (written by `gfrl render --rollout-out`)")
        r = json.loads(str(z["meta"]))
        r["poses"] = {k[len("pose_"):]: z[k] for k in z.files if k.startswith("pose_")}
        r["keypoints"] = z["keypoints"]
        r["prior"] = z["prior"] if "prior" in z.files else None
        names = r.pop("metric_names", [])  # files written before 2026-12-23 (session 41) hold none
        r["metrics"] = {k: z["metrics"][:, j] for j, k in enumerate(names)} if "metrics" in z.files else {}
    return r


def describe_rollout(r: dict) -> str:
    """One line naming a rollout (:func:`load_rollout`): task, whose policy, the held-out demo, the outcome."""
    who = "expert" if r["expert"] else f"member {r['member']}"
    return f"{r['task']}, {who}, held-out demo {r['demo_index']}, success at the last step: {r['success']}"


def render_saved(path: str, out: str = "") -> str:
    """Render a rollout file (:func:`save_rollout`) from its task camera; the scene is rebuilt with
    ``envs.make(task, **env_overrides)`` as the run made it. `out`: empty: beside the file, ``.mp4``."""
    import envs

    r = load_rollout(path)
    return _render(envs.make(r["task"], **r["env_overrides"]), r, out or path[: -len(".npz")] + ".mp4")


def _render(env, r: dict, out: str) -> str:
    video = render_video(env, r["poses"], r["keypoints"], r["prior"], out)
    print(f"[gfrl] wrote {video} (success at the last step: {r['success']})")
    return video


def render_run(run_dir: str, out: str = "", member: int = 0, seed: int = 0, expert: bool = False,
               rollout_out: str = "", tries: int = 1) -> str:
    """Roll out member `member` of a trained run (or the scripted expert) on a held-out demo and render it; with
    `rollout_out`, write the rollout to that ``.npz`` instead of rendering (see :func:`save_rollout`); with
    `tries` > 1, the first successful of that many episodes (:func:`rollout`)."""
    if rollout_out and not rollout_out.endswith(".npz"):  # before the restore and rollout, which take a while
        raise ValueError(f"--rollout-out must end in .npz, got {rollout_out!r}")
    r = rollout_run(run_dir, member, seed, expert, tries)
    if tries > 1:
        print(f"[gfrl] {tries} episodes, {100 * r['success_rate']:.0f} % succeeded; kept episode {r['try_index']}")
    if rollout_out:
        path = save_rollout(rollout_out, r)
        print(f"[gfrl] wrote {path} (success at the last step: {r['success']}); render it with "
              f"`gfrl render --rollout {path}`")
        return path
    default = os.path.join(run_dir, f"rollout_member{member}{'_expert' if expert else ''}.mp4")
    return _render(r["env"], r, out or default)
