"""Tabular IMGEP: Q-sweep and relabelling against NumPy references, closed-form values on a
corridor, the tabulated dynamics against the env and MiniGrid, and the transformations
(determinism, vmap == loop, one compilation for both arms, chunked == unchunked)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pe_jax
from pe_jax import goal_space as gsp
from pe_jax import her, imgep, loops
from pe_jax.agents import tabular_q
from pe_jax.agents.tabular_q import SweepLanes, Transitions
from pe_jax.post_explore import GO, PAD, PE

SMALL = dict(total_steps=3_000, eval_every=1_000)


# ---------------------------------------------------------------------------------------
# NumPy references
# ---------------------------------------------------------------------------------------


def np_sweep(q, tr, goal, t_end, alpha, gamma):
    """One chronological sweep for ``goal`` over ``tr[0..t_end]`` (Q[g, s, a], float32)."""
    alpha, gamma = np.float32(alpha), np.float32(gamma)
    for t in range(t_end + 1):
        s, a, s2 = int(tr.s_tm1[t]), int(tr.a_tm1[t]), int(tr.s_t[t])
        hit = int(tr.cell_t[t]) == goal
        r = np.float32(1.0 if hit else 0.0)
        disc = np.float32(0.0) if (hit or bool(tr.terminal_t[t])) else gamma
        target = r + disc * q[goal, s2].max()
        q[goal, s, a] = q[goal, s, a] + alpha * (target - q[goal, s, a])
    return q


def np_episode_update(q, tr, goal, selected, alpha, gamma, unique=False):
    """Main sweep over the go part, then one sweep per selected step (first reach of its cell)."""
    phase = np.asarray(tr.phase)
    go_len = int((phase == GO).sum())
    q = np_sweep(q, tr, goal, go_len - 1, alpha, gamma)
    cells = np.asarray(tr.cell_t)
    seen = set()
    for j in np.flatnonzero(selected):
        g2 = int(cells[j])
        if unique and g2 in seen:
            continue
        seen.add(g2)
        t_star = int(np.flatnonzero((cells == g2) & (phase > 0))[0])
        q = np_sweep(q, tr, g2, t_star, alpha, gamma)
    return q


def random_trajectory(rng, n_cells=12, n_dirs=4, n_actions=3, length=40, go_len=25, pe_len=10):
    """A synthetic trajectory on a small state space with many revisits (duplicate goals)."""
    cells = rng.integers(0, 6, size=length)  # few cells: many duplicates
    dirs = rng.integers(0, n_dirs, size=length)
    s_t = cells * n_dirs + dirs
    s_tm1 = np.concatenate([[int(rng.integers(0, n_cells)) * n_dirs], s_t[:-1]])
    phase = np.zeros(length, np.int32)
    phase[:go_len] = GO
    phase[go_len : go_len + pe_len] = PE
    terminal = np.zeros(length, bool)
    terminal[go_len + pe_len - 1] = rng.random() < 0.5
    tr = Transitions(
        s_tm1=jnp.asarray(s_tm1, jnp.int32),
        a_tm1=jnp.asarray(rng.integers(0, n_actions, size=length), jnp.int32),
        s_t=jnp.asarray(s_t, jnp.int32),
        cell_t=jnp.asarray(cells, jnp.int32),
        terminal_t=jnp.asarray(terminal),
        phase=jnp.asarray(phase),
    )
    goal = int(cells[go_len - 1])  # reached at the end of the go part
    # the go part must not have entered the goal earlier
    first = int(np.flatnonzero(cells == goal)[0])
    phase2 = phase.copy()
    phase2[first + 1 :] = np.where(phase[first + 1 :] > 0, PE, PAD)
    phase2[first + 1 + pe_len :] = PAD
    tr = tr._replace(phase=jnp.asarray(phase2))
    return tr, goal, n_cells * n_dirs, n_actions, n_cells


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("width, max_block", [(1, 1), (3, 1), (3, 4)])
def test_sweep_equals_numpy_reference(seed, width, max_block):
    rng = np.random.default_rng(seed)
    tr, goal, n_states, n_actions, n_cells = random_trajectory(rng)
    q0 = rng.random((n_cells, n_states, n_actions)).astype(np.float32)
    # the episode's jobs: main + all real steps with a random half selected
    sel = (rng.random(tr.phase.shape[0]) < 0.5) & (np.asarray(tr.phase) > 0)
    go_len = int((np.asarray(tr.phase) == GO).sum())
    for unique in (False, True):
        lanes = her.sweep_lanes(
            tr,
            jnp.int32(goal),
            jnp.int32(go_len),
            jnp.arange(tr.phase.shape[0], dtype=jnp.int32),
            jnp.asarray(sel),
            n_cells,
            unique,
        )
        q_jax = jax.jit(tabular_q.sweep, static_argnums=(5, 6))(
            jnp.asarray(q0), tr, lanes, 0.1, 0.99, width, max_block
        )
        q_ref = np_episode_update(q0.copy(), tr, goal, sel, 0.1, 0.99, unique)
        np.testing.assert_allclose(np.asarray(q_jax), q_ref, rtol=0, atol=1e-6)
        assert np.abs(q_ref - q0).max() > 0  # something was learnt


@pytest.mark.parametrize("max_block", [1, 4])
def test_sweep_in_chunks_equals_one_sweep(max_block):
    rng = np.random.default_rng(5)
    tr, goal, n_states, n_actions, n_cells = random_trajectory(rng)
    sel = (rng.random(tr.phase.shape[0]) < 0.5) & (np.asarray(tr.phase) > 0)
    go_len = int((np.asarray(tr.phase) == GO).sum())
    lanes = her.sweep_lanes(
        tr, goal, go_len, jnp.arange(tr.phase.shape[0]), jnp.asarray(sel), n_cells
    )
    q0 = jnp.asarray(rng.random((n_cells, n_states, n_actions)), jnp.float32)
    plan = tabular_q.make_plan(tr, lanes, 4, max_block)
    steps = jax.jit(tabular_q.sweep_steps)
    full, i_full = steps(q0, plan, 0, 10**6, True, 0.1, 0.99)
    q, i = q0, jnp.int32(0)
    for _ in range(100):
        q, i = steps(q, plan, i, i + 7, True, 0.1, 0.99)
    assert int(i) == int(i_full) == int(tabular_q.plan_iterations(plan))
    np.testing.assert_array_equal(np.asarray(q), np.asarray(full))
    q_off, i_off = steps(q0, plan, 0, 10**6, False, 0.1, 0.99)
    assert int(i_off) == 0
    np.testing.assert_array_equal(np.asarray(q_off), np.asarray(q0))


def np_blocks(tr, max_block):
    """Greedy sweep blocks: a new block at the first update that reads or writes an entry an
    earlier update of the block wrote, or after ``max_block`` updates."""
    p, a, s2 = (np.asarray(x) for x in (tr.s_tm1, tr.a_tm1, tr.s_t))
    new, start = np.zeros(len(p), bool), 0
    for t in range(len(p)):
        clash = any(p[u] == s2[t] or (p[u], a[u]) == (p[t], a[t]) for u in range(start, t))
        if t == 0 or clash or t - start >= max_block:
            new[t], start = True, t
    return new


@pytest.mark.parametrize("max_block", [1, 3, 8])
def test_sweep_blocks_reference_and_block_sweep_is_bitwise_sequential(max_block):
    """The block cut equals the NumPy greedy cut; sweeping a block at a time gives bitwise
    the table of one update per iteration (blocks hold independent updates only)."""
    rng = np.random.default_rng(7)
    tr, goal, n_states, n_actions, n_cells = random_trajectory(rng)
    new = np.asarray(tabular_q.sweep_blocks(tr, max_block))
    np.testing.assert_array_equal(new, np_blocks(tr, max_block))
    if max_block > 1:
        assert new.sum() < len(new)  # some blocks hold several updates
    sel = (rng.random(tr.phase.shape[0]) < 0.5) & (np.asarray(tr.phase) > 0)
    go_len = int((np.asarray(tr.phase) == GO).sum())
    lanes = her.sweep_lanes(
        tr, goal, go_len, jnp.arange(tr.phase.shape[0]), jnp.asarray(sel), n_cells
    )
    q0 = jnp.asarray(rng.random((n_cells, n_states, n_actions)), jnp.float32)
    sweep = jax.jit(tabular_q.sweep, static_argnums=(5, 6))
    ref = sweep(q0, tr, lanes, 0.1, 0.99, 1, 1)
    got = sweep(q0, tr, lanes, 0.1, 0.99, 3, max_block)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(ref))


def test_folded_gather_and_scatters_under_nested_vmap():
    """take / add_at / set_at / min_at equal plain indexing, unbatched, under vmap and under
    nested vmap (the batch folded into the index); indices >= N are dropped by the scatters."""
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.integers(0, 100, (2, 3, 10)), jnp.int32)
    idx = jnp.asarray(rng.integers(0, 12, (2, 3, 6)), jnp.int32)  # 10, 11: out of range
    vals = jnp.asarray(rng.integers(-50, 50, (2, 3, 6)), jnp.int32)
    ok = jnp.minimum(idx, 9)
    nested = lambda f: jax.jit(jax.vmap(jax.vmap(f)))  # noqa: E731
    np.testing.assert_array_equal(
        nested(loops.take)(x, ok), jax.vmap(jax.vmap(lambda a, i: a[i]))(x, ok)
    )
    np.testing.assert_array_equal(
        jax.vmap(loops.take, in_axes=(None, 0))(x[0, 0], ok[0]), x[0, 0][ok[0]]
    )
    for name in ("add", "set", "min"):
        f = getattr(loops, f"{name}_at")

        def ref(a, i, v, name=name):
            return getattr(a.at[i], name)(v, mode="drop")

        want = jax.vmap(jax.vmap(ref))(x, idx, vals)
        if name != "set":  # (set with duplicate indices: any of the values may win)
            np.testing.assert_array_equal(nested(f)(x, idx, vals), want, err_msg=name)
            np.testing.assert_array_equal(f(x[1, 2], idx[1, 2], vals[1, 2]), want[1, 2])
    uniq = jnp.asarray(np.stack([rng.permutation(12)[:6] for _ in range(6)]).reshape(2, 3, 6))
    np.testing.assert_array_equal(
        nested(loops.set_at)(x, uniq, vals),
        jax.vmap(jax.vmap(lambda a, i, v: a.at[i].set(v, mode="drop")))(x, uniq, vals),
    )


@pytest.mark.parametrize("seed", range(4))
def test_select_relabel_reference(seed):
    """K = round(f·L) steps; all post-exploration steps first, then go steps; uniform."""
    rng = np.random.default_rng(seed)
    L = 60
    go_len, pe_len = int(rng.integers(1, 40)), int(rng.integers(0, 20))
    phase = np.zeros(L, np.int32)
    phase[:go_len] = GO
    phase[go_len : go_len + pe_len] = PE
    n = go_len + pe_len
    for f in (0.0, 0.3, 0.5, 1.0):
        k = round(f * n)
        _, sel = her.select_relabel(jax.random.key(seed), jnp.asarray(phase), f)
        sel = np.asarray(sel)
        assert sel.sum() == k
        assert not sel[phase == PAD].any()
        n_pe_sel = int(sel[phase == PE].sum())
        assert n_pe_sel == min(k, pe_len)


def test_select_relabel_is_uniform_over_go_steps():
    phase = jnp.asarray(np.r_[np.full(20, GO), np.full(4, PE), np.zeros(6)], jnp.int32)
    keys = jax.random.split(jax.random.key(3), 4000)
    sel = jax.vmap(lambda k: her.select_relabel(k, phase, 0.5)[1])(keys)
    freq = np.asarray(sel[:, :20]).mean(0)  # K = 12 = 4 PE + 8 of 20 go steps
    np.testing.assert_allclose(freq, 8 / 20, atol=0.04)
    assert np.asarray(sel[:, 20:24]).all()


def test_sample_goal_distribution():
    counts = jnp.asarray([0, 1, 4, 0, 9, 1], jnp.int32)
    keys = jax.random.split(jax.random.key(0), 20000)
    for tau in (0.0, 1.0):
        g = jax.vmap(lambda k, t=tau: gsp.sample_goal(k, gsp.GoalSpace(counts), t))(keys)
        freq = np.bincount(np.asarray(g), minlength=6) / len(keys)
        w = np.where(np.asarray(counts) > 0, np.maximum(np.asarray(counts), 1.0) ** -tau, 0)
        np.testing.assert_allclose(freq, w / w.sum(), atol=0.015)


def test_entropy_and_coverage():
    counts = np.array([0, 3, 1, 0, 4])
    gs = gsp.GoalSpace(jnp.asarray(counts))
    p = counts[counts > 0] / counts.sum()
    np.testing.assert_allclose(float(gsp.entropy(gs)), -(p * np.log(p)).sum(), rtol=1e-6)
    assert int(gsp.coverage(gs)) == 3


# ---------------------------------------------------------------------------------------
# Closed-form values: a 3-cell corridor
# ---------------------------------------------------------------------------------------


def test_corridor_converges_to_discounted_values():
    """Cells 0 - 1 - 2 (goal 2), actions 0 = bump (stay), 1 = right. The trajectory
    0 -bump-> 0 -right-> 1 -right-> 2 swept many times converges to
    Q(1, right) = 1, Q(0, right) = γ, Q(0, bump) = γ², Q(1, bump) = γ (unseen: 0)."""
    gamma = 0.9
    tr = Transitions(
        s_tm1=jnp.array([0, 0, 1], jnp.int32),
        a_tm1=jnp.array([0, 1, 1], jnp.int32),
        s_t=jnp.array([0, 1, 2], jnp.int32),
        cell_t=jnp.array([0, 1, 2], jnp.int32),
        terminal_t=jnp.zeros(3, bool),
        phase=jnp.full(3, GO, jnp.int32),
    )
    lanes = SweepLanes(
        goal=jnp.array([2], jnp.int32), t_end=jnp.array([2], jnp.int32), repeats=jnp.array([400])
    )
    q = tabular_q.sweep(jnp.zeros((3, 3, 2)), tr, lanes, 0.5, gamma, 1)
    np.testing.assert_allclose(q[2, 1, 1], 1.0, atol=1e-5)
    np.testing.assert_allclose(q[2, 0, 1], gamma, atol=1e-5)
    np.testing.assert_allclose(q[2, 0, 0], gamma**2, atol=1e-5)
    assert float(q[2, 1, 0]) == 0.0  # never taken
    assert float(jnp.abs(q[:2]).max()) == 0.0  # other goals untouched


# ---------------------------------------------------------------------------------------
# Dynamics and evaluation against the env and MiniGrid
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("actions", ["native", "absolute"])
def test_transition_table_matches_env_steps(actions):
    cfg = pe_jax.config("MiniGrid-LavaGapS7-v0", actions=actions, layout_seed=3, **SMALL)
    task = imgep.make_task(cfg.task)
    layout = imgep.initial_layout(cfg)
    trans = np.asarray(imgep.transition_table(cfg, layout))
    rng = np.random.default_rng(0)
    env = task.reset_to(layout)
    step = jax.jit(task.step_absolute if actions == "absolute" else task.step)
    for _ in range(80):
        s = int(env.pos[1]) * task.width + int(env.pos[0])
        s = s * 4 + int(env.dir) if actions == "native" else s
        a = int(rng.integers(cfg.n_actions))
        env = step(env, a)
        s2 = int(env.pos[1]) * task.width + int(env.pos[0])
        s2 = s2 * 4 + int(env.dir) if actions == "native" else s2
        assert trans[s, a] == 2 * s2 + int(env.terminated)
        if bool(env.terminated):
            env = task.reset_to(layout)


def test_lava_absolute_run_and_evaluation_match_minigrid_baseline():
    """LavaCrossing (a drawn board), absolute moves, one sweep per distinct relabelled cell,
    first-index ties: the run keeps its invariants, and the JAX evaluation of the trained table
    equals the Python baseline's evaluation on the real MiniGrid env."""
    from benchmarks import baseline_tabular as bt

    cfg = pe_jax.config(
        "MiniGrid-LavaCrossingS9N1-v0",
        actions="absolute",
        her_unique=True,
        tie_break="first",
        layout_seed=2,
        total_steps=1_500,
        eval_every=750,
    )
    state, m = jax.jit(pe_jax.train)(cfg, jax.random.key(0))
    assert int(state.counts.sum()) == int(state.env_steps) + int(state.episodes) + 1
    lay = imgep.initial_layout(cfg)
    visited = np.asarray(state.counts).reshape(np.asarray(lay.walls).shape) > 0
    assert not (visited & np.asarray(lay.walls)).any()
    assert int(m["coverage"][-1]) > 5
    b = bt.Baseline(cfg, 0)
    b.q = np.asarray(state.q).transpose(1, 0, 2).copy()  # baseline is Q[s, g, a]
    assert b.evaluate() == pytest.approx(float(m["success"][-1]), abs=1e-6)
    assert float(m["success"][-1]) > 0.05


