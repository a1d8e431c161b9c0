"""The JAX layout generators draw boards with MiniGrid's distribution.

Boards from MiniGrid (``reset(seed=s)``, ``s = 0..n-1``) and from the JAX generator (``n``
keys) are reduced to the same features, and every feature's marginal is compared between
the two samples:

* categorical features (FourRooms: each door's cell, agent cell, goal cell, direction, the
  (agent room, goal room) pair; LavaGap: the gap cell; Crossing: the set of rivers, the set of
  openings): two-sample chi-square test of homogeneity on the ``2 × K`` table, categories with
  a pooled count below 10 merged (in category order) into bins of at least 10;
* per-cell incidence (Crossing: is this cell an opening): Fisher's exact test per cell.

**Statistical bound**: each test function makes ``m`` comparisons and fails if any p-value is
below ``ALPHA / m`` (Bonferroni), so a correct generator fails it with probability at most
``ALPHA = 1e-3`` (the seeds and keys are fixed, so the outcome is deterministic). The mutant
tests show that the same procedure, at the default-tier sample size, rejects generators with
small mistakes (a door range one short, a gap row never drawn, an unshuffled crossing path).

Invariants (every board of both samples): solvable (goal reachable by BFS), agent not on the
goal, FourRooms has 260 open cells and one door per wall segment, Crossing has exactly one
opening per river.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import minigrid  # noqa: F401  (registers the MiniGrid ids)
import numpy as np
import pytest
from scipy import stats

import envs
from envs import gridworld as gw

ALPHA = 1e-3
N_DEFAULT = 3000  # boards per side for the paper's tasks (default tier)
N_SMALL = 600  # boards per side for the other variants (default tier)


# ---------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------


def minigrid_boards(name: str, n: int) -> dict[str, np.ndarray]:
    """Boards of MiniGrid's ``reset(seed=s)``, ``s = 0..n-1``, as stacked layout arrays."""
    env = gym.make(name).unwrapped
    env.gen_obs = lambda: None  # the observation plays no part in the board
    out = []
    for s in range(n):
        env.reset(seed=s)
        out.append(gw.Layout.from_minigrid(env))
    return as_numpy(jax.tree.map(lambda *xs: np.stack(xs), *out))


def jax_boards(name: str, n: int, seed: int = 2024, draw=None) -> dict[str, np.ndarray]:
    """``n`` boards of the JAX generator (or of ``draw``, a mutant), as stacked arrays."""
    draw = envs.make(name).draw_layout if draw is None else draw
    keys = jax.random.split(jax.random.key(seed), n)
    return as_numpy(jax.jit(jax.vmap(draw))(keys))


def as_numpy(layouts: gw.Layout) -> dict[str, np.ndarray]:
    return {
        "walls": np.array(layouts.walls),
        "lava": np.array(layouts.lava),
        "goal": np.asarray(layouts.goal),
        "start_pos": np.asarray(layouts.start_pos),
        "start_dir": np.asarray(layouts.start_dir),
    }


_CACHE: dict[tuple[str, int], dict[str, np.ndarray]] = {}


def minigrid_cached(name: str, n: int) -> dict[str, np.ndarray]:
    if (name, n) not in _CACHE:
        _CACHE[(name, n)] = minigrid_boards(name, n)
    return _CACHE[(name, n)]


# ---------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------


