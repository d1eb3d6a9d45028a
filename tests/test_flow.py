"""δ-flow (eqs. 1–2) and rewards (eqs. 4–5) against slow NumPy references."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gfrl_jax.flow import (
    DeltaFlow,
    delta_flow,
    flow_matching_reward,
    frame_match,
    held_flow_term,
    hybrid_reward,
    motion_onset,
    motion_scale_factor,
    object_delta_flow,
    object_flow_error2,
    prior_frame,
    progress_candidates,
    reward_terms,
    soft_gate,
)

RTOL = 1e-5
ATOL = 1e-3  # pixel coordinates of order 100 in float32: products of order 1e4


def _ref_delta_flow(points: np.ndarray, visible: np.ndarray | None, normalize: bool = False):
    """Loop-based reference for one trajectory ``[T, N, 2]`` (float64)."""
    p = np.asarray(points, np.float64)
    t_len, n, _ = p.shape
    vis = np.ones((t_len, n)) if visible is None else np.asarray(visible, np.float64)
    cen = np.zeros((t_len, 2))
    tr = np.zeros((t_len, 2))
    rot = np.zeros(t_len)
    for t in range(t_len):
        w = [vis[t, i] * vis[0, i] for i in range(n)]
        sw = sum(w)
        if sw == 0:
            cen[t] = [sum(p[t, i, k] for i in range(n)) / n for k in range(2)]
            continue
        c = [sum(w[i] * p[t, i, k] for i in range(n)) / sw for k in range(2)]
        c0 = [sum(w[i] * p[0, i, k] for i in range(n)) / sw for k in range(2)]
        cen[t] = c
        tr[t] = [c[0] - c0[0], c[1] - c0[1]]
        acc = 0.0
        for i in range(n):
            ax, ay = p[t, i, 0] - c[0], p[t, i, 1] - c[1]
            bx, by = p[0, i, 0] - c0[0], p[0, i, 1] - c0[1]
            cr = ax * by - ay * bx
            if normalize:
                cr /= np.hypot(ax, ay) * np.hypot(bx, by) + 1e-8
            acc += w[i] * cr
        rot[t] = acc / sw
    return cen, tr, rot


def _ref_batched(points, visible, normalize=False):
    lead = points.shape[:-3]
    flat_p = points.reshape((-1,) + points.shape[-3:])
    flat_v = None if visible is None else visible.reshape((-1,) + visible.shape[-2:])
    outs = [_ref_delta_flow(flat_p[b], None if flat_v is None else flat_v[b], normalize) for b in range(len(flat_p))]
    cen = np.stack([o[0] for o in outs]).reshape(lead + points.shape[-3:-2] + (2,))
    tr = np.stack([o[1] for o in outs]).reshape(lead + points.shape[-3:-2] + (2,))
    rot = np.stack([o[2] for o in outs]).reshape(lead + points.shape[-3:-2])
    return cen, tr, rot


@pytest.fixture(scope="module")
def traj():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 480, size=(2, 3, 6, 7, 2)).astype(np.float32)
    visible = rng.uniform(size=(2, 3, 6, 7)) > 0.3
    visible[0, 0, 0, :] = False  # no reference point at all: every frame falls back
    visible[0, 1, 3, :] = False  # one empty frame
    visible[1, 2, 0, :3] = False  # reference partly hidden
    return points, visible


def _check(df: DeltaFlow, ref, atol=ATOL):
    np.testing.assert_allclose(df.centroid, ref[0], rtol=RTOL, atol=atol)
    np.testing.assert_allclose(df.translation, ref[1], rtol=RTOL, atol=atol)
    np.testing.assert_allclose(df.rotation, ref[2], rtol=RTOL, atol=atol * 100)


def test_delta_flow_unmasked_matches_reference(traj):
    points, _ = traj
    df = delta_flow(jnp.asarray(points))
    assert df.centroid.shape == (2, 3, 6, 2) and df.rotation.shape == (2, 3, 6)
    _check(df, _ref_batched(points, None))
    assert df.vector().shape == (2, 3, 6, 3)
    np.testing.assert_array_equal(df.vector()[..., :2], df.translation)
    np.testing.assert_array_equal(df.vector()[..., 2], df.rotation)
    # Frame 0 is the reference: zero translation, and zero rotation (a × a = 0).
    np.testing.assert_allclose(df.translation[..., 0, :], 0.0, atol=1e-3)
    assert np.all(np.asarray(df.rotation[..., 0]) == pytest.approx(0.0, abs=1e-1))


def test_delta_flow_masked_matches_reference(traj):
    points, visible = traj
    df = delta_flow(jnp.asarray(points), jnp.asarray(visible))
    _check(df, _ref_batched(points, visible))
    # The fallback frames: translation and rotation 0, centroid the plain mean.
    np.testing.assert_array_equal(df.translation[0, 0], 0.0)
    np.testing.assert_array_equal(df.rotation[0, 1, 3], 0.0)
    np.testing.assert_allclose(df.centroid[0, 1, 3], points[0, 1, 3].mean(0), rtol=1e-5)
    # Float masks behave like bool masks.
    df_f = delta_flow(jnp.asarray(points), jnp.asarray(visible, jnp.float32))
    np.testing.assert_allclose(df_f.rotation, df.rotation, rtol=1e-6)


def test_object_delta_flow_is_each_objects_own_delta_flow(traj):
    """Per-object δ-flow: object g's fields are the reference δ-flow of the points with ``group == g`` (the mask
    and the group together; a group with no point is 0 with the fallback centroid); a group outside 0 … G − 1
    counts nowhere; and eq. 4's error sums the objects' squared errors by channel."""
    points, visible = traj
    rng = np.random.default_rng(1)
    group = rng.integers(0, 3, size=points.shape[:-3] + points.shape[-2:-1])  # [2, 3, N]
    group[0, 0, :] = 3  # no point in any of the G = 3 objects
    group[1, 1, :] = 0  # object 0 alone: 1 and 2 empty
    df = object_delta_flow(jnp.asarray(points), jnp.asarray(visible), jnp.asarray(group), 3)
    assert df.centroid.shape == (2, 3, 3, 6, 2) and df.rotation.shape == (2, 3, 3, 6)
    for g in range(3):
        mask = visible & (group[..., None, :] == g)
        _check(jax.tree_util.tree_map(lambda x, g=g: x[:, :, g], df), _ref_batched(points, mask))
    np.testing.assert_array_equal(df.translation[0, 0], 0.0)
    np.testing.assert_array_equal(df.rotation[1, 1, 1:], 0.0)
    alone = delta_flow(jnp.asarray(points[1, 1]), jnp.asarray(visible[1, 1]))  # every point in object 0
    np.testing.assert_allclose(df.translation[1, 1, 0], alone.translation, rtol=1e-6, atol=1e-4)
    obs, gen = rng.normal(size=(4, 3, 3)) * 10, rng.normal(size=(4, 3, 3)) * 10
    tr, rot = object_flow_error2(jnp.asarray(obs), jnp.asarray(gen))
    d = obs - gen
    np.testing.assert_allclose(tr, [sum(d[b, g, 0] ** 2 + d[b, g, 1] ** 2 for g in range(3)) for b in range(4)],
                               rtol=1e-5)
    np.testing.assert_allclose(rot, [sum(d[b, g, 2] ** 2 for g in range(3)) for b in range(4)], rtol=1e-5)


def test_delta_flow_normalized_matches_reference(traj):
    points, visible = traj
    df = delta_flow(jnp.asarray(points), jnp.asarray(visible), normalize_rotation=True)
    ref = _ref_batched(points, visible, normalize=True)
    np.testing.assert_allclose(df.rotation, ref[2], rtol=1e-4, atol=1e-5)
    assert np.all(np.abs(np.asarray(df.rotation)) <= 1.0 + 1e-5)


def test_none_mask_equals_all_ones(traj):
    points, _ = traj
    a = delta_flow(jnp.asarray(points))
    b = delta_flow(jnp.asarray(points), jnp.ones(points.shape[:-1], bool))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6)


def test_rigid_motion_properties():
    """Rotating a point set by θ about its centroid and shifting it by s (image axes)."""
    rng = np.random.default_rng(1)
    base = rng.normal(size=(9, 2)) * 30.0 + 240.0
    base_c = base.mean(0)
    thetas = np.linspace(0.0, 1.2, 5)
    shifts = np.stack([np.linspace(0, 40, 5), np.linspace(0, -25, 5)], -1)
    frames = []
    for th, s in zip(thetas, shifts, strict=True):
        r = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        frames.append((base - base_c) @ r.T + base_c + s)
    pts = jnp.asarray(np.stack(frames), jnp.float32)  # [T, N, 2]
    df = delta_flow(pts)
    np.testing.assert_allclose(df.translation, shifts, atol=2e-3)
    # (R b) × b = −|b|² sin θ: unnormalised rotation = −mean|b|² sin θ, normalised = −sin θ.
    r2 = np.mean(np.sum((base - base_c) ** 2, -1))
    np.testing.assert_allclose(df.rotation, -r2 * np.sin(thetas), rtol=1e-4, atol=0.05)
    dfn = delta_flow(pts, normalize_rotation=True)
    np.testing.assert_allclose(dfn.rotation, -np.sin(thetas), atol=1e-4)


def test_delta_flow_jit_vmap(traj):
    points, visible = traj
    p, v = jnp.asarray(points[0]), jnp.asarray(visible[0])  # [3, T, N, 2], [3, T, N]
    direct = delta_flow(p, v)
    jitted = jax.jit(delta_flow, static_argnames="normalize_rotation")(p, v)
    vmapped = jax.vmap(delta_flow)(p, v)
    for leaves in zip(jax.tree.leaves(direct), jax.tree.leaves(jitted), jax.tree.leaves(vmapped), strict=True):
        np.testing.assert_allclose(leaves[1], leaves[0], rtol=1e-6, atol=1e-4)
        np.testing.assert_allclose(leaves[2], leaves[0], rtol=1e-6, atol=1e-4)


def _ref_fm(o, g, c, rot_weight=1.0):
    out = np.zeros(o.shape[:-1])
    for idx in np.ndindex(out.shape):
        w = (1.0, 1.0, rot_weight)
        sq = sum(w[k] * (float(o[idx][k]) - float(g[idx][k])) ** 2 for k in range(3))
        out[idx] = 1.0 - min(max(sq / c, 0.0), 1.0)
    return out


def test_flow_matching_reward():
    rng = np.random.default_rng(2)
    o = rng.normal(size=(4, 5, 3)).astype(np.float32) * 3
    g = rng.normal(size=(4, 5, 3)).astype(np.float32) * 3
    for c in (0.5, 10.0, 100.0):
        np.testing.assert_allclose(flow_matching_reward(o, g, c), _ref_fm(o, g, c), rtol=RTOL, atol=1e-6)
    r = flow_matching_reward(o, o, 1.0)
    np.testing.assert_array_equal(r, 1.0)
    assert np.all(np.asarray(flow_matching_reward(o, g, 1e-3)) >= 0.0)
    # Broadcastable scale, traced and vmapped scale (a sweep).
    cs = jnp.array([1.0, 10.0, 100.0])
    swept = jax.jit(jax.vmap(flow_matching_reward, in_axes=(None, None, 0)))(o, g, cs)
    assert swept.shape == (3, 4, 5)
    for i, c in enumerate(np.asarray(cs)):
        np.testing.assert_allclose(swept[i], _ref_fm(o, g, c), rtol=RTOL, atol=1e-6)
    per_row = flow_matching_reward(o, g, jnp.array([1.0, 2.0, 3.0, 4.0])[:, None])
    np.testing.assert_allclose(per_row[2], _ref_fm(o[2], g[2], 3.0), rtol=RTOL, atol=1e-6)


def test_flow_matching_reward_rotation_weight():
    """λ on the squared rotation error (ours): against the NumPy reference; λ = 0 scores translation alone, a
    traced λ can be vmapped (a sweep), and flow_error2 is the weighted numerator."""
    from gfrl_jax.flow import flow_error2

    rng = np.random.default_rng(3)
    o = rng.normal(size=(4, 5, 3)).astype(np.float32) * 3
    g = rng.normal(size=(4, 5, 3)).astype(np.float32) * 3
    g_turned = g.copy()
    g_turned[..., 2] += 50.0  # a rotation error only
    for lam in (0.0, 0.01, 1.0, 4.0):
        np.testing.assert_allclose(flow_matching_reward(o, g, 100.0, lam), _ref_fm(o, g, 100.0, lam),
                                   rtol=RTOL, atol=1e-6)
        want = np.sum((o[..., :2] - g[..., :2]) ** 2, -1) + lam * (o[..., 2] - g[..., 2]) ** 2
        np.testing.assert_allclose(flow_error2(o, g, lam), want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(flow_matching_reward(o, g_turned, 100.0, 0.0), flow_matching_reward(o, g, 100.0, 0.0),
                               rtol=1e-6)
    assert np.all(np.asarray(flow_matching_reward(o, g_turned, 100.0)) < np.asarray(
        flow_matching_reward(o, g_turned, 100.0, 0.01)) + 1e-6)
    # translation-only vectors ([..., 2]) have no rotation channel: the plain squared norm
    want2 = 1.0 - np.clip(np.sum((o[..., :2] - g[..., :2]) ** 2, -1) / 100.0, 0.0, 1.0)
    np.testing.assert_allclose(flow_matching_reward(o[..., :2], g[..., :2], 100.0), want2, rtol=RTOL, atol=1e-6)
    lams = jnp.array([0.0, 0.5, 1.0])
    swept = jax.jit(jax.vmap(flow_matching_reward, in_axes=(None, None, None, 0)))(o, g, 30.0, lams)
    for i, lam in enumerate(np.asarray(lams)):
        np.testing.assert_allclose(swept[i], _ref_fm(o, g, 30.0, float(lam)), rtol=RTOL, atol=1e-6)


def _ref_hybrid(d, sub, suc, r, a, b, tau):
    out = {k: np.zeros(d.shape) for k in ("approach", "subgoal", "flow", "success", "total")}
    for i in np.ndindex(d.shape):
        if suc[i]:
            out["success"][i] = 1.0
            out["total"][i] = 1.0
        elif sub[i]:
            out["subgoal"][i] = a
            out["flow"][i] = b * r[i]
            out["total"][i] = a + b * r[i]
        else:
            out["approach"][i] = a * (1.0 - np.tanh(tau * d[i]))
            out["total"][i] = out["approach"][i]
    return out


@pytest.fixture(scope="module")
def reward_inputs():
    rng = np.random.default_rng(3)
    shape = (6, 5)
    d = rng.uniform(0, 0.5, shape).astype(np.float32)
    sub = rng.uniform(size=shape) > 0.5
    suc = rng.uniform(size=shape) > 0.7
    r = rng.uniform(size=shape).astype(np.float32)
    return d, sub, suc, r


def test_motion_scale_factor_matches_reference():
    """C's per-episode factor: (max_t ‖δ_tr^t‖ / ref)², the motion floored at 1 px, per leading index; 1 when off."""
    rng = np.random.default_rng(3)
    tr = rng.normal(size=(4, 101, 2)).astype(np.float32) * np.array([5.0, 40.0, 120.0, 0.0])[:, None, None]
    got = np.asarray(motion_scale_factor(tr, 300.0))
    want = np.square(np.maximum(np.linalg.norm(tr, axis=-1).max(-1), 1.0) / 300.0)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert got[3] == pytest.approx(1 / 300.0**2)  # a still prior: the 1 px floor
    np.testing.assert_array_equal(np.asarray(motion_scale_factor(tr, 0.0)), np.ones(4))


