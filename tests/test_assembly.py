"""Assembly-specific checks (the shared contract is tests/test_metaworld.py): the randomisation against MetaWorld's
ranges, the reset layout (nut, handle, peg top, observation slots, goal), MetaWorld's success test and our grasp
subgoal on hand-made states against NumPy / host-MuJoCo references, and the task camera's view of the nut over the
whole goal range. Host MuJoCo and one jitted ``mjx.forward`` + metrics function: no physics step is compiled here."""

import itertools
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402
from envs.metaworld import assembly  # noqa: E402
from envs.metaworld import scene as mw_scene  # noqa: E402

IMAGE = 480
SQRT_HALF = float(np.sqrt(0.5))
BATCH = 64  # rows of every evaluate call (one compile)


@pytest.fixture(scope="module")
def env():
    return envs.make("assembly", num_keypoints=32)


@pytest.fixture(scope="module")
def evaluate(env):
    """``(qpos [n, nq], mocap_pos [n, nmocap, 3], init [n, 6]) -> (success, subgoal, d_grip, slots, ring, handle,
    tcp)`` as NumPy arrays after ``mjx.forward`` of the reset data with those entries replaced: one jitted, vmapped
    function compiled once (inputs padded to ``BATCH`` rows)."""

    def one(qpos, mocap_pos, init):
        d = env._data0.replace(qpos=qpos, mocap_pos=mocap_pos)
        d = mjx.forward(env.mjx_model, d)
        info = {"init": init}
        success, subgoal, d_grip = env.task_metrics(d, info)
        return (success, subgoal, d_grip, env.object_slots(d, info), env.ring_centre(d), env.handle_pos(d),
                d.site_xpos[env.tcp_id])

    fn = jax.jit(jax.vmap(one))

    def run(qpos, mocap_pos, init):
        n = len(qpos)
        assert n <= BATCH
        pad = [np.concatenate([x, np.repeat(x[:1], BATCH - n, 0)]) for x in (qpos, mocap_pos, init)]
        return tuple(np.asarray(y)[:n] for y in fn(*pad))

    return run


def _placed(env, init) -> tuple[np.ndarray, np.ndarray]:
    """Host ``(qpos, mocap_pos)`` of the env's reset data for ``init [6]``."""
    d = env.place(env._data0, jnp.asarray(init, jnp.float32))
    return np.array(d.qpos), np.array(d.mocap_pos)


def _host(env, qpos, mocap_pos) -> mujoco.MjData:
    """MuJoCo data with ``qpos`` / ``mocap_pos``, forward done."""
    data = mujoco.MjData(env.mj_model)
    data.qpos[:] = qpos
    data.mocap_pos[:] = mocap_pos
    mujoco.mj_forward(env.mj_model, data)
    return data


def _init(goal) -> np.ndarray:
    return np.array([*assembly.NUT_START, *goal], np.float32)


def test_config(env):
    cfg = env.config
    assert cfg.action_repeat == 3 and cfg.hand_init == (0.0, 0.6, 0.2)
    assert cfg.hand_low == (-0.5, 0.40, 0.05) and cfg.hand_high == (0.5, 1.0, 0.5)
    assert cfg.success_radius == 0.02 and env.init_size == 6
    with pytest.raises(ValueError, match="success_radius"):
        envs.make("assembly", success_radius=0.0)
    with pytest.raises(ValueError, match="camera"):
        envs.make("assembly", camera="behindGripper")


def test_sample_init_ranges(env):
    init = np.asarray(jax.jit(jax.vmap(env.sample_init))(jax.random.split(jax.random.PRNGKey(0), 2000)))
    assert init.shape == (2000, 6) and init.dtype == np.float32
    np.testing.assert_array_equal(init[:, 0:3], np.broadcast_to(np.float32(assembly.NUT_START), (2000, 3)))
    goal = init[:, 3:6]
    lo, hi = np.array([-0.1, 0.75, 0.1], np.float32), np.array([0.1, 0.85, 0.1], np.float32)
    assert np.all((goal >= lo) & (goal <= hi))
    for axis in (0, 1):  # uniform over the whole box: every tenth of each axis is hit
        counts = np.histogram(goal[:, axis], bins=10, range=(lo[axis], hi[axis]))[0]
        assert counts.min() > 100, counts
    # MetaWorld's redraw rule (nut–goal xy distance < 0.1) never applies
    assert np.hypot(goal[:, 0] - init[:, 0], goal[:, 1] - init[:, 1]).min() >= 0.15 - 1e-6


