"""Demonstration flow datasets: the scripted expert's object-centric keypoint flows, and the prior bank made of them.

`build_demos` rolls the task's scripted expert (`envs.scripted_expert`) out on device from thousands of random
resets, records the keypoint flow of the manipulated object from the task camera at every agent step, keeps the
successful episodes and writes one `.npz` file. `load_bank` turns a split of that file into the `PriorBank` that the
demo-conditioned env draws from at reset (the paper's oracle setting, Table 2's first row).

File format (`format_version` 2; version 1 files, without the `kp_*` keys, still load), all arrays indexed by
demo d:

| key | shape, dtype | meaning |
|---|---|---|
| `init` | `[D, P]` float32 | the task's randomisation vector of the demo's initial state (`env.reset_to`) |
| `flow` | `[D, T+1, N, 3]` float16 | keypoints (u, v, visible), 480×480 px; frame 0 = the reset, t = after t steps |
| `split` | `[D]` int8 | 0 = train, 1 = held out (by initial state: every demo has its own random initial state) |
| `subgoal_t` | `[D]` int16 | first frame at which the expert's subgoal (eq. 5) held, −1: never (optional) |
| `kp_local` | `[D, N, 3]` float32 | the N keypoints in the frames of their bodies (m) |
| `kp_body` | `[D, N]` int16 | each keypoint's body, as an index into the env's `object_body_ids` |
| `kp_valid` | `[D, N]` bool | on the object and moving (the motion filter below): the points the flow counts |
| `meta` | `[]` str (JSON) | task, embodiment, image size, episode length, N, seed, expert success rate, ... |

Post-processing as in the paper's appendix ("Flow Post Processing"): the on-object filter is applied when the
keypoints are chosen (rays that hit the object, `gfrl_jax.keypoints.select_keypoints`); the motion filter (points
that move less than 50 px over the episode) is applied here by clearing their visibility, so that `delta_flow`
ignores them; N = 128 points are kept per demo. The points themselves (`kp_*`) let the demo-conditioned env
track the very points whose flow the prior is (`envs.prior.PriorBank`): a fresh sample of a cloth is not the
folded part the motion filter kept.
"""

from __future__ import annotations

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax import flow as gflow
from gfrl_jax import keypoints as gkp
from gfrl_jax.rollout import episode

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)