@pytest.mark.parametrize("params", [(0.25, 0.75, 10.0), (0.1, 0.5, 3.0)])
def test_hybrid_reward_and_terms(reward_inputs, params):
    d, sub, suc, r = reward_inputs
    a, b, tau = params
    ref = _ref_hybrid(d, sub, suc, r, a, b, tau)
    np.testing.assert_allclose(hybrid_reward(d, sub, suc, r, a, b, tau), ref["total"], rtol=RTOL, atol=1e-6)
    # Flags as 0/1 floats give the same.
    np.testing.assert_allclose(
        hybrid_reward(d, sub.astype(np.float32), suc.astype(np.float32), r, a, b, tau),
        ref["total"],
        rtol=RTOL,
        atol=1e-6,
    )
    terms = reward_terms(d, sub.astype(np.float32), suc, r, a, b, tau)
    assert set(terms) == {
        "reward/approach",
        "reward/subgoal",
        "reward/flow",
        "reward/success",
        "reward/total",
    }
    for k in ("approach", "subgoal", "flow", "success", "total"):
        np.testing.assert_allclose(terms[f"reward/{k}"], ref[k], rtol=RTOL, atol=1e-6, err_msg=k)
    parts = sum(terms[f"reward/{k}"] for k in ("approach", "subgoal", "flow", "success"))
    np.testing.assert_allclose(parts, terms["reward/total"], rtol=1e-6)


