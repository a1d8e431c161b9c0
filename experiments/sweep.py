"""``make sweep``: run every arm of the paper's figures, resumably, then draw figures and a report.

Usage::

    python -m experiments.sweep [--only fig3,fig4,...] [--tasks T,...] [--arms A,...]
                                [--smoke] [--seeds N] [--out DIR] [--figures DIR] [--force]
                                [--device cpu|gpu] [--cpu-devices N] [--list]
                                [--checkpoint-every S] [--no-checkpoint] [--no-progress]
                                [--no-figures] [--total-steps N] [--shard p/P]
                                [--tabular-device cpu|default] [--time-limit S]
                                [--fuse-arms off|on|auto] [--workers N] [--mps auto|on|off]
                                [--gpu-tasks T,...] [--host-parts cores|seeds]
                                [--physics TASK=BACKEND,...]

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

An **arm** = (config, task, arm) = ``len(grid) × reps`` runs
(:class:`experiments.specs.ArmSpec`) executed together by :func:`experiments.runner.run_arm`
(``jit(vmap(train))``, chunked for progress; :mod:`experiments.arms`). Run ``(g, r)`` (grid
point ``g``, repetition ``r``) gets the key ``fold_in(fold_in(key(seed), g), r)``, the same in
every arm, so arms are compared on the same seeds and layouts.

The modules: :mod:`experiments.specs` (configs and arm specs), :mod:`experiments.arms`
(running), :mod:`experiments.parts` (``--shard`` and per-host files),
:mod:`experiments.listing` (``--list``), :mod:`experiments.progress`,
:mod:`experiments.checkpoint`, :mod:`experiments.results`, :mod:`experiments.plot` (figures),
:mod:`experiments.report`; this one is the command line.

Each arm writes ``<out>/<config>/<task>__<arm>.npz`` atomically (:mod:`experiments.results`).
A re-run skips finished files whose spec is unchanged, recomputes missing, truncated,
incomplete or stale ones, and ``--force`` recomputes everything selected.

While an arm runs, its state is checkpointed to ``<task>__<arm>.npz.ckpt`` after a chunk
whenever ``--checkpoint-every`` seconds (default 120; 0 = every chunk) have passed since the
last save (:mod:`experiments.checkpoint`). An interrupted arm (Ctrl-C, killed, machine shut down)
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
checkpoint); parts run one after another (later runs, other machines) merge into the arm
once all ``P`` are done (:mod:`experiments.parts`, :func:`experiments.arms.run_one`).

Without ``--only`` the paper's figures run; a config marked ``"extra": true`` (``adaptive``,
``pacing``) runs when named. ``--total-steps N`` overrides every selected arm's budget for a
pilot and needs ``--out``. Exit status: 0 every selected arm is finished on disk when the sweep
ends (arms another sweep process on the same ``--out`` ran included), 2 a bad command line,
3 an arm left undone (trainer unavailable, or another sweep process holds its lock and has not
finished it yet), 4 ``--time-limit`` reached (rerun to resume), 130 interrupted (Ctrl-C or
SIGTERM).

``--workers N`` shares the arms among N sweep processes pinned to shares of the CPUs, then draws
the figures and report once (:mod:`experiments.workers`; on a GPU machine the arms are placed
by :mod:`experiments.placement`, and ``--host-parts seeds`` cuts the deep arms the host runs
into one part per seed run, every worker sharing every CPU).

Devices: the deep arms run on the process's default devices (``--device gpu``: the GPU), the
gridworld arms on one host CPU device (``--tabular-device cpu``, the default; see
:func:`experiments.arms.arm_mesh`); ``--physics TASK=BACKEND`` fixes a MuJoCo task's physics
backend for the sweep (:func:`with_physics`). ``--time-limit S`` bounds one call: on a machine
lent for runs of at most a few minutes, one call per run (or, in one shell, ``while python -m
experiments.sweep --time-limit 500; [ $? -eq 4 ]; do :; done``) carries the sweep through,
each arm resumed from its checkpoint.

Smoke mode (``--smoke``) uses every task's ``smoke`` block and writes to ``results/smoke`` and
``figures/smoke`` by default, so it never overwrites the full sweep.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from experiments import checkpoint as C
from experiments import distributed, plot, report
from experiments import results as R
from experiments import workers as W
from experiments.arms import (  # noqa: F401  (re-exported: the sweep's API)
    FUSE_CHOICES,
    PROGRESS_UPDATES,
    TABULAR_DEVICES,
    ArmOutcome,
    Unavailable,
    all_hosts,
    arm_lock,
    arm_mesh,
    board_arrays,
    chunk_evals,
    default_make_config,
    default_run_arm,
    fuse_groups,
    fused_spec,
    log_line,
    make_keys,
    run_fused,
    run_one,
    run_sweep,
    summary_line,
)
from experiments.listing import (  # noqa: F401
    _duration,
    _partial_status,
    arm_status,
    checkpoint_devices,
    checkpoint_left_s,
    list_arms,
    redo_reason,
)
from experiments.parts import (  # noqa: F401
    finished_on_disk,
    hosts_done,
    parse_shard,
    partition_in_progress,
    parts_done,
    shard_runs,
    shard_suffix,
    whole_arm_done,
)
from experiments.placement import (  # noqa: F401  (re-exported: the sweep's API)
    GPU_PHYSICS,
    GPU_TASKS,
    auto_workers,
    gpu_physics_line,
    mps_arms,
    on_gpu,
    one_gpu_worker,
    parse_physics,
    physics_conflict,
    placed_words,
    placement,
    resumed_cuts,
    tasks_by_kind,
    with_physics,
)
from experiments.specs import (  # noqa: F401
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

EXIT_INCOMPLETE = 3  # exit status when an arm is left undone: trainer absent, or another process
EXIT_USAGE = 2  # a bad command line
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM
EXIT_TIME_LIMIT = 4  # --time-limit reached: an arm is checkpointed or not started; rerun to resume


def _parser() -> argparse.ArgumentParser:
    """The options of ``python -m experiments.sweep`` (what to run, then how)."""
    p = argparse.ArgumentParser(
        prog="python -m experiments.sweep",
        description="Run the arms of the paper's figures (resumably), then draw the figures and "
        "write the report.",
    )
    p.add_argument("--only", default=None, help="comma-separated figures, e.g. fig3,fig4")
    p.add_argument(
        "--tasks", default=None, help="comma-separated task ids to keep, e.g. FetchReach-v4"
    )
    p.add_argument("--arms", default=None, help="comma-separated arm names to keep, e.g. pe_on")
    p.add_argument("--smoke", action="store_true", help="tiny budgets (CI); own output folders")
    p.add_argument("--seeds", type=int, default=None, help="repetitions per grid point")
    p.add_argument("--out", type=Path, default=None, help="results folder (default results/)")
    p.add_argument("--figures", type=Path, default=None, help="figures folder (default figures/)")
    _run_options(p)
    return p


def _run_options(p: argparse.ArgumentParser) -> None:
    """The options of how the selected arms run: budget, checkpoints, devices, parts, output."""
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
    p.add_argument(
        "--device",
        choices=("cpu", "gpu"),
        default=None,
        help="JAX platform (gpu: CUDA first, the host CPU beside it for --tabular-device cpu)",
    )
    p.add_argument(
        "--tabular-device",
        choices=TABULAR_DEVICES,
        default="cpu",
        help="where the gridworld arms run: cpu (default; one host CPU device, also on a GPU "
        "machine: their tiny chained steps run many times faster there) or default (the "
        "process's default devices)",
    )
    p.add_argument(
        "--fuse-arms",
        choices=FUSE_CHOICES,
        default="auto",
        help="run the deep arms of one figure and task (PE on and off) as one program: on, "
        "auto (default: where the default devices are accelerators, whose steps are "
        "latency-bound; on one H200 both FetchReach arms cost 1.2x one) or off; numbers "
        "differ from separate arms by float round-off",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="S",
        help="stop after about S seconds: the running arm is checkpointed after the chunk whose "
        f"successor would end later, no arm starts after it, and the exit status is "
        f"{EXIT_TIME_LIMIT}; the same command again resumes (for machines lent in bounded runs)",
    )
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
        "an arm once all P parts are done, so a long arm can be split over runs or machines",
    )
    p.add_argument(
        "--workers",
        type=_workers_value,
        default=1,
        metavar="N",
        help="share the arms among N sweep processes on this machine, each pinned to its share "
        "of the CPUs (with --device gpu, implied where JAX's default device is a GPU: one runs "
        "FetchReach on the GPU, the others PointUMaze in seed parts, at a lower priority than "
        "the GPU workers, which may use every CPU but the gridworld workers', and the gridworld "
        "arms on the CPU); auto: as many as CPUs and unfinished arms allow; default 1",
    )
    p.add_argument(
        "--mps",
        choices=MPS_CHOICES,
        default="auto",
        help="with --workers on a GPU machine: run each of the GPU's deep arms in a worker of "
        "its own, their kernels side by side through an NVIDIA MPS daemon that the sweep starts "
        f"and stops ({W.MPS_CONTROL}): auto (default: where that program is installed and two "
        "or more such arms are left; on one H200 FetchReach's two arms so took 10.4 and 8.4 s "
        "per evaluation interval at once, against 12.5 s fused), on (an error without it) or "
        "off (one GPU worker, the arms fused by --fuse-arms)",
    )
    p.add_argument(
        "--gpu-tasks",
        default=None,
        metavar="T,...",
        help="with --workers on a GPU machine: the deep tasks (TASK) or single arms of them "
        "(TASK:ARM) that run on the GPU (on MJX-Warp, where warp-lang is installed, or on "
        "--physics's backend); the other "
        "deep arms run on the host's C engine in seed parts (default "
        f"{','.join(sorted(GPU_TASKS))}: those timed faster on the GPU that learn there as "
        "on the C engine; PointUMaze-v1:pe_off adds the arm that would shorten the sweep most)",
    )
    p.add_argument(
        "--host-parts",
        choices=HOST_PARTS_CHOICES,
        default="cores",
        help="with --workers on a GPU machine: how the deep arms that run on the host's C "
        "engine are cut. cores (default): into as many seed parts as there are CPUs for them, "
        "each part pinned to a CPU of its own; seeds: one part per seed run, more workers than "
        "CPUs, every worker on every CPU and the parts at a lower priority, so that the "
        "system's scheduler keeps every core busy until the last part ends (timed on a "
        "16-core host: about twice as slow as cores, docs/sweep.md)",
    )
    p.add_argument(
        "--physics",
        default=None,
        metavar="TASK=BACKEND,...",
        help="the physics backend of a MuJoCo task's arms in this sweep (c, mjx or warp), in "
        "place of what physics='auto' picks (the C engine on a CPU; on a GPU MJX-Warp for "
        "FetchReach, MJX for the point mazes): e.g. --gpu-tasks FetchReach-v4,PointUMaze-v1 "
        "--physics PointUMaze-v1=c on a GPU machine runs PointUMaze's learning on the GPU and its "
        "physics on the host's C engine, the reference's. Not part of an arm's spec: its "
        "results record the physics, and parts of different physics do not merge",
    )
    p.add_argument("--list", action="store_true", help="list arms and budgets, run nothing")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bars (terminal) or progress lines (log file)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip figures and report")
    p.add_argument("--configs", type=Path, default=CONFIG_DIR, help=argparse.SUPPRESS)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of ``python -m experiments.sweep``, checked (``SystemExit(2)`` with
    the reason for a bad one)."""
    p = _parser()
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
    if args.time_limit is not None:
        if not args.time_limit > 0 or args.time_limit == float("inf"):
            p.error(f"--time-limit must be a number of seconds > 0, got {args.time_limit}")
        if args.no_checkpoint:
            p.error(
                "--time-limit stops arms at a checkpoint; it cannot be used with --no-checkpoint"
            )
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
    try:
        args.physics = parse_physics(args.physics)
    except ValueError as e:
        p.error(str(e))
    if args.gpu_tasks is not None:
        from envs import mujoco_c

        args.gpu_tasks = frozenset(w.strip() for w in args.gpu_tasks.split(",") if w.strip())
        malformed = sorted(w for w in args.gpu_tasks if w.count(":") > 1 or w.endswith(":"))
        if malformed:
            p.error(f"--gpu-tasks: {', '.join(malformed)}: expected TASK or TASK:ARM")
        bad = sorted(
            w
            for w in args.gpu_tasks
            if not mujoco_c.has_warp(w.split(":")[0])
            and args.physics.get(w.split(":")[0]) not in GPU_PHYSICS
        )
        if bad:
            known = ", ".join(sorted(mujoco_c.WARP_TASKS))
            p.error(
                f"--gpu-tasks: {', '.join(bad)} has no MJX-Warp backend (tasks with one: {known}); "
                "--physics TASK=c or TASK=mjx runs another task's learning on the GPU"
            )
    else:
        args.gpu_tasks = GPU_TASKS
    if args.workers == "auto" and (args.force or args.shard or args.cpu_devices is not None):
        args.workers = 1  # auto: one process where workers cannot be used
    if args.workers not in (1, "auto"):
        # with --host-parts seeds the workers may outnumber the CPUs they share (main checks
        # that once it knows whether the arms are placed as on a GPU machine)
        shared = args.host_parts == "seeds" and args.workers >= 1
        try:
            W.split_cpus(W.available_cpus(), 1 if shared else args.workers)
        except ValueError as e:
            p.error(str(e))
        for opt, given in (("--shard", args.shard), ("--cpu-devices", args.cpu_devices)):
            if given is not None:
                p.error(
                    f"--workers shares whole arms among processes; it cannot be used with {opt}"
                )
        if args.force:
            p.error(
                "--workers cannot be used with --force (a worker would recompute an arm another "
                "has just finished): rerun the arms to recompute without --workers, or delete "
                "their results files first"
            )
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


