"""The tabular goal space: visited cells, visit counts, goal sampling and visitation entropy.

The goal space ``G`` is the set of cells visited so far (PROTOCOL §1); it is stored as the
per-cell visit counts ``n`` (``G = {g : n(g) > 0}``). Goals are drawn with

    p(g) ∝ (1 / n(g))^τ   for g ∈ G,       0 otherwise           (paper, Eq. 3)

so ``τ = 0`` is uniform over ``G``. The visitation entropy is ``H = -Σ_g p_v(g) log p_v(g)``
with ``p_v = n / Σ n`` (paper, Eq. 5).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class GoalSpace(NamedTuple):
    """Visit counts over the cells; the goal space is the set of cells with a non-zero count.

    ``blocked`` (optional) is the grid of the cells, ``(H, W)`` bool, true on cells that can never
    be visited (walls); ``counts`` is its C-order flattening. Only rules that look at the
    neighbourhood of a goal (:func:`pe_jax.adaptive.frontier_rule`) need it.
    """

    counts: jax.Array  # (n_cells,) int32
    blocked: jax.Array | None = None  # (H, W) bool walls, or None


def init(n_cells: int) -> GoalSpace:
    """The empty goal space over ``n_cells`` cells."""
    return GoalSpace(counts=jnp.zeros((n_cells,), jnp.int32))


def add_visits(gs: GoalSpace, cells: jax.Array, mask: jax.Array | bool = True) -> GoalSpace:
    """``n(c) += 1`` for every entry of ``cells`` where ``mask`` holds (duplicates add up)."""
    cells = jnp.asarray(cells, jnp.int32)
    inc = jnp.broadcast_to(jnp.asarray(mask, jnp.int32), cells.shape)
    return gs._replace(counts=gs.counts.at[cells].add(inc))


def visited(gs: GoalSpace) -> jax.Array:
    """``(n_cells,)`` bool, the goal space ``G = {g : n(g) > 0}``."""
    return gs.counts > 0


def goal_logits(gs: GoalSpace, tau: jax.Array) -> jax.Array:
    """Log-probabilities up to a constant: ``-τ log n(g)`` on ``G``, ``-inf`` elsewhere."""
    n = gs.counts.astype(jnp.float32)
    return jnp.where(
        gs.counts > 0, -jnp.asarray(tau, jnp.float32) * jnp.log(jnp.maximum(n, 1.0)), -jnp.inf
    )


def goal_probs(gs: GoalSpace, tau: jax.Array) -> jax.Array:
    """``(n_cells,)`` goal distribution ``p(g) ∝ (1/n(g))^τ`` over ``G``."""
    return jax.nn.softmax(goal_logits(gs, tau))


def sample_goal(key: jax.Array, gs: GoalSpace, tau: jax.Array) -> jax.Array:
    """Draw a goal cell ``g ~ p(g)`` (int32 cell index) by inverting the CDF of
    ``w(g) = n(g)^(-τ)`` on ``G`` with one uniform. ``G`` must be non-empty."""
    n = gs.counts.astype(jnp.float32)
    w = jnp.where(
        gs.counts > 0, jnp.exp(-jnp.asarray(tau, jnp.float32) * jnp.log(jnp.maximum(n, 1.0))), 0.0
    )
    cdf = jnp.cumsum(w)
    u = jax.random.uniform(key) * cdf[-1]
    g = jnp.sum(cdf <= u).astype(jnp.int32)
    # guard the float edge u == cdf[-1]: the last visited cell
    last = (w.shape[0] - 1 - jnp.argmax(w[::-1] > 0)).astype(jnp.int32)
    return jnp.where(
        g >= w.shape[0], last, jnp.where(w[jnp.minimum(g, w.shape[0] - 1)] > 0, g, last)
    )


def coverage(gs: GoalSpace) -> jax.Array:
    """Number of visited cells ``|G|`` (int32)."""
    return jnp.sum(gs.counts > 0).astype(jnp.int32)


def entropy(gs: GoalSpace) -> jax.Array:
    """Visitation entropy ``H = -Σ p log p`` with ``p = n / Σ n`` (nats; 0 for no visits)."""
    n = gs.counts.astype(jnp.float32)
    total = jnp.sum(n)
    p = n / jnp.maximum(total, 1.0)
    return -jnp.sum(jnp.where(n > 0, p * jnp.log(jnp.where(n > 0, p, 1.0)), 0.0))
