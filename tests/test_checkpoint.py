"""Resumable arms (experiments.checkpoint): an arm interrupted after a chunk resumes from its
checkpoint and gives results equal bit for bit to an uninterrupted run; a checkpoint of other
runs, chunks, versions or a damaged file is ignored with a message; the sweep resumes, records
``resumed_from`` and the summed wall time, lists partial arms, deletes checkpoints when done and
on ``--force``.

The runner tests use the toy random walk of ``tests/toy_trainer.py`` (a genuinely computing
trainer with a typed key in its state), a variant with a weak-typed leaf, and the real tabular
trainer with a tiny budget; the real deep trainer is in the slow tier.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from experiments import checkpoint as C
from experiments import results as R
from experiments import runner
from experiments import sweep as S
from tests import toy_trainer as toy

ROOT = Path(__file__).resolve().parents[1]


class Stop(Exception):
    """Raised by a test hook to interrupt an arm."""


def _stop_at(k: int):
    def hook(done: int) -> None:
        if done == k:
            raise Stop(done)

    return hook


def _assert_same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert np.array_equal(a[k], b[k]), k


def _interrupt_then_resume(configs, keys, path, *, k, chunk, trainer, every_s=0.0, **ident):
    """Run until the checkpoint at ``k`` evaluations is saved, stop, resume: (result, ckpt)."""
    ck = C.ArmCheckpoint(path, every_s=every_s, identity=ident, on_save=_stop_at(k))
    with pytest.raises(Stop):
        runner.run_arm(configs, keys, trainer=trainer, chunk_evals=chunk, checkpoint=ck)
    assert C.read_meta(path)["done"] == k
    logs, seen = [], []
    ck2 = C.ArmCheckpoint(path, every_s=every_s, identity=ident, log=logs.append)
    out = runner.run_arm(
        configs,
        keys,
        trainer=trainer,
        chunk_evals=chunk,
        checkpoint=ck2,
        progress=lambda d, t: seen.append(d),
    )
    assert ck2.resumed_from == k and logs == [
        f"resumed at {k}/{configs[0].num_evals} evaluations ({path})"
    ]
    assert seen[0] == k
    return out, ck2


# --------------------------------------------------------------------------------------------
# Runner: bitwise resume
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k, chunk", [(2, 2), (4, 2), (3, 1), (6, 3)])
def test_toy_resume_is_bitwise_identical(tmp_path, k, chunk):
    configs = toy.make_configs(3, num_evals=7, steps_per_eval=5)
    keys = jax.random.split(jax.random.key(11), 3)
    ref = runner.run_arm(configs, keys, trainer=toy, chunk_evals=chunk)
    path = tmp_path / "arm.npz.ckpt"
    out, ck = _interrupt_then_resume(configs, keys, path, k=k, chunk=chunk, trainer=toy)
    _assert_same(out, ref)
    boundaries = list(range(chunk, 7, chunk))
    assert ck.saves == len([b for b in boundaries if b > k])  # every later chunk but the last


def test_interrupt_from_progress_callback_and_no_recompilation(tmp_path):
    """Progress runs before the save, so raising from it at chunk 3 leaves chunk 2's
    checkpoint; resuming (its structure checks included) traces init and run_evals no more."""
    configs = toy.make_configs(2, num_evals=6, steps_per_eval=19)  # static fields unique here
    keys = jax.random.split(jax.random.key(3), 2)
    path = tmp_path / "a.ckpt"

    def progress(done, total):
        if done == 3:
            raise Stop

    before = toy.TRACES.copy()
    ck = C.ArmCheckpoint(path, every_s=0)
    with pytest.raises(Stop):
        runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, progress=progress, checkpoint=ck)
    assert C.peek(path) == (2, 6) and ck.saves == 2
    traced = toy.TRACES - before
    ck = C.ArmCheckpoint(path, every_s=0)
    out = runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)
    assert traced == {"init": 1, "run_evals_1": 1}
    assert ck.resumed_from == 2  # init / run_evals not traced again; final traced once
    assert toy.TRACES - before == {"init": 1, "run_evals_1": 1, "final": 1}
    _assert_same(out, runner.run_arm(configs, keys, trainer=toy, chunk_evals=1))


def test_checkpoint_cadence(tmp_path, monkeypatch):
    """every_s: none within the interval, the first once it has passed; never after the last
    chunk."""
    configs = toy.make_configs(2, num_evals=4, steps_per_eval=3)
    keys = jax.random.split(jax.random.key(0), 2)
    ck = C.ArmCheckpoint(tmp_path / "c.ckpt", every_s=1e9)
    runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)
    assert ck.saves == 0 and not ck.path.exists()
    clock = iter(range(0, 1000, 50))  # each time.monotonic() call advances 50 s
    monkeypatch.setattr(runner.time, "monotonic", lambda: float(next(clock)))
    saved = []
    ck = C.ArmCheckpoint(tmp_path / "c.ckpt", every_s=120, on_save=saved.append)
    runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)
    # start t=0; chunk 1 at 50 (no), chunk 2 at 100 (no), chunk 3 at 150 (save), chunk 4 last
    assert saved == [3]


class WeakToy:
    """The toy walk with an extra weak-typed float in its carried state (``x * 0.5`` of a
    Python float stays weak through jit), to check that a restored leaf keeps its weak type."""

    __name__ = "WeakToy"

    @staticmethod
    def init(config, key):
        return toy.init(config, key), jnp.asarray(1.0)

    @staticmethod
    def run_evals(config, state, n):
        inner, w = state
        inner, metrics = toy.run_evals(config, inner, n)
        w = w * 0.5 + 1.0  # Python floats: stays weak
        return (inner, w), {**metrics, "w": jnp.broadcast_to(w, (n,))}

    @staticmethod
    def final_metrics(config, state):
        return toy.final_metrics(config, state[0])


def test_weak_typed_state_leaf_restored_weak(tmp_path):
    configs = toy.make_configs(2, num_evals=4, steps_per_eval=3)
    keys = jax.random.split(jax.random.key(5), 2)
    plan = runner.plan_arm(configs, keys, trainer=WeakToy)
    state = runner.init_arm(plan)
    assert jax.typeof(state[1]).weak_type  # the premise of the test
    ref = runner.run_arm(configs, keys, trainer=WeakToy, chunk_evals=1)
    path = tmp_path / "w.ckpt"
    ck = C.ArmCheckpoint(path, every_s=0, on_save=_stop_at(2))
    with pytest.raises(Stop):
        runner.run_arm(configs, keys, trainer=WeakToy, chunk_evals=1, checkpoint=ck)
    sizes = runner.chunk_sizes(4, 1)
    ident = runner.checkpoint_identity(plan, sizes)
    restored, metrics, done, _ = runner.restore_checkpoint(ck, plan, ident, sizes)
    assert done == 2 and metrics["w"].shape == (2, 2)
    assert jax.typeof(restored[1]) == jax.typeof(state[1])  # weak f32, same sharding
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(state), strict=True):
        assert a.sharding == b.sharding and a.dtype == b.dtype and a.shape == b.shape
    out = runner.run_arm(configs, keys, trainer=WeakToy, chunk_evals=1, checkpoint=ck)
    assert ck.resumed_from == 2
    _assert_same(out, ref)


def test_tabular_resume_is_bitwise_identical(tmp_path):
    """The real tabular trainer (Q-table, counts, layout, trace, plan, key): FourRooms, three
    evaluations, interrupted after the first."""
    import pe_jax

    configs = [
        pe_jax.config("MiniGrid-FourRooms-v0", total_steps=600, eval_every=200, eps=e)
        for e in (0.1, 0.3)
    ]
    keys = jax.random.split(jax.random.key(7), 2)
    ref = runner.run_arm(configs, keys, chunk_evals=1)
    out, _ = _interrupt_then_resume(
        configs, keys, tmp_path / "t.ckpt", k=1, chunk=1, trainer=None, spec_hash="x"
    )
    _assert_same(out, ref)


@pytest.mark.slow
def test_deep_resume_is_bitwise_identical(tmp_path):
    """The real DDPG + HER trainer (networks, optimiser states, replay buffer, normaliser,
    MJX states): a tiny FetchReach budget, interrupted after the first of three evaluations."""
    import pe_jax

    ov = dict(go_limit=10, n_pe=5, hidden=(16, 16), n_batches=2, n_test_rollouts=2)
    configs = [
        pe_jax.config("FetchReach-v4", total_steps=150, eval_every=50, post_explore=p, **ov)
        for p in (1.0, 0.0)
    ]
    keys = jax.random.split(jax.random.key(2), 2)
    ref = runner.run_arm(configs, keys, chunk_evals=1)
    out, _ = _interrupt_then_resume(configs, keys, tmp_path / "d.ckpt", k=1, chunk=1, trainer=None)
    _assert_same(out, ref)


# --------------------------------------------------------------------------------------------
# Runner: checkpoints that do not belong are ignored, never mixed
# --------------------------------------------------------------------------------------------


def _saved_at_2(tmp_path, configs, keys, **ident) -> Path:
    path = tmp_path / "m.ckpt"
    ck = C.ArmCheckpoint(path, every_s=0, identity=ident, on_save=_stop_at(2))
    with pytest.raises(Stop):
        runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)
    return path


def _rerun(path, configs, keys, chunk=1, **ident):
    logs = []
    ck = C.ArmCheckpoint(path, every_s=1e9, identity=ident, log=logs.append)
    out = runner.run_arm(configs, keys, trainer=toy, chunk_evals=chunk, checkpoint=ck)
    return out, ck, logs


def _damage_truncate(path):
    path.write_bytes(path.read_bytes()[:-300])


def _damage_flip(path):
    """Flip one bit in the array data of member ``state_2`` (caught by the zip CRC-32)."""
    import struct as st
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = z.getinfo("state_2.npy")
    blob = bytearray(path.read_bytes())
    name_len, extra_len = st.unpack("<HH", blob[info.header_offset + 26 : info.header_offset + 30])
    data_start = info.header_offset + 30 + name_len + extra_len
    blob[data_start + info.file_size - 5] ^= 1
    path.write_bytes(bytes(blob))


def _damage_garbage(path):
    path.write_bytes(b"not a checkpoint at all")


@pytest.mark.parametrize(
    "change, expect",
    [
        ("spec", 'spec_hash: "a" != "b"'),
        ("configs", "runner.fingerprint"),
        ("keys", "runner.fingerprint"),
        ("chunks", "runner.chunks"),
        ("versions", f'runner.versions.jax: "{jax.__version__}" != "0.0.1"'),
        ("truncated", "unreadable"),
        ("flipped", "member 'state_2' unreadable (BadZipFile: Bad CRC-32"),
        ("garbage", "unreadable"),
    ],
)
def test_foreign_or_damaged_checkpoint_is_ignored(tmp_path, monkeypatch, change, expect):
    configs = toy.make_configs(3, num_evals=5, steps_per_eval=4)
    keys = jax.random.split(jax.random.key(1), 3)
    path = _saved_at_2(tmp_path, configs, keys, spec_hash="a")
    ident, chunk = {"spec_hash": "a"}, 1
    if change == "spec":
        ident = {"spec_hash": "b"}
    elif change == "configs":
        configs = [configs[0].replace(drift=0.9), *configs[1:]]
    elif change == "keys":
        keys = jax.random.split(jax.random.key(2), 3)
    elif change == "chunks":
        chunk = 2
    elif change == "versions":
        real = R.package_versions
        monkeypatch.setattr(R, "package_versions", lambda: {**real(), "jax": "0.0.1"})
    else:
        {"truncated": _damage_truncate, "flipped": _damage_flip, "garbage": _damage_garbage}[
            change
        ](path)
    before = path.read_bytes()
    out, ck, logs = _rerun(path, configs, keys, chunk=chunk, **ident)
    assert ck.resumed_from == 0 and len(logs) == 1, logs
    assert logs[0].startswith(f"checkpoint {path} ignored: ") and expect in logs[0], logs
    kept = path.with_name(path.name + C.IGNORED_SUFFIX)
    assert logs[0].endswith(f"; kept as {kept.name}; starting from 0"), logs
    assert kept.read_bytes() == before  # moved aside whole, not overwritten by this run
    _assert_same(out, runner.run_arm(configs, keys, trainer=toy, chunk_evals=chunk))


def test_state_structure_change_is_ignored(tmp_path):
    """A checkpoint whose state leaves differ from the trainer's (code changed in between) is
    refused by the structure check, even when the identity matches."""
    configs = toy.make_configs(2, num_evals=4, steps_per_eval=3)
    keys = jax.random.split(jax.random.key(4), 2)
    path = _saved_at_2(tmp_path, configs, keys)
    logs = []
    ck = C.ArmCheckpoint(path, every_s=1e9, log=logs.append)
    plan = runner.plan_arm(configs, keys, trainer=WeakToy)
    ident = C.read_meta(path)["identity"]  # as if the identity matched
    with pytest.raises(C.Invalid, match="state has 4 leaves, the trainer has 5"):
        runner.restore_checkpoint(ck, plan, ident, runner.chunk_sizes(4, 1))


_FOUR_DEVICES = """
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
import envs  # applies envs.xla_flags
import jax, numpy as np
from jax.sharding import Mesh
from experiments import checkpoint as C, runner
from tests import toy_trainer as toy
assert len(jax.devices()) == 4
mode, folder = sys.argv[1], sys.argv[2]
path, ref_path = os.path.join(folder, "four.ckpt"), os.path.join(folder, "ref.npz")
configs = toy.make_configs(6, num_evals=5, steps_per_eval=4)
keys = jax.random.split(jax.random.key(9), 6)
if mode == "interrupt":
    np.savez(ref_path, **runner.run_arm(configs, keys, trainer=toy, chunk_evals=2))
    def stop(done):
        raise KeyboardInterrupt
    ck = C.ArmCheckpoint(path, every_s=0, on_save=stop)
    try:
        runner.run_arm(configs, keys, trainer=toy, chunk_evals=2, checkpoint=ck)
    except KeyboardInterrupt:
        pass
    assert C.peek(path) == (2, 5)
    print("ok interrupted")
