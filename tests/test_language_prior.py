"""The language-conditioned setting (issue 5 item 5): an env with a generator attached draws a random initial
state at reset and its prior is the generator's flow for that first frame and those keypoints, computed inside the
jitted reset (checked against calling the generator directly on the same data), and each step scores the
generated points on the observed mask (checked against a NumPy δ-flow). An untrained tiny generator: this tests
the plumbing, not the model."""

import dataclasses
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from test_flow import _ref_delta_flow  # noqa: E402  (the loop-based NumPy δ-flow of eqs. 1–2)

import envs  # noqa: E402
from gfrl_jax.config import TrainConfig  # noqa: E402
from gfrl_jax.generator import model as gmodel  # noqa: E402
from gfrl_jax.generator.prior import PriorGenerator  # noqa: E402
from gfrl_jax.train import batched_reset  # noqa: E402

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
    # no recorded subgoal frame: "subgoal" alignment's anchor is the first frame whose translation reaches onset_px
    tr = np.linalg.norm(np.asarray(prior.translation, np.float64), axis=-1)  # [B, T + 1]
    moved = tr >= env.config.onset_px
    want_anchor = np.where(moved.any(1), np.argmax(moved, 1), tr.shape[1] - 1)
    np.testing.assert_array_equal(np.asarray(state.info["prior_anchor"]), want_anchor)


@pytest.mark.parametrize("n,batch", [(10, 3), (10, 5), (10, 0), (4, 8)])
def test_batched_reset_puts_every_batch_in_its_place(n, batch):
    """`batched_reset` (`TrainConfig.reset_batch`): batches of `batch` keys one after another (`lax.map`), the
    remainder after them, zero-sized leaves kept (`lax.map`'s own `batch_size` fails on them), each env's state
    where its key is."""
    def reset(key):
        return {"x": jax.random.normal(key, (3,)), "empty": jnp.zeros((0, 2)), "n": jax.random.randint(key, (), 0, 9)}

    keys = jax.random.split(jax.random.PRNGKey(1), n)
    got, want = jax.jit(batched_reset(reset, batch))(keys), jax.vmap(reset)(keys)
    assert got["empty"].shape == (n, 0, 2)
    np.testing.assert_allclose(np.asarray(got["x"]), np.asarray(want["x"]), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(got["n"]), np.asarray(want["n"]))


def test_batched_reset_of_the_language_conditioned_env(setup):
    """The generator's reset one env at a time gives each env the state a reset of that env alone gives.
    (Against the all-at-once vmap the states agree to rounding, and rounding can flip a discrete choice such as a
    keypoint's body, as a different `num_envs` does: `experiments/reset_memory.py` counts those envs.)"""
    _, lenv, _, keys, _ = setup
    one_by_one = jax.jit(batched_reset(lenv.reset, 1))(keys)
    alone = jax.jit(jax.vmap(lenv.reset))
    for i in range(B):
        want = alone(keys[i:i + 1])
        pairs = zip(jax.tree_util.tree_leaves_with_path(want), jax.tree_util.tree_leaves(one_by_one), strict=True)
        for (path, w), g in pairs:
            assert g.shape[1:] == w.shape[1:], jax.tree_util.keystr(path)
            np.testing.assert_allclose(np.asarray(g[i], np.float64), np.asarray(w[0], np.float64), rtol=1e-4,
                                       atol=1e-4, err_msg=jax.tree_util.keystr(path))
    assert float(np.abs(np.asarray(one_by_one.info["prior"].translation)).max()) > 0.0


def test_config_requires_a_generator_dir():
    with pytest.raises(ValueError, match="generator_dir"):
        TrainConfig(prior="generator")
    with pytest.raises(ValueError, match="no instructions"):
        PriorGenerator.for_task({}, TINY, "not_a_task")
    with pytest.raises(ValueError, match="generator_samples must be an int >= 0"):
        TrainConfig(prior="generator", generator_dir="runs/gen", generator_samples=-1)


def test_untrained_run_folder_loads_like_a_trained_one(tmp_path):
    from gfrl_jax.generator.train import load_generator, save_untrained

    run = save_untrained(str(tmp_path / "gen"), TINY, seed=3)
    params, cfg = load_generator(run)
    assert cfg == TINY
    assert load_generator(run, sample_average=3, sample_temperature=0.5)[1] == dataclasses.replace(
        TINY, sample_average=3, sample_temperature=0.5)
    want = gmodel.init_params(TINY, jax.random.split(jax.random.PRNGKey(3))[0])
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), params, want)


