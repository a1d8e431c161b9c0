"""The tabular goal space: visited cells, visit counts, goal sampling and visitation entropy.

The goal space ``G`` is the set of cells visited so far (replication §1); it is stored as the
per-cell visit counts ``n`` (``G = {g : n(g) > 0}``). Goals are drawn with

    p(g) ∝ (1 / n(g))^τ   for g ∈ G,       0 otherwise           (paper, Eq. 3)

so ``τ = 0`` is uniform over ``G``. The visitation entropy is ``H = -Σ_g p_v(g) log p_v(g)``
with ``p_v = n / Σ n`` (paper, Eq. 5).

Both goal spaces of the project, the cells here and the bins of continuous tasks
(:class:`pe_jax.goal_bins.BinnedGoalSpace`), implement one interface,
:class:`GoalSpaceLike`: ``sample``, ``add``, ``index``, ``coverage``, ``entropy`` and
``grid`` (the view the post-exploration rules of :mod:`pe_jax.rules` read). The trainers use
only these methods; the module functions below are their implementations for cells.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp


@runtime_checkable
class GoalSpaceLike(Protocol):
    """The goal-space interface: visit counts over discrete goals (cells or bins)."""

    counts: jax.Array  # (n_goals,) int32 visit counts; the goal space is counts > 0

    def sample(self, key: jax.Array, tau: jax.Array) -> jax.Array:
        """A goal drawn with ``p(g) ∝ (1/n(g))^τ`` over the visited goals (paper Eq. 3)."""
        ...

    def add(self, points: jax.Array, mask: Any = True) -> GoalSpaceLike:
        """The goal space with one visit added per point where ``mask`` holds."""
        ...

    def index(self, point: jax.Array) -> jax.Array:
        """Flat int32 index of the discrete goal that holds ``point``."""
        ...

    def coverage(self) -> jax.Array:
        """Number of visited goals (int32)."""
        ...

    def entropy(self) -> jax.Array:
        """Visitation entropy ``-Σ p log p``, ``p = n / Σ n`` (paper Eq. 5)."""
        ...

    def grid(self) -> GoalSpace:
        """The counts with the grid they flatten (``blocked``), for the post-exploration
        rules."""
        ...


class GoalSpace(NamedTuple):
    """Visit counts over the cells; the goal space is the set of cells with a non-zero count.

    ``blocked`` (optional) is the grid of the cells, ``(H, W)`` bool, true on cells that can never
    be visited (walls); ``counts`` is its C-order flattening. Only rules that look at the
    neighbourhood of a goal (:func:`pe_jax.adaptive.frontier_rule`) need it.

    Implements :class:`GoalSpaceLike`: a goal and a point are both a flat cell index.
    """

    counts: jax.Array  # (n_cells,) int32
    blocked: jax.Array | None = None  # (H, W) bool walls, or None

    def sample(self, key: jax.Array, tau: jax.Array) -> jax.Array:
        """A goal cell, :func:`sample_goal`."""
        return sample_goal(key, self, tau)

    def add(self, points: jax.Array, mask: Any = True) -> GoalSpace:
        """:func:`add_visits` of cell indices ``points``."""
        return add_visits(self, points, mask)

    def index(self, point: jax.Array) -> jax.Array:
        """The cell index itself (int32)."""
        return jnp.asarray(point, jnp.int32)

    def coverage(self) -> jax.Array:
        """:func:`coverage`."""
        return coverage(self)

    def entropy(self) -> jax.Array:
        """:func:`entropy`."""
        return entropy(self)

    def grid(self) -> GoalSpace:
        """The goal space itself (its ``blocked`` is the board's walls)."""
        return self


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
