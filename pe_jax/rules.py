"""Post-exploration rules by name: the registry and the one decision function.

:data:`PE_RULES` lists every rule the configs' ``pe_rule`` field may name: the paper's
``"fixed"`` (:func:`pe_jax.post_explore.fixed_rule`) and the adaptive ones of
:mod:`pe_jax.adaptive`. A rule is ``rule(gs, goal, go_len, config) -> PEDecision`` on the
goal-space grid :class:`pe_jax.goal_space.GoalSpace`; :func:`decide` applies the config's rule
to any goal space of the :class:`pe_jax.goal_space.GoalSpaceLike` interface (cells or bins),
so both trainers share it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import jax
import jax.numpy as jnp

from pe_jax import adaptive
from pe_jax.goal_space import GoalSpace, GoalSpaceLike
from pe_jax.post_explore import PEDecision, fixed_rule

__all__ = ["PE_RULES", "RULE_NAMES", "decide"]

Rule = Callable[[GoalSpace, jax.Array, jax.Array, Any], PEDecision]

#: Every post-exploration rule, by the name ``pe_rule`` selects (read-only).
PE_RULES: Mapping[str, Rule] = MappingProxyType(
    {
        "fixed": fixed_rule,
        "none": adaptive.none_rule,
        "quantile": adaptive.quantile_rule,
        "frontier": adaptive.frontier_rule,
        "novelty": adaptive.novelty_rule,
    }
)

#: The names of :data:`PE_RULES`, in order (the configs validate ``pe_rule`` against them).
RULE_NAMES: tuple[str, ...] = tuple(PE_RULES)


def decide(config: Any, gs: GoalSpaceLike, point: jax.Array, go_len: jax.Array) -> PEDecision:
    """``config.pe_rule`` for the goal reached at ``point`` after ``go_len`` go steps.

    The rule reads ``gs.grid()`` and the goal ``gs.index(point)`` (a cell, or the bin of an
    achieved goal); ``n_pe`` is clipped to ``[0, config.pe_slot_len]`` and ``do_pe`` is false
    when it is 0.
    """
    d = PE_RULES[config.pe_rule](gs.grid(), gs.index(point), go_len, config)
    n = jnp.clip(jnp.asarray(d.n_pe, jnp.int32), 0, config.pe_slot_len)
    return PEDecision(do_pe=jnp.asarray(d.do_pe, bool) & (n > 0), n_pe=n)
