"""Adaptive post-exploration rules (pe_jax.adaptive): hand-made goal-space states, a NumPy
reference on random states, config validation, and exact reduction to ``fixed`` / ``none`` of
the whole training run at the parameters' limits (same key, same metrics bitwise)."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pe_jax
from pe_jax import adaptive
from pe_jax.goal_bins import BinnedGoalSpace
from pe_jax.goal_space import GoalSpace
from pe_jax.rules import PE_RULES, RULE_NAMES, decide

FOUR_ROOMS = "MiniGrid-FourRooms-v0"
#: XLA's backend optimisation off for the tabular runs the ``runs`` fixture compares with each
#: other (compiled alike; compiling is most of their cost). The deep runs of
#: ``test_deep_limits_reduce_exactly`` keep the default: at level 0 their limits differ in
#: the last bits.
FAST_COMPILE = {"xla_backend_optimization_level": 0}

# A 4×5 board (H=4, W=5), walls on the border row 0 and column 0; cells y·W + x.
#   y\x 0 1 2 3 4
#   0   # # # # #
#   1   # 3 1 . .
#   2   # 1 6 2 .
#   3   # # 1 # .
WALLS = np.array(
    [
        [1, 1, 1, 1, 1],
        [1, 0, 0, 0, 0],
        [1, 0, 0, 0, 0],
        [1, 1, 0, 1, 0],
    ],
    bool,
)
COUNTS = np.array(
    [
        [0, 0, 0, 0, 0],
        [0, 3, 1, 0, 0],
        [0, 1, 6, 2, 0],
        [0, 0, 1, 0, 0],
    ],
    np.int32,
)


def _cell(x: int, y: int) -> int:
    return y * 5 + x


def _gs() -> GoalSpace:
    return GoalSpace(jnp.asarray(COUNTS.reshape(-1)), jnp.asarray(WALLS))


def _cfg(**kw):
    return pe_jax.config(FOUR_ROOMS, total_steps=600, eval_every=300, **kw)


# ------------------------------------------------------------------------------------------
# Building blocks on a hand-made state
# ------------------------------------------------------------------------------------------


def test_rank_fraction_hand_made():
    # G = {3, 1, 1, 6, 2, 1}: |G| = 6.
    counts = jnp.asarray(COUNTS.reshape(-1))
    assert float(adaptive.rank_fraction(counts, _cell(2, 2))) == pytest.approx(5 / 6)  # n=6
    assert float(adaptive.rank_fraction(counts, _cell(1, 1))) == pytest.approx(4 / 6)  # n=3
    assert float(adaptive.rank_fraction(counts, _cell(3, 2))) == pytest.approx(3 / 6)  # n=2
    assert float(adaptive.rank_fraction(counts, _cell(2, 1))) == 0.0  # n=1, least visited


def test_free_unvisited_neighbours_hand_made():
    counts, walls = jnp.asarray(COUNTS.reshape(-1)), jnp.asarray(WALLS)
    k = lambda x, y: int(adaptive.free_unvisited_neighbours(counts, walls, _cell(x, y)))  # noqa: E731
    assert k(1, 1) == 0  # W, N walls; E (2,1) and S (1,2) visited
    assert k(2, 1) == 1  # E (3,1) free and unvisited; N wall; W, S visited
    assert k(3, 2) == 2  # N (3,1), E (4,2) free unvisited; S (3,3) wall; W visited
    assert k(2, 3) == 0  # bottom row: S outside the grid; W, E walls; N visited
    assert k(4, 3) == 1  # E, S outside; W wall; N (4,2) free unvisited
    assert k(2, 2) == 0  # all four visited


def test_novelty_scale_hand_made():
    counts = jnp.asarray(COUNTS.reshape(-1))
    log_ref = np.mean(np.log([3, 1, 1, 6, 2, 1]))
    for x, y, n in ((2, 2, 6), (2, 1, 1), (3, 2, 2)):
        s = float(adaptive.novelty_scale(counts, _cell(x, y), 0.5, 10.0))
        assert s == pytest.approx(math.exp(0.5 * (log_ref - math.log(n))), rel=1e-6)
    # The cap binds for rare goals; β = 0 gives exactly min(c, 1).
    assert float(adaptive.novelty_scale(counts, _cell(2, 1), 4.0, 1.5)) == 1.5
    assert float(adaptive.novelty_scale(counts, _cell(2, 1), 0.0, 2.0)) == 1.0
    assert float(adaptive.novelty_scale(counts, _cell(2, 1), 0.0, 0.25)) == 0.25


# ------------------------------------------------------------------------------------------
# Decisions on the hand-made state (through decide, so the max_pe_len clip applies)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rule", "params", "x", "y", "go_len", "do_pe", "n_pe"),
    [
        ("fixed", {}, 2, 2, 9, True, 5),
        ("none", {}, 2, 1, 9, False, 0),
        # quantile: F = 5/6, 4/6, 3/6, 0 for n = 6, 3, 2, 1.
        ("quantile", {"pe_quantile": 0.5}, 2, 1, 9, True, 5),
        ("quantile", {"pe_quantile": 0.5}, 3, 2, 9, False, 5),  # F = 0.5, not < 0.5
        ("quantile", {"pe_quantile": 0.51}, 3, 2, 9, True, 5),
        ("quantile", {"pe_quantile": 1.0}, 2, 2, 9, True, 5),
        ("quantile", {"pe_quantile": 0.0}, 2, 1, 9, False, 5),
        # frontier: k = 0 at (1,1), 1 at (2,1), 2 at (3,2).
        ("frontier", {"pe_frontier": 1.0}, 1, 1, 9, False, 5),
        ("frontier", {"pe_frontier": 1.0}, 2, 1, 9, True, 5),
        ("frontier", {"pe_frontier": 2.0}, 2, 1, 9, False, 5),
        ("frontier", {"pe_frontier": 2.0}, 3, 2, 9, True, 5),
        ("frontier", {"pe_frontier": 0.0}, 1, 1, 9, True, 5),
        ("frontier", {"pe_frontier": 5.0}, 3, 2, 9, False, 5),
        # novelty: n̄ = (3·1·1·6·2·1)^(1/6) = 36^(1/6) ≈ 1.817; l = 10, p_pe = 0.5: base 5.
        ("novelty", {"pe_beta": 1.0, "pe_scale_cap": 2.0}, 2, 1, 10, True, 10),  # s=min(2,1.82)
        ("novelty", {"pe_beta": 1.0, "pe_scale_cap": 1.5}, 2, 1, 10, True, 8),  # capped: 7.5
        ("novelty", {"pe_beta": 1.0, "pe_scale_cap": 2.0}, 2, 2, 10, True, 2),  # 5·0.303
        ("novelty", {"pe_beta": 0.0, "pe_scale_cap": 2.0}, 2, 2, 10, True, 5),
        ("novelty", {"pe_beta": 1.0, "pe_scale_cap": 0.0}, 2, 1, 10, False, 0),
        ("novelty", {"pe_beta": 8.0, "pe_scale_cap": 100.0}, 2, 1, 10, True, 50),  # max_pe_len
    ],
)
def test_decisions_hand_made(rule, params, x, y, go_len, do_pe, n_pe):
    cfg = _cfg(pe_rule=rule, max_pe_len=50, **params)
    d = decide(cfg, _gs(), jnp.int32(_cell(x, y)), jnp.int32(go_len))
    assert bool(d.do_pe) is do_pe
    if do_pe:
        assert int(d.n_pe) == n_pe


def test_novelty_hand_made_value():
    # (2,1): s = n̄ / 1 = 36^(1/6); n_pe = ceil(5 · s) with cap 2 -> ceil(9.08) = 10.
    assert math.ceil(5 * 36 ** (1 / 6)) == 10
    assert math.ceil(5 * 36 ** (1 / 6) / 6) == 2


def test_post_explore_switch_turns_every_rule_off():
    for rule in ("fixed", "quantile", "frontier", "novelty"):
        cfg = _cfg(pe_rule=rule, post_explore=0.0, pe_quantile=1.0, pe_frontier=0.0)
        d = decide(cfg, _gs(), jnp.int32(_cell(2, 1)), jnp.int32(9))
        assert not bool(d.do_pe), rule


def test_frontier_needs_the_grid():
    cfg = _cfg(pe_rule="frontier")
    with pytest.raises(ValueError, match="frontier"):
        decide(cfg, GoalSpace(jnp.asarray(COUNTS.reshape(-1))), jnp.int32(1), jnp.int32(3))


def test_rules_registered():
    assert RULE_NAMES == ("fixed", "none", "quantile", "frontier", "novelty")
    assert PE_RULES["novelty"] is adaptive.novelty_rule
    with pytest.raises(TypeError):  # the registry is read-only: no registration by import
        PE_RULES["other"] = adaptive.none_rule
    for cls in (pe_jax.config_tabular.TabularConfig, pe_jax.config_deep.DeepConfig):
        pe_rule = next(f for f in dataclasses.fields(cls) if f.name == "pe_rule")
        assert pe_rule.metadata["check"].options == RULE_NAMES


# ------------------------------------------------------------------------------------------
# NumPy reference on random states (jitted, vmapped over states)
# ------------------------------------------------------------------------------------------


def _np_decision(counts, walls, goal, go_len, rule, p):
    h, w = walls.shape
    grid = counts.reshape(h, w)
    gy, gx = divmod(goal, w)
    n_g = counts[goal]
    visited = counts[counts > 0]
    n_fix = math.ceil(np.float32(0.5) * np.float32(go_len))
    if rule == "quantile":
        frac = np.sum(visited < n_g) / len(visited)
        return frac < p, n_fix
    if rule == "frontier":
        k = 0
        for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            y, x = gy + dy, gx + dx
            if 0 <= y < h and 0 <= x < w and not walls[y, x] and grid[y, x] == 0:
                k += 1
        return k >= p, n_fix
    ref = np.exp(np.mean(np.log(visited.astype(np.float64))))
    s = min(2.0, (ref / n_g) ** p)
    n = min(math.ceil(0.5 * go_len * s), 50)
    return n > 0, n


@pytest.mark.parametrize(
    ("rule", "field", "values"),
    [
        ("quantile", "pe_quantile", (0.1, 0.3, 0.7)),
        ("frontier", "pe_frontier", (1.0, 2.0, 3.0)),
        ("novelty", "pe_beta", (0.3, 1.0)),
    ],
)
def test_rules_match_numpy_reference(rule, field, values):
    rng = np.random.default_rng(7)
    h, w, n_states = 6, 7, 40
    walls = rng.random((n_states, h, w)) < 0.2
    counts = np.where(walls, 0, rng.integers(0, 12, (n_states, h, w))) * (
        rng.random((n_states, h, w)) < 0.6
    )
    goals = np.array(
        [rng.choice(np.flatnonzero(c.reshape(-1) > 0)) if c.any() else 0 for c in counts]
    )
    # Make sure every goal is in G (it was just reached).
    flat = counts.reshape(n_states, -1).astype(np.int32)
    flat[np.arange(n_states), goals] = np.maximum(flat[np.arange(n_states), goals], 1)
    go_lens = rng.integers(1, 60, n_states)
    base = _cfg(pe_rule=rule, max_pe_len=50)

    @jax.jit
    def batch(v, c, wl, g, l):
        cfg = base.replace(**{field: v})
        one = lambda c1, w1, g1, l1: decide(cfg, GoalSpace(c1, w1), g1, l1)  # noqa: E731
        return jax.vmap(one)(c, wl, g, l)

    for v in values:
        d = batch(jnp.float32(v), flat, walls, goals.astype(np.int32), go_lens.astype(np.int32))
        for i in range(n_states):
            do_pe, n = _np_decision(flat[i], walls[i], int(goals[i]), int(go_lens[i]), rule, v)
            assert bool(d.do_pe[i]) == bool(do_pe), (rule, v, i)
            if do_pe:
                assert int(d.n_pe[i]) == n, (rule, v, i)


# ------------------------------------------------------------------------------------------
# Config
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("pe_quantile", 1.5),
        ("pe_quantile", -0.1),
        ("pe_frontier", -1.0),
        ("pe_beta", -0.5),
        ("pe_scale_cap", float("nan")),
    ],
)
def test_config_rejects_bad_parameters(field, value):
    with pytest.raises(ValueError, match=field):
        _cfg(**{field: value})


def test_config_rule_names_and_lengths():
    with pytest.raises(ValueError, match="pe_rule"):
        _cfg(pe_rule="sometimes")
    assert _cfg(pe_rule="novelty").max_pe_len == 100  # ceil(0.5 · 2 · 100)
    assert _cfg(pe_rule="novelty", pe_scale_cap=0.5).max_pe_len == 50
    assert _cfg(pe_rule="quantile").max_pe_len == 50
    with pytest.raises(ValueError, match="max_pe_len"):
        _cfg(pe_rule="frontier", max_pe_len=10)


# ------------------------------------------------------------------------------------------
# Exact reduction of whole runs (tiny FourRooms budget, one compile per rule)
# ------------------------------------------------------------------------------------------

N_KEYS = 6  # short runs reach few goals: several keys so that every rule's decisions matter


@pytest.fixture(scope="module")
def runs():
    """Metrics of short FourRooms runs from the same ``N_KEYS`` keys, one compiled program per
    rule, vmapped over the rule's parameter and the keys: ``{(rule, value): metrics}``, each
    metric with a leading axis of keys."""
    keys = jax.vmap(jax.random.key)(jnp.arange(N_KEYS))
    out = {}

    def batch(name, rule, field, values, **kw):
        cfg = _cfg(pe_rule=rule, max_pe_len=50, **kw)

        def per_value(v):
            return jax.vmap(lambda k: pe_jax.train(cfg.replace(**{field: v}), k)[1])(keys)

        f = jax.jit(jax.vmap(per_value), compiler_options=FAST_COMPILE)
        m = jax.tree.map(np.asarray, f(jnp.asarray(values, jnp.float32)))
        for i, v in enumerate(values):
            out[(name, v)] = jax.tree.map(lambda a: a[i], m)  # noqa: B023

    batch("fixed", "fixed", "post_explore", [0.0, 1.0])
    # Every batch has at least two values (a batch of one gave other floats than a batch of two).
    batch("none", "none", "post_explore", [0.0, 1.0])
    batch("quantile", "quantile", "pe_quantile", [0.0, 0.8, 1.0])
    batch("frontier", "frontier", "pe_frontier", [0.0, 1.0, 5.0])
    batch("novelty", "novelty", "pe_beta", [0.0, 1.0])
    batch("novelty_cap", "novelty", "pe_scale_cap", [0.0, 0.5], pe_beta=1.0)
    return out


def _same(a: dict, b: dict) -> bool:
    assert a.keys() == b.keys()
    return all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


# The tests using the ``runs`` fixture share one xdist worker (``--dist loadgroup`` in the
# Makefile), so its compiling and training happens once, not once per worker.
@pytest.mark.xdist_group("adaptive_runs")
@pytest.mark.parametrize(
    ("arm", "reference"),
    [
        (("none", 1.0), ("fixed", 0.0)),
        (("none", 0.0), ("fixed", 0.0)),
        (("quantile", 1.0), ("fixed", 1.0)),
        (("quantile", 0.0), ("fixed", 0.0)),
        (("frontier", 0.0), ("fixed", 1.0)),
        (("frontier", 5.0), ("fixed", 0.0)),
        (("novelty", 0.0), ("fixed", 1.0)),
        (("novelty_cap", 0.0), ("fixed", 0.0)),
    ],
)
def test_limits_reduce_exactly(runs, arm, reference):
    assert _same(runs[arm], runs[reference])


@pytest.mark.xdist_group("adaptive_runs")
def test_adaptive_rules_change_the_run(runs):
    """Away from the limits the rules really differ from both fixed and none."""
    on, off = runs[("fixed", 1.0)], runs[("fixed", 0.0)]
    assert not _same(on, off)
    for arm in (("quantile", 0.8), ("frontier", 1.0), ("novelty", 1.0)):
        assert not _same(runs[arm], on), arm
        assert not _same(runs[arm], off), arm


# ------------------------------------------------------------------------------------------
# The deep agent's binned goal space (the same decide) and its exact reduction
# ------------------------------------------------------------------------------------------

# 4 × 4 bins over the box [0, 4]^2; bin (i, j) = (dim 0, dim 1), flat index 4·i + j.
BIN_COUNTS = np.array(
    [
        [0, 2, 0, 0],
        [1, 5, 1, 0],
        [0, 3, 0, 0],
        [0, 0, 0, 0],
    ],
    np.int32,
)


def _toy(**kw):
    from tests.test_ddpg_toy import toy_config

    return toy_config(n_bins=4, **kw)


@pytest.mark.parametrize(
    ("rule", "params", "ag", "do_pe", "n_pe"),
    [
        # bin (1,1): n = 5, F = 4/5, no free unvisited neighbour.
        ("quantile", {"pe_quantile": 0.8}, (1.5, 1.5), False, 10),
        ("quantile", {"pe_quantile": 0.81}, (1.5, 1.5), True, 10),
        ("frontier", {"pe_frontier": 1.0}, (1.5, 1.5), False, 10),
        # bin (1,2): n = 1, F = 0, k = 3.
        ("quantile", {"pe_quantile": 0.1}, (1.5, 2.5), True, 10),
        ("frontier", {"pe_frontier": 3.0}, (1.5, 2.5), True, 10),
        ("frontier", {"pe_frontier": 4.0}, (1.5, 2.5), False, 10),
        # bin (3,3): never visited (n = 0): F = 0, k = 2 (two neighbours outside the box).
        ("frontier", {"pe_frontier": 2.0}, (3.5, 3.5), True, 10),
        ("frontier", {"pe_frontier": 2.5}, (3.5, 3.5), False, 10),
        # novelty: n̄ = 30^(1/5) ≈ 1.974, n_pe = 10, slot 20 (cap 2).
        ("novelty", {"pe_beta": 1.0}, (1.5, 1.5), True, 4),  # ceil(10 · 1.974 / 5)
        ("novelty", {"pe_beta": 1.0}, (3.5, 3.5), True, 20),  # ceil(19.74)
        ("novelty", {"pe_beta": 1.0, "pe_scale_cap": 1.5}, (3.5, 3.5), True, 15),
        ("novelty", {"pe_beta": 0.0}, (3.5, 3.5), True, 10),
        ("none", {}, (3.5, 3.5), False, 0),
    ],
)
def test_decide_on_bins_hand_made(rule, params, ag, do_pe, n_pe):
    cfg = _toy(pe_rule=rule, **params)
    low, high = jnp.zeros(2), jnp.full((2,), 4.0)
    space = BinnedGoalSpace(jnp.asarray(BIN_COUNTS.reshape(-1)), low, high, 4)
    d = decide(cfg, space, jnp.asarray(ag, jnp.float32), jnp.int32(7))
    assert bool(d.do_pe) is do_pe
    if do_pe:
        assert int(d.n_pe) == n_pe


def test_deep_config_parameters():
    assert _toy(pe_rule="novelty").pe_slot_len == 20
    assert _toy(pe_rule="novelty").slot_len == 40
    assert _toy(pe_rule="quantile").slot_len == 30
    with pytest.raises(ValueError, match="pe_quantile"):
        _toy(pe_rule="quantile", pe_quantile=2.0)
    with pytest.raises(ValueError, match="pe_rule"):
        _toy(pe_rule="sometimes")


@pytest.mark.slow
def test_deep_limits_reduce_exactly():
    """DDPG + HER on the toy task: quantile q = 1 / q = 0 equal fixed with PE on / off, and
    novelty β = 0 equals fixed (same slot), bitwise, with the same key."""
    from tests.test_ddpg_toy import toy_config

    key = jax.random.key(1)

    def batch(field, values, **kw):
        cfg = toy_config(max_pe_len=10, **kw)  # 10 bins per dimension: goals get reached
        f = jax.jit(jax.vmap(lambda v: pe_jax.train(cfg.replace(**{field: v}), key)[1]))
        m = jax.tree.map(np.asarray, f(jnp.asarray(values, jnp.float32)))
        return [jax.tree.map(lambda a: a[i], m) for i in range(len(values))]  # noqa: B023

    off, on = batch("post_explore", [0.0, 1.0])
    q0, q_mid, q1 = batch("pe_quantile", [0.0, 0.5, 1.0], pe_rule="quantile")
    b0, b1 = batch("pe_beta", [0.0, 1.0], pe_rule="novelty")
    assert not _same(on, off)
    assert _same(q1, on) and _same(q0, off)
    assert _same(b0, on) and not _same(b1, on)


# ------------------------------------------------------------------------------------------
# The experiment config
# ------------------------------------------------------------------------------------------


def test_adaptive_experiment_config():
    """``adaptive.json``: every arm builds a valid config on all five tasks, and each task has
    the seeds, grid, repetitions and budgets of the paper's figure (Fig. 3 / Fig. 5)."""
    from experiments import sweep as S

    cfgs = S.load_configs()
    ad = cfgs["adaptive"]
    assert [a["name"] for a in ad["arms"]] == ["none", "fixed", "quantile", "frontier", "novelty"]
    paper = {t["task"]: (c, t) for c in (cfgs["fig3"], cfgs["fig5"]) for t in c["tasks"]}
    assert {t["task"] for t in ad["tasks"]} == set(paper)
    for t in ad["tasks"]:
        c, ref = paper[t["task"]]
        assert ad["seed"] == c["seed"]
        for key in ("grid", "reps"):
            assert t.get(key) == ref.get(key), (t["task"], key)
        # the same overrides, but the replay: fig5 keeps every transition by slot sizes
        # (PointUMaze) or the flat transition ring (FetchReach PE off); here every deep arm
        # uses the ring, as some rules skip post-exploration as PE off does
        deep = t["task"] in ("FetchReach-v4", "PointUMaze-v1")
        assert t["overrides"].get("replay") == ("transitions" if deep else None)
        mine = {k: v for k, v in t["overrides"].items() if k != "replay"}
        assert mine == {k: v for k, v in ref["overrides"].items() if k != "buffer_slack"}
        if deep:
            cfg = pe_jax.config(t["task"], **t["overrides"])
            assert (
                cfg.buffer_transitions >= cfg.total_steps + cfg.n_rollouts_per_cycle * cfg.slot_len
            )
    arms = S.expand(cfgs, ["adaptive"])
    assert len(arms) == 25
    for arm in arms:
        cfg = pe_jax.config(arm.task, **arm.overrides[0])
        assert cfg.pe_rule == arm.arm