def _selected_arms(args: argparse.Namespace, cfgs: dict) -> list[ArmSpec]:
    """The arms the command line selects, budget and parts checked.

    Raises:
      ValueError: an unknown figure, task or arm, a refused budget or part count.
    """
    try:
        arms = expand(cfgs, args.only or None, smoke=args.smoke, seeds=args.seeds)
    except ValueError as e:
        raise ValueError(f"--only: {e}") from None
    named = sorted(w for w in getattr(args, "gpu_tasks", ()) if ":" in w)
    if named:
        every = expand(cfgs, None, smoke=args.smoke)
        for word in named:
            task, arm = word.split(":")
            known = list(dict.fromkeys(a.arm for a in every if a.task == task))
            if known and arm not in known:  # a task the sweep lacks has nothing to place
                raise ValueError(
                    f"--gpu-tasks: {word}: {task} has no arm {arm!r} (its arms: {', '.join(known)})"
                )
    arms = select(arms, args.tasks, args.arms)
    if args.total_steps is not None:
        arms = with_budget(arms, args.total_steps)
    if args.shard is not None:
        for arm in arms:
            try:
                shard_runs(arm.n_runs, args.shard)
            except ValueError as e:
                raise ValueError(f"{arm.name}: {e}") from None
    return arms


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: run the sweep, then redraw stale figures and the report.

    Returns the exit status: 0 every selected arm is finished on disk when the sweep ends, 2 a
    command-line error, :data:`EXIT_INCOMPLETE` (3) some arm is left undone because its trainer
    is not available or another sweep process holds it and has not finished it (the others
    ran; figures and report are drawn from what exists), 130 interrupted.
    """
    args = parse_args(argv)
    _auto_device(args)
    if args.host_parts == "seeds" and args.device != "gpu" and args.workers not in (1, "auto"):
        cpus = len(W.available_cpus())  # seeds shares the CPUs only on a GPU machine
        if args.workers > cpus:
            log_line(
                f"[sweep] error: --workers {args.workers} needs at least {args.workers} CPUs "
                f"without --device gpu (--host-parts seeds shares them on a GPU machine); this "
                f"process may use {cpus}"
            )
            return EXIT_USAGE
    if args.device is not None:
        # on a GPU the CPU backend stays beside CUDA (default devices: CUDA's) for the
        # gridworld arms (--tabular-device cpu)
        os.environ["JAX_PLATFORMS"] = "cuda,cpu" if args.device == "gpu" else "cpu"
    if args.cpu_devices is not None and not args.list:
        os.environ["JAX_PLATFORMS"] = "cpu"  # the arms run on the CPU devices, not a GPU
        distributed.force_cpu_devices(args.cpu_devices)
    cfgs = load_configs(args.configs)
    try:
        arms = _selected_arms(args, cfgs)
    except ValueError as e:
        log_line(f"[sweep] error: {e}")
        return EXIT_USAGE
    if args.list:
        list_arms(arms, args.out, cpu_devices=args.cpu_devices, shard=args.shard)
        return 0
    # a call that finds every selected arm finished only redraws the figures and report (for
    # example on another machine than the one that ran the arms): not a call of the sweep's
    runs_arms = args.force or not all(finished_on_disk(a, args.out, args.shard) for a in arms)
    started, t0 = R.utc_now(), time.monotonic()
    status, draw, after = _run(args, argv, cfgs, arms)
    # recorded before the figures and report are drawn, so that the report counts this call;
    # not by a worker (its parent records), nor by a host other than the main one (a --workers
    # parent never started JAX: it has no cluster to ask)
    if (
        runs_arms
        and not os.environ.get(W.WORKER_ENV)
        and (args.workers > 1 or distributed.is_main())
    ):
        record_call(args.out, argv, started, time.monotonic() - t0, status, args.workers)
    if draw:
        _draw(args, cfgs)
    for line in after:
        log_line(line)
    return status


def _auto_device(args: argparse.Namespace) -> None:
    """``--workers`` (more than one, or auto) without ``--device`` on a machine whose default JAX
    device is a GPU (:func:`experiments.workers.default_backend`, asked of a child process):
    the arms are placed as with ``--device gpu``, so that ``make sweep`` uses the GPU."""
    if args.device is not None or args.workers == 1 or args.list or args.cpu_devices is not None:
        return
    if W.default_backend() == "gpu":
        args.device = "gpu"
        log_line("[workers] JAX's default device here is a GPU: arms placed as with --device gpu")


#: ``--mps``: NVIDIA's Multi-Process Service for the GPU's deep arms (:func:`mps_arms`).
MPS_CHOICES = ("auto", "on", "off")
#: ``--host-parts``: how the deep arms on a GPU machine's host are cut (:func:`W.plan_workers`).
HOST_PARTS_CHOICES = ("cores", "seeds")


#: One line per sweep call on a results folder (not per worker): ``<out>/sweep_calls.jsonl``.
CALLS_FILE = report.CALLS_FILE


def record_call(
    out: Path,
    argv: Sequence[str] | None,
    started: str,
    wall_s: float,
    status: int,
    workers: int | str,
) -> None:
    """Append this call to ``<out>/`` :data:`CALLS_FILE`: start (UTC), wall time, exit status,
    command line, worker count, git commit and the machine (:func:`experiments.results.host_info`
    and the NVIDIA GPUs by name, :func:`experiments.results.gpu_names`). A sweep carried through
    several calls (each bounded by ``--time-limit``, or resumed after a stop) has its whole
    wall time there; :func:`experiments.report.write_report` sums it. :func:`main` calls it
    only when some selected arm was unfinished (or ``--force``): a call that finds them all
    done redraws the figures and report and is not a call of the sweep's."""
    import json

    line = {
        "started": started,
        "wall_s": round(float(wall_s), 3),
        "exit": int(status),
        "argv": list(argv if argv is not None else sys.argv[1:]),
        "workers": workers,
        "git": R.git_info(),
        "machine": R.host_info() | {"gpus": R.gpu_names()},
    }
    Path(out).mkdir(parents=True, exist_ok=True)
    with open(Path(out) / CALLS_FILE, "a") as f:
        f.write(json.dumps(line) + "\n")


