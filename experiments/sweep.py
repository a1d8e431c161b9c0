"""``make sweep``: run every arm of the paper's figures, resumably, then draw figures and a report.

Usage::

    python -m experiments.sweep [--only fig3,fig4,...] [--tasks T,...] [--arms A,...]
                                [--smoke] [--seeds N] [--out DIR] [--figures DIR] [--force]
                                [--device cpu|gpu] [--cpu-devices N] [--list]
                                [--checkpoint-every S] [--no-checkpoint] [--no-progress]
                                [--no-figures] [--total-steps N] [--shard p/P]

Each figure is one data file in ``experiments/configs/`` (``fig3.json`` ...). A config names its
**arms** (e.g. PE on / off, each a dict of config overrides, any field of ``pe_jax.config``,
plus optional per-task ``task_overrides``) and its **tasks** (each with budget overrides, a
**grid** of per-run overrides such as ``eps`` or ``layout_seed``, a number of repetitions, and a
``smoke`` block with tiny budgets). A run's overrides are, later winning: the task's, its grid
point, the arm's, the arm's ``task_overrides[task]``; with ``--smoke`` the smoke block's
overrides are merged into the task's, and a field they set also wins over the arm's
``task_overrides`` (per-task choices made for the full budget, such as a replay layout) but not
over the arm's own overrides (what the arm is). ``compare`` lists the arm pairs whose
difference the report gives, e.g. ``[["pe_on", "pe_off"]]``. A config with ``"source"`` draws its
figure from another config's results and has no runs of its own (Fig. 4 from Fig. 3's FourRooms
runs, Fig. 6 from Fig. 5's).

An **arm** = (config, task, arm) = ``len(grid) × reps`` runs executed together by
:func:`experiments.runner.run_arm` (``jit(vmap(train))``, chunked for progress). Run ``(g, r)``
(grid point ``g``, repetition ``r``) gets the key ``fold_in(fold_in(key(seed), g), r)``, the
same in every arm, so arms are compared on the same seeds and layouts.

Each arm writes ``<out>/<config>/<task>__<arm>.npz`` atomically (:mod:`experiments.results`).
A re-run skips finished files whose spec is unchanged, recomputes missing, truncated,
incomplete or stale ones, and ``--force`` recomputes everything selected.

While an arm runs, its state is checkpointed to ``<task>__<arm>.npz.ckpt`` after a chunk
whenever ``--checkpoint-every`` seconds (default 120; 0 = every chunk) have passed since the
last save (:mod:`experiments.checkpoint`). An interrupted arm (Ctrl-C, killed, session over)
resumes from its last checkpoint when the sweep is run again, with results bit for bit those of
an uninterrupted run; a checkpoint of another spec, machine or package versions, or a damaged
one, is reported and ignored. The checkpoint is deleted once the results file is written;
``--force`` deletes it first. The results file records ``resumed_from`` (evaluations done at
the resume) and the wall time summed over the parts (``wall_time_parts_s``); ``--list`` shows
a partly done arm as ``partial 12/50``. Afterwards the
figures (``<figures>/<config>.png`` and ``.pdf``) and ``<out>/REPORT.md`` are redrawn from the
results files whenever they are older than the results they show.

``--shard p/P`` runs only part ``p`` of ``P`` of each selected arm's runs, written as host ``p``
of ``P`` writes its runs in a multi-host cluster (``<task>__<arm>.host{p}of{P}.npz``, own
checkpoint); parts run one after another (other sessions, other machines) merge into the arm
once all ``P`` are done (:func:`shard_runs`, :func:`_run_one_locked`).

Without ``--only`` the paper's figures run; a config marked ``"extra": true`` (``adaptive``,
``pacing``) runs when named. ``--total-steps N`` overrides every selected arm's budget for a
pilot and needs ``--out``. Exit status: 0 every selected arm is finished on disk when the sweep
ends (arms another sweep process on the same ``--out`` ran included), 2 a bad command line,
3 an arm left undone (trainer unavailable, or another sweep process holds its lock and has not
finished it yet), 130 interrupted (Ctrl-C or SIGTERM).

Smoke mode (``--smoke``) uses every task's ``smoke`` block and writes to ``results/smoke`` and
``figures/smoke`` by default, so it never overwrites the full sweep.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import statistics
import sys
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
from experiments import results as R
from experiments.progress import ArmProgress, SweepClock
from experiments.specs import (  # noqa: F401  (the sweep's names, re-exported)
    CONFIG_DIR,
    DEFAULT_FIGURES,
    DEFAULT_OUT,
    SMOKE_SUBDIR,
    ArmSpec,
    default_figures,
    expand,
    load_configs,
    run_config_of,
    select,
    task_entry,
)

PROGRESS_UPDATES = 10  # progress-bar updates per arm (chunks of the compiled run)


def log_line(line: str) -> None:
    """Print one log line to stdout, flushed (logs interleave with the stderr progress bars)."""
    print(line, flush=True)


# --------------------------------------------------------------------------------------------
# Running one arm
# --------------------------------------------------------------------------------------------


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
            import envs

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


def _parts_done(path: Path, h: str) -> dict[int, list[int]]:
    """``{P: [p, ...]}``: the valid per-part (per-host) files of spec hash ``h`` found beside
    ``path``, by part count."""
    found: dict[int, list[int]] = {}
    for q in path.parent.glob(f"{path.stem}.host*of*.npz"):
        m = R._HOST_RE.match(q.stem)
        if m and m["base"] == path.stem and R.check(q, h)[0]:
            found.setdefault(int(m["n"]), []).append(int(m["p"]))
    return {n: sorted(ps) for n, ps in sorted(found.items())}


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
    from experiments import distributed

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

    ``shard = (p, P)`` runs only part ``p`` of ``P`` of the arm's runs (:func:`shard_runs`), in
    this one process, and writes them as host ``p`` of ``P`` would (:func:`shard_suffix`), with
    its own checkpoint: the parts of a long arm can run one after another, in separate
    sessions or on separate machines, and merge into the arm. A part is skipped when its file
    or the whole arm is done, and a run without ``shard`` skips an arm whose parts are all
    done (``force`` recomputes it whole).

    Progress (``progress``) goes to stderr (:class:`experiments.progress.ArmProgress`: a bar
    on a terminal, else a line a minute); ``sweep`` adds the whole sweep's ETA.
    """
    from experiments import distributed

    if shard is not None and distributed.process_count() > 1:
        raise ValueError("--shard runs one part in one process; it cannot join a JAX cluster")
    path = arm.path(out, shard_suffix(shard) if shard is not None else distributed.host_suffix())
    ckpt_path = C.path_for(path)
    h = R.spec_hash(arm.spec())
    name = arm.name if shard is None else f"{arm.name} part {shard[0]}/{shard[1]}"
    for stale in path.parent.glob(f".{path.name}.*.tmp"):  # left by a write that was killed
        stale.unlink(missing_ok=True)  # (results and checkpoint temporaries alike)
    if force:
        if C.remove(ckpt_path):
            log(f"[force] {name}: checkpoint deleted ({ckpt_path})")
    else:
        ok, reason = R.check(path, h)
        whole = _whole_arm_done(arm, out, h) if distributed.process_count() == 1 else None
        if whole is not None and not ok:
            log(f"[skip] {name}: done ({whole})")
            return ArmOutcome(arm, "skipped", "done")
        if _all_hosts(ok):
            C.remove(ckpt_path)  # left behind if the process died between the two steps
            log(f"[skip] {name}: done ({path})")
            return ArmOutcome(arm, "skipped", "done")
        if ok:
            reason = "another host's results file is missing or invalid"
        if reason != "missing":
            log(f"[redo] {name}: {reason}")
    try:
        configs = [make_config(arm.task, **ov) for ov in arm.overrides]
        runner = run_arm if run_arm is not None else default_run_arm()
    except Unavailable as e:
        log(f"[skip] {name}: {e}")
        return ArmOutcome(arm, "unavailable", str(e))
    num_evals = int(configs[0].num_evals)
    keys = make_keys(arm)
    mine = None  # this part's global run indices (None: every run, or the cluster's rule)
    if shard is not None:
        mine = shard_runs(arm.n_runs, shard)
        configs, keys = [configs[i] for i in mine], keys[mine]
    prog = ArmProgress(
        name,
        f"{arm.config} {arm.task_label} {arm.arm_label}",
        num_evals,
        work_per_eval=float(configs[0].total_steps) * len(configs) / max(num_evals, 1),
        sweep=sweep,
        enabled=progress,
    )
    chunk_ends: list[float] = []  # perf_counter at the end of each chunk (this part)

    def _saved(done: int) -> None:
        log(f"[ckpt] {name}: saved at {prog.describe()} ({ckpt_path})")
        prog.saved()

    ckpt = C.ArmCheckpoint(
        path=ckpt_path,
        every_s=checkpoint_every_s if checkpoint_every_s is not None else 0.0,
        identity={"spec_hash": h},
        log=lambda line: log(f"[ckpt] {name}: {line}"),
        on_save=_saved,
    )

    def _progress(done: int, total: int) -> None:
        resumed = ckpt.resumed_from > 0 and done == ckpt.resumed_from and not chunk_ends
        if not resumed:
            chunk_ends.append(time.perf_counter())
        prog.update(done, total, resumed=resumed)

    started = R.utc_now()
    git = R.git_info()
    compiled0 = _compile_seconds()
    t0, c0 = time.perf_counter(), time.process_time()

    def _timing() -> dict[str, Any]:
        """Times of every part of this arm so far (earlier parts from the checkpoint)."""
        prior = ckpt.restored_extra
        return {
            "parts_wall_s": [*prior.get("parts_wall_s", []), time.perf_counter() - t0],
            "cpu_time_s": prior.get("cpu_time_s", 0.0) + time.process_time() - c0,
            "compile_s": prior.get("compile_s", 0.0) + _compile_seconds() - compiled0,
            # first chunk of each part includes compilation (and restoring the checkpoint)
            "chunk_wall_s": [
                *prior.get("chunk_wall_s", []),
                *np.diff([t0, *chunk_ends]).tolist(),
            ],
            "started_utc": prior.get("started_utc", started),
            "git_parts": [*prior.get("git_parts", []), git],
        }

    ckpt.extra = _timing
    kwargs: dict[str, Any] = {"checkpoint": ckpt} if checkpoint_every_s is not None else {}
    mesh = arm_mesh(configs)
    if mesh is not None:
        kwargs["mesh"] = mesh
    try:
        metrics = runner(
            configs, keys, chunk_evals=chunk_evals(num_evals), progress=_progress, **kwargs
        )
    except BaseException:
        part = C.peek(ckpt_path, h) if kwargs else None
        if part is not None:
            log(
                f"[interrupted] {name}: checkpoint at {part[0]}/{part[1]} evaluations kept "
                f"({ckpt_path}); run the sweep again to resume"
            )
        raise
    finally:
        prog.close()
    timing = _timing()
    wall = float(sum(timing["parts_wall_s"]))  # summed over the parts of a resumed arm
    cpu = timing["cpu_time_s"]  # CPU seconds of every thread of this process
    compile_s = timing["compile_s"]
    chunk_wall = timing["chunk_wall_s"]
    idx = _local_runs(arm.n_runs) if mine is None else mine  # this host's or part's runs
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
    meta = {
        "spec": arm.spec(),
        "spec_hash": h,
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
        "num_evals": num_evals,
        "configs": [R.to_jsonable(c) for c in configs],
        "runner_extra": other,
        "command": list(cli),
        "cpu_time_s": cpu,
        "compile_s": compile_s,
        "chunk_wall_s": chunk_wall,
        "resumed_from": int(ckpt.resumed_from),
        "wall_time_parts_s": timing["parts_wall_s"],
        "git_parts": timing["git_parts"],
        **R.provenance(wall, timing["started_utc"]),
    }
    R.write(path, arrays, meta)
    C.remove(ckpt_path)
    commits = {g.get("commit") for g in timing["git_parts"]}
    if len(commits) > 1:
        log(f"[ckpt] {name}: note: its parts ran at different commits {sorted(commits)}")
    resumed = f", resumed at {ckpt.resumed_from}/{num_evals}" if ckpt.resumed_from else ""
    log(
        summary_line(arm, arrays, wall, meta["device"], name=name)
        + f" (CPU time {cpu:.1f} s, compilation {compile_s:.1f} s{resumed})"
    )
    if shard is not None:
        done = _parts_done(arm.path(out), h).get(shard[1], [])
        if len(done) == shard[1]:
            log(f"[done] {arm.name}: all {shard[1]} parts done; figures and report merge them")
        else:
            left = sorted(set(range(shard[1])) - set(done))
            log(f"[shard] {arm.name}: parts {', '.join(f'{q}/{shard[1]}' for q in left)} left")
    return ArmOutcome(arm, "done", f"{wall:.1f} s")


