"""Pure-JAX MiniGrid MultiRoom: a chain of rooms joined by doors that open with ``toggle``.

Tasks: ``MiniGrid-MultiRoom-N2-S4-v0`` (2 rooms of side 4), ``MiniGrid-MultiRoom-N4-S5-v0``
(MiniGrid's legacy id: 6 rooms of side 4..5), ``MiniGrid-MultiRoom-N4-S5-v1`` (4 rooms of side
4..5) and ``MiniGrid-MultiRoom-N6-v0`` (6 rooms of side 4..10); 25×25 grid, ``max_steps =
20 · num_rooms``. The contract is :mod:`envs.gridworld`'s (:class:`MultiRoomTask` is a
:class:`~envs.gridworld.GridTask`): ``reset(key)``, ``step(state, action)``,
``step_absolute``, ``reachable``, ``cell_index`` and the static facts.

Dynamics (``minigrid.minigrid_env.MiniGridEnv.step`` on boards of walls, closed or open
unlocked doors and one goal tile), with ``f = pos + e_dir`` the cell ahead:

* ``0`` left / ``1`` right turn; ``2`` forward moves to ``f`` unless ``f`` is a wall or a
  closed door, and entering the goal sets ``terminated`` with reward
  ``1 - 0.9 · step_count / max_steps``;
* ``5`` toggle flips the door at ``f`` between closed and open (nothing elsewhere);
  ``3`` pickup, ``4`` drop and ``6`` done change nothing on these boards;
* ``step_count`` is incremented first; ``truncated = step_count >= max_steps``. Nothing
  auto-resets.

The door states are part of the episode state (:attr:`MultiRoomState.door_open`, all closed
at reset); the board (:class:`MultiRoomLayout`) holds the walls (door cells are not walls),
the door cells in chain order (door ``k`` joins room ``k`` and room ``k + 1``), the rooms and
the start and goal. Door colours play no part in the dynamics and are not kept.

Board distribution (``MultiRoomEnv._gen_grid``): a chain of rooms grown by a random walk.
Room 0 has side lengths ``U{4..S}`` and its top-left corner at ``(U{0..22}, U{0..22})``; room
``k + 1`` is attached through an exit door on a wall of room ``k`` other than its entry wall
(uniform over the three), at a uniform non-corner cell of that wall; the new room (sides
``U{4..S}``) has that door at a uniform non-corner cell of its opposite wall. A room is
rejected if it leaves the grid (``top >= 0``, ``x + w <= 25``, ``y + h < 25``) or overlaps a
room other than the one it is attached to (MiniGrid's test:
``x + w < x' or x' + w' <= x or y + h < y' or y' + h' <= y`` for no overlap). Room ``k``
gets 8 attempts at its successor; a chain that stops short of ``num_rooms`` rooms, or whose
first room does not fit, is discarded and a new chain starts. The agent is uniform over the
interior of room 0 with a uniform direction, the goal uniform over the interior of the last
room. Under ``jit`` the sampler is one bounded ``lax.while_loop`` over placement attempts
(:data:`MAX_ATTEMPTS`, far above anything needed: see :func:`draw_multiroom_with_status`).

Tabular state. The existing gridworlds' Q-table state is ``(cell, dir)`` (``cell`` alone for
absolute moves) and their goals are cells. On MultiRoom ``(cell, dir)`` is not a Markov
state: the doors change what ``forward`` does. The full state is ``(cell, dir, door bits)``,
:meth:`MultiRoomTask.tabular_index` ``= (cell · 4 + dir) · 2^D + Σ_k open_k 2^k`` with
``D = num_rooms - 1`` doors (inverse :meth:`MultiRoomTask.from_tabular_index`; the cell of
index ``s`` is ``s // states_per_cell()``), of :meth:`MultiRoomTask.n_tabular_states` values:
5,000 for N2-S4 (``D = 1``), 40,000 for N4-S5-v1 (``D = 3``) and 80,000 for N4-S5-v0 and N6
(``D = 5``). A goal-conditioned table over the 625 goal cells with the 4 actions an agent
needs (left, right, forward, toggle) then has 12.5 M entries (50 MB float32) for N2-S4,
100 M (400 MB) for N4-S5-v1 and 200 M (800 MB) for N4-S5-v0 and N6: each fits one
accelerator for a few seeds, the larger ones not a batch of seeds on a CPU. Every door
configuration is reachable (an agent can close doors behind it), so no smaller exact index
exists over these cells; the full index is the one offered. A learner that keeps the
``(cell, dir)`` index and the actions left/right/forward sees the board with every door
closed and stays in room 0.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.gridworld import (
    FORWARD,
    GridTask,
    cell_ahead,
    grid_step,
    reachable_cells,
)

__all__ = [
    "MAX_ATTEMPTS",
    "SIZE",
    "TASKS",
    "TOGGLE",
    "MultiRoomLayout",
    "MultiRoomState",
    "MultiRoomTask",
    "draw_multiroom",
    "draw_multiroom_with_status",
    "make_multiroom",
    "multiroom_step",
    "render_ascii",
]

#: MiniGrid's toggle action.
TOGGLE = 5
#: Side of MultiRoom's grid (MiniGrid's default ``width = height = 25``).
SIZE = 25
#: Room placement attempts of the bounded sampler loop (one attempt places or rejects one
#: room). MiniGrid's own sampler needs 45 attempts on average for N6 (99.9th percentile 257,
#: the tail falling tenfold every ~76 attempts), so a draw reaching the bound has
#: probability below 1e-40.
MAX_ATTEMPTS = 4096
#: Attempts room ``k`` gets at placing room ``k + 1`` (MiniGrid's ``range(0, 8)``).
TRIES_PER_ROOM = 8
MIN_ROOM = 4

#: Registered tasks: id -> (num_rooms, max_room_size), MiniGrid's registrations.
TASKS: dict[str, tuple[int, int]] = {
    "MiniGrid-MultiRoom-N2-S4-v0": (2, 4),
    "MiniGrid-MultiRoom-N4-S5-v0": (6, 5),  # MiniGrid's legacy id: six rooms
    "MiniGrid-MultiRoom-N4-S5-v1": (4, 5),
    "MiniGrid-MultiRoom-N6-v0": (6, 10),
}


# ------------------------------------------------------------------------------------------
# Layout and state
# ------------------------------------------------------------------------------------------


@struct.dataclass
class MultiRoomLayout:
    """One MultiRoom board (the fields of :class:`envs.gridworld.Layout` plus doors and rooms).

    Attributes:
      walls: ``(H, W)`` bool, ``walls[y, x]`` true where a wall stands (door cells are false).
      lava: ``(H, W)`` bool, all false (MultiRoom has no lava; kept for the shared contract).
      goal: ``(2,)`` int32, the goal tile ``(x, y)``.
      start_pos: ``(2,)`` int32, the agent's start cell ``(x, y)``.
      start_dir: ``()`` int32, the agent's start direction (0 east, 1 south, 2 west, 3 north).
      doors: ``(D, 2)`` int32, door cells ``(x, y)``; door ``k`` joins rooms ``k`` and ``k+1``.
      room_top: ``(N, 2)`` int32, top-left corner ``(x, y)`` of each room (walls included).
      room_size: ``(N, 2)`` int32, ``(width, height)`` of each room (walls included).
    """

    walls: jax.Array
    lava: jax.Array
    goal: jax.Array
    start_pos: jax.Array
    start_dir: jax.Array
    doors: jax.Array
    room_top: jax.Array
    room_size: jax.Array

    @classmethod
    def create(
        cls, walls, goal, start_pos, start_dir, doors, room_top, room_size
    ) -> MultiRoomLayout:
        """Build a layout from array-likes, casting to the canonical dtypes (no lava)."""
        walls = jnp.asarray(walls, dtype=bool)
        return cls(
            walls=walls,
            lava=jnp.zeros(walls.shape, bool),
            goal=jnp.asarray(goal, dtype=jnp.int32),
            start_pos=jnp.asarray(start_pos, dtype=jnp.int32),
            start_dir=jnp.asarray(start_dir, dtype=jnp.int32),
            doors=jnp.asarray(doors, dtype=jnp.int32).reshape(-1, 2),
            room_top=jnp.asarray(room_top, dtype=jnp.int32).reshape(-1, 2),
            room_size=jnp.asarray(room_size, dtype=jnp.int32).reshape(-1, 2),
        )

    @classmethod
    def from_minigrid(cls, env: Any) -> MultiRoomLayout:
        """Capture the current board of a MiniGrid MultiRoom env (pass ``env.unwrapped``).

        Reads ``env.rooms`` (corners, sizes, entry doors), the walls and the goal of
        ``env.grid`` and the agent's position and direction (call it right after ``reset``).
        The door states are not part of the board: a task starts with every door closed.

        Raises:
          ValueError: the board holds other objects, a room's entry is not a door, or a door
            is locked.
        """
        grid = env.grid
        w, h = grid.width, grid.height
        walls = np.zeros((h, w), dtype=bool)
        goals, door_cells = [], set()
        for y in range(h):
            for x in range(w):
                obj = grid.get(x, y)
                if obj is None:
                    continue
                if obj.type == "wall":
                    walls[y, x] = True
                elif obj.type == "goal":
                    goals.append((x, y))
                elif obj.type == "door":
                    if obj.is_locked:
                        raise ValueError(f"locked door at {(x, y)} (MultiRoom's are unlocked)")
                    door_cells.add((x, y))
                else:
                    raise ValueError(f"unsupported MiniGrid object {obj.type!r} at {(x, y)}")
        if len(goals) != 1:
            raise ValueError(f"expected one goal tile, found {goals}")
        rooms = list(env.rooms)
        doors = [tuple(int(c) for c in r.entryDoorPos) for r in rooms[1:]]
        if set(doors) != door_cells or len(doors) != len(door_cells):
            raise ValueError(f"room entries {doors} are not the board's doors {sorted(door_cells)}")
        return cls.create(
            walls,
            goals[0],
            np.asarray(env.agent_pos, dtype=np.int32),
            int(env.agent_dir),
            np.asarray(doors, np.int32).reshape(-1, 2),
            np.asarray([r.top for r in rooms], np.int32),
            np.asarray([r.size for r in rooms], np.int32),
        )


@struct.dataclass
class MultiRoomState:
    """State of one MultiRoom episode (:class:`envs.gridworld.GridState`'s fields + doors).

    Attributes:
      pos: ``(2,)`` int32, agent cell ``(x, y)``.
      dir: ``()`` int32, agent direction.
      step_count: ``()`` int32, steps taken in this episode.
      reward: ``()`` float32, reward of the latest step.
      terminated: ``()`` bool, the latest step entered the goal tile.
      truncated: ``()`` bool, ``step_count >= max_steps`` after the latest step.
      layout: the board.
      door_open: ``(D,)`` bool, door ``k`` of ``layout.doors`` is open.
    """

    pos: jax.Array
    dir: jax.Array
    step_count: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    layout: MultiRoomLayout
    door_open: jax.Array


# ------------------------------------------------------------------------------------------
# Pure functions: reset, step
# ------------------------------------------------------------------------------------------


def reset_to(layout: MultiRoomLayout) -> MultiRoomState:
    """The start state on ``layout``: agent at ``start_pos`` facing ``start_dir``, doors
    closed, step 0."""
    return MultiRoomState(
        pos=jnp.asarray(layout.start_pos, dtype=jnp.int32),
        dir=jnp.asarray(layout.start_dir, dtype=jnp.int32),
        step_count=jnp.zeros((), jnp.int32),
        reward=jnp.zeros((), jnp.float32),
        terminated=jnp.zeros((), bool),
        truncated=jnp.zeros((), bool),
        layout=layout,
        door_open=jnp.zeros(layout.doors.shape[:1], bool),
    )


def multiroom_step(state: MultiRoomState, action: jax.Array, max_steps: int) -> MultiRoomState:
    """One MiniGrid step (see the module docstring for the rules).

    With ``t = step_count + 1``, ``f = clip(pos + e_dir)`` the cell ahead and ``door[f]`` the
    door at ``f`` (if any)::

        dir'  = dir - 1 (mod 4) if action == 0, dir + 1 (mod 4) if action == 1, else dir
        pos'  = f if action == 2 and not wall[f] and not (door[f] and closed) else pos
        open' = open with door[f] flipped if action == 5
        term  = action == 2 and (f == goal or lava[f])
        r     = 1 - 0.9 t / max_steps if term at the goal else 0
        trunc = t >= max_steps

    Args:
      state: the current state (unbatched; vmap for batches).
      action: ``()`` int, MiniGrid action in ``0..6``; other values are no-ops.
      max_steps: the episode length (static).
    """
    layout = state.layout
    action = jnp.asarray(action, jnp.int32)
    door_ahead = jnp.all(layout.doors == cell_ahead(state)[None, :], axis=-1)  # (D,)
    closed_ahead = jnp.any(door_ahead & ~state.door_open)
    stepped = grid_step(state, action, max_steps, blocked=closed_ahead)
    return stepped.replace(door_open=state.door_open ^ ((action == TOGGLE) & door_ahead))


def render_ascii(layout: MultiRoomLayout, pos=None, direction=None, door_open=None) -> str:
    """The board as text, one line per row ``y``: ``#`` wall, ``D`` closed door, ``/`` open
    door, ``G`` goal, ``.`` floor (inside or outside the rooms), and the agent (at ``pos``,
    default the start) as ``> v < ^``; ``door_open`` defaults to every door closed."""
    rows = np.where(np.asarray(layout.walls), "#", ".").astype(object)
    doors = np.asarray(layout.doors).reshape(-1, 2)
    is_open = np.zeros(len(doors), bool) if door_open is None else np.asarray(door_open)
    for (x, y), o in zip(doors, is_open):
        rows[y, x] = "/" if o else "D"
    gx, gy = (int(v) for v in np.asarray(layout.goal))
    rows[gy, gx] = "G"
    x, y = (int(v) for v in np.asarray(layout.start_pos if pos is None else pos))
    d = int(np.asarray(layout.start_dir if direction is None else direction))
    rows[y, x] = ">v<^"[d]
    return "\n".join("".join(r) for r in rows)


# ------------------------------------------------------------------------------------------
# Generator
# ------------------------------------------------------------------------------------------


class _Chain(struct.PyTreeNode):
    """Carry of the sampler loop: the chain of rooms being grown."""

    top: jax.Array  # (N, 2) int32
    size: jax.Array  # (N, 2) int32
    entry_wall: jax.Array  # (N,) int32, the wall of each room holding its entry door
    doors: jax.Array  # (max(N - 1, 1), 2) int32, entry door of room k + 1
    k: jax.Array  # () int32, rooms placed in the current chain
    tries: jax.Array  # () int32, failed attempts of room k - 1 at placing room k
    i: jax.Array  # () int32, attempts so far


def _uniform(bits: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Integers on ``[lo, hi)`` from random words ``bits`` (uint32): ``lo + bits mod (hi - lo)``.

    The spans here are at most 25, so the modulo bias is below ``25 / 2^32``, far under
    anything measurable.
    """
    lo = jnp.asarray(lo, jnp.int32)
    span = jnp.maximum(jnp.asarray(hi, jnp.int32) - lo, 1).astype(jnp.uint32)
    return lo + (bits % span).astype(jnp.int32)


def _attempt(key: jax.Array, c: _Chain, num_rooms: int, max_room: int) -> _Chain:
    """One placement attempt: draw room ``k`` (from scratch or through a new exit door of
    room ``k - 1``), keep it if it fits, else count the failure (restart after 8)."""
    # one hash per attempt: words 0-1 sizes, 2-3 first corner, 4 exit wall, 5 door offset
    # along the exit wall, 6 the new room's offset along its entry wall
    bits = jax.random.bits(jax.random.fold_in(key, c.i), (7,), jnp.uint32)
    sx = _uniform(bits[0], MIN_ROOM, max_room + 1)
    sy = _uniform(bits[1], MIN_ROOM, max_room + 1)
    first = _uniform(bits[2:4], 0, SIZE - 2)  # MiniGrid draws both from the width
    prev = jnp.maximum(c.k - 1, 0)
    px, py = c.top[prev, 0], c.top[prev, 1]
    psx, psy = c.size[prev, 0], c.size[prev, 1]
    # exit wall uniform over the three walls other than the entry wall of room k - 1
    j = _uniform(bits[4], 0, 3)
    exit_wall = j + (j >= c.entry_wall[prev]).astype(jnp.int32)
    horizontal = (exit_wall == 1) | (exit_wall == 3)  # south / north wall: door varies in x
    along = _uniform(bits[5], 1, jnp.where(horizontal, psx, psy) - 1)
    dx = jnp.select(
        [exit_wall == 0, exit_wall == 2], [px + psx - 1, px], default=px + along
    ).astype(jnp.int32)
    dy = jnp.select(
        [exit_wall == 1, exit_wall == 3], [py + psy - 1, py], default=py + along
    ).astype(jnp.int32)
    entry = (exit_wall + 2) % 4
    # the door sits at a uniform non-corner cell of the new room's entry wall
    lat = _uniform(bits[6], 0, jnp.where(horizontal, sx, sy) - 2)
    tx = jnp.select([entry == 0, entry == 2], [dx - sx + 1, dx], default=dx - sx + 2 + lat)
    ty = jnp.select([entry == 1, entry == 3], [dy - sy + 1, dy], default=dy - sy + 2 + lat)
    is_first = c.k == 0
    tx = jnp.where(is_first, first[0], tx).astype(jnp.int32)
    ty = jnp.where(is_first, first[1], ty).astype(jnp.int32)
    entry = jnp.where(is_first, 2, entry).astype(jnp.int32)
    inside = (tx >= 0) & (ty >= 0) & (tx + sx <= SIZE) & (ty + sy < SIZE)
    rx, ry = c.top[:, 0], c.top[:, 1]
    rw, rh = c.size[:, 0], c.size[:, 1]
    apart = (tx + sx < rx) | (rx + rw <= tx) | (ty + sy < ry) | (ry + rh <= ty)
    checked = jnp.arange(num_rooms) < c.k - 1  # every placed room but the one attached to
    ok = inside & ~jnp.any(checked & ~apart)
    kk = jnp.minimum(c.k, num_rooms - 1)
    d_idx = jnp.clip(c.k - 1, 0, c.doors.shape[0] - 1)
    placed = _Chain(
        top=c.top.at[kk].set(jnp.stack([tx, ty])),
        size=c.size.at[kk].set(jnp.stack([sx, sy]).astype(jnp.int32)),
        entry_wall=c.entry_wall.at[kk].set(entry),
        doors=jnp.where(is_first, c.doors, c.doors.at[d_idx].set(jnp.stack([dx, dy]))),
        k=c.k + 1,
        tries=jnp.int32(0),
        i=c.i + 1,
    )
    tries = c.tries + 1
    restart = is_first | (tries >= TRIES_PER_ROOM)
    failed = c.replace(
        k=jnp.where(restart, 0, c.k),
        tries=jnp.where(restart, 0, tries).astype(jnp.int32),
        i=c.i + 1,
    )
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), placed, failed)


