"""Where a sweep's arms run on a GPU machine, and how many workers ``--workers auto`` starts.

On a GPU machine (``--device gpu``) the sweep places each deep arm where it runs fastest among
the backends that learn as the reference's physics does: the arms that ``--gpu-tasks`` names
(default :data:`GPU_TASKS`) on the GPU, on MJX-Warp or on the backend ``--physics`` fixes for
their task (:func:`placement`); the other deep arms on the host's MuJoCo C engine in seed
parts, a later call keeping the cut of the parts on disk (:func:`resumed_cuts`); the gridworld
arms on the host CPU. With an NVIDIA MPS daemon each GPU arm gets a worker of its own
(:func:`mps_arms`), without one the GPU gets one worker (:func:`one_gpu_worker`).
:func:`auto_workers` counts the workers of that plan; :func:`experiments.workers.plan_workers`
gives each its command line and CPUs. ``--physics TASK=BACKEND`` itself is parsed by
:func:`parse_physics`, applied to the configs by :func:`with_physics` and checked against the
arms' own configs by :func:`physics_conflict`.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

from experiments import checkpoint as C
from experiments import workers as W
from experiments.arms import fused_spec
from experiments.parts import finished_on_disk, partition_in_progress
from experiments.specs import ArmSpec

#: The deep arms that ``--workers`` places on the GPU (on MJX-Warp, where it can run), as
#: ``--gpu-tasks`` words (``TASK`` or ``TASK:ARM``): FetchReach's, whose MJX-Warp arms were timed
#: faster there than on the host's C engine and learn as they do on it. The point mazes stay on
#: the host's C engine in seed parts: their MJX-Warp robot keeps more velocity than the C
#: engine's (the floor contact that round-off switches on, ``tests/test_point_maze_floor.py``)
#: and PointUMaze PE off on it reached more goals (success AUC 0.563 against 0.529, same seeds),
#: so a figure whose PE off arm ran there compares its arms across physics. With PointUMaze PE
#: off on MJX-Warp on the GPU (``--gpu-tasks FetchReach-v4,PointUMaze-v1:pe_off --physics
#: PointUMaze-v1=warp``) the whole paper took 571 s on an H100 (``docs/benchmarks.md``, "The
#: whole paper in one call"); a PointUMaze arm named in ``--gpu-tasks`` without ``--physics``
#: runs on its ``physics="auto"`` there, MJX's JAX implementation (slower; it follows the C
#: engine).
GPU_TASKS = frozenset({"FetchReach-v4"})


#: ``--physics`` backends that run a task's learning on a GPU without MJX-Warp: the host's C
#: engine through a host callback, or MJX's JAX implementation.
GPU_PHYSICS = ("c", "mjx")


def parse_physics(text: str | None) -> dict[str, str]:
    """``--physics``: ``"TASK=BACKEND,..."`` as ``{task: backend}`` (``{}`` for ``None``).

    Raises:
      ValueError: a word not ``TASK=BACKEND``, a task that is no MuJoCo task, a backend not
        ``c``, ``mjx`` or ``warp`` (or ``warp`` for a task without MJX-Warp), a task named twice.
    """
    from envs import mujoco_c
    from pe_jax import task_kind

    out: dict[str, str] = {}
    for word in [] if text is None else [w.strip() for w in text.split(",") if w.strip()]:
        task, sep, backend = (x.strip() for x in word.partition("="))
        if not sep or not task or not backend:
            raise ValueError(f"--physics: {word!r}: expected TASK=BACKEND, e.g. PointUMaze-v1=c")
        try:
            deep = task_kind(task) == "deep"
        except ValueError:
            deep = False
        if not deep:
            raise ValueError(f"--physics: {task!r} is not a MuJoCo task of this project")
        choices = tuple(c for c in mujoco_c.PHYSICS_CHOICES if c != "auto")
        if backend not in choices:
            raise ValueError(f"--physics: {word!r}: BACKEND must be one of {choices}")
        if backend == "warp" and not mujoco_c.has_warp(task):
            raise ValueError(f"--physics: {task} has no MJX-Warp backend")
        if task in out:
            raise ValueError(f"--physics: {task} is named twice")
        out[task] = backend
    if text is not None and not out:
        raise ValueError(f"--physics {text!r} names nothing (leave the option out for auto)")
    return out


def _fixed_physics(task: str, overrides: dict[str, Any], physics: dict[str, str]) -> str | None:
    """The physics that ``overrides`` (one run's config overrides) fix for ``task`` where it
    is not the one ``physics`` (``--physics``) asks for, else ``None``."""
    if task not in physics:
        return None
    fixed = dict(overrides.get("task_options") or ()).get("physics", "auto")
    return None if fixed in ("auto", physics[task]) else fixed


def with_physics(make_config: Callable[..., Any], physics: dict[str, str]) -> Callable[..., Any]:
    """``make_config`` with ``physics[task]`` as the ``physics`` task option of every config of
    those tasks (``--physics``); the arm's spec, made from its overrides, is unchanged.

    The made config raises :class:`ValueError` where the arm's overrides fix another physics
    than the one asked for (:func:`physics_conflict` says so before a sweep runs)."""
    if not physics:
        return make_config

    def make(task: str, **overrides: Any):
        if task not in physics:
            return make_config(task, **overrides)
        fixed = _fixed_physics(task, overrides, physics)
        if fixed is not None:
            raise ValueError(
                f"--physics {task}={physics[task]}: the arm's config fixes physics={fixed!r}"
            )
        options = {**dict(overrides.get("task_options") or ()), "physics": physics[task]}
        return make_config(task, **{**overrides, "task_options": tuple(sorted(options.items()))})

    return make


def physics_conflict(arms: Sequence[ArmSpec], physics: dict[str, str]) -> str | None:
    """Why ``--physics`` cannot apply to ``arms`` (an arm whose config fixes another physics
    for the task), or ``None``."""
    for arm in arms:
        for ov in arm.overrides:
            fixed = _fixed_physics(arm.task, ov, physics)
            if fixed is not None:
                return (f"--physics {arm.task}={physics[arm.task]}: the config of {arm.name} "
                        f"fixes physics={fixed!r}")  # fmt: skip
    return None


def auto_workers(
    arms: Sequence[ArmSpec],
    out: Path,
    device: str | None,
    *,
    mps: str = "off",
    gpu_tasks: frozenset[str] = GPU_TASKS,
    physics: dict[str, str] | None = None,
    host_parts: str = "cores",
) -> int:
    """``--workers auto``: one worker per CPU this process may use, but no more than there are
    unfinished arms to take; 1 means the sweep runs in this process.

    ``host_parts="seeds"`` (``--host-parts seeds``, with ``device == "gpu"``): each deep arm
    on the host counts one worker per seed run (per part left when resumed), and the
    gridworld arms a worker each up to the CPUs the GPU workers leave, however many CPUs
    there are: these workers share every CPU (:func:`experiments.workers.plan_workers`).

    With ``device == "gpu"`` (:func:`placement`): one worker for the GPU's deep arms (one per
    such arm with an MPS daemon, :func:`mps_arms`; without, :func:`one_gpu_worker`), one per
    seed part of each deep arm that
    runs on the host, one per unfinished gridworld arm. Where no deep arm runs on the host
    and the workers are four or more, one CPU fewer per GPU worker, so that a GPU worker's
    share is two CPUs when the others have one (its process keeps a host core busy launching
    kernels). Deep arms on the host take the CPUs first, one per seed run where there are
    enough: a seed part of two runs on one core takes about twice as long as a part of one,
    and with one CPU each the sweep's GPU workers kept 10-13 s per evaluation interval on an
    H100 (``docs/benchmarks.md``). Beside deep arms on the host, the gridworld arms get as
    many workers as the CPUs left once each GPU worker could have two (at least one worker):
    they are minutes of work in all, where the GPU workers compile their programs on the CPUs
    they share (:func:`experiments.workers.plan_workers`) at the start of the sweep's critical
    path. A host arm with parts on disk counts one worker per part it has left
    (:func:`resumed_cuts`).
    """
    pending = [a for a in arms if not finished_on_disk(a, out, None)]
    cpus = len(W.available_cpus())
    if device != "gpu":
        return max(1, min(cpus, len(pending)))
    gpu, host_arms, tabular, parts = placement(pending, device, gpu_tasks, physics)
    pairs = mps_arms(pending, out, device, mps, placed_words(gpu_tasks, gpu))
    if not pairs:
        gpu, host_arms, parts, _ = one_gpu_worker(pending, gpu, host_arms, parts)
    n_gpu = len(pairs) or int(bool(gpu))
    n_tab = sum(a.task in tabular for a in pending)
    resume = resumed_cuts(pending, host_arms, out)
    n_parts = sum(len(left) for _, left in resume.values())
    n_parts += parts * sum(a not in resume for a in host_arms)
    if host_parts == "seeds" and host_arms:  # every worker on every CPU: no cap
        return n_gpu + n_parts + (max(1, min(n_tab, cpus - n_gpu)) if n_tab else 0)
    if n_gpu and host_arms and n_tab:  # fewer gridworld workers before GPU workers go short
        n_tab = max(1, min(n_tab, cpus - 2 * n_gpu - n_parts))
    want = n_gpu + n_parts + n_tab
    spare = n_gpu and not host_arms and want >= 4 and cpus >= 2 * n_gpu + 2
    cap = cpus - n_gpu if spare else cpus
    return max(1, min(cap, want))


def resumed_cuts(
    arms: Sequence[ArmSpec], host_arms: Sequence[tuple[str, str]], out: Path
) -> dict[tuple[str, str], tuple[int, list[int]]]:
    """The cut into seed parts each host arm (``(task, arm)``) resumes, ``(P, parts left)``,
    where one of its unfinished ``arms`` has work on disk (:func:`partition_in_progress`; of
    two arms of one task and arm, the first)."""
    cuts: dict[tuple[str, str], tuple[int, list[int]]] = {}
    for a in arms:
        key = (a.task, a.arm)
        if key in host_arms and key not in cuts:
            cut = partition_in_progress(a, out)
            if cut is not None:
                cuts[key] = cut
    return cuts


def on_gpu(gpu_tasks: Collection[str], task: str, arm: str) -> bool:
    """Whether ``--gpu-tasks`` (words ``TASK`` or ``TASK:ARM``) names ``task``'s ``arm``."""
    return task in gpu_tasks or f"{task}:{arm}" in gpu_tasks


