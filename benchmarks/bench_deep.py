"""Deep benchmark: DDPG + HER on FetchReach with the reference's update schedule.

Usage::

    python -m benchmarks.bench_deep [--quick] [--seeds N [N ...]] [--epochs E] [--repeats R]
                                     [--physics auto|mjx|warp|c] [--impl jax|warp]
                                     [--breakdown] [--json PATH]

``--seeds 100`` on a GPU gives the 100-seed row; ``--breakdown`` adds rows timing
the pieces of one cycle separately (the vmapped rollout of the cycle's episodes, the cycle's
gradient steps, one evaluation), to show where the time goes; ``--json`` writes the rows
(fields of :data:`benchmarks.bench.FIELDS`) to a file. ``--physics`` picks the physics backend
of the task (the config's ``task_options=(("physics", ...),)``): ``"auto"`` (the default: the
MuJoCo C engine on the CPU; on an NVIDIA GPU MJX-Warp where ``warp-lang`` is installed, else
MJX), ``"mjx"``, ``"warp"`` or ``"c"``; ``--impl`` (``"jax"`` or ``"warp"``) is MJX's
implementation and names its physics (an error with another ``--physics``); the rows name both.

Plain DDPG + HER (``imgep=False``) on ``FetchReach-v4`` with the reference's settings (batch
256, random_eps 0.3, noise_eps 0.2): epochs of 1000 env steps, each
10 cycles × (2 episodes of 50 steps, 40 updates of batch 256, one soft target update), then
the reference's per-epoch evaluation (10 test episodes on the task's own goals; the 125-goal
evaluation set is off, as the reference has none). Seeds are vmapped in one compiled call
(``jax.jit(jax.vmap(pe_jax.train))``). Compile time is measured apart from run time
(``lower().compile()``), runs end with ``block_until_ready``, run time is the median of
``repeats``.

Throughput = ``seeds × training env steps / run_s``. Baseline: the reference PyTorch
implementation (TianhongDai/hindsight-experience-replay) takes about 5.8 s per epoch per seed
on one core of a 2-core CPU like this one (measured once; it is not rerun here), so
``baseline_steps_per_s = 1000 / 5.8`` for every row (seeds run one after another) and ``ratio =
steps_per_s / baseline_steps_per_s`` is the speed-up over running the seeds sequentially with
the reference. Targets: 10 seeds on a 2-core CPU in ≤ 290 s (ratio ≥ 2 for 10 epochs), 100
seeds on one GPU in ≤ 58 s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

TASK = "FetchReach-v4"
EPOCH_STEPS = 1000
REFERENCE_S_PER_EPOCH = 5.8  # measured reference PyTorch time, one seed, one core
BASELINE_STEPS_PER_S = EPOCH_STEPS / REFERENCE_S_PER_EPOCH
BASELINE_NOTE = (
    "baseline: reference PyTorch, 5.8 s/epoch/seed on one core (measured once, not rerun)"
)


#: ``--physics`` choices: those of the MuJoCo tasks (:data:`envs.mujoco_c.PHYSICS_CHOICES`;
#: kept here so that the command line parses before JAX is imported).
PHYSICS = ("auto", "mjx", "warp", "c")
#: ``--impl`` choices: MJX's implementations (:data:`envs.mujoco_c.IMPL_PHYSICS`).
IMPLS = ("jax", "warp")


def task_options(physics: str = "auto", impl: str | None = None) -> tuple:
    """The config's ``task_options`` for ``physics`` and MJX's ``impl`` (``None``: the task's
    default).

    Raises:
      ValueError: ``physics`` not one of :data:`PHYSICS`, ``impl`` not one of :data:`IMPLS`, or
        ``impl`` naming another physics than ``physics`` (e.g. with ``physics="c"``).
    """
    from envs.mujoco_c import resolve_physics

    if physics != "auto" or impl is not None:  # "auto" alone is valid and would ask the backend
        resolve_physics(TASK, physics, impl)
    if impl is None:
        return (("physics", physics),)
    return (("physics", physics), ("impl", impl))


def bench_config(epochs: int, physics: str = "auto", impl: str | None = None):
    """The reference's FetchReach recipe: ``epochs`` × 1000 steps, batch 256, exploration
    ``random_eps = 0.3``, ``noise_eps = 0.2`` (the reference's defaults), evaluation set off;
    ``physics``, ``impl``: the task's physics backend (:func:`task_options`).

    Raises:
      ValueError: as :func:`task_options`.
    """
    import pe_jax

    return pe_jax.config(
        TASK,
        task_options=task_options(physics, impl),
        imgep=False,
        total_steps=epochs * EPOCH_STEPS,
        eval_every=EPOCH_STEPS,
        batch_size=256,
        random_eps=0.3,
        noise_eps=0.2,
        eval_goal_set=False,
    )


def _device() -> str:
    from benchmarks.bench import device_name

    return device_name()


def _time_compiled(f, args: tuple, repeats: int) -> tuple[float, float, object]:
    """``(compile_s, median run_s, last output)`` of ``jax.jit(f)`` on ``args``."""
    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(f).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # warm-up
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times), out


def time_pieces(
    n_seeds: int, repeats: int = 3, physics: str = "auto", impl: str | None = None
) -> list[dict]:
    """Rows timing one cycle's pieces for ``n_seeds`` vmapped seeds: the rollout of the
    cycle's episodes, its ``n_batches`` gradient steps (replay sampling included), one whole
    cycle (rollout, storage, normaliser, updates), and one evaluation (``n_test_rollouts``
    episodes). ``steps_per_s`` counts env steps (gradient steps for the update row); no
    baseline (the reference is not split)."""
    import jax
    import jax.numpy as jnp

    from pe_jax import imgep_deep

    cfg = bench_config(1, physics, impl)
    st = imgep_deep._static(cfg)
    keys = jax.random.split(jax.random.key(0), n_seeds)
    state = jax.vmap(lambda k: imgep_deep.init(cfg, k))(keys)
    n_roll = cfg.n_rollouts_per_cycle
    # a buffer with some full episodes, so that replay sampling has data
    length = state.buffer.data.length.at[:, : 4 * n_roll].set(cfg.slot_len)
    state = state._replace(
        buffer=state.buffer._replace(data=state.buffer.data._replace(length=length))
    )

    def carry(s):
        z = jnp.zeros((), jnp.float32)
        return imgep_deep._IntervalCarry(s, z, z, jnp.zeros((), jnp.int32))

    def rollout(s):
        ks = jax.random.split(s.key, n_roll)
        goals = jnp.zeros((n_roll, st.spec.goal_dim), jnp.float32)
        off = jnp.zeros((n_roll,), bool)
        return jax.vmap(lambda k, g, r, a: imgep_deep._rollout(cfg, st, s.agent, k, g, r, a))(
            ks, goals, off, ~off
        )

    def cycle(s):
        return imgep_deep._cycle(cfg, st, carry(s)).state

    def learn(s):
        return imgep_deep._learn(cfg, st, s.agent, s.buffer, s.key)

    def evaluate(s):
        return imgep_deep._evaluate(cfg, st, s.agent, s.key)

    pieces = (
        ("rollout", rollout, n_roll * cfg.slot_len, "env steps"),
        ("updates", learn, cfg.n_batches, "gradient steps"),
        ("cycle", cycle, n_roll * cfg.slot_len, "env steps"),
        ("evaluation", evaluate, cfg.n_test_rollouts * cfg.go_limit, "env steps"),
    )
    rows = []
    for name, fn, steps, unit in pieces:
        compile_s, run_s, _ = _time_compiled(jax.vmap(fn), (state,), repeats)
        rows.append(
            {
                "part": "deep",
                "name": f"FetchReach piece: {name} ({steps} {unit} per seed)",
                "n_parallel": n_seeds,
                "device": _device(),
                "compile_s": round(compile_s, 2),
                "run_s": round(run_s, 4),
                "steps_per_s": round(n_seeds * steps / run_s, 1),
                "baseline_steps_per_s": None,
                "ratio": None,
                "note": (
                    f"{cfg.n_batches} updates of batch {cfg.batch_size} per cycle;"
                    f" physics {_physics_name(st.task, physics)}"
                ),
            }
        )
    return rows


def _physics_name(task, physics: str) -> str:
    """``physics`` as asked, the backend it resolved to where that differs, and MJX's
    implementation."""
    got = getattr(task, "physics", physics)
    name = physics if got == physics else f"{physics} ({got})"
    impl = getattr(task, "impl", None)
    return name if impl is None else f"{name}, impl {impl}"


def time_seeds(
    n_seeds: int, epochs: int, repeats: int, physics: str = "auto", impl: str | None = None
) -> dict:
    """One benchmark row: compile and median run time of ``n_seeds`` vmapped seeds."""
    import jax
    import numpy as np

    import pe_jax
    from experiments import runner
    from pe_jax import imgep_deep

    cfg = bench_config(epochs, physics, impl)
    task = imgep_deep._task(cfg.task, cfg.task_options)
    n_dev = jax.device_count()
    if n_seeds % n_dev:
        raise ValueError(f"{n_seeds} seeds cannot be split evenly over {n_dev} devices")
    seeds_split = runner.run_axis_sharding(runner.default_mesh())
    keys = jax.random.split(jax.random.key(0), n_seeds)
    # seeds split over every device (one with the default flags; --cpu-devices forces more)
    f = jax.jit(
        jax.vmap(pe_jax.train, in_axes=(None, 0)),
        in_shardings=(None, seeds_split),
        out_shardings=seeds_split,
    )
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
            f" final task success mean {final.mean():.2f}; repeats {repeats};"
            f" physics {_physics_name(task, physics)}"
        ),
    }


def run(
    quick: bool = False,
    seeds: Sequence[int] | None = None,
    epochs: int | None = None,
    repeats: int | None = None,
    breakdown: bool = False,
    on_row: Callable[[dict], None] | None = None,
    physics: str = "auto",
    impl: str | None = None,
) -> list[dict]:
    """Benchmark rows for ``seeds`` (default 1 and 10; quick: 1 and 2 seeds, 2 epochs); with
    ``breakdown`` also the rows of :func:`time_pieces` for each seed count. ``on_row`` is
    called with each row as soon as it is measured; ``physics``, ``impl`` as in
    :func:`bench_config`."""
    seeds = list(seeds) if seeds else ([1, 2] if quick else [1, 10])
    epochs = epochs or (2 if quick else 10)
    repeats = repeats or 1
    rows = []
    for n in seeds:
        new = (time_pieces(n, physics=physics, impl=impl) if breakdown else []) + [
            time_seeds(n, epochs, repeats, physics, impl)
        ]
        for r in new:
            if on_row is not None:
                on_row(r)
        rows += new
    return rows


def _table(rows: list[dict]) -> str:
    from benchmarks.bench import FIELDS

    cols = FIELDS[1:]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(str(r.get(c)) for c in cols) + " |")
    return "\n".join(lines + [BASELINE_NOTE])


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: run the benchmark, print each row as a JSON line, then a table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seeds", type=int, nargs="+", default=None)
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--breakdown", action="store_true", help="also time one cycle's pieces")
    p.add_argument(
        "--physics",
        choices=PHYSICS,
        default="auto",
        help="physics backend of the task (auto: MuJoCo C on the CPU; MJX-Warp on an NVIDIA GPU "
        "where warp-lang is installed, else MJX)",
    )
    p.add_argument(
        "--impl", choices=IMPLS, default=None, help="MJX implementation (implies MJX physics)"
    )
    p.add_argument("--json", default=None, help="write the rows to this JSON file")
    p.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        metavar="N",
        help="run on the CPU split into N XLA devices, the seeds sharded over them",
    )
    a = p.parse_args(argv)
    if a.cpu_devices is not None and a.cpu_devices < 1:
        p.error("--cpu-devices must be >= 1")
    try:
        task_options(a.physics, a.impl)
    except ValueError as e:
        p.error(f"--impl: {e}")
    import envs  # noqa: F401  (XLA flags before the first JAX computation)

    if a.cpu_devices is not None:
        from experiments import distributed

        os.environ["JAX_PLATFORMS"] = "cpu"
        distributed.force_cpu_devices(a.cpu_devices)

    rows = run(
        a.quick,
        a.seeds,
        a.epochs,
        a.repeats,
        a.breakdown,
        lambda r: print(json.dumps(r), flush=True),
        a.physics,
        a.impl,
    )
    print(_table(rows))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
