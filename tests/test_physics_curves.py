"""Learning curves of the deep trainer on the MuJoCo C engine against MJX: the same statistics.

The two physics backends take different float paths (C in float64 with the full contact
solver, the MJX port in float32), so runs with the same key part after a few steps and the
curves are not bitwise equal. What must hold is that the backend does not change the
*results*: for the same seeds, each metric at each evaluation has the same distribution over
seeds. Checked per (metric, evaluation) with Welch's two-sample t-test at a
Bonferroni-corrected level (family-wise false-alarm rate :data:`ALPHA`), and the difference of
the seed means must stay within :data:`SE_BOUND` standard errors of the difference (the
seed-to-seed spread sets the tolerance; with identical values on both sides the difference
must be exactly zero).

``python -m tests.test_physics_curves`` prints the per-evaluation means, spreads and p-values.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

TASK = "PointUMaze-v1"
SEEDS = 8
OVERRIDES = dict(total_steps=3000, eval_every=1000, hidden=(64, 64))
METRICS = ("coverage", "entropy", "success", "task_success")
ALPHA = 0.01  # family-wise: each of the (metric, evaluation) tests runs at ALPHA / n_tests
SE_BOUND = 4.0  # |mean_c - mean_mjx| <= SE_BOUND * SE(difference)


def curves(physics: str, task: str = TASK, seeds: int = SEEDS, **overrides) -> dict:
    """Metrics ``(seeds, num_evals)`` of ``seeds`` vmapped runs (keys ``split(key(0))``) of
    the deep trainer on ``task`` with ``task_options=(("physics", physics),)``."""
    import jax

    import pe_jax

    cfg = pe_jax.config(task, task_options=(("physics", physics),), **{**OVERRIDES, **overrides})
    # the C engine is a host engine: its runs go on the CPU also where a GPU is the default
    device = jax.devices("cpu")[0] if physics == "c" else jax.devices()[0]
    with jax.default_device(device):
        keys = jax.random.split(jax.random.key(0), seeds)
        _, metrics = jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))(cfg, keys)
    return {k: np.asarray(v, np.float64) for k, v in jax.device_get(metrics).items()}


def welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """``(mean(a) - mean(b), SE of the difference, two-sided p)`` of Welch's t-test over the
    first axis (``p = 1`` where both samples are constant and equal, ``0`` where constant and
    different)."""
    from scipy import stats

    diff = float(a.mean() - b.mean())
    se = math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    if se == 0.0:
        return diff, 0.0, 1.0 if diff == 0.0 else 0.0
    return diff, se, float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def compare(c: dict, mjx: dict, metrics=METRICS) -> list[dict]:
    """One row per (metric, evaluation): means, spreads, difference, its SE and p-value."""
    rows = []
    for m in metrics:
        if np.all(np.isnan(c[m])) and np.all(np.isnan(mjx[m])):
            continue
        for i in range(c[m].shape[1]):
            a, b = c[m][:, i], mjx[m][:, i]
            diff, se, p = welch(a, b)
            rows.append(
                dict(
                    metric=m,
                    eval=i,
                    env_steps=int(np.median(c["env_steps"][:, i])),
                    c_mean=float(a.mean()),
                    c_sd=float(a.std(ddof=1)),
                    mjx_mean=float(b.mean()),
                    mjx_sd=float(b.std(ddof=1)),
                    diff=diff,
                    se=se,
                    p=p,
                )
            )
    return rows


def violations(rows: list[dict], alpha: float = ALPHA, se_bound: float = SE_BOUND) -> list:
    """The rows where the two backends' curves differ: Bonferroni-corrected p below
    ``alpha``, or a mean difference beyond ``se_bound`` standard errors."""
    level = alpha / max(len(rows), 1)
    return [r for r in rows if r["p"] < level or abs(r["diff"]) > se_bound * r["se"]]


def _row(a: np.ndarray, b: np.ndarray) -> dict:
    """One comparison row of the samples ``a``, ``b``."""
    diff, se, p = welch(a, b)
    return dict(diff=diff, se=se, p=p)


def test_the_comparison_rejects_a_shift_and_accepts_equal_samples():
    """The criterion has power at this seed count: a shift of 6 spreads is flagged; the same
    values in another order, or equal constants, are not; different constants are."""
    a = np.random.default_rng(0).normal(0.5, 0.05, SEEDS)
    assert violations([_row(a, a + 0.3)])
    assert not violations([_row(a, a[::-1].copy())])
    same = np.full(SEEDS, 0.25)
    assert welch(same, same) == (0.0, 0.0, 1.0) and not violations([_row(same, same)])
    assert violations([_row(same, same + 0.1)])


@pytest.mark.slow
def test_c_physics_learning_curves_match_mjx():
    """8 seeds of PointUMaze (3 evaluations of 1000 env steps) on each backend: coverage,
    entropy, success and task success agree per evaluation (several minutes: MJX compiles)."""
    c = curves("c")
    mjx = curves("mjx")
    # the backends differ bit-wise (else this test would check nothing about statistics)
    assert not np.array_equal(c["coverage"], mjx["coverage"])
    assert np.all(c["env_steps"] >= OVERRIDES["eval_every"] * np.arange(1, 4))
    rows = compare(c, mjx)
    assert len(rows) == c["coverage"].shape[1] * len(METRICS) == 3 * len(METRICS)
    bad = violations(rows)
    assert not bad, "C and MJX curves differ:\n" + "\n".join(map(str, bad))


#: FetchReach on MJX-Warp against the C engine: 2 evaluations of 1000 env steps, each on 10
#: episodes of the task's own goals (the 135-goal set would make the CPU build of Warp slow).
FETCH_OVERRIDES = dict(total_steps=2000, eval_every=1000, eval_goal_set=False)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["FetchReach-v4", "PointUMaze-v1"])
def test_warp_physics_learning_curves_match_c(task):
    """8 seeds on MJX-Warp and on MuJoCo's C engine: coverage, entropy and task success agree
    per evaluation (needs warp-lang; on a CPU its CPU build, some minutes: PointUMaze's Warp
    runs took 271 s on the 2-core CPU)."""
    from envs.mujoco_c import warp_installed

    if not warp_installed():
        pytest.skip("needs the warp-lang package")
    extra = FETCH_OVERRIDES if task == "FetchReach-v4" else {}
    warp = curves("warp", task, **extra)
    c = curves("c", task, **extra)
    assert not np.array_equal(warp["coverage"], c["coverage"])
    rows = compare(warp, c)
    assert {r["metric"] for r in rows} >= {"coverage", "entropy", "task_success"}
    assert len({r["eval"] for r in rows}) == (2 if task == "FetchReach-v4" else 3)
    bad = violations(rows)
    assert not bad, "MJX-Warp and C curves differ:\n" + "\n".join(map(str, bad))


def main() -> int:
    """Print the comparison table of two backends (``--task``, ``--seeds``, ``--physics A,B``;
    FetchReach gets :data:`FETCH_OVERRIDES`)."""
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default=TASK)
    p.add_argument("--seeds", type=int, default=SEEDS)
    p.add_argument("--physics", default="c,mjx", help="two backends, e.g. warp,c")
    a = p.parse_args()
    names = a.physics.split(",")
    if len(names) != 2:
        p.error(f"--physics needs two backends, e.g. c,mjx; got {a.physics!r}")
    import time

    extra = FETCH_OVERRIDES if a.task == "FetchReach-v4" else {}
    out = {}
    for physics in names:
        t0 = time.perf_counter()
        out[physics] = curves(physics, a.task, a.seeds, **extra)
        print(f"{physics}: {time.perf_counter() - t0:.0f} s (compile + run)", flush=True)
    x, y = names
    rows = compare(out[x], out[y])
    for r in rows:
        print(
            f"{r['metric']:>12} eval {r['eval']} @{r['env_steps']:>5}: {x} {r['c_mean']:.3f}±"
            f"{r['c_sd']:.3f}  {y} {r['mjx_mean']:.3f}±{r['mjx_sd']:.3f}  diff {r['diff']:+.3f}"
            f" (SE {r['se']:.3f}, {abs(r['diff']) / r['se'] if r['se'] else 0:.2f} SE)"
            f"  p {r['p']:.3f}"
        )
    bad = violations(rows)
    print(f"{len(rows)} tests at level {ALPHA}/{len(rows)}: {len(bad)} violations")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
