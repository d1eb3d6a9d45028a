"""The flow generator (paper Sec. 3.1; issue 5): a compact rectified-flow transformer, trained from scratch on the
simulator's demonstration flows, that predicts a keypoint flow from the first frame, the initial keypoints and
the task text, and samples fast enough to run inside the compiled RL loop at every reset.

Modules, one concern each:

* :mod:`.text`: instruction sets per task, held-out paraphrases, the hashed-trigram tokenizer, ``TextEncoder``;
* :mod:`.frame`: the first frame ray-cast on device (depth, object mask, other mask);
* :mod:`.layers`, :mod:`.model`: ``GeneratorConfig`` and the ``FlowGenerator`` network;
* :mod:`.sampling`: targets and the fixed-step sampler ``sample`` (pure, jittable, vmappable);
* :mod:`.data`: ``build_dataset`` from ``gfrl build-demos`` files;
* :mod:`.train`: ``train_generator``, ``evaluate_generator``, ``load_generator``;
* :mod:`.export`: ``export_generator``, the sampling weights alone (to carry a trained model elsewhere).

Use from the RL loop (per env at reset; ``gen`` = a trained run's parameters and config)::

    image = frame.env_frame(env, state.pipeline_state, cfg.image_size)          # [S, S, 3]
    uv = sampling.sample(params, cfg, image[None], state.info["kp_uv0"][None],
                         text_ids[None], key)[0]                                 # [T + 1, N, 2] px
    prior = gfrl_jax.demos.prior_from_flow(sampling.as_flow(uv))                 # δ-flow prior, all visible
"""

from gfrl_jax.generator.data import GeneratorData, build_dataset
from gfrl_jax.generator.frame import env_frame, render_frame
from gfrl_jax.generator.model import FlowGenerator, GeneratorConfig, init_params, param_count
from gfrl_jax.generator.sampling import as_flow, jitted_sampler, sample, sample_batches
from gfrl_jax.generator.text import HELDOUT_PARAPHRASES, INSTRUCTIONS, tokenize
from gfrl_jax.generator.train import evaluate_generator, flow_metrics, load_generator, train_generator

__all__ = [
    "HELDOUT_PARAPHRASES",
    "INSTRUCTIONS",
    "FlowGenerator",
    "GeneratorConfig",
    "GeneratorData",
    "as_flow",
    "build_dataset",
    "env_frame",
    "evaluate_generator",
    "flow_metrics",
    "init_params",
    "jitted_sampler",
    "load_generator",
    "param_count",
    "render_frame",
    "sample",
    "sample_batches",
    "tokenize",
    "train_generator",
]
