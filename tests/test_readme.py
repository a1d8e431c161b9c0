"""The README's Python snippets run as written, and its commands name real targets."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_python_snippets_run():
    blocks = _blocks("python")
    assert blocks, "the README has no Python snippet"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})


def test_readme_make_targets_exist():
    makefile = (README.parent / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][\w-]*):", makefile, flags=re.M))
    used = set()
    for block in _blocks("bash"):
        used |= set(re.findall(r"\bmake ([a-z][\w-]*)", block))
    assert used, "the README shows no make command"
    assert used <= targets, f"README uses unknown make targets: {sorted(used - targets)}"


def test_readme_config_table_is_current():
    """Every config field (each replication assumption) is in the README with its default."""
    from experiments.config_table import markdown

    assert markdown() in README.read_text(), (
        "README's config table is stale: paste `python -m experiments.config_table`"
    )


def test_readme_links_point_at_files_in_the_repository():
    """Every relative link or image of the README (``[text](path)``, ``![alt](path)``) names a
    file or folder of the checkout, so the recorded figures it shows are there."""
    links = re.findall(r"\]\(([^)#\s]+)\)", README.read_text())
    local = [p for p in links if not re.match(r"[a-z]+:", p)]
    assert any(p.endswith(".png") for p in local), "the README shows no recorded figure"
    missing = [p for p in local if not (README.parent / p).exists()]
    assert not missing, f"README links to paths that do not exist: {missing}"
