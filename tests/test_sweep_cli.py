"""``python -m experiments.sweep``: option values, usage text, exit status, the run end to end.

No training runs here: the CLI is stopped before anything compiles (``run_sweep`` replaced by
a tripwire, the ``no_run`` fixture) or drives the synthetic runner of ``tests.test_sweep``.
"""

from __future__ import annotations

import pytest

from experiments import sweep as S
from tests.sweep_fixtures import options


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


def test_sweep_usage_docstring_lists_every_option(capsys):
    """The module docstring's usage block lacked --tasks, --arms, --cpu-devices, --no-progress
    and --no-figures."""
    opts = options(S.parse_args, capsys)
    usage = S.__doc__.split("Each figure is")[0]
    assert opts and not sorted(o for o in opts if o not in usage)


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


def test_multi_host_main_draws_only_after_every_host_is_done(tmp_path, monkeypatch):
    """The main host drew the figures and the report as soon as its own arms were written,
    possibly before another host had written its results files; it now passes a cluster-wide
    barrier first (single-process runs do not)."""
    from experiments import distributed
    from experiments import plot as P
    from experiments import report as Rep

    events: list[str] = []
    monkeypatch.setattr(S, "run_sweep", lambda arms, out, **kw: events.append("run") or [])
    monkeypatch.setattr(S, "all_hosts", lambda flag: events.append("barrier") or flag)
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
