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


apply_cpu_flags()
