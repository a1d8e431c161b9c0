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
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

import envs  # noqa: F401  (applies envs.xla_flags: JAX starts no backend on import)
from experiments import distributed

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


def default_mesh() -> Mesh:
    """1-D mesh with axis ``"runs"`` over every device JAX sees (all hosts when distributed)."""
    return Mesh(np.array(distributed.global_devices()), (AXIS,))


def run_axis_sharding(mesh: Mesh) -> NamedSharding:
    """``NamedSharding(mesh, P("runs"))``: leading axis split over the mesh, the rest whole."""
    return NamedSharding(mesh, P(AXIS))


def _canonical(x) -> np.ndarray:
    """``x`` as a NumPy array of the dtype JAX would give it (float32/int32 with x64 off)."""
    arr = np.asarray(x)
    return arr.astype(jax.dtypes.canonicalize_dtype(arr.dtype), copy=False)


def stack_configs(configs: Sequence[Any]):
    """Stack per-run configs into one config whose array leaves have a leading run axis.

    ``stacked.leaf[i] == configs[i].leaf``; static (aux-data) fields must be equal across runs.

    Raises:
      ValueError: empty list, or configs with different static fields / structure.
    """
    if not configs:
        raise ValueError("configs must hold at least one config")
    leaves0, treedef = jax.tree.flatten(configs[0])
    for i, cfg in enumerate(configs[1:], start=1):
        if jax.tree.structure(cfg) != treedef:
            raise ValueError(
                f"configs[{i}] differs from configs[0] in a static field or structure; "
                "runs of one arm may differ only in array leaves"
            )
    columns = zip(*(jax.tree.leaves(c) for c in configs))
    stacked = [np.stack([_canonical(x) for x in col]) for col in columns]
    if len(stacked) != len(leaves0):  # pragma: no cover (structure already checked)
        raise ValueError("configs have different numbers of leaves")
    return jax.tree.unflatten(treedef, stacked)


def _pad_rows(x: np.ndarray, n_pad: int) -> np.ndarray:
    """Pad the leading axis of ``x`` to ``n_pad`` by repeating its last row."""
    extra = n_pad - x.shape[0]
    if extra == 0:
        return x
    return np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])


def _place(x: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A global array from host data, each device (of every host) getting only its block."""
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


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
_compile_seconds = [0.0]  # running total of COMPILE_EVENTS in this process
_listening = [False]


def _on_duration(event: str, duration: float, **kwargs: Any) -> None:
    if event in COMPILE_EVENTS:
        _compile_seconds[0] += float(duration)


def compile_seconds() -> float:
    """Seconds this process has spent tracing, lowering and compiling JAX programs since the
    first call of this function (a :mod:`jax.monitoring` listener, registered once)."""
    if not _listening[0]:
        from jax import monitoring

        monitoring.register_event_duration_secs_listener(_on_duration)
        _listening[0] = True
    return _compile_seconds[0]


def run_arm(
    configs: list,
    keys,
    *,
    chunk_evals: int | None = None,
    progress: Callable[[int, int], Any] | None = None,
    mesh: Mesh | None = None,
    trainer=None,
) -> dict[str, np.ndarray]:
    """Train every run of one arm, sharded over the devices; return its metrics as NumPy.

    Args:
      configs: one config per run, equal static fields (they may differ in array leaves such as
        ε, layout seed or the post-exploration switch).
      keys: ``(n_runs,)`` typed key array, one per run (``jax.random.split``).
      chunk_evals: evaluation intervals per compiled call (``None``: all in one call). Results
        do not depend on it.
      progress: called as ``progress(done_evals, total_evals)`` after each chunk has finished.
      mesh: 1-D mesh with axis ``"runs"`` (default: every device, :func:`default_mesh`).
      trainer: trainer module (default ``pe_jax.trainer(configs[0])``).

    Returns:
      ``{name: array}`` with the run axis first: per-evaluation metrics ``(n_runs, num_evals,
      ...)`` under their own names, then the final metrics ``(n_runs, ...)`` (a final metric
      whose name is already taken is stored as ``"final_<name>"``). With several hosts only this
      host's runs are returned, in the order of :func:`experiments.distributed.local_runs`.
    """
    plan = plan_arm(configs, keys, mesh=mesh, trainer=trainer)
    state = init_arm(plan)
    chunks = []
    done = 0
    for n in chunk_sizes(plan.num_evals, chunk_evals):
        state, metrics = run_chunk(plan, state, n)
        metrics = jax.block_until_ready(metrics)
        chunks.append(jax.tree.map(lambda x: fetch_local(x, plan.n_runs), metrics))
        done += n
        if progress is not None:
            progress(done, plan.num_evals)
    final = final_arm(plan, state)
    final = jax.tree.map(lambda x: fetch_local(x, plan.n_runs), final)
    per_eval = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *chunks)
    out = _flatten(per_eval)
    for name, value in _flatten(final).items():
        out[f"final_{name}" if name in out else name] = value
    return out
