"""CPU peer figures for the GPU throughput table: MetaWorld v3 env steps/s on one core, per task.

The issue asks for our physics-only and training env steps/s per task at 4096 envs "side by side with MetaWorld on
the CPU (per core) as the ratio". This script measures the MetaWorld side. For each task it builds the real
MetaWorld env from the MT1 benchmark (`metaworld.MT1(name, seed)`, `env.set_task(task)`, cycling through the 50 MT1
tasks, one per episode) and times, in one process on one thread:

  (a) `env.step` driven by MetaWorld's own scripted policy for the task (`metaworld.policies.ENV_POLICY_MAP`);
      only `env.step` is timed: the policy's `get_action` is timed apart and reported in the JSON;
  (b) `env.step` with uniform random actions in [-1, 1]^4 (drawn ahead of time, so not timed);
  (c) raw physics: `mujoco.mj_step(model, data, nstep=frame_skip)` on the env's own model/data, one call per env
      step, replaying the mocap targets and gripper controls recorded in (a) so that the physics sees the same
      contacts. The env does this same call inside `env.step`, plus `mj_rnePostConstraint`, `mj_forward`, the
      observation and the reward, so physics env-steps/s over (a) shows what the env adds on top of MuJoCo.

Every `--episode-len` steps (default 500, MetaWorld's `max_path_length`) the env is reset; reset time is excluded
from the step timings and reported apart (MetaWorld's reset runs 50 hand-settling env steps, so it is not cheap).
Success is MetaWorld's `info["success"]` of the scripted policy, at any step of an episode and at its last step.

Install and run (any Python 3.10+, in a throw-away venv: never in the project's venv):

    python3 -m venv /tmp/mwvenv && /tmp/mwvenv/bin/pip install metaworld==3.1.1
    OMP_NUM_THREADS=1 taskset -c 0 /tmp/mwvenv/bin/python experiments/metaworld_cpu.py \
        --out results/<folder>/metaworld_cpu.json [--tasks assembly-v3 door-close-v3] [--steps 5000]

Figures are per core: one process, one thread (the script sets OMP/MKL/OpenBLAS threads to 1 before numpy is
imported; pin it with `taskset -c 0` and note the machine's load, since other jobs on the same core slow it down).
Written against metaworld 3.1.1 (MetaWorld v3 envs) with mujoco 3.3.0 and gymnasium; the versions found are
recorded in the JSON. BENCHMARKS.md divides our GPU env steps/s (4096 envs, one GPU) by these per-core figures to
give the "GPU / one CPU core" ratio. This file does not import the project's packages.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import importlib.metadata  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

TASKS = ("assembly-v3", "door-close-v3", "coffee-push-v3", "lever-pull-v3", "stick-pull-v3")
INSTALL_HINT = "pip install metaworld==3.1.1"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(TASKS), help="MetaWorld v3 env names (default: the five)")
    p.add_argument("--steps", type=int, default=5000, help="timed env steps per task and per mode")
    p.add_argument("--episode-len", type=int, default=500, help="steps between resets (MetaWorld max_path_length)")
    p.add_argument("--warmup", type=int, default=50, help="untimed env steps before each timed mode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="", help="JSON file to write (folders are created)")
    return p.parse_args(argv)


def import_metaworld():
    try:
        import metaworld
        import metaworld.policies
        import mujoco
    except ImportError as err:
        sys.exit(f"metaworld_cpu.py needs MetaWorld v3 and MuJoCo ({err}); install them with `{INSTALL_HINT}` "
                 "in a throw-away venv and run this script with that venv's python.")
    return metaworld, metaworld.policies, mujoco


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


class Bench:
    """One task: the env, its MT1 tasks, its scripted policy and the three timed modes."""

    def __init__(self, name: str, seed: int, episode_len: int, metaworld, policies):
        self.name = name
        self.episode_len = episode_len
        np.random.seed(seed)
        self.mt1 = metaworld.MT1(name, seed=seed)
        self.env = self.mt1.train_classes[name]()
        self.env.seed(seed)
        self.env.max_path_length = max(self.env.max_path_length, episode_len)
        self.policy = policies.ENV_POLICY_MAP[name]()
        self.episode = 0
        self.reset_s: list[float] = []

    def reset(self, timed: bool = True):
        task = self.mt1.train_tasks[self.episode % len(self.mt1.train_tasks)]
        self.episode += 1
        t0 = time.perf_counter()
        self.env.set_task(task)
        obs, _ = self.env.reset()
        if timed:
            self.reset_s.append(time.perf_counter() - t0)
        return obs

    def run_policy(self, steps: int, warmup: int) -> dict:
        """Mode (a). Also records the mocap target and ctrl after every step, for the physics replay."""
        env = self.env
        obs = self.reset(timed=False)
        for _ in range(warmup):
            obs, *_ = env.step(self.policy.get_action(obs))
        self.episode = 0
        step_s = policy_s = 0.0
        mocap = np.empty((steps,) + env.data.mocap_pos.shape)
        ctrl = np.empty((steps, env.model.nu))
        episodes: list[tuple[bool, bool]] = []
        any_success = last_success = False
        obs = self.reset()
        for i in range(steps):
            if i and i % self.episode_len == 0:
                episodes.append((any_success, last_success))
                any_success = last_success = False
                obs = self.reset()
            t0 = time.perf_counter()
            action = self.policy.get_action(obs)
            t1 = time.perf_counter()
            obs, _, _, _, info = env.step(action)
            t2 = time.perf_counter()
            policy_s += t1 - t0
            step_s += t2 - t1
            mocap[i] = env.data.mocap_pos
            ctrl[i] = env.data.ctrl
            last_success = bool(info["success"])
            any_success |= last_success
        episodes.append((any_success, last_success))
        full = [e for k, e in enumerate(episodes) if (k + 1) * self.episode_len <= steps] or episodes
        self.replay = (mocap, ctrl)
        return {"env_steps_per_s": steps / step_s, "step_us": 1e6 * step_s / steps,
                "policy_us": 1e6 * policy_s / steps, "loop_env_steps_per_s": steps / (step_s + policy_s),
                "episodes": len(full), "success_any_pct": 100.0 * np.mean([a for a, _ in full]),
                "success_last_pct": 100.0 * np.mean([b for _, b in full])}

    def run_random(self, steps: int, warmup: int, seed: int) -> dict:
        """Mode (b): uniform random actions, drawn before the timing starts."""
        env = self.env
        actions = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps + warmup, 4)).astype(np.float32)
        self.reset(timed=False)
        for k in range(warmup):
            env.step(actions[steps + k])
        self.episode = 0
        step_s = 0.0
        self.reset()
        for i in range(steps):
            if i and i % self.episode_len == 0:
                self.reset()
            t0 = time.perf_counter()
            env.step(actions[i])
            step_s += time.perf_counter() - t0
        return {"env_steps_per_s": steps / step_s, "step_us": 1e6 * step_s / steps}

    def run_physics(self, steps: int, mujoco) -> dict:
        """Mode (c): mj_step with nstep=frame_skip, replaying (a)'s mocap targets and controls."""
        env, (mocap, ctrl) = self.env, self.replay
        model, data, fs = env.model, env.data, env.frame_skip
        self.episode = 0
        sim_s = 0.0
        warned = 0
        self.reset(timed=False)
        for i in range(steps):
            if i and i % self.episode_len == 0:
                warned += int(np.sum(data.warning.number))
                self.reset(timed=False)
            data.mocap_pos[:] = mocap[i]
            data.ctrl[:] = ctrl[i]
            t0 = time.perf_counter()
            mujoco.mj_step(model, data, nstep=fs)
            sim_s += time.perf_counter() - t0
        warned += int(np.sum(data.warning.number))
        return {"physics_steps_per_s": steps * fs / sim_s, "physics_env_steps_per_s": steps / sim_s,
                "mj_step_us_per_env_step": 1e6 * sim_s / steps, "mujoco_warnings": warned}

    def describe(self) -> dict:
        m = self.env.model
        return {"frame_skip": int(self.env.frame_skip), "timestep": float(m.opt.timestep), "nq": int(m.nq),
                "nv": int(m.nv), "nu": int(m.nu), "nbody": int(m.nbody), "ngeom": int(m.ngeom),
                "max_path_length": int(self.env.max_path_length), "mt1_tasks": len(self.mt1.train_tasks)}