def _interior_cell(bits: jax.Array, top: jax.Array, size: jax.Array) -> jax.Array:
    """A cell ``(x, y)`` uniform over the interior of the room at ``top`` of ``size``."""
    return (top + 1 + _uniform(bits, 0, size - 2)).astype(jnp.int32)


def draw_multiroom_with_status(
    key: jax.Array, num_rooms: int, max_room_size: int
) -> tuple[MultiRoomLayout, jax.Array, jax.Array]:
    """A MultiRoom board with MiniGrid's distribution, the attempts used and a success flag.

    Returns:
      ``(layout, attempts, ok)``: ``ok`` is false only if :data:`MAX_ATTEMPTS` placement
      attempts did not complete a chain of ``num_rooms`` rooms (then the layout is not a
      valid board); the tests check that this never happens over many keys.
    """
    n = num_rooms
    k_rooms, k_place = jax.random.split(key)
    bits = jax.random.bits(k_place, (5,), jnp.uint32)  # agent (x, y), direction, goal (x, y)
    c0 = _Chain(
        top=jnp.zeros((n, 2), jnp.int32),
        size=jnp.full((n, 2), MIN_ROOM, jnp.int32),
        entry_wall=jnp.full((n,), 2, jnp.int32),
        doors=jnp.zeros((max(n - 1, 1), 2), jnp.int32),
        k=jnp.int32(0),
        tries=jnp.int32(0),
        i=jnp.int32(0),
    )
    c = jax.lax.while_loop(
        lambda c: (c.k < n) & (c.i < MAX_ATTEMPTS),
        lambda c: _attempt(k_rooms, c, n, max_room_size),
        c0,
    )
    ys = jnp.arange(SIZE)[None, :, None]
    xs = jnp.arange(SIZE)[None, None, :]
    x0, y0 = c.top[:, 0, None, None], c.top[:, 1, None, None]
    x1 = x0 + c.size[:, 0, None, None] - 1
    y1 = y0 + c.size[:, 1, None, None] - 1
    in_rect = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
    border = in_rect & ((xs == x0) | (xs == x1) | (ys == y0) | (ys == y1))
    walls = jnp.any(border, axis=0)
    doors = c.doors[: n - 1]
    walls = walls.at[doors[:, 1], doors[:, 0]].set(False)
    start = _interior_cell(bits[0:2], c.top[0], c.size[0])
    goal = _interior_cell(bits[3:5], c.top[n - 1], c.size[n - 1])
    layout = MultiRoomLayout(
        walls=walls,
        lava=jnp.zeros((SIZE, SIZE), bool),
        goal=goal,
        start_pos=start,
        start_dir=_uniform(bits[2], 0, 4),
        doors=doors,
        room_top=c.top,
        room_size=c.size,
    )
    return layout, c.i, c.k == n


