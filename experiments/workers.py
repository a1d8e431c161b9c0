"""``--workers N``: the selected arms shared among N sweep processes on one machine.

One sweep process runs its arms one after another, and an arm uses few cores well: a gridworld
arm is a chain of small kernels on one CPU device, a MuJoCo C-engine arm spreads its copies
over host threads but not its learning. On a machine with more cores than one arm uses, ``python
-m experiments.sweep --workers N`` starts N sweep processes (*workers*) on the same results
folder, each pinned to its own share of the CPUs this process may use (``os.sched_setaffinity``;
the C engine's threads and XLA's follow it). The arms' locks (:func:`experiments.arms.arm_lock`)
share the arms out: a worker takes the next arm that no other worker holds or has finished.
Results, checkpoints and resuming are those of a single sweep; a worker's arm is computed as
it would be alone on those cores (bitwise for the gridworld arms).

With ``--device gpu`` one worker, the *GPU worker*, runs the deep arms that have MJX-Warp on
the GPU: several processes on one GPU take turns on it (time-slicing), so that two processes
run no faster than one after another. Where NVIDIA's Multi-Process Service is installed
(:data:`MPS_CONTROL` on ``PATH``), ``--mps`` (auto by default) instead gives each such arm a
GPU worker of its own and starts an MPS daemon for them (:func:`mps_daemon`), through which
their kernels run on the GPU at the same time: each arm's step is a chain of small kernels
bound by launch latency, so arms side by side cost about one. A GPU worker may use every CPU
but the gridworld workers', and the host workers of deep arms yield to it
(:func:`plan_workers`). The deep arms
without it (the point mazes: on MJX's JAX implementation a GPU ran a PointUMaze arm at about
half the speed of a 2-core CPU) run on the host's MuJoCo C engine, cut into seed parts
(``--shard``), one worker per part, and the remaining workers run the gridworld arms on the host
CPU. Without a GPU every worker takes any arm.

The workers write no figures; this process draws them (and the report) once all have ended,
prints every worker's lines prefixed with ``[worker i]``, and passes Ctrl-C or SIGTERM on
(each worker checkpoints its arm and stops, as one sweep does).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

#: Options of the parent's command line that a worker does not get (with whether each takes a
#: value): the worker count itself, and the selection of tasks, which each worker gets anew.
_PARENT_ONLY = {
    "--workers": True,
    "--tasks": True,
    "--no-figures": False,
    "--mps": True,
    "--gpu-tasks": True,
    "--host-parts": True,
}


#: Set in a worker's environment (to its index): a worker does not record the sweep call.
WORKER_ENV = "PE_JAX_SWEEP_WORKER"


class Worker(NamedTuple):
    """One worker process to start: its ``argv`` (after ``python -m experiments.sweep``), the
    CPUs it is pinned to, its ``JAX_PLATFORMS``, what it is for (``"gpu"`` or ``"cpu"``) and
    its scheduling niceness (``os.setpriority``; 0: this process's own)."""

    argv: list[str]
    cpus: list[int]
    platforms: str
    role: str
    niceness: int = 0


#: The niceness of the host workers of deep arms' parts in a sweep with GPU workers
#: (:func:`plan_workers`): on a CPU that both want, Linux gives a GPU worker's thread about
#: nine tenths of it.
HOST_NICENESS = 10


#: NVIDIA's control program of the Multi-Process Service (MPS), part of the driver's utilities.
MPS_CONTROL = "nvidia-cuda-mps-control"

#: What :func:`mps_daemon` sets in this process's environment for the workers it starts.
MPS_ENV = ("CUDA_MPS_PIPE_DIRECTORY", "CUDA_MPS_LOG_DIRECTORY")


#: JAX's settings of how much GPU memory a process takes; :func:`mps_daemon` turns the
#: preallocation off for the processes sharing the GPU where neither is set.
_XLA_MEMORY = ("XLA_PYTHON_CLIENT_PREALLOCATE", "XLA_PYTHON_CLIENT_MEM_FRACTION")


def mps_control() -> str | None:
    """The path of :data:`MPS_CONTROL` on ``PATH``, or ``None`` where MPS is not installed."""
    return shutil.which(MPS_CONTROL)


@contextlib.contextmanager
def mps_daemon(log: Callable[[str], None], timeout_s: float = 30.0) -> Iterator[bool]:
    """An NVIDIA MPS control daemon of its own while the block runs; yields whether it started.

    Its pipe and log folders are a fresh temporary folder (a private daemon: one that another
    program runs is not touched), set in this process's environment (:data:`MPS_ENV`) so that
    the processes started in the block connect to it; so is
    ``XLA_PYTHON_CLIENT_PREALLOCATE=false`` where neither it nor
    ``XLA_PYTHON_CLIENT_MEM_FRACTION`` is set, since each JAX process would otherwise take 75 %
    of the GPU's memory at its start. On leaving, also on an exception, the
    daemon is told to quit, the environment restored and the folder removed. Where it does not
    start (no :data:`MPS_CONTROL`, or it fails), the reason is logged and nothing is changed.
    """
    ctl = mps_control()
    if ctl is None:
        log(f"[workers] {MPS_CONTROL} not found: no MPS daemon")
        yield False
        return
    folder = Path(tempfile.mkdtemp(prefix="pe_jax_mps_"))
    env = {MPS_ENV[0]: str(folder / "pipe"), MPS_ENV[1]: str(folder / "log")}
    for d in env.values():
        Path(d).mkdir()
    run_env = dict(os.environ, **env)

    def quit_daemon() -> None:
        try:
            subprocess.run([ctl], input="quit\n", env=run_env, capture_output=True, text=True,
                           timeout=timeout_s)  # fmt: skip
        except (OSError, subprocess.TimeoutExpired) as e:  # pragma: no cover - a stuck daemon
            log(f"[workers] the MPS daemon did not quit ({e})")

    # Its output goes to a file, not a pipe: the daemon it forks may keep the pipe open.
    said = folder / "start.txt"
    try:
        with open(said, "w") as out:
            done = subprocess.run(
                [ctl, "-d"],
                env=run_env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                timeout=timeout_s,
            )
        ok, why = done.returncode == 0, said.read_text().strip()
    except (OSError, subprocess.TimeoutExpired) as e:
        ok, why = False, str(e)
    if not ok:
        log(f"[workers] the MPS daemon did not start ({why or 'no reason given'})")
        quit_daemon()  # in case it started after all
        shutil.rmtree(folder, ignore_errors=True)
        yield False
        return
    if not any(k in os.environ for k in _XLA_MEMORY):
        env[_XLA_MEMORY[0]] = "false"  # JAX would take 75 % of the GPU's memory per process
    before = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    log(
        f"[workers] MPS daemon started ({env[MPS_ENV[0]]}): the GPU workers' kernels run "
        "side by side"
    )
    try:
        yield True
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        quit_daemon()
        shutil.rmtree(folder, ignore_errors=True)


def default_backend(timeout_s: float = 120.0) -> str | None:
    """JAX's default backend here (``"cpu"``, ``"gpu"``, ...), asked of a child process so
    that this one starts no JAX backend (a CUDA one would hold GPU memory while the workers
    run); ``None`` when the child fails. ``JAX_PLATFORMS`` in the environment is respected."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", "import jax; print(jax.default_backend())"],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    lines = done.stdout.split()
    return lines[-1] if done.returncode == 0 and lines else None


def available_cpus() -> list[int]:
    """The CPUs this process may run on (sorted; all of ``os.cpu_count()`` where the platform
    cannot say)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return list(range(os.cpu_count() or 1))


def split_cpus(cpus: Sequence[int], n: int) -> list[list[int]]:
    """``cpus`` in ``n`` contiguous groups of near-equal size (the larger first).

    Raises:
      ValueError: ``n < 1``, or fewer CPUs than groups.
    """
    cpus = list(cpus)
    if n < 1:
        raise ValueError(f"--workers must be >= 1, got {n}")
    if n > len(cpus):
        raise ValueError(f"--workers {n} needs at least {n} CPUs; this process may use {len(cpus)}")
    q, r = divmod(len(cpus), n)
    out, i = [], 0
    for k in range(n):
        size = q + (k < r)
        out.append(cpus[i : i + size])
        i += size
    return out


def strip_options(argv: Sequence[str]) -> list[str]:
    """``argv`` without the options only the parent acts on (:data:`_PARENT_ONLY`), in either
    form (``--workers 2``, ``--workers=2``)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        name = a.split("=", 1)[0]
        if name in _PARENT_ONLY:
            skip = _PARENT_ONLY[name] and "=" not in a
            continue
        out.append(a)
    return out


def plan_workers(
    argv: Sequence[str],
    n: int,
    deep_tasks: Sequence[str],
    tabular_tasks: Sequence[str],
    device: str | None,
    cpus: Sequence[int] | None = None,
    *,
    host_arms: Sequence[tuple[str, str]] = (),
    parts: int = 1,
    gpu_arms: Sequence[tuple[str, str]] = (),
    resume: Mapping[tuple[str, str], tuple[int, Sequence[int]]] | None = None,
    share_cpus: bool = False,
) -> list[Worker]:
    """The workers of ``--workers n`` for the parent's ``argv``, given the selected arms' deep
    and gridworld tasks.

    Every worker gets ``argv`` without ``--workers``, ``--tasks`` and ``--no-figures``, then
    ``--no-figures`` and ``--tasks`` of the tasks it may take. Without ``device == "gpu"``
    every worker takes every task (those of ``host_arms`` among them). With ``"gpu"``:

    - worker 0, the GPU worker (``JAX_PLATFORMS=cuda,cpu``), takes ``deep_tasks``; with
      ``gpu_arms`` (``(task, arm)`` pairs of those tasks, for an MPS daemon), each pair gets a
      GPU worker of its own instead (``--tasks T --arms A --fuse-arms off``);
    - ``host_arms``, the ``(task, arm)`` deep arms that run faster on the host's MuJoCo C engine
      than on the GPU, are cut into seed parts (``--tasks T --arms A --shard k/p``, ``p <=
      parts``), one host worker per part of an arm, after one host worker is kept for the
      gridworld tasks; an arm of ``resume``, ``{(task, arm): (P, parts left)}``
      (:func:`experiments.parts.partition_in_progress`), keeps its cut into ``P`` parts
      and gets a host worker per part left, and the other arms share the host workers left;
      with fewer host workers than that, the host workers share their tasks (and the
      gridworld ones) arm by arm instead;
    - the other host workers take the gridworld tasks;
    - a host worker gets ``--device cpu`` and ``JAX_PLATFORMS=cpu``.

    With one worker it takes every task. The CPUs are shared out evenly, the larger shares
    first (:func:`split_cpus`), and each host worker is pinned to its share. A GPU worker is
    pinned to every CPU but the gridworld workers', and the host workers of the deep arms'
    parts run at niceness :data:`HOST_NICENESS`: a GPU worker keeps about one host core busy
    while its arm runs (the shares the plan gives the GPU workers), but compiles its program
    first on as many as it may use (XLA's compilation of the GPU programs runs on a thread per
    CPU), ahead of the host parts, whose arms are not the ones the sweep waits for; a gridworld
    arm, minutes of one core's work, runs as it would alone. Pinned to five shared CPUs,
    the three GPU workers of a sweep on an H100 with 11 host workers beside them took 87-89 s
    to compile, against 33 s for one alone on the machine; on every CPU beside niced host
    workers, 49 s (an H200 on a host of the same kind; docs/benchmarks.md).

    With ``share_cpus`` (``--host-parts seeds``) and ``device == "gpu"`` every worker may use
    every CPU and there may be more workers than CPUs: the deep arms' seed parts, at niceness
    :data:`HOST_NICENESS` (also without a GPU worker), take what the GPU and gridworld
    workers leave, as the system's
    scheduler shares it out, so that one-run parts keep every core busy until the last ends
    (pinned one to a CPU, 20 runs on 13 CPUs make parts of two runs, whose CPUs run on after
    the one-run parts' have gone idle).

    Raises:
      ValueError: more workers than CPUs (without ``share_cpus``).
    """
    cpus = available_cpus() if cpus is None else list(cpus)
    base = strip_options(argv) + ["--no-figures"]
    host_tasks = list(dict.fromkeys(t for t, _ in host_arms))
    if device != "gpu" or n == 1:
        every = [*deep_tasks, *(t for t in host_tasks if t not in deep_tasks), *tabular_tasks]
        platforms, role = ("cuda,cpu", "gpu") if device == "gpu" else ("cpu", "cpu")
        return [Worker([*base, "--tasks", ",".join(every)], g, platforms, role)
                for g in split_cpus(cpus, n)]  # fmt: skip
    plan: list[tuple[list[str], str, str]] = []  # (argv, platforms, role)
    if gpu_arms:
        plan += [([*base, "--tasks", task, "--arms", arm, "--fuse-arms", "off"], "cuda,cpu", "gpu")
                 for task, arm in gpu_arms]  # fmt: skip
    elif deep_tasks:
        plan.append(([*base, "--tasks", ",".join(deep_tasks)], "cuda,cpu", "gpu"))
    host = n - len(plan)
    if not host_arms and not tabular_tasks:
        host = 0  # deep arms only: one process on the GPU
    on_host = [*base, "--device", "cpu", "--tasks"]
    kept = {a: resume[a] for a in host_arms if a in resume} if resume else {}
    fresh = [a for a in host_arms if a not in kept]
    free = host - (1 if tabular_tasks else 0) - sum(len(left) for _, left in kept.values())
    per_arm = free // max(len(fresh), 1)
    if host_arms and (free < 0 or (fresh and per_arm < 1)):  # too few: shared by their locks
        shared = ",".join([*host_tasks, *tabular_tasks])
        plan += [([*on_host, shared], "cpu", "cpu") for _ in range(host)]
        host = 0
    elif host_arms:
        p = min(parts, per_arm)
        for task, arm in host_arms:
            n, ks = kept.get((task, arm), (p, range(p)))
            for k in ks:
                cut = ["--shard", f"{k}/{n}"] if n > 1 else []
                plan.append(([*on_host, task, "--arms", arm, *cut], "cpu", "cpu"))
                host -= 1
    grid_from = len(plan)  # the gridworld workers: plan[grid_from:]
    if tabular_tasks:
        plan += [([*on_host, ",".join(tabular_tasks)], "cpu", "cpu") for _ in range(host)]
    if share_cpus:
        groups = [sorted(cpus)] * len(plan)
        gpu_cpus = sorted(cpus)
    else:
        groups = split_cpus(cpus, len(plan))
        grid = {c for g in groups[grid_from:] for c in g}  # never a GPU worker's own share
        gpu_cpus = [c for c in sorted(cpus) if c not in grid]
    gpu = any(role == "gpu" for _, _, role in plan)
    out = []
    for i, ((a, platforms, role), g) in enumerate(zip(plan, groups)):
        if role == "gpu":
            out.append(Worker(a, gpu_cpus, platforms, role))
        else:
            yields = (gpu or share_cpus) and i < grid_from  # a deep arm's part on the host
            out.append(Worker(a, g, platforms, role, HOST_NICENESS if yields else 0))
    return out


def _pump(stream: Any, prefix: str, log: Callable[[str], None]) -> None:
    for line in iter(stream.readline, ""):
        log(f"{prefix}{line.rstrip()}")
    stream.close()


def _start(w: Worker, i: int, log: Callable[[str], None]) -> tuple[subprocess.Popen, Any]:
    env = dict(os.environ, JAX_PLATFORMS=w.platforms, PYTHONUNBUFFERED="1")
    env[WORKER_ENV] = str(i)
    proc = subprocess.Popen(
        [sys.executable, "-m", "experiments.sweep", *w.argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        start_new_session=True,  # a terminal's Ctrl-C reaches them through this process only
    )
    # Pinned at once, while the interpreter starts (no fork hook: this process runs JAX's
    # threads); XLA sizes its thread pools and the C engine its threads from the affinity later.
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(proc.pid, set(w.cpus))
        except OSError:  # pragma: no cover - it has already ended
            pass
    if w.niceness and hasattr(os, "setpriority"):  # its threads, started later, inherit it
        try:
            os.setpriority(
                os.PRIO_PROCESS, proc.pid, os.getpriority(os.PRIO_PROCESS, 0) + w.niceness
            )
        except OSError:  # pragma: no cover - it has already ended
            pass
    reader = threading.Thread(target=_pump, args=(proc.stdout, f"[worker {i}] ", log), daemon=True)
    reader.start()
    return proc, reader


def run_workers(workers: Sequence[Worker], log: Callable[[str], None]) -> list[int]:
    """Start the workers, relay their lines, wait for all; their exit statuses.

    Ctrl-C or SIGTERM here is passed on to every worker as SIGTERM (each checkpoints its arm
    and exits 130) and then raised as ``KeyboardInterrupt`` once all have ended.
    """
    started = []
    for i, w in enumerate(workers):
        cpus = f"CPU {w.cpus[0]}" if len(w.cpus) == 1 else f"CPUs {w.cpus[0]}-{w.cpus[-1]}"
        nice = f", niceness +{w.niceness}" if w.niceness else ""
        log(f"[workers] worker {i} ({w.role}, {cpus}{nice}): python -m experiments.sweep "
            + " ".join(w.argv))  # fmt: skip
        started.append(_start(w, i, log))
    interrupted = False
    try:
        while any(p.poll() is None for p, _ in started):
            time.sleep(0.2)
    except KeyboardInterrupt:
        interrupted = True
        for p, _ in started:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p, _ in started:
            p.wait()
    for _, reader in started:
        reader.join(timeout=5)
    if interrupted:
        raise KeyboardInterrupt("workers stopped")
    return [p.returncode for p, _ in started]
