"""The flow generator's dataset: demonstration flows with their first frames, from `gfrl build-demos` files.

:func:`build_dataset` reads any number of demo datasets (:mod:`gfrl_jax.demos`: ``init [D, P]``,
``flow [D, T+1, N, 3]``, ``split [D]``, ``meta``), of any tasks and both embodiments, and pairs every demo with
its first frame: the task's env is reset on device to the demo's initial state (``env.reset_to``, batched and
jitted) and :func:`~gfrl_jax.generator.frame.render_frame` ray-casts the conditioning image of that state.

Choices (ours):

* The frame is rendered in the task's *arm* env whatever embodiment demonstrated: the generator is queried
  from the RL env, which is always the arm; objects are placed by the same ``init`` in both bodies
  (``place``), so a floating-gripper demo's flow belongs to the same initial scene; only the robot pixels of
  its own first frame would differ.
* Split: the demo file's own ``split`` (0 = train, 1 = held out; every demo has its own random initial state,
  so this is a split by initial state).
* The env is built with the demo file's recorded env overrides (``meta["env_overrides"]``: a Folding dataset of
  ``grid=5`` is pictured with its 5 × 5 cloth, as the language-conditioned env of the same overrides sees it).
* Initial keypoints: frame 0 of the flow (the keypoints the expert's env tracked at reset).
* Text: not stored per example; a training step draws a phrasing of the example's task from
  :data:`~gfrl_jax.generator.text.INSTRUCTIONS` (:meth:`GeneratorData.text_table`).

* Object crop (``object_crop``, :func:`~gfrl_jax.generator.frame.crop_window`): its window is taken around the
  demo's initial keypoints (all N of the file), as the env takes it around its own ``kp_uv0`` at reset.

Cache: the frames of ``<demos>.npz`` are written to ``<demos>.frames<S>.npz`` (``<demos>.frames<S>crop.npz``
with the object crop; ``image [D, S, S, C]`` float16 and the fingerprint of the demo file: size, mtime and
meta), and reused while the fingerprint matches.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax import demos as gdemos
from gfrl_jax.generator import frame as gframe
from gfrl_jax.generator import text as gtext

EMBODIMENTS = ("arm", "floating")
RENDER_BATCH = 64
_RESET_KEY = 0


@dataclasses.dataclass(frozen=True)
class GeneratorData:
    """Host-side (NumPy) generator dataset of D examples.

    Attributes:
      image: ``[D, S, S, C]`` float16 first frames (:mod:`~gfrl_jax.generator.frame` channels; C = 3, or 6 with
        the object crop after the frame).
      kp0: ``[D, N, 2]`` float32 initial keypoints (px, 480 × 480), = ``flow[:, 0, :, :2]``.
      flow: ``[D, T + 1, N, 3]`` float16 target flows (u, v, visible) in px.
      task: ``[D]`` int32 index into ``tasks``.
      split: ``[D]`` int8, 0 = train, 1 = held out.
      embodiment: ``[D]`` int8 index into :data:`EMBODIMENTS` (the demonstrating body).
      tasks: task names (``envs.ALL_TASKS`` spelling).
      sources: the demo files, in order.
      source_env: per source, ``{"task", "embodiment", "env_overrides"}`` of its demo file's meta (the env it
        was built in; recorded in the generator run's ``config.json`` so that a language-conditioned run can
        tell a scene the generator never saw, ``experiments/language_conditioned.py``).
      init: ``[D, P]`` float32 initial-state vectors of the demos (the env's ``init``, e.g. Folding's centre x,
        centre y, yaw offset, layout), NaN-padded to the longest of the files' P; None when not loaded. Only
        read by the per-example table (:func:`~gfrl_jax.generator.train.write_examples`), to relate errors to
        the scene.
    """

    image: np.ndarray
    kp0: np.ndarray
    flow: np.ndarray
    task: np.ndarray
    split: np.ndarray
    embodiment: np.ndarray
    tasks: tuple[str, ...]
    sources: tuple[str, ...] = ()
    source_env: tuple[dict, ...] = ()
    init: np.ndarray | None = None

    def __post_init__(self) -> None:
        d = len(self.flow)
        for name in ("image", "kp0", "task", "split", "embodiment") + (("init",) if self.init is not None else ()):
            if len(getattr(self, name)) != d:
                raise ValueError(f"GeneratorData.{name} has {len(getattr(self, name))} rows, flow has {d}")
        if self.flow.ndim != 4 or self.flow.shape[-1] != 3:
            raise ValueError(f"flow must be [D, T+1, N, 3], got {self.flow.shape}")
        if d and int(np.max(self.task)) >= len(self.tasks):
            raise ValueError(f"task index {int(np.max(self.task))} out of range for tasks {self.tasks}")

    @property
    def size(self) -> int:
        return len(self.flow)

    @property
    def horizon(self) -> int:
        """T: agent steps of a flow (``flow`` has T + 1 frames)."""
        return int(self.flow.shape[1]) - 1

    @property
    def num_points(self) -> int:
        return int(self.flow.shape[2])

    def subset(self, rows: np.ndarray) -> GeneratorData:
        """The examples ``rows`` (a bool mask or an index array)."""
        return dataclasses.replace(self, image=self.image[rows], kp0=self.kp0[rows], flow=self.flow[rows],
                                   task=self.task[rows], split=self.split[rows], embodiment=self.embodiment[rows],
                                   init=None if self.init is None else self.init[rows])

    def select(self, split: str) -> GeneratorData:
        """``"train"``, ``"heldout"`` or ``"all"`` examples."""
        if split not in ("train", "heldout", "all"):
            raise ValueError(f"split must be train, heldout or all; got {split!r}")
        return self if split == "all" else self.subset(self.split == (1 if split == "heldout" else 0))

    def text_table(self, max_words: int = gtext.DEFAULT_MAX_WORDS, grams: int = gtext.DEFAULT_GRAMS,
                   buckets: int = gtext.DEFAULT_BUCKETS, paraphrase: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(ids [K, R, W, G], count [K])`` phrasings of ``tasks``: the training instructions, or with
        ``paraphrase`` the held-out ones (:func:`~gfrl_jax.generator.text.phrasing_table`)."""
        table = gtext.phrasings(paraphrase)
        return gtext.phrasing_table(self.tasks, table, max_words, grams, buckets)

    def example_text(self, max_words: int = gtext.DEFAULT_MAX_WORDS, grams: int = gtext.DEFAULT_GRAMS,
                     buckets: int = gtext.DEFAULT_BUCKETS, paraphrase: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(ids [B, W, G], phrasing [B])``: the token ids each example is evaluated with, example ``i`` taking its
        task's phrasing ``i mod count`` (every phrasing in turn, the same on every call), and that index."""
        ids, count = self.text_table(max_words, grams, buckets, paraphrase=paraphrase)
        phrasing = np.arange(self.size) % count[self.task]
        return ids[self.task, phrasing], phrasing


@functools.lru_cache(maxsize=32)
def reset_frames(task: str, image_size: int, object_crop: bool = False, env_overrides: str = "{}"):
    """``(env, fn)``: the task's arm env and a jitted ``fn(keys [B], inits [B, P], kp0 [B, N, 2]) ->
    (image [B, S, S, C], pose)`` that resets each env to ``init`` (``env.reset_to`` with a zero prior) and
    renders its first frame (with ``object_crop`` also the crop around ``kp0``, px; otherwise ``kp0`` is
    unused); ``pose`` = dict of ``qpos [B, nq]``, ``mocap_pos [B, nmocap, 3]``, ``mocap_quat [B, nmocap, 4]``
    (enough to rebuild the state on the host). ``env_overrides``: a JSON object of ``envs.make`` settings, the
    demo file's recorded ones (a Folding dataset built with ``grid=5`` is pictured with its 5 × 5 cloth). Cached
    per (task, size, crop, overrides): one compile each."""
    import envs  # the env registry lives beside this package
    from envs.prior import zero_prior

    over = {k: v for k, v in json.loads(env_overrides).items() if k != "num_keypoints"}
    env = envs.make(task, **over, num_keypoints=32)  # N only shapes the unused keypoints of the reset
    prior = zero_prior(env.episode_length + 1)

    def one(key, init, kp0):
        d = env.reset_to(key, init, prior).pipeline_state
        img = gframe.env_frame(env, d, image_size, kp0 if object_crop else None)
        return img, {"qpos": d.qpos, "mocap_pos": d.mocap_pos, "mocap_quat": d.mocap_quat}

    return env, jax.jit(jax.vmap(one))


def render_inits(task: str, inits: np.ndarray, image_size: int = 64, batch: int = RENDER_BATCH,
                 progress: bool = False, kp0: np.ndarray | None = None,
                 env_overrides: dict | None = None) -> np.ndarray:
    """``float16 [D, S, S, C]`` first frames of task ``task`` from the initial-state vectors ``inits [D, P]``,
    in chunks of ``batch`` (the last padded, so one compiled program serves every chunk). ``kp0 [D, N, 2]``
    (px): the initial keypoints; given, each frame is followed by its object crop around them (C = 6).
    ``env_overrides``: ``envs.make`` settings of the scene (:func:`reset_frames`)."""
    crop = kp0 is not None
    _, fn = reset_frames(task, image_size, crop, json.dumps(env_overrides or {}, sort_keys=True))
    inits = np.asarray(inits, np.float32)
    d = len(inits)
    kp0 = np.zeros((d, 1, 2), np.float32) if kp0 is None else np.asarray(kp0, np.float32)
    if len(kp0) != d:
        raise ValueError(f"kp0 has {len(kp0)} rows, inits has {d}")
    batch = max(1, min(batch, d))
    out = np.zeros((d, image_size, image_size, gframe.NUM_CHANNELS * (2 if crop else 1)), np.float16)
    starts = range(0, d, batch)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc=f"frames {task}", unit="batch")
    for s in starts:
        chunk, kp = inits[s:s + batch], kp0[s:s + batch]
        pad = np.concatenate([chunk, np.repeat(chunk[-1:], batch - len(chunk), axis=0)])
        kp = np.concatenate([kp, np.repeat(kp[-1:], batch - len(kp), axis=0)])
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(_RESET_KEY), s), batch)
        img, _ = fn(keys, jnp.asarray(pad), jnp.asarray(kp))
        out[s:s + len(chunk)] = np.asarray(jax.device_get(img))[:len(chunk)].astype(np.float16)
    return out


