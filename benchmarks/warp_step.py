"""Where the time of one MuJoCo env step goes on MJX-Warp: the step and its parts, timed apart.

For each batch size ``N`` in ``--n`` (default ``20 200 1350``), the rows time one jitted
function each, which runs ``--steps`` (default 10) iterations in one ``lax.scan`` so that
dispatch is amortised; the run time is the median of ``--repeats`` (default 5) calls, each
ended by ``block_until_ready``, after one warm-up call: ``compile s`` is lowering, XLA
compilation and that first call (on MJX-Warp the first call of a process also builds, or loads
from the cache, Warp's kernels: minutes on the CPU the first time). Rows:

1. ``env step (warp)``: ``jax.vmap(task.step)`` of ``envs.make("FetchReach-v4",
   physics="warp")``, the whole env step (mocap update, 20 substeps, finger reset, kinematics,
   observation, the batch's ``mjx.Data`` rebuilt from its :class:`envs.fetch_reach.WarpData`);
   an action of ``U(-1, 1)^4`` per copy and step, drawn before the call. By default its 20
   substeps are one MJX-Warp call (``warp_calls="step"``); rows 2-4 are the parts of the env
   step with a call a substep, whose own row ``--variant warp_calls=substep`` adds.
2. ``20 x mjx.step``: the 20 substeps' ``mjx.step`` alone, without the velocity fix and the
   mocap update.
3. ``20 x velocity fix``: ``task._warp_velocities`` alone, 20 times (Warp ``kinematics`` and
   ``com_pos``, then MJX's JAX ``com_vel``).
4. ``20 x kinematics+com_pos``: the Warp part of the velocity fix alone.
5. ``env step (mjx-jax)``: row 1 on MJX's JAX implementation (``physics="mjx"``), unless
   ``--no-jax``. ``--no-warp`` keeps this row alone (of either task).

Rows 2-4 build the batch's ``mjx.Data`` as the env step does inside its step
(``FetchReach._warp_step_batch``): ``jax.vmap`` over the copies' ``WarpData.into(shared)``
with ``shared = task.warp_data(N)`` (contact buffers sized for ``N`` copies), starting from
``jax.vmap(task.reset)``'s states; each iteration of the outer scan rebuilds it, runs the 20
calls in a ``lax.scan`` and keeps the ``WarpData`` and the last ``cvel`` and ``cdof_dot``
(else XLA drops the fix's JAX ``com_vel`` as dead code). ``ms/env step`` is a call's time over
``--steps`` (the whole batch); ``ms/substep`` that over 20 more; ``% warp step`` the share of
row 1. With the ``warp_calls=substep`` row, a line below the table gives what rows 2 and 3
leave of it (mocap update, the last kinematics, observation, the rebuild, the loop).

A second table counts, in each row's compiled program (``compiled.as_text()``), the HLO
instructions ``fusion``, ``copy``, ``custom-call`` and ``while`` in the substep loop (the
``while`` of 20 iterations that ``lax.scan`` made: body and condition, what they call, nested
loops counted once) and in the whole program (:func:`hlo_counts`). On a GPU each fusion and
copy is a kernel launch and each custom-call a Warp FFI call (or a library call): the launch
floor of one substep, beside its time.

With ``--task PointUMaze-v1`` the rows are the env step on MJX-Warp, ``mjx.step (RK4)`` (the
physics alone: the batch's ``mjx.Data`` rebuilt from its :class:`envs.mjx_warp.WarpData` and
MuJoCo-Warp's one RK4 ``step``, ``PointMazeWarp._physics``), ``mjx.step (RK4), Data
carried`` (the same physics with the batch's whole ``mjx.Data`` carried from step to step,
:func:`carried_physics_program`: what the rebuild costs) and the env step on MJX-JAX; the
line below the table gives what the physics leaves of the env step (the kinematic update,
the maze's collision, the reward), and the HLO counts are those of one iteration of the
``--steps`` loop (one env step). A line per batch size gives the MJX-JAX row's Newton solver
iterations along the timed roll-out (:func:`solver_iterations`): per copy, and for the batch,
whose vmapped solver loop runs as often as its slowest copy. ``--variant`` is FetchReach's
only.

Without ``warp-lang`` (no module ``warp`` to import) the MJX-Warp rows are skipped with a
message and the MJX-JAX row still runs.

Usage::

    python -m benchmarks.warp_step [--task FetchReach-v4|PointUMaze-v1] [--n 20 200 1350]
                                   [--steps 10] [--repeats 5] [--no-jax | --no-warp]
                                   [--variant KEY=VALUE[,KEY=VALUE] ...] [--json PATH]
                                   [--trace DIR]

    # the env step beside the same with a MJX-Warp call a substep, in the same run
    python -m benchmarks.warp_step --n 20 --no-jax --variant warp_calls=substep

    # a quick look on a CPU (warp-lang's CPU build; slow):
    python -m benchmarks.warp_step --n 4 --steps 2 --repeats 2

``--json PATH`` writes the rows, the HLO counts, the device and the versions
(:func:`benchmarks.bench.metadata`, warp-lang added). ``--trace DIR`` records one more call of
each row (not one of the timed ones) in ``jax.profiler.trace(DIR)``, annotated with the row
and ``N`` (open with TensorBoard's profile plugin or Perfetto), and prints (and puts in the
``--json`` file) each traced call's kernels per env step, their time and the GPU's idle time
between them (:mod:`benchmarks.trace_summary`).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import functools
import json
import re
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import envs  # (sets the XLA CPU flags before JAX starts)
from benchmarks.bench import _version, device_name, metadata
from envs.fetch_reach import N_SUBSTEPS
from envs.mjx_warp import WarpData, batch_data
from experiments.diagnose import parse_set

N_DEFAULT = (20, 200, 1350)
#: HLO opcodes counted by :func:`hlo_counts`.
KINDS = ("fusion", "copy", "custom-call", "while")
ROW_WARP = "env step (warp)"
ROW_STEP = f"{N_SUBSTEPS} x mjx.step"
ROW_FIX = f"{N_SUBSTEPS} x velocity fix"
ROW_KIN = f"{N_SUBSTEPS} x kinematics+com_pos"
ROW_JAX = "env step (mjx-jax)"
WARP_ROWS = (ROW_WARP, ROW_STEP, ROW_FIX, ROW_KIN)
ROW_RK4 = "mjx.step (RK4)"
#: PointUMaze's physics with the batch's whole ``mjx.Data`` carried from step to step.
ROW_RK4_CARRIED = "mjx.step (RK4), Data carried"
#: The tasks timed: FetchReach (20 substeps an env step) and PointUMaze (one RK4 step).
TASKS = ("FetchReach-v4", "PointUMaze-v1")
#: ``mjx.Data`` fields that the velocity fix sets and :class:`WarpData` leaves out.
VELOCITIES = ("cvel", "cdof_dot")


# --- HLO counting --------------------------------------------------------------------------
_INSTR = re.compile(r"^\s+(?:ROOT\s+)?%?([^\s=]+)\s*=\s*(.*)$")
_CALLED = re.compile(
    r"\b(body|condition|to_apply|calls|true_computation|false_computation)=%?([\w.\-]+)"
)
_BRANCHES = re.compile(r"\bbranch_computations=\{([^}]*)\}")
_TRIP = re.compile(r'"known_trip_count"\s*:\s*\{\s*"n"\s*:\s*"(\d+)"')
_TARGET = re.compile(r'custom_call_target="([^"]*)"')
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def _split_type(rest: str) -> tuple[str, str]:
    """``(type, remainder)`` of the text after ``=``: a tuple type up to its balanced ``)``
    (its elements may hold parentheses, e.g. TPU layouts), any other type up to a space."""
    if not rest.startswith("("):
        head, _, tail = rest.partition(" ")
        return head, tail
    depth = 0
    for i, ch in enumerate(rest):
        depth += (ch == "(") - (ch == ")")
        if depth == 0:
            return rest[: i + 1], rest[i + 1 :]
    raise ValueError(f"unbalanced tuple type in HLO line: {rest[:200]!r}")


def parse_hlo(text: str) -> tuple[dict[str, list[dict]], str | None]:
    """``({computation: [instruction, ...]}, entry name)`` of an HLO module's text.

    Each instruction is a dict: ``name``, ``opcode`` (the token before the first ``(`` after
    the result type), ``called`` (``[(attribute, computation), ...]``: ``body``,
    ``condition``, ``to_apply``, ``calls``, ``branch_computations``, ...), ``trip_count``
    (``known_trip_count`` of a ``while``, else ``None``), ``target`` (a custom-call's
    ``custom_call_target``) and ``op_name`` (its metadata). Computations are the
    unindented ``[ENTRY] %name (...) -> ... {`` blocks up to their ``}``; other lines
    (module header, stack-frame tables) are ignored.
    """
    comps: dict[str, list[dict]] = {}
    entry = None
    current: list[dict] | None = None
    for line in text.splitlines():
        if current is None:
            if line and not line[0].isspace() and line.rstrip().endswith("{") and "(" in line:
                head = line.split("(", 1)[0].split()
                is_entry = bool(head) and head[0] == "ENTRY"
                head = head[1:] if is_entry else head
                if not head:
                    continue
                name = head[0].lstrip("%")
                current = comps.setdefault(name, [])
                if is_entry:
                    entry = name
            continue
        if line.strip() == "}":
            current = None
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        _, rest = _split_type(m.group(2).strip())
        opcode = rest.strip().split("(", 1)[0].strip()
        bare = _STRING.sub('""', line)  # no attribute names inside strings (op_name, JSON)
        called = [(a, c) for a, c in _CALLED.findall(bare)]
        for group in _BRANCHES.findall(bare):
            called += [("branch_computations", c.strip().lstrip("%")) for c in group.split(",")]
        trip = _TRIP.search(line)
        target = _TARGET.search(line)
        op_name = _OP_NAME.search(line)
        current.append(
            {
                "name": m.group(1).lstrip("%"),
                "opcode": opcode,
                "called": [(a, c.lstrip("%")) for a, c in called if c],
                "trip_count": int(trip.group(1)) if trip else None,
                "target": target.group(1) if target else None,
                "op_name": op_name.group(1) if op_name else "",
            }
        )
    return comps, entry


def _runs(instr: dict) -> list[str]:
    """Computations whose instructions run as instructions of their own (not fused): loop
    bodies and conditions, conditional branches, ``call`` and async wrappers. A fusion's
    computation is one kernel, the fusion itself; a reducer or comparator (``to_apply`` of
    ``reduce``, ``sort``, ``scatter``, ...) runs inside its instruction."""
    out = []
    for attr, comp in instr["called"]:
        if attr == "to_apply" and instr["opcode"] != "call":
            continue
        if attr == "calls" and instr["opcode"] == "fusion":
            continue
        out.append(comp)
    return out


def _walk(comps: dict[str, list[dict]], name: str, seen: tuple[str, ...] = ()):
    """Every instruction that runs when computation ``name`` runs once (call sites expanded;
    each loop body once), in order."""
    if name in seen or name not in comps:
        return
    for instr in comps[name]:
        yield instr
        for comp in _runs(instr):
            yield from _walk(comps, comp, (*seen, name))


def _count(comps: dict[str, list[dict]], roots: Sequence[str]) -> dict[str, Any]:
    """Counts of :data:`KINDS` (and custom-call targets) over the computations ``roots``."""
    ops: collections.Counter = collections.Counter()
    targets: collections.Counter = collections.Counter()
    for root in roots:
        for instr in _walk(comps, root):
            ops[instr["opcode"]] += 1
            if instr["opcode"] == "custom-call":
                targets[instr["target"] or "?"] += 1
    return {k: ops[k] for k in KINDS} | {"custom_call_targets": dict(targets)}


def hlo_counts(text: str, trip_count: int = N_SUBSTEPS) -> dict[str, Any]:
    """Instructions by kind (:data:`KINDS`) in a compiled HLO module, overall and in one loop.

    ``overall``: every instruction that runs when the entry computation runs once, fused
    computations excluded (a fusion counts as one), each loop body and call site once (static
    counts, not multiplied by trip counts). ``loop``: the same for one iteration (body and
    condition) of the ``while`` with ``known_trip_count == trip_count`` that comes from JAX
    (its ``op_name`` ends in ``while``, as ``lax.scan`` and ``fori_loop`` name theirs; XLA's own
    loops, e.g. of a ``scatter``, are taken only if there is no other), the most deeply nested
    in JAX loops if several (``--steps 20`` gives the outer scan 20 iterations too), the largest
    if still several; ``None`` when there is none (XLA may unroll a loop). ``loops``: how many
    ``while`` instructions had that trip count. Each count dict also holds
    ``custom_call_targets`` (``{target: count}``).

    Raises:
      ValueError: the text has no ``ENTRY`` computation.
    """
    comps, entry = parse_hlo(text)
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")
    whiles = [i for i in _walk(comps, entry) if i["opcode"] == "while"]
    found = [i for i in whiles if i["trip_count"] == trip_count]

    def score(instr: dict) -> tuple[bool, int, int]:
        body = [c for a, c in instr["called"] if a in ("body", "condition")]
        size = sum(1 for _ in _walk(comps, body[0])) if body else 0
        name = instr["op_name"]
        return (name.rsplit("/", 1)[-1] == "while", name.count("/while/body"), size)

    loop = None
    if found:
        best = max(found, key=score)
        loop = _count(comps, [c for a, c in best["called"] if a in ("body", "condition")])
    return {"overall": _count(comps, [entry]), "loop": loop, "loops": len(found)}


# --- the timed programs -----------------------------------------------------------------------
def warp_missing() -> str | None:
    """Why the MJX-Warp rows cannot run here, or ``None`` when ``warp-lang`` is importable."""
    from envs.mujoco_c import warp_installed

    return None if warp_installed() else "warp-lang is not installed (no module 'warp')"


def _states(task, n: int, seed: int = 0):
    """``n`` copies of ``task.reset`` (a batch of Brax states)."""
    keys = jax.random.split(jax.random.key(seed), n)
    return jax.block_until_ready(jax.jit(jax.vmap(task.reset))(keys))


def env_step_program(task, n: int, steps: int, seed: int = 0) -> tuple[Callable, tuple]:
    """``(fn, args)``: ``steps`` batched env steps ``jax.vmap(task.step)`` of ``n`` copies in
    one ``lax.scan``, the actions (``(steps, n, 4)``, ``U(-1, 1)``) drawn beforehand."""
    states = _states(task, n, seed)
    actions = jax.random.uniform(
        jax.random.key(seed + 1), (steps, n, task.action_size), minval=-1.0, maxval=1.0
    )
    step = jax.vmap(task.step)

    def fn(states, actions):
        def body(s, a):
            return step(s, a), None

        return jax.lax.scan(body, states, actions)[0]

    return fn, (states, actions)


def solver_iterations(task, n: int, steps: int, seed: int = 0) -> dict[str, Any]:
    """The Newton solver's iterations along the roll-out that :func:`env_step_program` times
    (same states and actions), for a point maze on MJX's JAX physics: at each of the ``steps``
    env steps, :func:`envs.point_umaze.rk4_solver_iterations` of every copy from the batch's
    state before the step. ``mean``: per copy and RK4 stage; ``batch_max``: the mean over
    steps and stages of the most of any copy, what a vmapped ``while_loop`` runs (it iterates
    until every copy is done); ``max``; ``cap``: the model's ``opt.iterations``."""
    from envs.point_umaze import rk4_solver_iterations

    _, (states, actions) = env_step_program(task, n, steps, seed)
    count = jax.vmap(lambda d: rk4_solver_iterations(task.mjx_model, d))
    step = jax.vmap(task.step)

    def body(s, a):
        return step(s, a), count(s.pipeline_state)

    roll_out = jax.jit(lambda s, acts: jax.lax.scan(body, s, acts)[1])
    it = np.asarray(roll_out(states, actions))  # (steps, n, 4)
    return {
        "mean": float(it.mean()),
        "batch_max": float(it.max(axis=1).mean()),
        "max": int(it.max()),
        "cap": int(task.mj_model.opt.iterations),
    }


def physics_program(task, n: int, steps: int, seed: int = 0) -> tuple[Callable, tuple]:
    """``(fn, args)``: ``steps`` times, a point maze's physics alone (``task._physics``: the
    batch's ``mjx.Data`` rebuilt from its :class:`WarpData` and one MuJoCo-Warp RK4 ``step``)
    of ``n`` copies, from ``jax.vmap(task.reset)``'s states, in one ``lax.scan``."""
    w0 = _states(task, n, seed).pipeline_state
    physics = jax.vmap(task._physics)

    def fn(w):
        return jax.lax.scan(lambda w, _: (physics(w), None), w, None, length=steps)[0]

    return fn, (w0,)


def _shared_leaf(path: Any) -> bool:
    """Whether a leaf of a batch's ``mjx.Data`` is one that all its copies share (MJX-Warp's
    contact buffers, ``naconmax`` long, and their counters), not one copy's."""
    names = [getattr(k, "name", "") for k in path]
    return any(n.startswith("contact__") or n in ("nacon", "ncollision") for n in names)


def carried_physics_program(task, n: int, steps: int, seed: int = 0) -> tuple[Callable, tuple]:
    """``(fn, args)``: :func:`physics_program` with the batch's whole MJX-Warp ``mjx.Data``
    carried from one RK4 ``step`` to the next instead of rebuilt from the copies'
    :class:`WarpData` each step.

    The batch is built once, from ``jax.vmap(task.reset)``'s states (each copy's fields, the
    shared contact buffers sized for ``n``), and each iteration of the ``lax.scan`` is one
    ``jax.vmap(mjx.step)`` of it, the shared leaves unbatched (``in_axes``/``out_axes``
    ``None``), the contact counters zeroed as a rebuild does. MuJoCo-Warp then updates every
    buffer in place: no field is broadcast or copied per step. ``fn`` returns the carried
    ``WarpData`` fields (``tests/test_warp_step_bench.py`` compares them with the rebuilt
    run's).
    """
    from mujoco import mjx

    model = task.mjx_model
    w0 = _states(task, n, seed).pipeline_state
    shared = batch_data(task._warp_data1, n, task.warp_ncon)
    paths, treedef = jax.tree_util.tree_flatten_with_path(shared)
    axes = [None if _shared_leaf(p) else 0 for p, _ in paths]
    counters = [i for i, (p, _) in enumerate(paths) if p[-1].name in ("nacon", "ncollision")]

    def one(*leaves):
        return jax.tree_util.tree_leaves(
            mjx.step(model, jax.tree_util.tree_unflatten(treedef, leaves))
        )

    step = jax.vmap(one, in_axes=axes, out_axes=axes)

    state = {f.name for f in dataclasses.fields(WarpData)}

    def fn(w):
        full = []  # the batch, built once: the copies' state, the rest one copy's, broadcast
        for (p, x), a in zip(paths, axes):
            if len(p) == 1 and p[0].name in state:
                full.append(getattr(w, p[0].name))
            else:
                full.append(x if a is None else jnp.broadcast_to(x, (n, *x.shape)))

        def body(leaves, _):
            leaves = list(leaves)
            for i in counters:
                leaves[i] = jnp.zeros_like(leaves[i])
            return step(*leaves), None

        out = jax.lax.scan(body, full, None, length=steps)[0]
        return WarpData.of(jax.tree_util.tree_unflatten(treedef, list(out)))

    return fn, (w0,)


def substep_program(task, n: int, steps: int, part: str, seed: int = 0) -> tuple[Callable, tuple]:
    """``(fn, args)``: ``steps`` times, the ``n`` copies' ``mjx.Data`` rebuilt as the env step
    does and ``N_SUBSTEPS`` calls of one part of its substep in a ``lax.scan``.

    ``part``: ``"step"`` (``mjx.step``), ``"fix"`` (``task._warp_velocities``) or ``"kin"``
    (``mjx.com_pos(mjx.kinematics(...))``). ``args``: the reset states' :class:`WarpData`
    (leading axis ``n``) and zeros for ``VELOCITIES`` of the copies. The outer scan carries,
    beside the ``WarpData``, the ``VELOCITIES`` of the last substep, which the state leaves out:
    without them XLA drops the fix's JAX ``com_vel`` as dead code (in the env step they feed
    ``mjx.step``).
    """
    from mujoco import mjx

    m = task.mjx_model
    parts = {
        "step": lambda d: mjx.step(m, d),
        "fix": task._warp_velocities,
        "kin": lambda d: mjx.com_pos(m, mjx.kinematics(m, d)),
    }
    if part not in parts:
        raise ValueError(f"part must be one of {tuple(parts)}, got {part!r}")
    call = parts[part]
    w0 = _states(task, n, seed).pipeline_state
    d1 = task.warp_data(1)
    v0 = {k: jnp.zeros((n, *getattr(d1, k).shape), getattr(d1, k).dtype) for k in VELOCITIES}

    def fn(w, v):
        def body(carry, _):
            shared = task.warp_data(n)  # as FetchReach._warp_step_batch

            def one(w1: WarpData) -> tuple[WarpData, dict]:
                d, _ = jax.lax.scan(
                    lambda d, _: (call(d), None), w1.into(shared), None, length=N_SUBSTEPS
                )
                return WarpData.of(d), {k: getattr(d, k) for k in VELOCITIES}

            return jax.vmap(one)(carry[0]), None

        return jax.lax.scan(body, (w, v), None, length=steps)[0]

    return fn, (w0, v0)


def time_program(
    fn: Callable,
    args: tuple,
    repeats: int,
    trace_dir: str | None = None,
    label: str = "",
    trip_count: int = N_SUBSTEPS,
) -> dict[str, Any]:
    """Compile, warm up and time ``jax.jit(fn)(*args)``.

    Returns ``compile_s`` (lower + compile + the first call), ``run_s`` (median of
    ``repeats`` calls, ``block_until_ready``), ``runs_s`` (all of them) and ``hlo``
    (:func:`hlo_counts` of the compiled program, its loop the one of ``trip_count``
    iterations). With ``trace_dir``, one more call runs in
    ``jax.profiler.trace(trace_dir)`` under a ``TraceAnnotation(label)``.
    """
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    if trace_dir:
        with jax.profiler.trace(trace_dir), jax.profiler.TraceAnnotation(label):
            jax.block_until_ready(compiled(*args))
    return {
        "compile_s": compile_s,
        "run_s": statistics.median(times),
        "runs_s": times,
        "hlo": hlo_counts(compiled.as_text(), trip_count),
    }


def run(
    n_list: Sequence[int] = N_DEFAULT,
    steps: int = 10,
    repeats: int = 5,
    jax_rows: bool = True,
    trace_dir: str | None = None,
    log: Callable[[str], None] = print,
    variants: Sequence[dict[str, Any]] = (),
    task_id: str = "FetchReach-v4",
    warp_rows: bool = True,
) -> tuple[list[dict], list[str]]:
    """All rows (see the module docstring): ``(rows, skipped)``, ``skipped`` the messages of
    rows that could not run (no ``warp-lang``: the MJX-Warp rows).

    Each row: ``row``, ``n``, ``steps``, ``repeats``, ``physics``, ``compile_s``, ``run_s``,
    ``runs_s``, ``ms_per_env_step`` (a call over ``steps``), ``ms_per_substep`` (rows 2-4),
    ``env_steps_per_s`` (rows 1 and 5), ``pct_of_warp_step`` and ``hlo``. ``log`` gets one
    line per row as it is done. Each of ``variants`` (FetchReach options, e.g.
    ``{"warp_calls": "step"}``) adds an env step row on MJX-Warp with those options, after
    row 1, named ``env step (warp, KEY=VALUE ...)``. ``task_id``: one of :data:`TASKS`; for
    PointUMaze the rows are ``ROW_WARP``, ``ROW_RK4``, ``ROW_RK4_CARRIED`` and ``ROW_JAX``
    (module docstring). ``warp_rows=False`` leaves the MJX-Warp rows out (the MJX-JAX row
    alone, whether or not ``warp-lang`` is installed).

    Raises:
      ValueError: a batch size, ``steps`` or ``repeats`` below 1, an unknown task,
        ``variants`` for a task other than FetchReach or without the MJX-Warp rows, or no
        rows at all (``jax_rows`` and ``warp_rows`` both false).
    """
    if task_id not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task_id!r}")
    if variants and task_id != "FetchReach-v4":
        raise ValueError(f"variants are FetchReach options; {task_id} takes none")
    if variants and not warp_rows:
        raise ValueError("variants are MJX-Warp env step rows; warp_rows=False leaves them out")
    if not (jax_rows or warp_rows):
        raise ValueError("nothing to time: jax_rows and warp_rows are both false")
    maze = task_id != "FetchReach-v4"
    trip = steps if maze else N_SUBSTEPS
    if not n_list or min(n_list) < 1:
        raise ValueError(f"batch sizes must be >= 1, got {list(n_list)}")
    if steps < 1 or repeats < 1:
        raise ValueError(f"steps and repeats must be >= 1, got steps={steps}, repeats={repeats}")
    skipped = []
    missing = warp_missing() if warp_rows else None
    warp_task, variant_tasks = None, []
    names = (ROW_WARP, ROW_RK4, ROW_RK4_CARRIED) if maze else WARP_ROWS
    if missing:
        skipped.append(f"skipped the MJX-Warp rows ({', '.join(names)}): {missing}")
        log(skipped[-1])
    elif warp_rows:
        warp_task = envs.make(task_id, physics="warp")
        variant_tasks = [
            (variant_row(v), envs.make(task_id, physics="warp", **v)) for v in variants
        ]
    jax_task = envs.make(task_id, physics="mjx") if jax_rows else None
    rows: list[dict] = []
    for n in n_list:
        programs: list[tuple[str, str, Callable[[], tuple[Callable, tuple]]]] = []
        if warp_task is not None and maze:
            programs += [
                (ROW_WARP, "warp", functools.partial(env_step_program, warp_task, n, steps)),
                (ROW_RK4, "warp", functools.partial(physics_program, warp_task, n, steps)),
                (
                    ROW_RK4_CARRIED,
                    "warp",
                    functools.partial(carried_physics_program, warp_task, n, steps),
                ),
            ]
        elif warp_task is not None:
            sub = functools.partial(substep_program, warp_task, n, steps)
            programs += [
                (ROW_WARP, "warp", functools.partial(env_step_program, warp_task, n, steps)),
                *(
                    (name, "warp", functools.partial(env_step_program, task, n, steps))
                    for name, task in variant_tasks
                ),
                (ROW_STEP, "warp", functools.partial(sub, "step")),
                (ROW_FIX, "warp", functools.partial(sub, "fix")),
                (ROW_KIN, "warp", functools.partial(sub, "kin")),
            ]
        if jax_task is not None:
            programs.append(
                (ROW_JAX, "mjx", functools.partial(env_step_program, jax_task, n, steps))
            )
        warp_ms = None
        for name, physics, build in programs:
            fn, args = build()
            t = time_program(fn, args, repeats, trace_dir, f"{name} N={n}", trip)
            ms = 1e3 * t["run_s"] / steps
            row = {"row": name, "n": n, "steps": steps, "repeats": repeats, "physics": physics}
            row["task"] = task_id
            row |= {k: t[k] for k in ("compile_s", "run_s", "runs_s")}
            row["ms_per_env_step"] = ms
            row["ms_per_substep"] = ms / N_SUBSTEPS if name in WARP_ROWS[1:] else None
            row["env_steps_per_s"] = n * steps / t["run_s"] if "env step" in name else None
            warp_ms = ms if name == ROW_WARP else warp_ms
            row["pct_of_warp_step"] = 100.0 * ms / warp_ms if warp_ms else None
            row["hlo"] = t["hlo"]
            if maze and name == ROW_JAX:
                row["solver_iterations"] = solver_iterations(jax_task, n, steps)
            rows.append(row)
            log(f"  done: {name:26s} N={n:<6d} {ms:10.3f} ms/env step")
    return rows, skipped


