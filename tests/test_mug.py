"""The mug tasks' grasp subgoal (envs/mug.py): ``subgoal="grasp"`` (both finger pads on the mug box, on opposite
sides of its centre, tcp within ``grasp_radius``) against a reference from MuJoCo's own (C) collision detection
and kinematics on the same states, and the config's validation. One jitted ``mjx.forward`` over a small batch of
hand-made states (no env step)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402
from envs import folding, mug, pick_place, pouring, scene  # noqa: E402
from envs.flow_env import latch_update  # noqa: E402


@pytest.mark.parametrize("cls", [pick_place.PickPlaceConfig, pouring.PouringConfig])
def test_config_validation(cls):
    assert cls().subgoal == "lift"  # the measured default
    assert cls().flow_gate == "subgoal"  # the paper's eq. 5
    with pytest.raises(ValueError, match="lift.*grasp"):
        cls(subgoal="pinch")
    with pytest.raises(ValueError, match="flow_gate must be one of.*subgoal.*lift.*no_drag"):
        cls(flow_gate="air")
    with pytest.raises(ValueError, match="drag_distance"):
        cls(drag_distance=0.0)
    with pytest.raises(ValueError, match=r"gate_floor must be in \[0, 1\]"):
        cls(gate_floor=1.5)
    with pytest.raises(ValueError, match=r"subgoal_share must be in \[0, 1\]"):
        cls(subgoal_share=-0.5)
    for name in ("lift_height", "grasp_radius", "contact_distance"):
        with pytest.raises(ValueError, match=name):
            cls(**{name: 0.0})


def _states(env, rng):
    """Host states: the arm at home, the mug (yaw 0: its ±y faces towards the pads) centred between the pads
    with an offset, the fingers at an opening. Returns ``[(qpos [nq], offset [3], finger slide)]``."""
    m = env.mj_model
    data = mujoco.MjData(m)
    arm_q, _, finger_q, _ = scene.arm_indices(m)
    data.qpos[arm_q] = env.home_qpos
    mujoco.mj_forward(m, data)
    tcp = data.site_xpos[env.tcp_id].copy()
    qadr = int(m.jnt_qposadr[m.joint(mug.MUG_JOINT).id])
    out = []
    cases = [(np.zeros(3), f) for f in (0.0, 0.02, 0.033, 0.036, 0.045, 0.06)]  # closing on a 7 cm box
    cases += [(np.array([0.0, dy, 0.0]), 0.03) for dy in (0.01, 0.03)]  # off-centre: one pad or both
    cases += [(np.array([dx, 0.0, 0.0]), 0.0) for dx in (0.03, 0.049)]  # tcp off the grasp point, pads close
    cases += [(np.array([0.0, 0.0, 0.06]), 0.0)]  # mug above the pads
    cases += [(rng.uniform(-0.03, 0.03, 3), rng.uniform(0.0, 0.05)) for _ in range(5)]
    # fingers crossed (the right one slid 7 cm, past the left): both pads in the box on its -y side, tcp 4.5 cm
    # from its centre; then uncrossed with the mug shifted so the pads straddle its centre
    cases += [(np.array([0.0, 0.045, 0.0]), (0.03, -0.07)), (np.array([0.0, 0.005, 0.0]), (0.03, 0.03))]
    for offset, slide in cases:
        q = data.qpos.copy()
        q[qadr:qadr + 7] = np.concatenate([tcp + offset, [1.0, 0.0, 0.0, 0.0]])
        q[finger_q] = slide
        out.append((q, offset, slide))
    return out


def _reference(env, qpos: np.ndarray, cfg, opposed: bool = True) -> bool:
    """Both pads touch the mug box (MuJoCo C contact distance < ``contact_distance``), the left pad's centre on the
    +y side (the tcp's closing axis) of the mug centre and the right pad's on the other, and the tcp is within
    ``grasp_radius`` of the mug centre. ``opposed=False`` drops the pads' sides (the contact test alone)."""
    m = env.mj_model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)
    box = m.geom(mug.MUG_GEOMS[0]).id
    touching = []
    for pad in ("pad_left", "pad_right"):
        g = m.geom(pad).id
        dists = [data.contact[i].dist for i in range(data.ncon) if {int(data.contact[i].geom1),
                                                                      int(data.contact[i].geom2)} == {g, box}]
        touching.append(bool(dists) and min(dists) < cfg.contact_distance)
    centre = data.xpos[m.body(mug.MUG_BODY).id]
    axis = data.site_xmat[env.tcp_id].reshape(3, 3)[:, 1]
    side = [float(np.dot(data.geom_xpos[m.geom(pad).id] - centre, axis)) for pad in ("pad_left", "pad_right")]
    d_grip = np.linalg.norm(data.site_xpos[env.tcp_id] - centre)
    return all(touching) and (side[0] > 0 > side[1] or not opposed) and d_grip < cfg.grasp_radius


