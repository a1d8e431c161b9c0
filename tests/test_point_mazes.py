"""envs.point_maze: mujoco-maze's ``Point4Rooms-v1`` and ``PointLongCorridor-v1``.

No recordings of mujoco-maze exist for these layouts, so the tasks are checked piece by piece:

* the facts (layouts, goals, scaling, reward, episode length) against mujoco-maze's
  ``maze_task.py`` restated here; the goal box, the evaluation goals and the reachability of
  the goal by a breadth-first search over free cells;
* the wall segments against a construction from the free cells' side, and the manual collision
  against an independent NumPy reference (parametric crossing, reflection by the unit normal);
* the C backend's whole step against a plain MuJoCo C loop on the same model, bit for bit;
* reset/step under ``jit`` and ``vmap``, reward, termination, truncation, the walls;
* (slow tier, an MJX compile per maze) the MJX backend against the C backend one step from
  random states away from corners, within the bounds of the U maze's tests.
"""

from __future__ import annotations

import collections
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import base
from envs import point_umaze as pu
from envs.mujoco_c import from_bits
from envs.point_maze import FOUR_ROOMS, LONG_CORRIDOR, MAZES, make_point_maze

pytestmark = pytest.mark.xdist_group("physics_parity")

FAST_COMPILE = {"xla_backend_optimization_level": 0}
B, E, R = "B", "E", "R"

# mujoco-maze (kngwyu/mujoco-maze, mujoco_maze/maze_task.py): create_maze(), goal (in units of
# the scaling), MAZE_SIZE_SCALING.point of GoalReward4Rooms and GoalRewardLongCorridor.
REFERENCE = {
    "Point4Rooms-v1": dict(
        spec=FOUR_ROOMS,
        maze=[
            [B, B, B, B, B, B, B, B, B],
            [B, E, E, E, B, E, E, E, B],
            [B, E, E, E, E, E, E, E, B],
            [B, E, E, E, B, E, E, E, B],
            [B, B, E, B, B, B, E, B, B],
            [B, E, E, E, B, E, E, E, B],
            [B, E, E, E, E, E, E, E, B],
            [B, R, E, E, B, E, E, E, B],
            [B, B, B, B, B, B, B, B, B],
        ],
        goal=(6.0, -6.0),
        scaling=4.0,
        goal_cells=12,  # breadth-first distance of the goal cell from the start
    ),
    "PointLongCorridor-v1": dict(
        spec=LONG_CORRIDOR,
        maze=[
            [B, B, B, B, B, B, B, B, B],
            [B, R, B, E, E, E, B, E, B],
            [B, E, B, E, B, E, B, E, B],
            [B, E, B, E, B, E, B, E, B],
            [B, E, E, E, B, E, E, E, B],
            [B, B, B, B, B, B, B, B, B],
        ],
        goal=(1.0, 3.0),
        scaling=4.0,
        goal_cells=4,
    ),
}
NAMES = tuple(REFERENCE)


@pytest.fixture(scope="module", params=NAMES)
def name(request):
    return request.param


@pytest.fixture(scope="module")
def c_tasks():
    return {n: envs.make(n, physics="c") for n in NAMES}


@pytest.fixture(scope="module")
def c_steps(c_tasks):
    return {n: jax.jit(jax.vmap(t.step)) for n, t in c_tasks.items()}


# --- geometry written here, from the cell grid ---------------------------------------------


def _centres(maze, scaling):
    """``{(i, j): (x, y)}`` of every cell, the robot's cell at the origin (``MazeEnv``)."""
    ri, rj = next((i, j) for i, row in enumerate(maze) for j, c in enumerate(row) if c == R)
    return {
        (i, j): (scaling * (j - rj), scaling * (i - ri))
        for i, row in enumerate(maze)
        for j in range(len(row))
    }


def _free(maze):
    return {(i, j) for i, row in enumerate(maze) for j, c in enumerate(row) if c != B}


def _bfs(maze, start):
    free = _free(maze)
    dist = {start: 0}
    todo = collections.deque([start])
    while todo:
        i, j = todo.popleft()
        for n in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if n in free and n not in dist:
                dist[n] = dist[(i, j)] + 1
                todo.append(n)
    return dist


