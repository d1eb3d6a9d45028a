"""Folding-specific checks (the shared contract is tests/test_tasks.py): the ranges of `sample_init` and the
lattice it places, the cloth and its handle in camera 0's view over the whole randomisation range (flat and
lifted), the convex-hull area against SciPy, and the success / subgoal / d_grip test on hand-made cloth states
against a host-side NumPy + SciPy + MuJoCo (C) reference. No step is compiled here: one jitted kinematics +
metrics function for the module."""

import itertools
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402
from scipy.spatial import ConvexHull  # noqa: E402

import envs  # noqa: E402
from envs import folding as fd  # noqa: E402
from gfrl_jax import project  # noqa: E402


@pytest.fixture(scope="module")
def env():
    return envs.make("folding", num_keypoints=32)


def test_config_validation():
    with pytest.raises(ValueError, match="grid"):
        fd.FoldingConfig(grid=6)
    with pytest.raises(ValueError, match="area_ratio"):
        fd.FoldingConfig(area_ratio=1.2)
    with pytest.raises(ValueError, match="fold_radius"):
        fd.FoldingConfig(fold_radius=0.0)
    with pytest.raises(ValueError, match="subgoal.*or.*lift.*for folding"):
        fd.FoldingConfig(flow_gate="no_drag")
    assert fd.FoldingConfig(flow_gate="lift").flow_gate == "lift"
    with pytest.raises(ValueError, match="table_contact must be one of.*contact.*limit"):
        fd.FoldingConfig(table_contact="floor")
    with pytest.raises(ValueError, match="cloth_damping"):
        fd.FoldingConfig(cloth_damping=-1.0)
    with pytest.raises(ValueError, match="surface must be one of.*particle.*blend"):
        fd.FoldingConfig(surface="mesh")


def test_table_limit_holds_the_cloth_on_the_table_without_contacts():
    """`table_contact="limit"`: no particle–table contact pairs, a lower limit on every particle's z slide, the x/y
    damping of `cloth_damping`; MuJoCo (C) steps of the cloth dropped from 5 cm: every particle comes to rest on
    the table (centre at its radius) as with the contacts, and without friction or damping the dropped cloth
    keeps the horizontal speed it was given, while the damping slows it."""
    import mujoco

    def drop(table_contact, damping, vxy=0.0, steps=300):
        e = envs.make("folding", grid=5, table_contact=table_contact, cloth_damping=damping)
        m = e.mj_model
        d = mujoco.MjData(m)
        ids = [m.body(f"cloth_{i}_{j}").id for i in range(5) for j in range(5)]
        for b in ids:
            jx, jy, jz = (m.jnt_qposadr[m.body_jntadr[b] + a] for a in range(3))
            d.qpos[jz] = 0.05
            d.qvel[m.jnt_dofadr[m.body_jntadr[b]]] = vxy
        for _ in range(steps):
            mujoco.mj_step(m, d)
        return m, np.array([d.xpos[b] for b in ids]), np.array([d.qvel[m.jnt_dofadr[m.body_jntadr[b]]] for b in ids])

    m_limit, rest_limit, _ = drop("limit", 0.01)
    m_contact, rest_contact, _ = drop("contact", 0.01)
    names = {m_limit.geom(int(g)).name for g in m_limit.pair_geom1} | {m_limit.geom(int(g)).name
                                                                        for g in m_limit.pair_geom2}
    assert not any(n.startswith("cloth_ball") for n in names) and m_limit.npair == m_contact.npair - 25
    assert int(m_limit.jnt_limited.sum()) == 25 and int(m_contact.jnt_limited.sum()) == 0
    np.testing.assert_allclose(rest_limit[:, 2], fd.PARTICLE_RADIUS, atol=2e-3)
    np.testing.assert_allclose(rest_contact[:, 2], fd.PARTICLE_RADIUS, atol=2e-3)
    _, _, v_free = drop("limit", 0.0, vxy=0.1)
    _, _, v_damped = drop("limit", 1.0, vxy=0.1)
    assert np.all(np.abs(v_free - 0.1) < 0.01) and np.all(np.abs(v_damped) < 0.05)


