"""Evaluation intervals of one sweep arm on the C backend: wall and CPU time, and what the host
simulated (MuJoCo C calls, copies handed to the host step, copies stepped, host time).

Usage::

    python -m benchmarks.host_steps --task FetchReach-v4 --arm pe_off [--figure fig5]
                                    [--seeds N] [--intervals K]

Builds the arm as ``python -m experiments.sweep`` does (the config's seeds; ``--seeds`` keeps
the first ``N`` runs), forces ``physics="c"``, runs ``init`` and ``K`` single-interval chunks and
prints one line per interval: wall and process CPU seconds, ``host_calls`` (batched host
steps), ``copies`` (copies handed to them, dead ones included), ``stepped`` (copies
simulated: ``mujoco.mj_step`` calls) and ``host_s`` (time inside the host step functions).
The first interval includes compilation. Counting wraps ``mujoco.mj_step`` and the tasks' host
step functions in Python; it adds about a microsecond per call.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import jax
import mujoco

import envs  # noqa: F401  (XLA CPU flags before JAX starts)
from envs import fetch_reach, point_umaze
from experiments import runner as RU
from experiments import sweep as S


class Counts:
    """Counters filled by the wrapped host functions (reset per interval)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """All counters to zero."""
        self.host_calls = self.copies = self.stepped = 0
        self.host_s = 0.0

    def line(self) -> str:
        """The counters as one line of text."""
        return (
            f"host_calls {self.host_calls} copies {self.copies} stepped {self.stepped} "
            f"host_s {self.host_s:.1f}"
        )


def instrument(counts: Counts) -> None:
    """Wrap ``mujoco.mj_step`` and the C tasks' ``_host_step`` to fill ``counts``."""
    real_step = mujoco.mj_step

    def mj_step(*args, **kwargs):
        counts.stepped += 1
        return real_step(*args, **kwargs)

    mujoco.mj_step = mj_step
    for cls in (fetch_reach.FetchReachC, point_umaze.PointUMazeC):
        real = cls._host_step

        def host_step(self, bits, *rest, _real=real):
            t = time.perf_counter()
            out = _real(self, bits, *rest)
            counts.host_s += time.perf_counter() - t
            counts.host_calls += 1
            counts.copies += len(bits)
            return out

        cls._host_step = host_step


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m benchmarks.host_steps``: print one line per interval (see the module doc)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--figure", default="fig5")
    ap.add_argument("--task", required=True, choices=["FetchReach-v4", "PointUMaze-v1"])
    ap.add_argument("--arm", default="pe_on")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--intervals", type=int, default=2)
    args = ap.parse_args(argv)
    if args.intervals < 1:
        ap.error(f"--intervals must be >= 1, got {args.intervals}")
    arms = [
        a
        for a in S.expand(S.load_configs(), [args.figure], seeds=args.seeds)
        if a.task == args.task and a.arm == args.arm
    ]
    if not arms:
        raise SystemExit(f"no arm {args.arm!r} of task {args.task!r} in {args.figure}")
    spec = arms[0]
    opts = {"task_options": (("physics", "c"),)}
    configs = [S.default_make_config(spec.task, **ov, **opts) for ov in spec.overrides]
    counts = Counts()
    instrument(counts)
    plan = RU.plan_arm(configs, S.make_keys(spec))
    state = jax.block_until_ready(RU.init_arm(plan))
    for i in range(args.intervals):
        counts.reset()
        t, c = time.perf_counter(), time.process_time()
        state, metrics = RU.run_chunk(plan, state, 1)
        metrics = jax.block_until_ready(metrics)
        steps = int(jax.numpy.max(metrics["env_steps"][:, -1]))
        print(
            f"{spec.name} ({plan.n_runs} runs) interval {i + 1}{' (compiles)' if i == 0 else ''}: "
            f"wall {time.perf_counter() - t:.1f} s, CPU {time.process_time() - c:.1f} s, "
            f"env steps {steps}, {counts.line()}",
            flush=True,
        )


if __name__ == "__main__":
    main()
