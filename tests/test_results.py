"""Results files: atomic write, load, truncation / staleness detection, provenance."""

from __future__ import annotations

import json
import os
import stat
import zipfile

import numpy as np
import pytest

from experiments import results as R
from tests.sweep_fixtures import age, curves, write_host_part


def _arrays(n_runs=3, k=4):
    """Test data (synthetic), shaped like a runner's metrics."""
    rng = np.random.default_rng(0)
    return {
        "env_steps": np.tile((np.arange(k) + 1) * 100, (n_runs, 1)).astype(np.int32),
        "success": rng.uniform(size=(n_runs, k)).astype(np.float32),
        "coverage": rng.integers(0, 50, size=(n_runs, k)).astype(np.int32),
        "entropy": rng.uniform(size=(n_runs, k)).astype(np.float32),
        "visit_counts": rng.integers(0, 9, size=(n_runs, k, 25)).astype(np.int32),
        "board_walls": np.zeros((5, 5), bool),
    }


def _meta(n_runs=3, k=4, spec=None):
    spec = spec or {"config": "figX", "task": "T", "arm": "a"}
    return {"spec": spec, "spec_hash": R.spec_hash(spec), "n_runs": n_runs, "num_evals": k}


def test_roundtrip_and_no_temp_files(tmp_path):
    arrays = _arrays()
    path = R.write(tmp_path / "figX" / "T__a.npz", arrays, _meta())
    assert sorted(os.listdir(path.parent)) == ["T__a.npz"]  # temp file moved, none left
    res = R.load(path)
    for k, v in arrays.items():
        np.testing.assert_array_equal(res.arrays[k], v)
        assert res.arrays[k].dtype == v.dtype
    assert res.meta["complete"] is True and res.meta["format_version"] == R.FORMAT_VERSION
    assert R.check(path, R.spec_hash(res.meta["spec"])) == (True, "done")


@pytest.mark.parametrize("keep", [0.2, 0.5, 0.9, 0.999])
def test_truncated_file_is_detected(tmp_path, keep):
    path = R.write(tmp_path / "T__a.npz", _arrays(), _meta())
    blob = path.read_bytes()
    path.write_bytes(blob[: int(len(blob) * keep)])
    ok, reason = R.check(path)
    assert not ok and "unreadable" in reason


def test_corrupted_member_is_detected(tmp_path):
    path = R.write(tmp_path / "T__a.npz", _arrays(), _meta())
    blob = bytearray(path.read_bytes())
    mid = len(blob) // 3  # inside a compressed member: CRC / zlib error on read
    blob[mid : mid + 64] = bytes(64)
    path.write_bytes(bytes(blob))
    assert not R.check(path)[0]


def test_missing_marker_keys_and_shapes(tmp_path):
    # A file without the metadata member (e.g. written by something else).
    p = tmp_path / "raw.npz"
    np.savez(p, **_arrays())
    assert R.check(p) == (False, "no metadata (incomplete write)")
    # Metadata present but the completion marker absent.
    p2 = tmp_path / "nomark.npz"
    meta = json.dumps(_meta())  # no "complete"
    np.savez(p2, __meta__=np.array(meta), **_arrays())
    assert R.check(p2) == (False, "completion marker absent")
    # A required metric missing.
    arrays = _arrays()
    del arrays["entropy"]
    p3 = R.write(tmp_path / "noent.npz", arrays, _meta())
    assert R.check(p3) == (False, "required metric 'entropy' missing")
    # Wrong shape (fewer evaluations than the metadata says).
    arrays = _arrays(k=3)
    p4 = R.write(tmp_path / "short.npz", arrays, _meta(k=4))
    ok, reason = R.check(p4)
    assert not ok and "shape" in reason
    assert R.check(tmp_path / "absent.npz") == (False, "missing")


def test_stale_spec_is_detected(tmp_path):
    path = R.write(tmp_path / "T__a.npz", _arrays(), _meta())
    other = R.spec_hash({"config": "figX", "task": "T", "arm": "a", "seed": 1})
    ok, reason = R.check(path, other)
    assert not ok and reason.startswith("stale")


def test_spec_hash_is_canonical():
    a = {"x": 1, "y": [1, 2], "z": {"b": 0.1, "a": True}}
    b = {"z": {"a": True, "b": 0.1}, "y": [1, 2], "x": 1}
    assert R.spec_hash(a) == R.spec_hash(b)
    assert R.spec_hash(a) != R.spec_hash({**a, "x": 2})


def test_write_rejects_non_numeric(tmp_path):
    with pytest.raises(ValueError, match="non-numeric"):
        R.write(tmp_path / "bad.npz", {**_arrays(), "names": np.array(["a", "b", "c"])}, _meta())


