"""envs.gridworld against MiniGrid itself: transition parity by state injection, fixed
layouts, invariants, and the jit / vmap transformations.

Parity: for many MiniGrid boards (``reset(seed=s)``), the board is captured with
``Layout.from_minigrid`` and injected into the JAX task; the same action sequence (all 7
actions, longer than ``max_steps``) is replayed in both and ``pos, dir, reward, terminated,
truncated`` are compared at every step. The sequences mix uniform random actions, forward-heavy
walks (walls, lava), and shortest paths to the goal or to a lava tile padded with no-ops so that
some arrive exactly on the last step (``terminated`` and ``truncated`` both true); every
sequence goes on after the episode ended (MiniGrid keeps stepping, so must the task).
"""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import jax
import jax.numpy as jnp
import minigrid  # noqa: F401  (registers the MiniGrid ids)
import numpy as np
import pytest

import envs
from envs import gridworld as gw

PAPER_TASKS = ["MiniGrid-FourRooms-v0", "MiniGrid-LavaGapS7-v0", "MiniGrid-LavaCrossingS9N1-v0"]
OTHER_TASKS = [
    "MiniGrid-LavaGapS5-v0",
    "MiniGrid-LavaGapS6-v0",
    "MiniGrid-LavaCrossingS9N2-v0",
    "MiniGrid-LavaCrossingS9N3-v0",
    "MiniGrid-LavaCrossingS11N5-v0",
    "MiniGrid-SimpleCrossingS9N1-v0",
    "MiniGrid-SimpleCrossingS9N2-v0",
    "MiniGrid-SimpleCrossingS9N3-v0",
    "MiniGrid-SimpleCrossingS11N5-v0",
]
EXTRA_STEPS = 25  # every sequence runs this many steps past max_steps


def minigrid_env(name: str):
    """The unwrapped MiniGrid env, its observation turned off (it does not affect dynamics)."""
    env = gym.make(name).unwrapped
    env.gen_obs = lambda: None
    return env


def stack(layouts):
    return jax.tree.map(lambda *xs: np.stack(xs), *layouts)


# ---------------------------------------------------------------------------------------
# Reference helpers (NumPy)
# ---------------------------------------------------------------------------------------


def shortest_path(layout: gw.Layout, target) -> list[int] | None:
    """Shortest action sequence (0 left, 1 right, 2 forward) from the start that steps onto
    ``target`` (x, y); BFS over (x, y, dir), never passing through lava or the goal."""
    walls, lava = np.asarray(layout.walls), np.asarray(layout.lava)
    goal = tuple(np.asarray(layout.goal))
    start = (*map(int, np.asarray(layout.start_pos)), int(layout.start_dir))
    prev = {start: None}
    queue = deque([start])
    while queue:
        s = queue.popleft()
        x, y, d = s
        for a in (0, 1, 2):
            if a == 0:
                n = (x, y, (d - 1) % 4)
            elif a == 1:
                n = (x, y, (d + 1) % 4)
            else:
                dx, dy = gw.DIR_VEC[d]
                fx, fy = x + dx, y + dy
                if walls[fy, fx]:
                    continue
                if (fx, fy) == tuple(target):
                    acts = [2]
                    while prev[s] is not None:
                        s, a_prev = prev[s]
                        acts.append(a_prev)
                    return acts[::-1]
                if lava[fy, fx] or (fx, fy) == goal:
                    continue
                n = (fx, fy, d)
            if n not in prev:
                prev[n] = (s, a)
                queue.append(n)
    return None


def action_sequence(rng: np.random.Generator, kind: int, layout, max_steps: int) -> np.ndarray:
    """One test sequence of length ``max_steps + EXTRA_STEPS`` (see the module docstring)."""
    n = max_steps + EXTRA_STEPS
    uniform = rng.integers(0, 7, size=n)
    if kind == 0:
        return uniform
    if kind == 1:  # forward-heavy walk: runs into walls and lava
        return rng.choice(7, size=n, p=[0.15, 0.15, 0.6, 0.025, 0.025, 0.025, 0.025])
    # kinds 2, 3: reach the goal (2: exactly on the last step, 3: early); 4: reach lava
    lava_cells = np.argwhere(np.asarray(layout.lava))
    if kind == 4 and len(lava_cells):
        y, x = lava_cells[rng.integers(len(lava_cells))]
        target = (x, y)
    else:
        target = tuple(np.asarray(layout.goal))
    path = shortest_path(layout, target)
    if path is None or len(path) > max_steps:
        return uniform
    n_pad = max_steps - len(path) if kind == 2 else int(rng.integers(0, 10))
    # no-ops (3..6) inserted at random places before the final forward
    head = np.asarray(path[:-1], dtype=np.int64)
    total = len(head) + n_pad
    pad = np.zeros(total, bool)
    pad[rng.choice(total, size=n_pad, replace=False)] = True
    seq = np.empty(total, dtype=np.int64)
    seq[pad] = rng.integers(3, 7, size=n_pad)
    seq[~pad] = head
    seq = np.concatenate([seq, [2]])
    return np.concatenate([seq, uniform[: n - len(seq)]])