def placed_words(gpu_tasks: Collection[str], gpu: Sequence[str]) -> list[str]:
    """The words of ``gpu_tasks`` whose task is among ``gpu``, those placed on the GPU."""
    return [w for w in gpu_tasks if w.split(":")[0] in gpu]


def one_gpu_worker(
    arms: Sequence[ArmSpec], gpu: Sequence[str], host_arms: Sequence[tuple[str, str]], parts: int
) -> tuple[list[str], list[tuple[str, str]], int, list[tuple[str, str]]]:
    """:func:`placement`'s ``(gpu, host_arms, parts)`` for one GPU worker (no MPS daemon),
    and the arms moved: a task split between the GPU and the host (``--gpu-tasks TASK:ARM``)
    runs all its arms on the host, since a second GPU worker would take turns on the GPU with
    the first instead of running beside it."""
    split = {t for t, _ in host_arms} & set(gpu)
    if not split:
        return list(gpu), list(host_arms), parts, []
    moved = list(
        dict.fromkeys(
            (a.task, a.arm) for a in arms if a.task in split and (a.task, a.arm) not in host_arms
        )
    )
    both = {*host_arms, *moved}
    host = list(dict.fromkeys((a.task, a.arm) for a in arms if (a.task, a.arm) in both))
    parts = min([parts, *(a.n_runs for a in arms if (a.task, a.arm) in moved)])
    return [t for t in gpu if t not in split], host, parts, moved


