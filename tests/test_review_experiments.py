"""Review of the experiment suite: CLI input handling, results integrity and report statistics.

Each test shows a defect found in review (it failed before its fix) or pins a behaviour that was
checked against an independent reference. No training runs here: the CLIs are stopped before
anything compiles (``run_sweep`` / ``time_arm`` are replaced by a tripwire) and results files
are synthetic (``tests.test_sweep.fake_run_arm``) or written by hand.
"""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from experiments import sweep as S


class Reached(Exception):
    """Raised by a tripwire that stands in for the part of a CLI that compiles and trains."""


def _tripwire(*args, **kwargs):
    raise Reached("the CLI went on to run arms")


@pytest.fixture
def no_run(monkeypatch):
    """``experiments.sweep.main`` must stop before :func:`experiments.sweep.run_sweep`."""
    monkeypatch.setattr(S, "run_sweep", _tripwire)


# --------------------------------------------------------------------------------------------
# python -m experiments.sweep: option values
# --------------------------------------------------------------------------------------------


def test_sweep_only_unknown_figure_is_a_clean_cli_error(no_run, capsys):
    """An unknown --only figure gave a ValueError traceback (exit 1), unlike --tasks / --arms."""
    assert S.main(["--only", "fig3,fig7", "--no-progress"]) == 2
    out = capsys.readouterr().out
    assert "--only" in out and "'fig7'" in out


def test_sweep_list_options_strip_spaces():
    """``--only "fig3, fig4"`` (a space after the comma) named the figure ' fig4'."""
    args = S.parse_args(["--only", "fig3, fig4", "--tasks", " A ,B", "--arms", "pe_on, pe_off"])
    assert args.only == ["fig3", "fig4"]
    assert args.tasks == ["A", "B"]
    assert args.arms == ["pe_on", "pe_off"]


@pytest.mark.parametrize("option", ["--only", "--tasks", "--arms"])
@pytest.mark.parametrize("value", ["", ",", " , "])
def test_sweep_list_option_naming_nothing_is_an_error(option, value, capsys):
    """``--only ,`` (or an empty ``$FIGS``) selected every figure: the whole sweep, days of
    compute, for an option that names nothing. Empty items between names stay harmless."""
    with pytest.raises(SystemExit) as e:
        S.parse_args([option, value])
    assert e.value.code == 2 and option in capsys.readouterr().err
    assert S.parse_args(["--only", "fig3,,fig4,"]).only == ["fig3", "fig4"]
    assert S.parse_args([]).only == [] and S.parse_args([]).tasks == []


@pytest.mark.parametrize("option", ["--out", "--figures"])
@pytest.mark.parametrize("below", [False, True])
def test_sweep_output_folder_that_is_a_file_fails_before_running(
    tmp_path, no_run, capsys, option, below
):
    """``--out results.npz`` (a file) passed every check: the arm trained to the end and only
    then failed to create ``<out>/<config>/`` (NotADirectoryError); ``--figures`` a file failed
    after the whole sweep, in plot."""
    f = tmp_path / "a_file"
    f.write_text("not a folder")
    target = f / "sub" if below else f
    argv = ["--only", "fig3", "--no-progress", option, str(target)]
    with pytest.raises(SystemExit) as e:
        S.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert option in err and "not a folder" in err


def test_sweep_checkpoint_every_nan_is_rejected(capsys):
    """``--checkpoint-every nan`` passed the ``< 0`` check and silently never checkpointed
    (``elapsed >= nan`` is always False)."""
    with pytest.raises(SystemExit):
        S.parse_args(["--checkpoint-every", "nan"])
    assert "--checkpoint-every" in capsys.readouterr().err
    assert S.parse_args(["--checkpoint-every", "inf"]).checkpoint_every == float("inf")


# --------------------------------------------------------------------------------------------
# python -m experiments.plot / report, benchmarks.time_arm: option values
# --------------------------------------------------------------------------------------------


