"""envs.mjx_linalg: the plain-JAX Cholesky the MJX tasks trace on the CPU.

References: NumPy's ``linalg.cholesky`` / ``linalg.solve`` and JAX's own
``jax.scipy.linalg.cho_factor`` conventions. The deadlock it avoids (jaxlib 0.10, CPU)
reproduces with JAX's own Cholesky in four lines::

    a = batch of 8192 SPD 15x15 matrices
    f = jax.jit(lambda a: sum(jnp.linalg.cholesky(a + i).sum() for i in range(4)))
    f(a).block_until_ready()   # on a 2-core machine: never returns, all threads idle

``test_independent_batched_factorisations_finish`` runs the same program with the plain-JAX
factorisation in a subprocess under a timeout.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import jax.scipy.linalg
import numpy as np
import pytest

import envs
from envs import mjx_linalg as ML


def _spd(rng: np.random.Generator, shape: tuple[int, ...], n: int) -> np.ndarray:
    x = rng.normal(size=(*shape, n, n))
    return x @ np.swapaxes(x, -1, -2) + n * np.eye(n)


@pytest.mark.parametrize("n", [1, 2, 7, 15])
def test_cholesky_matches_numpy(n):
    a = _spd(np.random.default_rng(n), (3, 2), n)
    low = np.asarray(ML.cholesky_lower(jnp.asarray(a, jnp.float32)))
    ref = np.linalg.cholesky(a)
    assert low.shape == a.shape
    np.testing.assert_allclose(low, ref, rtol=2e-5, atol=2e-5 * np.abs(ref).max())
    assert np.all(np.triu(low, 1) == 0)


def test_cholesky_reads_the_lower_triangle_only():
    a = _spd(np.random.default_rng(0), (), 6)
    garbage = a + np.triu(np.full((6, 6), 7.0), 1)  # upper triangle wrong, lower right
    low = np.asarray(ML.cholesky_lower(jnp.asarray(garbage, jnp.float32)))
    np.testing.assert_allclose(low, np.linalg.cholesky(a), rtol=2e-5, atol=2e-5)


def test_not_positive_definite_gives_nan():
    a = -np.eye(3, dtype=np.float32)
    assert np.isnan(np.asarray(ML.cholesky_lower(jnp.asarray(a)))).any()


@pytest.mark.parametrize("lower", [False, True])
def test_cho_factor_convention_matches_jax(lower):
    a = jnp.asarray(_spd(np.random.default_rng(1), (4,), 9), jnp.float32)
    c, lo = ML.cho_factor(a, lower=lower)
    c_ref, lo_ref = jax.scipy.linalg.cho_factor(a, lower=lower)
    assert lo == lo_ref == lower
    tri = np.tril if lower else np.triu  # JAX's own leaves the other triangle arbitrary
    np.testing.assert_allclose(tri(np.asarray(c)), tri(np.asarray(c_ref)), rtol=2e-5, atol=2e-5)


@pytest.mark.parametrize("lower", [False, True])
@pytest.mark.parametrize("rhs", [(), (3,)])
def test_cho_solve_matches_numpy(lower, rhs):
    rng = np.random.default_rng(2)
    a = _spd(rng, (5,), 8)
    b = rng.normal(size=(5, 8, *rhs))
    x = np.asarray(
        ML.cho_solve(ML.cho_factor(jnp.asarray(a, jnp.float32), lower), jnp.asarray(b, jnp.float32))
    )
    ref = np.linalg.solve(a, b if rhs else b[..., None])
    ref = ref if rhs else ref[..., 0]
    assert x.shape == b.shape
    np.testing.assert_allclose(x, ref, rtol=1e-4, atol=1e-5)


def test_grad_through_plain_cholesky():
    """jax.grad of a quadratic form through the solve equals the analytic ``2 A⁻¹ b``-type
    gradient (checks the ops differentiate, as MJX's may be differentiated by users)."""
    a = jnp.asarray(_spd(np.random.default_rng(3), (), 5), jnp.float32)

    def f(b):
        return jnp.sum(b * ML.cho_solve(ML.cho_factor(a), b))

    b = jnp.arange(5.0)
    np.testing.assert_allclose(
        np.asarray(jax.grad(f)(b)), 2 * np.linalg.solve(np.asarray(a), np.asarray(b)), rtol=1e-4
    )


def test_context_swaps_and_restores():
    orig = (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve)
    with ML.plain_cholesky(True):
        assert jax.scipy.linalg.cho_factor is ML.cho_factor
        assert jax.scipy.linalg.cho_solve is ML.cho_solve
        with ML.plain_cholesky(True):  # nested: still plain, restored to plain
            pass
        assert jax.scipy.linalg.cho_factor is ML.cho_factor
    assert (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve) == orig
    with pytest.raises(RuntimeError, match="boom"), ML.plain_cholesky(True):
        raise RuntimeError("boom")
    assert (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve) == orig
    with ML.plain_cholesky(False):
        assert jax.scipy.linalg.cho_factor is orig[0]


def test_mode_from_environment(monkeypatch):
    monkeypatch.delenv(ML.ENV_VAR, raising=False)
    assert ML.mode() == "auto"
    assert ML.use_plain("cpu") and not ML.use_plain("gpu")
    monkeypatch.setenv(ML.ENV_VAR, "jax")
    assert ML.use_plain("gpu")
    monkeypatch.setenv(ML.ENV_VAR, "native")
    assert not ML.use_plain("cpu")
    monkeypatch.setenv(ML.ENV_VAR, "lapack")
    with pytest.raises(ValueError, match=ML.ENV_VAR):
        ML.mode()


@pytest.mark.parametrize("task", ["FetchReach-v4", "PointUMaze-v1"])
def test_task_step_has_no_lapack_cholesky_on_cpu(task, monkeypatch):
    """The traced physics step has no Cholesky primitive, so no LAPACK potrf (auto mode, CPU); with
    ``PE_JAX_MJX_CHOLESKY=native`` it does (checked on PointUMaze, so the check can see one)."""
    env = envs.make(task, physics="mjx")
    state = jax.eval_shape(env.reset, jax.random.key(0))
    action = jax.ShapeDtypeStruct((env.action_size,), jnp.float32)
    batch = jax.tree.map(lambda s: jax.ShapeDtypeStruct((4, *s.shape), s.dtype), state)
    act = jax.ShapeDtypeStruct((4, *action.shape), action.dtype)
    monkeypatch.delenv(ML.ENV_VAR, raising=False)

    def primitives() -> str:  # a fresh function each time, so no trace is reused
        return str(jax.make_jaxpr(jax.vmap(lambda s, a: env.step(s, a)))(batch, act))

    assert "cholesky" not in primitives()  # lax.linalg.cholesky lowers to LAPACK potrf
    if task == "PointUMaze-v1":  # the cheaper one to trace shows the check can see one
        monkeypatch.setenv(ML.ENV_VAR, "native")
        assert "cholesky" in primitives()


@pytest.mark.slow
def test_independent_batched_factorisations_finish():
    """Four independent batched factorisations in one program (the shape that deadlocks with
    JAX's LAPACK kernel on a 2-core CPU) finish with the plain-JAX one."""
    code = textwrap.dedent(
        """
        import jax, jax.numpy as jnp
        from envs import mjx_linalg as ML
        x = jax.random.normal(jax.random.key(0), (8192, 15, 15))
        a = x @ jnp.swapaxes(x, -1, -2) + 15 * jnp.eye(15)
        f = jax.jit(lambda a: sum(ML.cholesky_lower(a + i).sum() for i in range(4)))
        for _ in range(20):
            f(a).block_until_ready()
        print("finished")
        """
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "finished" in out.stdout
