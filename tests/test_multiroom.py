"""envs.multiroom against MiniGrid itself: transition parity on injected boards (doors and
toggles included), the board generator's marginals, the bounded sampler, reachability, jit /
vmap, and a tiny IMGEP run.

Parity: boards come from both sides. JAX boards (the task's generator) are written into a
MiniGrid ``MultiRoomEnv`` (walls, closed doors, goal, agent); MiniGrid boards
(``reset(seed=s)``) are read with ``MultiRoomLayout.from_minigrid``. The same action sequence
(all 7 actions, longer than ``max_steps``) is replayed in both, and ``pos, dir``, the door
states, ``reward, terminated, truncated`` are compared at every step. Sequences mix uniform
actions, forward/toggle-heavy walks, shortest paths to the goal (a toggle before each closed
door) padded with no-ops so that some arrive exactly on the last step, and path prefixes
followed by toggle-heavy walks (doors closed again behind the agent, doorways crossed both
ways); every sequence goes on after the episode ended.

Generator marginals: see :func:`features` and the statistical bound in
``tests/test_gridworld_generators.py`` (chi-square homogeneity per feature, Bonferroni over
the features at ``ALPHA = 1e-3``), reused here.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import minigrid  # noqa: F401  (registers the MiniGrid ids)
import numpy as np
import pytest
from minigrid.core.constants import COLOR_NAMES
from minigrid.core.grid import Grid
from minigrid.core.world_object import Door, Goal, Wall

import envs
from envs import gridworld as gw
from envs import multiroom as mr
from tests.test_gridworld import reachable_reference, shortest_path
from tests.test_gridworld_generators import bonferroni_failures, homogeneity_pvalue

TASKS = list(mr.TASKS)  # N2-S4-v0, N4-S5-v0 (six rooms), N4-S5-v1, N6-v0
EXTRA_STEPS = 25
FIELDS = ("pos", "dir", "door_open", "reward", "terminated", "truncated")


def minigrid_env(name: str):
    """The unwrapped MiniGrid env, its observation turned off (it does not affect dynamics)."""
    env = gym.make(name).unwrapped
    env.gen_obs = lambda: None
    return env


def stack(layouts):
    return jax.tree.map(lambda *xs: np.stack(xs), *layouts)


def unstack(layouts, n):
    return [jax.tree.map(lambda x, i=i: np.asarray(x)[i], layouts) for i in range(n)]


def inject(env, layout: mr.MultiRoomLayout) -> None:
    """Write ``layout`` into MiniGrid ``env``: walls, closed unlocked doors, goal, agent."""
    grid = Grid(env.width, env.height)
    for y, x in np.argwhere(np.asarray(layout.walls)):
        grid.set(int(x), int(y), Wall())
    for k, (x, y) in enumerate(np.asarray(layout.doors)):
        grid.set(int(x), int(y), Door(COLOR_NAMES[k % len(COLOR_NAMES)]))
    gx, gy = map(int, np.asarray(layout.goal))
    grid.set(gx, gy, Goal())
    env.grid = grid
    env.agent_pos = tuple(int(c) for c in np.asarray(layout.start_pos))
    env.agent_dir = int(layout.start_dir)
    env.step_count = 0
    env.carrying = None


# ---------------------------------------------------------------------------------------
# Action sequences
# ---------------------------------------------------------------------------------------


def with_toggles(layout, path: list[int]) -> list[int]:
    """``path`` (left/right/forward, doors treated as passable) with a toggle before every
    forward into a door not opened yet."""
    doors = {tuple(map(int, d)) for d in np.asarray(layout.doors)}
    x, y = map(int, np.asarray(layout.start_pos))
    d = int(layout.start_dir)
    opened, out = set(), []
    for a in path:
        if a == 0:
            d = (d - 1) % 4
        elif a == 1:
            d = (d + 1) % 4
        else:
            f = (x + int(gw.DIR_VEC[d][0]), y + int(gw.DIR_VEC[d][1]))
            if f in doors and f not in opened:
                out.append(mr.TOGGLE)
                opened.add(f)
            x, y = f
        out.append(a)
    return out


def action_sequence(rng: np.random.Generator, kind: int, layout, max_steps: int) -> np.ndarray:
    """One test sequence of length ``max_steps + EXTRA_STEPS`` (see the module docstring)."""
    n = max_steps + EXTRA_STEPS
    uniform = rng.integers(0, 7, size=n)
    walk = rng.choice(7, size=n, p=[0.15, 0.15, 0.4, 0.025, 0.025, 0.225, 0.025])
    if kind == 0:
        return uniform
    if kind == 1:
        return walk
    path = shortest_path(layout, tuple(np.asarray(layout.goal)))
    assert path is not None, "every board is solvable"
    path = with_toggles(layout, path)
    if kind == 4:  # a prefix of the way, then a toggle-heavy walk
        cut = int(rng.integers(1, len(path)))
        return np.concatenate([path[:cut], walk[: n - cut]])
    if len(path) > max_steps:
        return walk
    n_pad = max_steps - len(path) if kind == 2 else int(rng.integers(0, 10))
    head = np.asarray(path[:-1], dtype=np.int64)
    total = len(head) + n_pad
    pad = np.zeros(total, bool)
    pad[rng.choice(total, size=n_pad, replace=False)] = True
    seq = np.empty(total, dtype=np.int64)
    seq[pad] = rng.choice([3, 4, 6], size=n_pad)  # no-ops on these boards (not toggle)
    seq[~pad] = head
    seq = np.concatenate([seq, [2]])
    return np.concatenate([seq, uniform[: n - len(seq)]])


# ---------------------------------------------------------------------------------------
# Replays
# ---------------------------------------------------------------------------------------


def replay_minigrid(env, doors: np.ndarray, actions):
    out = {k: [] for k in FIELDS}
    for a in actions:
        _, r, term, trunc, _ = env.step(int(a))
        out["pos"].append(np.asarray(env.agent_pos))
        out["dir"].append(env.agent_dir)
        out["door_open"].append([env.grid.get(int(x), int(y)).is_open for x, y in doors])
        out["reward"].append(r)
        out["terminated"].append(term)
        out["truncated"].append(trunc)
    return {k: np.asarray(v) for k, v in out.items()}


def replay_jax(task, layouts, actions):
    """Replay ``actions (B, T)`` on the batch of ``layouts`` in one jitted scan."""

    def one(layout, acts):
        def body(s, a):
            s = task.step(s, a)
            return s, tuple(getattr(s, k) for k in FIELDS)

        _, ys = jax.lax.scan(body, task.reset_to(layout), acts)
        return ys

    ys = jax.jit(jax.vmap(one))(layouts, jnp.asarray(actions, jnp.int32))
    return dict(zip(FIELDS, map(np.asarray, ys)))


def run_parity(name: str, n_boards: int, seed0: int = 0):
    """``n_boards`` JAX boards injected into MiniGrid and ``n_boards`` MiniGrid boards read
    into JAX; the same sequences replayed in both, compared at every step."""
    env = minigrid_env(name)
    task = envs.make(name)
    keys = jax.random.split(jax.random.key(seed0), n_boards)
    layouts = unstack(jax.jit(jax.vmap(task.draw_layout))(keys), n_boards)
    for s in range(n_boards):
        env.reset(seed=seed0 + s)
        layouts.append(mr.MultiRoomLayout.from_minigrid(env))
    rng = np.random.default_rng(seed0 + 777)
    actions, refs = [], []
    for b, layout in enumerate(layouts):
        acts = action_sequence(rng, b % 5, layout, task.max_steps)
        env.reset(seed=0)
        inject(env, layout)
        actions.append(acts)
        refs.append(replay_minigrid(env, np.asarray(layout.doors), acts))
    got = replay_jax(task, stack(layouts), np.stack(actions))
    ref = {k: np.stack([r[k] for r in refs]) for k in FIELDS}
    for k in FIELDS[:-3] + ("terminated", "truncated"):
        diff = got[k] != ref[k]
        bad = np.argwhere(diff.reshape(diff.shape[:2] + (-1,)).any(-1))
        assert len(bad) == 0, f"{name}: {k} differs first at (board, step) {tuple(bad[0])}"
    np.testing.assert_allclose(got["reward"], ref["reward"], rtol=0, atol=1e-6)
    return ref, np.stack(actions)


# ---------------------------------------------------------------------------------------
# Transition parity
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", TASKS)
def test_transition_parity(name):
    ref, actions = run_parity(name, n_boards=60)
    opened = ref["door_open"]
    # the sequences did cover the door mechanics
    flips = np.diff(opened.astype(np.int8), axis=1)
    assert (flips > 0).sum() > 100, "doors opened"
    assert (flips < 0).sum() > 20, "doors closed again"
    assert opened[:, :, -1].any(-1).sum() >= 20, "the last door opened"
    pos = ref["pos"]
    still = np.all(pos[:, 1:] == pos[:, :-1], -1) & (actions[:, 1:] == 2)
    assert still.sum() > 100, "forward blocked (walls and closed doors)"
    assert (ref["reward"] > 0).sum() >= 20, "goal reached"
    assert (ref["terminated"] & ref["truncated"]).sum() >= 5, "goal reached on the last step"


@pytest.mark.slow
@pytest.mark.parametrize("name", TASKS)
def test_transition_parity_many_boards(name):
    run_parity(name, n_boards=500, seed0=5000)


def test_door_mechanics_by_hand():
    """Facing a closed door: forward is blocked; toggle opens it, forward enters the doorway,
    a second toggle from the doorway's neighbour closes it again."""
    task = envs.make("MiniGrid-MultiRoom-N2-S4-v0")
    walls = np.zeros((25, 25), bool)
    walls[3:7, 3] = walls[3:7, 6] = walls[3, 3:7] = walls[6, 3:7] = True  # room 0: (3,3) 4×4
    walls[6:10, 3] = walls[6:10, 6] = walls[9, 3:7] = True  # room 1: (3,6) 4×4
    walls[6, 4] = False  # the door
    layout = mr.MultiRoomLayout.create(
        walls, (5, 8), (4, 5), 1, [(4, 6)], [(3, 3), (3, 6)], [(4, 4)] * 2
    )
    s = task.reset_to(layout)
    step = jax.jit(task.step)
    s = step(s, 2)
    assert tuple(np.asarray(s.pos)) == (4, 5) and not bool(s.door_open[0])
    s = step(s, mr.TOGGLE)
    assert bool(s.door_open[0])
    s = step(s, 2)
    assert tuple(np.asarray(s.pos)) == (4, 6)
    s = step(s, 2)
    assert tuple(np.asarray(s.pos)) == (4, 7)
    s = step(step(s, 0), 0)  # face north, towards the doorway
    s = step(s, mr.TOGGLE)
    assert not bool(s.door_open[0])
    s = step(s, 2)
    assert tuple(np.asarray(s.pos)) == (4, 7), "closed again"
    assert task.tabular_index(s) == ((7 * 25 + 4) * 4 + 3) * 2 + 0