def _cells_of(xy, maze, scaling):
    """The cells ``(i, j)`` whose squares hold the points ``xy`` (n, 2) (None off the grid)."""
    ri, rj = next((i, j) for i, row in enumerate(maze) for j, c in enumerate(row) if c == R)
    ij = np.floor(np.asarray(xy)[:, ::-1] / scaling + 0.5).astype(int) + [ri, rj]
    ok = (ij >= 0).all(1) & (ij < [len(maze), len(maze[0])]).all(1)
    return [tuple(map(int, c)) if k else None for c, k in zip(ij, ok)]


def _inside_grown_block(xy, maze, scaling, radius=0.4, tol=0.0):
    """Per point of ``xy`` (n, 2): inside a block square grown by ``radius - tol``."""
    c = _centres(maze, scaling)
    blocks = np.array([c[k] for k in c if maze[k[0]][k[1]] == B])
    grown = scaling / 2 + radius - tol
    d = np.abs(np.asarray(xy)[:, None] - blocks[None])
    return (d < grown).all(-1).any(-1)


def _corners(maze, scaling):
    """Grid points where the wall turns: around them 1 or 3 blocks, or 2 diagonal ones."""
    c = _centres(maze, scaling)
    h, w = len(maze), len(maze[0])
    out = []
    for i, j in itertools.product(range(h - 1), range(w - 1)):
        quad = [maze[i][j] == B, maze[i][j + 1] == B, maze[i + 1][j] == B, maze[i + 1][j + 1] == B]
        n = sum(quad)
        if n in (1, 3) or (n == 2 and quad[0] == quad[3]):
            x, y = c[(i, j)]
            out.append((x + scaling / 2, y + scaling / 2))
    return np.asarray(out)


def _segments_from_free_side(maze, scaling, radius=0.4):
    """Wall segments as unordered point pairs, built from each free cell's block neighbours.

    Between a free cell and a block neighbour the wall is the block's face pushed ``radius``
    into the free cell, as long as the block grown by ``radius``.
    """
    c = _centres(maze, scaling)
    free = _free(maze)
    out = set()
    for i, j in free:
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            k = (i + di, j + dj)
            if k in free or not (0 <= k[0] < len(maze) and 0 <= k[1] < len(maze[0])):
                continue
            bx, by = c[k]
            face = scaling / 2 + radius
            if dj:  # block left/right of the cell: a vertical wall at x = bx ∓ face
                x = bx - dj * face
                ends = ((x, by - face), (x, by + face))
            else:
                y = by - di * face
                ends = ((bx - face, y), (bx + face, y))
            out.add(frozenset(ends))
    return out


def _ref_crossing(old, new, segs):
    """Nearest crossing of ``old → new`` with the segments: ``None`` or ``(h, reflection)``.

    Parametric: ``old + t·m = p₁ + u·v`` with ``t, u ∈ [0, 1]`` by Cramer's rule (parallel
    moves never cross); the reflection of ``new`` in the segment's line uses its unit normal.
    """
    mx, my = new[0] - old[0], new[1] - old[1]
    if np.hypot(mx, my) <= 1e-8:
        return None
    best = None
    for (x1, y1), (x2, y2) in segs:
        vx, vy = x2 - x1, y2 - y1
        det = vx * my - vy * mx
        if det == 0.0:
            continue
        wx, wy = x1 - old[0], y1 - old[1]
        t = (vx * wy - vy * wx) / det
        u = (mx * wy - my * wx) / det
        if not (0.0 <= t <= 1.0 and 0.0 <= u <= 1.0):
            continue
        nx, ny = -vy / np.hypot(vx, vy), vx / np.hypot(vx, vy)
        d = (new[0] - x1) * nx + (new[1] - y1) * ny
        refl = np.array([new[0] - 2 * d * nx, new[1] - 2 * d * ny])
        if best is None or t < best[0]:
            best = (t, np.array([old[0] + t * mx, old[1] + t * my]), refl)
    return None if best is None else best[1:]


def _ref_resolve(old, new, segs):
    """``MazeEnv.step``'s collision: bounce ``h + 0.8·(r - h)``, or stay if that crosses too.

    Returns ``(position, kind)`` with kind 0 free move, 1 bounce, 2 stay.
    """
    hit = _ref_crossing(old, new, segs)
    if hit is None:
        return np.asarray(new), 0
    h, r = hit
    p = h + 0.8 * (r - h)
    if _ref_crossing(old, p, segs) is not None:
        return np.asarray(old), 2
    return p, 1


