"""The report's statistics (:mod:`experiments.stats`) against hand-computed references."""

from __future__ import annotations

import numpy as np
import pytest


def test_one_run_has_no_bootstrap_interval():
    """One run gave the zero-width "95% interval" ``[v, v]``; a paired difference of one pair
    ``[d, d]``, which excludes 0 whenever ``d != 0``."""
    from experiments import stats as St

    iv = St.bootstrap_ci(np.array([0.3]))
    assert iv.mean == pytest.approx(0.3) and iv.n == 1
    assert not np.isfinite(iv.lo) and not np.isfinite(iv.hi)
    d = St.bootstrap_diff(np.array([0.9]), np.array([0.1]), np.array([0]))
    assert d.mean == pytest.approx(0.8) and not np.isfinite(d.lo) and not np.isfinite(d.hi)
    d = St.bootstrap_diff(np.array([0.9]), np.array([0.1, 0.2, 0.3]), paired=False)
    assert not np.isfinite(d.lo) and not np.isfinite(d.hi)
    # two runs do have an interval
    two = St.bootstrap_ci(np.array([0.3, 0.5]))
    assert two.lo == pytest.approx(0.3) and two.hi == pytest.approx(0.5)


def test_auc_hand_computed_on_uneven_evaluation_points():
    """Trapezoid AUC over env steps / the env-step range, computed by hand."""
    from experiments import stats as St

    x = np.array([[100, 200, 400], [50, 100, 150]])
    y = np.array([[0.0, 0.5, 1.0], [1.0, 1.0, 0.0]])
    # row 0: (100 * 0.25 + 200 * 0.75) / 300; row 1: (50 * 1 + 50 * 0.5) / 100
    np.testing.assert_allclose(St.normalised_auc(x, y), [175 / 300, 0.75], rtol=1e-12)
    np.testing.assert_allclose(St.normalised_auc(np.array([[7]]), np.array([[0.4]])), [0.4])


def test_stratified_and_paired_bootstrap_against_a_loop_reference():
    """Percentile bootstrap, stratified by group and paired, against a plain loop with its own
    random stream (Monte Carlo agreement)."""
    from experiments import stats as St

    rng = np.random.default_rng(11)
    g = np.repeat([0, 1, 2], [4, 6, 5])
    a = rng.normal(g * 0.3, 0.2)
    b = a - 0.05 + rng.normal(0, 0.05, a.size)
    ref_rng = np.random.default_rng(99)
    means, diffs = [], []
    for _ in range(20000):
        idx = np.concatenate(
            [ref_rng.choice(np.flatnonzero(g == k), (g == k).sum()) for k in range(3)]
        )
        means.append(a[idx].mean())
        diffs.append(a[idx].mean() - b[idx].mean())
    iv = St.bootstrap_ci(a, g, n_resamples=20000)
    d = St.bootstrap_diff(a, b, g, n_resamples=20000)
    assert iv.mean == pytest.approx(a.mean()) and d.mean == pytest.approx(a.mean() - b.mean())
    lo, hi = np.quantile(means, [0.025, 0.975])
    assert iv.lo == pytest.approx(lo, abs=0.01) and iv.hi == pytest.approx(hi, abs=0.01)
    lo, hi = np.quantile(diffs, [0.025, 0.975])
    assert d.lo == pytest.approx(lo, abs=0.005) and d.hi == pytest.approx(hi, abs=0.005)
    # stratification narrows the interval here (group means differ): unstratified is wider
    flat = St.bootstrap_ci(a, n_resamples=20000)
    assert flat.hi - flat.lo > iv.hi - iv.lo
