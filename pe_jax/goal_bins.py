"""Binned goal space for continuous tasks (paper §3.1, replication §3 'Goal space').

The goal box ``[low, high]`` (``goal_dim`` dimensions) is cut into ``n_bins`` equal bins per
dimension; bins are numbered in C order (``np.ravel_multi_index``). The goal space is the set
of visited bins; a goal is drawn by picking a visited bin with

    p(b) = (1/n(b))^tau / sum_{b' visited} (1/n(b'))^tau          (paper Eq. 3)

and then a point uniformly inside it. Visitation entropy (paper Eq. 5):

    H = -sum_b p(b) log p(b),   p(b) = n(b) / sum_b' n(b').

All functions are pure and jit-able; ``n_bins`` is static. :class:`BinnedGoalSpace` wraps
them in the goal-space interface of :class:`pe_jax.goal_space.GoalSpaceLike`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pe_jax.goal_space import GoalSpace


class BinnedGoalSpace(NamedTuple):
    """Visit counts per bin of the goal box: :class:`pe_jax.goal_space.GoalSpaceLike` for
    continuous goals (a goal is a point, its discrete goal the bin holding it).

    Built where it is used (``n_bins`` is a static Python int, never a traced value).
    """

    counts: jax.Array  # (n_bins ** goal_dim,) int32 visits per bin
    low: jax.Array  # (goal_dim,) float32 goal box
    high: jax.Array  # (goal_dim,) float32
    n_bins: int  # bins per dimension (static)

    def sample(self, key: jax.Array, tau: jax.Array) -> jax.Array:
        """A point goal ``(goal_dim,)``: :func:`sample_goal`."""
        return sample_goal(key, self.counts, tau, self.low, self.high, self.n_bins)

    def add(self, points: jax.Array, mask: Any = True) -> BinnedGoalSpace:
        """:func:`add_visits` of ``points`` ``(..., goal_dim)`` where ``mask`` ``(...)``."""
        valid = jnp.broadcast_to(jnp.asarray(mask, bool), points.shape[:-1])
        counts = add_visits(self.counts, points, valid, self.low, self.high, self.n_bins)
        return self._replace(counts=counts)

    def index(self, point: jax.Array) -> jax.Array:
        """Flat bin of ``point``: :func:`bin_index`."""
        return bin_index(point, self.low, self.high, self.n_bins)

    def coverage(self) -> jax.Array:
        """:func:`coverage`."""
        return coverage(self.counts)

    def entropy(self) -> jax.Array:
        """:func:`entropy`."""
        return entropy(self.counts)

    def grid(self) -> GoalSpace:
        """The counts on the bins' grid ``(n_bins,) * goal_dim``, nothing blocked."""
        dim = int(self.low.shape[0])
        return GoalSpace(self.counts, blocked=jnp.zeros((self.n_bins,) * dim, bool))


def bin_coords(x: jax.Array, low: jax.Array, high: jax.Array, n_bins: int) -> jax.Array:
    """Per-dimension bin index ``clip(floor((x - low) / (high - low) * n_bins), 0, n_bins - 1)``.

    Args:
      x: points ``(..., goal_dim)``.
      low, high: goal box ``(goal_dim,)``.
      n_bins: bins per dimension (static).

    Returns:
      int32 ``(..., goal_dim)``; points outside the box fall in the nearest edge bin.
    """
    low = jnp.asarray(low, jnp.float32)
    high = jnp.asarray(high, jnp.float32)
    u = (x - low) / (high - low)
    return jnp.clip(jnp.floor(u * n_bins), 0, n_bins - 1).astype(jnp.int32)


def bin_index(x: jax.Array, low: jax.Array, high: jax.Array, n_bins: int) -> jax.Array:
    """Flat (C-order) bin index of points ``x`` ``(..., goal_dim)`` -> int32 ``(...)``."""
    c = bin_coords(x, low, high, n_bins)
    d = c.shape[-1]
    strides = jnp.asarray([n_bins ** (d - 1 - i) for i in range(d)], jnp.int32)
    return jnp.sum(c * strides, axis=-1)


def n_total_bins(goal_dim: int, n_bins: int) -> int:
    """Number of bins ``n_bins ** goal_dim``."""
    return n_bins**goal_dim


def add_visits(
    counts: jax.Array,
    x: jax.Array,
    valid: jax.Array,
    low: jax.Array,
    high: jax.Array,
    n_bins: int,
) -> jax.Array:
    """``n(b) += #{i : valid_i and x_i in b}``.

    Args:
      counts: int32 ``(n_bins ** goal_dim,)``.
      x: visited achieved goals ``(..., goal_dim)``.
      valid: bool ``(...)``: which points were really visited.
    """
    idx = bin_index(x, low, high, n_bins).reshape(-1)
    return counts.at[idx].add(valid.reshape(-1).astype(counts.dtype))


def bin_probs(counts: jax.Array, tau: jax.Array) -> jax.Array:
    """Goal-sampling distribution ``p(b) ∝ (1/n(b))^tau`` over visited bins, 0 elsewhere.

    Computed in log space: ``log p(b) = -tau log n(b) - logsumexp``. With no visited bin
    the result is all zeros.
    """
    n = counts.astype(jnp.float32)
    visited = n > 0
    logits = jnp.where(visited, -tau * jnp.log(jnp.maximum(n, 1.0)), -jnp.inf)
    z = jax.scipy.special.logsumexp(logits)
    return jnp.where(visited, jnp.exp(logits - z), 0.0)


def sample_goal(
    key: jax.Array,
    counts: jax.Array,
    tau: jax.Array,
    low: jax.Array,
    high: jax.Array,
    n_bins: int,
) -> jax.Array:
    """Draw a visited bin by :func:`bin_probs`, then a point uniform inside it.

    Returns:
      float32 ``(goal_dim,)`` (``goal_dim = len(low)``).
    """
    k_bin, k_pt = jax.random.split(key)
    low = jnp.asarray(low, jnp.float32)
    high = jnp.asarray(high, jnp.float32)
    d = low.shape[0]
    n = counts.astype(jnp.float32)
    logits = jnp.where(n > 0, -tau * jnp.log(jnp.maximum(n, 1.0)), -jnp.inf)
    b = jax.random.categorical(k_bin, logits)
    coords = jnp.stack([(b // n_bins ** (d - 1 - i)) % n_bins for i in range(d)])
    u = jax.random.uniform(k_pt, (d,))
    width = (high - low) / n_bins
    return low + (coords.astype(jnp.float32) + u) * width


def entropy(counts: jax.Array) -> jax.Array:
    """Visitation entropy ``-sum_b p log p``, ``p = n / sum n`` (paper Eq. 5; 0 log 0 = 0)."""
    n = counts.astype(jnp.float32)
    p = n / jnp.maximum(jnp.sum(n), 1.0)
    return -jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0))


def coverage(counts: jax.Array) -> jax.Array:
    """Number of visited bins (int32)."""
    return jnp.sum(counts > 0).astype(jnp.int32)
