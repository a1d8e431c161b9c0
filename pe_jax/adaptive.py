"""Adaptive post-exploration: *when* and *for how long*, from the goal-space state (replication §5).

The paper's conclusion asks for post-exploration "only from goals that are new or at the border
of the known region, and longer from more novel ones". These rules are ours (no rule or number
of the authors' follow-up is used). Each is a ``rule(gs, goal, go_len, config) -> PEDecision``
listed by name in :data:`pe_jax.rules.PE_RULES`; only the decision changes, the rollout masks
and the relabelling stay those of the fixed rule. Every rule is gated by
``config.post_explore`` (0 turns any rule off), and :func:`pe_jax.rules.decide` clips ``n_pe``
to the static ``config.pe_slot_len``.

Notation: ``n(c)`` visit counts, ``G = {c : n(c) > 0}`` the goal space (the counts include the
go phase just finished, so ``n(g) ≥ 1`` for a reached goal ``g``), ``l`` the go length,
``n_fix = ceil(config.pe_fixed_len(l))`` the fixed length (the paper's ``ceil(p_pe · l)``
for the tabular agent, ``n_pe`` for the deep agent).

``none``
    never post-explore: ``do_pe = False``.
``quantile`` (parameter ``pe_quantile = q ∈ [0, 1]``): post-explore only from rarely visited
    goals. With the rank fraction ``F(g) = |{c ∈ G : n(c) < n(g)}| / |G|`` (the share of the
    goal space strictly less visited than ``g``)::

        do_pe = F(g) < q,        n_pe = n_fix.

    ``F(g) ≤ (|G| - 1)/|G| < 1``, so ``q = 1`` is exactly ``fixed`` and ``q = 0`` exactly
    ``none``; ``q = 0.5``: only goals in the less-visited half of the goal space.
``frontier`` (parameter ``pe_frontier = κ ≥ 0``): post-explore only from the border of the known
    region. With ``k(g)`` the number of axis neighbours of ``g`` (4 in a 2-d grid) that are not
    blocked (walls) and not yet visited::

        do_pe = k(g) ≥ κ,        n_pe = n_fix.

    ``κ = 0`` is exactly ``fixed``; ``κ = 1`` (default): ``g`` has an unvisited free neighbour;
    ``κ > 2·d`` is exactly ``none``. The grid and its walls come from ``gs.blocked``.
``novelty`` (parameters ``pe_beta = β ≥ 0``, ``pe_scale_cap = c ≥ 0``): post-explore after
    every reached goal, longer from rarer goals. With the geometric-mean count of the goal
    space ``n̄ = exp(mean_{c ∈ G} log n(c))``::

        s(g) = min(c, exp(β · (log n̄ - log n(g)))) = min(c, (n̄ / n(g))^β),
        n_pe = ceil(p_pe · l · s(g)).

    A goal visited as often as the typical one gets ``n_fix``, a rarer one up to ``c · n_fix``,
    a more common one less. ``β = 0`` (with ``c ≥ 1``) is exactly ``fixed``; ``c = 0`` is
    exactly ``none``. Lengths above ``max_pe_len`` are clipped (``TabularConfig.for_task``
    sizes ``max_pe_len`` for ``c · n_fix`` when ``pe_rule="novelty"``).

The building blocks (:func:`rank_fraction`, :func:`free_unvisited_neighbours`,
:func:`novelty_scale`) take plain arrays. The rules see the goal space as a
:class:`pe_jax.goal_space.GoalSpace` grid (``counts``, ``blocked``): the cells and walls of a
gridworld, or for the deep agent the bins with nothing blocked
(:meth:`pe_jax.goal_bins.BinnedGoalSpace.grid`) and the bin of the achieved goal at the step
that reached the goal.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from pe_jax.goal_space import GoalSpace
from pe_jax.post_explore import PEDecision, fixed_rule

__all__ = [
    "free_unvisited_neighbours",
    "frontier_rule",
    "none_rule",
    "novelty_rule",
    "novelty_scale",
    "quantile_rule",
    "rank_fraction",
]


def _goal_index(counts: jax.Array, goal: jax.Array) -> jax.Array:
    """``goal`` clipped into ``[0, n_cells)`` (the initial episode passes ``-1``, never reached)."""
    return jnp.clip(jnp.asarray(goal, jnp.int32), 0, counts.shape[0] - 1)


def _pe_on(config: Any) -> jax.Array:
    """The on/off switch of every rule: ``post_explore ≠ 0``."""
    return jnp.asarray(config.post_explore) != 0


def rank_fraction(counts: jax.Array, goal: jax.Array) -> jax.Array:
    """``F(g) = |{c ∈ G : n(c) < n(g)}| / |G|``, the share of the goal space less visited than g.

    Args:
      counts: ``(n_cells,)`` visit counts (``G = counts > 0``).
      goal: cell index ``g``.

    Returns:
      float32 in ``[0, 1)`` (0 when ``G`` is empty).
    """
    counts = jnp.asarray(counts)
    n_g = counts[_goal_index(counts, goal)]
    in_g = counts > 0
    below = jnp.sum(in_g & (counts < n_g))
    return (below / jnp.maximum(jnp.sum(in_g), 1)).astype(jnp.float32)


def free_unvisited_neighbours(counts: jax.Array, blocked: jax.Array, goal: jax.Array) -> jax.Array:
    """``k(g)``: axis neighbours of ``g`` (±1 along each grid axis) that are free and unvisited.

    Args:
      counts: ``(n_cells,)`` visit counts, the C-order flattening of the grid ``blocked.shape``.
      blocked: bool grid (``(H, W)`` for the gridworlds, indexed ``[y, x]``): cells that can
        never be visited (walls). Neighbours outside the grid do not count.
      goal: flat cell index ``g``.

    Returns:
      int32 in ``[0, 2·ndim]``.
    """
    blocked = jnp.asarray(blocked, bool)
    shape = blocked.shape
    grid = jnp.asarray(counts).reshape(shape)
    coords = jnp.unravel_index(_goal_index(counts, goal), shape)
    k = jnp.int32(0)
    for axis, size in enumerate(shape):
        for delta in (-1, 1):
            c = list(coords)
            c[axis] = coords[axis] + delta
            inside = (c[axis] >= 0) & (c[axis] < size)
            c[axis] = jnp.clip(c[axis], 0, size - 1)
            idx = tuple(c)
            free_new = ~blocked[idx] & (grid[idx] == 0)
            k = k + (inside & free_new).astype(jnp.int32)
    return k


def novelty_scale(counts: jax.Array, goal: jax.Array, beta: jax.Array, cap: jax.Array) -> jax.Array:
    """``s(g) = min(c, exp(β · (log n̄ - log n(g))))`` with ``n̄`` the geometric-mean count of G.

    ``β = 0`` gives exactly ``min(c, 1)``; ``n(g)`` below 1 is taken as 1.

    Args:
      counts: ``(n_cells,)`` visit counts.
      goal: cell index ``g``.
      beta: ``β ≥ 0``, how strongly rarity lengthens post-exploration.
      cap: ``c ≥ 0``, the largest factor over the fixed length.
    """
    counts = jnp.asarray(counts)
    n = counts.astype(jnp.float32)
    in_g = counts > 0
    log_n = jnp.log(jnp.maximum(n, 1.0))
    log_ref = jnp.sum(jnp.where(in_g, log_n, 0.0)) / jnp.maximum(jnp.sum(in_g), 1)
    log_g = log_n[_goal_index(counts, goal)]
    s = jnp.exp(jnp.asarray(beta, jnp.float32) * (log_ref - log_g))
    return jnp.minimum(jnp.asarray(cap, jnp.float32), s)


def none_rule(gs: GoalSpace, goal: jax.Array, go_len: jax.Array, config: Any) -> PEDecision:
    """Never post-explore (the paper's "PE off" arm as a rule): ``do_pe = False``."""
    del gs, goal, config
    return PEDecision(do_pe=jnp.zeros((), bool), n_pe=jnp.zeros_like(go_len, jnp.int32))


def quantile_rule(gs: GoalSpace, goal: jax.Array, go_len: jax.Array, config: Any) -> PEDecision:
    """Post-explore ``ceil(p_pe · l)`` steps only if ``F(g) < q`` (``q = config.pe_quantile``).

    ``F`` is :func:`rank_fraction`; ``q = 1`` is exactly ``fixed``, ``q = 0`` exactly ``none``.
    """
    d = fixed_rule(gs, goal, go_len, config)
    rare = rank_fraction(gs.counts, goal) < jnp.asarray(config.pe_quantile, jnp.float32)
    return PEDecision(do_pe=d.do_pe & rare, n_pe=d.n_pe)


def frontier_rule(gs: GoalSpace, goal: jax.Array, go_len: jax.Array, config: Any) -> PEDecision:
    """Post-explore ``ceil(p_pe · l)`` steps only if ``k(g) ≥ κ`` (``κ = config.pe_frontier``).

    ``k`` is :func:`free_unvisited_neighbours` on ``gs.blocked`` (the walls of the board);
    ``κ = 0`` is exactly ``fixed``, ``κ > 2·ndim`` exactly ``none``.

    Raises:
      ValueError: ``gs.blocked`` is ``None`` (the rule needs the grid of the goal space).
    """
    if gs.blocked is None:
        raise ValueError(
            "pe_rule 'frontier' needs the goal space's grid: GoalSpace(counts, blocked=walls)"
        )
    d = fixed_rule(gs, goal, go_len, config)
    k = free_unvisited_neighbours(gs.counts, gs.blocked, goal)
    border = k.astype(jnp.float32) >= jnp.asarray(config.pe_frontier, jnp.float32)
    return PEDecision(do_pe=d.do_pe & border, n_pe=d.n_pe)


def novelty_rule(gs: GoalSpace, goal: jax.Array, go_len: jax.Array, config: Any) -> PEDecision:
    """Post-explore ``ceil(p_pe · l · s(g))`` steps after every reached goal (:func:`novelty_scale`
    with ``β = config.pe_beta``, ``c = config.pe_scale_cap``); ``β = 0``, ``c ≥ 1``: ``fixed``."""
    base = config.pe_fixed_len(go_len)
    s = novelty_scale(gs.counts, goal, config.pe_beta, config.pe_scale_cap)
    n = jnp.ceil(base * s).astype(jnp.int32)
    return PEDecision(do_pe=_pe_on(config), n_pe=n)
