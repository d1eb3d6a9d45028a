"""Spreading a training run over the devices of one host (or several): seed sweeps and data parallelism.

A run's members (seeds × swept values) are one vmapped program (`gfrl_jax.run`). With several devices,
`TrainConfig.parallel` picks how that program is laid out, using JAX's own SPMD machinery (`jax.shard_map`
over a `jax.sharding.Mesh`), so the same `gfrl train` command runs on one GPU, on the 8 GPUs of one host, or on
several hosts after `jax.distributed.initialize`:

- ``none``: everything on the first device.
- ``seeds``: the member axis `[M]` is sharded over the mesh axis ``"members"``; every device trains `M / n` whole
  members, with no communication between devices (M must be divisible by n).
- ``data``: every member is split into `n` *shards* (`gfrl_jax.train.make_trainer` with `num_shards = n`), one
  per device: `num_envs / n` envs and their own replay buffer, `batch_size / n` transitions per update,
  `eval_episodes / n` evaluation episodes; gradients, RND moments and metrics are averaged over the mesh axis
  ``"data"`` (`lax.pmean`, an all-reduce per update). Runner states carry a shard axis, `[M, n, ...]`; the
  parameters are equal along it.

The data layout can also run on a single device (`Layout.emulate`, built by `run.program(..., emulate_shards=n)`):
the shard axis is then a named `vmap` axis instead of a mesh axis, and the collectives reduce over it. It computes
the same thing as `n` devices up to floating-point order, which is how the tests check the sharded program
(`tests/test_parallel.py`).

The compiled functions keep the signatures of the one-device program: `init(keys [M], hps [M]) -> runner`,
`chunk(runner, hps) -> (runner, metrics [M])`, `evaluate(params, keys [M], hps [M]) -> metrics [M]`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding

from gfrl_jax.config import DistributedConfig, TrainConfig

DATA_AXIS = "data"
MEMBER_AXIS = "members"


def initialize_distributed(dcfg: DistributedConfig) -> None:
    """`jax.distributed.initialize` for a multi-host run (no-op for one host or if already initialised).

    Must run before anything touches a JAX backend. ``coordinator="auto"`` lets JAX detect the cluster."""
    if not dcfg.enabled or jax.distributed.is_initialized():
        return
    if dcfg.coordinator == "auto":
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(dcfg.coordinator, dcfg.num_processes, dcfg.process_id)


def is_primary() -> bool:
    """True on the process that writes the run folder's logs (process 0)."""
    return jax.process_index() == 0


def select_devices(cfg: TrainConfig) -> list[jax.Device]:
    """The devices a run uses: the first one for parallel=none, else the first `num_devices` (0: all)."""
    devices = jax.devices()
    if cfg.parallel == "none":
        return devices[:1]
    n = cfg.num_devices or len(devices)
    if n > len(devices):
        raise ValueError(f"num_devices={n} but JAX sees only {len(devices)} device(s): {devices}")
    return devices[:n]


def check_layout(cfg: TrainConfig, num_members: int, num_devices: int) -> None:
    """Raise a ValueError naming what to change if the run cannot be split over `num_devices` devices."""
    if cfg.parallel == "seeds" and num_members % num_devices:
        raise ValueError(
            f"parallel=seeds over {num_devices} devices needs the number of members (num_seeds × swept values = "
            f"{num_members}) to be divisible by {num_devices}; change --num-seeds/--sweep or --num-devices"
        )
    if cfg.parallel == "data":
        check_data_split(cfg, num_devices, "devices")


def check_data_split(cfg: TrainConfig, num_shards: int, what: str = "shards") -> None:
    """Raise a ValueError unless every member's envs, update batch and eval episodes split into `num_shards`."""
    for name in ("num_envs", "batch_size", "eval_episodes"):
        if getattr(cfg, name) % num_shards:
            raise ValueError(f"parallel=data over {num_shards} {what} needs {name} divisible by {num_shards}, "
                             f"got {getattr(cfg, name)}")