# ---------------------------------------------------------------------------------------
# The loop: invariants and transformations
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fourrooms_runs():
    """Two arms × two seeds of a short FourRooms run, one compiled program."""
    cfg = pe_jax.config("MiniGrid-FourRooms-v0", **SMALL)
    train = jax.jit(pe_jax.train)
    keys = jax.random.split(jax.random.key(42), 2)
    out = {}
    sizes = []
    for pe in (0.0, 1.0):
        for i in range(2):
            out[(pe, i)] = train(cfg.replace(post_explore=pe), keys[i])
            sizes.append(train._cache_size())
    assert len(set(sizes)) == 1, sizes  # both arms: one compiled program
    return cfg, train, keys, out


def test_budget_and_count_invariants(fourrooms_runs):
    cfg, _, _, out = fourrooms_runs
    for state, m in out.values():
        steps = np.asarray(m["env_steps"])
        targets = cfg.eval_every * np.arange(1, cfg.num_evals + 1)
        assert (steps >= targets).all() and (steps < targets + cfg.rollout_len).all()
        # every env step adds one count; every episode (and the init episode) its start
        assert int(state.counts.sum()) == int(state.env_steps) + int(state.episodes) + 1
        assert int(m["coverage"][-1]) == int((np.asarray(state.counts) > 0).sum())
        np.testing.assert_array_equal(m["visit_counts"][-1], state.counts)
        assert m["success"].shape == (cfg.num_evals,)
        assert np.all((0 <= m["success"]) & (m["success"] <= 1))
        assert not bool(state.pending)


