"""Is Pouring's tilt direction (or Folding's layout) in the generator's conditioning image at all? A small CNN
probe (issue 5).

Pouring's expert turns the mug one way or the other in camera 0's image depending on the mug's yaw
(`experiments/pouring_tilt.py`). Before asking the flow generator to learn that, this script asks whether the
first-frame picture it is given can tell: it trains a small convolutional classifier (three stride-2 3 × 3
convolutions, 16 / 32 / 64 channels, a 64-unit hidden layer; Adam 1e-3, `--steps` batches of 64) to predict the
sign of the true mean δ-flow rotation over the pour (eq. 2, frames `--from-frame` … T) from the picture of the
demo's train split, and scores it on the held-out split, once per picture:

- `frame`: the 64 × 64 ray-cast frame of the whole scene (what the generator sees by default);
- `crop`: the object crop around the initial keypoints (`GeneratorConfig.object_crop`,
  `gfrl_jax.generator.frame.crop_window`);
- `frame+crop`: both, stacked (the generator's input with `object_crop`).

A held-out accuracy near the majority-class rate means the picture does not carry the direction.

`--label layout` asks the same of a Folding demo file: the label is the scene's layout (`envs.folding`: which
near corner of the cloth carries the handle, `init[3]`), which decides the fold's diagonal. The square cloth
looks the same in both layouts up to a quarter turn, so only the handle box (3 × 3 × 4.5 cm, one of the tracked
object's geoms, so inside the object mask) tells them apart; a generator that cannot read it folds along the
wrong diagonal.

`--probe generator` replaces the CNN with the generator's own image encoder
(`gfrl_jax.generator.model.ImageEncoder` at `GeneratorConfig`'s defaults: a 3 × 3 stem, 8 × 8 patches, one
transformer block; the crop gets an encoder of its own, as in the model) read by one learned query through
cross-attention, as the generator's keypoint tokens read it. It tells whether the encoder can carry the
direction at all, apart from the flow objective. `--stem conv` gives that encoder the stride-2 convolution stem
(`GeneratorConfig.stem`) in place of its patches.

    python experiments/tilt_probe.py --demos demos/pouring_arm.npz [--probe generator]
    python experiments/tilt_probe.py --demos demos/folding_arm_grid-5-subgoal-grasp.npz --label layout
    python experiments/tilt_probe.py --demos demos/folding_arm_grid-5-subgoal-grasp.npz --label layout \
        --probe generator --stem conv --pictures frame crop
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import tyro
from pouring_tilt import mean_rotation, print_table  # the sibling script (run from the repo root as above)

PROBES = ("cnn", "generator")
PICTURES = ("frame", "crop", "frame+crop")
LABELS = {"tilt": "pouring", "layout": "folding"}  # what the probe predicts: the demo file's task it needs


@dataclasses.dataclass(frozen=True)
class Args:
    demos: str
    """A Pouring demo file (`gfrl build-demos --task pouring`; a Folding one with ``--label layout``) with train
    and held-out demos."""
    image_size: int = 64
    steps: int = 1500
    """Probe training batches (64 examples each)."""
    from_frame: int = 80
    """First frame of the pour over which the true rotation's sign is taken (``--label tilt``)."""
    label: str = "tilt"
    """What the probe predicts: "tilt" (Pouring: the sign of the pour's rotation) or "layout" (Folding: the
    layout, docstring)."""
    probe: str = "cnn"
    """The classifier: "cnn" (the small CNN) or "generator" (the generator's image encoder, docstring)."""
    stem: str = "patch"
    """With ``--probe generator``: the encoder's ``GeneratorConfig.stem`` ("patch", the default, or "conv")."""
    pictures: tuple[str, ...] = ("frame", "crop", "frame+crop")
    """Which pictures to probe, of frame, crop and frame+crop (docstring)."""
    seed: int = 0
    out: str = ""
    """Also write the table as JSON here."""


