"""Review of the experiment suite: CLI input handling, results integrity and report statistics.

Each test shows a defect found in review (it failed before its fix) or pins a behaviour that was
checked against an independent reference. No training runs here: the CLIs are stopped before
anything compiles (``run_sweep`` / ``time_arm`` are replaced by a tripwire) and results files
are synthetic (``tests.test_sweep.fake_run_arm``) or written by hand.
"""

from __future__ import annotations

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
# python -m experiments.plot / report / time_arm: option values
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
    assert P.main(["--only", "fig3, fig5", "--results", str(tmp_path / "none")]) == 0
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
    from experiments import time_arm as T

    monkeypatch.setattr(T, "time_arm", _tripwire)
    with pytest.raises(SystemExit) as e:
        T.main(argv)
    assert e.value.code == 2 and argv[0] in capsys.readouterr().err
