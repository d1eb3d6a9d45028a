"""One physics step, as every env and benchmark of the package takes it: ``mjx.step`` minus work that adds zero.

MJX 3.17's ``forward`` always adds the tendons' armature to the mass matrix (``smooth.tendon_armature``: a dense
``ten_J.T @ diag(armature) @ ten_J``, ``[nv, nv]``) and its bias force (``smooth.tendon_bias``: the derivative of
every tendon's Jacobian, ``[ntendon, nv]``), whatever the armature's value. None of our scenes gives a tendon
armature (MJCF's default is 0), so for Folding's cloth (84 link tendons over nv = 155 at 7 × 7) both terms are
exact zeros that cost a fifth of the physics step on the CPU: skipping them makes Folding's physics 1.28× (7 × 7)
and 1.24× (9 × 9) faster (``experiments/physics_step.py``, BENCHMARKS.md "Per-task physics cost").

:func:`step` checks the armature at trace time (the model is a constant of the traced function, so its values
are known): where every tendon's armature is exactly 0 the two MJX functions are replaced, for the duration of
that trace only, by functions that return their input unchanged. Adding an exact 0.0 changes no float, so the
step computes what ``mjx.step`` computes; XLA may fuse the smaller program differently, which can change the
last bit of a sum (measured over 200 steps of 16 jittered Folding 7 × 7 envs: max |Δqpos| 2e-7 m; 0 at 9 × 9
and on the tiny model of ``tests/test_physics.py``). Where the armature is non-zero, or the model is itself
traced (a vmapped model), it is plain ``mjx.step``. The replacement depends on MJX's private module layout,
which the pinned ``mujoco-mjx==3.17.0`` fixes; where that layout is missing it falls back to ``mjx.step``.

The tendons' kinematics, for site-only spatial tendons. MJX's ``smooth.tendon`` takes each segment's Jacobian
from ``support.jac``, which finds the point's body's ancestors by a scan over the whole body tree for every
point (its own TODO: "statically construct mask"): 80 scans a step for Folding's 5 × 5 cloth (40 links). Where
every tendon of the model is a spatial tendon of sites alone (no pulley, no wrapping geom, no joint tendon:
Folding's cloth), :func:`site_tendon` computes the same lengths, moments (``ten_J``) and wrap data with the
ancestor masks built once in NumPy from the model's (static) tree, and each end's Jacobian times the unit
segment vector formed directly: MJX's ``(lin + ang × offset) · vec`` as ``lin · vec + ang · (offset × vec)``
(``cdof``'s linear and angular parts, the offset from the subtree's centre of mass), without the ``[nv, 3]``
Jacobian; summed per tendon. Checked against ``smooth.tendon`` in tests/test_physics.py; the speed-up in
BENCHMARKS.md ("Per-task physics cost").
"""

from __future__ import annotations

import contextlib
import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

try:
    from mujoco.mjx._src import math as _mjx_math
    from mujoco.mjx._src import smooth as _smooth
    from mujoco.mjx._src.types import WrapType as _WrapType
except ImportError:  # another MJX layout: no shortcut, plain mjx.step
    _smooth = None

_PATCHED = ("tendon_armature", "tendon_bias")
_LOCK = threading.RLock()


def _static(x) -> np.ndarray | None:
    """``x`` as a NumPy array when its values are known at trace time, else None."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def zero_tendon_armature(m: mjx.Model) -> bool:
    """True when ``m`` has tendons, every one with armature exactly 0, and the values are known at trace time."""
    if _smooth is None or not all(hasattr(_smooth, n) for n in _PATCHED) or not m.ntendon:
        return False
    arm = _static(m.tendon_armature)
    return arm is not None and bool(np.all(arm == 0.0))


@contextlib.contextmanager
def _replaced(**fns):
    """Within the block, the named functions of MJX's ``smooth`` module are ``fns``' (restored on exit); the
    lock keeps two threads' traces from seeing each other's replacements."""
    with _LOCK:
        saved = {n: getattr(_smooth, n) for n in fns}
        try:
            for n, fn in fns.items():
                setattr(_smooth, n, fn)
            yield
        finally:
            for n, fn in saved.items():
                setattr(_smooth, n, fn)


def _unchanged(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """What the skipped tendon-armature terms become: the data as it was (they would add exact zeros)."""
    return d


_ARMATURE_SKIP = dict.fromkeys(_PATCHED, _unchanged)
"""The replacements that skip MJX's two tendon-armature terms."""


def _without_tendon_armature():
    """Within the block, MJX's two tendon-armature terms return the data unchanged (restored on exit)."""
    return _replaced(**_ARMATURE_SKIP)


def site_only_tendons(m: mjx.Model) -> bool:
    """True when ``m`` has tendons, all of them spatial tendons through ≥ 2 sites and nothing else, and the tree
    and wrap layout are known at trace time (what :func:`site_tendon` needs)."""
    if _smooth is None or not hasattr(_smooth, "tendon") or not m.ntendon:
        return False
    fields = [_static(getattr(m, f)) for f in ("wrap_type", "tendon_adr", "tendon_num", "wrap_objid",
                                               "site_bodyid", "body_parentid", "dof_bodyid", "body_rootid")]
    if any(f is None for f in fields):
        return False
    wrap_type, _, num = fields[:3]
    return bool(np.all(wrap_type == int(_WrapType.SITE)) and np.all(num >= 2))


