"""The second embodiment (issue 3): the floating gripper demonstrates PickNPlace, and its flow dataset conditions
the arm's env exactly as the arm's own does (the flow is about the object, not the body)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import envs  # noqa: E402
from envs import scene  # noqa: E402
from gfrl_jax import demos as gdemos  # noqa: E402


def test_floating_scene_has_no_arm_and_the_same_gripper():
    arm = envs.make("pick_place")
    flo = envs.make("pick_place", embodiment="floating")
    assert flo.embodiment == "floating" and arm.embodiment == "arm"
    names = {flo.mj_model.joint(i).name for i in range(flo.mj_model.njnt)}
    assert not names & set(scene.ARM_JOINTS) and set(scene.HAND_JOINTS) <= names
    for g in ("pad_left", "pad_right"):
        assert flo.mj_model.geom(g).id >= 0
    assert flo.mj_model.nu == arm.mj_model.nu == 8
    assert flo.observation_size == arm.observation_size and flo.action_size == arm.action_size
    # At q = 0 the tcp is at the home pose, pointing down, as the arm's home keyframe puts it.
    d = flo._data0
    np.testing.assert_allclose(np.asarray(d.site_xpos[flo.tcp_id]), scene.HOME_TCP, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d.site_xmat[flo.tcp_id]).reshape(3, 3), scene.R_DOWN, atol=1e-6)
    with pytest.raises(ValueError, match="floating"):
        envs.make("pick_place", embodiment="sphere")


def test_hand_targets_reach_rotated_poses():
    """The hand's joint targets put the tcp exactly at a target pose (host-side forward kinematics check)."""
    import mujoco

    flo = envs.make("pick_place", embodiment="floating")
    m = flo.mj_model
    rng = np.random.default_rng(0)
    for _ in range(5):
        axis = rng.normal(size=3)
        rot = np.asarray(envs.arm_env.axis_angle_to_matrix(jnp.asarray(0.8 * axis / np.linalg.norm(axis)))
                         ) @ scene.R_DOWN
        pos = np.array(scene.HOME_TCP) + rng.uniform(-0.1, 0.1, 3)
        q = np.asarray(flo._hand_targets(flo._data0, jnp.asarray(pos, jnp.float32), jnp.asarray(rot, jnp.float32)))
        d = mujoco.MjData(m)
        d.qpos[flo._arm_qadr] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site_xpos[flo.tcp_id], pos, atol=1e-5)
        np.testing.assert_allclose(d.site_xmat[flo.tcp_id].reshape(3, 3), rot, atol=1e-5)


def test_floating_demos_condition_the_arm(tmp_path):
    path = gdemos.build_demos("pick_place", num_demos=4, out_path=str(tmp_path / "flo.npz"), batch=4,
                              embodiment="floating", progress=False)
    data, meta = gdemos.load_demos(path)
    assert meta["embodiment"] == "floating" and meta["expert_success_rate"] >= 0.75
    assert data["flow"].shape[1:] == (101, 128, 3)
    # Flows moved: the object was carried (visible keypoints' centroid travels > 50 px).
    vis = data["flow"][..., 2] > 0.5
    c = [np.mean(f[t][vis[i, t], :2].astype(np.float32), axis=0) for i, f in enumerate(data["flow"]) for t in (0, -1)]
    assert max(np.linalg.norm(c[2 * i + 1] - c[2 * i]) for i in range(len(data["flow"]))) > 50
    bank, _ = gdemos.load_bank(path, "train")
    arm = envs.make("pick_place").with_bank(bank)  # the arm draws the floating demonstrator's flows
    assert arm.bank.size == bank.size and arm.embodiment == "arm"
    assert np.all(np.isfinite(np.asarray(jax.tree_util.tree_leaves(bank.prior)[0])))
    # the arm tracks the floating demonstrator's own keypoints: the same points of the mug (stored against the
    # object's bodies, not the scene's body ids), so its first frame is the demo's wherever both see the point
    states = jax.jit(jax.vmap(arm.reset))(jax.random.split(jax.random.PRNGKey(0), 4))
    train = np.flatnonzero(data["split"] == 0)
    compared = 0
    for i in range(4):
        demo = train[int(states.info["demo_index"][i])]
        both = (np.asarray(states.info["kp_vis0"][i]) > 0.5) & (data["flow"][demo, 0, :, 2] > 0.5)
        np.testing.assert_allclose(np.asarray(states.info["kp_uv0"][i])[both],
                                   data["flow"][demo, 0, both, :2].astype(np.float32), atol=0.25)
        compared += int(both.sum())
    assert compared > 0
