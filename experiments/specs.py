"""Arm specs and figure configs: what the sweep runs, and what each figure and report shows.

Each figure is one data file in ``experiments/configs/`` (``fig3.json`` ...; see
:mod:`experiments.sweep` for the format). :func:`load_configs` reads and validates them,
:func:`expand` turns the selected figures into :class:`ArmSpec` s (the runs of one
(config, task, arm) triple, with their per-run overrides and seeds), :func:`figure_arms` lists
the arms a figure shows, and :func:`stale_fields` tells which results were computed for
another spec than the configs now give. The sweep, the figures and the report all import
this module; it imports none of them.
"""

from __future__ import annotations

import copy
import itertools
import json
import os
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

from experiments import checkpoint as C
from experiments import results as R

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
DEFAULT_OUT = Path("results")
DEFAULT_FIGURES = Path("figures")
SMOKE_SUBDIR = "smoke"


class ArmSpec(NamedTuple):
    """One arm of the sweep: the runs of one (config, task, arm) triple."""

    config: str  # config (figure) name, e.g. "fig3"
    task: str  # task id, e.g. "MiniGrid-FourRooms-v0"
    task_label: str  # short label, e.g. "FourRooms"
    arm: str  # arm name, e.g. "pe_on"
    arm_label: str  # e.g. "PE on"
    seed: int  # base seed of the config
    overrides: tuple[dict, ...]  # per-run config overrides, length n_runs
    grid: tuple[dict, ...]  # per-run grid point (subset of overrides), length n_runs
    group: tuple[int, ...]  # per-run grid-point index g
    rep: tuple[int, ...]  # per-run repetition index r
    smoke: bool

    @property
    def n_runs(self) -> int:
        """Number of runs in the arm."""
        return len(self.overrides)

    @property
    def name(self) -> str:
        """``config/task__arm``, used in logs."""
        return f"{self.config}/{self.task}__{self.arm}"

    def path(self, out: Path, suffix: str = "") -> Path:
        """The results file of this arm under ``out`` (``suffix``: a host's, multi-host)."""
        return Path(out) / self.config / f"{self.task}__{self.arm}{suffix}.npz"

    def spec(self) -> dict[str, Any]:
        """What this arm computes (hashed into the results file to detect stale results)."""
        return {
            "config": self.config,
            "task": self.task,
            "arm": self.arm,
            "seed": self.seed,
            "overrides": list(self.overrides),
            "group": list(self.group),
            "rep": list(self.rep),
            "smoke": self.smoke,
        }


def load_configs(config_dir: str | os.PathLike = CONFIG_DIR) -> dict[str, dict]:
    """Every ``*.json`` (and ``*.toml``) config in ``config_dir``, validated, by name."""
    out: dict[str, dict] = {}
    for p in sorted(Path(config_dir).iterdir()):
        if p.suffix == ".json":
            cfg = json.loads(p.read_text())
        elif p.suffix == ".toml":
            cfg = tomllib.loads(p.read_text())
        else:
            continue
        name = cfg.get("name")
        if name != p.stem:
            raise ValueError(f"{p}: config 'name' must be the file stem {p.stem!r}, got {name!r}")
        out[name] = cfg
    for cfg in out.values():
        _check_config(cfg, out)
    return out


