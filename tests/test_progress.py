"""Progress of the sweep when stderr is a log file (lines) and when it is a terminal (bars)."""

from __future__ import annotations

import io
import re

from experiments import progress as Pg
from experiments import sweep as S
from tests.test_sweep import _cfgs, fake_make_config, fake_run_arm


class Clock:
    """A settable clock for the progress lines."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_log_file_gets_a_start_line_then_at_most_one_a_minute():
    clock, out = Clock(), io.StringIO()
    sweep = Pg.SweepClock([1000.0, 3000.0], clock=clock)
    prog = Pg.ArmProgress("fig3/A__pe_on", "fig3 A PE on", 10, work_per_eval=100.0,
                          sweep=sweep, stream=out, clock=clock)  # fmt: skip
    assert out.getvalue() == "[progress] fig3/A__pe_on: 0/10 evaluations, compiling\n"
    clock.t += 30.0  # the first chunk: compilation
    prog.update(2, 10)
    clock.t += 20.0
    prog.update(4, 10)
    assert out.getvalue().count("\n") == 1  # less than a minute since the last line
    clock.t += 20.0
    prog.update(6, 10)  # 70 s elapsed; 4 evaluations in the 40 s after the first chunk
    lines = out.getvalue().splitlines()
    assert lines[1] == (
        "[progress] fig3/A__pe_on: 6/10 evaluations, 70 s elapsed, about 40 s left, "
        "sweep about 7 min left"
    )
    prog.saved()  # a checkpoint line stands for this minute's line
    clock.t += 59.0
    prog.update(8, 10)
    assert len(out.getvalue().splitlines()) == 2
    prog.close()


def test_terminal_bar_says_compiling_then_shows_the_sweep_eta():
    clock, out = Clock(), io.StringIO()
    sweep = Pg.SweepClock([1000.0, 1000.0], clock=clock)
    prog = Pg.ArmProgress("x", "fig3 A PE on", 10, work_per_eval=100.0, sweep=sweep,
                          stream=out, tty=True, clock=clock)  # fmt: skip
    assert "fig3 A PE on: compiling" in out.getvalue() and "?" not in out.getvalue()
    clock.t += 10.0
    prog.update(5, 10)
    prog.bar.refresh()
    assert "sweep ETA 30 s" in out.getvalue()  # 500 of 2000 done in 10 s
    prog.close()


def test_sweep_to_a_log_file_shows_progress_and_checkpoint_saves(tmp_path, capsys):
    """``sweep > log 2>&1`` wrote only the ``[done]`` lines: no sign of life for hours."""
    arm = S.expand(S.load_configs(_cfgs(tmp_path)), ["figa"], smoke=True)[0]

    def run_arm(configs, keys, *, progress=None, checkpoint=None, **kw):
        out = fake_run_arm(configs, keys, **kw)
        checkpoint.on_save(0)  # before any chunk: no start to give yet
        progress(1, 2)
        checkpoint.on_save(1)
        progress(2, 2)
        checkpoint.on_save(2)
        return out

    logs: list[str] = []
    S.run_one(arm, tmp_path / "r", make_config=fake_make_config, run_arm=run_arm,
              log=logs.append)  # fmt: skip
    err = capsys.readouterr().err
    assert f"[progress] {arm.name}: 0/2 evaluations, compiling" in err
    saved = [
        line for line in logs if line.startswith(f"[ckpt] {arm.name}: saved at 1/2 evaluations")
    ]
    assert len(saved) == 1 and "left" in saved[0] and str(arm.path(tmp_path / "r")) in saved[0]
    # the call's first save after a chunk says what its start cost: the first chunk's wall
    # time, compilation inside; the other saves do not repeat it
    assert re.search(r"; first chunk \d+ s, compilation \d+ s$", saved[0]), saved[0]
    saves = [line for line in logs if line.startswith(f"[ckpt] {arm.name}: saved at")]
    assert ["first chunk" in line for line in saves] == [False, True, False]


def test_the_sweep_eta_is_never_before_the_running_arms_end():
    """After fast (gridworld) arms the sweep's pace promised its end before the deep arm's:
    ``about 20 min left, sweep about 3 min left``."""
    clock, out = Clock(), io.StringIO()
    sweep = Pg.SweepClock([1000.0, 1000.0], clock=clock)
    sweep.advance(1000.0)  # a cheap first arm: 1000 of work in 1 s
    clock.t += 1.0
    sweep.at_arm(1)
    prog = Pg.ArmProgress("deep", "fig5 B PE on", 10, work_per_eval=100.0, sweep=sweep,
                          stream=out, clock=clock)  # fmt: skip
    clock.t += 60.0
    prog.update(1, 10)
    clock.t += 60.0
    prog.update(2, 10)  # 60 s per evaluation: 8 min left for the arm
    assert prog.describe().endswith("about 8 min left, sweep about 8 min left")
