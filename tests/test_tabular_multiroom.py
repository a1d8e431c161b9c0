"""The tabular IMGEP on tasks whose state is more than ``(cell, dir)``: the task's tabular
index (MultiRoom's door bits) and extra actions (toggle) in the tabulated dynamics, and
MultiRoom N2-S4 training with post-exploration on and off (doors opened, only reachable cells
visited, the budget kept)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import pe_jax
from envs.multiroom import TOGGLE
from pe_jax import imgep
from pe_jax.post_explore import PAD

MR = "MiniGrid-MultiRoom-N2-S4-v0"


def test_gridtask_tabular_index_is_cell_dir_and_inverts():
    """The gridworlds' default tabular index is ``cell · 4 + dir`` (``cell`` with one
    direction), ``from_tabular_index`` inverts it, and they add no action."""
    task = envs.make("MiniGrid-LavaGapS7-v0")
    st = task.reset(jax.random.key(0))
    assert task.extra_actions == () and task.states_per_cell(4) == 4
    assert task.n_tabular_states(4) == task.n_cells * 4 and task.n_tabular_states(1) == 49
    idx = jnp.arange(task.n_tabular_states(4), dtype=jnp.int32)
    back = jax.vmap(lambda i: task.from_tabular_index(st, i))(idx)
    cell = np.asarray(back.pos[:, 1] * task.width + back.pos[:, 0])
    np.testing.assert_array_equal(cell * 4 + np.asarray(back.dir), np.arange(idx.shape[0]))
    np.testing.assert_array_equal(np.asarray(task.tabular_index(back)), np.arange(idx.shape[0]))
    np.testing.assert_array_equal(np.asarray(task.tabular_index(back, 1)), cell)


def test_config_actions_on_multiroom():
    """MultiRoom's agent has left/right/forward and toggle; absolute moves are refused (the
    cell toggle acts on depends on the direction); the gridworlds keep 3 and 4 actions."""
    assert pe_jax.config(MR).n_actions == 4
    assert pe_jax.config("MiniGrid-FourRooms-v0").n_actions == 3
    assert pe_jax.config("MiniGrid-FourRooms-v0", actions="absolute").n_actions == 4
    with pytest.raises(ValueError, match="config field 'actions'"):
        pe_jax.config(MR, actions="absolute")


def test_multiroom_transition_table_matches_env_steps_with_toggle():
    """Every tabulated transition on a random walk (toggle included) equals the task's own
    step: agent action 3 is MiniGrid's toggle, and the state index carries the door bit."""
    cfg = pe_jax.config(MR, layout_seed=5, total_steps=400, eval_every=200)
    task = imgep.make_task(MR)
    layout = imgep.initial_layout(cfg)
    trans = np.asarray(imgep.transition_table(cfg, layout))
    assert trans.shape == (task.n_tabular_states(4), 4)
    rng = np.random.default_rng(0)
    step = jax.jit(task.step)
    index = jax.jit(task.tabular_index)
    env = task.reset_to(layout)
    toggled_open = 0
    for _ in range(250):
        s = int(index(env))
        a = int(rng.choice(4, p=[0.2, 0.2, 0.35, 0.25]))
        env = step(env, TOGGLE if a == 3 else a)
        toggled_open += int(a == 3 and bool(env.door_open[0]))
        assert trans[s, a] == 2 * int(index(env)) + int(env.terminated)
        if bool(env.terminated):
            env = task.reset_to(layout)
    assert toggled_open > 0  # the walk opened the door at least once


@pytest.fixture(scope="module")
def multiroom_runs():
    """Two seeds × PE on/off on N2-S4 (one drawn board), 2,000 env steps each."""
    cfg = pe_jax.config(MR, total_steps=2_000, eval_every=500, layout_seed=1)
    train = jax.jit(jax.vmap(lambda pe, k: pe_jax.train(cfg.replace(post_explore=pe), k)))
    pe = jnp.array([1.0, 1.0, 0.0, 0.0])
    keys = jnp.concatenate([jax.random.split(jax.random.key(0), 2)] * 2)
    state, metrics = train(pe, keys)
    return cfg, jax.device_get(state), jax.device_get(metrics)


def test_multiroom_training_opens_doors_and_visits_only_reachable_cells(multiroom_runs):
    """With post-exploration every seed leaves room 0 through the door (cells of room 1
    visited and reached by the greedy policy); no run visits a cell outside the reachable
    set, and every run keeps the budget. (On this board and budget PE off stays in room 0.)"""
    cfg, state, m = multiroom_runs
    task = imgep.make_task(MR)
    layout = imgep.initial_layout(cfg)
    reach = np.asarray(task.reachable(layout)).reshape(-1)
    (x0, y0), (w0, h0) = np.asarray(layout.room_top[0]), np.asarray(layout.room_size[0])
    xs, ys = np.meshgrid(np.arange(task.width), np.arange(task.height))
    room0 = ((xs >= x0) & (xs < x0 + w0) & (ys >= y0) & (ys < y0 + h0)).reshape(-1)
    beyond = reach & ~room0  # room 1's interior (the door is on room 0's wall)
    assert beyond.sum() >= 4
    visits = np.asarray(m["final_visit_counts"])
    assert np.all(visits[:, ~reach] == 0)
    pe_on = np.array([True, True, False, False])  # the fixture's runs 0, 1
    assert np.all((visits[pe_on][:, beyond] > 0).sum(1) >= 1), visits[:, beyond]
    # the greedy policy opens the door too (in a run): success above room 0's share of the
    # evaluation cells (reachable cells but the start, which lies in room 0)
    share0 = ((reach & room0).sum() - 1) / (reach.sum() - 1)
    assert m["success"][pe_on, -1].max() > share0, m["success"]
    assert np.all(m["coverage"][:, -1] == (visits > 0).sum(1))
    assert np.all(m["final_env_steps"] >= cfg.total_steps)
    assert np.all(m["final_env_steps"] < cfg.total_steps + cfg.rollout_len)
    # the Q-table covers every door state, the transition table the toggle action
    assert state.q.shape[1:] == (task.n_cells, task.n_cells * 8, 4)
    assert np.all((m["trace_phase"] != PAD).sum(-1) > 0)


def test_multiroom_post_exploration_changes_the_run(multiroom_runs):
    """The PE switch is live on MultiRoom: the same key gives other visit counts."""
    _, _, m = multiroom_runs
    v = np.asarray(m["final_visit_counts"])
    assert not np.array_equal(v[0], v[2]) and not np.array_equal(v[1], v[3])