def draw_multiroom(key: jax.Array, num_rooms: int, max_room_size: int) -> MultiRoomLayout:
    """A MultiRoom board with MiniGrid's distribution (see the module docstring)."""
    return draw_multiroom_with_status(key, num_rooms, max_room_size)[0]


# ------------------------------------------------------------------------------------------
# The task object
# ------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class MultiRoomTask(GridTask):
    """A MultiRoom task: :class:`~envs.gridworld.GridTask`'s contract with doors.

    Attributes (besides :class:`~envs.gridworld.GridTask`'s):
      num_rooms: rooms of every board; ``n_doors = num_rooms - 1``.
      max_room_size: largest room side (walls included).
      extra_actions: ``(TOGGLE,)``, the MiniGrid actions a learner needs besides
        left/right/forward or the absolute moves.
    """

    num_rooms: int = 2
    max_room_size: int = 4
    #: MiniGrid actions a learner needs besides left/right/forward (or the absolute moves):
    #: toggle, without which no door opens.
    extra_actions: tuple[int, ...] = (TOGGLE,)

    @property
    def n_doors(self) -> int:
        """Doors of every board, ``num_rooms - 1``."""
        return self.num_rooms - 1

    def reset_to(self, layout: MultiRoomLayout) -> MultiRoomState:
        """Deterministic start state on ``layout`` (every door closed)."""
        return reset_to(layout)

    def reset(self, key: jax.Array) -> MultiRoomState:
        """Start an episode: on the fixed layout, else on a board drawn with ``key``."""
        if self.layout is not None:
            return reset_to(self.layout)
        return reset_to(self.generator(key))

    def step(self, state: MultiRoomState, action: jax.Array) -> MultiRoomState:
        """One MiniGrid step with action ``0..6`` (see :func:`multiroom_step`)."""
        return multiroom_step(state, action, self.max_steps)

    def step_absolute(self, state: MultiRoomState, move: jax.Array) -> MultiRoomState:
        """One env step towards absolute direction ``move`` (0 E, 1 S, 2 W, 3 N).

        ``dir <- move``, then MiniGrid's forward action (one ``step_count`` increment); a
        closed door blocks the move like a wall (opening it takes :data:`TOGGLE`).
        """
        turned = state.replace(dir=jnp.asarray(move, jnp.int32))
        return multiroom_step(turned, FORWARD, self.max_steps)

    def reachable(self, layout: MultiRoomLayout) -> jax.Array:
        """``(H, W)`` bool, cells reachable from the start with every action (doors can be
        opened, so door cells are passable; the goal tile is reachable, not passed)."""
        return _reachable_jit(layout)

    def n_tabular_states(self, n_dirs: int = 4) -> int:
        """Size of :meth:`tabular_index`'s range, ``n_cells · n_dirs · 2^n_doors``."""
        return self.n_cells * n_dirs * 2**self.n_doors

    def tabular_index(self, state: MultiRoomState, n_dirs: int = 4) -> jax.Array:
        """The exact finite state ``(cell · n_dirs + dir) · 2^D + Σ_k open_k 2^k`` (int32).

        ``n_dirs=1`` drops the direction (absolute moves, where it affects no outcome).
        Works on batches (leading axes of ``state``).
        """
        cell = self.cell_index(state.pos)
        d = state.dir if n_dirs == 4 else jnp.zeros_like(state.dir)
        bits = jnp.sum(
            state.door_open.astype(jnp.int32) << jnp.arange(self.n_doors, dtype=jnp.int32),
            axis=-1,
        )
        return ((cell * n_dirs + d) << self.n_doors) + bits

    def states_per_cell(self, n_dirs: int = 4) -> int:
        """Tabular states of one cell, ``n_dirs · 2^n_doors``: the cell of index ``s`` is
        ``s // states_per_cell``."""
        return n_dirs * 2**self.n_doors

    def from_tabular_index(
        self, state: MultiRoomState, index: jax.Array, n_dirs: int = 4
    ) -> MultiRoomState:
        """``state`` moved to the tabular state ``index`` (position, direction and doors set;
        the board, step count and outputs kept): the inverse of :meth:`tabular_index`.

        With ``n_dirs=1`` the direction is kept.
        """
        index = jnp.asarray(index, jnp.int32)
        bits = index & (2**self.n_doors - 1)
        rest = index >> self.n_doors
        cell = rest // n_dirs
        pos = jnp.stack([cell % self.width, cell // self.width], axis=-1).astype(jnp.int32)
        d = (rest % n_dirs).astype(jnp.int32) if n_dirs == 4 else state.dir
        door_open = ((bits[..., None] >> jnp.arange(self.n_doors, dtype=jnp.int32)) & 1) > 0
        return state.replace(pos=pos, dir=d, door_open=door_open)


_reachable_jit = jax.jit(reachable_cells)


def _check_layout(layout: Any, n: int, name: str) -> None:
    if not isinstance(layout, MultiRoomLayout):
        raise ValueError(
            f"{name}: layout must be an envs.multiroom.MultiRoomLayout, got {type(layout).__name__}"
        )
    if tuple(layout.walls.shape) != (SIZE, SIZE):
        raise ValueError(
            f"{name}: layout walls must have shape {(SIZE, SIZE)}, got {tuple(layout.walls.shape)}"
        )
    if tuple(layout.doors.shape) != (n - 1, 2) or tuple(layout.room_top.shape) != (n, 2):
        raise ValueError(
            f"{name}: layout must have {n} rooms and {n - 1} doors, got "
            f"{layout.room_top.shape[0]} rooms and {layout.doors.shape[0]} doors"
        )


def make_multiroom(
    num_rooms: int,
    max_room_size: int = 10,
    layout: MultiRoomLayout | None = None,
    max_steps: int | None = None,
    **opts,
) -> MultiRoomTask:
    """A MultiRoom task (``MiniGrid-MultiRoom-*``, 25×25, ``20 · num_rooms`` steps).

    Args:
      num_rooms: rooms of every board (MiniGrid's ``minNumRooms = maxNumRooms``), 2..25.
      max_room_size: largest room side, ≥ 4 (MiniGrid's ``maxRoomSize``).
      layout: a fixed :class:`MultiRoomLayout` used by every reset, or ``None`` to draw one
        per reset.
      max_steps: episode length (default ``20 · num_rooms``, MiniGrid's).

    Raises:
      ValueError: an unknown option or a bad value (the message names it).
    """
    name = next(
        (k for k, v in TASKS.items() if v == (num_rooms, max_room_size)),
        f"MiniGrid-MultiRoom-N{num_rooms}-S{max_room_size}",
    )
    if opts:
        raise ValueError(f"{name}: unknown options {sorted(opts)}")
    for field, value, lo in (("num_rooms", num_rooms, 2), ("max_room_size", max_room_size, 4)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
            raise ValueError(f"{name}: {field} must be an int >= {lo}, got {value!r}")
    if num_rooms > 25:
        raise ValueError(f"{name}: num_rooms must be <= 25 on a 25×25 grid, got {num_rooms}")
    if max_room_size > SIZE - 2:
        raise ValueError(f"{name}: max_room_size must be <= {SIZE - 2}, got {max_room_size}")
    ms = 20 * num_rooms if max_steps is None else max_steps
    if isinstance(ms, bool) or not isinstance(ms, int | np.integer) or ms < 1:
        raise ValueError(f"{name}: max_steps must be a positive int, got {ms!r}")
    mask = None
    if layout is not None:
        _check_layout(layout, num_rooms, name)
        mask = np.asarray(_reachable_jit(layout))
    generator: Callable[[jax.Array], MultiRoomLayout] = jax.jit(
        lambda k: draw_multiroom(k, num_rooms, max_room_size)
    )
    return MultiRoomTask(
        name=name,
        width=SIZE,
        height=SIZE,
        max_steps=int(ms),
        generator=generator,
        layout=layout,
        reachable_mask=mask,
        num_rooms=int(num_rooms),
        max_room_size=int(max_room_size),
    )
