"""Helpers of the sweep-pipeline tests: synthetic configs, results and checkpoints, a tripwire."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from experiments import sweep as S


class Reached(Exception):
    """Raised by a tripwire that stands in for the part of a CLI that compiles and trains."""


def tripwire(*args, **kwargs):
    raise Reached("the CLI went on to run arms")


def one_task_cfgs(tmp_path, *, reps=1, grid=None, arms_overrides=None):
    """A one-task PE on / off config (test data) for ``tests.test_sweep.fake_run_arm``."""
    d = tmp_path / "configs"
    d.mkdir(exist_ok=True)
    arms_overrides = arms_overrides or {}
    cfg = {
        "name": "figr",
        "title": "one task",
        "plot": {"kind": "curves", "metric": "success"},
        "seed": 5,
        "arms": [
            {
                "name": n,
                "label": label,
                "overrides": {"post_explore": pe, **arms_overrides.get(n, {})},
            }
            for n, label, pe in (("pe_on", "PE on", 1.0), ("pe_off", "PE off", 0.0))
        ],
        "compare": [["pe_on", "pe_off"]],
        "tasks": [
            {
                "task": "TaskR",
                "label": "R",
                "overrides": {"total_steps": 1000, "eval_every": 250},
                "grid": grid or {},
                "reps": reps,
            }
        ],
    }
    (d / "figr.json").write_text(json.dumps(cfg))
    return S.load_configs(d)


def fake_sweep(cfgs, out, arms=None, run_arm=None):
    """Run ``arms`` (default: every arm of ``cfgs``) with the fake trainer of test_sweep."""
    from tests.test_sweep import fake_make_config, fake_run_arm

    arms = S.expand(cfgs) if arms is None else arms
    S.run_sweep(
        arms,
        out,
        make_config=fake_make_config,
        run_arm=fake_run_arm if run_arm is None else run_arm,
        progress=False,
        log=lambda s: None,
    )
    return arms


def curves(n_runs, k=3, level=0.0):
    """Synthetic per-run curves of the shapes a results file needs (test data)."""
    x = np.tile((np.arange(k) + 1) * 100, (n_runs, 1)).astype(np.int32)
    y = np.full((n_runs, k), level, np.float32)
    return {"env_steps": x, "success": y, "coverage": y, "entropy": y}


def write_host_part(root, spec, p, count, idx, level=0.0, name="T__a"):
    from experiments import results as R

    arrays = {**curves(len(idx), level=level), "run_index": np.asarray(idx, np.int32)}
    meta = {
        "spec": spec,
        "spec_hash": R.spec_hash(spec),
        "n_runs": len(idx),
        "num_evals": 3,
        "host": {"index": p, "count": count},
    }
    return R.write(root / spec["config"] / f"{name}.host{p}of{count}.npz", arrays, meta)


def write_cfg(tmp_path, tasks):
    d = tmp_path / "cfgs"
    d.mkdir(exist_ok=True)
    cfg = {
        "name": "figq",
        "plot": {"kind": "curves"},
        "arms": [{"name": "pe_on", "overrides": {"post_explore": 1.0}}],
        "tasks": tasks,
    }
    (d / "figq.json").write_text(json.dumps(cfg))
    return d


def sweep_checkpoint(path, done, total, n_runs, spec_hash):
    """A checkpoint as the sweep's runner writes it (metrics so far, identity with the spec
    hash), synthetic metrics."""
    from experiments import checkpoint as C

    metrics = {
        "env_steps": np.cumsum(np.full((n_runs, done), 250, np.int32), axis=1),
        "success": np.full((n_runs, done), 0.5, np.float32),
    }
    names = sorted(metrics)
    members = [("state_0", lambda: np.zeros((n_runs, 3), np.float32))]
    members += [(f"metric_{j}", lambda n=n: metrics[n]) for j, n in enumerate(names)]
    meta = {
        "format": C.FORMAT,
        "done": done,
        "num_evals": total,
        "metrics": names,
        "identity": {"spec_hash": spec_hash, "runner": {}},
    }
    C.write(path, members, lambda described: meta)


def age(paths, seconds_ago):
    import time

    t = time.time() - seconds_ago
    for p in paths:
        os.utime(p, (t, t))


def options(main, capsys) -> set[str]:
    import re

    with pytest.raises(SystemExit):
        main(["--help"])
    return set(re.findall(r"(?<![\w-])(--[a-z][a-z-]+)", capsys.readouterr().out)) - {"--help"}


HOLD_LOCK = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("locked", flush=True)
sys.stdin.read()
"""