def _check_config(cfg: dict, all_cfgs: dict[str, dict]) -> None:
    name = cfg["name"]
    if not isinstance(cfg.get("extra", False), bool):
        raise ValueError(f"config {name!r}: 'extra' must be true or false, got {cfg['extra']!r}")
    if "plot" not in cfg or "kind" not in cfg["plot"]:
        raise ValueError(f"config {name!r}: needs a 'plot' block with a 'kind'")
    if "source" in cfg:
        if cfg["source"] not in all_cfgs:
            raise ValueError(f"config {name!r}: unknown source config {cfg['source']!r}")
        chain, c = [name], cfg
        while "source" in c and c["source"] in all_cfgs:  # run_config_of must end
            if c["source"] in chain:
                raise ValueError(f"config {name!r}: sources form a cycle {[*chain, c['source']]}")
            chain.append(c["source"])
            c = all_cfgs[c["source"]]
        if "tasks" in cfg:
            raise ValueError(f"config {name!r}: a config with a 'source' has no tasks of its own")
        src, task = all_cfgs[cfg["source"]], cfg["plot"].get("task")
        if (
            task is not None
            and "tasks" in src
            and task not in [t.get("task") for t in src["tasks"]]
        ):
            raise ValueError(
                f"config {name!r}: plot task {task!r} is not a task of its source {src['name']!r}"
            )
        return
    for key in ("arms", "tasks"):
        if not cfg.get(key):
            raise ValueError(f"config {name!r}: needs a non-empty {key!r} list")
    arm_names = [a["name"] for a in cfg["arms"]]
    if len(set(arm_names)) != len(arm_names):
        raise ValueError(f"config {name!r}: duplicate arm names {arm_names}")
    for a, b in cfg.get("compare", []):
        if a not in arm_names or b not in arm_names:
            raise ValueError(f"config {name!r}: compare [{a!r}, {b!r}] names an unknown arm")
    if cfg["plot"]["kind"] == "effect_vs_size":
        if not cfg.get("compare"):
            raise ValueError(f"config {name!r}: an effect_vs_size plot needs a 'compare' pair")
        for t in cfg["tasks"]:
            b = t.get("bottlenecks")
            if isinstance(b, bool) or not isinstance(b, int) or b < 0:
                raise ValueError(
                    f"config {name!r}, task {t.get('task')}: an effect_vs_size plot needs "
                    f"'bottlenecks' (an int >= 0) in every task entry, got {b!r}"
                )
    seen: set[str] = set()
    for t in cfg["tasks"]:
        if "task" not in t:
            raise ValueError(f"config {name!r}: every task entry needs a 'task'")
        if t["task"] in seen:  # its entries would share (and overwrite) one results file
            raise ValueError(f"config {name!r}: task {t['task']!r} is listed more than once")
        seen.add(t["task"])
        # the task's own reps / grid, and its smoke block's (which replace them with --smoke)
        for block, where in ((t, ""), (t.get("smoke") or {}, " (smoke)")):
            reps = block.get("reps", 1)
            if not isinstance(reps, int) or reps < 1:
                raise ValueError(
                    f"config {name!r}, task {t['task']}{where}: 'reps' must be a positive int"
                )
            for field, values in (block.get("grid") or {}).items():
                if not isinstance(values, list) or not values:
                    raise ValueError(
                        f"config {name!r}, task {t['task']}{where}: grid {field!r} must be a "
                        "non-empty list"
                    )


def run_config_of(name: str, cfgs: dict[str, dict]) -> dict:
    """The config that owns the runs of figure ``name`` (itself, or its ``source``)."""
    cfg = cfgs[name]
    while "source" in cfg:
        cfg = cfgs[cfg["source"]]
    return cfg


def task_entry(t: dict, smoke: bool) -> dict:
    """A task entry with its ``smoke`` block merged in (overrides merged, grid/reps replaced)."""
    t = copy.deepcopy(t)
    sm = t.pop("smoke", {}) or {}
    if smoke:
        t["overrides"] = {**t.get("overrides", {}), **sm.get("overrides", {})}
        for key in ("grid", "reps"):
            if key in sm:
                t[key] = sm[key]
    return t


def default_figures(cfgs: dict[str, dict]) -> list[str]:
    """The figures a sweep without ``--only`` runs: the paper's, in config order.

    A config with ``"extra": true`` (beyond the paper, e.g. ``adaptive``: 25 more arms, 10 of
    them deep, many hours on a CPU) runs only when named in ``--only``.
    """
    return [n for n, c in cfgs.items() if not c.get("extra", False)]


