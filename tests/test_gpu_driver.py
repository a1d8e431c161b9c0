"""``scripts/gpu/run.sh``, the GPU driver: its named runs and its bundles, checked on the CPU."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "scripts" / "gpu" / "run.sh"


def _run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(RUN), *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_every_named_run_has_a_command_and_a_row_in_the_readme():
    out = _run("names")
    assert out.returncode == 0, out.stderr
    names = out.stdout.splitlines()[0].split()
    commands = dict(re.findall(r"^  (\S+): python (.+)$", out.stdout, re.M))
    assert names and set(commands) == set(names)
    readme = (RUN.parent / "README.md").read_text()
    rows = " ".join(re.findall(r"^\| (`[^|]+`) \|", readme, re.M))
    assert not [n for n in names if f"`{n}`" not in rows]


def test_an_unknown_run_is_refused_by_name():
    out = _run("bench", "no-such-run")
    assert out.returncode == 2 and "unknown benchmark 'no-such-run'" in out.stderr


def test_pack_cuts_files_into_bundles_that_join_back(tmp_path):
    """``pack DIR MIB`` fills bundles of at most MIB MiB, cutting a large file into parts whose
    concatenation is the file (checked against ``SHA256SUMS``)."""
    src = tmp_path / "src"
    src.mkdir()
    import random

    rng = random.Random(0)
    (src / "a.tar.xz").write_bytes(rng.randbytes(700_000))
    (src / "b.whl").write_bytes(rng.randbytes(2_500_000))
    repo = _repo(tmp_path)
    out = _in(repo, "pack", str(src), "1")
    assert out.returncode == 0, out.stderr
    bundles = sorted((repo / ".wheels").glob("c*"))
    assert len(bundles) >= 3
    for b in bundles:
        size = sum(f.stat().st_size for f in b.iterdir() if f.name != "SHA256SUMS")
        assert size <= 1 << 20
    parts = sorted((repo / ".wheels").glob("c*/b.whl.part-*"), key=lambda p: p.name)
    assert len(parts) >= 2
    joined = b"".join(p.read_bytes() for p in parts)
    assert joined == (src / "b.whl").read_bytes()
    sums = (repo / ".wheels" / "SHA256SUMS").read_text()
    assert "b.whl" in sums and "a.tar.xz" in sums


def _repo(tmp_path: Path) -> Path:
    repo = tmp_path / "repo"
    (repo / "scripts" / "gpu").mkdir(parents=True)
    (repo / "scripts" / "gpu" / "run.sh").write_bytes(RUN.read_bytes())
    return repo


def _in(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", "scripts/gpu/run.sh", *args], cwd=repo, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip


def test_an_archive_in_two_bundles_is_unpacked_once_both_have_arrived(tmp_path):
    """Bundle by bundle, as the calls of a GPU run carry them: after the first, the archive is
    incomplete and nothing is unpacked; after the second it is joined, checked and unpacked;
    a damaged part is refused."""
    import lzma
    import random
    import tarfile

    payload = tmp_path / "payload"
    (payload / "pkg").mkdir(parents=True)
    (payload / "pkg" / "data.bin").write_bytes(random.Random(1).randbytes(1_500_000))
    src = tmp_path / "src"
    src.mkdir()
    with lzma.open(src / "site-1-x.tar.xz", "wb", preset=0) as xz:
        with tarfile.open(fileobj=xz, mode="w") as tar:
            tar.add(payload / "pkg", arcname="./pkg")
    repo = _repo(tmp_path)
    assert _in(repo, "pack", str(src), "1").returncode == 0
    bundles = sorted((repo / ".wheels").glob("c*"))
    assert len(bundles) == 2
    held = tmp_path / "held"
    bundles[1].rename(held)  # the second call's bundle has not come yet
    assert _in(repo, "stage").returncode == 0
    out = _in(repo, "install")
    assert "site-1-x.tar.xz incomplete" in out.stdout
    assert not (repo / ".gpu" / "site" / "pkg").exists()
    held.rename(repo / ".wheels" / "c2")
    assert _in(repo, "stage").returncode == 0
    out = _in(repo, "install")
    assert out.returncode == 0, out.stdout + out.stderr
    got = (repo / ".gpu" / "site" / "pkg" / "data.bin").read_bytes()
    assert got == (payload / "pkg" / "data.bin").read_bytes()
    assert "already in" in _in(repo, "install").stdout  # unpacked once


def test_a_damaged_part_is_not_installed(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "w-1.whl").write_bytes(b"x" * 1_500_000)
    repo = _repo(tmp_path)
    assert _in(repo, "pack", str(src), "1").returncode == 0
    part = next((repo / ".wheels").glob("c2/w-1.whl.part-*"))
    part.write_bytes(b"y" * part.stat().st_size)
    assert _in(repo, "stage").returncode == 0
    out = _in(repo, "install")
    assert out.returncode != 0 and "w-1.whl incomplete" in out.stdout
    assert not (repo / ".gpu" / "site").exists()


def test_concurrent_arms_needs_its_arguments_and_an_mps_daemon_when_asked(tmp_path):
    """``scripts/gpu/concurrent_arms.sh``: usage and exit 2 without arguments; with ``MPS=1``
    on a machine without ``nvidia-cuda-mps-control`` it starts nothing and exits 3."""
    script = ROOT / "scripts" / "gpu" / "concurrent_arms.sh"
    bare = subprocess.run(["bash", str(script)], capture_output=True, text=True)
    assert bare.returncode == 2 and "concurrent_arms.sh TAG SEEDS [TASK:]ARMS" in bare.stdout
    env = {"PATH": "/usr/bin:/bin", "MPS": "1", "OUT": str(tmp_path)}
    mps = subprocess.run(["bash", str(script), "t", "1", "pe_on"], capture_output=True, text=True,
                         env=env)  # fmt: skip
    assert mps.returncode == 3 and "nvidia-cuda-mps-control not found" in mps.stdout
    # CPUS: a whole number, and no more CPUs for all processes than the machine has
    for cpus, message in [({"CPUS": "x"}, "CPUS_0 (or CPUS) must be a whole number >= 1"),
                          ({"CPUS": "0"}, "CPUS_0 (or CPUS) must be"),
                          ({"CPUS_1": "y"}, "CPUS_1 (or CPUS) must be"),
                          ({"CPUS": "100000"}, "2 processes need 200000 CPUs")]:  # fmt: skip
        bad = subprocess.run(["bash", str(script), "t", "1", "pe_on", "pe_off"],
                             capture_output=True, text=True,
                             env={**env, "MPS": "0", **cpus})  # fmt: skip
        assert bad.returncode == 2 and message in bad.stdout, bad.stdout
    assert not list(tmp_path.glob("concurrent-*"))


def test_concurrent_arms_gives_each_process_its_cpus_and_xla_flags(tmp_path):
    """``concurrent_arms.sh``: the processes take consecutive CPUs from 0, ``CPUS_K`` and
    ``XLA_FLAGS_K`` replacing ``CPUS`` and ``XLA_FLAGS`` for the K-th; each word's task and arm
    reach its ``time_arm`` command (stand-ins for ``taskset`` and ``python`` record them)."""
    import os

    script = ROOT / "scripts" / "gpu" / "concurrent_arms.sh"
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    (bin_ / "taskset").write_text('#!/bin/bash\nshift; echo "cpus=$1"; shift; exec "$@"\n')
    (bin_ / "python").write_text('#!/bin/bash\necho "flags=$XLA_FLAGS args=$*"\n')
    (bin_ / "nproc").write_text("#!/bin/bash\necho 8\n")
    for f in bin_.iterdir():
        f.chmod(0o755)
    env = {"PATH": f"{bin_}:/usr/bin:/bin", "OUT": str(tmp_path), "CPUS": "2", "CPUS_1": "1",
           "XLA_FLAGS": "--a", "XLA_FLAGS_2": "--b",
           "HOME": os.environ.get("HOME", "/tmp")}  # fmt: skip
    words = ["pe_on", "PointUMaze-v1:pe_off", "pe_on,pe_off"]
    run = subprocess.run(["bash", str(script), "ab", "3", *words], capture_output=True, text=True,
                         env=env)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    logs = [(tmp_path / f"concurrent-ab-{k}.log").read_text() for k in range(3)]
    assert [log.split()[0] for log in logs] == ["cpus=0-1", "cpus=2-2", "cpus=3-4"]
    assert [log.split()[1] for log in logs] == ["flags=--a", "flags=--a", "flags=--b"]
    assert "--task FetchReach-v4 --arm pe_on --seeds 3 --chunks 3" in logs[0]
    assert "--task PointUMaze-v1 --arm pe_off" in logs[1]
    assert "--arm pe_on,pe_off" in logs[2]
    too_many = subprocess.run(["bash", str(script), "ab", "3", "pe_on", "pe_on"],
                              capture_output=True, text=True,
                              env={**env, "CPUS_0": "8"})  # fmt: skip
    assert too_many.returncode == 2 and "2 processes need 9 CPUs, more than 8" in too_many.stdout
    one = subprocess.run(["bash", str(script), "c", "3", "pe_on"], capture_output=True,
                         text=True, env={**env, "CHUNKS": "1"})  # fmt: skip
    assert one.returncode == 0 and "--chunks 1" in (tmp_path / "concurrent-c-0.log").read_text()
    bad = subprocess.run(["bash", str(script), "c", "3", "pe_on"], capture_output=True,
                         text=True, env={**env, "CHUNKS": "x"})  # fmt: skip
    assert bad.returncode == 2 and "CHUNKS must be a whole number" in bad.stdout


def test_concurrent_arms_adds_env_k_to_the_kth_process_and_refuses_other_words(tmp_path):
    """``ENV_K`` (``NAME=VALUE`` words, e.g. ``CUDA_MPS_CLIENT_PRIORITY=1``) reaches the K-th
    process's environment and no other; a word that is not ``NAME=VALUE`` is refused."""
    import os

    script = ROOT / "scripts" / "gpu" / "concurrent_arms.sh"
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    (bin_ / "taskset").write_text('#!/bin/bash\nshift 2; exec "$@"\n')
    (bin_ / "python").write_text('#!/bin/bash\necho "prio=${CUDA_MPS_CLIENT_PRIORITY:-unset} '
                                 'foo=${FOO:-unset} flags=$XLA_FLAGS"\n')  # fmt: skip
    (bin_ / "nproc").write_text("#!/bin/bash\necho 8\n")
    for f in bin_.iterdir():
        f.chmod(0o755)
    env = {"PATH": f"{bin_}:/usr/bin:/bin", "OUT": str(tmp_path), "CPUS": "1",
           "XLA_FLAGS": "--a", "ENV_1": "CUDA_MPS_CLIENT_PRIORITY=1 FOO=x=y",
           "HOME": os.environ.get("HOME", "/tmp")}  # fmt: skip
    run = subprocess.run(["bash", str(script), "e", "3", "pe_on", "pe_off"], capture_output=True,
                         text=True, env=env)  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    logs = [(tmp_path / f"concurrent-e-{k}.log").read_text().strip() for k in range(2)]
    assert logs == ["prio=unset foo=unset flags=--a", "prio=1 foo=x=y flags=--a"]
    bad = subprocess.run(["bash", str(script), "e", "3", "pe_on"], capture_output=True,
                         text=True, env={**env, "ENV_0": "oops"})  # fmt: skip
    assert bad.returncode == 2 and "ENV_0 must hold NAME=VALUE words, got 'oops'" in bad.stdout


