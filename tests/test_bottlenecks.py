"""The bottlenecks figure: its config (tasks ordered by bottlenecks, paired PE on/off runs), the
per-task effect and the verdict on the paper's prediction from synthetic results, and a smoke
sweep of two of its tasks through ``python -m experiments.sweep --only bottlenecks``."""

import copy
from pathlib import Path

import numpy as np
import pytest

from experiments import plot as P
from experiments import report as REP
from experiments import results as R
from experiments import specs as S
from experiments import stats as ST
from experiments import sweep


def test_bottlenecks_config_runs_paired_arms_of_at_least_20_runs():
    """An extra figure (not in the paper's default sweep), PE on vs off on MultiRoom and the
    gridworld families, every task with its bottlenecks, 20 runs per arm on the same seeds."""
    cfgs = S.load_configs()
    cfg = cfgs["bottlenecks"]
    assert cfg["extra"] is True and "bottlenecks" not in S.default_figures(cfgs)
    assert cfg["plot"]["kind"] == "effect_vs_size" and cfg["compare"] == [["pe_on", "pe_off"]]
    tasks = [t["task"] for t in cfg["tasks"]]
    assert "MiniGrid-MultiRoom-N2-S4-v0" in tasks
    assert {t["bottlenecks"] for t in cfg["tasks"]} >= {1, 2, 3, 5}
    arms = S.expand(cfgs, ["bottlenecks"])
    assert len(arms) == 2 * len(tasks)
    for a in arms:
        assert a.n_runs >= 20
    by_task = {}
    for a in arms:
        by_task.setdefault(a.task, []).append(a)
    for on, off in by_task.values():  # paired: same grid points and repetitions
        assert on.group == off.group and on.rep == off.rep
    smoke = S.expand(cfgs, ["bottlenecks"], smoke=True)
    assert all(a.n_runs == 2 for a in smoke)


def test_effect_vs_size_needs_bottlenecks_per_task(tmp_path):
    """A task entry without an int ``bottlenecks`` is refused, naming the task."""
    cfg = copy.deepcopy(S.load_configs()["bottlenecks"])
    next(t for t in cfg["tasks"] if t["task"] == "MiniGrid-LavaGapS6-v0").pop("bottlenecks")
    (tmp_path / "bottlenecks.json").write_text(__import__("json").dumps(cfg))
    with pytest.raises(ValueError, match="MiniGrid-LavaGapS6-v0: an effect_vs_size plot needs"):
        S.load_configs(tmp_path)


def _fake(success_end: float, coverage: float, n: int = 12, seed: int = 0) -> R.Results:
    """Results of ``n`` runs with success rising linearly to about ``success_end``."""
    rng = np.random.default_rng(seed)
    steps = np.tile(np.arange(1, 6) * 100.0, (n, 1))
    end = np.clip(success_end + 0.02 * rng.standard_normal(n), 0, 1)
    success = end[:, None] * np.linspace(0.2, 1.0, 5)[None]
    cov = np.full((n, 5), coverage) + rng.integers(0, 2, (n, 1))
    arrays = {
        "env_steps": steps,
        "success": success,
        "coverage": cov,
        "entropy": np.log(cov),
        "run_group": np.arange(n) % 3,
        "run_rep": np.arange(n) // 3,
    }
    return R.Results(arrays, {"n_runs": n, "num_evals": 5}, Path("fake.npz"))


def _cfg(bottlenecks):
    return {
        "compare": [["pe_on", "pe_off"]],
        "arms": [{"name": "pe_on", "label": "PE on"}, {"name": "pe_off", "label": "PE off"}],
        "tasks": [
            {"task": f"T{b}", "label": f"T{b}", "bottlenecks": b, "cells": 10 * b}
            for b in bottlenecks
        ],
    }


def test_task_effects_are_the_paired_bootstrap_differences():
    """Per task, Δ of each metric equals :func:`experiments.stats.bootstrap_diff` of the
    report's per-run values, paired and stratified by grid point."""
    cfg = _cfg([1, 3])
    res = {
        ("T1", "pe_on"): _fake(0.9, 10, seed=1),
        ("T1", "pe_off"): _fake(0.88, 10, seed=2),
        ("T3", "pe_on"): _fake(0.8, 30, seed=3),
        ("T3", "pe_off"): _fake(0.4, 20, seed=4),
    }
    effects = REP.task_effects(cfg, res, n_resamples=500, seed=0)
    assert [t["task"] for t, _ in effects] == ["T1", "T3"]
    on, off = res[("T3", "pe_on")].arrays, res[("T3", "pe_off")].arrays
    want = ST.bootstrap_diff(
        ST.normalised_auc(on["env_steps"], on["success"]),
        ST.normalised_auc(off["env_steps"], off["success"]),
        on["run_group"],
        n_resamples=500,
        seed=0,
    )
    assert effects[1][1]["AUC (success)"] == want
    assert effects[1][1]["final coverage"].mean == pytest.approx(
        on["coverage"][:, -1].mean() - off["coverage"][:, -1].mean()
    )
    assert set(effects[0][1]) == set(REP.EFFECT_METRICS)