def test_post_exploration_masks(fourrooms_runs):
    _, _, _, out = fourrooms_runs
    for (pe, _), (_, m) in out.items():
        phase = np.asarray(m["final_trace_phase"])
        assert m["final_trace_reached"]
        n_go, n_pe = int((phase == GO).sum()) - 1, int((phase == PE).sum())  # entry 0 = start
        if pe == 0.0:
            assert n_pe == 0
        else:
            assert 1 <= n_pe <= math.ceil(0.5 * n_go)
        # the trace is contiguous: go, then post-exploration, then padding
        assert (np.diff(np.where(phase == PAD, 3, phase)) >= 0).all()
        # the go part ends on the goal
        last_go = np.flatnonzero(phase == GO)[-1]
        np.testing.assert_array_equal(m["final_trace_pos"][last_go], m["final_trace_goal"])


def test_post_exploration_helps_coverage_early(fourrooms_runs):
    _, _, _, out = fourrooms_runs
    cov = {pe: np.mean([out[(pe, i)][1]["coverage"][-1] for i in range(2)]) for pe in (0, 1)}
    assert cov[1.0] > cov[0.0]


def test_same_key_bitwise_identical_different_keys_differ(fourrooms_runs):
    cfg, train, keys, out = fourrooms_runs
    state, m = train(cfg.replace(post_explore=1.0), keys[0])
    for k, v in m.items():
        np.testing.assert_array_equal(np.asarray(v), np.asarray(out[(1.0, 0)][1][k]), err_msg=k)
    np.testing.assert_array_equal(np.asarray(state.q), np.asarray(out[(1.0, 0)][0].q))
    m1 = out[(1.0, 1)][1]
    assert not np.array_equal(m["visit_counts"][-1], m1["visit_counts"][-1])
    assert not np.array_equal(m["trace_pos"], m1["trace_pos"])


