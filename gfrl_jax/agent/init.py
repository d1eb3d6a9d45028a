"""Weight initialisers shared by the agent's networks.

:func:`orthogonal` is Flax's orthogonal initialiser (a QR decomposition of a Gaussian matrix), made safe to
`vmap` on XLA:CPU. There, a program that runs several *batched* QR decompositions at once (the initialisation
of a DrQv2 agent, vmapped over a run's members) wedges forever in XLA:CPU's runtime: measured on the 2-core CPU
(jax 0.10.2), eight orthogonal 128 × 128 initialisers in one jitted program, vmapped over 2 members, never
finish, while 4 of them, or 8 unbatched, or 8 batched 32 × 32 ones finish in a second. So on the CPU a batch of
initialisations runs one member after another (`lax.map`, via `jax.custom_batching.custom_vmap`), each an
unbatched QR: the same numbers as the batched call. Other backends keep the batched QR.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


def orthogonal(scale: float = 1.0) -> Any:
    """Flax's ``nn.initializers.orthogonal(scale)``; under `vmap` on the CPU, one draw after another."""
    base = nn.initializers.orthogonal(scale=scale)

    def init(key: jax.Array, shape: tuple[int, ...], dtype: Any = jnp.float32) -> jax.Array:
        if jax.default_backend() != "cpu":
            return base(key, shape, dtype)

        @jax.custom_batching.custom_vmap
        def draw(k):
            return base(k, shape, dtype)

        @draw.def_vmap
        def _one_at_a_time(axis_size, in_batched, k):
            if not in_batched[0]:
                return draw(k), False
            return jax.lax.map(draw, k), True

        return draw(key)

    return init
