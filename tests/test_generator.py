"""The flow generator (gfrl_jax.generator): tokenizer, on-device first frame vs MuJoCo on the host, dataset, model
shapes for every N, the sampler's determinism and vmapping, a tiny overfit with checkpoint resume, and the
evaluation metrics against a NumPy reference. Tiny shapes; one compile per program (shared by the tests)."""

import csv
import dataclasses
import json
import os
import shutil

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.flow_env import FlowTaskConfig
from gfrl_jax import demos as gdemos
from gfrl_jax.generator import data as gdata
from gfrl_jax.generator import frame as gframe
from gfrl_jax.generator import model as gmodel
from gfrl_jax.generator import sampling as gsampling
from gfrl_jax.generator import text as gtext
from gfrl_jax.generator import train as gtrain

FRAME_SIZE = 32
T, F, N, D, S = 8, 5, 8, 8, 16
TINY = gmodel.GeneratorConfig(horizon=T, frames=F, image_size=S, patch_size=8, d_model=32, heads=2, layers=1,
                              image_layers=0, text_layers=0, text_buckets=256, sample_steps=8,
                              object_crop=False,  # the frame alone; the crop's tests replace it
                              summary_weight=1.0)  # with the motion summary head (off by default), so it is tested


# ---- text -------------------------------------------------------------------------------------------------------


def test_tokenizer_is_fixed_and_normalises():
    assert gtext.fnv1a("") == 0x811C9DC5 and gtext.fnv1a("a") == 0xE40C292C  # FNV-1a 32 test vectors
    ids = gtext.tokenize("Put the MUG, on the plate!")
    assert ids.shape == (gtext.DEFAULT_MAX_WORDS, gtext.DEFAULT_GRAMS) and ids.dtype == np.int32
    np.testing.assert_array_equal(ids, gtext.tokenize("put the mug on the plate"))
    assert (ids[6:] == 0).all() and (ids[:6, 0] > 0).all()  # 6 words, padding after
    # "mug": the whole word + 3 trigrams, then padding; ids in [1, buckets - 1]
    assert (ids[2, :4] > 0).all() and (ids[2, 4:] == 0).all()
    assert ids[2, 0] == 1 + gtext.fnv1a("<mug>") % (gtext.DEFAULT_BUCKETS - 1)
    assert ids.max() < gtext.DEFAULT_BUCKETS
    assert gtext.tokenize("a " * 20).shape[0] == gtext.DEFAULT_MAX_WORDS


def _grams(s: str) -> set[int]:
    ids = gtext.tokenize(s)
    return set(ids[ids > 0].tolist())


def test_instruction_sets_and_paraphrase_overlap():
    assert set(gtext.INSTRUCTIONS) == set(envs.ALL_TASKS) == set(gtext.HELDOUT_PARAPHRASES)
    train_grams = {t: set().union(*map(_grams, p)) for t, p in gtext.INSTRUCTIONS.items()}
    for task, paras in gtext.HELDOUT_PARAPHRASES.items():
        assert 1 <= len(paras) <= 2 and not set(paras) & set(gtext.INSTRUCTIONS[task])
        for text in gtext.INSTRUCTIONS[task] + paras:
            assert len(gtext.words(text)) <= gtext.DEFAULT_MAX_WORDS, text
        for p in paras:  # an unseen phrasing shares most of its grams with its own task's training phrasings
            g = _grams(p)
            own = len(g & train_grams[task]) / len(g)
            other = max(len(g & train_grams[t]) / len(g) for t in train_grams if t != task)
            assert own >= 0.5 and own > other, (task, p, own, other)
    ids, count = gtext.phrasing_table(("pick_place", "door_close"), gtext.HELDOUT_PARAPHRASES)
    assert ids.shape == (2, 2, gtext.DEFAULT_MAX_WORDS, gtext.DEFAULT_GRAMS) and count.tolist() == [2, 2]


def test_text_encoder_masks_padding():
    enc = gtext.TextEncoder(buckets=256, d_model=16, heads=2, layers=1)
    ids = jnp.asarray(gtext.tokenize_batch(["open the drawer", "fold the cloth in half"], buckets=256))
    params = jax.jit(enc.init)(jax.random.PRNGKey(0), ids)
    apply = jax.jit(enc.apply)
    tokens, mask = apply(params, ids)
    assert tokens.shape == (2, gtext.DEFAULT_MAX_WORDS, 16)
    assert mask.sum(axis=1).tolist() == [3, 5]
    # padding words do not change the real words' tokens
    longer = ids.at[0, 3:].set(0)
    np.testing.assert_allclose(apply(params, longer)[0][0, :3], tokens[0, :3], atol=1e-6)


def test_word_dropout_hides_whole_words_and_keeps_one():
    ids = jnp.asarray(np.tile(gtext.tokenize_batch(["open the drawer", "fold the cloth in half"], buckets=256),
                              (500, 1, 1)))  # [1000, W, G]: 3 and 5 words
    out = np.asarray(jax.jit(gtrain.drop_words, static_argnums=2)(jax.random.PRNGKey(0), ids, 0.4))
    ids = np.asarray(ids)
    word_on, out_on = ids[..., 0] > 0, out[..., 0] > 0
    # a word is either kept whole or zeroed whole; padding stays padding; every example keeps a word
    same = np.all(out == ids, axis=-1)
    assert np.all(same | ~out_on) and np.all(out[~out_on] == 0) and not np.any(out_on & ~word_on)
    assert np.all(out_on.sum(axis=1) >= 1)
    # about 40 % of the words of the 5-word instruction go (an all-dropped example is restored: 0.4^5 ≈ 1 %)
    frac = 1.0 - out_on[1::2].sum() / word_on[1::2].sum()
    assert 0.33 < frac < 0.45, frac
    assert np.array_equal(np.asarray(gtrain.drop_words(jax.random.PRNGKey(0), jnp.asarray(ids), 0.0)), ids)
    with pytest.raises(ValueError, match=r"word_dropout must be in \[0, 1\)"):
        gtrain.OptimConfig(word_dropout=1.0)


def test_text_dropout_hides_whole_instructions():
    ids = jnp.asarray(np.tile(gtext.tokenize_batch(["open the drawer"], buckets=256), (2000, 1, 1)))
    out = np.asarray(jax.jit(gtrain.drop_texts, static_argnums=2)(jax.random.PRNGKey(1), ids, 0.3))
    blank = np.all(out == 0, axis=(1, 2))
    assert np.all(blank | np.all(out == np.asarray(ids), axis=(1, 2)))  # an instruction goes whole or stays whole
    assert 0.26 < blank.mean() < 0.34, blank.mean()
    with pytest.raises(ValueError, match=r"text_dropout must be in \[0, 1\)"):
        gtrain.OptimConfig(text_dropout=1.0)


# ---- first frame ------------------------------------------------------------------------------------------------


