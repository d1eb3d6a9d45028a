"""On-device DLS IK (envs/ik.py) against a slow NumPy/MuJoCo reference."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402,F401  (sets the CPU XLA flag before JAX starts)
from envs import ik, scene  # noqa: E402


@pytest.fixture(scope="module")
def arm():
    model = scene.build_model("", ())
    kin = ik.ArmKinematics.from_model(model, "tcp", scene.ARM_JOINTS, scene.ARM_RANGE)
    home = scene.home_qpos(model)

    def solve(q, pos, rot, iterations):
        return ik.dls_ik(q, pos, rot, kin, iterations=iterations)

    solve_jit = jax.jit(jax.vmap(solve, in_axes=(0, 0, 0, None)), static_argnums=3)
    return model, kin, home, solve_jit


def _fk(model, q, kin):
    data = mujoco.MjData(model)
    data.qpos[list(kin.qpos_adr)] = q
    mujoco.mj_kinematics(model, data)
    return data.site_xpos[kin.site_id].copy(), data.site_xmat[kin.site_id].reshape(3, 3).copy()


def _rot_err_np(rot, target):
    return 0.5 * sum(np.cross(rot[:, i], target[:, i]) for i in range(3))


def _reference_ik(model, kin, q, pos, rot, iterations, damping=0.05, w=0.2, max_step=0.4, eps=1e-6):
    """The same DLS update with a central finite-difference Jacobian of (position, w · rotation error)."""
    q = np.asarray(q, np.float64).copy()
    low, high = np.asarray(kin.q_low), np.asarray(kin.q_high)
    for _ in range(iterations):
        p0, r0 = _fk(model, q, kin)
        err = np.concatenate([pos - p0, w * _rot_err_np(r0, rot)])
        jac = np.zeros((6, len(q)))
        for j in range(len(q)):
            dq = np.zeros_like(q)
            dq[j] = eps
            pp, rp = _fk(model, q + dq, kin)
            pm, rm = _fk(model, q - dq, kin)
            jac[:3, j] = (pp - pm) / (2 * eps)
            # d(rotation vector) ≈ the rotation error between the two perturbed frames.
            jac[3:, j] = w * _rot_err_np(rm, rp) / (2 * eps)
        step = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), err)
        q = np.clip(q + np.clip(step, -max_step, max_step), low, high)
    return q


def _targets(model, kin, home, n, seed):
    rng = np.random.default_rng(seed)
    qs = home[None] + rng.uniform(-0.35, 0.35, (n, 6)).astype(np.float32)
    qs = np.clip(qs, np.asarray(kin.q_low), np.asarray(kin.q_high))
    poses = [_fk(model, q, kin) for q in qs]
    return qs, np.stack([p for p, _ in poses]).astype(np.float32), np.stack([r for _, r in poses]).astype(
        np.float32)


def test_site_jacobian_matches_mujoco(arm):
    model, kin, home, _ = arm
    data = mujoco.MjData(model)
    data.qpos[list(kin.qpos_adr)] = home + 0.1
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, kin.site_id)
    dx = mjx.kinematics(mjx.put_model(model), mjx.put_data(model, data))
    jp, jr = ik.site_jacobian(dx, kin)
    dofs = [model.jnt_dofadr[j] for j in kin.joint_ids]
    np.testing.assert_allclose(np.asarray(jp), jacp[:, dofs], atol=1e-5)
    np.testing.assert_allclose(np.asarray(jr), jacr[:, dofs], atol=1e-5)


def test_chain_kinematics_matches_mujoco(arm):
    """The IK's chain forward kinematics against MuJoCo's own mj_kinematics (C, float64) at random angles."""
    model, kin, home, _ = arm
    rng = np.random.default_rng(3)
    fk = jax.jit(lambda q: ik.chain_kinematics(q, kin))
    for q in home[None] + rng.uniform(-np.pi, np.pi, (4, 6)):
        data = mujoco.MjData(model)
        data.qpos[list(kin.qpos_adr)] = q
        mujoco.mj_kinematics(model, data)
        pos, rot, axes, anchors = (np.asarray(x) for x in fk(jnp.asarray(q, jnp.float32)))
        np.testing.assert_allclose(pos, data.site_xpos[kin.site_id], atol=2e-6)
        np.testing.assert_allclose(rot, data.site_xmat[kin.site_id].reshape(3, 3), atol=2e-6)
        np.testing.assert_allclose(axes, data.xaxis[list(kin.joint_ids)], atol=2e-6)
        np.testing.assert_allclose(anchors, data.xanchor[list(kin.joint_ids)], atol=2e-6)


def test_arm_kinematics_rejects_a_joint_list_that_is_not_the_chain(arm):
    model = arm[0]
    with pytest.raises(ValueError, match="not one of the arm's hinges"):
        ik.ArmKinematics.from_model(model, "tcp", scene.ARM_JOINTS[:5], scene.ARM_RANGE[:5])
    with pytest.raises(ValueError, match="do not move site"):
        ik.ArmKinematics.from_model(model, "tcp", scene.ARM_JOINTS + ("finger_left",), np.vstack(
            [scene.ARM_RANGE, [[0.0, 0.04]]]))


def test_rotation_error_is_rotation_vector_for_small_angles():
    rng = np.random.default_rng(0)
    for _ in range(5):
        w = rng.normal(size=3) * 0.01
        rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        rot *= np.sign(np.linalg.det(rot))
        target = np.asarray(envs.arm_env.axis_angle_to_matrix(jnp.asarray(w, jnp.float32))) @ rot
        np.testing.assert_allclose(np.asarray(ik.rotation_error(jnp.asarray(rot), jnp.asarray(target))), w,
                                   atol=2e-5)


def test_spd_solve_matches_numpy():
    from envs.ik import spd_solve

    rng = np.random.default_rng(0)
    jac = rng.normal(size=(64, 6, 7))
    a = jac @ np.swapaxes(jac, -1, -2) + 0.05**2 * np.eye(6)  # the DLS system of dls_ik
    b = rng.normal(size=(64, 6))
    want = np.linalg.solve(a, b[..., None])[..., 0]
    got = np.asarray(jax.jit(jax.vmap(spd_solve))(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)))
    np.testing.assert_allclose(got, want, atol=1e-3 * float(np.abs(want).max()))


def test_dls_ik_matches_numpy_reference(arm):
    model, kin, home, solve = arm
    _, pos, rot = _targets(model, kin, home, 3, seed=1)
    q0 = np.broadcast_to(home, (3, 6)).astype(np.float32)
    got = np.asarray(solve(jnp.asarray(q0), jnp.asarray(pos), jnp.asarray(rot), 3))
    for i in range(3):
        want = _reference_ik(model, kin, q0[i], pos[i].astype(np.float64), rot[i].astype(np.float64), 3)
        np.testing.assert_allclose(got[i], want, atol=2e-3)


def test_dls_ik_reaches_reachable_targets(arm):
    model, kin, home, solve = arm
    _, pos, rot = _targets(model, kin, home, 3, seed=2)
    q0 = np.broadcast_to(home, (3, 6)).astype(np.float32)
    q = np.asarray(solve(jnp.asarray(q0), jnp.asarray(pos), jnp.asarray(rot), 30))
    for i in range(3):
        p, r = _fk(model, q[i], kin)
        assert np.linalg.norm(p - pos[i]) < 5e-3
        angle = np.degrees(np.arccos(np.clip((np.trace(r.T @ rot[i]) - 1) / 2, -1, 1)))
        assert angle < 3.0
        assert np.all(q[i] >= np.asarray(kin.q_low) - 1e-6) and np.all(q[i] <= np.asarray(kin.q_high) + 1e-6)


def test_home_pose_points_down(arm):
    model, kin, home, _ = arm
    p, r = _fk(model, home, kin)
    np.testing.assert_allclose(p, scene.HOME_TCP, atol=1e-4)
    np.testing.assert_allclose(r, scene.R_DOWN, atol=1e-3)
