"""How many Warp kernels one MJX-Warp physics call launches, and what a chain of that many costs.

Two measurements, side by side, on the device JAX runs on:

1. **Launches of one physics call.** The point maze's physics alone
   (:func:`benchmarks.warp_step.physics_program` with one step: the batch's ``mjx.Data``
   rebuilt and one MuJoCo-Warp RK4 ``step`` of ``--n`` copies; for ``--task FetchReach-v4``
   one whole env step, its 20 substeps and their velocity refreshes), executed once with
   ``warp.config.print_launches`` on and Warp's logger captured: each ``wp.launch`` is one
   line (kernel and launch dimensions). Launches with a zero dimension (the features this
   model lacks: flexes, tendons, equality constraints, ...) are skipped by Warp and counted
   apart. On a GPU, MJX-Warp runs its calls as CUDA graphs captured at the first execution
   (``JaxCallableGraphMode.WARP``, MJX's default there), so the lines are the kernel nodes of
   the graph that each later call replays, the Newton solver's iterations a conditional
   while node whose body is logged once (on the CPU the same loop runs on the host and each
   iteration it runs is logged); memsets and copies inside the call are not logged.
2. **A chain of trivial kernels.** ``--chain`` launches (default: the non-empty count of
   step 1) of a kernel that adds one to each of ``--n`` floats, each depending on the one
   before, timed over ``--repeats`` calls (median) ended by ``wp.synchronize_device``:
   ``stream`` launches them one by one from Python, ``graph`` (CUDA only) captures them into
   one CUDA graph once and replays it. ``us/kernel`` of ``graph`` is the floor of any chain of
   that many dependent kernels on this device, whatever they compute; beside the measured
   physics call's time (``python -m benchmarks.warp_step --task PointUMaze-v1``) it says how
   much of that call is the length of its chain.

Usage::

    python -m benchmarks.warp_launches [--task PointUMaze-v1|FetchReach-v4] [--n 20] [--chain K]
                                       [--repeats 20] [--json PATH]
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import re
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from benchmarks.bench import _version, device_name, metadata
from benchmarks.warp_step import _positive_int

TASKS = ("PointUMaze-v1", "FetchReach-v4")
#: Physics substeps in one counted execution: PointUMaze's one RK4 step; FetchReach's env step,
#: 20 substeps (each ``mjx.step`` after the velocity refresh's ``kinematics`` and ``com_pos``,
#: and one more ``kinematics`` at the end).
SUBSTEPS = {"PointUMaze-v1": 1, "FetchReach-v4": 20}

_LINE = re.compile(r"kernel: (\S+) dim: (\([^)]*\)|\[[^\]]*\]|\d+) ")


def parse_launch(message: str) -> tuple[str, tuple[int, ...]] | None:
    """``(kernel, dims)`` of one ``print_launches`` line, ``None`` for any other message."""
    m = _LINE.match(message)
    if m is None:
        return None
    dims = tuple(int(x) for x in re.sub(r"[\[\]() ]", "", m.group(2)).split(",") if x)
    return m.group(1), dims


class _LaunchLog:
    """A Warp logger that keeps the ``print_launches`` lines and passes the rest on."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.launches: list[tuple[str, tuple[int, ...]]] = []

    def info(self, message: str) -> None:
        parsed = parse_launch(message)
        if parsed is None:
            self.inner.info(message)
        else:
            self.launches.append(parsed)

    def debug(self, message: str) -> None:
        self.inner.debug(message)

    def warning(self, message: str, category: Any = None, stacklevel: int = 1) -> None:
        self.inner.warning(message, category=category, stacklevel=stacklevel + 1)

    def error(self, message: str) -> None:
        self.inner.error(message)


def count_launches(call: Callable[[], Any]) -> dict[str, Any]:
    """Run ``call()`` once with Warp's launches logged; what it launched.

    Returns ``{"launches": total wp.launch calls, "empty": those with a zero dimension
    (skipped by Warp), "kernels": {name: non-empty launches}}``.
    """
    import warp as wp

    log = _LaunchLog(wp.get_logger())
    was = wp.config.print_launches
    wp.set_logger(log)
    wp.config.print_launches = True
    try:
        call()
    finally:
        wp.config.print_launches = was
        wp.set_logger(log.inner)
    kernels: collections.Counter[str] = collections.Counter()
    empty = 0
    for name, dims in log.launches:
        if 0 in dims:
            empty += 1
        else:
            kernels[name] += 1
    return {"launches": len(log.launches), "empty": empty, "kernels": dict(kernels.most_common())}


