"""Statistics (bootstrap intervals, AUC) against references, and REPORT.md / figures built
from synthetic results files (test data from ``tests.test_sweep.fake_run_arm``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import plot as P
from experiments import report as Rep
from experiments import stats as St
from experiments import sweep as S
from tests.sweep_fixtures import fake_sweep, one_task_cfgs, options
from tests.test_sweep import _cfgs, fake_make_config, fake_run_arm


def test_auc_matches_trapezoid_reference():
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.uniform(50, 150, size=(4, 9)), axis=1)
    y = rng.uniform(size=(4, 9))
    ref = np.array([np.trapezoid(y[i], x[i]) / (x[i, -1] - x[i, 0]) for i in range(4)])
    np.testing.assert_allclose(St.normalised_auc(x, y), ref, rtol=1e-12)
    np.testing.assert_allclose(St.normalised_auc(x[0], np.ones((2, 9))), [1.0, 1.0])
    np.testing.assert_allclose(St.final_value(y), y[:, -1])


def test_bootstrap_ci_against_scipy():
    from scipy import stats as sps

    rng = np.random.default_rng(2)
    v = rng.normal(0.6, 0.2, size=30)
    iv = St.bootstrap_ci(v, n_resamples=20000)
    ref = sps.bootstrap(
        (v,), np.mean, n_resamples=20000, method="percentile", random_state=np.random.default_rng(3)
    ).confidence_interval
    assert iv.mean == pytest.approx(v.mean())
    assert iv.lo == pytest.approx(ref.low, abs=0.01) and iv.hi == pytest.approx(ref.high, abs=0.01)
    # normal-theory check of the width: ±1.96 s/√n
    half = 1.96 * v.std(ddof=0) / np.sqrt(v.size)
    assert (iv.hi - iv.lo) / 2 == pytest.approx(half, rel=0.1)


def test_bootstrap_is_reproducible_and_stratified():
    v = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    g = np.array([0, 0, 0, 1, 1, 1])
    assert St.bootstrap_ci(v, g) == St.bootstrap_ci(v, g)
    # stratified: every resample keeps three runs of each group, so the mean is always 0.5
    iv = St.bootstrap_ci(v, g)
    assert iv.lo == iv.hi == 0.5
    idx = St.resample_indices(6, g, n_resamples=100, seed=0)
    assert np.all(np.isin(idx[:, :3], [0, 1, 2])) and np.all(np.isin(idx[:, 3:], [3, 4, 5]))
    assert St.bootstrap_ci(v).lo < 0.5 < St.bootstrap_ci(v).hi  # unstratified varies


def test_paired_difference():
    rng = np.random.default_rng(4)
    base = rng.normal(0, 1, 40)  # large between-run spread, shared by both arms
    a, b = base + 0.1, base
    paired = St.bootstrap_diff(a, b)
    indep = St.bootstrap_diff(a, b, paired=False)
    assert paired.mean == pytest.approx(0.1)
    assert paired.lo == pytest.approx(0.1) and paired.hi == pytest.approx(0.1)
    assert indep.lo < 0 < indep.hi  # pairing is what resolves the difference
    with pytest.raises(ValueError):
        St.bootstrap_diff(a, b[:10])


def test_mean_and_se():
    y = np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 8.0]])
    m, se = St.mean_and_se(y)
    np.testing.assert_allclose(m, [2.0, 4.0])
    np.testing.assert_allclose(se, y.std(axis=0, ddof=1) / np.sqrt(3))
    assert np.all(St.mean_and_se(y[:1])[1] == 0)


@pytest.fixture
def synthetic_results(tmp_path):
    """A results folder of the synthetic two-figure configs (test data)."""
    cfgs = S.load_configs(_cfgs(tmp_path))
    arms = S.expand(cfgs)
    out = tmp_path / "results"
    S.run_sweep(
        arms,
        out,
        make_config=fake_make_config,
        run_arm=fake_run_arm,
        progress=False,
        log=lambda s: None,
    )
    return cfgs, arms, out


def test_report_numbers_and_sections(synthetic_results):
    cfgs, arms, out = synthetic_results
    path = Rep.write_report(out, cfgs, log=lambda s: None, n_resamples=2000)
    text = path.read_text()
    assert "## figa: synthetic" in text and "### A (`TaskA`)" in text and "### B (`TaskB`)" in text
    assert "Its runs are also drawn in: figb." in text
    assert "| PE on − PE off |" in text and "paired (same seeds, layouts)" in text
    # the PE on final success of TaskA, recomputed directly from the file
    from experiments import results as R

    r = R.load(arms[0].path(out))
    iv = St.bootstrap_ci(r.arrays["success"][:, -1], r.arrays["run_group"], n_resamples=2000)
    assert Rep._fmt(iv) in text
    assert "CPU (" in text and "Total wall time" in text
    # the synthetic PE effect is positive and resolved on AUC
    on, off = R.load(arms[0].path(out)), R.load(arms[1].path(out))
    auc = lambda r: St.normalised_auc(r.arrays["env_steps"], r.arrays["success"])
    d = St.bootstrap_diff(auc(on), auc(off), on.arrays["run_group"], n_resamples=2000)
    assert d.lo > 0 and (Rep._fmt(d) + " *") in text
    # up to date: not rewritten; newer results: rewritten
    logs = []
    assert Rep.write_report(out, cfgs, log=logs.append) is None and "up to date" in logs[0]


def test_report_curve_table_reads_the_curves(synthetic_results):
    cfgs, arms, out = synthetic_results
    from experiments import results as R

    # figa's own success and figb's (drawn from figa's runs) entropy
    assert Rep.curve_metrics("figa", cfgs) == ["success", "entropy"]
    loaded = [(a.arm, R.load(a.path(out))) for a in arms if a.task == "TaskA"]
    header, rows = Rep.curve_table(loaded, ["success", "entropy"], points=(0.5, 1.0))
    steps = np.mean([r.arrays["env_steps"].mean(0) for _, r in loaded], axis=0)
    k = steps.size
    assert header == [
        "metric, arm",
        Rep._steps_label(steps[k // 2 - 1]),
        Rep._steps_label(steps[-1]),
    ]
    assert [r[0] for r in rows] == [
        "success, pe_on",
        "success, pe_off",
        "entropy, pe_on",
        "entropy, pe_off",
    ]
    # a cell: the mean over runs and its standard error (ddof 1) at that evaluation
    y = loaded[1][1].arrays["entropy"][:, -1].astype(np.float64)
    assert rows[3][2] == f"{y.mean():.3g} ± {y.std(ddof=1) / np.sqrt(y.size):.2g}"
    # arms on other evaluation schedules: no table
    other = loaded[1][1]._replace(
        arrays={**loaded[1][1].arrays, "env_steps": loaded[1][1].arrays["env_steps"] * 2}
    )
    assert Rep.curve_table([loaded[0], ("x", other)], ["success"]) is None
    text = Rep.build_report(out, cfgs, n_resamples=200)
    assert (
        "| metric, arm |" in text and "| success, PE on |" in text and "| entropy, PE off |" in text
    )
    assert [Rep._steps_label(v) for v in (1000, 500142, 1.2e6, 60)] == ["1k", "500k", "1.2M", "60"]


def test_curve_figures_from_results_alone(synthetic_results):
    cfgs, _, out = synthetic_results
    figs = out.parent / "figures"
    logs = []
    written = P.draw_figures(out, figs, ["figa", "figb"], cfgs, log=logs.append)
    assert written == {
        "figa": P.figure_paths(["figa"], figs),
        "figb": P.figure_paths(["figb"], figs),
    }
    for p in P.figure_paths(["figa", "figb"], figs):
        assert p.stat().st_size > 1000
    assert P.draw_figures(out, figs, ["figa"], cfgs, log=logs.append) == {"figa": []}


def test_traces_heatmaps_figure(synthetic_results, tmp_path):
    cfgs, arms, out = synthetic_results
    cfgs = dict(cfgs)
    cfgs["figc"] = {
        "name": "figc",
        "source": "figa",
        "plot": {
            "kind": "traces_heatmaps",
            "task": "TaskA",
            "select": {"eps": 0.3},
            "at_steps": 1000,
        },
    }
    from experiments import results as R

    r = R.load(arms[0].path(out))
    assert P.nearest_eval(r.arrays["env_steps"], 1000) == 1
    runs = P._selected_runs(r, {"eps": 0.3})
    np.testing.assert_array_equal(runs, [3, 4, 5])
    assert P.pick_trace(r, runs, 1) == 3  # PE on: first selected run with post-exploration
    written = P.draw_figures(out, tmp_path / "f", ["figc"], cfgs, log=lambda s: None)
    assert [p.suffix for p in written["figc"]] == [".png", ".pdf"]


def test_figure_without_results_is_skipped(tmp_path):
    cfgs = S.load_configs(_cfgs(tmp_path))
    logs = []
    assert P.draw_figures(tmp_path / "none", tmp_path / "f", ["figa"], cfgs, log=logs.append) == {
        "figa": []
    }
    assert "skipped" in logs[0]
    assert json.dumps(cfgs)  # configs stay plain data


def test_single_run_strata_fall_back_to_unstratified():
    v = np.array([0.1, 0.5, 0.9])
    assert St.bootstrap_ci(v, np.array([0, 1, 2])) == St.bootstrap_ci(v)
    assert St.bootstrap_ci(v, np.array([0, 1, 2])).lo < St.bootstrap_ci(v).hi


def test_optional_metrics_grad_steps_and_arms_without_them(tmp_path):
    """``grad steps / env step`` (from the deep trainer's ``grad_steps``) is a column; an arm
    of older code without it gets "n/a (not recorded)" in its own cell: the columns of the
    other arms no longer shift left, and the difference row no longer raises KeyError."""
    from experiments import results as R

    n, k = 4, 3
    steps = np.tile(np.array([1000, 2000, 3000]), (n, 1))
    base = {
        "env_steps": steps,
        "success": np.tile(np.linspace(0.2, 0.8, k), (n, 1)),
        "coverage": np.ones((n, k)),
        "entropy": np.ones((n, k)),
        "run_group": np.zeros(n, np.int32),
        "run_rep": np.arange(n, dtype=np.int32),
    }
    new = R.Results({**base, "grad_steps": steps * 2}, {"n_runs": n}, tmp_path / "a.npz")
    old = R.Results(dict(base), {"n_runs": n}, tmp_path / "b.npz")
    header, rows = Rep.task_table([("PE on", new), ("PE off", old)], n_resamples=200, seed=0)
    col = header.index("grad steps / env step")
    assert rows[0][col].startswith("2 ") and rows[1][col] == "n/a (not recorded)"
    assert rows[1][header.index("final coverage")].startswith("1 ")
    dh, drows = Rep.diff_rows([("PE on − PE off", new, old)], n_resamples=200, seed=0)
    assert drows[0][dh.index("Δ grad steps / env step")] == "n/a (not recorded)"
    assert drows[0][dh.index("Δ AUC (success)")].startswith("0 ")


def test_report_flags_results_of_another_spec(synthetic_results):
    """A config edited after its arm ran (or a --total-steps pilot) left REPORT.md describing
    the new config above the old numbers with nothing to tell them apart; the arm now gets a
    note naming the fields that differ."""
    import copy

    cfgs, arms, out = synthetic_results
    assert "**Note:**" not in Rep.build_report(out, cfgs, n_resamples=200)
    edited = copy.deepcopy(cfgs)
    edited["figa"]["arms"][1]["overrides"]["post_explore"] = 0.5
    text = Rep.build_report(out, edited, n_resamples=200)
    notes = [line for line in text.splitlines() if line.startswith("**Note:**")]
    assert len(notes) == 2  # PE off of TaskA and of TaskB; PE on is unchanged
    assert all(
        "PE off's results were computed for another spec" in n
        and "`post_explore` 0.0 (results) vs 0.5 (config)" in n
        for n in notes
    )


def test_figures_mark_results_of_another_spec(synthetic_results):
    """A figure drawn from results of an edited config used to show them under the arm's
    label as if they were the config's; the legend entry and the log now say so (the report
    already did), and only for the arms that differ."""
    import copy

    from experiments import results as R

    cfgs, arms, out = synthetic_results
    edited = copy.deepcopy(cfgs)
    edited["figa"]["arms"][1]["overrides"]["post_explore"] = 0.5
    res = {(a.task, a.arm): R.load(a.path(out)) for a in arms if a.config == "figa"}
    logs = []
    assert P.mark_stale("figa", cfgs, res, logs.append) == res and not logs
    marked = P.mark_stale("figb", edited, res, logs.append)  # figb draws figa's runs
    stale = {k for k, r in marked.items() if "stale" in r.meta}
    assert stale == {("TaskA", "pe_off"), ("TaskB", "pe_off")}
    assert len(logs) == 2 and all("post_explore" in m and "another spec" in m for m in logs)
    style = {"label": "PE off"}
    r = marked[("TaskA", "pe_off")]
    assert P._curve_label(style, r, 3) == "PE off (n=3, other spec: post_explore)"
    assert P._curve_label({"label": "PE on"}, marked[("TaskA", "pe_on")], 3) == "PE on (n=3)"
    # a figure drawn before the edit is not kept as "up to date": the config changed, not
    # the results files, and the legend on disk must say so
    figs = out.parent / "figures"
    assert P.draw_figures(out, figs, ["figa"], cfgs, log=logs.append)["figa"]
    assert P.draw_figures(out, figs, ["figa"], cfgs, log=logs.append) == {"figa": []}
    logs.clear()
    assert P.draw_figures(out, figs, ["figa"], edited, log=logs.append)["figa"]
    assert sum("is drawn from results of another spec" in m for m in logs) == 2
    assert not any("up to date" in m for m in logs)


@pytest.mark.parametrize("value", ["0", "-5"])
def test_report_resamples_below_one_is_a_cli_error(tmp_path, value, capsys):
    """``report --resamples 0`` crashed in ``np.quantile`` (IndexError) and ``-5`` in
    ``rng.integers`` (negative dimensions), after loading every results file; with no results
    it even exited 0."""
    from experiments import report as Rep

    with pytest.raises(SystemExit) as e:
        Rep.main(["--results", str(tmp_path), "--resamples", value])
    assert e.value.code == 2 and "--resamples" in capsys.readouterr().err


def test_report_with_one_seed_claims_no_difference(tmp_path):
    """``--seeds 1`` on Fig. 5 (one run per arm): REPORT.md marked the PE on − off difference
    ``*`` and wrote "AUC: PE on higher" from a single pair of runs."""
    from experiments import report as Rep

    cfgs = one_task_cfgs(tmp_path, reps=1)
    fake_sweep(cfgs, tmp_path / "r")
    text = Rep.build_report(tmp_path / "r", cfgs, n_resamples=500)
    diff = [line for line in text.splitlines() if line.startswith("| PE on − PE off |")]
    assert len(diff) == 1, text
    assert " *" not in diff[0] and "higher" not in diff[0] and "lower" not in diff[0], diff[0]
    rows = [line for line in text.splitlines() if line.startswith("| PE on | 1 |")]
    assert len(rows) == 1 and "no interval" in rows[0], text


def test_report_task_line_with_arms_of_different_sizes(tmp_path):
    """After ``--arms pe_off --seeds 3`` (or with arms of other budgets), the line above a
    task's table still said "<n> runs per arm, <k> evaluations" with the first arm's numbers."""
    from experiments import report as Rep

    cfgs = one_task_cfgs(tmp_path, reps=2, arms_overrides={"pe_off": {"eval_every": 500}})
    out = tmp_path / "r"
    fake_sweep(cfgs, out)
    pe_off = S.select(S.expand(cfgs, seeds=3), [], ["pe_off"])
    fake_sweep(cfgs, out, arms=pe_off)
    text = Rep.build_report(out, cfgs, n_resamples=500)
    assert "runs per arm" not in text, text
    assert "PE on: 2 runs, 4 evaluations, 1,000 env steps per run" in text, text
    assert "PE off: 3 runs, 2 evaluations, 1,000 env steps per run" in text, text
    assert "| PE off | 3 |" in text and "independent" in text
    # arms of the same size keep the one-line summary
    (tmp_path / "s").mkdir()
    same = one_task_cfgs(tmp_path / "s", reps=2)
    fake_sweep(same, tmp_path / "s" / "r")
    text = Rep.build_report(tmp_path / "s" / "r", same, n_resamples=500)
    assert "2 runs per arm, 4 evaluations, 1,000 env steps per run." in text


def test_report_with_nan_success_when_eval_goal_set_is_off(tmp_path):
    """Deep runs with ``eval_goal_set`` off have NaN success: its columns read n/a, the other
    metrics (task success among them) still get intervals and differences."""
    from experiments import report as Rep
    from tests.test_sweep import fake_run_arm

    def nan_success(configs, keys, **kw):
        out = fake_run_arm(configs, keys, **kw)
        out["task_success"] = out["success"].copy()
        out["success"] = np.full_like(out["success"], np.nan)
        return out

    cfgs = one_task_cfgs(tmp_path, reps=4)
    out = tmp_path / "r"
    fake_sweep(cfgs, out, run_arm=nan_success)
    text = Rep.build_report(out, cfgs, n_resamples=500)
    (row,) = [line for line in text.splitlines() if line.startswith("| PE on | 4 |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:4] == ["n/a (non-finite)", "n/a (non-finite)"]  # final success, AUC
    assert all("[" in c for c in cells[4:7])  # coverage, entropy, task success
    (diff,) = [line for line in text.splitlines() if line.startswith("| PE on − PE off |")]
    cells = [c.strip() for c in diff.strip("|").split("|")]
    assert cells[1:3] == ["n/a (non-finite)", "n/a (non-finite)"] and cells[-1] == "n/a"
    assert "[" in cells[5]  # Δ final task success


def test_report_preamble_does_not_call_unpaired_differences_paired(tmp_path):
    """REPORT.md said "Differences are resampled paired (same run indices for both arms)"
    for every difference, also above a table whose pairing column reads "independent" (arms of
    other seeds)."""
    from experiments import report as Rep

    cfgs = one_task_cfgs(tmp_path, reps=2)
    out = tmp_path / "r"
    fake_sweep(cfgs, out)
    from tests.test_sweep import fake_make_config, fake_run_arm

    S.run_sweep(
        S.select(S.expand(cfgs, seeds=3), [], ["pe_off"]),
        out,
        make_config=fake_make_config,
        run_arm=fake_run_arm,
        progress=False,
        log=lambda s: None,
    )
    text = Rep.build_report(out, cfgs, n_resamples=200)
    assert "| independent |" in text
    preamble = text.split("## ")[0]
    assert "for both arms: same seeds and layouts);" not in preamble, preamble
    assert "else each arm independently" in preamble


def test_report_usage_docstring_lists_every_option(capsys):
    """The usage block of the module docstring names every option of ``--help``."""
    import importlib

    mod = importlib.import_module("experiments.report")
    opts = options(mod.main, capsys)
    usage = mod.__doc__.split("Usage::")[1].split("\n\n")[1]
    assert opts and not sorted(o for o in opts if o not in usage)


def _reading_results(on_end: float, off_end: float, on_entropy: float, n: int = 10, seed: int = 0):
    from pathlib import Path

    from experiments import results as R

    rng = np.random.default_rng(seed)
    steps = np.tile(np.arange(1, 6) * 100.0, (n, 1))
    out = {}
    for arm, end, ent in (("pe_on", on_end, on_entropy), ("pe_off", off_end, 1.0)):
        e = np.clip(end + 0.01 * rng.standard_normal(n), 0, 1)
        out[arm] = R.Results(
            {
                "env_steps": steps,
                "success": e[:, None] * np.linspace(0.2, 1.0, 5)[None],
                "coverage": np.ones((n, 5)),
                "entropy": np.full((n, 5), ent) + 0.01 * rng.standard_normal((n, 1)),
                "run_group": np.zeros(n, np.int32),
                "run_rep": np.arange(n, dtype=np.int32),
            },
            {"n_runs": n, "num_evals": 5},
            Path(f"{arm}.npz"),
        )
    return out


def test_readings_section_judges_each_claim_per_reading():
    """One row per task and config with a reading: PE on far above PE off in success and
    entropy supports the first and third claims and contradicts the second (the arms do not end
    close together); equal arms leave the first undecided and support the second."""
    arms = [{"name": "pe_on", "label": "PE on"}, {"name": "pe_off", "label": "PE off"}]
    task = {"task": "T", "label": "Task T"}
    cfgs = {
        "a": {"reading": "stop at goal", "compare": [["pe_on", "pe_off"]], "arms": arms,
              "tasks": [task]},
        "b": {"reading": "full roll-outs", "compare": [["pe_on", "pe_off"]], "arms": arms,
              "tasks": [task]},
        "c": {"compare": [["pe_on", "pe_off"]], "arms": arms, "tasks": [task]},  # no reading
    }  # fmt: skip
    far = _reading_results(0.9, 0.3, 3.0, seed=1)
    same = _reading_results(0.6, 0.6, 1.0, seed=2)
    loaded = {("a", "T", k): v for k, v in far.items()}
    loaded |= {("b", "T", k): v for k, v in same.items()}
    loaded |= {("c", "T", k): v for k, v in far.items()}
    lines = Rep.readings_section(cfgs, loaded, n_resamples=500, seed=0)
    rows = [line for line in lines if line.startswith("| Task T |")]
    assert len(rows) == 2, lines
    a, b = rows
    assert "stop at goal (`a`)" in a and "full roll-outs (`b`)" in b
    assert a.rstrip(" |").split(" | ")[-3:] == ["supports", "contradicts", "supports"], a
    assert b.rstrip(" |").split(" | ")[-3:][:2] == ["undecided", "supports"], b
    assert Rep.readings_section({"c": cfgs["c"]}, loaded, n_resamples=100, seed=0) == []


def test_claim_word_rules():
    iv = St.Interval
    assert Rep.claim_word(iv(0.1, 0.05, 0.2, 10), "above") == "supports"
    assert Rep.claim_word(iv(-0.1, -0.2, -0.05, 10), "above") == "contradicts"
    assert Rep.claim_word(iv(0.0, -0.1, 0.1, 10), "above") == "undecided"
    assert Rep.claim_word(iv(0.0, -0.1, 0.1, 10), "zero") == "supports"
    assert Rep.claim_word(iv(0.3, 0.1, 0.5, 10), "zero") == "contradicts"
    assert Rep.claim_word(None, "above") == "n/a"


def test_large_values_are_whole_numbers_with_separators():
    """Bin counts read as numbers, not exponents; small values keep 3 significant digits."""
    from experiments.report import _num

    assert _num(21896.0) == "21,900" and _num(1840.3) == "1,840" and _num(999.5) == "1,000"
    assert _num(999.4) == "999" and _num(-176.2) == "-176" and _num(0.00334) == "0.00334"
    assert _num(float("nan")) == "nan"


def test_report_sums_the_recorded_sweep_calls(synthetic_results):
    cfgs, _, out = synthetic_results
    text = Rep.build_report(out, cfgs, n_resamples=200)
    assert "Wall time of the sweep calls" not in text  # none recorded
    lines = [
        '{"started": "x", "wall_s": 100.0, "exit": 4, "workers": 8}',
        "not json",
        '{"started": "y", "exit": 0}',  # no wall time: left out
        '{"started": "z", "wall_s": 20.5, "exit": 0, "workers": 8}',
    ]
    (out / "sweep_calls.jsonl").write_text("\n".join(lines) + "\n")
    assert [c["started"] for c in Rep.sweep_calls(out)] == ["x", "z"]
    text = Rep.build_report(out, cfgs, n_resamples=200)
    wall = Rep._fmt_wall(120.5)
    assert f"Wall time of the sweep calls on this folder: {wall} in 2 call(s)" in text
    assert "; on " not in text  # calls recorded without their machine
    machine = '"machine": {"cpu": "Xeon", "cpu_count": 16, "gpus": ["NVIDIA H100", "NVIDIA H100"]}'
    lines[-1] = '{"started": "z", "wall_s": 20.5, "exit": 0, "workers": 8, ' + machine + "}"
    (out / "sweep_calls.jsonl").write_text("\n".join(lines) + "\n")
    text = Rep.build_report(out, cfgs, n_resamples=200)
    assert "(workers: 8; on 2× NVIDIA H100 with Xeon, 16 CPUs;" in text
    # a newer record of the calls makes the written report stale, as a newer results file does
    import os

    assert Rep.write_report(out, cfgs, n_resamples=200, log=lambda _: None) is not None
    assert Rep.write_report(out, cfgs, n_resamples=200, log=lambda _: None) is None
    later = (out / "REPORT.md").stat().st_mtime + 10
    os.utime(out / "sweep_calls.jsonl", (later, later))
    assert Rep.write_report(out, cfgs, n_resamples=200, log=lambda _: None) is not None
    assert "in 2 call(s)" in (out / "REPORT.md").read_text()
