"""Several MuJoCo-Warp physics steps in one MJX-Warp call (FetchReach's 20 substeps).

``mjx.step`` on MJX-Warp (``impl="warp"``) is one XLA custom call into MuJoCo-Warp, and MJX
marshals the 168 arrays of the model and data into and out of it: on a GPU that costs about
80 XLA kernels a call beside MuJoCo-Warp's own (34 fusions and 47 copies in the substep loop of
FetchReach, ``benchmarks.warp_step``), so that at 20 copies a call is bound by launches (0.45 ms
on an H200) and an env step of 20 substeps by twenty of them. :func:`multi_step` runs the
whole loop in one call instead: MJX's own step wrapper (its shim and marshalling, unchanged)
with MuJoCo-Warp's ``step`` replaced by ``n`` of them, each after ``kinematics``, ``com_pos``
and ``com_vel`` (``velocities="refresh"``: the weld's ``J̇v`` then reads the velocity terms of
the step's own state, as :meth:`envs.fetch_reach.FetchReach._warp_velocities` gives them, here
with MuJoCo-Warp's ``com_vel``). Warp captures the loop as one CUDA graph.

It is built from MJX's private functions (``mujoco.mjx.warp.forward._step_jax_impl`` and
``_step_shim``, of ``mujoco-mjx`` 3.17): a copy of each with its module's names, where the name
of MuJoCo-Warp's module resolves to :class:`_Loop`. :func:`available` says whether this
``mujoco-mjx`` has them.
"""

from __future__ import annotations

import functools
import types
from typing import Any

#: The private MJX-Warp functions :func:`multi_step` is built from.
_NEEDED = ("_step_jax_impl", "_step_shim", "mjwarp")


#: ``velocities`` of :func:`multi_step`: before each step, ``"refresh"`` runs kinematics,
#: ``com_pos`` and ``com_vel``; ``"carry"`` does so before the first step only and ``com_vel``
#: alone before the others (from the ``cdof`` of the step before); ``"none"`` nothing.
VELOCITIES = ("refresh", "carry", "none")


class _Loop:
    """Stands for MuJoCo-Warp's module inside the copied shim: ``step`` runs ``n`` steps, each
    after the velocity terms of ``velocities`` (:data:`VELOCITIES`); every other name is
    MuJoCo-Warp's."""

    def __init__(self, module: Any, n: int, velocities: str):
        self._module, self._n, self._velocities = module, int(n), velocities

    def step(self, m: Any, d: Any) -> None:
        w = self._module
        for i in range(self._n):
            if self._velocities == "refresh" or (self._velocities == "carry" and i == 0):
                w.kinematics(m, d)
                w.com_pos(m, d)
            if self._velocities != "none":
                w.com_vel(m, d)
            w.step(m, d)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)


def available() -> bool:
    """Whether MJX-Warp (``warp-lang`` importable) has the functions :func:`multi_step` needs."""
    try:
        from mujoco.mjx.warp import forward
    except ImportError:
        return False
    return all(hasattr(forward, name) for name in _NEEDED)


def _copy(fn: types.FunctionType, names: dict) -> types.FunctionType:
    out = types.FunctionType(fn.__code__, names, fn.__name__, fn.__defaults__, fn.__closure__)
    out.__kwdefaults__ = fn.__kwdefaults__
    out.__annotations__ = dict(fn.__annotations__)
    out.__qualname__ = fn.__qualname__
    out.__module__ = fn.__module__
    return out


@functools.cache
def multi_step(n: int, velocities: str = "refresh"):
    """``f(m, d) -> d``: ``n`` MuJoCo-Warp steps of ``d`` (a MJX-Warp ``mjx.Data``) in one call,
    each after the velocity terms of ``velocities`` (:data:`VELOCITIES`); ``vmap``-able as
    ``mjx.step`` is (one call for the batch). Cached per ``(n, velocities)``.

    Raises:
      ValueError: ``n < 1`` or ``velocities`` not in :data:`VELOCITIES`.
      RuntimeError: this ``mujoco-mjx`` lacks the functions it is built from (:func:`available`).
    """
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if velocities not in VELOCITIES:
        raise ValueError(f"velocities must be one of {VELOCITIES}, got {velocities!r}")
    if not available():
        raise RuntimeError(
            "envs.warp_substeps needs mujoco-mjx's MJX-Warp step wrapper "
            f"(mujoco.mjx.warp.forward: {', '.join(_NEEDED)}); this mujoco-mjx has not got it"
        )
    import jax
    from mujoco.mjx.warp import ffi, forward

    names = dict(forward.__dict__)
    names["mjwarp"] = _Loop(forward.mjwarp, n, velocities)
    # the shim is MJX's function wrapped by ffi.format_args_for_warp: copy the function inside
    shim = getattr(forward._step_shim, "__wrapped__", forward._step_shim)
    names["_step_shim"] = ffi.format_args_for_warp(_copy(shim, names))
    impl = _copy(forward._step_jax_impl, names)

    @jax.custom_batching.custom_vmap
    @ffi.marshal_jax_warp_callable
    def steps(m, d):
        return impl(m, d)

    @steps.def_vmap
    @ffi.marshal_custom_vmap
    def steps_vmap(unused_axis_size, is_batched, m, d):
        return steps(m, d), is_batched[1]

    return steps