def variant_row(options: dict[str, Any]) -> str:
    """The row name of an env step with FetchReach ``options``: ``env step (warp, k=v ...)``."""
    return f"env step (warp, {' '.join(f'{k}={v}' for k, v in options.items())})"


#: The row of FetchReach's env step with a MJX-Warp call a substep (``--variant
#: warp_calls=substep``), the step whose parts rows 2-4 time.
ROW_SUBSTEP = variant_row({"warp_calls": "substep"})


def parse_variant(text: str) -> dict[str, Any]:
    """``"KEY=VALUE[,KEY=VALUE]"`` (``--variant``) as a dict of FetchReach options, values read
    as :func:`experiments.diagnose.parse_set` reads them (JSON where it parses, else the text).

    Raises:
      argparse.ArgumentTypeError: a part without ``=`` or with an empty key or value.
    """
    pairs = [part.strip().partition("=") for part in text.split(",")]
    if any(not eq or not key.strip() or not value.strip() for key, eq, value in pairs):
        raise argparse.ArgumentTypeError(
            f"expected KEY=VALUE[,KEY=VALUE], e.g. warp_calls=step, got {text!r}"
        )
    return parse_set([f"{key.strip()}={value.strip()}" for key, _, value in pairs])


def rest_of_step(rows: Sequence[dict], n: int) -> float | None:
    """ms per env step that the physics rows leave of the MJX-Warp env step at batch size
    ``n`` (``None`` without them): FetchReach's env step with a MJX-Warp call a substep (the
    row of ``--variant warp_calls=substep``, :data:`ROW_SUBSTEP`, whose parts rows 2-4 time) less
    rows 2 and 3 (the mocap update, the last kinematics, the observation, the rebuild, the
    loop); a point maze's env step less
    ``ROW_RK4`` (the kinematic update, the collision, the reward, the loop)."""
    by = {r["row"]: r["ms_per_env_step"] for r in rows if r["n"] == n}
    if all(k in by for k in (ROW_SUBSTEP, ROW_STEP, ROW_FIX)):
        return by[ROW_SUBSTEP] - by[ROW_STEP] - by[ROW_FIX]
    if all(k in by for k in (ROW_WARP, ROW_RK4)):
        return by[ROW_WARP] - by[ROW_RK4]
    return None


