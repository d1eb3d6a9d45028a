"""One on-device episode of a policy in an env: the loop shared by demo building, rendering and expert measurement."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


def episode(env, policy: Callable, key: jax.Array, record: Callable[[Any], Any] | None = None) -> tuple[Any, Any]:
    """Reset from ``key`` and run ``env.episode_length`` steps of ``policy(state, key) -> action``; pure, jittable.

    Args:
      env: a brax-style env (``reset``, ``step``, ``episode_length``).
      policy: ``policy(state, key) -> action``.
      key: PRNG key; split into the reset key and the policy's per-step keys.
      record: ``record(state) -> pytree`` taken at every frame, the reset included (None: nothing recorded).

    Returns:
      ``(final_state, records)`` with every leaf of ``records`` stacked to ``[T + 1, ...]`` (frame 0 = the reset;
      None without ``record``).
    """
    k_reset, k_pol = jax.random.split(key)
    return episode_from(env, policy, env.reset(k_reset), k_pol, record)


def episode_from(env, policy: Callable, state: Any, key: jax.Array,
                 record: Callable[[Any], Any] | None = None) -> tuple[Any, Any]:
    """:func:`episode` from a given reset ``state`` (e.g. ``env.reset_to`` of an explicit initial state), the
    policy's per-step keys split from ``key``; the same ``(final_state, records)``."""

    def body(s, k):
        s = env.step(s, policy(s, k))
        return s, (record(s) if record is not None else None)

    first = record(state) if record is not None else None
    state, rest = jax.lax.scan(body, state, jax.random.split(key, env.episode_length))
    if record is None:
        return state, None
    return state, jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, rest)
