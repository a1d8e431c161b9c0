"""Where the time of the deep IMGEP loop goes, and how much of it is discarded work.

Usage::

    python -m benchmarks.profile_deep [--tasks FetchReach-v4 PointUMaze-v1] [--seeds 2]
                                       [--total-steps 3000] [--eval-every 1000]
                                       [--reference] [--physics auto|mjx|c] [--json PATH]
    python -m benchmarks.profile_deep --bench [--tasks ...] [--bench-seeds 2 10]
                                       [--eval-every 1000] [--pe 1 0]

For each task (full task defaults of ``pe_jax.config(task)``, only ``total_steps`` and
``eval_every`` changed, and a replay buffer of ``total_steps`` episode slots so that it never
wraps) and PE on / off (``post_explore`` 1 / 0, the same compiled program),
``--seeds`` vmapped seeds run ``total_steps // eval_every`` intervals. Reported:

* episode statistics from the final replay buffer: valid lengths of the goal-directed
  episodes against ``slot_len``, the per-cycle longest episode (what a rollout that stops
  once its episodes are over must still step, per seed) and over all seeds (what the vmapped
  rollout steps), and cycles per interval;
* wall times of separately jitted pieces at the trained state: one cycle's rollout, one
  cycle's ``n_batches`` gradient steps, one evaluation, one whole interval.

``--bench`` instead times one whole interval (:func:`bench_interval`), reference loops
against early-stopping loops. ``--reference`` traces the reference fixed-length rollout / evaluation
(config ``early_stop=False``) instead of the early-stopping one. Timings are wall
times on whatever the machine is doing (say the load from ``uptime``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Sequence
from pathlib import Path


def _timed(f, args: tuple, repeats: int) -> tuple[float, float, object]:
    """``(compile_s, median run_s, output)`` of ``jax.jit(f)(*args)``: the median of
    ``repeats`` calls after a first one, or (``repeats=0``) the first call's time."""
    compile_s, run_s, _, out = _timed_cpu(f, args, repeats)
    return compile_s, run_s, out


def _timed_cpu(f, args: tuple, repeats: int) -> tuple[float, float, float, object]:
    """``(compile_s, run_s, cpu_s, output)``: as :func:`_timed`, with the process CPU time
    (every thread) of the same call (median of the repeats), which a busy shared machine
    inflates far less than the wall time."""
    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(f).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(compiled(*args))
    if repeats == 0:
        return compile_s, time.perf_counter() - t0, time.process_time() - c0, out
    times, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return compile_s, statistics.median(times), statistics.median(cpus), out


def episode_stats(cfg, state) -> dict:
    """Length statistics of the stored episodes of a vmapped final ``state``.

    Episodes are stored in cycle order (the buffer has not wrapped at these budgets); slot 0/1
    hold the goal-space initialisation cycle and are skipped."""
    import numpy as np

    n = cfg.n_rollouts_per_cycle
    size = int(np.asarray(state.buffer.size).min())
    lengths = np.asarray(state.buffer.data.length)[:, :size]  # (seeds, episodes)
    if size <= 2 * n:
        return {}
    lengths = lengths[:, n : size - size % n]  # goal-directed cycles only
    per_cycle = lengths.reshape(lengths.shape[0], -1, n)  # (seeds, cycles, n)
    live_seed = per_cycle.max(-1)  # longest episode of a cycle, per seed
    live_all = live_seed.max(0)  # ... over all seeds (cycle c of every seed)
    # cycles per interval: from cumulative env steps (the first cycle adds go_limit)
    steps = np.cumsum(
        np.concatenate([np.full((lengths.shape[0], 1), cfg.go_limit), per_cycle.sum(-1)], 1), 1
    )
    n_int = cfg.num_evals
    cyc = []
    for s in steps:
        prev = 0
        for i in range(n_int):
            k = int(np.searchsorted(s, (i + 1) * cfg.eval_every, side="left")) + 1
            cyc.append(k - prev)
            prev = k
    q = [0.1, 0.25, 0.5, 0.75, 0.9]
    return {
        "slot_len": cfg.slot_len,
        "episodes": int(lengths.size),
        "len_mean": round(float(lengths.mean()), 2),
        "len_quantiles": dict(zip(map(str, q), np.quantile(lengths, q).round(1).tolist())),
        "len_hist_10": np.histogram(lengths, bins=10, range=(0, cfg.slot_len))[0].tolist(),
        "valid_share_of_slot": round(float(lengths.mean() / cfg.slot_len), 3),
        "live_per_seed_mean": round(float(live_seed.mean()), 2),
        "live_all_seeds_mean": round(float(live_all.mean()), 2),
        "stepped_share_vmapped": round(float(live_all.mean() / cfg.slot_len), 3),
        "cycles_per_interval": cyc,
    }