def test_compiles_once_for_both_arms_and_eps(fourrooms_runs):
    cfg, train, keys, _ = fourrooms_runs
    # (the jit cache is shared by every jax.jit(pe_jax.train) of this process: count new entries)
    n = train._cache_size()
    train(cfg.replace(post_explore=0.0, eps=0.3), keys[0])
    train(cfg.replace(eps=0.0, tau=1.0, p_pe=0.25, alpha=0.5, her_fraction=0.2), keys[1])
    assert train._cache_size() == n


def test_vmap_over_seeds_and_eps_equals_loop(fourrooms_runs):
    cfg, train, keys, out = fourrooms_runs
    cfg = cfg.replace(post_explore=1.0)
    eps = jnp.array([0.1, 0.3])
    _, mv = jax.jit(jax.vmap(lambda e, k: pe_jax.train(cfg.replace(eps=e), k)))(eps, keys)
    _, m_eps = train(cfg.replace(eps=0.3), keys[1])
    for k in ("env_steps", "success", "coverage", "visit_counts", "trace_pos", "entropy"):
        np.testing.assert_array_equal(np.asarray(mv[k][0]), np.asarray(out[(1.0, 0)][1][k]))
        np.testing.assert_array_equal(np.asarray(mv[k][1]), np.asarray(m_eps[k]))