def test_report_verdict_words():
    """The report's plain-words verdict on a difference (added for the adaptive section)."""
    from experiments.report import verdict
    from experiments.stats import Interval

    ivs = {
        "AUC (success)": Interval(0.05, 0.01, 0.09, 10),
        "final success": Interval(-0.01, -0.03, 0.02, 10),
    }
    assert verdict("quantile", ivs) == "AUC: quantile higher; final success: no clear difference"
    ivs["final success"] = Interval(-0.05, -0.08, -0.02, 10)
    assert verdict("novelty", ivs).endswith("final success: novelty lower")
    assert verdict("x", {}) == "n/a"


def test_goal_space_add_visits_keeps_the_grid():
    """``add_visits`` rebuilt the ``GoalSpace`` from the counts alone, dropping ``blocked``, so
    the frontier rule refused the updated goal space ("needs the goal space's grid")."""
    from pe_jax import adaptive, goal_space

    blocked = jnp.array([[False, False, True], [False, False, False]])
    gs = goal_space.GoalSpace(jnp.zeros(6, jnp.int32), blocked=blocked)
    gs2 = goal_space.add_visits(gs, jnp.array([0, 0, 4]), jnp.array([True, True, False]))
    np.testing.assert_array_equal(gs2.counts, [2, 0, 0, 0, 0, 0])
    assert gs2.blocked is blocked
    cfg = pe_jax.config(FOUR_ROOMS, pe_rule="frontier", pe_frontier=2.0)
    d = adaptive.frontier_rule(gs2, jnp.int32(0), jnp.int32(4), cfg)  # neighbours 1, 3 free, new
    assert bool(d.do_pe) and int(d.n_pe) == 2
