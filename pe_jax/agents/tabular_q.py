"""Goal-conditioned tabular Q-learning: ``init / act / update`` as pure functions.

The table is ``Q[g, s, a]`` (goal-major, so one goal's slice is contiguous and a sweep stays in
cache) with ``s`` the state index (``cell · n_dirs + dir``), ``g`` the goal
cell and ``a`` the action; float32, zeros at start (replication §2).

Update (paper, Eq. 1; replication §2, RA), one chronological sweep over a trajectory prefix for a
goal ``g``::

    Q(s_{t-1}, g, a_{t-1}) += α [r_t + γ (1 - d_t) max_a' Q(s_t, g, a') - Q(s_{t-1}, g, a_{t-1})]

with ``r_t = 1[cell(s_t) = g]`` and ``d_t = r_t ∨ terminal_t`` (no bootstrap after reaching
the goal or a terminal tile), for ``t = 0 .. t_end``. A sweep for goal ``g`` reads and writes
only the slice ``Q[g]``, so sweeps for *different* goals commute: :func:`sweep` runs one
lane per distinct goal in parallel (vectorised) and repeats within a lane sequentially, which
equals running the sweeps one after another (the NumPy reference in the tests does that).

Within one sweep, consecutive updates that do not depend on each other run together
(:func:`sweep_blocks`): update ``t`` reads ``Q(s_{t-1}, g, a_{t-1})`` and the row
``Q(s_t, g, ·)`` and writes ``Q(s_{t-1}, g, a_{t-1})``. A *block* is a run of consecutive
updates ``t_0 .. t_1`` in which no update writes what a later one of the block reads
(``s_{u-1} ≠ s_t`` and ``(s_{u-1}, a_{u-1}) ≠ (s_{t-1}, a_{t-1})`` for ``u < t`` in the
block); all updates of a block read their values before any writes them, which is what the
chronological order gives them, so running a block at once gives *bitwise* the sequential
result. Blocks are cut greedily (a new block starts at the first conflict, or after
``max_block`` updates), so a sweep of ``n`` updates takes as many iterations as it has blocks.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from pe_jax.loops import add_at, masked_while, set_at, take


class Transitions(NamedTuple):
    """One fixed-length rollout (``L = go_limit + max_pe_len`` steps; padding has phase 0)."""

    s_tm1: jax.Array  # (L,) int32 state index before the step
    a_tm1: jax.Array  # (L,) int32 action
    s_t: jax.Array  # (L,) int32 state index after the step
    cell_t: jax.Array  # (L,) int32 cell after the step
    terminal_t: jax.Array  # (L,) bool, the step entered a terminal tile
    phase: jax.Array  # (L,) int32, 0 pad / 1 go / 2 post-exploration
    new_block: jax.Array | None = None  # (L,) bool sweep blocks (:func:`sweep_blocks`), or None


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
    n = q_row.shape[-1]
    if n > 8:
        best = q_row == jnp.max(q_row)
        m = jnp.sum(best)
        k = jnp.minimum((u_tie * m).astype(jnp.int32), m - 1)
        return jnp.argmax(best & (jnp.cumsum(best) == k + 1)).astype(jnp.int32)
    # few actions: the same selection unrolled (no cumsum / argmax kernels in the rollout loop)
    top = q_row[..., 0]
    for j in range(1, n):
        top = jnp.maximum(top, q_row[..., j])
    best = [q_row[..., j] == top for j in range(n)]
    m = sum(b.astype(jnp.int32) for b in best)
    k = jnp.minimum((u_tie * m).astype(jnp.int32), m - 1)
    a, seen = jnp.int32(0), jnp.int32(0)
    for j in range(n):
        seen = seen + best[j].astype(jnp.int32)
        a = jnp.where(best[j] & (seen == k + 1), jnp.int32(j), a)
    return a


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


#: Default longest block of a sweep (:func:`sweep_blocks`); speed only, never the result.
#: 1 (one update per slot and iteration) is the fastest on the CPU: longer blocks cut the
#: iterations of a sweep about threefold but cost more per iteration there.
MAX_BLOCK = 1


def block_step(
    hist: jax.Array, start: jax.Array, t: jax.Array, pa_t: jax.Array, s_t: jax.Array, max_block: int
) -> tuple[jax.Array, jax.Array]:
    """One step of the greedy block cut of :func:`sweep_blocks`: does update ``t`` start a new
    block, and the first update of its block.

    Args:
      hist: ``(L,)`` int32 ``8 · s_{u-1} + a_{u-1}`` of the updates ``u`` so far (``u < t``).
      start: first update of the current block.
      t: this update.
      pa_t: ``8 · s_{t-1} + a_{t-1}``.
      s_t: the state after the step (its row is read).
      max_block: longest block (static).

    Returns:
      ``(new, start')``: ``new`` (bool) whether ``t`` starts a block, ``start'`` its block's
      first update.
    """
    if max_block <= 1:
        return jnp.bool_(True), jnp.asarray(t, jnp.int32)
    u = jnp.arange(hist.shape[0], dtype=jnp.int32)
    in_block = (u >= start) & (u < t)
    conflict = jnp.any(in_block & (((hist >> 3) == s_t) | (hist == pa_t)))
    new = (t == 0) | conflict | (t - start >= max_block)
    return new, jnp.where(new, t, start).astype(jnp.int32)


def sweep_blocks(tr: Transitions, max_block: int = MAX_BLOCK) -> jax.Array:
    """``(L,)`` bool: update ``t`` of a chronological sweep over ``tr`` starts a new block.

    A block is cut before the first update ``t`` that reads or writes an entry written by an
    earlier update ``u`` of the block (``s_{u-1} = s_t`` or ``(s_{u-1}, a_{u-1}) = (s_{t-1},
    a_{t-1})``), or that would make it longer than ``max_block``. The cut depends only on the
    states and actions, so the blocks of a prefix of ``tr`` are the prefix of its blocks.
    """
    hist = (tr.s_tm1 * 8 + tr.a_tm1).astype(jnp.int32)
    n = hist.shape[0]

    def step(start, t):
        new, start = block_step(hist, start, t, hist[t], tr.s_t[t], max_block)
        return start, new

    _, new = lax.scan(step, jnp.int32(0), jnp.arange(n, dtype=jnp.int32))
    return new


class _Schedule(NamedTuple):
    """Lanes packed into ``width`` parallel slots, each slot running its lanes in turn."""

    lane: jax.Array  # (width, M) int32 lane id (J = the empty dummy lane)
    start: jax.Array  # (width, M) int32 first iteration of each lane in its slot
    total: jax.Array  # (width,) int32 iterations of each slot


class SweepPlan(NamedTuple):
    """Everything a (possibly interrupted) sweep needs.

    Slot ``w`` runs its lanes ``m = 0, 1, ..`` one after another: lane ``m`` sweeps goal
    ``goal`` over the blocks of ``t = 0 .. t_end``, ``n_blocks`` iterations per sweep, during
    iterations ``start <= i < end`` of the slot (``end - start = repeats · n_blocks``); unused
    positions are empty lanes at the end, then one sentinel lane.
    """

    tr_p: jax.Array  # (L + max_block, 6) int32: s_tm1, a_tm1, s_t, cell_t, terminal_t, block
    block_start: jax.Array  # (L + 1,) int32 first update of each block (L past the last)
    slot_lanes: jax.Array  # (W, M + 1, 5) int32: goal, n_blocks, t_end, start, end
    total: jax.Array  # (W,) int32 iterations of each slot


def pack_lanes(lanes: SweepLanes, width: int, work: jax.Array | None = None) -> _Schedule:
    """Pack the lanes into ``width`` slots: the lane with the most work alone in slot 0, the
    other used lanes dealt in order to slots ``1..width-1`` (all to slot 0 if ``width == 1``).

    A lane's work (iterations) is ``work`` (default ``repeats · (t_end + 1)``); a slot runs its
    lanes one after another, unused positions (the dummy lane ``J``, no work) at the end.
    """
    j = lanes.goal.shape[0]
    if work is None:
        work = lanes.repeats * (lanes.t_end + 1)
    work = jnp.where(lanes.repeats > 0, work, 0).astype(jnp.int32)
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
    flat = jnp.where(used, slot * m + pos, width * m)  # unused: out of range, dropped
    lane = set_at(jnp.full((width * m,), j, jnp.int32), flat, lane_id).reshape(width, m)
    work_pad = jnp.concatenate([work, jnp.zeros((1,), work.dtype)])
    w = work_pad[lane]
    start = (jnp.cumsum(w, axis=1) - w).astype(jnp.int32)
    return _Schedule(lane=lane, start=start, total=jnp.sum(w, axis=1).astype(jnp.int32))


def make_plan(
    tr: Transitions, lanes: SweepLanes, width: int = 16, max_block: int = MAX_BLOCK
) -> SweepPlan:
    """Pack ``tr`` and ``lanes`` into a :class:`SweepPlan` with ``width`` (static) slots.

    The blocks come from ``tr.new_block`` if given, else from :func:`sweep_blocks`
    (``max_block``); a lane sweeping ``t = 0 .. t_end`` takes ``block(t_end) + 1`` iterations
    per sweep.
    """
    j = lanes.goal.shape[0]
    n = tr.s_t.shape[0]
    width = max(1, min(width, j))
    if max_block <= 1:
        new_block = jnp.ones(tr.s_t.shape, bool)
    elif tr.new_block is not None:
        new_block = tr.new_block
    else:
        new_block = sweep_blocks(tr, max_block)
    new_block = new_block.at[0].set(True)
    block = (jnp.cumsum(new_block) - 1).astype(jnp.int32)  # (L,) block of each update
    steps = jnp.arange(n, dtype=jnp.int32)
    block_start = set_at(
        jnp.full((n + 1,), n, jnp.int32), jnp.where(new_block, block, n + 1), steps
    )
    t_end = jnp.clip(lanes.t_end, 0, n - 1)
    n_blocks = block[t_end] + 1  # (J,)
    sched = pack_lanes(lanes, width, lanes.repeats * n_blocks)
    pad1 = lambda x, v: jnp.concatenate([x, jnp.full((1,), v, jnp.int32)])  # noqa: E731
    lane_tab = jnp.stack([pad1(lanes.goal, 0), pad1(n_blocks, 1), pad1(t_end, 0)], axis=-1).astype(
        jnp.int32
    )[sched.lane]  # (W, M, 3)
    work = jnp.concatenate([lanes.repeats * n_blocks, jnp.zeros((1,), jnp.int32)])
    work = jnp.where(jnp.concatenate([lanes.repeats > 0, jnp.zeros((1,), bool)]), work, 0)
    end = sched.start + work[sched.lane]
    big = jnp.iinfo(jnp.int32).max
    slot_lanes = jnp.concatenate(
        [lane_tab, sched.start[..., None], end[..., None]], axis=-1
    ).astype(jnp.int32)
    sentinel = jnp.broadcast_to(jnp.array([0, 1, 0, big, big], jnp.int32), (width, 1, 5))
    slot_lanes = jnp.concatenate([slot_lanes, sentinel], axis=1)
    tr_p = jnp.stack(
        [tr.s_tm1, tr.a_tm1, tr.s_t, tr.cell_t, tr.terminal_t.astype(jnp.int32), block], axis=-1
    ).astype(jnp.int32)
    pad_rows = jnp.broadcast_to(jnp.array([0, 0, 0, -1, 0, -1], jnp.int32), (max_block, 6))
    return SweepPlan(
        tr_p=jnp.concatenate([tr_p, pad_rows]),
        block_start=block_start,
        slot_lanes=slot_lanes,
        total=sched.total,
    )


def plan_iterations(plan: SweepPlan) -> jax.Array:
    """Iterations the whole plan takes, ``max_slot total``."""
    return jnp.max(plan.total)


def _row_max(rows: jax.Array) -> jax.Array:
    """``max`` over the last (small, static) axis as a chain of ``maximum`` (same value as
    ``jnp.max``; XLA's CPU backend fuses it into its consumer)."""
    out = rows[..., 0]
    for k in range(1, rows.shape[-1]):
        out = jnp.maximum(out, rows[..., k])
    return out


def _pick(rows: jax.Array, a: jax.Array) -> jax.Array:
    """``rows[..., a]`` for a small static last axis, as a chain of selects."""
    out = rows[..., 0]
    for k in range(1, rows.shape[-1]):
        out = jnp.where(a == k, rows[..., k], out)
    return out


class _Cursor(NamedTuple):
    """Where each slot of a running sweep is (all ``(W,)`` int32)."""

    m: jax.Array  # lane position in the slot
    t: jax.Array  # first update of the current block
    goal: jax.Array  # goal cell of the lane
    t_end: jax.Array  # last update of the lane's sweep
    end: jax.Array  # first iteration after the lane


class _SweepCarry(NamedTuple):
    i: jax.Array  # () int32 iteration
    cur: _Cursor  # per-slot position
    q: jax.Array  # (n_goals · n_states · n_actions,) float32, the table flattened


def _cursor_at(plan: SweepPlan, i: jax.Array) -> _Cursor:
    """The cursor of every slot at iteration ``i``: its current lane ``m`` (the first whose
    ``end > i``) and the block ``(i - start_m) mod n_blocks_m`` of its sweep."""
    sl = plan.slot_lanes
    m = jnp.sum(sl[:, :, 4] <= i, axis=1).astype(jnp.int32)  # (W,)
    lane = jnp.take_along_axis(sl, m[:, None, None], axis=1)[:, 0]  # (W, 5)
    b = jnp.maximum(i - lane[:, 3], 0) % lane[:, 1]
    return _Cursor(m=m, t=plan.block_start[b], goal=lane[:, 0], t_end=lane[:, 2], end=lane[:, 4])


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

    Iteration ``i`` of slot ``w`` (while ``i < total_w``): its current lane (goal ``g``) runs
    one block of its sweep, all updates of the block at once (the update of the module
    docstring: gather, then scatter-add). The slots keep a cursor (:func:`_cursor_at` once per
    call, then advanced by one block per iteration); the table is handled flattened, so each
    iteration is one gather from it and one scatter into it.
    """
    n_goals, n_states, n_actions = q.shape
    max_block = plan.tr_p.shape[0] - plan.block_start.shape[0] + 1
    i0 = jnp.asarray(i0, jnp.int32)
    consts = (
        plan,
        jnp.minimum(jnp.asarray(stop, jnp.int32), plan_iterations(plan)),
        jnp.asarray(active, bool),
        jnp.asarray(alpha, jnp.float32),
        jnp.asarray(gamma, jnp.float32),
    )
    jb = jnp.arange(max_block, dtype=jnp.int32)

    def cond(cs, c):
        return cs[2] & (c.i < cs[1])

    def body(cs, c, on_loop):
        plan, _, _, alpha, gamma = cs
        cur = c.cur
        width, n_pos = plan.slot_lanes.shape[:2]
        on = on_loop & (c.i < plan.total)  # (W,)
        t = cur.t[:, None] + jb  # (W, B)
        x = take(plan.tr_p, t)  # (W, B, 6)
        valid = (x[..., 5] == x[:, :1, 5]) & (t <= cur.t_end[:, None])  # the block, <= t_end
        # past the block, read the block's first entries again (cached) instead of random ones
        x = jnp.where(valid[..., None], x, x[:, :1])
        s_tm1, a_tm1, s_t, cell_t = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        goal = cur.goal[:, None]
        base = goal * (n_states * n_actions)
        i_sa = base + s_tm1 * n_actions + a_tm1  # (W, B)
        acts = jnp.arange(n_actions, dtype=jnp.int32)
        vals = take(
            c.q, jnp.concatenate([i_sa[..., None], (base + s_t * n_actions)[..., None] + acts], -1)
        )
        hit = cell_t == goal
        r_t = hit.astype(jnp.float32)
        discount_t = gamma * (1.0 - (hit | (x[..., 4] > 0)).astype(jnp.float32))
        delta = alpha * (r_t + discount_t * _row_max(vals[..., 1:]) - vals[..., 0])
        write = valid & on[:, None]
        q_new = add_at(c.q, jnp.where(write, i_sa, c.q.shape[0]).reshape(-1), delta.reshape(-1))
        # advance the cursors: next block, wrapping to t = 0 after t_end; next lane at its end
        t_next = cur.t + jnp.sum(valid, axis=1).astype(jnp.int32)
        t_next = jnp.where(t_next > cur.t_end, 0, t_next)
        nxt = c.i + 1 >= cur.end
        m1 = cur.m + nxt.astype(jnp.int32)
        lane = take(plan.slot_lanes.reshape(-1, 5), jnp.arange(width, dtype=jnp.int32) * n_pos + m1)
        new = on_loop & nxt
        new_cur = _Cursor(
            m=jnp.where(on_loop, m1, cur.m),
            t=jnp.where(on_loop, jnp.where(nxt, 0, t_next), cur.t),
            goal=jnp.where(new, lane[:, 0], cur.goal),
            t_end=jnp.where(new, lane[:, 2], cur.t_end),
            end=jnp.where(new, lane[:, 4], cur.end),
        )
        return _SweepCarry(i=c.i + on_loop.astype(jnp.int32), cur=new_cur, q=q_new)

    c0 = _SweepCarry(i=i0, cur=_cursor_at(plan, i0), q=q.reshape(-1))
    out = masked_while(cond, body, c0, consts)
    return out.q.reshape(q.shape), out.i


def sweep(
    q: jax.Array,
    tr: Transitions,
    lanes: SweepLanes,
    alpha: jax.Array,
    gamma: jax.Array,
    width: int = 16,
    max_block: int = MAX_BLOCK,
) -> jax.Array:
    """Run all Q-learning sweeps of ``lanes`` over ``tr`` (see the module docstring).

    The lanes are packed into ``width`` (static) parallel slots (:func:`pack_lanes`); a slot
    runs its lanes one after another, each lane its ``repeats`` sweeps over ``t = 0..t_end``,
    one block (:func:`sweep_blocks`, at most ``max_block`` updates) per iteration. Slots hold
    distinct goals and blocks hold independent updates, so the result equals running all
    sweeps sequentially, bitwise; ``width`` and ``max_block`` change the speed only.

    Returns:
      the updated table.
    """
    plan = make_plan(tr, lanes, width, max_block)
    q, _ = sweep_steps(q, plan, 0, plan_iterations(plan), True, alpha, gamma)
    return q