def test_hybrid_defaults_are_paper_values():
    # Eq. 5 with α = 0.25, β = 0.75, τ = 10.
    assert float(hybrid_reward(0.0, False, False, 0.3)) == pytest.approx(0.25)
    assert float(hybrid_reward(0.1, False, False, 0.3)) == pytest.approx(0.25 * (1 - np.tanh(1.0)))
    assert float(hybrid_reward(0.1, True, False, 0.3)) == pytest.approx(0.25 + 0.75 * 0.3)
    assert float(hybrid_reward(0.1, True, True, 0.3)) == pytest.approx(1.0)
    assert float(hybrid_reward(0.1, 0.0, 1.0, 0.3)) == pytest.approx(1.0)


def test_gate_and_held_share_match_reference(reward_inputs):
    """The flow term's two knobs (ours) against their definitions, looped in NumPy: the soft gate is 1 where the
    0/1 gate is open and the floor where it is shut; the held share maps R_δ ∈ [0, 1] onto [s, 1], so that the
    subgoal's reward α + β (s + (1 − s) R_δ) lies between α + β s and α + β, and s = 0 / floor = 1 change nothing."""
    d, sub, suc, r = reward_inputs
    gate = (np.arange(r.size).reshape(r.shape) % 3 == 0).astype(np.float32)
    for floor in (0.0, 0.2, 1.0):
        want = np.array([1.0 if g > 0.5 else floor for g in gate.ravel()], np.float32).reshape(gate.shape)
        np.testing.assert_allclose(soft_gate(jnp.asarray(gate), floor), want, rtol=1e-6)
    for share in (0.0, 0.2, 1.0):
        got = np.asarray(held_flow_term(jnp.asarray(r), share))
        np.testing.assert_allclose(got, share + (1 - share) * r, rtol=1e-6, atol=1e-7)
        assert np.all(got >= share - 1e-6) and np.all(got <= 1.0 + 1e-6)
        total = np.asarray(hybrid_reward(d, sub, suc, got))
        ref = _ref_hybrid(d, sub, suc, share + (1 - share) * r, 0.25, 0.75, 10.0)["total"]
        np.testing.assert_allclose(total, ref, rtol=RTOL, atol=1e-6)
        held = sub & ~suc
        assert np.all(total[held] >= 0.25 + 0.75 * share - 1e-6) and np.all(total <= 1.0 + 1e-6)
    np.testing.assert_allclose(held_flow_term(jnp.asarray(r), 0.0), r, rtol=1e-6)
    np.testing.assert_allclose(soft_gate(jnp.asarray(gate), 1.0), np.ones_like(gate))


