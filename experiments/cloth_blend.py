"""Folding's flows as a continuous cloth would give them: each keypoint moved by the bilinear blend of its four
surrounding particles' tracks instead of its own particle's (issue 5; what a cloth model whose surface points
interpolate the particle lattice would record), written as a new demo file for `experiments/knn_flow.py` and
`gfrl eval-generator`.

    python experiments/cloth_blend.py data/folding_arm_grid-5-subgoal-grasp.npz --out /tmp/folding_blend.npz
    python experiments/knn_flow.py /tmp/folding_blend.npz --k 1 --linear-k 24 --match cell
    python experiments/cloth_blend.py particle64.npz --out /tmp/b.npz --compare blend64.npz   # the env's own blend

Why. `envs.folding`'s particles never rotate and each keypoint rides one particle (the disc its camera ray hit),
so every point of a particle has that particle's track and the flow field is piecewise constant over the lattice's
cells: a point a few px across a cell's edge follows another particle, tens of px away at the fold's end
(RESULTS.md issue 5, session 52). A tracked real cloth's flow is continuous over its surface.

How (offline, from the demo file alone). A particle's image track is the track of any keypoint on it (all of its
points share one displacement: the mean over them is taken). A keypoint's place on the flat cloth at reset, in
lattice units, is its particle's (i, j) plus its offset from the particle (``kp_local``, world axes, as the
particles never rotate) turned into the cloth frame (yaw ``φ − π/4`` from the demo's ``init``, `envs.folding`'s
``diagonal_angle``) over the spacing; a point on an edge disc's rim, past the edge particles, takes its nearest
place on the lattice's edge (so it translates with the edge, `envs.folding`'s rim rule). Its new track is its own
first position plus the bilinear blend of the displacements of the cell's four corner particles (in px: the
projection's blend, not the blend's projection, a small difference at these depths). A point on the handle (higher
than ``HANDLE_POINT_Z`` above its particle, as in the env) or whose cell has a
corner particle with no keypoint in that demo keeps its own track (the printed report's ``blended_share``: the
share blended). Visibility flags are kept. Everything else of the file
is copied, with ``meta["cloth_blend"] = true``. `envs.folding`'s ``surface="blend"`` builds the same cloth into
the env (the 3-D point blended, then projected), so its demo files need no rewriting.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import tyro

import gfrl_jax  # noqa: F401  (XLA flags first)
from envs.folding import CLOTH_SIDE, HANDLE_POINT_Z, LAYOUT_DIAGONAL  # the env's cloth, and its rigid-handle rule


@dataclasses.dataclass(frozen=True)
class Args:
    demos: tyro.conf.Positional[str]
    """A Folding demo file (`gfrl build-demos --task folding`, format 2: with ``kp_local`` / ``kp_body``)."""
    out: str
    """Where to write the blended demo file (.npz)."""
    compare: str = ""
    """Optional demo file built by the env with ``surface=blend`` from the same resets (same seed and count): the
    report then gives how far its flows lie from this offline blend (px, on points visible in both and blended
    here), the check that the env's cloth is this one."""


