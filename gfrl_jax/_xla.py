"""XLA flags that must be set before JAX starts its backends (imported first by `gfrl_jax` and `envs`).

XLA:CPU's fusion emitters duplicate producers along MJX's kinematic-tree scans, so a vmapped forward pass of
the arm's 9-body chain costs ~300× more than it should (measured here: 62 ms vs 0.18 ms for 16 envs);
`--xla_cpu_use_fusion_emitters=false` turns them off. The flag only affects XLA:CPU; it is added when the
process runs on the CPU: `JAX_PLATFORMS=cpu`, or no CUDA plugin installed. It has no effect once JAX has
initialised its backends, so import `gfrl_jax` (or `envs`) before computing anything with JAX.

On the same CPU-only processes the XLA:CPU intra-op thread pool gets at least `CPU_MIN_POOL` (8) threads
(`NPROC`, which XLA reads for the pool size; one already set is left alone). jaxlib 0.10's LAPACK kernels
(`CholeskyFactorization`, used by MJX's mass-matrix factorisation and Newton solver) split a large batch into
chunks on that same pool and block a pool thread until they are done; when as many such calls run at once as the
pool has threads, every thread waits and the program hangs forever, idle. On the 2-core machine that happened
with 128 Opening envs (`gfrl build-demos` and `gfrl train`, every time; earlier also with 250+ arm envs): a `gdb`
stack showed both pool threads in `ParallelBatchMap` under `CholeskyFactorization`. With 8 threads the same
128-env Opening training runs through (2026-12-17), and env steps/s are unchanged within this machine's noise
(`experiments/benchmark.py --env-only --num-envs 64`: 1.4 k in two runs with 2 threads, 1.2 and 1.9 k with 8;
BENCHMARKS.md).
"""

from __future__ import annotations

import importlib.util
import os

CACHE_ENV = "GFRL_JAX_CACHE"
"""Environment variable naming the persistent compilation cache folder of the `gfrl` command ("off" disables it)."""
DEFAULT_CACHE = os.path.join("~", ".cache", "gfrl_jax", "xla")

CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"
CPU_MIN_POOL = 8
"""Fewest XLA:CPU intra-op threads a CPU-only process gets (module docstring)."""


def _cpu_only() -> bool:
    platforms = os.environ.get("JAX_PLATFORMS", "")
    if platforms:
        return platforms.split(",")[0].strip() == "cpu"
    return not any(importlib.util.find_spec(m) for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin"))


def _add_xla_flag(flag: str) -> None:
    """Appends ``flag`` (``--name=value``) to ``XLA_FLAGS`` unless the variable already sets ``name``."""
    flags = os.environ.get("XLA_FLAGS", "")
    if flag.split("=")[0].lstrip("-") not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + flag).strip()


def apply_cpu_flags() -> None:
    if not _cpu_only():
        return
    _add_xla_flag(CPU_FLAG)
    if not os.environ.get("NPROC"):
        os.environ["NPROC"] = str(max(CPU_MIN_POOL, os.cpu_count() or 1))


DETERMINISTIC_ENV = "GFRL_JAX_DETERMINISTIC"
"""Environment variable: "1" asks XLA:GPU for run-to-run reproducible results (:func:`apply_gpu_flags`)."""
GPU_DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"


def apply_gpu_flags() -> None:
    """With ``GFRL_JAX_DETERMINISTIC=1`` in a process that may run on a GPU, adds XLA's
    ``--xla_gpu_deterministic_ops=true`` to ``XLA_FLAGS`` (one the user set is left alone).

    Why: the CPU is bit-reproducible given a seed, the GPU is not by default. On an H100 (2026-12-23,
    BENCHMARKS.md "Training the flow generator") two builds of the same 2048 Pouring resets with the same seed and
    the same compiled executables solved 2046 and 2047 of them: MJX's contact and constraint sums are scatter-adds,
    which XLA:GPU runs with atomics in whatever order the threads arrive. The flag makes XLA:GPU choose
    deterministic algorithms (sorted scatters, no atomics), at a speed cost not yet measured here. Like the CPU
    flags it must be set before JAX starts its backends: import `gfrl_jax` (or `envs`) first."""
    if os.environ.get(DETERMINISTIC_ENV, "") not in ("1", "true"):
        return
    if _cpu_only():
        return
    _add_xla_flag(GPU_DETERMINISTIC_FLAG)


def enable_compile_cache(path: str | None = None) -> str:
    """Turn on JAX's persistent compilation cache, so a second run of the same program loads its executables
    instead of compiling them again (the H100 run's training chunk and evaluation take minutes to compile).

    `path` defaults to `$GFRL_JAX_CACHE`, else `~/.cache/gfrl_jax/xla`; "off" (or "") leaves the cache off.
    Only programs that took ≥ 1 s to compile are stored. Returns the folder used ("" when off). The `gfrl`
    command calls this before it compiles anything; Python users may call `gfrl_jax.enable_compile_cache()`.
    """
    import jax

    if path is None:
        path = os.environ.get(CACHE_ENV, DEFAULT_CACHE)
    if path in ("", "off"):
        return ""
    path = os.path.expanduser(path)
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


apply_cpu_flags()
apply_gpu_flags()
