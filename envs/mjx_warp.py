"""MJX-Warp plumbing of the tasks that run on it (FetchReach): per-copy state, one call for a
batch, several physics steps in one call.

MJX-Warp's ``mjx.Data`` holds buffers that every copy of a batch shares (the contacts, sized
for the whole batch), so a task keeps each copy's physics state as a :class:`WarpData` and runs
its physics through :func:`over_copies`, which turns every enclosing ``vmap`` into one explicit
batch whose size is known when the program is traced.

:func:`multi_step` runs several MuJoCo-Warp physics steps in one MJX-Warp call.
``mjx.step`` on MJX-Warp is one XLA custom call into MuJoCo-Warp, and MJX marshals the 168
arrays of the model and data into and out of it: on a GPU that costs about 80 XLA kernels a
call beside MuJoCo-Warp's own (34 fusions and 47 copies in FetchReach's substep loop,
``benchmarks.warp_step``), and a Python callback. :func:`multi_step` is MJX's own step wrapper
(its shim and marshalling, unchanged) with MuJoCo-Warp's ``step`` replaced by ``n`` of them,
each after the velocity terms its ``velocities`` asks for (``"refresh"``: ``kinematics``,
``com_pos`` and ``com_vel``, so that the weld's ``J̇v`` reads those of the step's own state, as
:meth:`envs.fetch_reach.FetchReach._warp_velocities` gives them, here with MuJoCo-Warp's
``com_vel``). Warp captures the loop as one CUDA graph. It is built from MJX's private
functions (``mujoco.mjx.warp.forward._step_jax_impl`` and ``_step_shim``, of ``mujoco-mjx``
3.17): a copy of each with its module's names, where the name of MuJoCo-Warp's module resolves
to :class:`_Loop`; :func:`available` says whether this ``mujoco-mjx`` has them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from envs.mjx_import import import_mjx

import_mjx()  # mujoco.mjx without its notice that Warp is absent

from mujoco import mjx  # noqa: E402


@struct.dataclass
class WarpData:
    """Physics state of one copy on MJX-Warp (``impl="warp"``): the task state's
    ``pipeline_state``.

    MJX-Warp's ``mjx.Data`` holds, beside each copy's arrays, buffers that all copies of a
    batch share (the contacts, ``naconmax`` long for the whole batch, and their counters):
    those cannot be batched, selected or carried by ``vmap`` like the rest, and their size
    depends on the batch. The state is therefore what the next step reads: the MuJoCo state
    (``time``, ``qpos``, ``qvel``, ``act``, ``qacc_warmstart``, the mocap pose) and the body
    poses of the last kinematics (``xpos``, ``xquat``: FetchReach's next mocap reset reads the
    gripper's), every leaf one copy's. Each step rebuilds the batch's ``mjx.Data`` from it
    (:func:`over_copies`), the shared buffers sized for that batch.
    """

    time: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array
    qacc_warmstart: jax.Array
    mocap_pos: jax.Array
    mocap_quat: jax.Array
    xpos: jax.Array
    xquat: jax.Array

    @classmethod
    def of(cls, d: mjx.Data) -> WarpData:
        """The state fields of an ``mjx.Data``."""
        return cls(**{f.name: getattr(d, f.name) for f in dataclasses.fields(cls)})

    def into(self, d: mjx.Data) -> mjx.Data:
        """``d`` with these state fields."""
        return d.replace(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)})


def over_copies(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn(n, state, *args)`` of a batch, as a function of one copy that can be ``vmap``-ed.

    ``fn`` takes ``n`` and arguments whose leaves have one leading axis of ``n`` copies
    (``state`` a :class:`WarpData`) and returns outputs with that axis. The result takes the
    arguments of one copy, and under ``vmap`` (nested, inside batched loops) a
    ``custom_vmap`` rule turns the axis of each enclosing ``vmap`` into an explicit leading
    axis (unbatched arguments broadcast), so that ``fn`` runs once on the whole batch, ``n``
    the product of the batch sizes: known when the program is traced, which is what sizes
    MJX-Warp's shared contact buffers.
    """

    def batch(state: WarpData, *args: Any) -> Any:
        lead = state.time.shape  # time is a scalar of each copy
        n = math.prod(lead)
        flat = jax.tree.map(lambda x: x.reshape((n, *x.shape[len(lead) :])), (state, args))
        out = fn(n, flat[0], *flat[1])
        return jax.tree.map(lambda x: x.reshape((*lead, *x.shape[1:])), out)

    batched = jax.custom_batching.custom_vmap(batch)

    @batched.def_vmap
    def rule(axis_size: int, in_batched: list, *args: Any) -> tuple[Any, Any]:
        def front(x: jax.Array, b: bool) -> jax.Array:
            return x if b else jnp.broadcast_to(x, (axis_size, *x.shape))

        args = [jax.tree.map(front, a, b) for a, b in zip(args, in_batched)]
        out = batched(*args)  # under an enclosing vmap this is the rule again
        return out, jax.tree.map(lambda _: True, out)

    return batched


#: The private MJX-Warp functions :func:`multi_step` is built from.
_NEEDED = ("_step_jax_impl", "_step_shim", "mjwarp")


#: ``velocities`` of :func:`multi_step`: before each step, ``"refresh"`` runs kinematics,
#: ``com_pos`` and ``com_vel``; ``"carry"`` does so before the first step only and ``com_vel``
#: alone before the others (from the ``cdof`` of the step before).
VELOCITIES = ("refresh", "carry")


class _Loop:
    """Stands for MuJoCo-Warp's module inside the copied shim: ``step`` runs ``n`` steps, each
    after the velocity terms of ``velocities`` (:data:`VELOCITIES`); every other name is
    MuJoCo-Warp's."""

    def __init__(self, module: Any, n: int, velocities: str):
        self._module, self._n, self._velocities = module, int(n), velocities

    def step(self, m: Any, d: Any) -> None:
        w = self._module
        for i in range(self._n):
            if self._velocities == "refresh" or i == 0:
                w.kinematics(m, d)
                w.com_pos(m, d)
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
            "envs.mjx_warp.multi_step needs mujoco-mjx's MJX-Warp step wrapper "
            f"(mujoco.mjx.warp.forward: {', '.join(_NEEDED)}); this mujoco-mjx has not got it"
        )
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
