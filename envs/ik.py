"""On-device damped-least-squares differential inverse kinematics (the paper's "6-D end-effector
pose displacement turned into joint commands by inverse kinematics", Sec. 3.3).

Everything is computed from MJX forward kinematics: each iteration writes the candidate arm
angles into ``qpos``, runs ``mjx.kinematics`` and builds the site Jacobian of the hinge chain from
the joint axes and anchors that kinematics returns (``jacp_j = a_j × (p − x_j)``, ``jacr_j = a_j``,
exact for a serial chain of hinges that all carry the site). The DLS update is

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

    @staticmethod
    def from_model(model: mujoco.MjModel, site: str, joints: tuple[str, ...],
                   q_range: np.ndarray) -> ArmKinematics:
        """Builds it from joint / site names and a ``[n, 2]`` range array."""
        ids = tuple(int(model.joint(j).id) for j in joints)
        return ArmKinematics(
            site_id=int(model.site(site).id),
            joint_ids=ids,
            qpos_adr=tuple(int(model.jnt_qposadr[i]) for i in ids),
            q_low=tuple(float(v) for v in q_range[:, 0]),
            q_high=tuple(float(v) for v in q_range[:, 1]),
        )


def rotation_error(rot: jax.Array, target_rot: jax.Array) -> jax.Array:
    """``[3]`` world-frame rotation vector (to first order) taking ``rot [3, 3]`` to ``target_rot``."""
    return 0.5 * jnp.sum(jnp.cross(rot.T, target_rot.T), axis=0)


def site_pose(mx: mjx.Model, dx: mjx.Data, q: jax.Array, arm: ArmKinematics) -> tuple[mjx.Data, jax.Array,
                                                                                          jax.Array]:
    """Forward kinematics with the arm at ``q [n]``: ``(data, site_pos [3], site_rot [3, 3])``."""
    adr = np.asarray(arm.qpos_adr)
    d = mjx.kinematics(mx, dx.replace(qpos=dx.qpos.at[adr].set(q)))
    return d, d.site_xpos[arm.site_id], d.site_xmat[arm.site_id].reshape(3, 3)


def site_jacobian(dx: mjx.Data, arm: ArmKinematics) -> tuple[jax.Array, jax.Array]:
    """``(jacp [3, n], jacr [3, n])`` of the site w.r.t. the arm hinges, from ``dx`` after kinematics."""
    ids = np.asarray(arm.joint_ids)
    axis = dx.xaxis[ids]  # [n, 3]
    anchor = dx.xanchor[ids]  # [n, 3]
    p = dx.site_xpos[arm.site_id]
    jacp = jnp.cross(axis, p[None] - anchor).T
    return jacp, axis.T


def dls_ik(
    mx: mjx.Model,
    dx: mjx.Data,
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
      mx, dx: MJX model and data (any state: only the non-arm ``qpos`` of ``dx`` is used).
      q: ``[n]`` initial arm angles (warm start, e.g. the previous joint target).
      target_pos: ``[3]`` target site position (world, m).
      target_rot: ``[3, 3]`` target site rotation (columns = site axes in the world).
      arm: static arm description.
      iterations: DLS iterations (static), each re-running ``mjx.kinematics``.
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
        d, p, rot = site_pose(mx, dx, qc, arm)
        err = jnp.concatenate([target_pos - p, rot_weight * rotation_error(rot, target_rot)])
        jacp, jacr = site_jacobian(d, arm)
        jac = jnp.concatenate([jacp, rot_weight * jacr], axis=0)  # [6, n]
        dq = jac.T @ jnp.linalg.solve(jac @ jac.T + damping**2 * jnp.eye(6, dtype=q.dtype), err)
        dq = jnp.clip(dq[:n], -max_step, max_step)
        return jnp.clip(qc + dq, low, high)

    return jax.lax.fori_loop(0, iterations, body, q)