def test_chunked_equals_unchunked(fourrooms_runs):
    cfg, _, keys, out = fourrooms_runs
    cfg = cfg.replace(post_explore=1.0)
    tr = pe_jax.trainer(cfg)
    assert tr is imgep
    state = jax.jit(tr.init)(cfg, keys[0])
    run1 = jax.jit(tr.run_evals, static_argnums=2)
    chunks = []
    for _ in range(cfg.num_evals):
        state, m = run1(cfg, state, 1)
        chunks.append(m)
    fin = tr.final_metrics(cfg, state)
    ref = out[(1.0, 0)][1]
    for k in chunks[0]:
        got = np.concatenate([c[k] for c in chunks])
        np.testing.assert_array_equal(got, ref[k], err_msg=k)
    for k in fin:  # train stores the final metrics as final_<name> beside the per-eval ones
        np.testing.assert_array_equal(np.asarray(fin[k]), np.asarray(ref[f"final_{k}"]), err_msg=k)


def test_drawn_layout_depends_on_layout_seed_only():
    a = pe_jax.config("MiniGrid-LavaGapS7-v0", layout_seed=1)
    la = imgep.initial_layout(a)
    np.testing.assert_array_equal(la.lava, imgep.initial_layout(a.replace(eps=0.3)).lava)
    boards = {
        np.asarray(imgep.initial_layout(a.replace(layout_seed=s)).lava).tobytes() for s in range(10)
    }
    assert len(boards) > 3
    fr = pe_jax.config("MiniGrid-FourRooms-v0")
    from envs.gridworld import FOUR_ROOMS_PAPER

    np.testing.assert_array_equal(imgep.initial_layout(fr).walls, FOUR_ROOMS_PAPER.walls)


