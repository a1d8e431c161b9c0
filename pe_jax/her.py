"""Tabular hindsight relabelling (paper, Sec. 4.2; PROTOCOL §2).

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
    """Draw the relabelled step indices.

    Score ``2 + u`` for post-exploration steps, ``1 + u`` for go steps, ``-1`` for padding
    (``u ~ U[0, 1)``); the ``K = round(her_fraction · L)`` highest scores are taken, in
    decreasing score order.

    Args:
      key: PRNG key.
      phase: ``(L_max,)`` int32 step phases.
      her_fraction: relabelled fraction of the ``L`` real steps.

    Returns:
      ``idx`` ``(L_max,)`` int32 step indices (in selection order) and ``valid`` ``(L_max,)``
      bool (the first ``K`` are valid).
    """
    n = jnp.sum(phase > 0)
    k = jnp.round(jnp.asarray(her_fraction, jnp.float32) * n.astype(jnp.float32)).astype(jnp.int32)
    u = jax.random.uniform(key, phase.shape)
    score = jnp.where(phase == PE, 2.0 + u, jnp.where(phase == GO, 1.0 + u, -1.0))
    _, idx = jax.lax.top_k(score, phase.shape[0])
    valid = jnp.arange(phase.shape[0]) < k
    return idx.astype(jnp.int32), valid


def first_reach(tr: Transitions, goals: jax.Array) -> jax.Array:
    """``t*`` for each goal: the first step whose next cell is the goal (``(J,)`` int32).

    Goals never entered get ``0`` (callers only ask for entered cells)."""
    hit = (tr.cell_t[None, :] == goals[:, None]) & (tr.phase[None, :] > 0)  # (J, L)
    return jnp.argmax(hit, axis=1).astype(jnp.int32)


def sweep_lanes(
    tr: Transitions,
    goal: jax.Array,
    go_len: jax.Array,
    relabel_idx: jax.Array,
    relabel_valid: jax.Array,
    unique: bool = False,
    active: jax.Array | bool = True,
) -> SweepLanes:
    """The episode's sweeps, grouped into one lane per distinct goal.

    Jobs: ``0`` = the sampled goal ``g`` over the go part (``t_end = go_len - 1``), then one
    per relabelled step ``j`` with goal ``cell(s_j)`` and ``t_end = t*``. Jobs with the same goal
    are identical sweeps (a relabelled goal equal to ``g`` means ``g`` was reached, which ends
    the go part), so a lane is (goal, t_end, number of jobs). With ``unique``, the relabelled
    jobs of one goal count once. ``active=False`` gives no sweeps at all.

    Returns:
      :class:`SweepLanes` with ``J = 1 + len(relabel_idx)`` lanes.
    """
    r_goal = tr.cell_t[relabel_idx]
    goals = jnp.concatenate([jnp.asarray(goal, jnp.int32)[None], r_goal])  # (J,)
    valid = jnp.concatenate([jnp.ones((1,), bool), relabel_valid]) & jnp.asarray(active)
    t_end = jnp.concatenate([(jnp.asarray(go_len, jnp.int32) - 1)[None], first_reach(tr, r_goal)])
    j = goals.shape[0]
    order = jnp.arange(j)
    same = (goals[:, None] == goals[None, :]) & valid[:, None] & valid[None, :]  # (J, J)
    leader = valid & ~jnp.any(same & (order[None, :] < order[:, None]), axis=1)
    is_main = order == 0
    n_main = jnp.sum(same & is_main[None, :], axis=1)
    n_relabel = jnp.sum(same & ~is_main[None, :], axis=1)
    if unique:
        n_relabel = jnp.minimum(n_relabel, 1)
    repeats = jnp.where(leader, n_main + n_relabel, 0).astype(jnp.int32)
    return SweepLanes(goal=goals, t_end=jnp.maximum(t_end, 0), repeats=repeats)