def expand(
    cfgs: dict[str, dict],
    only: Sequence[str] | None = None,
    *,
    smoke: bool = False,
    seeds: int | None = None,
) -> list[ArmSpec]:
    """The arms that the selected figures need, in config order, without duplicates.

    Args:
      cfgs: configs from :func:`load_configs`.
      only: figure names to select (default: :func:`default_figures`, the paper's); a figure
        with a ``source`` selects the source's arms (for Fig. 4 only its FourRooms task).
      smoke: use the tasks' ``smoke`` blocks.
      seeds: override the number of repetitions per grid point.
    """
    names = default_figures(cfgs) if not only else list(only)
    unknown = [n for n in names if n not in cfgs]
    if unknown:
        raise ValueError(f"unknown figure(s) {unknown}; known: {sorted(cfgs)}")
    wanted = _wanted_tasks(names, cfgs)
    arms: list[ArmSpec] = []
    for owner in [c for c in cfgs if c in wanted]:
        cfg = cfgs[owner]
        for t in cfg["tasks"]:
            filt = wanted[owner]
            if filt is None or t["task"] in filt:
                arms += _task_arms(cfg, t, smoke=smoke, seeds=seeds)
    return arms


def _wanted_tasks(names: Sequence[str], cfgs: dict[str, dict]) -> dict[str, set[str] | None]:
    """``{run config: the tasks the figures need (None: all)}`` for figures ``names``."""
    wanted: dict[str, set[str] | None] = {}  # run-config -> task filter (None = all)
    for n in names:
        cfg = cfgs[n]
        owner = run_config_of(n, cfgs)["name"]
        task_filter = cfg["plot"].get("task") if "source" in cfg else None
        if owner in wanted and wanted[owner] is None:
            continue
        if task_filter is None:
            wanted[owner] = None
        else:
            wanted.setdefault(owner, set()).add(task_filter)
    return wanted


def _task_arms(cfg: dict, t: dict, *, smoke: bool, seeds: int | None) -> list[ArmSpec]:
    """The arms of task entry ``t`` of run config ``cfg``: one per arm, its runs the grid
    points × repetitions, each run's overrides merged (task, grid point, arm, per-task)."""
    # with --smoke, the smoke block's fields win over the arms' task_overrides
    smoke_keys = set((t.get("smoke") or {}).get("overrides") or {}) if smoke else set()
    t = task_entry(t, smoke)
    grid = t.get("grid", {}) or {}
    fields = list(grid)
    points = [dict(zip(fields, vals)) for vals in itertools.product(*grid.values())]
    reps = int(seeds if seeds is not None else t.get("reps", 1))
    arms = []
    for a in cfg["arms"]:
        per_task = a.get("task_overrides", {}).get(t["task"], {})
        per_task = {k: v for k, v in per_task.items() if k not in smoke_keys}
        ovs, gps, groups, rep_idx = [], [], [], []
        for g, point in enumerate(points):
            for r in range(reps):
                ovs.append(
                    {**t.get("overrides", {}), **point, **a.get("overrides", {}), **per_task}
                )
                gps.append(point)
                groups.append(g)
                rep_idx.append(r)
        arms.append(
            ArmSpec(
                config=cfg["name"],
                task=t["task"],
                task_label=t.get("label", t["task"]),
                arm=a["name"],
                arm_label=a.get("label", a["name"]),
                seed=int(cfg.get("seed", 0)),
                overrides=tuple(ovs),
                grid=tuple(gps),
                group=tuple(groups),
                rep=tuple(rep_idx),
                smoke=smoke,
            )
        )
    return arms


def select(arms: Sequence[ArmSpec], tasks: Sequence[str], names: Sequence[str]) -> list[ArmSpec]:
    """The arms whose task is in ``tasks`` and whose name is in ``names`` (empty = all).

    Raises:
      ValueError: a task or arm name that none of ``arms`` has (a typo would otherwise
        silently run nothing), or tasks and arm names that no arm has together.
    """
    for wanted, have, what in (
        (tasks, {a.task for a in arms}, "task"),
        (names, {a.arm for a in arms}, "arm"),
    ):
        unknown = sorted(set(wanted) - have)
        if unknown:
            raise ValueError(
                f"unknown {what}(s) {unknown} for these figures; known: {sorted(have)}"
            )
    kept = [a for a in arms if (not tasks or a.task in tasks) and (not names or a.arm in names)]
    if arms and not kept:
        raise ValueError(
            f"no arm of these figures has one of --tasks {list(tasks)} and one of --arms "
            f"{list(names)}"
        )
    return kept


