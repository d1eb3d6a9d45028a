"""The DLS IK's linear solve: `envs.ik.spd_solve` (unrolled Cholesky) against `jnp.linalg.solve` (LU custom call).

Times both, jitted and vmapped over B systems `(J Jᵀ + λ² I) x = e` with random `J [6, 7]` (λ = 0.05, as
`envs.ik.dls_ik`), after one compile call: the median of `--repeats` calls. Reports their error against float64
NumPy, relative to each solution's largest entry.

    python experiments/spd_solve_speed.py --batch 1024 4096 16384
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import tyro

import envs  # noqa: F401  (sets the CPU process settings before JAX starts)
from envs.ik import spd_solve


@dataclasses.dataclass(frozen=True)
class Args:
    batch: tuple[int, ...] = (1024, 4096, 16384)
    repeats: int = 20
    out: str = ""


def _median_s(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(args: Args) -> list[dict]:
    solvers = {"spd_solve": jax.jit(jax.vmap(spd_solve)), "jnp.linalg.solve": jax.jit(jax.vmap(jnp.linalg.solve))}
    rows = []
    for b in args.batch:
        jac = jax.random.normal(jax.random.PRNGKey(b), (b, 6, 7))
        a = jac @ jnp.swapaxes(jac, -1, -2) + 0.05**2 * jnp.eye(6)
        e = jax.random.normal(jax.random.PRNGKey(b + 1), (b, 6))
        want = np.linalg.solve(np.asarray(a, np.float64), np.asarray(e, np.float64)[..., None])[..., 0]
        for name, fn in solvers.items():
            got = np.asarray(fn(a, e), np.float64)
            err = float(np.max(np.abs(got - want) / np.abs(want).max(-1, keepdims=True)))
            rows.append({"batch": b, "solver": name, "ms": 1e3 * _median_s(fn, a, e, repeats=args.repeats),
                         "max_rel_err": err})
    device = jax.devices()[0].device_kind
    print("| device | systems | solver | ms per call | max relative error |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {device} | {r['batch']} | `{r['solver']}` | {r['ms']:.3f} | {r['max_rel_err']:.1e} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": device, "date": time.strftime("%Y-%m-%d"), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main(tyro.cli(Args))