def test_failed_write_keeps_old_file(tmp_path):
    path = R.write(tmp_path / "T__a.npz", _arrays(), _meta())
    before = path.read_bytes()

    class Boom:
        __array_priority__ = 0

        def __array__(self, dtype=None, copy=None):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        R.write(path, {**_arrays(), "x": Boom()}, _meta())
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["T__a.npz"]


def test_provenance_fields():
    prov = R.provenance(12.5, R.utc_now())
    assert prov["wall_time_s"] == 12.5
    assert prov["versions"]["jax"] != "missing" and prov["versions"]["numpy"] == np.__version__
    assert prov["device"]["backend"] == "cpu" and prov["device"]["device_count"] >= 1
    assert len(prov["git"]["commit"]) == 40 or prov["git"]["commit"] == "unknown"
    assert "CPU" in R.describe_device(prov["device"])


def test_to_jsonable_dataclass_and_arrays():
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class C:
        a: int
        b: np.ndarray
        c: tuple

    out = R.to_jsonable(C(1, np.array([0.5, 1.5], np.float32), (2, 3)))
    assert out == {"a": 1, "b": [0.5, 1.5], "c": [2, 3]}
    json.dumps(out)


def test_load_dir_keys_by_spec(tmp_path):
    R.write(tmp_path / "figX" / "T__a.npz", _arrays(), _meta())
    (tmp_path / "figX" / "T__b.npz").write_bytes(b"PK\x03\x04garbage")
    got = R.load_dir(tmp_path)
    assert list(got) == [("figX", "T", "a")]
    assert zipfile.is_zipfile(got[("figX", "T", "a")].path)


def test_host_parts_are_merged_in_run_order(tmp_path):
    full = _arrays(n_runs=5)
    spec = {"config": "figX", "task": "T", "arm": "a"}
    for p, idx in ((1, [3, 4]), (0, [0, 1, 2])):
        part = {k: (v if k.startswith("board_") else v[idx]) for k, v in full.items()}
        part["run_index"] = np.asarray(idx, np.int32)
        meta = {**_meta(n_runs=len(idx), spec=spec), "host": {"index": p, "count": 2}}
        R.write(tmp_path / "figX" / f"T__a.host{p}of2.npz", part, meta)
    got = R.load_dir(tmp_path)[("figX", "T", "a")]
    assert got.meta["n_runs"] == 5
    for k, v in full.items():
        np.testing.assert_array_equal(got.arrays[k], v)
    np.testing.assert_array_equal(got.arrays["run_index"], np.arange(5))
    # with one host's file missing the arm is not loaded
    (tmp_path / "figX" / "T__a.host1of2.npz").unlink()
    assert R.load_dir(tmp_path) == {}


def test_host_parts_of_different_specs_are_not_merged(tmp_path):
    """A host's part left from an earlier spec (e.g. before a budget change; that host then
    crashed, or had not yet written when host 0 drew the report) was merged with the new part
    of the other host into one arm: half its runs from another experiment."""
    from experiments import results as R

    new = {"config": "figX", "task": "T", "arm": "a", "smoke": False}
    old = {**new, "smoke": True}
    write_host_part(tmp_path, new, 0, 2, [0, 1], level=0.9)
    write_host_part(tmp_path, old, 1, 2, [2, 3], level=0.1)
    assert R.load_dir(tmp_path) == {}
    # the same spec on both hosts merges
    write_host_part(tmp_path, new, 1, 2, [2, 3], level=0.8)
    got = R.load_dir(tmp_path)[("figX", "T", "a")]
    np.testing.assert_allclose(got.arrays["success"][:, 0], [0.9, 0.9, 0.8, 0.8])


def test_results_and_checkpoints_get_the_usual_file_mode(tmp_path):
    """``atomic_file`` wrote through ``tempfile.mkstemp``, whose files are 0600: results files
    and checkpoints were private to their writer (the figures and REPORT.md next to them were
    0644), so nobody else on a shared results folder could read them."""
    from experiments import checkpoint as C
    from experiments import results as R

    mask = os.umask(0o022)
    try:
        meta = {"spec": {}, "spec_hash": "h", "n_runs": 2, "num_evals": 3}
        res = R.write(tmp_path / "c" / "T__a.npz", curves(2), meta)
        ck = C.write(tmp_path / "c" / "T__a.npz.ckpt", [("a", lambda: np.zeros(2))], lambda d: {})
        os.umask(0o027)
        other = R.write(tmp_path / "c" / "T__b.npz", curves(2), meta)
    finally:
        os.umask(mask)
    assert stat.S_IMODE(res.stat().st_mode) == 0o644
    assert stat.S_IMODE(ck.stat().st_mode) == 0o644
    assert stat.S_IMODE(other.stat().st_mode) == 0o640