def moving_keypoints(flow: np.ndarray, threshold_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's moving filter on demo flows ``[D, T, N, 3]`` (u, v, visible): ``(moving [D, N]`` bool, the
    keypoints that move at least ``threshold_px`` from their first frame; ``still [D]`` bool, the demos left
    with no keypoint both moving and visible in the first frame, whose flow term would pay R_δ = 1 to any motion)."""
    moving = np.asarray(gkp.motion_filter(jnp.asarray(flow[..., :2], jnp.float32), threshold_px))
    still = ~(moving & (np.asarray(flow[:, 0, :, 2]) > 0.5)).any(axis=1)
    return moving, still


def default_path(task: str, embodiment: str = "arm") -> str:
    return os.path.join("data", f"{task}_{embodiment}.npz")


def _rollout_fn(env, policy):
    """Jitted batched expert rollout: keys [B] → (init [B,P], flow [B,T+1,N,3], success [B], subgoal_t [B],
    keypoints: local [B,N,3], object body index [B,N], valid [B,N])."""

    def one(key):
        state, flow = episode(env, policy, key, env.keypoints)
        kp = state.info["kp"]
        return (state.info["init"], flow, state.metrics["episode_success"], state.info["subgoal_t"],
                (kp.local, env.object_body_index(kp.body), kp.valid))

    return jax.jit(jax.vmap(one))


def build_demos(
    task: str = "pick_place",
    num_demos: int = 2048,
    out_path: str = "",
    seed: int = 0,
    batch: int = 256,
    heldout_fraction: float = 0.25,
    embodiment: str = "arm",
    progress: bool = True,
    env_overrides: dict | None = None,
    keep_failures: bool = False,
) -> str:
    """Roll the scripted expert out from `num_demos` random resets and write the successful flows to `out_path`.

    `embodiment` is the demonstrating body (`envs.scene.EMBODIMENTS`: "arm", or "floating", the gripper with no
    arm); the RL env that later draws these flows is always the arm.

    `env_overrides` go to `envs.make` (e.g. a shorter `episode_length`; N is always 128); `keep_failures` keeps
    unsuccessful rollouts too (for smoke tests with horizons too short to succeed).

    Reproducibility: batch b's initial states come from ``split(fold_in(PRNGKey(seed), b), batch)`` and the
    held-out split from ``numpy.random.default_rng(seed)``, so the same `seed`, `num_demos` and `batch` give the
    same file; another `batch` draws other initial states (the commands in RESULTS.md name theirs).
    """
    import envs  # the env registry lives beside this package
    from envs.scene import EMBODIMENTS

    if embodiment not in EMBODIMENTS:
        raise ValueError(f"unknown embodiment {embodiment!r}; valid: {', '.join(EMBODIMENTS)}")
    if num_demos < 2:
        raise ValueError(f"num_demos must be >= 2, got {num_demos}")
    if not 0.0 < heldout_fraction < 1.0:
        raise ValueError(f"heldout_fraction must be in (0, 1), got {heldout_fraction}")
    out_path = out_path or default_path(task, embodiment)
    # The demonstrating body: the flow is about the object, so a dataset built with the floating gripper
    # conditions the arm's RL exactly as one built with the arm does (cross-embodiment, issue 3).
    env = envs.make(task, **{**(env_overrides or {}), "num_keypoints": 128,
                              **envs.embodiment_overrides(task, embodiment)})
    policy = envs.scripted_expert(env)
    rollout = _rollout_fn(env, policy)
    batch = min(batch, num_demos)
    n_batches = -(-num_demos // batch)
    key = jax.random.PRNGKey(seed)
    inits, flows, successes, subgoal_ts, kps = [], [], [], [], []
    t0 = time.time()
    it = range(n_batches)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"build-demos {task}", unit="batch")
    for b in it:
        keys = jax.random.split(jax.random.fold_in(key, b), batch)
        init, flow, success, subgoal_t, kp = jax.device_get(rollout(keys))
        inits.append(init)
        kps.append(kp)
        subgoal_ts.append(subgoal_t.astype(np.int16))
        flows.append(flow.astype(np.float16))
        successes.append(success > 0.5)
        if progress:
            it.set_postfix(success=f"{np.mean(np.concatenate(successes)):.3f}")
    init = np.concatenate(inits)[:num_demos]
    flow = np.concatenate(flows)[:num_demos]
    success = np.concatenate(successes)[:num_demos]
    subgoal_t = np.concatenate(subgoal_ts)[:num_demos]
    kp_local, kp_body, kp_valid = (np.concatenate([k[i] for k in kps])[:num_demos] for i in range(3))
    keep = np.ones_like(success) if keep_failures else success
    if keep.sum() < 2:
        raise RuntimeError(f"the scripted expert solved only {int(keep.sum())} of {num_demos} resets of {task}")
    init, flow, subgoal_t = init[keep], flow[keep], subgoal_t[keep]
    kp_local, kp_body, kp_valid = kp_local[keep], kp_body[keep], kp_valid[keep]
    threshold = float(env.config.motion_threshold_px)
    moving, still = moving_keypoints(flow, threshold)
    if still.any():
        print(f"[gfrl] warning: {int(still.sum())} of {len(still)} {task} demos have no keypoint that moves "
              f"{threshold:g} px (motion_threshold_px): eq. 4 pays R_δ = 1 on them whatever the agent does; give "
              "the task a lower motion_threshold_px")
    flow[..., 2] = flow[..., 2] * moving[:, None, :]
    kp_valid = kp_valid & moving
    d = len(init)
    rng = np.random.default_rng(seed)
    split = np.zeros(d, np.int8)
    n_held = max(1, int(round(heldout_fraction * d)))
    split[rng.permutation(d)[:n_held]] = 1
    meta = {
        "format_version": FORMAT_VERSION,
        "task": task,
        "embodiment": embodiment,
        "image_size": 480,
        "episode_length": int(env.episode_length),
        "num_keypoints": int(flow.shape[2]),
        "seed": seed,
        "attempted": int(num_demos),
        "expert_success_rate": float(success.mean()),
        "motion_threshold_px": threshold,
        "demos_without_motion": int(still.sum()),
        # what the env was built with beyond its defaults (the subgoal test sets `subgoal_t`): a run checks it
        "env_overrides": recorded_overrides(env_overrides or {}),
        "build_seconds": round(time.time() - t0, 1),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
        "device": jax.devices()[0].device_kind,  # where it was built (a dataset built on a CPU may be carried to a GPU)
    }
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    np.savez(out_path, init=init, flow=flow, split=split, subgoal_t=subgoal_t, kp_local=kp_local.astype(np.float32),
             kp_body=kp_body.astype(np.int16), kp_valid=kp_valid.astype(bool), meta=np.array(json.dumps(meta)))
    return out_path


def load_demos(path: str) -> tuple[dict[str, np.ndarray], dict]:
    """Read a dataset written by `build_demos`; checks its format."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no demo dataset at {path!r}; build one with `gfrl build-demos --out {path}`")
    with np.load(path) as z:
        missing = {"init", "flow", "split", "meta"} - set(z.files)
        if missing:
            raise ValueError(f"{path} is not a gfrl demo dataset (missing {sorted(missing)})")
        data = {k: z[k] for k in ("init", "flow", "split")}
        for k in ("subgoal_t", "kp_local", "kp_body", "kp_valid"):  # optional (kp_*: format 2)
            if k in z.files:
                data[k] = z[k]
        meta = json.loads(str(z["meta"]))
    if meta.get("format_version") not in READABLE_VERSIONS:
        raise ValueError(f"{path}: format_version {meta.get('format_version')}; this version reads "
                         f"{', '.join(map(str, READABLE_VERSIONS))} (rebuild it with `gfrl build-demos`)")
    return data, meta


