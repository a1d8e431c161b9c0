"""docs/results.md lists exactly the figures `make sweep` writes (experiments.plot.figure_paths)."""

from __future__ import annotations

import re
from pathlib import Path

from experiments import plot as P
from experiments import sweep as S

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results.md"


def _figures_section(text: str) -> str:
    m = re.search(r"^## Figures\s*$(.*?)(?=^## |\Z)", text, flags=re.M | re.S)
    assert m, "docs/results.md needs a '## Figures' section listing the files make sweep writes"
    return m.group(1)


def test_results_page_lists_exactly_the_sweep_figures():
    section = _figures_section(RESULTS.read_text())
    listed = set(re.findall(r"`(figures/[\w./-]+\.(?:png|pdf))`", section))
    cfgs = S.load_configs()
    expected = {str(p) for p in P.figure_paths(S.default_figures(cfgs), "figures")}
    assert listed == expected, (
        f"docs/results.md lists {sorted(listed - expected)} that make sweep does not write, "
        f"and misses {sorted(expected - listed)}"
    )


def test_every_figure_config_has_a_known_kind():
    for name, cfg in S.load_configs().items():
        assert cfg["plot"]["kind"] in P.DRAWERS, name