def test_newest_results_of_an_arm_win_over_older_host_parts(tmp_path):
    """An arm run on 2 hosts, later on 1 (or on 3): its old ``.host{p}of2`` files stayed next
    to the new file(s). ``load_dir`` let the old 2-host merge overwrite the newer single-host
    file (the report and figures showed the old runs), and with 2- and 3-host parts side by side
    dropped the arm altogether (5 parts, 3 expected)."""
    from experiments import results as R

    spec = {"config": "figX", "task": "T", "arm": "a"}
    old = [
        write_host_part(tmp_path, spec, 0, 2, [0, 1], level=0.1),
        write_host_part(tmp_path, spec, 1, 2, [2, 3], level=0.1),
    ]
    age(old, 3600)
    meta = {"spec": spec, "spec_hash": R.spec_hash(spec), "n_runs": 4, "num_evals": 3}
    R.write(tmp_path / "figX" / "T__a.npz", curves(4, level=0.7), meta)
    got = R.load_dir(tmp_path)[("figX", "T", "a")]
    np.testing.assert_allclose(got.arrays["success"], 0.7)
    # a 3-host run after the 2-host one
    (tmp_path / "figX" / "T__a.npz").unlink()
    for p, idx in enumerate([[0, 1], [2], [3]]):
        write_host_part(tmp_path, spec, p, 3, idx, level=0.5)
    got = R.load_dir(tmp_path)[("figX", "T", "a")]
    np.testing.assert_allclose(got.arrays["success"], 0.5)
    assert got.meta["n_runs"] == 4


def test_source_digest_names_the_code_on_disk(tmp_path):
    """The digest follows the code files' contents and paths, not caches or other files; it
    is in ``git_info`` (a tree whose ``.git`` is stale or absent still names its code)."""
    from experiments import results as R

    for d in R.SOURCE_DIRS:
        (tmp_path / d).mkdir()
    (tmp_path / "envs" / "a.py").write_text("x = 1\n")
    (tmp_path / "experiments" / "c.json").write_text("{}\n")
    first = R.source_digest(tmp_path)
    assert len(first) == 16 and R.source_digest(tmp_path) == first
    (tmp_path / "envs" / "__pycache__").mkdir()
    (tmp_path / "envs" / "__pycache__" / "a.pyc").write_bytes(b"\0")
    (tmp_path / "envs" / "notes.txt").write_text("not code\n")
    assert R.source_digest(tmp_path) == first
    (tmp_path / "envs" / "a.py").write_text("x = 2\n")
    assert R.source_digest(tmp_path) != first
    (tmp_path / "envs" / "a.py").write_text("x = 1\n")
    (tmp_path / "envs" / "a.py").rename(tmp_path / "pe_jax" / "a.py")
    assert R.source_digest(tmp_path) != first  # the path counts
    info = R.git_info(tmp_path)  # not a repository: no commit, but the code's digest
    assert info["commit"] == "unknown" and info["source"] == R.source_digest(tmp_path)
    assert R.git_info()["source"] == R.source_digest()


def test_git_info_of_an_exported_tree_names_its_revision_not_the_enclosing_checkout(tmp_path):
    """A tree exported with ``git archive`` into a folder of another checkout (as the GPU
    driver's snapshot is) names the commit of its ``REVISION`` file, not the checkout's HEAD;
    without a valid one its commit is unknown; a checkout's own root names its HEAD."""
    import subprocess

    from experiments import results as R

    def git(*args):
        return subprocess.run(
            ["git", "-c", "user.name=t", "-c", "user.email=t@example.org", *args],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()

    git("init", "-q")
    (tmp_path / "a.txt").write_text("a\n")
    git("add", "a.txt")
    git("commit", "-q", "-m", "a")
    head = git("rev-parse", "HEAD")
    assert R.git_info(tmp_path)["commit"] == head
    assert R.git_info(tmp_path)["dirty"] is False
    snap = tmp_path / "snap"
    snap.mkdir()
    assert R.git_info(snap)["commit"] == "unknown"  # no REVISION: not the checkout's code
    other = "0123456789abcdef0123456789abcdef01234567"
    (snap / R.REVISION_FILE).write_text(other + "\n")
    info = R.git_info(snap)
    assert info["commit"] == other and info["dirty"] is None
    (snap / R.REVISION_FILE).write_text("not a commit\n")
    assert R.git_info(snap)["commit"] == "unknown"