def homogeneity_pvalue(a: np.ndarray, b: np.ndarray, min_bin: int = 10) -> float:
    """Chi-square two-sample homogeneity p-value of categorical samples ``a`` and ``b``.

    Categories (sorted) with a pooled count below ``min_bin`` are merged with their
    neighbours into bins of pooled count ``>= min_bin`` (a short last bin joins the previous).
    """
    cats, inv = np.unique(np.concatenate([a, b]), return_inverse=True)
    table = np.zeros((2, len(cats)), dtype=np.int64)
    np.add.at(table[0], inv[: len(a)], 1)
    np.add.at(table[1], inv[len(a) :], 1)
    bins, cur = [], np.zeros(2, np.int64)
    for col in table.T:
        cur = cur + col
        if cur.sum() >= min_bin:
            bins.append(cur)
            cur = np.zeros(2, np.int64)
    if cur.sum() > 0:
        if bins:
            bins[-1] = bins[-1] + cur
        else:
            bins.append(cur)
    if len(bins) < 2:
        return 1.0
    return float(stats.chi2_contingency(np.stack(bins, 1), correction=False).pvalue)


def incidence_pvalues(a: np.ndarray, b: np.ndarray) -> list[float]:
    """Fisher exact p-values, per cell, of ``P(cell set)`` between boolean samples
    ``a (n_a, H, W)`` and ``b (n_b, H, W)`` (cells never set in either are skipped)."""
    ka, kb = a.sum(0).ravel(), b.sum(0).ravel()
    na, nb = len(a), len(b)
    out = []
    for x, y in zip(ka, kb):
        if x + y == 0 or (x == na and y == nb):
            continue
        out.append(float(stats.fisher_exact([[x, na - x], [y, nb - y]]).pvalue))
    return out


def bonferroni_failures(pvalues: dict[str, float | list[float]]) -> dict[str, float]:
    """The comparisons whose p-value is below ``ALPHA / m`` (``m`` = number of p-values)."""
    flat = [(k, p) for k, v in pvalues.items() for p in (v if isinstance(v, list) else [v])]
    m = len(flat)
    return {k: p for k, p in flat if p < ALPHA / m}


# ---------------------------------------------------------------------------------------
# Features and invariants
# ---------------------------------------------------------------------------------------


def bfs_goal_reachable(boards) -> np.ndarray:
    reach = np.asarray(jax.jit(jax.vmap(gw.reachable_cells))(gw.Layout.create(**boards)))
    gx, gy = boards["goal"][:, 0], boards["goal"][:, 1]
    return reach[np.arange(len(gx)), gy, gx]


def common_invariants(boards) -> None:
    assert bfs_goal_reachable(boards).all(), "every board is solvable"
    assert np.any(boards["start_pos"] != boards["goal"], axis=1).all(), "agent not on goal"
    n = len(boards["goal"])
    sx, sy = boards["start_pos"][:, 0], boards["start_pos"][:, 1]
    gx, gy = boards["goal"][:, 0], boards["goal"][:, 1]
    free = ~boards["walls"] & ~boards["lava"]
    assert free[np.arange(n), sy, sx].all() and free[np.arange(n), gy, gx].all()
    assert ((boards["start_dir"] >= 0) & (boards["start_dir"] < 4)).all()


def cell(pos: np.ndarray, w: int) -> np.ndarray:
    return pos[:, 1] * w + pos[:, 0]


def four_rooms_features(boards) -> dict[str, np.ndarray]:
    walls = boards["walls"]
    n = len(walls)
    assert ((~walls).reshape(n, -1).sum(1) == 260).all(), "260 open cells"
    segments = {
        "door_upper": ~walls[:, 1:9, 9],  # (9, 1..8)
        "door_left": ~walls[:, 9, 1:9],  # (1..8, 9)
        "door_right": ~walls[:, 9, 10:18],  # (10..17, 9)
        "door_lower": ~walls[:, 10:18, 9],  # (9, 10..17)
    }
    feats = {}
    for k, seg in segments.items():
        assert (seg.sum(1) == 1).all(), f"one door in segment {k}"
        feats[k] = np.argmax(seg, 1)

    def room(pos):
        x, y = pos[:, 0], pos[:, 1]
        return np.where((x == 9) | (y == 9), 4, (x > 9) + 2 * (y > 9))

    feats["agent"] = cell(boards["start_pos"], 19)
    feats["goal"] = cell(boards["goal"], 19)
    feats["dir"] = boards["start_dir"]
    feats["rooms"] = room(boards["start_pos"]) * 5 + room(boards["goal"])
    return feats


