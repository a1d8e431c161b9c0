"""Run a Python module with extra task options given to every ``envs.make`` of a task.

``envs.make(name, **options)`` gets the options named here for ``name`` unless the caller
passes them itself; then the module runs as ``python -m MODULE ARGS``. This selects, for
example, MJX-Warp for every FetchReach built by a benchmark that has no option for it.

Usage::

    python scripts/gpu/with_options.py --option FetchReach-v4:impl=warp \\
        -m benchmarks.bench_deep --seeds 100 --epochs 10

``--set TASK:KEY=VALUE`` is the same but wins over the caller's own option: ``--set
FetchReach-v4:physics=warp`` runs the MJX side of tests that name ``physics="mjx"`` on MJX-Warp.

Values are read as Python literals where they parse (``iterations=8`` is an int), else kept
as strings (``impl=warp``).
"""

from __future__ import annotations

import argparse
import ast
import runpy
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def parse_option(text: str) -> tuple[str, str, Any]:
    """``"TASK:KEY=VALUE"`` -> ``(task, key, value)``; ``ValueError`` naming the bad part."""
    task, sep, rest = text.partition(":")
    key, eq, raw = rest.partition("=")
    if not sep or not task or not eq or not key.isidentifier():
        raise ValueError(f"--option must look like TASK:KEY=VALUE, got {text!r}")
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    return task, key, value


def install(
    options: dict[str, dict[str, Any]], forced: dict[str, dict[str, Any]] | None = None
) -> None:
    """Make ``envs.make`` add ``options[name]`` (caller's own options win) and
    ``forced[name]`` (these win over the caller's)."""
    import envs

    make = envs.make
    forced = forced or {}

    def make_with_options(name: str, *args: Any, **kwargs: Any):
        return make(name, *args, **{**options.get(name, {}), **kwargs, **forced.get(name, {})})

    make_with_options.__doc__ = make.__doc__
    envs.make = make_with_options


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: parse ``--option`` entries, patch ``envs.make``, run ``-m MODULE``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "-m" not in argv:
        raise SystemExit("usage: with_options.py [--option TASK:KEY=VALUE ...] -m MODULE [ARGS]")
    cut = argv.index("-m")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--option", action="append", default=[], help="TASK:KEY=VALUE")
    p.add_argument(
        "--set", action="append", default=[], help="TASK:KEY=VALUE, over the caller's own"
    )
    a = p.parse_args(argv[:cut])
    if cut + 1 >= len(argv):
        p.error("-m needs a module name")
    options: dict[str, dict[str, Any]] = {}
    forced: dict[str, dict[str, Any]] = {}
    for texts, into in ((a.option, options), (a.set, forced)):
        for text in texts:
            try:
                task, key, value = parse_option(text)
            except ValueError as e:
                p.error(str(e))
            into.setdefault(task, {})[key] = value
    install(options, forced)
    module = argv[cut + 1]
    sys.argv = [module, *argv[cut + 2 :]]
    print(f"task options: {options}; set over the caller's: {forced}", flush=True)
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    main()