def _run(
    args: argparse.Namespace, argv: Sequence[str] | None, cfgs: dict, arms: list
) -> tuple[int, bool, list[str]]:
    """The sweep of ``main`` after the arms are selected, in workers or in this process:
    ``(exit status, whether to draw the figures and report, lines to log after them)``."""
    clash = physics_conflict(arms, args.physics)
    if clash is not None:
        log_line(f"[sweep] error: {clash}; nothing run")
        return EXIT_USAGE, False, []
    if args.workers == "auto":
        args.workers = auto_workers(
            arms,
            args.out,
            args.device,
            mps=args.mps,
            gpu_tasks=args.gpu_tasks,
            physics=args.physics,
            host_parts=args.host_parts,
        )
    if args.workers > 1:
        return _with_workers(args, argv, arms)
    distributed.initialize()  # joins a multi-host JAX cluster when one is configured
    if args.shard is not None and distributed.process_count() > 1:
        log_line("[sweep] error: --shard runs one part in one process, not in a JAX cluster")
        return EXIT_USAGE, False, []
    cli = ["python", "-m", "experiments.sweep", *(argv if argv is not None else sys.argv[1:])]
    previous = _on_sigterm(_terminated)  # `kill`, a batch system's stop: as Ctrl-C
    started = time.monotonic()
    deadline = started + args.time_limit if args.time_limit is not None else None
    try:
        outcomes = run_sweep(
            arms,
            args.out,
            force=args.force,
            progress=not args.no_progress,
            cli=cli,
            checkpoint_every_s=None if args.no_checkpoint else args.checkpoint_every,
            shard=args.shard,
            tabular_device=args.tabular_device,
            deadline=deadline,
            fuse_arms=args.fuse_arms,
            make_config=with_physics(default_make_config, args.physics),
        )
    except C.TimeLimit as e:
        log_line(
            f"[sweep] time limit of {args.time_limit:g} s reached after "
            f"{time.monotonic() - started:.0f} s ({e}); finished arms and checkpoints are kept: "
            "run the same command again to resume"
        )
        return EXIT_TIME_LIMIT, False, []
    except KeyboardInterrupt:
        log_line("[sweep] interrupted; finished arms and checkpoints are kept: rerun to resume")
        return EXIT_INTERRUPTED, False, []
    finally:
        _on_sigterm(previous)
    if distributed.process_count() > 1:
        # barrier: the main host draws from every host's results files, so it waits until
        # each host has written its own (a collective: each host blocks until all arrive)
        all_hosts(True)
    after: list[str] = []  # the lines on arms left undone come after the figures'
    status = _exit_status(outcomes, args, log=after.append)
    return status, not args.no_figures and distributed.is_main(), after


