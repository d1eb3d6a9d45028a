"""The generated flow prior of the language-conditioned setting (paper Table 2, second row; issue 5 item 5).

At every reset of a language-conditioned env (``env.with_generator(PriorGenerator(...))``) the env draws a random
initial state (not a demo's), chooses and tracks the object keypoints as usual, renders the first frame of the
task camera on device (:func:`~gfrl_jax.generator.frame.env_frame`), and the generator samples the keypoints'
trajectories from that frame, the initial keypoints ``kp_uv0`` and the task text
(:func:`~gfrl_jax.generator.sampling.sample`); their δ-flow (eqs. 1–2, every generated point visible) becomes
``state.info["prior"]``, which the reward (eq. 4) and the policy input use exactly as a demo's prior. Everything
runs inside the compiled training loop: no host call.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax.flow import DeltaFlow
from gfrl_jax.generator import text as gtext
from gfrl_jax.generator.frame import env_frame
from gfrl_jax.generator.model import GeneratorConfig
from gfrl_jax.generator.sampling import as_flow, sample


@dataclasses.dataclass(frozen=True, eq=False)
class PriorGenerator:
    """A trained generator bound to one task's instructions.

    Attributes:
      params: the generator's parameters (closed over by the compiled program as constants).
      cfg: its config.
      text_ids: ``int32 [R, W, G]`` tokenised phrasings of the task; each reset draws one uniformly.
      steps: sampler steps (None: ``cfg.sample_steps``).
    """

    params: Any
    cfg: GeneratorConfig
    text_ids: jax.Array
    steps: int | None = None

    @classmethod
    def for_task(cls, params: Any, cfg: GeneratorConfig, task: str, paraphrase: bool = False,
                 steps: int | None = None) -> PriorGenerator:
        """Bind ``params`` to ``task``'s training instructions, or with ``paraphrase`` its held-out paraphrases."""
        table = gtext.HELDOUT_PARAPHRASES if paraphrase else gtext.INSTRUCTIONS
        if task not in table:
            raise ValueError(f"no instructions for task {task!r}; known: {', '.join(table)}")
        ids = np.stack([gtext.tokenize(t, cfg.max_words, cfg.grams, cfg.text_buckets) for t in table[task]])
        return cls(params=params, cfg=cfg, text_ids=jnp.asarray(ids, jnp.int32), steps=steps)

    def __call__(self, env: Any, d: Any, kp_uv0: jax.Array, key: jax.Array) -> DeltaFlow:
        """The prior (a :class:`DeltaFlow` of ``T + 1`` frames) for the env data ``d`` and keypoints
        ``kp_uv0 [N, 2]`` (px); pure, vmappable over envs."""
        from gfrl_jax.demos import prior_from_flow

        if self.cfg.horizon != env.episode_length:
            raise ValueError(f"generator horizon {self.cfg.horizon} != env episode_length {env.episode_length}")
        k_text, k_noise = jax.random.split(key)
        r = jax.random.randint(k_text, (), 0, self.text_ids.shape[0])
        image = env_frame(env, d, self.cfg.image_size)
        uv = sample(self.params, self.cfg, image[None], kp_uv0[None], self.text_ids[r][None], k_noise, self.steps)
        return prior_from_flow(as_flow(uv[0]))
