"""Benchmark, part ``mjx``: env steps/s of the MJX tasks against their reference step loops.

For each MJX task (``FetchReach-v4``, ``PointUMaze-v1``) and each ``N`` in the list (CPU
default ``1, 16, 64``; ``--gpu``: ``1024, 4096, 16384``), ``N`` copies take ``T`` uniformly
random actions from the action box (drawn inside the loop) in one jitted ``lax.scan`` of
``task.step`` (vmapped for ``N > 1``); no resets (both tasks step on past their time limit).
Compile time is measured apart (``lower().compile()``); run time is the median over repeats of
the compiled call, with ``block_until_ready``. An env step of FetchReach is 20 physics steps.

Baselines, measured in the same run on the same machine (CPU, one thread of Python):

* FetchReach: the reference env itself, ``gymnasium.make("FetchReach-v4")`` (its wrappers
  included), stepped with uniformly random actions and reset at truncation. gymnasium-robotics
  1.4.2's joint helpers fail an enum comparison under mujoco 4; the benchmark swaps the
  ``mujoco`` module those helpers see for a proxy with integer joint types while it runs
  (:func:`reference_fetch_reach`), without touching the package.
* PointUMaze: mujoco-maze cannot be installed here, so the baseline is plain MuJoCo C stepping
  the same model with the same kinematic update and wall collision in a Python loop
  (``benchmarks.reference_loops.reference_mujoco_loop``).

Usage::

    python -m benchmarks.bench_mjx [--quick] [--gpu] [--n 1 16 64] [--steps 20]
                                   [--tasks FetchReach-v4 PointUMaze-v1] [--impl jax]
                                   [--physics mjx|c|auto]

``--physics c`` runs the tasks on the MuJoCo C engine inside ``jit`` (``envs.mujoco_c``);
the FetchReach rows then also time the C engine's own loop (``mujoco.rollout``, one thread,
same model, same ``N``) in the same run, and print the ratio of the two.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
import types
from collections.abc import Iterator, Sequence

import jax
import mujoco
import numpy as np

import envs
from benchmarks.bench_tasks import time_rollout
from envs import mujoco_c

TASKS = ("FetchReach-v4", "PointUMaze-v1")
N_CPU = (1, 16, 64)
N_GPU = (1024, 4096, 16384)


def mjx_rollout(task, n: int, n_steps: int):
    """``(states, key) -> states``: ``n_steps`` random-action steps of ``n`` copies (jitted)."""
    step = task.step if n == 1 else jax.vmap(task.step)
    shape = (task.action_size,) if n == 1 else (n, task.action_size)
    low, high = task.action_low, task.action_high

    def rollout(states, key):
        def body(carry, _):
            s, k = carry
            k, k_act = jax.random.split(k)
            a = jax.random.uniform(k_act, shape, minval=low, maxval=high)
            return (step(s, a), k), None

        (states, _), _ = jax.lax.scan(body, (states, key), None, length=n_steps)
        return states

    return jax.jit(rollout)


def time_mjx(task, n: int, n_steps: int, repeats: int, seed: int = 0) -> dict:
    """Compile time, median run time and env steps/s of :func:`mjx_rollout`."""
    return time_rollout(task, mjx_rollout, n, n_steps, repeats, seed)


@contextlib.contextmanager
def reference_fetch_reach() -> Iterator:
    """``gymnasium.make("FetchReach-v4")`` with gymnasium-robotics' joint helpers made to work.

    Under mujoco 4, ``np.int32(t) in (mjtJoint.mjJNT_HINGE, mjtJoint.mjJNT_SLIDE)`` is False
    (the enum no longer compares equal to the integer), so ``mujoco_utils.set_joint_qpos``
    asserts. While the context is open, ``mujoco_utils`` sees a proxy of ``mujoco`` whose
    ``mjtJoint`` members are ints; the package is restored on exit.
    """
    import gymnasium as gym
    import gymnasium_robotics
    from gymnasium_robotics.utils import mujoco_utils

    class _Joints:
        mjJNT_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
        mjJNT_BALL = int(mujoco.mjtJoint.mjJNT_BALL)
        mjJNT_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
        mjJNT_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)

    class _Proxy(types.ModuleType):
        mjtJoint = _Joints

        def __getattr__(self, name):
            return getattr(mujoco, name)

    gym.register_envs(gymnasium_robotics)
    saved = mujoco_utils.mujoco
    mujoco_utils.mujoco = _Proxy("mujoco")
    try:
        env = gym.make("FetchReach-v4")
        try:
            yield env
        finally:
            env.close()
    finally:
        mujoco_utils.mujoco = saved


def time_fetch_reach_reference(n_steps: int, repeats: int, seed: int = 0) -> float:
    """Median env steps/s of the reference ``FetchReach-v4`` step loop (random actions)."""
    rng = np.random.default_rng(seed)
    rates = []
    with reference_fetch_reach() as env:
        for r in range(repeats):
            env.reset(seed=seed + r)
            actions = rng.uniform(-1.0, 1.0, (n_steps, 4)).astype(np.float32)
            t0 = time.perf_counter()
            for a in actions:
                _, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    env.reset()
            rates.append(n_steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def time_point_umaze_reference(n_steps: int, repeats: int, seed: int = 0) -> float:
    """Median env steps/s of plain MuJoCo C + Python running PointUMaze's step logic."""
    from benchmarks.reference_loops import reference_mujoco_loop

    return statistics.median(reference_mujoco_loop(n_steps, seed + r) for r in range(repeats))


