"""pe_jax tasks: pure-JAX MiniGrid gridworlds and MuJoCo MJX continuous tasks.

Every task has the same functional contract (see :mod:`envs.base`)::

    task = envs.make("MiniGrid-FourRooms-v0")
    state = task.reset(key)          # jit-able, vmap-able over keys
    state = task.step(state, action) # jit-able, vmap-able over states

Tasks never auto-reset. Names are MiniGrid / gymnasium ids where a reference exists.
"""

from __future__ import annotations

import importlib
from typing import Any

from envs import xla_flags

xla_flags.apply()

# name -> (module, factory attribute, fixed keyword options)
_REGISTRY: dict[str, tuple[str, str, dict[str, Any]]] = {}


def register(name: str, module: str, factory: str, **options: Any) -> None:
    """Register a task factory under ``name`` (imported lazily on first ``make``)."""
    _REGISTRY[name] = (module, factory, options)


def registered() -> list[str]:
    """All task names that :func:`make` accepts, sorted."""
    return sorted(_REGISTRY)


def make(name: str, **options: Any):
    """Build the task registered as ``name``.

    Args:
      name: a registered task id, e.g. ``"MiniGrid-FourRooms-v0"``, ``"PointUMaze-v1"``,
        ``"FetchReach-v4"``; :func:`registered` lists them.
      **options: task options (for gridworlds e.g. ``layout=``); they override the
        registered defaults.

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
    fn = getattr(importlib.import_module(module), factory)
    return fn(**{**fixed, **options})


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

# --- MuJoCo MJX tasks ------------------------------------------------------------------
register("PointUMaze-v1", "envs.point_umaze", "make_point_umaze")
register("FetchReach-v4", "envs.fetch_reach", "make_fetch_reach")