def test_rewards_jit_vmap_traced_hyperparameters(reward_inputs):
    d, sub, suc, r = reward_inputs
    alphas = jnp.array([0.25, 0.1])
    taus = jnp.array([10.0, 2.0])
    f = jax.jit(jax.vmap(hybrid_reward, in_axes=(None, None, None, None, 0, None, 0)))
    out = f(d, sub, suc, r, alphas, 0.75, taus)
    g = jax.jit(jax.vmap(reward_terms, in_axes=(None, None, None, None, 0, None, 0)))
    terms = g(d, sub, suc, r, alphas, 0.75, taus)
    for i in range(2):
        ref = _ref_hybrid(d, sub, suc, r, float(alphas[i]), 0.75, float(taus[i]))
        np.testing.assert_allclose(out[i], ref["total"], rtol=RTOL, atol=1e-6)
        np.testing.assert_allclose(terms["reward/approach"][i], ref["approach"], rtol=RTOL, atol=1e-6)
    # vmap over the batch axis of the inputs themselves.
    per_env = jax.vmap(hybrid_reward)(d, sub, suc, r)
    np.testing.assert_allclose(per_env, hybrid_reward(d, sub, suc, r), rtol=1e-6)


# ---- time alignment (ours): motion onset and the prior frame of step t -------------------------------------------


