"""Fused arms (``--fuse-arms``): the deep arms of one figure and task run as one program over
all their runs, and each arm's results file is the one a separate run writes (same spec; the
toy walk here is elementwise per run, so the numbers are equal bit for bit), resumable from
the fused program's own checkpoint, never fusing gridworld arms, parts or other tasks."""

from __future__ import annotations

import time

import pytest

from experiments import arms as A
from experiments import checkpoint as C
from experiments import results as R
from experiments import runner
from experiments import sweep as S
from tests.test_checkpoint import _assert_same, _walk_cfgs
from tests.test_time_limit import arms_start_in_time, walk_sweep

_sweep = walk_sweep


def test_fused_arms_write_each_arm_as_a_separate_run_does(tmp_path):
    arms = S.expand(_walk_cfgs(tmp_path))
    assert [a.arm for a in arms] == ["pe_on", "pe_off"]
    ref, out = tmp_path / "ref", tmp_path / "fused"
    _sweep(arms, ref, [], checkpoint_every_s=None)
    logs = []
    outcomes = _sweep(arms, out, logs, checkpoint_every_s=None, fuse_arms="on")
    assert [o.status for o in outcomes] == ["done", "done"]
    name = f"{arms[0].config}/{arms[0].task}__pe_on+pe_off"
    assert f"[fused] {name}: 2 arms, {2 * arms[0].n_runs} runs in one program" in logs
    for arm, other in zip(arms, ["pe_off", "pe_on"], strict=True):
        got, want = R.load(arm.path(out)), R.load(arm.path(ref))
        _assert_same(got.arrays, want.arrays)
        assert got.meta["spec_hash"] == want.meta["spec_hash"] == R.spec_hash(arm.spec())
        assert got.meta["fused_with"] == [other] and "fused_with" not in want.meta
    # finished arms are skipped by a later sweep, fused or not
    again = []
    assert [o.status for o in _sweep(arms, out, again, fuse_arms="on")] == ["skipped"] * 2
    assert [o.status for o in _sweep(arms, out, [], fuse_arms="off")] == ["skipped"] * 2


def test_fused_program_resumes_from_its_own_checkpoint(tmp_path, monkeypatch):
    arms = S.expand(_walk_cfgs(tmp_path))
    ref, out = tmp_path / "ref", tmp_path / "fused"
    _sweep(arms, ref, [], checkpoint_every_s=None)
    logs = []
    # the fused program starts (its deadline is far) and stops after its first chunk, as at a
    # deadline that chunk reached, however long the machine took to get there
    monkeypatch.setattr(runner, "_past_deadline", lambda checkpoint, last_chunk_s: True)
    with pytest.raises(C.TimeLimit):
        _sweep(arms, out, logs, checkpoint_every_s=3600.0, fuse_arms="on",
               deadline=time.monotonic() + 3600.0)  # fmt: skip
    monkeypatch.undo()
    ckpt = out / arms[0].config / f"{arms[0].task}__pe_on+pe_off.npz.ckpt"
    done, total = C.peek(ckpt)
    assert 1 <= done < total and not any(a.path(out).exists() for a in arms)
    _sweep(arms, out, logs, checkpoint_every_s=3600.0, fuse_arms="on")
    assert not ckpt.exists()
    for arm in arms:
        _assert_same(R.load(arm.path(out)).arrays, R.load(arm.path(ref)).arrays)
        assert R.load(arm.path(out)).meta["resumed_from"] == done


def test_one_arm_left_runs_alone(tmp_path):
    arms = S.expand(_walk_cfgs(tmp_path))
    out = tmp_path / "r"
    _sweep(arms[:1], out, [], checkpoint_every_s=None)
    logs = []
    outcomes = _sweep(arms, out, logs, checkpoint_every_s=None, fuse_arms="on")
    assert [o.status for o in outcomes] == ["skipped", "done"]
    assert not any(line.startswith("[fused]") for line in logs)
    assert "fused_with" not in R.load(arms[1].path(out)).meta


def test_fuse_groups_rules(tmp_path):
    cfgs = S.load_configs()
    deep = S.expand(cfgs, ["go_phase"])  # FetchReach on, off; PointUMaze on, off
    assert [len(g) for g in A.fuse_groups(deep, "on")] == [2, 2]
    assert A.fuse_groups(deep, "off") == [[0], [1], [2], [3]]
    assert A.fuse_groups(deep, "auto") == [[0], [1], [2], [3]]  # CPU devices: off
    assert A.fuse_groups(deep, "on", shard=(0, 2)) == [[0], [1], [2], [3]]
    grid = S.expand(cfgs, ["fig3"])
    assert all(len(g) == 1 for g in A.fuse_groups(grid, "on"))
    with pytest.raises(ValueError, match="fuse_arms must be one of"):
        A.fuse_groups(deep, "always")


def test_fused_spec_keeps_every_run_and_its_key(tmp_path):
    arms = S.expand(_walk_cfgs(tmp_path))
    f = A.fused_spec(arms)
    assert f.arm == "pe_on+pe_off" and f.n_runs == sum(a.n_runs for a in arms)
    keys = A.make_keys(f)
    import jax

    data = jax.random.key_data
    assert (data(keys[: arms[0].n_runs]) == data(A.make_keys(arms[0]))).all()
    assert (data(keys[arms[0].n_runs :]) == data(A.make_keys(arms[1]))).all()


def test_cli_fuse_arms():
    assert S.parse_args([]).fuse_arms == "auto"  # fused on accelerators only
    assert S.parse_args(["--fuse-arms", "auto"]).fuse_arms == "auto"
    with pytest.raises(SystemExit):
        S.parse_args(["--fuse-arms", "yes"])


def test_an_arm_with_its_own_checkpoint_resumes_alone(tmp_path, monkeypatch):
    """An arm interrupted in a separate run keeps its progress: the group is not fused."""
    arms = S.expand(_walk_cfgs(tmp_path))
    ref, out = tmp_path / "ref", tmp_path / "r"
    _sweep(arms, ref, [], checkpoint_every_s=None)
    with monkeypatch.context() as m, pytest.raises(C.TimeLimit):
        arms_start_in_time(m)
        _sweep(arms[:1], out, [], checkpoint_every_s=3600.0, deadline=time.monotonic() + 1e-3)
    own = C.path_for(arms[0].path(out))
    done = C.peek(own)[0]
    logs = []
    _sweep(arms, out, logs, checkpoint_every_s=3600.0, fuse_arms="on")
    assert not any(line.startswith("[fused]") for line in logs) and not own.exists()
    assert R.load(arms[0].path(out)).meta["resumed_from"] == done
    for arm in arms:
        _assert_same(R.load(arm.path(out)).arrays, R.load(arm.path(ref)).arrays)
