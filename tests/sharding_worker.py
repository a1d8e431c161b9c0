"""Subprocess body of ``tests/test_sharding.py``: checks that need forced host devices.

``XLA_FLAGS=--xla_force_host_platform_device_count=N`` must be set before JAX is imported, so
these checks run in a fresh interpreter::

    python tests/sharding_worker.py DEVICES CHECK [CHECK ...]
    python tests/sharding_worker.py DEVICES multihost OUT.npz   # under JAX_* cluster variables

Each check raises ``AssertionError`` on failure and prints ``ok CHECK`` on success.
"""

from __future__ import annotations

import os
import sys

N_DEVICES = int(sys.argv[1])
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={N_DEVICES}"
)
os.environ["JAX_PLATFORMS"] = "cpu"
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from experiments import distributed  # noqa: E402

if sys.argv[2] == "multihost":
    assert distributed.initialize(), "cluster variables not picked up"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

from experiments import runner  # noqa: E402
from tests import toy_trainer as toy  # noqa: E402


def reference(trainer, configs, keys) -> dict[str, np.ndarray]:
    """Unsharded results: plain ``jit(vmap(...))`` of the whole arm on one device."""
    config = jax.tree.map(jnp.asarray, runner.stack_configs(configs))
    n = int(configs[0].num_evals)
    state = jax.jit(jax.vmap(trainer.init))(config, keys)
    state, metrics = jax.jit(jax.vmap(lambda c, s: trainer.run_evals(c, s, n)))(config, state)
    final = jax.jit(jax.vmap(trainer.final_metrics))(config, state)
    out = runner._flatten(jax.tree.map(np.asarray, metrics))
    for name, value in runner._flatten(jax.tree.map(np.asarray, final)).items():
        out[f"final_{name}" if name in out else name] = value
    return out


def assert_equal(a: dict, b: dict, what: str) -> None:
    """Same names, shapes, dtypes and bits."""
    assert sorted(a) == sorted(b), (what, sorted(a), sorted(b))
    for k in a:
        assert a[k].shape == b[k].shape and a[k].dtype == b[k].dtype, (what, k)
        assert np.array_equal(a[k], b[k]), (what, k, a[k], b[k])


def check_bitwise(trainer, configs, seed: int, chunk: int | None, alone: bool = True) -> None:
    """Sharded over all devices (chunked) == one device (one chunk) == unsharded reference, for
    the same keys; with ``alone``, the last run on its own gives the same row."""
    n = len(configs)
    keys = jax.random.split(jax.random.key(seed), n)
    assert len(jax.local_devices()) == N_DEVICES
    sharded = runner.run_arm(configs, keys, chunk_evals=chunk, trainer=trainer)
    one = runner.run_arm(configs, keys, trainer=trainer, mesh=Mesh(jax.devices()[:1], ("runs",)))
    ref = reference(trainer, configs, keys)
    for v in sharded.values():
        assert v.shape[0] == n, "padding not dropped"
    assert_equal(sharded, ref, f"sharded vs reference, n={n}")
    assert_equal(one, ref, f"one device vs reference, n={n}")
    if alone:  # every run is independent of its batch: run n-1 alone (padded to 4) == row n-1
        single = runner.run_arm(configs[-1:], keys[-1:], trainer=trainer)
        assert_equal({k: v[-1:] for k, v in sharded.items()}, single, "last run alone")


def check_placement(trainer, configs, seed: int) -> None:
    """Configs, keys, state and metrics are split over the devices, one block per device."""
    keys = jax.random.split(jax.random.key(seed), len(configs))
    plan = runner.plan_arm(configs, keys, trainer=trainer)
    assert plan.n_pad % N_DEVICES == 0 and plan.n_pad >= plan.n_runs
    block = plan.n_pad // N_DEVICES
    state = runner.init_arm(plan)
    state, metrics = runner.run_chunk(plan, state, 1)
    trees = {
        "config": plan.config_leaves,
        "keys": plan.key_data,
        "state": state,
        "metrics": metrics,
    }
    for what, tree in trees.items():
        for leaf in jax.tree.leaves(tree):
            sharding = leaf.sharding
            assert isinstance(sharding, NamedSharding), (what, sharding)
            assert sharding.spec == P("runs"), (what, sharding.spec)
            shards = leaf.addressable_shards
            assert len(shards) == N_DEVICES, (what, len(shards))
            assert len({s.device for s in shards}) == N_DEVICES, what
            starts = sorted(s.index[0].start or 0 for s in shards)
            assert starts == [i * block for i in range(N_DEVICES)], (what, starts)
            for s in shards:
                assert s.data.shape == (block, *leaf.shape[1:]), (what, s.data.shape)
                assert s.data.devices() == {s.device}, what
    # the carried state's shards hold the runs they claim: shard i == rows of the full array
    full = np.asarray(jax.random.key_data(state.key)) if hasattr(state, "key") else None
    if full is not None:
        for s in state.key.addressable_shards:
            np.testing.assert_array_equal(np.asarray(jax.random.key_data(s.data)), full[s.index[0]])