def mps_arms(
    arms: Sequence[ArmSpec], out: Path, device: str | None, mps: str, gpu_tasks: Collection[str]
) -> list[tuple[str, str]]:
    """The ``(task, arm)`` pairs of ``--mps``: each a GPU worker of its own beside an MPS
    daemon; ``[]`` for one GPU worker (the arms fused as ``--fuse-arms`` says). ``gpu_tasks``
    holds ``--gpu-tasks`` words (``TASK`` or ``TASK:ARM``, :func:`on_gpu`).

    Pairs are given on a GPU (``device == "gpu"``) with ``mps`` ``"on"`` or ``"auto"`` (the
    latter only where :func:`experiments.workers.mps_control` finds the program), when two or
    more unfinished arms of ``gpu_tasks`` are left and none of their (figure, task) groups has
    a fused checkpoint (``<task>__<arm>+<arm>.npz.ckpt``, which one fused program resumes).
    """
    if device != "gpu" or mps == "off" or (mps == "auto" and W.mps_control() is None):
        return []
    todo = [
        a for a in arms if on_gpu(gpu_tasks, a.task, a.arm) and not finished_on_disk(a, out, None)
    ]
    groups: dict[tuple[str, str], list[ArmSpec]] = {}
    for a in todo:
        groups.setdefault((a.config, a.task), []).append(a)
    fused = [g for g in groups.values() if len(g) > 1]
    if any(C.path_for(fused_spec(g).path(out)).exists() for g in fused):
        return []
    pairs = list(dict.fromkeys((a.task, a.arm) for a in todo))
    return pairs if len(pairs) > 1 else []


