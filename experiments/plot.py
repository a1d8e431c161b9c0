"""Draw the paper's figures from the results files alone.

Usage::

    python -m experiments.plot [--results DIR] [--out DIR] [--only fig3,...] [--partial]

For every figure config in ``experiments/configs/`` (the figure's definition: panels, metric,
arms and colours) this reads the matching results files under ``--results`` (default
``results/``) and writes ``<out>/<figure>.png`` and ``<out>/<figure>.pdf`` (default
``figures/``). Nothing is recomputed and no JAX code runs.

A figure that lacks some of its arms (no results file, an unreadable one, a run not
finished) is drawn with the arms there are, names the missing ones in red below its panels
and on stderr, and the exit status is 1; with ``--partial`` it is 0. No figure to draw at all
(an empty results folder) is exit status 1 too.

``--partial`` previews a sweep that is still running: the curves figures also show the arms
that have only a checkpoint so far, or are being redone for a new spec over an old results file
(``<config>/<task>__<arm>.npz.ckpt``, see
:mod:`experiments.checkpoint`), up to their last checkpointed evaluation and labelled
``k/n evals``, and the arms run in parts (``--shard``) of which only some parts are done, with
the runs of those parts, labelled ``k/P parts``; they are written to ``figures/partial/`` by
default, never over the figures of finished results.

Figure kinds:

* ``curves``: one panel per task (three per row), the metric (``success``, ``entropy``, ...)
  against env steps, one line per arm (PE on blue, PE off orange), the mean over runs with a
  band of ± one standard error. FourRooms runs over ε are pooled, so the curve is the average
  over ε.
* ``traces_heatmaps``: Fig. 4, a 2 × ``n_arms`` grid: on top one recorded episode per arm on the
  board (go phase solid, post-exploration dashed, the episode's goal a green square, the start
  a triangle), below the per-cell visit counts accumulated up to the evaluation point nearest
  ``at_steps`` env steps (mean over the selected runs, log colour scale, walls grey).
* ``effect_vs_size``: four panels (Δ AUC, Δ final success, Δ final coverage, Δ final
  entropy), each the paired difference of the config's first ``compare`` pair per task with
  its 95% bootstrap interval, the tasks ordered by their ``bottlenecks`` then ``cells`` (task
  entry fields; :func:`experiments.report.task_effects`).
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from experiments import checkpoint as C
from experiments import results as R
from experiments.specs import (
    CONFIG_DIR,
    arm_labels,
    figure_arms,
    load_configs,
    run_config_of,
    stale_fields,
    why_missing,
)
from experiments.stats import mean_and_se

FORMATS = ("png", "pdf")
#: Exit status of ``python -m experiments.plot`` / ``report`` when results are missing or
#: unreadable (without ``--partial``), or when there is nothing to draw.
EXIT_MISSING = 1
DEFAULT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _stderr(line: str) -> None:
    """Print a warning line to stderr."""
    print(line, file=sys.stderr, flush=True)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_paths(names: Sequence[str], out: str | os.PathLike = "figures") -> list[Path]:
    """The files :func:`draw_figures` writes for figures ``names`` (PNG and PDF each)."""
    return [Path(out) / f"{n}.{ext}" for n in names for ext in FORMATS]


def _arm_styles(run_cfg: dict) -> dict[str, dict]:
    styles = {}
    for i, a in enumerate(run_cfg["arms"]):
        styles[a["name"]] = {
            "label": a.get("label", a["name"]),
            "color": a.get("color", DEFAULT_COLORS[i % len(DEFAULT_COLORS)]),
        }
    return styles


def _results_for(name: str, cfgs: dict, loaded: dict) -> dict[tuple[str, str], R.Results]:
    """``{(task, arm): Results}`` of the config that owns figure ``name``'s runs."""
    owner = run_config_of(name, cfgs)["name"]
    return {(t, a): res for (c, t, a), res in loaded.items() if c == owner}


