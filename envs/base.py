"""The task contract shared by every pe_jax task.

Gridworld tasks (``envs.gridworld``)
    ``reset(key) -> GridState`` and ``step(state, action) -> GridState``, pure and jit-able,
    vmap-able over keys / states. ``GridState`` exposes at least ``pos`` (MiniGrid ``(x, y)``,
    int32 ``(2,)``), ``dir`` (int32), ``step_count``, ``reward``, ``terminated``,
    ``truncated``. Static facts: ``width``, ``height``, ``n_cells``, ``max_steps``,
    ``n_actions`` and the reachable-cell set for evaluation.

Continuous MJX tasks (``envs.point_umaze``, ``envs.fetch_reach``)
    Brax ``Env``/``State`` conventions (``brax.envs.base.State``): ``state.obs``,
    ``state.reward``, ``state.done`` (float, terminated or truncated), ``state.metrics``,
    ``state.info``. ``state.info`` carries the goal-conditioned fields:
    ``achieved_goal`` ``(goal_dim,)``, ``desired_goal`` ``(goal_dim,)``, ``step_count`` (int32),
    ``terminated`` and ``truncated`` (bool), ``success`` (bool). Static facts:
    ``observation_size``, ``action_size``, ``action_low`` / ``action_high`` ``(action_size,)``,
    ``goal_dim``, ``goal_low`` / ``goal_high`` ``(goal_dim,)`` (the goal box),
    ``success_threshold``, ``episode_length``, ``eval_goals`` ``(n, goal_dim)`` and
    ``success(achieved_goal, goal) -> bool`` (broadcasting over leading axes).

Actions
    Gridworlds: an integer scalar in ``[0, n_actions)``. Continuous tasks: a float array of
    shape ``(action_size,)``, finite; values outside ``[action_low, action_high]`` are clipped
    by FetchReach and used as given by PointUMaze (as their references do). A jitted ``step``
    cannot raise, so the tasks do not check: on a gridworld ``7`` or ``-1`` does nothing but
    count a step and ``2.5`` acts as ``2``; a NaN action makes a NaN state. Checked forms:
    ``envs.make(name, checked=True)`` (:mod:`envs.checked`, ``jax.experimental.checkify``) and
    :class:`envs.gym_adapter.GymAdapter` (a ``ValueError`` on an invalid action).

No task auto-resets, does I/O or prints.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any


def check_options(task: str, fn: Callable[..., Any], options: Mapping[str, Any]) -> None:
    """Raise a ``ValueError`` naming ``task`` when ``options`` has a name ``fn`` does not take.

    For task factories that forward ``**options`` to a constructor: without the check a typo
    surfaces as Python's ``TypeError: __init__() got an unexpected keyword argument`` with
    no hint of the task or of the options it has.
    """
    params = inspect.signature(fn).parameters
    known = sorted(n for n, p in params.items() if n != "self" and p.kind is not p.VAR_KEYWORD)
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f"{task}: unknown option(s) {unknown}; options: {known}")