def physics_launches(task_id: str, n: int) -> dict[str, Any]:
    """:func:`count_launches` of the first execution of one step of ``task_id`` on MJX-Warp
    for ``n`` copies (compiled first, its input state built before): PointUMaze's physics
    alone (:func:`benchmarks.warp_step.physics_program`), FetchReach's whole env step
    (:func:`benchmarks.warp_step.env_step_program`, its 20 substeps). ``per_substep``: the
    non-empty launches over :data:`SUBSTEPS` (on a GPU only the graphs captured in that
    execution are logged, so FetchReach's count there is not an env step's)."""
    import jax

    import envs
    from benchmarks.warp_step import env_step_program, physics_program

    if task_id not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task_id!r}")
    task = envs.make(task_id, physics="warp")
    program = physics_program if task_id == "PointUMaze-v1" else env_step_program
    fn, args = program(task, n, 1)
    compiled = jax.jit(fn).lower(*args).compile()
    out = count_launches(lambda: jax.block_until_ready(compiled(*args)))
    non_empty = out["launches"] - out["empty"]
    out.update(task=task_id, n=n, non_empty=non_empty, per_substep=non_empty / SUBSTEPS[task_id])
    return out


@functools.cache
def _bump_kernel():
    import warp as wp

    @wp.kernel
    def bump(a: wp.array(dtype=wp.float32)):  # type: ignore[valid-type]
        i = wp.tid()
        a[i] = a[i] + 1.0

    return bump


def chain_floor(k: int, n: int, repeats: int, device: str | None = None) -> list[dict[str, Any]]:
    """Time ``k`` dependent launches of a trivial kernel of ``n`` threads (see the module
    docstring): one row for ``stream`` and, on a CUDA device, one for ``graph``.

    Each row: ``mode``, ``k``, ``n``, ``repeats``, ``ms`` (median of ``repeats`` calls),
    ``ms_min``, ``us_per_kernel``. Raises ``ValueError`` for ``k``, ``n`` or ``repeats`` < 1.
    """
    if min(k, n, repeats) < 1:
        raise ValueError(f"k, n and repeats must be >= 1, got {k}, {n}, {repeats}")
    import warp as wp

    dev = wp.get_device(device)
    bump = _bump_kernel()
    a = wp.zeros(n, dtype=wp.float32, device=dev)

    def launch_all() -> None:
        for _ in range(k):
            wp.launch(bump, dim=n, inputs=[a], device=dev)

    modes: list[tuple[str, Callable[[], None]]] = [("stream", launch_all)]
    if dev.is_cuda:
        launch_all()  # loads the module before the capture
        wp.synchronize_device(dev)
        with wp.ScopedCapture(device=dev) as capture:
            launch_all()
        modes.append(("graph", lambda: wp.capture_launch(capture.graph)))
    rows = []
    for mode, run in modes:
        run()
        wp.synchronize_device(dev)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run()
            wp.synchronize_device(dev)
            times.append(time.perf_counter() - t0)
        ms = 1e3 * statistics.median(times)
        rows.append(
            {
                "mode": mode,
                "k": k,
                "n": n,
                "repeats": repeats,
                "device": str(dev),
                "ms": ms,
                "ms_min": 1e3 * min(times),
                "us_per_kernel": 1e3 * ms / k,
            }
        )
    return rows


def parser() -> argparse.ArgumentParser:
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.warp_launches", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--task", choices=TASKS, default=TASKS[0], help="the task whose physics counts")
    ap.add_argument("--n", type=_positive_int, default=20, help="copies (threads per kernel)")
    ap.add_argument(
        "--chain",
        type=_positive_int,
        default=None,
        help="kernels in the timed chain (default: the physics call's non-empty launches)",
    )
    ap.add_argument("--repeats", type=_positive_int, default=20, help="timed calls (median)")
    ap.add_argument("--json", default=None, metavar="PATH", help="write counts, rows, versions")
    return ap


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Count, time, print; write ``--json``. Exits with status 2 without ``warp-lang``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    from benchmarks.warp_step import warp_missing

    missing = warp_missing()
    if missing:
        raise SystemExit(f"warp_launches: {missing}")
    device = device_name()
    print(f"device: {device}; warp-lang {_version('warp-lang')}", flush=True)
    counts = physics_launches(args.task, args.n)
    what = "one physics call" if args.task == "PointUMaze-v1" else "one env step"
    print(
        f"{args.task}, {args.n} copies, {what}: {counts['launches']} wp.launch calls, "
        f"{counts['empty']} of them empty (skipped), {counts['non_empty']} kernels run, "
        f"{len(counts['kernels'])} distinct, {counts['per_substep']:.2f} a substep",
        flush=True,
    )
    k = args.chain or counts["non_empty"]
    rows = chain_floor(k, args.n, args.repeats)
    print(f"\n{'chain':<8}{'kernels':>8}{'ms':>10}{'min ms':>10}{'us/kernel':>11}")
    for r in rows:
        print(
            f"{r['mode']:<8}{r['k']:>8}{r['ms']:>10.3f}{r['ms_min']:>10.3f}{r['us_per_kernel']:>11.2f}"
        )
    out = {"device": device, "physics_launches": counts, "chain": rows}
    if args.json:
        meta = metadata(argv, quick=False)
        meta["command"] = "python -m benchmarks.warp_launches " + " ".join(argv)
        meta["versions"]["warp-lang"] = _version("warp-lang")
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"metadata": meta, **out}, indent=1) + "\n")
        print(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
