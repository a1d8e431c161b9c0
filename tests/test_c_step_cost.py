"""``benchmarks.c_step_cost`` runs and reports its rows (no timing is asserted)."""

from __future__ import annotations

import pytest


def test_c_step_cost_reports_every_row(capsys):
    from benchmarks import c_step_cost as C

    rows = C.measure("PointUMaze-v1", copies=2, steps=20, repeats=1)
    assert set(rows) == {
        "env step in jit",
        "host function in jit",
        "identity callback in jit",
        "host function alone",
        "MuJoCo set/step/get alone",
        "collision",
        "collision without prefilter",
    }
    assert all(v > 0 for v in rows.values())
    assert rows["host function in jit"] < rows["env step in jit"]
    with pytest.raises(SystemExit):
        C.main(["--steps", "0"])
    assert "must be >= 1" in capsys.readouterr().err
