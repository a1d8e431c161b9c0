"""``updates_per_step``: learning blocks paced by environment steps instead of by cycles.

On the pure-JAX toy task of ``tests/test_ddpg_toy.py`` (fast to compile). The reference
schedule (one block of ``n_batches`` gradient steps per cycle) is checked against the cycles
recorded in the replay buffer; the paced one against its rule,
``grad_steps = n_batches * floor(r * env_steps / n_batches)`` after every cycle.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import pe_jax
from tests.test_ddpg_toy import toy_config


def _train(cfg, key):
    return jax.jit(pe_jax.train)(cfg, key)


def test_reference_schedule_is_one_block_per_cycle():
    cfg = toy_config()
    state, m = _train(cfg, jax.random.key(3))
    # cycles = the goal-space initialisation cycle (1 episode) + n_rollouts episodes per cycle
    n_eps = int(np.sum(np.asarray(state.buffer.data.length) > 0))
    cycles = 1 + (n_eps - 1) // cfg.n_rollouts_per_cycle
    assert (n_eps - 1) % cfg.n_rollouts_per_cycle == 0
    assert int(m["grad_steps"][-1]) == cfg.n_batches * cycles == cfg.n_batches * int(state.blocks)
    assert np.all(np.diff(np.asarray(m["grad_steps"])) > 0)


@pytest.mark.parametrize("rate", [0.05, 3.0])
def test_paced_schedule_follows_env_steps(rate):
    cfg = toy_config(updates_per_step=rate)
    _, m = _train(cfg, jax.random.key(4))
    steps = np.asarray(m["env_steps"], np.float64)
    expect = cfg.n_batches * np.floor(rate * steps / cfg.n_batches)
    np.testing.assert_array_equal(np.asarray(m["grad_steps"]), expect)
    for k in ("actor_loss", "critic_loss", "success"):
        assert np.all(np.isfinite(np.asarray(m[k]))), k
    assert not np.any(np.asarray(m["nonfinite"]))


def test_paced_without_a_block_owed_leaves_the_agent_untrained():
    # 400 env steps at r = 0.005 owe floor(2 / 4) = 0 blocks: the networks stay at their init
    cfg = toy_config(updates_per_step=0.005)
    key = jax.random.key(6)
    state, m = _train(cfg, key)
    assert np.all(np.asarray(m["grad_steps"]) == 0)
    fresh = pe_jax.trainer(cfg).init(cfg, key)
    for a, b in zip(
        jax.tree.leaves(fresh.agent.actor), jax.tree.leaves(state.agent.actor), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # ... while the reference schedule trains them
    ref, _ = _train(toy_config(), key)
    assert any(
        not np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(
            jax.tree.leaves(fresh.agent.actor), jax.tree.leaves(ref.agent.actor), strict=True
        )
    )


@pytest.mark.slow  # compiles two programs; vmap = loop holds trainer-wide (test_ddpg_toy)
def test_paced_vmap_equals_loop_and_is_deterministic():
    # the block loop has a per-run trip count; under vmap it must still give each run its own
    cfg = toy_config(updates_per_step=0.5, post_explore=1.0)
    keys = jax.random.split(jax.random.key(12), 2)
    _, mv = jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))(cfg, keys)
    for i in range(2):
        _, mi = _train(cfg, keys[i])
        _, mj = _train(cfg, keys[i])
        for k in ("env_steps", "grad_steps", "coverage", "visit_counts"):
            np.testing.assert_array_equal(np.asarray(mv[k][i]), np.asarray(mi[k]), err_msg=k)
        for k in mi:
            np.testing.assert_array_equal(np.asarray(mi[k]), np.asarray(mj[k]), err_msg=k)
    assert not np.array_equal(np.asarray(mv["critic_loss"][0]), np.asarray(mv["critic_loss"][1]))


@pytest.mark.parametrize("bad", [0, 0.0, -1.0, float("inf"), float("nan"), "1", True])
def test_updates_per_step_validation(bad):
    with pytest.raises(ValueError, match="'updates_per_step'"):
        toy_config(updates_per_step=bad)


def test_updates_per_step_needs_a_block_size():
    with pytest.raises(ValueError, match="'updates_per_step' needs n_batches >= 1"):
        toy_config(updates_per_step=0.5, n_batches=0)
    assert toy_config(updates_per_step=2).updates_per_step == 2


def test_replay_transitions_metric_counts_what_the_buffer_holds():
    # 4 slots of slot_len 30: the toy's episodes overwrite them long before 400 steps; the
    # metric is the sum of the valid lengths in the buffer, not the steps taken
    small = toy_config(buffer_size=40, buffer_slack=3.0)
    assert small.buffer_episodes == 4
    state, m = _train(small, jax.random.key(9))
    held = int(np.sum(np.asarray(state.buffer.data.length)))
    assert int(m["replay_transitions"][-1]) == held < int(m["env_steps"][-1])
    big = toy_config(buffer_slack=20.0)  # 267 slots: nothing is overwritten
    _, mb = _train(big, jax.random.key(9))
    np.testing.assert_array_equal(np.asarray(mb["replay_transitions"]), np.asarray(mb["env_steps"]))
