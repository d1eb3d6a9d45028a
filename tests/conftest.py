"""Shared test setup: CPU, a persistent compilation cache shared by the tests of one session."""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "osmesa")

import jax  # noqa: E402
import pytest  # noqa: E402

import gfrl_jax  # noqa: E402,F401  (sets the CPU XLA flags before any test computes)

_CACHE = os.environ.get("GFRL_TEST_JAX_CACHE", os.path.join(tempfile.gettempdir(), "gfrl_jax_test_cache"))
os.environ["GFRL_JAX_CACHE"] = _CACHE  # the `gfrl` command's own cache (`gfrl_jax.enable_compile_cache`): the same
gfrl_jax.enable_compile_cache(_CACHE)


SLOW_FIRST = ("test_parallel.py",)  # minutes in a subprocess: started first, so the other xdist worker overlaps it


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: item.path.name not in SLOW_FIRST)  # stable: the rest keep their order
    if any(d.platform == "gpu" for d in jax.devices()):
        return
    skip = pytest.mark.skip(reason="needs a GPU")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