def test_reset_layout(env, evaluate):
    goals = np.array(list(itertools.product((-0.1, 0.1), (0.75, 0.85), (0.1,))), np.float32)
    qpos, mocap = zip(*(_placed(env, _init(g)) for g in goals), strict=True)
    inits = np.stack([_init(g) for g in goals])
    success, subgoal, d_grip, slots, ring, handle, tcp = evaluate(np.stack(qpos), np.stack(mocap), inits)
    np.testing.assert_allclose(ring, np.broadcast_to(assembly.NUT_START, ring.shape), atol=1e-6)
    np.testing.assert_allclose(handle, np.broadcast_to((0.13, 0.6, 0.02), handle.shape), atol=1e-6)
    np.testing.assert_allclose(slots[:, 0:3], handle, atol=1e-6)  # MetaWorld's obs[4:7]: the handle site
    np.testing.assert_allclose(slots[:, 3:7], np.broadcast_to((SQRT_HALF, 0, 0, SQRT_HALF), (4, 4)), atol=1e-6)
    np.testing.assert_array_equal(slots[:, 7:], 0.0)
    np.testing.assert_allclose(np.asarray(jax.vmap(env.goal)({"init": jnp.asarray(inits)})), goals, atol=1e-7)
    assert np.all(success == 0) and np.all(subgoal == 0)  # the task does not start solved nor grasped
    np.testing.assert_allclose(d_grip, np.linalg.norm(tcp - handle, axis=-1), atol=1e-6)
    for q, m, g in zip(qpos, mocap, goals, strict=True):  # the peg top (site pegTop) is the goal
        data = _host(env, q, m)
        np.testing.assert_allclose(data.site("pegTop").xpos, g, atol=1e-6)
        peg = env.mj_model.geom(assembly.PEG_GEOM).id
        top = data.geom_xpos[peg][2] + env.mj_model.geom_size[peg][1] + env.mj_model.geom_size[peg][0]
        assert abs(top - g[2]) < 1e-6


