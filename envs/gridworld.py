"""Pure-JAX MiniGrid gridworlds: FourRooms, LavaGap and (Lava/Simple)Crossing.

The dynamics are MiniGrid's (``minigrid.minigrid_env.MiniGridEnv.step``) to the letter, for
boards made of empty floor, walls, lava and one goal tile:

* directions ``0`` east (+x), ``1`` south (+y), ``2`` west, ``3`` north;
* actions ``0`` left (``dir <- (dir - 1) mod 4``), ``1`` right (``dir <- (dir + 1) mod 4``),
  ``2`` forward; ``3..6`` (pickup, drop, toggle, done) change nothing on these boards;
* ``step_count`` is incremented first; forward moves to ``f = pos + e_dir`` unless ``f`` is a
  wall; stepping (forward) onto lava or the goal tile sets ``terminated``; the reward is
  ``r = 1 - 0.9 * step_count / max_steps`` on the goal tile and ``0`` otherwise;
  ``truncated = step_count >= max_steps`` (both flags may be true at once).

Action contract: an integer scalar in ``[0, 7)``. A jitted step cannot raise, so values are
not checked: out-of-range integers (``7``, ``-1``) change nothing but ``step_count``, and a
float is truncated to an integer (``2.5`` acts as ``2``). ``envs.make(..., checked=True)``
(:mod:`envs.checked`) checks dtype and range; :class:`envs.gym_adapter.GymAdapter` refuses
invalid actions with a ``ValueError``.

``terminated``, ``truncated`` and ``reward`` describe the latest transition only, exactly as
MiniGrid's ``step`` return values do. Nothing auto-resets: stepping a finished episode goes
on with MiniGrid's dynamics (the agent may walk off the goal or lava tile), so callers mask.

The board (:class:`Layout`) travels inside :class:`GridState`, so a vmapped batch of states
can hold different boards. Layouts are drawn by JAX generators with MiniGrid's distribution
(one key per draw), or fixed (``layout=``), e.g. a board captured from MiniGrid with
:meth:`Layout.from_minigrid`.

Arrays over the board are indexed ``[y, x]``; positions are MiniGrid's ``(x, y)``; the cell
index of ``(x, y)`` is ``y * width + x``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = [
    "DIR_VEC",
    "FOUR_ROOMS_PAPER",
    "N_ACTIONS",
    "GridState",
    "GridTask",
    "Layout",
    "make_crossing",
    "make_four_rooms",
    "make_lava_gap",
    "reachable_cells",
    "render_ascii",
]

#: Number of MiniGrid actions (left, right, forward, pickup, drop, toggle, done).
N_ACTIONS = 7
LEFT, RIGHT, FORWARD = 0, 1, 2

#: Unit vectors ``(dx, dy)`` of the four directions: east, south, west, north.
DIR_VEC = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int32)


# ------------------------------------------------------------------------------------------
# Layout and state
# ------------------------------------------------------------------------------------------


@struct.dataclass
class Layout:
    """One board.

    Attributes:
      walls: ``(H, W)`` bool, ``walls[y, x]`` true where a wall stands.
      lava: ``(H, W)`` bool, ``lava[y, x]`` true on lava tiles.
      goal: ``(2,)`` int32, the goal tile ``(x, y)`` (``(-1, -1)`` if the board has none).
      start_pos: ``(2,)`` int32, the agent's start cell ``(x, y)``.
      start_dir: ``()`` int32, the agent's start direction (0 east, 1 south, 2 west, 3 north).
    """

    walls: jax.Array  # (H, W) bool
    lava: jax.Array  # (H, W) bool
    goal: jax.Array  # (2,) int32 (x, y)
    start_pos: jax.Array  # (2,) int32 (x, y)
    start_dir: jax.Array  # () int32

    @classmethod
    def create(cls, walls, lava, goal, start_pos, start_dir) -> Layout:
        """Build a layout from array-likes, casting to the canonical dtypes."""
        return cls(
            walls=jnp.asarray(walls, dtype=bool),
            lava=jnp.asarray(lava, dtype=bool),
            goal=jnp.asarray(goal, dtype=jnp.int32),
            start_pos=jnp.asarray(start_pos, dtype=jnp.int32),
            start_dir=jnp.asarray(start_dir, dtype=jnp.int32),
        )

    @classmethod
    def from_minigrid(cls, env: Any) -> Layout:
        """Capture the current board of a MiniGrid env (pass ``env.unwrapped``).

        Reads the wall, lava and goal cells of ``env.grid`` and the agent's current position
        and direction (call it right after ``env.reset``). The episode length is a task fact,
        ``env.max_steps``, not part of the layout: pass ``max_steps=env.max_steps`` to the
        task factory if it differs from the task's default.

        Raises:
          ValueError: the board holds objects other than walls, lava and one goal.
        """
        grid = env.grid
        w, h = grid.width, grid.height
        walls = np.zeros((h, w), dtype=bool)
        lava = np.zeros((h, w), dtype=bool)
        goals = []
        for y in range(h):
            for x in range(w):
                obj = grid.get(x, y)
                if obj is None:
                    continue
                if obj.type == "wall":
                    walls[y, x] = True
                elif obj.type == "lava":
                    lava[y, x] = True
                elif obj.type == "goal":
                    goals.append((x, y))
                else:
                    raise ValueError(f"unsupported MiniGrid object {obj.type!r} at {(x, y)}")
        if len(goals) > 1:
            raise ValueError(f"more than one goal tile: {goals}")
        goal = goals[0] if goals else (-1, -1)
        return cls.create(
            walls, lava, goal, np.asarray(env.agent_pos, dtype=np.int32), int(env.agent_dir)
        )


@struct.dataclass
class GridState:
    """State of one gridworld episode (MiniGrid's agent state plus the step's outputs).

    Attributes:
      pos: ``(2,)`` int32, agent cell ``(x, y)``.
      dir: ``()`` int32, agent direction.
      step_count: ``()`` int32, steps taken in this episode.
      reward: ``()`` float32, reward of the latest step.
      terminated: ``()`` bool, the latest step entered the goal or lava tile.
      truncated: ``()`` bool, ``step_count >= max_steps`` after the latest step.
      layout: the board.
    """

    pos: jax.Array  # (2,) int32
    dir: jax.Array  # () int32
    step_count: jax.Array  # () int32
    reward: jax.Array  # () float32
    terminated: jax.Array  # () bool
    truncated: jax.Array  # () bool
    layout: Layout


# ------------------------------------------------------------------------------------------
# Pure functions: reset, step, reachability
# ------------------------------------------------------------------------------------------


def reset_to(layout: Layout) -> GridState:
    """The start state on ``layout``: agent at ``start_pos`` facing ``start_dir``, step 0."""
    return GridState(
        pos=jnp.asarray(layout.start_pos, dtype=jnp.int32),
        dir=jnp.asarray(layout.start_dir, dtype=jnp.int32),
        step_count=jnp.zeros((), jnp.int32),
        reward=jnp.zeros((), jnp.float32),
        terminated=jnp.zeros((), bool),
        truncated=jnp.zeros((), bool),
        layout=layout,
    )


def cell_ahead(state: GridState) -> jax.Array:
    """``(2,)`` int32, the cell ``clip(pos + e_dir)`` the agent faces."""
    h, w = state.layout.walls.shape
    dvec = jnp.asarray(DIR_VEC)[state.dir]
    return jnp.clip(state.pos + dvec, 0, jnp.array([w - 1, h - 1], jnp.int32))


def grid_step(state: GridState, action: jax.Array, max_steps: int, blocked=False) -> GridState:
    """One MiniGrid step (see the module docstring for the rules).

    With ``t = step_count + 1`` and ``f = clip(pos + e_dir)`` the cell ahead::

        dir'  = dir - 1 (mod 4) if action == 0, dir + 1 (mod 4) if action == 1, else dir
        pos'  = f if action == 2 and not wall[f] else pos
        term  = action == 2 and (f == goal or lava[f])
        r     = 1 - 0.9 t / max_steps if action == 2 and f == goal else 0
        trunc = t >= max_steps

    Args:
      state: the current state (unbatched; vmap for batches).
      action: ``()`` int, MiniGrid action in ``0..6``; other values are no-ops.
      max_steps: the episode length (static).
      blocked: ``()`` bool, the cell ahead is closed for another cause than a wall (a closed
        door of :mod:`envs.multiroom`).

    Returns the state with the step's fields replaced (its other fields, e.g. a task's door
    states, are carried).
    """
    layout = state.layout
    action = jnp.asarray(action, jnp.int32)
    t = state.step_count + 1
    fwd = cell_ahead(state)
    fx, fy = fwd[0], fwd[1]
    wall_ahead = layout.walls[fy, fx]
    lava_ahead = layout.lava[fy, fx]
    goal_ahead = (fx == layout.goal[0]) & (fy == layout.goal[1])
    forward = action == FORWARD
    moved = forward & ~wall_ahead & ~blocked
    pos = jnp.where(moved, fwd, state.pos)
    turn = jnp.where(action == LEFT, 3, jnp.where(action == RIGHT, 1, 0))
    new_dir = (state.dir + turn) % 4
    reached = forward & goal_ahead
    reward = jnp.where(
        reached, 1.0 - 0.9 * (t.astype(jnp.float32) / jnp.float32(max_steps)), 0.0
    ).astype(jnp.float32)
    return state.replace(
        pos=pos,
        dir=new_dir.astype(jnp.int32),
        step_count=t,
        reward=reward,
        terminated=reached | (forward & lava_ahead),
        truncated=t >= max_steps,
    )


def _goal_mask(layout: Layout) -> jax.Array:
    """``(H, W)`` bool, true on the goal tile (all false for the ``(-1, -1)`` sentinel)."""
    h, w = layout.walls.shape
    ys = jnp.arange(h)[:, None]
    xs = jnp.arange(w)[None, :]
    return (xs == layout.goal[0]) & (ys == layout.goal[1])


def _dilate(mask: jax.Array) -> jax.Array:
    """4-neighbourhood dilation of an ``(H, W)`` bool mask (no wrap-around)."""
    p = jnp.pad(mask, 1)
    return mask | p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:]


def reachable_cells(layout: Layout) -> jax.Array:
    """Cells reachable from the start: ``(H, W)`` bool, jit-able (breadth-first fixpoint).

    ``R_0 = {start}``, ``R_{k+1} = R_k ∪ (dilate(R_k ∩ P) \\ walls)`` with ``P`` the passable
    cells (not wall, lava or goal): terminal tiles are reachable but not passed through.
    Iterates until ``R`` stops changing.
    """
    h, w = layout.walls.shape
    passable = ~layout.walls & ~layout.lava & ~_goal_mask(layout)
    ys = jnp.arange(h)[:, None]
    xs = jnp.arange(w)[None, :]
    start = (xs == layout.start_pos[0]) & (ys == layout.start_pos[1])

    def cond(carry):
        return carry[1]

    def body(carry):
        reach, _ = carry
        new = reach | (_dilate(reach & passable) & ~layout.walls)
        return new, jnp.any(new != reach)

    reach, _ = jax.lax.while_loop(cond, body, (start, jnp.array(True)))
    return reach


_reachable_jit = jax.jit(reachable_cells)


def render_ascii(layout: Layout, pos=None, direction=None) -> str:
    """The board as text, one line per row ``y``: ``#`` wall, ``~`` lava, ``G`` goal,
    ``.`` floor, and the agent (at ``pos``, default the start) as ``> v < ^``."""
    walls, lava = np.asarray(layout.walls), np.asarray(layout.lava)
    rows = np.where(walls, "#", np.where(lava, "~", ".")).astype(object)
    gx, gy = (int(v) for v in np.asarray(layout.goal))
    if gx >= 0:
        rows[gy, gx] = "G"
    x, y = (int(v) for v in np.asarray(layout.start_pos if pos is None else pos))
    d = int(np.asarray(layout.start_dir if direction is None else direction))
    rows[y, x] = ">v<^"[d]
    return "\n".join("".join(r) for r in rows)


# ------------------------------------------------------------------------------------------
# Generators (MiniGrid's distributions)
# ------------------------------------------------------------------------------------------


def _border_walls(h: int, w: int) -> np.ndarray:
    walls = np.zeros((h, w), dtype=bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    return walls


def _four_rooms_walls(size: int = 19) -> np.ndarray:
    """FourRooms walls with all four doors closed (MiniGrid ``FourRoomsEnv._gen_grid``)."""
    walls = _border_walls(size, size)
    mid = size // 2
    walls[:, mid] = True
    walls[mid, :] = True
    return walls


def _uniform_ints(bits: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Integers uniform on ``[lo, hi)`` from random words ``bits`` ``(2, ...)`` uint32.

    ``lo + (b_1 · 2^32 + b_0) mod (hi - lo)`` computed in uint32 arithmetic (spans below
    2^16): the modulo bias is below ``span / 2^64``, far under anything measurable.
    """
    lo = jnp.asarray(lo, jnp.int32)
    span = (jnp.asarray(hi, jnp.int32) - lo).astype(jnp.uint32)
    two32 = (jnp.uint32(2**31) % span) * jnp.uint32(2) % span  # 2^32 mod span
    r = ((bits[1] % span) * two32 + bits[0] % span) % span
    return lo + r.astype(jnp.int32)


