"""mujoco-maze's static point-robot mazes beyond the U maze: ``Point4Rooms-v1``,
``PointLongCorridor-v1``.

Each maze is a :class:`envs.point_umaze.MazeSpec`, the task is :class:`envs.point_umaze.PointMaze`
(MJX) or :class:`envs.point_umaze.PointMazeC` (MuJoCo C) of it: the point robot, its step, the
manual wall collision with restitution, observation, reset and backends are those of
``PointUMaze-v1`` (:mod:`envs.point_umaze`), and everything that depends on the layout (blocks,
wall segments, goal box, evaluation goals) is derived from the spec by the same rules.

Facts (``kngwyu/mujoco-maze``, ``mujoco_maze/maze_task.py``, ``__init__.py``, ``maze_env.py``):
mujoco-maze registers ``Point{maze_id}-v{i}`` for the ``i``-th class of
``TaskRegistry.REGISTRY[maze_id]`` with ``maze_size_scaling = MAZE_SIZE_SCALING.point`` and
``max_episode_steps=1000``; ``MazeEnv`` puts cell ``(i, j)`` at ``(s·j - x_R, s·i - y_R)``
(the robot's cell at the origin), so rows are y and columns x. Reward: the goal's
``reward_scale`` (1) when ``‖xy - goal‖ ≤ threshold`` (0.6, ``MazeGoal``), which also ends
the episode (``termination``), else ``PENALTY`` = -0.0001; the point robot's inner reward is 0.

``Point4Rooms-v1`` (``TaskRegistry["4Rooms"][1]`` = ``GoalReward4Rooms``)
    Layout (row ``i`` = y, column ``j`` = x; four 3 × 3 rooms joined by four one-cell doors)::

        B B B B B B B B B
        B E E E B E E E B
        B E E E E E E E B
        B E E E B E E E B
        B B E B B B E B B
        B E E E B E E E B
        B E E E E E E E B
        B R E E B E E E B
        B B B B B B B B B

    Scaling 4 (``Scaling(ant=4.0, point=4.0, swimmer=4.0)``); goal ``(6·s, -6·s) = (24, -24)``
    (the far corner of the opposite room), threshold 0.6, penalty -0.0001. Free area
    ``x ∈ [-2, 26]``, ``y ∈ [-26, 2]`` (the goal box, ``MazeEnv._xy_limits``); 40 free cells,
    640 evaluation goals; the goal is 12 cells from the start (breadth-first over free cells).

``PointLongCorridor-v1`` (``TaskRegistry["LongCorridor"][1]`` = ``GoalRewardLongCorridor``)
    Layout (one winding corridor of 19 cells, one cell wide)::

        B B B B B B B B B
        B R B E E E B E B
        B E B E B E B E B
        B E B E B E B E B
        B E E E B E E E B
        B B B B B B B B B

    Scaling 4 (``Scaling(ant=2.0, point=4.0, swimmer=2.0)``); goal ``(1·s, 3·s) = (4, 12)``,
    threshold 0.6, penalty -0.0001 (``GoalRewardUMaze``'s, which it subclasses). Free area
    ``x ∈ [-2, 26]``, ``y ∈ [-2, 14]``; 304 evaluation goals. mujoco-maze's goal is only 4
    cells from the start; the corridor's far end ``(24, 0)`` is 18 cells away, so the
    evaluation goals (the whole corridor) span paths 4.5 times as long as the U maze's.

Evaluation goals (the U maze's rule, :func:`envs.point_umaze.evaluation_goals`): the centres
of the 1 × 1 cells of the goal box that lie in a free cell and outside every block grown by
the robot radius 0.4; with scaling 4 that is 16 per free cell.

Not here: mujoco-maze's ``BlockMaze`` (``GoalRewardBlockMaze``) has a movable ``XY_BLOCK``
cell: a pushable body with two slide joints whose position is part of the observation
(``OBSERVE_BLOCKS``) and that changes every geom's ``solimp``; it is not a static layout and
needs a model of its own.
"""

from __future__ import annotations

from typing import Any

from envs import mujoco_c
from envs.base import check_options
from envs.point_umaze import U_MAZE, MazeSpec, PointMaze, PointMazeC, make_point_umaze

__all__ = ["FOUR_ROOMS", "LONG_CORRIDOR", "MAZES", "make_point_maze"]

#: ``GoalReward4Rooms.create_maze()`` and its goal ``(6, -6)·scaling``.
FOUR_ROOMS = MazeSpec(
    name="4Rooms",
    task_class="GoalReward4Rooms",
    version=1,
    layout=(
        "BBBBBBBBB",
        "BEEEBEEEB",
        "BEEEEEEEB",
        "BEEEBEEEB",
        "BBEBBBEBB",
        "BEEEBEEEB",
        "BEEEEEEEB",
        "BREEBEEEB",
        "BBBBBBBBB",
    ),
    goal=(6.0, -6.0),
)

#: ``GoalRewardLongCorridor.create_maze()`` and its default goal ``(1, 3)·scaling``.
LONG_CORRIDOR = MazeSpec(
    name="LongCorridor",
    task_class="GoalRewardLongCorridor",
    version=1,
    layout=(
        "BBBBBBBBB",
        "BRBEEEBEB",
        "BEBEBEBEB",
        "BEBEBEBEB",
        "BEEEBEEEB",
        "BBBBBBBBB",
    ),
    goal=(1.0, 3.0),
)

#: The point mazes by mujoco-maze maze id.
MAZES: dict[str, MazeSpec] = {m.name: m for m in (U_MAZE, FOUR_ROOMS, LONG_CORRIDOR)}


def make_point_maze(maze: str, physics: str = "auto", **opts: Any) -> PointMaze:
    """Factory registered as ``Point4Rooms-v1`` (``maze="4Rooms"``) and
    ``PointLongCorridor-v1`` (``maze="LongCorridor"``); ``maze="UMaze"`` is
    :func:`envs.point_umaze.make_point_umaze`.

    ``physics``: ``"mjx"`` (:class:`envs.point_umaze.PointMaze`), ``"c"``
    (:class:`envs.point_umaze.PointMazeC`) or ``"auto"`` (C on the CPU, MJX on an
    accelerator); ``opts``: the options of :class:`envs.point_umaze.PointMaze`.
    """
    if maze not in MAZES:
        raise ValueError(f"unknown maze {maze!r}; known mazes: {', '.join(MAZES)}")
    spec = MAZES[maze]
    if spec is U_MAZE:
        return make_point_umaze(physics, **opts)
    check_options(spec.task_id, PointMaze.__init__, opts, extra=("physics",))
    kind = mujoco_c.resolve_physics(spec.task_id, physics)
    return (PointMazeC if kind == "c" else PointMaze)(spec, **opts)