def _fmt(x: float | None, spec: str, width: int) -> str:
    return f"{x:{width}{spec}}" if x is not None else f"{'-':>{width}s}"


def table(rows: Sequence[dict]) -> str:
    """The timing table and the HLO-count table of ``rows``, as text."""
    w = max([26, *(len(r["row"]) for r in rows)])  # the row names' column
    head = (
        f"{'row':{w}s} {'N':>6s} {'compile s':>9s} {'ms/env step':>11s} {'ms/substep':>10s} "
        f"{'% warp step':>11s} {'env steps/s':>11s}"
    )
    lines = [head]
    maze = bool(rows) and rows[0].get("task", TASKS[0]) != TASKS[0]
    for n in dict.fromkeys(r["n"] for r in rows):
        for r in (r for r in rows if r["n"] == n):
            lines.append(
                f"{r['row']:{w}s} {n:6d} {r['compile_s']:9.2f} {r['ms_per_env_step']:11.4g} "
                f"{_fmt(r['ms_per_substep'], '.4g', 10)} {_fmt(r['pct_of_warp_step'], '.1f', 11)} "
                f"{_fmt(r['env_steps_per_s'], '.4g', 11)}"
            )
        for r in (r for r in rows if r["n"] == n and r.get("solver_iterations")):
            it = r["solver_iterations"]
            lines.append(
                f"  N={n}: {r['row']}: Newton iterations a RK4 stage {it['mean']:.2f} per copy, "
                f"{it['batch_max']:.2f} for the batch (the most of any copy), max {it['max']} "
                f"of {it['cap']}"
            )
        rest = rest_of_step(rows, n)
        if rest is not None:
            base = ROW_WARP if maze else ROW_SUBSTEP
            warp = next(r["ms_per_env_step"] for r in rows if r["n"] == n and r["row"] == base)
            what = (
                "env step - mjx.step: kinematic update, collision, reward, loop"
                if maze
                else f"{base} - rows 2 and 3: mocap, last kinematics, obs, rebuild, loop"
            )
            lines.append(
                f"  N={n}: rest of the warp env step ({what}) {rest:.4g} ms "
                f"({100 * rest / warp:.1f} %)"
            )
    loop = "the env-step loop" if maze else f"the {N_SUBSTEPS}-substep loop"
    lines += [
        "",
        f"HLO instructions of each compiled program, in one iteration of {loop} and in the "
        "whole program (static counts):",
    ]
    kinds = "".join(f" {k:>11s}" for k in KINDS)
    lines.append(f"{'row':{w}s} {'N':>6s} {'where':>7s}{kinds}")
    for r in rows:
        for where in ("loop", "overall"):
            c = r["hlo"][where]
            cells = "".join(f" {c[k]:11d}" for k in KINDS) if c else "  (no such loop found)"
            lines.append(f"{r['row']:{w}s} {r['n']:6d} {where:>7s}{cells}")
    return "\n".join(lines)


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def parser() -> argparse.ArgumentParser:
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.warp_step", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--task", choices=TASKS, default=TASKS[0], help="the task whose step is timed")
    ap.add_argument(
        "--n",
        type=_positive_int,
        nargs="+",
        default=list(N_DEFAULT),
        help="batch sizes (copies stepped together)",
    )
    ap.add_argument("--steps", type=_positive_int, default=10, help="env steps per timed call")
    ap.add_argument("--repeats", type=_positive_int, default=5, help="timed calls (median)")
    ap.add_argument("--no-jax", action="store_true", help="skip the MJX-JAX env step row")
    ap.add_argument(
        "--no-warp", action="store_true", help="skip the MJX-Warp rows (the MJX-JAX row alone)"
    )
    ap.add_argument(
        "--variant",
        type=parse_variant,
        action="append",
        default=[],
        metavar="KEY=VALUE[,KEY=VALUE]",
        help="one more MJX-Warp env step row with these FetchReach options "
        "(e.g. warp_calls=step; repeatable)",
    )
    ap.add_argument("--json", default=None, metavar="PATH", help="write rows, device, versions")
    ap.add_argument("--trace", default=None, metavar="DIR", help="jax.profiler trace directory")
    return ap


