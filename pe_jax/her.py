"""Tabular hindsight relabelling (paper, Sec. 4.2; replication §2).

After an episode of ``L`` steps (go + post-exploration), ``K = round(her_fraction · L)`` of its
states (the states *after* each step, ``s_1 .. s_L``) are relabelled as goals: all
post-exploration states first (a uniformly random subset if ``K`` is smaller), the rest drawn
uniformly without replacement from the go part. For a relabelled goal ``g' = cell(s_j)`` the
transitions ``t = 0 .. t*`` are swept, with ``t*`` the first step that entered ``g'`` (reward 1
there, no bootstrap). Together with the sweep of the sampled goal ``g`` over the go part, this
makes the *jobs* of one episode; :func:`sweep_lanes` groups them by goal for
:func:`pe_jax.agents.tabular_q.sweep`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pe_jax.agents.tabular_q import SweepLanes, Transitions
from pe_jax.post_explore import GO, PE


def select_relabel(
    key: jax.Array, phase: jax.Array, her_fraction: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Draw the relabelled steps.

    Every real step gets a unique 32-bit key ``priority · 2^30 + r · 2^b + index`` (priority 2
    for post-exploration, 1 for go, 0 for padding; ``b = ceil(log2 L_max)`` index bits, ``r``
    ``30 - b`` random bits); the ``K = round(her_fraction · L)`` largest keys are taken (the
    ``K``-th largest found by bisection on the key value). That is all post-exploration steps
    first (a uniform subset if fewer than their number), then a uniform subset of the go
    steps (up to the ``2^-(30-b)`` resolution of ``r``, ties going to the later index).

    Args:
      key: PRNG key.
      phase: ``(L_max,)`` int32 step phases (``L_max <= 2^16``).
      her_fraction: relabelled fraction of the ``L`` real steps.

    Returns:
      ``idx`` ``(L_max,)`` int32 step indices (``arange``: the jobs follow the steps) and
      ``valid`` ``(L_max,)`` bool (the selected steps).
    """
    n_max = phase.shape[0]
    b = max(1, (n_max - 1).bit_length())
    if b > 16:
        raise ValueError(f"select_relabel: rollouts longer than 2^16 steps ({n_max})")
    n = jnp.sum(phase > 0)
    k = jnp.round(jnp.asarray(her_fraction, jnp.float32) * n.astype(jnp.float32)).astype(jnp.int32)
    r = jax.random.bits(key, phase.shape, jnp.uint32) >> (b + 2)
    prio = jnp.where(phase == PE, 2, jnp.where(phase == GO, 1, 0)).astype(jnp.uint32)
    keys = (prio << 30) | (r << b) | jnp.arange(n_max, dtype=jnp.uint32)
    # largest t with #{keys >= t} >= k (bit by bit, from the top): the k-th largest key
    t = jnp.uint32(0)
    for bit in range(31, -1, -1):
        cand = t | jnp.uint32(1 << bit)
        t = jnp.where(jnp.sum(keys >= cand) >= k, cand, t)
    sel = (keys >= t) & (k > 0) & (phase > 0)
    return jnp.arange(n_max, dtype=jnp.int32), sel


def first_reach(tr: Transitions, goals: jax.Array, n_cells: int) -> jax.Array:
    """``t*`` for each goal: the first step whose next cell is the goal (``(J,)`` int32).

    Computed by a scatter-min over the steps, ``first[c] = min{t : cell_t = c}``. Goals never
    entered get ``L`` (callers only ask for entered cells)."""
    n = tr.cell_t.shape[0]
    t = jnp.arange(n, dtype=jnp.int32)
    first = jnp.full((n_cells,), n, jnp.int32).at[tr.cell_t].min(jnp.where(tr.phase > 0, t, n))
    return first[goals]


def sweep_lanes(
    tr: Transitions,
    goal: jax.Array,
    go_len: jax.Array,
    relabel_idx: jax.Array,
    relabel_valid: jax.Array,
    n_cells: int,
    unique: bool = False,
    active: jax.Array | bool = True,
) -> SweepLanes:
    """The episode's sweeps, grouped into one lane per distinct goal.

    Jobs: ``0`` = the sampled goal ``g`` over the go part (``t_end = go_len - 1``), then one
    per relabelled step ``j`` with goal ``cell(s_j)`` and ``t_end = t*``. Jobs with the same goal
    are identical sweeps (a relabelled goal equal to ``g`` means ``g`` was reached, which ends
    the go part), so a lane is (goal, t_end, number of jobs); the lane of a goal is its first
    job. With ``unique``, the relabelled jobs of one goal count once. ``active=False`` gives
    no sweeps at all.

    Returns:
      :class:`SweepLanes` with ``J = 1 + len(relabel_idx)`` lanes.
    """
    goal = jnp.asarray(goal, jnp.int32)
    r_goal = tr.cell_t[relabel_idx]
    goals = jnp.concatenate([goal[None], r_goal])  # (J,)
    valid = jnp.concatenate([jnp.ones((1,), bool), relabel_valid]) & jnp.asarray(active)
    t_end = jnp.concatenate(
        [(jnp.asarray(go_len, jnp.int32) - 1)[None], first_reach(tr, r_goal, n_cells)]
    )
    j = goals.shape[0]
    order = jnp.arange(j, dtype=jnp.int32)
    first_job = jnp.full((n_cells,), j, jnp.int32).at[goals].min(jnp.where(valid, order, j))
    leader = valid & (first_job[goals] == order)
    n_relabel = jnp.zeros((n_cells,), jnp.int32).at[r_goal].add(valid[1:].astype(jnp.int32))
    if unique:
        n_relabel = jnp.minimum(n_relabel, 1)
    n_main = ((goals == goal) & valid[0]).astype(jnp.int32)
    repeats = jnp.where(leader, n_main + n_relabel[goals], 0).astype(jnp.int32)
    return SweepLanes(goal=goals, t_end=jnp.clip(t_end, 0, tr.cell_t.shape[0] - 1), repeats=repeats)
