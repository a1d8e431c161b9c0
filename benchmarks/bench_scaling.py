"""Scaling benchmark: env steps/s of tabular training against the number of seeds and devices.

Usage::

    python -m benchmarks.bench_scaling [--quick] [--max-seeds N] [--seeds 1,64,4096]
        [--steps S] [--repeats R] [--time-limit SECONDS] [--json PATH]

Runs the tabular trainer (FourRooms, the paper's board, evaluations off so only training steps
are timed; ``--steps`` is rounded down to a multiple of its 5 evaluation intervals) for ``1, 2,
4, …`` seeds through :mod:`experiments.runner` (run axis sharded over a ``("runs",)`` mesh),
compile time apart from run time, ``block_until_ready``, the median of repeats. Throughput =
``seeds × total_steps / run_s`` (an interval ends at the first episode end after its budget, so
each run takes up to one episode more than ``total_steps``; the count uses ``total_steps``).

On the CPU the device count is forced (``--xla_force_host_platform_device_count``, 1 and 2) in a
subprocess per count; on accelerators all local devices are used, and with several devices also
one. The seed count doubles until ``max_seeds``, an out-of-memory error, or a run slower than
the time limit. The baseline of every row is the one-seed, one-device throughput of the same
benchmark run; the fewest seeds whose throughput is within 10 % of the peak is marked in
``note`` (where throughput stops growing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASK = "MiniGrid-FourRooms-v0"
GAIN = 1.10  # within 10 % of the peak throughput: saturated
N_INTERVALS = 5  # evaluation intervals per run (``eval_every = total_steps / N_INTERVALS``)


def settings(quick: bool, platform: str) -> dict:
    """Budget per run, largest seed count, repeats and time limit for ``platform``."""
    if platform == "cpu":
        return dict(
            steps=5_000 if quick else 20_000,
            max_seeds=16 if quick else 256,
            repeats=2 if quick else 3,
            time_limit=20.0 if quick else 60.0,
        )
    return dict(
        steps=5_000 if quick else 20_000,
        max_seeds=4096 if quick else 65536,
        repeats=2 if quick else 3,
        time_limit=30.0 if quick else 120.0,
    )


def run_budget(steps: int) -> int:
    """``steps`` rounded down to a multiple of :data:`N_INTERVALS` (``total_steps`` must be a
    multiple of ``eval_every``); the budget each run of the benchmark takes.

    Raises:
      ValueError: ``steps`` below :data:`N_INTERVALS` (no whole interval), naming ``--steps``.
    """
    if steps < N_INTERVALS:
        raise ValueError(
            f"--steps must be at least {N_INTERVALS} ({N_INTERVALS} evaluation intervals of "
            f"steps // {N_INTERVALS} env steps each), got {steps}"
        )
    return steps - steps % N_INTERVALS


def tabular_configs(n: int, steps: int) -> list:
    """``n`` FourRooms configs of ``run_budget(steps)`` env steps in :data:`N_INTERVALS`
    intervals, evaluation off, ε cycling 0/0.1/0.3."""
    import pe_jax

    total = run_budget(steps)
    eps = (0.0, 0.1, 0.3)
    return [
        pe_jax.config(
            TASK,
            total_steps=total,
            eval_every=total // N_INTERVALS,
            evaluate=False,
            eps=eps[i % 3],
        )
        for i in range(n)
    ]


def _is_oom(e: BaseException) -> bool:
    text = str(e)
    return "RESOURCE_EXHAUSTED" in text or "Out of memory" in text or "out of memory" in text


def time_arm(plan, repeats: int) -> tuple[float, float, int, float]:
    """``(compile_s, median run_s, state bytes, cores busy)`` of one arm: ``init``, then all
    evaluation intervals; the bytes are those of the carried training state of all ``n_pad``
    runs; cores busy = process CPU time / wall time over the timed runs (on a CPU backend, how
    many cores the program kept busy).

    Compile time = lowering and compiling ``init`` and ``run_evals``; run time = executing the
    compiled ``run_evals`` from a fresh ``init`` state, ``block_until_ready``, median of
    ``repeats``.
    """
    import jax

    from experiments import runner

    t0 = time.perf_counter()
    cfg = plan.config_leaves
    init_c = runner.jitted_init(plan.trainer, plan.mesh, plan.treedef, plan.key_impl)
    init_c = init_c.lower(cfg, plan.key_data).compile()
    state = jax.block_until_ready(init_c(cfg, plan.key_data))
    run_c = runner.jitted_run_evals(plan.trainer, plan.mesh, plan.treedef, plan.num_evals)
    run_c = run_c.lower(cfg, state).compile()
    compile_s = time.perf_counter() - t0
    state_bytes = sum(_nbytes(x) for x in jax.tree.leaves(state))
    times, cpu = [], 0.0
    for r in range(repeats):
        if r:
            state = jax.block_until_ready(init_c(cfg, plan.key_data))
        c0, t0 = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(run_c(cfg, state))
        times.append(time.perf_counter() - t0)
        cpu += time.process_time() - c0
        del out
    return compile_s, statistics.median(times), state_bytes, cpu / sum(times)


def _peak_gb(device) -> float | None:
    """Peak bytes in use on ``device`` so far, in GiB (None where JAX does not report it)."""
    try:
        stats = device.memory_stats()
    except Exception:
        return None
    if not stats or "peak_bytes_in_use" not in stats:
        return None
    return stats["peak_bytes_in_use"] / 2**30


def _nbytes(x) -> int:
    """Bytes of array ``x`` (typed key arrays: their raw key data)."""
    import jax

    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return math.prod(x.shape) * x.dtype.itemsize


def measure(
    make_configs: Callable[[int], list],
    steps_per_run: int,
    seeds: Sequence[int],
    *,
    mesh=None,
    trainer=None,
    repeats: int = 3,
    time_limit: float = 60.0,
    name: str = "tabular FourRooms",
) -> list[dict]:
    """Rows for each seed count in ``seeds`` (stopping at OOM or a run over ``time_limit``)."""
    import jax

    from experiments import runner

    mesh = runner.default_mesh() if mesh is None else mesh
    n_dev = mesh.devices.size
    first = mesh.devices.flat[0]
    if first.platform == "cpu":
        device = f"{n_dev}× CPU device ({os.cpu_count()} cores)"
    else:
        device = f"{n_dev}× {first.device_kind}"
    rows = []
    for n in seeds:
        configs = make_configs(n)
        keys = jax.random.split(jax.random.key(n), n)
        row = dict(part="scaling", name=name, n_parallel=n, device=device, n_devices=n_dev)
        try:
            plan = runner.plan_arm(configs, keys, mesh=mesh, trainer=trainer)
            compile_s, run_s, state_bytes, cores = time_arm(plan, repeats)
        except Exception as e:
            if not _is_oom(e):
                raise
            rows.append(row | dict(note=f"out of memory at {n} seeds"))
            print(f"[scaling] {device}: out of memory at {n} seeds", flush=True)
            break
        sps = n * steps_per_run / run_s
        rows.append(
            row
            | dict(
                compile_s=compile_s,
                run_s=run_s,
                steps_per_s=sps,
                state_mb_per_seed=state_bytes / plan.n_pad / 2**20,
                peak_device_gb=_peak_gb(first),
                cores_busy=cores,
            )
        )
        print(
            f"[scaling] {device} seeds={n:6d} compile={compile_s:6.2f}s run={run_s:7.3f}s "
            f"steps/s={sps:,.0f} cores busy={cores:.2f}",
            flush=True,
        )
        if run_s > time_limit:
            break
    return rows


def mark_saturation(rows: list[dict]) -> None:
    """Note where throughput stops growing: the fewest seeds within ``GAIN`` of the peak.

    ``n* = min{n : steps_per_s(n) ≥ max steps_per_s / GAIN}``; more seeds than ``n*`` add less
    than ``GAIN - 1`` (10 %) throughput. Robust to one noisy dip, unlike comparing neighbours.
    If ``n*`` is the largest count run, throughput is still growing there.
    """
    done = [r for r in rows if r.get("steps_per_s")]
    if not done:
        return
    peak = max(done, key=lambda r: r["steps_per_s"])
    first = next(r for r in done if r["steps_per_s"] >= peak["steps_per_s"] / GAIN)
    if first is done[-1]:
        first["note"] = (first.get("note") or "") + "still growing at the largest count run"
        return
    first["note"] = (
        f"throughput stops growing here: within {100 * (GAIN - 1):.0f} % of the peak "
        f"({peak['steps_per_s']:,.0f} steps/s at {peak['n_parallel']} seeds)"
    )
    if first.get("state_mb_per_seed"):
        first["note"] += f"; state {first['state_mb_per_seed']:.1f} MB/seed"


def add_baseline(rows: list[dict]) -> None:
    """Baseline of every row: the one-seed, one-device throughput of this run."""
    base = [r for r in rows if r.get("n_devices") == 1 and r["n_parallel"] == 1]
    base_sps = base[0].get("steps_per_s") if base else None
    for r in rows:
        r["baseline_steps_per_s"] = base_sps
        if base_sps and r.get("steps_per_s"):
            r["ratio"] = r["steps_per_s"] / base_sps


def _seed_counts(cfg: dict, n_devices: int) -> list[int]:
    """``cfg["seeds"]`` (a comma-separated list) if given, else doublings from the device
    count up to ``cfg["max_seeds"]``."""
    if cfg.get("seeds"):
        return [int(n) for n in str(cfg["seeds"]).split(",") if n.strip()]
    return _doublings(cfg["max_seeds"], start=n_devices)


def _doublings(max_seeds: int, start: int = 1) -> list[int]:
    """``start, 2·start, 4·start, …`` up to ``max_seeds``."""
    out, n = [], start
    while n <= max_seeds:
        out.append(n)
        n *= 2
    return out


def local_rows(quick: bool, n_devices: int | None = None, **overrides) -> list[dict]:
    """Measure on the devices of this process (``n_devices`` first ones; default all)."""
    import jax
    import numpy as np
    from jax.sharding import Mesh

    from experiments import distributed

    cfg = settings(quick, jax.default_backend()) | {
        k: v for k, v in overrides.items() if v is not None
    }
    devices = distributed.global_devices()[: n_devices or None]
    mesh = Mesh(np.array(devices), ("runs",))
    steps = run_budget(cfg["steps"])
    rows = measure(
        lambda n: tabular_configs(n, steps),
        steps,
        _seed_counts(cfg, len(devices)),
        mesh=mesh,
        repeats=cfg["repeats"],
        time_limit=cfg["time_limit"],
    )
    mark_saturation(rows)
    return rows


def _forced_cpu_rows(n_devices: int, quick: bool, **overrides) -> list[dict]:
    """Run :func:`local_rows` in a subprocess with ``n_devices`` forced CPU devices."""
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n_devices}".strip()
    env["JAX_PLATFORMS"] = "cpu"
    cmd = [sys.executable, "-m", "benchmarks.bench_scaling", "--worker", str(n_devices)]
    if quick:
        cmd.append("--quick")
    for k, v in overrides.items():
        if v is not None:
            cmd += [f"--{k.replace('_', '-')}", str(v)]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    sys.stderr.write(proc.stderr[-4000:] if proc.returncode else "")
    print(
        "\n".join(line for line in proc.stdout.splitlines() if not line.startswith("ROWS ")),
        flush=True,
    )
    if proc.returncode:
        raise RuntimeError(f"scaling worker with {n_devices} CPU devices failed")
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("ROWS ")][-1]
    return json.loads(line[5:])


def run(quick: bool = False, **overrides) -> list[dict]:
    """Scaling rows: CPU with 1 and 2 forced devices, or every local accelerator (and one)."""
    import jax

    if jax.default_backend() == "cpu":
        rows = []
        for d in (1, 2):
            rows += _forced_cpu_rows(d, quick, **overrides)
    else:
        n_local = len(jax.local_devices())
        rows = local_rows(quick, 1, **overrides)
        if n_local > 1:
            rows += local_rows(quick, n_local, **overrides)
    add_baseline(rows)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_scaling", description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--max-seeds", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None, help="env steps per run")
    ap.add_argument("--seeds", default=None, help="explicit seed counts, e.g. 1,64,1024,8192")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats per point")
    ap.add_argument("--time-limit", type=float, default=None, help="stop after a slower run")
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.steps is not None:
        try:
            rounded = run_budget(args.steps)
        except ValueError as e:
            ap.error(str(e))
        if rounded != args.steps and args.worker is None:
            print(
                f"--steps {args.steps} rounded down to {rounded}, a multiple of the "
                f"{N_INTERVALS} evaluation intervals",
                file=sys.stderr,
                flush=True,
            )
        args.steps = rounded
    overrides = dict(
        max_seeds=args.max_seeds,
        steps=args.steps,
        seeds=args.seeds,
        repeats=args.repeats,
        time_limit=args.time_limit,
    )
    if args.worker is not None:
        rows = local_rows(args.quick, args.worker, **overrides)
        print("ROWS " + json.dumps(rows), flush=True)
        return 0
    rows = run(args.quick, **overrides)
    from benchmarks import bench

    print(bench.markdown_table([bench.normalise(r, "scaling") for r in rows]))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