def main(argv: Sequence[str] | None = None) -> list[dict]:
    """Run :func:`run` from the command line, print :func:`table`, write ``--json``.

    Raises:
      SystemExit: bad arguments (status 2), or nothing to time (no ``warp-lang`` and
        ``--no-jax``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = parser()
    args = ap.parse_args(argv)
    if args.variant and args.task != TASKS[0]:
        ap.error(f"--variant takes FetchReach options; {args.task} has none")
    if args.no_warp and (args.no_jax or args.variant):
        ap.error("--no-warp leaves the MJX-JAX row alone: not with --no-jax or --variant")
    missing = warp_missing()
    if missing and args.no_jax:
        raise SystemExit(f"warp_step: nothing to time: {missing}, and --no-jax")
    device = device_name()
    print(f"device: {device}; warp-lang {_version('warp-lang') or 'not installed'}", flush=True)
    rows, skipped = run(
        args.n,
        args.steps,
        args.repeats,
        jax_rows=not args.no_jax,
        trace_dir=args.trace,
        log=lambda s: print(s, flush=True),
        variants=args.variant,
        task_id=args.task,
        warp_rows=not args.no_warp,
    )
    print()
    print(table(rows))
    for line in skipped:
        print(line)
    traced = None
    if args.trace:
        from benchmarks import trace_summary

        traced = trace_summary.summarize_dir(args.trace, per=args.steps)
        print(f"\ntraced calls, per env step ({args.steps} a call):")
        print(trace_summary.table(traced, per=args.steps))
    if args.json:
        meta = metadata(argv, quick=False)
        meta["command"] = "python -m benchmarks.warp_step " + " ".join(argv)
        meta["versions"]["warp-lang"] = _version("warp-lang")
        out = {"metadata": meta, "device": device, "skipped": skipped, "rows": rows}
        out["rest_of_warp_step_ms"] = {n: rest_of_step(rows, n) for n in args.n}
        if traced is not None:
            out["trace_per_env_step"] = traced
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1, default=str) + "\n")
        print(f"wrote {args.json}")
    return rows


if __name__ == "__main__":
    main()
