"""The CPU process settings of `gfrl_jax._xla`: importing the package gives XLA:CPU's intra-op pool enough threads
that batched LAPACK calls running at once cannot wait on each other forever.

jaxlib 0.10's batched Cholesky splits a large batch into chunks on the intra-op pool and blocks a pool thread until
they finish; as many independent such calls as the pool has threads leave no thread to run the chunks. The program
below (four independent Choleskys of 4096 8 × 8 matrices in one jit) hangs idle here with `NPROC=2`, the pool a
2-core machine gets by default, and runs in well under a second with the package's default. Each case runs in a
fresh interpreter (the pool is sized when JAX starts its CPU backend), under a timeout. Last, the GPU
determinism switch (`GFRL_JAX_DETERMINISTIC`) adds its XLA flag only where asked and only off the CPU.
"""

import os
import subprocess
import sys

PROGRAM = """
import os
import gfrl_jax  # noqa: F401  (sets the CPU process settings)
import jax
import jax.numpy as jnp

a = jax.random.normal(jax.random.PRNGKey(0), (4096, 8, 8))
a = a @ jnp.swapaxes(a, -1, -2) + 8.0 * jnp.eye(8)
f = jax.jit(lambda a: sum(jnp.linalg.cholesky(a * (1.0 + i)).sum() for i in range(4)))
for _ in range(20):
    jax.block_until_ready(f(a))
print("pool", os.environ["NPROC"])
"""


def _run(env_nproc: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "NPROC"}
    env["JAX_PLATFORMS"] = "cpu"
    if env_nproc is not None:
        env["NPROC"] = env_nproc
    return subprocess.run([sys.executable, "-c", PROGRAM], env=env, capture_output=True, text=True, timeout=240)


def test_default_pool_runs_concurrent_batched_choleskys():
    out = _run(None)
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.split("pool")[-1]) >= 8


def test_a_pool_size_the_user_sets_is_kept():
    out = _run("12")
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("pool")[-1].strip() == "12"


def test_deterministic_switch_adds_the_gpu_flag_only_where_asked(monkeypatch):
    from gfrl_jax import _xla

    def flags_after(platforms: str, switch: str | None, flags: str = "--xla_foo=1") -> str:
        monkeypatch.setenv("JAX_PLATFORMS", platforms)
        monkeypatch.setenv("XLA_FLAGS", flags)
        if switch is None:
            monkeypatch.delenv(_xla.DETERMINISTIC_ENV, raising=False)
        else:
            monkeypatch.setenv(_xla.DETERMINISTIC_ENV, switch)
        _xla.apply_gpu_flags()
        return os.environ["XLA_FLAGS"]

    assert flags_after("cuda", "1") == "--xla_foo=1 " + _xla.GPU_DETERMINISTIC_FLAG
    assert flags_after("cuda", "1", "") == _xla.GPU_DETERMINISTIC_FLAG
    assert flags_after("cuda", None) == "--xla_foo=1"  # off unless asked
    assert flags_after("cuda", "0") == "--xla_foo=1"
    assert flags_after("cpu", "1") == "--xla_foo=1"  # the CPU needs none
    mine = "--xla_gpu_deterministic_ops=false"
    assert flags_after("cuda", "1", mine) == mine  # the user's own setting wins