def particle_positions(env, qpos: np.ndarray) -> np.ndarray:
    """``[grid², 3]`` particle centres of ``qpos`` by MuJoCo (C) kinematics."""
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(m, data)
    return np.stack([data.xpos[m.body(f"cloth_{i}_{j}").id] for i in range(env.grid) for j in range(env.grid)])


def test_sample_init_ranges_and_placement(env):
    inits = np.asarray(jax.vmap(env.sample_init)(jax.random.split(jax.random.PRNGKey(0), 512)))
    for i, (lo, hi) in enumerate((fd.CENTRE_X, fd.CENTRE_Y, (-fd.YAW_RANGE, fd.YAW_RANGE))):
        assert np.all((inits[:, i] >= lo) & (inits[:, i] <= hi)), i
        assert inits[:, i].max() - inits[:, i].min() > 0.8 * (hi - lo), i  # the range is covered
    assert set(np.unique(inits[:, 3])) == {0.0, 1.0} and 0.4 < inits[:, 3].mean() < 0.6
    # The placement (MuJoCo C kinematics of the placed qpos): a flat square of side L centred on (x, y), the
    # handle corner -> far corner diagonal along φ, every link at the lattice spacing.
    n, s = env.grid, fd.CLOTH_SIDE / (env.grid - 1)
    d0 = mjx.put_data(env.mj_model, mujoco.MjData(env.mj_model))
    for init in inits[:4]:
        p = particle_positions(env, np.asarray(env.place(d0, jnp.asarray(init)).qpos)).reshape(n, n, 3)
        np.testing.assert_allclose(p[..., 2], fd.PARTICLE_RADIUS, atol=1e-6)
        np.testing.assert_allclose(p[..., :2].mean((0, 1)), init[:2], atol=1e-5)
        diag = p[-1, -1, :2] - p[0, 0, :2]
        phi = (fd.LAYOUT_DIAGONAL[1] if init[3] > 0.5 else fd.LAYOUT_DIAGONAL[0]) + init[2]
        np.testing.assert_allclose(np.arctan2(diag[1], diag[0]), phi, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(diag), np.sqrt(2.0) * fd.CLOTH_SIDE, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=0), axis=-1), s, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=1), axis=-1), s, atol=1e-5)


def test_in_view_over_the_range(env):
    m = env.mj_model
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    dx = mjx.put_data(m, data)
    hx, hy, hz = fd.HANDLE_HALF
    points = []
    for x, y, yaw, layout in itertools.product(fd.CENTRE_X, fd.CENTRE_Y, (-fd.YAW_RANGE, 0.0, fd.YAW_RANGE),
                                                (0.0, 1.0)):
        lattice = np.asarray(env.lattice(jnp.array([x, y, yaw, layout], jnp.float32)))
        for lift in (0.0, 0.15):  # flat, and the whole cloth 0.15 m up (a bound on any lifted part)
            points.append(lattice + [0.0, 0.0, lift])
            points.append(lattice[:1] + [0.0, 0.0, lift + fd.HANDLE_Z - fd.PARTICLE_RADIUS + hz])  # handle top
    uv, depth = project(env.mjx_model, dx, env.camera_id, jnp.asarray(np.concatenate(points, 0), jnp.float32))
    uv, depth = np.asarray(uv), np.asarray(depth)
    assert np.all(depth > 0)
    assert np.all((uv > 10) & (uv < env.config.image_size - 10)), (uv.min(0), uv.max(0))


def test_hull_area_matches_scipy(env):
    rng = np.random.default_rng(0)
    clouds = [rng.normal(size=(49, 2)) * rng.uniform(0.02, 0.2, size=2) for _ in range(20)]
    clouds += [rng.uniform(-0.2, 0.2, size=(49, 2)) for _ in range(20)]
    flat = np.asarray(env.lattice(jnp.array([0.55, 0.05, 0.3, 1.0], jnp.float32)))[:, :2]
    clouds.append(flat)
    area = np.asarray(jax.jit(jax.vmap(fd.hull_area))(jnp.asarray(np.stack(clouds), jnp.float32)))
    reference = np.array([ConvexHull(c).volume for c in clouds])
    np.testing.assert_allclose(area, reference, rtol=2e-3)
    np.testing.assert_allclose(area[-1], fd.CLOTH_SIDE ** 2, rtol=1e-5)


