"""A gymnasium adapter for any pe_jax task (the contract of :mod:`envs.base`).

``GymAdapter(task)`` is an ordinary stateful ``gymnasium.Env`` around the pure task: ``reset``
and ``step`` call the task's jitted ``reset``/``step`` and convert to NumPy.

* Gridworld tasks (``envs.gridworld.GridTask``): ``Discrete(7)`` actions (MiniGrid's), the
  observation ``[x, y, dir]`` as an int64 ``Box``; ``reset(options={"layout": layout})`` starts
  on a given :class:`envs.gridworld.Layout`; ``render_mode="ansi"`` draws the board as text.
* Continuous tasks (Brax ``State``): ``Box(action_low, action_high)`` actions (an action of
  another shape, non-numeric or not finite is a ``ValueError``; gridworld actions must be
  integers in ``[0, 7)``), the observation
  ``state.obs`` as a float32 ``Box`` of ``observation_size``; ``terminated``/``truncated`` come
  from ``state.info``; ``goal_dict=True`` returns gymnasium-robotics' goal dict instead
  (``observation``, ``achieved_goal``, ``desired_goal``).

The JAX key of each episode is drawn from the env's ``np_random`` (so ``reset(seed=s)`` is
reproducible); no constant key is used.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import numpy as np
from gymnasium import spaces

from envs.gridworld import render_ascii

__all__ = ["GymAdapter"]


def _is_grid(task: Any) -> bool:
    return all(hasattr(task, a) for a in ("width", "height", "n_actions", "reset_to"))


def _continuous_action(action: Any, space: spaces.Box) -> np.ndarray:
    """``action`` as float32 of ``space.shape``; ``ValueError`` if not a finite real array."""
    try:
        a = np.asarray(action)
    except (TypeError, ValueError) as e:
        raise ValueError(f"action {action!r} is not a numeric array: {e}") from None
    if a.dtype.kind not in "biuf":
        raise ValueError(f"action must be a real array, got dtype {a.dtype}")
    if a.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape}, got {a.shape}")
    a = a.astype(np.float32)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a}")
    return a


class GymAdapter(gym.Env):
    """``gymnasium.Env`` around a pure pe_jax task.

    Args:
      task: a gridworld task or a continuous (Brax-style) task, see the module docstring.
      seed: seed of the first ``reset`` that is given none (later ones continue its stream).
      goal_dict: continuous tasks only: observations as ``{"observation", "achieved_goal",
        "desired_goal"}`` (from ``state.obs`` and ``state.info``).
      render_mode: ``None`` or, for gridworlds, ``"ansi"``.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        task: Any,
        seed: int | None = None,
        goal_dict: bool = False,
        render_mode: str | None = None,
    ):
        self.task = task
        self.grid = _is_grid(task)
        if render_mode is not None and not (render_mode == "ansi" and self.grid):
            raise ValueError(f"unsupported render_mode {render_mode!r} for this task")
        self.render_mode = render_mode
        self.goal_dict = bool(goal_dict)
        self._seed = seed
        self._state = None
        self._reset_fn = jax.jit(task.reset)
        self._step_fn = jax.jit(task.step)
        if self.grid:
            if goal_dict:
                raise ValueError("goal_dict is for continuous tasks")
            self._reset_to_fn = jax.jit(task.reset_to)
            self.action_space = spaces.Discrete(int(task.n_actions))
            high = np.array([task.width - 1, task.height - 1, 3], dtype=np.int64)
            self.observation_space = spaces.Box(0, high, shape=(3,), dtype=np.int64)
        else:
            low = np.asarray(task.action_low, dtype=np.float32)
            high = np.asarray(task.action_high, dtype=np.float32)
            self.action_space = spaces.Box(low, high, dtype=np.float32)
            obs = spaces.Box(-np.inf, np.inf, shape=(int(task.observation_size),), dtype=np.float32)
            if self.goal_dict:
                g = spaces.Box(-np.inf, np.inf, shape=(int(task.goal_dim),), dtype=np.float32)
                self.observation_space = spaces.Dict(
                    {"observation": obs, "achieved_goal": g, "desired_goal": g}
                )
            else:
                self.observation_space = obs

    # -- conversions -----------------------------------------------------------------------
    def _obs(self, state) -> Any:
        if self.grid:
            return np.array([state.pos[0], state.pos[1], state.dir], dtype=np.int64)
        obs = np.asarray(state.obs, dtype=np.float32)
        if not self.goal_dict:
            return obs
        return {
            "observation": obs,
            "achieved_goal": np.asarray(state.info["achieved_goal"], dtype=np.float32),
            "desired_goal": np.asarray(state.info["desired_goal"], dtype=np.float32),
        }

    def _flags(self, state) -> tuple[bool, bool]:
        if self.grid:
            return bool(state.terminated), bool(state.truncated)
        return bool(state.info["terminated"]), bool(state.info["truncated"])

    def _info(self, state) -> dict[str, Any]:
        if self.grid:
            return {"step_count": int(state.step_count)}
        return {
            k: np.asarray(v) for k, v in state.info.items() if k not in ("terminated", "truncated")
        }

    # -- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options={"layout": Layout}`` fixes a gridworld board."""
        if seed is None and self._seed is not None:
            seed, self._seed = self._seed, None
        super().reset(seed=seed)
        options = options or {}
        if options.get("layout") is not None:
            if not self.grid:
                raise ValueError("options['layout'] is for gridworld tasks")
            self._state = self._reset_to_fn(options["layout"])
        else:
            key = jax.random.key(int(self.np_random.integers(0, 2**62)))
            self._state = self._reset_fn(key)
        return self._obs(self._state), self._info(self._state)

    def step(self, action):
        """One task step; returns ``(obs, reward, terminated, truncated, info)``."""
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self.grid:
            a = np.asarray(action)
            # as Discrete.contains: an integer scalar (2.7 or "2" is not truncated/parsed)
            integer = isinstance(action, int) or (
                a.shape == () and np.issubdtype(a.dtype, np.integer)
            )
            if not (integer and self.action_space.contains(int(a))):
                raise ValueError(f"action {action!r} is not in {self.action_space}")
            a = a.astype(np.int32)
        else:
            a = _continuous_action(action, self.action_space)
        self._state = self._step_fn(self._state, a)
        terminated, truncated = self._flags(self._state)
        reward = float(self._state.reward)
        return self._obs(self._state), reward, terminated, truncated, self._info(self._state)

    def render(self):
        """``"ansi"``: the board as text (``#`` wall, ``~`` lava, ``G`` goal, arrow agent)."""
        if self.render_mode != "ansi" or self._state is None:
            return None
        return render_ascii(self._state.layout, self._state.pos, self._state.dir)
