"""Multi-host setup for the experiment scripts: one process per host, JAX's own distribution.

Every host runs the *same* script with the same arguments. :func:`initialize` (called first
thing in ``main``, before any JAX computation) joins the hosts into one JAX cluster through
:func:`jax.distributed.initialize`; after it, ``jax.devices()`` lists the devices of every host
and :func:`experiments.runner.run_arm` shards the run axis over all of them
(``Mesh(devices, ("runs",))``, ``NamedSharding(mesh, P("runs"))``). The computation is
data-parallel over runs (no collectives), so each host computes exactly the runs whose shards
live on its own devices.

Ownership rule (which host writes which results): the padded run axis of length
``n_pad = ceil(n_runs / n_devices) * n_devices`` is cut into ``n_devices`` equal contiguous
blocks, in mesh order; the mesh lists the devices sorted by ``(process_index, id)``, so host
``p`` owns one contiguous block of runs, :func:`local_runs` gives their global indices
(padding dropped), ``run_arm`` returns only those runs on that host, and the host writes them
to a file named with :func:`host_suffix`. :func:`merge_host_results` puts the per-host files
back together. With one process all of this reduces to the plain single-host case (all runs,
no suffix).

Environment variables read by :func:`initialize`:

- ``JAX_COORDINATOR_ADDRESS`` (``host:port`` of process 0), ``JAX_NUM_PROCESSES``,
  ``JAX_PROCESS_ID`` (and optionally ``JAX_LOCAL_DEVICE_IDS``, read by JAX itself);
- otherwise cluster auto-detection by JAX when a multi-task Slurm job (``SLURM_NTASKS > 1``) or
  an Open MPI launch (``OMPI_COMM_WORLD_SIZE > 1``) is detected;
- ``PE_JAX_DISTRIBUTED=0`` turns all of it off.

See ``docs/scaling.md`` for the exact commands.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping

import numpy as np

__all__ = [
    "initialize",
    "process_index",
    "process_count",
    "is_main",
    "global_devices",
    "local_runs",
    "host_suffix",
    "merge_host_results",
]

_ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


def _cluster_detected(env: Mapping[str, str]) -> bool:
    """True inside a multi-task Slurm job or a multi-process Open MPI launch."""
    if int(env.get("SLURM_NTASKS", "1") or 1) > 1 and "SLURM_JOB_ID" in env:
        return True
    return int(env.get("OMPI_COMM_WORLD_SIZE", "1") or 1) > 1


def initialize(env: Mapping[str, str] | None = None) -> bool:
    """Join the JAX cluster when the environment describes one; return True if distributed.

    Must run before any JAX computation of the process (``jax.distributed.initialize``'s own
    rule). Calling it twice is harmless. With none of the variables listed in the module
    docstring set, it does nothing and returns False (single process).

    Args:
      env: the environment to read (default ``os.environ``).

    Raises:
      ValueError: ``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID`` are not integers.
    """
    import jax

    env = os.environ if env is None else env
    if env.get("PE_JAX_DISTRIBUTED", "1") == "0":
        return False
    if jax.distributed.is_initialized():
        return True
    given = {name: env.get(name) for name in _ENV_VARS if env.get(name)}
    if given:
        kwargs = {}
        if "JAX_COORDINATOR_ADDRESS" in given:
            kwargs["coordinator_address"] = given["JAX_COORDINATOR_ADDRESS"]
        for name, arg in (("JAX_NUM_PROCESSES", "num_processes"), ("JAX_PROCESS_ID", "process_id")):
            if name in given:
                try:
                    kwargs[arg] = int(given[name])
                except ValueError:
                    raise ValueError(f"{name} must be an integer, got {given[name]!r}") from None
        if kwargs.get("num_processes") == 1:
            return False
        jax.distributed.initialize(**kwargs)
        return True
    if _cluster_detected(env):
        jax.distributed.initialize()
        return True
    return False


def process_index() -> int:
    """This host's index in ``0 .. process_count() - 1`` (0 without a cluster)."""
    import jax

    return jax.process_index()


def process_count() -> int:
    """Number of hosts (processes) in the JAX cluster (1 without a cluster)."""
    import jax

    return jax.process_count()


