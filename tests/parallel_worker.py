"""Run by tests/test_parallel.py in a fresh process with 4 forced CPU devices (the device count is fixed when JAX
starts, so it cannot be changed inside the test process).

    python tests/parallel_worker.py OUT_DIR MODE        # MODE: demos | seeds | data

demos: only the demo dataset both other modes use (OUT_DIR/lever_pull.npz; they build it if it is missing).
seeds: the members of a run (2 seeds × 2 values of β) trained on one device (`parallel="none"`) and sharded
over 4 devices (`parallel="seeds"`). data: the 4-shard data-parallel program emulated on one device and sharded
over 4 devices (`parallel="data"`, with RND on). Each trains two chunks (the random seed episode, then one with
updates) and writes `OUT_DIR/MODE.json`: per program the metrics of both chunks, the actor's parameters per member,
and the sharding of the replay buffer, for the test to compare; the sharded runner also makes an orbax
checkpoint round trip (values and sharding kept: `--resume` of a multi-device run).
"""

from __future__ import annotations

import faulthandler
import json
import os
import signal
import sys
import time

# Single-threaded Eigen, kept from before the cause of the wedge (idle, forever, while materialising the vmapped
# 4-shard program's result) was found: batched QR decompositions of the agent's orthogonal initialisers, now drawn
# one member at a time on the CPU (gfrl_jax/agent/init.py).
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
                           " --xla_cpu_multi_thread_eigen=false").strip()
os.environ["JAX_PLATFORMS"] = "cpu"

import jax  # noqa: E402
import numpy as np  # noqa: E402

import gfrl_jax  # noqa: E402,F401  (CPU XLA flags first)
from gfrl_jax import demos as gdemos  # noqa: E402
from gfrl_jax import run as grun  # noqa: E402
from gfrl_jax.agent.drqv2 import AgentConfig  # noqa: E402
from gfrl_jax.agent.rnd import RNDConfig  # noqa: E402
from gfrl_jax.config import DemoConfig, TrainConfig  # noqa: E402

TASK = "lever_pull"  # the cheapest scene to compile (no arm, no IK); the trainer is the same for every task
HORIZON = 5
NUM_ENVS = 8


def build_demos(demo_path: str) -> None:
    """The workers' demo dataset (8 expert demos of TASK, HORIZON steps). Its build is mostly an MJX compile, ~50 s
    on one CPU core, so test_parallel makes it once (mode "demos") before the two training workers start."""
    gdemos.build_demos(TASK, num_demos=8, out_path=demo_path, batch=8, heldout_fraction=0.25, progress=False,
                       env_overrides={"episode_length": HORIZON}, keep_failures=True)


def config(demo_path: str, parallel: str) -> TrainConfig:
    # RND only where its moments and gradients are all-reduced (data); seeds shards whole members, RND or not
    rnd = RNDConfig(coef=0.1, hidden_dim=16, out_dim=8) if parallel == "data" else RNDConfig()
    return TrainConfig(
        task=TASK, num_envs=NUM_ENVS, num_seeds=2, sweep="beta=0,0.75", total_env_steps=NUM_ENVS * HORIZON * 2,
        episodes_per_chunk=1, batch_size=32, replay_capacity=NUM_ENVS * HORIZON * 4, eval_episodes=8,
        num_keypoints=32, env_overrides=(f"episode_length={HORIZON}",),
        agent=AgentConfig(hidden_dim=32, feature_dim=16), rnd=rnd,
        demos=DemoConfig(path=demo_path), parallel=parallel,
    )


def checkpoint_round_trip(prog, runner, keys, hps, ckpt_dir: str) -> dict:
    """Save the runner with orbax and restore it into a fresh template: same values, same sharding?"""
    grun.save_checkpoint(ckpt_dir, 2, runner, keep_replay=True)
    template = prog.layout.place(prog.init(keys, hps))
    step, restored = grun.restore_checkpoint(ckpt_dir, template, keep_replay=True)
    restored = prog.layout.place(restored)
    pairs = list(zip(jax.tree_util.tree_leaves(runner), jax.tree_util.tree_leaves(restored), strict=True))
    return {
        "restored_step": step,
        "restored_equal": all(bool(np.array_equal(jax.device_get(a), jax.device_get(b))) for a, b in pairs),
        "restored_sharding_same": all(a.sharding == b.sharding for a, b in pairs),
    }


def train_two_chunks(cfg: TrainConfig, demo_path: str, emulate_shards: int = 0, ckpt_dir: str = "") -> dict:
    t0 = time.time()
    prog = grun.program(cfg, demo_path, emulate_shards)
    _, hps, keys = grun.members(cfg)
    runner = prog.layout.place(prog.init(keys, hps))
    chunks = []
    for _ in range(2):
        runner, metrics = prog.chunk(runner, hps)
        chunks.append({k: np.asarray(v).tolist() for k, v in prog.layout.to_host(metrics).items()})
    actor = jax.device_get(runner.agent.params.actor)
    leaves = jax.tree_util.tree_leaves(actor)
    replay_leaf = jax.tree_util.tree_leaves(runner.replay)[0]
    extra = checkpoint_round_trip(prog, runner, keys, hps, ckpt_dir) if ckpt_dir else {}
    return {
        **extra,
        "chunks": chunks,
        "actor": [np.asarray(x).tolist() for x in leaves],
        "replay_shape": list(replay_leaf.shape),
        "replay_devices": len(replay_leaf.sharding.device_set),
        "replay_spec": str(getattr(replay_leaf.sharding, "spec", "")),
        "num_shards": prog.layout.num_shards,
        "seconds": round(time.time() - t0, 1),
    }


def main(out_dir: str, mode: str) -> None:
    faulthandler.dump_traceback_later(600, exit=True)  # a hung XLA:CPU run exits with a traceback (~2-4 min normal)
    faulthandler.register(signal.SIGUSR1)  # ... and dumps one when the test kills it for idling (test_parallel)
    if mode not in ("demos", "seeds", "data"):
        raise SystemExit(f"mode must be demos, seeds or data, got {mode!r}")
    assert len(jax.devices()) == 4, jax.devices()
    demo_path = os.path.join(out_dir, f"{TASK}.npz")  # test_parallel builds it before it starts the workers
    if not os.path.exists(demo_path):
        build_demos(demo_path)
    if mode == "demos":
        return
    if mode == "seeds":
        out = {"reference": train_two_chunks(config(demo_path, "none"), demo_path),
               "sharded": train_two_chunks(config(demo_path, "seeds"), demo_path,
                                           ckpt_dir=os.path.join(out_dir, "ckpt_seeds"))}
    else:
        out = {"reference": train_two_chunks(config(demo_path, "data"), demo_path, emulate_shards=4),
               "sharded": train_two_chunks(config(demo_path, "data"), demo_path,
                                           ckpt_dir=os.path.join(out_dir, "ckpt_data"))}
    with open(os.path.join(out_dir, f"{mode}.json"), "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
