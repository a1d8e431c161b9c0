"""MJX-Warp plumbing of the tasks that run on it (FetchReach, PointUMaze): buffer sizes,
per-copy state, one call for a batch, several physics steps in one call.

:func:`warp_buffer_sizes` bounds the contacts and constraint rows one copy of a model can need
(:func:`contact_pairs`: the geom pairs collision detection tests); :func:`batch_data` builds a
batch's ``mjx.Data`` with its shared contact buffers sized for the batch.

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
``com_vel``). A step right after those terms does not compute them again
(:func:`_step_after_velocities`: MuJoCo-Warp's step stages, copied with its ``smooth``
module's three functions skipped), so a refreshed substep costs what a bare one does. Warp
captures the loop as one CUDA graph. It is built from MJX's private functions
(``mujoco.mjx.warp.forward._step_jax_impl`` and ``_step_shim``, of ``mujoco-mjx`` 3.17) and
MuJoCo-Warp's ``_src.forward`` stages: a copy of each with its module's names, where the name
of MuJoCo-Warp's module resolves to :class:`_Loop`; :func:`available` says whether this
``mujoco-mjx`` has them.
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
import mujoco
import numpy as np
from flax import struct

from envs.mjx_import import import_mjx

import_mjx()  # mujoco.mjx without its notice that Warp is absent

from mujoco import mjx  # noqa: E402

# --- buffer sizes ----------------------------------------------------------------------------
# Most contacts one geom pair gets from MuJoCo-Warp's primitive colliders (the contacts each
# function of ``collision_primitive._PRIMITIVE_COLLISIONS`` writes), by sorted geom types.
_G = mujoco.mjtGeom
_PAIR_CONTACTS = {
    (int(a), int(b)): n
    for (a, b), n in {
        (_G.mjGEOM_PLANE, _G.mjGEOM_SPHERE): 1,
        (_G.mjGEOM_PLANE, _G.mjGEOM_CAPSULE): 2,
        (_G.mjGEOM_PLANE, _G.mjGEOM_ELLIPSOID): 1,
        (_G.mjGEOM_PLANE, _G.mjGEOM_CYLINDER): 4,
        (_G.mjGEOM_PLANE, _G.mjGEOM_BOX): 8,
        (_G.mjGEOM_PLANE, _G.mjGEOM_MESH): 4,
        (_G.mjGEOM_SPHERE, _G.mjGEOM_SPHERE): 1,
        (_G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE): 1,
        (_G.mjGEOM_SPHERE, _G.mjGEOM_CYLINDER): 1,
        (_G.mjGEOM_SPHERE, _G.mjGEOM_BOX): 1,
        (_G.mjGEOM_CAPSULE, _G.mjGEOM_CAPSULE): 2,
        (_G.mjGEOM_CAPSULE, _G.mjGEOM_BOX): 2,
        (_G.mjGEOM_BOX, _G.mjGEOM_BOX): 8,
    }.items()
}
# Other pairs of these types go through convex collision (GJK/EPA): one contact, up to four
# with multi-point convex collision (``multicontact``; on unless mjDSBL_MULTICCD).
_CONVEX = {
    int(g)
    for g in (
        _G.mjGEOM_SPHERE,
        _G.mjGEOM_CAPSULE,
        _G.mjGEOM_ELLIPSOID,
        _G.mjGEOM_CYLINDER,
        _G.mjGEOM_BOX,
        _G.mjGEOM_MESH,
    )
}


def contact_pairs(model: mujoco.MjModel) -> list[tuple[int, int]]:
    """The geom pairs ``(g1, g2)``, ``g1 < g2``, that collision detection tests.

    MuJoCo's filter as MuJoCo-Warp applies it (``io.put_model``): ``contype``/``conaffinity``
    bits that match, geoms on different weld bodies that are not both without dofs, not
    parent and child (unless ``mjDSBL_FILTERPARENT``), bodies not excluded; and every
    explicit ``<pair>``. None when contacts or constraints are disabled.
    """
    dsbl = mujoco.mjtDisableBit
    if model.opt.disableflags & (int(dsbl.mjDSBL_CONTACT) | int(dsbl.mjDSBL_CONSTRAINT)):
        return []
    g1, g2 = np.triu_indices(model.ngeom, k=1)
    b1, b2 = model.geom_bodyid[g1], model.geom_bodyid[g2]
    w1, w2 = model.body_weldid[b1], model.body_weldid[b2]
    p1, p2 = model.body_weldid[model.body_parentid[w1]], model.body_weldid[model.body_parentid[w2]]
    filterparent = not model.opt.disableflags & int(dsbl.mjDSBL_FILTERPARENT)
    bits = (model.geom_contype[g1] & model.geom_conaffinity[g2]) | (
        model.geom_contype[g2] & model.geom_conaffinity[g1]
    )
    keep = (
        (bits != 0)
        & (w1 != w2)
        & ~((model.body_dofnum[w1] == 0) & (model.body_dofnum[w2] == 0))
        & ~(filterparent & (w1 != 0) & (w2 != 0) & ((w1 == p2) | (w2 == p1)))
        & ~np.isin((b1 << 16) + b2, model.exclude_signature)
    )
    pairs = {(int(a), int(b)) for a, b in zip(g1[keep], g2[keep])}
    pairs |= {(min(a, b), max(a, b)) for a, b in zip(model.pair_geom1, model.pair_geom2)}
    return sorted((int(a), int(b)) for a, b in pairs)


def warp_buffer_sizes(model: mujoco.MjModel) -> tuple[int, int]:
    """``(contacts, constraint rows)``: the most one copy of ``model`` can have in MuJoCo-Warp.

    MuJoCo-Warp allocates its buffers ahead: ``naconmax`` contacts for all copies of a batch
    together (``mjx.put_data(naconmax=...)``) and ``njmax`` constraint rows for each copy
    (``njmax=``); what does not fit is dropped (an overflow notice), and the physics is wrong.
    The bound: each pair of :func:`contact_pairs` at the most contacts its collider writes
    (box–box 8, plane–box 8, plane–sphere 1, ...; other convex pairs 4, or 1 with
    ``mjDSBL_MULTICCD``; height fields and SDFs ``mjMAXCONPAIR``), and the rows of every
    equality (connect 3, weld 6, the others 1), limited joint or tendon, dof or tendon with
    friction loss, and of those contacts (pyramidal cone ``2 (condim - 1)``, 1 for condim 1;
    elliptic ``condim``; the pair's ``condim`` the larger of its geoms', or the ``<pair>``'s).
    """
    multiccd = not model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    pyramidal = int(model.opt.cone) == int(mujoco.mjtCone.mjCONE_PYRAMIDAL)
    pair_dim = {
        (min(int(a), int(b)), max(int(a), int(b))): int(d)
        for a, b, d in zip(model.pair_geom1, model.pair_geom2, model.pair_dim)
    }
    ncon = rows = 0
    for g1, g2 in contact_pairs(model):
        types = tuple(sorted((int(model.geom_type[g1]), int(model.geom_type[g2]))))
        if types in _PAIR_CONTACTS:
            n = _PAIR_CONTACTS[types]
        elif types[0] in _CONVEX and types[1] in _CONVEX:
            n = 4 if multiccd else 1
        else:
            n = int(mujoco.mjMAXCONPAIR)
        dim = pair_dim.get((g1, g2), max(int(model.geom_condim[g1]), int(model.geom_condim[g2])))
        ncon += n
        rows += n * (max(1, 2 * (dim - 1)) if pyramidal else dim)
    if model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT):
        return ncon, 0
    eq_rows = {int(mujoco.mjtEq.mjEQ_CONNECT): 3, int(mujoco.mjtEq.mjEQ_WELD): 6}
    rows += sum(eq_rows.get(int(t), 1) for t in model.eq_type)
    rows += int(np.sum(model.jnt_limited)) + int(np.sum(model.tendon_limited))
    rows += int(np.sum(model.dof_frictionloss > 0)) + int(np.sum(model.tendon_frictionloss > 0))
    return ncon, rows


def put_model(mj_model: mujoco.MjModel, native_ccd: bool = True) -> mjx.Model:
    """``mjx.put_model(mj_model, impl="warp")`` with MuJoCo-Warp's notices that the solver
    reached its ``iterations`` or ``ls_iterations`` turned off (the caps are the task's
    choice); its overflow notices stay on. ``native_ccd=False`` sets ``mjDSBL_NATIVECCD`` in
    the Warp model's flags alone (``mj_model`` keeps its own), which MuJoCo-Warp reads only to
    collide box-box pairs with its port of the C engine's ``mjc_BoxBox`` instead of its
    general convex collision."""
    from mujoco.mjx.third_party.mujoco_warp import OverflowType

    model = mjx.put_model(mj_model, impl="warp")
    quiet = int(OverflowType.ITERATIONS) | int(OverflowType.LS_ITERATIONS)
    opt = model.opt._impl
    opt = opt.replace(warn_overflow=int(opt.warn_overflow) & ~quiet)
    flags = model.opt.disableflags
    if not native_ccd:
        flags = type(flags)(int(flags) | int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD))
    return model.replace(opt=model.opt.replace(_impl=opt, disableflags=flags))


def put_data(mj_model: mujoco.MjModel, data: mujoco.MjData) -> tuple[mjx.Data, int, int]:
    """One copy's MJX-Warp ``mjx.Data`` of ``data``, its buffers sized by
    :func:`warp_buffer_sizes` (at least what ``data`` holds, at least 1):
    ``(data, contacts per copy, constraint rows)``; :func:`batch_data` makes a batch of it."""
    ncon, njmax = warp_buffer_sizes(mj_model)
    ncon, njmax = max(ncon, int(data.ncon), 1), max(njmax, int(data.nefc), 1)
    return mjx.put_data(mj_model, data, impl="warp", naconmax=ncon, njmax=njmax), ncon, njmax


def batch_data(d1: mjx.Data, n: int, ncon: int) -> mjx.Data:
    """MJX-Warp ``mjx.Data`` for a batch of ``n`` copies from ``d1``, one copy's (made by
    ``mjx.put_data(..., naconmax=ncon)``), unbatched: each copy's arrays those of ``d1``, the
    shared contact buffers (``naconmax = n · ncon``) empty, as ``mjx.put_data`` pads them
    (traced, no constants)."""
    impl = d1._impl
    nacon = n * ncon
    fill = {"contact__efc_address": -1, "contact__type": 1}
    new: dict[str, Any] = {"naconmax": nacon, "naccdmax": nacon}
    for f in dataclasses.fields(impl):
        x = getattr(impl, f.name)
        if f.name.startswith("contact__") and x.shape[:1] == (impl.naconmax,):
            new[f.name] = jnp.full((nacon, *x.shape[1:]), fill.get(f.name, 0), x.dtype)
    new["nacon"] = jnp.zeros_like(impl.nacon)
    new["ncollision"] = jnp.zeros_like(impl.ncollision)
    return d1.replace(_impl=impl.replace(**new))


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
    MuJoCo-Warp's.

    A step right after kinematics, ``com_pos`` and ``com_vel`` of its own state (every step
    with ``"refresh"``, the first with ``"carry"``) is :func:`_step_after_velocities`, which
    does not compute them again."""

    def __init__(self, module: Any, n: int, velocities: str):
        self._module, self._n, self._velocities = module, int(n), velocities

    def step(self, m: Any, d: Any) -> None:
        w = self._module
        for i in range(self._n):
            fresh = self._velocities == "refresh" or i == 0
            if fresh:
                w.kinematics(m, d)
                w.com_pos(m, d)
            w.com_vel(m, d)
            (_step_after_velocities() if fresh else w.step)(m, d)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)