def time_c_engine(task, n: int, n_steps: int, repeats: int, seed: int = 0) -> float:
    """Median env steps/s of the MuJoCo C engine's own loop on ``task``'s model, ``n`` copies.

    ``mujoco.rollout`` (one thread) of ``n`` copies from the task's start state: each env
    step holds a mocap target (drawn like the task's: gripper start + 0.05·U(-1, 1)³ per step,
    quaternion ``(1, 0, 1, 0)``) for ``N_SUBSTEPS`` physics steps, passed as rollout controls;
    env steps/s = physics steps/s / ``N_SUBSTEPS``. No Python runs between physics steps.
    """
    import mujoco.rollout

    from envs.fetch_reach import N_SUBSTEPS

    m = task.mj_model
    data = mujoco.MjData(m)
    spec = int(mujoco.mjtState.mjSTATE_MOCAP_POS) | int(mujoco.mjtState.mjSTATE_MOCAP_QUAT)
    data.time = task.initial_time
    data.qpos[:] = task.start_qpos
    data.qvel[:] = task.start_qvel
    mujoco.mj_forward(m, data)
    full0 = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, data, full0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    rng = np.random.default_rng(seed)
    grip = np.asarray(task.initial_gripper_xpos)
    rates = []
    for _ in range(repeats):
        pos = grip + 0.05 * rng.uniform(-1.0, 1.0, (n, n_steps, 3))
        quat = np.broadcast_to([1.0, 0.0, 1.0, 0.0], (n, n_steps, 4))
        ctrl = np.repeat(np.concatenate([pos, quat], -1), N_SUBSTEPS, axis=1)
        init = np.broadcast_to(full0, (n, len(full0)))
        t0 = time.perf_counter()
        mujoco.rollout.rollout(m, data, init, ctrl, control_spec=spec)
        rates.append(n * n_steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def time_deep_training(
    name: str, physics: str, total_steps: int, eval_every: int, seed: int = 0
) -> dict:
    """A tiny deep IMGEP training (``pe_jax.imgep_deep.train``) on ``physics``: time, metrics.

    The paper's config for ``name`` with ``total_steps``, ``eval_every`` and
    ``task_options=(("physics", physics),)``; compile timed apart (``lower`` + ``compile``),
    one timed run. Returns compile and run seconds, training env steps per second of the
    whole run (evaluations included) and the final evaluation metrics (``success*``).
    """
    from pe_jax.config_deep import DeepConfig
    from pe_jax.imgep_deep import train

    config = DeepConfig.for_task(
        name,
        total_steps=total_steps,
        eval_every=eval_every,
        task_options=(("physics", physics),),
    )
    key = jax.random.key(seed)
    fn = jax.jit(train, static_argnums=0)
    t0 = time.perf_counter()
    compiled = fn.lower(config, key).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _, metrics = jax.block_until_ready(compiled(key))
    run_s = time.perf_counter() - t0
    final = {
        k: float(np.asarray(v).reshape(-1)[-1])
        for k, v in metrics.items()
        if "success" in k and np.ndim(v) >= 1
    }
    return {
        "compile_s": compile_s,
        "run_s": run_s,
        "train_steps_per_s": total_steps / run_s,
        **final,
    }


BASELINES = {
    "FetchReach-v4": (time_fetch_reach_reference, "gymnasium.make('FetchReach-v4') env.step loop"),
    "PointUMaze-v1": (time_point_umaze_reference, "plain MuJoCo C + Python loop (same logic)"),
}


def task_options(name: str, impl: str | None, physics: str | None) -> dict:
    """The ``envs.make`` options of one task of :func:`run`.

    ``impl`` (FetchReach's MJX implementation) applies to FetchReach alone. ``physics=None``
    means the physics ``impl`` names (``"warp"`` for ``impl="warp"``), else ``"mjx"``; an
    explicit ``physics`` is passed on as it is, so that ``envs.make`` rejects a pair that
    disagrees (``physics="mjx"`` with ``impl="warp"``).
    """
    impl = impl if name == "FetchReach-v4" else None
    if physics is None:
        physics = mujoco_c.IMPL_PHYSICS[impl] if impl is not None else "mjx"
    return {"physics": physics} | ({"impl": impl} if impl is not None else {})


def run(
    quick: bool = False,
    n_parallel: Sequence[int] | None = None,
    n_steps: int | None = None,
    tasks: Sequence[str] = TASKS,
    gpu: bool = False,
    impl: str | None = None,
    physics: str | None = None,
) -> list[dict]:
    """All rows of the ``mjx`` part (see the module docstring).

    Args:
      quick: small budgets (CPU ``N`` = 1, 64; fewer steps and repeats).
      n_parallel: the ``N`` list; default ``N_CPU`` (``N_GPU`` with ``gpu``).
      n_steps: env steps per timed call; default 20 (quick 5), 50 on a GPU.
      tasks: task ids.
      gpu: large-``N`` mode (1024–16384 copies) for an accelerator.
      impl: FetchReach's MJX implementation (``"jax"``, the default; ``"warp"`` on NVIDIA
        GPUs); MJX only.
      physics: the tasks' ``physics=`` (``"mjx"``, ``"c"``, ``"warp"`` or ``"auto"``); default
        the physics ``impl`` names (``"warp"`` for ``impl="warp"``), else ``"mjx"``. With
        ``"c"`` the FetchReach rows also time the C engine's own loop (:func:`time_c_engine`) on the
        same model and ``N`` in the same run: ``c_engine_steps_per_s`` and ``c_ratio``.
    """
    device = str(jax.devices()[0])
    if n_parallel is None:
        n_parallel = N_GPU if gpu else ((1, 64) if quick else N_CPU)
    if n_steps is None:
        n_steps = 50 if gpu else (5 if quick else 20)
    repeats = 3 if quick else 5
    base_steps = 200 if quick else 1_000
    rows = []
    for name in tasks:
        task = envs.make(name, **task_options(name, impl, physics))
        fn, base_note = BASELINES[name]
        baseline = fn(base_steps, repeats)
        for n in n_parallel:
            t = time_mjx(task, n, n_steps, repeats)
            row = {
                "part": "mjx",
                "name": name,
                "n_parallel": n,
                "device": device,
                "physics": task.backend,
                **t,
                "baseline_steps_per_s": baseline,
                "ratio": t["steps_per_s"] / baseline,
                "note": f"{n_steps} steps × {n}, median of {repeats}; baseline {base_note}"
                + (f"; impl={task.impl}" if name == "FetchReach-v4" and task.impl else ""),
            }
            if name == "FetchReach-v4" and task.backend == "c":
                engine = time_c_engine(task, n, n_steps, repeats)
                row["c_engine_steps_per_s"] = engine
                row["c_ratio"] = t["steps_per_s"] / engine
            rows.append(row)
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    """Print the table of :func:`run`."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small budgets")
    ap.add_argument("--gpu", action="store_true", help=f"large-N mode: N = {N_GPU}")
    ap.add_argument("--n", type=int, nargs="+", default=None, help="parallel copies (N list)")
    ap.add_argument("--steps", type=int, default=None, help="env steps per timed call")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    ap.add_argument("--impl", default=None, choices=("jax", "warp"), help="FetchReach MJX impl")
    ap.add_argument(
        "--physics",
        default=None,
        choices=("mjx", "c", "warp", "auto"),
        help="physics backend of the tasks (c: the MuJoCo C engine inside jit); default the "
        "one --impl names, else mjx",
    )
    ap.add_argument(
        "--deep-steps",
        type=int,
        default=0,
        help="instead of the table: a tiny deep training of this many env steps per task, "
        "once with --physics mjx and once with c",
    )
    ap.add_argument("--deep-eval-every", type=int, default=1000, help="eval interval (deep)")
    args = ap.parse_args(argv)
    if args.deep_steps:
        for name in args.tasks:
            for physics in ("mjx", "c"):
                r = time_deep_training(name, physics, args.deep_steps, args.deep_eval_every)
                print(
                    f"{name} physics={physics}: " + ", ".join(f"{k} {v:.4g}" for k, v in r.items())
                )
        return
    rows = run(args.quick, args.n, args.steps, args.tasks, args.gpu, args.impl, args.physics)
    print(f"device: {rows[0]['device']}")
    head = f"{'task':16s} {'N':>6s} {'compile s':>9s} {'run s':>8s} {'steps/s':>12s} "
    print(head + f"{'baseline/s':>11s} {'ratio':>9s} {'C engine/s':>11s} {'C ratio':>8s}")
    for r in rows:
        engine = (
            f" {r['c_engine_steps_per_s']:11.4g} {r['c_ratio']:8.3g}"
            if "c_engine_steps_per_s" in r
            else ""
        )
        print(
            f"{r['name']:16s} {r['n_parallel']:6d} {r['compile_s']:9.2f} {r['run_s']:8.3f} "
            f"{r['steps_per_s']:12.4g} {r['baseline_steps_per_s']:11.4g} {r['ratio']:9.3g}" + engine
        )


if __name__ == "__main__":
    main()