def cache_path(demo_path: str, image_size: int, object_crop: bool = False) -> str:
    """``<demos>.frames<S>.npz`` beside the demo file (``<demos>.frames<S>crop.npz`` with the object crop)."""
    root, _ = os.path.splitext(demo_path)
    return f"{root}.frames{image_size}{'crop' if object_crop else ''}.npz"


def _fingerprint(demo_path: str, meta: dict) -> str:
    st = os.stat(demo_path)
    return json.dumps({"size": st.st_size, "mtime_ns": st.st_mtime_ns, "meta": meta}, sort_keys=True)


def _frames(demo_path: str, task: str, inits: np.ndarray, meta: dict, image_size: int, cache: bool,
            progress: bool, kp0: np.ndarray | None = None) -> np.ndarray:
    path = cache_path(demo_path, image_size, kp0 is not None)
    fp = _fingerprint(demo_path, meta)
    if cache and os.path.exists(path):
        with np.load(path) as z:
            if str(z["fingerprint"]) == fp and z["image"].shape[:2] == (len(inits), image_size):
                return z["image"]
    image = render_inits(task, inits, image_size, progress=progress, kp0=kp0,
                         env_overrides=meta.get("env_overrides") or {})
    if cache:
        np.savez(path, image=image, fingerprint=np.array(fp))
    return image


