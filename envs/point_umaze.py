"""mujoco-maze ``PointUMaze-v1`` as a pure, jit-able, vmap-able MuJoCo MJX task.

The task is rebuilt from the facts of mujoco-maze (``kngwyu/mujoco-maze``: ``point.py``,
``maze_env.py``, ``maze_env_utils.py``, ``maze_task.py``, ``assets/point.xml``); see
replication §3. Nothing of the package is imported (it needs ``mujoco-py``).

Maze
    U layout (row ``i`` = y, column ``j`` = x, ``B`` block, ``R`` robot start, ``E`` empty)::

        B B B B B
        B R E E B
        B B B E B
        B E E E B
        B B B B B

    Scaling ``s = 4``: the cell ``(i, j)`` is centred at ``(s·j - 4, s·i - 4)`` so that the
    robot starts at the origin; every block is a box geom of half-size ``(2, 2, 1)`` centred at
    height 1 (``contype = conaffinity = 1``). The free area is ``x, y ∈ [-2, 10]`` minus the
    middle block; the task's goal is ``(0, 2·s) = (0, 8)``.

Point robot (``point.xml``)
    timestep 0.02 s, RK4; body ``torso`` at the origin with slide joints ``x``, ``y`` and a
    hinge ``θ`` about z (no limits, damping or armature); geoms ``pointbody`` (sphere r 0.5 at
    height 0.5) and ``pointarrow`` (box half-size ``(0.5, 0.1, 0.1)`` at ``(0.6, 0, 0.5)``),
    density 100, friction ``(1, 0.5, 0.5)``, condim 3, ``conaffinity = 0`` (they collide with
    the floor plane and the blocks), ``solimp = (0.9, 0.99, 0.001)`` ("modified from rllab to
    prevent the point from going through the wall"; the other geoms keep MuJoCo's default;
    ``geom_solimp="mujoco_default"`` leaves it out). Two motors exist only to carry the action
    ranges ``a ∈ [-1, 1] × [-0.25, 0.25]``; their controls stay zero.

Step (``PointEnv.step`` inside ``MazeEnv.step``), for the action ``a = (a₀, a₁)``::

    θ' = θ + a₁, wrapped once: θ' += 2π if θ' < -π; θ' -= 2π if θ' > π
    x' = x + cos θ'·a₀,  y' = y + sin θ'·a₀          (kinematic, not through forces)
    q̇' = clip(q̇, -10, 10)
    (q, q̇) ← one MuJoCo physics step from (x', y', θ'; q̇')   (contacts with blocks and floor)

then the manual collision against the wall segments (block edges that face a free cell, pushed
out by the robot radius 0.4): if the move ``p_old → p_new`` of the xy position crosses a
segment, take the crossing ``h`` nearest to ``p_old`` and the mirror image ``r`` of ``p_new``
in that segment's line; the position becomes ``h + 0.8·(r - h)``, or ``p_old`` if the move
``p_old → h + 0.8·(r - h)`` still crosses a segment. Velocities are left as the physics step
made them.

Observation ``[x, y, θ, ẋ, ẏ, θ̇, 0.001·t]`` (``t`` the step count after the step); the
achieved goal is ``(x, y)``. Reward (``GoalRewardUMaze``): ``1`` if ``‖(x, y) - (0, 8)‖ ≤ 0.6``
else ``-0.0001``; that event also terminates. mujoco-maze registers the task with
``max_episode_steps=1000`` (truncation). Reset: ``q = q₀ + U(-0.1, 0.1)³``,
``q̇ = U[0, 0.1)³`` (the distribution of the recorded reference resets; mujoco-maze's source
draws ``0.1·N(0, 1)`` for ``q̇``, see :data:`RESET_QVEL_NOTE`).

Evaluation goals (replication §3, RA): :func:`evaluation_goals`, the 112 centres of the 1 × 1
cells of ``[-2, 10]²`` that lie in a free maze cell and outside every block grown by 0.4.

MJX port (choices that keep the MuJoCo C dynamics but make MJX cheaper): the arrow-floor pair
(never in contact) is filtered out; MJX runs each collision function on the 4 nearest pairs
only (``max_geom_pairs``); the Newton solver is capped at 10 iterations and 10 line-search
steps (bitwise the same results on the recorded states); RK4 is a ``lax.scan`` over its four
stages with one traced ``forward`` (:func:`rk4_step`); on the CPU its Cholesky factorisations
are plain JAX ops (:mod:`envs.mjx_linalg`: jaxlib 0.10's LAPACK kernel can deadlock XLA's
thread pool). Actions are not clipped (the reference does not clip either).
``benchmarks/reference_loops.py`` runs the same model and logic on MuJoCo C (float64) in a
Python loop, the CPU baseline.

Other layouts: everything that depends on the maze (blocks of the model, wall segments, goal,
goal box, evaluation goals, threshold, penalty, episode length) is read from a
:class:`MazeSpec`; :data:`U_MAZE` is the U maze above. :class:`PointMaze` / :class:`PointMazeC`
build the task of any spec, :class:`PointUMaze` / :class:`PointUMazeC` are those of
:data:`U_MAZE`; :mod:`envs.point_maze` holds mujoco-maze's other static point mazes
(``Point4Rooms-v1``, ``PointLongCorridor-v1``).

Physics backends (``envs.make("PointUMaze-v1", physics=...)``): ``"mjx"`` is the MJX port
(:class:`PointUMaze`); ``"c"`` (:class:`PointUMazeC`) runs the whole step on the MuJoCo C
engine and NumPy in float64 from inside ``jit`` (one batched host callback,
:func:`envs.mujoco_c.batched_callback`), the same computation as the reference loop of
``benchmarks/reference_loops.py``; ``"warp"`` (:class:`PointUMazeWarp`) is the MJX port with
the physics step on MJX-Warp (MuJoCo-Warp's own RK4 ``step``, one call per env step for the
batch; NVIDIA GPUs, the CPU too, slowly); ``"auto"`` (default) is C on the CPU and MJX on an
accelerator: MJX-Warp's float32 kinematics put the sphere on the floor less often than the C
engine does (a faster robot), MJX's port follows it (:data:`envs.mujoco_c.WARP_AUTO_TASKS`).

Parity with the recording (``tests/data/point_umaze_v1.npz``, measured in
``tests/test_point_umaze.py``): with ``point.xml``'s ``solimp="0.9 0.99 0.001"`` on the robot
geoms (the default, ``geom_solimp="reference"``), MuJoCo C 4.0 in float64 on this model, from
the recorded states with the recorded float64 actions, reproduces 4792 of the 4800 recorded
steps to 1e-9 (99.8 %), and whole episodes stay within 1e-9 of the recorded xy for a median of
30.5 steps (one for all 300). Without the attribute (``geom_solimp="mujoco_default"``, the
model of the runs recorded before it was added) it reproduced 31.9 % of the steps, a gap that
this docstring used to put down to the recording's "other MuJoCo build"; it was the missing
``solimp``. What is left is round-off: the sphere rests exactly on the floor plane (distance
0) and the body has no z freedom, so the sphere-floor contact acts as a velocity damper that
switches on or off with the last bits of each RK4 stage, and now and then the recording's
arithmetic differs from this build's in the last bit (a 1e-16 difference, then a contact
switch). Through the task's float32 interface (states and actions rounded; the recorded
actions are float64) one-step position errors vs the recording are median 1.1e-5, 90 %
5.2e-3 (C backend) and 7.5e-5, 6.2e-3 (this MJX port, float32; 1.4e-4, 6.3e-3 without the
attribute); whole episodes stay within 1e-3 for a median of 7 (C) and 4 (MJX) steps, within
0.1 for 21 and 25.5. Kinematics, clip, manual collision, observation, reward and done are
exact (reward and done match everywhere).

Which states get that floor contact is decided by the last bit of ``w² + z²``, the z entry of
the body's rotation matrix, from ``w = cos(θ/2)`` and ``z = sin(θ/2)`` of the hinge. XLA's
float32 ``cos`` and ``sin`` on a GPU round one ulp high in about a tenth of the states (on the
CPU they are nearly always correctly rounded), which made the sum round to 1, so no contact,
more often, and MJX's robot on a GPU faster than the C engine's. On accelerators the port
therefore traces its ``cos`` and ``sin`` (the kinematic update's and MJX's) as float64 values
rounded to float32 (:mod:`envs.mjx_trig`, ``PE_JAX_MJX_TRIG``); on an H200 that makes its
one-step speeds from the C engine's states as often higher as lower (sign test p = 0.24
against 1e-9 before) and its random roll-outs as fast as the C engine's (1.400 against 1.397,
1.826 before). The CPU keeps XLA's own functions and so its results' bits.
"""

