"""``results/REPORT.md``: per task and arm the headline numbers with 95% bootstrap intervals.

Usage::

    python -m experiments.report [--results DIR] [--resamples N] [--partial]

For every config that owns runs (``fig3``, ``fig5``, ``adaptive``, ``pacing``) one section; in
it, per task, a table of the arms: final success, normalised area under the success curve,
final coverage and final visitation entropy (each the mean over runs with its 95%
percentile-bootstrap interval, :mod:`experiments.stats`), the number of runs, the wall time and
the machine of the arm; then the curves of the config's figures (success, and entropy where
another figure draws it from these runs) at a few evaluations as mean ± standard error; then
each comparison of the config (``"compare": [["pe_on", "pe_off"]]``) as the difference of the
means with its bootstrap interval (paired when both arms ran the same runs, else independent).
Built from the results files alone.

An arm with no readable results (no file, an unreadable one, a run not finished) is named at
the top of the report and in its section, and on stderr; the exit status is then 1 (0 with
``--partial``). With no readable results at all nothing is written and the exit status is 1.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from experiments import results as R
from experiments import stats as S
from experiments.specs import (
    CONFIG_DIR,
    arm_labels,
    figure_arms,
    load_configs,
    stale_fields,
    why_missing,
)

#: Exit status when results are missing or unreadable (as ``python -m experiments.plot``).
EXIT_MISSING = 1


def _stderr(line: str) -> None:
    """Print a warning line to stderr."""
    print(line, file=sys.stderr, flush=True)


#: (column title, function(results arrays) -> per-run values) for the tables.
METRICS: tuple[tuple[str, Callable[[dict], np.ndarray]], ...] = (
    ("final success", lambda a: S.final_value(a["success"])),
    ("AUC (success)", lambda a: S.normalised_auc(a["env_steps"], a["success"])),
    ("final coverage", lambda a: S.final_value(a["coverage"])),
    ("final entropy", lambda a: S.final_value(a["entropy"])),
)
OPTIONAL_METRICS: tuple[tuple[str, Callable[[dict], np.ndarray]], ...] = (
    ("final task success", lambda a: S.final_value(a["task_success"])),
    # the deep agent's learning rate per env step (it differs between PE on and off unless
    # updates_per_step paces it)
    (
        "grad steps / env step",
        lambda a: S.final_value(a["grad_steps"]) / S.final_value(a["env_steps"]),
    ),
    # the share of the run's transitions the replay still holds at the end (1: none lost)
    (
        "replay held / env steps",
        lambda a: S.final_value(a["replay_transitions"]) / S.final_value(a["env_steps"]),
    ),
)


#: The paired differences that an ``effect_vs_size`` figure and its report section show.
EFFECT_METRICS = ("AUC (success)", "final success", "final coverage", "final entropy")


def task_effects(
    run_cfg: dict, res: dict, *, n_resamples: int = S.DEFAULT_RESAMPLES, seed: int = S.DEFAULT_SEED
) -> list[tuple[dict, dict[str, S.Interval]]]:
    """The differences ``first − second`` of the config's first ``compare`` pair, per task.

    One entry per task of ``run_cfg`` (config order) whose two arms are both in ``res``
    (``{(task, arm): Results}``): the task entry and ``{metric: Interval}`` for
    :data:`EFFECT_METRICS` (bootstrap over runs, paired when both arms ran the same runs, as
    in :func:`diff_rows`); a metric an arm lacks, or with a non-finite value, is left out.
    """
    if not run_cfg.get("compare"):
        return []
    a, b = run_cfg["compare"][0]
    fns = dict(METRICS)
    out = []
    for t in run_cfg["tasks"]:
        ra, rb = res.get((t["task"], a)), res.get((t["task"], b))
        if ra is None or rb is None:
            continue
        paired = _paired(ra, rb)
        ivs: dict[str, S.Interval] = {}
        for name in EFFECT_METRICS:
            if not (_has_inputs(name, ra.arrays) and _has_inputs(name, rb.arrays)):
                continue
            va, vb = _finite(fns[name](ra.arrays)), _finite(fns[name](rb.arrays))
            if not (np.all(np.isfinite(va)) and np.all(np.isfinite(vb))):
                continue
            if paired and va.shape != vb.shape:
                continue
            ivs[name] = S.bootstrap_diff(
                va,
                vb,
                ra.arrays.get("run_group") if paired else None,
                paired=paired,
                n_resamples=n_resamples,
                seed=seed,
            )
        out.append((t, ivs))
    return out


def _sign(iv: S.Interval | None) -> int:
    """+1 / -1 when the interval lies above / below 0, else 0 (also for no interval)."""
    if iv is None or not (np.isfinite(iv.lo) and np.isfinite(iv.hi)):
        return 0
    return 1 if iv.lo > 0 else -1 if iv.hi < 0 else 0


def effect_verdict(effects: list[tuple[dict, dict[str, S.Interval]]], first: str) -> str:
    """Plain words on the prediction that ``first``'s benefit fades on tasks with few
    bottlenecks and persists on those with many, from the AUC differences per task.

    The tasks of the fewest and of the most ``bottlenecks`` are compared: the prediction
    *holds* when every task of the most has an AUC interval above 0 and their mean difference
    exceeds that of the fewest; it *does not hold* when no task of the most has one; else it
    holds *partly*.
    """
    rows = [(t, ivs["AUC (success)"]) for t, ivs in effects if "AUC (success)" in ivs]
    rows = [(t, iv) for t, iv in rows if isinstance(t.get("bottlenecks"), int)]
    if len({t["bottlenecks"] for t, _ in rows}) < 2:
        return "Too few task sizes with results to judge the prediction."
    lo_b = min(t["bottlenecks"] for t, _ in rows)
    hi_b = max(t["bottlenecks"] for t, _ in rows)
    few = [iv for t, iv in rows if t["bottlenecks"] == lo_b]
    many = [(t, iv) for t, iv in rows if t["bottlenecks"] == hi_b]
    mean_few = float(np.mean([iv.mean for iv in few]))
    mean_many = float(np.mean([iv.mean for _, iv in many]))
    above = [t.get("label", t["task"]) for t, iv in many if _sign(iv) > 0]
    n_pos = sum(_sign(iv) > 0 for _, iv in rows)
    n_neg = sum(_sign(iv) < 0 for _, iv in rows)
    if len(above) == len(many) and mean_many > mean_few:
        word = "holds"
    elif not above:
        word = "does not hold"
    else:
        word = "holds partly"
    return (
        f"Prediction (the benefit of {first} persists where there are many bottlenecks and "
        f"fades where the baseline also covers the state space): **{word}** on these runs. "
        f"Mean Δ AUC {mean_few:+.3g} on the tasks with the fewest bottlenecks ({lo_b}), "
        f"{mean_many:+.3g} on those with the most ({hi_b}; interval above 0: "
        f"{', '.join(above) if above else 'none'}; the two means are compared as they are, "
        f"without an interval of their difference); over all {len(rows)} tasks the AUC "
        f"interval is above 0 on {n_pos}, below 0 on {n_neg}."
    )


#: What an ``effect_vs_size`` table's *bottlenecks* and *cells* columns count, unless the
#: config's ``plot`` block says (``"bottlenecks"``, ``"cells"``: a phrase each).
BOTTLENECKS = "doors or wall gaps between the start and the far end of the board"
CELLS = "reachable cells (mean over the task's boards)"


def effect_section(name: str, cfgs: dict, have: dict, *, n_resamples: int, seed: int) -> list[str]:
    """The summary of an ``effect_vs_size`` config: one row per task (bottlenecks, cells,
    budget, the paired differences of :data:`EFFECT_METRICS`) and :func:`effect_verdict`."""
    cfg = cfgs[name]
    plot = cfg["plot"]
    effects = task_effects(cfg, have, n_resamples=n_resamples, seed=seed)
    if not effects:
        return []
    labels = {a["name"]: a.get("label", a["name"]) for a in cfg["arms"]}
    first, second = (labels[x] for x in cfg["compare"][0])
    header = [
        "task",
        "bottlenecks",
        "cells",
        "env steps",
        f"{second} coverage / cells",
        *(f"Δ {m}" for m in EFFECT_METRICS),
    ]
    rows = []
    for t, ivs in effects:
        r = have[(t["task"], cfg["compare"][0][0])]
        r_off = have[(t["task"], cfg["compare"][0][1])]
        steps = int(np.max(r.arrays["env_steps"][:, -1]))
        share = "n/a"
        if "coverage" in r_off.arrays and isinstance(t.get("cells"), int | float) and t["cells"]:
            share = f"{float(np.mean(S.final_value(r_off.arrays['coverage']))) / t['cells']:.2f}"
        cells = [
            _fmt(ivs[m]) + (" *" if _sign(ivs[m]) else "") if m in ivs else "n/a"
            for m in EFFECT_METRICS
        ]
        rows.append(
            [
                t.get("label", t["task"]),
                str(t.get("bottlenecks", "?")),
                str(t.get("cells", "?")),
                f"{steps:,}",
                share,
                *cells,
            ]
        )
    families: dict[str, list] = {}
    for e in effects:
        if e[0].get("family"):
            families.setdefault(e[0]["family"], []).append(e)
    per_family = [
        f"- {fam}: " + effect_verdict(fx, first)
        for fam, fx in families.items()
        if len({t.get("bottlenecks") for t, _ in fx}) >= 2
    ]
    return [
        f"### The effect of {first} against the number of bottlenecks",
        "",
        f"Paired differences {first} − {second} per task (mean over runs, 95% bootstrap "
        f"interval; `*`: excludes 0); *bottlenecks* = {plot.get('bottlenecks', BOTTLENECKS)}, "
        f"*cells* = {plot.get('cells', CELLS)}, "
        f"*{second} coverage / cells* = {second}'s mean final coverage over *cells* (near 1: "
        f"{second} has visited about every reachable cell).",
        "",
        *_table(header, rows),
        "",
        "All tasks: " + effect_verdict(effects, first),
        "",
        *(["Within a family of tasks:", "", *per_family, ""] if per_family else []),
    ]


def _num(x: float, digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits; from 1000 on a whole number with thousands
    separators (a bin count: ``21,900``, not ``2.19e+04``)."""
    rounded = float(f"{x:.{digits}g}")
    if np.isfinite(rounded) and abs(rounded) >= 1000:
        return f"{rounded:,.0f}"
    return f"{x:.{digits}g}"


