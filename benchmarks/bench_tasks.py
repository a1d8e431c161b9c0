"""Benchmark, part ``tasks``: random-action steps/s of the JAX gridworlds against MiniGrid.

For each paper task, ``N ∈ {1, 4096}`` copies (each on its own board drawn by the task's
generator) take ``T`` uniformly random actions (``0..6``, drawn inside the loop) in one jitted
``lax.scan`` of ``task.step`` (vmapped for ``N > 1``). Compile time is measured apart
(``lower().compile()``); run time is the median over repeats of the compiled call, with
``block_until_ready``. The baseline is MiniGrid's own ``env.step`` loop (the unwrapped env,
observation included, as MiniGrid computes it on every step) with uniformly random actions,
measured in the same run on the same machine. Neither side resets: both step on past the end
of the episode, as MiniGrid allows.

Usage::

    python -m benchmarks.bench_tasks [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np

import envs

TASKS = ("MiniGrid-FourRooms-v0", "MiniGrid-LavaGapS7-v0", "MiniGrid-LavaCrossingS9N1-v0")
N_PARALLEL = (1, 4096)


def jax_rollout(task, n: int, n_steps: int):
    """``(states, key) -> states``: ``n_steps`` random-action steps of ``n`` copies (jitted)."""
    step = task.step if n == 1 else jax.vmap(task.step)
    shape = () if n == 1 else (n,)

    def rollout(states, key):
        def body(carry, _):
            s, k = carry
            k, k_act = jax.random.split(k)
            a = jax.random.randint(k_act, shape, 0, task.n_actions)
            return (step(s, a), k), None

        (states, _), _ = jax.lax.scan(body, (states, key), None, length=n_steps)
        return states

    return jax.jit(rollout)


def time_rollout(task, build, n: int, n_steps: int, repeats: int, seed: int = 0) -> dict:
    """Compile time, median run time and steps/s of the rollout ``build(task, n, n_steps)``.

    ``build`` returns a jitted ``rollout(states, key) -> states`` over ``n`` copies (``n = 1``:
    unbatched); states come from ``task.reset``. Compilation is timed apart (``lower`` +
    ``compile``), then one warm-up call, then the median of ``repeats`` timed calls, each
    ended by ``block_until_ready``.
    """
    k_reset, k_run = jax.random.split(jax.random.key(seed))
    if n == 1:
        states = jax.jit(task.reset)(k_reset)
    else:
        states = jax.jit(jax.vmap(task.reset))(jax.random.split(k_reset, n))
    jax.block_until_ready(states)
    fn = build(task, n, n_steps)
    t0 = time.perf_counter()
    compiled = fn.lower(states, k_run).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(states, k_run))  # warm-up
    times = []
    for r in range(repeats):
        key = jax.random.fold_in(k_run, r)
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(states, key))
        times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    return {"compile_s": compile_s, "run_s": run_s, "steps_per_s": n * n_steps / run_s}


def time_jax(task, n: int, n_steps: int, repeats: int, seed: int = 0) -> dict:
    """Compile time, median run time and steps/s of :func:`jax_rollout`."""
    return time_rollout(task, jax_rollout, n, n_steps, repeats, seed)


def time_minigrid(name: str, n_steps: int, repeats: int, seed: int = 0) -> float:
    """Median steps/s of MiniGrid's ``env.step`` loop with uniformly random actions."""
    import gymnasium as gym
    import minigrid  # noqa: F401  (registers the MiniGrid ids)

    env = gym.make(name).unwrapped
    rng = np.random.default_rng(seed)
    rates = []
    for r in range(repeats):
        env.reset(seed=seed + r)
        actions = [int(a) for a in rng.integers(0, 7, size=n_steps)]
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        rates.append(n_steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def run(quick: bool = False) -> list[dict]:
    """All rows of the ``tasks`` part (see the module docstring)."""
    device = str(jax.devices()[0])
    repeats = 3 if quick else 5
    steps = {1: 2_000 if quick else 20_000, 4096: 20 if quick else 200}
    base_steps = 1_000 if quick else 5_000
    rows = []
    for name in TASKS:
        task = envs.make(name)
        baseline = time_minigrid(name, base_steps, repeats)
        for n in N_PARALLEL:
            t = time_jax(task, n, steps[n], repeats)
            rows.append(
                {
                    "part": "tasks",
                    "name": name,
                    "n_parallel": n,
                    "device": device,
                    **t,
                    "baseline_steps_per_s": baseline,
                    "ratio": t["steps_per_s"] / baseline,
                    "note": f"{steps[n]} steps × {n}, median of {repeats}; "
                    "baseline MiniGrid env.step",
                }
            )
    return rows


def main() -> None:
    """Print the table of :func:`run`."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small budgets")
    args = ap.parse_args()
    rows = run(quick=args.quick)
    head = f"{'task':32s} {'N':>5s} {'compile s':>9s} {'run s':>8s} {'steps/s':>12s} "
    head += f"{'MiniGrid/s':>11s} {'ratio':>9s}"
    print(f"device: {rows[0]['device']}")
    print(head)
    for r in rows:
        print(
            f"{r['name']:32s} {r['n_parallel']:5d} {r['compile_s']:9.2f} {r['run_s']:8.3f} "
            f"{r['steps_per_s']:12.3g} {r['baseline_steps_per_s']:11.3g} {r['ratio']:9.1f}"
        )


if __name__ == "__main__":
    main()