REWARD_ONLY_OVERRIDES = frozenset({"flow_scale", "rot_weight", "alpha", "beta", "tau", "flow_gate", "gate_floor",
                                   "subgoal_share", "time_alignment", "onset_px", "onset_channels", "progress_window",
                                   "lookahead_k", "flow_objects", "convention", "flow_scale_ref_px"})
"""Env settings that change only the reward or the observation (its look-ahead, the MetaWorld suite's convention:
the experts read ``metaworld_obs`` whatever it is), never the scripted expert's motion,
its success, the recorded flow or the recorded subgoal frames: a dataset neither records them nor is refused
over them (eqs. 4–5's C, λ, α, β, τ, the flow gate, its floor and the held share, the time alignment and its
knobs, k)."""


def recorded_overrides(env_overrides: dict) -> dict:
    """The env overrides a dataset records (and a run is checked against): all but ``num_keypoints``, which a
    dataset always sets to 128, and the :data:`REWARD_ONLY_OVERRIDES`, which do not change the demos."""
    return {k: v for k, v in env_overrides.items() if k != "num_keypoints" and k not in REWARD_ONLY_OVERRIDES}


def read_meta(path: str) -> dict:
    """The ``meta`` record of a dataset written by `build_demos`, without reading its arrays."""
    with np.load(path) as z:
        if "meta" not in z.files:
            raise ValueError(f"{path} is not a gfrl demo dataset (no meta)")
        return json.loads(str(z["meta"]))


def prior_from_flow(flow: jax.Array) -> gflow.DeltaFlow:
    """δ-flow prior (eqs. 1–2) of keypoint flows `[..., T, N, 3]` (u, v, visible)."""
    flow = jnp.asarray(flow, jnp.float32)
    return gflow.delta_flow(flow[..., :2], flow[..., 2] > 0.5)


def load_bank(path: str, split: str = "train", num_keypoints: int | None = None, per_object: bool = False):
    """The `envs.prior.PriorBank` of one split ("train", "heldout" or "all") of a demo dataset.

    ``num_keypoints`` n (None: all the dataset's, 128): the bank of the demos' first n keypoints, the points an env
    with ``num_keypoints = n`` tracks at reset, and its prior the δ-flow of those n points' flow (eqs. 1–2), so
    that eq. 4 compares the flow of one set of points; a bank of more points than the env tracks is refused by
    the env (`envs.flow_env.FlowTaskEnv.with_bank`).

    ``per_object``: also each object body's δ-flow apart (`gfrl_jax.flow.object_delta_flow` over the recorded
    ``kp_body``; G = 1 + the largest body index recorded),
    the prior of an env with ``flow_objects="each"``; a dataset without keypoints is refused."""
    from envs.prior import PriorBank

    if split not in ("train", "heldout", "all"):
        raise ValueError(f"split must be train, heldout or all; got {split!r}")
    data, meta = load_demos(path)
    n_all = data["flow"].shape[2]
    n = n_all if num_keypoints is None else int(num_keypoints)
    if not 1 <= n <= n_all:
        raise ValueError(f"num_keypoints must be in [1, {n_all}] for {path} ({n_all} keypoints a demo), got "
                         f"{num_keypoints!r}")
    sel = np.ones(len(data["init"]), bool) if split == "all" else data["split"] == (split == "heldout")
    if not sel.any():
        raise ValueError(f"{path}: the {split!r} split is empty")
    subgoal_t = jnp.asarray(data["subgoal_t"][sel], jnp.int32) if "subgoal_t" in data else None
    kp = {}
    if "kp_local" in data:  # format 2: the demos' own keypoints, tracked again at reset
        kp = {"kp_local": jnp.asarray(data["kp_local"][sel, :n], jnp.float32),
              "kp_body": jnp.asarray(data["kp_body"][sel, :n], jnp.int32),
              "kp_valid": jnp.asarray(data["kp_valid"][sel, :n], bool)}
    flow = jnp.asarray(data["flow"][sel, :, :n], jnp.float32)
    if per_object:
        if not kp:
            raise ValueError(f"{path} records no keypoints (a dataset built before they were), so it has no "
                             "per-object prior: rebuild it with `gfrl build-demos`")
        g = int(np.max(data["kp_body"])) + 1  # bodies past the last with a keypoint have no flow to score
        kp["object_prior"] = gflow.object_delta_flow(flow[..., :2], flow[..., 2] > 0.5, kp["kp_body"], g)
    return PriorBank(init=jnp.asarray(data["init"][sel]), prior=prior_from_flow(flow), subgoal_t=subgoal_t,
                     **kp), meta