def _pieces(st, n_roll: int) -> dict:
    """The separately timed pieces of an interval, each ``f(config, states)`` over states with
    a leading run axis (``st``: the trainer's ``_static`` of the config): the goal space's
    sampling and counts, one cycle's goal-directed rollouts, its ``n_batches`` updates (replay
    sampling included), the sampling and batch preparation alone, one evaluation."""
    import jax
    import jax.numpy as jnp

    from pe_jax import imgep_deep, replay
    from pe_jax.agents import ddpg

    def goals_of(c, s):
        space = imgep_deep._space(c, st, s.counts)
        k_goal, _ = jax.random.split(s.key)
        return jax.vmap(lambda k: space.sample(k, c.tau))(jax.random.split(k_goal, n_roll))

    def goal_space(c, ss):
        def one(s):
            sp = imgep_deep._space(c, st, s.counts)
            return goals_of(c, s), sp.coverage(), sp.entropy()

        return jax.vmap(one)(ss)

    def rollout(c, ss):
        def one(s):
            goals = goals_of(c, s) if c.imgep else jnp.zeros((n_roll, st.spec.goal_dim))
            _, k_roll = jax.random.split(s.key)
            off = jnp.zeros((n_roll,), bool)
            return jax.vmap(
                lambda k, g, r, a: imgep_deep._rollout(c, st, s.agent, k, g, r, a, s.counts)
            )(jax.random.split(k_roll, n_roll), goals, off, ~off)

        return jax.vmap(one)(ss)

    def learn(c, ss):
        return jax.vmap(lambda s: imgep_deep._learn(c, st, s.agent, s.buffer, s.key))(ss)

    def sample(c, ss):
        def one(s):
            draw = replay.batch_sampler(s.buffer, c.batch_size, c.future_p, st.task.success)

            def body(acc, k):
                b = ddpg.make_batch(st.spec, s.agent, draw(k))
                return acc + jax.tree.reduce(lambda a, x: a + jnp.sum(x), b, 0.0), None

            acc, _ = jax.lax.scan(body, 0.0, jax.random.split(s.key, c.n_batches))
            return acc

        return jax.vmap(one)(ss)

    def evaluate(c, ss):
        return jax.vmap(lambda s: imgep_deep._evaluate(c, st, s.agent, s.key))(ss)

    return {
        "goal_space": goal_space,
        "rollout": rollout,
        "learn": learn,
        "sample": sample,
        "evaluate": evaluate,
    }