def folded(lattice: np.ndarray, n: int) -> np.ndarray:
    """The lattice ``[n², 3]`` folded along its anti-diagonal i + j = n − 1: particle (i, j) with i + j < n − 1
    moves onto (n − 1 − j, n − 1 − i), so corner (0, 0) lands on corner (n − 1, n − 1)."""
    p = lattice.reshape(n, n, 3).copy()
    out = p.copy()
    for i, j in itertools.product(range(n), range(n)):
        if i + j < n - 1:
            out[i, j] = p[n - 1 - j, n - 1 - i]
    return out.reshape(-1, 3)


def hand_made_cases(env):
    """(name, particle centres [grid², 3]) of flat, folded, almost folded, held and lifted cloths."""
    n = env.grid
    flat = np.asarray(env.lattice(jnp.array([0.55, 0.05, 0.2, 0.0], jnp.float32)), np.float64)
    fold = folded(flat, n)
    diag = (flat[-1] - flat[0]) / np.linalg.norm(flat[-1] - flat[0])

    def corner_moved(points, delta):
        out = points.copy()
        out[0] += delta
        return out

    # The handle centre on the home tcp (the tcp of a fresh MjData at the home pose): the corner held up.
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[env._arm_qadr] = env.home_qpos
    mujoco.mj_kinematics(m, data)
    tcp = data.site_xpos[env.tcp_id].copy()
    held_corner = tcp - [0.0, 0.0, fd.HANDLE_Z - fd.PARTICLE_RADIUS]
    return [
        ("flat", flat),
        ("folded", fold),
        ("folded, corner 3 cm short", corner_moved(fold, -0.03 * diag)),
        ("folded, corner 7 cm short", corner_moved(fold, -0.07 * diag)),
        ("folded, corner held 5 cm up", corner_moved(fold, [0.0, 0.0, 0.05])),
        ("only the corner on the target", corner_moved(flat, flat[-1] - flat[0])),
        ("corner held at the tcp", corner_moved(flat, held_corner - flat[0])),
    ]


def reference_metrics(env, points: np.ndarray, qpos: np.ndarray, picked: bool):
    """Host-side reference of `task_metrics`: SciPy hull, NumPy distances, MuJoCo (C) tcp and handle; `picked`:
    the subgoal held at an earlier step (require_pick)."""
    cfg = env.config
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(m, data)
    corner, target = points[0], points[-1]
    area = ConvexHull(points[:, :2]).volume
    success = (np.linalg.norm(corner[:2] - target[:2]) < cfg.fold_radius and corner[2] < cfg.set_down_height
               and area <= cfg.area_ratio * fd.CLOTH_SIDE ** 2)
    d_grip = np.linalg.norm(data.site_xpos[env.tcp_id] - data.geom_xpos[m.geom("handle").id])
    subgoal = corner[2] - fd.PARTICLE_RADIUS >= cfg.lift_height and d_grip < cfg.grasp_radius
    success = success and (picked or subgoal)
    return float(success), float(subgoal), d_grip


def test_metrics_match_reference(env):
    cases = hand_made_cases(env)
    m = env.mj_model
    base = mujoco.MjData(m)
    base.qpos[env._arm_qadr] = env.home_qpos
    qpos = []
    for _, points in cases:
        q = base.qpos.copy()
        q[env._cloth_qadr] = (points - np.asarray(env._lattice_default)).reshape(-1)
        qpos.append(q)
    qpos = np.stack(qpos)
    d0 = mjx.put_data(m, base)

    @jax.jit
    @jax.vmap
    def metrics(q, picked):
        return env.task_metrics(mjx.kinematics(env.mjx_model, d0.replace(qpos=q)), {"subgoal_any": picked})

    n = len(cases)
    q2 = jnp.asarray(np.concatenate([qpos, qpos]), jnp.float32)
    picked = jnp.concatenate([jnp.ones(n), jnp.zeros(n)])  # first the cases after a pick, then never picked
    success, subgoal, d_grip = (np.asarray(a) for a in metrics(q2, picked))
    never_picked = success[n:]
    success, subgoal, d_grip = success[:n], subgoal[:n], d_grip[:n]
    expected_success = {"folded": 1.0, "folded, corner 3 cm short": 1.0}
    for i, (name, points) in enumerate(cases):
        ref_s, ref_g, ref_d = reference_metrics(env, points, qpos[i], picked=True)
        assert success[i] == ref_s == expected_success.get(name, 0.0), name
        # never picked: a fold counts only while the handle is held up now (it is not, in these cases)
        assert never_picked[i] == reference_metrics(env, points, qpos[i], picked=False)[0] == 0.0, name
        assert subgoal[i] == ref_g == float(name == "corner held at the tcp"), name
        np.testing.assert_allclose(d_grip[i], ref_d, atol=1e-4, err_msg=name)