def load_partial(results_dir: str | os.PathLike) -> dict[tuple[str, str, str], R.Results]:
    """The metrics so far of every checkpointed (unfinished) arm under ``results_dir``.

    Returns ``{(config, task, arm): Results}`` with ``arrays`` the per-evaluation metrics of
    the checkpoint, ``(n_runs, done, ...)``, and ``meta`` ``{"spec": {config, task, arm},
    "partial": [done, num_evals], "n_runs": n_runs, "spec_hash": the spec hash in the
    checkpoint's identity (None if absent)}``; config, task and arm come from the
    sweep's file naming, ``<config>/<task>__<arm>.npz.ckpt``. Unreadable checkpoints and the
    per-host checkpoints of a multi-host sweep are skipped.
    """
    out = {}
    for p in sorted(Path(results_dir).glob(f"*/*__*.npz{C.SUFFIX}")):
        stem = p.name[: -len(".npz" + C.SUFFIX)]
        if R._HOST_RE.match(stem):  # a host's part of a multi-host arm
            continue
        task, arm = stem.split("__", 1)
        try:
            with C.open_checkpoint(p) as ck:
                done, total = int(ck.meta["done"]), int(ck.meta["num_evals"])
                spec_hash = (ck.meta.get("identity") or {}).get("spec_hash")
                names = list(ck.meta["metrics"])
                arrays = {n: np.asarray(ck.get(f"metric_{j}")) for j, n in enumerate(names)}
        except (C.Invalid, KeyError, TypeError, ValueError):
            continue
        if "env_steps" not in arrays or done < 1:
            continue
        n_runs = int(arrays["env_steps"].shape[0])
        meta = {
            "spec": {"config": p.parent.name, "task": task, "arm": arm},
            "partial": [done, total],
            "n_runs": n_runs,
            "spec_hash": spec_hash,
        }
        out[(p.parent.name, task, arm)] = R.Results(arrays=arrays, meta=meta, path=p)
    return out


def _curve_label(style: dict, r: R.Results, n: int) -> str:
    """Legend entry of one arm: ``PE on (n=10)``, ``PE on (n=10, 15/50 evals)`` if partial,
    ``PE off (n=10, other spec: replay)`` if its results are of another spec than the
    config's (:func:`mark_stale`)."""
    part = r.meta.get("partial")
    extra = f", {part[0]}/{part[1]} evals" if part else ""
    parts = r.meta.get("partial_parts")
    extra += f", {parts[0]}/{parts[1]} parts" if parts else ""
    stale = r.meta.get("stale")
    if stale is not None:
        extra += f", other spec: {', '.join(stale)}" if stale else ", other runs or seeds"
    return f"{style['label']} (n={n}{extra})"


def mark_stale(
    name: str, cfgs: dict, res: dict[tuple[str, str], R.Results], log: Callable[[str], None]
) -> dict[tuple[str, str], R.Results]:
    """``res`` with ``meta["stale"]`` (the differing override fields) set on every finished
    arm whose results were computed for another spec than its config's current one
    (:func:`experiments.specs.stale_fields`), each logged: a figure must not pass such
    results off as the config's."""
    owner = run_config_of(name, cfgs)["name"]
    out = dict(res)
    for task in sorted({t for t, _ in res}):
        for arm, fields in stale_fields(owner, task, cfgs, res).items():
            r = res[(task, arm)]
            if r.meta.get("partial"):
                continue
            out[(task, arm)] = r._replace(meta={**r.meta, "stale": sorted(fields)})
            what = (
                f"fields not the config's: {', '.join(sorted(fields))}"
                if fields
                else "its runs or seeds are not the config's"
            )
            log(
                f"[figure] {name}: {task}/{arm} is drawn from results of another spec "
                f"({what}); rerun the sweep to update them"
            )
    return out


# --------------------------------------------------------------------------------------------
# Curves (Fig. 3, 5, 6 and the adaptive figure)
# --------------------------------------------------------------------------------------------