def _resting_states(env, qpos: np.ndarray) -> list[np.ndarray]:
    """``qpos`` with the mug moved onto the table, away from the gripper: upright at rest, 1 cm and 2.5 cm up,
    and tipped 40° about x onto an edge (its centre as high as a resting tipped box's: lowest corner on z = 0)."""
    qadr = int(env.mj_model.jnt_qposadr[env.mj_model.joint(mug.MUG_JOINT).id])
    hx, hy, hz = mug.MUG_HALF
    tip = np.deg2rad(40.0)
    out = []
    for z, angle in ((hz, 0.0), (hz + 0.01, 0.0), (hz + 0.025, 0.0),
                     (hy * np.sin(tip) + hz * np.cos(tip), tip)):
        q = qpos.copy()
        q[qadr:qadr + 7] = [0.6, -0.05, z, np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]
        out.append(q)
    return out


def test_grasp_subgoal_matches_mujoco_contacts():
    """The grasp test against MuJoCo's contacts, and on the same compiled forward the flow gates against MuJoCo's
    kinematics: ``flow_gate="lift"`` (eq. 5's flow term only while the mug's centre is ≥ ``lift_height`` above
    its rest) and ``"no_drag"`` (also while it is down within ``drag_distance`` of its start), with the mug also
    resting on the table (at its start, 1 cm and 5 cm from it), lifted a little, and tipped onto an edge."""
    env = envs.make("pouring", num_keypoints=32, subgoal="grasp", flow_gate="lift")
    env_nd = envs.make("pouring", num_keypoints=32, subgoal="grasp", flow_gate="no_drag")
    cfg = env.config
    states = _states(env, np.random.default_rng(0))
    resting = _resting_states(env, states[0][0])
    resting += [resting[0], resting[0]]  # at rest, its start 1 cm and 5 cm away
    start = np.array([[0.6, -0.05]] * (len(states) + 4) + [[0.61, -0.05], [0.6, 0.0]], np.float32)
    all_q = [q for q, _, _ in states] + resting
    qpos = jnp.asarray(np.stack(all_q), jnp.float32)
    d0 = mjx.put_data(env.mj_model, mujoco.MjData(env.mj_model))

    def one(q, xy):
        d = mjx.forward(env.mjx_model, d0.replace(qpos=q))
        info = {"init": jnp.concatenate([xy, jnp.zeros(3)])}
        return env.task_metrics(d, info)[1], env.flow_gate(d, info), env_nd.flow_gate(d, info)

    sub, gate, gate_nd = (np.asarray(x) for x in jax.jit(jax.vmap(one))(qpos, jnp.asarray(start)))
    got, gate, gate_nd = sub[:len(states)] > 0.5, gate > 0.5, gate_nd > 0.5
    want = np.array([_reference(env, q, cfg) for q, _, _ in states])

    def mug_pos(q):
        data = mujoco.MjData(env.mj_model)
        data.qpos[:] = q
        mujoco.mj_forward(env.mj_model, data)
        return data.xpos[env.mj_model.body(mug.MUG_BODY).id]

    up = np.array([mug_pos(q)[2] - mug.MUG_HALF[2] >= cfg.lift_height for q in all_q])
    near = np.array([np.linalg.norm(mug_pos(q)[:2] - xy) < cfg.drag_distance for q, xy in zip(all_q, start,
                                                                                                strict=True)])
    np.testing.assert_array_equal(gate, up)
    np.testing.assert_array_equal(gate_nd, up | near)
    # rest, 1 cm up, 2.5 cm up, tipped, rest 1 cm from its start, rest 5 cm from it
    np.testing.assert_array_equal(gate[len(states):], [False, False, True, False, False, False])
    np.testing.assert_array_equal(gate_nd[len(states):], [True, True, True, True, True, False])
    assert gate[:len(states)].all()  # the grasp states hold the mug at the tcp, high above the table
    assert not sub[len(states):].any()  # and the resting mug is not grasped
    np.testing.assert_array_equal(got, want)
    assert want[0] and not want[5]  # closed on the box: grasped; wide open: not
    assert not want[-2] and want[-1]  # crossed fingers, both pads in the box: not grasped; uncrossed: grasped
    assert _reference(env, states[-2][0], cfg, opposed=False)  # ... though both pads touch it, the tcp near
    assert want.sum() >= 2 and (~want).sum() >= 4  # both outcomes occur among the hand-made states


