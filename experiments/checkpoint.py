"""Checkpoints of a running sweep arm: resume an interrupted arm from its last saved chunk.

:func:`experiments.runner.run_arm` runs an arm chunk by chunk (a chunk = some evaluation
intervals of every run). Given an :class:`ArmCheckpoint`, it saves after a chunk whenever at
least ``every_s`` seconds have passed since the last save (``0``: after every chunk but the
last), and on start resumes from a checkpoint that belongs to the same arm. The resumed results
are bit for bit those of an uninterrupted run: the carried training state is saved whole (every
leaf, typed PRNG keys as their raw key data) and the compiled programs are the same.

File format: an uncompressed ``.npz`` (zip, ``ZIP_STORED``) named ``<results file>.ckpt``
(:func:`path_for`; not ``*.npz``, so results globs never pick it up), written to a temporary
name in the same folder, ``fsync``-ed and moved into place with :func:`os.replace`
(:func:`experiments.results.atomic_file`, as the results files). Members:

* ``state_{i}``: leaf ``i`` of the carried state (``jax.tree.leaves`` order), this host's rows
  of the padded run axis (all ``n_pad`` rows with one host); typed keys as
  ``jax.random.key_data``;
* ``metric_{j}``: the per-evaluation metrics gathered so far, this host's runs (padding
  dropped), ``(n_local_runs, done, ...)``;
* ``__meta__``: JSON: ``format``, ``identity`` (see below), ``done``, ``num_evals``, the state
  leaves' shapes / dtypes / key implementations, the metric names, the caller's ``extra``
  (e.g. wall time so far), ``written_utc``, ``git``.

Identity: a checkpoint is used only when its ``identity`` equals the current one: the caller's
entries (the sweep gives the spec hash of its results file and, for a MuJoCo task, the
resolved physics backend: :attr:`ArmCheckpoint.physics`) and the runner's (a hash of every
run's config leaves, static fields and key; ``n_runs``, ``n_pad``, ``num_evals``, the chunk
plan, the mesh's devices, the host index and count, package versions, x64 and ``XLA_FLAGS``).
A checkpoint that does not match, or is truncated or corrupt (zip CRC), is ignored with a
one-line message and the arm starts from zero; it is never mixed with a fresh run.

Memory: each leaf is fetched to the host, written and released before the next, so saving holds
at most one leaf's extra host copy (none on one CPU device, where the host view aliases the
device buffer); restoring reads and places one leaf at a time.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from experiments import results as R

__all__ = [
    "FORMAT",
    "SUFFIX",
    "IGNORED_SUFFIX",
    "DEFAULT_EVERY_S",
    "ArmCheckpoint",
    "Invalid",
    "path_for",
    "write",
    "open_checkpoint",
    "read_meta",
    "peek",
    "remove",
    "diff_identity",
]

FORMAT = 1
SUFFIX = ".ckpt"
#: Appended to a checkpoint that a run could not resume, which it moves aside rather than
#: overwrite (:func:`experiments.runner._try_resume`).
IGNORED_SUFFIX = ".ignored"
#: Default seconds between two checkpoints of an arm.
DEFAULT_EVERY_S = 120.0
META = "__meta__"
Invalid = R.Invalid


@dataclasses.dataclass
class ArmCheckpoint:
    """Where and how often :func:`experiments.runner.run_arm` checkpoints one arm.

    ``physics``: the resolved physics backend of the arm's task in this run
    (:func:`experiments.results.task_physics`; ``None`` for tasks without one); when given it
    joins ``identity`` under :data:`experiments.results.PHYSICS_KEY`, so a checkpoint made on
    the other backend is reported and ignored (:func:`diff_identity`), as one of another
    machine is. ``model`` (the task's :func:`experiments.results.task_model`) joins it under
    :data:`experiments.results.MODEL_KEY` likewise; a checkpoint saved without that entry
    counts as made with ``legacy_model`` (:func:`experiments.results.legacy_model`).

    ``deadline`` (a :func:`time.monotonic` time): the runner stops after the chunk whose
    successor would end past it (estimated from the chunk just run), saves a checkpoint and
    raises :class:`TimeLimit`; the next call resumes from that checkpoint.

    The runner fills in ``resumed_from`` (evaluations already done when it resumed; 0 for a
    fresh start), ``restored_extra`` (the ``extra`` dict saved with the resumed checkpoint; ``{}``
    for a fresh start) and ``saves`` (checkpoints written in this call).
    """

    path: Path  # the checkpoint file (see path_for)
    every_s: float = DEFAULT_EVERY_S  # seconds between saves; 0 = after every chunk
    identity: dict = dataclasses.field(default_factory=dict)  # caller's identity, JSON-able
    extra: Callable[[], dict] | None = None  # JSON-able data saved with each checkpoint
    log: Callable[[str], None] | None = None  # one-line messages (resume / ignored)
    on_save: Callable[[int], Any] | None = None  # called with the done count after each save
    physics: str | None = None  # the task's resolved physics backend ("mjx" / "c"), if any
    model: str | None = None  # the fingerprint of the task's MuJoCo model, if any
    legacy_model: str | None = None  # the model of a checkpoint saved without one
    deadline: float | None = None  # time.monotonic() by which to stop, checkpointed (TimeLimit)
    resumed_from: int = 0
    restored_extra: dict = dataclasses.field(default_factory=dict)
    saves: int = 0

    def __post_init__(self):
        self.path = Path(self.path)
        if self.physics is not None:
            self.identity = {**self.identity, R.PHYSICS_KEY: str(self.physics)}
        if self.model is not None:
            self.identity = {**self.identity, R.MODEL_KEY: str(self.model)}

    @property
    def legacy(self) -> dict:
        """What a saved identity without an entry had (:func:`diff_identity`): the model of a
        checkpoint written before the model fingerprint (``legacy_model``), beside
        :data:`LEGACY_IDENTITY`."""
        extra = {} if self.legacy_model is None else {R.MODEL_KEY: str(self.legacy_model)}
        return {**LEGACY_IDENTITY, **extra}

    def say(self, line: str) -> None:
        """Send ``line`` to ``log`` (if any)."""
        if self.log is not None:
            self.log(line)


class TimeLimit(Exception):
    """A run stopped at its deadline (:attr:`ArmCheckpoint.deadline`) with its state saved, or
    a sweep stopped before an arm at its deadline; calling again resumes."""


def path_for(results_path: str | os.PathLike) -> Path:
    """The checkpoint of the arm whose results file is ``results_path``: ``<results>.ckpt``."""
    p = Path(results_path)
    return p.with_name(p.name + SUFFIX)


def _jsonable(x: Any) -> Any:
    """``x`` through a JSON round trip (tuples become lists), so identities compare equal."""
    return json.loads(json.dumps(R.to_jsonable(x), sort_keys=True))


#: What a saved identity lacking an entry had: written before the MuJoCo tasks had the
#: ``physics=`` option, a checkpoint was made on MJX (:data:`experiments.results.LEGACY_PHYSICS`).
LEGACY_IDENTITY = {R.PHYSICS_KEY: R.LEGACY_PHYSICS}


def diff_identity(saved: dict, current: dict, legacy: dict | None = None) -> str | None:
    """The first entry in which two identities differ, as ``"name: saved != current"``, or
    ``None`` when they are equal.

    An entry of ``legacy`` (``{name: value}``; default :data:`LEGACY_IDENTITY`, e.g.
    :attr:`ArmCheckpoint.legacy`) that ``current`` has and ``saved`` lacks counts as that
    value: a ``saved`` identity without :data:`experiments.results.PHYSICS_KEY` was written
    before the MuJoCo tasks had the ``physics=`` option, on MJX."""
    saved, current = _jsonable(saved), _jsonable(current)
    for name, value in _jsonable(LEGACY_IDENTITY if legacy is None else legacy).items():
        if name in current and name not in saved:
            saved[name] = value
    return _diff(saved, current)


def _diff(saved: dict, current: dict) -> str | None:
    """:func:`diff_identity` of two JSON-normalised identities."""
    for name in sorted(set(saved) | set(current)):
        a, b = saved.get(name, "<absent>"), current.get(name, "<absent>")
        if a != b:
            if isinstance(a, dict) and isinstance(b, dict):
                sub = _diff(a, b)
                return f"{name}.{sub}"
            a_s, b_s = json.dumps(a), json.dumps(b)
            if len(a_s) > 40 or len(b_s) > 40:
                return f"{name} differs"
            return f"{name}: {a_s} != {b_s}"
    return None


def write(
    path: str | os.PathLike,
    members: Iterable[tuple[str, Callable[[], Any]]],
    meta: Callable[[dict[str, dict]], dict],
) -> Path:
    """Write an uncompressed ``.npz`` atomically, fetching one member at a time.

    Args:
      path: final file name.
      members: ``(name, get)`` pairs; ``get()`` returns the array (NumPy or anything
        ``np.asarray`` takes), called only when that member is written and released after.
      meta: called after every member is written with ``{name: {"shape", "dtype"}}``; returns
        the JSON document stored as ``__meta__``.

    Returns the final path.
    """
    path = Path(path)
    with R.atomic_file(path) as f:
        described: dict[str, dict] = {}
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name, get in members:
                arr = np.asarray(get())
                described[name] = {"shape": list(arr.shape), "dtype": arr.dtype.str}
                with zf.open(f"{name}.npy", "w", force_zip64=True) as fid:
                    np.lib.format.write_array(fid, arr, allow_pickle=False)
                del arr
            doc = np.array(json.dumps(_jsonable(meta(described)), sort_keys=True))
            with zf.open(f"{META}.npy", "w", force_zip64=True) as fid:
                np.lib.format.write_array(fid, doc, allow_pickle=False)
    return path


class _Open:
    """An open checkpoint: ``meta`` (its JSON document) and ``get(name)`` (one member, read in
    full, zip CRC checked). Use as a context manager."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self._z = np.load(path, allow_pickle=False)
        except Exception as e:  # BadZipFile, OSError, ValueError, EOFError ...
            raise Invalid(f"unreadable ({type(e).__name__}: {e})") from None
        try:
            if not isinstance(self._z, np.lib.npyio.NpzFile) or META not in self._z.files:
                raise Invalid("no metadata")
            self.meta = json.loads(str(self.get(META)[()]))
            if not isinstance(self.meta, dict) or self.meta.get("format") != FORMAT:
                raise Invalid(f"format {self.meta.get('format')!r}, expected {FORMAT}")
        except BaseException:
            self.close()
            raise

    def get(self, name: str) -> np.ndarray:
        """Member ``name`` as an array; :class:`Invalid` if it is absent or corrupt."""
        try:
            return self._z[name]
        except Exception as e:  # KeyError, BadZipFile (CRC), ValueError, zlib.error ...
            raise Invalid(f"member {name!r} unreadable ({type(e).__name__}: {e})") from None

    def close(self) -> None:
        """Close the file."""
        z = getattr(self, "_z", None)
        if z is not None and hasattr(z, "close"):
            z.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_checkpoint(path: str | os.PathLike) -> _Open:
    """Open a checkpoint (context manager with ``.meta`` and ``.get(name)``).

    Raises:
      Invalid: missing, not a zip / npz, no metadata, or another format version.
    """
    path = Path(path)
    if not path.exists():
        raise Invalid("missing")
    return _Open(path)


def read_meta(path: str | os.PathLike) -> dict:
    """The ``__meta__`` document of a checkpoint (reads nothing else); :class:`Invalid` if it
    cannot be read."""
    with open_checkpoint(path) as ck:
        return ck.meta


def peek(path: str | os.PathLike, spec_hash: str | None = None) -> tuple[int, int] | None:
    """``(done, num_evals)`` of a checkpoint whose identity has ``spec_hash`` (any, if
    ``None``), or ``None`` when there is none or it cannot be read. For ``--list``."""
    try:
        meta = read_meta(path)
    except Invalid:
        return None
    if spec_hash is not None and meta.get("identity", {}).get("spec_hash") != spec_hash:
        return None
    try:
        return int(meta["done"]), int(meta["num_evals"])
    except (KeyError, TypeError, ValueError):
        return None


def remove(path: str | os.PathLike) -> bool:
    """Delete a checkpoint and any temporary file of an interrupted save; True if one existed."""
    path = Path(path)
    existed = path.exists()
    path.unlink(missing_ok=True)
    if path.parent.is_dir():
        for tmp in path.parent.glob(f".{path.name}.*.tmp"):
            tmp.unlink(missing_ok=True)
    return existed