def replay_minigrid(env, actions, absolute: bool = False):
    """Replay ``actions`` in MiniGrid (``absolute``: inject ``dir = a`` then forward)."""
    out = {k: [] for k in ("pos", "dir", "reward", "terminated", "truncated")}
    for a in actions:
        if absolute:
            env.agent_dir = int(a)
            a = 2
        _, r, term, trunc, _ = env.step(int(a))
        out["pos"].append(np.asarray(env.agent_pos))
        out["dir"].append(env.agent_dir)
        out["reward"].append(r)
        out["terminated"].append(term)
        out["truncated"].append(trunc)
    return {k: np.asarray(v) for k, v in out.items()}


def replay_jax(task, layouts, actions, absolute: bool = False):
    """Replay ``actions (B, T)`` on the batch of ``layouts`` in one jitted scan."""
    step = task.step_absolute if absolute else task.step

    def one(layout, acts):
        def body(s, a):
            s = step(s, a)
            return s, (s.pos, s.dir, s.reward, s.terminated, s.truncated)

        _, ys = jax.lax.scan(body, task.reset_to(layout), acts)
        return ys

    ys = jax.jit(jax.vmap(one))(layouts, jnp.asarray(actions, jnp.int32))
    return dict(zip(("pos", "dir", "reward", "terminated", "truncated"), map(np.asarray, ys)))


def run_parity(name: str, n_boards: int, seed0: int = 0, absolute: bool = False):
    """Inject ``n_boards`` MiniGrid boards, replay sequences, compare every step."""
    env = minigrid_env(name)
    task = envs.make(name)
    rng = np.random.default_rng(seed0 + 12345)
    layouts, actions, refs = [], [], []
    for b in range(n_boards):
        env.reset(seed=seed0 + b)
        layout = gw.Layout.from_minigrid(env)
        if absolute:
            acts = rng.integers(0, 4, size=task.max_steps + EXTRA_STEPS)
        else:
            acts = action_sequence(rng, b % 5, layout, task.max_steps)
        layouts.append(layout)
        actions.append(acts)
        refs.append(replay_minigrid(env, acts, absolute))
    got = replay_jax(task, stack(layouts), np.stack(actions), absolute)
    ref = {k: np.stack([r[k] for r in refs]) for k in refs[0]}
    for k in ("pos", "dir", "terminated", "truncated"):
        bad = np.argwhere(np.any(got[k] != ref[k], axis=-1) if k == "pos" else got[k] != ref[k])
        assert len(bad) == 0, f"{name}: {k} differs first at (board, step) {tuple(bad[0])}"
    np.testing.assert_allclose(got["reward"], ref["reward"], rtol=0, atol=1e-6)
    return ref, np.stack(actions)


# ---------------------------------------------------------------------------------------
# Transition parity
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_transition_parity_paper_tasks(name):
    ref, actions = run_parity(name, n_boards=200)
    # the sequences did cover the edge cases
    fwd_blocked = (actions[:, 1:] == 2) & np.all(ref["pos"][:, 1:] == ref["pos"][:, :-1], -1)
    assert fwd_blocked.sum() > 100, "forward into walls"
    both = ref["terminated"] & ref["truncated"]
    assert both.sum() >= 20, "goal reached on the last step"
    goal_hits = ref["reward"] > 0
    assert goal_hits.sum() >= 40
    if "Lava" in name:
        assert (ref["terminated"] & (ref["reward"] == 0)).sum() >= 40, "lava entries"
    # stepping goes on after termination: the agent leaves the goal tile in some episodes
    first = np.argmax(ref["terminated"], axis=1)
    ended = ref["terminated"].any(axis=1)
    moved_after = [
        np.any(np.any(ref["pos"][b, first[b] + 1 :] != ref["pos"][b, first[b]], -1))
        for b in np.flatnonzero(ended)
    ]
    assert sum(moved_after) > 10


