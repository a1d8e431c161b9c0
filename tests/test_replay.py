"""Replay buffer and 'future' relabelling against a NumPy port of the reference sampler
(TianhongDai/hindsight-experience-replay ``her_modules/her.py``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pe_jax import replay

THRESH = 0.05


def _success(ag, g):
    return jnp.linalg.norm(ag - g, axis=-1) < THRESH


def _np_reward(ag_next, g):
    # reference FetchReach compute_reward: -(d > threshold)
    return -(np.linalg.norm(ag_next - g, axis=-1) > THRESH).astype(np.float32)


def np_reference_sampler(episode_batch, episode_idxs, t_samples, her_u, fut_u, future_p):
    """The reference ``sample_her_transitions`` with its random draws passed in."""
    T = episode_batch["actions"].shape[1]
    transitions = {k: episode_batch[k][episode_idxs, t_samples].copy() for k in episode_batch}
    her_indexes = np.where(her_u < future_p)
    future_offset = (fut_u * (T - t_samples)).astype(int)
    future_t = (t_samples + 1 + future_offset)[her_indexes]
    transitions["g"][her_indexes] = episode_batch["ag"][episode_idxs[her_indexes], future_t]
    transitions["r"] = _np_reward(transitions["ag_next"], transitions["g"])
    return transitions


def _random_episodes(rng, n, T, obs_dim=3, goal_dim=2, act_dim=2, lengths=None):
    ag = np.cumsum(rng.normal(0, 0.03, (n, T + 1, goal_dim)), 1).astype(np.float32)
    return replay.Episodes(
        obs=rng.normal(size=(n, T + 1, obs_dim)).astype(np.float32),
        ag=ag,
        g=(ag[:, -1] + rng.normal(0, 0.03, (n, goal_dim))).astype(np.float32),
        actions=rng.uniform(-1, 1, (n, T, act_dim)).astype(np.float32),
        length=np.full((n,), T, np.int32) if lengths is None else np.asarray(lengths, np.int32),
    )


def test_gather_matches_reference_sampler():
    rng = np.random.default_rng(0)
    n, T, B, k = 6, 50, 2000, 4
    future_p = 1 - 1 / (1 + k)
    eps = _random_episodes(rng, n, T)
    ep_idx = rng.integers(0, n, B)
    t = rng.integers(0, T, B)
    her_u = rng.uniform(size=B).astype(np.float32)
    fut_u = rng.uniform(size=B).astype(np.float32)
    ref_batch = {
        "obs": eps.obs,
        "ag": eps.ag,
        "g": np.repeat(eps.g[:, None], T, 1),
        "actions": eps.actions,
        "obs_next": eps.obs[:, 1:],
        "ag_next": eps.ag[:, 1:],
    }
    ref = np_reference_sampler(
        ref_batch, ep_idx, t, her_u.astype(np.float64), fut_u.astype(np.float64), future_p
    )
    length = jnp.asarray(eps.length)[ep_idx]
    idx = replay.SampleIndex(
        ep=jnp.asarray(ep_idx, jnp.int32),
        t=jnp.asarray(t, jnp.int32),
        her=jnp.asarray(her_u < future_p),
        future_t=replay.future_index(jnp.asarray(t), length, jnp.asarray(fut_u)),
    )
    tr = jax.jit(lambda d, i: replay.gather(d, i, _success))(eps, idx)
    np.testing.assert_array_equal(np.asarray(tr.obs), ref["obs"])
    np.testing.assert_array_equal(np.asarray(tr.obs_next), ref["obs_next"])
    np.testing.assert_array_equal(np.asarray(tr.actions), ref["actions"])
    np.testing.assert_array_equal(np.asarray(tr.ag_next), ref["ag_next"])
    np.testing.assert_array_equal(np.asarray(tr.g), ref["g"])
    np.testing.assert_array_equal(np.asarray(tr.r), ref["r"])
    # the test is not vacuous: both rewards occur, and most goals were relabelled
    assert 0 < np.mean(ref["r"] == 0) < 1
    assert np.mean(her_u < future_p) > 0.75


def test_sample_index_distribution_variable_lengths():
    lengths = jnp.asarray([5, 0, 3, 1], jnp.int32)
    B = 200_000
    idx = jax.jit(lambda k: replay.sample_index(k, lengths, B, 0.8))(jax.random.key(0))
    ep, t, her, ft = (np.asarray(x) for x in idx)
    L = np.asarray(lengths)[ep]
    assert np.all(t >= 0) and np.all(t < L)  # only valid transitions, never the empty slot
    assert np.all(ft >= t + 1) and np.all(ft <= L)  # future goals inside the valid part
    # uniform over the 9 valid transitions
    flat = np.asarray([0, 5, 5, 8])[ep] + t
    freq = np.bincount(flat, minlength=9) / B
    np.testing.assert_allclose(freq, np.full(9, 1 / 9), atol=0.004)
    assert abs(her.mean() - 0.8) < 0.005
    # future index uniform over {t+1, ..., L}: episode 0, t = 1 -> {2, 3, 4, 5}
    sel = (ep == 0) & (t == 1)
    f = np.bincount(ft[sel], minlength=6)[2:] / sel.sum()
    np.testing.assert_allclose(f, np.full(4, 0.25), atol=0.02)


def test_sample_her_rewards_consistent_with_success():
    rng = np.random.default_rng(1)
    eps = _random_episodes(rng, 4, 10, lengths=[10, 4, 7, 2])
    tr = jax.jit(lambda k, d: replay.sample_her_transitions(k, d, 4096, 0.8, _success))(
        jax.random.key(2), eps
    )
    ok = np.linalg.norm(np.asarray(tr.ag_next) - np.asarray(tr.g), axis=-1) < THRESH
    np.testing.assert_array_equal(np.asarray(tr.r), ok.astype(np.float32) - 1)
    assert 0 < ok.mean() < 1


def test_store_fifo_wraps():
    buf = replay.init_buffer(3, 4, 1, 1, 1)

    def eps(ids):
        n = len(ids)
        v = np.asarray(ids, np.float32)
        return replay.Episodes(
            obs=np.broadcast_to(v[:, None, None], (n, 5, 1)),
            ag=np.broadcast_to(v[:, None, None], (n, 5, 1)),
            g=v[:, None],
            actions=np.zeros((n, 4, 1), np.float32),
            length=np.asarray([i + 1 for i in ids], np.int32) % 5,
        )

    store = jax.jit(replay.store_episodes)
    buf = store(buf, eps([1, 2]))
    assert int(buf.ptr) == 2 and int(buf.size) == 2
    buf = store(buf, eps([3, 4]))
    assert int(buf.ptr) == 1 and int(buf.size) == 3
    np.testing.assert_array_equal(np.asarray(buf.data.g[:, 0]), [4, 2, 3])
    np.testing.assert_array_equal(np.asarray(buf.data.length), [0, 3, 4])


def test_precomputed_cumulative_lengths_give_the_same_batch():
    # the learner passes cumsum(length) once per block; the batch must not change
    from pe_jax import replay as rp

    length = jnp.array([0, 3, 7, 1, 0, 5], jnp.int32)
    key = jax.random.key(4)
    a = rp.sample_index(key, length, 64, 0.8)
    b = rp.sample_index(key, length, 64, 0.8, jnp.cumsum(length))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert np.all(np.asarray(length)[np.asarray(a.ep)] > np.asarray(a.t))  # valid steps only