def test_grasp_subgoal_matches_mujoco_contacts():
    """`subgoal="grasp"`: both pads on the handle box, on opposite sides of it, with the tcp within
    `grasp_radius`, against MuJoCo's (C) contact list and kinematics on the same states (the handle centred
    between the pads, the fingers at several openings, moved off the grasp point, and the fingers crossed)."""
    env = envs.make("folding", num_keypoints=32, subgoal="grasp")
    cfg, m = env.config, env.mj_model
    data = mujoco.MjData(m)
    data.qpos[env._arm_qadr] = env.home_qpos
    mujoco.mj_kinematics(m, data)
    tcp = data.site_xpos[env.tcp_id].copy()
    handle = m.geom("handle").id
    shift = tcp - data.geom_xpos[handle]  # moves particle (0, 0), and with it the handle, onto the tcp
    fingers = [m.jnt_qposadr[m.joint(n).id] for n in ("finger_left", "finger_right")]
    cases = [(np.zeros(3), f) for f in (0.0, 0.01, 0.02, 0.03, 0.06)]
    cases += [(np.array([0.0, 0.02, 0.0]), 0.0), (np.array([0.045, 0.0, 0.0]), 0.0), (np.array([0, 0, 0.08]), 0.0)]
    cases += [(np.array([0.0, 0.03, 0.0]), (0.01, -0.03))]  # fingers crossed: both pads in the handle, on one side
    qpos = []
    for offset, slide in cases:
        q = data.qpos.copy()
        q[env._cloth_qadr[:3]] += shift + offset
        q[fingers] = slide
        qpos.append(q)

    def reference(q, opposed=True):
        """Both pads touch the handle (MuJoCo C contacts), the left pad on the +y (closing-axis) side of the handle
        centre and the right one on the other (unless ``opposed=False``), the tcp within ``grasp_radius``."""
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        touching = []
        for pad in ("pad_left", "pad_right"):
            g = m.geom(pad).id
            dists = [d.contact[i].dist for i in range(d.ncon)
                     if {int(d.contact[i].geom1), int(d.contact[i].geom2)} == {g, handle}]
            touching.append(bool(dists) and min(dists) < cfg.contact_distance)
        axis = d.site_xmat[env.tcp_id].reshape(3, 3)[:, 1]
        side = [float(np.dot(d.geom_xpos[m.geom(pad).id] - d.geom_xpos[handle], axis))
                for pad in ("pad_left", "pad_right")]
        near = np.linalg.norm(d.site_xpos[env.tcp_id] - d.geom_xpos[handle]) < cfg.grasp_radius
        return all(touching) and (side[0] > 0 > side[1] or not opposed) and near

    d0 = mjx.put_data(m, mujoco.MjData(m))
    got = jax.jit(jax.vmap(lambda q: env.task_metrics(mjx.forward(env.mjx_model, d0.replace(qpos=q)),
                                                      {"subgoal_any": jnp.zeros(())})[1]))(jnp.asarray(np.stack(qpos)))
    want = np.array([reference(q) for q in qpos])
    np.testing.assert_array_equal(np.asarray(got) > 0.5, want)
    assert want[0] and not want[4] and want.sum() >= 2 and (~want).sum() >= 3
    assert not want[-1] and reference(qpos[-1], opposed=False)  # crossed: both pads touch, yet no grasp
    with pytest.raises(ValueError, match="subgoal must be one of"):
        fd.FoldingConfig(subgoal="pinch")