def test_warp_cache_builder_checks_its_arguments_and_needs_warp():
    """``scripts/gpu/warp_cache.py``: ``--out`` is required, ``--arch`` must be a CUDA
    architecture, and without warp-lang it says so and exits 2 (warp-lang is not among the
    test environment's packages)."""
    import importlib.util
    import sys

    script = str(ROOT / "scripts" / "gpu" / "warp_cache.py")
    run = lambda *a: subprocess.run([sys.executable, script, *a], capture_output=True, text=True)  # noqa: E731
    assert run().returncode == 2
    bad = run("--out", "x", "--arch", "9")
    assert bad.returncode == 2 and "CUDA architecture" in bad.stderr
    no_warp = run("--out", "x", "--tasks", "FetchReach-v4,Point4Rooms-v1")
    assert no_warp.returncode == 2 and "--tasks must name tasks with MJX-Warp" in no_warp.stderr
    if importlib.util.find_spec("warp") is None:
        missing = run("--out", "x")
        assert missing.returncode == 2 and "warp-lang is not installed" in missing.stderr


def test_warp_cache_out_archives_only_the_modules_built_after_the_install(tmp_path):
    """``run.sh warp-cache-out``: the CUDA files of Warp modules newer than the last unpacked
    archive (built on the GPU machine) go into ``$OUT/site-4-warp-gpu-cache.tar.xz``, those that
    came in an archive and other files do not; without a cache or an install it says why."""
    import lzma
    import os
    import tarfile
    import time

    repo = _repo(tmp_path)
    site = repo / ".gpu" / "site"
    out = _in(repo, "warp-cache-out")
    assert out.returncode == 2 and "no Warp kernel cache" in out.stderr
    old = site / "warp-cache" / "1.18.0" / "wp_old_abc"
    old.mkdir(parents=True)
    (old / "wp_old_abc.sm90.cubin").write_bytes(b"old")
    out = _in(repo, "warp-cache-out")
    assert out.returncode == 2 and "run install first" in out.stderr
    marker = site / ".unpacked-site-3-warp-cache.tar.xz"
    marker.touch()
    past = time.time() - 60
    os.utime(old / "wp_old_abc.sm90.cubin", (past, past))
    os.utime(marker, (past + 30, past + 30))
    assert "no module built here" in _in(repo, "warp-cache-out").stdout
    new = site / "warp-cache" / "1.18.0" / "wp_tile_def"
    new.mkdir()
    for name in ("wp_tile_def.sm90.cubin", "wp_tile_def.sm90.meta", "wp_tile_def.cu"):
        (new / name).write_bytes(name.encode())
    done = _in(repo, "warp-cache-out")
    assert done.returncode == 0, done.stderr
    assert "2 files of modules built here" in done.stdout
    archive = repo / ".gpu" / "out" / "site-4-warp-gpu-cache.tar.xz"
    with lzma.open(archive) as xz, tarfile.open(fileobj=xz) as tar:
        names = sorted(tar.getnames())
        assert names == [
            "warp-cache/1.18.0/wp_tile_def/wp_tile_def.sm90.cubin",
            "warp-cache/1.18.0/wp_tile_def/wp_tile_def.sm90.meta",
        ]
        got = tar.extractfile(names[0]).read()
    assert got == b"wp_tile_def.sm90.cubin"