def stale_fields(name: str, task: str, cfgs: dict, have: dict) -> dict[str, dict]:
    """The arms of ``task`` in ``have`` (``{(task, arm): Results}``) whose results were
    computed for another spec than figure ``name``'s config now gives (a config edited since,
    or a ``--total-steps`` pilot): ``{arm: {field: (results value, config value)}}`` over the
    override fields that differ (first run's values; empty when only the runs or seeds
    differ)."""
    try:
        current = {
            (smoke, a.arm): a
            for smoke in (False, True)
            for a in expand(cfgs, [name], smoke=smoke)
            if a.task == task
        }
    except (KeyError, ValueError):  # a config the sweep cannot expand: nothing to compare
        return {}
    out = {}
    for (t, arm_name), r in have.items():
        if t != task or "spec" not in r.meta:
            continue
        now = current.get((bool(r.meta["spec"].get("smoke")), arm_name))
        if now is None or R.spec_hash(now.spec()) == r.meta.get("spec_hash"):
            continue
        was = (r.meta["spec"].get("overrides") or [{}])[0]
        cur = now.overrides[0] if now.overrides else {}
        out[arm_name] = {
            k: (was.get(k), cur.get(k)) for k in sorted({*was, *cur}) if was.get(k) != cur.get(k)
        }
    return out


def figure_arms(name: str, cfgs: dict[str, dict]) -> list[tuple[str, str]]:
    """The ``(task, arm)`` pairs figure ``name`` shows, in drawing order: every task and arm
    of the config that owns its runs (a curves figure), or the arms of its one task (Fig. 4's
    traces and heat maps)."""
    cfg, run_cfg = cfgs[name], run_config_of(name, cfgs)
    if cfg["plot"]["kind"] == "traces_heatmaps":
        task = cfg["plot"]["task"]
        return [(task, a["name"]) for a in cfg.get("arms", run_cfg["arms"])]
    return [(t["task"], a["name"]) for t in run_cfg.get("tasks", []) for a in run_cfg["arms"]]


def arm_labels(name: str, cfgs: dict[str, dict], task: str, arm: str) -> str:
    """``FourRooms PE off``: the labels of a task and an arm of figure ``name``'s runs."""
    run_cfg = run_config_of(name, cfgs)
    t = next((t for t in run_cfg.get("tasks", []) if t["task"] == task), {})
    a = next((a for a in run_cfg.get("arms", []) if a["name"] == arm), {})
    return f"{t.get('label', task)} {a.get('label', arm)}"


def why_missing(
    results_dir: str | os.PathLike, config: str, task: str, arm: str, problems: dict[Path, str]
) -> str:
    """Why arm ``(config, task, arm)`` has no results to show under ``results_dir``:
    an unreadable results file (``problems``, from :func:`experiments.results.load_dir`), a
    run still in progress (a checkpoint or only some of its parts), or no file at all."""
    path = Path(results_dir) / config / f"{task}__{arm}.npz"
    hosts = sorted(path.parent.glob(f"{path.stem}.host*of*.npz"))
    bad = [q for q in (path, *hosts) if q in problems]
    if bad:
        reason = problems[bad[0]]
        if reason.startswith("unreadable"):
            reason = reason.removeprefix("unreadable").strip(" :()")
        return f"unreadable results file {bad[0]} ({reason})"
    if hosts:
        return f"only some of its parts are done ({', '.join(q.name for q in hosts)})"
    if C.path_for(path).exists():
        return "not finished (a checkpoint only; --partial shows it so far)"
    return "no results file"
