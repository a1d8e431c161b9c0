"""The README and the user docs: snippets run, commands and links are real, the text is current.

The README's Python snippets run as written, its ``make`` commands name real targets, every
relative link of the README and of ``docs/`` points at a file of the checkout, the config table
of ``docs/replication.md`` is the one the configs give now, and the user-facing pages stay
self-contained (nothing points outside the repository) and free of commit hashes.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
REPLICATION = DOCS / "replication.md"
MAX_README_LINES = 250

# A token of 7 to 40 lowercase hex digits with at least one digit and one letter: what a
# (short) commit hash looks like. Words made of a-f only ("defaced") and plain numbers
# ("1000000") are not hashes; neither are tokens that touch other letters or digits
# ("fig5", "host0of10", "v4"). "_", "-", "/" and "." separate tokens.
_HASH = re.compile(
    r"(?<![0-9A-Za-z])(?=[0-9a-f]*[0-9])(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}(?![0-9A-Za-z])"
)
# Generated outputs that record the commit their numbers were computed at, as provenance
# (`python -m experiments.report`, `python -m benchmarks.bench`).
_GENERATED = {
    DOCS / "recorded" / "sweep" / "REPORT.md",
    DOCS / "benchmarks" / "data" / "cpu_tasks_scaling.md",
    DOCS / "benchmarks" / "data" / "h100_sweep_one_call" / "REPORT.md",
}


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), flags=re.S)


def _pages() -> list[Path]:
    """The README and every Markdown page under docs/ (data folders' READMEs included)."""
    return [README, *sorted(p for p in DOCS.rglob("*.md") if p not in _GENERATED)]


# Words of a work log rather than of a user's page.
_HISTORY = re.compile(r"\bsessions? \d+|\bnow being tested\b|\bqueued for\b", flags=re.I)


def hash_like_tokens(text: str) -> list[str]:
    """Tokens of ``text`` that look like commit hashes (see ``_HASH``)."""
    return _HASH.findall(text)


def test_readme_python_snippets_run():
    blocks = _blocks("python")
    assert blocks, "the README has no Python snippet"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})


def test_readme_make_targets_exist():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][\w-]*):", makefile, flags=re.M))
    used = set()
    for block in _blocks("bash"):
        used |= set(re.findall(r"\bmake ([a-z][\w-]*)", block))
    assert used, "the README shows no make command"
    assert used <= targets, f"README uses unknown make targets: {sorted(used - targets)}"


def test_readme_is_a_short_front_door():
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, (
        f"README.md has {n} lines (at most {MAX_README_LINES}): move detail to docs/"
    )


def test_config_table_is_current():
    """Every config field (each replication assumption) is in docs/replication.md with its
    default, as `python -m experiments.config_table` prints it now."""
    from experiments.config_table import markdown

    assert markdown() in REPLICATION.read_text(), (
        "docs/replication.md's config table is stale: run `python scripts/update_config_table.py`"
    )


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_at_files_in_the_repository(page):
    """Every relative link or image (``[text](path)``, ``![alt](path)``) of the README and of the
    docs names a file or folder of the checkout, so the recorded figures they show are there."""
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)\s]*)?\)", page.read_text())
    local = [p for p in links if not re.match(r"[a-z]+:", p)]
    missing = [p for p in local if not (page.parent / p).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to paths that do not exist: {missing}"


def _heading_anchors(page: Path) -> set[str]:
    """GitHub's anchors of a Markdown page's headings (lower case, punctuation dropped, spaces
    to hyphens)."""
    out = set()
    for line in page.read_text().splitlines():
        m = re.match(r"^#+\s+(.*)", line)
        if m:
            out.add(re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-"))
    return out


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_section_links_name_existing_headings(page):
    """A link to a section (``page.md#anchor`` or ``#anchor``) names a heading of that page."""
    bad = []
    for target, anchor in re.findall(r"\]\(([^)#\s]*)#([^)\s]+)\)", page.read_text()):
        linked = page.parent / target if target else page
        if linked.suffix == ".md" and linked.exists() and anchor not in _heading_anchors(linked):
            bad.append(f"{target}#{anchor}")
    assert not bad, f"{page.relative_to(ROOT)} links to sections that do not exist: {bad}"


def test_readme_shows_recorded_figures():
    links = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", README.read_text())
    assert any(p.endswith(".png") and (ROOT / p).exists() for p in links), (
        "the README shows no recorded figure"
    )


@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_pages_are_self_contained_and_name_no_commits(page):
    """The docs point at nothing outside the repository, name no commit hashes and tell no
    work history."""
    text = page.read_text()
    assert "../shared" not in text, f"{page.relative_to(ROOT)} points outside the repository"
    history = _HISTORY.findall(text)
    assert not history, f"{page.relative_to(ROOT)} reads as a work log: {history}"
    found = hash_like_tokens(text)
    assert not found, f"{page.relative_to(ROOT)} names commit-hash-like tokens: {found}"


@pytest.mark.parametrize(
    "text, found",
    [
        ("at commit b53327f the arm", ["b53327f"]),
        ("commits 17b856304e and 45499cb8f0a1", ["17b856304e", "45499cb8f0a1"]),
        ("(c790c16)", ["c790c16"]),
        ("docs/recorded/fig5_b53327f/", ["b53327f"]),  # in a folder name too
        ("figures/fig5.png, host0of10, FetchReach-v4, 1000000 steps, defaced", []),
        ("2.5e-05 and 1e6 and 0.001", []),
        ("abc1234", ["abc1234"]),
        ("abc123", []),  # 6 digits: too short
    ],
)
def test_hash_pattern(text, found):
    assert hash_like_tokens(text) == found
