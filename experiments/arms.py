"""Running the arms of a sweep: one arm at a time, skipped when done, resumed when interrupted.

:func:`run_sweep` runs (or skips) every selected arm in order with :func:`run_one`, which takes
the arm's lock (two sweeps on one results folder split the arms), skips an arm whose results
file is valid for its spec (or whose parts are all done), builds the run configs and keys,
runs them with :func:`experiments.runner.run_arm` (``jit(vmap(train))``, chunked, with
checkpoints and progress), and writes the results file with its provenance
(:mod:`experiments.results`). Run ``(g, r)`` of an arm gets the key
``fold_in(fold_in(key(seed), g), r)`` (:func:`make_keys`).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

# ``import envs`` applies envs.xla_flags. XLA reads XLA_FLAGS when its first backend starts, and
# distributed.initialize / host_suffix query JAX before any trainer is imported; without the
# flags vmapped MJX programs run ~100x slower on the CPU (envs/xla_flags.py).
import envs  # noqa: F401
from experiments import checkpoint as C
from experiments import distributed
from experiments import results as R
from experiments.parts import (
    finished_on_disk,
    parts_done,
    physics_clash,
    shard_runs,
    shard_suffix,
    whole_arm_done,
)
from experiments.progress import ArmProgress, SweepClock
from experiments.specs import ArmSpec
from experiments.stats import mean_and_se

PROGRESS_UPDATES = 10  # progress-bar updates per arm (chunks of the compiled run)


def log_line(line: str) -> None:
    """Print one log line to stdout, flushed (logs interleave with the stderr progress bars)."""
    print(line, flush=True)


class Unavailable(Exception):
    """The trainer of a task is not installed / not implemented yet: the arm is skipped."""


def _tuples(value: Any) -> Any:
    """JSON lists as (nested) tuples: static config fields such as ``hidden`` are tuples."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def default_make_config(task: str, **overrides: Any):
    """``pe_jax.config(task, **overrides)``; :class:`Unavailable` if its trainer is absent."""
    import pe_jax

    if task.startswith("MiniGrid"):
        # Import the boards outside any jit trace: envs.gridworld builds FOUR_ROOMS_PAPER with
        # jnp ops at import time, which would leak a tracer if first imported inside a trace.
        import envs.gridworld  # noqa: F401
    overrides = {k: _tuples(v) for k, v in overrides.items()}
    try:
        cfg = pe_jax.config(task, **overrides)
        pe_jax.trainer(cfg)  # imports the trainer module
    except (ImportError, NotImplementedError) as e:
        raise Unavailable(f"trainer for {task} not available ({type(e).__name__}: {e})") from e
    return cfg


def default_run_arm():
    """:func:`experiments.runner.run_arm`, or :class:`Unavailable` if the runner is absent."""
    try:
        from experiments.runner import run_arm
    except ImportError as e:
        raise Unavailable(f"experiments.runner not available ({e})") from e
    return run_arm