def draw_curves(
    cfg: dict, run_cfg: dict, res: dict, out: Path, notes: Sequence[str] = ()
) -> list[Path]:
    """One panel per task: ``cfg["plot"]["metric"]`` vs env steps, mean ± SE per arm."""
    plt = _plt()
    metric = cfg["plot"].get("metric", "success")
    tasks = [t for t in run_cfg["tasks"] if any(k[0] == t["task"] for k in res)]
    if not tasks:
        return []
    styles = _arm_styles(run_cfg)
    n = len(tasks)
    ncols = n if n <= 3 else 3
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.4 * nrows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, t in zip(axes.flat, tasks):
        smoke = False
        for arm in [a["name"] for a in run_cfg["arms"]]:
            r = res.get((t["task"], arm))
            if r is None or metric not in r.arrays:
                continue
            smoke |= bool(r.meta.get("spec", {}).get("smoke"))
            y = np.asarray(r.arrays[metric], np.float64)
            x = np.asarray(r.arrays["env_steps"], np.float64).mean(axis=0)
            m, se = mean_and_se(y)
            st = styles[arm]
            ax.plot(x, m, color=st["color"], label=_curve_label(st, r, y.shape[0]), lw=1.6)
            ax.fill_between(x, m - se, m + se, color=st["color"], alpha=0.25, lw=0)
        ax.set_title(t.get("label", t["task"]) + (" [smoke]" if smoke else ""))
        ax.set_xlabel("env steps")
        ax.set_ylabel(cfg["plot"].get("ylabel", metric))
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    caption = (
        "Lines: mean over the n runs of each arm (n in the legend); shaded bands: ± one "
        "standard error of that mean (sample standard deviation / √n)."
    )
    _title(fig, cfg, width_in=4.2 * ncols, notes=notes, caption=caption)
    return _save(fig, out, cfg["name"])


# --------------------------------------------------------------------------------------------
# Traces and heat maps (Fig. 4)
# --------------------------------------------------------------------------------------------


def _selected_runs(r: R.Results, select: dict) -> np.ndarray:
    """Indices of the runs whose grid point matches ``select`` (all runs if none match)."""
    grid = r.meta.get("grid") or [{}] * int(r.meta["n_runs"])
    idx = [
        i
        for i, g in enumerate(grid)
        if all(k in g and np.isclose(float(g[k]), float(v)) for k, v in select.items())
    ]
    return np.asarray(idx if idx else range(len(grid)), dtype=int)


def nearest_eval(env_steps: np.ndarray, at_steps: float) -> int:
    """Index of the evaluation point whose mean env-step count is nearest ``at_steps``
    (``inf``: the last)."""
    x = np.asarray(env_steps, np.float64)
    x = x.mean(axis=0) if x.ndim == 2 else x
    if at_steps == np.inf:  # |x - inf| is inf everywhere: argmin would give the first
        return x.size - 1
    return int(np.argmin(np.abs(x - at_steps)))


def pick_trace(r: R.Results, runs: np.ndarray, k: int) -> int | None:
    """The run whose recorded episode at eval ``k`` is shown (a fixed, data-only rule).

    With post-exploration steps in some selected run: the run whose post-exploration visited
    the most distinct cells (the first on ties), which shows what post-exploration does.
    Otherwise the first selected run whose episode reached its goal, else the first run.
    """
    if "trace_pos" not in r.arrays or "trace_phase" not in r.arrays:
        return None
    phase = r.arrays["trace_phase"][:, k]  # (n_runs, L)
    pos = r.arrays["trace_pos"][:, k]  # (n_runs, L, 2)
    pe_cells = [len({tuple(c) for c in pos[i][phase[i] == 2]}) for i in runs]
    if max(pe_cells) > 0:
        return int(runs[int(np.argmax(pe_cells))])
    if "trace_reached" in r.arrays:
        for i in runs:
            if r.arrays["trace_reached"][i, k]:
                return int(i)
    elif "trace_goal" in r.arrays:
        goal = r.arrays["trace_goal"][:, k]
        for i in runs:
            valid = phase[i] > 0
            if valid.any() and np.array_equal(pos[i][valid][-1], goal[i]):
                return int(i)
    return int(runs[0])


def _board_image(ax, r: R.Results, shape: tuple[int, int]) -> None:
    walls = r.arrays.get("board_walls")
    lava = r.arrays.get("board_lava")
    img = np.ones((*shape, 3))
    if lava is not None:
        img[lava.astype(bool)] = (1.0, 0.55, 0.2)
    if walls is not None:
        img[walls.astype(bool)] = (0.35, 0.35, 0.35)
    ax.imshow(img, origin="upper", interpolation="nearest")


def _grid_shape(r: R.Results) -> tuple[int, int]:
    if "board_walls" in r.arrays:
        return tuple(r.arrays["board_walls"].shape)
    n = r.arrays["visit_counts"].shape[-1] if "visit_counts" in r.arrays else 0
    side = int(round(np.sqrt(n)))
    return (side, side)


def _style_board(ax, shape):
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlim(-0.5, shape[1] - 0.5)
    ax.set_ylim(shape[0] - 0.5, -0.5)


