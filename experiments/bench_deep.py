"""Deep benchmark: DDPG + HER on FetchReach with the reference's update schedule.

Usage::

    python -m experiments.bench_deep [--quick] [--seeds N [N ...]] [--epochs E] [--repeats R]

Plain DDPG + HER (``imgep=False``) on ``FetchReach-v4``: epochs of 1000 env steps, each
10 cycles × (2 episodes of 50 steps, 40 updates of batch 256, one soft target update), then
the reference's per-epoch evaluation (10 test episodes on the task's own goals; the 125-goal
evaluation set is off, as the reference has none). Seeds are vmapped in one compiled call
(``jax.jit(jax.vmap(pe_jax.train))``). Compile time is measured apart from run time
(``lower().compile()``), runs end with ``block_until_ready``, run time is the median of
``repeats``.

Throughput = ``seeds × training env steps / run_s``. Baseline: the reference PyTorch
implementation (TianhongDai/hindsight-experience-replay) takes about 5.8 s per epoch per seed
on one core of this machine, as measured and given in issue 5; it is not rerun here, so
``baseline_steps_per_s = 1000 / 5.8`` for every row (seeds run one after another) and ``ratio =
steps_per_s / baseline_steps_per_s`` is the speed-up over running the seeds sequentially with
the reference. Goals (issue 5): 10 seeds on this CPU in ≤ 290 s (ratio ≥ 2 for 10 epochs), 100
seeds on one GPU in ≤ 58 s.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

TASK = "FetchReach-v4"
EPOCH_STEPS = 1000
REFERENCE_S_PER_EPOCH = 5.8  # measured reference PyTorch time (issue 5), one seed, one core
BASELINE_STEPS_PER_S = EPOCH_STEPS / REFERENCE_S_PER_EPOCH
BASELINE_NOTE = "baseline: reference PyTorch, 5.8 s/epoch/seed on one core (issue 5; not rerun)"


def bench_config(epochs: int):
    """The reference schedule: ``epochs`` × 1000 steps, batch 256, evaluation set off."""
    import pe_jax

    return pe_jax.config(
        TASK,
        imgep=False,
        total_steps=epochs * EPOCH_STEPS,
        eval_every=EPOCH_STEPS,
        batch_size=256,
        eval_goal_set=False,
    )


def _device() -> str:
    import jax

    d = jax.devices()[0]
    if d.platform == "cpu":
        from experiments.bench import _cpu_name

        return f"cpu ({_cpu_name()})"
    return f"{d.platform} ({d.device_kind})"


def time_seeds(n_seeds: int, epochs: int, repeats: int) -> dict:
    """One benchmark row: compile and median run time of ``n_seeds`` vmapped seeds."""
    import jax
    import numpy as np

    import pe_jax

    cfg = bench_config(epochs)
    keys = jax.random.split(jax.random.key(0), n_seeds)
    f = jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))
    t0 = time.perf_counter()
    compiled = f.lower(cfg, keys).compile()
    compile_s = time.perf_counter() - t0
    times, metrics = [], None
    for r in range(repeats):
        k = jax.random.split(jax.random.key(r), n_seeds)
        t0 = time.perf_counter()
        _, metrics = compiled(cfg, k)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    steps = n_seeds * cfg.total_steps
    sps = steps / run_s
    final = np.asarray(metrics["task_success"])[:, -1]
    ref_s = REFERENCE_S_PER_EPOCH * epochs * n_seeds
    return {
        "part": "deep",
        "name": f"FetchReach DDPG+HER {epochs}x1000 steps, batch 256",
        "n_parallel": n_seeds,
        "device": _device(),
        "compile_s": round(compile_s, 2),
        "run_s": round(run_s, 2),
        "steps_per_s": round(sps, 1),
        "baseline_steps_per_s": round(BASELINE_STEPS_PER_S, 1),
        "ratio": round(sps / BASELINE_STEPS_PER_S, 3),
        "note": (
            f"{BASELINE_NOTE}; reference time for these seeds {ref_s:.0f} s;"
            f" final task success mean {final.mean():.2f}; repeats {repeats}"
        ),
    }


def run(
    quick: bool = False,
    seeds: Sequence[int] | None = None,
    epochs: int | None = None,
    repeats: int | None = None,
) -> list[dict]:
    """Benchmark rows for ``seeds`` (default 1 and 10; quick: 1 and 2 seeds, 2 epochs)."""
    seeds = list(seeds) if seeds else ([1, 2] if quick else [1, 10])
    epochs = epochs or (2 if quick else 10)
    repeats = repeats or 1
    return [time_seeds(n, epochs, repeats) for n in seeds]


def _table(rows: list[dict]) -> str:
    cols = ("n_parallel", "device", "compile_s", "run_s", "steps_per_s", "baseline_steps_per_s")
    lines = ["| " + " | ".join(cols + ("ratio",)) + " |", "|" + "---|" * (len(cols) + 1)]
    for r in rows:
        lines.append("| " + " | ".join(str(r[c]) for c in cols + ("ratio",)) + " |")
    return "\n".join(lines + [BASELINE_NOTE])


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: run the benchmark and print a table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seeds", type=int, nargs="+", default=None)
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--repeats", type=int, default=None)
    a = p.parse_args(argv)
    rows = run(a.quick, a.seeds, a.epochs, a.repeats)
    print(_table(rows))
    for r in rows:
        print(r["note"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