def build_dataset(demo_paths: list[str] | tuple[str, ...] | str, image_size: int = 64, cache: bool = True,
                  progress: bool = True, object_crop: bool = False) -> GeneratorData:
    """The generator dataset of one or more demo files (module docstring).

    Args:
      demo_paths: demo dataset paths (``gfrl build-demos`` output); all must share T + 1 and N.
      image_size: side of the rendered first frames.
      cache: read / write the frames cache beside each demo file.
      progress: tqdm bars while rendering.
      object_crop: also render each frame's object crop around the demo's initial keypoints (6 channels).

    Returns:
      :class:`GeneratorData` with the tasks in first-seen order and the demos' ``init`` vectors.
    """
    paths = (demo_paths,) if isinstance(demo_paths, str) else tuple(demo_paths)
    if not paths:
        raise ValueError("build_dataset needs at least one demo dataset path")
    tasks: list[str] = []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("image", "kp0", "flow", "task", "split", "embodiment")}
    shape = None
    source_env, inits = [], []
    for path in paths:
        demo, meta = gdemos.load_demos(path)
        task, emb = meta["task"], meta.get("embodiment", "arm")
        source_env.append({"task": task, "embodiment": emb, "env_overrides": meta.get("env_overrides") or {}})
        if emb not in EMBODIMENTS:
            raise ValueError(f"{path}: unknown embodiment {emb!r}; valid: {EMBODIMENTS}")
        flow = np.asarray(demo["flow"])
        if shape is not None and flow.shape[1:] != shape:
            raise ValueError(f"{path}: flow frames/points {flow.shape[1:3]} differ from the first file's {shape[:2]}")
        shape = flow.shape[1:]
        if task not in tasks:
            tasks.append(task)
        kp0 = flow[:, 0, :, :2].astype(np.float32)
        parts["image"].append(_frames(path, task, demo["init"], meta, image_size, cache, progress,
                                      kp0 if object_crop else None))
        parts["kp0"].append(kp0)
        parts["flow"].append(flow.astype(np.float16))
        parts["task"].append(np.full(len(flow), tasks.index(task), np.int32))
        parts["split"].append(np.asarray(demo["split"], np.int8))
        parts["embodiment"].append(np.full(len(flow), EMBODIMENTS.index(emb), np.int8))
        inits.append(np.asarray(demo["init"], np.float32).reshape(len(flow), -1))
    width = max(i.shape[1] for i in inits)
    init = np.concatenate([np.pad(i, ((0, 0), (0, width - i.shape[1])), constant_values=np.nan) for i in inits])
    return GeneratorData(**{k: np.concatenate(v) for k, v in parts.items()}, tasks=tuple(tasks), sources=paths,
                         source_env=tuple(source_env), init=init)