def _kth_cell(mask: jax.Array, k: jax.Array) -> jax.Array:
    """The ``k``-th true cell of ``mask`` ``(H, W)`` in cell-index order, as ``(x, y)``."""
    w = mask.shape[1]
    idx = jnp.argmax(jnp.cumsum(mask.reshape(-1).astype(jnp.int32)) > k)
    return jnp.stack([idx % w, idx // w]).astype(jnp.int32)


def _uniform_cell(bits: jax.Array, mask: jax.Array) -> jax.Array:
    """A cell ``(x, y)`` uniform over the true cells of ``mask``; ``bits`` ``(2,)`` uint32."""
    return _kth_cell(mask, _uniform_ints(bits, 0, jnp.sum(mask)))


def _permutation(bits: jax.Array, n: int) -> jax.Array:
    """A uniform random permutation of ``0..n-1`` (Fisher-Yates); ``bits`` ``(2, n)``."""
    perm = jnp.arange(n, dtype=jnp.int32)
    if n < 2:
        return perm
    i = np.arange(n - 1)
    js = _uniform_ints(bits[:, : n - 1], i, n)  # j_i ~ U{i..n-1}
    for k in range(n - 1):
        a, b = perm[k], perm[js[k]]
        perm = perm.at[js[k]].set(a).at[k].set(b)
    return perm


def draw_four_rooms(key: jax.Array) -> Layout:
    """A FourRooms board with MiniGrid's distribution (19×19, ``FourRoomsEnv._gen_grid``).

    Doors, in MiniGrid's order: ``(9, U{1..8})``, ``(U{1..8}, 9)``, ``(U{10..17}, 9)``,
    ``(9, U{10..17})``; then the agent uniform over the 260 open cells, its direction
    ``U{0..3}``, and the goal uniform over the open cells other than the agent's.
    """
    size = 19
    mid = size // 2
    bits = jax.random.bits(key, (2, 7), jnp.uint32)
    lo = jnp.array([1, 1, mid + 1, mid + 1], jnp.int32)
    along = _uniform_ints(bits[:, :4], lo, lo + mid - 1)
    # doors 0 and 3 sit in the vertical wall x = mid, doors 1 and 2 in the horizontal y = mid
    vertical = jnp.array([True, False, False, True])
    dx = jnp.where(vertical, mid, along)
    dy = jnp.where(vertical, along, mid)
    walls = jnp.asarray(_four_rooms_walls(size)).at[dy, dx].set(False)
    agent = _uniform_cell(bits[:, 4], ~walls)
    start_dir = _uniform_ints(bits[:, 5], 0, 4)
    ys = jnp.arange(size)[:, None]
    xs = jnp.arange(size)[None, :]
    not_agent = ~((xs == agent[0]) & (ys == agent[1]))
    goal = _uniform_cell(bits[:, 6], ~walls & not_agent)
    return Layout(
        walls=walls,
        lava=jnp.zeros((size, size), bool),
        goal=goal,
        start_pos=agent,
        start_dir=start_dir,
    )


def draw_lava_gap(key: jax.Array, size: int) -> Layout:
    """A LavaGap board with MiniGrid's distribution (``LavaGapEnv._gen_grid``).

    Agent ``(1, 1)`` facing east, goal ``(W-2, H-2)``, a lava column at ``x = U{2..W-3}``
    over rows ``1..H-2`` with one gap at ``y = U{1..H-2}``.
    """
    h = w = size
    bits = jax.random.bits(key, (2, 2), jnp.uint32)
    gap = _uniform_ints(bits, jnp.array([2, 1]), jnp.array([w - 2, h - 1]))
    ys = jnp.arange(h)[:, None]
    xs = jnp.arange(w)[None, :]
    lava = (xs == gap[0]) & (ys >= 1) & (ys <= h - 2) & (ys != gap[1])
    return Layout(
        walls=jnp.asarray(_border_walls(h, w)),
        lava=lava,
        goal=jnp.array([w - 2, h - 2], jnp.int32),
        start_pos=jnp.array([1, 1], jnp.int32),
        start_dir=jnp.zeros((), jnp.int32),
    )


def draw_crossing(key: jax.Array, size: int, num_crossings: int, lava: bool) -> Layout:
    """A Crossing board with MiniGrid's distribution (``CrossingEnv._gen_grid``).

    Candidate rivers: vertical at ``x ∈ {2, 4, .., size-3}`` and horizontal at
    ``y ∈ {2, 4, .., size-3}``; a uniformly random set of ``num_crossings`` of them (the first
    ones of a uniform shuffle) becomes lava (or wall) columns/rows over the interior. A path
    from the top-left room crosses every river once: its sequence of moves (``h`` across a
    vertical river, ``v`` across a horizontal one) is a uniform shuffle of ``n_v`` h's and
    ``n_h`` v's, and move ``k``, made from room ``(i_k, j_k)`` (``i_k`` = h's before it,
    ``j_k`` = v's before it), opens one cell uniformly along its river within that room:
    ``h``: ``(X_{i_k+1}, U{Y_{j_k}+1 .. Y_{j_k+1}-1})``, ``v``:
    ``(U{X_{i_k}+1 .. X_{i_k+1}-1}, Y_{j_k+1})`` with ``X = [0, sorted v-rivers, W-1]`` and
    ``Y = [0, sorted h-rivers, H-1]``. Agent ``(1, 1)`` facing east, goal
    ``(size-2, size-2)``.
    """
    h = w = size
    n = num_crossings
    cand = np.arange(2, size - 2, 2)
    n_cand = len(cand)
    bits = jax.random.bits(key, (2, 2 * n_cand + 2 * n), jnp.uint32)
    # candidates 0..n_cand-1: vertical rivers at x = cand; n_cand..: horizontal at y = cand
    perm = _permutation(bits[:, : 2 * n_cand], 2 * n_cand)
    chosen = jnp.zeros(2 * n_cand, bool).at[perm[:n]].set(True)
    is_v, is_h = chosen[:n_cand], chosen[n_cand:]
    n_v = jnp.sum(is_v)
    cand_j = jnp.asarray(cand, jnp.int32)

    def limits(flags, far):
        # [0, sorted chosen positions..., far, far, ...] of fixed length n_cand + 2
        pos = jnp.sort(jnp.where(flags, cand_j, far))
        return jnp.concatenate([jnp.zeros(1, jnp.int32), pos, jnp.full(1, far, jnp.int32)])

    x_lim = limits(is_v, w - 1)  # X: x limits of the rooms
    y_lim = limits(is_h, h - 1)  # Y: y limits of the rooms
    ys = jnp.arange(h)[:, None]
    xs = jnp.arange(w)[None, :]
    col = jnp.zeros(w, bool).at[cand_j].set(is_v)
    row = jnp.zeros(h, bool).at[cand_j].set(is_h)
    interior = (xs >= 1) & (xs <= w - 2) & (ys >= 1) & (ys <= h - 2)
    obstacle = (col[None, :] | row[:, None]) & interior
    # move k is "h" iff its rank in a uniform permutation is < n_v (a uniform arrangement)
    move_h = _permutation(bits[:, 2 * n_cand : 2 * n_cand + n], n) < n_v
    step_h = move_h.astype(jnp.int32)
    room_i = jnp.cumsum(step_h) - step_h
    room_j = jnp.arange(n, dtype=jnp.int32) - room_i
    lo = jnp.where(move_h, y_lim[room_j] + 1, x_lim[room_i] + 1)
    hi = jnp.where(move_h, y_lim[room_j + 1], x_lim[room_i + 1])
    r = _uniform_ints(bits[:, 2 * n_cand + n :], lo, hi)
    ox = jnp.where(move_h, x_lim[room_i + 1], r)
    oy = jnp.where(move_h, r, y_lim[room_j + 1])
    obstacle = obstacle.at[oy, ox].set(False)
    border = jnp.asarray(_border_walls(h, w))
    return Layout(
        walls=(border | obstacle) if not lava else border,
        lava=obstacle if lava else jnp.zeros((h, w), bool),
        goal=jnp.array([w - 2, h - 2], jnp.int32),
        start_pos=jnp.array([1, 1], jnp.int32),
        start_dir=jnp.zeros((), jnp.int32),
    )


def _four_rooms_from_doors(doors, agent, agent_dir, goal) -> Layout:
    walls = _four_rooms_walls(19)
    for x, y in doors:
        walls[y, x] = False
    return Layout.create(walls, np.zeros_like(walls), goal, agent, agent_dir)


#: MiniGrid ``FourRooms-v0`` ``reset(seed=11)`` board (PROTOCOL §2): doors (2, 9), (9, 2),
#: (9, 13), (16, 9); agent (11, 11) facing west; goal (2, 7); 260 open cells.
#: Built under ``ensure_compile_time_eval``: this module may first be imported inside a trace
#: (a lazy import in jitted code), and a module constant must not become that trace's tracer.
with jax.ensure_compile_time_eval():
    FOUR_ROOMS_PAPER = _four_rooms_from_doors(
        doors=[(2, 9), (9, 2), (9, 13), (16, 9)], agent=(11, 11), agent_dir=2, goal=(2, 7)
    )


# ------------------------------------------------------------------------------------------
# The task object
# ------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class GridTask:
    """A gridworld task: pure ``reset``/``step`` functions and static facts.

    Attributes:
      name: the MiniGrid id.
      width, height: grid shape; ``n_cells = width * height`` (cell index ``y * width + x``).
      max_steps: episode length (``truncated`` once ``step_count >= max_steps``).
      n_actions: 7 (MiniGrid's action set).
      generator: ``key -> Layout`` with MiniGrid's board distribution.
      layout: the fixed board used by every ``reset`` (``None``: draw one per reset).
      reachable_mask: ``(H, W)`` numpy bool, cells reachable from the start of the fixed
        board (``None`` without a fixed board; use :meth:`reachable`).
    """

    name: str
    width: int
    height: int
    max_steps: int
    generator: Callable[[jax.Array], Layout]
    layout: Layout | None = None
    reachable_mask: np.ndarray | None = None
    n_actions: int = N_ACTIONS
    #: MiniGrid actions a tabular learner needs besides left/right/forward (or the absolute
    #: moves); none on these boards (:class:`envs.multiroom.MultiRoomTask` adds toggle).
    extra_actions: tuple[int, ...] = ()

    @property
    def n_cells(self) -> int:
        """Number of cells ``width * height``."""
        return self.width * self.height

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape ``(height, width)`` of the ``[y, x]`` board arrays."""
        return (self.height, self.width)

    def draw_layout(self, key: jax.Array) -> Layout:
        """Draw a board with MiniGrid's distribution (ignores any fixed layout)."""
        return self.generator(key)

    def reset_to(self, layout: Layout) -> GridState:
        """Deterministic start state on ``layout``."""
        return reset_to(layout)

    def reset(self, key: jax.Array) -> GridState:
        """Start an episode: on the fixed layout, else on a board drawn with ``key``."""
        if self.layout is not None:
            return reset_to(self.layout)
        return reset_to(self.generator(key))

    def step(self, state: GridState, action: jax.Array) -> GridState:
        """One MiniGrid step with action ``0..6`` (see :func:`grid_step`).

        The action is not checked (see the action contract in the module docstring); use
        ``envs.make(name, checked=True)`` for checked actions.
        """
        return grid_step(state, action, self.max_steps)

    def step_absolute(self, state: GridState, move: jax.Array) -> GridState:
        """One env step towards absolute direction ``move`` (0 E, 1 S, 2 W, 3 N).

        ``dir <- move``, then MiniGrid's forward action (one ``step_count`` increment).
        """
        turned = state.replace(dir=jnp.asarray(move, jnp.int32))
        return grid_step(turned, FORWARD, self.max_steps)

    def reachable(self, layout: Layout) -> jax.Array:
        """``(H, W)`` bool, the cells reachable from the start (:func:`reachable_cells`)."""
        return _reachable_jit(layout)

    def cell_index(self, pos: jax.Array) -> jax.Array:
        """Cell index ``y * width + x`` of positions ``(..., 2)``."""
        pos = jnp.asarray(pos)
        return pos[..., 1] * self.width + pos[..., 0]

    # Tabular state index (the Q-table's ``s``). Here ``(cell, dir)`` is the exact state;
    # tasks with more state (MultiRoom's doors) override these four together.

    def states_per_cell(self, n_dirs: int = 4) -> int:
        """Tabular states of one cell, ``n_dirs``: the cell of index ``s`` is
        ``s // states_per_cell``."""
        return n_dirs

    def n_tabular_states(self, n_dirs: int = 4) -> int:
        """Size of :meth:`tabular_index`'s range, ``n_cells · n_dirs``."""
        return self.n_cells * self.states_per_cell(n_dirs)

    def tabular_index(self, state: GridState, n_dirs: int = 4) -> jax.Array:
        """The tabular state ``cell · n_dirs + dir`` (int32; ``cell`` alone for ``n_dirs=1``,
        absolute moves, where the direction affects no outcome). Works on batches."""
        cell = self.cell_index(state.pos).astype(jnp.int32)
        if n_dirs == 1:
            return cell
        return cell * n_dirs + jnp.asarray(state.dir, jnp.int32)

    def from_tabular_index(self, state: GridState, index: jax.Array, n_dirs: int = 4) -> GridState:
        """``state`` moved to tabular state ``index`` (position and direction set; the board,
        step count and outputs kept): the inverse of :meth:`tabular_index`. With ``n_dirs=1``
        the direction is set to 0 (east)."""
        index = jnp.asarray(index, jnp.int32)
        cell = index // n_dirs
        pos = jnp.stack([cell % self.width, cell // self.width], axis=-1).astype(jnp.int32)
        d = index % n_dirs if n_dirs == 4 else jnp.zeros_like(index)
        return state.replace(pos=pos, dir=d.astype(jnp.int32))


def _check_layout(layout: Layout, h: int, w: int, name: str) -> None:
    if not isinstance(layout, Layout):
        raise ValueError(f"{name}: layout must be an envs.Layout, got {type(layout).__name__}")
    if tuple(layout.walls.shape) != (h, w) or tuple(layout.lava.shape) != (h, w):
        raise ValueError(
            f"{name}: layout walls/lava must have shape {(h, w)}, got "
            f"{tuple(layout.walls.shape)} / {tuple(layout.lava.shape)}"
        )


def _build(
    name: str,
    size: int,
    max_steps: int,
    generator: Callable[[jax.Array], Layout],
    layout: Layout | None,
    opts: dict[str, Any],
) -> GridTask:
    if opts:
        raise ValueError(f"{name}: unknown options {sorted(opts)}")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
        raise ValueError(f"{name}: max_steps must be a positive int, got {max_steps!r}")
    mask = None
    if layout is not None:
        _check_layout(layout, size, size, name)
        mask = np.asarray(_reachable_jit(layout))
    return GridTask(
        name=name,
        width=size,
        height=size,
        max_steps=int(max_steps),
        generator=jax.jit(generator),  # jitted so that eager calls compile once
        layout=layout,
        reachable_mask=mask,
    )


def make_four_rooms(layout: Layout | str | None = None, max_steps: int = 100, **opts) -> GridTask:
    """``MiniGrid-FourRooms-v0`` (19×19, 100 steps).

    Args:
      layout: ``None`` (a board drawn with MiniGrid's distribution at every reset),
        ``"paper"`` (:data:`FOUR_ROOMS_PAPER`, MiniGrid's ``reset(seed=11)`` board) or a
        :class:`Layout` used for every reset.
      max_steps: episode length.
    """
    if isinstance(layout, str):
        if layout != "paper":
            raise ValueError(f"MiniGrid-FourRooms-v0: unknown named layout {layout!r}")
        layout = FOUR_ROOMS_PAPER
    return _build("MiniGrid-FourRooms-v0", 19, max_steps, draw_four_rooms, layout, opts)


def make_lava_gap(
    size: int, layout: Layout | None = None, max_steps: int | None = None, **opts
) -> GridTask:
    """``MiniGrid-LavaGapS{size}-v0`` (``4 size²`` steps by default).

    Args:
      size: grid side (≥ 5).
      layout: a fixed :class:`Layout`, or ``None`` to draw one per reset.
      max_steps: episode length (default ``4 size²``, MiniGrid's).
    """
    if size < 5:
        raise ValueError(f"LavaGap: size must be >= 5, got {size}")
    name = f"MiniGrid-LavaGapS{size}-v0"
    ms = 4 * size**2 if max_steps is None else max_steps
    return _build(name, size, ms, lambda k: draw_lava_gap(k, size), layout, opts)


def make_crossing(
    size: int,
    num_crossings: int,
    lava: bool,
    layout: Layout | None = None,
    max_steps: int | None = None,
    **opts,
) -> GridTask:
    """``MiniGrid-LavaCrossingS{size}N{n}-v0`` (``lava=True``) or ``SimpleCrossing`` (walls).

    Args:
      size: odd grid side (≥ 5).
      num_crossings: number of rivers, at most ``2 · len(range(2, size - 2, 2))``.
      lava: rivers of lava (True) or of walls (False).
      layout: a fixed :class:`Layout`, or ``None`` to draw one per reset.
      max_steps: episode length (default ``4 size²``, MiniGrid's).
    """
    n_cand = 2 * len(range(2, size - 2, 2))
    if size < 5 or size % 2 == 0:
        raise ValueError(f"Crossing: size must be odd and >= 5, got {size}")
    if not 1 <= num_crossings <= n_cand:
        raise ValueError(f"Crossing: num_crossings must be in 1..{n_cand}, got {num_crossings}")
    kind = "Lava" if lava else "Simple"
    name = f"MiniGrid-{kind}CrossingS{size}N{num_crossings}-v0"
    ms = 4 * size**2 if max_steps is None else max_steps
    return _build(
        name,
        size,
        ms,
        lambda k: draw_crossing(k, size, num_crossings, bool(lava)),
        layout,
        opts,
    )
