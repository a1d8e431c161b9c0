"""Episode-major replay buffer with 'future' hindsight relabelling, inside the jitted loop.

Layout: ``E`` fixed-length episode slots of ``T`` steps (``T = config.slot_len``). Slot ``e``
holds ``obs[e, 0..T]`` and ``ag[e, 0..T]`` (states, start state included), ``actions[e,
0..T-1]``, the episode's desired goal ``g[e]`` and its valid length ``length[e]``: steps
``t < length[e]`` were really taken (goal-directed episodes stop early, so a slot is a valid
prefix plus padding; ``length = 0`` marks an empty slot). Transition ``(e, t)`` goes from
state ``t`` to state ``t + 1``.

'Future' relabelling (Andrychowicz et al. 2017; the reference ``her_sampler``): a transition
``(e, t)`` is drawn uniformly over all stored valid transitions; with probability
``future_p = 1 - 1/(1 + k)`` its goal becomes the achieved goal of a later state of the same
episode,

    t_f = t + 1 + floor(u (L_e - t)),   u ~ U[0, 1),   so  t_f ∈ {t + 1, ..., L_e},

(the reference's formula with its fixed ``T`` replaced by the valid length ``L_e``), and the
reward is recomputed from the task's success rule: ``r = -(1 - success(ag_{t+1}, g))``,
i.e. 0 when reached and -1 otherwise.

Pure functions; shapes static.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp


class Episodes(NamedTuple):
    """A batch of ``n`` episodes in fixed-length slots (also the buffer's storage)."""

    obs: jax.Array  # (n, T + 1, obs_dim) float32
    ag: jax.Array  # (n, T + 1, goal_dim) float32
    g: jax.Array  # (n, goal_dim) float32, desired goal of the episode
    actions: jax.Array  # (n, T, action_dim) float32
    length: jax.Array  # (n,) int32, valid steps (0 = empty slot)


class ReplayBuffer(NamedTuple):
    """FIFO ring of episode slots."""

    data: Episodes  # leading axis E (capacity in episodes)
    ptr: jax.Array  # () int32, next slot to write
    size: jax.Array  # () int32, slots filled (<= E)


class SampleIndex(NamedTuple):
    """Which transitions a batch replays, and how it relabels them."""

    ep: jax.Array  # (B,) int32 episode slot
    t: jax.Array  # (B,) int32 step within the slot
    her: jax.Array  # (B,) bool, relabel with a future achieved goal
    future_t: jax.Array  # (B,) int32 state index of the future goal, in [t + 1, L]


class Transitions(NamedTuple):
    """A replayed, relabelled batch."""

    obs: jax.Array  # (B, obs_dim)
    obs_next: jax.Array  # (B, obs_dim)
    g: jax.Array  # (B, goal_dim) relabelled goal
    actions: jax.Array  # (B, action_dim)
    ag_next: jax.Array  # (B, goal_dim)
    r: jax.Array  # (B,) float32 in {-1, 0}


def init_buffer(
    n_episodes: int, slot_len: int, obs_dim: int, goal_dim: int, action_dim: int
) -> ReplayBuffer:
    """An empty buffer of ``n_episodes`` slots of ``slot_len`` steps (all zeros)."""
    data = Episodes(
        obs=jnp.zeros((n_episodes, slot_len + 1, obs_dim), jnp.float32),
        ag=jnp.zeros((n_episodes, slot_len + 1, goal_dim), jnp.float32),
        g=jnp.zeros((n_episodes, goal_dim), jnp.float32),
        actions=jnp.zeros((n_episodes, slot_len, action_dim), jnp.float32),
        length=jnp.zeros((n_episodes,), jnp.int32),
    )
    return ReplayBuffer(data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def store_episodes(buffer: ReplayBuffer, episodes: Episodes) -> ReplayBuffer:
    """Write ``n`` episodes into slots ``ptr, ptr + 1, ...`` (mod ``E``); oldest overwritten."""
    cap = buffer.data.length.shape[0]
    n = episodes.length.shape[0]
    idx = (buffer.ptr + jnp.arange(n, dtype=jnp.int32)) % cap
    data = jax.tree.map(lambda s, x: s.at[idx].set(x.astype(s.dtype)), buffer.data, episodes)
    return ReplayBuffer(
        data=data,
        ptr=(buffer.ptr + n) % cap,
        size=jnp.minimum(buffer.size + n, cap),
    )


def future_index(t: jax.Array, length: jax.Array, u: jax.Array) -> jax.Array:
    """``t_f = t + 1 + floor(u (L - t))`` (the reference's 'future' offset), in ``[t+1, L]``."""
    offset = jnp.floor(u * (length - t).astype(jnp.float32)).astype(jnp.int32)
    return jnp.minimum(t + 1 + offset, length)


def sample_index(
    key: jax.Array,
    length: jax.Array,
    batch_size: int,
    future_p: jax.Array | float,
    cum: jax.Array | None = None,
) -> SampleIndex:
    """Draw ``batch_size`` transitions uniformly over all valid ones, and their relabelling.

    A flat index ``i ~ U{0, ..., sum_e L_e - 1}`` is mapped to ``(e, t)`` by the inverse of
    the cumulative lengths, so every valid transition has probability ``1 / sum_e L_e`` (for
    equal lengths: episode uniform, then step uniform, as the reference).

    Args:
      key: PRNG key.
      length: ``(E,)`` valid lengths (0 for empty slots); at least one must be positive.
      batch_size: static.
      future_p: relabelling probability.
      cum: ``jnp.cumsum(length)`` if already computed (the learner samples many batches
        from one buffer state: an ``O(E)`` pass per batch saved).
    """
    k_i, k_her, k_u = jax.random.split(key, 3)
    cum = jnp.cumsum(length) if cum is None else cum
    total = cum[-1]
    i = jax.random.randint(k_i, (batch_size,), 0, jnp.maximum(total, 1))
    ep = jnp.searchsorted(cum, i, side="right").astype(jnp.int32)
    ep = jnp.minimum(ep, length.shape[0] - 1)
    t = (i - (cum[ep] - length[ep])).astype(jnp.int32)
    her = jax.random.uniform(k_her, (batch_size,)) < future_p
    u = jax.random.uniform(k_u, (batch_size,))
    return SampleIndex(ep=ep, t=t, her=her, future_t=future_index(t, length[ep], u))


def reward(
    success_fn: Callable[[jax.Array, jax.Array], jax.Array], ag_next: jax.Array, g: jax.Array
) -> jax.Array:
    """Sparse goal reward from the task's success rule: ``r = success(ag', g) - 1 ∈ {-1, 0}``."""
    return success_fn(ag_next, g).astype(jnp.float32) - 1.0


def gather(
    data: Episodes,
    idx: SampleIndex,
    success_fn: Callable[[jax.Array, jax.Array], jax.Array],
) -> Transitions:
    """The transitions named by ``idx``, goals relabelled where ``idx.her``, rewards recomputed."""
    data = jax.tree.map(jnp.asarray, data)
    ep, t = idx.ep, idx.t
    ag_next = data.ag[ep, t + 1]
    g = jnp.where(idx.her[:, None], data.ag[ep, idx.future_t], data.g[ep])
    return Transitions(
        obs=data.obs[ep, t],
        obs_next=data.obs[ep, t + 1],
        g=g,
        actions=data.actions[ep, t],
        ag_next=ag_next,
        r=reward(success_fn, ag_next, g),
    )


def sample_her_transitions(
    key: jax.Array,
    data: Episodes,
    batch_size: int,
    future_p: jax.Array | float,
    success_fn: Callable[[jax.Array, jax.Array], jax.Array],
    cum: jax.Array | None = None,
) -> Transitions:
    """:func:`sample_index` then :func:`gather`: a relabelled batch from ``data`` (``cum``:
    the cumulative lengths, if the caller has them)."""
    data = jax.tree.map(jnp.asarray, data)
    return gather(data, sample_index(key, data.length, batch_size, future_p, cum), success_fn)