def _host_project(m, d, cam, points):
    """``[P, 2]`` pixel coordinates (480-px image) of world ``points [P, 3]`` through camera ``cam``, on the host."""
    rot, origin = d.cam_xmat[cam].reshape(3, 3), d.cam_xpos[cam]
    local = (np.asarray(points) - origin) @ rot  # camera frame (x right, y up, looking along -z)
    f = 240.0 / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
    return np.stack([240.0 + f * local[:, 0] / -local[:, 2], 240.0 - f * local[:, 1] / -local[:, 2]], axis=1)


def _host_data(env, pose, i):
    d = mujoco.MjData(env.mj_model)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = pose["qpos"][i], pose["mocap_pos"][i], pose["mocap_quat"][i]
    mujoco.mj_forward(env.mj_model, d)
    return d


@pytest.fixture(scope="module")
def frames():
    """Two PickNPlace resets and their frames with the object crop, through the cached reset-and-render program
    of the dataset; the crop's keypoints are the mug's geom centres (projected on the host), the window
    around them."""
    env, fn = gdata.reset_frames("pick_place", FRAME_SIZE, True)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    inits = jax.vmap(env.sample_init)(keys)
    _, pose = jax.device_get(fn(keys, inits, jnp.zeros((2, 3, 2))))
    hosts = [_host_data(env, pose, i) for i in range(2)]
    kp0 = np.stack([_host_project(env.mj_model, h, env.camera_id, h.geom_xpos[list(env._geom_ids)]) for h in hosts])
    kp0 = kp0.astype(np.float16).astype(np.float32)  # as a demo file stores them
    img, pose = jax.device_get(fn(keys, inits, jnp.asarray(kp0, jnp.float32)))
    return env, np.asarray(inits), np.asarray(img), pose, kp0


def _host_reference(env, pose, i, window=None, segmentation=False):
    """Class (0 background, 1 object, 2 other) and normalised depth per pixel from mujoco.mj_ray on the host,
    plus, with ``segmentation`` (whole frame only), the class map of MuJoCo's segmentation renderer. ``window``:
    ``(u_c, v_c, half)`` of the 480-px image, the crop's pixel (r, c) then being the ray through
    ``u_c + ((c + 0.5) · 2 / S − 1) · half``, likewise v from r."""
    m = env.mj_model
    d = _host_data(env, pose, i)
    cam = env.camera_id
    rot, origin = d.cam_xmat[cam].reshape(3, 3), d.cam_xpos[cam]
    background, obj = set(gframe.background_geoms(m)), set(env._geom_ids)

    def klass(g):
        return 0 if g < 0 or g in background else (1 if g in obj else 2)

    def ray(r, c):  # camera-frame direction of the ray through pixel (r, c)
        if window is None:
            f = 0.5 * FRAME_SIZE / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
            return np.array([(c + 0.5 - FRAME_SIZE / 2) / f, -(r + 0.5 - FRAME_SIZE / 2) / f, -1.0])
        f = 240.0 / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
        u = window[0] + ((c + 0.5) * 2 / FRAME_SIZE - 1) * window[2]
        v = window[1] + ((r + 0.5) * 2 / FRAME_SIZE - 1) * window[2]
        return np.array([(u - 240.0) / f, -(v - 240.0) / f, -1.0])

    cls = np.zeros((FRAME_SIZE, FRAME_SIZE), int)
    depth = np.ones((FRAME_SIZE, FRAME_SIZE))
    gid = np.zeros(1, np.int32)
    for r in range(FRAME_SIZE):
        for c in range(FRAME_SIZE):
            vec = rot @ ray(r, c)
            vec /= np.linalg.norm(vec)
            dist = mujoco.mj_ray(m, d, origin, vec, None, 1, -1, gid)
            cls[r, c] = klass(int(gid[0]))
            if gid[0] >= 0:
                z = dist * float(vec @ -rot[:, 2])
                depth[r, c] = np.clip((z - gframe.DEPTH_NEAR) / (gframe.DEPTH_FAR - gframe.DEPTH_NEAR), 0, 1)
    if window is not None or not segmentation:
        return cls, depth, None
    renderer = mujoco.Renderer(m, FRAME_SIZE, FRAME_SIZE)
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(d, camera=cam)
        seg = renderer.render()
    finally:
        renderer.close()
    is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
    seg_cls = np.vectorize(klass)(np.where(is_geom, seg[..., 0], -1))
    return cls, depth, seg_cls


def test_crop_window_is_the_margined_bounding_box():
    kp = np.array([[100.0, 200.0], [160.0, 220.0], [130.0, 260.0]])
    w = np.asarray(gframe.crop_window(jnp.asarray(kp)))
    np.testing.assert_allclose(w, [130.0, 230.0, 0.5 * gframe.CROP_MARGIN * 60.0], rtol=1e-6)
    w = np.asarray(gframe.crop_window(jnp.asarray([[300.0, 300.0], [302.0, 301.0]])))
    np.testing.assert_allclose(w, [301.0, 300.5, gframe.CROP_MIN_HALF_PX], rtol=1e-6)  # the smallest window


def test_render_frame_matches_host_mujoco(frames):
    """The ray-cast frame and its object crop against mujoco.mj_ray on the host, pixel by pixel."""
    env, _, img, pose, kp0 = frames
    c = gframe.NUM_CHANNELS
    assert img.shape == (2, FRAME_SIZE, FRAME_SIZE, 2 * c) and img.dtype == np.float32
    for i in range(2):
        cls, depth, _ = _host_reference(env, pose, i)
        ours = np.where(img[i, ..., 1] > 0.5, 1, np.where(img[i, ..., 2] > 0.5, 2, 0))
        assert (cls == 1).sum() >= 10 and (cls == 2).sum() >= 10  # the mug and the robot/plate are in view
        assert (ours == cls).mean() == 1.0
        np.testing.assert_allclose(img[i, ..., 0], depth, atol=1e-4)
        # the object crop: the same rays through the window around the keypoints, the mug filling much of it
        cls_c, depth_c, _ = _host_reference(env, pose, i, np.asarray(gframe.crop_window(jnp.asarray(kp0[i]))))
        crop = np.where(img[i, ..., c + 1] > 0.5, 1, np.where(img[i, ..., c + 2] > 0.5, 2, 0))
        assert (crop == cls_c).mean() == 1.0 and (cls_c == 1).mean() > 4 * (cls == 1).mean()
        np.testing.assert_allclose(img[i, ..., c], depth_c, atol=1e-4)
    assert set(np.unique(img[..., 1:c])) <= {0.0, 1.0} and set(np.unique(img[..., c + 1:])) <= {0.0, 1.0}


def test_render_frame_matches_mujoco_segmentation_renderer(frames):
    """The frame's classes against MuJoCo's own segmentation renderer (needs an offscreen GL: skipped without)."""
    try:
        mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()
    except Exception as e:  # no offscreen GL on this machine
        pytest.skip(f"MuJoCo renderer unavailable: {e}")
    env, _, img, pose, _ = frames
    for i in range(2):
        _, _, seg_cls = _host_reference(env, pose, i, segmentation=True)
        ours = np.where(img[i, ..., 1] > 0.5, 1, np.where(img[i, ..., 2] > 0.5, 2, 0))
        assert (ours == seg_cls).mean() >= 0.99  # the renderer's pixel grid (rasterisation at pixel centres)


