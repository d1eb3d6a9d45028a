"""XLA flags that must be set before JAX starts its backends (imported first by `gfrl_jax` and `envs`).

XLA:CPU's fusion emitters duplicate producers along MJX's kinematic-tree scans, so a vmapped forward pass of
the arm's 9-body chain costs ~300× more than it should (measured here: 62 ms vs 0.18 ms for 16 envs);
`--xla_cpu_use_fusion_emitters=false` turns them off. The flag only affects XLA:CPU; it is added when the
process runs on the CPU: `JAX_PLATFORMS=cpu`, or no CUDA plugin installed. It has no effect once JAX has
initialised its backends, so import `gfrl_jax` (or `envs`) before computing anything with JAX.
"""

from __future__ import annotations

import importlib.util
import os

CACHE_ENV = "GFRL_JAX_CACHE"
"""Environment variable naming the persistent compilation cache folder of the `gfrl` command ("off" disables it)."""
DEFAULT_CACHE = os.path.join("~", ".cache", "gfrl_jax", "xla")

CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _cpu_only() -> bool:
    platforms = os.environ.get("JAX_PLATFORMS", "")
    if platforms:
        return platforms.split(",")[0].strip() == "cpu"
    return not any(importlib.util.find_spec(m) for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin"))


def apply_cpu_flags() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if _cpu_only() and "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + CPU_FLAG).strip()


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
