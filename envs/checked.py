"""Checked tasks: a task whose ``step`` verifies its action (``envs.make(..., checked=True)``).

A jitted ``step`` cannot raise on a bad action value, and the plain tasks do not check (see
the action contract in :mod:`envs.base`): on a gridworld ``7`` and ``-1`` do nothing and
``2.5`` acts as ``2``. :class:`CheckedTask` wraps any task and adds the checks:

* static facts, checked while tracing (a ``ValueError`` naming ``action``, under ``jit`` too):
  gridworld actions must have an integer dtype; continuous actions must have the shape
  ``(action_size,)`` (leading axes only through ``vmap``);
* values, checked with :mod:`jax.experimental.checkify`: gridworld actions must lie in
  ``[0, n_actions)``, continuous actions must be finite. Called eagerly, a failed check
  raises ``jax.experimental.checkify.JaxRuntimeError`` at once; inside ``jit``, ``vmap`` or
  ``scan`` functionalise the function first::

      task = envs.make("MiniGrid-FourRooms-v0", checked=True)
      err, state = jax.jit(checkify.checkify(task.step))(state, action)
      err.throw()  # raises if any action was invalid

Everything else (``reset``, static facts, other methods) is the wrapped task's.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import checkify

__all__ = ["CheckedTask", "check_action"]


def _is_grid(task: Any) -> bool:
    return hasattr(task, "n_actions") and not hasattr(task, "action_size")


def check_action(task: Any, action: Any) -> jax.Array:
    """``action`` as an array after the static checks, with the value checks staged.

    Raises:
      ValueError: a gridworld action of non-integer dtype, or a continuous action whose shape
        is not ``(action_size,)``.
    """
    a = jnp.asarray(action)
    if _is_grid(task):
        if not jnp.issubdtype(a.dtype, jnp.integer) or a.shape != ():
            raise ValueError(
                f"action must be an integer scalar in [0, {task.n_actions}), got dtype "
                f"{a.dtype} shape {a.shape}"
            )
        checkify.check(
            (a >= 0) & (a < task.n_actions),
            f"action must be in [0, {task.n_actions}), got {{a}}",
            a=a,
        )
        return a
    size = int(task.action_size)
    if a.shape != (size,):
        raise ValueError(f"action must have shape ({size},), got {a.shape}")
    if not jnp.issubdtype(a.dtype, jnp.floating):
        a = a.astype(jnp.float32)
    checkify.check(jnp.all(jnp.isfinite(a)), "action must be finite, got {a}", a=a)
    return a


class CheckedTask:
    """A task whose :meth:`step` checks the action (see the module docstring).

    Args:
      task: any registered task (gridworld or continuous).
    """

    def __init__(self, task: Any):
        self.task = task

    def step(self, state: Any, action: Any) -> Any:
        """The wrapped task's ``step`` after :func:`check_action`."""
        return self.task.step(state, check_action(self.task, action))

    def __getattr__(self, name: str) -> Any:
        # reset, reset_to, static facts: the wrapped task's own
        if name == "task":
            raise AttributeError(name)
        return getattr(self.task, name)

    def __repr__(self) -> str:
        return f"CheckedTask({self.task!r})"
