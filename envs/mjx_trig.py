"""float32 sine and cosine rounded from float64 for MJX's physics on accelerators.

Why: the point robot's floor contact is decided by round-off (``tests/test_point_maze_floor.py``).
The sphere touches the floor at distance 0 up to the last bit of ``w² + z²``, the z entry of
its body's rotation matrix, with ``w = cos(θ/2)``, ``z = sin(θ/2)`` of its hinge angle (MJX's
``math.axis_angle_to_quat``). The contact's friction acts only where that sum rounds below 1.
On the 512 states of the floor test, XLA's float32 ``cos`` and ``sin`` on a GPU (H200) gave
the correctly rounded value in 438 and 463 states and one ulp *above* it in 65 and 48 (XLA on
the CPU: 507 and 501, the few misses either way). The sum then rounds below 1 less often
(14.5 % of the states against 20.5 % with correctly rounded factors). So MJX on a GPU gives
the robot the floor's friction in fewer states than the C engine (float64) and the CPU port,
and its robot moves faster (more one-step speeds above the C engine's than below it,
p ≈ 1e-9). Matrix products in full float32, the plain-JAX Cholesky and flushing denormals
did not change that; the trigonometric functions' last bit does.

:func:`sin` and :func:`cos` compute float32 arguments in float64 (inside
``jax.enable_x64``) and round the result to float32: the correctly rounded float32 value
except in rare near-ties, on every backend. :func:`accurate_trig` is a context manager the
point mazes' MJX port (:mod:`envs.point_umaze`) wraps around the tracing of its physics and
kinematic update: inside it ``jax.numpy.sin`` and ``jax.numpy.cos`` are these two (restored on
exit, also on error). Which it uses is :func:`mode` (environment variable
``PE_JAX_MJX_TRIG``):

* ``"auto"`` (default): float64-rounded on accelerators, XLA's own on the CPU (nearly correctly
  rounded there; the CPU's results keep their bits);
* ``"f64"``: float64-rounded on every backend;
* ``"native"``: XLA's own everywhere (the GPU's results as before).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import jax
import jax.numpy as jnp

from envs.base import env_switch, swapped

MODES = ("auto", "f64", "native")
ENV_VAR = "PE_JAX_MJX_TRIG"

_NATIVE_SIN = jnp.sin
_NATIVE_COS = jnp.cos


def mode() -> str:
    """The configured implementation: ``PE_JAX_MJX_TRIG`` or ``"auto"``.

    Raises:
      ValueError: the variable holds something other than ``auto``, ``f64`` or ``native``.
    """
    return env_switch(ENV_VAR, MODES)


def use_f64(backend: str | None = None) -> bool:
    """Whether the tasks trace MJX with :func:`sin` / :func:`cos` on ``backend`` (default:
    JAX's default backend), following :func:`mode`."""
    m = mode()
    if m != "auto":
        return m == "f64"
    return (backend or jax.default_backend()) != "cpu"


def _rounded(native, x: jax.Array) -> jax.Array:
    x = jnp.asarray(x)
    if x.dtype != jnp.float32:
        return native(x)
    with jax.enable_x64(True):
        return native(x.astype(jnp.float64)).astype(jnp.float32)


def sin(x: jax.Array) -> jax.Array:
    """``sin`` of a float32 array computed in float64 and rounded to float32 (other dtypes:
    ``jax.numpy.sin`` itself)."""
    return _rounded(_NATIVE_SIN, x)


def cos(x: jax.Array) -> jax.Array:
    """``cos`` of a float32 array computed in float64 and rounded to float32 (other dtypes:
    ``jax.numpy.cos`` itself)."""
    return _rounded(_NATIVE_COS, x)


@contextlib.contextmanager
def accurate_trig(enabled: bool | None = None) -> Iterator[None]:
    """Within the block, ``jax.numpy.sin`` / ``cos`` are :func:`sin` / :func:`cos`
    (``enabled=None``: per :func:`use_f64`).

    Meant to wrap the *tracing* of MJX calls (``mjx.forward``, ``mjx.step``); it swaps module
    attributes, so don't trace other code in another thread at the same time. The originals
    come back on exit, also after an exception.
    """
    if enabled is None:
        enabled = use_f64()
    if not enabled:
        yield
        return
    with swapped(jnp, sin=sin, cos=cos):
        yield
