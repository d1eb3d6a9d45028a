"""An on-device circular replay buffer with DrQv2's n-step returns (GenFlowRL Sec. 3.3, SPEC.md §3).

GenFlowRL trains with DrQv2 "and its experience replay strategy": uniform sampling of n-step
(n = 3, γ = 0.99) transitions. Here thousands of envs step in lockstep, so the buffer stores one
*vector step* per slot, laid out ``[C, E, ...]`` (C = ``capacity_steps``, E = ``num_envs``), and lives
on the accelerator as a pytree, so sampling is a gather inside the compiled training loop.

n-step semantics (what ``replay_sample`` returns)
--------------------------------------------------
Let the stored steps be numbered chronologically ``j = 0 .. size−1`` (oldest to newest); physical slot
``t = (oldest + j) mod C`` with ``oldest = (insert_pos − size) mod C``.

* A start ``(j, e)`` is drawn uniformly among ``j ∈ [0, size − n]`` and ``e ∈ [0, E)``: its window
  ``j .. j+n−1`` never crosses the write head, so after wrap-around it never mixes the newest and the
  oldest data. (The newest n−1 steps are never a start; they still serve inside earlier windows.)
* ``m`` = number of steps up to and including the first step of the window with ``boundary = 1``,
  or ``n`` if there is none (1 ≤ m ≤ n).
* ``reward   = Σ_{i<m} γ^i r_{j+i}``                                  (the n-step discounted return)
* ``discount = γ^m · Π_{i<m} discount_{j+i}``                         (the bootstrap multiplier; 0 if
  the episode terminated inside the window, γ^m if it was truncated or ran on)
* ``next_obs = next_obs_{j+m−1}``                                     (the true successor, pre-reset)
* ``obs = obs_j``, ``action = action_j``.

so the critic target is ``reward + discount · V(next_obs)`` (DrQv2's ``target_Q``). A time-limit
truncation is a boundary with discount 1: the return stops there but still bootstraps from the true
final observation. While ``size < n`` (before any full window exists) the only start is ``j = 0`` and
the window is cut at the head (``m ≤ size``): still a valid, shorter TD target, and no unfilled slot
is ever read. Training normally waits for the seed frames, so this case is only a safety net.
``size`` must be ≥ 1 when sampling.

Memory
------
Per stored env step: ``2·O·s + 4·A + 4 + 4 + 1`` bytes, with ``s`` the itemsize of the observation
storage dtype (obs and next_obs), float32 action, reward and discount, and a bool boundary; see
``replay_bytes_per_step``. E.g. O = 96, A = 7: 805 B in float32, 421 B in bfloat16; a 1e6-transition
buffer (C·E = 1e6) takes 0.8 GB or 0.42 GB. Storing ``next_obs`` costs O·s per step but makes
truncation and NaN resets exact. Observations may be stored as bfloat16 / float16 (``dtype``);
sampling always returns float32.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np


@flax.struct.dataclass
class Transition:
    """One vector step of E envs, as the training loop hands it to ``replay_insert``.

    Fields: ``obs [E, O]``; ``action [E, A]``; ``reward [E]``; ``discount [E]`` (0 if the env
    terminated at this step, else 1); ``boundary [E]`` (1 if the episode ended here for any reason —
    termination, time-limit truncation or a NaN reset — so the next stored obs of that env starts a new
    episode); ``next_obs [E, O]`` (the true successor observation of this step, before any reset).
    In ``ReplayState.data`` every field carries an extra leading ``[C]`` axis.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array
    boundary: jax.Array
    next_obs: jax.Array