def arm_mesh(configs: Sequence[Any]):
    """The mesh an arm runs on, or ``None`` for the runner's default (every device).

    A tabular (gridworld) arm on a CPU split into several XLA devices (``--cpu-devices``) runs
    on the first device alone: its steps are tiny kernels, and sharded over forced host
    devices they ran more than 10x slower (Fig. 3's FourRooms PE on: 180 s on one device, an
    estimated 40 min on two; results are the same bit for bit either way). Deep arms, GPUs and
    multi-host clusters keep every device.
    """
    try:
        from pe_jax.config_tabular import TabularConfig
    except ImportError:  # pragma: no cover - the sweep without the package
        return None
    if not configs or not isinstance(configs[0], TabularConfig):
        return None
    from experiments import distributed

    devices = distributed.global_devices()
    if len(devices) < 2 or distributed.process_count() > 1:
        return None
    if any(d.platform != "cpu" for d in devices):
        return None
    from jax.sharding import Mesh

    return Mesh(np.array(devices[:1]), ("runs",))


def _whole_arm_done(arm: ArmSpec, out: Path, h: str) -> str | None:
    """Where the whole arm's results are (its single file, or ``P parts``), or ``None``."""
    path = arm.path(out)
    if R.check(path, h)[0]:
        return str(path)
    n = _hosts_done(path, h)
    return None if n is None else f"{n} parts, {path.stem}.host*of{n}.npz"


