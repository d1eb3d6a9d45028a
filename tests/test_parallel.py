"""Multi-device layouts (`gfrl_jax.parallel`) on 4 forced CPU devices, against their one-device references.

The device count is fixed when JAX starts, so each layout is trained in a fresh process (tests/parallel_worker.py)
and compared here: `parallel="seeds"` against the plain one-device run of the same members, `parallel="data"`
against the same 4-shard program emulated on one device (shards as a named vmap axis).
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from gfrl_jax import parallel as gpar
from gfrl_jax.config import DistributedConfig, TrainConfig

WORKER = os.path.join(os.path.dirname(__file__), "parallel_worker.py")
TIMEOUT_MARK = "Timeout ("  # how faulthandler.dump_traceback_later starts its dump
IDLE_S = 60  # a worker whose CPU time stops growing this long has wedged (it computes or compiles throughout)


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a process from /proc (None where /proc is missing)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class _Worker:
    """One worker process (tests/parallel_worker.py ARGS), its output in temporary files, watched for a wedge."""

    def __init__(self, args: list[str], env: dict):
        self.out, self.err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
        self.proc = subprocess.Popen([sys.executable, WORKER, *args], stdout=self.out, stderr=self.err, text=True,
                                     env=env)
        self.last_cpu, self.last_change, self.wedged = -1.0, time.time(), False
        self.deadline = time.time() + 900

    def poll(self) -> bool:
        """True once the process has ended; a worker idle for IDLE_S seconds of CPU (or past its deadline) is
        killed, as wedged unless it was the deadline."""
        if self.proc.poll() is not None:
            return True
        cpu = _cpu_seconds(self.proc.pid)
        if cpu is not None and cpu > self.last_cpu:
            self.last_cpu, self.last_change = cpu, time.time()
        if cpu is not None and time.time() - self.last_change > IDLE_S or time.time() > self.deadline:
            self.wedged = time.time() <= self.deadline
            self.proc.send_signal(signal.SIGUSR1)  # the worker's faulthandler dumps every thread's stack
            time.sleep(1)
            self.proc.kill()
            self.proc.wait()
            return True
        return False

    def result(self) -> tuple[int, str, str, bool]:
        """(returncode, stdout, stderr, wedged) of the ended process."""
        self.out.seek(0)
        self.err.seek(0)
        stdout, stderr = self.out.read(), self.err.read()
        self.out.close()
        self.err.close()
        return self.proc.returncode, stdout, stderr, self.wedged or TIMEOUT_MARK in stderr


def _run_workers(arg_lists: list[list[str]], env: dict) -> list[tuple[int, str, str, bool]]:
    """Run workers side by side (each is single-threaded: the CPU's cores share them); returns each one's
    (returncode, stdout, stderr, wedged). Where /proc is missing, a worker's own faulthandler timeout
    (TIMEOUT_MARK) tells a wedge."""
    workers = [_Worker(args, env) for args in arg_lists]
    pending = list(workers)
    while pending:
        time.sleep(2)
        pending = [w for w in pending if not w.poll()]
    return [w.result() for w in workers]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("parallel")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    # the workers set their own device flags; only the suite's optimisation level (conftest.py) goes with them
    opt = [f for f in os.environ.get("XLA_FLAGS", "").split() if f.startswith("--xla_backend_optimization_level")]
    if opt:
        env["XLA_FLAGS"] = " ".join(opt)
    code, stdout, stderr, wedged = _run_workers([[str(out), "demos"]], env)[0]  # the one dataset both use
    assert code == 0, f"demo build failed (wedged: {wedged}):\n{stdout[-3000:]}\n{stderr[-6000:]}"
    modes = ("seeds", "data")
    # Both layouts' workers run at once. XLA:CPU wedged, idle, on batched QR decompositions: the orthogonal
    # initialisers of the agent, vmapped over members and shards (gfrl_jax/agent/init.py now draws them one member
    # at a time on the CPU, which made a once-certain hang of the emulated program pass). Should a worker still
    # wedge, it exits through its faulthandler timeout or is killed once its CPU time stops growing (IDLE_S), and
    # only that case is retried, once, alone. The comparisons below are unchanged.
    outcome = dict(zip(modes, _run_workers([[str(out), mode] for mode in modes], env), strict=True))
    res = {}
    for mode in modes:
        code, stdout, stderr, wedged = outcome[mode]
        if code != 0 and wedged:
            print(f"{mode} worker wedged; retrying. Its stderr:\n{stderr[-4000:]}", file=sys.stderr)
            code, stdout, stderr, wedged = _run_workers([[str(out), mode]], env)[0]
        assert code == 0, f"{mode} worker failed (wedged: {wedged}):\n{stdout[-3000:]}\n{stderr[-6000:]}"
        with open(out / f"{mode}.json") as f:
            res[mode] = json.load(f)
    return res


def _assert_same_run(ref: dict, got: dict) -> None:
    for c, (a, b) in enumerate(zip(ref["chunks"], got["chunks"], strict=True)):
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_allclose(b[k], a[k], rtol=2e-4, atol=2e-5, err_msg=f"chunk {c + 1}: {k}")
    for a, b in zip(ref["actor"], got["actor"], strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=2e-4, atol=2e-5)


def test_seed_sharding_matches_one_device(results):
    ref, got = results["seeds"]["reference"], results["seeds"]["sharded"]
    _assert_same_run(ref, got)
    assert ref["replay_devices"] == 1 and got["replay_devices"] == 4
    assert "members" in got["replay_spec"]
    # the second chunk learned (updates ran) and members with different seeds learned different things
    loss = np.asarray(got["chunks"][1]["train/critic_loss"])
    assert np.all(np.isfinite(loss)) and loss[0] != loss[1]


def test_data_parallel_matches_emulated_shards(results):
    ref, got = results["data"]["reference"], results["data"]["sharded"]
    _assert_same_run(ref, got)
    assert got["num_shards"] == 4 and got["replay_devices"] == 4 and "data" in got["replay_spec"]
    members, shards = got["replay_shape"][:2]
    assert (members, shards) == (4, 4)
    assert got["replay_shape"][3] == 2  # each shard keeps its own 8 / 4 envs' transitions
    for leaf in got["actor"]:  # the all-reduced gradients keep every shard's parameters identical
        x = np.asarray(leaf)
        assert x.shape[:2] == (4, 4)
        np.testing.assert_array_equal(x, np.broadcast_to(x[:, :1], x.shape))
    loss = np.asarray(got["chunks"][1]["train/critic_loss"])
    assert np.all(np.isfinite(loss)) and loss[0] != loss[1]


@pytest.mark.parametrize("mode", ["seeds", "data"])
def test_sharded_checkpoint_round_trip(results, mode):
    got = results[mode]["sharded"]
    assert got["restored_step"] == 2 and got["restored_equal"] and got["restored_sharding_same"]


def test_layout_checks_name_what_to_change():
    cfg = TrainConfig(parallel="seeds", num_seeds=3)
    with pytest.raises(ValueError, match="divisible by 2"):
        gpar.check_layout(cfg, num_members=3, num_devices=2)
    gpar.check_layout(cfg, num_members=4, num_devices=2)
    cfg = TrainConfig(parallel="data", num_envs=1022)
    with pytest.raises(ValueError, match="num_envs divisible by 4"):
        gpar.check_layout(cfg, num_members=1, num_devices=4)
    with pytest.raises(ValueError, match="parallel must be one of none, seeds, data"):
        TrainConfig(parallel="pmap")
    with pytest.raises(ValueError, match="needs parallel=seeds or parallel=data"):
        TrainConfig(distributed=DistributedConfig(coordinator="10.0.0.1:1234", num_processes=2))
    with pytest.raises(ValueError, match="process_id"):
        DistributedConfig(coordinator="auto", num_processes=2, process_id=2)
    with pytest.raises(ValueError, match="JAX sees only"):
        gpar.select_devices(TrainConfig(parallel="data", num_devices=64))