def _workers_value(text: str) -> int | str:
    """``--workers``: ``auto`` or a whole number (checked against the CPUs later)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number or auto, got {text!r}") from None


def _with_workers(
    args: argparse.Namespace, argv: Sequence[str] | None, arms: Sequence[ArmSpec]
) -> tuple[int, bool, list[str]]:
    """``--workers N``: the arms run by N sweep processes (:mod:`experiments.workers`); the
    figures and report are drawn here afterwards (:func:`_run`'s triple). The exit status is
    the sweep's: 130 if interrupted, 4 if a worker reached ``--time-limit``, else 0 when every
    selected arm is finished on disk and 3 when not."""
    # placed as auto_workers counts them: the unfinished arms (the workers skip the others)
    pending = [a for a in arms if not finished_on_disk(a, args.out, None)] or list(arms)
    gpu, host_arms, tabular, parts = placement(pending, args.device, args.gpu_tasks, args.physics)
    if args.mps == "on" and args.device == "gpu" and W.mps_control() is None:
        log_line(f"[sweep] error: --mps on needs NVIDIA's {W.MPS_CONTROL}, not found on PATH")
        return EXIT_USAGE, False, []
    pairs = mps_arms(pending, args.out, args.device, args.mps, placed_words(args.gpu_tasks, gpu))
    if len(pairs) + bool(host_arms or tabular) > args.workers:
        pairs = []  # too few workers for a GPU worker per arm and the host's work
    with contextlib.ExitStack() as daemon:
        if pairs and not daemon.enter_context(W.mps_daemon(log_line)):
            if args.mps == "on":
                return EXIT_USAGE, False, []
            pairs = []  # auto: one GPU worker, as without MPS
        moved: list[tuple[str, str]] = []
        if not pairs:
            gpu, host_arms, parts, moved = one_gpu_worker(pending, gpu, host_arms, parts)
        resume = resumed_cuts(pending, host_arms, args.out) if args.device == "gpu" else {}
        for (task, arm), (n, left) in resume.items():
            log_line(f"[workers] {task} {arm}: resumed as cut on disk, {len(left)} of {n} "
                     f"part(s) left")  # fmt: skip
        plan = W.plan_workers(
            list(argv if argv is not None else sys.argv[1:]),
            args.workers,
            gpu,
            tabular,
            args.device,
            host_arms=host_arms,
            parts=parts,
            gpu_arms=pairs,
            resume=resume,
            share_cpus=args.host_parts == "seeds",
        )
        return _run_plan(args, arms, plan, host_arms, gpu, moved)


def _run_plan(
    args: argparse.Namespace,
    arms: Sequence[ArmSpec],
    plan: Sequence[W.Worker],
    host_arms: Sequence[tuple[str, str]],
    gpu: Sequence[str],
    moved: Sequence[tuple[str, str]],
) -> tuple[int, bool, list[str]]:
    """:func:`_with_workers` once the workers are planned (``gpu`` the GPU's tasks, ``moved``
    the arms :func:`one_gpu_worker` put on the host): run them, then the exit status."""
    if args.device == "gpu" and host_arms:
        from envs import mujoco_c

        for task in dict.fromkeys(t for t, _ in host_arms):
            if any(t == task for t, _ in moved):
                names = ", ".join(a for t, a in moved if t == task)
                log_line(f"[workers] {task} on the host's MuJoCo C engine, {names} too: without "
                         "an MPS daemon a second GPU worker would take turns on the GPU with the "
                         "first")  # fmt: skip
                continue
            if task in gpu:  # some arms on the GPU, these on the host
                names = ", ".join(a for t, a in host_arms if t == task)
                log_line(f"[workers] {task} {names} on the host's MuJoCo C engine (not in "
                         "--gpu-tasks; its other arms on the GPU): its arms compare across "
                         "physics backends, which learn alike on FetchReach but not on the "
                         "point mazes (docs/benchmarks.md, \"The whole paper in one call\"); "
                         "--gpu-tasks without the task keeps them on the host")  # fmt: skip
                continue
            if not mujoco_c.warp_installed():
                why = "warp-lang not installed"
            elif mujoco_c.has_warp(task):
                why = "its MJX-Warp arm is not timed faster on a GPU yet"
            else:
                why = "no MJX-Warp backend"
            log_line(f"[workers] {task} on the host's MuJoCo C engine ({why})")
    for task in gpu if args.device == "gpu" else ():
        line = gpu_physics_line(task, args.physics.get(task))
        if line:
            log_line(f"[workers] {line}")
    started = time.monotonic()
    previous = _on_sigterm(_terminated)
    try:
        codes = W.run_workers(plan, log_line)
    except KeyboardInterrupt:
        log_line("[sweep] interrupted; finished arms and checkpoints are kept: rerun to resume")
        return EXIT_INTERRUPTED, False, []
    finally:
        _on_sigterm(previous)
    left = [a.name for a in arms if not finished_on_disk(a, args.out, None)]
    log_line(
        f"[sweep] {len(plan)} workers ended in {time.monotonic() - started:.0f} s (exit "
        f"statuses {codes}); {len(arms) - len(left)} of {len(arms)} arms finished"
    )
    if EXIT_INTERRUPTED in codes:
        return EXIT_INTERRUPTED, False, []
    if EXIT_TIME_LIMIT in codes:
        status = EXIT_TIME_LIMIT
    elif EXIT_USAGE in codes:
        status = EXIT_USAGE
    elif left:
        log_line(f"[sweep] {len(left)} arm(s) not finished: {', '.join(left)}")
        status = EXIT_INCOMPLETE
    else:
        status = 0
    return status, not args.no_figures, []


def _draw(args: argparse.Namespace, cfgs: dict) -> None:
    """Redraw the stale figures of the selected figures' configs, and the report."""
    owners = {run_config_of(n, cfgs)["name"] for n in (args.only or default_figures(cfgs))}
    names = [n for n in cfgs if run_config_of(n, cfgs)["name"] in owners]
    plot.draw_figures(args.out, args.figures, names, cfgs, log=log_line)
    report.write_report(args.out, cfgs, log=log_line)


def _exit_status(
    outcomes: Sequence[ArmOutcome],
    args: argparse.Namespace,
    log: Callable[[str], None],
) -> int:
    """0, or :data:`EXIT_INCOMPLETE` with a line per kind of arm left undone (to ``log``). A
    sweep that left arms out must not look like a finished one; an arm another process held
    ("busy") counts as done when that process finished it before this one ends."""
    status = 0
    for why, what in (("unavailable", "trainer unavailable"), ("busy", "run by another process")):
        missing = [
            o.arm.name
            for o in outcomes
            if o.status == why
            and not (why == "busy" and finished_on_disk(o.arm, args.out, args.shard))
        ]
        if missing:
            log(f"[sweep] {len(missing)} arm(s) not run ({what}): {', '.join(missing)}")
            status = EXIT_INCOMPLETE
    return status


if __name__ == "__main__":
    raise SystemExit(main())