# --- facts ----------------------------------------------------------------------------------


def test_specs_are_mujoco_maze_facts(name):
    ref = REFERENCE[name]
    spec = ref["spec"]
    assert spec.task_id == name and MAZES[spec.name] is spec
    assert [list(row) for row in spec.layout] == ref["maze"]
    assert spec.scaling == ref["scaling"]
    assert spec.goal_xy == (ref["goal"][0] * ref["scaling"], ref["goal"][1] * ref["scaling"])
    assert (spec.threshold, spec.penalty, spec.episode_length) == (0.6, -0.0001, 1000)
    assert name in envs.registered() and envs.takes_option(name, "physics")
    task = envs.make(name, physics="c")
    assert (task.observation_size, task.action_size, task.goal_dim) == (7, 2, 2)
    np.testing.assert_array_equal(task.action_low, [-1.0, -0.25])
    np.testing.assert_array_equal(task.action_high, [1.0, 0.25])
    np.testing.assert_array_equal(task.goal, spec.goal_xy)
    assert task.success_threshold == 0.6 and task.episode_length == 1000
    # MazeEnv._xy_limits: the bounding box of the free cells
    c = _centres(ref["maze"], ref["scaling"])
    free = np.array([c[k] for k in _free(ref["maze"])])
    np.testing.assert_array_equal(task.goal_low, free.min(0) - 2.0)
    np.testing.assert_array_equal(task.goal_high, free.max(0) + 2.0)
    # the U maze's spec is the U maze's old constants
    assert pu.U_MAZE.layout == pu.U_LAYOUT and pu.U_MAZE.goal_xy == pu.GOAL
    np.testing.assert_array_equal(pu.U_MAZE.goal_box()[0], [-2.0, -2.0])
    np.testing.assert_array_equal(pu.U_MAZE.goal_box()[1], [10.0, 10.0])


def test_goal_reachable_and_evaluation_goals_in_free_cells(name):
    ref = REFERENCE[name]
    maze, s = ref["maze"], ref["scaling"]
    start = next((i, j) for i, row in enumerate(maze) for j, c in enumerate(row) if c == R)
    dist = _bfs(maze, start)
    assert set(dist) == _free(maze)  # every free cell is reachable
    goal = ref["spec"].goal_xy
    (goal_cell,) = _cells_of([goal], maze, s)
    assert goal_cell in dist and dist[goal_cell] == ref["goal_cells"]
    assert not _inside_grown_block([goal], maze, s).any()
    g = envs.make(name, physics="c").eval_goals
    assert g.dtype == np.float32 and g.shape == (16 * len(_free(maze)), 2)
    assert len({tuple(p) for p in g}) == len(g)
    assert all(cell in dist for cell in _cells_of(g, maze, s))  # in free, reachable cells
    assert not _inside_grown_block(g, maze, s).any()
    # a 1 × 1 grid: centres at half-integers relative to the goal box
    low = np.asarray(envs.make(name, physics="c").goal_low)
    np.testing.assert_allclose((g - low - 0.5) % 1.0, 0.0, atol=1e-6)


def test_unknown_maze_and_contradicting_option():
    with pytest.raises(ValueError, match="unknown maze"):
        make_point_maze("BlockMaze")
    with pytest.raises(ValueError, match="contradicts its name"):
        envs.make("Point4Rooms-v1", maze="LongCorridor")
    with pytest.raises(ValueError, match=r"Point4Rooms-v1: unknown option\(s\) \['layout'\]"):
        envs.make("Point4Rooms-v1", layout="x")
    assert isinstance(make_point_maze("UMaze", physics="c"), pu.PointUMazeC)
    with pytest.raises(ValueError, match="not static cells"):
        pu.MazeSpec("X", "X", 1, ("BBB", "BRB", "BMB", "BBB"), goal=(0.0, 0.0))
    with pytest.raises(ValueError, match="not in a free cell"):
        pu.MazeSpec("X", "X", 1, ("BBB", "BRB", "BBB"), goal=(1.0, 0.0))


# --- wall segments and the manual collision -------------------------------------------------