# ruff: noqa: E402  (mujoco.mjx is imported after envs.mjx_import silences its Warp notices)
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.mjx_import import import_mjx

import_mjx()

from brax.envs.base import Env, State
from mujoco import mjx

from envs import mujoco_c
from envs.base import check_options
from envs.mjx_linalg import plain_cholesky
from envs.mjx_trig import accurate_trig
from envs.mjx_warp import WarpData, batch_data, over_copies
from envs.mjx_warp import put_data as put_warp_data
from envs.mjx_warp import put_model as put_warp_model

#: The U maze of mujoco-maze's ``GoalRewardUMaze.create_maze`` (rows are y, columns x).
U_LAYOUT: tuple[str, ...] = ("BBBBB", "BREEB", "BBBEB", "BEEEB", "BBBBB")
#: ``maze_size_scaling`` of the point robot in the UMaze tasks.
MAZE_SCALING = 4.0
#: ``maze_height``: blocks are ``maze_height·scaling = 2`` high.
MAZE_HEIGHT = 0.5
#: ``PointEnv.RADIUS``: how far the wall segments are pushed out of the blocks.
COLLISION_RADIUS = 0.4
#: ``MazeEnv(restitution_coef=0.8)``.
RESTITUTION = 0.8
#: ``PointEnv.VELOCITY_LIMITS``.
VELOCITY_LIMIT = 10.0
#: ``GoalRewardUMaze``: goal at ``(0, 2·scaling)``, threshold 0.6, step penalty -0.0001.
GOAL = (0.0, 2.0 * MAZE_SCALING)
SUCCESS_THRESHOLD = 0.6
PENALTY = -0.0001
#: ``gym.envs.register(..., max_episode_steps=1000)`` in mujoco-maze's ``__init__``.
EPISODE_LENGTH = 1000
#: Reset noise half-width on ``qpos`` and width on ``qvel``.
RESET_NOISE = 0.1
RESET_QVEL_NOTE = (
    "mujoco-maze's PointEnv.reset_model draws qvel = 0.1*randn; the recorded reference resets "
    "(tests/data/point_umaze_v1.npz) all lie in [0, 0.1), i.e. 0.1*U[0, 1): we follow the "
    "recording and replication §3."
)
#: MJX ``max_geom_pairs``: collision pairs per collision function (see :func:`maze_xml`).
MAX_GEOM_PAIRS = 4
#: MJX solver iteration cap (see :class:`PointUMaze`).
SOLVER_ITERATIONS = 10
#: Moves shorter than this are no moves (``CollisionDetector.detect``).
_MIN_MOVE = 1e-8
#: ``solimp`` of the robot's geoms (``pointbody``, ``pointarrow``) by ``geom_solimp`` option:
#: ``"reference"`` is ``point.xml``'s (mujoco-maze: "modified from rllab to prevent the point
#: from going through the wall"); ``"mujoco_default"`` leaves the attribute out (MuJoCo's
#: default ``0.9 0.95 0.001 0.5 2``), the model of every PointUMaze run recorded before the
#: attribute was added (``docs/recorded/``).
GEOM_SOLIMP: dict[str, str | None] = {"reference": "0.9 0.99 0.001", "mujoco_default": None}
#: ``box_box`` of the point mazes on MJX-Warp: how MuJoCo-Warp collides the robot's arrow (a
#: box) with the maze's blocks. ``"primitive"``: its box-box collider, the algorithm of MuJoCo's
#: C engine (``mjc_BoxBox``, which the C engine runs for every box-box pair whatever
#: ``mjDSBL_NATIVECCD`` says); ``"ccd"``: MuJoCo-Warp's own default, its general convex
#: collision (GJK/EPA).
BOX_BOX = ("primitive", "ccd")


def _cell_centre(i: int, j: int, layout: tuple[str, ...], scaling: float) -> tuple[float, float]:
    """Centre ``(x, y)`` of cell ``(i, j)``, with the robot's start cell at the origin."""
    (ri, rj) = next((a, b) for a, row in enumerate(layout) for b, c in enumerate(row) if c == "R")
    return (j - rj) * scaling, (i - ri) * scaling


def maze_xml(
    layout: tuple[str, ...] = U_LAYOUT,
    scaling: float = MAZE_SCALING,
    max_geom_pairs: int = MAX_GEOM_PAIRS,
    solver: str = "Newton",
    floor_contact: bool = True,
    floor_height: float = 0.0,
    model_name: str = "point_umaze",
    geom_solimp: str = "reference",
) -> str:
    """MJCF of the point robot in the maze (physics facts of ``point.xml`` + ``MazeEnv``).

    Only what changes the dynamics is kept (no textures, lights, goal marker). Blocks are box
    geoms of half-size ``(s/2, s/2, h·s/2)`` at height ``h·s/2`` (``h = 0.5``).

    Two changes that leave the MuJoCo C dynamics unchanged but make MJX cheaper:

    * the arrow box never meets the floor (its lowest face is at z = 0.4 and the body cannot
      move in z or tilt), so that pair is filtered out by collision bits: floor
      ``contype=1, conaffinity=2``, sphere ``contype=3``, arrow ``contype=1`` (sphere-floor,
      sphere-block and arrow-block pairs remain);
    * ``max_geom_pairs`` (an MJX custom numeric; -1 = all): MJX runs each collision function
      only on the nearest pairs by bounding sphere. The robot can touch at most three blocks at
      once (a corner), so 4 loses nothing.

    ``floor_contact=False`` drops the sphere-floor contact and ``floor_height`` moves the floor
    plane (the reference: contact on, height 0); both are knobs for experiments only. Measured
    (on the model without the robot's ``solimp``):
    raising the floor by 2e-7 (a contact that is always on in float32) moves the MJX one-step
    error against the recording from a median of 1.4e-4 to 1.4e-3, and dropping the floor
    shortens the replays (within 1e-3: median 3 instead of 4.5 steps). ``model_name`` only
    names the model.

    ``geom_solimp`` (:data:`GEOM_SOLIMP`): ``"reference"`` (default) sets ``point.xml``'s
    ``solimp="0.9 0.99 0.001"`` on both robot geoms; ``"mujoco_default"`` leaves it out, which
    gives the model (the same XML text) of the recorded runs made before it was added.
    """
    if geom_solimp not in GEOM_SOLIMP:
        raise ValueError(f"geom_solimp must be one of {tuple(GEOM_SOLIMP)}, got {geom_solimp!r}")
    solimp = GEOM_SOLIMP[geom_solimp]
    robot_imp = "" if solimp is None else f' solimp="{solimp}"'
    half = 0.5 * scaling
    hz = 0.5 * MAZE_HEIGHT * scaling
    blocks = []
    for i, row in enumerate(layout):
        for j, c in enumerate(row):
            if c == "B":
                x, y = _cell_centre(i, j, layout, scaling)
                blocks.append(
                    f'<geom name="block_{i}_{j}" type="box" pos="{x} {y} {hz}" '
                    f'size="{half} {half} {hz}" contype="1" conaffinity="1"/>'
                )
    floor_bits = 'contype="1" conaffinity="2"' if floor_contact else 'contype="0" conaffinity="0"'
    custom = (
        f'<custom><numeric name="max_geom_pairs" data="{int(max_geom_pairs)}"/></custom>'
        if max_geom_pairs >= 0
        else ""
    )
    return f"""<mujoco model="{model_name}">
  <compiler inertiafromgeom="true" angle="degree" coordinate="local"/>
  <option timestep="0.02" integrator="RK4" solver="{solver}"/>
  {custom}
  <default>
    <joint limited="false" armature="0" damping="0"/>
    <geom condim="3" conaffinity="0" margin="0" friction="1 0.5 0.5" density="100"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" pos="0 0 {floor_height!r}" size="40 40 40" {floor_bits}
          condim="3"/>
    <body name="torso" pos="0 0 0">
      <geom name="pointbody" type="sphere" contype="3" size="0.5" pos="0 0 0.5"{robot_imp}/>
      <geom name="pointarrow" type="box" size="0.5 0.1 0.1" pos="0.6 0 0.5"{robot_imp}/>
      <joint name="ballx" type="slide" axis="1 0 0" pos="0 0 0"/>
      <joint name="bally" type="slide" axis="0 1 0" pos="0 0 0"/>
      <joint name="rot" type="hinge" axis="0 0 1" pos="0 0 0" limited="false"/>
    </body>
    {"".join(blocks)}
  </worldbody>
  <actuator>
    <motor joint="ballx" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="rot" ctrlrange="-0.25 0.25" ctrllimited="true"/>
  </actuator>
</mujoco>"""


