"""The generated flow prior of the language-conditioned setting (paper Table 2, second row; issue 5 item 5).

At every reset of a language-conditioned env (``env.with_generator(PriorGenerator(...))``) the env draws a random
initial state (not a demo's), chooses and tracks the object keypoints as usual, renders the first frame of the
task camera on device (:func:`~gfrl_jax.generator.frame.env_frame`, with the object crop around ``kp_uv0`` if the
generator takes it), and the generator samples the keypoints'
trajectories ``[T + 1, N, 2]`` from that frame, the initial keypoints ``kp_uv0`` and the task text
(:func:`~gfrl_jax.generator.sampling.sample`). Their δ-flow (eqs. 1–2, every generated point) becomes
``state.info["prior"]``; it fixes the prior's motion onset (the ``"subgoal"`` time alignment's anchor).

Observed-mask scoring (``observed_mask=True``, the default; ours): the env also keeps the generated points
(``state.info["prior_uv"]``, ``T + 1`` frames × N points, about 100 KB per env at N = 128) and, at every step,
takes the prior's δ-flow over the same points as the observed δ-flow: the keypoints visible in the first frame
and at this step (:func:`gfrl_jax.flow.delta_flow`'s mask). A demo's prior is its expert's δ-flow over the
points visible in the demo, so it matches the agent's view of the same motion; a generated flow has no
visibility, and scoring it on every point while the env observes only the visible ones costs reward even for the
expert's exact motion. Measured on held-out expert motion with the CPU multi-task generator (RESULTS.md,
issue 5): R_δ 0.608 → 0.762 on Opening (the gripper hides part of the drawer front), +0.003 to +0.007 on
PickNPlace and Pouring. ``observed_mask=False`` scores the all-point δ-flow, as a demo bank's fixed prior is
scored. Everything runs inside the compiled training loop: no host call.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gfrl_jax.flow import DeltaFlow, delta_flow
from gfrl_jax.generator import text as gtext
from gfrl_jax.generator.frame import env_frame
from gfrl_jax.generator.model import GeneratorConfig
from gfrl_jax.generator.sampling import sample


@dataclasses.dataclass(frozen=True, eq=False)
class PriorGenerator:
    """A trained generator bound to one task's instructions.

    Attributes:
      params: the generator's parameters (closed over by the compiled program as constants).
      cfg: its config.
      text_ids: ``int32 [R, W, G]`` tokenised phrasings of the task; each reset draws one uniformly.
      steps: sampler steps (None: ``cfg.sample_steps``).
      observed_mask: score the prior on each step's observed points (module docstring); False: on every
        generated point.
    """

    params: Any
    cfg: GeneratorConfig
    text_ids: jax.Array
    steps: int | None = None
    observed_mask: bool = True

    @classmethod
    def for_task(cls, params: Any, cfg: GeneratorConfig, task: str, paraphrase: bool = False,
                 steps: int | None = None, observed_mask: bool = True) -> PriorGenerator:
        """Bind ``params`` to ``task``'s training instructions, or with ``paraphrase`` its held-out paraphrases."""
        table = gtext.phrasings(paraphrase)
        if task not in table:
            raise ValueError(f"no instructions for task {task!r}; known: {', '.join(table)}")
        ids = np.stack([gtext.tokenize(t, cfg.max_words, cfg.grams, cfg.text_buckets) for t in table[task]])
        return cls(params=params, cfg=cfg, text_ids=jnp.asarray(ids, jnp.int32), steps=steps,
                   observed_mask=bool(observed_mask))

    def points(self, env: Any, d: Any, kp_uv0: jax.Array, key: jax.Array) -> jax.Array:
        """The generated keypoint trajectories ``[T + 1, N, 2]`` (px; frame 0 is ``kp_uv0``) for the env data
        ``d`` and first-frame keypoints ``kp_uv0 [N, 2]`` (px); pure, vmappable over envs."""
        if self.cfg.horizon != env.episode_length:
            raise ValueError(f"generator horizon {self.cfg.horizon} != env episode_length {env.episode_length}")
        k_text, k_noise = jax.random.split(key)
        r = jax.random.randint(k_text, (), 0, self.text_ids.shape[0])
        image = env_frame(env, d, self.cfg.image_size, kp_uv0 if self.cfg.object_crop else None)
        uv = sample(self.params, self.cfg, image[None], kp_uv0[None], self.text_ids[r][None], k_noise, self.steps)
        return uv[0]

    def __call__(self, env: Any, d: Any, kp_uv0: jax.Array, key: jax.Array) -> DeltaFlow:
        """The all-point prior (a :class:`DeltaFlow` of ``T + 1`` frames, eqs. 1–2) of :meth:`points`."""
        return delta_flow(self.points(env, d, kp_uv0, key))