def _fmt(iv: S.Interval, digits: int = 3) -> str:
    if not (np.isfinite(iv.lo) and np.isfinite(iv.hi)):  # a single run: no interval
        return f"{_num(iv.mean, digits)} (n={iv.n}, no interval)"
    return f"{_num(iv.mean, digits)} [{_num(iv.lo, digits)}, {_num(iv.hi, digits)}]"


def _fmt_wall(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.1f} s"
    return f"{seconds / 60:.1f} min"


def _columns(results: Sequence[R.Results]) -> list[tuple[str, Callable]]:
    """The metrics that any of ``results`` has (older files may lack an optional one)."""
    return [
        (n, f)
        for n, f in (*METRICS, *OPTIONAL_METRICS)
        if any(_has_inputs(n, r.arrays) for r in results)
    ]


def _has_inputs(name: str, arrays: dict) -> bool:
    need = {
        "final success": ("success",),
        "AUC (success)": ("success", "env_steps"),
        "final coverage": ("coverage",),
        "final entropy": ("entropy",),
        "final task success": ("task_success",),
        "grad steps / env step": ("grad_steps", "env_steps"),
        "replay held / env steps": ("replay_transitions", "env_steps"),
    }[name]
    return all(k in arrays for k in need)


def _finite(values: np.ndarray) -> np.ndarray:
    return np.asarray(values, np.float64)


