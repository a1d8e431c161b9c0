"""Time the first evaluation intervals of one sweep arm and extrapolate to the whole arm.

Usage::

    python -m benchmarks.time_arm --figure fig5 --task FetchReach-v4 [--arm pe_on[,pe_off]]
                                   [--chunks 2] [--chunk-evals 1] [--seeds N] [--smoke]
                                   [--physics auto|mjx|warp|c] [--breakdown] [--trace DIR]
                                   [--digest] [--set KEY=VALUE ...]

Builds the arm exactly as ``python -m experiments.sweep`` does (same configs, keys, runner), then
runs ``init`` and ``--chunks`` chunks of ``--chunk-evals`` evaluation intervals each and prints:
the compilation time (tracing + XLA, :func:`experiments.runner.compile_seconds`), the wall time
of each chunk after the first (compilation excluded: the first chunk compiles the program) and
the estimate for the whole arm,

    T_arm ≈ T_compile + num_evals · median_{chunks ≥ 2}(T_chunk) / chunk_evals,

which assumes every interval costs the same (for the deep agent the evaluation of a fixed goal
set dominates and is the same every interval; training grows slightly as episodes shorten when
goals are reached). Nothing is written; the results are not those of the sweep.

``--set KEY=VALUE`` sets a config field in every run (a JSON value: ``--set early_stop=false``
times the fixed-length episode loops). ``--physics`` sets the MuJoCo tasks' physics backend
(``task_options``; default the config's, ``"auto"``: the C engine on the CPU). ``--breakdown``
then times the pieces of one interval at the state after the last chunk
(:func:`benchmarks.profile_deep.arm_pieces`, every run vmapped) and splits the interval into
training physics, training rollouts' policy and bookkeeping, gradient steps, replay / HER
sampling, evaluation physics and the rest of the evaluation, goal space, and what is left (the
interval's loop, storage, normaliser): a cycle's piece times the cycles of the interval (the
most of any run: the vmapped loop runs until the last run is done), physics as the loop's
batched steps times the time of one batched step at that shape. ``--trace DIR`` records one
more chunk in ``jax.profiler.trace(DIR)`` and prints its kernels, their time and the idle
time between them (:mod:`benchmarks.trace_summary`). ``--digest`` prints the SHA-256 of the
arm's state and of its metrics after the timed chunks (:func:`experiments.runner.state_digest`):
two processes that run the same command on the same device must print the same digests, as the
sweep's reproducibility promises; a physics backend that does not keep it shows here.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import time
from collections.abc import Sequence

import jax
import numpy as np

import envs  # noqa: F401  (XLA CPU flags before JAX starts)
from benchmarks.bench_deep import PHYSICS
from experiments import results as RS
from experiments import runner as RU
from experiments import sweep as S
from experiments.diagnose import parse_set
from pe_jax.config_deep import DeepConfig


def time_arm(
    figure: str,
    task: str,
    arm: str = "pe_on",
    *,
    chunks: int = 2,
    chunk_evals: int = 1,
    seeds: int | None = None,
    smoke: bool = False,
    physics: str | None = None,
    breakdown: bool = False,
    overrides: dict | None = None,
    trace_dir: str | None = None,
    digest: bool = False,
) -> dict:
    """Run the first ``chunks`` chunks of an arm; timings and the whole-arm estimate (s).

    ``arm``: one arm, or several separated by commas (``"pe_on,pe_off"``), run fused as
    ``--fuse-arms`` runs them (:func:`experiments.arms.run_fused`).
    ``physics``: the task's physics backend (``None``: the config's); ``breakdown``: also the
    split of one interval (:func:`interval_breakdown`) under ``"breakdown"``; ``overrides``:
    config fields set in every run on top of the arm's (e.g. ``{"early_stop": False}``);
    ``trace_dir``: after the timed chunks (and the breakdown), one more chunk runs in
    ``jax.profiler.trace(trace_dir)`` under a ``TraceAnnotation`` named ``"<arm> chunk"``,
    summarised (:func:`benchmarks.trace_summary.summarize_dir`) under ``"trace"``;
    ``digest``: the digests (:func:`experiments.runner.state_digest`) of the state and of the
    last chunk's metrics after the timed chunks, under ``"state_digest"`` and
    ``"metrics_digest"`` (before the breakdown and the trace, which leave the state as it is).

    Raises:
      SystemExit: no such arm; ValueError: an override that is not a field of the config."""
    cfgs = S.load_configs()
    names = [n.strip() for n in arm.split(",") if n.strip()]
    arms = [
        a
        for a in S.expand(cfgs, [figure], smoke=smoke, seeds=seeds)
        if a.task == task and a.arm in names
    ]
    if len(arms) != len(names):
        raise SystemExit(f"no arm(s) {arm!r} of task {task!r} in {figure}")
    spec = arms[0] if len(arms) == 1 else S.fused_spec(arms)  # several: one fused program
    extra = dict(overrides or {})
    if physics is not None:
        extra["task_options"] = (("physics", physics),)
    configs = [S.default_make_config(spec.task, **{**ov, **extra}) for ov in spec.overrides]
    deep = isinstance(configs[0], DeepConfig)  # gradient steps to count
    if breakdown and not deep:
        raise SystemExit(f"--breakdown splits a deep arm's interval; {spec.name} is tabular")
    num_evals = int(configs[0].num_evals)
    t0 = time.perf_counter()
    c0 = RU.compile_stages()
    plan = RU.plan_arm(configs, S.make_keys(spec))
    state = jax.block_until_ready(RU.init_arm(plan))
    walls, cpus, steps, grads = [], [], [], []
    for _ in range(chunks):
        t, c = time.perf_counter(), time.process_time()
        state, metrics = RU.run_chunk(plan, state, chunk_evals)
        metrics = jax.block_until_ready(metrics)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        steps.append(int(jax.numpy.max(metrics["env_steps"][:, -1])))
        if deep:
            grads.append(np.asarray(metrics["grad_steps"])[: plan.n_runs, -1])
    stages = {k: v - c0[k] for k, v in RU.compile_stages().items()}
    compile_s = sum(stages.values())
    digests = (
        {"state_digest": RU.state_digest(state), "metrics_digest": RU.state_digest(metrics)}
        if digest
        else {}
    )
    steady = walls[1:] or walls
    per_eval = statistics.median(steady) / chunk_evals
    per_eval_cpu = statistics.median(cpus[1:] or cpus) / chunk_evals
    return (
        {
            "arm": spec.name,
            "runs": spec.n_runs,
            "num_evals": num_evals,
            "total_steps": int(configs[0].total_steps),
            "eval_every": int(configs[0].eval_every),
            "compile_s": compile_s,
            "compile_stages_s": stages,
            "chunk_wall_s": walls,
            "env_steps_after_chunk": steps,
            "per_eval_s": per_eval,
            "chunk_cpu_s": cpus,
            "per_eval_cpu_s": per_eval_cpu,
            "estimate_arm_cpu_s": num_evals * per_eval_cpu,
            "estimate_arm_s": compile_s + num_evals * per_eval,
            "measured_s": time.perf_counter() - t0,
            "physics": getattr(_task_of(configs[0]), "physics", None),
            "load": [round(x, 2) for x in os.getloadavg()],
            "device": RS.describe_device(RS.device_info()),
        }
        | digests
        | (
            {
                "breakdown": interval_breakdown(
                    configs[0],
                    state,
                    plan.n_runs,
                    (grads[-1] - (grads[-2] if len(grads) > 1 else 0)) / chunk_evals,
                    per_eval,
                    per_eval_cpu,
                )
            }
            if breakdown
            else {}
        )
        | (
            {"trace": _traced_chunk(plan, state, chunk_evals, trace_dir, spec.name)}
            if trace_dir
            else {}
        )
    )


def _traced_chunk(plan, state, chunk_evals: int, trace_dir: str, name: str) -> list[dict]:
    """One more chunk from ``state`` in ``jax.profiler.trace(trace_dir)``; its summary."""
    from benchmarks import trace_summary

    label = f"{name} chunk"
    with jax.profiler.trace(trace_dir), jax.profiler.TraceAnnotation(label):
        jax.block_until_ready(RU.run_chunk(plan, state, chunk_evals)[1])
    return trace_summary.summarize_dir(trace_dir, label=re.escape(label))


def _task_of(config):
    """The task object the config's trainer steps (``None`` for trainers without one)."""
    from pe_jax import imgep_deep

    if not hasattr(config, "task_options"):
        return None
    return imgep_deep._task(config.task, config.task_options)