def test_build_dataset_renders_and_caches(frames, tmp_path, monkeypatch):
    env, inits, img, _, kp0 = frames
    flow = np.random.default_rng(0).uniform(0, 480, (2, env.episode_length + 1, N, 3)).astype(np.float16)
    flow[..., 2] = 1
    flow[:, 0, :, :2] = kp0[:, np.arange(N) % kp0.shape[1]]  # the keypoints (window) of the fixture's crops
    meta = {"format_version": gdemos.FORMAT_VERSION, "task": "pick_place", "embodiment": "floating"}
    path = str(tmp_path / "pick_place_floating.npz")
    np.savez(path, init=inits, flow=flow, split=np.array([0, 1], np.int8), meta=np.array(json.dumps(meta)))
    data = gdata.build_dataset([path], image_size=FRAME_SIZE, progress=False, object_crop=True)
    assert data.size == 2 and data.tasks == ("pick_place",) and data.horizon == env.episode_length
    np.testing.assert_allclose(data.image, img.astype(np.float16))  # the arm env's frame of the same init
    np.testing.assert_array_equal(data.kp0, flow[:, 0, :, :2].astype(np.float32))
    assert data.embodiment.tolist() == [1, 1] and data.select("heldout").size == 1
    np.testing.assert_array_equal(data.init, np.asarray(inits, np.float32))  # the demos' initial states
    np.testing.assert_array_equal(data.select("heldout").init, np.asarray(inits, np.float32)[1:])
    assert os.path.exists(gdata.cache_path(path, FRAME_SIZE, True)) and gdata.cache_path(path, 32).endswith("32.npz")

    def no_render(*a, **k):
        raise AssertionError("the frames cache was not used")

    monkeypatch.setattr(gdata, "render_inits", no_render)
    again = gdata.build_dataset(path, image_size=FRAME_SIZE, progress=False, object_crop=True)
    np.testing.assert_array_equal(again.image, data.image)
    # a file built under env overrides is pictured in an env of those overrides (a new meta: the cache is stale)
    seen = {}

    def record(task, inits, image_size, progress=False, kp0=None, env_overrides=None):
        seen.update(env_overrides)
        return np.zeros((len(inits), image_size, image_size, data.image.shape[-1]), np.float16)

    monkeypatch.setattr(gdata, "render_inits", record)
    np.savez(path, init=inits, flow=flow, split=np.array([0, 1], np.int8),
             meta=np.array(json.dumps({**meta, "env_overrides": {"subgoal": "grasp"}})))
    gdata.build_dataset(path, image_size=FRAME_SIZE, progress=False, object_crop=True)
    assert seen == {"subgoal": "grasp"}
    env5, _ = gdata.reset_frames("folding", FRAME_SIZE, False, json.dumps({"grid": 5, "num_keypoints": 128}))
    assert env5.config.grid == 5  # traced only when called: no compile here


# ---- model and sampler ------------------------------------------------------------------------------------------


def test_config_validation_names_valid_values():
    with pytest.raises(ValueError, match=r"valid values are \[2, 3, 5, 6, 11"):
        gmodel.GeneratorConfig(frames=8)
    with pytest.raises(ValueError, match="sampler must be one of"):
        gmodel.GeneratorConfig(sampler="rk4")
    with pytest.raises(ValueError, match="patch_size must divide"):
        gmodel.GeneratorConfig(patch_size=7)
    assert gmodel.frame_times(gmodel.GeneratorConfig()).tolist() == list(range(0, 101, 5))


@pytest.fixture(scope="module")
def tiny_params():
    return gmodel.init_params(TINY, jax.random.PRNGKey(0))


def _inputs(b, n, seed=0):
    k = jax.random.split(jax.random.PRNGKey(seed), 3)
    image = jax.random.uniform(k[0], (b, S, S, 3))
    kp0 = jax.random.uniform(k[1], (b, n, 2)) * 480.0
    text = jnp.asarray(np.broadcast_to(gtext.tokenize("put the mug on the plate", buckets=TINY.text_buckets),
                                       (b, TINY.max_words, TINY.grams)))
    return image, kp0, text


def test_model_any_num_keypoints_and_equivariance(tiny_params):
    model = gmodel.FlowGenerator(TINY)
    apply = jax.jit(model.apply)
    for n in (32, 64, 128):
        image, kp0, text = _inputs(2, n)
        x = jax.random.normal(jax.random.PRNGKey(n), (2, n, F - 1, 2))
        t = jnp.array([0.3, 0.8])
        if n == 64:  # shapes only (no third compile)
            out = jax.eval_shape(model.apply, tiny_params, x, t, kp0, image, text)
            assert out.shape == x.shape
            continue
        v = apply(tiny_params, x, t, kp0, image, text)
        assert v.shape == x.shape and bool(jnp.all(jnp.isfinite(v)))
        if n == 32:  # one token per keypoint: permuting the keypoints permutes the output
            perm = jax.random.permutation(jax.random.PRNGKey(1), n)
            vp = apply(tiny_params, x[:, perm], t, kp0[:, perm], image, text)
            np.testing.assert_allclose(vp, v[:, perm], atol=1e-5)
    shapes = jax.eval_shape(lambda k: gmodel.init_params(TINY, k, num_points=128), jax.random.PRNGKey(0))
    assert jax.tree_util.tree_map(jnp.shape, shapes) == jax.tree_util.tree_map(jnp.shape, tiny_params)


