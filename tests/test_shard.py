"""``--shard p/P``: an arm run in parts, one after another, merges into the arm.

The synthetic-runner tests check the bookkeeping (files, skips, --list, the merge); the last
test runs a real tabular arm whole and in two parts and compares them bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments import results as R
from experiments import sweep as S
from tests.test_sweep import _cfgs, fake_make_config, fake_run_arm, lavagap_configs


def _sweep(tmp_path, out, shard=None, arms=None, force=False):
    cfgs = S.load_configs(_cfgs(tmp_path))
    arms = arms if arms is not None else S.expand(cfgs, ["figa"])
    logs: list[str] = []
    calls: list[int] = []

    def runner(configs, keys, **kw):
        calls.append(len(configs))
        return fake_run_arm(configs, keys, **kw)

    outcomes = S.run_sweep(
        arms,
        out,
        make_config=fake_make_config,
        run_arm=runner,
        progress=False,
        log=logs.append,
        shard=shard,
        force=force,
    )
    return arms, outcomes, logs, calls


def _listing(arms, out, shard=None):
    lines: list[str] = []
    S.list_arms(arms, out, make_config=fake_make_config, log=lines.append, shard=shard)
    return lines[1:-1]  # one line per arm


def test_parse_shard_and_runs():
    assert S.parse_shard("0/2") == (0, 2) and S.parse_shard("2/3") == (2, 3)
    for bad in ("2/2", "1", "-1/2", "0/1", "a/b", "0/2/3", ""):
        with pytest.raises(ValueError, match="p/P"):
            S.parse_shard(bad)
    parts = [S.shard_runs(10, (p, 3)) for p in range(3)]
    assert [len(x) for x in parts] == [4, 3, 3]
    np.testing.assert_array_equal(np.concatenate(parts), np.arange(10))
    with pytest.raises(ValueError, match="only 2 runs"):
        S.shard_runs(2, (0, 3))
    assert S.shard_suffix((1, 3)) == ".host1of3"


def test_parts_merge_into_the_arm_and_are_skipped_when_done(tmp_path):
    whole = tmp_path / "whole"
    arms, _, _, calls = _sweep(tmp_path, whole)
    assert calls == [a.n_runs for a in arms]

    parts = tmp_path / "parts"
    _, outcomes, logs, calls = _sweep(tmp_path, parts, shard=(0, 2))
    assert [o.status for o in outcomes] == ["done"] * len(arms)
    assert calls == [len(S.shard_runs(a.n_runs, (0, 2))) for a in arms]
    assert any("[shard]" in line and "parts 1/2 left" in line for line in logs), logs
    files = sorted(p.name for p in (parts / "figa").glob("*.npz"))
    assert files == sorted(f"{a.task}__{a.arm}.host0of2.npz" for a in arms)
    assert R.load_dir(parts) == {}  # an incomplete set of parts is no arm yet
    listed = _listing(arms, parts, shard=(1, 2))
    assert all(line.endswith("1/2 parts done (0); part 1/2 missing") for line in listed), listed

    # part 0 again: nothing to do; then part 1 completes every arm
    _, outcomes, _, calls = _sweep(tmp_path, parts, shard=(0, 2))
    assert calls == [] and {o.status for o in outcomes} == {"skipped"}
    _, outcomes, logs, calls = _sweep(tmp_path, parts, shard=(1, 2))
    assert calls == [len(S.shard_runs(a.n_runs, (1, 2))) for a in arms]
    assert sum("all 2 parts done" in line for line in logs) == len(arms), logs
    assert all(line.endswith("done (2 hosts)") for line in _listing(arms, parts))

    merged, one = R.load_dir(parts), R.load_dir(whole)
    assert merged.keys() == one.keys() and len(one) == len(arms)
    for key, res in one.items():
        for name, value in res.arrays.items():
            np.testing.assert_array_equal(merged[key].arrays[name], value, err_msg=name)
        m = merged[key].meta
        assert m["n_runs"] == res.meta["n_runs"]
        assert [p["index"] for p in m["parts"]] == [0, 1] and all(p["shard"] for p in m["parts"])
        assert m["wall_time_s"] == pytest.approx(sum(p["wall_time_s"] for p in m["parts"]))
        cpu = [
            R.load(path).meta["cpu_time_s"]
            for path in sorted(parts.glob(f"*/{key[1]}__{key[2]}.host*of2.npz"))
        ]
        assert len(cpu) == 2 and m["cpu_time_s"] == pytest.approx(sum(cpu))

    # a run without --shard takes the complete parts as the arm; --force recomputes it whole
    _, outcomes, logs, calls = _sweep(tmp_path, parts)
    assert calls == [] and {o.status for o in outcomes} == {"skipped"}
    assert all("2 parts" in line for line in logs if line.startswith("[skip]")), logs
    _, _, _, calls = _sweep(tmp_path, parts, arms=arms[:1], force=True)
    assert calls == [arms[0].n_runs] and (parts / "figa" / f"{arms[0].task}__pe_on.npz").exists()


def test_a_part_is_skipped_when_the_whole_arm_is_done(tmp_path):
    out = tmp_path / "results"
    arms, _, _, _ = _sweep(tmp_path, out)
    _, outcomes, _, calls = _sweep(tmp_path, out, shard=(1, 2))
    assert calls == [] and {o.status for o in outcomes} == {"skipped"}
    assert not list((out / "figa").glob("*.host*.npz"))  # (lock files are kept)


def test_a_stale_part_is_redone(tmp_path):
    out = tmp_path / "results"
    arms, _, _, _ = _sweep(tmp_path, out, shard=(0, 2))
    path = arms[0].path(out, ".host0of2")
    res = R.load(path)
    meta = dict(res.meta, spec_hash="0" * 16)
    R.write(path, res.arrays, meta)
    _, outcomes, logs, calls = _sweep(tmp_path, out, arms=arms[:1], shard=(0, 2))
    assert calls == [len(S.shard_runs(arms[0].n_runs, (0, 2)))]
    assert any(line.startswith("[redo]") and "part 0/2" in line for line in logs), logs


def test_cli_shard_errors(capsys):
    with pytest.raises(SystemExit) as e:
        S.parse_args(["--shard", "3/3"])
    assert e.value.code == 2 and "--shard '3/3'" in capsys.readouterr().err
    # fig5's arms have 10 runs each: 11 parts fail before anything runs, naming the arm
    assert S.main(["--only", "fig5", "--shard", "0/11", "--no-figures"]) == 2
    assert "fig5/FetchReach-v4__pe_on: --shard 0/11: the arm has only 10 runs" in (
        capsys.readouterr().out
    )


# three sweeps of a real arm: slow tier
@pytest.mark.slow
def test_real_arm_in_two_parts_equals_the_whole_arm(tmp_path):
    """A tabular smoke arm (LavaGap, 3 boards) run whole and as parts 0/2 then 1/2 in this
    process: the merged parts equal the whole arm bit for bit, and the report reads them."""
    d = lavagap_configs(tmp_path)

    def run(out, *extra):
        argv = ["--smoke", "--no-progress", "--configs", str(d), "--arms", "pe_on"]
        argv += ["--out", str(out), "--figures", str(out / "figs"), *extra]
        return S.main(argv)

    assert run(tmp_path / "whole", "--no-figures") == 0
    assert run(tmp_path / "parts", "--shard", "0/2", "--no-figures") == 0
    assert run(tmp_path / "parts", "--shard", "1/2") == 0
    one, merged = R.load_dir(tmp_path / "whole"), R.load_dir(tmp_path / "parts")
    assert merged.keys() == one.keys() and len(one) == 1
    (key,) = one
    assert one[key].meta["n_runs"] == 3 == merged[key].meta["n_runs"]
    for name, value in one[key].arrays.items():
        np.testing.assert_array_equal(merged[key].arrays[name], value, err_msg=name)
    report = (tmp_path / "parts" / "REPORT.md").read_text()
    assert "LavaGap" in report and (tmp_path / "parts" / "figs" / "fig3.png").exists()


def _checkpoint(path, done, total, spec_hash):
    """A part's checkpoint as far as :func:`experiments.checkpoint.peek` reads it."""
    from experiments import checkpoint as C

    meta = {"format": C.FORMAT, "done": done, "num_evals": total,
            "identity": {"spec_hash": spec_hash}}  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    C.write(C.path_for(path), [("state_0", lambda: np.zeros(3, np.float32))], lambda d: meta)