def wall_segments(
    layout: tuple[str, ...] = U_LAYOUT,
    scaling: float = MAZE_SCALING,
    radius: float = COLLISION_RADIUS,
) -> np.ndarray:
    """The manual-collision segments ``(n, 2, 2)`` (``[k, 0]`` start, ``[k, 1]`` end point).

    For every block (row-major) and every neighbour direction ``(dx, dy)`` in the order
    ``(0, -1), (-1, 0), (0, 1), (1, 0)`` whose cell is free (``R`` or ``E``, inside the grid),
    the block's side facing it, on the block square grown by ``radius``: with
    ``[x₋, x₊] × [y₋, y₊] = centre ± (s/2 + radius)``, from
    ``(x₊ if dx = 1 else x₋, y₊ if dy = 1 else y₋)`` to
    ``(x₋ if dx = -1 else x₊, y₋ if dy = -1 else y₊)``. The order fixes ties (first wins).
    """
    h, w = len(layout), len(layout[0])

    def free(i: int, j: int) -> bool:
        return 0 <= i < h and 0 <= j < w and layout[i][j] in "RE"

    segs = []
    off = 0.5 * scaling + radius
    for i in range(h):
        for j in range(w):
            if layout[i][j] != "B":
                continue
            xc, yc = _cell_centre(i, j, layout, scaling)
            x0, x1, y0, y1 = xc - off, xc + off, yc - off, yc + off
            for dx, dy in ((0, -1), (-1, 0), (0, 1), (1, 0)):
                if not free(i + dy, j + dx):
                    continue
                p = (x1 if dx == 1 else x0, y1 if dy == 1 else y0)
                q = (x0 if dx == -1 else x1, y0 if dy == -1 else y1)
                segs.append((p, q))
    return np.asarray(segs, dtype=np.float64)


