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

Masked steps
    :func:`step_where` is ``step`` for the copies of a batch that are still live: the others
    keep their state. Loops whose copies finish at different times (episodes that stop at
    their goal, evaluation episodes that stop at a hit) step through it, so that a task that
    can skip a copy (the C backend's ``step_live``: dead copies are not simulated) does so;
    for any other task it is ``step`` followed by a select.

The contract as code: :class:`Task` (``reset``/``step``), :class:`GridTaskFacts` and
:class:`GoalTaskFacts` (the static facts of each family), :class:`GridStateFields` and
:class:`GoalStateFields` (the fields of their states, achieved goal, termination and truncation
included), all ``typing.Protocol`` classes checkable with ``isinstance``;
:func:`contract_problems` checks a task and the shapes and dtypes of its states.
"""

from __future__ import annotations

import contextlib
import inspect
import os
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

#: Keys of ``state.info`` of a goal-conditioned (continuous) task.
GOAL_INFO_KEYS = (
    "achieved_goal",
    "desired_goal",
    "step_count",
    "terminated",
    "truncated",
    "success",
)


def step_where(task: Any, state: Any, action: Any, live: Any) -> Any:
    """``task.step(state, action)`` where ``live``, ``state`` unchanged elsewhere.

    ``live`` is a bool scalar per copy (vmap it with the state). Tasks with a
    ``step_live(state, action, live)`` method (the MuJoCo tasks' C backend) are asked to skip
    the dead copies (their outputs there are unspecified); the select then puts the input
    state back. The live copies' results are bitwise those of ``task.step``.
    """
    import jax
    import jax.numpy as jnp

    fn = getattr(task, "step_live", None)
    nxt = task.step(state, action) if fn is None else fn(state, action, live)
    live = jnp.asarray(live, bool)
    return jax.tree.map(lambda n, o: jnp.where(live, n, o), nxt, state)


@runtime_checkable
class Task(Protocol):
    """Any pe_jax task: pure, jit-able and vmap-able ``reset`` and ``step``."""

    def reset(self, key: Any) -> Any:
        """Start state of an episode drawn with the JAX key ``key``."""

    def step(self, state: Any, action: Any) -> Any:
        """The state after ``action`` (no auto-reset)."""


@runtime_checkable
class GridTaskFacts(Task, Protocol):
    """A gridworld task: :class:`Task` plus its static facts and board helpers."""

    width: int
    height: int
    max_steps: int
    n_actions: int

    @property
    def n_cells(self) -> int:
        """``width * height``."""

    def reset_to(self, layout: Any) -> Any:
        """Deterministic start state on a board."""

    def reachable(self, layout: Any) -> Any:
        """``(H, W)`` bool, the cells reachable from the start of ``layout``."""

    def cell_index(self, pos: Any) -> Any:
        """Cell index ``y * width + x`` of positions ``(..., 2)``."""


@runtime_checkable
class GoalTaskFacts(Task, Protocol):
    """A goal-conditioned continuous task: :class:`Task` plus its static facts."""

    observation_size: int
    action_size: int
    action_low: Any
    action_high: Any
    goal_dim: int
    goal_low: Any
    goal_high: Any
    success_threshold: float
    episode_length: int
    eval_goals: Any

    def success(self, achieved_goal: Any, goal: Any) -> Any:
        """Bool, broadcasting over leading axes."""


@runtime_checkable
class GridStateFields(Protocol):
    """Fields of a gridworld state (the achieved goal is the cell ``pos``)."""

    pos: Any
    dir: Any
    step_count: Any
    reward: Any
    terminated: Any
    truncated: Any


@runtime_checkable
class GoalStateFields(Protocol):
    """Fields of a continuous task's state; ``info`` holds :data:`GOAL_INFO_KEYS`."""

    obs: Any
    reward: Any
    done: Any
    info: Mapping[str, Any]


def _shape_dtype(x: Any) -> tuple[tuple[int, ...], np.dtype]:
    return tuple(x.shape), np.dtype(x.dtype)


def contract_problems(task: Any, state: Any) -> list[str]:
    """What ``task`` and one of its (unbatched) states lack of the contract; empty if none.

    ``state`` may be concrete or a ``jax.eval_shape`` result. Checks the protocols above and
    the shapes and dtypes: gridworld ``pos`` int32 ``(2,)``, ``dir``/``step_count`` int32
    ``()``, ``reward`` float32 ``()``, flags bool ``()``; continuous ``obs`` float
    ``(observation_size,)``, ``reward``/``done`` float ``()``, ``achieved_goal`` and
    ``desired_goal`` float ``(goal_dim,)``, ``step_count`` int32 ``()``, ``terminated``,
    ``truncated``, ``success`` bool ``()``.
    """
    problems: list[str] = []
    i32, b = np.dtype(np.int32), np.dtype(bool)
    if isinstance(task, GridTaskFacts):
        if not isinstance(state, GridStateFields):
            return [f"state {type(state).__name__} lacks GridStateFields"]
        want = {
            "pos": ((2,), i32),
            "dir": ((), i32),
            "step_count": ((), i32),
            "reward": ((), np.dtype(np.float32)),
            "terminated": ((), b),
            "truncated": ((), b),
        }
        have = {k: _shape_dtype(getattr(state, k)) for k in want}
    elif isinstance(task, GoalTaskFacts):
        if not isinstance(state, GoalStateFields):
            return [f"state {type(state).__name__} lacks GoalStateFields"]
        missing = [k for k in GOAL_INFO_KEYS if k not in state.info]
        if missing:
            return [f"state.info lacks {missing}"]
        d, n = int(task.goal_dim), int(task.observation_size)
        want = {
            "obs": ((n,), "float"),
            "reward": ((), "float"),
            "done": ((), "float"),
            "achieved_goal": ((d,), "float"),
            "desired_goal": ((d,), "float"),
            "step_count": ((), i32),
            "terminated": ((), b),
            "truncated": ((), b),
            "success": ((), b),
        }
        fields = {"obs": state.obs, "reward": state.reward, "done": state.done, **state.info}
        have = {k: _shape_dtype(fields[k]) for k in want}
        for name in ("action_low", "action_high"):
            if np.shape(getattr(task, name)) != (int(task.action_size),):
                problems.append(f"{name} shape {np.shape(getattr(task, name))}")
        for name in ("goal_low", "goal_high"):
            if np.shape(getattr(task, name)) != (d,):
                problems.append(f"{name} shape {np.shape(getattr(task, name))}")
        if np.ndim(task.eval_goals) != 2 or np.shape(task.eval_goals)[1] != d:
            problems.append(f"eval_goals shape {np.shape(task.eval_goals)}")
    else:
        return [f"task {type(task).__name__} satisfies neither GridTaskFacts nor GoalTaskFacts"]
    for k, (shape, dtype) in want.items():
        got_shape, got_dtype = have[k]
        ok = got_dtype.kind == "f" if dtype == "float" else got_dtype == dtype
        if got_shape != shape or not ok:
            problems.append(f"{k}: {got_shape} {got_dtype}, want {shape} {dtype}")
    return problems


def env_switch(var: str, modes: tuple[str, ...]) -> str:
    """The value of the environment variable ``var``, lower-cased and stripped, one of
    ``modes``; ``modes[0]`` where it is unset or empty.

    Raises:
      ValueError: the variable holds something else (the message names it and ``modes``).
    """
    value = os.environ.get(var, modes[0]).strip().lower() or modes[0]
    if value not in modes:
        raise ValueError(f"{var} must be one of {modes}, got {value!r}")
    return value


@contextlib.contextmanager
def swapped(obj: Any, **values: Any) -> Iterator[None]:
    """Within the block, ``obj``'s attributes named by ``values`` are those values; the
    originals come back on exit, also after an exception (not thread-safe: the attributes are
    the object's, seen by every thread)."""
    saved = {name: getattr(obj, name) for name in values}
    for name, value in values.items():
        setattr(obj, name, value)
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(obj, name, value)


def check_options(
    task: str, fn: Callable[..., Any], options: Mapping[str, Any], extra: tuple[str, ...] = ()
) -> None:
    """Raise a ``ValueError`` naming ``task`` when ``options`` has a name ``fn`` does not take.

    For task factories that forward ``**options`` to a constructor: without the check a typo
    surfaces as Python's ``TypeError: __init__() got an unexpected keyword argument`` with
    no hint of the task or of the options it has. ``extra`` names options the factory
    takes itself (listed in the message as well).
    """
    params = inspect.signature(fn).parameters
    known = sorted(
        {n for n, p in params.items() if n != "self" and p.kind is not p.VAR_KEYWORD} | set(extra)
    )
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f"{task}: unknown option(s) {unknown}; options: {known}")