def test_tabular_sweep_touches_only_the_goals_slice_and_matches_numpy():
    """The module docstring said a sweep for goal ``g`` works on ``Q[:, g, :]``; the table is
    goal-major, ``Q[g, s, a]`` (``init`` gives ``(n_goals, n_states, n_actions)``), so it is
    ``Q[g]``. Reference: the update of the module docstring, one ``t`` after another."""
    from pe_jax.agents import tabular_q
    from pe_jax.post_explore import GO

    rng = np.random.default_rng(0)
    n_goals, n_states, n_actions, L = 5, 8, 3, 12
    s = rng.integers(0, n_states, L + 1)
    tr = tabular_q.Transitions(
        s_tm1=jnp.asarray(s[:-1], jnp.int32),
        a_tm1=jnp.asarray(rng.integers(0, n_actions, L), jnp.int32),
        s_t=jnp.asarray(s[1:], jnp.int32),
        cell_t=jnp.asarray(rng.integers(0, n_goals, L), jnp.int32),
        terminal_t=jnp.asarray(rng.random(L) < 0.1),
        phase=jnp.full((L,), GO, jnp.int32),
    )
    q0 = jnp.asarray(rng.random((n_goals, n_states, n_actions)), jnp.float32)
    g, t_end, alpha, gamma = 2, 9, 0.3, 0.9
    lanes = tabular_q.SweepLanes(
        goal=jnp.array([g], jnp.int32),
        t_end=jnp.array([t_end], jnp.int32),
        repeats=jnp.ones(1, jnp.int32),
    )
    q1 = np.asarray(tabular_q.sweep(q0, tr, lanes, alpha, gamma, width=2))
    ref = np.asarray(q0, np.float64).copy()
    for t in range(t_end + 1):
        r = float(tr.cell_t[t] == g)
        d = r or bool(tr.terminal_t[t])
        target = r + gamma * (1 - d) * ref[g, int(tr.s_t[t])].max()
        i = (g, int(tr.s_tm1[t]), int(tr.a_tm1[t]))
        ref[i] += alpha * (target - ref[i])
    others = [k for k in range(n_goals) if k != g]
    np.testing.assert_array_equal(q1[others], np.asarray(q0)[others])
    np.testing.assert_allclose(q1[g], ref[g], rtol=1e-5, atol=1e-6)