def _interval(values: np.ndarray, groups, **kw) -> S.Interval | None:
    v = _finite(values)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return None
    return S.bootstrap_ci(v, groups, **kw)


def task_table(
    arms: list[tuple[str, R.Results]], *, n_resamples: int, seed: int
) -> tuple[list[str], list[str]]:
    """Markdown header and rows for one task: one row per arm."""
    metrics = _columns([r for _, r in arms])
    header = ["arm", "runs", *(n for n, _ in metrics), "wall time", "machine"]
    rows = []
    for label, r in arms:
        groups = r.arrays.get("run_group")
        cells = [label, str(r.meta["n_runs"])]
        for name, fn in metrics:
            if not _has_inputs(name, r.arrays):
                cells.append("n/a (not recorded)")
                continue
            iv = _interval(fn(r.arrays), groups, n_resamples=n_resamples, seed=seed)
            cells.append(_fmt(iv) if iv is not None else "n/a (non-finite)")
        wall = _fmt_wall(float(r.meta.get("wall_time_s", float("nan"))))
        extra = []
        if "cpu_time_s" in r.meta:
            extra.append(f"CPU {_fmt_wall(float(r.meta['cpu_time_s']))}")
        if "compile_s" in r.meta:
            extra.append(f"compile {_fmt_wall(float(r.meta['compile_s']))}")
        if extra:
            wall += f" ({', '.join(extra)})"
        cells.append(wall)
        cells.append(", ".join(_devices(r.meta)))
        rows.append(cells)
    return header, rows


def _devices(meta: dict) -> list[str]:
    """The distinct machines an arm ran on: its parts' (``--shard`` or hosts), else its own."""
    out: list[str] = []
    for part in meta.get("parts") or [meta]:
        dev = R.describe_device(part.get("device", {}))
        if dev not in out:
            out.append(dev)
    return out


