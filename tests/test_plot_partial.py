"""``python -m experiments.plot --partial``: preview figures of a sweep that is still running,
drawn from its checkpoints' metrics."""

from __future__ import annotations

import numpy as np

from experiments import checkpoint as C
from experiments import plot as P
from experiments import results as R
from experiments import sweep as S
from tests.sweep_fixtures import fake_sweep, one_task_cfgs, sweep_checkpoint


def _fake_checkpoint(path, done, total, n_runs, seed):
    """A checkpoint as the runner writes it: metrics ``(n_runs, done)`` plus a state leaf."""
    rng = np.random.default_rng(seed)
    metrics = {
        "env_steps": np.cumsum(np.full((n_runs, done), 1000, np.int32), axis=1),
        "success": rng.uniform(size=(n_runs, done)).astype(np.float32),
        "entropy": rng.uniform(size=(n_runs, done)).astype(np.float32),
    }
    names = sorted(metrics)
    members = [("state_0", lambda: np.zeros((n_runs, 3), np.float32))]
    members += [(f"metric_{j}", lambda n=n: metrics[n]) for j, n in enumerate(names)]
    meta = {"format": C.FORMAT, "done": done, "num_evals": total, "metrics": names}
    path.parent.mkdir(parents=True, exist_ok=True)
    C.write(path, members, lambda described: meta)
    return metrics


def test_load_partial_reads_checkpointed_metrics(tmp_path):
    res = tmp_path / "results"
    want = _fake_checkpoint(res / "fig5" / "FetchReach-v4__pe_on.npz.ckpt", 3, 50, 4, 0)
    _fake_checkpoint(res / "fig5" / "FetchReach-v4__pe_off.host0of2.npz.ckpt", 3, 50, 2, 1)
    (res / "fig5" / "PointUMaze-v1__pe_on.npz.ckpt").write_bytes(b"truncated")
    got = P.load_partial(res)
    assert list(got) == [("fig5", "FetchReach-v4", "pe_on")]  # host part and corrupt skipped
    r = got[("fig5", "FetchReach-v4", "pe_on")]
    assert r.meta["partial"] == [3, 50] and r.meta["n_runs"] == 4
    for name, value in want.items():
        np.testing.assert_array_equal(r.arrays[name], value)
    assert P._curve_label({"label": "PE on"}, r, 4) == "PE on (n=4, 3/50 evals)"
    done = R.Results(arrays={}, meta={}, path=tmp_path)
    assert P._curve_label({"label": "PE on"}, done, 10) == "PE on (n=10)"


def test_partial_figures_only_with_the_flag(tmp_path):
    res, figs = tmp_path / "results", tmp_path / "figs"
    _fake_checkpoint(res / "fig5" / "FetchReach-v4__pe_on.npz.ckpt", 3, 50, 4, 0)
    _fake_checkpoint(res / "fig5" / "PointUMaze-v1__pe_off.npz.ckpt", 2, 50, 4, 1)
    cfgs = S.load_configs()
    logs: list[str] = []
    assert P.draw_figures(res, figs, ["fig5"], cfgs, log=logs.append) == {"fig5": []}
    assert "skipped, no results" in logs[-1]
    names = ["fig5", "fig6_until_reached"]  # the Fig. 6 drawn from fig5's runs
    written = P.draw_figures(res, figs, names, cfgs, partial=True, log=logs.append)
    assert written == {n: P.figure_paths([n], figs) for n in names}
    assert all(p.stat().st_size > 0 for paths in written.values() for p in paths)


def test_cli_partial_writes_to_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _fake_checkpoint(tmp_path / "results" / "fig5" / "FetchReach-v4__pe_on.npz.ckpt", 2, 50, 3, 0)
    assert P.main(["--partial", "--only", "fig5"]) == 0
    assert [p.name for p in sorted((tmp_path / "figures" / "partial").iterdir())] == [
        "fig5.pdf",
        "fig5.png",
    ]
    assert not (tmp_path / "figures" / "fig5.png").exists()


def test_partial_preview_shows_the_running_redo_not_the_stale_results(tmp_path, monkeypatch):
    """An arm being redone after a spec change (new seeds or budgets) has its old results file
    and a checkpoint of the new spec; ``plot --partial`` drew the old finished curves and hid
    the running arm. A checkpoint of the results' own spec (left by a crash between writing
    the results and deleting it) still loses to the results."""
    from experiments import checkpoint as C
    from experiments import plot as P
    from experiments import results as R

    cfgs = one_task_cfgs(tmp_path, reps=2)
    out = tmp_path / "r"
    on, off = fake_sweep(cfgs, out)
    sweep_checkpoint(C.path_for(on.path(out)), 2, 4, 3, "0123456789abcdef")  # a redo
    sweep_checkpoint(C.path_for(off.path(out)), 2, 4, 2, R.spec_hash(off.spec()))  # leftover
    seen = {}

    def capture(cfg, run_cfg, res, out_dir, notes=()):
        seen.update(res)
        return []

    monkeypatch.setitem(P.DRAWERS, "curves", capture)
    P.draw_figures(out, tmp_path / "f", ["figr"], cfgs, partial=True, log=lambda s: None)
    assert seen[("TaskR", "pe_on")].meta.get("partial") == [2, 4]  # the redo in progress
    assert seen[("TaskR", "pe_off")].meta.get("partial") is None  # the finished results
    seen.clear()
    P.draw_figures(out, tmp_path / "f", ["figr"], cfgs, force=True, log=lambda s: None)
    assert all(r.meta.get("partial") is None for r in seen.values())  # without --partial