# ---------------------------------------------------------------------------------------
# Generator: marginals against MiniGrid's, invariants, the bounded sampler
# ---------------------------------------------------------------------------------------


def minigrid_boards(name: str, n: int) -> list[mr.MultiRoomLayout]:
    env = minigrid_env(name)
    out = []
    for s in range(n):
        env.reset(seed=s)
        out.append(mr.MultiRoomLayout.from_minigrid(env))
    return stack(out)


_CACHE: dict[tuple[str, int], mr.MultiRoomLayout] = {}


def minigrid_cached(name: str, n: int):
    if (name, n) not in _CACHE:
        _CACHE[(name, n)] = minigrid_boards(name, n)
    return _CACHE[(name, n)]


def jax_boards(name: str, n: int, seed: int = 2024, max_room_size: int | None = None):
    """``n`` boards of the JAX sampler (every draw must succeed); ``max_room_size`` overrides
    the task's (a mutant)."""
    task = envs.make(name)
    size = task.max_room_size if max_room_size is None else max_room_size
    draw = lambda k: mr.draw_multiroom_with_status(k, task.num_rooms, size)  # noqa: E731
    keys = jax.random.split(jax.random.key(seed), n)
    boards, _, ok = jax.tree.map(np.asarray, jax.jit(jax.vmap(draw))(keys))
    assert ok.all(), f"{name}: {int((~ok).sum())} failed draws"
    return boards