def measure(name: str, a: argparse.Namespace, metaworld, policies, mujoco) -> dict:
    bench = Bench(name, a.seed, a.episode_len, metaworld, policies)
    t0 = time.perf_counter()
    res = {"task": name, **bench.describe()}
    res["policy"] = bench.run_policy(a.steps, a.warmup)
    res["random"] = bench.run_random(a.steps, a.warmup, a.seed)
    res["physics"] = bench.run_physics(a.steps, mujoco)
    res["reset_ms"] = 1e3 * float(np.mean(bench.reset_s))
    res["resets_timed"] = len(bench.reset_s)
    res["wall_s"] = time.perf_counter() - t0
    bench.env.close()
    return res


def table(rows: list[dict]) -> str:
    head = ("| task | policy env steps/s | random env steps/s | physics steps/s | physics env-steps/s (÷ frame_skip) "
            "| reset ms (set_task + reset) | scripted success % (any step / last step, episodes) |")
    lines = [head, "|" + "---|" * 7]
    for r in rows:
        p = r["policy"]
        lines.append(f"| {r['task']} | {p['env_steps_per_s']:.0f} | {r['random']['env_steps_per_s']:.0f} "
                     f"| {r['physics']['physics_steps_per_s']:.0f} "
                     f"| {r['physics']['physics_env_steps_per_s']:.0f} (÷ {r['frame_skip']}) | {r['reset_ms']:.1f} "
                     f"| {p['success_any_pct']:.0f} / {p['success_last_pct']:.0f} ({p['episodes']}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    a = parse_args(argv)
    metaworld, policies, mujoco = import_metaworld()
    unknown = [t for t in a.tasks if t not in policies.ENV_POLICY_MAP]
    if unknown:
        sys.exit(f"unknown MetaWorld v3 task(s) {unknown}; known: {sorted(policies.ENV_POLICY_MAP)}")
    warnings.filterwarnings("ignore")
    load_before = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    rows = []
    for name in a.tasks:
        rows.append(measure(name, a, metaworld, policies, mujoco))
        r = rows[-1]
        print(f"{name}: policy {r['policy']['env_steps_per_s']:.0f} env steps/s, random "
              f"{r['random']['env_steps_per_s']:.0f}, physics {r['physics']['physics_env_steps_per_s']:.0f} "
              f"env-steps/s, {r['wall_s']:.1f} s", file=sys.stderr, flush=True)
    out = {"what": "MetaWorld v3 env steps/s on one CPU core (one process, one thread)",
           "steps": a.steps, "episode_len": a.episode_len, "warmup": a.warmup, "seed": a.seed,
           "versions": {d: version(d) for d in ("metaworld", "mujoco", "gymnasium", "numpy")},
           "python": platform.python_version(), "cpu": cpu_model(),
           "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
           "loadavg_before": load_before, "loadavg_after": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
           "argv": sys.argv, "tasks": rows, "table": table(rows)}
    print(out["table"])
    if a.out:
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with open(a.out, "w") as f:
            json.dump(out, f, indent=2)
        print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main()