@pytest.mark.parametrize(
    "gaps, word",
    [
        ({1: 0.0, 3: 0.4}, "**holds**"),  # fades with one bottleneck, persists with three
        ({1: 0.4, 3: 0.0}, "**does not hold**"),  # the other way round
        ({1: 0.0, 3: 0.0}, "**does not hold**"),  # no effect anywhere
    ],
)
def test_effect_verdict_reads_the_auc_intervals(gaps, word):
    """The verdict compares the tasks of the fewest and the most bottlenecks."""
    cfg = _cfg(sorted(gaps))
    res = {}
    for b, gap in gaps.items():
        res[(f"T{b}", "pe_on")] = _fake(0.5 + gap, 10, seed=b)
        res[(f"T{b}", "pe_off")] = _fake(0.5, 10, seed=b)
    effects = REP.task_effects(cfg, res, n_resamples=500, seed=0)
    text = REP.effect_verdict(effects, "PE on")
    assert word in text, text


def test_smoke_sweep_bottlenecks_multiroom(tmp_path, capsys):
    """``--smoke --only bottlenecks`` on MultiRoom N2-S4 (the real trainer; the other tasks
    are gridworlds the paper's smoke sweep runs): results files, the effect figure and the
    report's effect section."""
    out, figs = tmp_path / "results", tmp_path / "figures"
    tasks = "MiniGrid-MultiRoom-N2-S4-v0"
    argv = ["--smoke", "--only", "bottlenecks", "--tasks", tasks, "--out", str(out)]
    assert sweep.main([*argv, "--figures", str(figs), "--no-progress"]) == 0
    cfgs = S.load_configs()
    arms = [a for a in S.expand(cfgs, ["bottlenecks"], smoke=True) if a.task in tasks]
    assert len(arms) == 2
    for arm in arms:
        assert R.check(arm.path(out), R.spec_hash(arm.spec())) == (True, "done")
    mr = R.load(S.expand(cfgs, ["bottlenecks"], smoke=True)[0].path(out))
    assert mr.meta["configs"][0]["task"] == "MiniGrid-MultiRoom-N2-S4-v0"
    assert all(p.exists() for p in P.figure_paths(["bottlenecks"], figs))
    report = (out / "REPORT.md").read_text()
    assert "### The effect of PE on against the number of bottlenecks" in report
    assert "| MultiRoom N2-S4 | 1 | 8.7 |" in report


def _reachable_bins(task: str) -> int:
    """Goal-space bins of a point maze whose centre the robot's centre can occupy: inside a free
    cell and outside every block grown by the collision radius (the rule of the evaluation
    goals, on the bin grid instead of the 1 x 1 grid)."""
    import pe_jax
    from envs.point_maze import MAZES
    from envs.point_umaze import COLLISION_RADIUS, MAZE_SCALING

    maze = MAZES[{"PointUMaze-v1": "UMaze", "Point4Rooms-v1": "4Rooms"}.get(task, "LongCorridor")]
    n = pe_jax.config(task).n_bins
    lo, hi = (np.asarray(v, float) for v in maze.goal_box())
    half, grown = MAZE_SCALING / 2, MAZE_SCALING / 2 + COLLISION_RADIUS
    x = lo[0] + (np.arange(n) + 0.5) * (hi[0] - lo[0]) / n
    y = lo[1] + (np.arange(n) + 0.5) * (hi[1] - lo[1]) / n
    X, Y = np.meshgrid(x, y)
    free = np.zeros(X.shape, bool)
    wall = np.zeros(X.shape, bool)
    ri, rj = next((i, j) for i, r in enumerate(maze.layout) for j, c in enumerate(r) if c == "R")
    for i, row in enumerate(maze.layout):
        for j, c in enumerate(row):
            cx, cy = MAZE_SCALING * (j - rj), MAZE_SCALING * (i - ri)
            if c in "RE":
                free |= (abs(X - cx) < half) & (abs(Y - cy) < half)
            elif c == "B":
                wall |= (abs(X - cx) < grown) & (abs(Y - cy) < grown)
    return int(np.sum(free & ~wall))


def test_maze_bottlenecks_config_orders_the_point_mazes_with_20_paired_runs():
    """The deep counterpart: an extra figure over the three point mazes, ordered by their
    bottlenecks, 20 paired runs per arm, one budget, full-length roll-outs; ``cells`` is the
    count of reachable goal-space bins (the unit of the deep agent's coverage)."""
    cfgs = S.load_configs()
    cfg = cfgs["maze_bottlenecks"]
    assert cfg["extra"] is True and "maze_bottlenecks" not in S.default_figures(cfgs)
    assert cfg["plot"]["kind"] == "effect_vs_size"
    tasks = [t["task"] for t in cfg["tasks"]]
    assert tasks == ["PointUMaze-v1", "Point4Rooms-v1", "PointLongCorridor-v1"]
    assert [t["bottlenecks"] for t in cfg["tasks"]] == [1, 2, 3]
    for t in cfg["tasks"]:
        assert t["cells"] == _reachable_bins(t["task"]), t["task"]
    arms = S.expand(cfgs, ["maze_bottlenecks"])
    assert len(arms) == 6 and all(a.n_runs >= 20 for a in arms)
    budgets = {dict(a.overrides[0])["total_steps"] for a in arms}
    assert budgets == {500_000}
    for a in arms:
        assert all(dict(o)["go_phase"] == "full_episode" for o in a.overrides)
    on = [a for a in arms if a.arm == "pe_on"]
    off = [a for a in arms if a.arm == "pe_off"]
    for x, y in zip(on, off, strict=True):
        assert x.task == y.task and x.group == y.group and x.rep == y.rep