@pytest.mark.parametrize("name", OTHER_TASKS)
def test_transition_parity_other_variants(name):
    run_parity(name, n_boards=40, seed0=1000)


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_TASKS + OTHER_TASKS)
def test_transition_parity_many_boards(name):
    run_parity(name, n_boards=1000, seed0=5000)


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_step_absolute_parity(name):
    """step_absolute(s, m) = MiniGrid with ``agent_dir <- m`` injected, then forward."""
    run_parity(name, n_boards=40, seed0=300, absolute=True)


def test_reward_formula_on_last_step():
    """Goal entered on step ``max_steps``: reward ``1 - 0.9`` and both flags true."""
    env = minigrid_env("MiniGrid-LavaGapS5-v0")
    env.reset(seed=0)
    layout = gw.Layout.from_minigrid(env)
    task = envs.make("MiniGrid-LavaGapS5-v0", layout=layout)
    path = shortest_path(layout, tuple(np.asarray(layout.goal)))
    acts = [6] * (task.max_steps - len(path)) + path
    s, step = task.reset(None), jax.jit(task.step)
    for a in acts:
        s = step(s, a)
    assert bool(s.terminated) and bool(s.truncated)
    assert int(s.step_count) == task.max_steps
    np.testing.assert_allclose(float(s.reward), 0.1, atol=1e-6)


# ---------------------------------------------------------------------------------------
# Fixed layouts
# ---------------------------------------------------------------------------------------