def exit_walls(b) -> tuple[np.ndarray, np.ndarray]:
    """``(n, D)`` wall of room ``k`` holding door ``k`` (0 E, 1 S, 2 W, 3 N) and the door's
    offset along that wall."""
    top, size, doors = b.room_top[:, :-1], b.room_size[:, :-1], b.doors
    rel = doors - top
    wall = np.select(
        [rel[..., 0] == size[..., 0] - 1, rel[..., 1] == size[..., 1] - 1, rel[..., 0] == 0],
        [0, 1, 2],
        default=3,
    )
    along = np.where((wall == 0) | (wall == 2), rel[..., 1], rel[..., 0])
    return wall, along


def invariants(b) -> None:
    """Every board: N rooms that do not overlap (consecutive ones share a wall line), doors
    at non-corner cells of both walls, MiniGrid's bounds, agent in room 0's interior, goal in
    the last room's, the goal reachable, walls exactly the room borders minus the doors."""
    top, size, doors = b.room_top, b.room_size, b.doors
    n, n_rooms = top.shape[:2]
    lo, hi = top, top + size - 1  # inclusive corners
    assert (size >= 4).all() and (lo >= 0).all()
    assert (hi[..., 0] <= 24).all() and (hi[..., 1] <= 23).all(), "MiniGrid's bounds"
    for i in range(n_rooms):
        for j in range(i + 2, n_rooms):
            apart = (hi[:, i] < lo[:, j]) | (hi[:, j] < lo[:, i])
            assert apart.any(-1).all(), f"rooms {i} and {j} overlap"
    wall, along = exit_walls(b)
    for k in range(n_rooms - 1):
        for room in (k, k + 1):
            rel = doors[:, k] - top[:, room]
            on_edge = (rel == 0) | (rel == size[:, room] - 1)
            assert (on_edge.sum(-1) == 1).all(), f"door {k} is on one wall of room {room}"
            assert ((rel >= 0) & (rel <= size[:, room] - 1)).all()
    assert (wall[:, 1:] != (wall[:, :-1] + 2) % 4).all(), "no exit through the entry wall"
    assert (wall[:, 0] != 2).all(), "room 0's entry wall is the west one"
    for pos, room in ((b.start_pos, 0), (b.goal, n_rooms - 1)):
        assert ((pos > top[:, room]) & (pos < top[:, room] + size[:, room] - 1)).all()
    assert ((b.start_dir >= 0) & (b.start_dir < 4)).all()
    reach = np.asarray(jax.jit(jax.vmap(gw.reachable_cells))(b))
    gx, gy = b.goal[:, 0], b.goal[:, 1]
    assert reach[np.arange(n), gy, gx].all(), "every board is solvable"
    ys, xs = np.mgrid[:25, :25]
    expect = np.zeros((n, 25, 25), bool)
    for r in range(n_rooms):
        x0, y0 = lo[:, r, 0, None, None], lo[:, r, 1, None, None]
        x1, y1 = hi[:, r, 0, None, None], hi[:, r, 1, None, None]
        inside = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
        expect |= inside & ((xs == x0) | (xs == x1) | (ys == y0) | (ys == y1))
    for k in range(n_rooms - 1):
        expect[np.arange(n), doors[:, k, 1], doors[:, k, 0]] = False
    np.testing.assert_array_equal(b.walls, expect)


