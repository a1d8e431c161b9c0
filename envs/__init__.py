"""pe_jax tasks: pure-JAX MiniGrid gridworlds and MuJoCo MJX continuous tasks.

Every task has the same functional contract (see :mod:`envs.base`)::

    task = envs.make("MiniGrid-FourRooms-v0")
    state = task.reset(key)          # jit-able, vmap-able over keys
    state = task.step(state, action) # jit-able, vmap-able over states

Tasks never auto-reset. Names are MiniGrid / gymnasium ids where a reference exists.

Options of every task: ``checked=True`` (a step that checks its action, :mod:`envs.checked`).
The MuJoCo tasks (``PointUMaze-v1``, ``Point4Rooms-v1``, ``PointLongCorridor-v1``,
``FetchReach-v4``) take ``physics=``: ``"mjx"`` (MuJoCo MJX, traced JAX), ``"warp"`` (FetchReach
on MJX-Warp, NVIDIA GPUs), ``"c"`` (the MuJoCo C engine called from inside ``jit``, float64,
:mod:`envs.mujoco_c`) or ``"auto"`` (the default: C on the CPU; on an accelerator MJX-Warp for
FetchReach where :func:`envs.mujoco_c.warp_usable`, else MJX, the point mazes' too:
:data:`envs.mujoco_c.WARP_AUTO_TASKS`); that option is what makes a
task a deep-agent task (``pe_jax.task_kind``). The point mazes also take ``geom_solimp=``:
``"reference"`` (default, ``point.xml``'s ``solimp`` on the robot geoms) or
``"mujoco_default"`` (without it, the model of the PointUMaze runs recorded before it was
added; :mod:`envs.point_umaze`), and ``box_box=``: on MJX-Warp, ``"primitive"`` (default, the
box-box collider of MuJoCo's C engine) or ``"ccd"`` (MuJoCo-Warp's general convex collision).
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from envs import xla_flags
from envs.base import step_where as step_where

xla_flags.apply()

# name -> (module, factory attribute, fixed keyword options)
_REGISTRY: dict[str, tuple[str, str, dict[str, Any]]] = {}


def register(name: str, module: str, factory: str, **options: Any) -> None:
    """Register a task factory under ``name`` (imported lazily on first ``make``)."""
    _REGISTRY[name] = (module, factory, options)


def registered() -> list[str]:
    """All task names that :func:`make` accepts, sorted."""
    return sorted(_REGISTRY)


def takes_option(name: str, option: str) -> bool:
    """Whether the task registered as ``name`` has the option ``option`` (e.g. ``"physics"``),
    read from its factory's signature without building it; ``False`` for an unknown name."""
    if name not in _REGISTRY:
        return False
    module, factory, _ = _REGISTRY[name]
    fn = getattr(importlib.import_module(module), factory)
    return option in inspect.signature(fn).parameters


def make(name: str, checked: bool = False, **options: Any):
    """Build the task registered as ``name``.

    Args:
      name: a registered task id, e.g. ``"MiniGrid-FourRooms-v0"``, ``"PointUMaze-v1"``,
        ``"FetchReach-v4"``; :func:`registered` lists them.
      checked: wrap the task in :class:`envs.checked.CheckedTask`, whose ``step`` checks the
        action (dtype/shape while tracing, values through ``jax.experimental.checkify``).
      **options: task options (for gridworlds e.g. ``layout=``; for the MuJoCo tasks
        ``physics=``); they override the registered defaults.

    Raises:
      ValueError: unknown name (the message lists the known ones), an option the task does
        not have, or an option that contradicts the name (``size=7`` for
        ``"MiniGrid-LavaGapS5-v0"`` would build S7 under the S5 name).
    """
    if name not in _REGISTRY:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(registered())}")
    module, factory, fixed = _REGISTRY[name]
    clash = {k: v for k, v in options.items() if k in fixed and v != fixed[k]}
    if clash:
        opts = ", ".join(f"{k}={v!r}" for k, v in sorted(clash.items()))
        have = ", ".join(f"{k}={fixed[k]!r}" for k in sorted(clash))
        raise ValueError(f"{name} has {have}; {opts} contradicts its name (pick the task id)")
    if not isinstance(checked, bool):
        raise ValueError(f"checked must be True or False, got {checked!r}")
    fn = getattr(importlib.import_module(module), factory)
    task = fn(**{**fixed, **options})
    if checked:
        from envs.checked import CheckedTask

        task = CheckedTask(task)
    return task


def __getattr__(attr: str):
    # Lazy access to ``envs.Layout`` without importing JAX code at package import.
    if attr == "Layout":
        from envs.gridworld import Layout

        return Layout
    raise AttributeError(attr)


# --- MiniGrid gridworlds (envs/gridworld.py) -------------------------------------------
register("MiniGrid-FourRooms-v0", "envs.gridworld", "make_four_rooms")
for _s in (5, 6, 7):
    register(f"MiniGrid-LavaGapS{_s}-v0", "envs.gridworld", "make_lava_gap", size=_s)
for _s, _n in ((9, 1), (9, 2), (9, 3), (11, 5)):
    register(
        f"MiniGrid-LavaCrossingS{_s}N{_n}-v0",
        "envs.gridworld",
        "make_crossing",
        size=_s,
        num_crossings=_n,
        lava=True,
    )
    register(
        f"MiniGrid-SimpleCrossingS{_s}N{_n}-v0",
        "envs.gridworld",
        "make_crossing",
        size=_s,
        num_crossings=_n,
        lava=False,
    )

# --- MiniGrid MultiRoom (envs/multiroom.py) -------------------------------------------
for _id, _n, _size in (
    ("MiniGrid-MultiRoom-N2-S4-v0", 2, 4),
    ("MiniGrid-MultiRoom-N4-S5-v0", 6, 5),  # MiniGrid's legacy id: six rooms
    ("MiniGrid-MultiRoom-N4-S5-v1", 4, 5),
    ("MiniGrid-MultiRoom-N6-v0", 6, 10),
):
    register(_id, "envs.multiroom", "make_multiroom", num_rooms=_n, max_room_size=_size)

# --- MuJoCo MJX tasks ------------------------------------------------------------------
register("PointUMaze-v1", "envs.point_umaze", "make_point_umaze")
register("FetchReach-v4", "envs.fetch_reach", "make_fetch_reach")

# --- mujoco-maze's other static point mazes (envs/point_maze.py) ----------------------
for _maze in ("4Rooms", "LongCorridor"):
    register(f"Point{_maze}-v1", "envs.point_maze", "make_point_maze", maze=_maze)