def _ref_onset(vec: np.ndarray, threshold: float, channels: str = "translation") -> int:
    """Slow reference: scan the frames for the first one whose eq.-4 vector (its translation, or all of it)
    reaches the threshold."""
    n = 2 if channels == "translation" else 3
    for t in range(vec.shape[0]):
        if np.sqrt(np.sum(vec[t, :n].astype(np.float64) ** 2)) >= threshold:
            return t
    return vec.shape[0] - 1


def _ref_frame(t: int, subgoal_t: int, onset: int, horizon: int, alignment: str) -> int:
    if alignment == "episode":
        return min(t, horizon - 1)
    if subgoal_t < 0:  # not grasped yet: the demo before its object moved
        return min(t, onset)
    return max(0, min(onset + (t - subgoal_t), horizon - 1))


def test_motion_onset_matches_reference():
    rng = np.random.default_rng(3)
    horizon = 21
    vecs = np.zeros((6, horizon, 3), np.float32)
    for b, start in enumerate((0, 3, 9, 20, None, 5)):
        if start is not None:  # at rest, then a ramp from frame `start` (frame 0 stays 0 as in a real prior)
            ramp = np.clip(np.arange(horizon) - start + 1, 0, None)[:, None] * rng.uniform(0.5, 3.0, 3)
            vecs[b] = ramp * (np.arange(horizon) > 0)[:, None]
    vecs += rng.normal(0.0, 0.3, vecs.shape).astype(np.float32) * (np.arange(horizon) > 0)[None, :, None]
    for channels in ("translation", "all"):
        for threshold in (1.0, 4.0, 25.0):
            got = np.asarray(jax.jit(motion_onset, static_argnums=2)(jnp.asarray(vecs), threshold, channels))
            want = np.array([_ref_onset(v, threshold, channels) for v in vecs])
            np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int32
    assert int(motion_onset(jnp.zeros((horizon, 3)), 4.0)) == horizon - 1  # never moves: the last frame
    # a still object whose rotation channel reads noise: only "all" takes the noise for motion
    noisy = np.zeros((horizon, 3), np.float32)
    noisy[1:, 2] = 6.0
    noisy[12:, 0] = 5.0
    assert int(motion_onset(jnp.asarray(noisy), 4.0)) == 12
    assert int(motion_onset(jnp.asarray(noisy), 4.0, "all")) == 1
    with pytest.raises(ValueError, match="channels must be one of translation, all"):
        motion_onset(jnp.asarray(noisy), 4.0, "rotation")


