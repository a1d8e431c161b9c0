"""``python -m experiments.sweep --list``: every selected arm with its budget and status.

The status of an arm says what a sweep would do with it: ``done`` (skipped), ``missing``, an
unreadable or stale results file that will be redone, the parts of an arm run in parts
(``--shard``), or a checkpoint it resumes from (``partial k/n`` with the devices it resumes on
and the time left at its pace so far) or ignores (unreadable, another spec's). The results of
a MuJoCo arm say which physics backend and model made them (``physics mjx (model …)``; files
without the entries predate them, see :func:`experiments.results.recorded_engine`), and whether
that model is another than the one the task builds now; parts of one arm made on different
backends or models are flagged (they are not merged). Nothing runs and nothing is written.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from experiments import checkpoint as C
from experiments import results as R
from experiments.arms import Unavailable, default_make_config, log_line
from experiments.parts import hosts_done, parts_done, shard_suffix
from experiments.specs import ArmSpec


def checkpoint_devices(meta: dict) -> list[str] | None:
    """The devices a checkpoint (its ``meta``) was written on (``["cpu:cpu", "cpu:cpu"]``),
    or ``None``."""
    devices = (meta.get("identity") or {}).get("runner", {}).get("devices")
    return [str(d) for d in devices] if isinstance(devices, list) else None


def checkpoint_left_s(meta: dict) -> float | None:
    """Seconds a checkpointed arm still needs at its pace so far: the median wall time of
    its checkpointed chunks (``extra["chunk_wall_s"]``, one per chunk of every part, the
    compiling ones included) per evaluation, times the evaluations left; ``None`` without
    timings."""
    walls = (meta.get("extra") or {}).get("chunk_wall_s") or []
    try:
        done, total = int(meta["done"]), int(meta["num_evals"])
        walls = [float(w) for w in walls]
    except (KeyError, TypeError, ValueError):
        return None
    if not walls or done < 1:
        return None
    return statistics.median(walls) * len(walls) / done * max(total - done, 0)


def _duration(s: float) -> str:
    """``less than a minute``, ``about 12 min`` below an hour and a half, else
    ``about 2.4 h``."""
    if s < 60:
        return "less than a minute"
    return f"about {round(s / 60)} min" if s < 5400 else f"about {s / 3600:.1f} h"


def _partial_status(
    part: tuple[int, int],
    devices: list[str] | None,
    cpu_devices: int | None,
    left_s: float | None = None,
) -> str:
    """``partial k/n`` plus the device set the checkpoint resumes on (only that one) and,
    when it resumes, the time left at the arm's pace so far (``left_s``)."""
    status = f"partial {part[0]}/{part[1]}"
    restarts = False
    if devices:
        platforms = sorted({d.split(":", 1)[0] for d in devices})
        status += f" on {len(devices)} {'/'.join(platforms)} device{'s' * (len(devices) > 1)}"
        restarts = cpu_devices is not None and (platforms != ["cpu"] or len(devices) != cpu_devices)
    if restarts:
        status += f" (not resumed with --cpu-devices {cpu_devices}: the arm restarts)"
    elif left_s is not None:
        status += f", {_duration(left_s)} left at its pace so far"
    return status


def redo_reason(reason: str) -> str:
    """The ``--list`` status of an arm whose results file :func:`experiments.results.check`
    refused with ``reason``: ``missing``, or what is wrong with the file and that the sweep
    will compute the arm again (the file is replaced only by a finished new one)."""
    if reason == "missing":
        return reason
    if reason.startswith("unreadable"):
        return "unreadable results file, will be redone"
    if reason.startswith("stale"):
        return "results of another spec, will be redone"
    return f"incomplete results file ({reason}), will be redone"


def _ignored_checkpoint(path: Path, h: str) -> str:
    """``--list``: why the checkpoint at ``path`` will not be resumed (unreadable, or another
    spec's), or ``""`` when there is none."""
    if not path.exists():
        return ""
    try:
        meta = C.read_meta(path)
    except C.Invalid:
        return "unreadable checkpoint, will be ignored (the arm starts from zero)"
    if (meta.get("identity") or {}).get("spec_hash") != h:
        return "checkpoint of another spec, will be ignored (the arm starts from zero)"
    return "unreadable checkpoint, will be ignored (the arm starts from zero)"


def _model_now(arm: ArmSpec, physics: str | None) -> str | None:
    """The fingerprint of the model the arm's task builds now with its first run's
    ``task_options`` on the backend ``physics`` of its files (``None``: no model)."""
    options = (arm.overrides[0] if arm.overrides else {}).get("task_options")
    try:
        return R.model_on(arm.task, options, physics)
    except (TypeError, ValueError):
        return None


