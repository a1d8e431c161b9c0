"""The flat transition ring (``DeepConfig.replay = "transitions"``) against a NumPy ring, its
'future' relabelling, and the trainer with it against the slot layout."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from pe_jax import replay
from tests.test_ddpg_toy import _run, toy_config
from tests.test_replay import _random_episodes, _success


def _np_append(ring: dict, ptr: int, eps: replay.Episodes) -> int:
    """NumPy reference: append each episode's valid steps to ``ring`` (dict of arrays)."""
    cap = ring["left"].shape[0]
    for j in range(len(eps.length)):
        L = int(eps.length[j])
        for t in range(L):
            ring["obs"][ptr] = eps.obs[j, t]
            ring["obs_next"][ptr] = eps.obs[j, t + 1]
            ring["ag_next"][ptr] = eps.ag[j, t + 1]
            ring["g"][ptr] = eps.g[j]
            ring["actions"][ptr] = eps.actions[j, t]
            ring["left"][ptr] = L - t
            ptr = (ptr + 1) % cap
    return ptr


def test_store_matches_numpy_ring_across_wraps():
    rng = np.random.default_rng(0)
    cap, T = 23, 5
    buf = replay.init_flat_buffer(cap, 3, 2, 2)
    ring = {k: np.zeros(np.shape(v), np.float32) for k, v in buf.data._asdict().items()}
    ring["left"] = np.zeros(cap, np.int32)
    store = jax.jit(replay.store_flat)
    ptr = total = 0
    for i in range(12):  # 12 stores of up to 2 x 5 steps: wraps the 23 rows more than once
        eps = _random_episodes(rng, 2, T, lengths=rng.integers(0, T + 1, 2))
        buf = store(buf, eps)
        ptr = _np_append(ring, ptr, eps)
        total += int(np.sum(eps.length))
        assert int(buf.ptr) == ptr and int(buf.size) == min(total, cap), i
        for k, v in buf.data._asdict().items():
            np.testing.assert_array_equal(np.asarray(v), ring[k], err_msg=f"{k} after store {i}")
    assert total > 2 * cap


def test_store_refuses_more_rows_than_the_ring():
    buf = replay.init_flat_buffer(7, 1, 1, 1)
    with pytest.raises(ValueError, match=">= 8 rows"):
        replay.store_flat(buf, _random_episodes(np.random.default_rng(0), 2, 4, 1, 1, 1))


def test_sampled_rows_and_future_goals_after_wraps():
    # episode j's rows carry g = j and ag_next = 1000 j + step: a future goal must be a later
    # step of the same episode, uniform over them, and rows uniform over those held
    rng = np.random.default_rng(1)
    cap, T = 40, 6
    buf = replay.init_flat_buffer(cap, 1, 1, 1)
    j = 0
    for _ in range(12):
        L = rng.integers(1, T + 1, 2)
        ids = np.asarray([j, j + 1], np.float32)
        j += 2
        ag = (1000 * ids[:, None] + np.arange(T + 1)[None, :]).astype(np.float32)[..., None]
        eps = replay.Episodes(
            obs=ag, ag=ag, g=ids[:, None], actions=np.zeros((2, T, 1), np.float32), length=L
        )
        buf = replay.store_flat(buf, eps)
    assert int(buf.size) == cap
    B = 100_000
    idx = jax.jit(lambda k: replay.sample_flat_index(k, buf.data.left, buf.size, B, 0.8))(
        jax.random.key(3)
    )
    row, her, fut = (np.asarray(x) for x in idx)
    ep = np.asarray(buf.data.g)[:, 0]
    step = np.asarray(buf.data.ag_next)[:, 0] - 1000 * ep - 1  # step index of each row
    left = np.asarray(buf.data.left)
    assert np.all(ep[fut] == ep[row])  # the same episode, never an overwritten one
    off = (step[fut] - step[row]).astype(np.int64)
    assert np.all(off >= 0) and np.all(off < left[row])
    np.testing.assert_allclose(np.bincount(row, minlength=cap) / B, 1 / cap, atol=0.004)
    assert abs(her.mean() - 0.8) < 0.005
    sel = left[row] == 4  # rows with 4 transitions to go: offsets 0..3 equally likely
    assert sel.sum() > 1000
    f = np.bincount(off[sel], minlength=4) / sel.sum()
    np.testing.assert_allclose(f, 0.25, atol=0.02)


def test_same_batches_as_the_slot_layout_until_it_overwrites():
    rng = np.random.default_rng(2)
    T = 8
    slots = replay.init_buffer(10, T, 3, 2, 2)
    flat = replay.init_flat_buffer(10 * T, 3, 2, 2)
    for lengths in ([8, 3], [0, 5], [1, 8], [2, 0]):  # empty slots included
        eps = _random_episodes(rng, 2, T, lengths=lengths)
        slots, flat = replay.store(slots, eps), replay.store(flat, eps)
    assert int(replay.held(slots)) == int(replay.held(flat)) == 27
    a = replay.batch_sampler(slots, 512, 0.8, _success)(jax.random.key(5))
    b = replay.batch_sampler(flat, 512, 0.8, _success)(jax.random.key(5))
    for k in a._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)), k)
    assert 0 < np.mean(np.asarray(a.r) == 0) < 1


def test_config_sizes_the_ring_in_transitions():
    cfg = toy_config(replay="transitions", buffer_size=1000)
    assert cfg.buffer_transitions == 1000
    # at least one cycle's rows (2 rollouts x 30-step slots)
    assert toy_config(replay="transitions", buffer_size=10).buffer_transitions == 60
    with pytest.raises(ValueError, match="'replay'"):
        toy_config(replay="ring")
    with pytest.raises(ValueError, match="'buffer_slack'.*replay='transitions'"):
        toy_config(replay="transitions", buffer_slack=4.0)


# post_explore is a leaf of the config: both values run the same two compiled programs, so
# they share one xdist worker and compile once (``--dist loadgroup`` in the Makefile).
@pytest.mark.xdist_group("replay_flat_bitwise")
@pytest.mark.parametrize("pe", [1.0, 0.0])
def test_training_is_bitwise_the_slot_layout_until_it_overwrites(pe):
    # both layouts big enough never to overwrite in 400 steps: the same run, bit for bit
    key = jax.random.key(7)
    s_slots, m_slots = _run(toy_config(post_explore=pe, buffer_size=1000, buffer_slack=10.0), key)
    s_flat, m_flat = _run(toy_config(post_explore=pe, buffer_size=1000, replay="transitions"), key)
    assert isinstance(s_flat.buffer, replay.FlatBuffer)
    for k in m_slots:
        np.testing.assert_array_equal(np.asarray(m_slots[k]), np.asarray(m_flat[k]), k)
    for a, b in zip(jax.tree.leaves(s_slots.agent), jax.tree.leaves(s_flat.agent), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    steps = np.asarray(m_flat["env_steps"])
    np.testing.assert_array_equal(np.asarray(m_flat["replay_transitions"]), steps)


def test_small_ring_keeps_buffer_size_transitions():
    cfg = toy_config(replay="transitions", buffer_size=150)
    state, m = _run(cfg, jax.random.key(8))
    steps = np.asarray(m["env_steps"])
    np.testing.assert_array_equal(
        np.asarray(m["replay_transitions"]), np.minimum(steps, cfg.buffer_transitions)
    )
    assert steps[-1] > 150 and int(state.buffer.size) == 150
    assert np.all(np.asarray(state.buffer.data.left) >= 1)  # every row is a valid transition
    for k in ("success", "actor_loss", "critic_loss"):
        assert np.all(np.isfinite(np.asarray(m[k]))), k
