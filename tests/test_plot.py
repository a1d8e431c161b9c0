"""``python -m experiments.plot``: option values, usage text, and what Fig. 4 shows."""

from __future__ import annotations

import numpy as np
import pytest

from tests.sweep_fixtures import fake_sweep, one_task_cfgs, options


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
    # (an empty results folder: the names are understood, then nothing to draw is an error)
    assert P.main(["--only", "fig3, fig5", "--results", str(tmp_path / "empty")]) == 1
    captured = capsys.readouterr()
    assert "no figure drawn: no readable results" in captured.err
    assert "fig5: skipped, no results" in captured.out


def test_plot_out_that_is_a_file_is_a_cli_error(tmp_path, capsys):
    """``plot --out figs.png`` (a file) drew the figure and then died in ``mkdir`` with
    FileExistsError."""
    from experiments import plot as P

    cfgs = one_task_cfgs(tmp_path)
    fake_sweep(cfgs, tmp_path / "r")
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


def test_fig4_without_at_steps_shows_the_last_evaluation():
    """``draw_traces_heatmaps`` defaults ``at_steps`` to ``inf`` (the last evaluation), but
    ``nearest_eval`` gave index 0 for it: ``|x - inf|`` is ``inf`` everywhere and ``argmin``
    takes the first."""
    from experiments import plot as P

    x = np.array([[100, 200, 300], [110, 210, 310]])
    assert P.nearest_eval(x, np.inf) == 2
    assert P.nearest_eval(x, 190) == 1 and P.nearest_eval(x, -np.inf) == 0


def test_plot_usage_docstring_lists_every_option(capsys):
    """The usage block of the module docstring names every option of ``--help``."""
    import importlib

    mod = importlib.import_module("experiments.plot")
    opts = options(mod.main, capsys)
    usage = mod.__doc__.split("Usage::")[1].split("\n\n")[1]
    assert opts and not sorted(o for o in opts if o not in usage)