def test_sweep_out_copies_the_records_but_not_the_checkpoints(tmp_path):
    """``run.sh sweep-out``: ``sweep_calls.jsonl``, the results files and the report of
    ``.gpu/sweep`` into ``$OUT/sweep``, folders kept; a checkpoint stays; without a sweep it
    says so and exits 2."""
    repo = _repo(tmp_path)
    none = _in(repo, "sweep-out")
    assert none.returncode == 2 and "no sweep results" in none.stderr
    sweep = repo / ".gpu" / "sweep"
    (sweep / "go_phase").mkdir(parents=True)
    (sweep / "sweep_calls.jsonl").write_text("{}\n")
    (sweep / "go_phase" / "FetchReach-v4__pe_on.npz").write_bytes(b"r")
    (sweep / "go_phase" / "FetchReach-v4__pe_off.npz.ckpt").write_bytes(b"c" * 1000)
    (sweep / "go_phase" / "FetchReach-v4__pe_off.npz.ckpt.lock").write_text("")
    done = _in(repo, "sweep-out")
    assert done.returncode == 0 and "sweep-out: 2 files" in done.stdout, done.stdout + done.stderr
    out = repo / ".gpu" / "out" / "sweep"
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == [
        "go_phase/FetchReach-v4__pe_on.npz",
        "sweep_calls.jsonl",
    ]
    assert (out / "go_phase" / "FetchReach-v4__pe_on.npz").read_bytes() == b"r"


