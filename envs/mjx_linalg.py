"""Cholesky factor and solve in plain JAX ops for MJX's physics (no LAPACK custom calls).

Why: MJX factors the mass matrix (``smooth.factor_m``) and, with the Newton solver, the
constraint Hessian (``solver._update_gradient``) with ``jax.scipy.linalg.cho_factor`` /
``cho_solve``. On the CPU, jaxlib 0.10's LAPACK kernel for a batched ``potrf`` splits the
batch over XLA's intra-op thread pool and blocks until the pieces are done; when XLA runs as
many such kernels at once as the pool has threads, every thread waits and the program never
finishes (seen here: FetchReach with 10 vmapped seeds hangs after compiling, all threads idle,
two of them in ``CholeskyFactorization`` -> ``ParallelBatchMap`` -> ``BlockingCounter::Wait``;
``tests/test_mjx_linalg.py`` has a four-line reproducer). The functions below do the same
algebra with ordinary XLA ops, which vmap into batched elementwise work and never call back
into the thread pool.

:func:`plain_cholesky` is a context manager the tasks wrap around their MJX physics calls
while they are traced: inside it ``jax.scipy.linalg.cho_factor`` and ``cho_solve`` are these
functions, outside it they are JAX's own (restored on exit, also on error). Which
implementation the tasks use is :func:`mode` (environment variable ``PE_JAX_MJX_CHOLESKY``):

* ``"auto"`` (default): plain JAX ops on the CPU backend, JAX's own elsewhere (cuSOLVER on
  a GPU has no such deadlock);
* ``"jax"``: plain JAX ops on every backend;
* ``"native"``: JAX's own everywhere (reproduces the CPU deadlock at 10 FetchReach seeds).

The factorisation is the right-looking Cholesky–Banachiewicz recursion, for a symmetric
positive definite ``A = L Lᵀ`` and ``j = 0 … n-1``::

    L[j, j] = sqrt(S[j, j]),   L[i, j] = S[i, j] / L[j, j]   (i > j),
    S <- S - L[:, j] L[:, j]ᵀ  (on the trailing block i, k > j),

with ``S`` starting at ``A``; the solve is forward substitution ``L y = b`` then backward
substitution ``Lᵀ x = y``. Results equal LAPACK's to rounding (float32: ~1e-6 relative on
well-conditioned matrices; tested against NumPy).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import jax.scipy.linalg

from envs.base import env_switch, swapped

MODES = ("auto", "jax", "native")
ENV_VAR = "PE_JAX_MJX_CHOLESKY"


def mode() -> str:
    """The configured implementation: ``PE_JAX_MJX_CHOLESKY`` or ``"auto"``.

    Raises:
      ValueError: the variable holds something other than ``auto``, ``jax`` or ``native``.
    """
    return env_switch(ENV_VAR, MODES)


def use_plain(backend: str | None = None) -> bool:
    """Whether the tasks trace MJX with the plain-JAX Cholesky on ``backend`` (default: JAX's
    default backend), following :func:`mode`."""
    m = mode()
    if m != "auto":
        return m == "jax"
    return (backend or jax.default_backend()) == "cpu"


def _cholesky_lower_2d(a: jax.Array) -> jax.Array:
    """``L`` with ``a = L Lᵀ`` for one ``(n, n)`` matrix (only the lower triangle is read).

    A ``fori_loop`` over the ``n`` columns (an unrolled loop measured no faster on the CPU and
    compiled ~20 % slower)."""
    n = a.shape[-1]
    idx = jnp.arange(n)

    def column(j: jax.Array, s: jax.Array) -> jax.Array:
        d = jnp.sqrt(s[j, j])
        col = jnp.where(idx > j, s[:, j] / d, 0.0)
        s = s - col[:, None] * col[None, :]  # touches only the trailing block i, k > j
        return s.at[:, j].set(jnp.where(idx == j, d, col))

    s = jnp.tril(a) + jnp.tril(a, -1).T  # symmetric from the lower triangle (LAPACK's 'L')
    return jnp.tril(jax.lax.fori_loop(0, n, column, s))


def cholesky_lower(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor of ``a`` (shape ``(..., n, n)``, symmetric positive definite).

    Non-positive-definite input gives NaN entries (as JAX's own ``cholesky``)."""
    a = jnp.asarray(a)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"cholesky_lower needs square matrices (..., n, n), got {a.shape}")
    return jnp.vectorize(_cholesky_lower_2d, signature="(n,n)->(n,n)")(a)