def interval_breakdown(
    config, state, n_runs: int, grad_steps, interval_s: float, interval_cpu_s: float
) -> dict:
    """Split of one interval's ``interval_s`` into its parts, from the pieces of
    :func:`benchmarks.profile_deep.arm_pieces` at ``state`` (first ``n_runs`` runs);
    ``grad_steps``: each run's gradient steps in the interval.

    Seconds per interval: ``train_physics`` (the rollout loop's batched steps of every cycle),
    ``train_rollout_other`` (the rest of the cycle's rollouts: policy, noise, phases, post-
    exploration targets), ``updates`` (gradient steps without sampling), ``sampling`` (replay /
    HER sampling and batch normalisation), ``eval_physics`` (``go_limit`` batched steps: an
    upper bound where the evaluation stops at the first hit), ``eval_other``, ``goal_space``
    and ``rest`` (``interval_s`` less the others: the loops, storage, normaliser statistics).
    The same split of process CPU time (``interval_cpu_s``) is under ``"parts_cpu_s"``.
    """
    from benchmarks import profile_deep

    state = jax.tree.map(lambda x: x[:n_runs], state)
    p = profile_deep.arm_pieces(config, state)
    cycles = float(np.max(grad_steps)) / config.n_batches  # one learning block per cycle

    def split(total: float, cpu: bool) -> dict:
        k = "_cpu_s" if cpu else "_s"
        rollout, learn, sample = p["rollout" + k], p["learn" + k], p["sample" + k]
        evaluate = p["evaluate" + k]
        train_physics = cycles * p["rollout_trip"] * p["train_step" + k]
        eval_physics = min(config.go_limit * p["eval_step" + k], evaluate)
        parts = {
            "train_physics": train_physics,
            "train_rollout_other": max(cycles * rollout - train_physics, 0.0),
            "updates": cycles * max(learn - sample, 0.0),
            "sampling": cycles * sample,
            "eval_physics": eval_physics,
            "eval_other": evaluate - eval_physics,
            "goal_space": cycles * p["goal_space" + k],
        }
        parts["rest"] = total - sum(parts.values())
        return parts

    return {
        "interval_s": interval_s,
        "interval_cpu_s": interval_cpu_s,
        "cycles": cycles,
        "grad_steps_per_run": float(np.mean(grad_steps)),
        "parts_s": split(interval_s, False),
        "parts_cpu_s": split(interval_cpu_s, True),
        "pieces": p,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m benchmarks.time_arm``: print the timings of :func:`time_arm`."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.time_arm", description=__doc__)
    p.add_argument("--figure", default="fig5")
    p.add_argument("--task", default="FetchReach-v4")
    p.add_argument("--arm", default="pe_on", help="an arm, or arms fused: pe_on,pe_off")
    p.add_argument("--chunks", type=int, default=2)
    p.add_argument("--chunk-evals", type=int, default=1)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--physics", choices=PHYSICS, default=None)
    p.add_argument("--breakdown", action="store_true", help="split one interval into its parts")
    p.add_argument(
        "--trace",
        default=None,
        metavar="DIR",
        help="trace one more chunk with jax.profiler into DIR and print where its time went",
    )
    p.add_argument(
        "--digest",
        action="store_true",
        help="print the SHA-256 of the arm's state and metrics after the timed chunks",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config field for every run (JSON value), e.g. --set early_stop=false",
    )
    a = p.parse_args(argv)
    try:
        overrides = parse_set(a.set)
        S.default_make_config(a.task, **overrides)  # unknown fields, bad values: before running
    except (ValueError, TypeError) as e:
        p.error(f"--set: {e}")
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
        physics=a.physics,
        breakdown=a.breakdown,
        overrides=overrides,
        trace_dir=a.trace,
        digest=a.digest,
    )
    print(
        f"{r['arm']}: {r['runs']} runs × {r['total_steps']} steps, {r['num_evals']} evals "
        f"(every {r['eval_every']}); compile {r['compile_s']:.1f} s ("
        + ", ".join(f"{k} {v:.1f} s" for k, v in r["compile_stages_s"].items())
        + "); chunks "
        + ", ".join(f"{w:.1f} s" for w in r["chunk_wall_s"])
        + f" (env steps {r['env_steps_after_chunk']}); per eval interval {r['per_eval_s']:.1f} s;"
        f" whole arm ≈ {r['estimate_arm_s'] / 60:.1f} min (measured {r['measured_s']:.0f} s);"
        f" CPU per interval {r['per_eval_cpu_s']:.1f} s (whole arm"
        f" {r['estimate_arm_cpu_s'] / 60:.1f} CPU min);"
        + (f" physics {r['physics']};" if r["physics"] else "")
        + f" load {r['load']}; {r['device']}",
        flush=True,
    )
    if a.digest:
        print(f"state sha256 {r['state_digest']}, metrics sha256 {r['metrics_digest']}", flush=True)
    if a.breakdown:
        b = r["breakdown"]
        for kind in ("", "_cpu"):
            print(
                f"interval{kind} {b[f'interval{kind}_s']:.2f} s, {b['cycles']:.0f} cycles: "
                + ", ".join(f"{k} {v:.2f} s" for k, v in b[f"parts{kind}_s"].items()),
                flush=True,
            )
        print(json.dumps(r, default=float), flush=True)
    if a.trace:
        from benchmarks import trace_summary

        print(trace_summary.table(r["trace"]), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
