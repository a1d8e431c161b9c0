"""Where a traced GPU program's time goes: kernels, their time, and the idle time between them.

``python -m benchmarks.trace_summary DIR [--per STEPS] [--top K] [--json PATH]`` reads every
``*.xplane.pb`` under ``DIR`` (the files ``jax.profiler.trace(DIR)`` writes, one per trace,
e.g. those of ``python -m benchmarks.warp_step --trace DIR``) and prints, for each file and each
accelerator plane (``/device:GPU:0``, ...), from the events of its CUDA stream lines
(``Stream #...``; the profiler's derived lines, "XLA Ops", "Steps" and the like, repeat them):

- ``kernels``: the number of events (kernels, memory copies and sets);
- ``kernel ms``: their summed durations;
- ``busy ms``: the union of their intervals over all streams (the time some stream ran
  something), ``span ms``: from the first event's start to the last one's end, and
  ``idle %``: the part of the span no stream ran anything (launch latency, host waits);
- per category: ``warp`` (Warp's kernels, named ``..._cuda_kernel_forward``/``backward``),
  ``memory`` (copies and sets) and ``xla`` (XLA's fused kernels and library calls): count,
  summed ms, mean µs;
- the ``--top`` kernel names by summed time.

``--per STEPS`` divides the counts and times by ``STEPS`` (the env steps of each traced call:
``warp_step``'s ``--steps``), so the rows read per env step. The label of a file is the name of
the first host event that matches ``--label`` (default: ``warp_step``'s annotations, ``NAME
N=COPIES``), else the file's folder.

The floor a trace shows: the busy time is what the GPU computed; the rest of the span is
what a chain of ``kernels`` launches costs beyond it, so ``span / kernels`` is the cost of one
link of the chain and ``kernels × launch latency`` (a few µs on current NVIDIA GPUs) its floor
when every kernel is launched on its own.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

#: Warp's CUDA kernels are named ``<function>_<hash>_cuda_kernel_forward`` (or ``backward``).
WARP_KERNEL = re.compile(r"_cuda_kernel_(forward|backward)$")
#: Memory copies and sets, as the CUDA profiler names them.
MEMORY_EVENT = re.compile(r"memcpy|memset", re.IGNORECASE)
#: The default ``--label``: ``benchmarks.warp_step``'s trace annotations.
LABEL_DEFAULT = r".+ N=\d+$"
CATEGORIES = ("warp", "memory", "xla")


def category(name: str) -> str:
    """``"warp"``, ``"memory"`` or ``"xla"`` (everything else) for a kernel's name."""
    if WARP_KERNEL.search(name):
        return "warp"
    if MEMORY_EVENT.search(name):
        return "memory"
    return "xla"


def _union_ns(intervals: Iterable[tuple[float, float]]) -> float:
    """Length of the union of ``(start, end)`` intervals."""
    total, cur_s, cur_e = 0.0, None, None
    for s, e in sorted(intervals):
        if cur_e is None or s > cur_e:
            if cur_e is not None:
                total += cur_e - cur_s
            cur_s, cur_e = s, e
        else:
            cur_e = max(cur_e, e)
    if cur_e is not None:
        total += cur_e - cur_s
    return total


def summarize_events(events: Sequence[tuple[str, float, float]], per: int = 1, top: int = 10):
    """The summary (module docstring) of ``(name, start_ns, duration_ns)`` events, counts and
    times divided by ``per``: a dict with ``kernels``, ``kernel_ms``, ``busy_ms``, ``span_ms``,
    ``idle_pct``, ``categories`` (``{cat: {"count", "ms", "mean_us"}}``) and ``top``
    (``[{"name", "category", "count", "ms"}]``, by summed time, then name).

    Raises:
      ValueError: ``per`` < 1.
    """
    if per < 1:
        raise ValueError(f"per must be >= 1, got {per}")
    if not events:
        return {"kernels": 0, "kernel_ms": 0.0, "busy_ms": 0.0, "span_ms": 0.0,
                "idle_pct": 0.0, "categories": {}, "top": []}  # fmt: skip
    busy = _union_ns((s, s + d) for _, s, d in events)
    span = max(s + d for _, s, d in events) - min(s for _, s, _ in events)
    by_name: dict[str, list[float]] = {}
    for name, _, d in events:
        by_name.setdefault(name, []).append(d)
    cats: dict[str, dict[str, float]] = {}
    for name, ds in by_name.items():
        c = cats.setdefault(category(name), {"count": 0, "ns": 0.0})
        c["count"] += len(ds)
        c["ns"] += sum(ds)
    ranked = sorted(by_name.items(), key=lambda kv: (-sum(kv[1]), kv[0]))[:top]
    return {
        "kernels": len(events) / per,
        "kernel_ms": sum(d for _, _, d in events) / per / 1e6,
        "busy_ms": busy / per / 1e6,
        "span_ms": span / per / 1e6,
        "idle_pct": 100.0 * (1.0 - busy / span) if span > 0 else 0.0,
        "categories": {
            k: {
                "count": cats[k]["count"] / per,
                "ms": cats[k]["ns"] / per / 1e6,
                "mean_us": cats[k]["ns"] / cats[k]["count"] / 1e3,
            }
            for k in CATEGORIES
            if k in cats
        },
        "top": [
            {"name": n, "category": category(n), "count": len(ds) / per, "ms": sum(ds) / per / 1e6}
            for n, ds in ranked
        ],
    }


