"""Plain per-step Python/NumPy baseline of the tabular IMGEP, on the real ``minigrid`` package.

The same algorithm as :mod:`pe_jax.imgep` (PROTOCOL §1–2, same replication assumptions), written
the way a researcher would without JAX: ``gymnasium.make`` for the MiniGrid env, a NumPy
Q-table, Python loops over steps, updates and relabelled goals. It is the speed baseline of
``benchmarks/bench_tabular.py`` and the statistical cross-check of the slow tests (its random
numbers differ from the JAX version's, so runs agree in distribution, not step by step).

The board is injected into MiniGrid: the task's layout (PROTOCOL's FourRooms board, or the
JAX generator's board for ``layout_seed``) is built once as a ``minigrid`` ``Grid`` and every
episode starts by putting the agent on its start cell and direction (MiniGrid's own ``reset``
would draw a new board).

Usage::

    python -m benchmarks.baseline_tabular --task MiniGrid-FourRooms-v0 --steps 20000 --seed 0
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

GO, PE = 1, 2


def _config(config_like: Any):
    """A :class:`pe_jax.config_tabular.TabularConfig` from a config, a dict or a task name."""
    import pe_jax
    from pe_jax.config_tabular import TabularConfig

    if isinstance(config_like, TabularConfig):
        return config_like
    if isinstance(config_like, str):
        return pe_jax.config(config_like)
    kw = dict(config_like)
    return pe_jax.config(kw.pop("task", "MiniGrid-FourRooms-v0"), **kw)


def _layout_np(cfg) -> dict[str, np.ndarray]:
    """The run's board as NumPy arrays (the same board the JAX version uses)."""
    from pe_jax import imgep

    lay = imgep.initial_layout(cfg)
    return {
        "walls": np.asarray(lay.walls),
        "lava": np.asarray(lay.lava),
        "goal": np.asarray(lay.goal),
        "start_pos": np.asarray(lay.start_pos),
        "start_dir": int(lay.start_dir),
    }


def make_env(cfg, board: dict[str, np.ndarray]):
    """``gymnasium.make(task)`` with ``board`` injected; returns ``(env, base)``."""
    import gymnasium as gym
    import minigrid  # noqa: F401  (registers the MiniGrid ids)
    from minigrid.core.grid import Grid
    from minigrid.core.world_object import Goal, Lava, Wall

    env = gym.make(cfg.task)
    env.reset(seed=0)
    base = env.unwrapped
    h, w = board["walls"].shape
    grid = Grid(w, h)
    for y in range(h):
        for x in range(w):
            if board["walls"][y, x]:
                grid.set(x, y, Wall())
            elif board["lava"][y, x]:
                grid.set(x, y, Lava())
    gx, gy = (int(v) for v in board["goal"])
    if gx >= 0:
        grid.set(gx, gy, Goal())
    base.grid = grid
    return env, base


def reachable(board: dict[str, np.ndarray]) -> np.ndarray:
    """``(H, W)`` bool: cells reachable from the start (terminal tiles reachable, not passed)."""
    h, w = board["walls"].shape
    goal = np.zeros((h, w), bool)
    if board["goal"][0] >= 0:
        goal[board["goal"][1], board["goal"][0]] = True
    passable = ~board["walls"] & ~board["lava"] & ~goal
    sx, sy = (int(v) for v in board["start_pos"])
    seen = np.zeros((h, w), bool)
    seen[sy, sx] = True
    stack = [(sx, sy)]
    while stack:
        x, y = stack.pop()
        if not passable[y, x] and (x, y) != (sx, sy):
            continue
        for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            nx, ny = x + dx, y + dy
            if 0 <= nx < w and 0 <= ny < h and not board["walls"][ny, nx] and not seen[ny, nx]:
                seen[ny, nx] = True
                stack.append((nx, ny))
    return seen