def features(b) -> dict[str, np.ndarray]:
    """Per-board categorical features: room 0's corner (x, y), each room's (w, h), each
    door's wall and offset and cell (x, y), the chain's bounding box, the number of wall
    cells, the agent's and the goal's cell within their rooms, the start direction."""
    invariants(b)
    top, size = b.room_top, b.room_size
    n_rooms = top.shape[1]
    f = {"top0_x": top[:, 0, 0], "top0_y": top[:, 0, 1]}
    for k in range(n_rooms):
        f[f"size_{k}"] = size[:, k, 0] * 100 + size[:, k, 1]
    wall, along = exit_walls(b)
    for k in range(n_rooms - 1):
        f[f"exit_wall_{k}"] = wall[:, k]
        f[f"exit_along_{k}"] = along[:, k]
        f[f"door_x_{k}"] = b.doors[:, k, 0]
        f[f"door_y_{k}"] = b.doors[:, k, 1]
    f["extent_x"] = (top[..., 0] + size[..., 0]).max(1) - top[..., 0].min(1)
    f["extent_y"] = (top[..., 1] + size[..., 1]).max(1) - top[..., 1].min(1)
    f["n_walls"] = b.walls.reshape(len(b.walls), -1).sum(1)
    agent = b.start_pos - top[:, 0]
    goal = b.goal - top[:, -1]
    f["agent_in_room"] = agent[:, 0] * 100 + agent[:, 1]
    f["goal_in_room"] = goal[:, 0] * 100 + goal[:, 1]
    f["dir"] = b.start_dir
    return f


