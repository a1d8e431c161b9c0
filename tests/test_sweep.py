"""The sweep: arm expansion, keys, resume / skip / redo / force, --list, and the smoke sweep.

Most tests drive the sweep with a *synthetic* runner (``fake_run_arm``: test data of the shape
``experiments.runner.run_arm`` returns, no training) so they are fast;
``test_smoke_sweep_paper_figures`` runs the real trainers (tabular and deep) with the configs'
smoke budgets for Figs. 3-6.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from experiments import plot as P
from experiments import results as R
from experiments import sweep as S
from tests.sweep_fixtures import HOLD_LOCK, curves, fake_sweep, one_task_cfgs

W = H = 7  # synthetic board for the fake runner


@dataclasses.dataclass(frozen=True)
class FakeConfig:
    """Test stand-in for a pe_jax config (the fields the sweep reads)."""

    task: str
    total_steps: int = 1000
    eval_every: int = 250
    eps: float = 0.1
    layout_seed: int = 0
    post_explore: float = 1.0

    @property
    def num_evals(self) -> int:
        return self.total_steps // self.eval_every


def fake_make_config(task, **overrides):
    """Synthetic config builder; unknown fields are an error as in pe_jax.config."""
    return FakeConfig(task=task, **overrides)


CALLS: list[int] = []


def fake_run_arm(configs, keys, *, chunk_evals=None, progress=None, mesh=None, checkpoint=None):
    """Test data: metrics of the runner's shapes; PE on succeeds faster (synthetic effect)."""
    import jax

    CALLS.append(len(configs))
    n, k = len(configs), configs[0].num_evals
    seeds = np.asarray(jax.random.key_data(keys))[:, -1].astype(np.uint64)
    noise = np.stack([np.random.default_rng(int(s)).uniform(-0.05, 0.05, k) for s in seeds])
    x = (np.arange(k) + 1) * configs[0].eval_every
    pe = np.array([c.post_explore for c in configs])[:, None]
    rate = (1.0 + pe) / configs[0].total_steps
    success = np.clip(1 - np.exp(-3 * rate * x) + noise, 0, 1)
    for done in range(1, k + 1):
        if progress is not None:
            progress(done, k)
    L = 12
    phase = np.zeros((n, k, L), np.int32)
    phase[:, :, :8] = 1
    phase[:, :, 8:11] = 2 * (pe[:, :, None] > 0)
    pos = np.stack([np.minimum(np.arange(L), 5) + 1, np.full(L, 3)], -1)
    return {
        "env_steps": np.tile(x, (n, 1)).astype(np.int32),
        "success": success.astype(np.float32),
        "coverage": (success * 40).astype(np.float32),
        "entropy": (success * 3).astype(np.float32),
        "visit_counts": np.tile(np.arange(W * H), (n, k, 1)).astype(np.int32),
        "trace_pos": np.broadcast_to(pos, (n, k, L, 2)).astype(np.int32),
        "trace_phase": phase,
        "trace_goal": np.tile(np.array([5, 3]), (n, k, 1)).astype(np.int32),
        "q_final_mean": success[:, -1].astype(np.float32),
    }


def _cfgs(tmp_path: Path) -> Path:
    """Two synthetic figure configs written as data files (test data)."""
    d = tmp_path / "configs"
    d.mkdir(exist_ok=True)
    figa = {
        "name": "figa",
        "title": "synthetic",
        "plot": {"kind": "curves", "metric": "success"},
        "seed": 3,
        "arms": [
            {
                "name": "pe_on",
                "label": "PE on",
                "color": "tab:blue",
                "overrides": {"post_explore": 1.0},
            },
            {
                "name": "pe_off",
                "label": "PE off",
                "color": "tab:orange",
                "overrides": {"post_explore": 0.0},
            },
        ],
        "compare": [["pe_on", "pe_off"]],
        "tasks": [
            {
                "task": "TaskA",
                "label": "A",
                "overrides": {"total_steps": 2000, "eval_every": 500},
                "grid": {"eps": [0.0, 0.3]},
                "reps": 3,
                "smoke": {"overrides": {"total_steps": 400, "eval_every": 200}, "reps": 1},
            },
            {
                "task": "TaskB",
                "label": "B",
                "overrides": {"eps": 0.1},
                "grid": {"layout_seed": [0, 1, 2]},
                "reps": 2,
            },
        ],
    }
    figb = {"name": "figb", "source": "figa", "plot": {"kind": "curves", "metric": "entropy"}}
    (d / "figa.json").write_text(json.dumps(figa))
    (d / "figb.json").write_text(json.dumps(figb))
    return d


def _run(tmp_path, argv=(), **kw):
    cfgs = S.load_configs(_cfgs(tmp_path))
    arms = S.expand(cfgs, **kw)
    logs: list[str] = []
    out = tmp_path / "results"
    outcomes = S.run_sweep(
        arms,
        out,
        make_config=fake_make_config,
        run_arm=fake_run_arm,
        progress=False,
        log=logs.append,
        force="--force" in argv,
    )
    return cfgs, arms, outcomes, logs, out


