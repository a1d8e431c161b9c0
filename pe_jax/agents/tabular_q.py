"""Goal-conditioned tabular Q-learning: ``init / act / update`` as pure functions.

The table is ``Q[g, s, a]`` (goal-major, so one goal's slice is contiguous and a sweep stays in
cache) with ``s`` the state index (``cell · n_dirs + dir``), ``g`` the goal
cell and ``a`` the action; float32, zeros at start (PROTOCOL §2).

Update (paper, Eq. 1; PROTOCOL §2, RA), one chronological sweep over a trajectory prefix for a
goal ``g``::

    Q(s_{t-1}, g, a_{t-1}) += α [r_t + γ (1 - d_t) max_a' Q(s_t, g, a') - Q(s_{t-1}, g, a_{t-1})]

with ``r_t = 1[cell(s_t) = g]`` and ``d_t = r_t ∨ terminal_t`` (no bootstrap after reaching
the goal or a terminal tile), for ``t = 0 .. t_end``. A sweep for goal ``g`` reads and writes
only the slice ``Q[:, g, :]``, so sweeps for *different* goals commute: :func:`sweep` runs one
lane per distinct goal in parallel (vectorised) and repeats within a lane sequentially, which
equals running the sweeps one after another (the NumPy reference in the tests does that).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap


class Transitions(NamedTuple):
    """One fixed-length rollout (``L = go_limit + max_pe_len`` steps; padding has phase 0)."""

    s_tm1: jax.Array  # (L,) int32 state index before the step
    a_tm1: jax.Array  # (L,) int32 action
    s_t: jax.Array  # (L,) int32 state index after the step
    cell_t: jax.Array  # (L,) int32 cell after the step
    terminal_t: jax.Array  # (L,) bool, the step entered a terminal tile
    phase: jax.Array  # (L,) int32, 0 pad / 1 go / 2 post-exploration


class SweepLanes(NamedTuple):
    """Sweeps to run: lane ``k`` sweeps goal ``goal[k]`` over ``t = 0..t_end[k]``,
    ``repeats[k]`` times in a row (0: lane unused). Goals of used lanes are distinct."""

    goal: jax.Array  # (J,) int32 goal cell
    t_end: jax.Array  # (J,) int32 last transition swept (inclusive)
    repeats: jax.Array  # (J,) int32


def init(n_states: int, n_goals: int, n_actions: int) -> jax.Array:
    """The zero table ``Q[g, s, a]``, float32 ``(n_goals, n_states, n_actions)``."""
    return jnp.zeros((n_goals, n_states, n_actions), jnp.float32)


def greedy(key: jax.Array, q_row: jax.Array, tie_break: str = "random") -> jax.Array:
    """``argmax_a q_row[a]``; ties broken uniformly at random (``"random"``) or to the lowest
    index (``"first"``). ``q_row`` is ``(n_actions,)``."""
    if tie_break == "first":
        return jnp.argmax(q_row).astype(jnp.int32)
    best = q_row == jnp.max(q_row)
    u = jax.random.uniform(key, q_row.shape)
    return jnp.argmax(jnp.where(best, u, -1.0)).astype(jnp.int32)


def eps_greedy(
    key: jax.Array, q_row: jax.Array, eps: jax.Array, tie_break: str = "random"
) -> jax.Array:
    """ε-greedy: a uniform random action with probability ``ε``, else :func:`greedy`."""
    k_explore, k_rand, k_tie = jax.random.split(key, 3)
    a_rand = jax.random.randint(k_rand, (), 0, q_row.shape[-1], jnp.int32)
    explore = jax.random.uniform(k_explore) < eps
    return jnp.where(explore, a_rand, greedy(k_tie, q_row, tie_break))


def greedy_u(q_row: jax.Array, u_tie: jax.Array, tie_break: str = "random") -> jax.Array:
    """:func:`greedy` from one given uniform ``u_tie``: among the ``m`` tied maximal actions
    (in index order) the ``floor(u_tie · m)``-th, i.e. uniform over the ties."""
    if tie_break == "first":
        return jnp.argmax(q_row).astype(jnp.int32)
    best = q_row == jnp.max(q_row)
    m = jnp.sum(best)
    k = jnp.minimum((u_tie * m).astype(jnp.int32), m - 1)
    return jnp.argmax(best & (jnp.cumsum(best) == k + 1)).astype(jnp.int32)


def eps_greedy_u(
    q_row: jax.Array,
    eps: jax.Array,
    u_explore: jax.Array,
    u_action: jax.Array,
    u_tie: jax.Array,
    tie_break: str = "random",
) -> jax.Array:
    """:func:`eps_greedy` from given uniforms: explore if ``u_explore < ε``, then the action
    ``floor(u_action · n_actions)``; else :func:`greedy_u` with ``u_tie``."""
    n = q_row.shape[-1]
    a_rand = jnp.minimum((u_action * n).astype(jnp.int32), n - 1)
    return jnp.where(u_explore < eps, a_rand, greedy_u(q_row, u_tie, tie_break))


def q_learning_target(r_t: jax.Array, discount_t: jax.Array, q_t: jax.Array) -> jax.Array:
    """``r_t + discount_t · max_a q_t[a]`` (``q_t`` ``(..., n_actions)``)."""
    return r_t + discount_t * jnp.max(q_t, axis=-1)


def masked_while(
    cond_fun: Callable[[Any, Any], jax.Array],
    body_fun: Callable[[Any, Any, jax.Array], Any],
    init_val: Any,
    consts: Any = (),
) -> Any:
    """``while cond_fun(consts, c): c = body_fun(consts, c, True)``, vmap-friendly.

    ``lax.while_loop`` under ``vmap`` with a batched predicate selects the *whole* carry
    between old and new every iteration; with a Q-table in the carry that copies megabytes per
    step. Here, under ``vmap``, the loop runs until every batch member is done and calls
    ``body_fun(consts, c, active)`` with each member's flag: the body itself must leave its
    carry unchanged where ``active`` is false (masking its writes), and no select is done.
    Nested ``vmap`` is handled recursively. All arrays the functions use must come in through
    ``init_val`` or ``consts`` (no closed-over tracers).
    """

    @custom_vmap
    def loop(consts, carry):
        return lax.while_loop(
            lambda c: cond_fun(consts, c),
            lambda c: body_fun(consts, c, jnp.bool_(True)),
            carry,
        )

    @loop.def_vmap
    def _rule(axis_size, in_batched, consts, carry):
        def bcast(x, b):
            return x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))

        consts = jax.tree.map(bcast, consts, in_batched[0])
        carry = jax.tree.map(bcast, carry, in_batched[1])

        def bcond(cs, c):
            return jnp.any(jax.vmap(cond_fun)(cs, c))

        def bbody(cs, c, active):
            act = jax.vmap(cond_fun)(cs, c) & active
            return jax.vmap(body_fun)(cs, c, act)

        out = masked_while(bcond, bbody, carry, consts)
        return out, jax.tree.map(lambda _: True, out)

    return loop(consts, init_val)


class _SweepCarry(NamedTuple):
    i: jax.Array  # () int32 iteration
    q: jax.Array  # (n_goals, n_states, n_actions) float32


class _Schedule(NamedTuple):
    """Lanes packed into ``width`` parallel slots, each slot running its lanes in turn."""

    lane: jax.Array  # (width, M) int32 lane id (J = the empty dummy lane)
    start: jax.Array  # (width, M) int32 first iteration of each lane in its slot
    total: jax.Array  # (width,) int32 iterations of each slot


class SweepPlan(NamedTuple):
    """Everything a (possibly interrupted) sweep needs, packed for one gather per iteration."""

    tr_p: jax.Array  # (L, 5) int32: s_tm1, a_tm1, s_t, cell_t, terminal_t
    sched_ls: jax.Array  # (W, M, 2) int32: lane id, first iteration in the slot
    later_starts: jax.Array  # (W, M - 1) int32: first iterations of the 2nd.. lanes
    total: jax.Array  # (W,) int32 iterations of each slot
    lane_gl: jax.Array  # (J + 1, 2) int32: goal, t_end + 1 (row J: empty dummy lane)


def pack_lanes(lanes: SweepLanes, width: int) -> _Schedule:
    """Pack the lanes into ``width`` slots: the lane with the most work alone in slot 0, the
    other used lanes dealt in order to slots ``1..width-1`` (all to slot 0 if ``width == 1``).

    A lane's work is ``repeats · (t_end + 1)`` updates; a slot runs its lanes one after
    another, unused positions (the dummy lane ``J``, no work) at the end.
    """
    j = lanes.goal.shape[0]
    work = lanes.repeats * (lanes.t_end + 1)
    used = work > 0
    lane_id = jnp.arange(j, dtype=jnp.int32)
    if width == 1:
        m = j
        rank = jnp.cumsum(used) - 1
        slot = jnp.zeros((j,), jnp.int32)
        pos = rank
    else:
        m = -(-j // (width - 1))
        heavy = jnp.argmax(work)
        rest = used & (lane_id != heavy)
        rank = jnp.cumsum(rest) - 1
        slot = jnp.where(lane_id == heavy, 0, 1 + rank % (width - 1))
        pos = jnp.where(lane_id == heavy, 0, rank // (width - 1))
    ok = used
    slot = jnp.where(ok, slot, width)  # out of range: dropped
    lane = jnp.full((width, m), j, jnp.int32).at[slot, pos].set(lane_id, mode="drop")
    work_pad = jnp.concatenate([work, jnp.zeros((1,), work.dtype)])
    w = work_pad[lane]
    start = (jnp.cumsum(w, axis=1) - w).astype(jnp.int32)
    return _Schedule(lane=lane, start=start, total=jnp.sum(w, axis=1).astype(jnp.int32))


def make_plan(tr: Transitions, lanes: SweepLanes, width: int = 16) -> SweepPlan:
    """Pack ``tr`` and ``lanes`` into a :class:`SweepPlan` with ``width`` (static) slots."""
    j = lanes.goal.shape[0]
    width = max(1, min(width, j))
    sched = pack_lanes(lanes, width)
    lane_gl = jnp.stack(
        [
            jnp.concatenate([lanes.goal, jnp.zeros((1,), jnp.int32)]),
            jnp.concatenate([lanes.t_end + 1, jnp.ones((1,), jnp.int32)]),
        ],
        axis=-1,
    ).astype(jnp.int32)
    tr_p = jnp.stack(
        [tr.s_tm1, tr.a_tm1, tr.s_t, tr.cell_t, tr.terminal_t.astype(jnp.int32)], axis=-1
    ).astype(jnp.int32)
    return SweepPlan(
        tr_p=tr_p,
        sched_ls=jnp.stack([sched.lane, sched.start], axis=-1),
        later_starts=sched.start[:, 1:],
        total=sched.total,
        lane_gl=lane_gl,
    )


def plan_iterations(plan: SweepPlan) -> jax.Array:
    """Iterations the whole plan takes, ``max_slot total``."""
    return jnp.max(plan.total)


def sweep_steps(
    q: jax.Array,
    plan: SweepPlan,
    i0: jax.Array,
    stop: jax.Array,
    active: jax.Array,
    alpha: jax.Array,
    gamma: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Run iterations ``i0 .. min(stop, plan_iterations) - 1`` of ``plan`` (none if not
    ``active``); returns ``(q, i)``. Splitting a plan over several calls gives the same table
    as one call.

    Iteration ``i`` of slot ``w``: its current lane ``k`` (the last whose first iteration is
    ``<= i``) updates transition ``t = (i - start_k) mod (t_end_k + 1)`` for goal ``g_k`` (the
    update of the module docstring), while ``i < total_w``.
    """
    consts = (
        plan,
        jnp.minimum(jnp.asarray(stop, jnp.int32), plan_iterations(plan)),
        jnp.asarray(active, bool),
        jnp.asarray(alpha, jnp.float32),
        jnp.asarray(gamma, jnp.float32),
    )

    def cond(cs, c):
        return cs[2] & (c.i < cs[1])

    def body(cs, c, on_loop):
        plan, _, _, alpha, gamma = cs
        m = jnp.sum(plan.later_starts <= c.i, axis=1)  # (W,) current lane of each slot
        ls = jnp.take_along_axis(plan.sched_ls, m[:, None, None], axis=1)[:, 0]  # (W, 2)
        gl = plan.lane_gl[ls[:, 0]]  # (W, 2)
        goal = gl[:, 0]
        t = (c.i - ls[:, 1]) % gl[:, 1]  # (W,)
        on = on_loop & (c.i < plan.total)  # (W,)
        x = plan.tr_p[t]  # (W, 5)
        s_tm1, a_tm1, s_t = x[:, 0], x[:, 1], x[:, 2]
        hit = x[:, 3] == goal
        r_t = hit.astype(jnp.float32)
        discount_t = gamma * (1.0 - (hit | (x[:, 4] > 0)).astype(jnp.float32))
        rows = c.q[goal[:, None], jnp.stack([s_tm1, s_t], axis=1)]  # (W, 2, n_actions)
        q_tm1 = jnp.take_along_axis(rows[:, 0], a_tm1[:, None], axis=1)[:, 0]
        delta = alpha * (q_learning_target(r_t, discount_t, rows[:, 1]) - q_tm1)
        q_new = c.q.at[goal, s_tm1, a_tm1].add(jnp.where(on, delta, 0.0))
        return _SweepCarry(i=c.i + on_loop.astype(jnp.int32), q=q_new)

    out = masked_while(cond, body, _SweepCarry(i=jnp.asarray(i0, jnp.int32), q=q), consts)
    return out.q, out.i


def sweep(
    q: jax.Array,
    tr: Transitions,
    lanes: SweepLanes,
    alpha: jax.Array,
    gamma: jax.Array,
    width: int = 16,
) -> jax.Array:
    """Run all Q-learning sweeps of ``lanes`` over ``tr`` (see the module docstring).

    The lanes are packed into ``width`` (static) parallel slots (:func:`pack_lanes`); a slot
    runs its lanes one after another, each lane its ``repeats`` sweeps over
    ``t = 0..t_end``. Slots hold distinct goals, so the result equals running all sweeps
    sequentially; the loop takes ``max_slot Σ repeats (t_end + 1)`` iterations. ``width``
    changes the speed only.

    Returns:
      the updated table.
    """
    plan = make_plan(tr, lanes, width)
    q, _ = sweep_steps(q, plan, 0, plan_iterations(plan), True, alpha, gamma)
    return q
