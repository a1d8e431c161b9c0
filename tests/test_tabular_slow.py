"""Slow tier: the paper's FourRooms result and the statistical cross-check with the Python
baseline on the real MiniGrid env (``make test-all``)."""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pe_jax

pytestmark = pytest.mark.slow


def _jax_runs(cfg, n_seeds, seed=0):
    """Both arms × ``n_seeds`` seeds in one compiled call: metrics with leading axes (2, n)."""
    keys = jax.random.split(jax.random.key(seed), n_seeds)
    pe = jnp.array([0.0, 1.0])

    def arm(p):
        return jax.vmap(lambda k: pe_jax.train(cfg.replace(post_explore=p), k)[1])(keys)

    return jax.jit(jax.vmap(arm))(pe)


def _baseline(args):
    from benchmarks import baseline_tabular

    overrides, seed = args
    return baseline_tabular.run(dict(task="MiniGrid-FourRooms-v0", **overrides), seed)


def _se(x):
    return np.std(x, axis=0, ddof=1) / np.sqrt(x.shape[0])


def test_fourrooms_post_exploration_reaches_more_cells():
    """Paper board, ε = 0.1, 300k steps, 4 seeds per arm: with post-exploration the greedy
    policy reaches clearly more cells, and the agent has visited more of the board."""
    cfg = pe_jax.config("MiniGrid-FourRooms-v0", eps=0.1, total_steps=300_000, eval_every=25_000)
    m = _jax_runs(cfg, 4)
    success = np.asarray(m["success"])  # (arm, seed, eval)
    coverage = np.asarray(m["coverage"])
    off, on = success[0, :, -1], success[1, :, -1]
    gap = on.mean() - off.mean()
    assert gap > 0.05, (on, off)
    assert gap > 2 * np.sqrt(_se(on[:, None])[0] ** 2 + _se(off[:, None])[0] ** 2)
    # averaged over the second half of training as well
    assert success[1, :, 6:].mean() > success[0, :, 6:].mean() + 0.03
    assert coverage[1, :, -1].mean() >= coverage[0, :, -1].mean()


def test_jax_curves_agree_with_minigrid_baseline():
    """Same algorithm, independent random numbers: the success and coverage curves of the JAX
    version (8 seeds) and of the plain Python baseline on MiniGrid (3 seeds) agree within
    their standard errors, for both arms (60k steps, evaluation every 20k)."""
    overrides = dict(eps=0.1, total_steps=60_000, eval_every=20_000)
    cfg = pe_jax.config("MiniGrid-FourRooms-v0", **overrides)
    m = _jax_runs(cfg, 8, seed=1)
    jobs = [(dict(overrides, post_explore=p), s) for p in (0.0, 1.0) for s in range(3)]
    spawn = multiprocessing.get_context("spawn")  # no fork of a multithreaded JAX process
    with ProcessPoolExecutor(max_workers=2, mp_context=spawn) as ex:
        base = list(ex.map(_baseline, jobs))
    for arm in (0, 1):
        b = base[3 * arm : 3 * arm + 3]
        for key, slack in (("success", 0.03), ("coverage", 8.0)):
            jx = np.asarray(m[key][arm], np.float64)  # (8, n_evals)
            bs = np.stack([r[key] for r in b]).astype(np.float64)  # (3, n_evals)
            diff = np.abs(jx.mean(0) - bs.mean(0))
            tol = 3.0 * np.sqrt(_se(jx) ** 2 + _se(bs) ** 2) + slack
            assert (diff <= tol).all(), (arm, key, jx.mean(0), bs.mean(0), tol)
        # same budget accounting: evaluation points at the first episode end past k·eval_every
        steps = np.stack([r["env_steps"] for r in b])
        assert (steps >= cfg.eval_every * np.arange(1, cfg.num_evals + 1)).all()
