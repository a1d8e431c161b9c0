"""Summary statistics over seeds: per-run scalars and percentile-bootstrap confidence intervals.

Per run (one row of a results file):

* final value: the metric at the last evaluation point;
* normalised area under the curve,
  ``AUC = (1 / (x_K - x_1)) · Σ_k (x_{k+1} - x_k) · (y_k + y_{k+1}) / 2`` (trapezoid rule over
  the evaluation points ``x_k`` = env steps), which for a success curve in [0, 1] lies in
  [0, 1] (1 = solved from the first evaluation on).

Across runs, the percentile bootstrap: resample the runs with replacement ``B`` times, take the
mean of each resample, and report the ``α/2`` and ``1 - α/2`` quantiles of those means.
Resampling is **stratified** by group when groups are given (each ε value or layout keeps its
number of runs, as in the balanced design that the curves average over); if some group has a
single run, the runs are resampled unstratified. For a difference
between two arms run on the same seeds and layouts, runs are resampled **paired** (the same
indices for both arms). A fixed NumPy seed makes every interval reproducible. A single run
has no interval (its resamples are all equal): ``lo`` and ``hi`` are NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

DEFAULT_RESAMPLES = 5000
DEFAULT_SEED = 20230101


class Interval(NamedTuple):
    """A point estimate (mean over runs) with its bootstrap interval ``[lo, hi]``."""

    mean: float
    lo: float
    hi: float
    n: int


def final_value(curves: np.ndarray) -> np.ndarray:
    """The last evaluation of each run: ``curves[:, -1]`` for ``curves`` ``(n_runs, K)``."""
    curves = np.asarray(curves, dtype=np.float64)
    return curves[:, -1]


def normalised_auc(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Trapezoid area under ``y`` over ``x``, divided by the x-range, per run.

    Args:
      x: env steps ``(n_runs, K)`` or ``(K,)``, increasing.
      y: metric ``(n_runs, K)``.

    Returns:
      ``(n_runs,)``. With a single evaluation point the area is the value itself.
    """
    y = np.asarray(y, dtype=np.float64)
    x = np.broadcast_to(np.asarray(x, dtype=np.float64), y.shape)
    if y.shape[-1] == 1:
        return y[:, 0]
    dx = np.diff(x, axis=-1)
    area = np.sum(dx * 0.5 * (y[:, 1:] + y[:, :-1]), axis=-1)
    span = x[:, -1] - x[:, 0]
    return area / np.where(span > 0, span, 1.0)


def _strata(n: int, groups: np.ndarray | None) -> list[np.ndarray]:
    """Run indices per stratum; a single stratum when ``groups`` is None or when some group
    has only one run (resampling a lone run within its group would have no variance)."""
    if groups is None:
        return [np.arange(n)]
    groups = np.asarray(groups)
    if groups.shape != (n,):
        raise ValueError(f"groups has shape {groups.shape}, expected ({n},)")
    strata = [np.flatnonzero(groups == g) for g in np.unique(groups)]
    if min(len(s) for s in strata) < 2:
        return [np.arange(n)]
    return strata


def resample_indices(
    n: int,
    groups: np.ndarray | None = None,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> np.ndarray:
    """Bootstrap indices ``(n_resamples, n)``: runs drawn with replacement within each group."""
    rng = np.random.default_rng(seed)
    cols = []
    for idx in _strata(n, groups):
        draw = rng.integers(0, len(idx), size=(n_resamples, len(idx)))
        cols.append(idx[draw])
    return np.concatenate(cols, axis=1)


def bootstrap_ci(
    values: np.ndarray,
    groups: np.ndarray | None = None,
    *,
    n_resamples: int = DEFAULT_RESAMPLES,
    level: float = 0.95,
    seed: int = DEFAULT_SEED,
) -> Interval:
    """Mean of ``values`` over runs with its percentile-bootstrap interval.

    Args:
      values: one scalar per run, ``(n_runs,)``. NaNs are not allowed.
      groups: optional stratum label per run (e.g. ε or layout index).
      n_resamples: number of bootstrap resamples ``B`` (≥ 2000 recommended).
      level: coverage of the interval, e.g. 0.95.
      seed: NumPy seed of the resampling (fixed, so reports are reproducible).

    With a single run ``lo`` and ``hi`` are NaN (no interval).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"values must be a non-empty 1-d array, got shape {values.shape}")
    if values.size < 2:
        return Interval(float(values.mean()), np.nan, np.nan, int(values.size))
    idx = resample_indices(values.size, groups, n_resamples, seed)
    means = values[idx].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return Interval(float(values.mean()), float(lo), float(hi), int(values.size))


def bootstrap_diff(
    a: np.ndarray,
    b: np.ndarray,
    groups: np.ndarray | None = None,
    *,
    paired: bool = True,
    n_resamples: int = DEFAULT_RESAMPLES,
    level: float = 0.95,
    seed: int = DEFAULT_SEED,
) -> Interval:
    """``mean(a) - mean(b)`` with its percentile-bootstrap interval.

    ``paired=True`` (arms run on the same seeds and layouts, row ``i`` of ``a`` and of ``b``
    share seed and layout) resamples the same run indices for both arms; otherwise each arm is
    resampled independently (with a different stream). With a single run (pair), or an arm of
    a single run when unpaired, ``lo`` and ``hi`` are NaN (no interval).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    q = (1.0 - level) / 2.0
    if paired:
        if a.shape != b.shape:
            raise ValueError(f"paired difference needs equal shapes, got {a.shape} and {b.shape}")
        idx = resample_indices(a.size, groups, n_resamples, seed)
        diffs = a[idx].mean(axis=1) - b[idx].mean(axis=1)
        n = a.size
    else:
        ia = resample_indices(a.size, None, n_resamples, seed)
        ib = resample_indices(b.size, None, n_resamples, seed + 1)
        diffs = a[ia].mean(axis=1) - b[ib].mean(axis=1)
        n = min(a.size, b.size)
    lo, hi = np.quantile(diffs, [q, 1.0 - q]) if min(a.size, b.size) >= 2 else (np.nan, np.nan)
    return Interval(float(a.mean() - b.mean()), float(lo), float(hi), int(n))


def mean_and_se(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over runs and its standard error ``s / sqrt(n)`` (``s`` with ``ddof=1``; 0 if n=1)."""
    curves = np.asarray(curves, dtype=np.float64)
    n = curves.shape[0]
    mean = curves.mean(axis=0)
    if n < 2:
        return mean, np.zeros_like(mean)
    return mean, curves.std(axis=0, ddof=1) / np.sqrt(n)