def test_a_run_gets_its_suffix_flags_and_with_cache_per_run_a_cache_of_its_own(tmp_path):
    fake = tmp_path / "python"
    fake.write_text('#!/bin/sh\necho "cache=$JAX_COMPILATION_CACHE_DIR"\necho "xla=$XLA_FLAGS"\n'
                    'echo "args=$*"\n')  # fmt: skip
    fake.chmod(0o755)
    out = tmp_path / "out"

    def bench(name: str, per_run: str) -> str:
        env = {"PATH": "/usr/bin:/bin", "PY": str(fake), "OUT": str(out), "SRC": str(ROOT),
               "CACHE_PER_RUN": per_run, "XLA_FLAGS": "--mine"}  # fmt: skip
        done = subprocess.run(["bash", str(RUN), "bench", name], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=60)  # fmt: skip
        assert done.returncode == 0, done.stderr
        return (out / f"{name}.log").read_text()

    log = bench("arm-fr-autotune0", "1")
    assert f"cache={ROOT}/.gpu/jax-cache-runs/arm-fr-autotune0" in log
    assert "xla=--mine --xla_gpu_autotune_level=0" in log
    assert "args=-m benchmarks.time_arm --figure go_phase --task FetchReach-v4" in log
    log = bench("arm-fr", "0")
    assert f"cache={ROOT}/.gpu/jax-cache\n" in log and "xla=--mine\n" in log