#: Fractions of a run's evaluations at which :func:`curve_table` reads the curves.
CURVE_POINTS: tuple[float, ...] = (0.02, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0)


def _steps_label(steps: float) -> str:
    """``1000`` -> ``1k``, ``500142`` -> ``500k``, ``1.2e6`` -> ``1.2M`` (3 significant figures)."""
    for scale, unit in ((1e6, "M"), (1e3, "k")):
        if steps >= scale:
            return f"{steps / scale:.3g}{unit}"
    return f"{steps:.3g}"


def curve_metrics(name: str, cfgs: dict) -> list[str]:
    """The curve metrics drawn from config ``name``'s runs: its own figure's and those of the
    configs whose ``source`` it is (fig5's success and fig6's entropy)."""
    out = []
    for c in (cfgs[name], *(c for c in cfgs.values() if c.get("source") == name)):
        plot = c.get("plot", {})
        if plot.get("kind", "curves") == "curves" and plot.get("metric") not in (None, *out):
            out.append(plot["metric"])
    return out


def curve_table(
    arms: list[tuple[str, R.Results]],
    metrics: Sequence[str],
    points: Sequence[float] = CURVE_POINTS,
) -> tuple[list[str], list[list[str]]] | None:
    """Markdown header and rows of the curves at a few evaluations (``points``: fractions of
    the run's evaluations, the last one included): one row per (metric, arm), each cell the
    mean over runs ± its standard error (the figures' bands) at that evaluation.

    The column titles are the mean env steps of the arms' runs at that evaluation. ``None``
    when the arms were evaluated on other schedules (other budgets or intervals), so that no
    column would mean one number of env steps, or when no arm has any of ``metrics``.
    """
    steps = [np.asarray(r.arrays["env_steps"], np.float64).mean(0) for _, r in arms]
    # an evaluation comes once a cycle has crossed its interval: arms of one schedule differ
    # by up to a cycle's steps, arms of other budgets or intervals by far more
    if len({s.shape for s in steps}) != 1 or not all(
        np.allclose(s, steps[0], rtol=0.2) for s in steps
    ):
        return None
    mean_steps = np.mean(steps, axis=0)
    k = mean_steps.size
    idx = sorted({min(k - 1, max(0, round(f * k) - 1)) for f in points})
    header = ["metric, arm", *(_steps_label(mean_steps[i]) for i in idx)]
    rows = []
    for metric in metrics:
        for label, r in arms:
            if metric not in r.arrays:
                continue
            mean, se = S.mean_and_se(r.arrays[metric])
            cells = [
                f"{mean[i]:.3g}" if r.meta["n_runs"] < 2 else f"{mean[i]:.3g} ± {se[i]:.2g}"
                for i in idx
            ]
            rows.append([f"{metric}, {label}", *cells])
    return (header, rows) if rows else None


#: The paper's claims on Figs. 5–6 that :func:`readings_section` checks: (claim, metric,
#: what supports it). ``"above"``: the first arm's interval above 0; ``"zero"``: an interval
#: that includes 0 (the arms end close together).
READING_CLAIMS: tuple[tuple[str, str, str], ...] = (
    ("PE on reaches more goals (success AUC)", "AUC (success)", "above"),
    ("the arms end close together (final success)", "final success", "zero"),
    ("PE on explores more (final entropy)", "final entropy", "above"),
)


def claim_word(iv: S.Interval | None, rule: str) -> str:
    """``"supports"``, ``"contradicts"`` or ``"undecided"`` for one paired difference
    (PE on − PE off) and the rule of :data:`READING_CLAIMS`; ``"n/a"`` without an interval."""
    if iv is None or not (np.isfinite(iv.lo) and np.isfinite(iv.hi)):
        return "n/a"
    sign = _sign(iv)
    if rule == "zero":
        return "supports" if sign == 0 else "contradicts"
    return "supports" if sign > 0 else "contradicts" if sign < 0 else "undecided"


