"""Run one sweep arm: many runs (seeds × hyper-parameter values) data-parallel over devices.

``run_arm(configs, keys)`` stacks the per-run configs into one pytree with a leading run axis,
places that axis on a 1-D mesh over every device (``Mesh(devices, ("runs",))``,
``NamedSharding(mesh, P("runs"))``) and runs the trainer's chunked interface
(``pe_jax.trainer(config)``: ``init``, ``run_evals``, ``final_metrics``) under ``jax.jit`` of
``jax.vmap``, chunk by chunk, with a progress callback between chunks. Each device holds only
its shard of the runs: the configs, keys, carried training state and metrics are all sharded
along the run axis; nothing is replicated and no collective runs.

Padding: with ``D`` devices, ``n_runs`` runs are padded to ``n_pad = ceil(n_runs / D) * D`` by
repeating the last run's config and key; the padded rows are computed and dropped.

Multi-host: after :func:`experiments.distributed.initialize`, the default mesh spans the devices
of every host, each host computes the runs on its own devices and ``run_arm`` returns only those
(:func:`experiments.distributed.local_runs` gives their indices); every host must call it with
the same configs and keys.

Compilation: ``init`` once, ``run_evals`` once per distinct chunk length (at most two: the chunk
and a shorter last chunk), ``final_metrics`` once; the jitted functions are cached per
``(trainer, mesh, chunk length)``, so arms with equal static config fields reuse them.

Checkpoints (:mod:`experiments.checkpoint`): with ``run_arm(..., checkpoint=ArmCheckpoint(path))``
the carried state and the metrics gathered so far are saved after a chunk once
``checkpoint.every_s`` seconds have passed since the last save, and a later call with the same
configs, keys, chunk plan and machine resumes from the saved chunk, with results bit for bit
those of an uninterrupted run. Each host saves and restores only the rows of its own devices.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

import envs  # noqa: F401  (applies envs.xla_flags: JAX starts no backend on import)
from experiments import checkpoint as C
from experiments import distributed
from experiments import results as R

__all__ = [
    "AXIS",
    "ArmPlan",
    "default_mesh",
    "run_axis_sharding",
    "stack_configs",
    "plan_arm",
    "init_arm",
    "run_chunk",
    "final_arm",
    "chunk_sizes",
    "jitted_init",
    "jitted_run_evals",
    "jitted_final",
    "fetch_local",
    "compile_seconds",
    "checkpoint_identity",
    "save_checkpoint",
    "restore_checkpoint",
    "run_arm",
]

AXIS = "runs"


class ArmPlan(NamedTuple):
    """An arm placed on a mesh, ready to run.

    Every array in ``config_leaves`` and ``key_data`` has the padded run axis first and is
    sharded as ``NamedSharding(mesh, P("runs"))``. The config is kept as flat leaves plus its
    treedef and rebuilt only inside the jitted functions: rebuilding it outside would run the
    config's validation on global arrays, which a host cannot read when the mesh spans hosts.
    """

    trainer: Any  # module with init / run_evals / final_metrics
    config_leaves: tuple  # stacked config leaves, each (n_pad, ...)
    treedef: Any  # jax.tree_util.PyTreeDef of the config (static fields in its aux data)
    key_data: jax.Array  # (n_pad, *key_shape) uint32, raw key data of each run
    key_impl: Any  # PRNG implementation of the keys (jax.random.key_impl)
    mesh: Mesh  # 1-D mesh, axis "runs"
    n_runs: int  # runs requested
    n_pad: int  # runs computed (multiple of the device count)
    num_evals: int  # evaluation intervals of every run
    fingerprint: str = ""  # hash of the trainer, every run's config (static fields too) and key


def default_mesh() -> Mesh:
    """1-D mesh with axis ``"runs"`` over every device JAX sees (all hosts when distributed)."""
    return Mesh(np.array(distributed.global_devices()), (AXIS,))


def run_axis_sharding(mesh: Mesh) -> NamedSharding:
    """``NamedSharding(mesh, P("runs"))``: leading axis split over the mesh, the rest whole."""
    return NamedSharding(mesh, P(AXIS))


def stack_configs(configs: Sequence[Any]):
    """Stack per-run configs into one config whose array leaves have a leading run axis.

    The public :func:`pe_jax.stack_configs` (one implementation): ``stacked.leaf[i] ==
    configs[i].leaf``; static fields must be equal across runs.

    Raises:
      ValueError: an empty list, or configs whose static fields differ (the message names the
        field and both values).
    """
    import pe_jax

    return pe_jax.stack_configs(configs)


def _pad_rows(x: np.ndarray, n_pad: int) -> np.ndarray:
    """Pad the leading axis of ``x`` to ``n_pad`` by repeating its last row."""
    extra = n_pad - x.shape[0]
    if extra == 0:
        return x
    return np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])


def _place(x: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A global array from host data, each device (of every host) getting only its block."""
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def _fingerprint(trainer, treedef, leaves: Sequence[np.ndarray], key_data, key_impl) -> str:
    """SHA-256 (16 hex digits) of the trainer's name, the config treedef (static fields), every
    stacked config leaf and the raw keys: equal exactly when an arm computes the same runs."""
    h = hashlib.sha256()
    h.update(f"{getattr(trainer, '__name__', repr(trainer))}|{treedef}|{key_impl}".encode())
    _hash_arrays(h, (*leaves, key_data))
    return h.hexdigest()[:16]


