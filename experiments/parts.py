"""Arms run in parts: ``--shard p/P`` and the per-host results files of a multi-host sweep.

Part ``p`` of ``P`` of an arm holds the runs :func:`shard_runs` gives it and is written as host
``p`` of ``P`` writes its runs in a multi-host cluster, ``<task>__<arm>.host{p}of{P}.npz``
(:func:`shard_suffix`); :func:`experiments.results.load_dir` merges a complete set. This module
says which parts are on disk (:func:`parts_done`, :func:`hosts_done`), whether an arm is
finished in either form (:func:`whole_arm_done`, :func:`finished_on_disk`), and whether a part
about to run would have another physics backend than the arm's parts on disk
(:func:`physics_clash`; such parts are not merged), and which cut of an arm into parts has the
most work on disk (:func:`partition_in_progress`), which a later call resumes rather than cut
the arm anew.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments import checkpoint as C
from experiments import results as R
from experiments.specs import ArmSpec


def parse_shard(text: str) -> tuple[int, int]:
    """``"p/P"`` (``0 <= p < P``, ``P >= 2``) as ``(p, P)``: the ``--shard`` option.

    Raises:
      ValueError: anything else, with the rule in the message.
    """
    parts = str(text).split("/")
    try:
        p, n = (int(x) for x in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        p = n = None
    if p is None or n is None or n < 2 or not 0 <= p < n:
        raise ValueError(
            f"--shard {text!r}: expected p/P with P >= 2 parts and 0 <= p < P, e.g. 0/2 "
            "(part 0 of 2)"
        )
    return p, n


def shard_runs(n_runs: int, shard: tuple[int, int]) -> np.ndarray:
    """Global indices of the runs of part ``p`` of ``P`` of an arm of ``n_runs`` runs.

    The run axis is cut into ``P`` contiguous parts whose sizes differ by at most one
    (``np.array_split``), so no part is empty while ``P <= n_runs``.

    Raises:
      ValueError: ``P > n_runs``.
    """
    p, n = shard
    if n > n_runs:
        raise ValueError(f"--shard {p}/{n}: the arm has only {n_runs} runs, fewer than {n} parts")
    return np.array_split(np.arange(n_runs), n)[p]


def shard_suffix(shard: tuple[int, int]) -> str:
    """File-name suffix of a part's results: ``.host{p}of{P}``, the per-host file format.

    A part is written exactly as host ``p`` of a ``P``-host cluster writes its runs (with
    their global ``run_index``), so :func:`experiments.results.load_dir` merges a complete
    set of parts into the arm, and the sweep skips an arm whose parts are all done.
    """
    return f".host{shard[0]}of{shard[1]}"


def parts_done(path: Path, h: str) -> dict[int, list[int]]:
    """``{P: [p, ...]}``: the valid per-part (per-host) files of spec hash ``h`` found beside
    ``path``, by part count."""
    found: dict[int, list[int]] = {}
    for q in path.parent.glob(f"{path.stem}.host*of*.npz"):
        m = R._HOST_RE.match(q.stem)
        if m and m["base"] == path.stem and R.check(q, h)[0]:
            found.setdefault(int(m["n"]), []).append(int(m["p"]))
    return {n: sorted(ps) for n, ps in sorted(found.items())}


def hosts_done(path: Path, h: str) -> int | None:
    """The host count ``P`` of a complete set of valid per-host results files of spec hash
    ``h`` (``<path stem>.host{p}of{P}.npz``, written by a multi-host sweep or ``--shard``),
    else ``None``."""
    for n, ps in parts_done(path, h).items():
        if len(ps) == n:
            return n
    return None


def whole_arm_done(arm: ArmSpec, out: Path, h: str) -> str | None:
    """Where the whole arm's results are (its single file, or ``P parts``), or ``None``."""
    path = arm.path(out)
    if R.check(path, h)[0]:
        return str(path)
    n = hosts_done(path, h)
    return None if n is None else f"{n} parts, {path.stem}.host*of{n}.npz"


def finished_on_disk(arm: ArmSpec, out: Path, shard: tuple[int, int] | None = None) -> bool:
    """Whether ``arm`` (or its part ``shard``) has valid results of its current spec under
    ``out``: its own file, every host's or every part's (written by whichever process)."""
    h = R.spec_hash(arm.spec())
    if shard is not None and R.check(arm.path(out, shard_suffix(shard)), h)[0]:
        return True
    return whole_arm_done(arm, out, h) is not None


def partition_in_progress(arm: ArmSpec, out: Path) -> tuple[int, list[int]] | None:
    """``(P, parts left)`` of the cut of ``arm``'s runs into ``P`` seed parts (``P == 1``: the
    arm whole) with the most work of the arm's current spec on disk under ``out``, or ``None``
    when no cut has any. Work counts a finished part's runs, and a checkpointed part's runs
    times the fraction of its evaluations done (:func:`experiments.checkpoint.peek`); the parts
    left are those without results. ``--workers`` resumes an arm in this cut: a checkpoint is
    resumed only by a process of its own part, so a call that cut the arm otherwise (fewer arms
    left, another CPU count) would start those runs from zero."""
    path = arm.path(out)
    h = R.spec_hash(arm.spec())
    finished = parts_done(path, h)
    counts = set(finished)
    for q in path.parent.glob(f"{path.stem}.host*of*.npz{C.SUFFIX}"):
        m = R._HOST_RE.match(q.name[: -len(f".npz{C.SUFFIX}")])
        if m and m["base"] == path.stem:
            counts.add(int(m["n"]))
    if C.path_for(path).exists():
        counts.add(1)
    best: tuple[float, int, list[int]] | None = None
    for n in sorted(counts):
        if n > arm.n_runs:
            continue
        work, left = 0.0, []
        for k, runs in enumerate(np.array_split(np.arange(arm.n_runs), n)):
            if k in finished.get(n, []):
                work += len(runs)
                continue
            left.append(k)
            file = path if n == 1 else arm.path(out, shard_suffix((k, n)))
            seen = C.peek(C.path_for(file), h)
            if seen is not None and seen[1] > 0:
                work += len(runs) * seen[0] / seen[1]
        if work > 0 and left and (best is None or work > best[0]):
            best = (work, n, left)
    return None if best is None else (best[1], best[2])


def physics_clash(arm: ArmSpec, out: Path, physics: str | None) -> str | None:
    """Why a part of ``arm`` run with physics ``physics`` (this run's backend and model,
    :func:`experiments.results.engine_label`) would not merge with the parts of the arm's
    current spec under ``out``, or ``None``: the parts made on another backend or model
    (:func:`experiments.results.recorded_engine`; MuJoCo parts without the entries are MJX
    with the model of :func:`experiments.results.legacy_model`)."""
    path = arm.path(out)
    h = R.spec_hash(arm.spec())
    others: list[R.Results] = []
    count = None
    for n, ps in parts_done(path, h).items():
        for p in ps:
            try:
                res = R.load(path.with_name(f"{path.stem}{shard_suffix((p, n))}.npz"))
            except R.Invalid:
                continue
            if R.recorded_engine(res.meta) != physics:
                others.append(res)
                count = n
    if not others:
        return None
    mix = R.describe_physics_mix(R.physics_by_part(others), count)
    return (
        f"{arm.name}: {mix} on disk, but this run's physics is {physics!r}; parts of "
        "different physics (backend or model) are not merged into one arm. Run this part "
        "where the physics resolves as theirs (physics='auto' is MJX on an accelerator, the C "
        "engine on a CPU), or redo the arm with the physics fixed in its config (task_options)"
    )
