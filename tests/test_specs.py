"""Config validation (:func:`experiments.specs.load_configs`): a bad config fails, naming it."""

from __future__ import annotations

import json

import pytest

from experiments import sweep as S
from tests.sweep_fixtures import write_cfg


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
    d = write_cfg(tmp_path, [{"task": "T", "grid": {"eps": [0.0]}, "reps": 2, "smoke": smoke}])
    with pytest.raises(ValueError, match=match):
        S.load_configs(d)


def test_a_task_listed_twice_in_one_config_is_rejected(tmp_path):
    """Two entries of one task (e.g. its ε grid split in two) share the results file
    ``<config>/<task>__<arm>.npz``: each sweep found the other entry's file stale and recomputed
    both, for ever."""
    d = write_cfg(
        tmp_path,
        [{"task": "T", "grid": {"eps": [0.0]}}, {"task": "T", "grid": {"eps": [0.3]}}],
    )
    with pytest.raises(ValueError, match="'T'.*more than once"):
        S.load_configs(d)


def test_source_figure_task_must_be_a_task_of_its_source(tmp_path, no_run, capsys):
    """A figure drawn from another config's runs for one task (Fig. 4: ``plot.task``) with a
    task its source does not have selected no arm: ``--only`` it ran nothing, exit 0, and the
    figure was skipped for lack of results."""
    d = write_cfg(tmp_path, [{"task": "T", "grid": {"eps": [0.0]}}])
    src = {"name": "figs", "source": "figq", "plot": {"kind": "traces_heatmaps", "task": "U"}}
    (d / "figs.json").write_text(json.dumps(src))
    with pytest.raises(ValueError, match="'U'.*not a task of.*'figq'"):
        S.load_configs(d)
    src["plot"]["task"] = "T"
    (d / "figs.json").write_text(json.dumps(src))
    assert [a.task for a in S.expand(S.load_configs(d), ["figs"])] == ["T"]


def test_cyclic_sources_are_rejected(tmp_path):
    """Two figures each drawn from the other loaded fine, then ``expand`` (and so ``--list``)
    looped for ever in ``run_config_of``."""
    d = write_cfg(tmp_path, [{"task": "T"}])
    for name, source in (("figa", "figb"), ("figb", "figa")):
        cfg = {"name": name, "source": source, "plot": {"kind": "curves"}}
        (d / f"{name}.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="cycle"):
        S.load_configs(d)