def readings_section(cfgs: dict, loaded: dict, *, n_resamples: int, seed: int) -> list[str]:
    """The paper's Fig. 5–6 claims under each reading of the replication: one row per task and
    config with a ``"reading"`` (a short description of the reading it runs), the paired
    differences of its ``compare`` pair and, per claim of :data:`READING_CLAIMS`, whether the
    difference supports it. ``loaded``: ``{(config, task, arm): Results}``. Empty when no
    config with a reading has both arms of a task."""
    rows = []
    for name, cfg in cfgs.items():
        if "reading" not in cfg or "source" in cfg:
            continue
        have = {(t, a): r for (c, t, a), r in loaded.items() if c == name}
        for t, ivs in task_effects(cfg, have, n_resamples=n_resamples, seed=seed):
            runs = len(have[(t["task"], cfg["compare"][0][0])].arrays["success"])
            cells = [
                _fmt(ivs[m]) + (" *" if _sign(ivs[m]) else "") if m in ivs else "n/a"
                for _, m, _ in READING_CLAIMS
            ]
            words = [claim_word(ivs.get(m), rule) for _, m, rule in READING_CLAIMS]
            rows.append(
                [
                    t.get("label", t["task"]),
                    f"{cfg['reading']} (`{name}`)",
                    str(runs),
                    *cells,
                    *words,
                ]
            )
    if not rows:
        return []
    header = [
        "task",
        "reading (config)",
        "runs",
        *(f"Δ {m}" for _, m, _ in READING_CLAIMS),
        *(c for c, _, _ in READING_CLAIMS),
    ]
    return [
        "## The paper's MuJoCo claims under each reading",
        "",
        "Each row is one reading of the replication (how the go phase ends, how learning is "
        "paced) run as its own config; Δ = PE on − PE off, paired over the same seeds (mean, "
        "95% bootstrap interval; `*`: excludes 0). A claim is *supported* when the interval "
        "lies on its side of 0 (for the arms ending close together: when it includes 0), "
        "*contradicted* when it lies on the other side, else *undecided*.",
        "",
        *_table(header, rows),
        "",
    ]


def _paired(a: R.Results, b: R.Results) -> bool:
    keys = ("run_group", "run_rep")
    return all(k in a.arrays and k in b.arrays for k in keys) and all(
        np.array_equal(a.arrays[k], b.arrays[k]) for k in keys
    )


def diff_rows(
    pairs: list[tuple[str, R.Results, R.Results]], *, n_resamples: int, seed: int
) -> tuple[list[str], list[str]]:
    """Markdown header and rows of the differences ``mean(a) - mean(b)`` with their intervals."""
    ms = _columns([r for _, a, b in pairs for r in (a, b)])
    header = ["difference", *[f"Δ {n}" for n, _ in ms], "pairing", "verdict"]
    rows = []
    for label, a, b in pairs:
        paired = _paired(a, b)
        cells = [label]
        ivs: dict[str, S.Interval] = {}
        for name, fn in ms:
            if not (_has_inputs(name, a.arrays) and _has_inputs(name, b.arrays)):
                cells.append("n/a (not recorded)")
                continue
            va, vb = _finite(fn(a.arrays)), _finite(fn(b.arrays))
            if not (np.all(np.isfinite(va)) and np.all(np.isfinite(vb))):
                cells.append("n/a (non-finite)")
                continue
            iv = S.bootstrap_diff(
                va,
                vb,
                a.arrays.get("run_group") if paired else None,
                paired=paired,
                n_resamples=n_resamples,
                seed=seed,
            )
            mark = " *" if iv.lo > 0 or iv.hi < 0 else ""
            cells.append(_fmt(iv) + mark)
            ivs[name] = iv
        cells.append("paired (same seeds, layouts)" if paired else "independent")
        cells.append(verdict(label.split(" − ")[0], ivs))
        rows.append(cells)
    return header, rows


def verdict(first: str, ivs: dict[str, S.Interval]) -> str:
    """Plain words for a difference ``first − other``: per success metric, which arm is higher
    when the 95% interval excludes 0, else "no clear difference"."""
    parts = []
    for name, short in (("AUC (success)", "AUC"), ("final success", "final success")):
        iv = ivs.get(name)
        if iv is None:
            continue
        word = (
            f"{first} higher"
            if iv.lo > 0
            else f"{first} lower"
            if iv.hi < 0
            else "no clear difference"
        )
        parts.append(f"{short}: {word}")
    return "; ".join(parts) if parts else "n/a"


def stale_notes(
    name: str, task: str, cfgs: dict, have: dict, arm_labels: dict[str, str]
) -> list[str]:
    """A note per arm of ``task`` whose results are of another spec (:func:`stale_fields`),
    naming the override fields that differ (results vs config)."""
    stale = stale_fields(name, task, cfgs, have)
    notes = []
    for arm_name, label in arm_labels.items():
        if arm_name not in stale:
            continue
        fields = stale[arm_name]
        what = (
            ", ".join(f"`{k}` {w!r} (results) vs {c!r} (config)" for k, (w, c) in fields.items())
            if fields
            else "the runs or seeds differ"
        )
        notes.append(
            f"**Note:** {label}'s results were computed for another spec than the config's "
            f"current one ({what}); rerun the sweep to update them."
        )
    return [*notes, ""] if notes else []


