"""Task text for the flow generator: instruction sets, a hashed character-trigram tokenizer and its encoder.

The paper conditions its generator on a task description (SPEC.md §1, item 2) embedded by Stable Diffusion's
pretrained CLIP text encoder. Here (ours) nothing is downloaded: the package tokenises the text itself and the
embedding is learned from scratch with the generator, so it must generalise from a handful of phrasings per
task. To let an unseen paraphrase still land near its task, a word is represented fastText-style by the bag of
its character trigrams (plus the whole word), each hashed into a fixed number of buckets: a new word that
shares trigrams with a training word ("cup"/"cups", "drawer"/"drawers", "grab"/"grasp") shares their vectors.

* :data:`INSTRUCTIONS`: the training phrasings of each of the ten tasks (``envs.ALL_TASKS``); a training
  example draws one of its task's phrasings at random.
* :data:`HELDOUT_PARAPHRASES`: one or two more phrasings per task, never used in training; the evaluation's
  ``paraphrase=True`` conditions on these.

Tokenizer (host side, NumPy; :func:`tokenize`): lower-case, every character other than a–z, 0–9 becomes a
space, split into words, keep the first ``max_words``. Word ``w`` becomes the grams ``"<w>"`` (the whole
word) followed by the trigrams of ``"<" + w + ">"`` in order, truncated to ``grams`` entries (a word of up to
``grams − 1`` letters keeps every trigram). A gram's id is ``1 + FNV-1a-32(utf-8 bytes) mod (buckets − 1)``;
id 0 is padding (missing grams and missing words). The hash is fixed (not Python's salted ``hash``), so ids
are the same in every process.
"""

from __future__ import annotations

import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax.generator.layers import SelfBlock

DEFAULT_BUCKETS = 4096
DEFAULT_MAX_WORDS = 12
DEFAULT_GRAMS = 16
DEFAULT_WORD_DROPOUT = 0.25
"""Training's default chance of hiding each instruction word (``OptimConfig.word_dropout``; RESULTS.md, issue 5:
on the CPU multi-task run it cut the held-out paraphrases' extra ADE from 0.8–4.0 px to 0.2–1.3 px)."""
_FNV_OFFSET = 0x811C9DC5
_FNV_PRIME = 0x01000193
_NON_ALNUM = re.compile(r"[^a-z0-9]+")

INSTRUCTIONS: dict[str, tuple[str, ...]] = {
    "pick_place": (
        "pick up the mug and place it on the plate",
        "put the mug on the plate",
        "move the mug onto the plate",
        "lift the cup and set it down on the plate",
    ),
    "pouring": (
        "pour the mug into the bowl",
        "pick up the mug and pour it over the bowl",
        "tilt the mug above the bowl to pour",
        "lift the cup and empty it into the bowl",
    ),
    "opening": (
        "open the drawer",
        "pull the drawer open by its handle",
        "grasp the handle and pull out the drawer",
        "slide the drawer out of the cabinet",
    ),
    "folding": (
        "fold the cloth",
        "fold the cloth in half along the diagonal",
        "pick up the corner of the cloth and fold it over",
        "grab the handle of the towel and fold it",
    ),
    "pivoting": (
        "stand the block up against the wall",
        "pivot the block upright using the wall",
        "push the block against the wall until it stands",
        "tip the lying block up against the wall",
    ),
    "assembly": (
        "put the nut on the peg",
        "lift the nut by its handle and drop it over the peg",
        "assemble the ring onto the peg",
        "place the round nut around the peg",
    ),
    "door_close": (
        "close the door",
        "push the door of the safe shut",
        "swing the open door closed",
        "shut the safe door",
    ),
    "coffee_push": (
        "push the mug to the coffee machine",
        "slide the cup under the coffee spout",
        "push the mug across the table to the goal",
        "move the mug under the coffee machine",
    ),
    "lever_pull": (
        "pull the lever up",
        "raise the lever",
        "lift the lever to the top",
        "rotate the lever upward",
    ),
    "stick_pull": (
        "pull the thermos with the stick",
        "pick up the stick and drag the thermos with it",
        "hook the stick into the handle and pull the thermos",
        "use the stick to pull the container to the goal",
    ),
}

HELDOUT_PARAPHRASES: dict[str, tuple[str, ...]] = {
    "pick_place": ("grab the mug and put it down onto the plate", "transfer the cup to the plate"),
    "pouring": ("hold the mug over the bowl and tip it", "pour from the cup into the bowl"),
    "opening": ("pull out the cabinet drawer", "open the drawer using the handle"),
    "folding": ("fold the towel diagonally", "lift the cloth corner and lay it on the opposite corner"),
    "pivoting": ("rotate the block to stand upright by the wall", "make the block stand against the wall"),
    "assembly": ("slide the nut down onto the peg", "fit the ring over the peg"),
    "door_close": ("push the door closed", "close the open door of the safe"),
    "coffee_push": ("shove the cup toward the coffee machine", "push the coffee mug under the spout"),
    "lever_pull": ("pull up the lever", "raise the lever all the way up"),
    "stick_pull": ("grab the stick and use it to drag the thermos", "pull the container using the stick"),
}


