"""Benchmark of the tabular IMGEP: training throughput against the Python/MiniGrid baseline.

Training throughput (env steps per second, learning and relabelling included, evaluation
excluded: the configs have ``evaluate=False``) of ``jit(vmap(train))`` on FourRooms (the
paper's board, ε = 0.1, post-exploration on) for 1 and 30 seeds, against the plain Python
baseline (:mod:`benchmarks.baseline_tabular`, one seed, real ``minigrid`` env) measured in the
same run on the same machine. Compile time is reported apart; run times are medians of
repeats, with ``block_until_ready``.

Usage::

    python -m benchmarks.bench_tabular            # 1 and 30 seeds
    python -m benchmarks.bench_tabular --quick
    python -m benchmarks.bench_tabular --seeds 1000 4096   # e.g. on a GPU
    python -m benchmarks.bench_tabular --threads 1         # pin to one CPU core first
    python -m benchmarks.bench_tabular --while-kernels     # see WHILE_KERNELS_FLAG

The XLA flags of the process are in each row's ``note``. On the CPU, XLA runs every while-loop
iteration as a sequence of thunks unless the loop is hoisted into one kernel, which it does
only for loops with less than 1 kB of state; the IMGEP's loops carry the Q-table, so
:data:`WHILE_KERNELS_FLAG` (raising that limit) compiles them into single kernels: slower to
compile, faster to run. It must be set before JAX starts, so ``--while-kernels`` works only
when this module is the program (``python -m benchmarks.bench_tabular``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

TASK = "MiniGrid-FourRooms-v0"

#: XLA flag that compiles the IMGEP's while loops (Q-table in the carry) into single kernels.
WHILE_KERNELS_FLAG = (
    "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000000"
)


def _device() -> str:
    import jax

    d = jax.devices()[0]
    kind = getattr(d, "device_kind", d.platform)
    if d.platform == "cpu":
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        return f"cpu ({kind}, {n} cores visible, {jax.local_device_count()} devices)"
    return f"{d.platform} ({kind})"


def measure_jax(
    n_seeds: int, steps_per_seed: int, repeats: int, batch: str = "vmap"
) -> dict[str, float]:
    """Compile and run ``jit(vmap(run_evals))`` over ``n_seeds`` (``batch="map"``:
    ``jit(lax.map(run_evals))``, the seeds one after another); median wall time of repeats.

    The state is initialised outside the timed call (its random goal-space episode is part of
    the budget but not of the timing); the timed call trains every seed for
    ``steps_per_seed`` env steps (``evaluate=False``).
    """
    import jax
    import numpy as np

    import pe_jax
    from pe_jax import imgep

    every = max(steps_per_seed // 2, 1)
    cfg = pe_jax.config(TASK, total_steps=2 * every, eval_every=every, evaluate=False)
    init = jax.jit(jax.vmap(lambda k: imgep.init(cfg, k)))
    one = lambda s: imgep.run_evals(cfg, s, cfg.num_evals)  # noqa: E731
    many = jax.vmap(one) if batch == "vmap" else lambda s: jax.lax.map(one, s)
    n_dev = jax.local_device_count()
    sharded = n_dev > 1 and n_seeds % n_dev == 0  # seeds split over the devices (CPU cores)
    if sharded:
        split = (
            lambda st: jax.tree.map(  # noqa: E731
                lambda x: x.reshape((n_dev, n_seeds // n_dev) + x.shape[1:]), st
            )
        )
        run = jax.pmap(many)
    else:
        split = lambda st: st  # noqa: E731
        run = jax.jit(many)

    def fresh(seed):
        st = init(jax.random.split(jax.random.key(seed), n_seeds))
        return jax.block_until_ready(split(st))

    st = fresh(0)
    t0 = time.perf_counter()
    if sharded:  # pmap: compiled on the first call
        jax.block_until_ready(run(st))
        compiled = run
    else:
        compiled = run.lower(st).compile()
    compile_s = time.perf_counter() - t0
    times, steps = [], []
    for r in range(repeats):
        st = fresh(r + 1)
        start_steps = np.asarray(st.env_steps).sum()
        t0 = time.perf_counter()
        out, _ = jax.block_until_ready(compiled(st))
        times.append(time.perf_counter() - t0)
        steps.append(float(np.asarray(out.env_steps).sum() - start_steps))
    run_s = statistics.median(times)
    return {
        "compile_s": compile_s,
        "run_s": run_s,
        "steps_per_s": statistics.median(s / t for s, t in zip(steps, times)),
    }


def measure_baseline(steps: int) -> float:
    """Training env steps per second of the Python baseline (one seed, no evaluation)."""
    from benchmarks import baseline_tabular

    res = baseline_tabular.run(
        dict(task=TASK, total_steps=steps, eval_every=steps, evaluate=False), seed=0
    )
    return res["train_steps"] / res["train_s"]


def run(
    quick: bool = False, seeds: list[int] | None = None, batch: str = "vmap"
) -> list[dict[str, Any]]:
    """Rows ``{"part": "tabular", "name", "n_parallel", "device", "compile_s", "run_s",
    "steps_per_s", "baseline_steps_per_s", "ratio", "note"}`` for each seed count (default 1
    and 30), seeds vmapped (``batch="map"``: ``lax.map``, one after another).
    """
    seeds = seeds or [1, 30]
    jax_steps = 4_000 if quick else 20_000
    base_steps = 2_000 if quick else 10_000
    repeats = 1 if quick else 3
    base = measure_baseline(base_steps)
    rows = []
    for n in seeds:
        m = measure_jax(n, jax_steps, repeats, batch)
        flags = os.environ.get("XLA_FLAGS", "")  # as JAX read them (pe_jax appends its own)
        rows.append(
            {
                "part": "tabular",
                "name": f"FourRooms IMGEP+PE train, {n} seed(s) "
                + ("vmapped" if batch == "vmap" else "lax.map"),
                "n_parallel": n,
                "device": _device(),
                "compile_s": round(m["compile_s"], 2),
                "run_s": round(m["run_s"], 3),
                "steps_per_s": round(m["steps_per_s"]),
                "baseline_steps_per_s": round(base),
                "ratio": round(m["steps_per_s"] / base, 1),
                "note": f"XLA_FLAGS={flags!r}" if flags else "XLA_FLAGS unset",
            }
        )
    return rows


def main() -> None:
    """Command line: print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--threads", type=int, default=None, help="pin to this many CPU cores")
    ap.add_argument(
        "--while-kernels", action="store_true", help="set WHILE_KERNELS_FLAG (see the docstring)"
    )
    ap.add_argument(
        "--map", action="store_true", help="seeds one after another (lax.map), not vmapped"
    )
    ap.add_argument(
        "--cpu-devices", type=int, default=None, help="split the seeds over this many CPU devices"
    )
    args = ap.parse_args()
    if args.cpu_devices:
        flag = f"--xla_force_host_platform_device_count={args.cpu_devices}"
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
    if args.while_kernels:
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {WHILE_KERNELS_FLAG}".strip()
    if args.threads and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))[: args.threads]
        os.sched_setaffinity(0, set(cores))
    rows = run(quick=args.quick, seeds=args.seeds, batch="map" if args.map else "vmap")
    from benchmarks.bench import FIELDS

    cols = FIELDS[1:] + ("note",)  # every row field but "part"
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) for c in cols))


if __name__ == "__main__":
    main()