def missing_arms(
    results_dir: str | os.PathLike, cfgs: dict, loaded: dict, problems: dict[Path, str]
) -> dict[str, list[str]]:
    """``{config: [one line per arm it lacks]}`` for every config that owns runs and has
    results, or an unreadable results file, under ``results_dir``: the arms of its tasks with
    no readable results (:func:`experiments.specs.why_missing` says why)."""
    out: dict[str, list[str]] = {}
    for name, cfg in cfgs.items():
        if "source" in cfg:
            continue
        have = {(t, a) for (c, t, a) in loaded if c == name}
        lines = [
            f"{arm_labels(name, cfgs, t, a)}: {why_missing(results_dir, name, t, a, problems)}"
            for t, a in figure_arms(name, cfgs)
            if (t, a) not in have
        ]
        if not have:  # a config not run at all is not reported, unless a file is unreadable
            lines = [line for line in lines if "unreadable" in line]
        if lines:
            out[name] = lines
    return out


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def build_report(
    results_dir: str | os.PathLike,
    cfgs: dict,
    *,
    n_resamples: int = S.DEFAULT_RESAMPLES,
    seed: int = S.DEFAULT_SEED,
) -> str:
    """The text of REPORT.md for the results under ``results_dir``."""
    results_dir = Path(results_dir)
    problems: dict[Path, str] = {}
    loaded = R.load_dir(results_dir, problems)
    missing = missing_arms(results_dir, cfgs, loaded, problems)
    lines = _preamble(results_dir, loaded, missing, n_resamples=n_resamples, seed=seed)
    shown: list[R.Results] = []
    for name, cfg in cfgs.items():
        if "source" in cfg:
            continue
        have = {(t, a): r for (c, t, a), r in loaded.items() if c == name}
        if not have:
            continue
        lines += _config_header(name, cfg, cfgs, missing)
        if cfg["plot"]["kind"] == "effect_vs_size":
            lines += effect_section(name, cfgs, have, n_resamples=n_resamples, seed=seed)
        labels = {a["name"]: a.get("label", a["name"]) for a in cfg["arms"]}
        for t in cfg["tasks"]:
            arms = [(labels[a], have[(t["task"], a)]) for a in labels if (t["task"], a) in have]
            if arms:
                lines += _task_section(name, t, cfgs, have, labels, arms, n_resamples, seed)
                shown += [r for _, r in arms]
    lines += readings_section(cfgs, loaded, n_resamples=n_resamples, seed=seed)
    return "\n".join(lines + _provenance(shown, results_dir))


def _preamble(
    results_dir: Path, loaded: dict, missing: dict[str, list[str]], *, n_resamples: int, seed: int
) -> list[str]:
    """The report's title, the arms it lacks, and what its numbers are."""
    lines = [
        "# pe_jax sweep report",
        "",
        f"Generated by `python -m experiments.report` from the results files in "
        f"`{results_dir}` ({len(loaded)} arms). Do not edit: it is rewritten by `make sweep`.",
        "",
    ]
    if missing:
        n_missing = sum(len(v) for v in missing.values())
        lines += [
            f"**Incomplete: {n_missing} arm(s) missing or unreadable**; the sections below "
            "lack them (rerun the sweep to compute them):",
            "",
            *(f"- {name}: {line}" for name, arm_lines in missing.items() for line in arm_lines),
            "",
        ]
    lines += [
        "Every number is the mean over runs (seeds × grid points such as ε or layouts) with its "
        f"95% percentile-bootstrap interval in brackets ({n_resamples} resamples of the runs, "
        f"stratified by grid point unless a grid point has a single run, NumPy seed {seed}; "
        "none for a single run). "
        "*final* = at the last evaluation; "
        "*AUC* = trapezoid area under the success curve over env steps divided by the "
        "env-step range (1 = solved from the first evaluation on); *coverage* = cells (bins) "
        "visited; *entropy* = −Σ p log p of the visit counts (nats). Differences are "
        "resampled paired (same run indices for both arms) when both arms ran the same runs "
        "(seeds and layouts), else each arm independently (the pairing column says which); "
        "`*` marks an interval that excludes 0.",
        "",
    ]
    if any(r.meta.get("spec", {}).get("smoke") for r in loaded.values()):
        lines += [
            "**Smoke budgets** (tiny budgets for CI): these numbers say nothing about the paper's "
            "claims.",
            "",
        ]
    return lines