def placement(
    arms: Sequence[ArmSpec],
    device: str | None,
    gpu_tasks: frozenset[str] = GPU_TASKS,
    physics: dict[str, str] | None = None,
) -> tuple[list[str], list[tuple[str, str]], list[str], int]:
    """Where ``--workers`` runs the arms: ``(gpu_tasks, host_arms, tabular_tasks, parts)``.

    On a GPU (``device == "gpu"``) an arm that ``gpu_tasks`` (``--gpu-tasks``, default
    :data:`GPU_TASKS`) names, by its task or as ``TASK:ARM``, runs there when its task has
    MJX-Warp and ``warp-lang`` is installed (:func:`envs.mujoco_c.has_warp`,
    :func:`envs.mujoco_c.warp_installed`); ``gpu_tasks`` returned are the tasks with an arm
    there, on their ``physics="auto"`` unless ``physics`` names one (FetchReach: MJX-Warp;
    PointUMaze: MJX's JAX implementation, :data:`envs.mujoco_c.WARP_AUTO_TASKS`). The other
    deep arms, ``(task, arm)``, run on the host's C engine in at most
    ``parts`` seed parts each (the fewest runs of those arms). On MJX's JAX implementation a
    PointUMaze env step is bound by launch latency (an H100 took 29.9 s per evaluation
    interval of 10k env steps, 3 ms a batched step) where the C engine takes 1.1-1.4 ms a
    batched step on a 2-core CPU; a FetchReach interval took 10.1 s on MJX-Warp (H200)
    against 13.5 s on that CPU (``docs/benchmarks.md``). A task of ``physics`` (``--physics``)
    with ``"c"`` or ``"mjx"`` (:data:`GPU_PHYSICS`) may run there without MJX-Warp: its
    learning on the GPU, its physics the host's C engine through a host callback or MJX's JAX
    implementation. Elsewhere every
    deep task is in ``gpu_tasks`` (taken as any task), ``host_arms`` is empty, ``parts`` 1.
    """
    from envs import mujoco_c

    deep, tabular = tasks_by_kind(arms)
    if device != "gpu":
        return deep, [], tabular, 1
    warp = mujoco_c.warp_installed()
    physics = physics or {}
    eligible = {
        t
        for t in deep
        if physics.get(t) in GPU_PHYSICS
        or (physics.get(t) in (None, "warp") and warp and mujoco_c.has_warp(t))
    }
    placed = [a.task in eligible and on_gpu(gpu_tasks, a.task, a.arm) for a in arms]
    gpu = list(dict.fromkeys(a.task for a, p in zip(arms, placed) if p))
    host = [a for a, p in zip(arms, placed) if a.task in deep and not p]
    host_arms = list(dict.fromkeys((a.task, a.arm) for a in host))
    parts = min((a.n_runs for a in host), default=1)
    return gpu, host_arms, tabular, parts


def gpu_physics_line(task: str, backend: str | None) -> str | None:
    """The ``[workers]`` line (without its prefix) that says what physics the GPU arms of the
    deep ``task`` step, ``backend`` its ``--physics`` (``None``: its ``physics="auto"``), or
    ``None`` where that is MJX-Warp, the GPU's physics for the tasks of
    :data:`envs.mujoco_c.WARP_AUTO_TASKS`."""
    from envs import mujoco_c

    what = {
        "c": "the host's MuJoCo C engine, one host callback a batched env step",
        "mjx": "MJX's JAX implementation",
    }
    if backend in what:
        why = f"--physics {task}={backend}"
    elif backend is None and task not in mujoco_c.WARP_AUTO_TASKS:
        backend = "mjx"
        why = ("its physics='auto' there: MJX-Warp departs from the reference's floor contact; "
               f"--physics {task}=warp runs MJX-Warp")  # fmt: skip
    else:
        return None
    return f"{task} learns on the GPU, its physics {what[backend]} ({why})"


def tasks_by_kind(arms: Sequence[ArmSpec]) -> tuple[list[str], list[str]]:
    """The arms' tasks in order, split into deep (MuJoCo) and the others (gridworld; also a
    task that is not registered, such as a test's toy)."""
    from pe_jax import task_kind

    deep, other = [], []
    for task in dict.fromkeys(a.task for a in arms):
        try:
            is_deep = task_kind(task) == "deep"
        except ValueError:
            is_deep = False
        (deep if is_deep else other).append(task)
    return deep, other
