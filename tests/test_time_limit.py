"""Bounded calls and device placement of the sweep: ``--time-limit`` stops a running arm at a
checkpoint (resumed bit for bit by the next call) and starts no arm past the limit;
``--tabular-device`` puts the gridworld arms on one host CPU device, also where the process's
default devices are GPUs (faked here: CI has no GPU).
"""

from __future__ import annotations

import time

import jax
import numpy as np
import pytest

import pe_jax
from experiments import arms as A
from experiments import checkpoint as C
from experiments import results as R
from experiments import runner
from experiments import sweep as S
from tests import toy_trainer as toy
from tests.test_checkpoint import Walk, _assert_same, _walk_cfgs, walk_config


def arms_start_in_time(monkeypatch) -> None:
    """The sweep's check before each arm (``experiments.arms``' clock) runs 1000 s behind, so a
    deadline just ahead is reached during the arm however long the process took to get there
    (under load, more than a millisecond), and the runner's clock stops it after a chunk."""
    import types

    clock = types.SimpleNamespace(
        monotonic=lambda: time.monotonic() - 1000.0,
        perf_counter=time.perf_counter,
        process_time=time.process_time,
    )
    monkeypatch.setattr(A, "time", clock)


def test_runner_stops_at_its_deadline_saved_and_resumes_bitwise(tmp_path):
    configs = toy.make_configs(3, num_evals=6, steps_per_eval=7)
    keys = jax.random.split(jax.random.key(5), 3)
    ref = runner.run_arm(configs, keys, trainer=toy, chunk_evals=1)
    path = tmp_path / "arm.npz.ckpt"
    # a deadline already passed: the first chunk runs, is saved although every_s has not
    # elapsed, and the run stops
    ck = C.ArmCheckpoint(path, every_s=3600.0, deadline=time.monotonic())
    with pytest.raises(C.TimeLimit, match="stopped at 1/6 evaluations"):
        runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)
    assert C.peek(path) == (1, 6) and ck.saves == 1
    # the next call resumes; a deadline far away never stops it
    ck2 = C.ArmCheckpoint(path, every_s=3600.0, deadline=time.monotonic() + 3600.0)
    out = runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck2)
    assert ck2.resumed_from == 1 and ck2.saves == 0
    _assert_same(out, ref)


def test_deadline_is_judged_by_the_last_chunk(tmp_path, monkeypatch):
    """Stop when another chunk as long as the last would end past the deadline, not before."""
    ck = C.ArmCheckpoint(tmp_path / "a.ckpt", deadline=100.0)
    monkeypatch.setattr(runner.time, "monotonic", lambda: 90.0)
    assert not runner._past_deadline(ck, 9.0)
    assert runner._past_deadline(ck, 11.0)
    assert not runner._past_deadline(C.ArmCheckpoint(tmp_path / "b.ckpt"), 1e9)


def test_the_first_chunks_compilation_is_not_taken_for_the_next_chunk(tmp_path, monkeypatch):
    """The first chunk of a process compiles the program: judged by its whole time, a run
    stopped a chunk (or more) before its deadline."""
    configs = toy.make_configs(2, num_evals=6, steps_per_eval=3)
    keys = jax.random.split(jax.random.key(1), 2)
    clock, compiled, calls = [1000.0], [0.0], [0]
    real_chunk = runner.run_chunk

    def chunk(plan, state, n):
        out = real_chunk(plan, state, n)
        calls[0] += 1
        clock[0] += 10.0 if calls[0] == 1 else 2.0  # the first: 8 s compiling, 2 s running
        compiled[0] += 8.0 if calls[0] == 1 else 0.0
        return out

    monkeypatch.setattr(runner, "run_chunk", chunk)
    monkeypatch.setattr(runner.time, "monotonic", lambda: clock[0])
    monkeypatch.setattr(runner, "compile_seconds", lambda: compiled[0])
    ck = C.ArmCheckpoint(tmp_path / "c.ckpt", every_s=3600.0, deadline=1000.0 + 15.0)
    # after 1 chunk: 1010 + 2 s; after 2: 1012 + 2; after 3: 1014 + 2 > 1015: stop there
    with pytest.raises(C.TimeLimit, match="stopped at 3/6 evaluations"):
        runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)


def walk_sweep(arms, out, logs, **kw):
    """``run_sweep`` of the walk arms (tests/test_checkpoint.py), lines into ``logs``."""
    return S.run_sweep(
        arms,
        out,
        make_config=walk_config,
        run_arm=lambda c, k, **a: runner.run_arm(c, k, trainer=Walk, **a),
        progress=False,
        log=logs.append,
        **kw,
    )


def _run_sweep(arms, out, logs, **kw):
    return walk_sweep(arms, out, logs, checkpoint_every_s=3600.0, **kw)


