"""The language-conditioned setting (issue 5 item 5): an env with a generator attached draws a random initial
state at reset and its prior is the generator's flow for that first frame and those keypoints, computed inside the
jitted reset (checked against calling the generator directly on the same data). An untrained tiny generator:
this tests the plumbing, not the model."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import envs  # noqa: E402
from gfrl_jax.config import TrainConfig  # noqa: E402
from gfrl_jax.generator import model as gmodel  # noqa: E402
from gfrl_jax.generator.prior import PriorGenerator  # noqa: E402

B = 2
TINY = gmodel.GeneratorConfig(frames=11, image_size=16, patch_size=8, d_model=32, heads=2, layers=1,
                              image_layers=0, text_layers=0, text_buckets=256, sample_steps=2)


@pytest.fixture(scope="module")
def setup():
    env = envs.make("pick_place", num_keypoints=32)
    gen = PriorGenerator.for_task(gmodel.init_params(TINY, jax.random.PRNGKey(0)), TINY, "pick_place")
    lenv = env.with_generator(gen)
    keys = jax.random.split(jax.random.PRNGKey(3), B)
    return env, lenv, gen, keys, jax.jit(jax.vmap(lenv.reset))(keys)


def test_reset_draws_random_inits_and_generates_the_prior(setup):
    env, lenv, gen, keys, state = setup
    assert lenv.generator is gen and lenv.bank is None and env.generator is None
    prior = state.info["prior"]
    assert prior.translation.shape == (B, env.episode_length + 1, 2)
    assert np.all(np.isfinite(np.asarray(prior.translation))) and np.all(np.isfinite(np.asarray(prior.rotation)))
    np.testing.assert_allclose(np.asarray(prior.translation[:, 0]), 0.0, atol=1e-4)  # frame 0 is the reference
    assert np.all(np.asarray(state.info["demo_index"]) == -1)
    assert not np.allclose(np.asarray(state.info["init"][0]), np.asarray(state.info["init"][1]))

    # the same prior as the generator applied directly to that reset's data and first-frame keypoints
    def direct(key, s):
        return gen(lenv, s.pipeline_state, s.info["kp_uv0"], jax.random.fold_in(jax.random.split(key, 3)[2], 7))

    want = jax.jit(jax.vmap(direct))(keys, state)
    np.testing.assert_allclose(np.asarray(prior.translation), np.asarray(want.translation), atol=1e-4)
    # an untrained generator still moves the points: the prior is not the zero prior of a bank-less env
    assert float(np.abs(np.asarray(prior.translation)).max()) > 0.0


def test_config_requires_a_generator_dir():
    with pytest.raises(ValueError, match="generator_dir"):
        TrainConfig(prior="generator")
    with pytest.raises(ValueError, match="no instructions"):
        PriorGenerator.for_task({}, TINY, "not_a_task")