def phrasings(paraphrase: bool = False) -> dict[str, tuple[str, ...]]:
    """The instruction table of a setting: the training phrasings (:data:`INSTRUCTIONS`), or with ``paraphrase``
    the held-out ones (:data:`HELDOUT_PARAPHRASES`)."""
    return HELDOUT_PARAPHRASES if paraphrase else INSTRUCTIONS


def fnv1a(text: str) -> int:
    """32-bit FNV-1a hash of the UTF-8 bytes of ``text`` (fixed across processes)."""
    h = _FNV_OFFSET
    for byte in text.encode("utf-8"):
        h = ((h ^ byte) * _FNV_PRIME) & 0xFFFFFFFF
    return h


def words(text: str) -> list[str]:
    """The normalised words of ``text`` (module docstring), all of them."""
    return _NON_ALNUM.sub(" ", text.lower()).split()


def word_grams(word: str) -> list[str]:
    """``["<word>", trigrams of "<word>" ...]``, untruncated."""
    padded = f"<{word}>"
    return [padded] + [padded[i:i + 3] for i in range(len(padded) - 2)]


def tokenize(text: str, max_words: int = DEFAULT_MAX_WORDS, grams: int = DEFAULT_GRAMS,
             buckets: int = DEFAULT_BUCKETS) -> np.ndarray:
    """Hashed character-trigram ids of ``text``: ``int32 [max_words, grams]``, 0 = padding (module docstring).

    Args:
      text: any string; words beyond ``max_words`` are dropped.
      max_words: W, words kept.
      grams: G, ids per word (the whole word, then its trigrams).
      buckets: number of embedding rows; ids lie in ``[1, buckets − 1]``.
    """
    if max_words < 1 or grams < 1 or buckets < 2:
        raise ValueError(f"need max_words >= 1, grams >= 1, buckets >= 2; got {max_words}, {grams}, {buckets}")
    ids = np.zeros((max_words, grams), np.int32)
    for i, w in enumerate(words(text)[:max_words]):
        for j, g in enumerate(word_grams(w)[:grams]):
            ids[i, j] = 1 + fnv1a(g) % (buckets - 1)
    return ids


def tokenize_batch(texts: list[str] | tuple[str, ...], max_words: int = DEFAULT_MAX_WORDS,
                   grams: int = DEFAULT_GRAMS, buckets: int = DEFAULT_BUCKETS) -> np.ndarray:
    """``int32 [len(texts), max_words, grams]``: :func:`tokenize` of each text."""
    return np.stack([tokenize(t, max_words, grams, buckets) for t in texts]).astype(np.int32)


def phrasing_table(tasks: tuple[str, ...], table: dict[str, tuple[str, ...]], max_words: int = DEFAULT_MAX_WORDS,
                   grams: int = DEFAULT_GRAMS, buckets: int = DEFAULT_BUCKETS) -> tuple[np.ndarray, np.ndarray]:
    """Token ids of every phrasing of each task, for drawing one on device.

    Returns:
      ``ids``: ``int32 [K, R, W, G]`` for the K ``tasks`` and R = the most phrasings of any of them (a task with
      fewer repeats its first phrasing in the spare rows); ``count``: ``int32 [K]`` phrasings per task.
    """
    unknown = [t for t in tasks if t not in table]
    if unknown:
        raise ValueError(f"no phrasings for task(s) {unknown}; known tasks: {', '.join(table)}")
    r = max(len(table[t]) for t in tasks)
    ids = np.zeros((len(tasks), r, max_words, grams), np.int32)
    for k, t in enumerate(tasks):
        rows = list(table[t]) + [table[t][0]] * (r - len(table[t]))
        ids[k] = tokenize_batch(rows, max_words, grams, buckets)
    return ids, np.array([len(table[t]) for t in tasks], np.int32)


class TextEncoder(nn.Module):
    """Embeds token ids ``[..., W, G]`` into text tokens ``[..., W, d]`` with a word mask ``[..., W]``.

    A word vector is the mean of its grams' embeddings (padding grams excluded; fastText's bag of n-grams),
    plus a learned embedding of the word's position; ``layers`` pre-LayerNorm transformer blocks over the words
    (padding words masked out as keys), then a LayerNorm.

    Attributes:
      buckets: embedding rows (the tokenizer's ``buckets``).
      d_model: token width.
      heads: attention heads.
      layers: transformer blocks (0: bag of grams + position only).
      dtype: computation dtype.
    """

    buckets: int
    d_model: int
    heads: int
    layers: int = 1
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, ids: jax.Array) -> tuple[jax.Array, jax.Array]:
        ids = jnp.asarray(ids, jnp.int32)
        gram_on = (ids > 0).astype(self.dtype)  # [..., W, G]
        emb = nn.Embed(self.buckets, self.d_model, dtype=self.dtype, name="grams")(ids)  # [..., W, G, d]
        n = jnp.maximum(jnp.sum(gram_on, axis=-1, keepdims=True), 1.0)
        x = jnp.sum(emb * gram_on[..., None], axis=-2) / n  # [..., W, d]
        mask = ids[..., 0] > 0  # [..., W]
        pos = self.param("position", nn.initializers.normal(0.02), (ids.shape[-2], self.d_model))
        x = x + pos.astype(self.dtype)
        for i in range(self.layers):
            x = SelfBlock(self.d_model, self.heads, dtype=self.dtype, name=f"block{i}")(x, mask)
        x = nn.LayerNorm(dtype=self.dtype, name="norm")(x)
        return x, mask