def test_exported_weights_load_like_the_run(tmp_path):
    from gfrl_jax.generator.export import WEIGHTS, export_generator
    from gfrl_jax.generator.train import load_generator, save_untrained

    run = save_untrained(str(tmp_path / "gen"), TINY, seed=5)
    with open(os.path.join(run, "summary.json"), "w") as f:
        f.write("{}")
    path = export_generator(run, str(tmp_path / "exp"))
    assert sorted(os.listdir(tmp_path / "exp")) == ["config.json", "summary.json", WEIGHTS]
    want, want_cfg = load_generator(run)
    got, got_cfg = load_generator(str(tmp_path / "exp"), sample_average=2)
    assert got_cfg == dataclasses.replace(want_cfg, sample_average=2)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), got, want)
    with pytest.raises(ValueError, match="EMA weights only"):
        load_generator(str(tmp_path / "exp"), ema=False)
    with pytest.raises(ValueError, match="already an export"):
        export_generator(str(tmp_path / "exp"), str(tmp_path / "exp2"))
    with pytest.raises(FileNotFoundError, match="no config.json"):
        load_generator(str(tmp_path / "nothing"))
    with np.load(path) as z:  # a weights file that lost a leaf is named, not half-loaded
        arrays = {k: z[k] for k in z.files[1:]}
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match="missing"):
        load_generator(str(tmp_path / "exp"))


def test_half_export_rounds_the_weights_and_little_else(tmp_path):
    import json

    from gfrl_jax.generator import sampling, text
    from gfrl_jax.generator.export import WEIGHTS, export_generator
    from gfrl_jax.generator.train import OptimConfig, init_state, load_generator, save_checkpoint, save_untrained

    run = save_untrained(str(tmp_path / "gen"), TINY, seed=5)
    # trained-like weights: the untrained ones zero their output layers, so any rounding of the rest would leave
    # the samples unchanged; noise on every weight makes the rounding show
    state = init_state(TINY, OptimConfig(), jax.random.PRNGKey(5))
    leaves, tree = jax.tree_util.tree_flatten(state.ema)
    keys = jax.random.split(jax.random.PRNGKey(6), len(leaves))
    noisy = [a + 0.05 * jax.random.normal(k, a.shape, a.dtype) for a, k in zip(leaves, keys, strict=True)]
    state = state.replace(ema=jax.tree_util.tree_unflatten(tree, noisy), step=state.step + 1)
    save_checkpoint(run, state)
    full = export_generator(run, str(tmp_path / "f32"))
    half = export_generator(run, str(tmp_path / "f16"), half=True)
    assert os.path.getsize(half) < 0.7 * os.path.getsize(full)
    with open(tmp_path / "f16" / "config.json") as f:
        assert json.load(f)["exported"]["dtype"] == "float16"
    with np.load(half) as z:
        assert {z[k].dtype for k in z.files} == {np.dtype(np.float16)}
    want, _ = load_generator(run)
    got, _ = load_generator(str(tmp_path / "f16"))
    # read back as float32, each weight is its float16 rounding: exactly, not approximately
    jax.tree_util.tree_map(lambda a, b: (np.testing.assert_array_equal(
        np.asarray(a), np.asarray(b).astype(np.float16).astype(np.float32)), None)[1], got, want)
    assert jax.tree_util.tree_reduce(lambda acc, a: acc and a.dtype == np.float32, got, True)
    # and a sampled flow moves by far less than a pixel at 480 px (measured: 0.04 px; the points move ~400 px)
    rng = np.random.default_rng(0)
    shape = (2, TINY.image_size, TINY.image_size, TINY.image_channels)
    image = jax.numpy.asarray(rng.uniform(size=shape), jax.numpy.float32)
    kp0 = jax.numpy.asarray(rng.uniform(100, 380, size=(2, 32, 2)), jax.numpy.float32)
    ids = jax.numpy.asarray(text.tokenize_batch(["pick up the mug"] * 2, TINY.max_words, TINY.grams,
                                                TINY.text_buckets))
    fn = sampling.jitted_sampler(TINY)
    a = np.asarray(fn(want, image, kp0, ids, jax.random.PRNGKey(1)))
    b = np.asarray(fn(got, image, kp0, ids, jax.random.PRNGKey(1)))
    assert float(np.abs(a - kp0[:, None]).max()) > 50.0 and 0.0 < np.abs(a - b).max() < 0.5
    assert sorted(os.listdir(tmp_path / "f16")) == ["config.json", WEIGHTS]
    # a weight beyond float16's range stops the half export, naming it, and writes nothing
    big = dict(state.ema)
    name = sorted(big)[0]
    big[name] = jax.tree_util.tree_map(lambda a: a * 0 + 1e5, big[name])
    save_checkpoint(run, state.replace(ema=big, step=state.step + 1))
    with pytest.raises(ValueError, match="too large for float16"):
        export_generator(run, str(tmp_path / "f16big"), half=True)
    assert not os.path.exists(tmp_path / "f16big" / WEIGHTS)