def _draw_trace(ax, r: R.Results, i: int | None, k: int, shape: tuple[int, int]) -> None:
    """Run ``i``'s recorded episode at evaluation ``k`` on the board: go phase solid,
    post-exploration dashed with dots, the goal a green square, the start a triangle."""
    from matplotlib.patches import Rectangle

    _board_image(ax, r, shape)
    if i is None:
        return
    pos = r.arrays["trace_pos"][i, k]  # (L, 2) (x, y)
    phase = r.arrays["trace_phase"][i, k]  # (L,) 0 pad, 1 go, 2 post-explore
    if "trace_goal" in r.arrays:
        gx, gy = r.arrays["trace_goal"][i, k]
        ax.add_patch(Rectangle((gx - 0.5, gy - 0.5), 1, 1, color="tab:green", alpha=0.9))
    go = np.flatnonzero(phase == 1)
    pe = np.flatnonzero(phase == 2)
    if go.size:
        seg = pos[go]
        ax.plot(seg[:, 0], seg[:, 1], "-", color="tab:blue", lw=1.8, label="go")
        ax.plot(seg[0, 0], seg[0, 1], "^", color="black", ms=7, label="start")
    if pe.size:
        seg = pos[np.concatenate([go[-1:], pe]) if go.size else pe]
        ax.plot(seg[:, 0], seg[:, 1], "--o", color="tab:red", lw=1.8, ms=3,
                label=f"post-explore ({pe.size} steps)")  # fmt: skip
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=3)


def _draw_visits(fig, ax, r: R.Results, runs: np.ndarray, k: int, shape: tuple[int, int]) -> None:
    """The per-cell visit counts up to evaluation ``k``, mean over ``runs``, on a log colour
    scale over the board (walls grey)."""
    from matplotlib import colors

    if "visit_counts" not in r.arrays:
        return
    counts = r.arrays["visit_counts"][runs, k].astype(np.float64).mean(axis=0)
    counts = counts.reshape(shape)  # cell index y * W + x
    walls = r.arrays.get("board_walls")
    masked = np.ma.masked_where(
        (counts <= 0) | (walls.astype(bool) if walls is not None else False), counts
    )
    _board_image(ax, r, shape)
    vmax = max(float(counts.max()), 1.0)
    im = ax.imshow(
        masked,
        origin="upper",
        cmap="viridis",
        norm=colors.LogNorm(vmin=min(1.0, vmax), vmax=vmax),
        interpolation="nearest",
    )
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="visits")


def draw_traces_heatmaps(
    cfg: dict, run_cfg: dict, res: dict, out: Path, notes: Sequence[str] = ()
) -> list[Path]:
    """Fig. 4: a trace per arm (top row) and the visit heat map near ``at_steps`` (bottom)."""
    plt = _plt()
    spec = cfg["plot"]
    task = spec["task"]
    arms = [a for a in cfg.get("arms", run_cfg["arms"]) if (task, a["name"]) in res]
    if not arms:
        return []
    fig, axes = plt.subplots(2, len(arms), figsize=(3.6 * len(arms), 7.0), squeeze=False)
    letters = "abcdefgh"
    shown: list[int] = []  # env steps of the evaluation drawn, per arm
    smoke = False
    for j, a in enumerate(arms):
        r = res[(task, a["name"])]
        label = a.get("label", a["name"])
        shape = _grid_shape(r)
        runs = _selected_runs(r, spec.get("select", {}))
        k = nearest_eval(r.arrays["env_steps"][runs], spec.get("at_steps", np.inf))
        steps = int(np.round(r.arrays["env_steps"][runs, k].mean()))
        shown.append(steps)
        smoke |= bool(r.meta.get("spec", {}).get("smoke"))
        ax = axes[0, j]
        _draw_trace(ax, r, pick_trace(r, runs, k), k, shape)
        ax.set_title(f"({letters[j]}) trace, {label} (≈{steps:,} steps)", fontsize=9)
        _style_board(ax, shape)
        ax = axes[1, j]
        _draw_visits(fig, ax, r, runs, k, shape)
        ax.set_title(
            f"({letters[len(arms) + j]}) visits, {label}, {steps:,} steps (mean of {len(runs)})",
            fontsize=9,
        )
        _style_board(ax, shape)
    title = cfg.get("title", cfg["name"]).replace("{at_steps}", steps_text(float(np.mean(shown))))
    cfg = {**cfg, "title": title + (" [smoke budget]" if smoke else "")}
    _title(fig, cfg, width_in=3.6 * len(arms), notes=notes)
    return _save(fig, out, cfg["name"])


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------

