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


def sweep(
    q: jax.Array,
    tr: Transitions,
    lanes: SweepLanes,
    alpha: jax.Array,
    gamma: jax.Array,
) -> jax.Array:
    """Run the Q-learning sweeps of ``lanes`` over ``tr`` (see the module docstring).

    Lane ``k`` at iteration ``i`` updates transition ``t = i mod (t_end_k + 1)`` while
    ``i < repeats_k (t_end_k + 1)``; all lanes advance together, so the loop takes
    ``max_k repeats_k (t_end_k + 1)`` iterations.

    Returns:
      the updated table.
    """
    length = lanes.t_end + 1  # (J,)
    n_iter = lanes.repeats * length  # (J,)
    consts = (
        tr,
        lanes,
        length,
        n_iter,
        jnp.asarray(alpha, jnp.float32),
        jnp.asarray(gamma, jnp.float32),
    )

    def cond(cs, c):
        return c.i < jnp.max(cs[3])

    def body(cs, c, active):
        tr, lanes, length, n_iter, alpha, gamma = cs
        t = c.i % length  # (J,)
        on = active & (c.i < n_iter)  # (J,)
        s_tm1, a_tm1, s_t = tr.s_tm1[t], tr.a_tm1[t], tr.s_t[t]
        r_t = (tr.cell_t[t] == lanes.goal).astype(jnp.float32)
        done = (r_t > 0) | tr.terminal_t[t]
        discount_t = gamma * (1.0 - done.astype(jnp.float32))
        q_tm1 = c.q[s_tm1, lanes.goal, a_tm1]
        q_t = c.q[s_t, lanes.goal]  # (J, n_actions)
        delta = alpha * (q_learning_target(r_t, discount_t, q_t) - q_tm1)
        q_new = c.q.at[s_tm1, lanes.goal, a_tm1].add(jnp.where(on, delta, 0.0))
        return _SweepCarry(i=c.i + active.astype(jnp.int32), q=q_new)

    out = masked_while(cond, body, _SweepCarry(i=jnp.int32(0), q=q), consts)
    return out.q