def _success_reference(ring: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MetaWorld's ``_reward_pos`` success, from its definition: xy distance < 0.02 and target z − ring z > 0."""
    return ((np.linalg.norm(ring[:, :2] - target[:, :2], axis=-1) < 0.02) & (target[:, 2] - ring[:, 2] > 0))


def test_success_matches_metaworld(env, evaluate):
    rng = np.random.default_rng(0)
    n = 64
    goals = np.stack([rng.uniform(-0.1, 0.1, n), rng.uniform(0.75, 0.85, n), np.full(n, 0.1)], -1).astype(np.float32)
    # ring centres around the peg: xy offsets up to 3 cm, heights straddling the peg top
    off = np.stack([rng.uniform(-0.03, 0.03, n), rng.uniform(-0.03, 0.03, n), rng.uniform(-0.09, 0.03, n)], -1)
    off[:4] = [(0.0, 0.0, -0.08), (0.021, 0.0, -0.08), (0.0, 0.0, 0.005), (0.014, 0.014, -0.05)]
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    qpos, mocap = map(np.stack, zip(*(_placed(env, _init(g)) for g in goals), strict=True))
    a = env._nut_qadr
    qpos[:, a:a + 3] = goals + off
    qpos[:, a + 3:a + 7] = quat
    success = evaluate(qpos, mocap, np.stack([_init(g) for g in goals]))[0]
    want = _success_reference(goals + off, goals)
    np.testing.assert_array_equal(success, want.astype(np.float32))
    assert want[[0, 3]].all() and not want[[1, 2]].any() and 10 < want.sum() < n - 10


def test_grasp_subgoal(env, evaluate):
    """Hand over the handle, fingers set so that both / one / no pads touch it: MJX's subgoal vs MuJoCo's own
    pad–handle contact distances (``mj_geomDistance``)."""
    init = _init((0.0, 0.8, 0.1))
    q0, mocap = _placed(env, init)
    hand = env._hand
    handle = np.array([0.13, 0.6, 0.02])
    gap = assembly.HANDLE_HALF[0]  # the handle's half width along world y (the nut is turned 90° about z)
    close = mw_scene.PAD_FACE - gap  # finger travel that brings a pad face onto the handle face
    cases = {"both": (close + 0.001, -(close + 0.001)), "right": (close + 0.001, 0.0), "left": (0.0, -(close + 0.001)),
             "open": (0.0, 0.0), "near": (close - 0.004, -(close - 0.004))}
    qpos = np.repeat(q0[None], len(cases), 0)
    for i, (r, left) in enumerate(cases.values()):
        qpos[i, hand["qpos"][:3]] = handle + (0.0, 0.0, 0.03)
        qpos[i, hand["finger_qpos"]] = (r, left)
    subgoal = evaluate(qpos, np.repeat(mocap[None], len(cases), 0), np.repeat(init[None], len(cases), 0))[1]
    m = env.mj_model
    g_handle = m.geom(assembly.HANDLE_GEOM).id
    for i, name in enumerate(cases):
        data = _host(env, qpos[i], mocap)
        dist = [mujoco.mj_geomDistance(m, data, m.geom(p).id, g_handle, 0.05, None) for p in mw_scene.PAD_GEOMS]
        assert subgoal[i] == float(max(dist) < env.config.contact_distance), (name, dist)
    np.testing.assert_array_equal(subgoal, [1.0, 0.0, 0.0, 0.0, 0.0])


def _project(data: mujoco.MjData, cam: int, fovy: float, pts: np.ndarray) -> np.ndarray:
    """NumPy pinhole projection ``[..., 2]`` (MuJoCo's camera convention, 480 × 480)."""
    local = (pts - data.cam_xpos[cam]) @ data.cam_xmat[cam].reshape(3, 3)
    f = 0.5 * IMAGE / np.tan(0.5 * np.deg2rad(fovy))
    return np.stack([0.5 * IMAGE + f * local[..., 0] / -local[..., 2],
                     0.5 * IMAGE - f * local[..., 1] / -local[..., 2]], axis=-1)


def test_nut_in_view(env):
    """The nut's geoms (bounding-box corners) project inside the image at rest and over the path the expert takes
    to every corner of the goal box: lifted 0.2 m above it, and dropped on the peg."""
    m = env.mj_model
    cam = m.camera(env.config.camera).id
    signs = np.array(list(itertools.product((-1, 1), repeat=3)), float)
    a = env._nut_qadr
    for gx, gy in itertools.product((-0.1, 0.1), (0.75, 0.85)):
        q, mocap = _placed(env, _init((gx, gy, 0.1)))
        for nut in (assembly.NUT_START, (0.0, 0.6, 0.2), (gx + 0.01, gy, 0.2), (gx + 0.01, gy, 0.02)):
            q[a:a + 3] = nut
            data = _host(env, q, mocap)
            pts = []
            for name in env.object_geoms:
                g = m.geom(name).id
                c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
                pts.append((c + signs * h) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
            uv = _project(data, cam, float(m.cam_fovy[cam]), np.concatenate(pts))
            assert np.all((uv > 0) & (uv < IMAGE)), (gx, gy, nut, uv.min(0), uv.max(0))


def test_expert_ring_hover_stops_the_descent_over_the_peg():
    """`ring_hover` (flow_tempo's --ring-hovers) changes only phase 2's target: the descent over the peg stops
    with the hand GRASP_HEIGHT + ring_hover above the peg top; off (< 0) it is MetaWorld's drop to P − DROP. The
    policy reads only MetaWorld's observation, so a hand-made one checks it without physics."""
    from types import SimpleNamespace

    from envs.experts import assembly as asm_expert

    goal = np.array([0.0, 0.8, 0.1], np.float32)
    p = goal + np.asarray(asm_expert.ABOVE_PEG, np.float32)

    def action(hand_z, ring_hover):
        hand = np.array([p[0], p[1], hand_z], np.float32)  # over the peg, holding: the handle under the hand
        handle = hand - np.asarray(asm_expert.GRASP_SHIFT, np.float32) - [0.0, 0.0, 0.01]
        obs = np.zeros(39, np.float32)
        obs[0:3], obs[3], obs[4:7], obs[36:39] = hand, 0.3, handle, goal
        fake_env = SimpleNamespace(metaworld_obs=lambda d, info: jnp.asarray(obs))
        policy = asm_expert.expert(fake_env, ring_hover=ring_hover)
        return np.asarray(policy(SimpleNamespace(pipeline_state=None, info=None), jax.random.PRNGKey(0)))

    stop = goal[2] + asm_expert.GRASP_HEIGHT + 0.05
    drop = p[2] - asm_expert.DROP
    for z in (p[2], stop + 0.02):
        np.testing.assert_allclose(action(z, -1.0)[:3], np.clip([0, 0, asm_expert.GAIN * (drop - z)], -1, 1),
                                   atol=1e-5)  # MetaWorld's drop
        np.testing.assert_allclose(action(z, 0.05)[:3], np.clip([0, 0, asm_expert.GAIN * (stop - z)], -1, 1),
                                   atol=1e-5)
    np.testing.assert_allclose(action(stop, 0.05)[:3], 0.0, atol=1e-5)  # held there
    assert action(stop, 0.05)[3] == pytest.approx(asm_expert.GRIP)  # still gripping
