"""``python -m experiments.sweep --workers N``: arms shared among pinned sweep processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiments import placement as P
from experiments import results as R
from experiments import sweep as S
from experiments import workers as W

ROOT = Path(__file__).resolve().parents[1]
TWO_CPUS = hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2


def _finished(monkeypatch, finished) -> None:
    """``finished(arm, out, shard)`` as what the sweep and its placement read from disk."""
    monkeypatch.setattr(S, "finished_on_disk", finished)
    monkeypatch.setattr(P, "finished_on_disk", finished)


def test_split_cpus_shares_them_evenly_and_refuses_too_many_workers():
    assert W.split_cpus(range(16), 3) == [list(range(6)), list(range(6, 11)), list(range(11, 16))]
    assert W.split_cpus([4, 5], 2) == [[4], [5]]
    with pytest.raises(ValueError, match="--workers 3 needs at least 3 CPUs"):
        W.split_cpus([0, 1], 3)
    with pytest.raises(ValueError, match="--workers must be >= 1"):
        W.split_cpus([0, 1], 0)


def test_strip_options_drops_what_only_the_parent_acts_on():
    argv = ["--only", "fig3", "--workers", "2", "--tasks=A,B", "--no-figures", "--smoke"]
    assert W.strip_options(argv) == ["--only", "fig3", "--smoke"]
    assert W.strip_options(["--workers=4", "--tasks", "A", "--out", "x"]) == ["--out", "x"]


def test_plan_on_a_cpu_machine_gives_every_worker_every_task():
    plan = W.plan_workers(["--only", "fig3", "--workers", "2"], 2, ["D"], ["G1", "G2"], None,
                          cpus=[0, 1, 2])  # fmt: skip
    assert [w.cpus for w in plan] == [[0, 1], [2]]
    assert all(w.platforms == "cpu" and w.role == "cpu" for w in plan)
    assert all(w.argv == ["--only", "fig3", "--no-figures", "--tasks", "D,G1,G2"] for w in plan)


def test_plan_on_a_gpu_machine_keeps_the_deep_arms_on_one_gpu_worker():
    argv = ["--device", "gpu", "--workers", "4"]
    plan = W.plan_workers(argv, 4, ["FetchReach-v4"], ["G1", "G2"], "gpu", cpus=range(16))
    gpu, *cpu = plan
    # the gridworld workers keep their CPUs to themselves and run as they would alone
    assert gpu.role == "gpu" and gpu.platforms == "cuda,cpu" and gpu.cpus == list(range(4))
    assert gpu.niceness == 0 and [w.cpus for w in cpu] == [
        [4, 5, 6, 7],
        [8, 9, 10, 11],
        [12, 13, 14, 15],
    ]
    assert all(w.niceness == 0 for w in cpu)
    assert gpu.argv == ["--device", "gpu", "--no-figures", "--tasks", "FetchReach-v4"]
    assert len(cpu) == 3 and all(w.platforms == "cpu" and w.role == "cpu" for w in cpu)
    assert all(w.argv[-4:] == ["--device", "cpu", "--tasks", "G1,G2"] for w in cpu)
    only_deep = W.plan_workers(argv, 4, ["FetchReach-v4"], [], "gpu", cpus=range(16))
    assert len(only_deep) == 1 and only_deep[0].cpus == list(range(16))
    only_grid = W.plan_workers(argv, 4, [], ["G1"], "gpu", cpus=range(16))
    assert len(only_grid) == 4 and all(w.argv[-2:] == ["--tasks", "G1"] for w in only_grid)
    assert all(w.platforms == "cpu" for w in only_grid)  # no CUDA context per gridworld worker
    assert all(w.niceness == 0 for w in only_grid)  # no GPU worker to yield to


def test_plan_on_a_gpu_machine_cuts_the_host_deep_arms_into_seed_parts():
    argv = ["--device", "gpu", "--workers", "15"]
    pu = [("PointUMaze-v1", "pe_on"), ("PointUMaze-v1", "pe_off")]
    plan = W.plan_workers(argv, 15, ["FetchReach-v4"], ["G1", "G2"], "gpu", cpus=range(16),
                          host_arms=pu, parts=10)  # fmt: skip
    assert len(plan) == 15 and [w.role for w in plan] == ["gpu"] + ["cpu"] * 14
    # the GPU worker may use every CPU but the gridworld workers' (14, 15); the deep arms'
    # parts yield to it
    assert plan[0].cpus == list(range(14)) and all(len(w.cpus) == 1 for w in plan[1:])
    assert [w.cpus[0] for w in plan[1:]] == list(range(2, 16))
    assert [w.niceness for w in plan] == [0] + [W.HOST_NICENESS] * 12 + [0, 0]
    assert plan[0].argv[-2:] == ["--tasks", "FetchReach-v4"]
    head = ["--device", "gpu", "--no-figures", "--device", "cpu", "--tasks", "PointUMaze-v1"]
    # 13 host workers after the gridworld one: 6 parts of each arm, the rest gridworld
    want = [[*head, "--arms", arm, "--shard", f"{k}/6"] for arm in ("pe_on", "pe_off")
            for k in range(6)]  # fmt: skip
    assert [w.argv for w in plan[1:13]] == want
    assert all(w.argv[-2:] == ["--tasks", "G1,G2"] for w in plan[13:]) and len(plan[13:]) == 2
    assert all(w.platforms == "cpu" for w in plan[1:])
    # no more parts than runs
    runs = W.plan_workers(argv, 15, ["FetchReach-v4"], ["G1"], "gpu", cpus=range(16),
                          host_arms=pu, parts=2)  # fmt: skip
    assert [w.argv[-1] for w in runs[1:5]] == ["0/2", "1/2", "0/2", "1/2"]
    assert len(runs) == 15 and all(w.argv[-1] == "G1" for w in runs[5:])
    # one worker per arm, whole, when there are just enough
    few = W.plan_workers(argv, 4, ["FetchReach-v4"], ["G1"], "gpu", cpus=range(16),
                         host_arms=pu, parts=10)  # fmt: skip
    assert [w.argv[-2:] for w in few] == [["--tasks", "FetchReach-v4"], ["--arms", "pe_on"],
                                          ["--arms", "pe_off"], ["--tasks", "G1"]]  # fmt: skip
    # fewer: the host worker takes the point maze's arms and the gridworld arms by their locks
    two = W.plan_workers(argv, 2, ["FetchReach-v4"], ["G1"], "gpu", cpus=range(16),
                         host_arms=pu, parts=10)  # fmt: skip
    assert [w.argv[-1] for w in two] == ["FetchReach-v4", "PointUMaze-v1,G1"]
    # no MJX-Warp task: every worker on the host
    both = [*pu, ("FetchReach-v4", "pe_on")]
    host = W.plan_workers(argv, 6, [], [], "gpu", cpus=range(16), host_arms=both, parts=2)
    assert [w.argv[-3:] for w in host] == [
        [arm, "--shard", f"{k}/2"] for arm in ("pe_on", "pe_off", "pe_on") for k in range(2)
    ]
    assert [w.argv[-5] for w in host] == ["PointUMaze-v1"] * 4 + ["FetchReach-v4"] * 2
    assert all(w.platforms == "cpu" and w.niceness == 0 for w in host)
    # a CPU machine: no parts, every worker every task
    cpu = W.plan_workers([], 2, ["FetchReach-v4"], ["G1"], None, cpus=[0, 1],
                         host_arms=pu, parts=10)  # fmt: skip
    assert all(w.argv[-1] == "FetchReach-v4,PointUMaze-v1,G1" for w in cpu)


def test_plan_keeps_the_cut_of_a_host_arm_resumed_from_disk():
    """An arm with parts on disk (``resume``) gets a worker per part it has left, in its own
    cut; the other host arms share the host workers left."""
    argv = ["--device", "gpu", "--workers", "16"]
    on, off = ("PointUMaze-v1", "pe_on"), ("PointUMaze-v1", "pe_off")
    plan = W.plan_workers(argv, 16, [], [], "gpu", cpus=range(16), host_arms=[on, off],
                          parts=10, resume={on: (6, [0, 1, 2, 3])})  # fmt: skip
    cuts = [(w.argv[w.argv.index("--arms") + 1], w.argv[-1]) for w in plan]
    # 4 parts left of pe_on's cut into 6; pe_off, fresh, in as many parts as workers are left
    assert cuts == [("pe_on", f"{k}/6") for k in range(4)] + [
        ("pe_off", f"{k}/10") for k in range(10)
    ]
    # the whole arm in progress (P = 1): one worker, no --shard
    whole = W.plan_workers(argv, 3, [], ["G1"], "gpu", cpus=range(16), host_arms=[on, off],
                           parts=10, resume={on: (1, [0]), off: (2, [1])})  # fmt: skip
    assert [w.argv[-2:] for w in whole] == [["--arms", "pe_on"], ["--shard", "1/2"],
                                            ["--tasks", "G1"]]  # fmt: skip
    # fewer workers than parts left: the host workers share the arms by their locks
    few = W.plan_workers(argv, 3, [], [], "gpu", cpus=range(16), host_arms=[on, off],
                         parts=10, resume={on: (6, [0, 1, 2, 3])})  # fmt: skip
    assert [w.argv[-1] for w in few] == ["PointUMaze-v1"] * 3


def test_plan_with_mps_gives_each_gpu_arm_a_worker_of_its_own():
    argv = ["--device", "gpu", "--workers", "14", "--mps", "auto", "--fuse-arms", "auto"]
    pu = [("PointUMaze-v1", "pe_on"), ("PointUMaze-v1", "pe_off")]
    fr = [("FetchReach-v4", "pe_on"), ("FetchReach-v4", "pe_off")]
    plan = W.plan_workers(argv, 14, ["FetchReach-v4"], ["G1"], "gpu", cpus=range(16),
                          host_arms=pu, parts=10, gpu_arms=fr)  # fmt: skip
    assert [w.role for w in plan] == ["gpu"] * 2 + ["cpu"] * 12
    # the GPU workers may use every CPU but the gridworld workers' (to compile on); the host
    # workers have one each, beside the two each the plan keeps for the GPU workers, and the
    # deep arms' parts among them yield to the GPU workers
    assert [w.cpus for w in plan[:2]] == [list(range(14))] * 2
    assert [w.cpus for w in plan[2:]] == [[c] for c in range(4, 16)]
    assert [w.niceness for w in plan] == [0, 0] + [W.HOST_NICENESS] * 10 + [0, 0]
    assert all(w.platforms == "cuda,cpu" for w in plan[:2])
    base = ["--device", "gpu", "--fuse-arms", "auto", "--no-figures", "--tasks", "FetchReach-v4"]
    assert [w.argv for w in plan[:2]] == [[*base, "--arms", a, "--fuse-arms", "off"]
                                          for a in ("pe_on", "pe_off")]  # fmt: skip
    # the 12 host workers: one for the gridworld arms kept, 5 parts of each point-maze arm
    assert [w.argv[-1] for w in plan[2:12]] == [f"{k}/5" for k in range(5)] * 2
    assert plan[12].argv[-1] == "G1" and plan[13].argv[-1] == "G1"
    assert not any("--mps" in w.argv for w in plan)  # the parent's option


def _fake_mps_control(tmp_path: Path, monkeypatch, rc: int = 0, fork: bool = False) -> Path:
    """A stand-in for nvidia-cuda-mps-control on PATH that logs its calls to the returned
    file: ``start PIPE`` for ``-d``, ``COMMAND PIPE`` for a command read from stdin; with
    ``fork``, ``-d`` leaves a background process holding its stdout, as a daemon may."""
    bin_dir, calls = tmp_path / "bin", tmp_path / "calls.txt"
    bin_dir.mkdir()
    fake = bin_dir / W.MPS_CONTROL
    fake.write_text(
        "#!/bin/sh\n"
        f'if [ "$1" = "-d" ]; then echo "start $CUDA_MPS_PIPE_DIRECTORY" >> {calls}; '
        f'[ -d "$CUDA_MPS_PIPE_DIRECTORY" ] || exit 5; {"sleep 20 &" if fork else ""} '
        f'echo "refused" >&2; exit {rc}; fi\n'
        f'read cmd; echo "$cmd $CUDA_MPS_PIPE_DIRECTORY" >> {calls}\n'
    )
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    for k in W.MPS_ENV:
        monkeypatch.delenv(k, raising=False)
    return calls


def test_mps_daemon_starts_its_own_daemon_and_quits_it(tmp_path, monkeypatch):
    calls = _fake_mps_control(tmp_path, monkeypatch)
    lines: list[str] = []
    monkeypatch.delenv("XLA_PYTHON_CLIENT_PREALLOCATE", raising=False)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
    with W.mps_daemon(lines.append) as started:
        assert started is True
        assert os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"  # processes share it
        pipe = os.environ["CUDA_MPS_PIPE_DIRECTORY"]
        assert Path(pipe).is_dir() and Path(os.environ["CUDA_MPS_LOG_DIRECTORY"]).is_dir()
        assert calls.read_text().split() == ["start", pipe]
    assert calls.read_text().splitlines() == [f"start {pipe}", f"quit {pipe}"]
    assert not any(k in os.environ for k in W.MPS_ENV) and not Path(pipe).exists()
    assert "XLA_PYTHON_CLIENT_PREALLOCATE" not in os.environ
    assert "MPS daemon started" in lines[0]
    monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.3")  # the user's choice stays
    with W.mps_daemon(lines.append):
        assert "XLA_PYTHON_CLIENT_PREALLOCATE" not in os.environ
    # quit also when the block raises
    with pytest.raises(RuntimeError, match="boom"), W.mps_daemon(lines.append):
        raise RuntimeError("boom")
    assert calls.read_text().splitlines()[-1].startswith("quit ")
    assert not any(k in os.environ for k in W.MPS_ENV)


def test_mps_daemon_start_does_not_wait_for_the_daemon_it_forks(tmp_path, monkeypatch):
    _fake_mps_control(tmp_path, monkeypatch, fork=True)
    lines: list[str] = []
    # a pipe held open by the forked process would outlast this timeout
    with W.mps_daemon(lines.append, timeout_s=5.0) as started:
        assert started is True, lines


def test_mps_daemon_that_fails_to_start_changes_nothing(tmp_path, monkeypatch):
    calls = _fake_mps_control(tmp_path, monkeypatch, rc=1)
    lines: list[str] = []
    with W.mps_daemon(lines.append) as started:
        assert started is False and not any(k in os.environ for k in W.MPS_ENV)
    # started once, then told to quit in case it started after all
    assert [c.split()[0] for c in calls.read_text().splitlines()] == ["start", "quit"]
    assert "did not start (refused)" in lines[-1]
    monkeypatch.setattr(W, "mps_control", lambda: None)
    with W.mps_daemon(lines.append) as started:
        assert started is False
    assert "not found" in lines[-1]


def test_mps_arms_split_the_gpu_arms_only_where_they_can_run_side_by_side(tmp_path, monkeypatch):
    from experiments import checkpoint as C

    arms = S.expand(S.load_configs(), ["fig3", "go_phase"], smoke=True)
    fr = [("FetchReach-v4", "pe_on"), ("FetchReach-v4", "pe_off")]
    monkeypatch.setattr(W, "mps_control", lambda: "/usr/bin/" + W.MPS_CONTROL)
    gpu = ["FetchReach-v4"]
    assert P.mps_arms(arms, tmp_path, "gpu", "auto", gpu) == fr
    assert P.mps_arms(arms, tmp_path, "gpu", "off", gpu) == []
    assert P.mps_arms(arms, tmp_path, None, "auto", gpu) == []
    assert P.mps_arms(arms, tmp_path, "gpu", "auto", []) == []  # nothing on the GPU
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    runs = min(a.n_runs for a in arms if a.task == "PointUMaze-v1")
    # PointUMaze's PE off on the GPU too: three GPU workers (FetchReach's arms, PointUMaze's
    # PE off), a part per run of PointUMaze's PE on arm on the host, a worker per gridworld arm
    split = frozenset({"FetchReach-v4", "PointUMaze-v1:pe_off"})
    assert P.auto_workers(arms, tmp_path, "gpu", mps="auto", gpu_tasks=split) == 3 + runs + 6
    # on 8 CPUs PointUMaze's runs on the host take theirs first, the gridworld arms share one
    # worker, and the GPU workers the CPUs left (five of them)
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(8)))
    assert P.auto_workers(arms, tmp_path, "gpu", mps="auto", gpu_tasks=split) == 3 + runs + 1
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    # the paper's sweep (ten runs an arm): ten parts of PointUMaze's PE on arm, its three GPU
    # workers sharing five CPUs, one worker left for the six gridworld arms
    full = S.expand(S.load_configs(), ["fig3", "go_phase"])
    assert {a.n_runs for a in full if a.task == "PointUMaze-v1"} == {10}
    assert P.auto_workers(full, tmp_path, "gpu", mps="auto", gpu_tasks=split) == 3 + 10 + 1
    # the default, both PointUMaze arms on the host: a worker per CPU (two GPU workers, six
    # parts of each PointUMaze arm, two gridworld workers: plan_workers' share-out)
    assert P.auto_workers(full, tmp_path, "gpu", mps="auto") == 16
    plan = W.plan_workers([], 16, ["FetchReach-v4"], ["G1"], "gpu", cpus=range(16),
                          host_arms=[("PointUMaze-v1", "pe_on"), ("PointUMaze-v1", "pe_off")],
                          parts=10, gpu_arms=fr)  # fmt: skip
    assert [w.role for w in plan] == ["gpu"] * 2 + ["cpu"] * 14
    assert sum("--shard" in w.argv for w in plan) == 12
    plan = W.plan_workers([], 14, ["FetchReach-v4", "PointUMaze-v1"], ["G1"], "gpu",
                          cpus=range(16), host_arms=[("PointUMaze-v1", "pe_on")], parts=10,
                          gpu_arms=[("FetchReach-v4", "pe_on"), ("FetchReach-v4", "pe_off"),
                                    ("PointUMaze-v1", "pe_off")])  # fmt: skip
    assert [w.cpus for w in plan[:3]] == [list(range(15))] * 3
    assert [w.cpus for w in plan[3:]] == [[c] for c in range(5, 16)]
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(32)))  # room for all six
    assert P.auto_workers(full, tmp_path, "gpu", mps="auto", gpu_tasks=split) == 3 + 10 + 6
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    # FetchReach alone on the GPU, its two workers of two CPUs each: two CPUs fewer
    fr_only = frozenset({"FetchReach-v4"})
    assert P.auto_workers(arms, tmp_path, "gpu", mps="auto", gpu_tasks=fr_only) == min(
        16, 2 + 2 * runs + 6
    )
    # a fused checkpoint of the pair is resumed by one fused program
    fr_arms = [a for a in arms if a.task == "FetchReach-v4"]
    ckpt = C.path_for(S.fused_spec(fr_arms).path(tmp_path))
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"")
    assert P.mps_arms(arms, tmp_path, "gpu", "auto", gpu) == []
    ckpt.unlink()
    # one GPU arm left: nothing to run beside it
    _finished(monkeypatch, lambda a, out, shard: a is fr_arms[0])
    assert P.mps_arms(arms, tmp_path, "gpu", "auto", gpu) == []
    _finished(monkeypatch, lambda a, out, shard: False)
    monkeypatch.setattr(W, "mps_control", lambda: None)
    assert P.mps_arms(arms, tmp_path, "gpu", "auto", gpu) == []  # auto: not installed
    assert P.mps_arms(arms, tmp_path, "gpu", "on", gpu) == fr  # on: the sweep refuses (below)


def test_gpu_tasks_choose_the_deep_tasks_placed_on_the_gpu(tmp_path, monkeypatch, capsys):
    from envs import mujoco_c

    assert S.parse_args([]).gpu_tasks == P.GPU_TASKS
    both = S.parse_args(["--gpu-tasks", "FetchReach-v4,PointUMaze-v1"]).gpu_tasks
    assert both == {"FetchReach-v4", "PointUMaze-v1"}
    with pytest.raises(SystemExit) as e:
        S.parse_args(["--gpu-tasks", "FetchReach-v4,Point4Rooms-v1"])
    assert e.value.code == 2
    assert "Point4Rooms-v1 has no MJX-Warp backend" in capsys.readouterr().err
    arms = S.expand(S.load_configs(), ["fig3", "go_phase"], smoke=True)
    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    gpu, host, _, _ = P.placement(arms, "gpu", both)
    assert gpu == ["FetchReach-v4", "PointUMaze-v1"] and host == []
    monkeypatch.setattr(W, "mps_control", lambda: "/usr/bin/" + W.MPS_CONTROL)
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    pairs = P.mps_arms(arms, tmp_path, "gpu", "auto", gpu)
    assert [t for t, _ in pairs] == ["FetchReach-v4"] * 2 + ["PointUMaze-v1"] * 2
    # four GPU workers of two CPUs each, one worker per gridworld arm on the other eight
    assert P.auto_workers(arms, tmp_path, "gpu", mps="auto", gpu_tasks=both) == 4 + 6
    assert "--gpu-tasks" not in W.strip_options(["--gpu-tasks", "A,B", "--smoke"])


def test_gpu_tasks_words_place_single_arms(tmp_path, monkeypatch, capsys):
    from envs import mujoco_c

    words = S.parse_args(["--gpu-tasks", "FetchReach-v4, PointUMaze-v1:pe_off"]).gpu_tasks
    assert words == {"FetchReach-v4", "PointUMaze-v1:pe_off"}
    for bad, message in [
        ("PointUMaze-v1:pe_off:x", "expected TASK or TASK:ARM"),
        ("PointUMaze-v1:", "expected TASK or TASK:ARM"),
        ("Point4Rooms-v1:pe_on", "Point4Rooms-v1:pe_on has no MJX-Warp backend"),
    ]:
        with pytest.raises(SystemExit) as e:
            S.parse_args(["--gpu-tasks", bad])
        assert e.value.code == 2 and message in capsys.readouterr().err
    # an arm the sweep does not have: an error before anything runs
    argv = ["--smoke", "--only", "go_phase", "--gpu-tasks", "PointUMaze-v1:pe_of", "--out",
            str(tmp_path), "--no-figures", "--no-progress", "--list"]  # fmt: skip
    assert S.main(argv) == S.EXIT_USAGE
    out = capsys.readouterr().out
    assert "PointUMaze-v1 has no arm 'pe_of' (its arms: pe_on, pe_off)" in out
    assert not list(tmp_path.rglob("*.npz"))
    arms = S.expand(S.load_configs(), ["fig3", "go_phase"], smoke=True)
    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    gpu, host, tabular, parts = P.placement(arms, "gpu", words)
    assert gpu == ["FetchReach-v4", "PointUMaze-v1"] and host == [("PointUMaze-v1", "pe_on")]
    # with MPS: a GPU worker per arm placed there
    monkeypatch.setattr(W, "mps_control", lambda: "/usr/bin/" + W.MPS_CONTROL)
    pairs = P.mps_arms(arms, tmp_path, "gpu", "auto", P.placed_words(words, gpu))
    assert pairs == [("FetchReach-v4", "pe_on"), ("FetchReach-v4", "pe_off"),
                     ("PointUMaze-v1", "pe_off")]  # fmt: skip
    # without: one GPU worker (a second would take turns with it on the GPU), so the split
    # task goes to the host whole, in seed parts of each of its arms
    gpu1, host1, parts1, moved = P.one_gpu_worker(arms, gpu, host, parts)
    assert gpu1 == ["FetchReach-v4"] and moved == [("PointUMaze-v1", "pe_off")]
    assert host1 == [("PointUMaze-v1", "pe_on"), ("PointUMaze-v1", "pe_off")] and parts1 == parts
    plan = W.plan_workers([], 8, gpu1, tabular, "gpu", cpus=range(8), host_arms=host1,
                          parts=parts1)  # fmt: skip
    assert [w.argv for w in plan if w.role == "gpu"] == [
        ["--no-figures", "--tasks", "FetchReach-v4"]
    ]
    host_pu = [w.argv for w in plan if w.role == "cpu" and "PointUMaze-v1" in w.argv]
    assert {a[a.index("--arms") + 1] for a in host_pu} == {"pe_on", "pe_off"}
    # nothing split: nothing moved
    assert P.one_gpu_worker(arms, ["FetchReach-v4"], [], 1) == (["FetchReach-v4"], [], 1, [])


def test_without_mps_a_split_task_runs_on_the_host_whole(tmp_path, monkeypatch, capsys):
    """``--gpu-tasks FetchReach-v4,PointUMaze-v1:pe_off`` splits PointUMaze (PE off on the GPU,
    PE on on the host); without an MPS daemon the sweep keeps one GPU worker and says that
    PointUMaze runs on the host."""
    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    monkeypatch.setattr(W, "mps_control", lambda: None)
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    seen: list = []
    monkeypatch.setattr(W, "run_workers", lambda plan, log: seen.extend(plan) or [0] * len(plan))
    argv = ["--smoke", "--only", "go_phase", "--device", "gpu", "--workers", "8", "--out",
            str(tmp_path), "--no-figures", "--no-progress",
            "--gpu-tasks", "FetchReach-v4,PointUMaze-v1:pe_off"]  # fmt: skip
    args = S.parse_args(argv)
    S._with_workers(args, argv, S._selected_arms(args, S.load_configs()))
    gpu = [w.argv for w in seen if w.role == "gpu"]
    assert len(gpu) == 1 and gpu[0][gpu[0].index("--tasks") + 1] == "FetchReach-v4"
    host_pu = [w.argv for w in seen if w.role == "cpu" and "PointUMaze-v1" in w.argv]
    assert {a[a.index("--arms") + 1] for a in host_pu} == {"pe_on", "pe_off"}
    out = capsys.readouterr().out
    assert "PointUMaze-v1 on the host's MuJoCo C engine, pe_off too: without an MPS daemon" in out


def test_a_task_split_between_gpu_and_host_is_said_to_compare_across_physics(
    tmp_path, monkeypatch, capsys
):
    """With an MPS daemon, ``--gpu-tasks FetchReach-v4,PointUMaze-v1:pe_off`` runs PointUMaze's
    arms on two backends, and the sweep says so; the default keeps them together (no line)."""
    import contextlib

    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    monkeypatch.setattr(W, "mps_control", lambda: "/usr/bin/" + W.MPS_CONTROL)
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    monkeypatch.setattr(W, "mps_daemon", contextlib.contextmanager(lambda log: (yield True)))
    seen: list = []
    monkeypatch.setattr(W, "run_workers", lambda plan, log: seen.extend(plan) or [0] * len(plan))
    argv = ["--smoke", "--only", "go_phase", "--device", "gpu", "--workers", "8", "--out",
            str(tmp_path), "--no-figures", "--no-progress"]  # fmt: skip
    split = ["--gpu-tasks", "FetchReach-v4,PointUMaze-v1:pe_off"]
    for extra, said in [(split, True), ([], False)]:
        args = S.parse_args(argv + extra)
        S._with_workers(args, argv + extra, S._selected_arms(args, S.load_configs()))
        out = capsys.readouterr().out
        assert ("PointUMaze-v1 pe_on on the host's MuJoCo C engine" in out) == said, out
        assert ("its arms compare across physics backends" in out) == said, out
    gpu = [w.argv[w.argv.index("--tasks") + 1] for w in seen if w.role == "gpu"]
    assert gpu.count("PointUMaze-v1") == 1  # the split run's PE off worker; none by default


def test_a_resumed_gpu_sweep_places_its_unfinished_arms_as_it_counted_them(
    tmp_path, monkeypatch, capsys
):
    """The second call of a GPU sweep with PointUMaze PE off on the GPU (``--gpu-tasks
    FetchReach-v4,PointUMaze-v1:pe_off``), with every gridworld arm and PointUMaze's host arm
    done: ``--workers auto`` counts a GPU worker per unfinished GPU arm (FetchReach PE on,
    PointUMaze PE off) and the placement agrees, so PointUMaze PE off stays on the GPU where
    its checkpoint was made, beside an MPS daemon, instead of moving to the host's C engine
    (whose run cannot resume a GPU checkpoint) because finished arms were counted as work."""
    import contextlib

    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    monkeypatch.setattr(W, "mps_control", lambda: "/usr/bin/" + W.MPS_CONTROL)
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    started: list = []

    @contextlib.contextmanager
    def daemon(log):
        started.append(1)
        yield True

    monkeypatch.setattr(W, "mps_daemon", daemon)
    left = {("FetchReach-v4", "pe_on"), ("PointUMaze-v1", "pe_off")}
    _finished(monkeypatch, lambda a, out, shard: (a.task, a.arm) not in left)
    seen: list = []
    monkeypatch.setattr(W, "run_workers", lambda plan, log: seen.extend(plan) or [0] * len(plan))
    argv = ["--smoke", "--only", "fig3,go_phase", "--device", "gpu", "--workers", "auto",
            "--out", str(tmp_path), "--no-figures", "--no-progress",
            "--gpu-tasks", "FetchReach-v4,PointUMaze-v1:pe_off"]  # fmt: skip
    args = S.parse_args(argv)
    arms = S._selected_arms(args, S.load_configs())
    # the stand-in workers train nothing, so the two arms are left unfinished
    assert S._run(args, argv, S.load_configs(), arms)[0] == S.EXIT_INCOMPLETE
    assert args.workers == 2 and started == [1]
    placed = {(w.argv[w.argv.index("--tasks") + 1], w.argv[w.argv.index("--arms") + 1], w.role)
              for w in seen}  # fmt: skip
    assert placed == {("FetchReach-v4", "pe_on", "gpu"), ("PointUMaze-v1", "pe_off", "gpu")}
    assert "MuJoCo C engine" not in capsys.readouterr().out


def test_a_resumed_gpu_sweep_keeps_the_seed_parts_of_its_checkpoints(tmp_path, monkeypatch, capsys):
    """The second call of the default GPU sweep, with FetchReach and the gridworld arms done
    and PointUMaze's arms cut into 6 seed parts on disk: the 16 CPUs would cut a fresh arm
    into 8, but each arm keeps its 6 and gets a worker per part left, whose checkpoint it
    resumes."""
    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    monkeypatch.setattr(W, "mps_control", lambda: None)
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    _finished(monkeypatch, lambda a, out, shard: a.task != "PointUMaze-v1")
    left = {"pe_on": [0, 1, 2, 3], "pe_off": [0, 1, 2, 3, 5]}
    monkeypatch.setattr(P, "partition_in_progress", lambda a, out: (6, left[a.arm]))
    seen: list = []
    monkeypatch.setattr(W, "run_workers", lambda plan, log: seen.extend(plan) or [0] * len(plan))
    argv = ["--smoke", "--only", "fig3,go_phase", "--device", "gpu", "--workers", "auto",
            "--out", str(tmp_path), "--no-figures", "--no-progress"]  # fmt: skip
    args = S.parse_args(argv)
    arms = S._selected_arms(args, S.load_configs())
    assert S._run(args, argv, S.load_configs(), arms)[0] == S.EXIT_INCOMPLETE
    assert args.workers == 9
    cuts = [(w.argv[w.argv.index("--arms") + 1], w.argv[-1]) for w in seen]
    assert cuts == [(arm, f"{k}/6") for arm, ks in left.items() for k in ks]
    out = capsys.readouterr().out
    assert "PointUMaze-v1 pe_off: resumed as cut on disk, 5 of 6 part(s) left" in out


def test_mps_on_without_the_control_program_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(W, "mps_control", lambda: None)
    monkeypatch.setattr(W, "available_cpus", lambda: [0, 1])
    argv = ["--smoke", "--only", "go_phase", "--device", "gpu", "--workers", "2", "--mps", "on",
            "--out", str(tmp_path), "--no-figures", "--no-progress"]  # fmt: skip
    assert S.main(argv) == S.EXIT_USAGE
    assert "--mps on needs NVIDIA's nvidia-cuda-mps-control" in capsys.readouterr().out
    assert not list(tmp_path.rglob("*.npz"))
    with pytest.raises(SystemExit):
        S.parse_args(["--mps", "sometimes"])


def test_placement_puts_the_tasks_with_warp_on_the_gpu(monkeypatch):
    from envs import mujoco_c

    arms = S.expand(S.load_configs(), ["fig3", "go_phase"], smoke=True)
    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    gpu, host, tabular, parts = P.placement(arms, "gpu")
    # the default: FetchReach's arms on the GPU, both PointUMaze arms on the host's C engine
    assert P.GPU_TASKS == {"FetchReach-v4"}
    assert gpu == ["FetchReach-v4"]
    assert host == [("PointUMaze-v1", "pe_on"), ("PointUMaze-v1", "pe_off")]
    assert parts == min(a.n_runs for a in arms if a.task == "PointUMaze-v1")
    split = frozenset({"FetchReach-v4", "PointUMaze-v1:pe_off"})
    gpu, host, _, _ = P.placement(arms, "gpu", split)
    assert gpu == ["FetchReach-v4", "PointUMaze-v1"]
    assert host == [("PointUMaze-v1", "pe_on")]
    assert tabular and all(t.startswith("MiniGrid") for t in tabular)
    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: False)
    gpu, host, _, _ = P.placement(arms, "gpu")
    assert gpu == [] and [t for t, _ in host] == ["FetchReach-v4"] * 2 + ["PointUMaze-v1"] * 2
    assert P.placement(arms, None) == (["FetchReach-v4", "PointUMaze-v1"], [], tabular, 1)


def test_physics_c_puts_a_task_on_the_gpu_without_warp(monkeypatch, capsys):
    """``--physics PointUMaze-v1=c`` with the task in ``--gpu-tasks``: its arms learn on the
    GPU with the host's C engine as their physics, with or without warp-lang; a task left out
    of ``--gpu-tasks`` stays on the host."""
    from envs import mujoco_c

    arms = S.expand(S.load_configs(), ["fig3", "go_phase"], smoke=True)
    both = frozenset({"FetchReach-v4", "PointUMaze-v1"})
    c = {"PointUMaze-v1": "c"}
    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: False)
    gpu, host, _, _ = P.placement(arms, "gpu", both, c)
    assert gpu == ["PointUMaze-v1"] and [t for t, _ in host] == ["FetchReach-v4"] * 2
    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    gpu, host, _, _ = P.placement(arms, "gpu", both, c)
    assert gpu == ["FetchReach-v4", "PointUMaze-v1"] and host == []
    gpu, host, _, _ = P.placement(arms, "gpu", P.GPU_TASKS, c)
    assert gpu == ["FetchReach-v4"] and [t for t, _ in host] == ["PointUMaze-v1"] * 2
    # a task without MJX-Warp may be named on the GPU only with such a physics
    args = S.parse_args(["--gpu-tasks", "Point4Rooms-v1", "--physics", "Point4Rooms-v1=c"])
    assert args.gpu_tasks == {"Point4Rooms-v1"} and args.physics == {"Point4Rooms-v1": "c"}
    with pytest.raises(SystemExit):
        S.parse_args(["--gpu-tasks", "Point4Rooms-v1"])
    assert "--physics TASK=c or TASK=mjx" in capsys.readouterr().err
    assert S.parse_args([]).physics == {}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("PointUMaze-v1", "expected TASK=BACKEND"),
        ("PointUMaze-v1=", "expected TASK=BACKEND"),
        ("MiniGrid-FourRooms-v0=c", "is not a MuJoCo task"),
        ("NoSuchTask-v0=c", "is not a MuJoCo task"),
        ("PointUMaze-v1=auto", "BACKEND must be one of"),
        ("PointUMaze-v1=bullet", "BACKEND must be one of"),
        ("Point4Rooms-v1=warp", "has no MJX-Warp backend"),
        ("PointUMaze-v1=c,PointUMaze-v1=mjx", "named twice"),
        (",", "names nothing"),
    ],
)
def test_bad_physics_words_are_command_line_errors(text, message, capsys):
    with pytest.raises(SystemExit) as e:
        S.parse_args(["--physics", text])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_physics_against_an_arm_that_fixes_another_is_refused_before_running(
    tmp_path, monkeypatch, capsys
):
    arms = [a for a in S.expand(S.load_configs(), ["go_phase"], smoke=True)
            if a.task == "PointUMaze-v1"]  # fmt: skip
    assert P.physics_conflict(arms, {"PointUMaze-v1": "c"}) is None
    fixed = arms[0]._replace(overrides=tuple({**ov, "task_options": [["physics", "mjx"]]}
                                             for ov in arms[0].overrides))  # fmt: skip
    assert P.physics_conflict([fixed], {"PointUMaze-v1": "mjx"}) is None
    assert "fixes physics='mjx'" in P.physics_conflict([fixed], {"PointUMaze-v1": "c"})
    ran: list = []
    monkeypatch.setattr(S, "run_sweep", lambda *a, **k: ran.append(1) or [])
    args = S.parse_args(["--smoke", "--out", str(tmp_path), "--physics", "PointUMaze-v1=c"])
    assert S._run(args, [], S.load_configs(), [fixed])[0] == S.EXIT_USAGE
    assert ran == [] and "nothing run" in capsys.readouterr().out


def test_with_physics_sets_the_task_option_and_keeps_the_spec():
    """The configs of ``--physics``'s tasks get its backend as their ``physics`` task option
    (beside their own options); other tasks' configs and every arm's spec are unchanged; a
    config that fixes another physics is an error."""
    seen: list = []

    def make(task, **overrides):
        seen.append((task, overrides))
        return overrides

    physics = {"PointUMaze-v1": "c"}
    made = P.with_physics(make, physics)
    assert made("PointUMaze-v1", total_steps=5) == {
        "total_steps": 5,
        "task_options": (("physics", "c"),),
    }
    opts = (("physics", "auto"), ("frame_skip", 2))
    assert made("PointUMaze-v1", task_options=opts)["task_options"] == (
        ("frame_skip", 2),
        ("physics", "c"),
    )
    assert made("FetchReach-v4", total_steps=5) == {"total_steps": 5}
    with pytest.raises(ValueError, match="fixes physics='mjx'"):
        made("PointUMaze-v1", task_options=[["physics", "mjx"]])
    assert P.with_physics(make, {}) is make
    arm = next(a for a in S.expand(S.load_configs(), ["go_phase"], smoke=True)
               if a.task == "PointUMaze-v1")  # fmt: skip
    cfg = P.with_physics(S.default_make_config, physics)(arm.task, **arm.overrides[0])
    assert dict(cfg.task_options)["physics"] == "c"
    assert "physics" not in dict(arm.overrides[0].get("task_options") or ())


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--workers", "0"], "--workers must be >= 1"),
        (["--workers", "100000"], "needs at least 100000 CPUs"),
        (["--workers", "2", "--force"], "--workers cannot be used with --force"),
        (["--workers", "2", "--shard", "0/2"], "it cannot be used with --shard"),
        (["--workers", "2", "--cpu-devices", "2"], "it cannot be used with --cpu-devices"),
    ],
)
def test_bad_worker_options_are_command_line_errors(extra, message, capsys):
    if "100000" not in extra and not TWO_CPUS:
        pytest.skip("needs two CPUs")
    with pytest.raises(SystemExit) as e:
        S.parse_args(["--only", "fig3", *extra])
    assert e.value.code == 2 and message in capsys.readouterr().err


def _sweep(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "experiments.sweep", "--no-progress", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )  # fmt: skip


@pytest.mark.skipif(not TWO_CPUS, reason="needs two CPUs")
def test_two_workers_run_each_arm_once_as_one_sweep_would(tmp_path):
    """Each arm is computed by one worker (its lock), pinned to one CPU, with the results of a
    single sweep bit for bit; the figures are drawn once, by the parent. (One task's two arms:
    with a worker each, an arm taken twice would show as two ``[done]`` lines.)"""
    sel = ["--only", "fig3", "--tasks", "MiniGrid-LavaGapS7-v0", "--smoke"]
    ref = _sweep(*sel, "--out", str(tmp_path / "ref"), "--no-figures")
    assert ref.returncode == 0, ref.stdout + ref.stderr
    got = _sweep(*sel, "--out", str(tmp_path / "w"), "--figures", str(tmp_path / "fig"),
                 "--workers", "2")  # fmt: skip
    log = got.stdout + got.stderr
    assert got.returncode == 0, log
    arms = sorted((tmp_path / "ref" / "fig3").glob("*.npz"))
    assert len(arms) == 2
    for f in arms:
        assert log.count(f"[done] fig3/{f.stem}:") == 1, log
        a, b = R.load(f), R.load(tmp_path / "w" / "fig3" / f.name)
        assert a.arrays.keys() == b.arrays.keys()
        for k in a.arrays:
            np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)
        assert b.meta["device"]["cpus_allowed"] == 1
    assert "[worker 0]" in log and "[worker 1]" in log
    assert "2 workers ended" in log and "2 of 2 arms finished" in log
    assert (tmp_path / "fig" / "fig3.png").exists()
    drawn = [line for line in log.splitlines() if "[figure]" in line]
    assert drawn and not [line for line in drawn if line.startswith("[worker")]
    # one record of the call (none of the workers'), and the report sums it
    import json

    calls = [json.loads(x) for x in (tmp_path / "w" / S.CALLS_FILE).read_text().splitlines()]
    assert len(calls) == 1 and calls[0]["workers"] == 2 and calls[0]["exit"] == 0
    assert calls[0]["argv"][-2:] == ["--workers", "2"] and calls[0]["wall_s"] > 0
    report = (tmp_path / "w" / "REPORT.md").read_text()
    assert "Wall time of the sweep calls on this folder:" in report and "in 1 call(s)" in report
    single = [json.loads(x) for x in (tmp_path / "ref" / S.CALLS_FILE).read_text().splitlines()]
    assert len(single) == 1 and single[0]["workers"] == 1
    # a call that finds every arm done only redraws (here: nothing): no call of the sweep's
    assert S.main([*sel, "--out", str(tmp_path / "ref"), "--no-figures", "--no-progress"]) == 0
    assert (tmp_path / "ref" / S.CALLS_FILE).read_text().count("\n") == 1


@pytest.mark.slow
@pytest.mark.skipif(not TWO_CPUS, reason="needs two CPUs")
def test_sigterm_stops_every_worker_and_the_rerun_resumes(tmp_path):
    """SIGTERM to the parent reaches the workers: each checkpoints and stops, the parent exits
    130; the same command finishes the arms."""
    cmd = [sys.executable, "-m", "experiments.sweep", "--no-progress", "--only", "fig3",
           "--tasks", "MiniGrid-LavaCrossingS9N1-v0", "--out", str(tmp_path / "w"),
           "--checkpoint-every", "0", "--no-figures", "--workers", "2"]  # fmt: skip
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and not list((tmp_path / "w").rglob("*.ckpt")):
        time.sleep(0.5)
    assert list((tmp_path / "w").rglob("*.ckpt")), "no checkpoint within 240 s"
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == S.EXIT_INTERRUPTED, out
    assert "interrupted" in out
    assert list((tmp_path / "w").rglob("*.ckpt"))
    again = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "resum" in again.stdout
    assert len(list((tmp_path / "w" / "fig3").glob("*.npz"))) == 2


@pytest.mark.skipif(not TWO_CPUS, reason="needs two CPUs")
def test_a_worker_stopped_by_the_time_limit_makes_the_sweep_exit_4(tmp_path):
    """``--time-limit`` reaches the workers; one that stops in time makes the whole exit 4 and
    the same command then finishes the arms."""
    sel = ["--only", "fig3", "--tasks", "MiniGrid-LavaGapS7-v0", "--smoke", "--no-figures",
           "--out", str(tmp_path / "w"), "--workers", "2"]  # fmt: skip
    stopped = _sweep(*sel, "--time-limit", "1e-6")
    assert stopped.returncode == S.EXIT_TIME_LIMIT, stopped.stdout + stopped.stderr
    assert "time limit" in stopped.stdout
    assert not list((tmp_path / "w").rglob("*.npz"))
    done = _sweep(*sel)
    assert done.returncode == 0, done.stdout + done.stderr
    assert len(list((tmp_path / "w" / "fig3").glob("*.npz"))) == 2


def test_workers_auto_counts_cpus_and_unfinished_arms(tmp_path, monkeypatch, capsys):
    assert S.parse_args(["--workers", "auto"]).workers == "auto"
    assert S.parse_args(["--workers", "AUTO"]).workers == "auto"
    assert S.parse_args(["--workers", "auto", "--force"]).workers == 1  # workers can't: one
    with pytest.raises(SystemExit) as e:
        S.parse_args(["--workers", "many"])
    assert e.value.code == 2 and "expected a whole number or auto" in capsys.readouterr().err
    arms = S.expand(S.load_configs(), ["fig3", "go_phase"], smoke=True)
    assert len(arms) == 10  # six gridworld arms, four deep ones
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    assert P.auto_workers(arms, tmp_path, None) == 10
    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    runs = min(a.n_runs for a in arms if a.task == "PointUMaze-v1")
    # without MPS: one GPU worker for FetchReach; PointUMaze, split by the default placement,
    # goes to the host whole (one per part of each of its arms); one per gridworld arm
    assert P.auto_workers(arms, tmp_path, "gpu") == 1 + 2 * runs + 6
    fr = frozenset({"FetchReach-v4"})
    assert P.auto_workers(arms, tmp_path, "gpu", gpu_tasks=fr) == 1 + 2 * runs + 6
    assert P.auto_workers([a for a in arms if a.task == "FetchReach-v4"], tmp_path, "gpu") == 1
    monkeypatch.setattr(W, "available_cpus", lambda: [0, 1])
    assert P.auto_workers(arms, tmp_path, None) == 2
    _finished(monkeypatch, lambda a, out, shard: a.task != arms[0].task)
    assert P.auto_workers(arms, tmp_path, None) == 2  # FourRooms' two arms left
    _finished(monkeypatch, lambda a, out, shard: a is not arms[0])
    assert P.auto_workers(arms, tmp_path, None) == 1  # one arm left: this process runs it


@pytest.mark.skipif(not TWO_CPUS, reason="needs two CPUs")
def test_gpu_sweep_runs_a_deep_arm_without_warp_in_host_parts(tmp_path, monkeypatch):
    """With ``--device gpu`` and no MJX-Warp for the task (here: no GPU and no warp-lang), the
    PointUMaze arm runs on the host's C engine as two seed parts, one worker each, and the
    parts merge into the arm."""
    import importlib.util

    if importlib.util.find_spec("warp") is not None:
        pytest.skip("warp-lang is installed: FetchReach would be placed on the GPU")
    sel = ["--smoke", "--only", "go_phase", "--tasks", "PointUMaze-v1", "--arms", "pe_on"]
    got = _sweep(*sel, "--device", "gpu", "--workers", "2", "--out", str(tmp_path / "w"),
                 "--no-figures")  # fmt: skip
    log = got.stdout + got.stderr
    assert got.returncode == 0, log
    assert "PointUMaze-v1 on the host's MuJoCo C engine (warp-lang not installed)" in log
    for k in range(2):
        assert log.count(f"[done] go_phase/PointUMaze-v1__pe_on part {k}/2:") == 1, log
    parts = sorted(p.name for p in (tmp_path / "w" / "go_phase").glob("*.npz"))
    assert parts == [f"PointUMaze-v1__pe_on.host{k}of2.npz" for k in range(2)]
    merged = R.load_dir(tmp_path / "w")
    arm = merged["go_phase", "PointUMaze-v1", "pe_on"]
    assert arm.arrays["success"].shape[0] == 2  # both seeds, one from each part
    assert "1 workers" not in log and "2 workers ended" in log


def test_workers_without_device_follow_the_default_backend(monkeypatch):
    """``make sweep`` (``--workers auto``, no ``--device``) on a GPU machine places the arms as
    ``--device gpu``; one process, ``--device`` given or ``--list`` ask nothing."""
    asked = []
    monkeypatch.setattr(W, "default_backend", lambda: asked.append(1) or "gpu")
    for argv, want in [
        (["--workers", "auto"], "gpu"),
        (["--workers", "2"], "gpu"),
        (["--workers", "auto", "--device", "cpu"], "cpu"),
        (["--workers", "1"], None),
        (["--workers", "auto", "--list"], None),
    ]:
        args = S.parse_args(argv)
        S._auto_device(args)
        assert args.device == want, argv
    assert len(asked) == 2
    monkeypatch.setattr(W, "default_backend", lambda: "cpu")
    args = S.parse_args(["--workers", "auto"])
    S._auto_device(args)
    assert args.device is None


def test_default_backend_is_asked_of_a_child_process():
    import jax

    assert W.default_backend() == jax.default_backend()
    assert W.default_backend(timeout_s=1e-3) is None  # no answer in time


def test_a_sweep_call_records_its_machine(tmp_path, monkeypatch):
    """``sweep_calls.jsonl`` names the machine of each call: CPU model and count, host and
    the NVIDIA GPUs by name (``nvidia-smi``; none where it is missing or fails)."""
    import json

    from experiments import results as R

    fake = tmp_path / "bin"
    fake.mkdir()
    smi = fake / "nvidia-smi"
    smi.write_text("#!/bin/sh\necho 'NVIDIA H200'\necho 'NVIDIA H200'\n")
    smi.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake}:/usr/bin:/bin")
    assert R.gpu_names() == ["NVIDIA H200", "NVIDIA H200"]
    S.record_call(tmp_path / "out", ["--workers", "2"], "2026-01-01T00:00:00+00:00", 1.5, 0, 2)
    smi.write_text("#!/bin/sh\nexit 9\n")
    assert R.gpu_names() == []
    monkeypatch.setenv("PATH", "/nonexistent")
    assert R.gpu_names() == []
    S.record_call(tmp_path / "out", [], "2026-01-01T00:01:00+00:00", 2.0, 3, 1)
    lines = [json.loads(x) for x in (tmp_path / "out" / S.CALLS_FILE).read_text().splitlines()]
    assert [c["machine"]["gpus"] for c in lines] == [["NVIDIA H200", "NVIDIA H200"], []]
    assert all(c["machine"]["cpu_count"] >= 1 and c["machine"]["cpu"] for c in lines)


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="needs os.setpriority")
def test_a_worker_starts_at_its_niceness_and_pinned_to_its_cpus():
    cpu = sorted(os.sched_getaffinity(0))[-1]
    lines: list[str] = []
    w = W.Worker(["--list", "--only", "fig3", "--smoke"], [cpu], "cpu", "cpu", niceness=3)
    proc, reader = W._start(w, 0, lines.append)
    try:  # the child is still importing JAX: its main thread, where the others start from
        want = os.getpriority(os.PRIO_PROCESS, 0) + 3
        assert os.getpriority(os.PRIO_PROCESS, proc.pid) == min(want, 19)
        assert os.sched_getaffinity(proc.pid) == {cpu}
    finally:
        assert proc.wait(timeout=120) == 0
        reader.join(timeout=5)
    assert any("fig3" in line for line in lines)


@pytest.mark.slow
def test_physics_option_reaches_the_arm_and_its_results(tmp_path):
    """``--physics PointUMaze-v1=mjx`` on the CPU: the smoke arm trains on MJX's JAX
    implementation (where auto would pick the C engine) and its results record it, under the
    same spec hash as the arm without the option."""
    sel = ["--smoke", "--only", "go_phase", "--tasks", "PointUMaze-v1", "--arms", "pe_on"]
    got = _sweep(*sel, "--physics", "PointUMaze-v1=mjx", "--out", str(tmp_path / "mjx"),
                 "--no-figures", timeout=900)  # fmt: skip
    assert got.returncode == 0, got.stdout + got.stderr
    arm = next(a for a in S.expand(S.load_configs(), ["go_phase"], smoke=True)
               if a.task == "PointUMaze-v1" and a.arm == "pe_on")  # fmt: skip
    res = R.load(arm.path(tmp_path / "mjx"))
    assert R.recorded_physics(res.meta) == "mjx"
    assert res.meta["spec_hash"] == R.spec_hash(arm.spec())
    assert all(dict(map(tuple, c["task_options"]))["physics"] == "mjx"
               for c in res.meta["configs"])  # fmt: skip


def test_plan_with_shared_cpus_gives_each_host_run_a_part_on_every_cpu():
    """``--host-parts seeds``: one part per seed run of each host arm, more workers than CPUs,
    every worker on every CPU, the parts yielding to the GPU and gridworld workers."""
    pu = [("PointUMaze-v1", "pe_on"), ("PointUMaze-v1", "pe_off")]
    fr = [("FetchReach-v4", "pe_on"), ("FetchReach-v4", "pe_off")]
    kw = dict(cpus=range(16), host_arms=pu, parts=10, gpu_arms=fr)
    plan = W.plan_workers([], 28, ["FetchReach-v4"], ["G1"], "gpu", share_cpus=True, **kw)
    assert [w.role for w in plan] == ["gpu"] * 2 + ["cpu"] * 26
    assert all(w.cpus == list(range(16)) for w in plan)
    shards = [w.argv[w.argv.index("--shard") + 1] for w in plan if "--shard" in w.argv]
    assert shards == [f"{k}/10" for k in range(10)] * 2
    assert [w.niceness for w in plan] == [0, 0] + [W.HOST_NICENESS] * 20 + [0] * 6
    assert all(w.argv[-2:] == ["--tasks", "G1"] for w in plan[22:])
    with pytest.raises(ValueError, match="--workers 28 needs at least 28 CPUs"):
        W.plan_workers([], 28, ["FetchReach-v4"], ["G1"], "gpu", **kw)
    # a resumed arm keeps its cut on disk beside the fresh arm's one part per run
    resumed = W.plan_workers([], 2 + 2 + 10 + 1, ["FetchReach-v4"], ["G1"], "gpu",
                             share_cpus=True, resume={pu[0]: (6, [1, 4])}, **kw)  # fmt: skip
    shards = [w.argv[w.argv.index("--shard") + 1] for w in resumed if "--shard" in w.argv]
    assert shards == ["1/6", "4/6"] + [f"{k}/10" for k in range(10)]
    assert all(w.cpus == list(range(16)) for w in resumed)


def test_auto_workers_with_host_parts_seeds_counts_a_worker_per_host_run(tmp_path, monkeypatch):
    monkeypatch.setattr(W, "mps_control", lambda: "/usr/bin/" + W.MPS_CONTROL)
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(16)))
    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: True)
    full = S.expand(S.load_configs(), ["fig3", "go_phase"])
    # FetchReach's two arms on the GPU, PointUMaze's 2 x 10 runs a part each, a worker per
    # gridworld arm: more workers than the 16 CPUs
    assert P.auto_workers(full, tmp_path, "gpu", mps="auto", host_parts="seeds") == 2 + 20 + 6
    assert P.auto_workers(full, tmp_path, "gpu", mps="auto") == 16  # cores: one per CPU
    monkeypatch.setattr(W, "available_cpus", lambda: list(range(4)))
    # the gridworld workers are fewer than the CPUs the GPU workers leave
    assert P.auto_workers(full, tmp_path, "gpu", mps="auto", host_parts="seeds") == 2 + 20 + 2
    # only FetchReach left: nothing on the host, the GPU workers alone
    fr = [a for a in full if a.task == "FetchReach-v4"]
    assert P.auto_workers(fr, tmp_path, "gpu", mps="auto", host_parts="seeds") == 2
    # not on a GPU machine: a worker per CPU, as with cores
    assert P.auto_workers(full, tmp_path, None, host_parts="seeds") == 4


def test_host_parts_on_the_command_line(tmp_path, capsys, no_run):
    assert S.parse_args([]).host_parts == "cores"
    args = S.parse_args(["--workers", "64", "--host-parts", "seeds", "--device", "gpu"])
    assert (args.workers, args.host_parts) == (64, "seeds")  # more workers than CPUs: allowed
    assert W.strip_options(["--host-parts", "seeds", "--smoke"]) == ["--smoke"]
    with pytest.raises(SystemExit) as e:
        S.parse_args(["--host-parts", "runs"])
    assert e.value.code == 2 and "invalid choice: 'runs'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        S.parse_args(["--workers", "64", "--device", "cpu"])  # cores: at most one per CPU
    assert e.value.code == 2 and "--workers 64 needs at least 64 CPUs" in capsys.readouterr().err
    # seeds shares the CPUs only on a GPU machine: elsewhere the same refusal, nothing run
    argv = ["--workers", "64", "--host-parts", "seeds", "--device", "cpu", "--only", "fig3",
            "--out", str(tmp_path / "r"), "--no-figures"]  # fmt: skip
    assert S.main(argv) == 2
    assert "--workers 64 needs at least 64 CPUs without --device gpu" in capsys.readouterr().out
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_gpu_sweep_with_host_parts_seeds_runs_more_workers_than_cpus(tmp_path):
    """``--host-parts seeds`` with no MJX-Warp (no GPU, no warp-lang): PointUMaze's two arms
    of two runs as four one-run parts, four workers on every CPU of a machine that may have
    two, and the parts merge into the arms."""
    import importlib.util

    if importlib.util.find_spec("warp") is not None:
        pytest.skip("warp-lang is installed: FetchReach would be placed on the GPU")
    cpus = W.available_cpus()
    sel = ["--smoke", "--only", "go_phase", "--tasks", "PointUMaze-v1"]
    got = _sweep(*sel, "--device", "gpu", "--workers", "auto", "--host-parts", "seeds",
                 "--out", str(tmp_path / "w"), "--no-figures")  # fmt: skip
    log = got.stdout + got.stderr
    assert got.returncode == 0, log
    assert "4 workers ended" in log, log
    every = f"CPUs {cpus[0]}-{cpus[-1]}" if len(cpus) > 1 else f"CPU {cpus[0]}"
    # the parts yield to the gridworld workers there would be, GPU worker or none
    assert log.count(f"(cpu, {every}, niceness +{W.HOST_NICENESS})") == 4, log
    for arm in ("pe_on", "pe_off"):
        for k in range(2):
            assert log.count(f"[done] go_phase/PointUMaze-v1__{arm} part {k}/2:") == 1, log
        merged = R.load_dir(tmp_path / "w")[("go_phase", "PointUMaze-v1", arm)]
        assert merged.arrays["success"].shape[0] == 2


def test_the_gpu_physics_line_names_what_a_gpu_arm_steps():
    """A deep task's GPU arms: a line for the C engine and for MJX's JAX physics, asked for or
    (the point mazes) ``physics="auto"``'s choice there; none for FetchReach on MJX-Warp."""
    assert P.gpu_physics_line("FetchReach-v4", None) is None
    assert P.gpu_physics_line("FetchReach-v4", "warp") is None
    assert P.gpu_physics_line("PointUMaze-v1", "warp") is None
    auto = P.gpu_physics_line("PointUMaze-v1", None)
    assert "MJX's JAX implementation" in auto and "--physics PointUMaze-v1=warp" in auto
    assert "one host callback" in P.gpu_physics_line("PointUMaze-v1", "c")
    assert P.gpu_physics_line("FetchReach-v4", "mjx").endswith("(--physics FetchReach-v4=mjx)")