def test_partition_in_progress_resumes_the_cut_with_the_most_work(tmp_path):
    """The cut a later call resumes: finished parts count their runs, checkpointed ones their
    runs times the evaluations done; checkpoints of another spec count nothing."""
    from tests.test_results_physics import _arm, _arrays, _part_meta

    arm = _arm(n_runs=10)
    h = R.spec_hash(arm.spec())
    assert S.partition_in_progress(arm, tmp_path) is None
    six = [S.shard_runs(10, (p, 6)) for p in range(6)]  # runs 2, 2, 2, 2, 1, 1
    for p in (4, 5):
        R.write(arm.path(tmp_path, f".host{p}of6"), _arrays(six[p], 0.0),
                _part_meta(arm, p, 6, six[p]))  # fmt: skip
    for p in range(4):
        _checkpoint(arm.path(tmp_path, f".host{p}of6"), 35, 50, h)
    assert S.partition_in_progress(arm, tmp_path) == (6, [0, 1, 2, 3])  # 2 + 8 * 0.7 runs
    # the arm whole, checkpointed at 40/50 (8 runs), outweighs the six parts' 7.6 runs
    _checkpoint(arm.path(tmp_path), 40, 50, h)
    assert S.partition_in_progress(arm, tmp_path) == (1, [0])
    arm.path(tmp_path).with_name(arm.path(tmp_path).name + ".ckpt").unlink()
    # a cut into 8 with six one-run parts finished and two two-run parts half done: 8 runs
    eight = [S.shard_runs(10, (p, 8)) for p in range(8)]
    for p in range(2, 8):
        R.write(arm.path(tmp_path, f".host{p}of8"), _arrays(eight[p], 0.0),
                _part_meta(arm, p, 8, eight[p]))  # fmt: skip
    for p in range(2):
        _checkpoint(arm.path(tmp_path, f".host{p}of8"), 25, 50, h)
    assert S.partition_in_progress(arm, tmp_path) == (8, [0, 1])
    # checkpoints of another spec are not the arm's work
    for p in range(2):
        _checkpoint(arm.path(tmp_path, f".host{p}of8"), 49, 50, "0" * 16)
    assert S.partition_in_progress(arm, tmp_path) == (6, [0, 1, 2, 3])
