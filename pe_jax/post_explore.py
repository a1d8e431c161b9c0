"""When and how long to post-explore (replication §1 step 5), as data, never a Python branch.

A *rule* maps ``(goal-space state, goal, go length, config)`` to a decision
``(do_pe, n_pe)``; :func:`pe_jax.rules.decide` applies the rule named by ``config.pe_rule``
(:data:`pe_jax.rules.PE_RULES`) and clips ``n_pe`` to the static bound ``config.pe_slot_len``.
Post-exploration then happens only if the goal was reached in the go phase and the episode is
not over (the loop in :mod:`pe_jax.imgep` checks that). The rollout is a fixed-length scan with
a phase per step (:data:`PAD`, :data:`GO`, :data:`PE`); :func:`next_phase` is the phase
machine, so post-exploration is a mask over the rollout.

The paper's rule (:func:`fixed_rule`): after reaching the goal in ``l`` go steps,

    n_pe = ceil(n_fix),          do_pe = post_explore ≠ 0,

with the config's fixed length ``n_fix = config.pe_fixed_len(l)``: ``p_pe · l`` for the
tabular agent, ``n_pe`` for the deep agent. The adaptive rules are in :mod:`pe_jax.adaptive`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pe_jax.goal_space import GoalSpace

#: Phases of one rollout step: padding (episode over), go, post-exploration.
PAD, GO, PE = 0, 1, 2


class PEDecision(NamedTuple):
    """A rule's decision for one reached goal."""

    do_pe: jax.Array  # () bool
    n_pe: jax.Array  # () int32, number of random steps (clipped to config.max_pe_len)


def fixed_rule(gs: GoalSpace, goal: jax.Array, go_len: jax.Array, config: Any) -> PEDecision:
    """The paper's rule: ``n_pe = ceil(n_fix)`` random steps whenever post-exploration is on.

    Args:
      gs: the goal space after the go phase (unused by this rule).
      goal: the reached goal (unused).
      go_len: ``l``, number of go steps taken to reach the goal.
      config: a config with ``post_explore`` and ``pe_fixed_len(l)`` (``ceil(p_pe · l)`` for
        :class:`pe_jax.config_tabular.TabularConfig`, ``n_pe`` for
        :class:`pe_jax.config_deep.DeepConfig`).
    """
    del gs, goal
    n = jnp.ceil(config.pe_fixed_len(go_len)).astype(jnp.int32)
    return PEDecision(do_pe=jnp.asarray(config.post_explore) != 0, n_pe=n)


def next_phase(
    phase: jax.Array,
    go_len: jax.Array,
    pe_left: jax.Array,
    reached: jax.Array,
    terminal: jax.Array,
    go_limit: int,
    decision: PEDecision,
) -> tuple[jax.Array, jax.Array]:
    """Phase after one step: ``(phase', pe_left')``.

    Go continues until the goal is reached, a terminal state is entered or ``go_len`` hits
    ``go_limit``; post-exploration starts only after a reached goal, not at a terminal state,
    when ``decision.do_pe``, and runs ``decision.n_pe`` steps or until a terminal state.

    Args:
      phase: phase of the step just taken (``PAD``, ``GO`` or ``PE``).
      go_len: go steps taken so far, this step included.
      pe_left: post-exploration steps left before this step.
      reached: this (go) step entered the goal cell.
      terminal: this step entered a terminal tile.
      go_limit: ``T`` (static).
      decision: the rule's decision for this step's go length (used only when the go phase
        ends with the goal reached).
    """
    in_go = phase == GO
    in_pe = phase == PE
    go_over = in_go & (reached | terminal | (go_len >= go_limit))
    start_pe = go_over & reached & ~terminal & decision.do_pe
    pe_left_new = jnp.where(start_pe, decision.n_pe, pe_left - in_pe.astype(jnp.int32))
    keep_pe = in_pe & (pe_left_new > 0) & ~terminal
    new_phase = jnp.where(in_go & ~go_over, GO, jnp.where(start_pe | keep_pe, PE, PAD)).astype(
        jnp.int32
    )
    return new_phase, pe_left_new
