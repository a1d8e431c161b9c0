"""``make bench``: every benchmark part in one JSON file and one Markdown table.

Usage::

    python -m benchmarks.bench [--quick] [--parts tasks,tabular,mjx,deep,scaling]
                                [--out bench/bench.json]

Each part is a module ``benchmarks.bench_<part>`` exposing ``run(quick: bool = False) ->
list[dict]``; each row has the fields of :data:`FIELDS` (``part``, ``name``, ``n_parallel``,
``device``, ``compile_s``, ``run_s``, ``steps_per_s``, ``baseline_steps_per_s``, ``ratio``,
optionally ``note``). A part whose module does not exist is skipped with a message; a part that
raises is reported (its error goes into the JSON) and the others still run.

Writes ``--out`` (rows plus metadata: package versions, devices, git commit, date, command)
and the same path with ``.md``: the table the README carries, also printed.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import importlib.metadata
import json
import math
import platform
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

PARTS = ("tasks", "tabular", "mjx", "deep", "scaling")
FIELDS = (
    "part",
    "name",
    "n_parallel",
    "device",
    "compile_s",
    "run_s",
    "steps_per_s",
    "baseline_steps_per_s",
    "ratio",
)
PACKAGES = ("jax", "jaxlib", "numpy", "flax", "optax", "mujoco", "mujoco-mjx", "brax")
ROOT = Path(__file__).resolve().parents[1]


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def metadata(argv: Sequence[str], quick: bool) -> dict:
    """Versions, devices, host, git commit and date of this benchmark run."""
    import os

    import jax

    from experiments.results import cpu_model, git_info

    devices = jax.devices()
    git = git_info(ROOT)
    return {
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": "python -m benchmarks.bench " + " ".join(argv),
        "quick": quick,
        "git_commit": git["commit"],
        "git_dirty": git["dirty"],
        "source": git["source"],
        "versions": {name: _version(name) for name in PACKAGES}
        | {"python": sys.version.split()[0]},
        "backend": jax.default_backend(),
        "devices": [f"{d.platform}:{d.device_kind}" for d in devices],
        "device_count": len(devices),
        "process_count": jax.process_count(),
        "host": platform.node(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
    }


def device_name() -> str:
    """``"<n>× <kind>"`` of the local devices, e.g. ``"1× NVIDIA H100 80GB HBM3"``."""
    import jax

    from experiments.results import cpu_model

    devs = jax.local_devices()
    kind = devs[0].device_kind
    if devs[0].platform == "cpu":
        kind = f"CPU ({cpu_model()})"
    return f"{len(devs)}× {kind}"


def normalise(row: dict, part: str) -> dict:
    """Row with every field of :data:`FIELDS` (missing ones ``None``), ``part`` filled, and
    ``ratio = steps_per_s / baseline_steps_per_s`` computed when missing."""
    out = {k: row.get(k) for k in FIELDS}
    out.update({k: v for k, v in row.items() if k not in FIELDS})
    out["part"] = out["part"] or part
    sps, base = out["steps_per_s"], out["baseline_steps_per_s"]
    if out["ratio"] is None and sps is not None and base:
        out["ratio"] = sps / base
    return out


def run_parts(parts: Sequence[str], quick: bool) -> tuple[list[dict], dict]:
    """Import and run each ``benchmarks.bench_<part>``; ``(rows, {part: status})``."""
    rows, status = [], {}
    for part in parts:
        module_name = f"benchmarks.bench_{part}"
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            print(f"[bench] skip {part}: {module_name} does not exist", flush=True)
            status[part] = "missing"
            continue
        print(f"[bench] {part} ...", flush=True)
        t0 = time.perf_counter()
        try:
            part_rows = module.run(quick=quick)
        except Exception as e:  # a failing part must not lose the others' numbers
            traceback.print_exc()
            print(f"[bench] {part} failed: {e!r}", flush=True)
            status[part] = f"failed: {e!r}"
            continue
        rows.extend(normalise(r, part) for r in part_rows)
        status[part] = f"ok ({len(part_rows)} rows, {time.perf_counter() - t0:.0f} s)"
        print(f"[bench] {part}: {status[part]}", flush=True)
    return rows, status


def _fmt(value, kind: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if kind == "s":
        return f"{value:.3g}" if value < 10 else f"{value:.0f}"
    if kind == "rate":
        if value >= 1e6:
            return f"{value / 1e6:.2f} M"
        if value >= 1e3:
            return f"{value / 1e3:.1f} k"
        return f"{value:.0f}"
    if kind == "ratio":
        return f"{value:.2f}×"
    return str(value)


def markdown_table(rows: Sequence[dict], meta: dict | None = None) -> str:
    """The README table: one line per row, numbers rounded, steps/s in k / M."""
    head = (
        "| part | name | parallel | device | compile (s) | run (s) | steps/s "
        "| baseline steps/s | ratio | note |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        cells = [
            r["part"],
            r["name"],
            _fmt(r["n_parallel"], ""),
            r["device"] or "–",
            _fmt(r["compile_s"], "s"),
            _fmt(r["run_s"], "s"),
            _fmt(r["steps_per_s"], "rate"),
            _fmt(r["baseline_steps_per_s"], "rate"),
            _fmt(r["ratio"], "ratio"),
            str(r.get("note") or ""),
        ]
        lines.append("| " + " | ".join(str(c).replace("|", "/") for c in cells) + " |")
    if meta:
        v = meta["versions"]
        commit = (meta.get("git_commit") or "?")[:10] + (
            " (dirty)" if meta.get("git_dirty") else ""
        )
        lines.append("")
        lines.append(
            f"Measured {meta['date_utc']} on {meta['host']} ({meta['cpu']}, "
            f"{meta['cpu_count']} CPUs; devices: {', '.join(sorted(set(meta['devices'])))}), "
            f"jax {v['jax']}, jaxlib {v['jaxlib']}, mujoco {v['mujoco']}, "
            f"mujoco-mjx {v['mujoco-mjx']}, commit {commit}, `{meta['command']}`."
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small budgets (minutes on a CPU)")
    ap.add_argument("--parts", default=",".join(PARTS), help="comma-separated parts to run")
    ap.add_argument("--out", default="bench/bench.json", help="JSON output (Markdown beside)")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        ap.error(f"unknown part(s) {unknown}; known: {', '.join(PARTS)}")

    from experiments import distributed

    distributed.initialize()
    rows, status = run_parts(parts, args.quick)
    meta = metadata(argv, args.quick) | {"parts": status}
    table = markdown_table(rows, meta)
    print(table)
    if distributed.is_main():
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"metadata": meta, "rows": rows}, indent=2, default=str) + "\n")
        out.with_suffix(".md").write_text(table)
        print(f"[bench] wrote {out} and {out.with_suffix('.md')}", flush=True)
    return 0 if not any(s.startswith("failed") for s in status.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