def test_grasp_max_tilt_needs_the_mug_upright_while_down():
    """`grasp_max_tilt_deg`: the closed grasp of `_states` with the mug turned about the closing axis (its pads
    stay on its ±y faces: MuJoCo's contact test holds at every tilt) is a grasp at any tilt by default and while
    the mug is lifted past `grasp_tilt_lift`, but below it (`grasp_tilt_lift` 1 m, above the tcp's height) only
    within the tilt limit; the limit against NumPy's angle between the mug's z axis and the world's up."""
    limit = 30.0
    on = envs.make("pouring", num_keypoints=32, subgoal="grasp", grasp_max_tilt_deg=limit)
    down = envs.make("pouring", num_keypoints=32, subgoal="grasp", grasp_max_tilt_deg=limit, grasp_tilt_lift=1.0)
    plain = envs.make("pouring", num_keypoints=32, subgoal="grasp", grasp_tilt_lift=1.0)
    q0 = _states(on, np.random.default_rng(0))[0][0]
    qadr = int(on.mj_model.jnt_qposadr[on.mj_model.joint(mug.MUG_JOINT).id])
    tilts = np.array([0.0, 20.0, 29.0, 31.0, 45.0, 80.0, 100.0])
    qs = []
    for t in np.deg2rad(tilts):
        q = q0.copy()
        q[qadr + 3:qadr + 7] = [np.cos(t / 2), 0.0, np.sin(t / 2), 0.0]  # about the world y axis
        qs.append(q)
    assert all(_reference(on, q, on.config) for q in qs)  # the pads hold the mug at every tilt
    d0 = mjx.put_data(on.mj_model, mujoco.MjData(on.mj_model))
    untipped, tipped = {"init": jnp.zeros(5), "tipped": jnp.zeros(())}, {"init": jnp.zeros(5), "tipped": jnp.ones(())}

    def one(q):
        d = mjx.forward(on.mjx_model, d0.replace(qpos=q))
        return tuple(e.task_metrics(d, untipped)[1] for e in (on, down, plain)) + (on.task_metrics(d, tipped)[1],
                                                                                   plain.task_metrics(d, tipped)[1])

    got = jax.jit(jax.vmap(one))(jnp.asarray(np.stack(qs)))
    got_on, got_down, got_plain, got_on_tipped, got_plain_tipped = (np.asarray(x) > 0.5 for x in got)
    up_z = np.cos(np.deg2rad(tilts))  # the z axis turned by the tilt about y: its world z component
    np.testing.assert_array_equal(got_down, up_z >= np.cos(np.deg2rad(limit)))
    np.testing.assert_array_equal(got_down, [True, True, True, False, False, False, False])
    assert got_on.all() and got_plain.all()  # lifted: any tilt; no limit: any tilt
    assert not got_on_tipped.any() and got_plain_tipped.all()  # the episode's latch set: no grasp (its option's)
    with pytest.raises(ValueError, match=r"grasp_max_tilt_deg must be in \[0, 180\)"):
        pouring.PouringConfig(grasp_max_tilt_deg=-1.0)
    with pytest.raises(ValueError, match="grasp_tilt_lift"):
        pouring.PouringConfig(grasp_tilt_lift=0.0)
    with pytest.raises(ValueError, match="grasp_max_tilt_deg must be 0 for folding"):
        folding.FoldingConfig(grasp_max_tilt_deg=30.0)