def _hash_arrays(h, arrays) -> None:
    """Feed each array's dtype, shape and bytes (C order) to the hash ``h``."""
    for x in arrays:
        x = np.ascontiguousarray(x)
        h.update(f"|{x.dtype.str}{x.shape}|".encode())
        h.update(x.tobytes())


def state_digest(state: Any) -> str:
    """SHA-256 (16 hex digits) of every leaf of a pytree (an arm's state, metrics), in tree
    order: dtype, shape and bytes of its host copy, a typed PRNG key as its raw key data. Two
    states have the same digest exactly when they are bitwise the same (up to SHA-256
    collisions), so two runs of one arm can be compared by their digests alone."""
    leaves = [
        jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x
        for x in jax.tree.leaves(state)
    ]
    h = hashlib.sha256()
    h.update(f"{len(leaves)} leaves".encode())
    _hash_arrays(h, jax.device_get(leaves))
    return h.hexdigest()[:16]


def plan_arm(configs: Sequence[Any], keys, *, mesh: Mesh | None = None, trainer=None) -> ArmPlan:
    """Stack, pad and shard the configs and keys of one arm over ``mesh``.

    Args:
      configs: one config per run (equal static fields).
      keys: ``(n_runs,)`` typed key array (``jax.random.split``), or raw ``(n_runs, 2)`` uint32
        keys of the default implementation.
      mesh: 1-D mesh with axis ``"runs"`` (default :func:`default_mesh`).
      trainer: trainer module (default ``pe_jax.trainer(configs[0])``).
    """
    configs = list(configs)
    n_runs = len(configs)
    if jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        key_impl = jax.random.key_impl(keys)
        key_data = np.asarray(jax.random.key_data(keys))
    else:
        key_impl = jax.random.key_impl(jax.random.wrap_key_data(jnp.asarray(keys)))
        key_data = np.asarray(keys)
    if key_data.shape[0] != n_runs:
        raise ValueError(f"got {n_runs} configs but {key_data.shape[0]} keys")
    if trainer is None:
        import pe_jax

        trainer = pe_jax.trainer(configs[0])
    mesh = default_mesh() if mesh is None else mesh
    if mesh.axis_names != (AXIS,):
        raise ValueError(f"mesh must be 1-D with axis {AXIS!r}, got axes {mesh.axis_names}")
    n_dev = mesh.devices.size
    n_pad = math.ceil(n_runs / n_dev) * n_dev
    sharding = run_axis_sharding(mesh)
    leaves, treedef = jax.tree.flatten(stack_configs(configs))
    fingerprint = _fingerprint(trainer, treedef, leaves, key_data, key_impl)
    config_leaves = tuple(_place(_pad_rows(x, n_pad), sharding) for x in leaves)
    key_data = _place(_pad_rows(key_data, n_pad), sharding)
    return ArmPlan(
        trainer=trainer,
        config_leaves=config_leaves,
        treedef=treedef,
        key_data=key_data,
        key_impl=key_impl,
        mesh=mesh,
        n_runs=n_runs,
        n_pad=n_pad,
        num_evals=int(configs[0].num_evals),
        fingerprint=fingerprint,
    )


