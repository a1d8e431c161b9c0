"""The trainer contract: what :func:`pe_jax.trainer` returns for every config.

Both trainers, :mod:`pe_jax.imgep` (tabular) and :mod:`pe_jax.imgep_deep` (DDPG + HER),
implement :class:`Trainer` as modules of pure functions. ``train`` is ``init``, then
``run_evals`` over ``config.num_evals`` intervals, then ``final_metrics`` merged in by
:func:`merge_metrics`; the sweep runs the same three steps in chunks to show progress.

Metric names are shared: a quantity has one name in both trainers (``env_steps``,
``success``, ``coverage``, ``entropy``, ``visit_counts``, ...). ``run_evals`` stacks the
per-evaluation metrics over a leading axis; ``final_metrics`` gives end-of-run values under
the same names, stored as ``final_<name>`` where a per-evaluation metric already has the name
(the rule of :func:`merge_metrics`, which the recorded results files follow).
"""

from __future__ import annotations

from typing import Any, Protocol, TypeVar, runtime_checkable

import jax

__all__ = ["Trainer", "merge_metrics"]

State = TypeVar("State")


@runtime_checkable
class Trainer(Protocol[State]):
    """The chunked training interface; every function is pure and jit-able."""

    def init(self, config: Any, key: jax.Array) -> State:
        """Fresh state of one run from ``key`` (the goal-space initialisation included)."""
        ...

    def run_evals(self, config: Any, state: State, n: int) -> tuple[State, dict]:
        """Run ``n`` (static) evaluation intervals; metrics stacked over a leading axis ``n``."""
        ...

    def final_metrics(self, config: Any, state: State) -> dict:
        """End-of-run metrics of ``state`` (names shared with ``run_evals``'s)."""
        ...

    def train(self, config: Any, key: jax.Array) -> tuple[State, dict]:
        """The whole run: ``init``, ``run_evals(num_evals)``, ``final_metrics`` merged in."""
        ...


def merge_metrics(per_eval: dict, final: dict) -> dict:
    """``per_eval`` with ``final`` added, a final metric whose name is taken as ``final_<name>``."""
    out = dict(per_eval)
    for name, value in final.items():
        out[f"final_{name}" if name in per_eval else name] = value
    return out
