"""Run-axis sharding over forced host devices, and a two-process (multi-host) cluster on the CPU.

The device count must be forced before JAX is imported, so every check runs in a subprocess
(``tests/sharding_worker.py``); the test passes when the subprocess asserts pass.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from experiments import distributed, runner
from tests import toy_trainer as toy

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "tests" / "sharding_worker.py"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.pop("XLA_FLAGS", None)
    env.update(JAX_PLATFORMS="cpu", PE_JAX_DISTRIBUTED="1", **extra)
    return env


def _run_worker(*args: str, timeout: float = 120) -> str:
    proc = subprocess.run(
        [sys.executable, str(WORKER), *args],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def test_toy_sharded_bitwise_equal_unsharded_4_devices():
    """4 and 6 runs on 4 devices: equal bits to one device and to plain jit(vmap); placement."""
    out = _run_worker("4", "toy", "toy_placement")
    assert "ok toy" in out and "ok toy_placement" in out


# a subprocess with 4 forced CPU devices: slow tier
@pytest.mark.slow
def test_tabular_sharded_bitwise_equal_unsharded_4_devices():
    """The real tabular trainer: 6 runs (not a multiple of 4) sharded == unsharded, bitwise;
    state, metrics and final metrics split over the 4 devices."""
    pytest.importorskip("pe_jax.imgep")
    out = _run_worker("4", "tabular", timeout=240)
    assert "ok tabular" in out


@pytest.mark.slow
def test_tabular_sharded_full_4_devices():
    """Tabular trainer: chunked, 6 and 4 runs, one device, each run alone; placement."""
    pytest.importorskip("pe_jax.imgep")
    out = _run_worker("4", "tabular_full", timeout=900)
    assert "ok tabular_full" in out


@pytest.mark.slow
def test_deep_sharded_placement_2_devices():
    """DDPG + HER (FetchReach on MJX, tiny networks): 3 runs on 2 devices placed as claimed,
    every metric of the unsharded run's shape and finite (not its bits: the partitioned
    program rounds otherwise, see sharding_worker.check_plan_against_reference); on the C
    engine the sweep keeps a deep arm on one of the 2 devices."""
    pytest.importorskip("pe_jax.imgep_deep")
    out = _run_worker("2", "deep", "deep_c_mesh", timeout=1800)
    assert "ok deep" in out and "ok deep_c_mesh" in out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_process_cluster_each_host_writes_its_own_runs(tmp_path):
    """Two processes × 2 CPU devices joined by jax.distributed: each host returns exactly its
    own runs (local_runs), and the merged results equal a single-process run bit for bit."""
    port = _free_port()
    procs = []
    for pid in range(2):
        env = _env(
            JAX_COORDINATOR_ADDRESS=f"localhost:{port}",
            JAX_NUM_PROCESSES="2",
            JAX_PROCESS_ID=str(pid),
        )
        procs.append(
            subprocess.Popen(
                [sys.executable, str(WORKER), "2", "multihost", str(tmp_path / f"h{pid}.npz")],
                cwd=ROOT,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        )
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=120)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert all(p.returncode == 0 for p in procs), "\n".join(logs)
    parts = [dict(np.load(tmp_path / f"h{pid}.npz")) for pid in range(2)]
    assert [int(p["n_devices"]) for p in parts] == [4, 4]
    # 7 runs padded to 8 over 4 devices in host order: host 0 owns 0..3, host 1 owns 4..6
    np.testing.assert_array_equal(parts[0]["run_index"], [0, 1, 2, 3])
    np.testing.assert_array_equal(parts[1]["run_index"], [4, 5, 6])
    merged = distributed.merge_host_results(parts)
    configs = toy.make_configs(7)
    keys = jax.random.split(jax.random.key(11), 7)
    single = runner.run_arm(configs, keys, trainer=toy)
    for name, value in single.items():
        assert merged[name].shape == value.shape, name
        np.testing.assert_array_equal(merged[name], value, err_msg=name)