def test_blend_surface_keypoints_follow_their_cells_four_particles():
    """`surface="blend"`: on the flat cloth at reset a keypoint is its rigid point on its particle (edge rims and
    the handle included); when one particle moves, a point half a cell from it along the lattice moves half as
    much, a point at another particle's centre and the handle's points do not move, and under "particle" every
    point keeps its own particle's motion (MuJoCo C kinematics of hand-set qpos)."""
    from gfrl_jax import keypoints as gkp

    blend, rigid_env = envs.make("folding", grid=5, surface="blend"), envs.make("folding", grid=5)
    m, n = blend.mj_model, 5
    s = fd.CLOTH_SIDE / (n - 1)
    init = jnp.array([0.55, 0.05, 0.2, 1.0], jnp.float32)  # layout 1, δ = 0.2: cloth yaw 0.2 rad
    yaw = float(blend.diagonal_angle(init)) - np.pi / 4
    ex, ey = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])  # cloth i, j axes (world)
    body = lambda i, j: m.body(f"cloth_{i}_{j}").id  # noqa: E731
    # points (particle, offset in cells along i and j, local z): half a cell from (1, 1) towards (2, 1); at (3, 2)'s
    # centre; on an edge disc's rim past the lattice; on the handle (higher than HANDLE_POINT_Z); inside a cell
    spec = [((1, 1), (0.5, 0.0), 0.008), ((3, 2), (0.0, 0.0), 0.008), ((4, 4), (0.6, 0.3), 0.007),
            ((0, 0), (-0.1, 0.1), 0.04), ((2, 3), (0.3, -0.4), 0.008)]
    local = np.array([np.r_[(a * ex + b * ey) * s, z] for _, (a, b), z in spec], np.float32)
    kp = gkp.Keypoints(local=jnp.asarray(local), valid=jnp.ones(len(spec), bool),
                       body=jnp.array([body(*ij) for ij, _, _ in spec], jnp.int32))

    def data(qpos):
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        return mjx.put_data(m, d)

    d0 = mjx.put_data(m, mujoco.MjData(m))
    qpos0 = np.asarray(blend.place(d0, init).qpos)
    rest = data(qpos0)
    np.testing.assert_allclose(blend.keypoints_world(rest, kp, init), gkp.keypoints_world(rest, kp), atol=1e-6)
    # particle (2, 1) up by 4 cm: the point half a cell from (1, 1) rises 2 cm, the others not
    qpos1 = qpos0.copy()
    qpos1[m.jnt_qposadr[m.body_jntadr[body(2, 1)] + 2]] += 0.04
    moved = data(qpos1)
    dz = np.asarray(blend.keypoints_world(moved, kp, init) - blend.keypoints_world(rest, kp, init))
    np.testing.assert_allclose(dz[:, :2], 0.0, atol=1e-6)
    np.testing.assert_allclose(dz[:, 2], [0.02, 0.0, 0.0, 0.0, 0.0], atol=1e-6)
    # compiled and batched as the env's reset and step call it (the only code `surface` changes)
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), rest, moved)
    jitted = jax.jit(jax.vmap(lambda d: blend.keypoints_world(d, kp, init)))(both)
    np.testing.assert_allclose(np.asarray(jitted[1] - jitted[0]), dz, atol=1e-6)
    # particle (3, 3) along x by 4 cm: the point inside cell (2, 2) at (a, b) = (2.3, 2.6) moves by its weight
    # 0.3 · 0.6 = 0.18 on that corner; the others not (the rim point past (4, 4) rides the corner (4, 4))
    qpos2 = qpos0.copy()
    qpos2[m.jnt_qposadr[m.body_jntadr[body(3, 3)]]] += 0.04
    dx2 = np.asarray(blend.keypoints_world(data(qpos2), kp, init) - blend.keypoints_world(rest, kp, init))
    np.testing.assert_allclose(dx2, [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0.18 * 0.04, 0, 0]], atol=1e-6)
    # particle (4, 4) up by 3 cm: the rim point past it rises with it, rigidly
    qpos3 = qpos0.copy()
    qpos3[m.jnt_qposadr[m.body_jntadr[body(4, 4)] + 2]] += 0.03
    dz3 = np.asarray(blend.keypoints_world(data(qpos3), kp, init) - blend.keypoints_world(rest, kp, init))
    np.testing.assert_allclose(dz3[2], [0, 0, 0.03], atol=1e-6)
    # "particle": each point moves with its own particle only
    dzr = np.asarray(rigid_env.keypoints_world(moved, kp, init) - rigid_env.keypoints_world(rest, kp, init))
    np.testing.assert_allclose(dzr[:, 2], 0.0, atol=1e-6)