def compare(ref, got) -> dict[str, float]:
    fr, fg = features(ref), features(got)
    return bonferroni_failures({k: homogeneity_pvalue(fr[k], fg[k]) for k in fr})


# default-tier sample sizes: MiniGrid's N6 sampler takes ~2 ms a board
N_BOARDS = {TASKS[0]: 3000, TASKS[1]: 1500, TASKS[2]: 1500, TASKS[3]: 1500}


@pytest.mark.parametrize("name", TASKS)
def test_generator_distribution(name):
    n = N_BOARDS[name]
    failures = compare(minigrid_cached(name, n), jax_boards(name, n))
    assert not failures, f"{name}: marginals differ from MiniGrid's: {failures}"


@pytest.mark.slow
@pytest.mark.parametrize("name", TASKS)
def test_generator_distribution_large(name):
    failures = compare(minigrid_cached(name, 10000), jax_boards(name, 10000, seed=7))
    assert not failures, f"{name}: marginals differ from MiniGrid's: {failures}"


def test_minigrid_against_itself_passes():
    """Sanity of the procedure: two disjoint MiniGrid samples are not told apart."""
    name = TASKS[3]
    ref = minigrid_cached(name, N_BOARDS[name])
    half = N_BOARDS[name] // 2
    a = jax.tree.map(lambda x: x[:half], ref)
    b = jax.tree.map(lambda x: x[half:], ref)
    assert not compare(a, b)


# --- mutants: the procedure has power against small mistakes ----------------------------


def test_rejects_room_sizes_one_short():
    """N6 rooms drawn with sides ``U{4..9}`` instead of ``U{4..10}``."""
    name = TASKS[3]
    n = N_BOARDS[name]
    got = jax_boards(name, n, seed=3, max_room_size=9)
    failures = compare(minigrid_cached(name, n), got)
    assert any(k.startswith("size_") for k in failures)


def test_rejects_fewer_tries_per_room(monkeypatch):
    """Room ``k`` gets 2 attempts at its successor instead of MiniGrid's 8."""
    name = TASKS[3]
    n = N_BOARDS[name]
    monkeypatch.setattr(mr, "TRIES_PER_ROOM", 2)
    failures = compare(minigrid_cached(name, n), jax_boards(name, n, seed=5))
    assert failures


def sampler_outcomes(name: str, n: int, seed: int):
    task = envs.make(name)
    draw = jax.jit(
        jax.vmap(lambda k: mr.draw_multiroom_with_status(k, task.num_rooms, task.max_room_size))
    )
    _, attempts, ok = draw(jax.random.split(jax.random.key(seed), n))
    return np.asarray(attempts), np.asarray(ok)


@pytest.mark.parametrize("name", [TASKS[1], TASKS[3]])
def test_sampler_never_fails(name):
    """The bounded rejection loop completes a chain on every one of 20000 keys, far below
    its bound (the six-room tasks need the most attempts; the distribution tests check the
    others' draws too)."""
    attempts, ok = sampler_outcomes(name, 20000, seed=11)
    assert ok.all(), f"{name}: {int((~ok).sum())} failed draws"
    assert attempts.max() < mr.MAX_ATTEMPTS // 4


@pytest.mark.slow
@pytest.mark.parametrize("name", TASKS)
def test_sampler_never_fails_many_keys(name):
    attempts, ok = sampler_outcomes(name, 200000, seed=12)
    assert ok.all(), f"{name}: {int((~ok).sum())} failed draws"
    assert attempts.max() < mr.MAX_ATTEMPTS // 4