def test_four_rooms_paper_layout_is_minigrid_seed_11():
    env = minigrid_env("MiniGrid-FourRooms-v0")
    env.reset(seed=11)
    ref = gw.Layout.from_minigrid(env)
    for a, b in zip(jax.tree.leaves(gw.FOUR_ROOMS_PAPER), jax.tree.leaves(ref)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    walls = np.asarray(ref.walls)
    assert (~walls).sum() == 260
    doors = {(9, y) for y in range(1, 18) if not walls[y, 9]}
    doors |= {(x, 9) for x in range(1, 18) if not walls[9, x]}
    assert doors == {(2, 9), (9, 2), (9, 13), (16, 9)}
    assert tuple(np.asarray(ref.start_pos)) == (11, 11) and int(ref.start_dir) == 2
    assert tuple(np.asarray(ref.goal)) == (2, 7)
    task = envs.make("MiniGrid-FourRooms-v0", layout="paper")
    s = task.reset(jax.random.key(0))
    assert tuple(np.asarray(s.pos)) == (11, 11) and int(s.dir) == 2
    # every open cell is reachable on this board (goal included), and nothing else
    np.testing.assert_array_equal(task.reachable_mask, ~walls)


def test_fixed_layout_resets_identically_and_drawn_ones_differ():
    task = envs.make("MiniGrid-LavaCrossingS9N1-v0")
    layout = task.draw_layout(jax.random.key(1))
    fixed = envs.make("MiniGrid-LavaCrossingS9N1-v0", layout=layout)
    keys = jax.random.split(jax.random.key(2), 8)
    states = jax.jit(jax.vmap(fixed.reset))(keys)
    assert np.all(np.asarray(states.layout.lava) == np.asarray(layout.lava)[None])
    drawn = jax.jit(jax.vmap(task.reset))(keys)
    assert len({l.tobytes() for l in np.asarray(drawn.layout.lava)}) > 1


def test_bad_options_raise():
    with pytest.raises(ValueError, match="unknown options"):
        envs.make("MiniGrid-FourRooms-v0", colour="red")
    with pytest.raises(ValueError, match="named layout"):
        envs.make("MiniGrid-FourRooms-v0", layout="nope")
    with pytest.raises(ValueError, match="shape"):
        envs.make("MiniGrid-LavaGapS7-v0", layout=gw.FOUR_ROOMS_PAPER)
    with pytest.raises(ValueError, match="num_crossings"):
        gw.make_crossing(9, 7, lava=True)


# ---------------------------------------------------------------------------------------
# Reachability (against a NumPy BFS on MiniGrid's own boards)
# ---------------------------------------------------------------------------------------


def reachable_reference(layout) -> np.ndarray:
    walls, lava = np.asarray(layout.walls), np.asarray(layout.lava)
    goal = tuple(np.asarray(layout.goal))
    start = tuple(map(int, np.asarray(layout.start_pos)))
    seen = {start}
    queue = deque([start])
    while queue:
        x, y = queue.popleft()
        if lava[y, x] or (x, y) == goal:
            continue
        for dx, dy in gw.DIR_VEC:
            n = (x + dx, y + dy)
            if not walls[n[1], n[0]] and n not in seen:
                seen.add(n)
                queue.append(n)
    out = np.zeros_like(walls)
    for x, y in seen:
        out[y, x] = True
    return out


@pytest.mark.parametrize(
    "name", ["MiniGrid-FourRooms-v0", "MiniGrid-LavaGapS7-v0", "MiniGrid-LavaCrossingS9N3-v0"]
)
def test_reachable_matches_bfs(name):
    env = minigrid_env(name)
    task = envs.make(name)
    layouts = []
    for s in range(30):
        env.reset(seed=s)
        layouts.append(gw.Layout.from_minigrid(env))
    got = np.asarray(jax.jit(jax.vmap(task.reachable))(stack(layouts)))
    for g, layout in zip(got, layouts):
        ref = reachable_reference(layout)
        np.testing.assert_array_equal(g, ref)
        gx, gy = np.asarray(layout.goal)
        assert ref[gy, gx]  # MiniGrid's boards are solvable


def test_reachable_blocked_board():
    """A lava wall without a gap: the goal side is unreachable, the lava column reachable."""
    walls = gw._border_walls(7, 7)
    lava = np.zeros((7, 7), bool)
    lava[1:6, 3] = True
    layout = gw.Layout.create(walls, lava, (5, 5), (1, 1), 0)
    got = np.asarray(gw.reachable_cells(layout))
    assert got[1:6, 1:4].all() and not got[:, 4:].any()


# ---------------------------------------------------------------------------------------
# Transformations
# ---------------------------------------------------------------------------------------


def test_jit_compiles_once():
    task = envs.make("MiniGrid-LavaGapS7-v0")
    traces = {"reset": 0, "step": 0}

    def reset(key):
        traces["reset"] += 1
        return task.reset(key)

    def step(state, action):
        traces["step"] += 1
        return task.step(state, action)

    reset_j, step_j = jax.jit(reset), jax.jit(step)
    key = jax.random.key(0)
    for _ in range(5):
        key, k_reset, k_act = jax.random.split(key, 3)
        s = reset_j(k_reset)
        for _ in range(3):
            s = step_j(s, jax.random.randint(k_act, (), 0, 7))
    assert traces == {"reset": 1, "step": 1}


@pytest.mark.parametrize("name", PAPER_TASKS + ["MiniGrid-SimpleCrossingS11N5-v0"])
def test_vmap_equals_loop(name):
    task = envs.make(name)
    keys = jax.random.split(jax.random.key(7), 1024)
    actions = jax.random.randint(jax.random.key(8), (1024,), 0, 7)
    vreset = jax.jit(jax.vmap(task.reset))
    states = vreset(keys)
    stepped = jax.jit(jax.vmap(task.step))(states, actions)
    reset_j, step_j = jax.jit(task.reset), jax.jit(task.step)
    for i in (0, 1, 511, 1023):
        one = reset_j(keys[i])
        one_stepped = step_j(one, actions[i])
        for batch, single in ((states, one), (stepped, one_stepped)):
            for a, b in zip(jax.tree.leaves(batch), jax.tree.leaves(single)):
                np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b))
    # different keys give different boards, the same key the same board
    boards = np.asarray(states.layout.walls) | np.asarray(states.layout.lava)
    assert len({b.tobytes() for b in boards}) > 1
    again = vreset(keys)
    for a, b in zip(jax.tree.leaves(states), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_static_facts():
    for name in PAPER_TASKS + OTHER_TASKS:
        task = envs.make(name)
        env = gym.make(name).unwrapped
        assert (task.width, task.height) == (env.width, env.height)
        assert task.max_steps == env.max_steps
        assert task.n_cells == env.width * env.height
        assert task.n_actions == env.action_space.n == 7
        assert task.name == name
    task = envs.make("MiniGrid-FourRooms-v0")
    np.testing.assert_array_equal(task.cell_index(jnp.array([[3, 2], [0, 18]])), [41, 342])
