"""The full-sweep results kept in ``docs/recorded/sweep/`` are what the configs ask for now.

They are copied into ``results/`` so that the sweep skips their arms (README), which holds only
while each file's spec hash is the current one of its (figure, task, arm), and parts only
count when they cover their arm.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from experiments import results as R
from experiments import sweep as S

RECORDED = Path(__file__).resolve().parents[1] / "docs" / "recorded" / "sweep"


def _arms():
    cfgs = S.load_configs()
    return {(a.config, a.task, a.arm): a for a in S.expand(cfgs, list(cfgs))}


@pytest.mark.skipif(not RECORDED.is_dir(), reason="no recorded sweep results")
def test_recorded_results_match_the_current_configs():
    arms = _arms()
    files = sorted(RECORDED.glob("*/*.npz"))
    assert files, RECORDED
    for path in files:
        res = R.load(path)  # raises on a damaged file
        spec = res.meta["spec"]
        key = (spec["config"], spec["task"], spec["arm"])
        assert key in arms, f"{path}: no such arm in the configs"
        arm = arms[key]
        assert path == arm.path(RECORDED, path.name[len(f"{arm.task}__{arm.arm}") : -4]), path
        R.validate(res, R.spec_hash(arm.spec()))  # raises on a stale or incomplete file
        assert not spec["smoke"], path


@pytest.mark.skipif(not RECORDED.is_dir(), reason="no recorded sweep results")
def test_recorded_results_load_as_arms():
    """Every complete file or set of parts loads as one arm with all its runs."""
    arms = _arms()
    loaded = R.load_dir(RECORDED)
    assert loaded
    for key, res in loaded.items():
        assert res.meta["n_runs"] == arms[key].n_runs, key
