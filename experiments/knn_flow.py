"""A non-parametric flow generator, to read the diffusion generator's held-out error against (issue 5's ADE / δ-flow
targets): each held-out scene's flow is the nearest training scene's, carried over point by point.

    python experiments/knn_flow.py data/folding_arm_grid-5-subgoal-grasp.npz data/pouring_arm.npz --k 1 4 \\
        --linear-k 12 --generator-eval results/h200_2026-12-24_generator_6datasets_18000_steps/eval_heldout.json \\
        --out knn.json

For every held-out example (a demo file's ``split == 1``) of each file, the ``k`` training examples (``split == 0``)
of the same file whose initial state (the env's ``init`` vector: Folding's centre x, centre y, yaw offset and
layout, Pouring's mug and bowl poses, ...; each entry standardised by its training spread) is nearest are found.
Each neighbour's flow is carried over to the held-out scene's own keypoints: a held-out keypoint takes the
displacement track (``flow[t] - flow[0]``, px) of the neighbour's keypoint nearest it on the object (the same body
of `envs`' ``object_body_ids``, nearest in that body's frame: ``kp_body`` / ``kp_local`` of the demo file), added to
its own start (``flow[0]``). ``k > 1`` averages the k carried tracks; ``--linear-k`` fits them linearly in the
init around the held-out scene instead (:func:`local_linear`), which follows a flow that changes smoothly with the
scene further than the nearest one does. The result is scored by the generator's own
metrics (:func:`gfrl_jax.generator.train.flow_metrics`, as `gfrl eval-generator`: ADE / FDE on the reference's
visible points, δ-flow errors with and without the reference's mask) and printed beside the generator's figures
from an ``eval_heldout.json`` when given.

How to read it. The nearest scene is a few millimetres and degrees from the held-out one with 1536 training scenes
in Folding's range, and `experiments/flow_floor.py` found the expert's flows smooth at that scale (~1 px ADE per
mm). So where this predictor's error is well below the generator's, the data holds a better answer than the
generator gives (its error is fitting, not the data); where they are close, the generator does about as well as
copying the nearest demo, and more scenes rather than more training are the lever.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np
import tyro

import gfrl_jax  # noqa: F401  (XLA flags first)

# the generator's metrics reported here (gfrl_jax.generator.train.METRIC_KEYS' main ones)
MATCHES = ("body", "pixel", "cell")  # Args.match
SHOWN = ("ade_px", "fde_px", "delta_tr_px_same_mask", "delta_rot_px2_same_mask", "r_delta_same_mask")


@dataclasses.dataclass(frozen=True)
class Args:
    demos: tyro.conf.Positional[tuple[str, ...]]
    """Demo datasets (``gfrl build-demos`` output, format 2: with ``kp_local`` / ``kp_body``)."""
    k: tuple[int, ...] = (1,)
    """Neighbours averaged; one result per value."""
    linear_k: tuple[int, ...] = ()
    """Neighbours of a local linear fit (:func:`local_linear`; more than the init's entries); one result per value."""
    generator_eval: str = ""
    """Optional ``eval_heldout.json`` of `gfrl eval-generator` (or of `experiments/generator_gpu.sh`), whose
    per-task figures are printed beside these."""
    frames: int = 21
    """The generator's output frames F (`GeneratorConfig.frames`): the true flow at those frames, linearly
    interpolated back to every frame as the generator's sampler does, is scored too (the floor of that output
    format); 0: not scored."""
    batch: int = 64
    """Held-out examples scored per call of the metrics."""
    match: str = "body"
    """How a held-out keypoint finds its neighbour keypoint: ``"body"`` (the same body, nearest in its frame: the
    demo file's ``kp_body`` / ``kp_local``, a correspondence the generator is not given) or ``"pixel"`` (nearest
    initial image position, px, of any body: only what the generator's keypoint tokens carry, so where the two
    differ the body labels, not the scenes, hold the difference) or ``"cell"`` (body-blind for the held-out scene
    alone, as the generator is, :func:`match_cells`: its point takes the body of the neighbour's body centre
    nearest it in the image, then that body's point nearest it; the training scene's labels are training data)."""
    threshold: float = 40.0
    """ADE (px) above which an example counts as failed in the table's last column (Folding's folds along the
    wrong diagonal are 71 px on average, RESULTS.md issue 5)."""
    out: str = ""
    """Optional JSON path."""


def standardise(train: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``train [A, P]`` and ``query [B, P]`` init vectors, each entry centred and scaled by the training set's mean
    and standard deviation (entries constant over the training set are dropped: they cannot tell scenes apart)."""
    mu, sd = train.mean(0), train.std(0)
    keep = sd > 1e-9
    return (train[:, keep] - mu[keep]) / sd[keep], (query[:, keep] - mu[keep]) / sd[keep]


def nearest_scenes(train_init: np.ndarray, query_init: np.ndarray, k: int) -> np.ndarray:
    """``[B, k]`` indices into the training rows of each query's ``k`` nearest initial states (Euclidean, after
    :func:`standardise`), nearest first."""
    return _nearest(*standardise(np.asarray(train_init, np.float64), np.asarray(query_init, np.float64)), k)


def _sqdist(q: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``[Q, M]`` squared Euclidean distances between the rows of ``q [Q, P]`` and of ``n [M, P]``."""
    return np.sum((q[:, None, :] - n[None, :, :]) ** 2, axis=-1)


def _nearest(a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    """``[B, k]`` indices of the ``k`` rows of ``a [A, P]`` nearest each row of ``b [B, P]``, nearest first."""
    return np.argsort(_sqdist(b, a), axis=1, kind="stable")[:, :k]


def match_points(body_q: np.ndarray, local_q: np.ndarray, body_n: np.ndarray, local_n: np.ndarray) -> np.ndarray:
    """``[N]`` index of the neighbour's keypoint nearest each query keypoint on the object: the same body
    (``body_* [N]``) and the nearest position in that body's frame (``local_* [N, 3]``, m). A query point on a
    body none of the neighbour's points is on takes the nearest point of any body (its body frame's offset)."""
    d2 = _sqdist(local_q, local_n)  # [N, N]
    other = body_q[:, None] != body_n[None, :]
    d2 = np.where(other, d2 + 1e6, d2)
    return np.argmin(d2, axis=1)


def match_pixels(kp0_q: np.ndarray, kp0_n: np.ndarray) -> np.ndarray:
    """``[N]`` index of the neighbour's keypoint whose initial image position (``kp0_n [N, 2]``, px) is nearest each
    query keypoint's (``kp0_q [N, 2]``), whatever body either is on."""
    return np.argmin(_sqdist(kp0_q, kp0_n), axis=1)


def match_cells(kp0_q: np.ndarray, kp0_n: np.ndarray, body_n: np.ndarray) -> np.ndarray:
    """``[N]`` index of a neighbour keypoint for each query keypoint, the query's bodies unknown: each body's centre
    in the neighbour's image is the mean initial position of its points (``kp0_n [N, 2]`` px, ``body_n [N]``); a
    query point (``kp0_q [N, 2]``) takes the body whose centre is nearest it (the cell it lies in, for bodies of
    about one size: Folding's particles, whose domed discs show the nearest particle's on top) and is matched to
    that body's point nearest it."""
    bodies = np.unique(body_n)
    centres = np.stack([kp0_n[body_n == b].mean(axis=0) for b in bodies])  # [B, 2]
    cell = bodies[np.argmin(_sqdist(kp0_q, centres), axis=1)]  # [N]
    d2 = _sqdist(kp0_q, kp0_n)  # [N, N]
    return np.argmin(np.where(cell[:, None] != body_n[None, :], d2 + 1e12, d2), axis=1)


def carried_flow(kp0_q: np.ndarray, flow_n: np.ndarray, match: np.ndarray) -> np.ndarray:
    """``[T + 1, N, 2]`` tracks (px) of the query's keypoints (``kp0_q [N, 2]``, px at frame 0): each takes the
    displacement of its matched neighbour point (``flow_n [T + 1, N, >=2]``, ``match [N]``) from frame 0."""
    disp = flow_n[:, match, :2] - flow_n[:1, match, :2]
    return kp0_q[None] + disp


def local_linear(tracks: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """The intercept of the least-squares fit ``track ≈ a + B · dx`` over the neighbours: ``tracks [k, ...]`` the
    neighbours' carried tracks, ``dx [k, P]`` their standardised init minus the query's. The fit's value at the
    query (dx = 0), the first-order correction of the neighbours' mean for where they lie around it; directions the
    neighbours do not span (a discrete entry they share) are left out by the pseudo-inverse."""
    x = np.concatenate([np.ones((len(dx), 1)), dx], axis=1)  # [k, P + 1]
    coef = np.linalg.pinv(x, rcond=1e-6)[0]  # the intercept's row: [k]
    return np.tensordot(coef, tracks.reshape(len(tracks), -1), axes=1).reshape(tracks.shape[1:])


def _match(match: str, kp0_q, kp0_n, body_q, local_q, body_n, local_n) -> np.ndarray:
    if match == "body":
        return match_points(body_q, local_q, body_n, local_n)
    return match_pixels(kp0_q, kp0_n) if match == "pixel" else match_cells(kp0_q, kp0_n, body_n)


def predict(data: dict, k: int, linear: bool = False, match: str = "body") -> tuple[np.ndarray, np.ndarray]:
    """The carried-over flows of a demo file's held-out examples: ``([H, T + 1, N, 2] px, [H] their rows)``; the
    mean of the ``k`` neighbours' carried tracks, or with ``linear`` their :func:`local_linear` fit; ``match``:
    ``"body"`` (:func:`match_points`), ``"pixel"`` (:func:`match_pixels`) or ``"cell"`` (:func:`match_cells`)."""
    if match not in MATCHES:
        raise ValueError(f"match must be one of {MATCHES}, got {match!r}")
    split = np.asarray(data["split"])
    tr, ho = np.flatnonzero(split == 0), np.flatnonzero(split == 1)
    if len(tr) < k or len(ho) == 0:
        raise SystemExit(f"need ≥ {k} training and ≥ 1 held-out examples, got {len(tr)} and {len(ho)}")
    init = np.asarray(data["init"], np.float64).reshape(len(split), -1)
    flow = np.asarray(data["flow"], np.float32)
    body, local = np.asarray(data["kp_body"]), np.asarray(data["kp_local"], np.float32)
    std_tr, std_ho = standardise(init[tr], init[ho])
    idx = _nearest(std_tr, std_ho, k)  # [H, k] training rows (as nearest_scenes)
    out = np.empty((len(ho),) + flow.shape[1:3] + (2,), np.float32)
    for i, h in enumerate(ho):
        kp0 = flow[h, 0, :, :2]
        tracks = np.stack([carried_flow(kp0, flow[n], _match(match, kp0, flow[n, 0, :, :2], body[h], local[h],
                                                             body[n], local[n]))
                           for n in tr[idx[i]]])
        if linear:
            out[i] = local_linear(tracks, std_tr[idx[i]] - std_ho[i])
        else:
            out[i] = tracks.mean(axis=0)
    return out, ho


def on_frame_grid(uv: np.ndarray, frames: int) -> np.ndarray:
    """``uv [B, T + 1, N, 2]`` kept at the generator's F output frames and linearly interpolated back to all T + 1
    (:func:`gfrl_jax.generator.model.interp_matrix`, the sampler's own weights)."""
    from gfrl_jax.generator import model as gmodel

    cfg = gmodel.GeneratorConfig(horizon=uv.shape[1] - 1, frames=frames)
    w = gmodel.interp_matrix(cfg)  # [T + 1, F]
    return np.einsum("tf,bfnc->btnc", w, uv[:, gmodel.frame_times(cfg)]).astype(np.float32)


def score(pred: np.ndarray, true: np.ndarray, batch: int, threshold: float = 40.0) -> dict[str, float]:
    """Means over the examples of the generator's metrics (:func:`~gfrl_jax.generator.train.flow_metrics`; the
    counted ones, ADE / FDE, over examples with a visible point, as `gfrl eval-generator` does), plus the largest
    example ADE (``max_ade_px``) and the share of examples above ``threshold`` px (``share_above_threshold``)."""
    from gfrl_jax.generator import train as gtrain

    parts: dict[str, list[np.ndarray]] = {}
    for s in range(0, len(pred), batch):
        m = gtrain.flow_metrics(pred[s:s + batch], true[s:s + batch])
        for key, v in m.items():
            parts.setdefault(key, []).append(np.asarray(v))
    per = {key: np.concatenate(v) for key, v in parts.items()}
    out = gtrain.aggregate(per, np.zeros(len(pred), np.int32), ("task",))
    ade = per["ade_px"][per["ade_count"] > 0]
    out["max_ade_px"] = float(ade.max()) if len(ade) else float("nan")
    out["share_above_threshold"] = float(np.mean(ade > threshold)) if len(ade) else float("nan")
    return out


def main(a: Args) -> dict:
    from gfrl_jax import demos as gdemos
    from gfrl_jax.generator.train import REFERENCES

    if not a.demos:
        raise SystemExit("give at least one demo dataset (gfrl build-demos output)")
    if a.match not in MATCHES:
        raise SystemExit(f"--match must be one of {MATCHES}, got {a.match!r}")
    if any(k < 1 for k in a.k + a.linear_k):
        raise SystemExit(f"--k and --linear-k values must be ≥ 1, got {a.k} and {a.linear_k}")
    gen = {}
    if a.generator_eval:
        with open(a.generator_eval) as f:
            gen = json.load(f)
    predictors = [(f"knn{k}", k, False) for k in a.k] + [(f"lin{k}", k, True) for k in a.linear_k]
    names = ["static"] + (["grid"] if a.frames else []) + [p[0] for p in predictors]  # the table's rows, in order
    rows, result = [], {"demos": list(a.demos), "k": list(a.k), "match": a.match, "generator_eval": a.generator_eval,
                        "tasks": {}}
    for path in a.demos:
        data, meta = gdemos.load_demos(path)
        if "kp_local" not in data:
            raise SystemExit(f"{path}: a format-1 dataset (no kp_local / kp_body); rebuild it with gfrl build-demos")
        task = meta["task"]
        true = np.asarray(data["flow"], np.float32)[np.asarray(data["split"]) == 1]
        static = np.broadcast_to(REFERENCES["static/"](true), true.shape[:-1] + (2,))  # eval-generator's own
        res = {"examples": int(len(true)), "train_examples": int(np.sum(np.asarray(data["split"]) == 0)),
               "static": score(np.ascontiguousarray(static), true, a.batch, a.threshold)}
        if a.frames:
            res["grid"] = score(on_frame_grid(true[..., :2], a.frames), true, a.batch, a.threshold)
        for name, k, linear in predictors:
            t0 = time.time()
            pred, _ = predict(data, k, linear, a.match)
            res[name] = score(pred, true, a.batch, a.threshold)
            res[name]["seconds"] = round(time.time() - t0, 1)
        if f"{task}/ade_px" in gen:
            res["generator"] = {m: gen.get(f"{task}/{m}") for m in SHOWN}
        result["tasks"][f"{task} ({os.path.basename(path)})"] = res
        for name in names + (["generator"] if "generator" in res else []):
            r = res[name]
            rows.append((task, name, res["examples"], *(r.get(m, float("nan")) for m in SHOWN),
                         r.get("share_above_threshold", float("nan")), r.get("max_ade_px", float("nan"))))
    print("| task | predictor | held-out examples | ADE (px) | FDE (px) | δ_tr err, same mask (px) | "
          f"δ_rot err, same mask (px²) | R_δ, same mask | examples above {a.threshold:g} px | largest ADE (px) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for task, name, n, *v, above, worst in rows:
        label = {"static": "no motion", "generator": "the generator (its eval file)",
                 "grid": f"the true flow at {a.frames} frames, interpolated"}.get(
            name, f"nearest {name[3:]}" if name.startswith("knn") else f"local linear, {name[3:]} nearest")
        print(f"| {task} | {label} | {n} | " + " | ".join(f"{x:.2f}" if m != "r_delta_same_mask" else f"{x:.3f}"
                                                            for m, x in zip(SHOWN, v, strict=True))
              + (" | – | – |" if name == "generator" else f" | {100 * above:.1f} % | {worst:.1f} |"))
    if a.out:
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with open(a.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