else:
    logs = []
    one = Mesh(jax.devices()[:1], ("runs",))
    ck = C.ArmCheckpoint(path, every_s=1e9, log=logs.append)
    runner.run_arm(configs, keys, trainer=toy, chunk_evals=2, checkpoint=ck, mesh=one)
    assert ck.resumed_from == 0 and "runner.devices" in logs[0], logs
    assert logs[0].endswith("; kept as four.ckpt.ignored; starting from 0"), logs
    os.replace(path + C.IGNORED_SUFFIX, path)  # renamed back, it resumes on its own mesh
    ck = C.ArmCheckpoint(path, every_s=1e9)
    out = runner.run_arm(configs, keys, trainer=toy, chunk_evals=2, checkpoint=ck)
    assert ck.resumed_from == 2
    with np.load(ref_path) as ref:
        assert sorted(out) == sorted(ref.files)
        for k in ref.files:
            assert np.array_equal(out[k], ref[k]) and out[k].dtype == ref[k].dtype, k
    print("ok resumed")
"""


def test_four_cpu_devices_resume_in_a_new_process_and_refuse_other_mesh(tmp_path):
    """An arm sharded over 4 devices (6 runs padded to 8) is interrupted in one process and
    resumed in another, onto the same mesh, bit for bit equal to the uninterrupted run (fresh
    compilations); the checkpoint is refused on a 1-device mesh (another device list) and kept
    aside, and renamed back it resumes on the 4-device mesh."""
    env = {"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    for mode in ("interrupt", "resume"):
        proc = subprocess.run(
            [sys.executable, "-c", _FOUR_DEVICES, mode, str(tmp_path)],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert ("ok interrupted" if mode == "interrupt" else "ok resumed") in proc.stdout


_TWO_HOSTS = """
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
from experiments import distributed
assert distributed.initialize(), "cluster variables not picked up"
import jax, numpy as np
from experiments import checkpoint as C, runner
from tests import toy_trainer as toy
mode, folder = sys.argv[1], sys.argv[2]
path = os.path.join(folder, f"arm{distributed.host_suffix()}.npz.ckpt")
configs = toy.make_configs(7, num_evals=5, steps_per_eval=4)
keys = jax.random.split(jax.random.key(13), 7)
if mode == "interrupt":
    def stop(done):
        raise KeyboardInterrupt
    ck = C.ArmCheckpoint(path, every_s=0, on_save=stop)
    try:
        runner.run_arm(configs, keys, trainer=toy, chunk_evals=2, checkpoint=ck)
    except KeyboardInterrupt:
        pass
    meta = C.read_meta(path)
    assert meta["done"] == 2 and meta["state"][1]["stored_shape"][0] == 4, meta["state"][1]
