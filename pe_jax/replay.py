"""Replay buffers with 'future' hindsight relabelling, inside the jitted loop.

Two layouts (``DeepConfig.replay``): ``"slots"`` (below, the default) and ``"transitions"``
(a flat ring of transitions, :class:`FlatBuffer`, further down); :func:`store`,
:func:`held` and :func:`batch_sampler` take either.

Slot layout: ``E`` fixed-length episode slots of ``T`` steps (``T = config.slot_len``). Slot ``e``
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


# --- flat transition ring (``DeepConfig.replay = "transitions"``) ------------------------
#
# Layout: ``N`` transition rows in one FIFO ring, so the capacity is counted in transitions
# whatever the episode lengths (the slot layout above holds ``E`` episodes, and short
# episodes leave most of their slot empty). A stored episode of valid length ``L`` occupies
# ``L`` consecutive rows (mod ``N``) in step order; row ``p`` of step ``t`` keeps its
# transition (``obs``, ``actions``, ``obs_next``, ``ag_next``), the episode's desired goal
# and ``left = L - t``, the transitions from it to the episode's end (1 for the last step;
# 0 marks a never-written row). Episodes are written whole and the ring overwrites rows in
# the order it wrote them, so while row ``p`` is held, so are the later rows
# ``p + 1 .. p + left - 1`` of its episode: its 'future' goals,
#
#     o = min(floor(u · left), left - 1),   goal = ag_next[(p + o) mod N],
#
# which is the slot sampler's ``t_f = t + 1 + floor(u (L - t))`` (the achieved goal of state
# ``t_f`` is the ``ag_next`` of step ``t_f - 1 = t + o``). Rows are drawn uniformly over the
# ``size`` rows held. Until either layout overwrites anything, the rows are the valid
# transitions in the slot layout's own order, so both draw the same batches from the same
# key (the tests train both and compare bitwise).


class FlatData(NamedTuple):
    """The rows of a :class:`FlatBuffer` (leading axis ``N``)."""

    obs: jax.Array  # (N, obs_dim) float32
    obs_next: jax.Array  # (N, obs_dim) float32
    ag_next: jax.Array  # (N, goal_dim) float32
    g: jax.Array  # (N, goal_dim) float32, desired goal of the row's episode
    actions: jax.Array  # (N, action_dim) float32
    left: jax.Array  # (N,) int32, transitions to the episode's end (0 = empty row)


class FlatBuffer(NamedTuple):
    """FIFO ring of transitions."""

    data: FlatData
    ptr: jax.Array  # () int32, next row to write
    size: jax.Array  # () int32, rows filled (<= N)


def init_flat_buffer(capacity: int, obs_dim: int, goal_dim: int, action_dim: int) -> FlatBuffer:
    """An empty ring of ``capacity`` transitions (all zeros)."""
    z = lambda *shape: jnp.zeros((capacity, *shape), jnp.float32)  # noqa: E731
    data = FlatData(
        obs=z(obs_dim),
        obs_next=z(obs_dim),
        ag_next=z(goal_dim),
        g=z(goal_dim),
        actions=z(action_dim),
        left=jnp.zeros((capacity,), jnp.int32),
    )
    return FlatBuffer(data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def store_flat(buffer: FlatBuffer, episodes: Episodes) -> FlatBuffer:
    """Append the valid steps of ``n`` episodes (in episode, then step order) at ``ptr``.

    The oldest rows are overwritten. One call writes at most ``n · T`` rows, which must not
    exceed the capacity (:class:`pe_jax.config_deep.DeepConfig` sizes the ring so).
    """
    cap = buffer.data.left.shape[0]
    n, T = episodes.actions.shape[:2]
    if n * T > cap:
        raise ValueError(f"a store of {n} episodes of {T} steps needs a ring of >= {n * T} rows")
    length = jnp.asarray(episodes.length, jnp.int32)
    start = jnp.cumsum(length) - length  # (n,) first row of each episode, relative to ptr
    t = jnp.arange(T, dtype=jnp.int32)
    valid = t[None, :] < length[:, None]  # (n, T)
    rows = jnp.where(valid, (buffer.ptr + start[:, None] + t[None, :]) % cap, cap).reshape(-1)

    def put(store, x):  # x: (n, T, ...) -> rows; invalid steps dropped (index cap)
        x = x.reshape((n * T, *x.shape[2:])).astype(store.dtype)
        return store.at[rows].set(x, mode="drop")

    obs = jnp.asarray(episodes.obs)
    ag = jnp.asarray(episodes.ag)
    g = jnp.broadcast_to(jnp.asarray(episodes.g)[:, None], (n, T, ag.shape[-1]))
    d = buffer.data
    data = FlatData(
        obs=put(d.obs, obs[:, :-1]),
        obs_next=put(d.obs_next, obs[:, 1:]),
        ag_next=put(d.ag_next, ag[:, 1:]),
        g=put(d.g, g),
        actions=put(d.actions, jnp.asarray(episodes.actions)),
        left=put(d.left, length[:, None] - t[None, :]),
    )
    total = jnp.sum(length)
    return FlatBuffer(
        data=data, ptr=(buffer.ptr + total) % cap, size=jnp.minimum(buffer.size + total, cap)
    )


class FlatIndex(NamedTuple):
    """Which rows a batch replays from a :class:`FlatBuffer`, and how it relabels them."""

    row: jax.Array  # (B,) int32
    her: jax.Array  # (B,) bool, relabel with a future achieved goal
    future_row: jax.Array  # (B,) int32, row whose ag_next is the future goal


def sample_flat_index(
    key: jax.Array, left: jax.Array, size: jax.Array, batch_size: int, future_p: jax.Array | float
) -> FlatIndex:
    """``batch_size`` rows uniform over the ``size`` held (``size >= 1``) and their
    relabelling; the same random draws as :func:`sample_index`."""
    k_i, k_her, k_u = jax.random.split(key, 3)
    cap = left.shape[0]
    row = jax.random.randint(k_i, (batch_size,), 0, jnp.maximum(size, 1)).astype(jnp.int32)
    her = jax.random.uniform(k_her, (batch_size,)) < future_p
    u = jax.random.uniform(k_u, (batch_size,))
    n_left = left[row]
    offset = jnp.floor(u * n_left.astype(jnp.float32)).astype(jnp.int32)
    offset = jnp.clip(offset, 0, jnp.maximum(n_left - 1, 0))
    return FlatIndex(row=row, her=her, future_row=(row + offset) % cap)


def gather_flat(
    data: FlatData, idx: FlatIndex, success_fn: Callable[[jax.Array, jax.Array], jax.Array]
) -> Transitions:
    """The rows named by ``idx``, goals relabelled where ``idx.her``, rewards recomputed."""
    data = jax.tree.map(jnp.asarray, data)
    ag_next = data.ag_next[idx.row]
    g = jnp.where(idx.her[:, None], data.ag_next[idx.future_row], data.g[idx.row])
    return Transitions(
        obs=data.obs[idx.row],
        obs_next=data.obs_next[idx.row],
        g=g,
        actions=data.actions[idx.row],
        ag_next=ag_next,
        r=reward(success_fn, ag_next, g),
    )


# --- either layout ----------------------------------------------------------------------


def store(buffer: ReplayBuffer | FlatBuffer, episodes: Episodes) -> ReplayBuffer | FlatBuffer:
    """:func:`store_flat` or :func:`store_episodes`, by the buffer's layout."""
    if isinstance(buffer, FlatBuffer):
        return store_flat(buffer, episodes)
    return store_episodes(buffer, episodes)


def held(buffer: ReplayBuffer | FlatBuffer) -> jax.Array:
    """Valid transitions the buffer holds (``()`` int32)."""
    if isinstance(buffer, FlatBuffer):
        return buffer.size
    return jnp.sum(buffer.data.length)


def batch_sampler(
    buffer: ReplayBuffer | FlatBuffer,
    batch_size: int,
    future_p: jax.Array | float,
    success_fn: Callable[[jax.Array, jax.Array], jax.Array],
) -> Callable[[jax.Array], Transitions]:
    """``key -> relabelled batch`` from one buffer state, whatever its layout (the slot
    layout's cumulative lengths are computed once, here, for all the batches it draws)."""
    if isinstance(buffer, FlatBuffer):
        data = buffer.data
        return lambda k: gather_flat(
            data, sample_flat_index(k, data.left, buffer.size, batch_size, future_p), success_fn
        )
    cum = jnp.cumsum(buffer.data.length)
    return lambda k: sample_her_transitions(k, buffer.data, batch_size, future_p, success_fn, cum)