class Layout(NamedTuple):
    """Where a run's arrays live: `mode` (none | seeds | data), `num_shards` (data shards per member; 1 unless
    mode is data) and the `mesh` (None: one device)."""

    mode: str
    num_shards: int
    mesh: Mesh | None

    @property
    def emulate(self) -> bool:
        """Data shards as a named vmap axis on one device (no mesh)."""
        return self.mode == "data" and self.mesh is None

    def sharding(self, ndim: int) -> jax.sharding.Sharding:
        """Sharding of a runner leaf with `ndim` dimensions (leading `[M]`, or `[M, n]` for data)."""
        if self.mesh is None:
            return SingleDeviceSharding(jax.devices()[0])
        if self.mode == "seeds":
            return NamedSharding(self.mesh, PartitionSpec(MEMBER_AXIS))
        return NamedSharding(self.mesh, PartitionSpec(None, DATA_AXIS) if ndim >= 2 else PartitionSpec())

    def place(self, tree: Any) -> Any:
        """Commit a runner-like pytree to this layout's devices (so a restored state reuses the compiled chunk)."""
        return jax.tree_util.tree_map(lambda x: jax.device_put(x, self.sharding(np.ndim(x))), tree)

    def to_host(self, tree: Any) -> Any:
        """NumPy copy of a pytree of device arrays, gathered from every process on a multi-host run."""
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            return multihost_utils.process_allgather(tree, tiled=True)
        return jax.device_get(tree)

    def member_params(self, params: Any, member: int) -> Any:
        """One member's parameters out of the runner's (dropping the shard axis of the data layout)."""
        if self.num_shards > 1:
            return jax.tree_util.tree_map(lambda x: x[member, 0], params)
        return jax.tree_util.tree_map(lambda x: x[member], params)


def make_layout(cfg: TrainConfig, num_members: int, emulate_shards: int = 0) -> Layout:
    """The layout of a run; `emulate_shards = n > 0` gives the data layout with `n` shards on one device."""
    if emulate_shards:
        return Layout("data", emulate_shards, None)
    devices = select_devices(cfg)
    check_layout(cfg, num_members, len(devices))
    if cfg.parallel == "none":
        return Layout("none", 1, None)
    axis = MEMBER_AXIS if cfg.parallel == "seeds" else DATA_AXIS
    mesh = Mesh(np.asarray(devices), (axis,))
    return Layout(cfg.parallel, len(devices) if cfg.parallel == "data" else 1, mesh)


def _shard_map(fn: Callable, mesh: Mesh, spec: PartitionSpec, num_in: int) -> Callable:
    return jax.shard_map(fn, mesh=mesh, in_specs=(spec,) * num_in, out_specs=spec, check_vma=False)


def _broadcast_shards(tree: Any, n: int) -> Any:
    """`[M, ...] -> [M, n, ...]`: every shard of a member starts from the member's key / hyperparameters."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x[:, None], (x.shape[0], n) + x.shape[1:]), tree)


def _first_shard(tree: Any) -> Any:
    """`[M, n] -> [M]` for metrics, which the collectives made equal along the shard axis."""
    return jax.tree_util.tree_map(lambda x: x[:, 0], tree)


def compile_program(layout: Layout, init: Callable, chunk: Callable, evaluate: Callable) -> tuple[Callable, ...]:
    """Jitted `(init, chunk, evaluate)` over all members for `layout`, from one member's (or shard's) functions.

    `chunk` donates the runner. For the data layout the shard functions must use collectives over
    `DATA_AXIS` (`make_trainer(..., num_shards=n, data_axis=DATA_AXIS)`)."""
    if layout.mode == "none":
        return (jax.jit(jax.vmap(init)), jax.jit(jax.vmap(chunk), donate_argnums=0), jax.jit(jax.vmap(evaluate)))
    if layout.mode == "seeds":
        spec = PartitionSpec(MEMBER_AXIS)
        return (
            jax.jit(_shard_map(jax.vmap(init), layout.mesh, spec, 2)),
            jax.jit(_shard_map(jax.vmap(chunk), layout.mesh, spec, 2), donate_argnums=0),
            jax.jit(_shard_map(jax.vmap(evaluate), layout.mesh, spec, 3)),
        )
    n = layout.num_shards

    def over_shards(fn: Callable, num_in: int) -> Callable:
        if layout.emulate:  # one device: the shard axis is a named vmap axis
            return jax.vmap(jax.vmap(fn, axis_name=DATA_AXIS))

        def local(*args):  # one shard per device; this device's blocks are [M, 1, ...]
            out = jax.vmap(fn)(*jax.tree_util.tree_map(lambda x: x[:, 0], args))
            return jax.tree_util.tree_map(lambda x: x[:, None], out)

        return _shard_map(local, layout.mesh, PartitionSpec(None, DATA_AXIS), num_in)

    s_init, s_chunk, s_eval = over_shards(init, 2), over_shards(chunk, 2), over_shards(evaluate, 3)

    def v_init(keys, hps):
        return s_init(_broadcast_shards(keys, n), _broadcast_shards(hps, n))

    def v_chunk(runner, hps):
        runner, metrics = s_chunk(runner, _broadcast_shards(hps, n))
        return runner, _first_shard(metrics)

    def v_eval(params, keys, hps):
        return _first_shard(s_eval(params, _broadcast_shards(keys, n), _broadcast_shards(hps, n)))

    return jax.jit(v_init), jax.jit(v_chunk, donate_argnums=0), jax.jit(v_eval)