def test_object_crop_has_its_own_encoder_and_tokens(tiny_params):
    cfg = dataclasses.replace(TINY, object_crop=True)
    params = gmodel.init_params(cfg, jax.random.PRNGKey(0))
    assert "crop_encoder" in params["params"] and "crop_encoder" not in tiny_params["params"]
    image, _, text = _inputs(2, N)
    crop = jax.random.uniform(jax.random.PRNGKey(5), image.shape)
    model = gmodel.FlowGenerator(cfg)
    enc = jax.jit(lambda p, im: model.apply(p, im, text, method=gmodel.FlowGenerator.encode))
    a = enc(params, jnp.concatenate([image, crop], -1))
    b = enc(params, jnp.concatenate([image, 1.0 - crop], -1))
    patches = (S // cfg.patch_size) ** 2
    assert a.tokens.shape == (2, 2 * patches + cfg.max_words, cfg.d_model)
    np.testing.assert_allclose(a.tokens[:, :patches], b.tokens[:, :patches], atol=1e-6)  # the frame's own
    assert float(jnp.max(jnp.abs(a.tokens[:, patches:2 * patches] - b.tokens[:, patches:2 * patches]))) > 1e-2
    assert float(jnp.max(jnp.abs(a.pooled - b.pooled))) > 1e-4
    # each keypoint's place in its crop: the window's centre at 0.5, the bounding box's corners 0.5 ± 0.5 / margin
    kp = np.array([[[100.0, 200.0], [160.0, 220.0], [130.0, 260.0]]])
    rel = np.asarray(jax.vmap(gframe.crop_coordinates)(jnp.asarray(kp)))
    half = 0.5 * gframe.CROP_MARGIN * 60.0
    np.testing.assert_allclose(rel, 0.5 + 0.5 * (kp - np.array([130.0, 230.0])) / half, rtol=1e-6)
    assert abs(rel[0, 0, 0] - (0.5 - 0.5 / gframe.CROP_MARGIN)) < 1e-6
    with pytest.raises(ValueError, match="image has 3 channels; this generator takes 6"):
        model.apply(params, image, text, method=gmodel.FlowGenerator.encode)
    with pytest.raises(ValueError, match="object_crop must be True or False"):
        gmodel.GeneratorConfig(object_crop=1)


def test_attention_pool_reads_the_condition_tokens(tiny_params):
    """``pool="attention"`` (the default) adds a learned query's read of the condition tokens to the pooled vector."""
    cfg, params = TINY, tiny_params
    assert cfg.pool == "attention"  # the default
    assert "pool_query" in params["params"]
    mean_params = gmodel.init_params(dataclasses.replace(TINY, pool="mean"), jax.random.PRNGKey(0))
    assert "pool_query" not in mean_params["params"] and "pool_attn" not in mean_params["params"]
    image, _, text = _inputs(2, N)
    model = gmodel.FlowGenerator(cfg)
    enc = jax.jit(lambda p: model.apply(p, image, text, method=gmodel.FlowGenerator.encode))
    cond = enc(params)
    assert cond.pooled.shape == (2, cfg.d_model) and bool(jnp.all(jnp.isfinite(cond.pooled)))
    # with the read's output projection zeroed the pooled vector is the mean pool's, through the same Dense
    p0 = jax.tree_util.tree_map(lambda x: x, params)
    p0["params"]["pool_attn"]["out"] = jax.tree_util.tree_map(jnp.zeros_like, p0["params"]["pool_attn"]["out"])
    mean_only = enc(p0).pooled
    pool = p0["params"]["pool"]
    tokens, mask = cond.tokens, cond.mask
    patches = (S // cfg.patch_size) ** 2
    words = mask[:, patches:, None].astype(jnp.float32)
    summary = jnp.mean(tokens[:, :patches], 1) + jnp.sum(tokens[:, patches:] * words, 1) / jnp.sum(words, 1)
    np.testing.assert_allclose(mean_only, summary @ pool["kernel"] + pool["bias"], rtol=1e-4, atol=1e-5)
    assert float(jnp.max(jnp.abs(cond.pooled - mean_only))) > 1e-3
    with pytest.raises(ValueError, match=r"pool must be one of \('mean', 'attention'\)"):
        gmodel.GeneratorConfig(pool="max")
    # a run saved before the option existed loads as the mean pool it was trained with
    saved = {"generator": {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("pool", "summary_weight")},
             "optim": {**dataclasses.asdict(gtrain.OptimConfig()), "point_counts": [32, 64, 128]}}
    old_cfg, _ = gtrain._configs_from_json(json.loads(json.dumps(saved)))
    assert old_cfg == dataclasses.replace(cfg, pool="mean", summary_weight=0.0)


def test_conv_stem_gives_the_patch_stems_tokens():
    """``stem="conv"``: log2(patch_size) stride-2 convolutions give as many image tokens as the patch stem, and a
    sample of the same shape; a patch size that is not a power of 2 and an unknown stem stop at once; a run saved
    before the option loads as the patch stem it was trained with."""
    cfg = dataclasses.replace(TINY, stem="conv")
    params = gmodel.init_params(cfg, jax.random.PRNGKey(0), num_points=N)
    enc = params["params"]["image_encoder"]
    assert [k for k in enc if k.startswith("conv")] == ["conv0", "conv1", "conv2"]
    assert "patch" not in enc and "stem" not in enc
    image, kp0, text = _inputs(2, N)
    model = gmodel.FlowGenerator(cfg)
    cond = jax.jit(lambda p: model.apply(p, image, text, method=gmodel.FlowGenerator.encode))(params)
    ref = gmodel.FlowGenerator(TINY).apply(gmodel.init_params(TINY, jax.random.PRNGKey(0), num_points=N), image,
                                           text, method=gmodel.FlowGenerator.encode)
    assert cond.tokens.shape == ref.tokens.shape and bool(jnp.all(jnp.isfinite(cond.tokens)))
    uv = gsampling.sample(params, cfg, image, kp0, text, jax.random.PRNGKey(1))
    assert uv.shape == (2, T + 1, N, 2) and bool(jnp.all(jnp.isfinite(uv)))
    with pytest.raises(ValueError, match="stem 'conv' needs patch_size a power of 2"):
        gmodel.GeneratorConfig(image_size=48, patch_size=6, stem="conv")
    with pytest.raises(ValueError, match=r"stem must be one of \('patch', 'conv'\)"):
        gmodel.GeneratorConfig(stem="vit")
    saved = {"generator": {k: v for k, v in dataclasses.asdict(TINY).items() if k != "stem"},
             "optim": {**dataclasses.asdict(gtrain.OptimConfig()), "point_counts": [32, 64, 128]}}
    assert gtrain._configs_from_json(json.loads(json.dumps(saved)))[0] == TINY


def _np_rigid_summary(x, kp0, weight, scale):
    """rigid_summary point by point in NumPy: weighted centroid, mean displacement, least-squares small angle."""
    b, n, f, _ = x.shape
    out, valid = np.zeros((b, f, 3)), np.zeros((b, f))
    for i in range(b):
        for j in range(f):
            w = weight[i, :, j].astype(np.float64)
            if w.sum() == 0:
                continue
            r = kp0[i] / scale
            c = (w[:, None] * r).sum(0) / w.sum()
            tau = (w[:, None] * x[i, :, j]).sum(0) / w.sum()
            num = den = 0.0
            for k in range(n):
                rr, d = r[k] - c, x[i, k, j] - tau
                num += w[k] * (rr[0] * d[1] - rr[1] * d[0])
                den += w[k] * (rr @ rr)
            if den <= 1e-12:
                continue
            out[i, j] = [tau[0], tau[1], num / den]
            valid[i, j] = 1
    return out, valid


def test_rigid_summary_matches_numpy_and_recovers_a_rigid_turn():
    rng = np.random.default_rng(3)
    b, n, f, scale = 3, 7, 4, 100.0
    kp0 = rng.uniform(50, 430, (b, n, 2)).astype(np.float32)
    x = rng.normal(size=(b, n, f, 2)).astype(np.float32)
    w = (rng.uniform(size=(b, n, f)) > 0.3).astype(np.float32)
    w[0, :, 1] = 0  # a frame with no point: summary 0, not valid
    w[1, :, 2] = 0
    w[1, 2, 2] = 1  # one point: no radius, not valid
    got, valid = jax.jit(gtrain.rigid_summary, static_argnums=3)(jnp.asarray(x), jnp.asarray(kp0), jnp.asarray(w),
                                                                 scale)
    ref, ref_valid = _np_rigid_summary(x, kp0, w, scale)
    np.testing.assert_array_equal(np.asarray(valid), ref_valid)
    assert ref_valid[0, 1] == ref_valid[1, 2] == 0 and ref_valid.sum() > 6
    np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-4, atol=1e-5)
    # a rigid in-plane turn by a about the points' centroid plus a shift s: τ = s and θ = sin a exactly
    a, shift = np.array([0.3, -0.6, 1.2, 0.0]), np.array([0.5, -1.0])
    r = kp0[0] / scale
    c = r.mean(0)
    rot = np.stack([np.stack([np.cos(a), -np.sin(a)], -1), np.stack([np.sin(a), np.cos(a)], -1)], -2)  # [f, 2, 2]
    turned = np.einsum("fij,nj->nfi", rot, r - c) + c + shift
    got, valid = gtrain.rigid_summary(jnp.asarray(turned - r[:, None])[None], jnp.asarray(kp0[:1]),
                                      jnp.ones((1, n, f)), scale)
    np.testing.assert_allclose(np.asarray(got[0, :, :2]), np.broadcast_to(shift, (f, 2)), atol=1e-5)
    np.testing.assert_allclose(np.asarray(got[0, :, 2]), np.sin(a), atol=1e-5)


def test_summary_head_is_training_only(tiny_params):
    """The motion summary head (``summary_weight`` > 0; off by default) adds a training loss and nothing else."""
    cfg, params = TINY, tiny_params
    assert gmodel.GeneratorConfig().summary_weight == 0.0 and cfg.summary_weight == 1.0  # the default has none
    bare_cfg = dataclasses.replace(TINY, summary_weight=0.0)
    bare = gmodel.init_params(bare_cfg, jax.random.PRNGKey(0))
    assert "summary_out" in params["params"] and "summary_out" not in bare["params"]
    for name, value in bare["params"].items():  # the head adds parameters and changes none of the others
        for a, b in zip(jax.tree_util.tree_leaves(value), jax.tree_util.tree_leaves(params["params"][name]),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    image, kp0, text = _inputs(2, N)
    x = jax.random.normal(jax.random.PRNGKey(2), (2, N, F - 1, 2))
    t = jnp.array([0.2, 0.7])
    model = gmodel.FlowGenerator(cfg)
    v, summary = model.apply(params, x, t, kp0, image, text, with_summary=True)
    assert summary.shape == (2, F - 1, 3) and v.shape == x.shape
    np.testing.assert_allclose(model.apply(params, x, t, kp0, image, text), v, atol=1e-6)
    # the velocity (so every sample) is the head-less model's with the same other parameters
    np.testing.assert_allclose(gmodel.FlowGenerator(bare_cfg).apply(bare, x, t, kp0, image, text), v, atol=1e-6)
    with pytest.raises(ValueError, match="summary_weight > 0"):
        gmodel.FlowGenerator(bare_cfg).apply(bare, x, t, kp0, image, text, with_summary=True)
    with pytest.raises(ValueError, match="summary_weight must be >= 0"):
        gmodel.GeneratorConfig(summary_weight=-1.0)
    # the loss adds the summary head's error times the weight
    data = _synthetic_data()
    opt = gtrain.OptimConfig(steps=10, batch=4, warmup=0)
    dd = gtrain.device_data(cfg, data)
    key = jax.random.PRNGKey(4)
    loss = jax.jit(gtrain.loss_fn, static_argnums=(1, 2))
    with_head = float(loss(params, cfg, opt, dd, key))
    without = float(loss(bare, bare_cfg, opt, dd, key))
    assert with_head > without > 0
    heavier = float(loss(params, dataclasses.replace(cfg, summary_weight=2.0), opt, dd, key))
    np.testing.assert_allclose(heavier - without, 2 * (with_head - without), rtol=1e-4)


def test_encode_decode_round_trip():
    cfg = TINY
    rng = np.random.default_rng(1)
    flow = rng.uniform(0, 480, (3, T + 1, N, 3)).astype(np.float32)
    flow[..., 2] = rng.uniform(size=(3, T + 1, N)) > 0.3
    x1, w = gsampling.encode_targets(cfg, flow)
    assert x1.shape == (3, N, F - 1, 2) and w.shape == (3, N, F - 1) and bool(jnp.all(w == 1))
    idx = gmodel.frame_times(cfg)  # 0, 2, 4, 6, 8
    uv = np.asarray(gsampling.decode_uv(cfg, x1, flow[:, 0, :, :2]))
    np.testing.assert_allclose(uv[:, idx], flow[:, idx, :, :2], atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], 0.5 * (flow[:, 0, :, :2] + flow[:, 2, :, :2]), atol=1e-3)
    vis_cfg = dataclasses.replace(TINY, loss_mask="visible")
    _, wv = gsampling.encode_targets(vis_cfg, flow)
    np.testing.assert_array_equal(np.asarray(wv), np.swapaxes(flow[..., 2][:, idx[1:]], 1, 2))


def test_sample_deterministic_and_vmappable(tiny_params):
    image, kp0, text = _inputs(D, N)
    fn = gsampling.jitted_sampler(TINY)
    key = jax.random.PRNGKey(7)
    uv = fn(tiny_params, image, kp0, text, key)
    assert uv.shape == (D, T + 1, N, 2)
    np.testing.assert_array_equal(np.asarray(uv[:, 0]), np.asarray(kp0))  # frame 0 = kp0 exactly
    np.testing.assert_array_equal(np.asarray(fn(tiny_params, image, kp0, text, key)), np.asarray(uv))
    other = fn(tiny_params, image, kp0, text, jax.random.PRNGKey(8))
    assert float(jnp.max(jnp.abs(other[:, 1:] - uv[:, 1:]))) > 1e-3
    # vmapped over a leading axis of 2 (e.g. two groups of envs), each with its own key
    keys = jnp.stack([key, jax.random.PRNGKey(8)])
    vm = jax.jit(jax.vmap(lambda k, im: gsampling.sample(tiny_params, TINY, im, kp0, text, k)))(
        keys, jnp.stack([image, image]))
    np.testing.assert_allclose(vm[0], uv, atol=1e-3)
    np.testing.assert_allclose(vm[1], other, atol=1e-3)


def test_sample_batches_pads_and_folds_the_key(tiny_params):
    image, kp0, text = (np.asarray(a)[:5] for a in _inputs(D, N))
    fn = gsampling.jitted_sampler(TINY)
    got = list(gsampling.sample_batches(tiny_params, TINY, image, kp0, text, batch=3, seed=4))
    assert [(r.tolist(), n) for r, n, _ in got] == [([0, 1, 2], 3), ([3, 4, 4], 2)]
    for j, (rows, _, uv) in enumerate(got):
        want = fn(tiny_params, image[rows], kp0[rows], text[rows], jax.random.fold_in(jax.random.PRNGKey(4), j))
        np.testing.assert_array_equal(np.asarray(uv), np.asarray(want))
    with pytest.raises(ValueError, match="at least one"):
        next(gsampling.sample_batches(tiny_params, TINY, image[:0], kp0[:0], text[:0], batch=3))


def test_sample_average_and_temperature(tiny_params):
    image, kp0, text = _inputs(D, N)
    key = jax.random.PRNGKey(7)
    one = gsampling.jitted_sampler(TINY)
    # K = 2 draws its 2·D noise rows as one batch: the same rows as a K = 1 call on the inputs repeated twice
    two = gsampling.jitted_sampler(dataclasses.replace(TINY, sample_average=2))(tiny_params, image, kp0, text, key)
    rep = one(tiny_params, jnp.concatenate([image] * 2), jnp.concatenate([kp0] * 2), jnp.concatenate([text] * 2),
              key)
    np.testing.assert_allclose(np.asarray(two), 0.5 * np.asarray(rep[:D] + rep[D:]), atol=1e-3)
    assert float(jnp.max(jnp.abs(rep[:D] - rep[D:]))) > 1e-3  # the two samples differ: the mean is not trivial
    # temperature 0: no noise, so the key does not matter
    cold = gsampling.jitted_sampler(dataclasses.replace(TINY, sample_temperature=0.0))
    np.testing.assert_array_equal(np.asarray(cold(tiny_params, image, kp0, text, key)),
                                  np.asarray(cold(tiny_params, image, kp0, text, jax.random.PRNGKey(8))))
    for bad in ({"sample_average": 0}, {"sample_temperature": -1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            dataclasses.replace(TINY, **bad)


# ---- training and evaluation ------------------------------------------------------------------------------------


def _synthetic_data() -> gdata.GeneratorData:
    """8 scenes: each moves its keypoints by its own translation and rotation about their centroid."""
    rng = np.random.default_rng(0)
    kp0 = rng.uniform(100, 380, (D, N, 2)).astype(np.float32)
    shift = rng.uniform(-120, 120, (D, 1, 2))
    angle = rng.uniform(-0.5, 0.5, D)
    centre = kp0.mean(axis=1, keepdims=True)
    flow = np.ones((D, T + 1, N, 3), np.float32)
    for i in range(T + 1):
        a = angle * i / T
        rot = np.stack([np.stack([np.cos(a), -np.sin(a)], -1), np.stack([np.sin(a), np.cos(a)], -1)], -2)
        flow[:, i, :, :2] = centre + np.einsum("dij,dnj->dni", rot, kp0 - centre) + shift * i / T
    image = rng.uniform(0, 1, (D, S, S, 3)).astype(np.float16)
    return gdata.GeneratorData(image=image, kp0=kp0, flow=flow.astype(np.float16), task=np.zeros(D, np.int32),
                               split=np.zeros(D, np.int8), embodiment=np.zeros(D, np.int8), tasks=("pick_place",))


def test_example_text_cycles_each_tasks_phrasings():
    data = dataclasses.replace(_synthetic_data(), task=np.array([0, 1, 1, 0, 1, 1, 0, 1], np.int32),
                               tasks=("pick_place", "pouring"))
    for paraphrase in (False, True):
        table = gtext.phrasings(paraphrase)
        text, phrasing = data.example_text(paraphrase=paraphrase)
        assert text.shape == (D, gtext.DEFAULT_MAX_WORDS, gtext.DEFAULT_GRAMS)
        for i in range(D):  # example i takes its task's phrasing i mod count, tokenised as the prior does
            phrases = table[data.tasks[data.task[i]]]
            assert phrasing[i] == i % len(phrases)
            np.testing.assert_array_equal(text[i], gtext.tokenize(phrases[phrasing[i]]))


def test_task_balanced_draw_matches_its_probabilities(tiny_params):
    # 7 training rows: 5 of pick_place, none of pouring, 2 of opening; row 7 (pick_place) is held out
    data = dataclasses.replace(_synthetic_data(), task=np.array([0, 2, 0, 0, 2, 0, 0, 0], np.int32),
                               split=np.array([0, 0, 0, 0, 0, 0, 0, 1], np.int8),
                               tasks=("pick_place", "pouring", "opening"))
    dd = gtrain.device_data(TINY, data)
    assert dd.task_size.tolist() == [5, 0, 2] and dd.task_start.tolist() == [0, 5, 5]
    draw = jax.jit(gtrain.draw_examples, static_argnums=(2, 3))
    key, b = jax.random.PRNGKey(3), 40000
    # 0: the uniform draw over rows, exactly as before the option existed
    assert np.array_equal(np.asarray(draw(key, dd, 16, 0.0)), np.asarray(jax.random.randint(key, (16,), 0, 7)))
    task = np.asarray(dd.task)
    for balance in (0.0, 0.5, 1.0):
        rows = np.asarray(draw(key, dd, b, balance))
        assert rows.min() >= 0 and rows.max() < 7
        n = np.array([5.0, 0.0, 2.0])  # NumPy reference: task ∝ n^(1 − balance), never a task without rows
        p_task = np.where(n > 0, n, 1.0) ** (1.0 - balance) * (n > 0)
        p_task /= p_task.sum()
        # a row's probability: its task's, shared equally by the task's rows
        expect = p_task[task] / np.array([5.0, 1.0, 2.0])[task]
        np.testing.assert_allclose(np.bincount(rows, minlength=7) / b, expect, atol=0.01)
    # a loss step runs on the balanced draw
    opt = gtrain.OptimConfig(steps=10, batch=4, warmup=0, task_balance=1.0)
    assert np.isfinite(float(jax.jit(gtrain.loss_fn, static_argnums=(1, 2))(tiny_params, TINY, opt, dd, key)))
    with pytest.raises(ValueError, match=r"task_balance must be in \[0, 1\]"):
        gtrain.OptimConfig(task_balance=1.5)


def test_overfit_resume_and_evaluate(tmp_path, tiny_params):
    data = _synthetic_data()
    run = str(tmp_path / "run")
    kw = dict(steps=300, batch=8, lr=3e-3, progress=False, log_every=50, ckpt_every=150, warmup=20, ema_decay=0.0)
    summary = gtrain.train_generator(TINY, data, run, **kw)
    opt = gtrain.OptimConfig(steps=300, batch=8, lr=3e-3, warmup=20, ema_decay=0.0)
    dd = gtrain.device_data(TINY, data)
    loss_fn = jax.jit(lambda p, k: gtrain.loss_fn(p, TINY, opt, dd, k))
    fixed = [jax.random.PRNGKey(100 + i) for i in range(4)]
    params0 = gtrain.init_state(TINY, opt, jax.random.PRNGKey(0)).params  # the run's initial parameters (seed 0)
    before = np.mean([float(loss_fn(params0, k)) for k in fixed])
    final = summary["state"].params
    after = np.mean([float(loss_fn(final, k)) for k in fixed])
    assert after * 5 <= before, (before, after)
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [50, 100, 150, 200, 250, 300]
    assert os.path.exists(os.path.join(run, "loss_curve.png"))

    # a run killed after step 150: its last checkpoint and later rows are lost; resume continues exactly
    shutil.rmtree(os.path.join(run, "checkpoints", "300"))
    with open(os.path.join(run, "metrics.csv"), "a") as f:
        f.write("175,9,9,9,9,9\n")
    resumed = gtrain.train_generator(TINY, data, run, resume=True, **kw)
    assert resumed["resumed_from"] == 150
    assert isinstance(resumed["steps_per_s"], float) and isinstance(resumed["loss_first"], float)  # not CSV text
    for a, b in zip(jax.tree_util.tree_leaves(final), jax.tree_util.tree_leaves(resumed["state"].params),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with open(os.path.join(run, "metrics.csv")) as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == [50, 100, 150, 200, 250, 300]
    # a wall-clock limit stops after the first chunk, checkpointed; resuming ends where an unbroken run does
    walled = str(tmp_path / "walled")
    cut = gtrain.train_generator(TINY, data, walled, max_wall_s=1e-6, **kw)
    assert (cut["steps_done"], cut["out_of_time"]) == (50, True)
    done = gtrain.train_generator(TINY, data, walled, resume=True, **kw)
    assert (done["resumed_from"], done["steps_done"], done["out_of_time"]) == (50, 300, False)
    for a, b in zip(jax.tree_util.tree_leaves(final), jax.tree_util.tree_leaves(done["state"].params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="max_wall_s must be >= 0"):
        gtrain.train_generator(TINY, data, str(tmp_path / "bad"), max_wall_s=-1.0, **kw)

    params, cfg = gtrain.load_generator(run, ema=False)
    assert cfg == TINY
    np.testing.assert_array_equal(np.asarray(jax.tree_util.tree_leaves(params)[0]),
                                  np.asarray(jax.tree_util.tree_leaves(final)[0]))
    with pytest.raises(ValueError, match=r"other settings \(lr: saved 0.003, given 0.001\)"):
        gtrain.train_generator(TINY, data, run, resume=True, **{**kw, "lr": 1e-3})

    png = str(tmp_path / "flows.png")
    examples = str(tmp_path / "examples.csv")
    init = np.arange(2 * D, dtype=np.float32).reshape(D, 2) / 8
    init[::2, 1] = np.nan  # a shorter init vector (another task's), padded
    trained = gtrain.evaluate_generator(final, TINY, dataclasses.replace(data, init=init), split="train",
                                        png_path=png, examples_csv=examples)
    with open(examples) as f:  # one row per example, whose errors average to the reported means
        rows = list(csv.DictReader(f))
    assert [int(r["row"]) for r in rows] == list(range(D)) and {r["task"] for r in rows} == {"pick_place"}
    assert [r["init_0"] for r in rows] == [f"{v:.5g}" for v in init[:, 0]]  # each scene's initial state
    assert [r["init_1"] for r in rows] == ["" if np.isnan(v) else f"{v:.5g}" for v in init[:, 1]]
    phrasings = gtext.INSTRUCTIONS["pick_place"]  # example i is conditioned on phrasing i mod R
    assert [r["instruction"] for r in rows] == [phrasings[i % len(phrasings)] for i in range(D)]
    np.testing.assert_allclose(np.mean([float(r["delta_tr_px_same_mask"]) for r in rows]),
                               trained["delta_tr_px_same_mask"], rtol=1e-3)
    np.testing.assert_allclose(np.mean([float(r["ade_px"]) for r in rows if r["ade_px"]]), trained["ade_px"],
                               rtol=1e-3)
    true = np.asarray(data.select("train").flow, np.float32)
    vis = true[:, -1, :, 2] > 0.5
    travel = np.linalg.norm(true[:, -1, :, :2] - true[:, 0, :, :2], axis=-1)
    np.testing.assert_allclose([float(r["max_travel_px"]) for r in rows],
                               [t[v].max() if v.any() else np.nan for t, v in zip(travel, vis, strict=True)],
                               atol=0.06)
    # one instruction for every example: its rows name it, and the task's first phrasing gives the same errors
    # on the examples that were conditioned on it (rows 0, R, 2R, ...)
    first = gtext.INSTRUCTIONS["pick_place"][0]
    one = gtrain.evaluate_generator(final, TINY, data, split="train", instruction=first,
                                    examples_csv=str(tmp_path / "one.csv"))
    with open(tmp_path / "one.csv") as f:
        one_rows = list(csv.DictReader(f))
    assert {r["instruction"] for r in one_rows} == {first} and one["instruction"] == first
    for i in range(0, D, len(phrasings)):
        assert one_rows[i]["ade_px"] == rows[i]["ade_px"]
    with pytest.raises(ValueError, match="instruction or paraphrase, not both"):
        gtrain.evaluate_generator(final, TINY, data, split="train", paraphrase=True, instruction=first)
    untrained = gtrain.evaluate_generator(tiny_params, TINY, data, split="train", paraphrase=True,
                                          png_path=str(tmp_path / "worst.png"), scenes="worst")
    assert os.path.exists(tmp_path / "worst.png")
    with pytest.raises(ValueError, match="scenes must be 'first' or 'worst'"):
        gtrain.evaluate_generator(final, TINY, data, split="train", scenes="best")
    assert os.path.exists(png) and trained["examples"] == D and untrained["paraphrase"] == 1
    assert trained["ade_px"] < 0.3 * untrained["ade_px"], (trained["ade_px"], untrained["ade_px"])
    assert trained["pick_place/ade_px"] == trained["ade_px"]
    # the no-motion reference depends on the data alone, and the overfit model beats it
    assert trained["static/ade_px"] == untrained["static/ade_px"] > 0
    assert trained["ade_px"] < trained["static/ade_px"], (trained["ade_px"], trained["static/ade_px"])
    # a perfect generator: no keypoint error, no error with the true mask, eq. 4 at most 1
    assert trained["oracle/ade_px"] == trained["oracle/delta_tr_px_same_mask"] == 0.0
    assert trained["oracle/r_delta_same_mask"] == 1.0
    assert trained["oracle/r_delta"] == untrained["oracle/r_delta"] <= 1.0
    assert trained["flow_scale"] == FlowTaskConfig().flow_scale  # eq. 4's C: the envs' default


def _np_delta(points, vis):
    """eqs. 1–2 with the per-frame mask w = vis^t · vis^0, frame by frame in NumPy."""
    t_len = points.shape[0]
    tr, rot = np.zeros((t_len, 2)), np.zeros(t_len)
    for t in range(t_len):
        w = vis[t] * vis[0]
        if w.sum() == 0:
            continue
        c_t = (w[:, None] * points[t]).sum(0) / w.sum()
        c_0 = (w[:, None] * points[0]).sum(0) / w.sum()
        a, b = points[t] - c_t, points[0] - c_0
        tr[t] = c_t - c_0
        rot[t] = (w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])).sum() / w.sum()
    return tr, rot


def test_flow_metrics_match_numpy():
    rng = np.random.default_rng(3)
    b, t1, n = 3, 4, 5
    true = rng.uniform(0, 480, (b, t1, n, 3))
    true[..., 2] = 1.0
    true[0, 2, 1, 2] = 0.0  # occluded entries
    true[0, -1, 3, 2] = 0.0
    true[2, ..., 2] = 0.0  # an example with nothing visible (motion-filtered)
    gen = true[..., :2] + rng.normal(0, 5, (b, t1, n, 2))
    m = jax.device_get(gtrain.flow_metrics(jnp.asarray(gen), jnp.asarray(true)))
    for i in range(b):
        vis = true[i, ..., 2]
        err = np.linalg.norm(gen[i] - true[i, ..., :2], axis=-1)
        ade = (err[1:] * vis[1:]).sum() / max(vis[1:].sum(), 1)
        fde = (err[-1] * vis[-1]).sum() / max(vis[-1].sum(), 1)
        np.testing.assert_allclose([m["ade_px"][i], m["fde_px"][i]], [ade, fde], rtol=1e-5)
        np.testing.assert_allclose(m["ade_all_px"][i], err[1:].mean(), rtol=1e-5)
        tr_t, rot_t = _np_delta(true[i, ..., :2], vis)
        tr_g, rot_g = _np_delta(gen[i], np.ones_like(vis))
        np.testing.assert_allclose(m["delta_tr_px"][i], np.linalg.norm(tr_g - tr_t, axis=-1)[1:].mean(), rtol=1e-4)
        np.testing.assert_allclose(m["delta_rot_px2"][i], np.abs(rot_g - rot_t)[1:].mean(), rtol=1e-4)
        turned = np.abs(rot_t[1:]) >= gtrain.ROT_SIGN_MIN_PX2
        agree = (np.sign(rot_g[1:]) == np.sign(rot_t[1:]))[turned].mean() if turned.any() else 0.0
        np.testing.assert_allclose([m["rot_sign_count"][i], m["rot_sign_agree"][i]], [turned.sum(), agree])
        tr_s, rot_s = _np_delta(gen[i], vis)
        np.testing.assert_allclose(m["delta_tr_px_same_mask"][i], np.linalg.norm(tr_s - tr_t, axis=-1)[1:].mean(),
                                   rtol=1e-4, atol=1e-6)
    # eq. 4 on an object of ~12 px radius, 1 px of error, C = 30 px²
    small = true.copy()
    small[..., :2] = 240 + 0.05 * (true[..., :2] - 240)
    gen_s = small[..., :2] + rng.normal(0, 1, gen.shape)
    m30 = jax.device_get(gtrain.flow_metrics(jnp.asarray(gen_s), jnp.asarray(small), 30.0))
    for i in range(b):
        tr_t, rot_t = _np_delta(small[i, ..., :2], small[i, ..., 2])
        tr_g, rot_g = _np_delta(gen_s[i], np.ones((t1, n)))
        sq_tr = ((tr_t - tr_g) ** 2).sum(-1)[1:]
        r = 1 - np.clip((sq_tr + (rot_t - rot_g)[1:] ** 2) / 30.0, 0, 1)
        tr_m, rot_m = _np_delta(gen_s[i], small[i, ..., 2])  # the generated flow on the true mask
        r_m = 1 - np.clip((((tr_t - tr_m) ** 2).sum(-1) + (rot_t - rot_m) ** 2)[1:] / 30.0, 0, 1)
        np.testing.assert_allclose([m30["r_delta"][i], m30["r_delta_no_rot"][i], m30["r_delta_same_mask"][i]],
                                   [r.mean(), (1 - np.clip(sq_tr / 30.0, 0, 1)).mean(), r_m.mean()],
                                   rtol=1e-4, atol=1e-6)
    assert np.all(m30["r_delta"] <= m30["r_delta_no_rot"]), (m30["r_delta"], m30["r_delta_no_rot"])
    assert np.all(0.0 < m30["r_delta"][:2]) and np.all(m30["r_delta_no_rot"] < 1.0), m30  # the clip is not saturated
    agg = gtrain.aggregate({k: np.asarray(v) for k, v in m.items()}, np.array([0, 0, 1]), ("a", "b"))
    np.testing.assert_allclose(agg["ade_px"], m["ade_px"][:2].mean(), rtol=1e-6)  # example 2 has none visible
    np.testing.assert_allclose(agg["ade_all_px"], m["ade_all_px"].mean(), rtol=1e-6)
    assert np.isnan(agg["b/ade_px"]) and agg["examples"] == 3
    assert m["rot_sign_count"][0] > 0 and m["rot_sign_count"][2] == 0  # 5 px of noise on uniform points turns them
    np.testing.assert_allclose(agg["rot_sign_agree"], m["rot_sign_agree"][:2].mean(), rtol=1e-6)
    # the mirrored flow turns every frame the other way; no motion has no sign
    mirror = true.copy()
    mirror[..., 0] = 480.0 - true[..., 0]
    m_mirror = jax.device_get(gtrain.flow_metrics(jnp.asarray(mirror[..., :2]), jnp.asarray(true)))
    still = jax.device_get(gtrain.flow_metrics(jnp.asarray(np.broadcast_to(true[:, :1, :, :2], gen.shape)),
                                               jnp.asarray(true)))
    assert m_mirror["rot_sign_agree"][0] < 0.5 and still["rot_sign_agree"][0] == 0.0, (m_mirror, still)


def test_scene_rows_show_every_task():
    """The evaluation figure shows one scene of every task, even when there are more tasks than its four panels."""
    task = np.array([0, 0, 1, 2, 2, 3, 4, 4])
    assert gtrain._scene_rows(task, 4) == [0, 2, 3, 5, 6]
    assert gtrain._scene_rows(task[:3], 4) == [0, 2, 1]


def test_worst_rows_show_each_tasks_worst_scene():
    """The worst-scenes figure shows each task's highest ADE first (a NaN ADE, no visible point, last), then the
    next highest over all tasks."""
    task = np.array([0, 0, 0, 1, 1, 2])
    ade = np.array([3.0, 9.0, 7.0, 1.0, 2.0, np.nan])
    assert gtrain._worst_rows(task, ade, 4) == [1, 4, 5, 2]
    assert gtrain._worst_rows(task, ade, 6) == [1, 4, 5, 2, 0, 3]
    assert gtrain._worst_rows(task[:3], ade[:3], 2) == [1, 2]