def test_plot_only_unknown_figure_is_a_cli_error(tmp_path, capsys):
    """``plot --only fig7`` died with ``KeyError: 'fig7'`` (and ``--only "fig3, fig5"`` with
    ``KeyError: ' fig5'``) instead of naming the option."""
    from experiments import plot as P

    with pytest.raises(SystemExit) as e:
        P.main(["--only", "fig3,fig7", "--results", str(tmp_path), "--out", str(tmp_path / "f")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--only" in err and "fig7" in err
    # spaces after the commas are accepted
    (tmp_path / "empty").mkdir()
    assert P.main(["--only", "fig3, fig5", "--results", str(tmp_path / "empty")]) == 0
    assert "fig5: skipped, no results" in capsys.readouterr().out


@pytest.mark.parametrize("value", ["0", "-5"])
def test_report_resamples_below_one_is_a_cli_error(tmp_path, value, capsys):
    """``report --resamples 0`` crashed in ``np.quantile`` (IndexError) and ``-5`` in
    ``rng.integers`` (negative dimensions), after loading every results file; with no results
    it even exited 0."""
    from experiments import report as Rep

    with pytest.raises(SystemExit) as e:
        Rep.main(["--results", str(tmp_path), "--resamples", value])
    assert e.value.code == 2 and "--resamples" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv", [["--chunks", "0"], ["--chunk-evals", "0"], ["--chunk-evals", "-1"], ["--seeds", "0"]]
)
def test_time_arm_bad_counts_fail_before_compiling(monkeypatch, argv, capsys):
    """``time_arm --chunks 0`` compiled the arm's init, then died in ``statistics.median([])``;
    ``--chunk-evals 0`` compiled a zero-length program, then IndexError; ``--seeds 0`` built an
    arm of no runs and died with an IndexError traceback."""
    from benchmarks import time_arm as T

    monkeypatch.setattr(T, "time_arm", _tripwire)
    with pytest.raises(SystemExit) as e:
        T.main(argv)
    assert e.value.code == 2 and argv[0] in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Statistics of the report
# --------------------------------------------------------------------------------------------


def _one_task_cfgs(tmp_path, *, reps=1, grid=None, arms_overrides=None):
    """A one-task PE on / off config (test data) for ``tests.test_sweep.fake_run_arm``."""
    d = tmp_path / "configs"
    d.mkdir(exist_ok=True)
    arms_overrides = arms_overrides or {}
    cfg = {
        "name": "figr",
        "title": "review",
        "plot": {"kind": "curves", "metric": "success"},
        "seed": 5,
        "arms": [
            {
                "name": n,
                "label": label,
                "overrides": {"post_explore": pe, **arms_overrides.get(n, {})},
            }
            for n, label, pe in (("pe_on", "PE on", 1.0), ("pe_off", "PE off", 0.0))
        ],
        "compare": [["pe_on", "pe_off"]],
        "tasks": [
            {
                "task": "TaskR",
                "label": "R",
                "overrides": {"total_steps": 1000, "eval_every": 250},
                "grid": grid or {},
                "reps": reps,
            }
        ],
    }
    (d / "figr.json").write_text(json.dumps(cfg))
    return S.load_configs(d)


def _fake_sweep(cfgs, out, arms=None, run_arm=None):
    """Run ``arms`` (default: every arm of ``cfgs``) with the fake trainer of test_sweep."""
    from tests.test_sweep import fake_make_config, fake_run_arm

    arms = S.expand(cfgs) if arms is None else arms
    S.run_sweep(
        arms,
        out,
        make_config=fake_make_config,
        run_arm=fake_run_arm if run_arm is None else run_arm,
        progress=False,
        log=lambda s: None,
    )
    return arms


def test_one_run_has_no_bootstrap_interval():
    """One run gave the zero-width "95% interval" ``[v, v]``; a paired difference of one pair
    ``[d, d]``, which excludes 0 whenever ``d != 0``."""
    from experiments import stats as St

    iv = St.bootstrap_ci(np.array([0.3]))
    assert iv.mean == pytest.approx(0.3) and iv.n == 1
    assert not np.isfinite(iv.lo) and not np.isfinite(iv.hi)
    d = St.bootstrap_diff(np.array([0.9]), np.array([0.1]), np.array([0]))
    assert d.mean == pytest.approx(0.8) and not np.isfinite(d.lo) and not np.isfinite(d.hi)
    d = St.bootstrap_diff(np.array([0.9]), np.array([0.1, 0.2, 0.3]), paired=False)
    assert not np.isfinite(d.lo) and not np.isfinite(d.hi)
    # two runs do have an interval
    two = St.bootstrap_ci(np.array([0.3, 0.5]))
    assert two.lo == pytest.approx(0.3) and two.hi == pytest.approx(0.5)


def test_report_with_one_seed_claims_no_difference(tmp_path):
    """``--seeds 1`` on Fig. 5 (one run per arm): REPORT.md marked the PE on − off difference
    ``*`` and wrote "AUC: PE on higher" from a single pair of runs."""
    from experiments import report as Rep

    cfgs = _one_task_cfgs(tmp_path, reps=1)
    _fake_sweep(cfgs, tmp_path / "r")
    text = Rep.build_report(tmp_path / "r", cfgs, n_resamples=500)
    diff = [line for line in text.splitlines() if line.startswith("| PE on − PE off |")]
    assert len(diff) == 1, text
    assert " *" not in diff[0] and "higher" not in diff[0] and "lower" not in diff[0], diff[0]
    rows = [line for line in text.splitlines() if line.startswith("| PE on | 1 |")]
    assert len(rows) == 1 and "no interval" in rows[0], text


# --------------------------------------------------------------------------------------------
# Results files
# --------------------------------------------------------------------------------------------


def _curves(n_runs, k=3, level=0.0):
    """Synthetic per-run curves of the shapes a results file needs (test data)."""
    x = np.tile((np.arange(k) + 1) * 100, (n_runs, 1)).astype(np.int32)
    y = np.full((n_runs, k), level, np.float32)
    return {"env_steps": x, "success": y, "coverage": y, "entropy": y}


def _write_host_part(root, spec, p, count, idx, level=0.0, name="T__a"):
    from experiments import results as R

    arrays = {**_curves(len(idx), level=level), "run_index": np.asarray(idx, np.int32)}
    meta = {
        "spec": spec,
        "spec_hash": R.spec_hash(spec),
        "n_runs": len(idx),
        "num_evals": 3,
        "host": {"index": p, "count": count},
    }
    return R.write(root / spec["config"] / f"{name}.host{p}of{count}.npz", arrays, meta)


def test_host_parts_of_different_specs_are_not_merged(tmp_path):
    """A host's part left from an earlier spec (e.g. before a budget change; that host then
    crashed, or had not yet written when host 0 drew the report) was merged with the new part
    of the other host into one arm: half its runs from another experiment."""
    from experiments import results as R

    new = {"config": "figX", "task": "T", "arm": "a", "smoke": False}
    old = {**new, "smoke": True}
    _write_host_part(tmp_path, new, 0, 2, [0, 1], level=0.9)
    _write_host_part(tmp_path, old, 1, 2, [2, 3], level=0.1)
    assert R.load_dir(tmp_path) == {}
    # the same spec on both hosts merges
    _write_host_part(tmp_path, new, 1, 2, [2, 3], level=0.8)
    got = R.load_dir(tmp_path)[("figX", "T", "a")]
    np.testing.assert_allclose(got.arrays["success"][:, 0], [0.9, 0.9, 0.8, 0.8])


def test_report_task_line_with_arms_of_different_sizes(tmp_path):
    """After ``--arms pe_off --seeds 3`` (or with arms of other budgets), the line above a
    task's table still said "<n> runs per arm, <k> evaluations" with the first arm's numbers."""
    from experiments import report as Rep

    cfgs = _one_task_cfgs(tmp_path, reps=2, arms_overrides={"pe_off": {"eval_every": 500}})
    out = tmp_path / "r"
    _fake_sweep(cfgs, out)
    pe_off = S.select(S.expand(cfgs, seeds=3), [], ["pe_off"])
    _fake_sweep(cfgs, out, arms=pe_off)
    text = Rep.build_report(out, cfgs, n_resamples=500)
    assert "runs per arm" not in text, text
    assert "PE on: 2 runs, 4 evaluations, 1,000 env steps per run" in text, text
    assert "PE off: 3 runs, 2 evaluations, 1,000 env steps per run" in text, text
    assert "| PE off | 3 |" in text and "independent" in text
    # arms of the same size keep the one-line summary
    (tmp_path / "s").mkdir()
    same = _one_task_cfgs(tmp_path / "s", reps=2)
    _fake_sweep(same, tmp_path / "s" / "r")
    text = Rep.build_report(tmp_path / "s" / "r", same, n_resamples=500)
    assert "2 runs per arm, 4 evaluations, 1,000 env steps per run." in text


# --------------------------------------------------------------------------------------------
# Checked and found correct (independent NumPy references)
# --------------------------------------------------------------------------------------------


def test_auc_hand_computed_on_uneven_evaluation_points():
    """Trapezoid AUC over env steps / the env-step range, computed by hand."""
    from experiments import stats as St

    x = np.array([[100, 200, 400], [50, 100, 150]])
    y = np.array([[0.0, 0.5, 1.0], [1.0, 1.0, 0.0]])
    # row 0: (100 * 0.25 + 200 * 0.75) / 300; row 1: (50 * 1 + 50 * 0.5) / 100
    np.testing.assert_allclose(St.normalised_auc(x, y), [175 / 300, 0.75], rtol=1e-12)
    np.testing.assert_allclose(St.normalised_auc(np.array([[7]]), np.array([[0.4]])), [0.4])


def test_stratified_and_paired_bootstrap_against_a_loop_reference():
    """Percentile bootstrap, stratified by group and paired, against a plain loop with its own
    random stream (Monte Carlo agreement)."""
    from experiments import stats as St

    rng = np.random.default_rng(11)
    g = np.repeat([0, 1, 2], [4, 6, 5])
    a = rng.normal(g * 0.3, 0.2)
    b = a - 0.05 + rng.normal(0, 0.05, a.size)
    ref_rng = np.random.default_rng(99)
    means, diffs = [], []
    for _ in range(20000):
        idx = np.concatenate(
            [ref_rng.choice(np.flatnonzero(g == k), (g == k).sum()) for k in range(3)]
        )
        means.append(a[idx].mean())
        diffs.append(a[idx].mean() - b[idx].mean())
    iv = St.bootstrap_ci(a, g, n_resamples=20000)
    d = St.bootstrap_diff(a, b, g, n_resamples=20000)
    assert iv.mean == pytest.approx(a.mean()) and d.mean == pytest.approx(a.mean() - b.mean())
    lo, hi = np.quantile(means, [0.025, 0.975])
    assert iv.lo == pytest.approx(lo, abs=0.01) and iv.hi == pytest.approx(hi, abs=0.01)
    lo, hi = np.quantile(diffs, [0.025, 0.975])
    assert d.lo == pytest.approx(lo, abs=0.005) and d.hi == pytest.approx(hi, abs=0.005)
    # stratification narrows the interval here (group means differ): unstratified is wider
    flat = St.bootstrap_ci(a, n_resamples=20000)
    assert flat.hi - flat.lo > iv.hi - iv.lo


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

    cfgs = _one_task_cfgs(tmp_path, reps=4)
    out = tmp_path / "r"
    _fake_sweep(cfgs, out, run_arm=nan_success)
    text = Rep.build_report(out, cfgs, n_resamples=500)
    (row,) = [line for line in text.splitlines() if line.startswith("| PE on | 4 |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:4] == ["n/a (non-finite)", "n/a (non-finite)"]  # final success, AUC
    assert all("[" in c for c in cells[4:7])  # coverage, entropy, task success
    (diff,) = [line for line in text.splitlines() if line.startswith("| PE on − PE off |")]
    cells = [c.strip() for c in diff.strip("|").split("|")]
    assert cells[1:3] == ["n/a (non-finite)", "n/a (non-finite)"] and cells[-1] == "n/a"
    assert "[" in cells[5]  # Δ final task success


# --------------------------------------------------------------------------------------------
# --list, figures
# --------------------------------------------------------------------------------------------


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


def test_fig4_without_at_steps_shows_the_last_evaluation():
    """``draw_traces_heatmaps`` defaults ``at_steps`` to ``inf`` (the last evaluation), but
    ``nearest_eval`` gave index 0 for it: ``|x - inf|`` is ``inf`` everywhere and ``argmin``
    takes the first."""
    from experiments import plot as P

    x = np.array([[100, 200, 300], [110, 210, 310]])
    assert P.nearest_eval(x, np.inf) == 2
    assert P.nearest_eval(x, 190) == 1 and P.nearest_eval(x, -np.inf) == 0


# --------------------------------------------------------------------------------------------
# Docstrings
# --------------------------------------------------------------------------------------------


def _options(main, capsys) -> set[str]:
    import re

    with pytest.raises(SystemExit):
        main(["--help"])
    return set(re.findall(r"(?<![\w-])(--[a-z][a-z-]+)", capsys.readouterr().out)) - {"--help"}


def test_sweep_usage_docstring_lists_every_option(capsys):
    """The module docstring's usage block lacked --tasks, --arms, --cpu-devices, --no-progress
    and --no-figures."""
    options = _options(S.parse_args, capsys)
    usage = S.__doc__.split("Each figure is")[0]
    assert options and not sorted(o for o in options if o not in usage)


@pytest.mark.parametrize(
    "module", ["experiments.plot", "experiments.report", "benchmarks.time_arm"]
)
def test_other_usage_docstrings_list_every_option(module, capsys):
    """report's usage line lacked --resamples."""
    import importlib

    mod = importlib.import_module(module)
    options = _options(mod.main, capsys)
    usage = mod.__doc__.split("Usage::")[1].split("\n\n")[1]
    assert options and not sorted(o for o in options if o not in usage)


def _sweep_checkpoint(path, done, total, n_runs, spec_hash):
    """A checkpoint as the sweep's runner writes it (metrics so far, identity with the spec
    hash), synthetic metrics."""
    from experiments import checkpoint as C

    metrics = {
        "env_steps": np.cumsum(np.full((n_runs, done), 250, np.int32), axis=1),
        "success": np.full((n_runs, done), 0.5, np.float32),
    }
    names = sorted(metrics)
    members = [("state_0", lambda: np.zeros((n_runs, 3), np.float32))]
    members += [(f"metric_{j}", lambda n=n: metrics[n]) for j, n in enumerate(names)]
    meta = {
        "format": C.FORMAT,
        "done": done,
        "num_evals": total,
        "metrics": names,
        "identity": {"spec_hash": spec_hash, "runner": {}},
    }
    C.write(path, members, lambda described: meta)


def test_partial_preview_shows_the_running_redo_not_the_stale_results(tmp_path, monkeypatch):
    """An arm being redone after a spec change (new seeds or budgets) has its old results file
    and a checkpoint of the new spec; ``plot --partial`` drew the old finished curves and hid
    the running arm. A checkpoint of the results' own spec (left by a crash between writing
    the results and deleting it) still loses to the results."""
    from experiments import checkpoint as C
    from experiments import plot as P
    from experiments import results as R

    cfgs = _one_task_cfgs(tmp_path, reps=2)
    out = tmp_path / "r"
    on, off = _fake_sweep(cfgs, out)
    _sweep_checkpoint(C.path_for(on.path(out)), 2, 4, 3, "0123456789abcdef")  # a redo
    _sweep_checkpoint(C.path_for(off.path(out)), 2, 4, 2, R.spec_hash(off.spec()))  # leftover
    seen = {}

    def capture(cfg, run_cfg, res, out_dir):
        seen.update(res)
        return []

    monkeypatch.setitem(P.DRAWERS, "curves", capture)
    P.draw_figures(out, tmp_path / "f", ["figr"], cfgs, partial=True, log=lambda s: None)
    assert seen[("TaskR", "pe_on")].meta.get("partial") == [2, 4]  # the redo in progress
    assert seen[("TaskR", "pe_off")].meta.get("partial") is None  # the finished results
    seen.clear()
    P.draw_figures(out, tmp_path / "f", ["figr"], cfgs, force=True, log=lambda s: None)
    assert all(r.meta.get("partial") is None for r in seen.values())  # without --partial


# --------------------------------------------------------------------------------------------
# Configs
# --------------------------------------------------------------------------------------------


def _write_cfg(tmp_path, tasks):
    d = tmp_path / "cfgs"
    d.mkdir(exist_ok=True)
    cfg = {
        "name": "figq",
        "plot": {"kind": "curves"},
        "arms": [{"name": "pe_on", "overrides": {"post_explore": 1.0}}],
        "tasks": tasks,
    }
    (d / "figq.json").write_text(json.dumps(cfg))
    return d


@pytest.mark.parametrize(
    "smoke, match",
    [
        ({"reps": 0}, "reps"),
        ({"reps": 1.5}, "reps"),
        ({"grid": {"eps": 0.1}}, "grid 'eps'"),
        ({"grid": {"eps": []}}, "grid 'eps'"),
    ],
)
def test_smoke_block_is_validated_like_the_task(tmp_path, smoke, match):
    """A task's ``smoke`` block replaces its ``reps`` / ``grid`` but was not checked: reps 0 made
    an arm of no runs (IndexError when the sweep reached it, after the arms before it had run),
    a scalar grid value a TypeError in ``expand``."""
    d = _write_cfg(tmp_path, [{"task": "T", "grid": {"eps": [0.0]}, "reps": 2, "smoke": smoke}])
    with pytest.raises(ValueError, match=match):
        S.load_configs(d)


def test_a_task_listed_twice_in_one_config_is_rejected(tmp_path):
    """Two entries of one task (e.g. its ε grid split in two) share the results file
    ``<config>/<task>__<arm>.npz``: each sweep found the other entry's file stale and recomputed
    both, for ever."""
    d = _write_cfg(
        tmp_path,
        [{"task": "T", "grid": {"eps": [0.0]}}, {"task": "T", "grid": {"eps": [0.3]}}],
    )
    with pytest.raises(ValueError, match="'T'.*more than once"):
        S.load_configs(d)


def test_source_figure_task_must_be_a_task_of_its_source(tmp_path, no_run, capsys):
    """A figure drawn from another config's runs for one task (Fig. 4: ``plot.task``) with a
    task its source does not have selected no arm: ``--only`` it ran nothing, exit 0, and the
    figure was skipped for lack of results."""
    d = _write_cfg(tmp_path, [{"task": "T", "grid": {"eps": [0.0]}}])
    src = {"name": "figs", "source": "figq", "plot": {"kind": "traces_heatmaps", "task": "U"}}
    (d / "figs.json").write_text(json.dumps(src))
    with pytest.raises(ValueError, match="'U'.*not a task of.*'figq'"):
        S.load_configs(d)
    src["plot"]["task"] = "T"
    (d / "figs.json").write_text(json.dumps(src))
    assert [a.task for a in S.expand(S.load_configs(d), ["figs"])] == ["T"]


def test_results_and_checkpoints_get_the_usual_file_mode(tmp_path):
    """``atomic_file`` wrote through ``tempfile.mkstemp``, whose files are 0600: results files
    and checkpoints were private to their writer (the figures and REPORT.md next to them were
    0644), so nobody else on a shared results folder could read them."""
    from experiments import checkpoint as C
    from experiments import results as R

    mask = os.umask(0o022)
    try:
        meta = {"spec": {}, "spec_hash": "h", "n_runs": 2, "num_evals": 3}
        res = R.write(tmp_path / "c" / "T__a.npz", _curves(2), meta)
        ck = C.write(tmp_path / "c" / "T__a.npz.ckpt", [("a", lambda: np.zeros(2))], lambda d: {})
        os.umask(0o027)
        other = R.write(tmp_path / "c" / "T__b.npz", _curves(2), meta)
    finally:
        os.umask(mask)
    assert stat.S_IMODE(res.stat().st_mode) == 0o644
    assert stat.S_IMODE(ck.stat().st_mode) == 0o644
    assert stat.S_IMODE(other.stat().st_mode) == 0o640


def test_time_arm_unknown_figure_is_a_cli_error(monkeypatch, capsys):
    """``time_arm --figure fig7`` died with expand's ValueError traceback."""
    from benchmarks import time_arm as T

    monkeypatch.setattr(T, "time_arm", _tripwire)
    with pytest.raises(SystemExit) as e:
        T.main(["--figure", "fig7"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--figure" in err and "fig7" in err
    with pytest.raises(Reached):  # a known figure goes on
        T.main(["--figure", "fig4", "--task", "MiniGrid-FourRooms-v0"])


def test_clean_cli_run_still_works_end_to_end(tmp_path, monkeypatch):
    """The validated CLI still runs a whole (synthetic) sweep: results, figures and report;
    and a second run skips every arm."""
    from tests.test_sweep import fake_make_config, fake_run_arm

    real = S.run_sweep
    logs: list[str] = []

    def synthetic(arms, out, **kw):
        kw.update(make_config=fake_make_config, run_arm=fake_run_arm, log=logs.append)
        return real(arms, out, **kw)

    monkeypatch.setattr(S, "run_sweep", synthetic)
    out, figs = tmp_path / "r", tmp_path / "f"
    argv = ["--only", "fig3, fig4", "--smoke", "--no-progress", "--out", str(out)]
    argv += ["--figures", str(figs), "--checkpoint-every", "0", "--tasks", "MiniGrid-LavaGapS7-v0"]
    assert S.main(argv) == 0
    assert logs[-1].startswith("[sweep] 2 arms run, 0 already done")
    assert (out / "REPORT.md").exists()
    assert sorted(p.name for p in figs.iterdir()) == ["fig3.pdf", "fig3.png"]  # no FourRooms
    assert S.main(argv) == 0 and logs[-1].startswith("[sweep] 0 arms run, 2 already done")


def _age(paths, seconds_ago):
    import time

    t = time.time() - seconds_ago
    for p in paths:
        os.utime(p, (t, t))


def test_newest_results_of_an_arm_win_over_older_host_parts(tmp_path):
    """An arm run on 2 hosts, later on 1 (or on 3): its old ``.host{p}of2`` files stayed next
    to the new file(s). ``load_dir`` let the old 2-host merge overwrite the newer single-host
    file (the report and figures showed the old runs), and with 2- and 3-host parts side by side
    dropped the arm altogether (5 parts, 3 expected)."""
    from experiments import results as R

    spec = {"config": "figX", "task": "T", "arm": "a"}
    old = [
        _write_host_part(tmp_path, spec, 0, 2, [0, 1], level=0.1),
        _write_host_part(tmp_path, spec, 1, 2, [2, 3], level=0.1),
    ]
    _age(old, 3600)
    meta = {"spec": spec, "spec_hash": R.spec_hash(spec), "n_runs": 4, "num_evals": 3}
    R.write(tmp_path / "figX" / "T__a.npz", _curves(4, level=0.7), meta)
    got = R.load_dir(tmp_path)[("figX", "T", "a")]
    np.testing.assert_allclose(got.arrays["success"], 0.7)
    # a 3-host run after the 2-host one
    (tmp_path / "figX" / "T__a.npz").unlink()
    for p, idx in enumerate([[0, 1], [2], [3]]):
        _write_host_part(tmp_path, spec, p, 3, idx, level=0.5)
    got = R.load_dir(tmp_path)[("figX", "T", "a")]
    np.testing.assert_allclose(got.arrays["success"], 0.5)
    assert got.meta["n_runs"] == 4


def test_plot_out_that_is_a_file_is_a_cli_error(tmp_path, capsys):
    """``plot --out figs.png`` (a file) drew the figure and then died in ``mkdir`` with
    FileExistsError."""
    from experiments import plot as P

    cfgs = _one_task_cfgs(tmp_path)
    _fake_sweep(cfgs, tmp_path / "r")
    f = tmp_path / "figs.png"
    f.write_bytes(b"")
    argv = [
        "--results",
        str(tmp_path / "r"),
        "--only",
        "figr",
        "--configs",
        str(tmp_path / "configs"),
    ]
    with pytest.raises(SystemExit) as e:
        P.main([*argv, "--out", str(f)])
    assert e.value.code == 2 and "--out" in capsys.readouterr().err
    assert P.main([*argv, "--out", str(tmp_path / "ok")]) == 0
    assert (tmp_path / "ok" / "figr.png").exists()


def test_cyclic_sources_are_rejected(tmp_path):
    """Two figures each drawn from the other loaded fine, then ``expand`` (and so ``--list``)
    looped for ever in ``run_config_of``."""
    d = _write_cfg(tmp_path, [{"task": "T"}])
    for name, source in (("figa", "figb"), ("figb", "figa")):
        cfg = {"name": name, "source": source, "plot": {"kind": "curves"}}
        (d / f"{name}.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="cycle"):
        S.load_configs(d)


def test_skipped_arm_removes_a_stale_results_temporary(tmp_path):
    """A ``--force`` rewrite killed mid-write leaves ``.<task>__<arm>.npz.<random>.tmp`` next
    to the still valid results file; the next sweep skipped the arm and left the temporary
    (up to a results file's size) for ever: only a re-run arm cleaned its temporaries."""
    from tests.test_sweep import fake_make_config, fake_run_arm

    cfgs = _one_task_cfgs(tmp_path, reps=2)
    out = tmp_path / "r"
    (arm, _) = _fake_sweep(cfgs, out)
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


def test_report_preamble_does_not_call_unpaired_differences_paired(tmp_path):
    """REPORT.md said "Differences are resampled paired (same run indices for both arms)"
    for every difference, also above a table whose pairing column reads "independent" (arms of
    other seeds)."""
    from experiments import report as Rep

    cfgs = _one_task_cfgs(tmp_path, reps=2)
    out = tmp_path / "r"
    _fake_sweep(cfgs, out)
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


def test_list_shows_an_arm_done_on_several_hosts_as_done(tmp_path):
    """``--list`` (one process) checked only ``<task>__<arm>.npz``: an arm finished by a 2-host
    sweep (``.host0of2.npz`` and ``.host1of2.npz``, valid, this spec) was listed "missing"."""
    from experiments import results as R
    from tests.test_sweep import fake_make_config

    cfgs = _one_task_cfgs(tmp_path, reps=2)
    arm = S.expand(cfgs)[0]
    out = tmp_path / "r"
    h = R.spec_hash(arm.spec())
    for p, idx in ((0, [0]), (1, [1])):
        arrays = {**_curves(1, k=4), "run_index": np.asarray(idx, np.int32)}
        meta = {"spec": arm.spec(), "spec_hash": h, "n_runs": 1, "num_evals": 4}
        R.write(arm.path(out, f".host{p}of2"), arrays, meta)
    logs: list[str] = []
    S.list_arms([arm], out, make_config=fake_make_config, log=logs.append)
    assert logs[1].endswith("done (2 hosts)"), logs[1]
    arm.path(out, ".host1of2").unlink()  # one host's part missing: not done
    logs.clear()
    S.list_arms([arm], out, make_config=fake_make_config, log=logs.append)
    assert logs[1].endswith("1/2 parts done (0)"), logs[1]  # not "done"


def test_tasks_and_arms_that_match_no_arm_together_are_an_error(no_run, capsys):
    """``--only fig5,adaptive --tasks MiniGrid-LavaGapS7-v0 --arms pe_on``: each name is known
    (LavaGap from adaptive, pe_on from fig5) but no arm has both; the sweep ran 0 arms and
    exited 0."""
    argv = ["--only", "fig5,adaptive", "--tasks", "MiniGrid-LavaGapS7-v0", "--arms", "pe_on"]
    assert S.main([*argv, "--no-progress"]) == 2
    out = capsys.readouterr().out
    assert "--tasks" in out and "--arms" in out
    with pytest.raises(ValueError, match="no arm"):
        S.select(
            S.expand(S.load_configs(), ["fig5", "adaptive"]), ["MiniGrid-LavaGapS7-v0"], ["pe_on"]
        )


def test_plot_and_report_results_folder_that_does_not_exist_is_a_cli_error(tmp_path, capsys):
    """A mistyped ``--results`` folder drew no figure / wrote an empty report and exited 0."""
    from experiments import plot as P
    from experiments import report as Rep

    missing = str(tmp_path / "reslts")
    for main, extra in ((P.main, ["--out", str(tmp_path / "f")]), (Rep.main, [])):
        with pytest.raises(SystemExit) as e:
            main(["--results", missing, *extra])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert "--results" in err and "reslts" in err
    assert not (tmp_path / "reslts").exists() and not (tmp_path / "f").exists()


def test_cli_exits_nonzero_when_an_arm_is_unavailable(tmp_path, monkeypatch):
    """Arms whose trainer is absent were skipped and the sweep exited 0, as if it had
    finished; it now runs the others, draws what exists and exits with status 3."""
    from tests.test_sweep import fake_make_config, fake_run_arm

    real = S.run_sweep
    logs: list[str] = []

    def make_config(task, **ov):
        if task == "MiniGrid-LavaGapS7-v0":
            raise S.Unavailable(f"trainer for {task} not available (test)")
        return fake_make_config(task, **ov)

    def synthetic(arms, out, **kw):
        kw.update(make_config=make_config, run_arm=fake_run_arm, log=logs.append)
        return real(arms, out, **kw)

    monkeypatch.setattr(S, "run_sweep", synthetic)
    monkeypatch.setattr(S, "log_line", logs.append)
    out, figs = tmp_path / "r", tmp_path / "f"
    argv = ["--only", "fig3", "--smoke", "--no-progress", "--out", str(out), "--figures"]
    argv += [str(figs), "--tasks", "MiniGrid-LavaGapS7-v0,MiniGrid-LavaCrossingS9N1-v0"]
    assert S.main(argv) == S.EXIT_INCOMPLETE == 3
    assert sorted(p.name for p in (out / "fig3").glob("*.npz")) == [
        "MiniGrid-LavaCrossingS9N1-v0__pe_off.npz",
        "MiniGrid-LavaCrossingS9N1-v0__pe_on.npz",
    ]
    assert (out / "REPORT.md").exists()  # the report of what ran is still written
    assert logs[-1] == (
        "[sweep] 2 arm(s) not run (trainer unavailable): "
        "fig3/MiniGrid-LavaGapS7-v0__pe_on, fig3/MiniGrid-LavaGapS7-v0__pe_off"
    )
    # the trainer is back: only the two missing arms run, and the exit status is 0
    good = dict(make_config=fake_make_config, run_arm=fake_run_arm, log=logs.append)
    monkeypatch.setattr(S, "run_sweep", lambda arms, o, **kw: real(arms, o, **{**kw, **good}))
    assert S.main(argv) == 0
    assert any(line.startswith("[sweep] 2 arms run, 2 already done") for line in logs)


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


HOLD_LOCK = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("locked", flush=True)
sys.stdin.read()
"""


def test_multi_host_main_draws_only_after_every_host_is_done(tmp_path, monkeypatch):
    """The main host drew the figures and the report as soon as its own arms were written,
    possibly before another host had written its results files; it now passes a cluster-wide
    barrier first (single-process runs do not)."""
    from experiments import distributed
    from experiments import plot as P
    from experiments import report as Rep

    events: list[str] = []
    monkeypatch.setattr(S, "run_sweep", lambda arms, out, **kw: events.append("run") or [])
    monkeypatch.setattr(S, "_all_hosts", lambda flag: events.append("barrier") or flag)
    monkeypatch.setattr(P, "draw_figures", lambda *a, **k: events.append("figures"))
    monkeypatch.setattr(Rep, "write_report", lambda *a, **k: events.append("report"))
    monkeypatch.setattr(distributed, "initialize", lambda: False)
    argv = ["--only", "fig3", "--out", str(tmp_path / "r"), "--figures", str(tmp_path / "f")]
    monkeypatch.setattr(distributed, "process_count", lambda: 2)
    monkeypatch.setattr(distributed, "is_main", lambda: True)
    assert S.main(argv) == 0
    assert events == ["run", "barrier", "figures", "report"]
    events.clear()
    monkeypatch.setattr(distributed, "is_main", lambda: False)  # another host: barrier only
    assert S.main(argv) == 0 and events == ["run", "barrier"]
    events.clear()
    monkeypatch.setattr(distributed, "process_count", lambda: 1)
    monkeypatch.setattr(distributed, "is_main", lambda: True)
    assert S.main(argv) == 0 and events == ["run", "figures", "report"]