def _segments(m: mjx.Model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Static layout of the site-to-site segments: ``(wrap ids of their first sites [S], their tendon [S],
    dof masks [S, 2, nv])``, the mask being 1 on the dofs of each end's body and of its ancestors."""
    adr, num = np.asarray(m.tendon_adr), np.asarray(m.tendon_num)
    first = np.concatenate([np.arange(a, a + n - 1) for a, n in zip(adr, num, strict=True)])
    tendon = np.repeat(np.arange(m.ntendon), num - 1)
    parent, dof_body = np.asarray(m.body_parentid), np.asarray(m.dof_bodyid)

    def dof_mask(body: int) -> np.ndarray:
        chain = set()
        while True:
            chain.add(body)
            if body == 0:
                break
            body = int(parent[body])
        return np.isin(dof_body, sorted(chain)).astype(np.float32)

    site_body = np.asarray(m.site_bodyid)[np.asarray(m.wrap_objid)]
    masks = np.stack([np.stack([dof_mask(int(site_body[w])), dof_mask(int(site_body[w + 1]))]) for w in first])
    return first, tendon, masks


def site_tendon(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``smooth.tendon(m, d)`` for a model of site-only spatial tendons (:func:`site_only_tendons`): tendon
    lengths ``ten_length [ntendon]``, moments ``ten_J [ntendon, nv]`` and the wrap data, with the ends' ancestor
    masks built once from the static tree instead of a tree scan per point."""
    first, tendon, masks = _segments(m)
    objid = np.asarray(m.wrap_objid)
    site0, site1 = objid[first], objid[first + 1]
    body0, body1 = np.asarray(m.site_bodyid)[site0], np.asarray(m.site_bodyid)[site1]
    root = np.asarray(m.body_rootid)
    pnt0, pnt1 = d.site_xpos[site0], d.site_xpos[site1]  # [S, 3]
    dif = pnt1 - pnt0
    length = jax.vmap(_mjx_math.norm)(dif)
    vec = jnp.where((length < mujoco.mjMINVAL)[:, None], jnp.array([1.0, 0.0, 0.0]),
                    _mjx_math.safe_div(dif, length[:, None]))

    def along(pnt, body, mask):  # [S, nv]: support.jac's translational Jacobian of the point, times vec
        # (lin + ang × offset) · vec = lin · vec + ang · (offset × vec): two matrix-vector products per segment
        # instead of a [nv, 3] Jacobian (the same quantity; float rounding may differ from MJX's order)
        offset = pnt - d.subtree_com[root[body]]  # [S, 3]
        lin = vec @ d.cdof[:, 3:].T
        ang = jnp.cross(offset, vec) @ d.cdof[:, :3].T
        return (lin + ang) * mask

    moment = along(pnt1, body1, masks[:, 1]) - along(pnt0, body0, masks[:, 0])
    moment = jnp.where((body0 != body1)[:, None], moment, 0.0)
    ten_length = jax.ops.segment_sum(length, tendon, m.ntendon)
    ten_j = jax.ops.segment_sum(moment, tendon, m.ntendon)
    # the wrap data as MJX lays it out for sites alone: one row per wrap, its sites in order, then zeros
    num = np.asarray(m.tendon_num)
    nwrap = int(m.nwrap)
    xpos = d.site_xpos[objid]
    wrap_xpos = jnp.concatenate([xpos, jnp.zeros((nwrap, 3), xpos.dtype)]).reshape(nwrap, 6)
    wrap_obj = np.concatenate([-np.ones(nwrap, int), np.zeros(nwrap, int)]).reshape(nwrap, 2)
    wrapadr = np.concatenate([[0], np.cumsum(num)[:-1]])
    return d.tree_replace({
        "ten_length": ten_length.astype(d.ten_length.dtype),
        "_impl.ten_J": ten_j.astype(d._impl.ten_J.dtype),
        "_impl.ten_wrapadr": jnp.array(wrapadr, dtype=int),
        "_impl.ten_wrapnum": jnp.array(num, dtype=int),
        "_impl.wrap_xpos": wrap_xpos,
        "_impl.wrap_obj": jnp.array(wrap_obj, dtype=int),
    })


def step(m: mjx.Model, d: mjx.Data, site_tendons: bool = True) -> mjx.Data:
    """``mjx.step(m, d)`` (one physics step of ``m.opt.timestep``), the zero tendon-armature terms skipped and
    (``site_tendons``, for measurements without it) site-only tendons' kinematics from static masks (module
    docstring)."""
    fns = {}
    if zero_tendon_armature(m):
        fns.update(_ARMATURE_SKIP)
    if site_tendons and site_only_tendons(m):
        fns["tendon"] = site_tendon
    if not fns:
        return mjx.step(m, d)
    with _replaced(**fns):
        return mjx.step(m, d)