class Baseline:
    """One run of the tabular IMGEP on a MiniGrid env (see the module docstring)."""

    def __init__(self, cfg, seed: int):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.board = _layout_np(cfg)
        self.env, self.base = make_env(cfg, self.board)
        h, w = self.board["walls"].shape
        self.w = w
        self.n_cells = h * w
        self.n_dirs = 4 if cfg.actions == "native" else 1
        self.n_actions = 3 if cfg.actions == "native" else 4
        self.q = np.zeros((self.n_cells * self.n_dirs, self.n_cells, self.n_actions), np.float32)
        self.counts = np.zeros(self.n_cells, np.int64)
        self.env_steps = 0
        self.episodes = 0
        self.eps = float(cfg.eps)
        self.alpha = np.float32(cfg.alpha)
        self.gamma = np.float32(cfg.gamma)
        self.tau = float(cfg.tau)
        self.p_pe = float(cfg.p_pe)
        self.her_fraction = float(cfg.her_fraction)
        self.post_explore = float(cfg.post_explore) != 0
        start = self.board["start_pos"]
        self.start_cell = int(start[1]) * w + int(start[0])
        reach = reachable(self.board).reshape(-1)
        reach[self.start_cell] = False
        self.eval_cells = np.flatnonzero(reach)

    # -- environment ---------------------------------------------------------------------
    def reset(self) -> tuple[int, int]:
        """Agent to the start cell and direction of the fixed board; returns ``(cell, dir)``."""
        b = self.base
        b.agent_pos = (int(self.board["start_pos"][0]), int(self.board["start_pos"][1]))
        b.agent_dir = int(self.board["start_dir"])
        b.step_count = 0
        return self.start_cell, b.agent_dir

    def step(self, a: int) -> tuple[int, int, bool]:
        """One env step with agent action ``a``; returns ``(cell, dir, terminated)``."""
        if self.cfg.actions == "absolute":
            self.base.agent_dir = a
            a = 2
        _, _, terminated, _, _ = self.env.step(a)
        x, y = self.base.agent_pos
        return int(y) * self.w + int(x), int(self.base.agent_dir), bool(terminated)

    def sidx(self, cell: int, d: int) -> int:
        """Q-table state index."""
        return cell * 4 + d if self.n_dirs == 4 else cell

    # -- policy --------------------------------------------------------------------------
    def greedy(self, row: np.ndarray) -> int:
        """Greedy action, ties per ``tie_break``."""
        if self.cfg.tie_break == "first":
            return int(np.argmax(row))
        best = np.flatnonzero(row == row.max())
        return int(best[0]) if len(best) == 1 else int(self.rng.choice(best))

    def sample_goal(self) -> int:
        """``g ~ p(g) ∝ (1/n(g))^τ`` over visited cells."""
        cells = np.flatnonzero(self.counts > 0)
        w = self.counts[cells].astype(np.float64) ** (-self.tau)
        return int(self.rng.choice(cells, p=w / w.sum()))

    # -- one episode ---------------------------------------------------------------------
    def rollout(self, goal: int, eps: float, post_explore: bool, limit: int):
        """Go (ε-greedy, until goal / terminal / ``limit``), then post-explore if reached.

        Returns the list of transitions ``(s, a, s', cell', terminal, phase)``."""
        cell, d = self.reset()
        if self.cfg.count_start:
            self.counts[cell] += 1
        s = self.sidx(cell, d)
        traj = []
        go_len = 0
        reached = terminal = False
        while go_len < limit:
            if self.rng.random() < eps:
                a = int(self.rng.integers(self.n_actions))
            else:
                a = self.greedy(self.q[s, max(goal, 0)])
            cell, d, terminal = self.step(a)
            s2 = self.sidx(cell, d)
            self.counts[cell] += 1
            go_len += 1
            traj.append((s, a, s2, cell, terminal, GO))
            s = s2
            if cell == goal:
                reached = True
                break
            if terminal:
                break
        if reached and not terminal and post_explore:
            n_pe = min(math.ceil(self.p_pe * go_len), self.cfg.max_pe_len)
            for _ in range(n_pe):
                a = int(self.rng.integers(self.n_actions))
                cell, d, terminal = self.step(a)
                s2 = self.sidx(cell, d)
                self.counts[cell] += 1
                traj.append((s, a, s2, cell, terminal, PE))
                s = s2
                if terminal:
                    break
        self.env_steps += len(traj)
        return traj

    def sweep(self, traj, goal: int, t_end: int) -> None:
        """One chronological Q-learning sweep for ``goal`` over ``traj[0..t_end]``."""
        q, alpha, gamma = self.q, self.alpha, self.gamma
        for t in range(t_end + 1):
            s, a, s2, cell, terminal, _ = traj[t]
            r = np.float32(1.0) if cell == goal else np.float32(0.0)
            if cell == goal or terminal:
                target = r
            else:
                target = r + gamma * q[s2, goal].max()
            q[s, goal, a] += alpha * (target - q[s, goal, a])

    def relabel(self, traj) -> list[int]:
        """Relabelled step indices: all post-exploration steps first, then go steps."""
        n = len(traj)
        k = int(round(self.her_fraction * n))
        pe = [i for i in range(n) if traj[i][5] == PE]
        go = [i for i in range(n) if traj[i][5] == GO]
        if k <= len(pe):
            return [int(i) for i in self.rng.choice(pe, size=k, replace=False)] if k else []
        extra = self.rng.choice(go, size=k - len(pe), replace=False)
        return pe + [int(i) for i in extra]

    def episode(self) -> None:
        """Algorithm 1's loop body: goal, go, post-explore, update, hindsight."""
        goal = self.sample_goal()
        traj = self.rollout(goal, self.eps, self.post_explore, self.cfg.go_limit)
        go_len = sum(1 for x in traj if x[5] == GO)
        self.sweep(traj, goal, go_len - 1)
        first: dict[int, int] = {}
        for t, x in enumerate(traj):
            first.setdefault(x[3], t)
        seen = set()
        for j in self.relabel(traj):
            g2 = traj[j][3]
            if self.cfg.her_unique:
                if g2 in seen:
                    continue
                seen.add(g2)
            self.sweep(traj, g2, first[g2])
        self.episodes += 1

    def init_goal_space(self) -> None:
        """One uniform random episode of ``go_limit`` steps (no learning)."""
        self.rollout(-1, 1.0, False, self.cfg.go_limit)

    # -- evaluation ----------------------------------------------------------------------
    def evaluate(self) -> float:
        """Fraction of reachable cells (start excluded) the greedy policy reaches in T steps."""
        hits = 0
        for g in self.eval_cells:
            cell, d = self.reset()
            for _ in range(self.cfg.go_limit):
                cell, d, terminal = self.step(self.greedy(self.q[self.sidx(cell, d), g]))
                if cell == g:
                    hits += 1
                    break
                if terminal:
                    break
        return hits / max(len(self.eval_cells), 1)