# ---------------------------------------------------------------------------------------
# Reachability, tabular index, transformations, static facts, options
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", [TASKS[0], TASKS[3]])
def test_reachable_is_every_room(name):
    """Reachable (doors can be opened, the goal tile ends the episode) = a breadth-first
    search with door cells passable: every door and every room but the last in full, the
    last room up to the cells only the goal tile leads to, nothing outside the rooms."""
    task = envs.make(name)
    n = 200
    b = jax_boards(name, n, seed=9)
    got = np.asarray(jax.vmap(task.reachable)(b))
    ys, xs = np.mgrid[:25, :25]
    cut_off = 0
    for i in range(n):
        layout = jax.tree.map(lambda x, i=i: x[i], b)
        np.testing.assert_array_equal(got[i], reachable_reference(layout))
        rooms = []
        for (x0, y0), (w, h) in zip(b.room_top[i], b.room_size[i]):
            rooms.append((xs > x0) & (xs < x0 + w - 1) & (ys > y0) & (ys < y0 + h - 1))
        doors = np.zeros((25, 25), bool)
        doors[b.doors[i, :, 1], b.doors[i, :, 0]] = True
        assert (got[i] >= np.any(rooms[:-1], 0) | doors).all()
        assert (got[i] <= np.any(rooms, 0) | doors).all()
        cut_off += int((rooms[-1] & ~got[i]).any())
    if name == TASKS[0]:  # 2×2 rooms: a goal beside the door hides the rest of the room
        assert cut_off > 0
    fixed = envs.make(name, layout=jax.tree.map(lambda x: x[0], b))
    np.testing.assert_array_equal(fixed.reachable_mask, got[0])


