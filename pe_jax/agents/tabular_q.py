"""Goal-conditioned tabular Q-learning: ``init / act / update`` as pure functions.

The table is ``Q[s, g, a]`` with ``s`` the state index (``cell · n_dirs + dir``), ``g`` the goal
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
    """The zero table ``Q[s, g, a]``, float32 ``(n_states, n_goals, n_actions)``."""
    return jnp.zeros((n_states, n_goals, n_actions), jnp.float32)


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
    q: jax.Array  # (n_states, n_goals, n_actions) float32


class _Schedule(NamedTuple):
    """Lanes packed into ``width`` parallel slots, each slot running its lanes in turn."""

    lane: jax.Array  # (width, M) int32 lane id (J = the empty dummy lane)
    start: jax.Array  # (width, M) int32 first iteration of each lane in its slot
    total: jax.Array  # (width,) int32 iterations of each slot


def pack_lanes(lanes: SweepLanes, width: int) -> _Schedule:
    """Pack the lanes into ``width`` slots (lanes with the most work first, snake order).

    A lane's work is ``repeats · (t_end + 1)`` updates. Lanes are sorted by decreasing work and
    dealt to the slots in snake order (0..W-1, W-1..0, ...), so within a slot the work is
    non-increasing and the empty lanes come last.
    """
    j = lanes.goal.shape[0]
    m = -(-j // width)
    work = lanes.repeats * (lanes.t_end + 1)
    order = jnp.argsort(-work, stable=True).astype(jnp.int32)
    order = jnp.concatenate([order, jnp.full((m * width - j,), j, jnp.int32)])
    work_pad = jnp.concatenate([work, jnp.zeros((1,), work.dtype)])
    p = jnp.arange(m * width)
    rnd, pos = p // width, p % width
    slot = jnp.where(rnd % 2 == 0, pos, width - 1 - pos)
    lane = jnp.zeros((width, m), jnp.int32).at[slot, rnd].set(order)
    w = work_pad[lane]
    start = (jnp.cumsum(w, axis=1) - w).astype(jnp.int32)
    return _Schedule(lane=lane, start=start, total=jnp.sum(w, axis=1).astype(jnp.int32))


def sweep(
    q: jax.Array,
    tr: Transitions,
    lanes: SweepLanes,
    alpha: jax.Array,
    gamma: jax.Array,
    width: int = 16,
) -> jax.Array:
    """Run the Q-learning sweeps of ``lanes`` over ``tr`` (see the module docstring).

    The lanes are packed into ``width`` (static) parallel slots (:func:`pack_lanes`); a slot
    runs its lanes one after another, each lane its ``repeats`` sweeps over
    ``t = 0..t_end``. Slots hold distinct goals, so the result equals running all sweeps
    sequentially; the loop takes ``max_slot Σ repeats (t_end + 1)`` iterations. ``width``
    changes the speed only.

    Returns:
      the updated table.
    """
    j = lanes.goal.shape[0]
    width = max(1, min(width, j))
    sched = pack_lanes(lanes, width)
    # Packed operands: one gather per iteration for each of schedule, lane, transition.
    sched_ls = jnp.stack([sched.lane, sched.start], axis=-1)  # (W, M, 2)
    lane_gl = jnp.stack(
        [
            jnp.concatenate([lanes.goal, jnp.zeros((1,), jnp.int32)]),
            jnp.concatenate([lanes.t_end + 1, jnp.ones((1,), jnp.int32)]),
        ],
        axis=-1,
    ).astype(jnp.int32)  # (J + 1, 2) goal, length
    tr_p = jnp.stack(
        [tr.s_tm1, tr.a_tm1, tr.s_t, tr.cell_t, tr.terminal_t.astype(jnp.int32)], axis=-1
    ).astype(jnp.int32)  # (L, 5)
    consts = (
        tr_p,
        sched_ls,
        sched.start[:, 1:],
        sched.total,
        lane_gl,
        jnp.asarray(alpha, jnp.float32),
        jnp.asarray(gamma, jnp.float32),
    )

    def cond(cs, c):
        return c.i < jnp.max(cs[3])

    def body(cs, c, active):
        tr_p, sched_ls, later_starts, total, lane_gl, alpha, gamma = cs
        m = jnp.sum(later_starts <= c.i, axis=1)  # (W,) current lane of each slot
        ls = jnp.take_along_axis(sched_ls, m[:, None, None], axis=1)[:, 0]  # (W, 2)
        gl = lane_gl[ls[:, 0]]  # (W, 2)
        goal = gl[:, 0]
        t = (c.i - ls[:, 1]) % gl[:, 1]  # (W,)
        on = active & (c.i < total)  # (W,)
        x = tr_p[t]  # (W, 5)
        s_tm1, a_tm1, s_t = x[:, 0], x[:, 1], x[:, 2]
        r_t = (x[:, 3] == goal).astype(jnp.float32)
        done = (x[:, 3] == goal) | (x[:, 4] > 0)
        discount_t = gamma * (1.0 - done.astype(jnp.float32))
        rows = c.q[jnp.stack([s_tm1, s_t], axis=1), goal[:, None]]  # (W, 2, n_actions)
        q_tm1 = jnp.take_along_axis(rows[:, 0], a_tm1[:, None], axis=1)[:, 0]
        delta = alpha * (q_learning_target(r_t, discount_t, rows[:, 1]) - q_tm1)
        q_new = c.q.at[s_tm1, goal, a_tm1].add(jnp.where(on, delta, 0.0))
        return _SweepCarry(i=c.i + active.astype(jnp.int32), q=q_new)

    out = masked_while(cond, body, _SweepCarry(i=jnp.int32(0), q=q), consts)
    return out.q