def check_plan_against_reference(trainer, configs, seed: int, exact: bool = True) -> None:
    """One sharded pass (all intervals in one chunk) placed as claimed and equal bit for bit to
    the unsharded reference: two compilations of the loop in all. ``exact=False`` (the deep
    trainer): the same names, shapes and dtypes, every value finite, but not the same bits:
    the partitioned program rounds its matrix products otherwise than a one-device vmap (seen
    here: actor losses 3e-5 apart after one interval, a whole-arm and a per-device-block vmap
    alike), and the roll-outs amplify that into other visits."""
    keys = jax.random.split(jax.random.key(seed), len(configs))
    plan = runner.plan_arm(configs, keys, trainer=trainer)
    block = plan.n_pad // N_DEVICES
    state = runner.init_arm(plan)
    state, metrics = runner.run_chunk(plan, state, plan.num_evals)
    final = runner.final_arm(plan, state)
    for what, tree in {"state": state, "metrics": metrics, "final": final}.items():
        for leaf in jax.tree.leaves(tree):
            assert leaf.sharding.spec == P("runs"), (what, leaf.sharding)
            assert len({s.device for s in leaf.addressable_shards}) == N_DEVICES, what
            assert all(s.data.shape[0] == block for s in leaf.addressable_shards), what
    got = runner._flatten(jax.tree.map(lambda x: runner.fetch_local(x, plan.n_runs), metrics))
    for name, value in runner._flatten(
        jax.tree.map(lambda x: runner.fetch_local(x, plan.n_runs), final)
    ).items():
        got[f"final_{name}" if name in got else name] = value
    ref = reference(trainer, configs, keys)
    if exact:
        assert_equal(got, ref, "sharded vs reference")
        return
    assert sorted(got) == sorted(ref), (sorted(got), sorted(ref))
    for k in got:
        assert got[k].shape == ref[k].shape and got[k].dtype == ref[k].dtype, k
        assert np.all(np.isfinite(got[k])), k


def tabular_configs(n: int):
    """Tiny FourRooms budgets, runs differing in ε (array leaf)."""
    import pe_jax

    eps = [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    return [
        pe_jax.config("MiniGrid-FourRooms-v0", total_steps=600, eval_every=200, eps=eps[i % 7])
        for i in range(n)
    ]


def deep_configs(n: int, physics: str = "mjx"):
    """Tiny FetchReach DDPG + HER budgets, runs alternating post-exploration on / off, on MJX
    (sharded over the devices) or on the C engine (kept on one device by the sweep)."""
    import pe_jax

    return [
        pe_jax.config(
            "FetchReach-v4",
            total_steps=200,
            eval_every=100,
            hidden=(16, 16),
            batch_size=8,
            n_batches=2,
            n_test_rollouts=1,
            post_explore=float(i % 2),
            task_options=(("physics", physics),),
        )
        for i in range(n)
    ]


def main() -> None:
    """Run the checks named on the command line."""
    for check in sys.argv[2:]:
        if check == "toy":
            check_bitwise(toy, toy.make_configs(4), seed=4, chunk=3, alone=False)
            check_bitwise(toy, toy.make_configs(6), seed=6, chunk=3)
        elif check == "toy_placement":
            check_placement(toy, toy.make_configs(6), seed=3)
            check_placement(toy, toy.make_configs(8), seed=4)
        elif check == "tabular":
            import pe_jax

            trainer = pe_jax.trainer(tabular_configs(1)[0])
            check_plan_against_reference(trainer, tabular_configs(6), seed=1)
        elif check == "tabular_full":
            import pe_jax

            trainer = pe_jax.trainer(tabular_configs(1)[0])
            check_bitwise(trainer, tabular_configs(6), seed=1, chunk=2)
            check_bitwise(trainer, tabular_configs(4), seed=2, chunk=None)
            check_placement(trainer, tabular_configs(6), seed=2)
        elif check == "deep":
            import pe_jax

            trainer = pe_jax.trainer(deep_configs(1)[0])
            check_plan_against_reference(trainer, deep_configs(3), seed=3, exact=False)
        elif check == "deep_c_mesh":
            from experiments.arms import arm_mesh

            mesh = arm_mesh(deep_configs(3, physics="c"))
            assert mesh is not None and mesh.devices.size == 1, mesh
            assert arm_mesh(deep_configs(3)) is None  # MJX: sharded over every device
        elif check == "multihost":
            out_path = sys.argv[3]
            configs = toy.make_configs(7)
            keys = jax.random.split(jax.random.key(11), 7)
            res = runner.run_arm(configs, keys, chunk_evals=3, trainer=toy)
            res["run_index"] = distributed.local_runs(len(configs))
            res["n_devices"] = np.array(len(jax.devices()))
            res["process"] = np.array(distributed.process_index())
            np.savez(out_path, **res)
            break
        else:
            raise SystemExit(f"unknown check {check!r}")
        print("ok", check, flush=True)


if __name__ == "__main__":
    main()
