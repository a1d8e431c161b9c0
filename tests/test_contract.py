"""The trainer contract shared by the tabular and the deep trainer: one protocol, one
dispatch, one state style, one set of metric names, one goal-space interface, an acyclic
import graph, and the loop switch of the deep trainer as a static config field."""

from __future__ import annotations

import ast
import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pe_jax
from pe_jax import contract, goal_bins, goal_space, imgep, imgep_deep
from tests.test_ddpg_toy import toy_config

ROOT = pathlib.Path(pe_jax.__file__).resolve().parent
TAB = dict(total_steps=400, eval_every=200)


def _tab():
    return pe_jax.config("MiniGrid-LavaGapS5-v0", **TAB)


def test_both_trainers_implement_the_protocol():
    for module in (imgep, imgep_deep):
        assert isinstance(module, contract.Trainer), module.__name__
    assert pe_jax.trainer(_tab()) is imgep
    assert pe_jax.trainer(toy_config()) is imgep_deep


def test_one_dispatch():
    """``train`` is ``trainer(config).train``: the dispatch is written once."""
    src = (ROOT / "__init__.py").read_text()
    assert src.count("isinstance(config, TabularConfig)") == 0
    assert src.count("TRAINERS.get(type(config))") == 1
    with pytest.raises(TypeError, match="expected a config from pe_jax.config"):
        pe_jax.train(object(), jax.random.key(0))


def test_one_state_style():
    for module in (imgep, imgep_deep):
        assert dataclasses.is_dataclass(module.TrainState), module.__name__
        assert hasattr(module.TrainState, "replace")
        assert not hasattr(module.TrainState, "_fields")  # not a NamedTuple


@pytest.mark.parametrize("which", ["tabular", "deep"])
def test_one_set_of_metric_names(which):
    """``final_metrics`` names a quantity as ``run_evals`` does; ``train`` merges them with the
    ``final_<name>`` rule, the names the recorded results files store."""
    cfg = _tab() if which == "tabular" else toy_config()
    tr = pe_jax.trainer(cfg)
    key = jax.random.key(2)
    # the names are those of the traced programs' outputs: shapes suffice (nothing compiles)
    state = jax.eval_shape(tr.init, cfg, key)
    state, per_eval = jax.eval_shape(lambda s: tr.run_evals(cfg, s, cfg.num_evals), state)
    final = jax.eval_shape(lambda s: tr.final_metrics(cfg, s), state)
    assert "visit_counts" in final
    assert not any(k.startswith("final_") for k in final)
    _, full = jax.eval_shape(pe_jax.train, cfg, key)
    assert full.keys() == contract.merge_metrics(per_eval, final).keys()
    if which == "tabular":  # the names of docs/recorded/sweep/fig3 files
        assert {"visit_counts", "final_visit_counts", "final_trace_pos"} <= set(full)
        assert set(final) <= set(per_eval)
    else:  # the names of docs/recorded/sweep/fig5 files
        assert "visit_counts" in full and "final_visit_counts" not in full


def test_goal_spaces_share_one_interface():
    counts = jnp.asarray([0, 3, 1, 0], jnp.int32)
    cells = goal_space.GoalSpace(counts, blocked=jnp.zeros((2, 2), bool))
    bins = goal_bins.BinnedGoalSpace(counts, jnp.zeros(2), jnp.ones(2), 2)
    for gs in (cells, bins):
        assert isinstance(gs, goal_space.GoalSpaceLike)
        assert int(gs.coverage()) == 2
        np.testing.assert_allclose(
            float(gs.entropy()), -(0.75 * np.log(0.75) + 0.25 * np.log(0.25))
        )
        grid = gs.grid()
        assert grid.blocked.shape == (2, 2) and grid.counts is counts
    assert int(bins.index(jnp.asarray([0.2, 0.7]))) == 1  # bin (0, 1)
    assert int(cells.index(jnp.int32(3))) == 3
    assert (
        int(bins.add(jnp.asarray([[0.9, 0.9], [0.1, 0.1]]), jnp.asarray([True, False])).counts[3])
        == 1
    )
    assert int(cells.add(jnp.asarray([0, 0])).counts[0]) == 2
    g = cells.sample(jax.random.key(0), 0.0)
    assert int(g) in (1, 2)
    p = bins.sample(jax.random.key(0), 0.0)
    assert int(bins.index(p)) in (1, 2)


def _imports(path: pathlib.Path) -> set[str]:
    """``pe_jax`` modules imported anywhere in ``path`` (function-level imports included)."""
    names = {p.stem for p in ROOT.glob("*.py")} | {"agents"}
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("pe_jax.")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "pe_jax":
                out |= {f"pe_jax.{a.name}" for a in node.names if a.name in names}
            elif node.module.startswith("pe_jax."):
                out.add(node.module)
    return out


def test_import_graph_has_no_cycle():
    """No module imports back a module that imports it (no registration by side effect)."""
    graph = {}
    for path in [*ROOT.glob("*.py"), *(ROOT / "agents").glob("*.py")]:
        if path.name == "__init__.py":
            continue
        rel = path.relative_to(ROOT.parent).with_suffix("")
        graph[".".join(rel.parts)] = _imports(path)
    state: dict[str, int] = {}

    def visit(node, stack):
        state[node] = 1
        for nxt in graph.get(node, ()):
            assert state.get(nxt) != 1, " -> ".join([*stack, node, nxt])
            if nxt not in state:
                visit(nxt, [*stack, node])
        state[node] = 2

    for node in graph:
        if node not in state:
            visit(node, [])
    assert "pe_jax.adaptive" not in graph["pe_jax.post_explore"]
    assert "pe_jax.config" not in graph["pe_jax.config_tabular"] | graph["pe_jax.config_deep"]


def test_loop_machinery_has_its_own_module():
    from pe_jax import loops
    from pe_jax.agents import tabular_q

    src = pathlib.Path(tabular_q.__file__).read_text()
    assert "custom_vmap" not in src and "def masked_while" not in src
    assert callable(loops.masked_while) and callable(loops.take)


def test_early_stop_is_a_static_config_field():
    """The loop structure of the deep trainer is part of the compiled program's key: one
    jitted function traces both, and each gives its own program."""
    assert not hasattr(imgep_deep, "_EARLY_STOP")
    cfg = toy_config()
    assert cfg.early_stop is True
    ref = cfg.replace(early_stop=False)
    leaves, treedef = jax.tree.flatten(cfg)
    assert treedef != jax.tree.structure(ref)  # static: in the treedef, so in every cache key
    f = jax.jit(pe_jax.train)
    key = jax.random.key(0)
    assert f.lower(cfg, key).as_text() != f.lower(ref, key).as_text()
    with pytest.raises(ValueError, match="'early_stop' must be a bool"):
        toy_config(early_stop=1)


def test_declared_bounds_validate_both_configs():
    """Every field of both configs declares its check (one validator), but the free-form
    ones checked in ``__post_init__``."""
    free = {"task", "hidden", "task_options"}
    for cls in (pe_jax.config_tabular.TabularConfig, pe_jax.config_deep.DeepConfig):
        for f in dataclasses.fields(cls):
            if f.name not in free:
                assert f.metadata.get("check") is not None, (cls.__name__, f.name)
    for src in ("config_tabular.py", "config_deep.py"):
        text = (ROOT / src).read_text()
        assert "check_range(" not in text and "Tracer" not in text, src