def _config_header(name: str, cfg: dict, cfgs: dict, missing: dict[str, list[str]]) -> list[str]:
    """A config's section heading, description, the figures drawn from it, its missing arms."""
    lines = [f"## {name}: {cfg.get('title', name)}", ""]
    if cfg.get("description"):
        lines += [cfg["description"], ""]
    drawn_by = [n for n, c in cfgs.items() if c.get("source") == name]
    if drawn_by:
        lines += [f"Its runs are also drawn in: {', '.join(drawn_by)}.", ""]
    if name in missing:
        lines += [f"**Missing here:** {'; '.join(missing[name])}.", ""]
    return lines


def _task_section(
    name: str,
    t: dict,
    cfgs: dict,
    have: dict,
    labels: dict[str, str],
    arms: list[tuple[str, R.Results]],
    n_resamples: int,
    seed: int,
) -> list[str]:
    """One task of a config: its size, the arms' table, the curves, stale notes, the
    differences its config compares."""
    lines = [f"### {t.get('label', t['task'])} (`{t['task']}`)", ""]
    sizes = [
        (r.meta["n_runs"], r.meta["num_evals"], int(np.max(r.arrays["env_steps"][:, -1])))
        for _, r in arms
    ]
    if len(set(sizes)) == 1:
        n, k, steps = sizes[0]
        lines += [f"{n} runs per arm, {k} evaluations, {steps:,} env steps per run.", ""]
    else:  # arms of other seeds or budgets: each its own
        each = [
            f"{label}: {n} runs, {k} evaluations, {steps:,} env steps per run"
            for (label, _), (n, k, steps) in zip(arms, sizes, strict=True)
        ]
        lines += ["; ".join(each) + ".", ""]
    header, rows = task_table(arms, n_resamples=n_resamples, seed=seed)
    lines += _table(header, rows) + [""]
    curves = curve_table(arms, curve_metrics(name, cfgs))
    if curves is not None:
        lines += [
            "The curves at a few evaluations (mean over runs ± standard error, the "
            "figures' bands; columns: env steps):",
            "",
            *_table(*curves),
            "",
        ]
    lines += stale_notes(name, t["task"], cfgs, have, labels)
    pairs = []
    for a, b in cfgs[name].get("compare", []):
        if (t["task"], a) in have and (t["task"], b) in have:
            label = f"{labels[a]} − {labels[b]}"
            pairs.append((label, have[(t["task"], a)], have[(t["task"], b)]))
    if pairs:
        header, rows = diff_rows(pairs, n_resamples=n_resamples, seed=seed)
        lines += _table(header, rows) + [""]
    return lines


#: One line per sweep call on a results folder (not per worker): ``<out>/sweep_calls.jsonl``,
#: written by :func:`experiments.sweep.record_call`.
CALLS_FILE = "sweep_calls.jsonl"


def sweep_calls(results_dir: str | os.PathLike) -> list[dict]:
    """The sweep calls recorded on ``results_dir`` (:data:`CALLS_FILE`, one JSON object a
    line, written by :func:`experiments.sweep.record_call`); unreadable lines are left out."""
    path = Path(results_dir) / CALLS_FILE
    calls = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                call = json.loads(line)
                float(call["wall_s"])
            except (ValueError, KeyError, TypeError):
                continue
            calls.append(call)
    return calls


def _provenance(shown: Sequence[R.Results], results_dir: str | os.PathLike) -> list[str]:
    """The machines and commits of the arms in the report, their total wall time and that of
    the sweep calls that made them (:func:`sweep_calls`)."""
    total_wall = 0.0
    machines: dict[str, set[str]] = {}
    for r in shown:
        total_wall += float(r.meta.get("wall_time_s", 0.0))
        for part in r.meta.get("parts") or [r.meta]:  # every part of an arm run in parts
            dev = R.describe_device(part.get("device", {}))
            git = part.get("git", {})
            commit = git.get("commit", "?")[:10]
            if git.get("dirty"):  # the code differed from the commit: its digest names it
                commit += f" (dirty, source {git['source']})" if git.get("source") else " (dirty)"
            machines.setdefault(dev, set()).add(commit)
    lines = ["## Machines and provenance", ""]
    for dev, commits in sorted(machines.items()):
        lines.append(f"- {dev}; git commit(s) {', '.join(sorted(commits))}")
    return lines + [
        "",
        f"Total wall time of the arms: {_fmt_wall(total_wall)} (an arm's wall time includes "
        "the compilation of its program when no earlier arm of the same run compiled it).",
        *_calls_line(sweep_calls(results_dir)),
        "Every results file also carries its full configs, package versions, device and "
        "timestamps (`experiments.results.load(path).meta`).",
        "",
    ]


