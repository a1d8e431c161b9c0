"""Binned goal space against NumPy / SciPy references."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from pe_jax import goal_bins

LOW = np.asarray([-1.0, 0.0, 2.0], np.float32)
HIGH = np.asarray([1.0, 3.0, 2.5], np.float32)


def test_bin_index_matches_numpy():
    rng = np.random.default_rng(0)
    n_bins = 7
    x = rng.uniform(LOW - 0.2, HIGH + 0.2, (5000, 3)).astype(np.float32)
    c = np.clip(np.floor((x - LOW) / (HIGH - LOW) * n_bins), 0, n_bins - 1).astype(int)
    ref = np.ravel_multi_index(tuple(c.T), (n_bins,) * 3)
    got = np.asarray(goal_bins.bin_index(jnp.asarray(x), LOW, HIGH, n_bins))
    np.testing.assert_array_equal(got, ref)
    # box corners land in the corner bins
    assert int(goal_bins.bin_index(jnp.asarray(LOW), LOW, HIGH, n_bins)) == 0
    assert int(goal_bins.bin_index(jnp.asarray(HIGH), LOW, HIGH, n_bins)) == n_bins**3 - 1


def test_add_visits_matches_numpy():
    rng = np.random.default_rng(1)
    x = rng.uniform(LOW, HIGH, (40, 3)).astype(np.float32)
    valid = rng.uniform(size=40) < 0.6
    counts = goal_bins.add_visits(jnp.zeros(64, jnp.int32), x, valid, LOW, HIGH, 4)
    ref = np.zeros(64, int)
    np.add.at(ref, np.asarray(goal_bins.bin_index(x, LOW, HIGH, 4))[valid], 1)
    np.testing.assert_array_equal(np.asarray(counts), ref)
    assert int(goal_bins.coverage(counts)) == np.count_nonzero(ref)


def test_probs_entropy():
    counts = np.asarray([0, 1, 4, 0, 9, 2])
    for tau in (0.0, 0.5, 2.0):
        w = np.where(counts > 0, (1.0 / np.maximum(counts, 1)) ** tau, 0.0)
        np.testing.assert_allclose(
            np.asarray(goal_bins.bin_probs(jnp.asarray(counts), tau)), w / w.sum(), rtol=1e-5
        )
    np.testing.assert_allclose(
        float(goal_bins.entropy(jnp.asarray(counts))), scipy.stats.entropy(counts), rtol=1e-5
    )
    assert float(goal_bins.entropy(jnp.zeros(4, jnp.int32))) == 0.0


def test_sample_goal_distribution_and_uniform_in_bin():
    n_bins = 3
    low, high = LOW[:2], HIGH[:2]
    counts = np.zeros(9, np.int32)
    counts[[0, 4, 8]] = [1, 4, 16]
    tau = 1.0
    keys = jax.random.split(jax.random.key(0), 60_000)
    g = jax.jit(
        jax.vmap(lambda k: goal_bins.sample_goal(k, jnp.asarray(counts), tau, low, high, n_bins))
    )(keys)
    g = np.asarray(g)
    b = np.asarray(goal_bins.bin_index(g, low, high, n_bins))
    freq = np.bincount(b, minlength=9) / len(b)
    p = np.asarray(goal_bins.bin_probs(jnp.asarray(counts), tau))
    np.testing.assert_allclose(freq, p, atol=0.01)
    assert set(np.unique(b)) == {0, 4, 8}  # only visited bins
    # uniform inside the bin: position within bin 4 has mean 0.5 and variance 1/12 per dim
    w = (high - low) / n_bins
    u = (g[b == 4] - low) / w - 1.0
    assert np.all((u >= 0) & (u <= 1))
    np.testing.assert_allclose(u.mean(0), 0.5, atol=0.02)
    np.testing.assert_allclose(u.var(0), 1 / 12, atol=0.01)