#: The stages of MuJoCo-Warp's ``step`` that :func:`_step_after_velocities` runs as copies
#: (MuJoCo-Warp's ``_src.forward``), and the functions of its ``smooth`` module they skip.
_STAGES = ("step", "forward", "fwd_position", "fwd_kinematics", "fwd_velocity")
_SKIPPED = ("kinematics", "com_pos", "com_vel")


class _Skipping:
    """A module whose functions named in ``skip`` do nothing; every other name is the module's."""

    def __init__(self, module: Any, skip: tuple[str, ...]):
        self._module, self._skip = module, frozenset(skip)

    def __getattr__(self, name: str) -> Any:
        if name in self._skip:
            return lambda *args, **kwargs: None
        return getattr(self._module, name)


def _warp_forward_module() -> types.ModuleType:
    """MuJoCo-Warp's ``_src.forward`` (the module of its ``step``), as MJX-Warp carries it."""
    import sys

    from mujoco.mjx.warp import forward

    return sys.modules[forward.mjwarp.step.__module__]


@functools.cache
def _step_after_velocities() -> Callable[[Any, Any], None]:
    """MuJoCo-Warp's ``step`` of a ``Data`` whose kinematics, ``com_pos`` and ``com_vel`` (its
    ``cvel`` and ``cdof_dot``) are those of its own ``qpos`` and ``qvel``: the step without
    computing them again (:data:`_SKIPPED`).

    Each stage of :data:`_STAGES` is a copy of MuJoCo-Warp's function (unwrapped from its
    timing scope) whose module names resolve to the copies and to ``smooth`` without the
    skipped functions. They are deterministic functions of ``qpos``, ``qvel`` and the model,
    and nothing in the step before its integration changes those, so the step writes what
    MuJoCo-Warp's would, bit for bit (``tests/test_fetch_reach_warp.py``); the integrator's
    own forward passes (RK4) are MuJoCo-Warp's.
    """
    fwd = _warp_forward_module()
    names = dict(fwd.__dict__)
    names["smooth"] = _Skipping(fwd.smooth, _SKIPPED)
    for stage in _STAGES:
        names[stage] = _copy(getattr(fwd, stage).__wrapped__, names)
    return names["step"]


def available() -> bool:
    """Whether MJX-Warp (``warp-lang`` importable) has the functions :func:`multi_step` needs."""
    try:
        from mujoco.mjx.warp import forward

        fwd = _warp_forward_module()
    except (ImportError, AttributeError, KeyError):
        return False
    stages = all(hasattr(getattr(fwd, s, None), "__wrapped__") for s in _STAGES)
    smooth = all(hasattr(getattr(fwd, "smooth", None), f) for f in _SKIPPED)
    return all(hasattr(forward, name) for name in _NEEDED) and stages and smooth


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
