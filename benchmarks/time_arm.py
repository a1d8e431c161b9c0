"""Time the first evaluation intervals of one sweep arm and extrapolate to the whole arm.

Usage::

    python -m benchmarks.time_arm --figure fig5 --task FetchReach-v4 [--arm pe_on]
                                   [--chunks 2] [--chunk-evals 1] [--seeds N] [--smoke]

Builds the arm exactly as ``python -m experiments.sweep`` does (same configs, keys, runner), then
runs ``init`` and ``--chunks`` chunks of ``--chunk-evals`` evaluation intervals each and prints:
the compilation time (tracing + XLA, :func:`experiments.runner.compile_seconds`), the wall time
of each chunk after the first (compilation excluded: the first chunk compiles the program) and
the estimate for the whole arm,

    T_arm ≈ T_compile + num_evals · median_{chunks ≥ 2}(T_chunk) / chunk_evals,

which assumes every interval costs the same (for the deep agent the evaluation of a fixed goal
set dominates and is the same every interval; training grows slightly as episodes shorten when
goals are reached). Nothing is written; the results are not those of the sweep.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import jax

import envs  # noqa: F401  (XLA CPU flags before JAX starts)
from experiments import runner as RU
from experiments import sweep as S


def time_arm(
    figure: str,
    task: str,
    arm: str = "pe_on",
    *,
    chunks: int = 2,
    chunk_evals: int = 1,
    seeds: int | None = None,
    smoke: bool = False,
) -> dict:
    """Run the first ``chunks`` chunks of an arm; timings and the whole-arm estimate (s)."""
    cfgs = S.load_configs()
    arms = [
        a
        for a in S.expand(cfgs, [figure], smoke=smoke, seeds=seeds)
        if a.task == task and a.arm == arm
    ]
    if not arms:
        raise SystemExit(f"no arm {arm!r} of task {task!r} in {figure}")
    spec = arms[0]
    configs = [S.default_make_config(spec.task, **ov) for ov in spec.overrides]
    num_evals = int(configs[0].num_evals)
    t0 = time.perf_counter()
    c0 = RU.compile_seconds()
    plan = RU.plan_arm(configs, S.make_keys(spec))
    state = jax.block_until_ready(RU.init_arm(plan))
    walls, steps = [], []
    for _ in range(chunks):
        t = time.perf_counter()
        state, metrics = RU.run_chunk(plan, state, chunk_evals)
        metrics = jax.block_until_ready(metrics)
        walls.append(time.perf_counter() - t)
        steps.append(int(jax.numpy.max(metrics["env_steps"][:, -1])))
    compile_s = RU.compile_seconds() - c0
    steady = walls[1:] or walls
    per_eval = statistics.median(steady) / chunk_evals
    return {
        "arm": spec.name,
        "runs": spec.n_runs,
        "num_evals": num_evals,
        "total_steps": int(configs[0].total_steps),
        "eval_every": int(configs[0].eval_every),
        "compile_s": compile_s,
        "chunk_wall_s": walls,
        "env_steps_after_chunk": steps,
        "per_eval_s": per_eval,
        "estimate_arm_s": compile_s + num_evals * per_eval,
        "measured_s": time.perf_counter() - t0,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m benchmarks.time_arm``: print the timings of :func:`time_arm`."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.time_arm", description=__doc__)
    p.add_argument("--figure", default="fig5")
    p.add_argument("--task", default="FetchReach-v4")
    p.add_argument("--arm", default="pe_on")
    p.add_argument("--chunks", type=int, default=2)
    p.add_argument("--chunk-evals", type=int, default=1)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--smoke", action="store_true")
    a = p.parse_args(argv)
    for opt, value in (
        ("--chunks", a.chunks),
        ("--chunk-evals", a.chunk_evals),
        ("--seeds", a.seeds),
    ):
        if value is not None and value < 1:
            p.error(f"{opt} must be >= 1")
    known = sorted(S.load_configs())
    if a.figure not in known:
        p.error(f"--figure: unknown figure {a.figure!r}; known: {known}")
    r = time_arm(
        a.figure,
        a.task,
        a.arm,
        chunks=a.chunks,
        chunk_evals=a.chunk_evals,
        seeds=a.seeds,
        smoke=a.smoke,
    )
    print(
        f"{r['arm']}: {r['runs']} runs × {r['total_steps']} steps, {r['num_evals']} evals "
        f"(every {r['eval_every']}); compile {r['compile_s']:.1f} s; chunks "
        + ", ".join(f"{w:.1f} s" for w in r["chunk_wall_s"])
        + f" (env steps {r['env_steps_after_chunk']}); per eval interval {r['per_eval_s']:.1f} s;"
        f" whole arm ≈ {r['estimate_arm_s'] / 60:.1f} min (measured {r['measured_s']:.0f} s)",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
