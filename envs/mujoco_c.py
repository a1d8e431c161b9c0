"""The MuJoCo C engine inside ``jax.jit``: the ``physics="c"`` backend of the MuJoCo tasks.

A task step of this backend is one host callback (:func:`batched_callback`: a
``buffer_callback`` on the CPU, a ``jax.pure_callback`` elsewhere) to a host function that
steps every copy of the batch with MuJoCo C (float64), one ``mujoco.MjData`` per copy. The
callback is batched (``vmap_method="broadcast_all"``): under ``vmap`` (nested or not) the host
function receives the whole batch at once, so a vmapped, scanned or while-looped task step is
one host call per step for all copies, inside the one jitted program.

State (:class:`CData`, the task state's ``pipeline_state``): the float64 vector of
``mujoco.mj_getState(model, data, mjSTATE_INTEGRATION)`` (time, qpos, qvel, act, solver warm
start, ctrl, applied forces, mocap poses, ...: everything MuJoCo needs to continue the
simulation), carried bit for bit as ``uint32`` pairs so that float32 JAX (no
``jax_enable_x64``) loses nothing, plus float32 copies of ``qpos`` and ``qvel`` for reading.
Every host step starts with ``mj_setState`` from that vector, so its result depends on the
inputs only, never on which cached ``MjData`` ran it or on what ran before: same inputs,
bitwise the same outputs, and a batched call equals copies stepped one by one.

Host side: one :class:`HostEngine` per task holds the ``MjModel`` (one per process and task)
and a cache of ``MjData`` objects, grown to the largest batch seen. It can split a batch over
threads (:meth:`HostEngine.for_each`; MuJoCo's functions release Python's GIL): while the host
function runs, XLA waits for it, so the cores the process may use are free. The number of
threads is :func:`host_threads` (the CPUs this process may run on; ``PE_JAX_C_THREADS``
overrides it). Each copy is computed the same way whatever thread runs it.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

__all__ = [
    "STATE_SPEC",
    "CData",
    "HostEngine",
    "batched_callback",
    "from_bits",
    "host_threads",
    "live_rows",
    "to_bits",
]

#: The MuJoCo state carried between steps: the full integration state.
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def to_bits(x: np.ndarray) -> np.ndarray:
    """float64 ``(..., n)`` as its bits, uint32 ``(..., 2n)``."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    return x.view(np.uint32).reshape(*x.shape[:-1], 2 * x.shape[-1])


