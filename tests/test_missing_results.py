"""Figures, report and ``--list`` with results that are missing or unreadable.

A figure or report that lacks an arm says so (on the figure, in REPORT.md and on stderr) and
the CLI exits 1 unless ``--partial`` asks for what there is; an empty results folder is an
error, not six "skipped" lines; ``--list`` names unreadable results files and checkpoints.
Nothing is deleted or rewritten along these paths. Results are synthetic
(``tests.test_sweep.fake_run_arm``), drawn with the real configs.
"""

from __future__ import annotations

import pytest

from experiments import checkpoint as C
from experiments import plot as P
from experiments import report as Rep
from experiments import sweep as S
from tests.test_sweep import fake_make_config, fake_run_arm

LAVA = ["MiniGrid-LavaGapS7-v0", "MiniGrid-LavaCrossingS9N1-v0"]


@pytest.fixture
def results(tmp_path):
    """Synthetic smoke results of Fig. 3's two Lava tasks (4 arms) under ``tmp_path/r``."""
    cfgs = S.load_configs()
    arms = S.select(S.expand(cfgs, ["fig3"], smoke=True), LAVA, [])
    out = tmp_path / "r"
    S.run_sweep(
        arms, out, make_config=fake_make_config, run_arm=fake_run_arm, progress=False,
        log=lambda line: None,
    )  # fmt: skip
    return out, arms


def _arm(arms, task, arm):
    return next(a for a in arms if a.task == task and a.arm == arm)


def _text(texts):
    """The figure's texts as one line (notes are wrapped at spaces)."""
    return " ".join(" ".join(texts["fig3"]).split())


def _garbage(path):
    path.write_bytes(b"\x93NOT A ZIP" + bytes(range(256)) * 15)
    return path.read_bytes()


def test_plot_names_an_unreadable_arm_on_the_figure_and_exits_nonzero(
    results, tmp_path, monkeypatch, capsys
):
    out, arms = results
    victim = _arm(arms, LAVA[0], "pe_off").path(out)
    blob = _garbage(victim)
    texts: dict[str, list[str]] = {}
    real_save = P._save

    def save(fig, folder, name):
        texts[name] = [t.get_text() for t in fig.texts]
        return real_save(fig, folder, name)

    monkeypatch.setattr(P, "_save", save)
    figs = tmp_path / "f"
    argv = ["--results", str(out), "--out", str(figs), "--only", "fig3"]
    assert P.main(argv) == P.EXIT_MISSING == 1
    err = capsys.readouterr().err
    assert "fig3: WARNING: drawn without 3 of its arms" in err  # FourRooms not run
    assert f"missing LavaGap PE off: unreadable results file {victim}" in err
    assert "allow_pickle" not in err
    assert f"Missing: LavaGap PE off: unreadable results file {victim}" in _text(texts), texts
    assert victim.read_bytes() == blob  # the unreadable file is left for the sweep to redo
    # --partial: drawn with what there is, the note still on it, exit status 0
    texts.clear()
    assert P.main([*argv, "--partial"]) == 0
    assert f"Missing: LavaGap PE off: unreadable results file {victim}" in _text(texts)
    assert victim.read_bytes() == blob


def test_a_figure_of_only_some_tasks_names_the_others(results, tmp_path, capsys):
    out, _ = results
    missing: dict[str, list[str]] = {}
    P.draw_figures(out, tmp_path / "f", ["fig3"], S.load_configs(), log=print, missing=missing)
    assert sorted(missing["fig3"]) == [
        "FourRooms PE off: no results file",
        "FourRooms PE on: no results file",
    ]
    assert "missing FourRooms PE on: no results file" in capsys.readouterr().err


def test_report_names_an_unreadable_arm_and_exits_nonzero(results, capsys):
    out, arms = results
    victim = _arm(arms, LAVA[0], "pe_off").path(out)
    blob = _garbage(victim)
    assert Rep.main(["--results", str(out), "--resamples", "20"]) == Rep.EXIT_MISSING == 1
    err = capsys.readouterr().err
    assert f"fig3: missing LavaGap PE off: unreadable results file {victim}" in err
    text = (out / "REPORT.md").read_text()
    assert "**Incomplete: 3 arm(s) missing or unreadable**" in text  # FourRooms too
    assert f"- fig3: LavaGap PE off: unreadable results file {victim}" in text
    assert "**Missing here:** FourRooms PE on: no results file; " in text
    assert "(3 arms)" in text and victim.read_bytes() == blob
    assert Rep.main(["--results", str(out), "--resamples", "20", "--partial"]) == 0


def test_complete_results_exit_zero(results, tmp_path, capsys):
    out, _ = results
    assert Rep.main(["--results", str(out), "--resamples", "20", "--partial"]) == 0
    figs = tmp_path / "f"
    # fig3 lacks FourRooms (not run): an error without --partial, drawn with it
    assert P.main(["--results", str(out), "--out", str(figs), "--only", "fig3"]) == 1
    assert P.main(["--results", str(out), "--out", str(figs), "--only", "fig3", "--partial"]) == 0


@pytest.mark.parametrize("partial", [[], ["--partial"]])
def test_empty_results_folder_is_an_error(tmp_path, capsys, partial):
    empty = tmp_path / "r"
    empty.mkdir()
    assert P.main(["--results", str(empty), "--out", str(tmp_path / "f"), *partial]) == 1
    assert "no figure drawn: no readable results under" in capsys.readouterr().err
    assert Rep.main(["--results", str(empty), *partial]) == 1
    assert "no readable results under" in capsys.readouterr().err
    assert sorted(p.name for p in empty.iterdir()) == []  # no REPORT.md written
    assert not (tmp_path / "f").exists()


def test_list_names_an_unreadable_results_file_and_checkpoint(results):
    out, arms = results
    gap_off, gap_on = _arm(arms, LAVA[0], "pe_off"), _arm(arms, LAVA[0], "pe_on")
    _garbage(gap_off.path(out))
    ckpt = C.path_for(gap_on.path(out))
    gap_on.path(out).unlink()
    ckpt.write_bytes(b"PK\x03\x04 truncated")
    listed: list[str] = []
    S.list_arms([gap_on, gap_off], out, make_config=fake_make_config, log=listed.append)
    assert listed[2].endswith("  unreadable results file, will be redone"), listed
    assert listed[1].endswith(
        "  missing; unreadable checkpoint, will be ignored (the arm starts from zero)"
    ), listed
    assert not any("allow_pickle" in line for line in listed)
    assert ckpt.read_bytes() == b"PK\x03\x04 truncated"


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