def test_tipped_latch_lasts_the_episode():
    """`grasp_tilt_latch`: over a sequence of states (a grasp high above the table, the mug resting on the table
    tipped 40°, then grasped high at 45° and upright again) the env's latch step (`task_latches` folded by
    `latch_update`, as `step` does before `task_metrics`) against NumPy's running "ever tilted past the limit
    while lifted less than `grasp_tilt_lift`" from MuJoCo's kinematics; the grasp is refused from the tipping
    on with the latch and only while tipped on the table without it. Reset and step carry the latch (traced
    shapes; no compile)."""
    limit = 30.0
    on = envs.make("pouring", num_keypoints=32, subgoal="grasp", grasp_max_tilt_deg=limit)
    off = envs.make("pouring", num_keypoints=32, subgoal="grasp", grasp_max_tilt_deg=limit, grasp_tilt_latch=False)
    grasp = _states(on, np.random.default_rng(0))[0][0]
    qadr = int(on.mj_model.jnt_qposadr[on.mj_model.joint(mug.MUG_JOINT).id])
    turned = grasp.copy()
    turned[qadr + 3:qadr + 7] = [np.cos(np.deg2rad(22.5)), 0.0, np.sin(np.deg2rad(22.5)), 0.0]  # 45° about y
    seq = [grasp, _resting_states(on, grasp)[3], turned, grasp]
    m, data = on.mj_model, mujoco.MjData(on.mj_model)
    body = m.body(mug.MUG_BODY).id
    want_latch, ever = [], False
    for q in seq:
        data.qpos[:] = q
        mujoco.mj_forward(m, data)
        lift = data.xpos[body][2] - mug.MUG_HALF[2]
        tilt = np.degrees(np.arccos(np.clip(data.xmat[body].reshape(3, 3)[2, 2], -1.0, 1.0)))
        ever = ever or (lift < on.config.grasp_tilt_lift and tilt > limit)
        want_latch.append(ever)
    d0 = mjx.put_data(m, mujoco.MjData(m))

    @jax.jit
    def step(q, info):
        d = mjx.forward(on.mjx_model, d0.replace(qpos=q))
        info = {**info, **latch_update(info, on.task_latches(d, info))}
        assert off.task_latches(d, info) == {}  # no latch without its option (checked as it traces)
        return info, on.task_metrics(d, info)[1], off.task_metrics(d, info)[1]

    info = {"init": jnp.zeros(5), "tipped": jnp.zeros(())}
    latch, sub_on, sub_off = [], [], []
    for q in seq:
        info, a, b = step(jnp.asarray(q, jnp.float32), info)
        latch.append(float(info["tipped"]) > 0.5)
        sub_on.append(float(a) > 0.5)
        sub_off.append(float(b) > 0.5)
    assert want_latch == [False, True, True, True]
    assert latch == want_latch
    assert sub_on == [True, False, False, False]
    assert sub_off == [True, False, True, True]  # the test at each step alone: a lifted tilted grasp counts
    state = jax.eval_shape(on.reset, jax.random.PRNGKey(0))
    assert state.info["tipped"].shape == () and "tipped" not in jax.eval_shape(off.reset, jax.random.PRNGKey(0)).info
    nxt = jax.eval_shape(on.step, state, jax.ShapeDtypeStruct((on.action_size,), jnp.float32))
    assert nxt.info["tipped"].shape == ()