def _stream_events(plane: Any) -> list[tuple[str, float, float]]:
    return [
        (e.name, float(e.start_ns), float(e.duration_ns))
        for line in plane.lines
        if line.name.startswith("Stream")
        for e in line.events
    ]


def _label(data: Any, pattern: re.Pattern) -> str | None:
    for plane in data.planes:
        if not plane.name.startswith("/host"):
            continue
        for line in plane.lines:
            for e in line.events:
                if pattern.fullmatch(e.name):
                    return e.name
    return None


def summarize_data(data: Any, per: int = 1, top: int = 10, label: str = LABEL_DEFAULT) -> dict:
    """``{"label": ..., "devices": {plane name: summarize_events(...)}}`` of one
    ``jax.profiler.ProfileData``: its ``/device:*`` planes' stream events."""
    devices = {
        p.name: summarize_events(_stream_events(p), per, top)
        for p in data.planes
        if p.name.startswith("/device:")
    }
    return {"label": _label(data, re.compile(label)), "devices": devices}


def summarize_dir(path: str | Path, per: int = 1, top: int = 10, label: str = LABEL_DEFAULT):
    """:func:`summarize_data` of every ``*.xplane.pb`` under ``path``, in the order of their
    paths (``jax.profiler.trace`` names its folders by time), each with its ``file``.

    Raises:
      FileNotFoundError: ``path`` is not a folder or holds no ``*.xplane.pb``.
    """
    from jax.profiler import ProfileData

    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"trace folder {root} does not exist")
    files = sorted(root.rglob("*.xplane.pb"))
    if not files:
        raise FileNotFoundError(f"no *.xplane.pb under {root} (write one with jax.profiler.trace)")
    out = []
    for f in files:
        s = summarize_data(ProfileData.from_file(str(f)), per, top, label)
        s["file"] = str(f.relative_to(root))
        s["label"] = s["label"] or str(f.parent.relative_to(root))
        out.append(s)
    return out


def table(summaries: Sequence[dict], per: int = 1) -> str:
    """The printed report of :func:`summarize_dir`'s summaries."""
    unit = f" (per {per})" if per > 1 else ""
    lines = []
    for s in summaries:
        for dev, d in s["devices"].items():
            lines.append(f"{s['label']}: {dev}{unit}")
            lines.append(
                f"  kernels {d['kernels']:.1f}  kernel ms {d['kernel_ms']:.4f}  busy ms "
                f"{d['busy_ms']:.4f}  span ms {d['span_ms']:.4f}  idle {d['idle_pct']:.1f} %"
            )
            for k, c in d["categories"].items():
                lines.append(
                    f"    {k:<7} {c['count']:>8.1f} kernels {c['ms']:>9.4f} ms "
                    f"{c['mean_us']:>8.2f} µs each"
                )
            for t in d["top"]:
                cat, name = t["category"], t["name"][:90]
                lines.append(f"      {t['ms']:>9.4f} ms {t['count']:>7.1f}x  [{cat}] {name}")
        if not s["devices"]:
            lines.append(f"{s['label']}: no accelerator plane (a CPU trace?)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[dict]:
    """Print :func:`table` of :func:`summarize_dir`; ``--json PATH`` writes the summaries.

    Raises:
      SystemExit: bad arguments or no trace files (status 2).
    """
    ap = argparse.ArgumentParser(prog="python -m benchmarks.trace_summary", description=__doc__)
    ap.add_argument("dir", help="folder of a jax.profiler trace")
    ap.add_argument("--per", type=int, default=1, help="divide by this many steps (>= 1)")
    ap.add_argument("--top", type=int, default=10, help="kernel names listed per plane")
    ap.add_argument("--label", default=LABEL_DEFAULT, help="regex of the host annotation")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the summaries")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.per < 1:
        ap.error(f"--per must be >= 1, got {args.per}")
    try:
        summaries = summarize_dir(args.dir, args.per, args.top, args.label)
    except FileNotFoundError as e:
        ap.error(str(e))
    print(table(summaries, args.per))
    if args.json:
        Path(args.json).write_text(json.dumps(summaries, indent=1) + "\n")
    return summaries


if __name__ == "__main__":
    main()