@functools.lru_cache(maxsize=64)
def jitted_init(trainer, mesh: Mesh, treedef, key_impl):
    """``jit(vmap(trainer.init))`` of (config leaves, raw key data), run axis sharded in and out."""
    sharding = run_axis_sharding(mesh)

    def init(config_leaves, key_data):
        config = jax.tree.unflatten(treedef, config_leaves)
        keys = jax.random.wrap_key_data(key_data, impl=key_impl)
        return jax.vmap(trainer.init)(config, keys)

    return jax.jit(init, in_shardings=(sharding, sharding), out_shardings=sharding)


@functools.lru_cache(maxsize=64)
def jitted_run_evals(trainer, mesh: Mesh, treedef, n: int):
    """``jit(vmap(trainer.run_evals(., ., n)))`` of (config leaves, state), state donated, run
    axis sharded in and out."""
    sharding = run_axis_sharding(mesh)

    def run_evals(config_leaves, state):
        config = jax.tree.unflatten(treedef, config_leaves)
        return jax.vmap(lambda c, s: trainer.run_evals(c, s, n))(config, state)

    return jax.jit(
        run_evals,
        in_shardings=(sharding, sharding),
        out_shardings=(sharding, sharding),
        donate_argnums=(1,),
    )


@functools.lru_cache(maxsize=64)
def jitted_final(trainer, mesh: Mesh, treedef):
    """``jit(vmap(trainer.final_metrics))`` of (config leaves, state), run axis sharded."""
    sharding = run_axis_sharding(mesh)

    def final(config_leaves, state):
        config = jax.tree.unflatten(treedef, config_leaves)
        return jax.vmap(trainer.final_metrics)(config, state)

    return jax.jit(final, in_shardings=(sharding, sharding), out_shardings=sharding)


def init_arm(plan: ArmPlan):
    """Initial training state of every run, ``(n_pad, ...)`` leaves sharded over the mesh."""
    fn = jitted_init(plan.trainer, plan.mesh, plan.treedef, plan.key_impl)
    return fn(plan.config_leaves, plan.key_data)


def run_chunk(plan: ArmPlan, state, n: int):
    """Run ``n`` evaluation intervals of every run: ``(state, metrics)``.

    Metrics leaves are ``(n_pad, n, ...)``. ``state`` is donated (do not reuse it).
    """
    fn = jitted_run_evals(plan.trainer, plan.mesh, plan.treedef, int(n))
    return fn(plan.config_leaves, state)


def final_arm(plan: ArmPlan, state):
    """``trainer.final_metrics`` of every run, ``(n_pad, ...)`` leaves."""
    return jitted_final(plan.trainer, plan.mesh, plan.treedef)(plan.config_leaves, state)


def chunk_sizes(num_evals: int, chunk_evals: int | None) -> list[int]:
    """Chunk lengths summing to ``num_evals``: ``chunk_evals`` repeated, then the remainder.

    ``None`` (or a chunk ≥ ``num_evals``) gives one chunk; at most two distinct lengths, so at
    most two compilations of ``run_evals``.

    Raises:
      ValueError: ``chunk_evals < 1``.
    """
    if chunk_evals is None or chunk_evals >= num_evals:
        return [num_evals]
    if chunk_evals < 1:
        raise ValueError(f"chunk_evals must be >= 1, got {chunk_evals}")
    full, rest = divmod(num_evals, chunk_evals)
    return [chunk_evals] * full + ([rest] if rest else [])