def test_tabular_index_is_a_bijection():
    task = envs.make("MiniGrid-MultiRoom-N4-S5-v1")
    s = task.reset(jax.random.key(0))
    n = task.n_tabular_states()
    assert n == 625 * 4 * 8
    cells = np.arange(625)
    pos = np.stack([cells % 25, cells // 25], -1)
    grid = np.stack(np.meshgrid(cells, np.arange(4), np.arange(8), indexing="ij"), -1).reshape(
        -1, 3
    )
    bits = (grid[:, 2:3] >> np.arange(3)) & 1
    batch = s.replace(
        pos=jnp.asarray(pos[grid[:, 0]]),
        dir=jnp.asarray(grid[:, 1]),
        door_open=jnp.asarray(bits.astype(bool)),
    )
    idx = np.asarray(task.tabular_index(batch))
    assert sorted(idx) == list(range(n))
    np.testing.assert_array_equal(idx // task.states_per_cell(), grid[:, 0])
    back = task.from_tabular_index(s, jnp.asarray(idx))
    for k in ("pos", "dir", "door_open"):
        np.testing.assert_array_equal(np.asarray(getattr(back, k)), np.asarray(getattr(batch, k)))
    no_dir = np.asarray(task.tabular_index(batch, n_dirs=1))
    assert set(no_dir) == set(range(task.n_tabular_states(1)))
    np.testing.assert_array_equal(no_dir // task.states_per_cell(1), grid[:, 0])
    back = task.from_tabular_index(s, jnp.asarray(no_dir), n_dirs=1)
    np.testing.assert_array_equal(np.asarray(back.pos), pos[grid[:, 0]])
    np.testing.assert_array_equal(np.asarray(back.door_open), bits.astype(bool))


@pytest.mark.parametrize("name", [TASKS[0], TASKS[2]])
def test_tabular_state_is_markov(name):
    """The transition table over :meth:`tabular_index` states (left, right, forward, toggle)
    predicts every step of random episodes, and a breadth-first search over it reaches the
    goal cell from the start; over ``(cell, dir)`` with the doors closed it does not."""
    task = envs.make(name)
    acts = jnp.array([0, 1, 2, mr.TOGGLE])
    layout = task.draw_layout(jax.random.key(4))
    s0 = task.reset_to(layout)

    @jax.jit
    def table(idx):
        def one(i):
            s = task.from_tabular_index(s0, i)
            return jax.vmap(lambda a: task.tabular_index(task.step(s, a)))(acts)

        return jax.vmap(one)(idx)

    trans = np.asarray(table(jnp.arange(task.n_tabular_states())))

    @jax.jit
    def episodes(keys):
        def one(key):
            a = jax.random.randint(key, (300,), 0, 4)

            def body(s, a_t):
                s2 = task.step(s, acts[a_t])
                return s2, task.tabular_index(s2)

            _, idx = jax.lax.scan(body, s0, a)
            return a, jnp.concatenate([task.tabular_index(s0)[None], idx])

        return jax.vmap(one)(keys)

    a, idx = map(np.asarray, episodes(jax.random.split(jax.random.key(5), 64)))
    np.testing.assert_array_equal(trans[idx[:, :-1], a], idx[:, 1:])
    assert (idx & 1).any(), "doors were opened"

    def goal_reached(trans):
        seen = np.zeros(len(trans), bool)
        frontier = np.array([int(task.tabular_index(s0))])
        seen[frontier] = True
        while len(frontier):
            nxt = np.unique(trans[frontier].ravel())
            frontier = nxt[~seen[nxt]]
            seen[frontier] = True
        cells = np.flatnonzero(seen) // task.states_per_cell()
        return int(task.cell_index(layout.goal)) in set(cells)

    assert goal_reached(trans)
    closed = trans[:, :3][:: 2**task.n_doors] >> task.n_doors  # doors closed, no toggle
    assert not goal_reached_cells(closed, task, s0, layout)


def goal_reached_cells(trans, task, s0, layout) -> bool:
    """Breadth-first search over a ``(cell, dir)`` table from the start."""
    start = int(task.cell_index(s0.pos)) * 4 + int(s0.dir)
    seen = {start}
    frontier = [start]
    while frontier:
        frontier = [int(t) for f in frontier for t in trans[f] if int(t) not in seen]
        seen.update(frontier)
    return int(task.cell_index(layout.goal)) in {s // 4 for s in seen}


def test_render_ascii():
    task = envs.make(TASKS[0])
    s = task.reset_to(jax.tree.map(np.asarray, task.draw_layout(jax.random.key(0))))
    text = mr.render_ascii(s.layout)
    assert text.count("D") == 1 and text.count("G") == 1
    assert text.count("#") == int(np.asarray(s.layout.walls).sum())
    rows = text.split("\n")
    (x, y), (sx, sy) = np.asarray(s.layout.doors[0]), np.asarray(s.layout.start_pos)
    assert rows[y][x] == "D" and rows[sy][sx] == ">v<^"[int(s.layout.start_dir)]
    opened = mr.render_ascii(s.layout, door_open=[True])
    assert opened.count("D") == 0 and opened.split("\n")[y][x] == "/"


def test_jit_compiles_once():
    task = envs.make("MiniGrid-MultiRoom-N2-S4-v0")
    traces = {"reset": 0, "step": 0}

    def reset(key):
        traces["reset"] += 1
        return task.reset(key)

    def step(state, action):
        traces["step"] += 1
        return task.step(state, action)

    reset_j, step_j = jax.jit(reset), jax.jit(step)
    key = jax.random.key(0)
    for _ in range(4):
        key, k_reset, k_act = jax.random.split(key, 3)
        s = reset_j(k_reset)
        for a in (5, 2, 0):
            s = step_j(s, a)
    assert traces == {"reset": 1, "step": 1}


@pytest.mark.parametrize("name", [TASKS[0], TASKS[3]])
def test_vmap_equals_loop(name):
    task = envs.make(name)
    keys = jax.random.split(jax.random.key(7), 256)
    actions = jax.random.randint(jax.random.key(8), (256,), 0, 7)
    vreset = jax.jit(jax.vmap(task.reset))
    states = vreset(keys)
    stepped = jax.jit(jax.vmap(task.step))(states, actions)
    reset_j, step_j = jax.jit(task.reset), jax.jit(task.step)
    for i in (0, 1, 255):
        one = reset_j(keys[i])
        one_stepped = step_j(one, actions[i])
        for batch, single in ((states, one), (stepped, one_stepped)):
            for a, b in zip(jax.tree.leaves(batch), jax.tree.leaves(single)):
                np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b))
    walls = np.asarray(states.layout.walls)
    assert len({w.tobytes() for w in walls}) > 200
    again = vreset(keys)
    for a, b in zip(jax.tree.leaves(states), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_static_facts():
    for name in TASKS:
        task = envs.make(name)
        env = gym.make(name).unwrapped
        assert (task.width, task.height) == (env.width, env.height) == (25, 25)
        assert task.max_steps == env.max_steps
        assert task.num_rooms == env.maxNumRooms == env.minNumRooms
        assert task.max_room_size == env.maxRoomSize
        assert task.n_cells == 625 and task.n_actions == env.action_space.n == 7
        assert task.name == name and task.n_doors == task.num_rooms - 1
        assert isinstance(task, gw.GridTask)
    assert set(TASKS) <= set(envs.registered())


def test_checked_task_and_gym_adapter():
    """The shared wrappers take the task: ``envs.make(checked=True)`` refuses a bad action,
    ``GymAdapter`` steps it like MiniGrid (toggle, then forward through the door)."""
    from envs.gym_adapter import GymAdapter

    name = TASKS[0]
    checked = envs.make(name, checked=True)
    s = checked.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="integer"):
        checked.step(s, 2.5)
    env = minigrid_env(name)
    env.reset(seed=3)
    layout = mr.MultiRoomLayout.from_minigrid(env)
    acts = with_toggles(layout, shortest_path(layout, tuple(np.asarray(layout.goal))))
    adapter = GymAdapter(envs.make(name))
    adapter.reset(options={"layout": layout})
    for a in acts:
        obs, r, term, trunc, _ = adapter.step(a)
        _, r_ref, term_ref, trunc_ref, _ = env.step(a)
        assert tuple(obs) == (*env.agent_pos, env.agent_dir)
        assert (r, term, trunc) == pytest.approx((r_ref, term_ref, trunc_ref))
    assert term and r > 0


def test_bad_options_raise():
    with pytest.raises(ValueError, match="unknown options"):
        envs.make("MiniGrid-MultiRoom-N6-v0", colour="red")
    with pytest.raises(ValueError, match="contradicts"):
        envs.make("MiniGrid-MultiRoom-N6-v0", num_rooms=3)
    with pytest.raises(ValueError, match="max_room_size"):
        mr.make_multiroom(3, max_room_size=3)
    with pytest.raises(ValueError, match="num_rooms"):
        mr.make_multiroom(1)
    with pytest.raises(ValueError, match="max_steps"):
        mr.make_multiroom(2, 4, max_steps=0)
    with pytest.raises(ValueError, match="layout must be"):
        mr.make_multiroom(2, 4, layout=gw.FOUR_ROOMS_PAPER)
    six = jax.tree.map(np.asarray, envs.make(TASKS[3]).draw_layout(jax.random.key(0)))
    with pytest.raises(ValueError, match="2 rooms and 1 doors"):
        envs.make(TASKS[0], layout=six)


# ---------------------------------------------------------------------------------------
# The IMGEP loop runs on the task
# ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_tiny_training_run_pe_on_and_off():
    """``pe_jax`` builds a config for the task and trains both arms in one program."""
    import pe_jax

    name = "MiniGrid-MultiRoom-N2-S4-v0"
    cfg = pe_jax.config(name, total_steps=600, eval_every=300)
    run = jax.jit(jax.vmap(lambda pe, k: pe_jax.train(cfg.replace(post_explore=pe), k)))
    _, m = run(jnp.array([0.0, 1.0]), jax.random.split(jax.random.key(0), 2))
    assert np.asarray(m["env_steps"]).shape == (2, 2)
    assert (np.asarray(m["final_env_steps"]) >= 600).all()
    assert np.isfinite(np.asarray(m["success"])).all()
    layout = envs.make(name).draw_layout(jax.random.key(0))  # layout_seed 0
    reach = np.asarray(envs.make(name).reachable(layout)).reshape(-1)
    visits = np.asarray(m["final_visit_counts"])
    assert (visits[:, ~reach] == 0).all() and (visits.sum(1) > 0).all()