def lava_gap_features(boards) -> dict[str, np.ndarray]:
    lava = boards["lava"]
    n, h, w = lava.shape
    cols = lava.any(1)  # (n, W)
    assert (cols.sum(1) == 1).all(), "one lava column"
    x = np.argmax(cols, 1)
    column = lava[np.arange(n), 1 : h - 1, x]  # (n, H-2)
    assert ((~column).sum(1) == 1).all(), "one gap"
    y = 1 + np.argmax(~column, 1)
    assert (boards["start_pos"] == [1, 1]).all() and (boards["start_dir"] == 0).all()
    assert (boards["goal"] == [w - 2, h - 2]).all()
    return {"gap": y * w + x}


def crossing_features(boards, lava: bool) -> tuple[dict[str, np.ndarray], np.ndarray]:
    obst = boards["lava"] if lava else boards["walls"].copy()
    n, h, w = obst.shape
    if not lava:
        obst[:, 0, :] = obst[:, -1, :] = obst[:, :, 0] = obst[:, :, -1] = False
    else:
        assert not (boards["walls"][:, 1:-1, 1:-1]).any(), "LavaCrossing: walls only on the border"
    inner = obst[:, 1:-1, 1:-1]
    # a river line has all its interior cells but one blocked; other lines at most n_cand
    river_rows = inner.sum(2) >= w - 3  # (n, H-2)
    river_cols = inner.sum(1) >= h - 3  # (n, W-2)
    cand = np.arange(2, w - 2, 2) - 1
    code = np.zeros(n, dtype=np.int64)
    for i, c in enumerate(cand):
        code |= river_cols[:, c].astype(np.int64) << i
        code |= river_rows[:, c].astype(np.int64) << (i + len(cand))
    on_river = np.zeros_like(obst)
    on_river[:, 1:-1, 1:-1] = river_rows[:, :, None] | river_cols[:, None, :]
    openings = on_river & ~obst
    n_rivers = river_rows.sum(1) + river_cols.sum(1)
    assert (openings.reshape(n, -1).sum(1) == n_rivers).all(), "one opening per river"
    assert (boards["start_pos"] == [1, 1]).all() and (boards["start_dir"] == 0).all()
    assert (boards["goal"] == [w - 2, h - 2]).all()
    # the set of openings as one category (hash of the boolean board)
    op_flat = openings.reshape(n, -1)
    weights = np.arange(1, op_flat.shape[1] + 1, dtype=np.int64) ** 3
    return {"rivers": code, "openings": op_flat @ weights, "n_rivers": n_rivers}, openings


def features(name: str, boards):
    """Per-board categorical features, and per-cell incidence samples, of one task."""
    common_invariants(boards)
    if "FourRooms" in name:
        return four_rooms_features(boards), {}
    if "LavaGap" in name:
        return lava_gap_features(boards), {}
    cats, openings = crossing_features(boards, lava="Lava" in name)
    return cats, {"opening_cell": openings}


def compare(name: str, ref, got) -> dict[str, float]:
    """All p-values, and the Bonferroni failures, between boards ``ref`` and ``got``."""
    cat_r, inc_r = features(name, ref)
    cat_g, inc_g = features(name, got)
    pvalues: dict[str, float | list[float]] = {
        k: homogeneity_pvalue(cat_r[k], cat_g[k]) for k in cat_r
    }
    for k in inc_r:
        pvalues[k] = incidence_pvalues(inc_r[k], inc_g[k])
    return bonferroni_failures(pvalues)


# ---------------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------------

from tests.test_gridworld import OTHER_TASKS, PAPER_TASKS  # noqa: E402


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_generator_distribution_paper_tasks(name):
    failures = compare(name, minigrid_cached(name, N_DEFAULT), jax_boards(name, N_DEFAULT))
    assert not failures, f"{name}: marginals differ from MiniGrid's: {failures}"


