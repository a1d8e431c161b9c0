"""Rewrite the config table of docs/replication.md from the configs as they are now.

``python scripts/update_config_table.py`` replaces the text between the table's markers
(``experiments.config_table.BEGIN`` / ``END``) with ``python -m experiments.config_table``'s
output; ``--check`` only reports whether the table is current (exit status 1 if not).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments import config_table  # noqa: E402

PAGE = ROOT / "docs" / "replication.md"


def updated(text: str) -> str:
    """``text`` with the block between the markers replaced by the current table."""
    start, end = text.find(config_table.BEGIN), text.find(config_table.END)
    if start < 0 or end < start:
        raise ValueError(f"{PAGE}: no {config_table.BEGIN} ... {config_table.END} block")
    return text[:start] + config_table.markdown() + text[end + len(config_table.END) :]


def main() -> int:
    """Update (or with ``--check`` verify) the table; return the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check; exit 1 if stale")
    args = ap.parse_args()
    old = PAGE.read_text()
    new = updated(old)
    if args.check:
        print("current" if new == old else "stale")
        return int(new != old)
    if new != old:
        PAGE.write_text(new)
    print(f"{PAGE.relative_to(ROOT)}: {'updated' if new != old else 'already current'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