def profile_task(
    task: str,
    n_seeds: int,
    total_steps: int,
    eval_every: int,
    repeats: int,
    *,
    reference: bool = False,
    task_options: tuple = (),
):
    """Rows (dicts) for ``task``: PE on and off, statistics and piece timings.

    ``reference``: the fixed-length reference loops (``early_stop=False``); ``task_options``:
    the config's ``task_options`` (e.g. ``(("physics", "c"),)``)."""
    import jax
    import jax.numpy as jnp

    import pe_jax
    from pe_jax import imgep_deep

    cfg = pe_jax.config(
        task,
        total_steps=total_steps,
        eval_every=eval_every,
        early_stop=not reference,
        task_options=task_options,
    )
    # a buffer that never wraps (every episode has >= 1 step), so that it holds every episode
    cfg = cfg.replace(buffer_size=total_steps * cfg.slot_len, buffer_slack=1.0)
    st = imgep_deep._static(cfg)
    n_roll = cfg.n_rollouts_per_cycle

    def train(c, keys):
        return jax.vmap(lambda k: imgep_deep.run_evals(c, imgep_deep.init(c, k), c.num_evals))(keys)

    pieces = _pieces(st, n_roll)
    rollout, learn, evaluate = pieces["rollout"], pieces["learn"], pieces["evaluate"]

    keys = jax.random.split(jax.random.key(0), n_seeds)
    rows = []
    compiled = {}
    for pe in (1.0, 0.0):
        c = cfg.replace(post_explore=pe)
        t0 = time.perf_counter()
        if "train" not in compiled:
            compiled["train"] = jax.jit(train).lower(c, keys).compile()
            rows.append({"task": task, "piece": "compile train", "s": time.perf_counter() - t0})
        t0 = time.perf_counter()
        state, metrics = jax.block_until_ready(compiled["train"](c, keys))
        train_s = time.perf_counter() - t0
        stats = episode_stats(c, state)
        row = {
            "task": task,
            "post_explore": pe,
            "seeds": n_seeds,
            "total_steps": total_steps,
            "eval_every": eval_every,
            "train_s": round(train_s, 2),
            "env_steps": jnp.asarray(metrics["env_steps"])[:, -1].tolist(),
            **stats,
        }
        for name, f, reps in (
            ("rollout (one cycle)", rollout, repeats),
            ("updates (one cycle)", learn, repeats),
            ("evaluation", evaluate, repeats),
        ):
            comp_s, run_s, _ = _timed(f, (c, state), reps)
            row[f"{name} s"] = round(run_s, 3)
            row[f"{name} compile s"] = round(comp_s, 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def _physics_step_s(task, lanes: int, steps: int, repeats: int) -> tuple[float, float, float]:
    """``(compile_s, wall s, CPU s)`` per batched step: ``steps`` steps of ``task`` for
    ``lanes`` vmapped episodes (uniform random actions in the action box), from ``reset``."""
    import jax
    import jax.numpy as jnp

    low = jnp.asarray(task.action_low, jnp.float32)
    high = jnp.asarray(task.action_high, jnp.float32)

    def run(keys):
        s0 = jax.vmap(task.reset)(keys)

        def body(s, k):
            a = jax.random.uniform(k, (lanes, low.shape[-1]), jnp.float32, low, high)
            return jax.vmap(task.step)(s, a), None

        s, _ = jax.lax.scan(body, s0, jax.random.split(keys[0], steps))
        return s.obs

    keys = jax.random.split(jax.random.key(1), lanes)
    comp_s, run_s, cpu_s, _ = _timed_cpu(run, (keys,), repeats)
    # the reset is part of the timed call; it is one step's order of cost, spread over ``steps``
    return comp_s, run_s / steps, cpu_s / steps


def arm_pieces(cfg, state, repeats: int = 1) -> dict:
    """Wall times of the pieces of one evaluation interval at ``state`` (leaves with a leading
    run axis, every run with the one config ``cfg``), all runs vmapped.

    Returns seconds (and the loop trip counts) of: one cycle's goal-directed rollouts
    (``rollout_s``; ``rollout_trip``: steps of the vmapped loop, the longest episode over all
    runs); one cycle's ``n_batches`` updates with their replay / HER sampling (``learn_s``);
    the sampling and batch preparation alone (``sample_s``); one evaluation (``evaluate_s``); the
    physics alone, per batched step, at the training shape (runs × ``n_rollouts_per_cycle``
    lanes, ``train_step_s``) and at the evaluation shape (runs × evaluation episodes,
    ``eval_step_s``); the goal space's sampling and counts (``goal_space_s``, one cycle).
    Each ``*_s`` wall time has its process CPU time beside it (``*_cpu_s``).
    ``repeats``: as in :func:`_timed` (after one untimed call; 0: time the first call, which
    also pays one-time costs such as the C engine growing its cache of ``MjData``)."""
    import numpy as np

    from pe_jax import imgep_deep

    st = imgep_deep._static(cfg)
    n_roll = cfg.n_rollouts_per_cycle
    n_runs = int(np.asarray(state.env_steps).shape[0])

    pieces = _pieces(st, n_roll)

    out = {"runs": n_runs}
    for name, f in pieces.items():
        comp_s, run_s, cpu_s, res = _timed_cpu(f, (cfg, state), repeats)
        out[f"{name}_s"] = run_s
        out[f"{name}_cpu_s"] = cpu_s
        out[f"{name}_compile_s"] = comp_s
        if name == "rollout":
            out["rollout_trip"] = int(np.asarray(res.length).max())
            out["rollout_valid_mean"] = float(np.asarray(res.length).mean())
    n_eval = (
        int(np.asarray(st.task.eval_goals).reshape(-1, st.spec.goal_dim).shape[0])
        if cfg.eval_goal_set
        else 0
    ) + cfg.n_test_rollouts
    out["eval_episodes"] = n_eval
    for name, lanes in (("train", n_runs * n_roll), ("eval", n_runs * n_eval)):
        comp_s, per_step, per_step_cpu = _physics_step_s(st.task, lanes, 10, repeats)
        out[f"{name}_step_s"] = per_step
        out[f"{name}_step_cpu_s"] = per_step_cpu
        out[f"{name}_lanes"] = lanes
    return out


def bench_interval(
    task: str,
    n_seeds: int,
    eval_every: int,
    pe_values: Sequence[float],
    warm: int = 0,
    impls: Sequence[str] = ("reference", "early-stop"),
    task_options: tuple = (),
) -> list[dict]:
    """Wall time of one evaluation interval (``run_evals(., ., 1)``, training cycles and the
    evaluation) for ``n_seeds`` vmapped seeds: the reference loops and the early-stopping
    rollout / evaluation loops.

    The task's full defaults (``total_steps`` too, so the replay buffer has its real size)
    with ``eval_every`` replaced; ``warm`` intervals are run first (untimed, same compiled
    program), then one interval is timed, for each ``post_explore`` in ``pe_values``; the
    reference loops are the config's ``early_stop=False``. The two
    implementations' metrics of the timed interval are compared (``same``)."""
    import jax
    import numpy as np

    import pe_jax
    from pe_jax import imgep_deep

    base = pe_jax.config(task, eval_every=eval_every, task_options=task_options)
    keys = jax.random.split(jax.random.key(0), n_seeds)
    out = {}
    rows = []
    for impl in impls:
        early = impl != "reference"
        cfg = base.replace(early_stop=early)
        init = jax.jit(lambda c, k: jax.vmap(lambda k: imgep_deep.init(c, k))(k))
        step = jax.jit(lambda c, s: jax.vmap(lambda s: imgep_deep.run_evals(c, s, 1))(s))
        t0 = time.perf_counter()
        compiled = step.lower(cfg, init(cfg, keys)).compile()
        compile_s = time.perf_counter() - t0
        for pe in pe_values:
            c = cfg.replace(post_explore=pe)
            state = init(c, keys)
            for _ in range(warm):
                state, _ = jax.block_until_ready(compiled(c, state))
            t0 = time.perf_counter()
            state, m = jax.block_until_ready(compiled(c, state))
            run_s = time.perf_counter() - t0
            out[impl, pe] = m
            row = {
                "task": task,
                "impl": impl,
                "seeds": n_seeds,
                "post_explore": pe,
                "eval_every": eval_every,
                "interval": warm + 1,
                "compile_s": round(compile_s, 1),
                "interval_s": round(run_s, 2),
                "env_steps_end": np.asarray(m["env_steps"])[:, 0].tolist(),
                "load": [round(x, 2) for x in os.getloadavg()],
            }
            if early:
                ref = out["reference", pe]
                row["same_metrics"] = {
                    k: bool(np.array_equal(np.asarray(m[k]), np.asarray(ref[k]))) for k in m
                }
                base = next(r for r in rows if r["impl"] == "reference" and r["post_explore"] == pe)
                row["speedup"] = round(base["interval_s"] / run_s, 2)
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: profile the tasks, print one JSON line per row."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["FetchReach-v4", "PointUMaze-v1"])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--total-steps", type=int, default=3000)
    p.add_argument("--eval-every", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--reference", action="store_true", help="fixed-length reference rollouts")
    p.add_argument("--json", default=None)
    p.add_argument("--bench", action="store_true", help="interval wall time, before/after")
    p.add_argument("--bench-seeds", type=int, nargs="+", default=[2, 10])
    p.add_argument("--pe", type=float, nargs="+", default=[1.0, 0.0])
    p.add_argument("--warm", type=int, default=0, help="untimed intervals first")
    p.add_argument("--impls", nargs="+", default=["reference", "early-stop"])
    p.add_argument(
        "--physics",
        choices=["auto", "mjx", "c"],
        default=None,
        help="physics backend of the MuJoCo tasks (task_options; default: the config's)",
    )
    a = p.parse_args(argv)
    import envs  # noqa: F401  (XLA flags before the first JAX computation)

    opts = () if a.physics is None else (("physics", a.physics),)
    print(
        json.dumps({"uptime": os.getloadavg(), "reference": a.reference, "physics": a.physics}),
        flush=True,
    )
    rows = []
    for task in a.tasks:
        if a.bench:
            for n in a.bench_seeds:
                rows += bench_interval(task, n, a.eval_every, a.pe, a.warm, a.impls, opts)
        else:
            rows += profile_task(
                task,
                a.seeds,
                a.total_steps,
                a.eval_every,
                a.repeats,
                reference=a.reference,
                task_options=opts,
            )
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