@pytest.mark.parametrize(
    "name", ["MiniGrid-LavaCrossingS9N3-v0", "MiniGrid-SimpleCrossingS11N5-v0"]
)
def test_generator_distribution_other_variants(name):
    failures = compare(name, minigrid_cached(name, N_SMALL), jax_boards(name, N_SMALL))
    assert not failures, f"{name}: marginals differ from MiniGrid's: {failures}"


@pytest.mark.slow
@pytest.mark.parametrize("name", OTHER_TASKS)
def test_generator_distribution_all_variants(name):
    failures = compare(name, minigrid_cached(name, 3000), jax_boards(name, 3000, seed=99))
    assert not failures, f"{name}: marginals differ from MiniGrid's: {failures}"


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_TASKS)
def test_generator_distribution_large(name):
    """10000 MiniGrid boards against 10000 JAX boards (another key)."""
    failures = compare(name, minigrid_cached(name, 10000), jax_boards(name, 10000, seed=7))
    assert not failures, f"{name}: marginals differ from MiniGrid's: {failures}"


def test_minigrid_against_itself_passes():
    """Sanity of the procedure: two disjoint MiniGrid samples are not told apart."""
    name = "MiniGrid-FourRooms-v0"
    ref = minigrid_cached(name, N_DEFAULT)
    half = N_DEFAULT // 2
    a = {k: v[:half] for k, v in ref.items()}
    b = {k: v[half:] for k, v in ref.items()}
    assert not compare(name, a, b)


# --- mutants: the procedure has power against small mistakes ----------------------------


def test_rejects_four_rooms_door_range_one_short():
    """Upper door drawn from U{1..7} instead of U{1..8} (an off-by-one range)."""
    name = "MiniGrid-FourRooms-v0"
    got = jax_boards(name, N_DEFAULT, seed=3)
    rng = np.random.default_rng(0)
    walls = got["walls"]
    on_door = np.all(got["start_pos"] == [9, 8], 1) | np.all(got["goal"] == [9, 8], 1)
    for b in np.flatnonzero(~walls[:, 8, 9] & ~on_door):  # door (9, 8) -> (9, U{1..7})
        walls[b, 8, 9] = True
        walls[b, rng.integers(1, 8), 9] = False
    failures = compare(name, minigrid_cached(name, N_DEFAULT), got)
    assert "door_upper" in failures


def test_rejects_lava_gap_row_never_last():
    """Gap row drawn from U{1..H-3} instead of U{1..H-2}."""
    name = "MiniGrid-LavaGapS7-v0"
    got = jax_boards(name, N_DEFAULT, seed=4)
    rng = np.random.default_rng(1)
    lava = got["lava"]
    for b in np.flatnonzero(~lava[:, 5].any(1)):  # gap in row 5 = H-2: move it up
        x = int(np.argmax(lava[b].any(0)))
        lava[b, 5, x] = True
        lava[b, rng.integers(1, 5), x] = False
    failures = compare(name, minigrid_cached(name, N_DEFAULT), got)
    assert "gap" in failures


def test_rejects_unshuffled_crossing_path(monkeypatch):
    """Crossing path not shuffled (all ``h`` moves first): openings shift."""
    name = "MiniGrid-LavaCrossingS9N3-v0"
    real = gw._permutation
    calls = []

    def mutant(bits, n):
        calls.append(n)
        return real(bits, n) if len(calls) % 2 == 1 else np.arange(n)

    monkeypatch.setattr(gw, "_permutation", mutant)
    got = jax_boards(name, N_SMALL, seed=5, draw=lambda k: gw.draw_crossing(k, 9, 3, True))
    failures = compare(name, minigrid_cached(name, N_SMALL), got)
    assert failures and set(failures) <= {"openings", "opening_cell"}