def _solve_lower_2d(low: jax.Array, b: jax.Array) -> jax.Array:
    """``x`` with ``L Lᵀ x = b`` for one factor ``(n, n)`` and ``b`` of shape ``(n, k)``:
    forward substitution ``L y = b``, then backward substitution ``Lᵀ x = y``."""
    n = low.shape[-1]

    def forward(i: jax.Array, y: jax.Array) -> jax.Array:  # y[k >= i] are still 0
        return y.at[i].set((b[i] - low[i] @ y) / low[i, i])

    y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(b))

    def backward(r: jax.Array, x: jax.Array) -> jax.Array:  # x[k <= i] are still 0
        i = n - 1 - r
        return x.at[i].set((y[i] - low[:, i] @ x) / low[i, i])

    return jax.lax.fori_loop(0, n, backward, jnp.zeros_like(b))


def cho_factor(
    a: jax.Array, lower: bool = False, overwrite_a: bool = False, check_finite: bool = True
) -> tuple[jax.Array, bool]:
    """Drop-in for ``jax.scipy.linalg.cho_factor``: ``(c, lower)`` with ``c`` the lower factor
    ``L`` (``lower=True``) or the upper factor ``Lᵀ`` (zeros in the other triangle).

    ``overwrite_a`` and ``check_finite`` are accepted for signature compatibility and ignored
    (as JAX's own)."""
    del overwrite_a, check_finite
    low = cholesky_lower(a)
    return (low if lower else jnp.swapaxes(low, -1, -2)), lower


def cho_solve(
    c_and_lower: tuple[jax.Array, bool],
    b: jax.Array,
    overwrite_b: bool = False,
    check_finite: bool = True,
) -> jax.Array:
    """Drop-in for ``jax.scipy.linalg.cho_solve``: ``x`` with ``A x = b`` for the factor
    ``(c, lower)`` of :func:`cho_factor`. ``b`` is ``(..., n)`` or ``(..., n, k)``."""
    del overwrite_b, check_finite
    c, lower = c_and_lower
    low = c if lower else jnp.swapaxes(c, -1, -2)
    b = jnp.asarray(b)
    if b.ndim == low.ndim - 1:  # vector right-hand side(s)
        return jnp.vectorize(
            lambda m, v: _solve_lower_2d(m, v[:, None])[:, 0], signature="(n,n),(n)->(n)"
        )(low, b)
    return jnp.vectorize(_solve_lower_2d, signature="(n,n),(n,k)->(n,k)")(low, b)


@contextlib.contextmanager
def plain_cholesky(enabled: bool | None = None) -> Iterator[None]:
    """Within the block, ``jax.scipy.linalg.cho_factor`` / ``cho_solve`` are the plain-JAX
    :func:`cho_factor` / :func:`cho_solve` (``enabled=None``: per :func:`use_plain`).

    Meant to wrap the *tracing* of MJX calls (``mjx.forward``, ``mjx.solve``, ``mjx.step``);
    it swaps module attributes, so don't trace other Cholesky code in another thread at the
    same time. The originals come back on exit, also after an exception.
    """
    if enabled is None:
        enabled = use_plain()
    if not enabled:
        yield
        return
    with swapped(jax.scipy.linalg, cho_factor=cho_factor, cho_solve=cho_solve):
        yield