def test_sweep_stops_at_the_limit_and_the_next_call_finishes_bitwise(tmp_path, monkeypatch):
    arms = S.expand(_walk_cfgs(tmp_path))  # two arms of 10 evaluations
    ref_out, out = tmp_path / "ref", tmp_path / "res"
    _run_sweep(arms, ref_out, [])
    logs = []
    # past the deadline before the first arm: nothing starts, nothing is written
    with pytest.raises(C.TimeLimit, match="not started"):
        _run_sweep(arms, out, logs, deadline=time.monotonic() - 1.0)
    assert not any(out.rglob("*.npz*"))
    # a deadline reached during the first arm: it stops after a chunk, checkpointed
    with monkeypatch.context() as m, pytest.raises(C.TimeLimit):
        arms_start_in_time(m)
        _run_sweep(arms, out, logs, deadline=time.monotonic() + 1e-3)
    ckpt = C.path_for(arms[0].path(out))
    done, total = C.peek(ckpt)
    assert 1 <= done < total == 10 and not arms[0].path(out).exists()
    assert logs[-1] == (
        f"[time limit] {arms[0].name}: stopped, checkpoint at {done}/{total} evaluations kept "
        f"({ckpt})"
    )
    # the next calls carry on until every arm is done, each as the uninterrupted sweep's
    for _ in range(40):
        try:
            _run_sweep(arms, out, logs, deadline=time.monotonic() + 0.2)
            break
        except C.TimeLimit:
            continue
    else:
        pytest.fail("the sweep did not finish in 40 bounded calls")
    for arm in arms:
        _assert_same(R.load(arm.path(out)).arrays, R.load(arm.path(ref_out)).arrays)
        assert not C.path_for(arm.path(out)).exists()
    first = R.load(arms[0].path(out)).meta
    assert first["resumed_from"] >= done and len(first["wall_time_parts_s"]) >= 2


def test_cli_time_limit_and_tabular_device_options():
    args = S.parse_args(["--time-limit", "500"])
    assert args.time_limit == 500.0 and args.tabular_device == "cpu"
    assert S.parse_args(["--tabular-device", "default"]).tabular_device == "default"
    for bad in (
        ["--time-limit", "0"],
        ["--time-limit", "-5"],
        ["--time-limit", "nan"],
        ["--time-limit", "inf"],
        ["--time-limit", "60", "--no-checkpoint"],
        ["--tabular-device", "tpu"],
    ):
        with pytest.raises(SystemExit):
            S.parse_args(bad)


class _FakeGpu:
    platform = "gpu"
    device_kind = "fake GPU"
    id = 0


@pytest.fixture
def tabular_configs():
    return [
        pe_jax.config("MiniGrid-LavaGapS5-v0", total_steps=40, eval_every=20, layout_seed=s)
        for s in range(2)
    ]


def test_gridworld_arms_go_to_the_host_cpu_beside_a_gpu(monkeypatch, tabular_configs):
    monkeypatch.setattr(A.distributed, "global_devices", lambda: [_FakeGpu()])
    mesh = A.arm_mesh(tabular_configs)
    assert mesh is not None and mesh.axis_names == ("runs",)
    assert [d.platform for d in mesh.devices.flat] == ["cpu"]
    assert A.arm_mesh(tabular_configs, "default") is None  # kept on the default devices
    deep = [pe_jax.config("FetchReach-v4", total_steps=100, eval_every=50)]
    assert A.arm_mesh(deep) is None  # deep arms keep the GPU
    with pytest.raises(ValueError, match="tabular_device must be one of"):
        A.arm_mesh(tabular_configs, "tpu")


def test_gridworld_arm_on_one_cpu_device_keeps_the_default_mesh(tabular_configs):
    if len(jax.devices()) != 1:
        pytest.skip("needs a process with one CPU device")
    assert A.arm_mesh(tabular_configs) is None


def test_gridworld_arm_placed_on_the_cpu_mesh_gives_the_default_results(tabular_configs):
    """The placement changes where the arm runs, not what it computes (one CPU device here)."""
    keys = jax.random.split(jax.random.key(0), 2)
    cpu = jax.sharding.Mesh(np.array(jax.devices("cpu")[:1]), ("runs",))
    a = runner.run_arm(tabular_configs, keys, mesh=cpu)
    b = runner.run_arm(tabular_configs, keys)
    _assert_same(a, b)


def test_a_parts_share_of_the_sweep_work_is_its_runs():
    """The sweep's ETA of a part (``--shard``) counts the part's runs, not the arm's: a part
    worker said "sweep about 2 h left" for an arm of about 10 min."""
    (arm,) = [a for a in S.expand(S.load_configs(), ["go_phase"], smoke=True)
              if a.task == "PointUMaze-v1" and a.arm == "pe_on"]  # fmt: skip
    whole = A._work(arm, S.default_make_config)
    assert whole > 0
    assert A._work(arm, S.default_make_config, (0, arm.n_runs)) == whole / arm.n_runs