def fetch_local(x: jax.Array, n_runs: int) -> np.ndarray:
    """This host's rows of a run-sharded array, as NumPy, padding dropped, ascending run index.

    Reads only the addressable shards (no cross-host transfer); with one host this is
    ``np.asarray(x)[:n_runs]``.
    """
    blocks = {}
    for shard in x.addressable_shards:
        start, stop, _ = shard.index[0].indices(x.shape[0])
        if start not in blocks and start < n_runs:
            blocks[start] = np.asarray(shard.data)[: max(0, min(stop, n_runs) - start)]
    if not blocks:
        return np.zeros((0, *x.shape[1:]), dtype=x.dtype)
    return np.concatenate([blocks[s] for s in sorted(blocks)])


def _to_host(a: jax.Array) -> np.ndarray:
    """A single-device array as NumPy, not cached on ``a``.

    ``np.asarray`` of an accelerator array keeps its host copy on the array for the array's
    lifetime; going through a CPU ``jax.Array`` makes a copy that dies with its NumPy view. On
    the CPU the view aliases the device buffer (no copy, nothing cached). When JAX was started
    without its CPU backend (``JAX_PLATFORMS=cuda``; ``--device gpu`` keeps the CPU beside
    CUDA) the copy is made with ``np.array`` (cached on ``a`` until ``a`` is dropped: the
    carried state is replaced every chunk).
    """
    if next(iter(a.devices())).platform != "cpu":
        try:
            cpu = jax.local_devices(backend="cpu")[0]
        except RuntimeError:  # "Unknown backend cpu": JAX_PLATFORMS names accelerators only
            return np.array(a)
        a = jax.device_put(a, cpu)
    return np.asarray(a)


def _host_rows(x: jax.Array) -> np.ndarray:
    """This host's rows of the padded run axis of ``x`` (all of them with one host), ascending.

    With one addressable block (one device) on the CPU no copy is made: the result is a
    read-only view of the device buffer, to be dropped before ``x`` is donated.
    """
    shards = {}
    for shard in x.addressable_shards:
        start = shard.index[0].indices(x.shape[0])[0]
        shards.setdefault(start, shard)
    if len(shards) == 1:
        return _to_host(next(iter(shards.values())).data)
    return np.concatenate([_to_host(shards[s].data) for s in sorted(shards)])


def _flatten(tree, prefix: str = "") -> dict[str, Any]:
    """Flatten nested dicts / NamedTuples of arrays into ``{"a/b": leaf}``."""
    if hasattr(tree, "_asdict"):
        tree = tree._asdict()
    if isinstance(tree, Mapping):
        out = {}
        for k, v in tree.items():
            out.update(_flatten(v, f"{prefix}{k}/"))
        return out
    return {prefix[:-1] if prefix else "value": tree}


#: JAX's duration events of building a program (tracing, lowering to MLIR, XLA compilation).
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
#: The short names of :data:`COMPILE_EVENTS` in :func:`compile_stages`.
COMPILE_STAGES = dict(zip(COMPILE_EVENTS, ("trace", "lower", "xla")))
_compile_seconds = dict.fromkeys(COMPILE_EVENTS, 0.0)  # running totals in this process
_listening = [False]


def _on_duration(event: str, duration: float, **kwargs: Any) -> None:
    if event in _compile_seconds:
        _compile_seconds[event] += float(duration)


def compile_stages() -> dict[str, float]:
    """:func:`compile_seconds` by stage: ``{"trace": ..., "lower": ..., "xla": ...}`` (Python
    tracing to a jaxpr, lowering to MLIR, the backend's compilation or its retrieval from
    JAX's persistent compilation cache), running totals since the first call of this
    function or of :func:`compile_seconds`."""
    if not _listening[0]:
        from jax import monitoring

        monitoring.register_event_duration_secs_listener(_on_duration)
        _listening[0] = True
    return {COMPILE_STAGES[e]: v for e, v in _compile_seconds.items()}


def compile_seconds() -> float:
    """Seconds this process has spent tracing, lowering and compiling JAX programs since the
    first call of this function (a :mod:`jax.monitoring` listener, registered once)."""
    return sum(compile_stages().values())


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------