def lattice_coords(body: np.ndarray, local: np.ndarray, init: np.ndarray, grid: int) -> np.ndarray:
    """``[N, 2]`` lattice coordinates (i, j), in cells, of keypoints on particles ``body [N]`` (index of the
    particle, row-major: ``i · grid + j``) at offsets ``local [N, 3]`` (m, world axes) for the cloth of
    ``init [4]`` (centre x, centre y, yaw offset, layout), clamped to ``[0, grid − 1]`` (a point on an edge
    disc's rim: its nearest place on the lattice's edge)."""
    phi = (LAYOUT_DIAGONAL[1] if init[3] > 0.5 else LAYOUT_DIAGONAL[0]) + init[2]
    yaw = phi - 0.25 * np.pi
    c, s = np.cos(yaw), np.sin(yaw)
    # world offset -> cloth frame: R(−yaw)
    off = np.stack([c * local[:, 0] + s * local[:, 1], -s * local[:, 0] + c * local[:, 1]], axis=-1)
    spacing = CLOTH_SIDE / (grid - 1)
    ij = np.stack([body // grid, body % grid], axis=-1).astype(np.float64)
    return np.clip(ij + off / spacing, 0.0, grid - 1.0)


def blend_tracks(flow: np.ndarray, body: np.ndarray, coords: np.ndarray, grid: int,
                 rigid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One demo's blended tracks: ``flow [T + 1, N, 3]`` (u, v, visible), ``body [N]`` particle indices,
    ``coords [N, 2]`` lattice coordinates (:func:`lattice_coords`), ``rigid [N]`` bool (optional): points that keep
    their own track (the handle's). Returns the new ``[T + 1, N, 3]`` and ``[N]`` bool, True where the blend was
    applied (not rigid, and every corner of the point's cell carries a keypoint)."""
    disp = flow[:, :, :2] - flow[:1, :, :2]  # [T + 1, N, 2]
    part = np.full((grid * grid,) + disp.shape[:1] + (2,), np.nan)
    for b in np.unique(body):
        part[b] = disp[:, body == b].mean(axis=1)
    i0 = np.minimum(np.floor(coords[:, 0]).astype(int), grid - 2)
    j0 = np.minimum(np.floor(coords[:, 1]).astype(int), grid - 2)
    fa, fb = coords[:, 0] - i0, coords[:, 1] - j0
    corners = [(0, 0, (1 - fa) * (1 - fb)), (1, 0, fa * (1 - fb)), (0, 1, (1 - fa) * fb), (1, 1, fa * fb)]
    blended = np.zeros_like(disp)
    for di, dj, w in corners:
        blended += w[None, :, None] * np.transpose(part[(i0 + di) * grid + (j0 + dj)], (1, 0, 2))
    ok = np.all(np.isfinite(blended), axis=(0, 2)) & (True if rigid is None else ~np.asarray(rigid, bool))
    out = flow.astype(np.float64).copy()
    out[:, ok, :2] = flow[:1, ok, :2] + blended[:, ok]
    return out, ok


def main(a: Args) -> dict:
    from gfrl_jax import demos as gdemos

    data, meta = gdemos.load_demos(a.demos)
    if meta.get("task") != "folding":
        raise SystemExit(f"{a.demos}: a {meta.get('task')!r} dataset; cloth_blend.py takes Folding's")
    if "kp_local" not in data:
        raise SystemExit(f"{a.demos}: a format-1 dataset (no kp_local / kp_body); rebuild it with gfrl build-demos")
    grid = int(dict(meta.get("env_overrides") or {}).get("grid", 7))
    flow = np.asarray(data["flow"], np.float32)
    body, local = np.asarray(data["kp_body"]), np.asarray(data["kp_local"], np.float64)
    init = np.asarray(data["init"], np.float64).reshape(len(flow), -1)
    if int(body.max()) >= grid * grid:
        raise SystemExit(f"{a.demos}: keypoint body index {int(body.max())} ≥ grid² = {grid * grid}")
    new = np.empty_like(flow)
    applied = np.zeros(body.shape, bool)
    for d in range(len(flow)):
        blended, applied[d] = blend_tracks(flow[d], body[d], lattice_coords(body[d], local[d], init[d], grid), grid,
                                           rigid=local[d, :, 2] > HANDLE_POINT_Z)
        new[d] = blended
    out = {k: np.asarray(data[k]) for k in data if k != "flow"}
    out["flow"] = new.astype(np.asarray(data["flow"]).dtype)
    out["meta"] = np.array(json.dumps({**meta, "cloth_blend": True}))
    np.savez(a.out, **out)
    moved = np.abs(new[..., :2] - flow[..., :2]).max(axis=1)  # [D, N, 2]
    report = {"demos": len(flow), "grid": grid, "blended_share": float(applied.mean()),
              "mean_px_change": float(np.mean(np.linalg.norm(new[..., :2] - flow[..., :2], axis=-1))),
              "max_px_change": float(moved.max())}
    if a.compare:
        other, other_meta = gdemos.load_demos(a.compare)
        if not dict(other_meta.get("env_overrides") or {}).get("surface") == "blend":
            raise SystemExit(f"{a.compare}: not built with surface=blend (its overrides: "
                             f"{other_meta.get('env_overrides')})")
        if not np.allclose(np.asarray(other["init"]), np.asarray(data["init"])):
            raise SystemExit(f"{a.compare}: other resets than {a.demos} (build both with the same seed and count)")
        env_flow = np.asarray(other["flow"], np.float32)
        both = (env_flow[..., 2] > 0.5) & (new[..., 2] > 0.5) & applied[:, None, :]  # [D, T + 1, N]
        err = np.linalg.norm(env_flow[..., :2] - new[..., :2], axis=-1)[both]
        gap = np.linalg.norm(env_flow[..., :2] - flow[..., :2], axis=-1)[both]
        report["compare"] = {"points": int(both.sum()), "env_vs_offline_mean_px": float(err.mean()),
                             "env_vs_offline_p99_px": float(np.quantile(err, 0.99)),
                             "env_vs_particle_mean_px": float(gap.mean())}
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main(tyro.cli(Args))