def main(args: Args) -> list[dict]:
    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    import optax

    from gfrl_jax import demos as gdemos
    from gfrl_jax.generator import frame as gframe
    from gfrl_jax.generator.data import build_dataset
    from gfrl_jax.generator.model import GeneratorConfig, ImageEncoder

    if args.probe not in PROBES:
        raise SystemExit(f"--probe: one of {PROBES}, got {args.probe!r}")
    bad = [p for p in args.pictures if p not in PICTURES]
    if bad or not args.pictures:
        raise SystemExit(f"--pictures: one or more of {PICTURES}, got {args.pictures!r}")
    if args.label not in LABELS:
        raise SystemExit(f"--label: one of {tuple(LABELS)}, got {args.label!r}")
    demo, meta = gdemos.load_demos(args.demos)
    if meta["task"] != LABELS[args.label]:
        raise SystemExit(f"--demos: --label {args.label} needs a {LABELS[args.label]} demo file, {args.demos} is "
                         f"{meta['task']!r}")
    data = build_dataset([args.demos], args.image_size, progress=False, object_crop=True)  # the file's row order
    if args.label == "layout":
        label = (np.asarray(demo["init"])[:, 3] > 0.5).astype(np.int32)
        what = "the layout (handle corner)"
    else:
        if not 0 < args.from_frame <= data.horizon:
            raise SystemExit(f"--from-frame: in 1 … {data.horizon}, got {args.from_frame}")
        flow = data.flow.astype(np.float32)
        label = (mean_rotation(flow[..., :2], flow[..., 2] > 0.5, args.from_frame) > 0).astype(np.int32)
        what = f"sign of the mean δ-flow rotation over frames {args.from_frame}-{data.horizon}"
    train, held = data.split == 0, data.split == 1
    if not train.any() or not held.any():
        raise SystemExit(f"{args.demos} needs both train and held-out demos")

    c = gframe.NUM_CHANNELS
    gcfg = GeneratorConfig(image_size=args.image_size, stem=args.stem)  # checks the stem

    class Probe(nn.Module):
        @nn.compact
        def __call__(self, x):
            if args.probe == "cnn":
                for ch in (16, 32, 64):
                    x = nn.relu(nn.Conv(ch, (3, 3), strides=(2, 2))(x))
                return nn.Dense(2)(nn.relu(nn.Dense(64)(x.reshape(x.shape[0], -1))))
            tokens = jnp.concatenate([ImageEncoder(gcfg)(x[..., i:i + c]) for i in range(0, x.shape[-1], c)], axis=1)
            query = self.param("query", nn.initializers.normal(1.0), (1, 1, gcfg.d_model))
            h = nn.MultiHeadDotProductAttention(gcfg.heads)(jnp.broadcast_to(query, (x.shape[0], 1, gcfg.d_model)),
                                                            tokens)
            return nn.Dense(2)(nn.gelu(nn.Dense(gcfg.d_model)(h[:, 0])))

    rows = []
    spans = {"frame": slice(0, c), "crop": slice(c, 2 * c), "frame+crop": slice(0, 2 * c)}
    for name in args.pictures:
        channels = spans[name]
        x = jnp.asarray(data.image[..., channels], jnp.float32)
        net, opt = Probe(), optax.adam(1e-3)
        params = net.init(jax.random.PRNGKey(args.seed), x[:1])
        state = opt.init(params)

        @jax.jit
        def step(params, state, xb, yb, net=net, opt=opt):
            grads = jax.grad(lambda p: optax.softmax_cross_entropy_with_integer_labels(net.apply(p, xb), yb).mean())(
                params)
            updates, state = opt.update(grads, state)
            return optax.apply_updates(params, updates), state

        x_train, y_train = x[train], jnp.asarray(label[train])
        rng = np.random.default_rng(args.seed)
        for _ in range(args.steps):
            idx = rng.integers(0, x_train.shape[0], 64)
            params, state = step(params, state, x_train[idx], y_train[idx])

        def accuracy(mask, params=params, net=net, x=x):
            return round(float(np.mean(np.asarray(jnp.argmax(net.apply(params, x[mask]), -1)) == label[mask])), 3)

        rows.append({"picture": name, "train_accuracy": accuracy(train), "heldout_accuracy": accuracy(held),
                     "heldout_majority": round(float(max(label[held].mean(), 1 - label[held].mean())), 3),
                     "train_demos": int(train.sum()), "heldout_demos": int(held.sum())})
    probe = f"generator ({args.stem} stem)" if args.probe == "generator" else args.probe
    print_table(f"{args.demos}, {probe} probe: {what}", rows)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"demos": args.demos, "steps": args.steps, "probe": args.probe, "label": args.label,
                       "stem": args.stem, "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