# --------------------------------------------------------------------------------------------
# The effect of an arm against the task size (bottlenecks)
# --------------------------------------------------------------------------------------------


def draw_effect_vs_size(
    cfg: dict, run_cfg: dict, res: dict, out: Path, notes: Sequence[str] = ()
) -> list[Path]:
    """One panel per metric of :data:`experiments.report.EFFECT_METRICS`: the paired
    difference of the config's first ``compare`` pair (PE on − PE off) per task, with its 95%
    bootstrap interval, the tasks ordered by bottlenecks then reachable cells."""
    from experiments import report

    plt = _plt()
    effects = report.task_effects(run_cfg, res)
    if not effects:
        return []
    effects = sorted(effects, key=lambda e: (e[0].get("bottlenecks", 0), e[0].get("cells", 0)))
    labels = {a["name"]: a.get("label", a["name"]) for a in run_cfg["arms"]}
    first, second = (labels[x] for x in run_cfg["compare"][0])
    smoke = any(bool(r.meta.get("spec", {}).get("smoke")) for r in res.values())
    n = len(effects)
    x = np.arange(n)
    ticks = [
        textwrap.fill(t.get("label", t["task"]), 15, break_long_words=False)
        + f"\nb={t.get('bottlenecks', '?')}, {t.get('cells', '?')} cells"
        for t, _ in effects
    ]
    width = max(8.0, 1.25 * n + 1.5)
    fig, axes = plt.subplots(4, 1, figsize=(width, 10.5), squeeze=False, sharex=True)
    colors = ["tab:green" if "MultiRoom" in t["task"] else "tab:blue" for t, _ in effects]
    for ax, metric in zip(axes.flat, report.EFFECT_METRICS):
        for i, (_, ivs) in enumerate(effects):
            iv = ivs.get(metric)
            if iv is None:
                continue
            lo, hi = (iv.lo, iv.hi) if np.isfinite(iv.lo) else (iv.mean, iv.mean)
            ax.errorbar(
                x[i],
                iv.mean,
                yerr=[[iv.mean - lo], [hi - iv.mean]],
                fmt="o",
                color=colors[i],
                capsize=4,
                lw=1.4,
            )
        ax.axhline(0.0, color="black", lw=0.8)
        ax.set_xticks(x, ticks, fontsize=8)
        ax.tick_params(axis="x", labelbottom=ax is axes.flat[-1])
        ax.set_xlim(-0.6, n - 0.4)
        ax.set_ylabel(f"Δ {metric}", fontsize=9)
        ax.set_title(f"{first} − {second}: {metric}" + (" [smoke]" if smoke else ""), fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    spec = run_cfg["plot"]
    caption = (
        f"Points: mean over runs of the paired difference {first} − {second} (same seeds and "
        "boards); bars: 95% percentile-bootstrap interval over runs. b = bottlenecks ("
        + spec.get("bottlenecks", "doors or wall gaps on the way across the board")
        + "), cells = "
        + spec.get("cells", "reachable cells")
        + ("; MultiRoom green." if any("MultiRoom" in t["task"] for t, _ in effects) else ".")
    )
    _title(fig, cfg, width_in=width, notes=notes, caption=caption)
    return _save(fig, out, cfg["name"])


DRAWERS: dict[str, Callable] = {
    "curves": draw_curves,
    "traces_heatmaps": draw_traces_heatmaps,
    "effect_vs_size": draw_effect_vs_size,
}


def steps_text(steps: float) -> str:
    """``200000`` -> ``200k``, ``3090`` -> ``3.09k``, ``1.2e6`` -> ``1.2M`` (3 significant
    figures): the budget a title states."""
    for scale, unit in ((1e6, "M"), (1e3, "k")):
        if steps >= scale:
            return f"{steps / scale:.3g}{unit}"
    return f"{steps:.3g}"


def _title(fig, cfg: dict, width_in: float, notes: Sequence[str] = (), caption: str = "") -> None:
    """The config's title above the panels, wrapped to the figure width; below them the
    ``caption`` (what the lines and bands are) and, in red, ``notes`` (e.g. the arms the
    figure lacks); then tight layout. ``{at_steps}`` in a title is a budget the drawer fills
    in (see :func:`draw_traces_heatmaps`)."""
    width = max(30, int(width_in * 11))
    text = textwrap.fill(cfg.get("title", cfg["name"]), width=width)
    fig.suptitle(text, fontsize=10)

    def wrap(lines: Sequence[str]) -> str:
        opts = {"break_long_words": False, "break_on_hyphens": False}
        return "\n".join(textwrap.fill(n, int(width * 1.2), **opts) for n in lines)

    y, n_lines = 0.005, 0
    for lines, color in ((notes, "tab:red"), ([caption] if caption else [], "black")):
        if not lines:
            continue
        block = wrap(lines)
        fig.text(0.01, y, block, color=color, fontsize=8, ha="left", va="bottom")
        n_lines += block.count("\n") + 1
        y += (block.count("\n") + 1) * 0.16 / fig.get_figheight()
    bottom = min(0.4, y + 0.02 * (n_lines > 0))
    fig.tight_layout(rect=(0, bottom if n_lines else 0.0, 1, 1))  # room for title and notes


def _save(fig, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in FORMATS:
        p = out / f"{name}.{ext}"
        tmp = out / f".{name}.tmp.{ext}"
        fig.savefig(tmp, dpi=150, format=ext)
        os.replace(tmp, p)
        paths.append(p)
    _plt().close(fig)
    return paths


def _up_to_date(targets: list[Path], sources: list[Path]) -> bool:
    if not all(p.exists() for p in targets):
        return False
    newest = max((s.stat().st_mtime for s in sources), default=0.0)
    return min(p.stat().st_mtime for p in targets) >= newest


def draw_figures(
    results_dir: str | os.PathLike,
    out: str | os.PathLike,
    names: Sequence[str],
    cfgs: dict,
    *,
    force: bool = False,
    partial: bool = False,
    log: Callable[[str], None] = print,
    warn: Callable[[str], None] = _stderr,
    missing: dict[str, list[str]] | None = None,
) -> dict[str, list[Path]]:
    """Draw figures ``names`` from the results under ``results_dir`` into ``out``.

    A figure is redrawn only when one of its files is missing or older than a results file it
    shows, when it shows results of another spec than its config's (:func:`mark_stale`), or
    with ``force``. Figures without any results are skipped with a message.
    With ``partial``, the curves figures also show checkpointed arms that have no results file
    yet, or whose results file is of another spec than the checkpoint (the arm is being redone)
    (:func:`load_partial`; always redrawn). Returns ``{name: written paths}`` (empty list
    when skipped or up to date).

    A figure that lacks some of its arms (:func:`experiments.specs.figure_arms`: no results
    file, an unreadable one, or a run not finished) is drawn with what there is and names the
    missing arms in red below its panels and in a warning (``warn``, stderr by default);
    ``missing`` (when given) receives ``{name: [one line per missing arm]}`` for every such
    figure, skipped ones included. No results or checkpoint file is changed.
    """
    results_dir, out = Path(results_dir), Path(out)
    problems: dict[Path, str] = {}
    loaded = R.load_dir(results_dir, problems)
    partials = {}
    if partial:
        found = {**R.load_incomplete_parts(results_dir), **load_partial(results_dir)}
        partials = {
            k: v
            for k, v in found.items()
            if k not in loaded or v.meta["spec_hash"] not in (None, loaded[k].meta.get("spec_hash"))
        }
        force = True
    written: dict[str, list[Path]] = {}
    for name in names:
        res, lacking = _figure_results(name, cfgs, loaded, partials, results_dir, problems)
        if lacking and missing is not None:
            missing[name] = lacking
        if not res:
            log(f"[figure] {name}: skipped, no results for it under {results_dir}")
            for line in lacking:
                warn(f"[figure] {name}: WARNING: {line}")
            written[name] = []
            continue
        if lacking:
            warn(f"[figure] {name}: WARNING: drawn without {len(lacking)} of its arms:")
            for line in lacking:
                warn(f"[figure] {name}:   missing {line}")
        written[name] = _draw_one(name, cfgs, res, out, lacking, force=force, log=log)
    return written


def _figure_results(
    name: str,
    cfgs: dict,
    loaded: dict,
    partials: dict,
    results_dir: Path,
    problems: dict[Path, str],
) -> tuple[dict[tuple[str, str], R.Results], list[str]]:
    """The results figure ``name`` shows (``{(task, arm): Results}``, previews of unfinished
    arms included for a curves figure) and a line per arm it lacks. A figure with no results
    at all lacks only its unreadable arms (a figure never run is no problem)."""
    cfg, run_cfg = cfgs[name], run_config_of(name, cfgs)
    res = _results_for(name, cfgs, loaded)
    if cfg["plot"]["kind"] == "curves":
        res.update(_results_for(name, cfgs, partials))
    if cfg["plot"]["kind"] == "traces_heatmaps":
        res = {k: v for k, v in res.items() if k[0] == cfg["plot"]["task"]}
    owner = run_cfg["name"]
    lacking = [
        f"{arm_labels(name, cfgs, t, a)}: {why_missing(results_dir, owner, t, a, problems)}"
        for t, a in figure_arms(name, cfgs)
        if (t, a) not in res
    ]
    if not res:
        lacking = [line for line in lacking if "unreadable" in line]
    return res, lacking


def _draw_one(
    name: str,
    cfgs: dict,
    res: dict,
    out: Path,
    lacking: Sequence[str],
    *,
    force: bool,
    log: Callable[[str], None],
) -> list[Path]:
    """Draw figure ``name`` from ``res`` unless it is up to date; the paths written."""
    cfg = cfgs[name]
    res = mark_stale(name, cfgs, res, log)
    targets = figure_paths([name], out)
    # a config edit makes results stale without touching them: such a figure is always
    # redrawn, so that its legend says so
    stale = any("stale" in r.meta for r in res.values())
    fresh = _up_to_date(targets, [r.path for r in res.values()])
    if not force and not stale and not lacking and fresh:
        log(f"[figure] {name}: up to date")
        return []
    drawer = DRAWERS[cfg["plot"]["kind"]]
    notes = [f"Missing: {line}" for line in lacking]
    paths = drawer(cfg, run_config_of(name, cfgs), res, out, notes=notes)
    log(f"[figure] {name}: wrote {', '.join(str(p) for p in paths)}")
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m experiments.plot``: redraw every figure from the results files."""
    p = argparse.ArgumentParser(prog="python -m experiments.plot", description="Draw the figures.")
    p.add_argument("--results", type=Path, default=Path("results"), help="results folder")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="figures folder (figures/, --partial: figures/partial/)",
    )
    p.add_argument("--only", default="", help="comma-separated figures")
    p.add_argument(
        "--partial",
        action="store_true",
        help="also show the checkpointed arms of a running sweep, up to their last checkpoint",
    )
    p.add_argument("--configs", type=Path, default=CONFIG_DIR, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if not args.results.is_dir():  # a typo would otherwise draw nothing and exit 0
        p.error(f"--results {args.results}: no such folder")
    out = (
        args.out if args.out is not None else Path("figures") / ("partial" if args.partial else "")
    )
    existing = next((q for q in (out, *out.parents) if q.exists()), None)
    if existing is not None and not existing.is_dir():
        p.error(f"--out {out}: {existing} is not a folder")
    cfgs = load_configs(args.configs)
    names = [s.strip() for s in args.only.split(",") if s.strip()] or list(cfgs)
    unknown = [n for n in names if n not in cfgs]
    if unknown:
        p.error(f"--only: unknown figure(s) {unknown}; known: {sorted(cfgs)}")
    missing: dict[str, list[str]] = {}
    written = draw_figures(
        args.results, out, names, cfgs, force=True, partial=args.partial, missing=missing
    )
    named = bool(args.only.strip())
    skipped = [n for n in names if not written.get(n)]
    if not any(written.values()):
        _stderr(
            f"[figure] error: no figure drawn: no readable results under {args.results} "
            "(run `python -m experiments.sweep` first)"
        )
        return EXIT_MISSING
    if named and skipped:
        _stderr(f"[figure] error: no results for {', '.join(skipped)} under {args.results}")
        return EXIT_MISSING
    if missing and not args.partial:
        _stderr(
            f"[figure] error: {', '.join(missing)} lack some of their arms (listed above); "
            "`--partial` draws what there is and exits 0"
        )
        return EXIT_MISSING
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