else:
    ck = C.ArmCheckpoint(path, every_s=1e9, log=print)
    out = runner.run_arm(configs, keys, trainer=toy, chunk_evals=2, checkpoint=ck)
    assert ck.resumed_from == 2
    out["run_index"] = distributed.local_runs(len(configs))
    np.savez(os.path.join(folder, f"out{distributed.process_index()}.npz"), **out)
print("ok", mode, distributed.process_index())
"""


def test_two_hosts_each_checkpoint_their_own_runs_and_resume(tmp_path):
    """Two processes × 2 CPU devices (jax.distributed): each host checkpoints only its rows to
    its own ``.host{p}of2`` file; fresh processes resume both, and the merged results equal a
    one-process uninterrupted run bit for bit."""
    import socket

    from experiments import distributed

    for mode in ("interrupt", "resume"):
        with socket.socket() as sock:
            sock.bind(("localhost", 0))
            port = sock.getsockname()[1]
        procs = []
        for pid in range(2):
            env = {
                "PATH": "/usr/bin:/bin",
                "JAX_PLATFORMS": "cpu",
                "PYTHONPATH": str(ROOT),
                "JAX_COORDINATOR_ADDRESS": f"localhost:{port}",
                "JAX_NUM_PROCESSES": "2",
                "JAX_PROCESS_ID": str(pid),
            }
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", _TWO_HOSTS, mode, str(tmp_path)],
                    cwd=ROOT,
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
            )
        logs = []
        try:
            logs = [p.communicate(timeout=180)[0] for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
        assert all(p.returncode == 0 for p in procs), "\n".join(logs)
        if mode == "interrupt":
            names = sorted(f.name for f in tmp_path.iterdir())
            assert names == ["arm.host0of2.npz.ckpt", "arm.host1of2.npz.ckpt"], names
    parts = [dict(np.load(tmp_path / f"out{p}.npz")) for p in range(2)]
    np.testing.assert_array_equal(parts[0]["run_index"], [0, 1, 2, 3])
    merged = distributed.merge_host_results(parts)
    configs = toy.make_configs(7, num_evals=5, steps_per_eval=4)
    single = runner.run_arm(configs, jax.random.split(jax.random.key(13), 7), trainer=toy)
    merged.pop("run_index")
    _assert_same(merged, single)


# --------------------------------------------------------------------------------------------
# The sweep: resume, provenance, --list, --force, clean-up
# --------------------------------------------------------------------------------------------


@struct.dataclass
class WalkConfig:
    """A sweep-shaped config for the toy walk: the fields the sweep reads (task, budgets)."""

    drift: jax.Array
    layout_seed: jax.Array
    task: str = struct.field(pytree_node=False, default="Walk")
    total_steps: int = struct.field(pytree_node=False, default=1000)
    eval_every: int = struct.field(pytree_node=False, default=100)

    @property
    def num_evals(self) -> int:
        return self.total_steps // self.eval_every

    @property
    def steps_per_eval(self) -> int:
        return self.eval_every // 20


def walk_config(task, *, post_explore=1.0, eps=0.1, layout_seed=0, **budget):
    return WalkConfig(
        drift=np.float32(0.3 + 0.3 * post_explore + eps),
        layout_seed=np.int32(layout_seed),
        task=task,
        **budget,
    )


class Walk:
    """The toy walk with the curves every results file needs (env_steps, success, coverage,
    entropy)."""

    __name__ = "Walk"

    init = staticmethod(toy.init)
    final_metrics = staticmethod(toy.final_metrics)

    @staticmethod
    def run_evals(config, state, n):
        state, m = toy.run_evals(config, state, n)
        visits = m["visits"].astype(jnp.float32)
        p = visits / jnp.sum(visits, -1, keepdims=True)
        entropy = -jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0), -1)
        steps = jnp.sum(m["visits"], -1) - 1
        return state, {**m, "env_steps": steps, "success": m["coverage"], "entropy": entropy}


def _walk_cfgs(tmp_path) -> dict:
    d = tmp_path / "configs"
    d.mkdir(exist_ok=True)
    fig = {
        "name": "walk",
        "plot": {"kind": "curves", "metric": "success"},
        "seed": 1,
        "arms": [
            {"name": "pe_on", "label": "PE on", "overrides": {"post_explore": 1.0}},
            {"name": "pe_off", "label": "PE off", "overrides": {"post_explore": 0.0}},
        ],
        "compare": [["pe_on", "pe_off"]],
        "tasks": [
            {
                "task": "Walk",
                "overrides": {"total_steps": 1000, "eval_every": 100},
                "grid": {"eps": [0.0, 0.2]},
                "reps": 2,
            }
        ],
    }
    (d / "walk.json").write_text(json.dumps(fig))
    return S.load_configs(d)


def _run_one(arm, out, *, stop_at=None, force=False, every=0.0):
    logs = []

    def run_arm(configs, keys, checkpoint=None, **kw):
        if checkpoint is not None and stop_at is not None:
            checkpoint.on_save = _stop_at(stop_at)
        return runner.run_arm(configs, keys, trainer=Walk, checkpoint=checkpoint, **kw)

    kwargs = dict(
        make_config=walk_config,
        run_arm=run_arm,
        progress=False,
        log=logs.append,
        force=force,
        checkpoint_every_s=every,
    )
    if stop_at is not None:
        with pytest.raises(Stop):
            S.run_one(arm, out, **kwargs)
        return None, logs
    return S.run_one(arm, out, **kwargs), logs


@pytest.fixture
def walk_arm(tmp_path):
    return S.expand(_walk_cfgs(tmp_path))[0]


def test_sweep_resumes_bitwise_with_summed_wall_time(tmp_path, walk_arm):
    arm = walk_arm
    ref_out, out = tmp_path / "ref", tmp_path / "res"
    outcome, _ = _run_one(arm, ref_out)
    assert outcome.status == "done"
    ref = R.load(arm.path(ref_out))
    assert ref.meta["resumed_from"] == 0 and len(ref.meta["wall_time_parts_s"]) == 1

    _, logs = _run_one(arm, out, stop_at=4)
    ckpt = C.path_for(arm.path(out))
    assert logs[-1] == (
        f"[interrupted] {arm.name}: checkpoint at 4/10 evaluations kept ({ckpt}); "
        "run the sweep again to resume"
    )
    assert ckpt.exists() and not arm.path(out).exists()
    saved = C.read_meta(ckpt)
    assert saved["identity"]["spec_hash"] == R.spec_hash(arm.spec())
    assert saved["done"] == 4 and len(saved["extra"]["parts_wall_s"]) == 1
    listed = []
    S.list_arms([arm], out, make_config=walk_config, log=listed.append)
    n_dev = len(saved["identity"]["runner"]["devices"])
    assert n_dev == len(jax.devices()) >= 1
    where = f"partial 4/10 on {n_dev} cpu device{'s' * (n_dev > 1)}"
    eta = ", less than a minute left at its pace so far"  # a walk arm: well under a minute
    assert listed[1].endswith(where + eta), listed
    # with another --cpu-devices the checkpoint would be ignored: --list says so
    listed = []
    S.list_arms([arm], out, make_config=walk_config, log=listed.append, cpu_devices=n_dev + 1)
    assert listed[1].endswith(
        f"{where} (not resumed with --cpu-devices {n_dev + 1}: the arm restarts)"
    ), listed
    listed = []
    S.list_arms([arm], out, make_config=walk_config, log=listed.append, cpu_devices=n_dev)
    assert listed[1].endswith(where + eta), listed

    outcome, logs = _run_one(arm, out)
    assert outcome.status == "done" and not ckpt.exists()
    assert f"[ckpt] {arm.name}: resumed at 4/10 evaluations ({ckpt})" in logs
    done = [line for line in logs if line.startswith("[done]")][0]
    assert "resumed at 4/10)" in done
    res = R.load(arm.path(out))
    # the compilation of each call, summing to the arm's
    parts = res.meta["compile_parts_s"]
    assert len(parts) == 2 and all(c >= 0 for c in parts)  # 0: compiled by a run before
    assert sum(parts) == pytest.approx(res.meta["compile_s"])
    assert f"compilation {res.meta['compile_s']:.1f} s = {parts[0]:.1f} + {parts[1]:.1f} s" in done
    assert len(ref.meta["compile_parts_s"]) == 1
    _assert_same(res.arrays, ref.arrays)
    meta = res.meta
    assert meta["resumed_from"] == 4 and len(meta["wall_time_parts_s"]) == 2
    assert meta["wall_time_s"] == pytest.approx(sum(meta["wall_time_parts_s"]))
    assert len(meta["chunk_wall_s"]) == 10  # 4 chunks before the interruption, 6 after
    assert meta["started_utc"] == saved["extra"]["started_utc"]  # the first part's start
    assert len(meta["git_parts"]) == 2 and all("commit" in g for g in meta["git_parts"])
    assert R.check(arm.path(out), R.spec_hash(arm.spec())) == (True, "done")
    listed = []
    S.list_arms([arm], out, make_config=walk_config, log=listed.append)
    assert listed[1].endswith("done")


def test_sweep_force_deletes_checkpoint(tmp_path, walk_arm):
    out = tmp_path / "r"
    _run_one(walk_arm, out, stop_at=3)
    ckpt = C.path_for(walk_arm.path(out))
    assert ckpt.exists()
    outcome, logs = _run_one(walk_arm, out, force=True)
    assert f"[force] {walk_arm.name}: checkpoint deleted ({ckpt})" in logs
    assert not any("resumed" in line for line in logs)
    assert outcome.status == "done" and R.load(walk_arm.path(out)).meta["resumed_from"] == 0


def test_sweep_ignores_stale_and_damaged_checkpoints(tmp_path, walk_arm):
    out = tmp_path / "r"
    ref, _ = _run_one(walk_arm, tmp_path / "ref")
    ref = R.load(walk_arm.path(tmp_path / "ref")).arrays
    # a checkpoint of another spec (other seeds) at the same path
    other = S.expand(_walk_cfgs(tmp_path), seeds=1)[0]
    _run_one(other, out, stop_at=2)
    _, logs = _run_one(walk_arm, out)
    msg = [line for line in logs if line.startswith(f"[ckpt] {walk_arm.name}: ")]
    msg = [line for line in msg if not line.startswith(f"[ckpt] {walk_arm.name}: saved at ")]
    assert len(msg) == 1 and "ignored: written for other runs" in msg[0], logs
    _assert_same(R.load(walk_arm.path(out)).arrays, ref)
    # a truncated checkpoint
    out2 = tmp_path / "r2"
    _run_one(walk_arm, out2, stop_at=5)
    ckpt = C.path_for(walk_arm.path(out2))
    _damage_truncate(ckpt)
    listed = []
    S.list_arms([walk_arm], out2, make_config=walk_config, log=listed.append)
    assert listed[1].endswith(  # not "partial"
        "missing; unreadable checkpoint, will be ignored (the arm starts from zero)"
    )
    _, logs = _run_one(walk_arm, out2)
    assert any("ignored: unreadable" in line for line in logs), logs
    assert R.load(walk_arm.path(out2)).meta["resumed_from"] == 0 and not ckpt.exists()
    _assert_same(R.load(walk_arm.path(out2)).arrays, ref)


def test_sweep_skip_removes_leftover_checkpoint_and_no_checkpoint_mode(tmp_path, walk_arm):
    out = tmp_path / "r"
    _run_one(walk_arm, out)
    ckpt = C.path_for(walk_arm.path(out))
    ckpt.write_bytes(b"left behind by a crash after the results were written")
    tmp = ckpt.with_name(f".{ckpt.name}.abc.tmp")  # a killed checkpoint write
    tmp.write_bytes(b"partial")
    outcome, _ = _run_one(walk_arm, out)
    assert outcome.status == "skipped" and not ckpt.exists() and not tmp.exists()
    # checkpoint_every_s=None: the runner gets no checkpoint at all
    seen = []

    def run_arm(configs, keys, **kw):
        seen.append(sorted(kw))
        return runner.run_arm(configs, keys, trainer=Walk, **kw)

    S.run_one(
        walk_arm,
        tmp_path / "n",
        make_config=walk_config,
        run_arm=run_arm,
        progress=False,
        log=lambda s: None,
        checkpoint_every_s=None,
    )
    assert seen == [["chunk_evals", "progress"]]


def test_cli_checkpoint_options():
    args = S.parse_args(["--checkpoint-every", "0"])
    assert args.checkpoint_every == 0 and not args.no_checkpoint
    assert S.parse_args([]).checkpoint_every == C.DEFAULT_EVERY_S
    assert S.parse_args(["--no-checkpoint"]).no_checkpoint
    with pytest.raises(SystemExit):
        S.parse_args(["--checkpoint-every", "-1"])


def test_checkpoint_file_helpers(tmp_path):
    """write / read_meta / peek / remove / diff_identity on a hand-made file."""
    path = tmp_path / "sub" / "f.npz.ckpt"
    got = []

    def member(name, arr):
        def get():
            got.append(name)
            return arr

        return name, get

    C.write(
        path,
        [member("a", np.arange(3)), member("b", np.ones((2, 2), np.float32))],
        lambda d: {"format": C.FORMAT, "done": 1, "num_evals": 4, "identity": {"k": 1}, "d": d},
    )
    assert got == ["a", "b"] and not list(path.parent.glob(".*.tmp"))
    meta = C.read_meta(path)
    assert meta["d"] == {
        "a": {"shape": [3], "dtype": "<i8"},
        "b": {"shape": [2, 2], "dtype": "<f4"},
    }
    assert C.peek(path) == (1, 4) and C.peek(path, "h") is None
    with zipfile_names(path) as names:
        assert names == ["a.npy", "b.npy", "__meta__.npy"]
    assert C.diff_identity({"a": 1, "b": {"c": [1, 2]}}, {"a": 1, "b": {"c": (1, 2)}}) is None
    assert C.diff_identity({"a": 1}, {"a": 2}) == "a: 1 != 2"
    assert C.diff_identity({"a": {"b": 1}}, {"a": {}}) == 'a.b: 1 != "<absent>"'
    assert C.remove(path) and not path.exists() and not C.remove(path)
    assert C.path_for("results/fig3/x__pe_on.host0of2.npz").name == "x__pe_on.host0of2.npz.ckpt"


@dataclasses.dataclass
class zipfile_names:
    """Context manager: the member names of a zip file, and that they are stored uncompressed."""

    path: Path

    def __enter__(self):
        import zipfile

        self._z = zipfile.ZipFile(self.path)
        assert all(i.compress_type == zipfile.ZIP_STORED for i in self._z.infolist())
        return self._z.namelist()

    def __exit__(self, *exc):
        self._z.close()


def test_time_left_of_a_checkpointed_arm():
    # the meta of the PointUMaze PE-on checkpoint at 20/50: 4 chunks of 5
    # evaluations, the first with the compilation, the others under varying load
    meta = {"done": 20, "num_evals": 50, "extra": {"chunk_wall_s": [854.2, 681.4, 744.3, 753.5]}}
    left = S.checkpoint_left_s(meta)
    assert left == pytest.approx((744.3 + 753.5) / 2 / 5 * 30)
    assert S._partial_status((20, 50), ["cpu:cpu"] * 2, 2, left) == (
        "partial 20/50 on 2 cpu devices, about 75 min left at its pace so far"
    )
    assert S._duration(3 * 3600) == "about 3.0 h" and S._duration(10) == "less than a minute"
    for bad in ({}, {"done": 0, "num_evals": 5, "extra": {"chunk_wall_s": [1.0]}},
                {"done": 2, "num_evals": 5, "extra": {"chunk_wall_s": ["x"]}},
                {"done": 2, "num_evals": 5, "extra": {}}):  # fmt: skip
        assert S.checkpoint_left_s(bad) is None