def test_step_scores_the_generated_points_on_the_observed_mask(setup):
    env, lenv, gen, keys, state = setup
    uv_gen = np.asarray(state.info["prior_uv"])
    assert uv_gen.shape == (B, env.episode_length + 1, env.config.num_keypoints, 2)
    # hide half the first-frame points so that the observed mask and "every point" give different priors
    vis0 = np.asarray(state.info["kp_vis0"]).copy()
    vis0[:, ::2] = False
    state = state.replace(info={**state.info, "kp_vis0": jax.numpy.asarray(vis0)})
    action = jax.numpy.zeros((B, env.action_size))
    nxt = jax.jit(jax.vmap(lenv.step))(state, action)
    kp = np.asarray(jax.jit(jax.vmap(lenv.keypoints))(nxt))  # noise-free, as the env observes without noise
    k, s = env.config.lookahead_k, float(env.config.image_size)
    for b in range(B):
        mask = np.stack([vis0[b], kp[b, :, 2] > 0.5])
        _, obs_tr, obs_rot = _ref_delta_flow(np.stack([np.asarray(state.info["kp_uv0"][b]), kp[b, :, :2]]), mask)
        observed = np.append(obs_tr[1], obs_rot[1])
        # "episode" time alignment: step 1 is scored against prior frame 1, the look-ahead is frames 2 … k + 1
        frames = [_ref_delta_flow(uv_gen[b, [0, f]], mask) for f in range(1, k + 2)]
        want = np.sum((observed - np.append(frames[0][1][1], frames[0][2][1])) ** 2)
        np.testing.assert_allclose(float(nxt.metrics["flow_err2"][b]), want, rtol=1e-3, atol=1e-2)
        every = _ref_delta_flow(uv_gen[b, [0, 1]], None)
        assert abs(want - np.sum((observed - np.append(every[1][1], every[2][1])) ** 2)) > 1e-2  # the mask matters
        ahead = np.asarray(nxt.obs[b, env.robot_obs_size + 5: env.robot_obs_size + 5 + 2 * k]).reshape(k, 2)
        np.testing.assert_allclose(ahead, np.stack([f[0][1] for f in frames[1:]]) / s, atol=1e-5)


def test_a_hidden_object_earns_no_flow_reward(setup):
    """With every keypoint hidden (none visible in the first frame) the observed δ-flow and the generated one on
    the same (empty) set are both 0 by convention; eq. 4 would pay R_δ = 1 for it. The env marks the step
    ``flow/unseen`` and pays R_δ = 0, and so does the trainer's eq. 5 (``task_reward_terms``)."""
    from gfrl_jax.train import HParams, task_reward_terms

    env, lenv, _, _, state = setup
    step = jax.jit(jax.vmap(lenv.step))
    action = jax.numpy.zeros((B, env.action_size))
    hidden = state.replace(info={**state.info, "kp_vis0": jax.numpy.zeros_like(state.info["kp_vis0"])})
    seen, unseen = step(state, action), step(hidden, action)
    np.testing.assert_array_equal(np.asarray(unseen.metrics["flow/unseen"]), 1.0)
    np.testing.assert_array_equal(np.asarray(seen.metrics["flow/unseen"]), 0.0)
    np.testing.assert_allclose(np.asarray(unseen.metrics["flow_err2"]), 0.0, atol=1e-6)  # what eq. 4 would pay 1 for
    np.testing.assert_array_equal(np.asarray(unseen.metrics["reward/delta"]), 0.0)
    # a seen step keeps eq. 4 (1 − err²/C, clipped) times the flow gate
    want = np.clip(1.0 - np.asarray(seen.metrics["flow_err2"]) / env.config.flow_scale, 0.0, 1.0)
    np.testing.assert_allclose(np.asarray(seen.metrics["reward/delta"]), want * np.asarray(seen.metrics["flow_gate"]),
                               rtol=1e-5, atol=1e-6)
    c = env.config
    hp = HParams.from_config(TrainConfig(), flow_scale=c.flow_scale, rot_weight=c.rot_weight, alpha=c.alpha,
                             beta=c.beta, tau=c.tau)
    np.testing.assert_array_equal(np.asarray(task_reward_terms(unseen.metrics, hp)["reward/delta"]), 0.0)
    np.testing.assert_allclose(np.asarray(task_reward_terms(unseen.metrics, hp)["reward/total"]),
                               np.asarray(unseen.reward), atol=1e-6)


def test_observed_mask_off_keeps_no_points(setup):
    env = setup[0]
    gen = setup[2]
    shape = jax.eval_shape(env.with_generator(dataclasses.replace(gen, observed_mask=False)).reset, setup[3][0])
    assert "prior_uv" not in shape.info and "prior_uv" in jax.eval_shape(setup[1].reset, setup[3][0]).info