@flax.struct.dataclass
class NStepBatch:
    """A batch of n-step transitions for the critic target ``y = reward + discount · V(next_obs)``.

    Fields: ``obs [B, O]``; ``action [B, A]``; ``reward [B]`` (n-step discounted return
    ``Σ_{i<m} γ^i r_{t+i}``); ``discount [B]`` (``γ^m Π_{i<m} discount_{t+i}``, the bootstrap multiplier);
    ``next_obs [B, O]``. All float32.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array
    next_obs: jax.Array


@flax.struct.dataclass
class ReplayState:
    """The circular buffer: ``data`` (a ``Transition`` with leading ``[C]``), ``insert_pos`` (int32, the
    slot the next insert writes), ``size`` (int32, number of filled steps, ≤ C)."""

    data: Transition
    insert_pos: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        """C, the number of vector steps the buffer holds (static)."""
        return self.data.reward.shape[-2]


def replay_bytes_per_step(obs_size: int, action_size: int, dtype=jnp.float32) -> int:
    """Bytes that one stored env step occupies (multiply by ``capacity_steps · num_envs``)."""
    s = np.dtype(dtype).itemsize
    return 2 * obs_size * s + 4 * action_size + 4 + 4 + 1


def replay_init(capacity_steps: int, num_envs: int, obs_size: int, action_size: int, dtype=jnp.float32) -> ReplayState:
    """An empty buffer of ``capacity_steps`` vector steps of ``num_envs`` envs.

    ``dtype`` is the storage type of ``obs`` and ``next_obs`` (float32, bfloat16 or float16); actions,
    rewards and discounts are float32, boundaries bool. Slots are zero-filled; sampling never reads an
    unfilled one.
    """
    if capacity_steps < 1 or num_envs < 1 or obs_size < 1 or action_size < 1:
        raise ValueError(
            "replay_init needs positive sizes, got "
            f"capacity_steps={capacity_steps}, num_envs={num_envs}, obs_size={obs_size}, "
            f"action_size={action_size}"
        )
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"replay_init: obs storage dtype must be floating (float32/bfloat16/float16), got {dtype}")
    c, e = capacity_steps, num_envs
    data = Transition(
        obs=jnp.zeros((c, e, obs_size), dtype),
        action=jnp.zeros((c, e, action_size), jnp.float32),
        reward=jnp.zeros((c, e), jnp.float32),
        discount=jnp.zeros((c, e), jnp.float32),
        boundary=jnp.zeros((c, e), jnp.bool_),
        next_obs=jnp.zeros((c, e, obs_size), dtype),
    )
    return ReplayState(data=data, insert_pos=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def replay_insert(state: ReplayState, tr: Transition) -> ReplayState:
    """Write one vector step ``tr`` (fields ``[E, ...]``) at ``insert_pos``, overwriting the oldest step
    once the buffer is full. Values are cast to the storage dtypes (``boundary`` to bool, nonzero =
    True); a step with ``discount == 0`` is stored as a boundary even if ``tr.boundary`` says 0. Values
    must be finite: a NaN observation would poison every window that reads it, so the training loop
    replaces it before inserting. Jit with the state donated to update in place."""
    pos = state.insert_pos
    # A termination always ends the episode, whatever the caller put in `boundary`.
    tr = tr.replace(boundary=(jnp.asarray(tr.boundary) != 0) | (jnp.asarray(tr.discount) == 0))
    data = jax.tree.map(lambda buf, x: buf.at[pos].set(jnp.asarray(x).astype(buf.dtype)), state.data, tr)
    capacity = state.capacity
    return ReplayState(
        data=data,
        insert_pos=((pos + 1) % capacity).astype(jnp.int32),
        size=jnp.minimum(state.size + 1, capacity).astype(jnp.int32),
    )


def sample_indices(state: ReplayState, key: jax.Array, batch_size: int, n_step: int) -> tuple[jax.Array, jax.Array]:
    """The uniform draw behind ``replay_sample``: returns ``(t [B], e [B])`` int32, ``t`` a physical slot
    whose chronological index lies in ``[0, size − n_step]`` (``[0, 0]`` while ``size < n_step``) and ``e``
    an env. ``replay_sample(state, key, ...)`` uses exactly these indices for the same key."""
    k_t, k_e = jax.random.split(key)
    num_valid = jnp.maximum(state.size - n_step + 1, 1)
    j = jax.random.randint(k_t, (batch_size,), 0, num_valid, dtype=jnp.int32)
    num_envs = state.data.reward.shape[-1]
    e = jax.random.randint(k_e, (batch_size,), 0, num_envs, dtype=jnp.int32)
    oldest = (state.insert_pos - state.size) % state.capacity
    return ((oldest + j) % state.capacity).astype(jnp.int32), e


def nstep_gather(state: ReplayState, t: jax.Array, e: jax.Array, n_step: int, gamma: float) -> NStepBatch:
    """The n-step transitions that start at physical slots ``t [B]`` of envs ``e [B]`` (module docstring
    for the formulas). Windows are cut at the write head, so no unfilled or overwritten slot is read."""
    capacity = state.capacity
    d = state.data
    i = jnp.arange(n_step, dtype=jnp.int32)
    win = (t[:, None] + i[None, :]) % capacity  # [B, n] physical slots of the window
    ee = e[:, None]
    # Chronological index of t; a window step must lie at or before the newest stored step.
    oldest = (state.insert_pos - state.size) % capacity
    j = (t - oldest) % capacity
    stored = (j[:, None] + i[None, :]) <= (state.size - 1)
    stored = stored.at[:, 0].set(True)  # the start itself is always a sampled (stored) step
    boundary = d.boundary[win, ee]  # [B, n]
    # in_window[i]: step i is stored and no boundary lies strictly before it (step 0 always counts).
    # `stored` is a prefix along i, so the write head cuts the window like a boundary would.
    before = jnp.concatenate([jnp.zeros_like(boundary[:, :1]), boundary[:, :-1]], axis=1)
    in_window = (jnp.cumsum(before.astype(jnp.int32), axis=1) == 0) & stored
    m = jnp.sum(in_window.astype(jnp.int32), axis=1)  # [B], 1 ≤ m ≤ n
    disc_pow = jnp.asarray(gamma, jnp.float32) ** i.astype(jnp.float32)  # γ^i
    # `where`, not a 0/1 weight: slots outside the window may hold anything (0 · NaN would leak).
    reward = jnp.sum(jnp.where(in_window, disc_pow[None, :] * d.reward[win, ee], 0.0), axis=1)
    step_disc = jnp.where(in_window, jnp.asarray(gamma, jnp.float32) * d.discount[win, ee], 1.0)
    discount = jnp.prod(step_disc, axis=1)
    last = (t + m - 1) % capacity
    return NStepBatch(
        obs=d.obs[t, e].astype(jnp.float32),
        action=d.action[t, e].astype(jnp.float32),
        reward=reward,
        discount=discount,
        next_obs=d.next_obs[last, e].astype(jnp.float32),
    )


def replay_sample(state: ReplayState, key: jax.Array, batch_size: int, n_step: int, gamma: float) -> NStepBatch:
    """Draw ``batch_size`` n-step transitions uniformly (module docstring for the exact rule).

    ``batch_size`` and ``n_step`` are static; ``gamma`` may be a Python float or a traced scalar.
    Returns an ``NStepBatch`` of float32 arrays ``[B, ...]``. Requires ``size ≥ 1``.
    """
    t, e = sample_indices(state, key, batch_size, n_step)
    return nstep_gather(state, t, e, n_step, gamma)
