"""Evaluation and rollout of a trained run: restore its checkpoint, roll out held-out demos on device."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import jax
import numpy as np

from gfrl_jax.agent.drqv2 import AgentConfig
from gfrl_jax.agent.rnd import RNDConfig
from gfrl_jax.config import DemoConfig, DistributedConfig, TrainConfig


def load_config(run_dir: str) -> tuple[TrainConfig, dict[str, Any]]:
    """The `TrainConfig` a run was started with (from its `config.json`)."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no run at {run_dir!r} (missing config.json); pass the folder `gfrl train` wrote")
    with open(path) as f:
        blob = json.load(f)
    c = dict(blob["config"])
    c["agent"] = AgentConfig(**c["agent"])
    c["demos"] = DemoConfig(**c["demos"])
    c["rnd"] = RNDConfig(**c.get("rnd", {}))
    c["distributed"] = DistributedConfig(**c.get("distributed", {}))
    c["env_overrides"] = tuple(c["env_overrides"])
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{k: v for k, v in c.items() if k in fields}), blob


def restore_run(run_dir: str, eval_episodes: int | None = None, paraphrase: bool = False):
    """(cfg, program, runner, hps, member descriptions, demo path) of a run, from its latest checkpoint.

    ``paraphrase``: a language-conditioned run (``prior="generator"``) trained on its task's instructions gets its
    priors from the held-out paraphrases instead (``generator_paraphrase``; another compiled program, the same
    weights): the policy and the generator both meet words they were not trained on."""
    from gfrl_jax import run as grun

    cfg, blob = load_config(run_dir)
    if eval_episodes is not None:
        if eval_episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {eval_episodes}")
        cfg = dataclasses.replace(cfg, eval_episodes=eval_episodes)
    if paraphrase:
        if cfg.prior != "generator":
            raise ValueError(f"paraphrase evaluates a language-conditioned run (prior 'generator'); {run_dir} was "
                             f"trained with prior {cfg.prior!r}")
        cfg = dataclasses.replace(cfg, generator_paraphrase=True)
    demo_path = blob.get("demos") or grun.ensure_demos(cfg)
    prog = grun.program(cfg, demo_path)
    desc, hps, keys = grun.members(cfg)
    template = prog.init(keys, hps)
    _, runner = grun.restore_checkpoint(run_dir, template, cfg.checkpoint_replay)
    return cfg, prog, prog.layout.place(runner), hps, desc, demo_path


def evaluate_run(run_dir: str, episodes: int | None = None, seed: int = 123,
                 paraphrase: bool = False) -> dict[str, Any]:
    """Evaluate every member of a run on held-out demos (a language-conditioned run: on fresh initial states with
    generated priors; ``paraphrase``: generated from the held-out paraphrases, see :func:`restore_run`); returns
    per-member metrics, also written to ``run_dir``/eval.json (eval_paraphrase.json)."""
    cfg, prog, runner, hps, desc, _ = restore_run(run_dir, episodes, paraphrase)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(desc))
    res = prog.layout.to_host(prog.evaluate(runner.agent.params, keys, hps))
    out = {"run_dir": run_dir, "episodes": cfg.eval_episodes, "paraphrase": paraphrase, "members": []}
    for m, d in enumerate(desc):
        out["members"].append({**d, **{k: float(np.asarray(v)[m]) for k, v in res.items()}})
    with open(os.path.join(run_dir, "eval_paraphrase.json" if paraphrase else "eval.json"), "w") as f:
        json.dump(out, f, indent=2)
    return out
