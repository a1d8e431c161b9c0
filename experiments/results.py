"""Results files of the sweep: one ``.npz`` per arm, written atomically, carrying provenance.

A results file holds the arm's metric arrays (leading axis = runs; per-evaluation metrics have a
second axis of length ``num_evals``) and one JSON document under the key ``__meta__``:

* ``spec`` / ``spec_hash``: what was asked for (config name, task, arm, per-run overrides,
  seeds, budgets); a re-run whose spec hash differs recomputes the file.
* ``configs``: every run's full config (``dataclasses.fields``, arrays as lists).
* ``versions``: package versions; ``device``: JAX backend, devices, CPU, host;
  ``git``: commit, whether the tracked tree was dirty, and ``source``, the digest of the code
  as it was on disk (:func:`source_digest`); ``wall_time_s``, start/finish (UTC).
* ``physics``: the physics backend the arm's task resolved to (``"mjx"``, ``"warp"`` or
  ``"c"`` for the MuJoCo tasks, whose default ``physics="auto"`` is the C engine on a CPU and
  MJX, or MJX-Warp where the task has it and it can run, on an accelerator; ``None`` for the
  others); not part of the spec hash. A MuJoCo file without it
  predates the ``physics=`` option and was made with MJX (:func:`recorded_physics`).
* ``model``: the fingerprint of the task's compiled MuJoCo model (:func:`model_fingerprint`;
  ``None`` for the others); not part of the spec hash. A MuJoCo file without it predates the
  fingerprint (:func:`recorded_model`). Parts of one arm made on different backends or models
  are not merged (:func:`merge_hosts`).
* ``complete``: ``True``; written only after every array is in place.
* written by the sweep: ``resumed_from`` (evaluations already done when the arm was resumed
  from a checkpoint, 0 if it ran in one go), ``wall_time_parts_s`` (the wall time of each
  part; ``wall_time_s`` is their sum) and ``git_parts`` (``git`` of each part).

The file is written to a temporary name in the same folder, flushed and ``fsync``-ed, and then
moved over the final name with :func:`os.replace`, so a reader sees either the old file, the
new one, or none. :func:`check` detects files that are truncated, unreadable, incomplete,
inconsistent in shape, or written for another spec.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import functools
import hashlib
import importlib
import importlib.metadata
import json
import os
import platform
import re
import subprocess
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

META_KEY = "__meta__"
FORMAT_VERSION = 1
#: Per-evaluation metrics every results file must hold, shape ``(n_runs, num_evals)``.
REQUIRED_CURVES = ("env_steps", "success", "coverage", "entropy")
#: Packages whose versions go into every results file.
PACKAGES = (
    "pe_jax",
    "jax",
    "jaxlib",
    "numpy",
    "flax",
    "optax",
    "chex",
    "mujoco",
    "mujoco-mjx",
    "brax",
    "gymnasium",
    "minigrid",
    "gymnasium-robotics",
    "matplotlib",
)
REPO_ROOT = Path(__file__).resolve().parents[1]


class Results(NamedTuple):
    """A loaded results file: ``arrays`` (name -> ndarray) and ``meta`` (the JSON document)."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]
    path: Path


class Invalid(Exception):
    """A results file that must be recomputed; the message says why."""


# --------------------------------------------------------------------------------------------
# Serialisation helpers
# --------------------------------------------------------------------------------------------