def test_wall_segments_match_free_side_construction(name):
    ref = REFERENCE[name]
    segs = ref["spec"].segments()
    ours = {frozenset(map(tuple, s.tolist())) for s in segs}
    assert len(ours) == len(segs)  # no segment twice
    assert ours == _segments_from_free_side(ref["maze"], ref["scaling"])


def test_manual_collision_matches_independent_reference(name):
    """Random moves from the free area: both collisions (the C backend's float64 NumPy, the
    MJX backend's float32 JAX) against :func:`_ref_resolve`, bounces and stays included."""
    ref = REFERENCE[name]
    spec = ref["spec"]
    segs = spec.segments()
    rng = np.random.default_rng(2)
    g = spec.eval_goals().astype(np.float64)
    old = g[rng.integers(len(g), size=3000)] + rng.uniform(-0.5, 0.5, (3000, 2))
    new = old + rng.normal(0.0, 1.0, (3000, 2)) * rng.choice([0.5, 1.0, 2.5], (3000, 1))
    want, kind = zip(*(_ref_resolve(o, n, segs) for o, n in zip(old, new)))
    want, kind = np.stack(want), np.asarray(kind)
    counts = np.bincount(kind, minlength=3)
    assert counts[1] > 300 and counts[2] > 20, counts  # bounces and stays both exercised
    np.testing.assert_allclose(pu.np_resolve_collision(old, new, segs), want, rtol=0, atol=1e-12)
    resolve = jax.jit(jax.vmap(pu.resolve_collision, in_axes=(0, 0, None)))
    f32 = np.asarray(
        resolve(jnp.asarray(old, jnp.float32), jnp.asarray(new, jnp.float32), jnp.asarray(segs))
    )
    np.testing.assert_allclose(f32, want, rtol=0, atol=2e-5)


def test_collision_prefilter_changes_no_bit(name):
    """The bounding-box prefilter of :func:`envs.point_umaze.np_resolve_collision` gives the
    bits of the crossing test on every row, on random moves and on moves that start or end on
    the segments' lines and corners (exactly or within 1e-16 .. 1e-6) or run along them; a
    slanted segment turns the prefilter off."""
    spec = REFERENCE[name]["spec"]
    segs = spec.segments()
    rng = np.random.default_rng(5)
    g = spec.eval_goals().astype(np.float64)
    old = g[rng.integers(len(g), size=20000)] + rng.uniform(-0.6, 0.6, (20000, 2))
    new = old + rng.normal(0.0, 1.0, (20000, 2)) * rng.choice([0.05, 0.3, 1.0, 2.5], (20000, 1))
    ends = segs[rng.integers(len(segs), size=20000), rng.integers(2, size=20000)]
    tiny = rng.choice([0.0, 1e-16, 1e-12, 1e-9, 1e-6], (20000, 2))
    on = ends + tiny * rng.choice([-1.0, 0.0, 1.0], (20000, 2))
    along = on + rng.normal(0.0, 0.5, (20000, 2)) * rng.choice([0.0, 1.0], (20000, 2))
    old = np.concatenate([old, on, ends, along])
    new = np.concatenate([new, along, on, on])
    full = pu.np_resolve_collision_rows(old, new, segs)
    assert np.sum(np.any(full != new, axis=1)) > 1000  # many moves do collide
    boxes = pu.segment_boxes(segs)
    assert boxes is not None
    for batch in (1, 2, 7, len(old)):
        n = min(len(old), 2000 * batch)
        got = [pu.np_resolve_collision(old[i : i + batch], new[i : i + batch], segs, boxes)
               for i in range(0, n, batch)]  # fmt: skip
        assert np.array_equal(np.concatenate(got).view(np.uint64), full[:n].view(np.uint64)), batch
    slanted = np.concatenate([segs, [[[0.0, 0.0], [1.0, 1.0]]]])
    assert pu.segment_boxes(slanted) is None
    np.testing.assert_array_equal(
        pu.np_resolve_collision(old[:500], new[:500], slanted),
        pu.np_resolve_collision_rows(old[:500], new[:500], slanted),
    )


# --- the C backend against a plain MuJoCo C loop --------------------------------------------