def _is_key(x) -> bool:
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _host_indices(plan: ArmPlan, n: int) -> np.ndarray:
    """Global indices of this host's rows among the first ``n`` of the padded run axis,
    ascending: ``n = plan.n_pad`` gives every local row, ``n = plan.n_runs`` the real runs."""
    if distributed.process_count() == 1:
        return np.arange(n)
    return distributed.local_runs(n, plan.mesh)


def checkpoint_identity(plan: ArmPlan, chunks: Sequence[int], extra: dict | None = None) -> dict:
    """What a checkpoint of ``plan`` run in ``chunks`` must match to be resumed: ``extra`` (the
    caller's, e.g. the sweep's spec hash) and ``runner``: the plan's fingerprint (trainer,
    configs, keys), run counts, chunk plan, the mesh's devices, this host's index and count,
    package versions, x64 and ``XLA_FLAGS`` (which change the compiled programs)."""
    devices = [f"{d.platform}:{getattr(d, 'device_kind', '?')}" for d in plan.mesh.devices.flat]
    runner = {
        "fingerprint": plan.fingerprint,
        "trainer": getattr(plan.trainer, "__name__", repr(plan.trainer)),
        "n_runs": plan.n_runs,
        "n_pad": plan.n_pad,
        "num_evals": plan.num_evals,
        "chunks": [int(n) for n in chunks],
        "devices": devices,
        "process": [distributed.process_index(), distributed.process_count()],
        "versions": R.package_versions(),
        "x64": bool(jax.config.jax_enable_x64),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    return {**(extra or {}), "runner": runner}


def save_checkpoint(
    ckpt: C.ArmCheckpoint,
    plan: ArmPlan,
    identity: dict,
    state,
    metrics: Mapping[str, np.ndarray],
    done: int,
) -> None:
    """Write ``ckpt.path`` atomically: ``state`` (this host's rows of every leaf, one leaf on
    the host at a time), ``metrics`` (flat name -> ``(n_local_runs, done, ...)``), ``done``,
    ``identity`` and ``ckpt.extra()``. ``state`` stays valid (nothing is donated)."""
    leaves = jax.tree.leaves(state)
    info = [
        {
            "dtype": str(leaf.dtype),
            "key_impl": str(jax.random.key_impl(leaf)) if _is_key(leaf) else None,
        }
        for leaf in leaves
    ]
    names = sorted(metrics)

    def get_leaf(leaf):
        return _host_rows(jax.random.key_data(leaf) if _is_key(leaf) else leaf)

    members = [(f"state_{i}", functools.partial(get_leaf, leaf)) for i, leaf in enumerate(leaves)]
    members += [(f"metric_{j}", functools.partial(metrics.get, n)) for j, n in enumerate(names)]
    extra = ckpt.extra() if ckpt.extra is not None else {}

    def meta(described):
        for i, d in enumerate(info):  # as stored (typed keys as raw uint32 key data)
            d["stored_shape"] = described[f"state_{i}"]["shape"]
            d["stored_dtype"] = described[f"state_{i}"]["dtype"]
        return {
            "format": C.FORMAT,
            "identity": identity,
            "done": int(done),
            "num_evals": plan.num_evals,
            "state": info,
            "metrics": names,
            "extra": extra,
            "written_utc": R.utc_now(),
            "git": R.git_info(),
        }

    C.write(ckpt.path, members, meta)


@functools.lru_cache(maxsize=16)
def _jitted_wrap_keys(mesh: Mesh, impl: str):
    return jax.jit(
        lambda d: jax.random.wrap_key_data(d, impl=impl), out_shardings=run_axis_sharding(mesh)
    )


@functools.lru_cache(maxsize=4)
def _jitted_weak(mesh: Mesh):
    from jax._src.lax import lax as lax_internal  # no public way to make a weak-typed array

    return jax.jit(
        lambda x: lax_internal._convert_element_type(x, x.dtype, weak_type=True),
        out_shardings=run_axis_sharding(mesh),
    )


def _place_rows(arr: np.ndarray, shape, sharding, rows: np.ndarray) -> jax.Array:
    """A global array of ``shape`` whose rows ``rows`` (this host's) are ``arr``."""

    def block(index):
        start, stop, _ = index[0].indices(shape[0])
        off = int(np.searchsorted(rows, start))
        return arr[(slice(off, off + stop - start), *index[1:])]

    return jax.make_array_from_callback(tuple(shape), sharding, block)


def _restore_leaf(ck, i: int, info: dict, tmpl, plan: ArmPlan, rows: np.ndarray) -> jax.Array:
    """State leaf ``i`` read from the open checkpoint ``ck``, placed like ``tmpl``."""
    key = _is_key(tmpl)
    raw = jax.eval_shape(jax.random.key_data, tmpl) if key else tmpl
    want = (len(rows), *raw.shape[1:])
    if info.get("dtype") != str(tmpl.dtype) or (info.get("key_impl") is None) == key:
        raise C.Invalid(f"state leaf {i} is {info.get('dtype')}, expected {tmpl.dtype}")
    arr = ck.get(f"state_{i}")
    if arr.shape != want or arr.dtype != np.dtype(raw.dtype):
        raise C.Invalid(f"state leaf {i} has {arr.dtype}{arr.shape}, expected {raw.dtype}{want}")
    x = _place_rows(arr, raw.shape, run_axis_sharding(plan.mesh), rows)
    del arr
    if key:
        x = _jitted_wrap_keys(plan.mesh, info["key_impl"])(x)
        if str(x.dtype) != str(tmpl.dtype):
            raise C.Invalid(f"state leaf {i}: keys of {x.dtype}, expected {tmpl.dtype}")
    if getattr(tmpl, "weak_type", False):
        x = _jitted_weak(plan.mesh)(x)
    return x


def restore_checkpoint(
    ckpt: C.ArmCheckpoint, plan: ArmPlan, identity: dict, chunks: Sequence[int]
) -> tuple[Any, dict[str, np.ndarray], int, dict]:
    """Read a checkpoint of ``plan``: ``(state, metrics, done, extra)``.

    ``state`` is placed on ``plan.mesh`` exactly as ``init_arm`` places it (same tree, shapes,
    dtypes, weak types, ``P("runs")`` sharding); ``metrics`` are the flat per-evaluation metrics
    of the first ``done`` evaluations (this host's runs).

    Raises:
      experiments.checkpoint.Invalid: the file is missing, unreadable, truncated or corrupt, or
        was written for other runs / chunks / machine / versions (``identity`` differs), or
        its state or metrics do not have the structure this trainer produces now.
    """
    bounds = np.cumsum(chunks).tolist()
    with C.open_checkpoint(ckpt.path) as ck:
        meta = ck.meta
        why = C.diff_identity(meta.get("identity", {}), identity, ckpt.legacy)
        if why is not None:
            raise C.Invalid(f"written for other runs ({why})")
        done = int(meta.get("done", -1))
        if done not in bounds[:-1]:
            raise C.Invalid(f"done = {done} is not a chunk boundary of {list(chunks)}")
        init = jitted_init(plan.trainer, plan.mesh, plan.treedef, plan.key_impl)
        template = init.eval_shape(plan.config_leaves, plan.key_data)
        t_leaves, t_def = jax.tree.flatten(template)
        info = meta.get("state", [])
        if len(info) != len(t_leaves):
            raise C.Invalid(f"state has {len(info)} leaves, the trainer has {len(t_leaves)}")
        # metrics: names, dtypes and trailing shapes of what the next chunk will produce
        n_next = chunks[bounds.index(done) + 1]
        run = jitted_run_evals(plan.trainer, plan.mesh, plan.treedef, n_next)
        expect = _flatten(run.eval_shape(plan.config_leaves, template)[1])
        names = list(meta.get("metrics", []))
        if sorted(names) != sorted(expect):
            raise C.Invalid(f"metrics {sorted(names)} differ from the trainer's {sorted(expect)}")
        n_local = len(_host_indices(plan, plan.n_runs))
        metrics = {}
        for j, name in enumerate(names):
            arr = ck.get(f"metric_{j}")
            e = expect[name]
            want = (n_local, done, *e.shape[2:])
            if arr.shape != want or arr.dtype != np.dtype(e.dtype):
                raise C.Invalid(
                    f"metric {name!r} has {arr.dtype}{arr.shape}, expected {e.dtype}{want}"
                )
            metrics[name] = arr
        rows = _host_indices(plan, plan.n_pad)
        leaves = [_restore_leaf(ck, i, info[i], t, plan, rows) for i, t in enumerate(t_leaves)]
        return jax.tree.unflatten(t_def, leaves), metrics, done, dict(meta.get("extra", {}))


def _same_on_all_hosts(value: int) -> tuple[bool, int]:
    """``(all hosts passed the same value, host 0's value)``; ``(True, value)`` on one host."""
    if distributed.process_count() == 1:
        return True, int(value)
    from jax.experimental import multihost_utils

    got = np.asarray(multihost_utils.process_allgather(np.asarray([int(value)], np.int64)))
    got = got.reshape(-1)
    return bool(np.all(got == got[0])), int(got[0])


def _set_aside(path: Path) -> Path | None:
    """Move a checkpoint that this run cannot resume to ``<checkpoint>.ignored`` (replacing an
    older one there), so that this run's saves do not overwrite it: a checkpoint of another
    backend or machine resumes again where it was made, once renamed back. ``None`` when the
    file could not be moved (another host of a cluster moved it first)."""
    kept = path.with_name(path.name + C.IGNORED_SUFFIX)
    try:
        os.replace(path, kept)
    except OSError:
        return None
    return kept


def _try_resume(ckpt: C.ArmCheckpoint, plan: ArmPlan, identity: dict, chunks: Sequence[int]):
    """``restore_checkpoint`` when the file exists (and every host resumes from the same
    evaluation), else ``None``; a rejected checkpoint is reported through ``ckpt.log``."""
    found = None
    if ckpt.path.exists():
        try:
            found = restore_checkpoint(ckpt, plan, identity, chunks)
        except C.Invalid as e:
            kept = _set_aside(ckpt.path)
            where = f"; kept as {kept.name}" if kept is not None else ""
            ckpt.say(f"checkpoint {ckpt.path} ignored: {e}{where}; starting from 0")
    same, _ = _same_on_all_hosts(found[2] if found is not None else -1)
    if not same:
        if found is not None:
            ckpt.say(f"checkpoint {ckpt.path} ignored: other hosts have none at the same chunk")
        return None
    return found


def _merge_chunks(chunks: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Flat per-chunk metrics concatenated along the evaluation axis (axis 1)."""
    if len(chunks) == 1:
        return dict(chunks[0])
    names = set(chunks[0])
    for c in chunks[1:]:
        if set(c) != names:
            raise RuntimeError(f"chunks with different metrics: {sorted(names)} vs {sorted(c)}")
    return {n: np.concatenate([c[n] for c in chunks], axis=1) for n in chunks[-1]}


def _save_due(ckpt: C.ArmCheckpoint, since: float) -> bool:
    """Whether to save now (host 0 decides for every host)."""
    due = ckpt.every_s <= 0 or time.monotonic() - since >= ckpt.every_s
    return bool(_same_on_all_hosts(int(due))[1])


def _past_deadline(ckpt: C.ArmCheckpoint, last_chunk_s: float) -> bool:
    """Whether another chunk as long as the last would end past ``ckpt.deadline`` (host 0
    decides for every host; ``False`` without a deadline)."""
    if ckpt.deadline is None:
        return False
    late = time.monotonic() + last_chunk_s > ckpt.deadline
    return bool(_same_on_all_hosts(int(late))[1])


def run_arm(
    configs: list,
    keys,
    *,
    chunk_evals: int | None = None,
    progress: Callable[[int, int], Any] | None = None,
    mesh: Mesh | None = None,
    trainer=None,
    checkpoint: C.ArmCheckpoint | None = None,
) -> dict[str, np.ndarray]:
    """Train every run of one arm, sharded over the devices; return its metrics as NumPy.

    Args:
      configs: one config per run, equal static fields (they may differ in array leaves such as
        ε, layout seed or the post-exploration switch).
      keys: ``(n_runs,)`` typed key array, one per run (``jax.random.split``).
      chunk_evals: evaluation intervals per compiled call (``None``: all in one call). Results
        do not depend on it.
      progress: called as ``progress(done_evals, total_evals)`` after each chunk has finished
        (and once with the evaluations already done when resuming from a checkpoint).
      mesh: 1-D mesh with axis ``"runs"`` (default: every device, :func:`default_mesh`).
      trainer: trainer module (default ``pe_jax.trainer(configs[0])``).
      checkpoint: save the state after a chunk whenever ``checkpoint.every_s`` seconds have
        passed since the last save (never after the last chunk), and resume from
        ``checkpoint.path`` when it holds a checkpoint of these runs
        (:mod:`experiments.checkpoint`; a non-matching one is reported and ignored). The
        caller deletes the file once it has stored the results. With ``checkpoint.deadline``
        set, a run whose next chunk (as long as the last, its compilation left out) would end
        past it saves and stops.

    Returns:
      ``{name: array}`` with the run axis first: per-evaluation metrics ``(n_runs, num_evals,
      ...)`` under their own names, then the final metrics ``(n_runs, ...)`` (a final metric
      whose name is already taken is stored as ``"final_<name>"``). With several hosts only this
      host's runs are returned, in the order of :func:`experiments.distributed.local_runs`.
      Equal bit for bit whether or not the arm was resumed.

    Raises:
      experiments.checkpoint.TimeLimit: stopped at ``checkpoint.deadline``, state saved.
    """
    plan = plan_arm(configs, keys, mesh=mesh, trainer=trainer)
    sizes = chunk_sizes(plan.num_evals, chunk_evals)
    chunks: list[dict[str, np.ndarray]] = []
    done = 0
    state = None
    if checkpoint is not None:
        checkpoint.resumed_from, checkpoint.restored_extra, checkpoint.saves = 0, {}, 0
        identity = checkpoint_identity(plan, sizes, checkpoint.identity)
        found = _try_resume(checkpoint, plan, identity, sizes)
        if found is not None:
            state, metrics, done, checkpoint.restored_extra = found
            chunks.append(metrics)
            checkpoint.resumed_from = done
            checkpoint.say(f"resumed at {done}/{plan.num_evals} evaluations ({checkpoint.path})")
            if progress is not None:
                progress(done, plan.num_evals)
    if state is None:
        state = init_arm(plan)
    last_save = time.monotonic()
    start = int(np.searchsorted(np.cumsum([0, *sizes]), done))
    timed = checkpoint is not None and checkpoint.deadline is not None
    for n in sizes[start:]:
        t_chunk = time.monotonic() if timed else 0.0
        compiled = compile_seconds() if timed else 0.0
        state, metrics = run_chunk(plan, state, n)
        metrics = jax.block_until_ready(metrics)
        chunks.append(_flatten(jax.tree.map(lambda x: fetch_local(x, plan.n_runs), metrics)))
        del metrics
        done += n
        if progress is not None:
            progress(done, plan.num_evals)
        pending = checkpoint is not None and done < plan.num_evals
        # the next chunk's time is this one's without its compilation (the first chunk of a
        # process compiles the program: as an estimate it would stop the run a chunk early)
        stop = (
            pending
            and timed
            and _past_deadline(
                checkpoint, time.monotonic() - t_chunk - (compile_seconds() - compiled)
            )
        )
        if stop or (pending and _save_due(checkpoint, last_save)):
            chunks = [_merge_chunks(chunks)]
            save_checkpoint(checkpoint, plan, identity, state, chunks[0], done)
            checkpoint.saves += 1
            last_save = time.monotonic()
            if checkpoint.on_save is not None:
                checkpoint.on_save(done)
        if stop:
            raise C.TimeLimit(f"stopped at {done}/{plan.num_evals} evaluations, checkpointed")
    final = final_arm(plan, state)
    final = jax.tree.map(lambda x: fetch_local(x, plan.n_runs), final)
    out = _merge_chunks(chunks)
    for name, value in _flatten(final).items():
        out[f"final_{name}" if name in out else name] = value
    return out