def _entropy(counts: np.ndarray) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum())


def run(config_like: Any, seed: int = 0) -> dict[str, Any]:
    """Run one seed of the baseline; metrics with the JAX version's per-evaluation keys.

    Args:
      config_like: a ``TabularConfig``, a dict of ``pe_jax.config`` arguments (``task`` plus
        overrides) or a task name.
      seed: NumPy seed.

    Returns:
      ``env_steps``, ``episodes``, ``success``, ``coverage``, ``entropy`` (``(num_evals,)``
      arrays), ``visit_counts`` ``(num_evals, n_cells)``, plus ``train_s`` (seconds spent
      outside evaluation) and ``train_steps`` (env steps taken).
    """
    cfg = _config(config_like)
    b = Baseline(cfg, seed)
    out: dict[str, list] = {
        k: [] for k in ("env_steps", "episodes", "success", "coverage", "entropy", "visit_counts")
    }
    t0 = time.perf_counter()
    train_s = 0.0
    b.init_goal_space()
    for k in range(cfg.num_evals):
        target = (k + 1) * cfg.eval_every
        while b.env_steps < target:
            b.episode()
        train_s += time.perf_counter() - t0
        success = b.evaluate() if cfg.evaluate else float("nan")
        out["env_steps"].append(b.env_steps)
        out["episodes"].append(b.episodes)
        out["success"].append(success)
        out["coverage"].append(int((b.counts > 0).sum()))
        out["entropy"].append(_entropy(b.counts))
        out["visit_counts"].append(b.counts.copy())
        t0 = time.perf_counter()
    res: dict[str, Any] = {k: np.asarray(v) for k, v in out.items()}
    res["train_s"] = train_s
    res["train_steps"] = b.env_steps
    return res


def main() -> None:
    """Command line: run one seed and print the curve."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="MiniGrid-FourRooms-v0")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--eval-every", type=int, default=None)
    ap.add_argument("--eps", type=float, default=0.1)
    ap.add_argument("--post-explore", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    every = args.eval_every or max(args.steps // 10, 1)
    res = run(
        dict(
            task=args.task,
            total_steps=args.steps,
            eval_every=every,
            eps=args.eps,
            post_explore=args.post_explore,
        ),
        args.seed,
    )
    for i in range(len(res["env_steps"])):
        print(
            f"{res['env_steps'][i]:8d}  success {res['success'][i]:.3f}  "
            f"coverage {res['coverage'][i]:4d}  entropy {res['entropy'][i]:.3f}"
        )
    print(f"train {res['train_steps'] / res['train_s']:.0f} env steps/s")


if __name__ == "__main__":
    main()