def test_upright_or_lifted_matches_numpy():
    from envs.arm_env import GraspTaskConfig, upright_or_lifted

    rng = np.random.default_rng(1)
    lift, tilt = rng.uniform(-0.05, 0.1, 64), rng.uniform(0.0, 180.0, 64)
    for limit in (10.0, 60.0, 120.0):
        cfg = GraspTaskConfig(grasp_max_tilt_deg=limit, grasp_tilt_lift=0.04)
        got = np.asarray(upright_or_lifted(cfg, jnp.asarray(lift), jnp.cos(jnp.deg2rad(jnp.asarray(tilt)))))
        want = np.array([a >= cfg.grasp_tilt_lift or b <= limit for a, b in zip(lift, tilt, strict=True)])
        np.testing.assert_array_equal(got, want)
        assert want.any() and not want.all()


def test_pad_table_contact_option():
    """`pad_table_contact=True` adds the two pad–table pairs (and nothing else); MJX's distance of each matches the
    capsule–plane distance computed from MuJoCo's (C) kinematics: the lower end of the pad's segment, less its
    radius, above the table plane (z = 0)."""
    from envs.arm_env import PAD_GEOMS
    from envs.flow_env import pad_contact_distances

    off, on = envs.make("pouring", num_keypoints=32), envs.make("pouring", num_keypoints=32, pad_table_contact=True)

    def pairs(env):
        m = env.mj_model
        return {frozenset((m.geom(int(a)).name, m.geom(int(b)).name)) for a, b in zip(m.pair_geom1, m.pair_geom2,
                                                                                         strict=True)}

    assert pairs(on) - pairs(off) == {frozenset((pad, "table")) for pad in PAD_GEOMS}
    m = on.mj_model
    data = mujoco.MjData(m)
    arm_q, _, _, _ = scene.arm_indices(m)
    data.qpos[arm_q] = on.home_qpos
    mujoco.mj_forward(m, data)
    table = m.geom("table").id
    ids = [m.geom(p).id for p in PAD_GEOMS]
    want = []
    for g in ids:
        radius, half = m.geom_size[g, :2]
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * half
        want.append(min(data.geom_xpos[g][2] + axis[2], data.geom_xpos[g][2] - axis[2]) - radius)
    pad_pairs = [(g, table) for g in ids]
    got = np.asarray(jax.jit(lambda d: pad_contact_distances(mjx.forward(on.mjx_model, d), pad_pairs))(
        mjx.put_data(m, data)))
    np.testing.assert_allclose(got, want, atol=1e-4)
    assert (got > 0.05).all()  # at the home pose the pads are well above the table


def test_finger_limits_keep_the_fingers_from_crossing():
    """`scene={"finger_limits": true}`: a finger pushed past the other by a force above its actuator's limit stops
    at `FINGER_RANGE`; without it (the default) it slides through (the crossed-finger posture). MuJoCo (C) steps of
    the two compiled scenes; the MJX model carries the same limits."""
    def pushed(env, force=60.0, steps=100):
        m = env.mj_model
        data = mujoco.MjData(m)
        arm_q, _, finger_q, finger_d = scene.arm_indices(m)
        data.qpos[arm_q] = env.home_qpos
        data.ctrl[:6] = env.home_qpos
        data.qfrc_applied[finger_d[1]] = -force  # the right finger towards and past the left
        for _ in range(steps):
            mujoco.mj_step(m, data)
        return float(data.qpos[finger_q[1]])

    free = envs.make("pouring", num_keypoints=32)
    limited = envs.make("pouring", num_keypoints=32, scene={"finger_limits": True})
    assert not free.config.scene.finger_limits  # the measured default
    # the pads' centres pass each other at a slide of -0.02 (the left finger held at 0 by its actuator)
    assert pushed(free) < -0.03  # crossed
    assert -0.02 < pushed(limited) < scene.FINGER_RANGE[0]  # pressed past the soft limit, not crossed
    _, _, finger_q, _ = scene.arm_indices(limited.mj_model)
    joints = [int(np.flatnonzero(limited.mj_model.jnt_qposadr == q)[0]) for q in finger_q]
    np.testing.assert_array_equal(np.asarray(limited.mjx_model.jnt_limited)[joints], True)
    np.testing.assert_allclose(np.asarray(limited.mjx_model.jnt_range)[joints], [scene.FINGER_RANGE] * 2)