def _compile_seconds() -> float:
    """Seconds this process has spent tracing and compiling JAX programs (0 without the
    runner): :func:`experiments.runner.compile_seconds`."""
    try:
        from experiments.runner import compile_seconds
    except ImportError:
        return 0.0
    return compile_seconds()


def _all_hosts(flag: bool) -> bool:
    """``flag`` and'ed over every host of the JAX cluster (``flag`` itself with one process).

    Every host must take the same decision, since an arm's computation spans all hosts.
    """
    from experiments import distributed

    if distributed.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils

    flags = multihost_utils.process_allgather(np.asarray([bool(flag)]))
    return bool(np.all(flags))


def _local_runs(n_runs: int) -> np.ndarray:
    """Global indices of the runs this host computed (``arange(n_runs)`` with one process)."""
    from experiments import distributed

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
    from experiments.stats import mean_and_se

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


# --------------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------------


def _hosts_done(path: Path, h: str) -> int | None:
    """The host count ``P`` of a complete set of valid per-host results files of spec hash
    ``h`` (``<path stem>.host{p}of{P}.npz``, written by a multi-host sweep or ``--shard``),
    else ``None``."""
    for n, ps in _parts_done(path, h).items():
        if len(ps) == n:
            return n
    return None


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
            h = R.spec_hash(arm.spec())
            ok, reason = R.check(arm.path(out), h)
            status = "done" if ok else redo_reason(reason)
            hosts = None if ok else _hosts_done(arm.path(out), h)
            if hosts is not None:
                ok, status = True, f"done ({hosts} hosts)"
            parts = {} if ok else _parts_done(arm.path(out), h)
            if parts:
                status = "; ".join(
                    f"{len(ps)}/{n} parts done ({', '.join(map(str, ps))})"
                    for n, ps in parts.items()
                )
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
                this = _partial_status(
                    part, checkpoint_devices(meta), cpu_devices, checkpoint_left_s(meta)
                )
            if shard is not None and not ok:
                done = R.check(mine, h)[0]
                this = f"part {shard[0]}/{shard[1]} {'done' if done else this or 'missing'}"
            if this:
                status = this if shard is None and not parts else f"{status}; {this}"
            if ignored:
                status = f"{status}; {ignored}"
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