def _plain_loop(spec, qpos, qvel, actions):
    """mujoco-maze's step on plain MuJoCo C, one ``MjData`` per copy, in Python.

    ``PointEnv.step`` (turn, wrap, move, clip, ``mj_step``) then the manual collision
    (:func:`envs.point_umaze.np_resolve_collision`, checked above). Returns the
    ``mjSTATE_INTEGRATION`` vectors ``(T, B, n)`` after each step and the number of steps
    whose collision moved the robot.
    """
    model = mujoco.MjModel.from_xml_string(pu.maze_xml(spec.layout, spec.scaling))
    segs = pu.wall_segments(spec.layout, spec.scaling)
    n = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION)
    out = np.zeros((len(actions), len(qpos), n))
    fired = 0
    for b in range(len(qpos)):
        d = mujoco.MjData(model)
        d.qpos[:], d.qvel[:] = qpos[b], qvel[b]
        for t, a in enumerate(np.asarray(actions, np.float64)[:, b]):
            old = d.qpos[:2].copy()
            q = d.qpos.copy()
            q[2] += a[1]
            if q[2] < -np.pi:
                q[2] += 2 * np.pi
            elif q[2] > np.pi:
                q[2] -= 2 * np.pi
            q[0] += np.cos(q[2]) * a[0]
            q[1] += np.sin(q[2]) * a[0]
            d.qpos[:] = q
            d.qvel[:] = np.clip(d.qvel, -10.0, 10.0)
            mujoco.mj_step(model, d)
            new = d.qpos[:2].copy()
            xy = pu.np_resolve_collision(old[None], new[None], segs)[0]
            fired += bool(np.any(xy != new))
            d.qpos[:2] = xy
            mujoco.mj_getState(model, d, out[t, b], mujoco.mjtState.mjSTATE_INTEGRATION)
    return out, fired


def _spread_states(spec, n, rng):
    """``n`` states spread over the maze: evaluation goals, any heading, reset-like velocity."""
    g = spec.eval_goals().astype(np.float64)
    xy = g[rng.choice(len(g), n, replace=False)]
    qpos = np.c_[xy, rng.uniform(-np.pi, np.pi, n)]
    return qpos, rng.uniform(0.0, 0.1, (n, 3))


def test_c_backend_equals_plain_mujoco_loop_bitwise(name, c_tasks, c_steps):
    """16 copies × 40 random steps from states all over the maze: every float64 state of the
    C backend equals the plain loop's to the last bit (and so do obs, reward, done)."""
    spec, task, step = REFERENCE[name]["spec"], c_tasks[name], c_steps[name]
    rng = np.random.default_rng(5)
    qpos, qvel = _spread_states(spec, 16, rng)
    actions = rng.uniform([-1.0, -0.25], [1.0, 0.25], (40, 16, 2)).astype(np.float32)
    want, fired = _plain_loop(spec, qpos, qvel, actions)
    assert fired > 40, fired  # the walls are hit
    s = task.reset_to_host(qpos, qvel)
    goal = np.asarray(spec.goal_xy)
    for t in range(len(actions)):
        s = step(s, jnp.asarray(actions[t]))
        got = from_bits(np.asarray(s.pipeline_state.state))
        np.testing.assert_array_equal(got, want[t])
        np.testing.assert_array_equal(np.asarray(s.obs[:, :6]), want[t, :, 1:7].astype(np.float32))
        reached = np.linalg.norm(want[t, :, 1:3].astype(np.float32) - goal, axis=-1) <= 0.6
        np.testing.assert_array_equal(np.asarray(s.info["terminated"]), reached)
        np.testing.assert_allclose(np.asarray(s.reward), np.where(reached, 1.0, -0.0001))
    assert np.all(np.asarray(s.info["step_count"]) == len(actions))


