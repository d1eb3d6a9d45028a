"""On-device damped-least-squares differential inverse kinematics (the paper's "6-D end-effector
pose displacement turned into joint commands by inverse kinematics", Sec. 3.3).

Each iteration runs the forward kinematics of the serial chain from the world to the site
(:func:`chain_kinematics`: MuJoCo's ``mj_kinematics`` restricted to the chain's bodies, with the
body offsets, joint anchors, axes and ``qpos0`` read from the model once), and builds the site
Jacobian from the joint axes and anchors it returns (``jacp_j = a_j × (p − x_j)``, ``jacr_j = a_j``,
exact for a serial chain of hinges that all carry the site). The chain is all the IK needs: a full
``mjx.kinematics`` pass would also place the objects, every geom, site and camera, three times an
agent step. The DLS update is

    e   = [p* − p ;  w · ½ Σ_i r_i × r*_i]                       (6,)   pose error
    J   = [jacp ; w · jacr]                                     (6, n)
    Δq  = Jᵀ (J Jᵀ + λ² I)⁻¹ e,  clipped to ±max_step per joint
    q  ← clip(q + Δq, q_low, q_high)

with ``r_i`` / ``r*_i`` the columns of the current / target rotation (the half cross-sum is the
rotation vector to first order) and ``w`` a rotation weight (metres per radian). A fixed number of
iterations keeps it jittable and vmappable.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx


@dataclasses.dataclass(frozen=True)
class ArmKinematics:
    """Static description of the arm for the IK (hashable: safe as a jit static argument).

    Attributes:
      site_id: the controlled site (the tcp).
      joint_ids: arm hinge joint ids, base to tip.
      qpos_adr: their ``qpos`` addresses.
      q_low, q_high: joint limits the solution is clipped to (rad).
    """

    site_id: int
    joint_ids: tuple[int, ...]
    qpos_adr: tuple[int, ...]
    q_low: tuple[float, ...]
    q_high: tuple[float, ...]
    chain: tuple[ChainBody, ...]
    site_pos: tuple[float, ...]
    site_rot: tuple[float, ...]

    @staticmethod
    def from_model(model: mujoco.MjModel, site: str, joints: tuple[str, ...],
                   q_range: np.ndarray) -> ArmKinematics:
        """Builds it from joint / site names and a ``[n, 2]`` range array.

        Raises ValueError unless the bodies from the world to the site form a chain whose joints are
        exactly ``joints`` (hinges, in any nesting order) and whose bodies are not mocap bodies."""
        ids = tuple(int(model.joint(j).id) for j in joints)
        site_id = int(model.site(site).id)
        path = []
        b = int(model.site_bodyid[site_id])
        while b != 0:
            path.append(b)
            b = int(model.body_parentid[b])
        chain, seen = [], []
        for b in reversed(path):
            if model.body_mocapid[b] >= 0:
                raise ValueError(f"ArmKinematics: body {model.body(b).name!r} on the path to site {site!r} is a "
                                 "mocap body; the chain must be made of joints")
            body_joints = []
            for j in range(int(model.body_jntadr[b]), int(model.body_jntadr[b]) + int(model.body_jntnum[b])):
                if j not in ids or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise ValueError(f"ArmKinematics: joint {model.joint(j).name!r} on the path to site {site!r} "
                                     f"is not one of the arm's hinges {joints}")
                body_joints.append((ids.index(j), _floats(model.jnt_pos[j]), _floats(model.jnt_axis[j]),
                                    float(model.qpos0[model.jnt_qposadr[j]])))
                seen.append(j)
            chain.append(ChainBody(_floats(model.body_pos[b]), _floats(_quat_to_mat(model.body_quat[b])),
                                   tuple(body_joints)))
        if sorted(seen) != sorted(ids):
            missing = [model.joint(j).name for j in ids if j not in seen]
            raise ValueError(f"ArmKinematics: joints {missing} do not move site {site!r}")
        return ArmKinematics(
            site_id=site_id,
            joint_ids=ids,
            qpos_adr=tuple(int(model.jnt_qposadr[i]) for i in ids),
            q_low=tuple(float(v) for v in q_range[:, 0]),
            q_high=tuple(float(v) for v in q_range[:, 1]),
            chain=tuple(chain),
            site_pos=_floats(model.site_pos[site_id]),
            site_rot=_floats(_quat_to_mat(model.site_quat[site_id])),
        )


@dataclasses.dataclass(frozen=True)
class ChainBody:
    """One body of the world-to-site chain (static, hashable).

    Attributes:
      pos: ``body_pos`` (3), the offset from the parent body in the parent's frame.
      rot: ``body_quat`` as a row-major rotation matrix (9).
      joints: ``(index into the arm's q, jnt_pos (3), jnt_axis (3), qpos0)`` of each of its hinges, in order.
    """

    pos: tuple[float, ...]
    rot: tuple[float, ...]
    joints: tuple[tuple[int, tuple[float, ...], tuple[float, ...], float], ...]


def _floats(x: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(x, np.float64).reshape(-1))


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, np.float64))
    return mat


def _axis_rotation(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """``[3, 3]`` rotation by ``angle`` (rad) about the unit ``axis [3]`` (Rodrigues)."""
    x, y, z = axis[0], axis[1], axis[2]
    zero = jnp.zeros_like(angle)
    skew = jnp.stack([jnp.stack([zero, -z, y]), jnp.stack([z, zero, -x]), jnp.stack([-y, x, zero])])
    return (jnp.cos(angle) * jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * skew
            + (1.0 - jnp.cos(angle)) * jnp.outer(axis, axis))


def chain_kinematics(q: jax.Array, arm: ArmKinematics) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Forward kinematics of the arm's chain at ``q [n]``, as ``mj_kinematics`` computes it for those bodies.

    For each body, parent to child: ``x = x_p + R_p · pos``, ``R = R_p · rot``; then for each of its hinges
    ``anchor = x + R · jnt_pos``, ``axis = R · jnt_axis``, ``R ← R · Rot(jnt_axis, q_j − qpos0_j)`` and
    ``x = anchor − R · jnt_pos``. The site is at ``x + R · site_pos`` with rotation ``R · site_rot``.

    Returns:
      ``(site_pos [3], site_rot [3, 3], axes [n, 3], anchors [n, 3])``: world frame, axes and anchors in the
      order of ``arm.joint_ids``.
    """
    dt = q.dtype
    pos = jnp.zeros(3, dt)
    rot = jnp.eye(3, dtype=dt)
    n = len(arm.joint_ids)
    axes, anchors = [None] * n, [None] * n
    for body in arm.chain:
        pos = pos + rot @ jnp.asarray(body.pos, dt)
        rot = rot @ jnp.asarray(body.rot, dt).reshape(3, 3)
        for idx, jpos, jaxis, qpos0 in body.joints:
            jpos_a, jaxis_a = jnp.asarray(jpos, dt), jnp.asarray(jaxis, dt)
            anchor = pos + rot @ jpos_a
            axes[idx], anchors[idx] = rot @ jaxis_a, anchor
            rot = rot @ _axis_rotation(jaxis_a, q[idx] - qpos0)
            pos = anchor - rot @ jpos_a
    site_pos = pos + rot @ jnp.asarray(arm.site_pos, dt)
    site_rot = rot @ jnp.asarray(arm.site_rot, dt).reshape(3, 3)
    return site_pos, site_rot, jnp.stack(axes), jnp.stack(anchors)


def rotation_error(rot: jax.Array, target_rot: jax.Array) -> jax.Array:
    """``[3]`` world-frame rotation vector (to first order) taking ``rot [3, 3]`` to ``target_rot``."""
    return 0.5 * jnp.sum(jnp.cross(rot.T, target_rot.T), axis=0)


def hinge_jacobian(axis: jax.Array, anchor: jax.Array, site_pos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(jacp [3, n], jacr [3, n])`` of a site at ``site_pos [3]`` carried by hinges with world ``axis [n, 3]``
    and ``anchor [n, 3]``: ``jacp_j = a_j × (p − x_j)``, ``jacr_j = a_j``."""
    return jnp.cross(axis, site_pos[None] - anchor).T, axis.T


def site_jacobian(dx: mjx.Data, arm: ArmKinematics) -> tuple[jax.Array, jax.Array]:
    """``(jacp [3, n], jacr [3, n])`` of the site w.r.t. the arm hinges, from ``dx`` after ``mjx.kinematics`` (the
    :func:`hinge_jacobian` that :func:`dls_ik` applies to :func:`chain_kinematics`)."""
    ids = np.asarray(arm.joint_ids)
    return hinge_jacobian(dx.xaxis[ids], dx.xanchor[ids], dx.site_xpos[arm.site_id])


def spd_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """``x`` with ``a x = b`` for a small symmetric positive-definite ``a [..., n, n]`` and ``b [..., n]``: Cholesky
    ``a = L Lᵀ`` and the two triangular solves, unrolled over the static n into elementwise operations.

    It replaces ``jnp.linalg.solve`` (LU, a LAPACK / cuSOLVER custom call) for the DLS system of :func:`dls_ik`
    (n = 6). Measured by ``experiments/spd_solve_speed.py`` (2-core CPU, 4096 systems, 2026-12-17): 0.18 ms
    against 2.4 ms, with the same float32 accuracy (largest error 1e-4 of the solution's largest entry). It also
    takes the IK off jaxlib 0.10's batched LAPACK kernels, whose thread-pool fan-out deadlocks small CPU pools
    (:mod:`gfrl_jax._xla`). Only the lower triangle of ``a`` is read.
    """
    n = a.shape[-1]
    low: list[list] = [[None] * n for _ in range(n)]
    for j in range(n):
        diag = jnp.sqrt(a[..., j, j] - sum(low[j][k] * low[j][k] for k in range(j)))
        low[j][j] = diag
        for i in range(j + 1, n):
            low[i][j] = (a[..., i, j] - sum(low[i][k] * low[j][k] for k in range(j))) / diag
    y: list = [None] * n
    for i in range(n):  # L y = b
        y[i] = (b[..., i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x: list = [None] * n
    for i in reversed(range(n)):  # Lᵀ x = y
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    return jnp.stack(x, axis=-1)


def dls_ik(
    q: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
    arm: ArmKinematics,
    iterations: int = 3,
    damping: float = 0.05,
    rot_weight: float = 0.2,
    max_step: float = 0.4,
) -> jax.Array:
    """Damped-least-squares IK: arm angles that bring the site to ``(target_pos, target_rot)``.

    Args:
      q: ``[n]`` initial arm angles (warm start, e.g. the previous joint target).
      target_pos: ``[3]`` target site position (world, m).
      target_rot: ``[3, 3]`` target site rotation (columns = site axes in the world).
      arm: static arm description.
      iterations: DLS iterations (static), each re-running :func:`chain_kinematics`.
      damping: λ (m); larger is slower but safer near singularities.
      rot_weight: w, metres per radian in the pose error.
      max_step: per-iteration, per-joint step limit (rad).

    Returns:
      ``[n]`` joint angles within ``[q_low, q_high]``.
    """
    low = jnp.asarray(arm.q_low, q.dtype)
    high = jnp.asarray(arm.q_high, q.dtype)
    n = len(arm.joint_ids)

    def body(_, qc):
        p, rot, axis, anchor = chain_kinematics(qc, arm)
        err = jnp.concatenate([target_pos - p, rot_weight * rotation_error(rot, target_rot)])
        jacp, jacr = hinge_jacobian(axis, anchor, p)
        jac = jnp.concatenate([jacp, rot_weight * jacr], axis=0)  # [6, n]
        dq = jac.T @ spd_solve(jac @ jac.T + damping**2 * jnp.eye(6, dtype=q.dtype), err)
        dq = jnp.clip(dq[:n], -max_step, max_step)
        return jnp.clip(qc + dq, low, high)

    return jax.lax.fori_loop(0, iterations, body, q)