def test_expand_runs_grid_and_overrides(tmp_path):
    cfgs = S.load_configs(_cfgs(tmp_path))
    arms = S.expand(cfgs)
    assert [(a.task, a.arm, a.n_runs) for a in arms] == [
        ("TaskA", "pe_on", 6),
        ("TaskA", "pe_off", 6),
        ("TaskB", "pe_on", 6),
        ("TaskB", "pe_off", 6),
    ]
    a = arms[0]
    assert a.overrides[0] == {
        "total_steps": 2000,
        "eval_every": 500,
        "eps": 0.0,
        "post_explore": 1.0,
    }
    assert [o["eps"] for o in a.overrides] == [0.0] * 3 + [0.3] * 3
    assert a.group == (0, 0, 0, 1, 1, 1) and a.rep == (0, 1, 2, 0, 1, 2)
    assert arms[3].overrides[5] == {"eps": 0.1, "layout_seed": 2, "post_explore": 0.0}
    # smoke block: budgets merged, reps replaced, grid kept
    sm = S.expand(cfgs, smoke=True)[0]
    assert (
        sm.n_runs == 2 and sm.overrides[1]["total_steps"] == 400 and sm.overrides[1]["eps"] == 0.3
    )
    # --seeds overrides the repetitions; a sourced figure selects its source's arms
    assert S.expand(cfgs, seeds=1)[0].n_runs == 2
    assert S.expand(cfgs, ["figb"]) == arms
    with pytest.raises(ValueError, match="unknown figure"):
        S.expand(cfgs, ["nope"])


def test_keys_shared_between_arms_and_stable_in_reps(tmp_path):
    import jax

    cfgs = S.load_configs(_cfgs(tmp_path))
    on, off = S.expand(cfgs)[:2]
    k_on, k_off = (np.asarray(jax.random.key_data(S.make_keys(a))) for a in (on, off))
    np.testing.assert_array_equal(k_on, k_off)  # same seeds in both arms
    assert len({tuple(r) for r in k_on}) == on.n_runs  # distinct runs
    few = S.expand(cfgs, seeds=1)[0]  # run (g, r) keeps its key when reps change
    k_few = np.asarray(jax.random.key_data(S.make_keys(few)))
    np.testing.assert_array_equal(k_few, k_on[[0, 3]])


def test_arm_task_overrides_win(tmp_path):
    d = _cfgs(tmp_path)
    cfg = json.loads((d / "figa.json").read_text())
    cfg["arms"][0]["task_overrides"] = {"TaskB": {"eps": 0.5}}
    (d / "figa.json").write_text(json.dumps(cfg))
    arms = S.expand(S.load_configs(d))
    assert arms[0].overrides[0]["eps"] == 0.0  # TaskA: grid value
    assert [o["eps"] for o in arms[2].overrides] == [0.5] * 6  # TaskB, pe_on
    assert [o["eps"] for o in arms[3].overrides] == [0.1] * 6  # TaskB, pe_off
    # --smoke: a field the smoke block sets wins over the arm's task_overrides, not over the
    # arm's own overrides; the arm's other task_overrides stay
    cfg["arms"][0]["task_overrides"] = {"TaskA": {"eps": 0.5, "n_pe": 7, "tau": 2.0}}
    cfg["arms"][0]["overrides"]["eval_every"] = 100
    cfg["tasks"][0]["smoke"]["overrides"] = {"total_steps": 400, "eval_every": 200, "n_pe": 3}
    (d / "figa.json").write_text(json.dumps(cfg))
    full, smoke = (S.expand(S.load_configs(d), smoke=sm)[0].overrides for sm in (False, True))
    assert {k: full[0][k] for k in ("eps", "n_pe", "tau", "eval_every")} == {
        "eps": 0.5, "n_pe": 7, "tau": 2.0, "eval_every": 100
    }  # fmt: skip
    # 2 grid points (eps, overridden by the arm's task_overrides) x 1 smoke rep
    assert [(o["eps"], o["n_pe"], o["tau"], o["eval_every"]) for o in smoke] == [
        (0.5, 3, 2.0, 100)
    ] * 2