def _calls_line(calls: Sequence[dict]) -> list[str]:
    """The report's line on the sweep calls: their number and summed wall time."""
    if not calls:
        return []
    wall = sum(float(c["wall_s"]) for c in calls)
    workers = sorted({str(c.get("workers")) for c in calls})
    machines = sorted({_machine(c["machine"]) for c in calls if isinstance(c.get("machine"), dict)})
    on = f"; on {'; '.join(machines)}" if machines else ""
    return [
        f"Wall time of the sweep calls on this folder: {_fmt_wall(wall)} in {len(calls)} "
        f"call(s) (workers: {', '.join(workers)}{on}; arms that ran side by side count once; "
        "`sweep_calls.jsonl`)."
    ]


def _machine(m: dict) -> str:
    """A sweep call's machine in words: its GPUs (counted by name), else none, and its CPUs."""
    gpus = m.get("gpus") or []
    names = [f"{gpus.count(g)}× {g}" for g in dict.fromkeys(gpus)]
    cpu = f"{m.get('cpu', '?')}, {m.get('cpu_count', '?')} CPUs"
    return f"{', '.join(names)} with {cpu}" if names else cpu


def write_report(
    results_dir: str | os.PathLike,
    cfgs: dict,
    *,
    force: bool = False,
    log: Callable[[str], None] = print,
    **kw,
) -> Path | None:
    """Write ``<results_dir>/REPORT.md`` if missing or older than a results file or the record
    of the sweep calls (``sweep_calls.jsonl``, whose wall times it sums); its path.

    Returns ``None`` (and writes nothing) when there are no results or it is up to date.
    """
    results_dir = Path(results_dir)
    path = results_dir / "REPORT.md"
    sources = list(results_dir.glob("*/*.npz"))
    if not sources:
        log(f"[report] no results under {results_dir}")
        return None
    calls = results_dir / CALLS_FILE
    newest = max(p.stat().st_mtime for p in [*sources, calls] if p.is_file())
    if not force and path.exists() and path.stat().st_mtime >= newest:
        log(f"[report] {path}: up to date")
        return None
    text = build_report(results_dir, cfgs, **kw)
    tmp = path.with_name(".REPORT.md.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    log(f"[report] wrote {path}")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m experiments.report``: rewrite REPORT.md from the results files.

    Returns 0, or 1 (:data:`experiments.plot.EXIT_MISSING`) when there are no readable results
    (nothing is written) or, without ``--partial``, when some arm is missing or unreadable (the
    report is written and says which)."""
    p = argparse.ArgumentParser(
        prog="python -m experiments.report",
        description="Write <results>/REPORT.md from the results files alone: per task and arm "
        "the final success, AUC, coverage and entropy with 95% bootstrap intervals, the curves "
        "at a few evaluations, and the differences the configs compare.",
    )
    p.add_argument("--results", type=Path, default=Path("results"), help="results folder")
    p.add_argument(
        "--resamples",
        type=int,
        default=S.DEFAULT_RESAMPLES,
        metavar="N",
        help=f"bootstrap resamples per interval (default {S.DEFAULT_RESAMPLES})",
    )
    p.add_argument(
        "--partial",
        action="store_true",
        help="report what there is and exit 0 when some arms are missing or unreadable",
    )
    p.add_argument("--configs", type=Path, default=CONFIG_DIR, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.resamples < 1:
        p.error("--resamples must be >= 1")
    if not args.results.is_dir():  # a typo would otherwise write an empty report and exit 0
        p.error(f"--results {args.results}: no such folder")
    cfgs = load_configs(args.configs)
    problems: dict[Path, str] = {}
    loaded = R.load_dir(args.results, problems)
    missing = missing_arms(args.results, cfgs, loaded, problems)
    for name, lines in missing.items():
        for line in lines:
            _stderr(f"[report] WARNING: {name}: missing {line}")
    if not loaded:
        _stderr(
            f"[report] error: no readable results under {args.results}, no report written "
            "(run `python -m experiments.sweep` first)"
        )
        return EXIT_MISSING
    write_report(args.results, cfgs, force=True, n_resamples=args.resamples)
    if missing and not args.partial:
        n = sum(len(v) for v in missing.values())
        _stderr(
            f"[report] error: the report lacks {n} arm(s) (listed above and in it); "
            "`--partial` accepts that and exits 0"
        )
        return EXIT_MISSING
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
