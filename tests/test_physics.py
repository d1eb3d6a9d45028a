"""`envs.physics.step`: the same numbers as `mjx.step` where it skips the zero tendon-armature terms, plain
`mjx.step` everywhere else (a tiny two-body tendon model: compiles in seconds)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import physics

_XML = """
<mujoco>
  <option timestep="0.005"/>
  <worldbody>
    <body name="a" pos="0 0 0.5"><freejoint/><geom type="sphere" size="0.03" mass="0.1"/><site name="sa"/></body>
    <body name="b" pos="0.08 0 0.5"><freejoint/><geom type="sphere" size="0.03" mass="0.1"/><site name="sb"/></body>
    <geom type="plane" size="1 1 0.1"/>
  </worldbody>
  <tendon>
    <spatial limited="true" range="0 0.06" armature="{arm}"><site site="sa"/><site site="sb"/></spatial>
  </tendon>
</mujoco>
"""


def _model(arm: float) -> mjx.Model:
    return mjx.put_model(mujoco.MjModel.from_xml_string(_XML.format(arm=arm)))


def _rollout(step, m, n=40):
    d = mjx.make_data(m).replace(qvel=jnp.zeros(m.nv).at[0].set(0.7).at[10].set(-0.4))

    def body(d, _):
        d = step(m, d)
        return d, (d.qpos, d.qvel)

    return jax.jit(lambda d: jax.lax.scan(body, d, None, length=n)[1])(d)


def test_zero_armature_skips_and_matches_mjx_step():
    m = _model(0.0)
    assert physics.zero_tendon_armature(m)
    (qa, va), (qb, vb) = _rollout(mjx.step, m), _rollout(physics.step, m)
    assert np.all(np.isfinite(qa)) and float(jnp.abs(qa[-1] - qa[0]).max()) > 1e-3  # it moved
    # the same arithmetic; XLA may fuse the two programs differently, so allow float32 rounding
    np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-6)
    np.testing.assert_allclose(va, vb, rtol=0, atol=1e-5)
    # MJX's functions are back once the trace is done
    assert physics._smooth.tendon_armature.__name__ == "tendon_armature"
    assert physics._smooth.tendon_bias.__name__ == "tendon_bias"


def test_nonzero_armature_takes_the_full_step():
    m = _model(0.5)
    assert not physics.zero_tendon_armature(m)
    (qa, _), (qb, _) = _rollout(mjx.step, m), _rollout(physics.step, m)
    np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-6)
    # the terms matter here: the skipped step would differ by far more than that tolerance, so the checks
    # above and in the zero-armature test are ones that can fail
    with physics._without_tendon_armature():
        (qc, _) = _rollout(mjx.step, m)
    assert float(jnp.abs(qc - qa).max()) > 1e-4  # 100× the tolerance


def test_traced_or_tendonless_models_are_not_shortcut():
    m = _model(0.0)
    seen = []
    jax.jit(lambda arm: seen.append(physics.zero_tendon_armature(m.replace(tendon_armature=arm))) or arm)(
        jnp.zeros(1))
    assert seen == [False]
    bare = mjx.put_model(mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/>"
                                                        "<geom size='0.1'/></body></worldbody></mujoco>"))
    assert not physics.zero_tendon_armature(bare)


# Site-only spatial tendons over a tree with hinge, slide and free joints (so the Jacobians' angular part and
# the ancestor masks both matter): a two-site tendon across two subtrees, a three-site tendon, and a tendon
# whose two sites share a body (MJX gives it a zero moment).
_SITE_XML = """
<mujoco>
  <option timestep="0.005"/>
  <worldbody>
    <body name="a" pos="0 0 0.5">
      <joint name="hinge" type="hinge" axis="0 1 0"/><geom type="capsule" size="0.02 0.1" mass="0.2"/>
      <site name="sa" pos="0.1 0 0"/>
      <body name="a2" pos="0.2 0 0">
        <joint type="slide" axis="1 0 0"/><geom type="sphere" size="0.03" mass="0.1"/><site name="sa2" pos="0 0.05 0"/>
      </body>
    </body>
    <body name="b" pos="0.3 0.1 0.5">
      <freejoint/><geom type="sphere" size="0.03" mass="0.1"/><site name="sb"/><site name="sb2" pos="0.02 0 0"/>
    </body>
  </worldbody>
  <tendon>
    <spatial limited="true" range="0 0.5"><site site="sa"/><site site="sb"/></spatial>
    <spatial><site site="sa2"/><site site="sa"/><site site="sb2"/></spatial>
    <spatial><site site="sb"/><site site="sb2"/></spatial>
    {extra}
  </tendon>
</mujoco>
"""


def _site_model(extra: str = "") -> mjx.Model:
    return mjx.put_model(mujoco.MjModel.from_xml_string(_SITE_XML.format(extra=extra)))


def test_site_tendon_matches_mjx_tendon():
    from mujoco.mjx._src import smooth

    m = _site_model()
    assert physics.site_only_tendons(m)
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        d = mjx.make_data(m)
        # (the free joint's quaternion is left unnormalised: kinematics normalises it)
        d = d.replace(qpos=d.qpos + 0.3 * jax.random.normal(key, d.qpos.shape))
        d = jax.jit(lambda x: smooth.com_pos(m, mjx.kinematics(m, x)))(d)
        a = jax.jit(lambda x: smooth.tendon(m, x))(d)
        b = jax.jit(lambda x: physics.site_tendon(m, x))(d)
        np.testing.assert_allclose(b.ten_length, a.ten_length, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b._impl.ten_J, a._impl.ten_J, rtol=0, atol=1e-6)
        for f in ("ten_wrapadr", "ten_wrapnum", "wrap_obj"):
            np.testing.assert_array_equal(getattr(b._impl, f), getattr(a._impl, f))
        np.testing.assert_allclose(b._impl.wrap_xpos, a._impl.wrap_xpos, rtol=0, atol=0)
        J = np.asarray(a._impl.ten_J)
        # the checks can fail: every link has moment arms (the same-body tendon none), on the hinge too
        assert np.abs(J[0]).max() > 0.1 and np.abs(J[1]).max() > 0.1 and np.abs(J[2]).max() == 0.0
        assert abs(J[0, 0]) > 1e-3  # the hinge column: the angular part of the Jacobian enters


def test_site_tendon_step_matches_mjx_step_and_restores_mjx():
    m = _site_model()
    (qa, va), (qb, vb) = _rollout(mjx.step, m), _rollout(physics.step, m)
    assert np.all(np.isfinite(qa)) and float(jnp.abs(qa[-1] - qa[0]).max()) > 1e-3
    np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-5)
    np.testing.assert_allclose(va, vb, rtol=0, atol=1e-4)
    assert physics._smooth.tendon.__name__ == "tendon"


def test_other_tendons_keep_mjx_tendon():
    # a joint (fixed) tendon beside the spatial ones: MJX's own function, since site_tendon covers sites only
    m = _site_model('<fixed><joint joint="hinge" coef="1"/></fixed>')
    assert not physics.site_only_tendons(m)
    (qa, _), (qb, _) = _rollout(mjx.step, m), _rollout(physics.step, m)
    np.testing.assert_allclose(qa, qb, rtol=0, atol=1e-6)