def test_bad_configs_are_rejected(tmp_path):
    d = _cfgs(tmp_path)
    cfg = json.loads((d / "figa.json").read_text())
    cfg["compare"] = [["pe_on", "nope"]]
    (d / "figa.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="unknown arm"):
        S.load_configs(d)
    cfg["compare"] = []
    cfg["tasks"][0]["reps"] = 0
    (d / "figa.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="reps"):
        S.load_configs(d)


def test_results_written_with_provenance(tmp_path):
    CALLS.clear()
    _, arms, outcomes, logs, out = _run(tmp_path)
    assert [o.status for o in outcomes] == ["done"] * 4 and CALLS == [6] * 4
    res = R.load(arms[0].path(out))
    meta = res.meta
    assert meta["spec"]["task"] == "TaskA" and meta["spec_hash"] == R.spec_hash(arms[0].spec())
    assert meta["configs"][4] == dataclasses.asdict(
        fake_make_config("TaskA", **arms[0].overrides[4])
    )
    assert meta["versions"]["jax"] != "missing" and meta["device"]["backend"] == "cpu"
    assert "commit" in meta["git"] and meta["wall_time_s"] >= 0 and meta["finished_utc"]
    assert res.arrays["success"].shape == (6, 4) and res.arrays["visit_counts"].shape == (6, 4, 49)
    np.testing.assert_array_equal(res.arrays["run_group"], arms[0].group)
    assert sum(line.startswith("[done]") for line in logs) == 4
    assert "final success" in logs[0] and "wall" in logs[0]


def test_second_invocation_does_no_work(tmp_path):
    _, arms, _, _, out = _run(tmp_path)
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")}
    CALLS.clear()
    _, _, outcomes, logs, _ = _run(tmp_path)
    assert CALLS == [] and [o.status for o in outcomes] == ["skipped"] * 4
    assert all(line.startswith("[skip]") for line in logs[:-1])
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")} == mtimes


def test_truncated_and_stale_files_are_redone(tmp_path):
    _, arms, _, _, out = _run(tmp_path)
    victim = arms[1].path(out)
    blob = victim.read_bytes()
    victim.write_bytes(blob[: len(blob) // 2])  # interrupted mid-write (without os.replace)
    leftover = victim.with_name(f".{victim.name}.abc123.tmp")  # a killed atomic write
    leftover.write_bytes(blob[:100])
    CALLS.clear()
    _, _, outcomes, logs, _ = _run(tmp_path)
    assert [o.status for o in outcomes] == ["skipped", "done", "skipped", "skipped"]
    assert any(line.startswith(f"[redo] {arms[1].name}: unreadable") for line in logs)
    assert R.check(victim)[0] and not leftover.exists()
    # a changed budget (spec) makes the old file stale: recomputed
    CALLS.clear()
    _, arms2, outcomes, logs, _ = _run(tmp_path, seeds=1)
    assert [o.status for o in outcomes] == ["done"] * 4 and CALLS == [2, 2, 3, 3]
    assert any("stale" in line for line in logs)


def test_force_recomputes(tmp_path):
    _run(tmp_path)
    CALLS.clear()
    _, _, outcomes, _, _ = _run(tmp_path, argv=["--force"])
    assert [o.status for o in outcomes] == ["done"] * 4 and len(CALLS) == 4


def test_unavailable_trainer_skips_cleanly(tmp_path):
    cfgs = S.load_configs(_cfgs(tmp_path))
    arms = S.expand(cfgs)

    def make_config(task, **ov):
        if task == "TaskB":
            raise S.Unavailable("trainer for TaskB not available (test)")
        return fake_make_config(task, **ov)

    logs: list[str] = []
    outcomes = S.run_sweep(
        arms,
        tmp_path / "r",
        make_config=make_config,
        run_arm=fake_run_arm,
        progress=False,
        log=logs.append,
    )
    assert [o.status for o in outcomes] == ["done", "done", "unavailable", "unavailable"]
    assert any("TaskB not available" in line for line in logs)


def test_progress_callback_feeds_bar(tmp_path, capsys):
    cfgs = S.load_configs(_cfgs(tmp_path))
    arm = S.expand(cfgs, smoke=True)[0]
    seen = []

    def run_arm(configs, keys, progress=None, **kw):
        def spy(done, total):
            seen.append((done, total))
            progress(done, total)

        return fake_run_arm(configs, keys, progress=spy)

    S.run_one(
        arm,
        tmp_path / "r",
        make_config=fake_make_config,
        run_arm=run_arm,
        progress=True,
        log=lambda s: None,
    )
    assert seen == [(1, 2), (2, 2)]


def test_list_prints_arms_and_budgets(tmp_path):
    cfgs = S.load_configs(_cfgs(tmp_path))
    logs: list[str] = []
    S.list_arms(S.expand(cfgs), tmp_path / "r", make_config=fake_make_config, log=logs.append)
    assert len(logs) == 6
    assert logs[1].split()[:7] == ["figa", "TaskA", "pe_on", "6", "2000", "500", "4"]
    assert logs[1].split()[7] == "12000" and logs[1].endswith("missing")
    assert logs[-1] == "4 arms, 36000 env steps in all"


def test_real_configs_expand():
    cfgs = S.load_configs()
    assert {"fig3", "fig4", "fig5", "fig6", "go_phase", "fig6_until_reached"} <= set(cfgs)
    full = {(a.config, a.task, a.arm): a for a in S.expand(cfgs)}
    assert full[("fig3", "MiniGrid-FourRooms-v0", "pe_on")].n_runs == 15
    assert full[("fig3", "MiniGrid-LavaGapS7-v0", "pe_off")].n_runs == 50
    assert full[("go_phase", "PointUMaze-v1", "pe_on")].n_runs == 10
    assert ("fig5", "PointUMaze-v1", "pe_on") not in full  # an extra: run when named
    assert S.expand(cfgs, ["fig5"])[0].n_runs == 10
    assert {a.config for a in S.expand(cfgs, ["fig6"])} == {"go_phase"}
    assert {a.config for a in S.expand(cfgs, ["fig6_until_reached"])} == {"fig5"}
    fig4 = S.expand(cfgs, ["fig4"])
    assert {a.task for a in fig4} == {"MiniGrid-FourRooms-v0"}
    assert all(a.config == "fig3" for a in fig4)


def test_select_tasks_and_arms():
    arms = S.expand(S.load_configs(), ["fig5"])
    fetch = S.select(arms, ["FetchReach-v4"], [])
    assert [(a.task, a.arm) for a in fetch] == [
        ("FetchReach-v4", "pe_on"),
        ("FetchReach-v4", "pe_off"),
    ]
    off = S.select(arms, [], ["pe_off"])
    assert {a.task for a in off} == {"FetchReach-v4", "PointUMaze-v1"}
    assert all(a.arm == "pe_off" for a in off)
    assert S.select(arms, [], []) == arms
    with pytest.raises(ValueError, match="unknown task.*Fetch'"):
        S.select(arms, ["Fetch"], [])
    with pytest.raises(ValueError, match="unknown arm.*pe_maybe"):
        S.select(arms, [], ["pe_maybe"])


def test_cli_unknown_task_fails_before_running(capsys):
    assert S.main(["--only", "fig5", "--tasks", "NoSuchTask-v0", "--out", os.devnull + "-x"]) == 2
    assert "unknown task(s) ['NoSuchTask-v0']" in capsys.readouterr().out


def test_cpu_devices_option_errors():
    with pytest.raises(SystemExit):
        S.parse_args(["--cpu-devices", "0"])
    with pytest.raises(SystemExit):
        S.parse_args(["--cpu-devices", "2", "--device", "gpu"])
    assert S.parse_args(["--cpu-devices", "2"]).cpu_devices == 2


@pytest.mark.slow  # two fresh sweep processes; sharding itself: test_sharding, test_checkpoint
def test_cpu_devices_shards_an_arm_over_forced_cpu_devices(tmp_path):
    """``--cpu-devices 2`` (a fresh process) splits the CPU into 2 devices, says so in the
    results file, runs a tabular arm on one of them and gives the same numbers as one device."""
    root = Path(__file__).resolve().parents[1]
    pick = ["--only", "fig3", "--tasks", "MiniGrid-LavaGapS7-v0", "--arms", "pe_on"]
    common = ["--smoke", "--no-progress", "--no-figures", *pick]
    two, one = tmp_path / "two", tmp_path / "one"
    p = _sweep_proc([*common, "--out", str(two), "--cpu-devices", "2"], {}, root)
    log = p.communicate(timeout=600)[0]
    assert p.returncode == 0, log
    p = _sweep_proc([*common, "--out", str(one)], {}, root)
    log1 = p.communicate(timeout=600)[0]
    assert p.returncode == 0, log1
    (r2,) = R.load_dir(two).values()
    (r1,) = R.load_dir(one).values()
    assert r2.meta["device"]["device_count"] == 2 and r1.meta["device"]["device_count"] == 1
    # a gridworld arm runs on one of the two (sharded over forced host devices it is >10x
    # slower), so its numbers cannot depend on the split
    assert r2.meta["mesh_devices"] == 1 == r1.meta["mesh_devices"]
    assert r1.arrays.keys() == r2.arrays.keys()
    for name, value in r1.arrays.items():
        np.testing.assert_array_equal(r2.arrays[name], value, err_msg=name)


def test_cli_list_full_budgets(capsys):
    assert S.main(["--list", "--out", os.devnull + "-nonexistent"]) == 0
    out = capsys.readouterr().out
    assert "MiniGrid-FourRooms-v0" in out and "500000" in out and "env steps in all" in out


# --------------------------------------------------------------------------------------------
# The real smoke sweep (real trainers, the configs' smoke budgets)
# --------------------------------------------------------------------------------------------


def _smoke(tmp_path, only, capsys):
    out, figs = tmp_path / "results", tmp_path / "figures"
    argv = ["--smoke", "--only", only, "--out", str(out), "--figures", str(figs), "--no-progress"]
    assert S.main(argv) == 0
    return out, figs, capsys.readouterr().out


def _smoke_budget(cfg: dict, task: str) -> tuple[int, int]:
    """(total_steps, eval_every) of a task's smoke block, read from the config file itself."""
    t = next(t for t in cfg["tasks"] if t["task"] == task)
    ov = {**t.get("overrides", {}), **t["smoke"].get("overrides", {})}
    return int(ov["total_steps"]), int(ov["eval_every"])


def _report_rows(report: str, task_label: str, config: str | None = None) -> list[str]:
    """The table rows of a task's section of REPORT.md (within figure ``config``'s section,
    if given: several figures can hold a task of the same label)."""
    if config is not None:
        m = re.search(rf"^## {re.escape(config)}: .*?(?=^## |\Z)", report, flags=re.M | re.S)
        assert m, f"REPORT.md has no section for {config}"
        report = m.group(0)
    m = re.search(rf"^### {re.escape(task_label)} \(.*?(?=^##|\Z)", report, flags=re.M | re.S)
    assert m, f"REPORT.md has no section for {task_label}"
    return [line for line in m.group(0).splitlines() if line.startswith("| ")]


def _check_smoke(names, out, figs, log):
    cfgs = S.load_configs()
    arms = S.expand(cfgs, names, smoke=True)
    report = (out / "REPORT.md").read_text()
    assert "Smoke budgets" in report
    for arm in arms:
        path = arm.path(out)
        assert R.check(path, R.spec_hash(arm.spec())) == (True, "done"), path
        res = R.load(path)
        meta = res.meta
        assert meta["spec"]["smoke"] is True and len(meta["configs"]) == arm.n_runs
        assert meta["configs"][0]["task"] == arm.task
        assert meta["versions"]["jax"] != "missing" and meta["device"]["backend"] == "cpu"
        assert meta["git"]["commit"] and meta["wall_time_s"] > 0
        assert f"[done] {arm.name}:" in log
        # curves: one value per evaluation of the smoke budget, every run, finite
        total, every = _smoke_budget(cfgs[arm.config], arm.task)
        for key in ("env_steps", "success", "coverage", "entropy"):
            assert res.arrays[key].shape == (arm.n_runs, total // every), (arm.name, key)
            assert np.all(np.isfinite(res.arrays[key])), (arm.name, key)
        steps = res.arrays["env_steps"]
        assert np.all(np.diff(steps, axis=1) > 0) and np.all(steps[:, -1] >= total), arm.name
        assert np.all((res.arrays["success"] >= 0) & (res.arrays["success"] <= 1)), arm.name
        # the report has a row for the arm (its run count) and the config's first difference
        rows = _report_rows(report, arm.task_label, arm.config)
        assert any(r.startswith(f"| {arm.arm_label} | {arm.n_runs} |") for r in rows), arm.name
        first, second = cfgs[arm.config]["compare"][0]
        labels = {a.arm: a.arm_label for a in arms if (a.config, a.task) == (arm.config, arm.task)}
        diff = f"| {labels[first]} − {labels[second]} |"
        assert any(r.startswith(diff) for r in rows), (arm.config, arm.task_label, diff)
    for p in P.figure_paths(names, figs):
        assert p.stat().st_size > 1000, p
    return arms


PAPER_FIGURES = ["fig3", "fig4", "go_phase", "fig6"]


def test_smoke_sweep_paper_figures(tmp_path, capsys):
    """The smoke sweep of the paper's Figures 3-6 with the real trainers (tabular and deep):
    results files, every figure and the report; a second invocation does no work; a results
    file truncated mid-write is detected and only its arm recomputed."""
    names = PAPER_FIGURES
    out, figs, log = _smoke(tmp_path, ",".join(names), capsys)
    assert " 0 unavailable" in log, log
    arms = _check_smoke(names, out, figs, log)
    n = len(arms)
    assert {a.config for a in arms} == {"fig3", "go_phase"} and n == 10
    assert {a.task for a in arms if a.config == "go_phase"} == {"FetchReach-v4", "PointUMaze-v1"}
    files = sorted(out.rglob("*.npz")) + sorted(figs.iterdir()) + [out / "REPORT.md"]
    assert len(files) == n + 2 * len(names) + 1
    mtimes = {p: p.stat().st_mtime_ns for p in files}
    # second invocation: every arm skipped, nothing rewritten
    _, _, log2 = _smoke(tmp_path, ",".join(names), capsys)
    assert f"[sweep] 0 arms run, {n} already done" in log2 and "[done]" not in log2
    assert {p: p.stat().st_mtime_ns for p in files} == mtimes
    # an interrupted write (truncated file) is detected and only its arm is redone; only the
    # figure drawn from it (Fig. 3: Fig. 4 shows FourRooms alone) and the report are redrawn.
    # The victim is the cheapest arm (a deep arm would be recompiled: ~1 min more of CI for
    # the same code path, results files are written and checked the same way for every arm).
    victim_arm = next(a for a in arms if a.task == "MiniGrid-LavaGapS7-v0")
    victim = victim_arm.path(out)
    victim.write_bytes(victim.read_bytes()[:1000])
    _, _, log3 = _smoke(tmp_path, ",".join(names), capsys)
    assert f"[redo] {victim_arm.name}: unreadable" in log3
    assert f"[sweep] 1 arms run, {n - 1} already done" in log3
    assert R.check(victim, R.spec_hash(victim_arm.spec())) == (True, "done")
    redrawn = {p for p in files if p.stat().st_mtime_ns != mtimes[p]}
    expected = {victim, out / "REPORT.md", *P.figure_paths(["fig3"], figs)}
    assert redrawn == expected, sorted(map(str, redrawn))


@pytest.mark.slow
def test_smoke_sweep_all(tmp_path, capsys):
    """The whole smoke sweep (`make sweep SMOKE=1`), the adaptive figure (one program per rule
    and task, so many compilations) included."""
    names = list(S.load_configs())
    out, figs, log = _smoke(tmp_path, ",".join(names), capsys)
    assert " 0 unavailable" in log, log
    _check_smoke(names, out, figs, log)


def _sweep_proc(args, env_extra, cwd):
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.pop("XLA_FLAGS", None)
    env.update(JAX_PLATFORMS="cpu", **env_extra)
    return subprocess.Popen(
        [sys.executable, "-m", "experiments.sweep", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def lavagap_configs(tmp_path: Path) -> Path:
    """A configs folder holding fig3 with its LavaGap task alone, smoke grid of 3 boards."""
    cfg = json.loads((S.CONFIG_DIR / "fig3.json").read_text())
    cfg["tasks"] = [t for t in cfg["tasks"] if t["task"] == "MiniGrid-LavaGapS7-v0"]
    cfg["tasks"][0]["smoke"]["grid"] = {"layout_seed": [0, 1, 2]}
    d = tmp_path / "configs"
    d.mkdir()
    (d / "fig3.json").write_text(json.dumps(cfg))
    return d


@pytest.mark.slow  # three sweep processes, two joined by jax.distributed: ~7 min on 2 cores
def test_two_host_sweep_writes_per_host_files_equal_to_single_host(tmp_path):
    """Two processes joined by jax.distributed run the same sweep: each writes its own runs,
    process 0 draws the figures, the merged results equal a one-process sweep bit for bit, and
    a second two-host invocation skips every arm."""
    import socket

    root = Path(__file__).resolve().parents[1]
    d = lavagap_configs(tmp_path)

    def args(out):
        return [
            "--smoke",
            "--no-progress",
            "--configs",
            str(d),
            "--out",
            str(out),
            "--figures",
            str(out / "figs"),
        ]

    def two_hosts(out):
        with socket.socket() as s:
            s.bind(("localhost", 0))
            port = s.getsockname()[1]
        procs = [
            _sweep_proc(
                args(out),
                {
                    "JAX_COORDINATOR_ADDRESS": f"localhost:{port}",
                    "JAX_NUM_PROCESSES": "2",
                    "JAX_PROCESS_ID": str(p),
                },
                root,
            )
            for p in range(2)
        ]
        logs = []
        try:
            logs = [p.communicate(timeout=900)[0] for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
        assert all(p.returncode == 0 for p in procs), "\n".join(logs)
        return logs

    multi = tmp_path / "multi"
    logs = two_hosts(multi)
    single = tmp_path / "single"
    p = _sweep_proc(args(single), {"PE_JAX_DISTRIBUTED": "0"}, root)
    log = p.communicate(timeout=900)[0]
    assert p.returncode == 0, log
    names = sorted(f.name for f in (multi / "fig3").iterdir() if not f.name.startswith("."))
    locks = sorted(f.name for f in (multi / "fig3").iterdir() if f.name.endswith(".lock"))
    assert len(locks) == 4  # one per host and arm (kept; the kernel releases them)
    assert names == sorted(
        f"MiniGrid-LavaGapS7-v0__{a}.host{h}of2.npz" for a in ("pe_on", "pe_off") for h in (0, 1)
    )
    assert (multi / "figs" / "fig3.png").exists() and (multi / "REPORT.md").exists()
    merged, one = R.load_dir(multi), R.load_dir(single)
    assert merged.keys() == one.keys() and len(one) == 2
    for key, res in one.items():
        for name, value in res.arrays.items():
            np.testing.assert_array_equal(merged[key].arrays[name], value, err_msg=name)
    logs = two_hosts(multi)
    assert all("[sweep] 0 arms run, 2 already done" in line for line in logs)


def test_default_sweep_is_the_papers_figures_extras_run_when_named(tmp_path):
    # make sweep (no --only) ran the 25 arms of the beyond-the-paper "adaptive" config too,
    # 10 of them deep (many CPU hours) although it is documented as the paper's protocol
    cfgs = S.load_configs()
    assert cfgs["adaptive"]["extra"] is True
    assert S.default_figures(cfgs) == ["fig3", "fig4", "fig6", "go_phase"]
    default = S.expand(cfgs)
    assert {a.config for a in default} == {"fig3", "go_phase"}  # fig4 / fig6 draw from them
    assert {(a.config, a.task, a.arm) for a in default} == {
        (a.config, a.task, a.arm) for a in S.expand(cfgs, ["fig3", "fig4", "go_phase", "fig6"])
    }
    # the other reading of the go phase: fig5 and its entropy figure, one name away
    assert cfgs["fig5"]["extra"] is True and cfgs["fig6_until_reached"]["extra"] is True
    for arm in S.expand(cfgs, ["go_phase"]):
        assert all(o["go_phase"] == "full_episode" for o in arm.overrides)
    for arm in S.expand(cfgs, ["fig5"]):
        assert all("go_phase" not in o for o in arm.overrides)  # the library's default
    named = S.expand(cfgs, ["adaptive"])
    assert {a.config for a in named} == {"adaptive"} and len(named) == 25
    d = _cfgs(tmp_path)
    cfg = json.loads((d / "figa.json").read_text())
    (d / "figa.json").write_text(json.dumps({**cfg, "extra": "yes"}))
    with pytest.raises(ValueError, match="config 'figa': 'extra' must be true or false"):
        S.load_configs(d)


def test_smoke_arms_of_a_deep_task_share_one_program():
    # the smoke sweep runs in CI: PE on and off of a task differ only in array leaves
    # (post_explore), so the runner compiles each task's program once
    import dataclasses

    from pe_jax.config_deep import DeepConfig

    arms = S.expand(S.load_configs(), ["fig5"], smoke=True)
    arms_full = S.expand(S.load_configs(), ["fig5"])
    fields = dataclasses.fields(DeepConfig)
    static = [f.name for f in fields if f.metadata.get("pytree_node", True) is False]
    assert static and "replay" in static
    for task in ("FetchReach-v4", "PointUMaze-v1"):
        on, off = (S.default_make_config(task, **a.overrides[0]) for a in arms if a.task == task)
        # the full arms' replay layouts differ (PE on keeps the slots it finished with); the
        # smoke block's replay fields win over the arms' task_overrides
        full = [S.default_make_config(task, **a.overrides[0]) for a in arms_full if a.task == task]
        assert [c.replay for c in full] == ["slots", "transitions"], task
        assert [f for f in static if getattr(on, f) != getattr(off, f)] == [], task
        assert on.replay == "transitions" and on.post_explore != off.post_explore


def test_pacing_config_paces_both_arms_with_fig5s_seeds():
    cfgs = S.load_configs()
    for smoke in (False, True):
        paced = S.expand(cfgs, ["pacing"], smoke=smoke)
        ref = {(a.task, a.arm): a for a in S.expand(cfgs, ["fig5"], smoke=smoke)}
        assert len(paced) == 4 and cfgs["pacing"]["extra"] is True
        for a in paced:
            rate = {"FetchReach-v4": 0.4, "PointUMaze-v1": 0.2}[a.task]
            cfg = S.default_make_config(a.task, **a.overrides[0])
            assert cfg.updates_per_step == rate
            assert cfg.updates_per_step == cfg.n_batches / (2 * cfg.go_limit) or smoke
            r = ref[(a.task, a.arm)]
            # the same runs as Fig. 5 but for the pacing and the replay (every arm on the
            # transition ring, which keeps every transition; Fig. 5's FetchReach PE on kept
            # its last 41k or so of 50k in 1250 slots): paired seeds, same budgets
            assert (a.seed, a.group, a.rep) == (r.seed, r.group, r.rep)
            assert cfg.replay == "transitions" and cfg.buffer_transitions > cfg.total_steps
            mine = ("updates_per_step", "replay", "buffer_slack")
            assert [{k: v for k, v in o.items() if k not in mine} for o in a.overrides] == [
                {k: v for k, v in o.items() if k not in mine} for o in r.overrides
            ]
            assert S.make_keys(a).shape == S.make_keys(r).shape


def test_go_phase_config_runs_fig5_with_full_rollouts():
    cfgs = S.load_configs()
    for smoke in (False, True):
        full = S.expand(cfgs, ["go_phase"], smoke=smoke)
        ref = {(a.task, a.arm): a for a in S.expand(cfgs, ["fig5"], smoke=smoke)}
        assert len(full) == 4 and not cfgs["go_phase"].get("extra", False)
        for a in full:
            cfg = S.default_make_config(a.task, **a.overrides[0])
            r = ref[(a.task, a.arm)]
            fig5 = S.default_make_config(r.task, **r.overrides[0])
            assert cfg.go_phase == "full_episode" and fig5.go_phase == "until_reached"
            assert cfg.updates_per_step is None  # the reference's block per cycle
            assert cfg.post_explore == fig5.post_explore
            # paired with Fig. 5's runs: same seeds and budgets; every transition kept
            assert (a.seed, a.group, a.rep) == (r.seed, r.group, r.rep)
            assert cfg.total_steps == fig5.total_steps and cfg.eval_every == fig5.eval_every
            assert cfg.replay == "transitions" and cfg.buffer_transitions >= cfg.total_steps
            assert S.make_keys(a).shape == S.make_keys(r).shape


def test_total_steps_pilot_budget(tmp_path, capsys):
    arms = S.expand(S.load_configs(), ["fig5"])
    short = S.with_budget(arms, 20000)
    assert all(o["total_steps"] == 20000 for a in short for o in a.overrides)
    assert all(R.spec_hash(a.spec()) != R.spec_hash(b.spec()) for a, b in zip(arms, short))
    with pytest.raises(ValueError, match=r"--total-steps 500: fig5/FetchReach-v4__pe_on: .*"
                       "'eval_every'"):  # fmt: skip
        S.with_budget(arms, 500)
    for argv, msg in (
        (["--total-steps", "0", "--out", str(tmp_path)], "--total-steps must be >= 1"),
        (["--total-steps", "20000"], "--total-steps needs --out DIR"),
    ):
        with pytest.raises(SystemExit) as e:
            S.parse_args(argv)
        assert e.value.code == 2 and msg in capsys.readouterr().err
    out = tmp_path / "pilot"
    assert S.main(["--only", "fig5", "--total-steps", "500", "--out", str(out)]) == 2
    assert "'eval_every' must lie in [1, 500]" in capsys.readouterr().out and not out.exists()


def test_fig5_replay_keeps_every_transition_of_fetchreach_pe_off():
    # replication doc: a 1e6-transition replay, i.e. nothing is dropped in a 50k-step run. Episode
    # slots hold slot_len steps each; PE off's 2-4-step episodes (measured in the sweep's
    # checkpoint: 1250 slots held 3.0k of 45k transitions) use the flat transition ring
    cfgs = S.load_configs()
    arms = {(a.task, a.arm): a for a in S.expand(cfgs, ["fig5"])}
    off = S.default_make_config("FetchReach-v4", **arms[("FetchReach-v4", "pe_off")].overrides[0])
    on = S.default_make_config("FetchReach-v4", **arms[("FetchReach-v4", "pe_on")].overrides[0])
    # the ring holds every transition of the run, the last cycle's overshoot included
    assert off.replay == "transitions" and off.buffer_slack is None
    assert off.buffer_transitions == off.total_steps + off.n_rollouts_per_cycle * off.slot_len
    # PE on's episodes last go + n_pe >= 31 steps once goals are reached: 1250 slots hold
    # at least 38.75k transitions (its spec, and so its finished results, are unchanged)
    assert on.buffer_slack is None and on.buffer_episodes == 1250 and on.replay == "slots"
    # PointUMaze PE on: go + 50 post-exploration steps per reached goal; 26667 slots keep
    # every transition while episodes average 18.75 steps or more (its finished run held all)
    pu = {a: S.default_make_config("PointUMaze-v1", **arms[("PointUMaze-v1", a)].overrides[0])
          for a in ("pe_on", "pe_off")}  # fmt: skip
    assert pu["pe_on"].replay == "slots" and pu["pe_on"].buffer_episodes == 26667
    assert pu["pe_on"].buffer_episodes * 18.75 >= pu["pe_on"].total_steps
    # PE off's go-only episodes shorten as it learns: the ring keeps every transition
    assert pu["pe_off"].replay == "transitions" and pu["pe_off"].buffer_slack is None
    assert pu["pe_off"].buffer_transitions > pu["pe_off"].total_steps


def test_sweep_exits_0_when_another_process_finished_its_busy_arms(tmp_path, monkeypatch):
    """Two sweeps on one --out both exited 3 although every arm got done between them (each
    had marked the other's arms busy); an arm held by another process now counts as done
    when its results are on disk as the sweep ends, and as undone (3) otherwise."""
    real = S.run_sweep
    logs: list[str] = []

    def held_elsewhere(still_running):
        def run(arms, out, **kw):
            kw.update(make_config=fake_make_config, run_arm=fake_run_arm, log=logs.append)
            outcomes = real(arms, out, **kw)  # stands in for both processes' work
            if still_running:
                arms[1].path(out).unlink()
            return [o._replace(status="busy") if i == 1 else o for i, o in enumerate(outcomes)]

        return run

    monkeypatch.setattr(S, "log_line", logs.append)
    out = tmp_path / "r"
    argv = ["--only", "fig3", "--smoke", "--no-progress", "--out", str(out), "--no-figures"]
    argv += ["--tasks", "MiniGrid-LavaGapS7-v0"]
    monkeypatch.setattr(S, "run_sweep", held_elsewhere(still_running=False))
    assert S.main(argv) == 0
    assert not any("not run" in line for line in logs)
    monkeypatch.setattr(S, "run_sweep", held_elsewhere(still_running=True))
    assert S.main([*argv, "--force"]) == S.EXIT_INCOMPLETE
    assert logs[-1] == (
        "[sweep] 1 arm(s) not run (run by another process): fig3/MiniGrid-LavaGapS7-v0__pe_off"
    )


def test_list_columns_stay_apart_for_every_config_and_task(tmp_path):
    """``--list --only adaptive`` printed ``adaptiveMiniGrid-LavaGapS7-v0``: the figure column
    was 8 characters wide and "adaptive" has 8."""
    cfgs = S.load_configs()
    arms = S.expand(cfgs)
    logs: list[str] = []

    def budget_only(task, **ov):
        raise S.Unavailable("not needed for the listing")

    S.list_arms(arms, tmp_path / "none", make_config=budget_only, log=logs.append)
    for arm, line in zip(arms, logs[1:-1], strict=True):
        assert line.split()[:3] == [arm.config, arm.task, arm.arm], line


def test_list_shows_an_arm_done_on_several_hosts_as_done(tmp_path):
    """``--list`` (one process) checked only ``<task>__<arm>.npz``: an arm finished by a 2-host
    sweep (``.host0of2.npz`` and ``.host1of2.npz``, valid, this spec) was listed "missing"."""
    from experiments import results as R
    from tests.test_sweep import fake_make_config

    cfgs = one_task_cfgs(tmp_path, reps=2)
    arm = S.expand(cfgs)[0]
    out = tmp_path / "r"
    h = R.spec_hash(arm.spec())
    for p, idx in ((0, [0]), (1, [1])):
        arrays = {**curves(1, k=4), "run_index": np.asarray(idx, np.int32)}
        meta = {"spec": arm.spec(), "spec_hash": h, "n_runs": 1, "num_evals": 4}
        R.write(arm.path(out, f".host{p}of2"), arrays, meta)
    logs: list[str] = []
    S.list_arms([arm], out, make_config=fake_make_config, log=logs.append)
    assert logs[1].endswith("done (2 hosts)"), logs[1]
    arm.path(out, ".host1of2").unlink()  # one host's part missing: not done
    logs.clear()
    S.list_arms([arm], out, make_config=fake_make_config, log=logs.append)
    assert logs[1].endswith("1/2 parts done (0)"), logs[1]  # not "done"


def test_skipped_arm_removes_a_stale_results_temporary(tmp_path):
    """A ``--force`` rewrite killed mid-write leaves ``.<task>__<arm>.npz.<random>.tmp`` next
    to the still valid results file; the next sweep skipped the arm and left the temporary
    (up to a results file's size) for ever: only a re-run arm cleaned its temporaries."""
    from tests.test_sweep import fake_make_config, fake_run_arm

    cfgs = one_task_cfgs(tmp_path, reps=2)
    out = tmp_path / "r"
    (arm, _) = fake_sweep(cfgs, out)
    path = arm.path(out)
    tmp = path.with_name(f".{path.name}.k1ll3d.tmp")
    tmp.write_bytes(b"half a results file")
    (outcome,) = S.run_sweep(
        [arm],
        out,
        make_config=fake_make_config,
        run_arm=fake_run_arm,
        progress=False,
        log=lambda s: None,
    )
    assert outcome.status == "skipped" and not tmp.exists() and path.exists()


def test_arm_held_by_another_process_is_left_to_it(tmp_path, monkeypatch):
    """Two sweeps sharing a results folder ran the same arm twice and deleted each other's
    temporaries; now an arm whose lock another process holds is skipped as "busy" (its files
    untouched), the other arms run, and the exit status says the sweep is incomplete."""
    import subprocess
    import sys

    from tests.test_sweep import _cfgs, fake_make_config, fake_run_arm

    cfgs = S.load_configs(_cfgs(tmp_path))
    arms = S.expand(cfgs, only=["figa"])
    out = tmp_path / "r"
    held = arms[1].path(out)
    held.parent.mkdir(parents=True)
    tmp = held.parent / f".{held.name}.123.tmp"  # the other process's write in progress
    tmp.write_bytes(b"half")
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(held.parent / f".{held.name}.lock")],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        logs: list[str] = []
        outcomes = S.run_sweep(
            arms, out, make_config=fake_make_config, run_arm=fake_run_arm, progress=False,
            log=logs.append,
        )  # fmt: skip
        assert [o.status for o in outcomes] == ["done", "busy", "done", "done"]
        assert tmp.exists() and not held.exists()  # the holder's files are not touched
        assert f"[busy] {arms[1].name}: another sweep process is running this arm" in logs[1]
        assert logs[-1].startswith("[sweep] 3 arms run, 0 already done, 0 unavailable, 1 running")
    finally:
        holder.communicate("")  # releases the lock and exits
    outcomes = S.run_sweep(
        arms, out, make_config=fake_make_config, run_arm=fake_run_arm, progress=False,
        log=lambda s: None,
    )  # fmt: skip
    assert [o.status for o in outcomes] == ["skipped", "done", "skipped", "skipped"]