def to_jsonable(value: Any) -> Any:
    """``value`` as plain JSON types: arrays -> (nested) lists, dataclasses -> dicts.

    Config dataclasses (``flax.struct`` or plain) become ``{field: value}`` through
    :func:`dataclasses.fields`; NumPy / JAX scalars become Python numbers; anything else
    becomes its ``repr``.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        if isinstance(value, float) and not np.isfinite(value):
            return str(value)
        return value
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if hasattr(value, "__array__") and hasattr(value, "dtype") and hasattr(value, "shape"):
        try:
            arr = np.asarray(value)
        except Exception:  # typed PRNG keys and other exotic arrays
            return repr(value)
        if arr.dtype.kind in "biuf":
            return to_jsonable(arr.tolist())
        return repr(value)
    return repr(value)


def spec_hash(spec: dict[str, Any]) -> str:
    """SHA-256 (first 16 hex digits) of the canonical JSON of ``spec``."""
    blob = json.dumps(to_jsonable(spec), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------------
# Provenance
# --------------------------------------------------------------------------------------------


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`PACKAGES` (``"missing"`` for absent ones)."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "missing"
    out["python"] = platform.python_version()
    return out


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else what ``platform`` knows)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def gpu_names(timeout_s: float = 10.0) -> list[str]:
    """The NVIDIA GPUs of this machine by name (``nvidia-smi --query-gpu=name``), without
    starting JAX; ``[]`` where ``nvidia-smi`` is missing or fails."""
    import shutil
    import subprocess

    exe = shutil.which("nvidia-smi")
    if exe is None:
        return []
    try:
        done = subprocess.run(
            [exe, "--query-gpu=name", "--format=csv,noheader"],
            capture_output=True, text=True, timeout=timeout_s,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return []
    if done.returncode != 0:
        return []
    return [line.strip() for line in done.stdout.splitlines() if line.strip()]


def host_info() -> dict[str, Any]:
    """The machine without starting JAX: CPU model and core count, the CPUs this process may
    run on (``cpus_allowed``: fewer than the cores when pinned, as a ``--workers`` worker
    is), OS, host name."""
    return {
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_allowed": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "platform": platform.platform(),
        "host": platform.node(),
    }


def device_info() -> dict[str, Any]:
    """The machine: :func:`host_info`, and JAX's backend and devices."""
    info = host_info()
    try:
        import jax

        devs = jax.devices()
        info["backend"] = jax.default_backend()
        info["devices"] = [f"{d.platform}:{getattr(d, 'device_kind', '?')}" for d in devs]
        info["device_count"] = len(devs)
        info["process_count"] = jax.process_count()
    except Exception as e:  # pragma: no cover - JAX missing or broken
        info["backend"] = f"unavailable ({e})"
    return info


def describe_device(info: dict[str, Any]) -> str:
    """A one-line human description of :func:`device_info` (used in logs and REPORT.md)."""
    backend = info.get("backend", "?")
    devs = info.get("devices") or []
    if backend == "cpu":
        allowed = info.get("cpus_allowed")
        of = f", {allowed} used" if allowed is not None and allowed != info.get("cpu_count") else ""
        return f"CPU ({info.get('cpu', '?')}, {info.get('cpu_count', '?')} cores{of})"
    kinds = sorted(set(d.split(":", 1)[-1] for d in devs))
    return f"{len(devs)}× {', '.join(kinds)} ({backend})"


#: The folders whose files :func:`source_digest` hashes: the code and configs that compute.
SOURCE_DIRS = ("envs", "pe_jax", "experiments")


def source_digest(root: Path = REPO_ROOT) -> str:
    """SHA-256 (16 hex digits) of the Python files and configs under :data:`SOURCE_DIRS` of
    ``root`` as they are on disk, paths included: names the code that ran where the commit
    cannot (a copy of the tree whose ``.git`` is older, or none)."""
    h = hashlib.sha256()
    root = Path(root)
    files = sorted(
        f
        for d in SOURCE_DIRS
        for f in (root / d).rglob("*")
        if f.is_file() and f.suffix in (".py", ".json", ".toml") and "__pycache__" not in f.parts
    )
    for f in files:
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def git_info(root: Path = REPO_ROOT) -> dict[str, Any]:
    """``{"commit": sha or "unknown", "dirty": bool or None, "source": digest}`` for the
    repository at ``root`` (``source``: :func:`source_digest`)."""
    info = _git_commit(root)
    try:
        info["source"] = source_digest(root)
    except OSError:
        info["source"] = "unknown"
    return info


#: The file of an exported tree (``git archive``, as ``scripts/gpu/run.sh snapshot`` writes
#: one) that names the commit it was exported from.
REVISION_FILE = "REVISION"


def _exported_commit(root: Path) -> dict[str, Any] | None:
    """``{"commit": ..., "dirty": None}`` of a tree exported from git with a
    :data:`REVISION_FILE` (its edits since are unknown: :func:`source_digest` tells its
    content), None for any other folder."""
    f = root / REVISION_FILE
    try:
        sha = f.read_text().strip()
    except OSError:
        return None
    if len(sha) != 40 or any(c not in "0123456789abcdef" for c in sha):
        return None
    return {"commit": sha, "dirty": None}