def is_main() -> bool:
    """True on process 0: the one host that writes shared files (figures, merged tables)."""
    return process_index() == 0


def force_cpu_devices(n: int) -> None:
    """Make XLA's CPU backend ``n`` devices (``--xla_force_host_platform_device_count``).

    XLA reads ``XLA_FLAGS`` once, when its first backend starts, so this must run before any
    JAX computation in the process.

    Raises:
      RuntimeError: JAX's CPU backend already started with another device count.
    """
    flag = "--xla_force_host_platform_device_count"
    kept = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(flag + "=")]
    os.environ["XLA_FLAGS"] = " ".join([*kept, f"{flag}={n}"])
    import jax

    got = len(jax.devices("cpu"))
    if got != n:
        raise RuntimeError(
            f"--cpu-devices {n}: JAX's CPU backend had already started with {got} device(s) in "
            "this process; pass the option to a fresh process"
        )


def global_devices() -> list:
    """Every device of the cluster, sorted by ``(process_index, id)``.

    In this order each host's devices are contiguous, so a 1-D mesh over them gives each host
    one contiguous block of runs. With one process: ``jax.local_devices()``.
    """
    import jax

    return sorted(jax.devices(), key=lambda d: (d.process_index, d.id))


def local_runs(n_runs: int, mesh=None) -> np.ndarray:
    """Global indices of the runs this host computes and writes, padding dropped, ascending.

    Runs are padded to ``n_pad = ceil(n_runs / D) * D`` (``D`` devices in ``mesh``) and the
    padded axis is split into ``D`` contiguous blocks of ``n_pad / D``; this host owns the
    blocks of its addressable devices. ``run_arm`` returns its rows in this order.

    Args:
      n_runs: number of runs of the arm (before padding).
      mesh: the 1-D ``("runs",)`` mesh (default: over :func:`global_devices`).
    """
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    if mesh is None:
        mesh = Mesh(np.array(global_devices()), ("runs",))
    n_dev = mesh.devices.size
    n_pad = math.ceil(n_runs / n_dev) * n_dev
    sharding = NamedSharding(mesh, P("runs"))
    idx = set()
    for index in sharding.addressable_devices_indices_map((n_pad,)).values():
        sl = index[0]
        idx.update(range(*sl.indices(n_pad)))
    return np.array(sorted(i for i in idx if i < n_runs), dtype=np.int64)


def host_suffix() -> str:
    """File-name suffix for this host's results: ``""`` with one process, else ``.host{p}of{P}``.

    Example: ``results/fig3.npz`` is written as ``results/fig3.host0of2.npz`` by host 0.
    """
    n = process_count()
    if n == 1:
        return ""
    return f".host{process_index()}of{n}"


def merge_host_results(parts: Iterable[Mapping[str, np.ndarray]], index_key: str = "run_index"):
    """Merge per-host result dicts into one, rows ordered by global run index.

    Each part maps names to arrays with the run axis first and holds ``index_key`` (the
    :func:`local_runs` indices of its host). Arrays without a run axis matching
    ``index_key`` (metadata) are taken from the first part.

    Returns:
      One dict; ``index_key`` becomes ``0 .. n_runs - 1``.

    Raises:
      ValueError: a run index is missing or appears twice.
    """
    parts = [dict(p) for p in parts]
    if not parts:
        raise ValueError("no parts to merge")
    index = np.concatenate([np.asarray(p[index_key]) for p in parts])
    order = np.argsort(index, kind="stable")
    if not np.array_equal(index[order], np.arange(index.size)):
        raise ValueError(f"run indices are not a permutation of 0..{index.size - 1}: {index}")
    merged = {}
    for name, first in parts[0].items():
        first = np.asarray(first)
        rows = [np.asarray(p[name]) for p in parts]
        if name != index_key and all(
            r.ndim >= 1 and r.shape[0] == np.size(p[index_key])
            for r, p in zip(rows, parts, strict=True)
        ):
            merged[name] = np.concatenate(rows)[order]
        else:
            merged[name] = first
    merged[index_key] = np.arange(index.size)
    return merged