def from_bits(b: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_bits`: uint32 ``(..., 2n)`` to float64 ``(..., n)`` (a new array)."""
    b = np.array(b, dtype=np.uint32, order="C", copy=True)
    return b.view(np.float64).reshape(*b.shape[:-1], b.shape[-1] // 2)


@struct.dataclass
class CData:
    """Physics state of the C backend (see the module docstring).

    Attributes:
      state: ``(2·n,)`` uint32, the bits of the float64 ``mjSTATE_INTEGRATION`` vector.
      qpos: ``(nq,)`` float32 copy of the joint positions (read only; the step uses ``state``).
      qvel: ``(nv,)`` float32 copy of the joint velocities (read only).
    """

    state: jax.Array
    qpos: jax.Array
    qvel: jax.Array


#: Environment variable: number of host threads of the C backend (default :func:`host_threads`).
THREADS_ENV = "PE_JAX_C_THREADS"


def host_threads() -> int:
    """Threads for a host batch: ``PE_JAX_C_THREADS`` if set (>= 1), else the number of CPUs
    this process may run on (``os.sched_getaffinity``; ``taskset -c 1`` gives one).

    Raises:
      ValueError: ``PE_JAX_C_THREADS`` is not an integer >= 1.
    """
    env = os.environ.get(THREADS_ENV)
    if env is not None:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"{THREADS_ENV} must be an integer >= 1, got {env!r}")
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class HostEngine:
    """One ``MjModel`` and a cache of ``MjData`` for the host functions.

    Args:
      model: the compiled model (kept for the life of the task).
    """

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.nstate = int(mujoco.mj_stateSize(model, STATE_SPEC))
        self._lock = threading.Lock()
        self._free: list[list[mujoco.MjData]] = []
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0

    @contextlib.contextmanager
    def datas(self, n: int) -> Iterator[list[mujoco.MjData]]:
        """``n`` cached ``MjData`` for the duration of the block (created on first use).

        A block has its ``MjData`` to itself: concurrent host calls (XLA may run two at
        once) take different lists from the cache. (Per-thread caches are no good here:
        XLA's callback threads are not Python threads, and their thread-local values die
        with each call.)
        """
        with self._lock:
            pool = self._free.pop() if self._free else []
        try:
            while len(pool) < n:
                pool.append(mujoco.MjData(self.model))
            yield pool[:n]
        finally:
            with self._lock:
                self._free.append(pool)

    def for_each(
        self,
        rows: Sequence[int],
        datas: Sequence[mujoco.MjData],
        fn: Callable[[int, mujoco.MjData], None],
        min_rows: int = 2,
    ) -> None:
        """``fn(row, data)`` for each pair of ``zip(rows, datas)``, split into contiguous runs
        over :func:`host_threads` threads (inline with one thread or fewer than
        ``min_rows`` rows per thread). ``fn`` must write only its own row's outputs."""
        pairs = list(zip(rows, datas))
        n = min(host_threads(), len(pairs) // max(1, min_rows))
        if n <= 1:
            for r, d in pairs:
                fn(r, d)
            return
        if self._pool is None or self._pool_size != n:
            if self._pool is not None:
                self._pool.shutdown(wait=False)
            self._pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="mujoco-c")
            self._pool_size = n

        def run(part):
            for r, d in part:
                fn(r, d)

        cuts = np.linspace(0, len(pairs), n + 1).astype(int)
        futures = [self._pool.submit(run, pairs[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
        for f in futures:
            f.result()

    def set_state(self, data: mujoco.MjData, state: np.ndarray) -> None:
        """``mj_setState`` of the float64 state vector."""
        mujoco.mj_setState(self.model, data, state, STATE_SPEC)

    def get_state(self, data: mujoco.MjData, out: np.ndarray) -> None:
        """``mj_getState`` into ``out`` (float64 ``(nstate,)``)."""
        mujoco.mj_getState(self.model, data, out, STATE_SPEC)

    def state_of(self, data: mujoco.MjData) -> np.ndarray:
        """A new float64 state vector of ``data``."""
        out = np.empty(self.nstate)
        self.get_state(data, out)
        return out


def batched_callback(
    host_fn: Callable[..., Sequence[np.ndarray]],
    out_specs: Sequence[jax.ShapeDtypeStruct],
    args: Sequence[Any],
    arg_ndims: Sequence[int],
) -> tuple[jax.Array, ...]:
    """A host function that works on a flat batch, called from inside ``jit``.

    ``host_fn(*flat_args)`` gets each argument as ``(B, *shape)`` (``B`` the product of the
    batch axes that ``vmap`` added; ``B = 1`` unbatched) and returns arrays ``(B, *shape)``
    of ``out_specs``. ``arg_ndims`` are the unbatched ranks of ``args``.

    Where JAX's default backend is the CPU the call is a ``buffer_callback``
    (``jax.experimental.buffer_callback``): the host function reads XLA's input buffers in
    place and its results are written into the output buffers: with an identity host
    function, a PointUMaze step in a jitted scan costs about 10 µs against about 85 µs through
    ``jax.pure_callback`` (``benchmarks.c_step_cost``). Elsewhere (a GPU
    backend, whose buffers are device memory) it is a ``jax.pure_callback``. Both give the same
    values. ``PE_JAX_PURE_CALLBACK=1`` forces the second.
    """
    specs = tuple(out_specs)

    def flat(xs):
        lead = np.shape(xs[0])[: np.ndim(xs[0]) - arg_ndims[0]]
        b = math.prod(lead)
        return lead, host_fn(*(np.asarray(x).reshape(b, *np.shape(x)[len(lead) :]) for x in xs))

    if _in_place_callbacks():

        def fill(ctx, outs, *xs):
            lead, res = flat([np.asarray(x) for x in xs])
            for buf, o, s in zip(outs, res, specs):
                np.asarray(buf)[...] = np.asarray(o, dtype=s.dtype).reshape(*lead, *s.shape)

        return tuple(_buffer_callback(fill, specs, vmap_method="broadcast_all")(*args))

    def call(*xs):
        lead, res = flat(xs)
        return tuple(
            np.array(o, dtype=s.dtype, copy=True).reshape(*lead, *s.shape)
            for o, s in zip(res, specs)
        )

    return jax.pure_callback(call, specs, *args, vmap_method="broadcast_all")


#: Environment variable: ``1`` makes :func:`batched_callback` use ``jax.pure_callback`` always.
PURE_CALLBACK_ENV = "PE_JAX_PURE_CALLBACK"

try:  # an experimental JAX API (jax >= 0.6); without it every call is a pure_callback
    from jax.experimental.buffer_callback import buffer_callback as _buffer_callback
except ImportError:  # pragma: no cover - older JAX
    _buffer_callback = None


def _in_place_callbacks() -> bool:
    """Whether :func:`batched_callback` writes into XLA's buffers (see there)."""
    return (
        _buffer_callback is not None
        and os.environ.get(PURE_CALLBACK_ENV) != "1"
        and jax.default_backend() == "cpu"
    )


def live_rows(b: int, live: np.ndarray | None) -> np.ndarray:
    """The rows of a host batch of ``b`` copies to step: all, or those where ``live``."""
    if live is None:
        return np.arange(b)
    return np.flatnonzero(np.asarray(live, bool).reshape(b))


def state_spec(engine: HostEngine) -> jax.ShapeDtypeStruct:
    """Shape and dtype of :attr:`CData.state` for ``engine``'s model."""
    return jax.ShapeDtypeStruct((2 * engine.nstate,), jnp.uint32)


#: ``physics=`` choices of the MuJoCo tasks: ``"mjx"`` is MJX's JAX implementation, ``"warp"``
#: MJX-Warp (MuJoCo-Warp through MJX, NVIDIA GPUs; FetchReach only), ``"c"`` the C engine.
PHYSICS_CHOICES = ("auto", "mjx", "warp", "c")
#: MJX implementations (``impl=``) and the physics each names.
IMPL_PHYSICS = {"jax": "mjx", "warp": "warp"}


#: The tasks that have an MJX-Warp backend (``physics="warp"``).
WARP_TASKS = frozenset({"FetchReach-v4", "PointUMaze-v1"})


#: The tasks whose ``physics="auto"`` is MJX-Warp on an NVIDIA GPU (where it can run): those
#: whose MJX-Warp backend follows the reference. FetchReach's does (its learning curves match
#: the C engine's); PointUMaze's does not: MuJoCo-Warp's float32 kinematics put the point
#: robot's sphere on the floor in about 7 % of states where the C engine has 18 % (a faster
#: robot), so there ``"auto"`` is MJX's JAX implementation, which follows the C engine on a
#: GPU too (:mod:`envs.mjx_trig`), and MJX-Warp is ``physics="warp"``.
WARP_AUTO_TASKS = frozenset({"FetchReach-v4"})


def has_warp(task: str) -> bool:
    """Whether ``task`` has an MJX-Warp backend (:data:`WARP_TASKS`); says nothing of this
    machine."""
    return task in WARP_TASKS


def warp_installed() -> bool:
    """Whether ``warp-lang`` is installed (found, not imported; no JAX backend started)."""
    import importlib.util

    return importlib.util.find_spec("warp") is not None


def require_warp(task: str) -> None:
    """Raise a clear error where ``task`` is built on MJX-Warp without ``warp-lang``.

    Raises:
      ValueError: ``warp-lang`` is not installed (:func:`warp_installed`).
    """
    if not warp_installed():
        raise ValueError(
            f"{task}: MJX-Warp needs warp-lang, which is not installed "
            "(pip install 'pe_jax[warp]'; an NVIDIA GPU with a CUDA 13 driver runs it fast)"
        )


def warp_usable() -> bool:
    """Whether MJX-Warp can run here: JAX's default backend is an NVIDIA GPU and
    ``warp-lang`` is installed (:func:`warp_installed`)."""
    return jax.default_backend() == "gpu" and warp_installed()


def resolve_physics(task: str, physics: str, impl: str | None = None) -> str:
    """``"mjx"``, ``"warp"`` or ``"c"`` for ``physics=``.

    ``"auto"`` is the C engine on the CPU and, on an accelerator, MJX-Warp for the tasks of
    :data:`WARP_AUTO_TASKS` where :func:`warp_usable`, else MJX's JAX implementation (the point
    mazes: PointUMaze's MJX-Warp, ``"warp"``, departs from the reference). ``impl`` (MJX's
    implementation, ``"jax"`` or ``"warp"``) implies the physics it names
    (:data:`IMPL_PHYSICS`): with ``"auto"`` it picks it, with another physics it must agree.

    Raises:
      ValueError: ``physics`` not in :data:`PHYSICS_CHOICES`; ``"warp"`` for a task without
        MJX-Warp; ``impl`` unknown or naming another physics than ``physics``.
    """
    warp = has_warp(task)
    if physics not in PHYSICS_CHOICES:
        raise ValueError(f"{task}: physics must be one of {PHYSICS_CHOICES}, got {physics!r}")
    if physics == "warp" and not warp:
        raise ValueError(f"{task}: physics='warp' (MJX-Warp) is not available for this task")
    if impl is not None:
        if impl not in IMPL_PHYSICS or (impl == "warp" and not warp):
            known = tuple(IMPL_PHYSICS) if warp else ("jax",)
            raise ValueError(f"{task}: impl must be one of {known}, got {impl!r}")
        named = IMPL_PHYSICS[impl]
        if physics not in ("auto", named):
            raise ValueError(
                f"{task}: impl={impl!r} is {named!r} physics; it does not apply to "
                f"physics={physics!r}"
            )
        return named
    if physics == "auto":
        if jax.default_backend() == "cpu":
            return "c"
        return "warp" if task in WARP_AUTO_TASKS and warp_usable() else "mjx"
    return physics
