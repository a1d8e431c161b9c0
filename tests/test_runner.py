"""experiments.runner on one device: stacking, chunking, compile counts, progress, keys;
experiments.distributed helpers. (Multi-device checks: tests/test_sharding.py.)"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import distributed, runner
from tests import toy_trainer as toy


def _keys(n: int, seed: int = 0):
    return jax.random.split(jax.random.key(seed), n)


def _numpy_walk(cfg: toy.ToyConfig, key) -> dict[str, np.ndarray]:
    """NumPy reference of the toy walk, same random draws (uniforms taken from JAX)."""
    pos = int(cfg.layout_seed) % 3 - 1
    visits = np.zeros(toy.N_CELLS, np.int32)
    visits[pos + toy.RADIUS] += 1
    max_abs, out_pos = abs(pos), []
    for _ in range(cfg.num_evals):
        for _ in range(cfg.steps_per_eval):
            key, k = jax.random.split(key)
            up = float(jax.random.uniform(k)) < np.float32(cfg.drift)
            pos = int(np.clip(pos + (1 if up else -1), -toy.RADIUS, toy.RADIUS))
            visits[pos + toy.RADIUS] += 1
            max_abs = max(max_abs, abs(pos))
        out_pos.append(pos)
    return {"pos": np.array(out_pos), "final_pos": pos, "max_abs": max_abs, "visits": visits}


def test_run_arm_matches_numpy_reference_per_run():
    """Each row is the run of its own config and key (checked against a NumPy walk)."""
    configs = toy.make_configs(3, num_evals=3, steps_per_eval=4)
    keys = _keys(3, seed=5)
    out = runner.run_arm(configs, keys, trainer=toy)
    assert out["pos"].shape == (3, 3) and out["visits"].shape == (3, 3, toy.N_CELLS)
    assert out["final_pos"].shape == (3,) and out["max_abs"].shape == (3,)
    for i in range(3):
        ref = _numpy_walk(configs[i], keys[i])
        np.testing.assert_array_equal(out["pos"][i], ref["pos"])
        assert out["final_pos"][i] == ref["final_pos"] and out["max_abs"][i] == ref["max_abs"]
        np.testing.assert_array_equal(out["visits"][i, -1], ref["visits"])


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 50])
def test_chunked_execution_does_not_change_results(chunk):
    configs = toy.make_configs(3)
    keys = _keys(3, seed=1)
    whole = runner.run_arm(configs, keys, trainer=toy)
    chunked = runner.run_arm(configs, keys, trainer=toy, chunk_evals=chunk)
    assert sorted(whole) == sorted(chunked)
    for k in whole:
        np.testing.assert_array_equal(whole[k], chunked[k], err_msg=k)


def test_compiles_init_once_and_at_most_two_chunk_lengths():
    """num_evals=7, chunk 3 → chunks 3, 3, 1: run_evals traced for n=3 and n=1 only, once each;
    a second arm with the same static fields compiles nothing new."""
    configs = toy.make_configs(2, num_evals=7, steps_per_eval=17)  # static fields unique here
    before = toy.TRACES.copy()
    calls = []
    runner.run_arm(
        configs, _keys(2), trainer=toy, chunk_evals=3, progress=lambda *a: calls.append(a)
    )
    delta = toy.TRACES - before
    assert delta == {"init": 1, "run_evals_3": 1, "run_evals_1": 1, "final": 1}, delta
    assert calls == [(3, 7), (6, 7), (7, 7)]
    before = toy.TRACES.copy()
    other = [c.replace(drift=0.9) for c in configs]
    runner.run_arm(other, _keys(2, 3), trainer=toy, chunk_evals=3)
    assert toy.TRACES - before == {}


def test_chunk_sizes():
    assert runner.chunk_sizes(10, None) == [10]
    assert runner.chunk_sizes(10, 20) == [10]
    assert runner.chunk_sizes(10, 5) == [5, 5]
    assert runner.chunk_sizes(10, 4) == [4, 4, 2]
    with pytest.raises(ValueError):
        runner.chunk_sizes(10, 0)


def test_keys_matter_and_same_key_is_deterministic():
    configs = toy.make_configs(4)
    same = [configs[0]] * 4
    keys = _keys(4, seed=2)
    a = runner.run_arm(same, keys, trainer=toy)
    assert len({tuple(r) for r in a["pos"]}) > 1  # different keys, different walks
    b = runner.run_arm(same, jnp.stack([keys[1]] * 4), trainer=toy)
    assert all(np.array_equal(b["pos"][0], r) for r in b["pos"])
    np.testing.assert_array_equal(b["pos"][0], a["pos"][1])


def test_raw_uint32_keys_accepted():
    configs = toy.make_configs(2)
    keys = _keys(2, seed=4)
    a = runner.run_arm(configs, keys, trainer=toy)
    b = runner.run_arm(configs, jax.random.key_data(keys), trainer=toy)
    np.testing.assert_array_equal(a["visits"], b["visits"])


def test_stack_configs_and_errors():
    configs = toy.make_configs(3)
    stacked = runner.stack_configs(configs)
    assert stacked.drift.shape == (3,) and stacked.drift.dtype == np.float32
    assert stacked.layout_seed.dtype == np.int32 and stacked.num_evals == configs[0].num_evals
    with pytest.raises(ValueError, match=r"'num_evals' differs.*= 7.*= 3.*static"):
        runner.stack_configs([configs[0], configs[1].replace(num_evals=3)])
    with pytest.raises(ValueError):
        runner.stack_configs([])
    with pytest.raises(ValueError, match="keys"):
        runner.run_arm(configs, _keys(2), trainer=toy)


def test_single_process_distributed_helpers():
    assert distributed.initialize(env={}) is False
    assert distributed.initialize(env={"JAX_NUM_PROCESSES": "1"}) is False
    assert (
        distributed.initialize(env={"PE_JAX_DISTRIBUTED": "0", "JAX_NUM_PROCESSES": "4"}) is False
    )
    with pytest.raises(ValueError, match="JAX_PROCESS_ID"):
        distributed.initialize(env={"JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "x"})
    assert distributed.process_count() == 1 and distributed.is_main()
    assert distributed.host_suffix() == ""
    np.testing.assert_array_equal(distributed.local_runs(5), np.arange(5))


def test_merge_host_results():
    a = {"run_index": np.array([2, 0]), "x": np.array([[2.0], [0.0]]), "meta": np.array(7)}
    b = {"run_index": np.array([1]), "x": np.array([[1.0]]), "meta": np.array(7)}
    m = distributed.merge_host_results([a, b])
    np.testing.assert_array_equal(m["x"], [[0.0], [1.0], [2.0]])
    np.testing.assert_array_equal(m["run_index"], [0, 1, 2])
    assert m["meta"] == 7
    with pytest.raises(ValueError, match="permutation"):
        distributed.merge_host_results([a, a])


# --- benchmarks.bench / bench_scaling report helpers (no timing) ---------------------------


def test_bench_rows_table_and_missing_parts():
    from benchmarks import bench

    row = bench.normalise({"name": "x", "steps_per_s": 3e6, "baseline_steps_per_s": 1.5e6}, "p")
    assert row["part"] == "p" and row["ratio"] == 2.0 and row["compile_s"] is None
    table = bench.markdown_table([row])
    assert table.splitlines()[2] == "| p | x | – | – | – | – | 3.00 M | 1.50 M | 2.00× |  |"
    rows, status = bench.run_parts(["nonexistent_part"], quick=True)
    assert rows == [] and status == {"nonexistent_part": "missing"}


def test_scaling_saturation_and_baseline():
    from benchmarks import bench_scaling as bs

    def rows(sps):
        return [{"n_parallel": 2**i, "n_devices": 1, "steps_per_s": v} for i, v in enumerate(sps)]

    r = rows([10.0, 18.0, 30.0, 25.0, 31.0, 32.0])  # a noisy dip at 8 seeds
    bs.mark_saturation(r)
    assert [bool(x.get("note")) for x in r] == [False, False, True, False, False, False]
    assert "peak (32 steps/s at 32 seeds)" in r[2]["note"]
    r = rows([10.0, 20.0, 40.0])
    bs.mark_saturation(r)
    assert "still growing" in r[2]["note"]
    bs.add_baseline(r)
    assert [x["ratio"] for x in r] == [1.0, 2.0, 4.0]
    assert bs._seed_counts({"max_seeds": 20}, 2) == [2, 4, 8, 16]
    assert bs._seed_counts({"max_seeds": 20, "seeds": "1,64"}, 2) == [1, 64]


def test_runner_stacks_configs_as_the_public_stack_configs():
    """One implementation: the runner's stacking is :func:`pe_jax.stack_configs` (the runner's
    own copy named no field in its error)."""
    import pe_jax

    configs = [pe_jax.config("MiniGrid-FourRooms-v0", eps=e) for e in (0.0, 0.3)]
    a, b = runner.stack_configs(configs), pe_jax.stack_configs(configs)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert jax.tree.structure(a) == jax.tree.structure(b)


def test_scaling_budget_is_a_multiple_of_its_intervals(capsys):
    """``--steps 1003`` built configs with ``eval_every = 200`` and ``total_steps = 1003``,
    which the config refuses (not a multiple): the budget is rounded down and said so."""
    from benchmarks import bench_scaling as bs

    assert [bs.run_budget(s) for s in (5, 1003, 20_000)] == [5, 1000, 20_000]
    cfgs = bs.tabular_configs(2, 1003)
    assert [(c.total_steps, c.eval_every, c.num_evals) for c in cfgs] == [(1000, 200, 5)] * 2
    with pytest.raises(ValueError, match="--steps must be at least 5"):
        bs.run_budget(4)
    with pytest.raises(SystemExit) as e:
        bs.main(["--steps", "3"])
    assert e.value.code == 2 and "--steps must be at least 5" in capsys.readouterr().err


def test_bench_deep_physics_options(capsys):
    """``--physics`` / ``--impl`` reach the config's ``task_options``; MJX's ``impl`` with the
    C engine is a command-line error before anything compiles."""
    from benchmarks import bench_deep as bd
    from envs import mujoco_c

    assert bd.PHYSICS == mujoco_c.PHYSICS_CHOICES and bd.IMPLS == tuple(mujoco_c.IMPL_PHYSICS)
    assert bd.bench_config(1).task_options == (("physics", "auto"),)
    assert bd.bench_config(1, "c").task_options == (("physics", "c"),)
    assert bd.bench_config(1, "warp").task_options == (("physics", "warp"),)
    assert bd.bench_config(1, "auto", "warp").task_options == (
        ("physics", "auto"),
        ("impl", "warp"),
    )
    with pytest.raises(ValueError, match="does not apply to physics='mjx'"):
        bd.task_options("mjx", "warp")
    with pytest.raises(ValueError, match="physics must be one of"):
        bd.bench_config(1, "gpu")
    with pytest.raises(ValueError, match="does not apply to physics='c'"):
        bd.task_options("c", "jax")
    with pytest.raises(SystemExit) as e:
        bd.main(["--physics", "c", "--impl", "warp"])
    assert e.value.code == 2 and "--impl" in capsys.readouterr().err


def test_profile_deep_reference_loops_are_the_config_field(monkeypatch):
    """The reference loops are ``early_stop=False`` in the traced config (the module global
    the profile used to set no longer exists, so its reference rows timed the early-stopping
    loops)."""
    from benchmarks import profile_deep as pd
    from pe_jax import imgep_deep

    seen = []

    def init(c, k):
        seen.append(("init", c.early_stop, c.task_options))
        return {"x": jnp.zeros(())}

    def run_evals(c, s, n):
        seen.append(("run", c.early_stop, c.task_options))
        return s, {"env_steps": jnp.zeros((n,), jnp.int32)}

    monkeypatch.setattr(imgep_deep, "init", init)
    monkeypatch.setattr(imgep_deep, "run_evals", run_evals)
    rows = pd.bench_interval("PointUMaze-v1", 1, 1000, [1.0], task_options=(("physics", "c"),))
    assert {r["impl"] for r in rows} == {"reference", "early-stop"}
    assert {(w, e) for w, e, _ in seen} == {
        ("init", False),
        ("run", False),
        ("init", True),
        ("run", True),
    }
    assert {o for *_, o in seen} == {(("physics", "c"),)}
    assert not hasattr(imgep_deep, "_EARLY_STOP")


def test_to_host_without_a_cpu_backend(monkeypatch):
    """With JAX_PLATFORMS=cuda there is no CPU backend: accelerator arrays still come to host."""

    class FakeAccelArray:  # what _to_host reads of a jax.Array on a GPU
        def __init__(self, data):
            self.data = data

        def devices(self):
            return {type("Dev", (), {"platform": "cuda"})()}

        def __array__(self, dtype=None, copy=None):
            return np.asarray(self.data, dtype=dtype)

    def no_cpu(backend=None):
        raise RuntimeError("Unknown backend cpu. Available backends are ['cuda']")

    monkeypatch.setattr(runner.jax, "local_devices", no_cpu)
    data = np.arange(6.0).reshape(2, 3)
    out = runner._to_host(FakeAccelArray(data))
    np.testing.assert_array_equal(out, data)
    assert isinstance(out, np.ndarray)


def test_state_digest_is_bitwise_equality():
    """Equal trees (device or host arrays, typed keys as their key data) have equal digests;
    one bit, a dtype, a shape or the leaf order changes it."""
    tree = {"a": jnp.arange(6, dtype=jnp.float32).reshape(2, 3), "k": jax.random.key(3),
            "n": np.int32(7)}  # fmt: skip
    d = runner.state_digest(tree)
    assert len(d) == 16 and d == runner.state_digest(jax.device_get(tree))
    flipped = np.asarray(tree["a"]).copy()
    flipped.view(np.uint32)[0, 1] ^= 1  # the last bit of one float
    others = [
        {**tree, "a": jnp.asarray(flipped)},
        {**tree, "a": tree["a"].astype(jnp.int32)},
        {**tree, "a": tree["a"].reshape(3, 2)},
        {**tree, "k": jax.random.key(4)},
        [tree["n"], tree["a"], tree["k"]],
    ]
    assert len({d, *map(runner.state_digest, others)}) == 1 + len(others)