def evaluation_goals(
    layout: tuple[str, ...] = U_LAYOUT,
    scaling: float = MAZE_SCALING,
    radius: float = COLLISION_RADIUS,
    spacing: float = 1.0,
) -> np.ndarray:
    """Evaluation goals ``(n, 2)`` (replication §3, RA): centres of a ``spacing`` grid.

    The grid tiles the bounding box of the free cells (for the U maze ``[-2, 10]²``, 12 × 12
    cells of 1 × 1, centres at ``-1.5, -0.5, …, 9.5``). A centre is kept iff it lies in a free
    maze cell and outside every block square grown by the collision radius
    (``|x - x_b| < s/2 + radius`` and ``|y - y_b| < s/2 + radius`` excludes it), i.e. where the
    robot's centre can be. Order: row-major over y then x. U maze: 112 goals (the bottom
    corridor 48, the right column 16, the top corridor 48).
    """
    free = [
        _cell_centre(i, j, layout, scaling)
        for i, row in enumerate(layout)
        for j, c in enumerate(row)
        if c in "RE"
    ]
    blocks = [
        _cell_centre(i, j, layout, scaling)
        for i, row in enumerate(layout)
        for j, c in enumerate(row)
        if c == "B"
    ]
    half = 0.5 * scaling
    fx = np.array([p[0] for p in free])
    fy = np.array([p[1] for p in free])
    xs = np.arange(fx.min() - half + 0.5 * spacing, fx.max() + half, spacing)
    ys = np.arange(fy.min() - half + 0.5 * spacing, fy.max() + half, spacing)
    goals = []
    grown = half + radius
    for y in ys:
        for x in xs:
            in_free = any(abs(x - cx) < half and abs(y - cy) < half for cx, cy in free)
            in_wall = any(abs(x - bx) < grown and abs(y - by) < grown for bx, by in blocks)
            if in_free and not in_wall:
                goals.append((x, y))
    return np.asarray(goals, dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class MazeSpec:
    """One static mujoco-maze point-robot maze: its cell grid and the facts of its ``MazeTask``.

    Attributes:
      name: mujoco-maze's maze id (``TaskRegistry`` key), e.g. ``"UMaze"``, ``"4Rooms"``.
      task_class: the ``maze_task.py`` class the facts come from, e.g. ``"GoalRewardUMaze"``.
      version: its index in ``TaskRegistry.REGISTRY[name]``: the task id is
        ``f"Point{name}-v{version}"`` (:attr:`task_id`), as mujoco-maze's ``__init__``
        registers it.
      layout: ``create_maze()`` as strings, row ``i`` = y, column ``j`` = x: ``B`` block
        (``MazeCell.BLOCK``), ``E`` empty, ``R`` the robot's start (``MazeCell.ROBOT``, one).
        Only static cells: movable blocks, chasms and balls change the model and are not
        supported.
      goal: the goal in units of the scaling (``MazeGoal(np.array(goal) * scale)``).
      scaling: ``MAZE_SIZE_SCALING.point``.
      threshold: ``MazeGoal.threshold`` (success radius).
      penalty: ``PENALTY``, the reward of a step that does not reach the goal (reaching gives
        the goal's ``reward_scale`` 1).
      episode_length: ``max_episode_steps`` of the gym registration.
    """

    name: str
    task_class: str
    version: int
    layout: tuple[str, ...]
    goal: tuple[float, float]
    scaling: float = MAZE_SCALING
    threshold: float = SUCCESS_THRESHOLD
    penalty: float = PENALTY
    episode_length: int = EPISODE_LENGTH

    def __post_init__(self) -> None:
        rows = self.layout
        if not rows or any(len(r) != len(rows[0]) for r in rows):
            raise ValueError(f"{self.name}: the layout must be a non-empty rectangle of cells")
        bad = sorted({c for r in rows for c in r} - set("BER"))
        if bad:
            raise ValueError(f"{self.name}: cells {bad} are not static cells B, E, R")
        if sum(r.count("R") for r in rows) != 1:
            raise ValueError(f"{self.name}: the layout needs exactly one robot start R")
        if not self.in_free_cell(self.goal_xy):
            raise ValueError(f"{self.name}: the goal {self.goal_xy} is not in a free cell")

    @property
    def task_id(self) -> str:
        """mujoco-maze's gym id of the point-robot task, e.g. ``"PointUMaze-v1"``."""
        return f"Point{self.name}-v{self.version}"

    @property
    def goal_xy(self) -> tuple[float, float]:
        """The goal position ``goal · scaling``."""
        return (self.goal[0] * self.scaling, self.goal[1] * self.scaling)

    def cell_centre(self, i: int, j: int) -> tuple[float, float]:
        """Centre ``(x, y)`` of cell ``(i, j)`` (the start cell at the origin)."""
        return _cell_centre(i, j, self.layout, self.scaling)

    def cells(self, kinds: str) -> list[tuple[int, int]]:
        """The cells ``(i, j)`` whose letter is in ``kinds`` (row-major)."""
        return [(i, j) for i, r in enumerate(self.layout) for j, c in enumerate(r) if c in kinds]

    def in_free_cell(self, xy: tuple[float, float]) -> bool:
        """Whether ``xy`` lies inside (or on the edge of) a free cell."""
        half = 0.5 * self.scaling
        return any(
            abs(xy[0] - x) <= half and abs(xy[1] - y) <= half
            for x, y in (self.cell_centre(i, j) for i, j in self.cells("RE"))
        )

    def goal_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of the free cells' bounding box (``MazeEnv._xy_limits``), float32.

        U maze: ``[-2, -2]``, ``[10, 10]``.
        """
        free = np.array([self.cell_centre(i, j) for i, j in self.cells("RE")])
        half = 0.5 * self.scaling
        low, high = free.min(0) - half, free.max(0) + half
        return low.astype(np.float32), high.astype(np.float32)

    def segments(self, radius: float = COLLISION_RADIUS) -> np.ndarray:
        """:func:`wall_segments` of this maze."""
        return wall_segments(self.layout, self.scaling, radius)

    def eval_goals(self) -> np.ndarray:
        """:func:`evaluation_goals` of this maze (the U maze's rule: 1 × 1 cells)."""
        return evaluation_goals(self.layout, self.scaling)

    def xml(self, **options: Any) -> str:
        """:func:`maze_xml` of this maze (``options``: its keyword options), named
        ``point_<name>`` (U maze: ``point_umaze``)."""
        options.setdefault("model_name", f"point_{self.name.lower()}")
        return maze_xml(self.layout, self.scaling, **options)


#: ``GoalRewardUMaze`` (``TaskRegistry["UMaze"][1]``): the maze of ``PointUMaze-v1``.
U_MAZE = MazeSpec(
    name="UMaze", task_class="GoalRewardUMaze", version=1, layout=U_LAYOUT, goal=(0.0, 2.0)
)


# --- manual segment collision (MazeEnv.step + CollisionDetector) -----------------------------


def _cross(a: jax.Array, b: jax.Array) -> jax.Array:
    """2-d cross product ``a × b = a_x b_y - a_y b_x`` over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


class Crossing(NamedTuple):
    """The nearest crossing of a move with the wall segments."""

    hit: jax.Array  # () bool: the move crosses at least one segment
    point: jax.Array  # (2,) crossing point h nearest to the move's start
    reflection: jax.Array  # (2,) mirror image of the move's end in that segment's line


def detect_crossing(old: jax.Array, new: jax.Array, segments: jax.Array) -> Crossing:
    """``CollisionDetector.detect(old, new)`` for segments ``(n, 2, 2)``.

    A move ``m = new - old`` with ``‖m‖ > 1e-8`` crosses segment ``p₁ → p₂`` (``v = p₂ - p₁``)
    iff ``(v × (old - p₁))·(v × (new - p₁)) ≤ 0`` and ``(m × (p₁ - old))·(m × (p₂ - old)) ≤ 0``
    (touching counts). The crossing is ``h = old + (v × (p₁ - old))/(v × m)·m``; the mirror
    image of ``new`` is ``2·proj - new`` with ``proj = p₁ + v·((new - p₁)·v)/‖v‖²``. Among the
    crossings the one with the smallest ``‖h - old‖`` wins (the first on ties). A move parallel
    to a segment (``v × m = 0``), a division by zero in the reference, counts as no crossing.
    """
    p1, p2 = segments[:, 0], segments[:, 1]
    v = p2 - p1
    m = new - old
    moved = jnp.sqrt(jnp.sum(m * m)) > _MIN_MOVE
    line_splits_move = _cross(v, old - p1) * _cross(v, new - p1) <= 0.0
    move_splits_line = _cross(m, p1 - old) * _cross(m, p2 - old) <= 0.0
    denom = _cross(v, m)
    ok = denom != 0.0
    hit = moved & line_splits_move & move_splits_line & ok
    scale = _cross(v, p2 - old) / jnp.where(ok, denom, 1.0)
    point = old + scale[:, None] * m
    proj = p1 + v * (jnp.sum((new - p1) * v, axis=-1) / jnp.sum(v * v, axis=-1))[:, None]
    refl = 2.0 * proj - new
    dist = jnp.where(hit, jnp.sqrt(jnp.sum((point - old) ** 2, axis=-1)), jnp.inf)
    k = jnp.argmin(dist)
    return Crossing(hit=jnp.any(hit), point=point[k], reflection=refl[k])


def resolve_collision(
    old: jax.Array, new: jax.Array, segments: jax.Array, restitution: float = RESTITUTION
) -> jax.Array:
    """Position after the manual collision (``MazeEnv.step``), shape ``(2,)``.

    ``p = h + e·(r - h)`` (``e`` = restitution) if ``old → new`` crosses a wall, then ``old`` if
    ``old → p`` crosses one too; ``new`` if there is no crossing.
    """
    c = detect_crossing(old, new, segments)
    bounced = c.point + restitution * (c.reflection - c.point)
    again = detect_crossing(old, bounced, segments).hit
    return jnp.where(c.hit, jnp.where(again, old, bounced), new)


def kinematic_update(qpos: jax.Array, qvel: jax.Array, action: jax.Array):
    """``PointEnv.step`` before the physics: returns ``(qpos', qvel')``.

    ``θ' = wrap(θ + a₁)`` (one ``±2π`` correction), ``x' = x + cos θ'·a₀``,
    ``y' = y + sin θ'·a₀``, ``q̇' = clip(q̇, -10, 10)``.
    """
    theta = qpos[2] + action[1]
    theta = jnp.where(
        theta < -jnp.pi, theta + 2 * jnp.pi, jnp.where(theta > jnp.pi, theta - 2 * jnp.pi, theta)
    )
    with accurate_trig():  # float64-rounded on accelerators: see envs.mjx_trig
        x = qpos[0] + jnp.cos(theta) * action[0]
        y = qpos[1] + jnp.sin(theta) * action[0]
    qpos = jnp.stack([x, y, theta])
    return qpos, jnp.clip(qvel, -VELOCITY_LIMIT, VELOCITY_LIMIT)


#: RK4 tableau as stages: state offset ``a_i`` (times the previous stage's derivative) and
#: weight ``b_i``; stage 0 is the start state itself.
_RK4_STAGES = np.array([[0.0, 1 / 6], [0.5, 1 / 3], [0.5, 1 / 3], [1.0, 1 / 6]])


def rk4_step(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    """One MuJoCo RK4 step (``mj_RungeKutta``) for hinge/slide joints, one ``forward`` traced.

    With ``x = (q, q̇)`` and ``F(x) = (q̇, q̈(x))`` from ``mjx.forward`` (collision,
    constraints and solver included)::

        k₀ = F(x₀),  k₁ = F(x₀ + h/2·k₀),  k₂ = F(x₀ + h/2·k₁),  k₃ = F(x₀ + h·k₂)
        x₁ = x₀ + h·(k₀ + 2k₁ + 2k₂ + k₃)/6

    The four stages run as a ``lax.scan`` (MJX's own ``rungekutta4`` traces ``forward`` four
    times), which keeps the compile time down. Positions integrate linearly, exact for the
    point robot's slide and hinge joints (no quaternions). The solver warm start of every stage
    is the input's ``qacc_warmstart``; the result carries the last stage's ``qacc`` as the next
    warm start, as MJX does.
    """
    return _rk4(model, data, count=False)[0]


def rk4_solver_iterations(model: mjx.Model, data: mjx.Data) -> jax.Array:
    """The Newton solver's iterations in each of :func:`rk4_step`'s four stages from ``data``
    (``(4,)`` int32, MJX's ``solver_niter``): how often the solver's loop ran, a diagnostic of
    what one env step costs (each iteration runs a line search of ``ls_iterations`` steps)."""
    return _rk4(model, data, count=True)[1]


def _rk4(model: mjx.Model, data: mjx.Data, count: bool) -> tuple[mjx.Data, jax.Array | None]:
    """:func:`rk4_step`'s result and, with ``count``, the solver iterations of its stages
    (``None`` without: the step's traced program is then the step's alone)."""
    h = model.opt.timestep
    q0, v0 = data.qpos, data.qvel

    def stage(carry, ab):
        sum_v, sum_a, k_v, k_a, _ = carry
        a, b = ab[0], ab[1]
        # no LAPACK potrf on the CPU (envs.mjx_linalg); on accelerators the hinge's cos and
        # sin rounded from float64, which decide the floor contact (envs.mjx_trig)
        with plain_cholesky(), accurate_trig():
            d = mjx.forward(model, data.replace(qpos=q0 + a * h * k_v, qvel=v0 + a * h * k_a))
        carry = (sum_v + b * d.qvel, sum_a + b * d.qacc, d.qvel, d.qacc, d.qacc)
        return carry, (d._impl.solver_niter if count else None)

    zero = jnp.zeros_like(v0)
    carry0 = (zero, zero, zero, zero, zero)
    stages = jnp.asarray(_RK4_STAGES, v0.dtype)
    (sum_v, sum_a, _, _, qacc), niter = jax.lax.scan(stage, carry0, stages)
    out = data.replace(
        qpos=q0 + h * sum_v,
        qvel=v0 + h * sum_a,
        qacc=qacc,
        qacc_warmstart=qacc,
        time=data.time + h,
    )
    return out, (niter.astype(jnp.int32) if count else None)


class PointMaze(Env):
    """A mujoco-maze point-robot maze task (:class:`MazeSpec`) on MJX, following Brax's ``Env``
    (see :mod:`envs.base`); :class:`PointUMaze` is the U maze's.

    ``state.pipeline_state`` is the ``mjx.Data``; ``state.info`` holds ``achieved_goal`` (2,),
    ``desired_goal`` (2,), ``step_count`` int32, ``terminated``/``truncated``/``success`` bool.
    """

    observation_size_: int = 7

    #: ``"mjx"`` (this class) or ``"c"`` (:class:`PointMazeC`).
    physics = "mjx"

    def __init__(
        self,
        maze: MazeSpec = U_MAZE,
        episode_length: int | None = None,
        reset_noise: float = RESET_NOISE,
        floor_contact: bool = True,
        solver_iterations: int | None = None,
        ls_iterations: int | None = None,
        geom_solimp: str = "reference",
        box_box: str = "primitive",
    ):
        """Build the MuJoCo model and its physics (MJX here, MuJoCo C in :class:`PointMazeC`).

        Args:
          maze: the maze (layout, goal, threshold, penalty, episode length).
          episode_length: truncation horizon (``None``: the maze's, mujoco-maze's 1000).
          reset_noise: half-width of the ``qpos`` noise, width of the ``qvel`` noise.
          floor_contact: keep the sphere-floor contact of the reference (see
            :func:`maze_xml`); ``False`` drops it (a variant for experiments).
          solver_iterations, ls_iterations: Newton solver caps. ``None``: MJX 10 and 10, the C
            engine MuJoCo's (and the reference's) 100 and 50. With 3 dofs Newton converges in
            a few iterations: on the first 100 recorded steps of every golden episode 10/10
            gives bitwise the same one-step MJX results as 100/50 (measured on the model
            without the robot's ``solimp``), at about 2-3x less run time
            (MJX's loop keeps iterating once float32 stalls above the 1e-8 tolerance).
          geom_solimp: the robot geoms' ``solimp`` (:data:`GEOM_SOLIMP`, :func:`maze_xml`):
            ``"reference"`` (default) is ``point.xml``'s ``0.9 0.99 0.001``;
            ``"mujoco_default"`` leaves it out, the model of the PointUMaze runs recorded
            before it was added (``docs/recorded/``): with it they are reproduced bit for bit.
          box_box: on MJX-Warp, the collider of the arrow-block pairs (:data:`BOX_BOX`):
            ``"primitive"`` (default), the C engine's algorithm, follows the recorded episodes
            as closely as the C engine and MJX do; ``"ccd"``, MuJoCo-Warp's default, parts
            from them sooner and costs more (``docs/benchmarks.md``, "One PointUMaze arm on
            the GPU"). MJX and the C engine run their own box-box colliders and ignore it.
        """
        if not isinstance(maze, MazeSpec):
            raise ValueError(f"maze must be a MazeSpec, got {maze!r}")
        self.maze = maze
        if episode_length is None:
            episode_length = maze.episode_length
        if int(episode_length) < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        if not reset_noise >= 0.0:
            raise ValueError(f"reset_noise must be >= 0, got {reset_noise}")
        for name, value in (
            ("solver_iterations", solver_iterations),
            ("ls_iterations", ls_iterations),
        ):
            if value is not None and int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if geom_solimp not in GEOM_SOLIMP:
            raise ValueError(
                f"geom_solimp must be one of {tuple(GEOM_SOLIMP)}, got {geom_solimp!r}"
            )
        self.geom_solimp = geom_solimp
        if box_box not in BOX_BOX:
            raise ValueError(f"box_box must be one of {BOX_BOX}, got {box_box!r}")
        self.box_box = box_box
        self.mj_model = mujoco.MjModel.from_xml_string(
            maze.xml(floor_contact=floor_contact, geom_solimp=geom_solimp)
        )
        self._build_physics(solver_iterations, ls_iterations)
        self.segments = maze.segments()  # (n_seg, 2, 2) float64
        self.episode_length = int(episode_length)
        self.reset_noise = float(reset_noise)
        # static task facts (envs.base)
        self.action_low = np.array([-1.0, -0.25], dtype=np.float32)
        self.action_high = np.array([1.0, 0.25], dtype=np.float32)
        self.goal_dim = 2
        self.goal_low, self.goal_high = maze.goal_box()
        self.success_threshold = maze.threshold
        self.goal = np.array(maze.goal_xy, dtype=np.float32)
        self.eval_goals = maze.eval_goals()
        self.init_qpos = np.zeros(3, dtype=np.float32)
        self.init_qvel = np.zeros(3, dtype=np.float32)

    def _build_physics(self, solver_iterations: int | None, ls_iterations: int | None) -> None:
        """The MJX model (solver caps default 10/10) and the zero state."""
        self._set_solver_caps(solver_iterations, ls_iterations)
        self.mjx_model = mjx.put_model(self.mj_model)
        self._data0 = mjx.make_data(self.mjx_model)

    def _set_solver_caps(self, solver_iterations: int | None, ls_iterations: int | None) -> None:
        """The model's Newton caps: the given ones, MJX's :data:`SOLVER_ITERATIONS` for ``None``."""
        its = SOLVER_ITERATIONS if solver_iterations is None else solver_iterations
        ls_its = SOLVER_ITERATIONS if ls_iterations is None else ls_iterations
        self.mj_model.opt.iterations = int(its)
        self.mj_model.opt.ls_iterations = int(ls_its)

    # -- Brax Env properties ---------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        """7: ``[x, y, θ, ẋ, ẏ, θ̇, 0.001·t]``."""
        return 7

    @property
    def action_size(self) -> int:
        """2: forward displacement and turn."""
        return 2

    @property
    def backend(self) -> str:
        """The physics backend, ``"mjx"``, ``"warp"`` or ``"c"``."""
        return self.physics

    # -- task facts --------------------------------------------------------------------------
    def success(self, achieved_goal: jax.Array, goal: jax.Array) -> jax.Array:
        """``‖achieved_goal - goal‖₂ ≤ threshold`` (0.6) over the last axis (broadcasting)."""
        d = jnp.asarray(achieved_goal) - jnp.asarray(goal)
        return jnp.sqrt(jnp.sum(d * d, axis=-1)) <= self.success_threshold

    def _obs(self, data: mjx.Data, step_count: jax.Array) -> jax.Array:
        """``[qpos, qvel, 0.001·t]`` (7,)."""
        t = jnp.asarray(step_count, jnp.float32) * 0.001
        return jnp.concatenate([data.qpos, data.qvel, t[None]]).astype(jnp.float32)

    def _state(self, data: mjx.Data, step_count: jax.Array, reward: jax.Array) -> State:
        xy = data.qpos[:2]
        goal = jnp.asarray(self.goal)
        terminated = self.success(xy, goal)
        truncated = step_count >= self.episode_length
        info: dict[str, Any] = {
            "achieved_goal": xy,
            "desired_goal": goal,
            "step_count": step_count,
            "terminated": terminated,
            "truncated": truncated,
            "success": terminated,
        }
        done = jnp.logical_or(terminated, truncated).astype(jnp.float32)
        return State(
            pipeline_state=data,
            obs=self._obs(data, step_count),
            reward=jnp.asarray(reward, jnp.float32),
            done=done,
            metrics={},
            info=info,
        )

    def reset_to(self, qpos: jax.Array, qvel: jax.Array, step_count: int | jax.Array = 0) -> State:
        """Deterministic state with the given ``qpos`` (3,) and ``qvel`` (3,) (jit-able).

        Only ``qpos``/``qvel`` (and ``step_count``) are set; the derived fields of
        ``pipeline_state`` (``xpos``, contacts, ...) are those of the zero state until the next
        :meth:`step` (whose physics begins with ``forward``), which keeps reset cheap to compile.
        """
        data = self._data0.replace(
            qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32)
        )
        return self._state(data, jnp.asarray(step_count, jnp.int32), jnp.float32(0.0))

    def reset_to_host(self, qpos: Any, qvel: Any, step_count: Any = 0) -> State:
        """:meth:`reset_to` from NumPy values with leading batch axes (not traced; tests).

        ``qpos``, ``qvel`` ``(..., 3)``, ``step_count`` broadcast to ``(...)``. MJX holds
        float32; the C backend (:class:`PointMazeC`) keeps float64 values exactly.
        """
        qpos, qvel = np.asarray(qpos), np.asarray(qvel)
        lead = qpos.shape[:-1]
        fn = self.reset_to
        for _ in lead:
            fn = jax.vmap(fn)
        count = np.broadcast_to(np.asarray(step_count, np.int32), lead)
        return fn(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), count)

    def reset(self, rng: jax.Array) -> State:
        """``q = U(-0.1, 0.1)³``, ``q̇ = U[0, 0.1)³`` (around the zero start pose)."""
        k_pos, k_vel = jax.random.split(rng)
        c = self.reset_noise
        qpos = self.init_qpos + jax.random.uniform(k_pos, (3,), minval=-c, maxval=c)
        qvel = self.init_qvel + jax.random.uniform(k_vel, (3,), minval=0.0, maxval=c)
        return self.reset_to(qpos, qvel)

    def step(self, state: State, action: jax.Array) -> State:
        """Kinematic update, velocity clip, one MJX step, manual collision, reward, flags.

        ``r = 1`` if ``‖xy - goal‖ ≤ threshold`` (and ``terminated``), else the penalty
        ``-0.0001`` (U maze: goal ``(0, 8)``, threshold 0.6);
        ``truncated = t ≥ episode_length``. No auto-reset.
        """
        data = state.pipeline_state
        action = jnp.asarray(action, jnp.float32)
        old_xy = data.qpos[:2]
        qpos, qvel = kinematic_update(data.qpos, data.qvel, action)
        data = self._physics(data.replace(qpos=qpos, qvel=qvel))
        xy = resolve_collision(old_xy, data.qpos[:2], jnp.asarray(self.segments, jnp.float32))
        data = data.replace(qpos=data.qpos.at[:2].set(xy))
        step_count = state.info["step_count"] + 1
        reached = self.success(xy, jnp.asarray(self.goal))
        reward = jnp.where(reached, 1.0, self.maze.penalty)
        return self._state(data, step_count, reward)

    def _physics(self, data: mjx.Data) -> mjx.Data:
        """One MuJoCo RK4 step of ``data`` (:func:`rk4_step`)."""
        return rk4_step(self.mjx_model, data)


class PointMazeWarp(PointMaze):
    """:class:`PointMaze` with its physics step on MJX-Warp (``physics="warp"``).

    The step is :class:`PointMaze`'s (kinematic update, clip, manual collision, reward in JAX,
    float32); only the physics step differs: MuJoCo-Warp's ``step`` with the model's RK4
    integrator (its four ``forward`` passes inside the one call), run once for the whole batch
    (:func:`envs.mjx_warp.over_copies`), with the contact and constraint buffers sized by
    :func:`envs.mjx_warp.warp_buffer_sizes`. ``state.pipeline_state`` is a
    :class:`envs.mjx_warp.WarpData`. Solver caps default to MJX's (10, 10), as on
    :class:`PointMaze`; MuJoCo-Warp's notices that a cap was reached are off, its overflow
    notices on. The arrow-block pairs take the C engine's box-box collider unless
    ``box_box="ccd"`` (:data:`BOX_BOX`).

    Not the C engine's dynamics in distribution: the sphere's contact with the floor, which
    the C engine (and the recorded reference) gets constraint rows for in about a fifth of the
    states, where round-off puts the sphere a hair into the floor, gets them here in a few per
    cent (MuJoCo-Warp normalises the body's quaternion in float32 and places the sphere with the
    quaternion, not with the rotation matrix, which leaves its height at 0.5 more often), so
    the robot keeps more velocity and a whole training run reaches more goals
    (``tests/test_point_maze_floor.py``; on warp-lang's CPU build too). :mod:`envs.mjx_trig`
    does not reach MuJoCo-Warp's kernels.
    """

    physics = "warp"

    @property
    def physics_options(self) -> tuple[tuple[str, str], ...]:
        """What this physics takes beyond ``mj_model``: the arrow-block collider (``box_box``;
        the Warp model alone carries it). A results file's model fingerprint includes it
        (:func:`experiments.results.model_fingerprint`), so parts made with the two colliders
        are not merged."""
        return (("box_box", self.box_box),)

    def _build_physics(self, solver_iterations: int | None, ls_iterations: int | None) -> None:
        mujoco_c.require_warp(self.maze.task_id)
        self._set_solver_caps(solver_iterations, ls_iterations)
        self.mjx_model = put_warp_model(self.mj_model, native_ccd=self.box_box == "ccd")
        #: Contacts (of the shared buffer, per copy) and constraint rows of one copy.
        self._warp_data1, self.warp_ncon, self.warp_njmax = put_warp_data(
            self.mj_model, mujoco.MjData(self.mj_model)
        )
        self._data0 = WarpData.of(self._warp_data1)
        self._warp_step = over_copies(self._warp_step_batch)

    def _warp_step_batch(self, n: int, w: WarpData) -> WarpData:
        """MuJoCo-Warp's ``step`` of ``n`` copies (leading axis) in one call."""
        shared = batch_data(self._warp_data1, n, self.warp_ncon)
        return jax.vmap(lambda w: WarpData.of(mjx.step(self.mjx_model, w.into(shared))))(w)

    def _physics(self, data: WarpData) -> WarpData:
        """One MuJoCo-Warp step (RK4) of ``data``."""
        return self._warp_step(data)


class PointMazeC(PointMaze):
    """:class:`PointMaze` on the MuJoCo C engine (float64), inside ``jit`` (``physics="c"``).

    The whole step (kinematic update, velocity clip, ``mj_step`` with RK4, manual collision)
    runs on the host in float64 for the whole batch, through one batched
    host callback (:func:`envs.mujoco_c.batched_callback`); ``state.pipeline_state`` is a
    :class:`envs.mujoco_c.CData`. The collision is the vectorised float64 twin of
    :func:`detect_crossing` (:func:`np_resolve_collision`). Solver caps default to MuJoCo's
    own (100, 50), those of mujoco-maze.
    """

    physics = "c"

    def _build_physics(self, solver_iterations: int | None, ls_iterations: int | None) -> None:
        if solver_iterations is not None:
            self.mj_model.opt.iterations = int(solver_iterations)
        if ls_iterations is not None:
            self.mj_model.opt.ls_iterations = int(ls_iterations)
        self.engine = mujoco_c.HostEngine(self.mj_model)
        self._segments64 = self.maze.segments()
        self._boxes64 = segment_boxes(self._segments64)
        self._qpos_at, self._qvel_at = state_offsets(self.mj_model)

    def _specs(self) -> list[jax.ShapeDtypeStruct]:
        f32 = jnp.float32
        return [
            mujoco_c.state_spec(self.engine),
            jax.ShapeDtypeStruct((3,), f32),
            jax.ShapeDtypeStruct((3,), f32),
        ]

    def _host_reset_to(self, qpos: np.ndarray, qvel: np.ndarray):
        """Host: states from ``qpos``, ``qvel`` (B, 3) after ``mj_resetData``."""
        eng, m = self.engine, self.mj_model
        out = np.empty((len(qpos), eng.nstate))
        with eng.datas(len(qpos)) as datas:
            for i, d in enumerate(datas):
                mujoco.mj_resetData(m, d)
                d.qpos[:] = qpos[i]
                d.qvel[:] = qvel[i]
                eng.get_state(d, out[i])
        return mujoco_c.to_bits(out), qpos, qvel

    def _host_step(self, bits: np.ndarray, action: np.ndarray, live: np.ndarray | None = None):
        """Host: one mujoco-maze step of every copy (float64), see :class:`PointMazeC`; with
        ``live`` (B,) bool only of the live copies (the others' outputs are zeros, see
        :func:`envs.step_where`).

        The kinematic update, the velocity clip and the collision's write-back of ``xy`` work
        on the float64 state rows of the whole batch at once (NumPy, elementwise: each copy
        gets the same floats as alone, ``cos``/``sin`` included); per copy only
        ``mj_setState``, ``mj_step``, ``mj_getState`` run.
        """
        eng, m = self.engine, self.mj_model
        states = mujoco_c.from_bits(bits)
        n = len(states)
        rows = mujoco_c.live_rows(n, live)
        b = len(rows)
        p, v = self._qpos_at, self._qvel_at
        rs = states if b == n else states[rows]  # the rows to step (a copy if some are dead)
        act = np.asarray(action, np.float64)[rows]
        old = rs[:, p : p + 2].copy()
        theta = rs[:, p + 2] + act[:, 1]
        theta = np.where(
            theta < -np.pi, theta + 2 * np.pi, np.where(theta > np.pi, theta - 2 * np.pi, theta)
        )
        rs[:, p + 2] = theta
        rs[:, p] += np.cos(theta) * act[:, 0]
        rs[:, p + 1] += np.sin(theta) * act[:, 0]
        np.clip(rs[:, v : v + 3], -VELOCITY_LIMIT, VELOCITY_LIMIT, out=rs[:, v : v + 3])
        set_state, step, get_state = mujoco.mj_setState, mujoco.mj_step, mujoco.mj_getState
        spec = mujoco_c.STATE_SPEC
        with eng.datas(b) as datas:
            for r, d in zip(rs, datas):
                set_state(m, d, r, spec)
                step(m, d)
                get_state(m, d, r, spec)
        rs[:, p : p + 2] = np_resolve_collision(
            old, rs[:, p : p + 2], self._segments64, self._boxes64
        )
        if b == n:
            out = rs
        else:
            out = np.zeros_like(states)
            out[rows] = rs
        return mujoco_c.to_bits(out), out[:, p : p + 3], out[:, v : v + 3]

    def reset_to(self, qpos: jax.Array, qvel: jax.Array, step_count: int | jax.Array = 0) -> State:
        """Deterministic state with the given ``qpos`` (3,) and ``qvel`` (3,) (jit-able)."""
        f32 = jnp.float32
        bits, q, v = mujoco_c.batched_callback(
            self._host_reset_to,
            self._specs(),
            [jnp.asarray(qpos, f32), jnp.asarray(qvel, f32)],
            [1, 1],
        )
        data = mujoco_c.CData(state=bits, qpos=q, qvel=v)
        return self._state(data, jnp.asarray(step_count, jnp.int32), jnp.float32(0.0))

    def reset_to_host(self, qpos: Any, qvel: Any, step_count: Any = 0) -> State:
        """:meth:`reset_to` from NumPy values with leading batch axes, float64 kept exactly.

        Runs on the host (not traced): ``qpos``, ``qvel`` ``(..., 3)`` float64 go into the
        state vector bit for bit (through :meth:`reset_to` they pass as float32).
        """
        qpos = np.asarray(qpos, np.float64)
        qvel = np.asarray(qvel, np.float64)
        lead = qpos.shape[:-1]
        bits, q, v = self._host_reset_to(qpos.reshape(-1, 3), qvel.reshape(-1, 3))
        data = mujoco_c.CData(
            state=jnp.asarray(bits.reshape(*lead, -1)),
            qpos=jnp.asarray(q.reshape(*lead, 3), jnp.float32),
            qvel=jnp.asarray(v.reshape(*lead, 3), jnp.float32),
        )
        fn = self._state
        for _ in lead:
            fn = jax.vmap(fn)
        count = jnp.asarray(np.broadcast_to(np.asarray(step_count, np.int32), lead))
        return fn(data, count, jnp.zeros(lead, jnp.float32))

    def step(self, state: State, action: jax.Array) -> State:
        """One step on the MuJoCo C engine (the same rules as :meth:`PointMaze.step`)."""
        bits, qpos, qvel = mujoco_c.batched_callback(
            self._host_step,
            self._specs(),
            [state.pipeline_state.state, jnp.asarray(action, jnp.float32)],
            [1, 1],
        )
        return self._stepped(state, bits, qpos, qvel)

    def step_live(self, state: State, action: jax.Array, live: jax.Array) -> State:
        """:meth:`step` of the copies where ``live``; the others are not simulated and their
        outputs are unspecified (use through :func:`envs.step_where`)."""
        bits, qpos, qvel = mujoco_c.batched_callback(
            self._host_step,
            self._specs(),
            [state.pipeline_state.state, jnp.asarray(action, jnp.float32), live],
            [1, 1, 0],
        )
        return self._stepped(state, bits, qpos, qvel)

    def _stepped(self, state: State, bits, qpos, qvel) -> State:
        data = mujoco_c.CData(state=bits, qpos=qpos, qvel=qvel)
        step_count = state.info["step_count"] + 1
        reached = self.success(qpos[:2], jnp.asarray(self.goal))
        reward = jnp.where(reached, 1.0, self.maze.penalty)
        return self._state(data, step_count, reward)


class PointUMaze(PointMaze):
    """mujoco-maze ``PointUMaze-v1`` on MJX: :class:`PointMaze` of :data:`U_MAZE`."""

    def __init__(
        self,
        episode_length: int = EPISODE_LENGTH,
        reset_noise: float = RESET_NOISE,
        floor_contact: bool = True,
        solver_iterations: int | None = None,
        ls_iterations: int | None = None,
        geom_solimp: str = "reference",
        box_box: str = "primitive",
    ):
        """The U maze's task; the options are those of :class:`PointMaze`."""
        super().__init__(
            U_MAZE,
            episode_length=episode_length,
            reset_noise=reset_noise,
            floor_contact=floor_contact,
            solver_iterations=solver_iterations,
            ls_iterations=ls_iterations,
            geom_solimp=geom_solimp,
            box_box=box_box,
        )


class PointUMazeC(PointMazeC, PointUMaze):
    """``PointUMaze-v1`` on the MuJoCo C engine: :class:`PointMazeC` of :data:`U_MAZE` (and a
    :class:`PointUMaze`)."""


class PointUMazeWarp(PointMazeWarp, PointUMaze):
    """``PointUMaze-v1`` with the physics step on MJX-Warp: :class:`PointMazeWarp` of
    :data:`U_MAZE` (and a :class:`PointUMaze`)."""


def state_offsets(model: mujoco.MjModel) -> tuple[int, int]:
    """Where ``qpos`` and ``qvel`` start in ``model``'s ``mjSTATE_INTEGRATION`` vector: after
    the components of lower bits (``mj_stateSize`` of time, and of time and qpos)."""
    t = mujoco.mjtState
    qpos = int(mujoco.mj_stateSize(model, t.mjSTATE_TIME))
    qvel = int(mujoco.mj_stateSize(model, t.mjSTATE_TIME | t.mjSTATE_QPOS))
    return qpos, qvel


def np_resolve_collision(
    old: np.ndarray,
    new: np.ndarray,
    segments: np.ndarray,
    boxes: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """float64 NumPy :func:`resolve_collision` for a batch: ``old``, ``new`` (B, 2) -> (B, 2).

    Row by row (each row's floats are those of the row alone); the bounce is tested again only
    on the rows whose move crosses a wall. With axis-parallel segments (every maze's), only the
    rows whose move can meet a segment get the crossing test (:func:`segment_boxes`): for the
    others it would find no crossing, so their result is ``new`` either way. ``boxes``:
    :func:`segment_boxes` of ``segments``, computed here when not given.
    """
    boxes = segment_boxes(segments) if boxes is None else boxes
    if boxes is None:
        return np_resolve_collision_rows(old, new, segments)
    lo, hi = boxes
    mlo, mhi = np.minimum(old, new), np.maximum(old, new)  # (B, 2)
    meet = (mlo[:, 0:1] <= hi[:, 0]) & (mhi[:, 0:1] >= lo[:, 0])
    meet &= (mlo[:, 1:2] <= hi[:, 1]) & (mhi[:, 1:2] >= lo[:, 1])
    k = np.flatnonzero(meet.any(axis=1))
    if len(k) == len(new):
        return np_resolve_collision_rows(old, new, segments)
    out = np.array(new, dtype=np.float64, copy=True)
    if len(k):
        out[k] = np_resolve_collision_rows(old[k], out[k], segments)
    return out


def segment_boxes(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The bounding boxes ``(lo, hi)``, each ``(n, 2)``, of the segments ``(n, 2, 2)`` grown by
    a margin, or ``None`` when a segment is not axis-parallel.

    A move whose bounding box meets none of them has no crossing in :func:`_np_crossing`'s
    float test, bit for bit. For a segment along ``y = c`` (``v_y = 0`` exactly, so that
    ``v × w = v_x w_y`` has no rounding) the move-splits-line test is exact and needs ``c``
    inside the move's y-range; the other test's two cross products then carry the signs of the
    distances, larger than the margin, from the move's crossing of ``y = c`` to the segment's
    ends, computed with errors of a few ulps of terms no larger than the move's length plus the
    maze's size; the margin, ``1e-9 ×`` (1 + the largest coordinate), is far above those.
    Likewise along ``x = c``.
    """
    segments = np.asarray(segments, np.float64)
    lo = np.minimum(segments[:, 0], segments[:, 1])
    hi = np.maximum(segments[:, 0], segments[:, 1])
    if not np.all((lo[:, 0] == hi[:, 0]) | (lo[:, 1] == hi[:, 1])):
        return None
    pad = 1e-9 * (1.0 + float(np.max(np.abs(segments), initial=0.0)))
    return lo - pad, hi + pad


def np_resolve_collision_rows(old: np.ndarray, new: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """:func:`np_resolve_collision` with the crossing test on every row (no prefilter)."""
    hit, point, refl = _np_crossing(old, new, segments)
    out = np.array(new, dtype=np.float64, copy=True)
    k = np.flatnonzero(hit)
    if len(k):
        bounced = point[k] + RESTITUTION * (refl[k] - point[k])
        again, _, _ = _np_crossing(old[k], bounced, segments)
        out[k] = np.where(again[:, None], old[k], bounced)
    return out


def _np_crossing(old: np.ndarray, new: np.ndarray, segments: np.ndarray):
    """float64 NumPy :func:`detect_crossing` for a batch: ``(hit, point, reflection)``.

    On the x and y coordinates apart, with :func:`detect_crossing`'s float operations in its
    order (so bitwise what the same formulas give on ``(..., 2)`` arrays); the reflection only
    of the nearest crossing's segment.
    """
    p1x, p1y, p2x, p2y = segments[:, 0, 0], segments[:, 0, 1], segments[:, 1, 0], segments[:, 1, 1]
    vx, vy = p2x - p1x, p2y - p1y  # (S,)
    ox, oy, nx, ny = old[:, 0:1], old[:, 1:2], new[:, 0:1], new[:, 1:2]  # (B, 1)
    mx, my = nx - ox, ny - oy
    moved = np.hypot(mx, my) > _MIN_MOVE  # (B, 1)
    splits_move = (vx * (oy - p1y) - vy * (ox - p1x)) * (vx * (ny - p1y) - vy * (nx - p1x)) <= 0.0
    splits_line = (mx * (p1y - oy) - my * (p1x - ox)) * (mx * (p2y - oy) - my * (p2x - ox)) <= 0.0
    den = vx * my - vy * mx
    ok = den != 0.0
    hit = moved & splits_move & splits_line & ok  # (B, S)
    t = (vx * (p2y - oy) - vy * (p2x - ox)) / np.where(ok, den, 1.0)
    px, py = ox + t * mx, oy + t * my
    dist = np.where(hit, np.hypot(px - ox, py - oy), np.inf)
    k = np.argmin(dist, axis=1)
    rows = np.arange(len(old))
    ax, ay, wx, wy = p1x[k], p1y[k], vx[k], vy[k]  # the nearest crossing's segment (B,)
    n0, n1 = new[:, 0], new[:, 1]
    scale = ((n0 - ax) * wx + (n1 - ay) * wy) / (wx * wx + wy * wy)
    refl = np.stack([2.0 * (ax + wx * scale) - n0, 2.0 * (ay + wy * scale) - n1], axis=-1)
    return hit.any(axis=1), np.stack([px[rows, k], py[rows, k]], axis=-1), refl


def make_point_umaze(physics: str = "auto", **opts: Any) -> PointUMaze:
    """Factory registered as ``"PointUMaze-v1"`` (options: see :class:`PointUMaze`).

    ``physics``: ``"mjx"`` (:class:`PointUMaze`), ``"c"`` (:class:`PointUMazeC`, the MuJoCo C
    engine inside ``jit``), ``"warp"`` (:class:`PointUMazeWarp`, MJX-Warp) or ``"auto"`` (C on
    the CPU; on an accelerator MJX-Warp where it can run, else MJX).
    """
    check_options("PointUMaze-v1", PointUMaze.__init__, opts, extra=("physics",))
    kind = mujoco_c.resolve_physics("PointUMaze-v1", physics)
    return {"c": PointUMazeC, "warp": PointUMazeWarp}.get(kind, PointUMaze)(**opts)