def test_state_offsets_locate_qpos_and_qvel(name, c_tasks):
    """The C host step edits ``qpos``/``qvel`` inside the ``mjSTATE_INTEGRATION`` rows at the
    offsets :func:`envs.point_umaze.state_offsets` finds (after time; after time and qpos)."""
    task = c_tasks[name]
    m = task.mj_model
    p, v = pu.state_offsets(m)
    assert (p, v) == (1, 1 + m.nq)
    d = mujoco.MjData(m)
    state = np.random.default_rng(0).normal(size=task.engine.nstate)
    mujoco.mj_setState(m, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    np.testing.assert_array_equal(d.qpos, state[p : p + m.nq])
    np.testing.assert_array_equal(d.qvel, state[v : v + m.nv])


# --- the task contract, jit and vmap, reward, walls -----------------------------------------


@pytest.mark.parametrize("physics", ["c", "mjx"])
def test_contract_on_both_backends(name, physics):
    task = envs.make(name, physics=physics)
    assert isinstance(task, base.GoalTaskFacts) and task.backend == physics
    state = jax.eval_shape(task.reset, jax.random.key(0))
    assert base.contract_problems(task, state) == []
    nxt = jax.eval_shape(task.step, state, jnp.zeros(2, jnp.float32))
    assert base.contract_problems(task, nxt) == []
    assert jax.tree.structure(nxt) == jax.tree.structure(state)


def test_reset_and_step_jit_vmap(name, c_tasks, c_steps):
    task, step = c_tasks[name], c_steps[name]
    keys = jax.random.split(jax.random.key(3), 8)
    s = jax.jit(jax.vmap(task.reset))(keys)
    q = np.asarray(s.pipeline_state.qpos)
    v = np.asarray(s.pipeline_state.qvel)
    assert np.all(np.abs(q) <= 0.1) and np.all((v >= 0.0) & (v < 0.1))  # around the start
    np.testing.assert_array_equal(np.asarray(s.info["desired_goal"]), np.tile(task.goal, (8, 1)))
    acts = jax.random.uniform(jax.random.key(4), (3, 8, 2), minval=-1.0, maxval=1.0)
    acts = acts * jnp.array([1.0, 0.25])
    batched = s
    for a in acts:
        batched = step(batched, a)
    one_reset, one_step = jax.jit(task.reset), jax.jit(task.step)
    for i in (0, 5):
        si = one_reset(keys[i])
        for a in acts:
            si = one_step(si, a[i])
        for x, y in zip(jax.tree.leaves(si), jax.tree.leaves(batched)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[i])
    assert one_step._cache_size() == 1


def test_goal_reward_termination_truncation(name, c_tasks, c_steps):
    task, step = c_tasks[name], c_steps[name]
    gx, gy = task.goal
    qpos = np.zeros((4, 3))
    qpos[0, :2] = [gx, gy]  # on the goal
    qpos[1, :2] = [gx, gy - 0.7]  # 0.7 away, zero action: not reached
    qpos[2, :2] = [gx, gy - 0.7]  # forward 0.5 along +y: reached
    qpos[2, 2] = np.pi / 2
    qpos[3, :2] = [0.0, 0.0]  # the start, at the last step: truncated
    s = task.reset_to_host(qpos, np.zeros((4, 3)), np.array([0, 0, 0, 999]))
    a = np.zeros((4, 2), np.float32)
    a[2, 0] = 0.5
    s = step(s, jnp.asarray(a))
    np.testing.assert_allclose(np.asarray(s.reward), [1.0, -0.0001, 1.0, -0.0001], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(s.info["terminated"]), [True, False, True, False])
    np.testing.assert_array_equal(np.asarray(s.info["truncated"]), [False, False, False, True])
    np.testing.assert_array_equal(np.asarray(s.done), [1.0, 0.0, 1.0, 1.0])


def test_walls_hold_the_robot(name, c_tasks, c_steps):
    """64 copies driven forward (a₀ ∈ [0.5, 1]) for 100 steps from all over the maze: the
    robot's centre never enters a block grown by the robot radius 0.4 (1e-4 slack) and never
    leaves the free cells."""
    ref = REFERENCE[name]
    task, step = c_tasks[name], c_steps[name]
    rng = np.random.default_rng(8)
    qpos, qvel = _spread_states(ref["spec"], 64, rng)
    s = task.reset_to_host(qpos, qvel)
    seen = set()
    for _ in range(100):
        a = rng.uniform([0.5, -0.25], [1.0, 0.25], (64, 2)).astype(np.float32)
        s = step(s, jnp.asarray(a))
        xy = from_bits(np.asarray(s.pipeline_state.state))[:, 1:3]
        inside = _inside_grown_block(xy, ref["maze"], ref["scaling"], tol=1e-4)
        assert not inside.any(), xy[inside]
        seen.update(_cells_of(xy, ref["maze"], ref["scaling"]))
    assert seen <= _free(ref["maze"]) and len(seen) > len(_free(ref["maze"])) // 2


def test_gym_adapter_check_env(name, c_tasks):
    gym_adapter = pytest.importorskip("envs.gym_adapter")
    from gymnasium.utils.env_checker import check_env

    env = gym_adapter.GymAdapter(c_tasks[name], seed=0)
    check_env(env, skip_render_check=True)


# --- MJX against C (slow: one MJX compile per maze) -----------------------------------------


@pytest.mark.slow
def test_mjx_agrees_with_c_one_step_away_from_corners(name, c_tasks, c_steps):
    """One step from 128 random states at least 2 from every wall corner: the U maze's bounds
    for the MJX port against MuJoCo C (median < 5e-4, 90 % < 1.5e-2, max < 0.5 of the
    position difference), reward and done equal where the goal distance is clear of the
    threshold.

    The states are those of random walks (as the U maze's recorded states at steps 20-23):
    20 uniform random C steps from states spread over the maze. Measured (CPU, the robot
    geoms with the reference ``solimp``): Point4Rooms-v1 median 1.9e-6, 90 % 1.9e-3, max
    3.4e-2; PointLongCorridor-v1 2.9e-6, 7.0e-3, 2.5e-2; PointUMaze-v1 on 42 such states
    7.3e-6, 1.0e-2, 3.0e-2 (without it: 3.8e-6, 4.7e-3, 2.5e-2; 8.2e-6, 5.8e-3, 1.7e-2; on
    43 U maze states 2.8e-6, 5.6e-3, 4.1e-2). The differences
    are bimodal (about 1e-6, or 1e-3 to 1e-2 where the sphere-floor contact switches
    differently in float32, see :mod:`envs.point_umaze`), on all three mazes alike. States
    drawn with velocities uniform in ±2 put about half of them in the upper mode, so the
    median of 64 lands anywhere between 1e-6 and 1e-3 (measured: U maze 3.5e-4,
    LongCorridor 1.0e-3): not a protocol for a median bound.
    """
    ref = REFERENCE[name]
    spec = ref["spec"]
    task_c, step_c = c_tasks[name], c_steps[name]
    mjx_task = envs.make(name, physics="mjx")
    mjx_step = jax.jit(jax.vmap(mjx_task.step), compiler_options=FAST_COMPILE)
    rng = np.random.default_rng(11)
    corners = _corners(ref["maze"], ref["scaling"])
    goal = np.asarray(spec.goal_xy)
    diffs, equal = [], []
    for _ in range(2):
        s = task_c.reset_to_host(*_spread_states(spec, 128, rng))
        for _ in range(20):
            a = rng.uniform([-1.0, -0.25], [1.0, 0.25], (128, 2)).astype(np.float32)
            s = step_c(s, jnp.asarray(a))
        state = from_bits(np.asarray(s.pipeline_state.state))
        far = np.linalg.norm(state[:, None, 1:3] - corners[None], axis=-1).min(1) >= 2.0
        assert far.sum() >= 64, far.sum()
        state = state[np.flatnonzero(far)[:64]]
        qpos, qvel = state[:, 1:4], state[:, 4:7]
        act = jnp.asarray(rng.uniform([-1.0, -0.25], [1.0, 0.25], (64, 2)).astype(np.float32))
        out_m = mjx_step(mjx_task.reset_to_host(qpos, qvel), act)
        out_c = step_c(task_c.reset_to_host(qpos, qvel), act)
        xy_m, xy_c = np.asarray(out_m.obs[:, :2]), np.asarray(out_c.obs[:, :2])
        diffs.append(np.abs(xy_m - xy_c).max(1))
        clear = np.abs(np.linalg.norm(xy_c - goal, axis=1) - spec.threshold) > 1e-3
        for k in ("reward", "done"):
            x, y = np.asarray(getattr(out_m, k)), np.asarray(getattr(out_c, k))
            equal.append(np.array_equal(x[clear], y[clear]))
    diff = np.concatenate(diffs)
    print(
        f"\n{name} mjx vs c one step: median {np.median(diff):.2e}, "
        f"90 % {np.quantile(diff, 0.9):.2e}, max {diff.max():.2e}"
    )
    assert np.median(diff) < 5e-4
    assert np.quantile(diff, 0.9) < 1.5e-2
    assert diff.max() < 0.5
    assert all(equal)


# --- the deep trainer on the new mazes ------------------------------------------------------

#: A tiny budget: short episodes, small networks, few gradient steps.
TINY = dict(
    total_steps=200, eval_every=100, go_limit=20, n_pe=5, hidden=(16, 16), n_batches=2,
    n_test_rollouts=2,
)  # fmt: skip
#: The MJX side traces and compiles the MJX step inside every loop of the trainer: about 100 s
#: a run on a loaded 2-core CPU (C: 22 s), so it runs in the slow tier.
_C_AND_MJX = ["c", pytest.param("mjx", marks=pytest.mark.slow)]


def test_mazes_are_deep_tasks_with_scaled_defaults(name):
    """The deep agent takes the mazes (a ``physics=`` option makes a task a MuJoCo task) with
    PointUMaze's Table 5 values, its bin width, its go limit per path length and its budget
    per free cell."""
    import pe_jax
    from pe_jax.config import DEEP_TASKS
    from pe_jax.config_deep import _TASK_DEFAULTS

    assert pe_jax.task_kind(name) == "deep"
    mujoco_tasks = {t for t in envs.registered() if envs.takes_option(t, "physics")}
    assert mujoco_tasks == set(DEEP_TASKS) == set(_TASK_DEFAULTS)
    minigrid = {t for t in envs.registered() if t.startswith("MiniGrid-")}
    assert {pe_jax.task_kind(t) for t in minigrid} == {"tabular"}
    cfg, umaze = pe_jax.config(name), pe_jax.config("PointUMaze-v1")
    for f in ("tau", "random_eps", "noise_eps", "n_pe", "batch_size", "eval_success"):
        assert np.all(np.asarray(getattr(cfg, f)) == np.asarray(getattr(umaze, f))), f
    ref = REFERENCE[name]
    low, high = ref["spec"].goal_box()
    extent = float((high - low).max())  # 28: the x extent of both mazes
    assert extent / (cfg.n_bins + 1) < 0.12 <= extent / cfg.n_bins < 0.1203  # U maze: 12/100
    start = next((i, j) for i, row in enumerate(ref["maze"]) for j, c in enumerate(row) if c == R)
    farthest = max(_bfs(ref["maze"], start).values())  # 12, 18 cells (U maze: 6)
    assert cfg.go_limit == 100 * farthest // 6
    cells = len(_free(ref["maze"]))  # 40, 19 (U maze: 7)
    assert 500_000 * cells / 7 <= cfg.total_steps <= 1.15 * 500_000 * cells / 7
    assert cfg.total_steps == 50 * cfg.eval_every


def test_train_traces_with_the_defaults(name):
    """``pe_jax.train`` with the task defaults traces on the maze (shapes only, C backend)."""
    import pe_jax

    cfg = pe_jax.config(name, task_options=(("physics", "c"),))
    _, m = jax.eval_shape(pe_jax.train, cfg, jax.random.key(0))
    assert m["visit_counts"].shape[-2:] == (233, 233) and m["success"].shape == (50,)


# One maze in the default tier: the other's training differs only in its layout, whose physics
# and walls the tests above check step by step.
@pytest.mark.parametrize(
    "name", ["Point4Rooms-v1", pytest.param("PointLongCorridor-v1", marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("physics", _C_AND_MJX)
def test_train_runs_a_tiny_budget(name, physics):
    """``pe_jax.train`` on a tiny budget (:data:`TINY`) on both backends: the budget is spent,
    metrics are finite, visits are counted in the 233 × 233 bins of the goal box, the backend
    is the one asked for (measured, compile included, on a loaded 2-core CPU: 22 s per maze
    on C, 100 s on MJX)."""
    import pe_jax

    cfg = pe_jax.config(name, task_options=(("physics", physics),), **TINY)
    assert envs.make(name, **dict(cfg.task_options)).backend == physics
    state, m = jax.jit(pe_jax.train)(cfg, jax.random.key(0))
    m = jax.device_get(m)
    assert np.asarray(m["env_steps"])[-1] >= TINY["total_steps"]
    assert m["visit_counts"].shape == (233, 233)
    assert int(np.asarray(m["coverage"])[-1]) > 1
    for k in ("success", "task_success", "entropy", "actor_loss", "critic_loss"):
        assert np.all(np.isfinite(np.asarray(m[k]))), k
    assert not np.any(np.asarray(m["nonfinite"]))
