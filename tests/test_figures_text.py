"""What the figures and the CLIs tell the user: titles, captions, help, and SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import plot as P
from experiments import report as Rep
from experiments import results as R
from experiments import sweep as S
from tests.test_sweep import _cfgs, fake_make_config, fake_run_arm

ROOT = Path(__file__).resolve().parents[1]


def _texts(monkeypatch):
    """Record every figure's title and texts as it is saved: ``{name: [title, *texts]}``."""
    seen: dict[str, list[str]] = {}
    real = P._save

    def save(fig, out, name):
        title = fig._suptitle.get_text() if fig._suptitle is not None else ""
        seen[name] = [" ".join(title.split()), *(" ".join(t.get_text().split()) for t in fig.texts)]
        return real(fig, out, name)

    monkeypatch.setattr(P, "_save", save)
    return seen


@pytest.fixture
def fourrooms(tmp_path):
    """Synthetic smoke results of Fig. 3's FourRooms arms (3,000 env steps per run)."""
    cfgs = S.load_configs()
    arms = S.select(S.expand(cfgs, ["fig4"], smoke=True), ["MiniGrid-FourRooms-v0"], [])
    out = tmp_path / "r"
    S.run_sweep(arms, out, make_config=fake_make_config, run_arm=fake_run_arm, progress=False,
                log=lambda line: None)  # fmt: skip
    for arm in arms:  # the synthetic runs are on a 7 x 7 board, not the paper's (board_*)
        res = R.load(arm.path(out))
        arrays = {k: v for k, v in res.arrays.items() if not k.startswith("board_")}
        R.write(arm.path(out), arrays, res.meta)
    return out, cfgs


def test_fig4_title_states_the_budget_drawn_and_curves_say_what_the_bands_are(
    fourrooms, tmp_path, monkeypatch
):
    """Fig. 4's smoke title said "at 200k steps" over panels at 3,000; the bands' meaning
    was written nowhere on the figures."""
    out, cfgs = fourrooms
    seen = _texts(monkeypatch)
    P.draw_figures(out, tmp_path / "f", ["fig3", "fig4"], cfgs, log=lambda line: None,
                   warn=lambda line: None)  # fmt: skip
    title = seen["fig4"][0]
    assert "200k" not in title and "heat maps at 3k steps" in title, title
    assert title.endswith("[smoke budget]")
    caption = [t for t in seen["fig3"][1:] if t.startswith("Lines: mean over the n runs")]
    assert caption == [
        "Lines: mean over the n runs of each arm (n in the legend); shaded bands: ± one "
        "standard error of that mean (sample standard deviation / √n)."
    ]


def test_partial_draws_the_parts_done_of_an_arm_run_in_parts(tmp_path, monkeypatch, capsys):
    """``plot --only pacing --partial`` said "no results" while per-seed part files existed."""
    configs = _cfgs(tmp_path)
    arms = S.expand(S.load_configs(configs), ["figa"])
    out = tmp_path / "r"
    S.run_sweep(arms[:2], out, make_config=fake_make_config, run_arm=fake_run_arm,
                progress=False, log=lambda line: None, shard=(0, 3))  # fmt: skip
    argv = ["--results", str(out), "--out", str(tmp_path / "f"), "--only", "figa"]
    argv += ["--configs", str(configs)]
    assert P.main(argv) == 1 and "no figure drawn" in capsys.readouterr().err
    labels: list[str] = []
    real = P.draw_curves

    def curves(cfg, run_cfg, res, folder, notes=()):
        labels.extend(
            P._curve_label({"label": a}, r, r.meta["n_runs"]) for (_, a), r in res.items()
        )
        return real(cfg, run_cfg, res, folder, notes)

    monkeypatch.setitem(P.DRAWERS, "curves", curves)
    assert P.main([*argv, "--partial"]) == 0
    assert sorted(labels) == ["pe_off (n=2, 1/3 parts)", "pe_on (n=2, 1/3 parts)"]


def test_report_help_describes_the_command_and_every_option(capsys):
    with pytest.raises(SystemExit):
        Rep.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "Write <results>/REPORT.md from the results files alone" in text
    assert "--resamples N bootstrap resamples per interval (default 5000)" in text
    assert "--partial" in text


SLOW_SWEEP = """
import sys, time
from experiments import sweep as S
def run_sweep(arms, out, **kw):
    print("running", flush=True)
    time.sleep(60)
S.run_sweep = run_sweep
sys.exit(S.main(sys.argv[1:]))
"""


def test_sigterm_stops_the_sweep_as_ctrl_c_does(tmp_path):
    """SIGINT said "interrupted; rerun to resume" and exited 130; SIGTERM printed nothing."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    argv = ["--only", "fig3", "--smoke", "--no-progress", "--out", str(tmp_path / "r")]
    proc = subprocess.Popen([sys.executable, "-c", SLOW_SWEEP, *argv], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout.readline().strip() == "running"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "[sweep] interrupted; finished arms and checkpoints are kept: rerun to resume" in out
