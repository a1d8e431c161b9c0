"""Where a C-backend env step's time goes inside ``jit``: the whole step, the host function,
and JAX's callback machinery.

Usage::

    python -m benchmarks.c_step_cost [--task PointUMaze-v1] [--copies 2] [--steps 2000]
                                     [--repeats 3]

Rows, each the best of ``--repeats`` (µs per env step of ``--copies`` copies stepped together):

- ``env step in jit``: a jitted ``lax.scan`` of ``--steps`` vmapped task steps (actions uniform
  in the task's action box, from a fixed seed).
- ``host function in jit``: the task's host step function's own time during that scan (a timer
  around it; what the callback calls).
- ``identity callback in jit``: the same scan with a host function that returns its input
  state unchanged (the callback's shapes and the step's JAX-side work, no simulation).
- ``host function alone``: the host function called from Python on the states the scan
  visited, in order (no JAX).

The rest of ``env step in jit`` beyond the host function is what the callback itself and the
step's JAX-side work cost. For a point maze (one ``mj_step`` an env step) it also times
MuJoCo's own part (``MuJoCo set/step/get alone``: ``mj_setState``, ``mj_step``,
``mj_getState`` of each copy on those states) and the host function's collision test
(``collision``, ``collision without prefilter``: :func:`envs.point_umaze.np_resolve_collision`
and ``np_resolve_collision_rows`` on the positions the scan's host steps tested). Run it
pinned (``taskset -c 0``) on a quiet machine.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import mujoco_c, point_umaze


def _best(fn, repeats: int) -> float:
    """The least wall time of ``repeats`` calls of ``fn`` (seconds)."""
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def measure(task_name: str, copies: int, steps: int, repeats: int) -> dict[str, float]:
    """The rows of the module docstring, µs per env step."""
    task = envs.make(task_name, physics="c")
    if not hasattr(task, "_host_step"):
        raise SystemExit(f"{task_name} has no C-backend host step")
    state = jax.vmap(task.reset)(jax.random.split(jax.random.key(0), copies))
    low, high = np.asarray(task.action_low), np.asarray(task.action_high)
    rng = np.random.default_rng(0)
    actions = rng.uniform(low, high, (steps, copies, task.action_size)).astype(np.float32)
    actions = jnp.asarray(actions)

    host = task._host_step
    spent = [0.0]
    seen: list[tuple[np.ndarray, np.ndarray]] = []  # the states the host steps saw
    pairs: list[tuple[np.ndarray, np.ndarray]] = []  # a point maze's collision tests' positions
    resolve = point_umaze.np_resolve_collision

    def timed(*args):
        t = time.perf_counter()
        out = host(*args)
        spent[0] += time.perf_counter() - t
        return out

    def record_step(bits, action, *rest):
        seen.append((np.array(bits), np.array(action)))
        return host(bits, action, *rest)

    def record_collision(old, new, *rest):
        pairs.append((np.array(old), np.array(new)))
        return resolve(old, new, *rest)

    # the compiled scan calls the function the step was traced with: it dispatches to ``hook``
    hook = [timed]
    task._host_step = lambda *args: hook[0](*args)

    @jax.jit
    def scan(s, a):
        return jax.lax.scan(lambda c, x: (jax.vmap(task.step)(c, x), None), s, a)[0]

    try:
        jax.block_until_ready(scan(state, actions))  # compile
        walls, hosts = [], []
        for _ in range(repeats):
            spent[0] = 0.0
            t = time.perf_counter()
            jax.block_until_ready(scan(state, actions))
            walls.append(time.perf_counter() - t)
            hosts.append(spent[0])
        hook[0], point_umaze.np_resolve_collision = record_step, record_collision
        jax.block_until_ready(scan(state, actions))  # one more, untimed, to record
    finally:
        task._host_step, point_umaze.np_resolve_collision = host, resolve
    specs = task._specs()

    def identity(bits, action, *rest):
        q = np.zeros((len(bits), *specs[1].shape), specs[1].dtype)
        return bits, q, np.zeros((len(bits), *specs[2].shape), specs[2].dtype)

    @jax.jit
    def scan_identity(s, a):
        def one(c, x):
            bits, q, v = mujoco_c.batched_callback(
                identity, specs, [c.pipeline_state.state, x], [1, 1]
            )
            return task._stepped(c, bits, q, v)

        return jax.lax.scan(lambda c, x: (jax.vmap(one)(c, x), None), s, a)[0]

    jax.block_until_ready(scan_identity(state, actions))
    ident = _best(lambda: jax.block_until_ready(scan_identity(state, actions)), repeats)
    alone = _best(lambda: [host(b, a) for b, a in seen], repeats)
    per = 1e6 / steps
    rows = {
        "env step in jit": min(walls) * per,
        "host function in jit": min(hosts) * per,
        "identity callback in jit": ident * per,
        "host function alone": alone * per,
    }
    if isinstance(task, point_umaze.PointMazeC):
        import mujoco

        eng, m, spec = task.engine, task.mj_model, mujoco_c.STATE_SPEC
        states = [mujoco_c.from_bits(b) for b, _ in seen]
        out = np.empty(eng.nstate)

        def engine_only():
            with eng.datas(copies) as datas:
                for batch in states:
                    for r, d in zip(batch, datas):
                        mujoco.mj_setState(m, d, r, spec)
                        mujoco.mj_step(m, d)
                        mujoco.mj_getState(m, d, out, spec)

        rows["MuJoCo set/step/get alone"] = _best(engine_only, repeats) * per
        segs, boxes = task._segments64, task._boxes64
        per_call = 1e6 / max(len(pairs), 1)
        rows["collision"] = per_call * _best(
            lambda: [resolve(o, n, segs, boxes) for o, n in pairs], repeats
        )
        rows["collision without prefilter"] = per_call * _best(
            lambda: [point_umaze.np_resolve_collision_rows(o, n, segs) for o, n in pairs], repeats
        )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="PointUMaze-v1")
    p.add_argument("--copies", type=int, default=2)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    if min(a.copies, a.steps, a.repeats) < 1:
        p.error("--copies, --steps and --repeats must be >= 1")
    rows = measure(a.task, a.copies, a.steps, a.repeats)
    print(f"{a.task}, {a.copies} copies, {a.steps} steps, best of {a.repeats} (µs per env step)")
    for k, v in rows.items():
        print(f"  {k:<30} {v:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