def chunk_evals(num_evals: int, updates: int = PROGRESS_UPDATES) -> int:
    """Evaluations per compiled chunk: ``ceil(num_evals / updates)``, so the bar moves about
    ``updates`` times (at most two chunk lengths, so at most two compilations)."""
    return max(1, -(-int(num_evals) // int(updates)))


def make_keys(arm: ArmSpec):
    """Run keys ``fold_in(fold_in(key(seed), g), r)``, a typed key array ``(n_runs,)``."""
    import jax

    base = jax.random.key(arm.seed)
    fold = jax.vmap(lambda g, r: jax.random.fold_in(jax.random.fold_in(base, g), r))
    return fold(np.asarray(arm.group, np.uint32), np.asarray(arm.rep, np.uint32))


def board_arrays(task: str, cfg: Any) -> dict[str, np.ndarray]:
    """Static board of a gridworld run, for the figures: walls, lava, start, task goal.

    Returns ``board_walls`` / ``board_lava`` ``(H, W)`` bool (indexed ``[y, x]``) and
    ``board_start`` / ``board_goal`` ``(2,)`` int32 ``(x, y)``. The board comes from the
    tabular trainer's ``initial_layout(config)`` when it has one, else from the config's
    ``layout``: the paper's fixed board, or ``task.draw_layout(key(layout_seed))`` (the rule of
    :class:`pe_jax.config_tabular.TabularConfig`); an empty dict if that fails (figures then
    draw counts without walls). Lava boards differ per run; this is run 0's.
    """
    layout = None
    try:
        from pe_jax import imgep

        if hasattr(imgep, "initial_layout"):
            layout = imgep.initial_layout(cfg)
    except Exception:
        layout = None
    if layout is None:
        try:
            kind = getattr(cfg, "layout", "paper" if "FourRooms" in task else "drawn")
            if kind == "paper":
                layout = envs.make(task, layout="paper").layout
            else:  # TabularConfig: layout = task.draw_layout(key(layout_seed))
                import jax

                seed = int(np.asarray(getattr(cfg, "layout_seed", 0)))
                layout = envs.make(task).draw_layout(jax.random.key(seed))
        except Exception:
            layout = None
    if layout is None:
        return {}
    out: dict[str, np.ndarray] = {}
    for name, dtype in (("walls", bool), ("lava", bool), ("goal", np.int32)):
        val = getattr(layout, name, None)
        if val is not None:
            out[f"board_{name}"] = np.asarray(val).astype(dtype)
    if getattr(layout, "start_pos", None) is not None:
        out["board_start"] = np.asarray(layout.start_pos).astype(np.int32)
    return out


def _per_run_arrays(metrics: dict[str, Any], n_runs: int) -> tuple[dict, dict]:
    """Split runner output into per-run arrays (leading axis n_runs) and other values."""
    arrays, other = {}, {}
    for k, v in metrics.items():
        try:
            arr = np.asarray(v)
        except Exception:
            other[k] = repr(v)
            continue
        if arr.dtype.kind in "biuf" and arr.ndim >= 1 and arr.shape[0] == n_runs:
            arrays[k] = arr
        else:
            other[k] = R.to_jsonable(arr) if arr.size <= 64 else f"array{arr.shape}"
    return arrays, other


class ArmOutcome(NamedTuple):
    """What happened to one arm: ``status`` in {"done", "skipped", "unavailable", "busy"}
    (busy: another process holds the arm's lock)."""

    arm: ArmSpec
    status: str
    message: str


@contextlib.contextmanager
def arm_lock(path: Path) -> Iterator[bool]:
    """Hold an exclusive lock on the arm whose results file is ``path`` (yields ``True``), or
    yield ``False`` at once when another process holds it.

    The lock is ``flock`` on ``.<results file>.lock`` beside it (kept afterwards; the kernel
    releases it when the holder exits, killed or not). Two sweeps sharing a results folder
    thereby split the arms between them instead of running one arm twice and deleting each
    other's temporaries. Without ``fcntl`` (Windows) there is no lock (always ``True``).
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield True
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path.parent / f".{path.name}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())  # who holds it, for a curious user
            yield True
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def run_one(arm: ArmSpec, out: Path, **kwargs: Any) -> ArmOutcome:
    """Run one arm unless it is done (see :func:`_run_one_locked` for ``kwargs``) or another
    process is running it: then the outcome is ``"busy"`` and nothing is touched."""
    log = kwargs.get("log", log_line)
    shard = kwargs.get("shard")
    suffix = shard_suffix(shard) if shard is not None else distributed.host_suffix()
    with arm_lock(arm.path(out, suffix)) as mine:
        if not mine:
            log(f"[busy] {arm.name}: another sweep process is running this arm; left to it")
            return ArmOutcome(arm, "busy", "locked by another process")
        return _run_one_locked(arm, out, **kwargs)


def _run_one_locked(
    arm: ArmSpec,
    out: Path,
    *,
    force: bool = False,
    make_config: Callable[..., Any] = default_make_config,
    run_arm: Callable[..., dict] | None = None,
    progress: bool = True,
    log: Callable[[str], None] = log_line,
    cli: Sequence[str] = (),
    checkpoint_every_s: float | None = C.DEFAULT_EVERY_S,
    shard: tuple[int, int] | None = None,
    sweep: SweepClock | None = None,
    tabular_device: str = "cpu",
    deadline: float | None = None,
) -> ArmOutcome:
    """Run one arm unless a finished, valid results file for the same spec exists.

    Returns the outcome; the results file is written atomically with provenance. In a
    multi-host JAX cluster every host writes its own runs to ``<task>__<arm>.host{p}of{P}.npz``
    (with their global ``run_index``); an arm is skipped only when every host has its file.

    Checkpoints: the runner saves the arm's state to ``<results file>.ckpt`` after a chunk
    whenever ``checkpoint_every_s`` seconds have passed since the last save (0: every chunk;
    ``None``: no checkpoints) and resumes from a matching one; the results record
    ``resumed_from`` and the wall time summed over the parts. ``force`` deletes the checkpoint;
    it is deleted once the results file is written.

    ``shard = (p, P)`` runs only part ``p`` of ``P`` of the arm's runs
    (:func:`experiments.parts.shard_runs`), in this one process, and writes them as host ``p``
    of ``P`` would (:func:`experiments.parts.shard_suffix`), with its own checkpoint: the
    parts of a long arm can run one after another, in separate runs or on separate
    machines, and merge into the arm. A part is skipped when its file or the whole arm is done,
    and a run without ``shard`` skips an arm whose parts are all done (``force`` recomputes it
    whole).

    Progress (``progress``) goes to stderr (:class:`experiments.progress.ArmProgress`: a bar
    on a terminal, else a line a minute); ``sweep`` adds the whole sweep's ETA.
    """
    if shard is not None and distributed.process_count() > 1:
        raise ValueError("--shard runs one part in one process; it cannot join a JAX cluster")
    job = _Job.of(arm, out, shard, log)
    for stale in job.path.parent.glob(f".{job.path.name}.*.tmp"):  # left by a killed write
        stale.unlink(missing_ok=True)  # (results and checkpoint temporaries alike)
    if force:
        if C.remove(job.ckpt_path):
            log(f"[force] {job.name}: checkpoint deleted ({job.ckpt_path})")
    else:
        skipped = _skip_if_done(job)
        if skipped is not None:
            return skipped
    try:
        configs = [make_config(arm.task, **ov) for ov in arm.overrides]
        runner = run_arm if run_arm is not None else default_run_arm()
    except Unavailable as e:
        log(f"[skip] {job.name}: {e}")
        return ArmOutcome(arm, "unavailable", str(e))
    keys = make_keys(arm)
    mine = None  # this part's global run indices (None: every run, or the cluster's rule)
    if shard is not None:
        clash = physics_clash(arm, out, _engine(arm, configs))
        if clash is not None:  # its results would never merge with the parts on disk
            log(f"[skip] {job.name}: {clash}")
            return ArmOutcome(arm, "unavailable", clash)
        mine = shard_runs(arm.n_runs, shard)
        configs, keys = [configs[i] for i in mine], keys[mine]
    metrics, timer, ckpt, mesh = _train(job, configs, keys, runner, progress,
                                        checkpoint_every_s, sweep,
                                        arm_mesh(configs, tabular_device), deadline)  # fmt: skip
    idx = _local_runs(arm.n_runs) if mine is None else mine  # this host's or part's runs
    return _store(job, configs, metrics, idx, mesh, cli, timer(), ckpt.resumed_from)


def _store(
    job: _Job,
    configs: list,
    metrics: dict,
    idx: np.ndarray,
    mesh: Any,
    cli: Sequence[str],
    timing: dict[str, Any],
    resumed_from: int,
    **extra_meta: Any,
) -> ArmOutcome:
    """Write the job's results file (its runs ``idx``, with ``extra_meta`` added to the
    metadata), delete its checkpoint, log the ``[done]`` line: the ``"done"`` outcome."""
    arrays, other = _results_arrays(job.arm, configs, metrics, idx)
    meta = _results_meta(job, configs, idx, mesh, other, cli, timing, resumed_from)
    meta.update(extra_meta)
    R.write(job.path, arrays, meta)
    C.remove(job.ckpt_path)
    _log_finished(job, arrays, meta, timing, resumed_from)
    fused = " (fused)" if "fused_with" in extra_meta else ""
    return ArmOutcome(job.arm, "done", f"{meta['wall_time_s']:.1f} s{fused}")


def _options(configs: Sequence[Any]) -> Any:
    """The first run's ``task_options`` (``()`` for none)."""
    return getattr(configs[0], "task_options", ()) if configs else ()


def _physics(arm: ArmSpec, configs: Sequence[Any]) -> str | None:
    """The physics backend the arm's task resolves to in this process (``None``: no such
    option), from its first run's ``task_options``."""
    return R.task_physics(arm.task, _options(configs))


def _model(arm: ArmSpec, configs: Sequence[Any]) -> str | None:
    """The fingerprint of the model the arm's task builds in this process
    (:func:`experiments.results.task_model`), from its first run's ``task_options``."""
    return R.task_model(arm.task, _options(configs))


def _engine(arm: ArmSpec, configs: Sequence[Any]) -> str | None:
    """:func:`experiments.results.engine_label` of :func:`_physics` and :func:`_model`."""
    return R.engine_label(_physics(arm, configs), _model(arm, configs))


class _Job(NamedTuple):
    """One arm (or part of one) as :func:`run_one` runs it: its files, spec hash and name."""

    arm: ArmSpec
    out: Path
    shard: tuple[int, int] | None
    path: Path  # the results file this process writes
    ckpt_path: Path
    h: str  # spec hash
    name: str  # for logs: the arm's, with the part
    log: Callable[[str], None]

    @classmethod
    def of(cls, arm, out, shard, log) -> _Job:
        """The job of ``arm`` under ``out`` (part ``shard``, or this host's runs)."""
        suffix = shard_suffix(shard) if shard is not None else distributed.host_suffix()
        path = arm.path(out, suffix)
        name = arm.name if shard is None else f"{arm.name} part {shard[0]}/{shard[1]}"
        return cls(arm, Path(out), shard, path, C.path_for(path), R.spec_hash(arm.spec()),
                   name, log)  # fmt: skip


def _skip_if_done(job: _Job) -> ArmOutcome | None:
    """The ``"skipped"`` outcome when the job's results (or the whole arm's) are done, else
    ``None`` (after logging why a file on disk is redone)."""
    ok, reason = R.check(job.path, job.h)
    single = distributed.process_count() == 1
    whole = whole_arm_done(job.arm, job.out, job.h) if single else None
    if whole is not None and not ok:
        job.log(f"[skip] {job.name}: done ({whole})")
        return ArmOutcome(job.arm, "skipped", "done")
    if all_hosts(ok):
        C.remove(job.ckpt_path)  # left behind if the process died between the two steps
        job.log(f"[skip] {job.name}: done ({job.path})")
        return ArmOutcome(job.arm, "skipped", "done")
    if ok:
        reason = "another host's results file is missing or invalid"
    if reason != "missing":
        job.log(f"[redo] {job.name}: {reason}")
    return None


class _PartTimer:
    """Times of every part of an arm so far (earlier parts from the checkpoint it resumed),
    saved with each checkpoint (``ArmCheckpoint.extra``) and in the results file."""

    def __init__(self, ckpt: C.ArmCheckpoint):
        self.ckpt = ckpt
        self.started = R.utc_now()
        self.git = R.git_info()
        self.compiled0 = _compile_seconds()
        self.t0, self.c0 = time.perf_counter(), time.process_time()
        self.chunk_ends: list[float] = []  # perf_counter at the end of each chunk (this part)

    def compiled(self) -> float:
        """Seconds of compilation in this part so far."""
        return _compile_seconds() - self.compiled0

    def __call__(self) -> dict[str, Any]:
        prior = self.ckpt.restored_extra
        compiled = self.compiled()
        return {
            "parts_wall_s": [*prior.get("parts_wall_s", []), time.perf_counter() - self.t0],
            "cpu_time_s": prior.get("cpu_time_s", 0.0) + time.process_time() - self.c0,
            "compile_s": prior.get("compile_s", 0.0) + compiled,
            # per part (a call that resumed a checkpoint compiles again, or reads JAX's cache)
            "parts_compile_s": [*prior.get("parts_compile_s", []), compiled],
            # first chunk of each part includes compilation (and restoring the checkpoint)
            "chunk_wall_s": [
                *prior.get("chunk_wall_s", []),
                *np.diff([self.t0, *self.chunk_ends]).tolist(),
            ],
            "started_utc": prior.get("started_utc", self.started),
            "git_parts": [*prior.get("git_parts", []), self.git],
        }


def _train(
    job: _Job,
    configs: list,
    keys: Any,
    runner: Callable[..., dict],
    progress: bool,
    checkpoint_every_s: float | None,
    sweep: SweepClock | None,
    mesh: Any = None,
    deadline: float | None = None,
) -> tuple[dict, _PartTimer, C.ArmCheckpoint, Any]:
    """Run the job's runs on ``mesh`` (``None``: the runner's default) with progress and
    checkpoints, stopping at ``deadline`` (:func:`run_sweep`): ``(metrics, timer, checkpoint,
    mesh)``. An interrupted run says where its checkpoint is and re-raises."""
    arm, num_evals = job.arm, int(configs[0].num_evals)
    prog = ArmProgress(
        job.name,
        f"{arm.config} {arm.task_label} {arm.arm_label}",
        num_evals,
        work_per_eval=float(configs[0].total_steps) * len(configs) / max(num_evals, 1),
        sweep=sweep,
        enabled=progress,
    )

    told = False  # whether a save's line gave this call's start

    def _saved(done: int) -> None:
        nonlocal told
        line = f"[ckpt] {job.name}: saved at {prog.describe()} ({job.ckpt_path})"
        if not told and timer.chunk_ends:  # this call's start: where a bounded call's time went
            line += (f"; first chunk {timer.chunk_ends[0] - timer.t0:.0f} s, compilation "
                     f"{timer.compiled():.0f} s")  # fmt: skip
            told = True
        job.log(line)
        prog.saved()

    physics = _physics(arm, configs)
    ckpt = C.ArmCheckpoint(
        path=job.ckpt_path,
        every_s=checkpoint_every_s if checkpoint_every_s is not None else 0.0,
        identity={"spec_hash": job.h},
        physics=physics,
        model=_model(arm, configs),
        legacy_model=R.legacy_model(arm.task, _options(configs), physics),
        log=lambda line: job.log(f"[ckpt] {job.name}: {line}"),
        on_save=_saved,
        deadline=deadline if checkpoint_every_s is not None else None,
    )
    timer = _PartTimer(ckpt)

    def _progress(done: int, total: int) -> None:
        resumed = ckpt.resumed_from > 0 and done == ckpt.resumed_from and not timer.chunk_ends
        if not resumed:
            timer.chunk_ends.append(time.perf_counter())
        prog.update(done, total, resumed=resumed)

    ckpt.extra = timer
    kwargs: dict[str, Any] = {"checkpoint": ckpt} if checkpoint_every_s is not None else {}
    if mesh is not None:
        kwargs["mesh"] = mesh
    try:
        metrics = runner(
            configs, keys, chunk_evals=chunk_evals(num_evals), progress=_progress, **kwargs
        )
    except C.TimeLimit:
        part = C.peek(job.ckpt_path, job.h)
        at = f"at {part[0]}/{part[1]} evaluations " if part is not None else ""
        job.log(f"[time limit] {job.name}: stopped, checkpoint {at}kept ({job.ckpt_path})")
        raise
    except BaseException:
        part = C.peek(job.ckpt_path, job.h) if kwargs else None
        if part is not None:
            job.log(
                f"[interrupted] {job.name}: checkpoint at {part[0]}/{part[1]} evaluations kept "
                f"({job.ckpt_path}); run the sweep again to resume"
            )
        raise
    finally:
        prog.close()
    return metrics, timer, ckpt, mesh


def _results_arrays(
    arm: ArmSpec, configs: list, metrics: dict, idx: np.ndarray
) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays of the results file (the runner's per-run metrics, checked, with the runs'
    indices and a gridworld's board) and the runner's other values."""
    num_evals = int(configs[0].num_evals)
    arrays, other = _per_run_arrays(dict(metrics), len(idx))
    for key in R.REQUIRED_CURVES:
        if key not in arrays or arrays[key].shape[:2] != (len(idx), num_evals):
            got = arrays[key].shape if key in arrays else None
            raise RuntimeError(
                f"{arm.name}: runner returned {key!r} with shape {got}, "
                f"expected ({len(idx)}, {num_evals})"
            )
    arrays["run_index"] = idx.astype(np.int32)
    arrays["run_group"] = np.asarray(arm.group, np.int32)[idx]
    arrays["run_rep"] = np.asarray(arm.rep, np.int32)[idx]
    if arm.task.startswith("MiniGrid"):
        arrays.update(board_arrays(arm.task, configs[0]))
    return arrays, other


def _results_meta(
    job: _Job,
    configs: list,
    idx: np.ndarray,
    mesh: Any,
    other: dict,
    cli: Sequence[str],
    timing: dict[str, Any],
    resumed_from: int,
) -> dict[str, Any]:
    """The metadata of the results file: spec, runs, host or part, configs, times, and the
    provenance (:func:`experiments.results.provenance`)."""
    arm, shard = job.arm, job.shard
    wall = float(sum(timing["parts_wall_s"]))  # summed over the parts of a resumed arm
    return {
        "spec": arm.spec(),
        "spec_hash": job.h,
        "task_label": arm.task_label,
        "arm_label": arm.arm_label,
        "grid": list(arm.grid),
        "n_runs": len(idx),
        "n_runs_total": arm.n_runs,
        "mesh_devices": (
            int(mesh.devices.size) if mesh is not None else len(distributed.global_devices())
        ),
        "host": (
            {"index": distributed.process_index(), "count": distributed.process_count()}
            if shard is None
            else {"index": shard[0], "count": shard[1], "shard": True}
        ),
        "num_evals": int(configs[0].num_evals),
        "configs": [R.to_jsonable(c) for c in configs],
        "runner_extra": other,
        "command": list(cli),
        "cpu_time_s": timing["cpu_time_s"],  # CPU seconds of every thread of this process
        "compile_s": timing["compile_s"],
        # per part; a checkpoint written before this key existed has none for its parts
        "compile_parts_s": timing.get("parts_compile_s", []),
        "chunk_wall_s": timing["chunk_wall_s"],
        "resumed_from": int(resumed_from),
        "wall_time_parts_s": timing["parts_wall_s"],
        "git_parts": timing["git_parts"],
        **R.provenance(wall, timing["started_utc"]),
    }


def _log_finished(
    job: _Job, arrays: dict, meta: dict, timing: dict[str, Any], resumed_from: int
) -> None:
    """The ``[done]`` line of a written arm (and, for a part, which parts are left)."""
    arm, shard, log = job.arm, job.shard, job.log
    commits = {g.get("commit") for g in timing["git_parts"]}
    if len(commits) > 1:
        log(f"[ckpt] {job.name}: note: its parts ran at different commits {sorted(commits)}")
    num_evals = meta["num_evals"]
    resumed = f", resumed at {resumed_from}/{num_evals}" if resumed_from else ""
    parts = timing.get("parts_compile_s", [])
    by_call = " = " + " + ".join(f"{c:.1f}" for c in parts) + " s" if len(parts) > 1 else ""
    log(
        summary_line(arm, arrays, meta["wall_time_s"], meta["device"], name=job.name)
        + f" (CPU time {meta['cpu_time_s']:.1f} s, compilation {meta['compile_s']:.1f} s"
        + f"{by_call}{resumed})"
    )
    if shard is not None:
        done = parts_done(arm.path(job.out), job.h).get(shard[1], [])
        if len(done) == shard[1]:
            log(f"[done] {arm.name}: all {shard[1]} parts done; figures and report merge them")
        else:
            left = sorted(set(range(shard[1])) - set(done))
            log(f"[shard] {arm.name}: parts {', '.join(f'{q}/{shard[1]}' for q in left)} left")


#: ``tabular_device`` choices of :func:`arm_mesh` (the sweep's ``--tabular-device``).
TABULAR_DEVICES = ("cpu", "default")


def arm_mesh(configs: Sequence[Any], tabular_device: str = "cpu"):
    """The mesh an arm runs on, or ``None`` for the runner's default (every device).

    Tabular (gridworld) arms run on one CPU device wherever there is a choice
    (``tabular_device="cpu"``, the default); ``"default"`` keeps them on the runner's default
    mesh. Their steps are tiny kernels chained by data-dependent loops, so:

    * on a CPU split into several XLA devices (``--cpu-devices``) they run on the first one
      alone (sharded over forced host devices they ran more than 10x slower: Fig. 3's
      FourRooms PE on, 180 s on one device, an estimated 40 min on two);
    * on a GPU machine whose process also has JAX's CPU backend (``JAX_PLATFORMS=cuda,cpu``,
      as ``--device gpu`` sets) they run on the host CPU: on one H200 a FourRooms arm took
      about 14 min against 62.6 s on a 2-core CPU (``docs/benchmarks.md``).

    Results are the same bit for bit on one or several CPU devices; a gridworld arm on the GPU
    gives other float round-off. Deep arms keep every device, except on the MuJoCo C engine
    with several CPU devices: one device then (its own threads use every core). Multi-host
    clusters keep every device.

    Raises:
      ValueError: ``tabular_device`` not in :data:`TABULAR_DEVICES`.
    """
    if tabular_device not in TABULAR_DEVICES:
        raise ValueError(f"tabular_device must be one of {TABULAR_DEVICES}, got {tabular_device!r}")
    try:
        from pe_jax.config_tabular import TabularConfig
    except ImportError:  # pragma: no cover - the sweep without the package
        return None
    if not configs or distributed.process_count() > 1:
        return None
    devices = distributed.global_devices()
    if not isinstance(configs[0], TabularConfig):
        return _c_engine_mesh(configs, devices)
    if tabular_device == "default":
        return None
    if all(d.platform == "cpu" for d in devices):
        cpus = devices
    else:
        import jax

        try:
            cpus = jax.devices("cpu")
        except RuntimeError:  # JAX started without its CPU backend (JAX_PLATFORMS=cuda)
            return None
    if len(cpus) == len(devices) == 1 and cpus[0] == devices[0]:
        return None  # one CPU device: the default mesh already
    from jax.sharding import Mesh

    return Mesh(np.array(cpus[:1]), ("runs",))


def _c_engine_mesh(configs: Sequence[Any], devices: Sequence[Any]):
    """One CPU device for a deep arm on the MuJoCo C engine when the process has several
    (``--cpu-devices``), else ``None``: the engine already spreads an arm's copies over the
    cores with its own threads, and its XLA callback inside a program sharded over several
    devices is placed on one of them, which costs collectives and hung a 2-device run."""
    task = getattr(configs[0], "task", "")
    if len(devices) < 2 or not all(d.platform == "cpu" for d in devices):
        return None
    if R.task_physics(task, _options(configs)) != "c":
        return None
    from jax.sharding import Mesh

    return Mesh(np.array(devices[:1]), ("runs",))


def _compile_seconds() -> float:
    """Seconds this process has spent tracing and compiling JAX programs (0 without the
    runner): :func:`experiments.runner.compile_seconds`."""
    try:
        from experiments.runner import compile_seconds
    except ImportError:
        return 0.0
    return compile_seconds()


def all_hosts(flag: bool) -> bool:
    """``flag`` and'ed over every host of the JAX cluster (``flag`` itself with one process).

    Every host must take the same decision, since an arm's computation spans all hosts.
    """
    if distributed.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils

    flags = multihost_utils.process_allgather(np.asarray([bool(flag)]))
    return bool(np.all(flags))


def _local_runs(n_runs: int) -> np.ndarray:
    """Global indices of the runs this host computed (``arange(n_runs)`` with one process)."""
    if distributed.process_count() == 1:
        return np.arange(n_runs)
    return distributed.local_runs(n_runs)


def summary_line(
    arm: ArmSpec,
    arrays: dict[str, np.ndarray],
    wall: float,
    device: dict,
    name: str | None = None,
) -> str:
    """One line per finished arm (or part of one, named ``name``): final success (mean ± SE),
    coverage, entropy over the runs in ``arrays``, wall time."""
    parts = []
    for key in ("success", "coverage", "entropy"):
        m, se = mean_and_se(arrays[key][:, -1:])
        parts.append(f"{key} {m[0]:.3g} ± {se[0]:.2g}")
    steps = int(np.max(arrays["env_steps"][:, -1]))
    nonfinite = ""
    if "nonfinite" in arrays and np.any(np.asarray(arrays["nonfinite"]) > 0):
        nonfinite = " [WARNING: non-finite values]"
    return (
        f"[done] {name or arm.name}: {len(arrays['success'])} runs × {steps} steps, "
        f"final {', '.join(parts)}; "
        f"wall {wall:.1f} s on {R.describe_device(device)}{nonfinite}"
    )


def _work(
    arm: ArmSpec, make_config: Callable[..., Any], shard: tuple[int, int] | None = None
) -> float:
    """An arm's share of the sweep's work for its ETA: env steps summed over its runs (those
    of part ``shard`` only, with one)."""
    try:
        runs = arm.n_runs if shard is None else len(shard_runs(arm.n_runs, shard))
        return float(make_config(arm.task, **arm.overrides[0]).total_steps) * runs
    except Exception:  # an unavailable trainer or a bad budget: reported when its turn comes
        return 0.0


#: ``fuse_arms`` choices of :func:`run_sweep` (the sweep's ``--fuse-arms``).
FUSE_CHOICES = ("off", "on", "auto")


def fuse_groups(
    arms: Sequence[ArmSpec],
    fuse: str,
    shard: tuple[int, int] | None = None,
    make_config: Callable[..., Any] = default_make_config,
) -> list[list[int]]:
    """The arms' indices in order, grouped: consecutive deep arms of one (figure, task) form one
    group when fusing, every other arm a group of its own.

    ``fuse``: ``"off"`` (every arm alone), ``"on"`` (deep arms fused on any device) or
    ``"auto"`` (fused where the default devices are accelerators, whose step time is latency,
    not width: two arms in one ``vmap`` cost about one). Parts (``shard``) and multi-host
    clusters are never fused, nor gridworld arms (they run on a CPU device alone).

    Raises:
      ValueError: ``fuse`` not in :data:`FUSE_CHOICES`.
    """
    if fuse not in FUSE_CHOICES:
        raise ValueError(f"fuse_arms must be one of {FUSE_CHOICES}, got {fuse!r}")
    on = fuse == "on" or (
        fuse == "auto" and any(d.platform != "cpu" for d in distributed.global_devices())
    )
    on = on and shard is None and distributed.process_count() == 1
    groups: list[list[int]] = []
    for i, arm in enumerate(arms):
        prev = arms[groups[-1][0]] if groups else None
        if (
            on
            and prev is not None
            and (prev.config, prev.task, prev.seed, prev.smoke)
            == (arm.config, arm.task, arm.seed, arm.smoke)
            and not arm.task.startswith("MiniGrid")
            and _stackable(prev, arm, make_config)
        ):
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


def _stackable(a: ArmSpec, b: ArmSpec, make_config: Callable[..., Any]) -> bool:
    """Whether the runs of ``a`` and ``b`` have the same static config fields (one program)."""
    try:
        ca, cb = make_config(a.task, **a.overrides[0]), make_config(b.task, **b.overrides[0])
        import jax

        return jax.tree.structure(ca) == jax.tree.structure(cb)
    except Exception:  # an unavailable trainer: each arm reports it on its own
        return False


def fused_spec(arms: Sequence[ArmSpec]) -> ArmSpec:
    """One arm holding the runs of ``arms`` (same figure, task and seed) one after another:
    its keys are theirs (:func:`make_keys` depends on grid point and repetition only)."""
    a0 = arms[0]
    return a0._replace(
        arm="+".join(a.arm for a in arms),
        arm_label=" + ".join(a.arm_label for a in arms),
        overrides=tuple(o for a in arms for o in a.overrides),
        grid=tuple(g for a in arms for g in a.grid),
        group=tuple(g for a in arms for g in a.group),
        rep=tuple(r for a in arms for r in a.rep),
    )


def run_fused(arms: Sequence[ArmSpec], out: Path, **kwargs: Any) -> list[ArmOutcome]:
    """Run the not yet finished ``arms`` of one (figure, task) as one ``jit(vmap(train))``
    over all their runs, then write each arm's results file as :func:`run_one` would (the same
    spec, so a later sweep skips them) with ``fused_with`` (the other arms) in its metadata.

    The fused program has its own checkpoint (``<task>__<arm>+<arm>.npz.ckpt``), resumed like
    an arm's and deleted when every file is written. Arms already done are skipped; with fewer
    than two left, when one of them has a checkpoint of its own (it resumes from it), or when
    another process holds one of the arms, each runs on its own. A
    fused run's numbers differ from the arms run one by one by float round-off only (the vmap
    width changes, as with ``--cpu-devices``); its arms share one wall time.
    """
    log = kwargs.get("log", log_line)
    force = kwargs.get("force", False)
    with contextlib.ExitStack() as locks:
        if not all(locks.enter_context(arm_lock(a.path(out))) for a in arms):
            locks.close()
            return [run_one(a, out, **kwargs) for a in arms]
        jobs = [_Job.of(a, out, None, log) for a in arms]
        outcomes: dict[int, ArmOutcome] = {}
        for i, job in enumerate(jobs):
            if force:
                C.remove(job.ckpt_path)
            else:
                skipped = _skip_if_done(job)
                if skipped is not None:
                    outcomes[i] = skipped
        todo = [i for i in range(len(arms)) if i not in outcomes]
        if len(todo) < 2 or any(jobs[i].ckpt_path.exists() for i in todo):
            # one arm left, or an arm with a checkpoint of its own: each resumes on its own
            for i in todo:
                outcomes[i] = _run_one_locked(arms[i], out, **kwargs)
            return [outcomes[i] for i in range(len(arms))]
        fused = fused_spec([arms[i] for i in todo])
        fjob = _Job.of(fused, out, None, log)
        if force and C.remove(fjob.ckpt_path):
            log(f"[force] {fjob.name}: checkpoint deleted ({fjob.ckpt_path})")
        make_config = kwargs.get("make_config", default_make_config)
        try:
            per_arm = [[make_config(arms[i].task, **ov) for ov in arms[i].overrides] for i in todo]
            run_arm = kwargs.get("run_arm")
            runner = run_arm if run_arm is not None else default_run_arm()
        except Unavailable as e:
            for i in todo:
                log(f"[skip] {jobs[i].name}: {e}")
                outcomes[i] = ArmOutcome(arms[i], "unavailable", str(e))
            return [outcomes[i] for i in range(len(arms))]
        configs = [c for cs in per_arm for c in cs]
        log(f"[fused] {fjob.name}: {len(todo)} arms, {len(configs)} runs in one program")
        mesh = arm_mesh(configs, kwargs.get("tabular_device", "cpu"))
        metrics, timer, ckpt, mesh = _train(fjob, configs, make_keys(fused), runner,
                                            kwargs.get("progress", True),
                                            kwargs.get("checkpoint_every_s", C.DEFAULT_EVERY_S),
                                            kwargs.get("sweep"), mesh,
                                            kwargs.get("deadline"))  # fmt: skip
        timing = timer()
        n_total, start = len(configs), 0
        cli = kwargs.get("cli", ())
        for i, cs in zip(todo, per_arm, strict=True):
            sl = slice(start, start + len(cs))
            start += len(cs)
            part = {
                k: (v[sl] if isinstance(v, np.ndarray) and v.shape[:1] == (n_total,) else v)
                for k, v in metrics.items()
            }
            others = [arms[j].arm for j in todo if j != i]
            outcomes[i] = _store(jobs[i], cs, part, np.arange(len(cs)), mesh, cli, timing,
                                 ckpt.resumed_from, fused_with=others)  # fmt: skip
        C.remove(fjob.ckpt_path)
        return [outcomes[i] for i in range(len(arms))]


def run_sweep(
    arms: Sequence[ArmSpec],
    out: Path,
    *,
    force: bool = False,
    make_config: Callable[..., Any] = default_make_config,
    run_arm: Callable[..., dict] | None = None,
    progress: bool = True,
    log: Callable[[str], None] = log_line,
    cli: Sequence[str] = (),
    checkpoint_every_s: float | None = C.DEFAULT_EVERY_S,
    shard: tuple[int, int] | None = None,
    tabular_device: str = "cpu",
    deadline: float | None = None,
    fuse_arms: str = "auto",
) -> list[ArmOutcome]:
    """Run (or skip) every arm in order (only part ``shard = (p, P)`` of each, if given);
    returns the outcomes (see :func:`run_one`).

    ``fuse_arms``: run the arms of one (figure, task) as one program where they can
    (:func:`fuse_groups`, :func:`run_fused`).

    ``tabular_device``: where the gridworld arms run (:func:`arm_mesh`). ``deadline``: a
    :func:`time.monotonic` time after which no arm starts and a running arm stops after the
    chunk that would otherwise end past it, checkpointed: :class:`experiments.checkpoint.TimeLimit`
    is raised (a later call resumes; the arms finished before it are on disk).
    """
    outcomes = []
    t0 = time.perf_counter()
    clock = SweepClock([_work(arm, make_config, shard) for arm in arms])
    kwargs = dict(
        force=force,
        make_config=make_config,
        run_arm=run_arm,
        progress=progress,
        log=log,
        cli=cli,
        checkpoint_every_s=checkpoint_every_s,
        shard=shard,
        sweep=clock,
        tabular_device=tabular_device,
        deadline=deadline,
    )
    for group in fuse_groups(arms, fuse_arms, shard, make_config):
        clock.at_arm(group[0])
        if deadline is not None and time.monotonic() >= deadline and not force:
            left = [arms[i] for i in group if not finished_on_disk(arms[i], out, shard)]
            if left:
                raise C.TimeLimit(f"{left[0].name} not started")
        if len(group) > 1:
            outcomes += run_fused([arms[i] for i in group], out, **kwargs)
        else:
            outcomes.append(run_one(arms[group[0]], out, **kwargs))
    n = {s: sum(o.status == s for o in outcomes) for s in ("done", "skipped", "unavailable")}
    busy = sum(o.status == "busy" for o in outcomes)
    log(
        f"[sweep] {n['done']} arms run, {n['skipped']} already done, "
        f"{n['unavailable']} unavailable"
        + (f", {busy} running in another process" if busy else "")
        + f"; {time.perf_counter() - t0:.1f} s"
    )
    return outcomes