def _physics_of_files(arm: ArmSpec, out: Path, h: str, n_parts: int | None) -> str:
    """``--list``: the physics backend of the arm's valid results (its single file, or its
    parts of ``n_parts``), e.g. ``"physics mjx"``; with parts of different backends, which
    ran on which and that they will not be merged; ``""`` for tasks without a backend."""
    path = arm.path(out)
    if n_parts is None:
        files = [path]
    else:
        ps = parts_done(path, h).get(n_parts, [])
        files = [path.with_name(f"{path.stem}{shard_suffix((p, n_parts))}.npz") for p in ps]
    loaded = []
    for q in files:
        try:
            loaded.append(R.load(q))
        except R.Invalid:
            continue
    by_part = R.physics_by_part(loaded)
    if not by_part or set(by_part) == {None}:
        return ""
    if len(by_part) == 1:
        model = R.recorded_model(loaded[0].meta)
        now = _model_now(arm, R.recorded_physics(loaded[0].meta))
        if model is None or now is None or model == now:
            return f"physics {next(iter(by_part))}"
        return (
            f"physics {next(iter(by_part))}, another model than the task's now (model {now}): "
            "a rerun would give other numbers"
        )
    return (
        f"MIXED PHYSICS ({R.describe_physics_mix(by_part, n_parts)}): the parts are not "
        "merged; run the odd parts again on one backend or redo the arm"
    )


def list_arms(
    arms: Sequence[ArmSpec],
    out: Path,
    make_config: Callable[..., Any] = default_make_config,
    log: Callable[[str], None] = log_line,
    cpu_devices: int | None = None,
    shard: tuple[int, int] | None = None,
) -> None:
    """Print every arm with its runs, budget and status (no training).

    An arm run in parts (``--shard``) shows how many of them are done, and with ``shard``
    the status of that part (done, partial or missing) is added.

    A checkpoint's status names the devices it was written on: it resumes only on the same
    device set (e.g. the same ``--cpu-devices``); ``cpu_devices`` (the command line's) flags
    one that would be ignored. A checkpoint that would resume also says how long the arm
    still needs at its pace so far (:func:`checkpoint_left_s`).
    """
    # text columns at least one space wider than their longest entry
    wc = max([7, *(len(a.config) + 1 for a in arms)])
    wt = max([30, *(len(a.task) + 1 for a in arms)])
    wa = max([10, *(len(a.arm) + 1 for a in arms)])
    header = (
        f"{'figure':<{wc}}{'task':<{wt}}{'arm':<{wa}}{'runs':>6}{'steps/run':>11}"
        f"{'eval every':>11}{'evals':>7}{'env steps':>13}  status"
    )
    log(header)
    total = 0
    for arm in arms:
        try:
            cfg = make_config(arm.task, **arm.overrides[0])
            steps, every, evals = int(cfg.total_steps), int(cfg.eval_every), int(cfg.num_evals)
            status = arm_status(arm, out, cpu_devices=cpu_devices, shard=shard)
        except Unavailable as e:
            ov = arm.overrides[0]
            steps = int(ov.get("total_steps", 0))
            every = int(ov.get("eval_every", 0))
            evals = steps // every if every else 0
            status = f"unavailable: {e}"
        total += steps * arm.n_runs
        log(
            f"{arm.config:<{wc}}{arm.task:<{wt}}{arm.arm:<{wa}}{arm.n_runs:>6}{steps:>11}"
            f"{every:>11}{evals:>7}{steps * arm.n_runs:>13}  {status}"
        )
    log(f"{len(arms)} arms, {total} env steps in all")


def arm_status(
    arm: ArmSpec,
    out: Path,
    *,
    cpu_devices: int | None = None,
    shard: tuple[int, int] | None = None,
) -> str:
    """The ``--list`` status of one arm under ``out`` (see :func:`list_arms`)."""
    h = R.spec_hash(arm.spec())
    ok, reason = R.check(arm.path(out), h)
    status = "done" if ok else redo_reason(reason)
    physics = _physics_of_files(arm, out, h, None) if ok else ""
    hosts = None if ok else hosts_done(arm.path(out), h)
    if hosts is not None:
        ok, status = True, f"done ({hosts} hosts)"
        physics = _physics_of_files(arm, out, h, hosts)
    parts = {} if ok else parts_done(arm.path(out), h)
    if parts:
        status = "; ".join(
            f"{len(ps)}/{n} parts done ({', '.join(map(str, ps))})"
            + (f", {note}" if (note := _physics_of_files(arm, out, h, n)) else "")
            for n, ps in parts.items()
        )
    elif physics:
        status = f"{status}, {physics}"
    mine = arm.path(out, shard_suffix(shard) if shard is not None else "")
    ckpt_path = C.path_for(mine)
    part = None if ok else C.peek(ckpt_path, h)
    ignored = "" if ok or part is not None else _ignored_checkpoint(ckpt_path, h)
    this = ""
    if part is not None:
        try:
            meta = C.read_meta(ckpt_path)
        except C.Invalid:
            meta = {}
        this = _partial_status(part, checkpoint_devices(meta), cpu_devices, checkpoint_left_s(meta))
        ck_physics = (meta.get("identity") or {}).get(R.PHYSICS_KEY)
        if ck_physics is not None:
            this += f", physics {ck_physics}"
    if shard is not None and not ok:
        done = R.check(mine, h)[0]
        this = f"part {shard[0]}/{shard[1]} {'done' if done else this or 'missing'}"
    if this:
        status = this if shard is None and not parts else f"{status}; {this}"
    if ignored:
        status = f"{status}; {ignored}"
    return status
