"""DoorClose specifics (the shared contract is tests/test_metaworld.py): the randomisation against MetaWorld's box,
the handle kinematics and the success test against a NumPy reference written from MetaWorld's definition and its
measured numbers, the observation slots and goal, and the door in view of the task camera at the extreme inits,
open and shut. One env, one compiled ``mjx.forward`` over a batch of hand-made states (no ``step`` compile)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import itertools  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402
from envs.metaworld import door_close as dc  # noqa: E402
from gfrl_jax.camera import project  # noqa: E402

ANGLES = (dc.DOOR_OPEN, -0.8, -0.3, -0.2, -0.18, -0.15, -0.1, 0.0)
CORNERS = tuple((x, y, 0.15) for x, y in itertools.product((dc.DOOR_LOW[0], dc.DOOR_HIGH[0]),
                                                            (dc.DOOR_LOW[1], dc.DOOR_HIGH[1])))


def reference_success(door: np.ndarray, q: float) -> bool:
    """MetaWorld's door-close-v3 success for the door at ``door`` with hinge angle ``q``: the handle (its mesh frame
    in the door link) within 0.08 of door + (0.2, −0.2, 0)."""
    c, s = np.cos(q), np.sin(q)
    local = np.array([0.3757, -0.1071])
    handle_xy = np.asarray(door[:2]) + np.array([-0.185, -0.1]) + np.array([[c, -s], [s, c]]) @ local
    handle = np.array([handle_xy[0], handle_xy[1], door[2]])
    return bool(np.linalg.norm(handle - (np.asarray(door) + np.array([0.2, -0.2, 0.0]))) <= 0.08)


@pytest.fixture(scope="module")
def probe():
    env = envs.make("door_close", num_keypoints=32)
    cases = [(np.asarray(door, np.float32), q) for door in CORNERS for q in ANGLES]
    init = jnp.asarray(np.stack([c[0] for c in cases]))
    angles = jnp.asarray([c[1] for c in cases], jnp.float32)

    @jax.jit
    @jax.vmap
    def look(init, q):
        d = env.place(env._data0, init)
        d = d.replace(qpos=d.qpos.at[env._hinge_qadr].set(q))
        d = mjx.forward(env.mjx_model, d)
        info = {"init": init}
        success, subgoal, d_grip = env.task_metrics(d, info)
        corners = []
        for g in env._geom_ids:  # the door geoms' bounding-box corners
            size = jnp.asarray(env.mj_model.geom_aabb[g][3:])
            centre = jnp.asarray(env.mj_model.geom_aabb[g][:3])
            signs = jnp.asarray(list(itertools.product((-1.0, 1.0), repeat=3)))
            local = centre + signs * size
            corners.append(d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T)
        uv, depth = project(env.mjx_model, d, env.camera_id, jnp.concatenate(corners), 480, 480)
        return {"success": success, "subgoal": subgoal, "d_grip": d_grip, "slots": env.object_slots(d, info),
                "goal": env.goal(info), "handle": env.handle_pos(d), "uv": uv, "depth": depth}

    out = jax.tree_util.tree_map(np.asarray, look(init, angles))
    return {"env": env, "cases": cases, "out": out}


def test_sample_init_is_metaworlds_box():
    env = envs.make("door_close", num_keypoints=32)
    x = np.asarray(jax.vmap(env.sample_init)(jax.random.split(jax.random.PRNGKey(0), 4000)))
    assert x.shape == (4000, 3)
    lo, hi = np.asarray(dc.DOOR_LOW), np.asarray(dc.DOOR_HIGH)
    assert np.all(x >= lo - 1e-6) and np.all(x <= hi + 1e-6)
    np.testing.assert_allclose(x[:, 2], 0.15, atol=1e-6)
    for k in (0, 1):  # the whole box is used, uniformly
        assert x[:, k].min() < lo[k] + 0.005 and x[:, k].max() > hi[k] - 0.005
        assert abs(x[:, k].mean() - 0.5 * (lo[k] + hi[k])) < 0.005


def test_handle_matches_metaworld(probe):
    out, cases = probe["out"], probe["cases"]
    for i, (door, q) in enumerate(cases):
        np.testing.assert_allclose(out["handle"][i], dc.handle_world(door, q), atol=1e-5)
        rel = out["handle"][i] - door
        if q == dc.DOOR_OPEN:  # MetaWorld, measured: (-0.2921, -0.4757, 0) open
            np.testing.assert_allclose(rel, (-0.2921, -0.4757, 0.0), atol=2e-4)
        dist = np.linalg.norm(out["handle"][i] - out["goal"][i])
        want = {0.0: 0.0117, -0.1: 0.049, -0.2: 0.088, -0.3: 0.127}.get(round(q, 4))  # MetaWorld, measured
        if want is not None:
            assert abs(dist - want) < 1e-3, (q, dist)


def test_success_matches_reference(probe):
    out, cases = probe["out"], probe["cases"]
    want = np.array([reference_success(door, q) for door, q in cases])
    np.testing.assert_array_equal(out["success"] > 0.5, want)
    assert want.any() and not want.all()
    assert np.all(out["success"][[i for i, c in enumerate(cases) if c[1] == dc.DOOR_OPEN]] == 0)  # not solved at reset


def test_slots_and_goal(probe):
    out, cases = probe["out"], probe["cases"]
    for i, (door, q) in enumerate(cases):
        np.testing.assert_allclose(out["goal"][i], door + np.asarray(dc.TARGET_OFFSET), atol=1e-6)
        slots = out["slots"][i]
        assert slots.shape == (14,)
        np.testing.assert_allclose(slots[0:3], out["handle"][i], atol=1e-6)
        np.testing.assert_allclose(slots[3:7], (0.0, 0.0, np.sin(q / 2), np.cos(q / 2)), atol=1e-5)  # x, y, z, w
        np.testing.assert_array_equal(slots[7:], 0.0)
        assert out["subgoal"][i] == 0 and out["d_grip"][i] > 0.1  # the hand at its start touches nothing


def test_door_in_view_at_extreme_inits(probe):
    out = probe["out"]
    assert probe["env"].config.camera == "corner"
    uv = out["uv"]
    assert np.all(out["depth"] > 0)
    assert np.all((uv > 0) & (uv < 480)), (uv.min(), uv.max())