@pytest.mark.parametrize("alignment", ["episode", "subgoal"])
def test_prior_frame_matches_reference(alignment):
    horizon = 101
    ts, sgs, ons = np.meshgrid(np.arange(0, 105, 3), np.array([-1, 0, 7, 30, 64, 100]), np.array([0, 12, 40, 100]),
                               indexing="ij")
    ts, sgs, ons = (x.ravel() for x in (ts, sgs, ons))
    keep = (sgs < 0) | (sgs <= ts)  # a first subgoal step never lies in the future
    ts, sgs, ons = ts[keep], sgs[keep], ons[keep]
    f = jax.jit(jax.vmap(lambda t, s, o: prior_frame(t, s, o, horizon, alignment)))
    got = np.asarray(f(jnp.asarray(ts), jnp.asarray(sgs), jnp.asarray(ons)))
    want = np.array([_ref_frame(int(t), int(s), int(o), horizon, alignment)
                     for t, s, o in zip(ts, sgs, ons, strict=True)])
    np.testing.assert_array_equal(got, want)


def test_frame_match_matches_reference():
    rng = np.random.default_rng(4)
    prior = np.cumsum(rng.normal(0.0, 3.0, (5, 41, 3)), axis=1).astype(np.float32)  # [B, F, 3] random walks
    observed = prior[np.arange(5), [3, 10, 40, 0, 22]] + rng.normal(0.0, 0.5, (5, 3)).astype(np.float32)
    frame = np.array([3, 2, 35, 40, 22])
    got = [np.asarray(x) for x in jax.jit(frame_match)(observed, prior, frame)]
    for b in range(5):
        err = [float(np.sqrt(sum((float(observed[b, c]) - float(prior[b, j, c])) ** 2 for c in range(3))))
               for j in range(prior.shape[1])]
        best = min(range(len(err)), key=lambda j: (err[j], j))
        np.testing.assert_allclose(got[0][b], err[frame[b]], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(got[1][b], err[best], rtol=1e-5, atol=1e-5)
        assert got[2][b] == best - frame[b]
    # a motion run twice as fast as the prior sits ahead of the aligned frame by the frames it has gained
    ramp = np.stack([np.arange(101.0), np.zeros(101), np.zeros(101)], -1)
    err_a, err_b, off = frame_match(ramp[60], ramp, 30)
    assert float(off) == 30.0 and float(err_b) == 0.0 and float(err_a) == 30.0


def _ref_progress(observed: np.ndarray, prior: np.ndarray, subgoal: np.ndarray, anchor: int, window: int) -> list:
    """The "progress" alignment run step by step in plain Python: frames chosen at t = 0 … L − 1."""
    horizon, pointer, first, chosen = prior.shape[0], 0, -1, []
    for t in range(observed.shape[0]):
        if first < 0 and subgoal[t]:
            first = t
        if first < 0:
            cands = [min(t, anchor)] * (window + 1)
        else:
            lo = max(pointer, anchor + t - first)
            cands = [min(lo + i, horizon - 1) for i in range(window + 1)]
        errs = [sum((float(observed[t, c]) - float(prior[j, c])) ** 2 for c in range(3)) for j in cands]
        pointer = cands[min(range(window + 1), key=lambda i: (errs[i], i))]
        chosen.append(pointer)
    return chosen


@pytest.mark.parametrize("window", [1, 3])
def test_progress_alignment_matches_reference(window):
    rng = np.random.default_rng(7)
    horizon, length, anchor = 41, 40, 6
    prior = np.cumsum(np.abs(rng.normal(0.0, 2.0, (horizon, 3))), axis=0).astype(np.float32)
    prior[: anchor + 1] = 0.0  # the demo's object rests until its grasp frame
    # the agent grasps at step 12 and then follows the demo's path at an uneven pace, ending at its last frame
    path = np.clip(np.concatenate([np.zeros(12), anchor + np.cumsum(rng.integers(0, 4, length - 12))]), 0, 40)
    observed = prior[path.astype(int)] + rng.normal(0.0, 0.3, (length, 3)).astype(np.float32)
    subgoal = np.arange(length) >= 12

    def run(obs_t, sub_t):
        def step(carry, x):
            pointer, first = carry
            t, o, s = x
            first = jnp.where((first < 0) & s, t, first)
            cands = progress_candidates(t, first, anchor, pointer, horizon, window)
            err = jnp.sum((jnp.asarray(prior)[cands] - o) ** 2, axis=-1)
            frame = cands[jnp.argmin(err)]
            return (frame, first), frame

        _, frames = jax.lax.scan(step, (jnp.int32(0), jnp.int32(-1)), (jnp.arange(length), obs_t, sub_t))
        return frames

    got = np.asarray(jax.jit(run)(jnp.asarray(observed), jnp.asarray(subgoal)))
    want = _ref_progress(observed, prior, subgoal, anchor, window)
    np.testing.assert_array_equal(got, want)
    clock = np.minimum(anchor + np.arange(length) - 12, horizon - 1)
    assert np.all(got[12:] >= clock[12:])  # never behind the demo's clock from the grasp
    assert np.all(np.diff(got[12:]) >= 0)  # never back
    assert np.all(got[13:] <= np.maximum(got[12:-1], clock[13:]) + window)  # at most W ahead a step
    with pytest.raises(ValueError, match="window must be >= 1"):
        progress_candidates(0, -1, 0, 0, horizon, 0)
    with pytest.raises(ValueError, match="progress_candidates"):
        prior_frame(0, -1, 0, horizon, "progress")


def test_progress_alignment_pays_a_fast_carry_and_not_holding_still():
    horizon, anchor = 101, 30
    ramp = np.zeros((horizon, 3), np.float32)
    ramp[anchor:, 0] = np.arange(horizon - anchor)  # the demo moves the object 1 px a frame after its grasp
    prior = jnp.asarray(ramp)

    def frames(xs, window):
        pointer, out = 0, []
        for t, x in enumerate(xs):
            first = anchor if t >= anchor else -1  # grasped at the demo's own grasp step
            cands = progress_candidates(t, first, anchor, pointer, horizon, window)
            err = jnp.sum((prior[cands] - jnp.asarray([x, 0.0, 0.0])) ** 2, axis=-1)
            pointer = int(cands[jnp.argmin(err)])
            out.append((pointer, float(err.min())))
        return out

    fast = [0.0] * anchor + [2.0 * i for i in range(30)]  # twice the demo's speed
    got = frames(fast, window=3)
    assert all(e == 0.0 for _, e in got[anchor:])  # every carry step matched exactly: R_δ = 1
    on_time = [0.0] * anchor + [float(i) for i in range(30)]  # the demo's own tempo: the pointer keeps the clock
    assert [p for p, _ in frames(on_time, window=3)[anchor:]] == list(range(anchor, anchor + 30))
    still = [0.0] * anchor + [5.0] * 30  # grasps, moves the object 5 px at once, then holds it still
    got = frames(still, window=3)
    assert [p for p, _ in got[anchor:anchor + 3]] == [33, 35, 35]  # catches up with the jump (≤ 3 frames a step)
    assert [p for p, _ in got[anchor + 5:]] == list(range(anchor + 5, anchor + 30))  # then the clock pushes it
    errs = [e for _, e in got[anchor + 5:]]
    assert errs == [float(v) ** 2 for v in range(0, 25)]  # so holding still costs more and more


def test_prior_frame_subgoal_replays_the_prior_from_the_grasp():
    # The demo's object starts to move at frame 12; an agent grasping at step 30 is compared with frames 12, 13, …
    frames = [int(prior_frame(t, s, 12, 101, "subgoal")) for t, s in ((29, -1), (30, 30), (31, 30), (40, 30))]
    assert frames == [12, 12, 13, 22]
    with pytest.raises(ValueError, match="episode, subgoal"):
        prior_frame(3, -1, 0, 101, "demo")


def test_carry_means_average_over_carry_steps_only():
    from gfrl_jax.train import carry_means

    # four steps of one env, carrying at steps 1 and 2 with offsets 6 and 2: the env logs offset × carry
    carry = jnp.array([0.0, 1.0, 1.0, 0.0])
    m = {"flow/carry": jnp.mean(carry), "flow/carry_offset": jnp.mean(jnp.array([0.0, 6.0, 2.0, 0.0])),
         "reward/flow": jnp.float32(0.5)}
    out = carry_means(m)
    assert float(out["flow/carry_offset"]) == 4.0 and float(out["flow/carry"]) == 0.5
    assert float(out["reward/flow"]) == 0.5  # other metrics untouched
    none = carry_means({"flow/carry": jnp.float32(0.0), "flow/carry_err_best": jnp.float32(0.0)})
    assert np.isnan(float(none["flow/carry_err_best"]))  # no carry step in the chunk: no mean
    assert carry_means({"train/std": 1.0}) == {"train/std": 1.0}