def _git_commit(root: Path) -> dict[str, Any]:
    """``{"commit": ..., "dirty": ...}`` of :func:`git_info`: the checkout's, where ``root`` is
    the top of a git checkout; else the exported tree's :data:`REVISION_FILE` (a folder
    without a ``.git`` of its own inside another checkout is not that checkout's code);
    else unknown."""

    def _git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, timeout=10, check=False
        )

    unknown = {"commit": "unknown", "dirty": None}
    try:
        top = _git("rev-parse", "--show-toplevel")
        if top.returncode != 0 or Path(top.stdout.strip()).resolve() != root.resolve():
            return _exported_commit(root) or unknown
        head = _git("rev-parse", "HEAD")
        if head.returncode != 0:
            return unknown
        dirty = _git("diff", "--quiet", "HEAD", "--").returncode != 0
        return {"commit": head.stdout.strip(), "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return unknown


def utc_now() -> str:
    """The current time, ISO 8601, UTC, seconds."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def provenance(wall_time_s: float, started: str, **extra: Any) -> dict[str, Any]:
    """The provenance block of a results file: versions, device, git, times, ``extra``."""
    return {
        "versions": package_versions(),
        "device": device_info(),
        "git": git_info(),
        "wall_time_s": float(wall_time_s),
        "started_utc": started,
        "finished_utc": utc_now(),
        **extra,
    }


# --------------------------------------------------------------------------------------------
# Physics backend of an arm's task
# --------------------------------------------------------------------------------------------

#: Metadata key of the resolved physics backend of the arm's task (``"mjx"``, ``"warp"`` or
#: ``"c"`` for the MuJoCo tasks, ``None`` for tasks without one).
PHYSICS_KEY = "physics"
#: The physics of a MuJoCo results file or checkpoint without :data:`PHYSICS_KEY`: those were
#: written before the MuJoCo tasks had the ``physics=`` option, when MJX was their only engine.
LEGACY_PHYSICS = "mjx"
#: The resolved physics backends a MuJoCo task's file can name (:data:`PHYSICS_KEY`).
PHYSICS_NAMES = ("c", "mjx", "warp")


@functools.cache
def _takes_physics(task: str) -> bool:
    """Whether ``task`` has a ``physics=`` option (:func:`envs.takes_option`)."""
    import envs

    return envs.takes_option(task, "physics")


@functools.cache
def _built_physics(task: str, options: tuple) -> str | None:
    import envs

    return getattr(envs.make(task, **dict(options)), "physics", None)


def _options_key(options: Any) -> tuple:
    """``task_options`` (pairs, as in a config or its JSON lists) as a hashable tuple."""
    return tuple((str(k), tuple(v) if isinstance(v, list) else v) for k, v in (options or ()))


def task_physics(task: str, task_options: Any = ()) -> str | None:
    """The physics backend that ``envs.make(task, **dict(task_options))`` resolves to here:
    ``"mjx"``, ``"warp"`` or ``"c"`` (``physics="auto"`` depends on the JAX backend of this
    process), or ``None`` for a task without a ``physics=`` option. The task is built to ask it
    (once per task and options in a process)."""
    if not _takes_physics(task):
        return None
    return _built_physics(task, _options_key(task_options))


def run_physics(meta: dict[str, Any]) -> str | None:
    """The physics of the arm described by results ``meta`` (its ``spec.task`` and its runs'
    ``configs[*].task_options``), resolved in this process: :func:`task_physics`; runs whose
    options resolve to different backends give them joined by ``+`` (e.g. ``"c+mjx"``)."""
    task = (meta.get("spec") or {}).get("task")
    if not isinstance(task, str) or not _takes_physics(task):
        return None
    configs = meta.get("configs") or [{}]
    kinds = sorted(
        {
            str(task_physics(task, c.get("task_options") if isinstance(c, dict) else ()))
            for c in configs
        }
    )
    return "+".join(kinds)


def recorded_physics(meta: dict[str, Any]) -> str | None:
    """The physics a results file, part or checkpoint (its ``meta``) was made with:
    its :data:`PHYSICS_KEY`; without it, :data:`LEGACY_PHYSICS` for a MuJoCo task (such files
    predate the ``physics=`` option, when every MuJoCo task ran on MJX) and ``None`` for
    others. The task is ``meta["spec"]["task"]`` (results) or ``meta["task"]``."""
    if PHYSICS_KEY in meta:
        value = meta[PHYSICS_KEY]
        return None if value is None else str(value)
    task = (meta.get("spec") or {}).get("task", meta.get("task"))
    if isinstance(task, str) and _takes_physics(task):
        return LEGACY_PHYSICS  # written before the physics= option: MJX was the only engine
    return None


# --------------------------------------------------------------------------------------------
# Physics model of an arm's task
# --------------------------------------------------------------------------------------------

#: Metadata key of the fingerprint of the arm's task's compiled MuJoCo model
#: (:func:`model_fingerprint`; ``None`` for tasks without one). Not part of the spec hash: a
#: change of the model (a task's default option, an asset) leaves the spec as it was, so the
#: fingerprint is what keeps parts of two models apart (:func:`merge_hosts`).
MODEL_KEY = "model"
#: The task options a MuJoCo results file or checkpoint without :data:`MODEL_KEY` was made
#: with, beyond its runs' own: such files predate the fingerprint, when the point robot's
#: geoms had MuJoCo's default ``solimp`` (``geom_solimp="mujoco_default"``; a task without that
#: option had the model it has now).
LEGACY_MODEL_OPTIONS = (("geom_solimp", "mujoco_default"),)
#: ``mujoco.MjModel`` fields (``opt.*``: its options) that make a task's physics: the bodies,
#: joints, DOFs, geoms, sites, actuators, equality constraints and solver options. Their
#: values, in this order, are what :func:`model_fingerprint` hashes.
MODEL_FIELDS = (
    "qpos0", "body_parentid", "body_pos", "body_quat", "body_ipos", "body_iquat", "body_mass",
    "body_inertia", "body_mocapid", "jnt_type", "jnt_bodyid", "jnt_pos", "jnt_axis",
    "jnt_range", "jnt_limited", "jnt_stiffness", "jnt_solref", "jnt_solimp", "dof_damping",
    "dof_armature", "dof_frictionloss", "geom_type", "geom_bodyid", "geom_size", "geom_pos",
    "geom_quat", "geom_contype", "geom_conaffinity", "geom_condim", "geom_friction",
    "geom_solref", "geom_solimp", "geom_solmix", "geom_margin", "geom_gap", "site_bodyid",
    "site_pos", "site_quat", "actuator_trntype", "actuator_trnid", "actuator_gear",
    "actuator_ctrlrange", "actuator_ctrllimited", "actuator_gainprm", "actuator_biasprm",
    "actuator_dyntype", "actuator_dynprm", "eq_type", "eq_obj1id", "eq_obj2id", "eq_data",
    "eq_solref", "eq_solimp", "opt.timestep", "opt.gravity", "opt.wind", "opt.density",
    "opt.viscosity", "opt.impratio", "opt.tolerance", "opt.integrator", "opt.cone",
    "opt.solver", "opt.iterations", "opt.ls_iterations", "opt.noslip_iterations",
    "opt.disableflags", "opt.enableflags",
)  # fmt: skip


def model_fingerprint(mj_model: Any, physics_options: Sequence[tuple[str, str]] = ()) -> str:
    """A 16-hex-digit SHA-256 fingerprint of a compiled ``mujoco.MjModel``'s physics: the
    dtype, shape and bytes of each of :data:`MODEL_FIELDS`. Two models with the same bodies,
    joints, geoms, actuators, constraints and options have the same fingerprint; a change of
    any of those values (e.g. one geom's ``solimp``) changes it.

    ``physics_options``: ``(name, value)`` pairs of what a backend takes beyond ``mj_model``
    (a task's ``physics_options``, e.g. the point mazes' box-box collider on MJX-Warp), hashed
    after the fields; without them the fingerprint is the model's alone."""
    h = hashlib.sha256()
    for name in MODEL_FIELDS:
        owner, attr = (mj_model.opt, name[4:]) if name.startswith("opt.") else (mj_model, name)
        value = np.ascontiguousarray(np.asarray(getattr(owner, attr)))
        h.update(f"{name}:{value.dtype.str}:{value.shape};".encode())
        h.update(value.tobytes())
    for name, value in sorted(physics_options):
        h.update(f"physics option {name}={value};".encode())
    return h.hexdigest()[:16]


@functools.cache
def _built_model(task: str, options: tuple) -> str | None:
    import envs

    built = envs.make(task, **dict(options))
    mj_model = getattr(built, "mj_model", None)
    if mj_model is None:
        return None
    return model_fingerprint(mj_model, getattr(built, "physics_options", ()))


def task_model(task: str, task_options: Any = ()) -> str | None:
    """The :func:`model_fingerprint` of the MuJoCo model that
    ``envs.make(task, **dict(task_options))`` builds here, or ``None`` for a task without a
    ``physics=`` option (no MuJoCo model). Built once per task and options in a process."""
    if not _takes_physics(task):
        return None
    return _built_model(task, _options_key(task_options))


def _on_backend(task_options: Any, physics: str | None) -> dict[str, Any]:
    """``task_options`` as a dict, with ``physics`` (``"c"``, ``"mjx"`` or ``"warp"``) where
    they leave the backend to ``"auto"`` (and no ``impl`` names it)."""
    opts = dict(_options_key(task_options))
    if opts.get("physics", "auto") == "auto" and "impl" not in opts and physics in PHYSICS_NAMES:
        opts["physics"] = physics
    return opts


def model_on(task: str, task_options: Any, physics: str | None) -> str | None:
    """:func:`task_model` of ``task`` with ``task_options`` on the backend ``physics`` (where
    the options leave it to ``"auto"``): the model a file recorded on that backend would have
    if it were made here."""
    return task_model(task, tuple(sorted(_on_backend(task_options, physics).items())))


def run_model(meta: dict[str, Any]) -> str | None:
    """The model fingerprint of the arm described by results ``meta`` (its ``spec.task`` and
    its runs' ``configs[*].task_options`` on the backend of its :data:`PHYSICS_KEY`) as built
    in this process (:func:`model_on`); runs whose options build different models give them
    joined by ``+``."""
    task = (meta.get("spec") or {}).get("task")
    if not isinstance(task, str) or not _takes_physics(task):
        return None
    physics = meta.get(PHYSICS_KEY)
    configs = meta.get("configs") or [{}]
    found = {
        str(model_on(task, c.get("task_options") if isinstance(c, dict) else (), physics))
        for c in configs
    }
    return "+".join(sorted(found))


def legacy_model(task: str, task_options: Any = (), physics: str | None = None) -> str | None:
    """The model fingerprint of a file of ``task`` written without :data:`MODEL_KEY`: the
    model of its runs' ``task_options`` with :data:`LEGACY_MODEL_OPTIONS` (those the task
    takes and the runs do not set) and its ``physics``; ``None`` for tasks without a model."""
    if not _takes_physics(task):
        return None
    return _legacy_model(task, _options_key(task_options), physics)


@functools.cache
def _legacy_model(task: str, options: tuple, physics: str | None) -> str | None:
    opts = dict(options)
    for name, value in LEGACY_MODEL_OPTIONS:
        if name in opts:
            continue
        try:  # which options a task takes is its builder's to say
            model_on(task, {**opts, name: value}.items(), physics)
        except (TypeError, ValueError):
            continue
        opts[name] = value
    return model_on(task, opts.items(), physics)


def recorded_model(meta: dict[str, Any]) -> str | None:
    """The model fingerprint a results file or part (its ``meta``) was made with: its
    :data:`MODEL_KEY`; without it, :func:`legacy_model` of its task, first run's
    ``task_options`` and :func:`recorded_physics`."""
    if MODEL_KEY in meta:
        value = meta[MODEL_KEY]
        return None if value is None else str(value)
    task = (meta.get("spec") or {}).get("task", meta.get("task"))
    if not isinstance(task, str):
        return None
    configs = meta.get("configs") or [{}]
    first = configs[0] if isinstance(configs[0], dict) else {}
    return legacy_model(task, first.get("task_options") or (), recorded_physics(meta))


def engine_label(physics: str | None, model: str | None) -> str | None:
    """How messages and ``--list`` name a physics backend with its model:
    ``"c (model 0123456789abcdef)"`` (``None`` for tasks without either)."""
    if physics is None and model is None:
        return None
    return f"{physics} (model {model})" if model is not None else str(physics)


def recorded_engine(meta: dict[str, Any]) -> str | None:
    """:func:`engine_label` of a file's :func:`recorded_physics` and :func:`recorded_model`:
    parts of one arm merge only when theirs are equal."""
    return engine_label(recorded_physics(meta), recorded_model(meta))


# --------------------------------------------------------------------------------------------
# Writing, loading, checking
# --------------------------------------------------------------------------------------------


def _as_saveable(arrays: dict[str, Any]) -> dict[str, np.ndarray]:
    out = {}
    for name, value in arrays.items():
        if name == META_KEY:
            raise ValueError(f"array name {META_KEY!r} is reserved")
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            raise ValueError(f"metric {name!r} has non-numeric dtype {arr.dtype}")
        out[name] = arr
    return out


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[Any]:
    """Open a binary file that appears at ``path`` whole or not at all.

    Yields a file object on a temporary name in the same folder (created if needed); when the
    block ends, the data are ``fsync``-ed, the file is moved onto ``path`` with
    :func:`os.replace` and the folder is ``fsync``-ed so the rename is durable. If the block
    raises, the temporary file is removed and ``path`` is left as it was. The file gets the mode
    of a plainly created one (``0o666`` less the umask), not ``mkstemp``'s private ``0o600``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0o022)  # read the umask (os.umask is the only portable way) and restore it
    os.umask(umask)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~umask)
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - e.g. platforms without directory fds
        pass


def write(path: str | os.PathLike, arrays: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Write ``arrays`` and ``meta`` to ``path`` atomically (:func:`atomic_file`).

    ``meta`` gets ``complete: True``, ``format_version`` and, unless it has one,
    :data:`PHYSICS_KEY`: the physics backend of its ``spec.task`` with its runs'
    ``task_options`` as resolved in this process (:func:`run_physics`; ``None`` for tasks
    without one) and, likewise, :data:`MODEL_KEY` (:func:`run_model`). The folder is created
    if needed. Returns the final path.
    """
    path = Path(path)
    payload = _as_saveable(arrays)
    meta = to_jsonable(meta)
    if PHYSICS_KEY not in meta:
        meta[PHYSICS_KEY] = run_physics(meta)
    if MODEL_KEY not in meta:
        meta[MODEL_KEY] = run_model(meta)
    meta = {**meta, "format_version": FORMAT_VERSION, "complete": True}
    payload[META_KEY] = np.array(json.dumps(meta, sort_keys=True))
    with atomic_file(path) as f:
        np.savez_compressed(f, **payload)
    return path


def load(path: str | os.PathLike) -> Results:
    """Load a results file; raises :class:`Invalid` when it cannot be read or is incomplete.

    Every member is read in full, so a truncated or corrupted file (bad zip directory, CRC
    mismatch) is detected here.
    """
    path = Path(path)
    if not path.exists():
        raise Invalid("missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            if META_KEY not in names:
                raise Invalid("no metadata (incomplete write)")
            arrays = {n: z[n] for n in names if n != META_KEY}
            meta = json.loads(str(z[META_KEY][()]))
    except Invalid:
        raise
    except Exception as e:  # OSError, ValueError, EOFError, BadZipFile, KeyError, zlib.error ...
        raise Invalid(_unreadable(e)) from None
    if not meta.get("complete"):
        raise Invalid("completion marker absent")
    return Results(arrays=arrays, meta=meta, path=path)


def _unreadable(e: Exception) -> str:
    """Why :func:`load` could not read a file, in the user's terms. ``np.load`` takes a file
    that is not a zip for a pickle and says so with ``allow_pickle=False``; that hint is wrong
    here (results files never hold pickles), so such a file is called "not an .npz file"."""
    if isinstance(e, ValueError) and "pickle" in str(e):
        return "unreadable: not an .npz file"
    return f"unreadable ({type(e).__name__}: {e})"


def validate(res: Results, expected_hash: str | None = None) -> None:
    """Raise :class:`Invalid` unless ``res`` is complete and self-consistent.

    Checks: the spec hash (when ``expected_hash`` is given), that every key in
    :data:`REQUIRED_CURVES` is present with shape ``(n_runs, num_evals)`` as recorded in the
    metadata, and that every other array has ``n_runs`` rows.
    """
    meta = res.meta
    if expected_hash is not None and meta.get("spec_hash") != expected_hash:
        raise Invalid(f"stale (spec hash {meta.get('spec_hash')} != {expected_hash})")
    try:
        n_runs, num_evals = int(meta["n_runs"]), int(meta["num_evals"])
    except (KeyError, TypeError, ValueError):
        raise Invalid("metadata lacks n_runs/num_evals") from None
    for key in REQUIRED_CURVES:
        if key not in res.arrays:
            raise Invalid(f"required metric {key!r} missing")
        if res.arrays[key].shape != (n_runs, num_evals):
            raise Invalid(
                f"metric {key!r} has shape {res.arrays[key].shape}, expected {(n_runs, num_evals)}"
            )
    for key, arr in res.arrays.items():
        if key.startswith("board_"):
            continue
        if arr.ndim == 0 or arr.shape[0] != n_runs:
            raise Invalid(f"metric {key!r} has shape {arr.shape}, expected {n_runs} runs first")


def check(path: str | os.PathLike, expected_hash: str | None = None) -> tuple[bool, str]:
    """``(True, "done")`` for a finished valid file, else ``(False, reason)``."""
    try:
        res = load(path)
        validate(res, expected_hash)
    except Invalid as e:
        return False, str(e)
    return True, "done"


_HOST_RE = re.compile(r"^(?P<base>.+)\.host(?P<p>\d+)of(?P<n>\d+)$")


def arm_name(meta: dict[str, Any]) -> str:
    """``config/task__arm`` of results ``meta`` (its ``spec``), for messages."""
    spec = meta.get("spec") or {}
    return f"{spec.get('config')}/{spec.get('task')}__{spec.get('arm')}"


def physics_by_part(parts: list[Results]) -> dict[str | None, list[int]]:
    """``{engine: [part index, ...]}`` of an arm's parts (:func:`recorded_engine` of each:
    backend and model; the part index from its ``host`` entry)."""
    out: dict[str | None, list[int]] = {}
    for i, r in enumerate(parts):
        out.setdefault(recorded_engine(r.meta), []).append(
            int(r.meta.get("host", {}).get("index", i))
        )
    return {k: sorted(v) for k, v in sorted(out.items(), key=lambda kv: min(kv[1]))}


def describe_physics_mix(by_part: dict[str | None, list[int]], n_parts: int | None = None) -> str:
    """``parts 0, 1 on mjx, parts 2, 3 on c`` (of ``n_parts``, when given)."""
    of = f" of {n_parts}" if n_parts else ""
    return ", ".join(
        f"part{'s' * (len(ps) > 1)} {', '.join(map(str, ps))}{of} on {k}"
        for k, ps in by_part.items()
    )


def check_same_physics(parts: list[Results]) -> tuple[str | None, str | None]:
    """The physics backend and model shared by the parts of one arm
    (:func:`recorded_physics`, :func:`recorded_model`).

    Raises:
      Invalid: the parts were made with different backends or models; the message names the
        arm, which parts ran on which, and how to get one consistent arm. Nothing is changed.
    """
    by_part = physics_by_part(parts)
    if len(by_part) <= 1:
        first = parts[0].meta if parts else {}
        return recorded_physics(first), recorded_model(first)
    n = parts[0].meta.get("host", {}).get("count")
    first = next(iter(by_part))
    raise Invalid(
        f"{arm_name(parts[0].meta)}: its parts were made with different physics (backend, "
        f"model: {describe_physics_mix(by_part, n)}); they are not merged into one arm (no "
        "file is changed). For one consistent arm, run the other parts again where the task's "
        f"physics resolves to {first!r} (physics='auto' is MJX on an accelerator, the C "
        "engine on a CPU; the model follows the task's options) and move the others' files "
        "away, or redo the arm with the physics fixed in its config (overrides task_options "
        '[["physics", "mjx"]] or [["physics", "c"]]: a new spec, so every part is computed '
        "again)"
    )


def merge_hosts(parts: list[Results]) -> Results:
    """One :class:`Results` from the per-host files of a multi-host arm, runs in global order.

    Per-run arrays are concatenated and ordered by ``run_index``; board arrays and the metadata
    come from host 0, with ``n_runs`` the total, ``wall_time_s`` the slowest host's (the sum
    of the parts' when they were run one by one with ``--shard``, as are their CPU and
    compilation times), ``hosts`` every host's
    device block and ``parts`` each part's index, runs, wall time, device and git commit.

    ``physics`` and ``model`` are the parts' common :func:`recorded_physics` and
    :func:`recorded_model`.

    Raises:
      Invalid: the parts do not hold every run exactly once, have different spec hashes, or
        were made with different physics backends or models (:func:`check_same_physics`).
    """
    parts = sorted(parts, key=lambda r: r.meta.get("host", {}).get("index", 0))
    hashes = sorted({str(r.meta.get("spec_hash")) for r in parts})
    if len(hashes) > 1:
        raise Invalid(f"host parts written for different specs (spec hashes {hashes})")
    physics, model = check_same_physics(parts)
    index = np.concatenate([r.arrays["run_index"] for r in parts])
    order = np.argsort(index, kind="stable")
    if not np.array_equal(index[order], np.arange(index.size)):
        raise Invalid(f"host parts do not cover runs 0..{index.size - 1} exactly once")
    arrays = {}
    for name, first in parts[0].arrays.items():
        if name.startswith("board_"):
            arrays[name] = first
        else:
            arrays[name] = np.concatenate([r.arrays[name] for r in parts])[order]
    meta = dict(parts[0].meta)
    meta["n_runs"] = int(index.size)
    meta[PHYSICS_KEY] = physics
    meta[MODEL_KEY] = model
    walls = [float(r.meta.get("wall_time_s", 0.0)) for r in parts]
    shards = all(r.meta.get("host", {}).get("shard") for r in parts)
    meta["wall_time_s"] = sum(walls) if shards else max(walls)
    for key in ("cpu_time_s", "compile_s"):  # a part's own; the arm's is their sum
        if shards and all(key in r.meta for r in parts):
            meta[key] = sum(float(r.meta[key]) for r in parts)
    meta["hosts"] = [r.meta.get("device", {}) for r in parts]
    meta["parts"] = [
        {
            "index": int(r.meta.get("host", {}).get("index", i)),
            "shard": bool(r.meta.get("host", {}).get("shard", False)),
            "n_runs": int(r.meta.get("n_runs", 0)),
            "wall_time_s": w,
            "device": r.meta.get("device", {}),
            "git": r.meta.get("git", {}),
            PHYSICS_KEY: recorded_physics(r.meta),
            MODEL_KEY: recorded_model(r.meta),
        }
        for i, (r, w) in enumerate(zip(parts, walls, strict=True))
    ]
    return Results(arrays=arrays, meta=meta, path=parts[0].path)


def load_dir(
    root: str | os.PathLike, problems: dict[Path, str] | None = None
) -> dict[tuple[str, str, str], Results]:
    """Every valid results file under ``root``: ``{(config, task, arm): Results}``.

    Invalid files are skipped (the sweep recomputes them) and, when ``problems`` is given,
    recorded there as ``{path: reason}`` so that a caller can say which arms it lacks and
    why; files are never changed here. The keys come from the metadata,
    not the file names. The per-host files of a multi-host arm (``name.host{p}of{P}.npz``) are
    merged when all ``P`` are present, valid, of one spec and of one physics backend
    (:func:`merge_hosts`), and skipped otherwise (a refused set's reason goes to ``problems``
    under each of its parts). When an arm has several
    candidates (a single-host file and per-host sets of other host counts, left by earlier
    runs), the most recently written one wins (file modification time; a set's newest part).
    """
    found: list[tuple[float, Results]] = []
    hosts: dict[tuple[Path, int], list[tuple[float, Results]]] = {}
    for p in sorted(Path(root).glob("*/*.npz")):
        try:
            res = load(p)
            validate(res)
        except Invalid as e:
            if problems is not None:
                problems[p] = str(e)
            continue
        m = _HOST_RE.match(p.stem)
        if m:
            hosts.setdefault((p.with_name(m["base"]), int(m["n"])), []).append(
                (p.stat().st_mtime, res)
            )
            continue
        found.append((p.stat().st_mtime, res))
    for (_, n), parts in hosts.items():
        if len(parts) != n:
            continue
        try:
            res = merge_hosts([r for _, r in parts])
        except Invalid as e:
            if problems is not None:
                for _, r in parts:
                    problems[r.path] = str(e)
            continue
        found.append((max(t for t, _ in parts), res))
    out = {}
    for _, res in sorted(found, key=lambda c: c[0]):  # newest last, so it wins
        spec = res.meta.get("spec", {})
        out[(spec.get("config"), spec.get("task"), spec.get("arm"))] = res
    return out


def load_incomplete_parts(root: str | os.PathLike) -> dict[tuple[str, str, str], Results]:
    """The runs so far of every arm run in parts (``--shard``, per-host files) whose set of
    parts is not complete yet: ``{(config, task, arm): Results}``, the valid parts' runs in
    ``run_index`` order, ``meta["n_runs"]`` their number and ``meta["partial_parts"]``
    ``[parts present, P]``. For previews (``python -m experiments.plot --partial``); complete
    sets are :func:`load_dir`'s. Parts of different specs or physics backends are not mixed (the
    set is left out).
    """
    sets: dict[tuple[Path, int], list[Results]] = {}
    for p in sorted(Path(root).glob("*/*.host*of*.npz")):
        m = _HOST_RE.match(p.stem)
        if not m:
            continue
        try:
            res = load(p)
            validate(res)
        except Invalid:
            continue
        sets.setdefault((p.with_name(m["base"]), int(m["n"])), []).append(res)
    out = {}
    for (_, n), parts in sets.items():
        if len(parts) >= n or len({str(r.meta.get("spec_hash")) for r in parts}) > 1:
            continue
        if len(physics_by_part(parts)) > 1:
            continue
        index = np.concatenate([r.arrays["run_index"] for r in parts])
        order = np.argsort(index, kind="stable")
        arrays = {
            name: first
            if name.startswith("board_")
            else np.concatenate([r.arrays[name] for r in parts])[order]
            for name, first in parts[0].arrays.items()
        }
        meta = {**parts[0].meta, "n_runs": int(index.size), "partial_parts": [len(parts), n]}
        spec = meta.get("spec", {})
        out[(spec.get("config"), spec.get("task"), spec.get("arm"))] = Results(
            arrays=arrays, meta=meta, path=parts[0].path
        )
    return out