def _work(arm: ArmSpec, make_config: Callable[..., Any]) -> float:
    """An arm's share of the sweep's work for its ETA: env steps summed over its runs."""
    try:
        return float(make_config(arm.task, **arm.overrides[0]).total_steps) * arm.n_runs
    except Exception:  # an unavailable trainer or a bad budget: reported when its turn comes
        return 0.0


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
) -> list[ArmOutcome]:
    """Run (or skip) every arm in order (only part ``shard = (p, P)`` of each, if given);
    returns the outcomes (see :func:`run_one`)."""
    outcomes = []
    t0 = time.perf_counter()
    clock = SweepClock([_work(arm, make_config) for arm in arms])
    for i, arm in enumerate(arms):
        clock.at_arm(i)
        outcomes.append(
            run_one(
                arm,
                out,
                force=force,
                make_config=make_config,
                run_arm=run_arm,
                progress=progress,
                log=log,
                cli=cli,
                checkpoint_every_s=checkpoint_every_s,
                shard=shard,
                sweep=clock,
            )
        )
    n = {s: sum(o.status == s for o in outcomes) for s in ("done", "skipped", "unavailable")}
    busy = sum(o.status == "busy" for o in outcomes)
    log(
        f"[sweep] {n['done']} arms run, {n['skipped']} already done, "
        f"{n['unavailable']} unavailable"
        + (f", {busy} running in another process" if busy else "")
        + f"; {time.perf_counter() - t0:.1f} s"
    )
    return outcomes


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of ``python -m experiments.sweep``."""
    p = argparse.ArgumentParser(prog="python -m experiments.sweep", description="Run the sweep.")
    p.add_argument("--only", default=None, help="comma-separated figures, e.g. fig3,fig4")
    p.add_argument(
        "--tasks", default=None, help="comma-separated task ids to keep, e.g. FetchReach-v4"
    )
    p.add_argument("--arms", default=None, help="comma-separated arm names to keep, e.g. pe_on")
    p.add_argument("--smoke", action="store_true", help="tiny budgets (CI); own output folders")
    p.add_argument("--seeds", type=int, default=None, help="repetitions per grid point")
    p.add_argument("--out", type=Path, default=None, help="results folder (default results/)")
    p.add_argument("--figures", type=Path, default=None, help="figures folder (default figures/)")
    p.add_argument("--force", action="store_true", help="recompute finished arms")
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        metavar="N",
        help="override every arm's budget of env steps (a pilot at a reduced budget; needs "
        "--out, so that its results never mix with the full runs')",
    )
    p.add_argument(
        "--checkpoint-every",
        type=float,
        default=C.DEFAULT_EVERY_S,
        metavar="S",
        help="checkpoint a running arm after a chunk once S seconds have passed since the last "
        f"save (default {C.DEFAULT_EVERY_S:g}; 0 = after every chunk)",
    )
    p.add_argument("--no-checkpoint", action="store_true", help="never checkpoint running arms")
    p.add_argument("--device", choices=("cpu", "gpu"), default=None, help="JAX platform")
    p.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        metavar="N",
        help="run on the CPU split into N XLA devices, each arm's runs sharded over them (one "
        "per core is faster for the MuJoCo arms: 1.4-1.9x with 2 on 2 cores); results "
        "differ from a 1-device run by float round-off",
    )
    p.add_argument(
        "--shard",
        default=None,
        metavar="p/P",
        help="run only part p of P of every selected arm's runs (0 <= p < P), written as "
        "<task>__<arm>.host{p}of{P}.npz with its own checkpoint; the figures and report merge "
        "an arm once all P parts are done, so a long arm can be split over sessions or machines",
    )
    p.add_argument("--list", action="store_true", help="list arms and budgets, run nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-figures", action="store_true", help="skip figures and report")
    p.add_argument("--configs", type=Path, default=CONFIG_DIR, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        p.error("--seeds must be >= 1")
    if args.total_steps is not None:
        if args.total_steps < 1:
            p.error("--total-steps must be >= 1")
        if args.out is None and not args.list:
            p.error("--total-steps needs --out DIR (a pilot's results stay out of results/)")
    if not args.checkpoint_every >= 0:  # also NaN
        p.error("--checkpoint-every must be >= 0")
    if args.cpu_devices is not None:
        if args.cpu_devices < 1:
            p.error("--cpu-devices must be >= 1")
        if args.device == "gpu":
            p.error("--cpu-devices splits the CPU; it cannot be used with --device gpu")
    if args.shard is not None:
        try:
            args.shard = parse_shard(args.shard)
        except ValueError as e:
            p.error(str(e))
    sub = SMOKE_SUBDIR if args.smoke else ""
    args.out = args.out if args.out is not None else DEFAULT_OUT / sub
    args.figures = args.figures if args.figures is not None else DEFAULT_FIGURES / sub
    for opt, folder in (("--out", args.out), ("--figures", args.figures)):
        existing = next((q for q in (folder, *folder.parents) if q.exists()), None)
        if existing is not None and not existing.is_dir():
            p.error(f"{opt} {folder}: {existing} is not a folder")
    for opt in ("only", "tasks", "arms"):  # comma-separated names; absent = all
        value = getattr(args, opt)
        names = [] if value is None else [s.strip() for s in value.split(",") if s.strip()]
        if value is not None and not names:
            p.error(f"--{opt} {value!r} names nothing (leave the option out to select all)")
        setattr(args, opt, names)
    return args


def with_budget(
    arms: Sequence[ArmSpec],
    total_steps: int,
    make_config: Callable[..., Any] = default_make_config,
) -> list[ArmSpec]:
    """The arms with ``total_steps`` in every run's overrides (``--total-steps``).

    The configs are built here, so a budget below an arm's evaluation interval is refused
    before anything runs (the message names the arm and the config field).

    Raises:
      ValueError: a config that refuses the budget.
    """
    out = []
    for arm in arms:
        arm = arm._replace(
            overrides=tuple({**o, "total_steps": total_steps} for o in arm.overrides)
        )
        try:
            make_config(arm.task, **arm.overrides[0])
        except Unavailable:
            pass  # reported (and skipped) when the arm's turn comes
        except ValueError as e:
            raise ValueError(f"--total-steps {total_steps}: {arm.name}: {e}") from None
        out.append(arm)
    return out


EXIT_INCOMPLETE = 3  # exit status when an arm was not run: trainer absent, or another process


def _terminated(signum: int, frame: Any) -> None:
    """SIGTERM handler while arms run: stop as Ctrl-C does (checkpoints kept, exit 130)."""
    raise KeyboardInterrupt(f"signal {signum}")


def _on_sigterm(handler: Any) -> Any:
    """Install ``handler`` for SIGTERM and return the previous one (``None`` outside the main
    thread, where handlers cannot be set; then nothing changes)."""
    if handler is None:
        return None
    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: run the sweep, then redraw stale figures and the report.

    Returns the exit status: 0 every selected arm is finished on disk when the sweep ends, 2 a
    command-line error, :data:`EXIT_INCOMPLETE` (3) some arm is left undone because its trainer
    is not available or another sweep process holds it and has not finished it (the others
    ran; figures and report are drawn from what exists), 130 interrupted.
    """
    args = parse_args(argv)
    if args.device is not None:
        os.environ["JAX_PLATFORMS"] = "cuda" if args.device == "gpu" else "cpu"
    if args.cpu_devices is not None and not args.list:
        from experiments import distributed

        os.environ["JAX_PLATFORMS"] = "cpu"  # the arms run on the CPU devices, not a GPU
        distributed.force_cpu_devices(args.cpu_devices)
    cfgs = load_configs(args.configs)
    try:
        arms = expand(cfgs, args.only or None, smoke=args.smoke, seeds=args.seeds)
    except ValueError as e:
        log_line(f"[sweep] error: --only: {e}")
        return 2
    try:
        arms = select(arms, args.tasks, args.arms)
        if args.total_steps is not None:
            arms = with_budget(arms, args.total_steps)
        if args.shard is not None:
            for arm in arms:
                try:
                    shard_runs(arm.n_runs, args.shard)
                except ValueError as e:
                    raise ValueError(f"{arm.name}: {e}") from None
    except ValueError as e:
        log_line(f"[sweep] error: {e}")
        return 2
    if not args.list:
        from experiments import distributed

        distributed.initialize()  # joins a multi-host JAX cluster when one is configured
        if args.shard is not None and distributed.process_count() > 1:
            log_line("[sweep] error: --shard runs one part in one process, not in a JAX cluster")
            return 2
    if args.list:
        list_arms(arms, args.out, cpu_devices=args.cpu_devices, shard=args.shard)
        return 0
    cli = ["python", "-m", "experiments.sweep", *(argv if argv is not None else sys.argv[1:])]
    previous = _on_sigterm(_terminated)  # `kill`, a batch system's stop: as Ctrl-C
    try:
        outcomes = run_sweep(
            arms,
            args.out,
            force=args.force,
            progress=not args.no_progress,
            cli=cli,
            checkpoint_every_s=None if args.no_checkpoint else args.checkpoint_every,
            shard=args.shard,
        )
    except KeyboardInterrupt:
        log_line("[sweep] interrupted; finished arms and checkpoints are kept: rerun to resume")
        return 130
    finally:
        _on_sigterm(previous)
    from experiments import distributed

    if distributed.process_count() > 1:
        # barrier: the main host draws from every host's results files, so it waits until
        # each host has written its own (a collective: each host blocks until all arrive)
        _all_hosts(True)
    if not args.no_figures and distributed.is_main():
        from experiments import plot, report

        owners = {run_config_of(n, cfgs)["name"] for n in (args.only or default_figures(cfgs))}
        names = [n for n in cfgs if run_config_of(n, cfgs)["name"] in owners]
        plot.draw_figures(args.out, args.figures, names, cfgs, log=log_line)
        report.write_report(args.out, cfgs, log=log_line)
    # a sweep that left arms out must not look like a finished one; an arm another process
    # held ("busy") counts as done when that process finished it before this one ends
    status = 0
    for why, what in (("unavailable", "trainer unavailable"), ("busy", "run by another process")):
        missing = [
            o.arm.name
            for o in outcomes
            if o.status == why
            and not (why == "busy" and finished_on_disk(o.arm, args.out, args.shard))
        ]
        if missing:
            log_line(f"[sweep] {len(missing)} arm(s) not run ({what}): {', '.join(missing)}")
            status = EXIT_INCOMPLETE
    return status


def finished_on_disk(arm: ArmSpec, out: Path, shard: tuple[int, int] | None = None) -> bool:
    """Whether ``arm`` (or its part ``shard``) has valid results of its current spec under
    ``out``: its own file, every host's or every part's (written by whichever process)."""
    h = R.spec_hash(arm.spec())
    if shard is not None and R.check(arm.path(out, shard_suffix(shard)), h)[0]:
        return True
    return _whole_arm_done(arm, out, h) is not None


if __name__ == "__main__":
    raise SystemExit(main())
