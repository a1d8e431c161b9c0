"""TabularConfig: paper defaults per task, validation naming the field, pytree behaviour."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pe_jax
from pe_jax.config_tabular import TabularConfig


@pytest.mark.parametrize(
    "task, T, total, every, layout",
    [
        ("MiniGrid-FourRooms-v0", 100, 500_000, 10_000, "paper"),
        ("MiniGrid-LavaCrossingS9N1-v0", 324, 50_000, 1_000, "drawn"),
        ("MiniGrid-LavaGapS7-v0", 196, 20_000, 400, "drawn"),
    ],
)
def test_paper_defaults(task, T, total, every, layout):
    cfg = pe_jax.config(task)
    assert isinstance(cfg, TabularConfig)
    assert (cfg.go_limit, cfg.total_steps, cfg.eval_every, cfg.layout) == (T, total, every, layout)
    assert cfg.num_evals == 50
    assert (cfg.eps, cfg.alpha, cfg.gamma, cfg.tau, cfg.p_pe, cfg.her_fraction) == (
        0.1,
        0.1,
        0.99,
        0.0,
        0.5,
        0.5,
    )
    assert cfg.max_pe_len == -(-T // 2)  # ceil(p_pe · T)
    assert cfg.rollout_len == T + cfg.max_pe_len


@pytest.mark.parametrize(
    "task",
    ["MiniGrid-LavaGapS5-v0", "MiniGrid-SimpleCrossingS9N2-v0", "MiniGrid-LavaCrossingS11N5-v0"],
)
def test_other_minigrid_ids_have_defaults(task):
    import envs

    cfg = pe_jax.config(task)
    assert cfg.go_limit == envs.make(task).max_steps
    assert cfg.num_evals == 50 and cfg.layout == "drawn"


@pytest.mark.parametrize(
    "overrides, field",
    [
        (dict(eps=1.5), "eps"),
        (dict(eps=-0.1), "eps"),
        (dict(alpha=float("nan")), "alpha"),
        (dict(gamma=2.0), "gamma"),
        (dict(tau=-1.0), "tau"),
        (dict(her_fraction=1.2), "her_fraction"),
        (dict(post_explore=3.0), "post_explore"),
        (dict(total_steps=-5), "total_steps"),
        (dict(total_steps=1000, eval_every=2000), "eval_every"),
        (dict(go_limit=0), "go_limit"),
        (dict(actions="diagonal"), "actions"),
        (dict(pe_rule="sometimes"), "pe_rule"),
        (dict(layout="random"), "layout"),
        (dict(tie_break="last"), "tie_break"),
        (dict(layout_seed=1.5), "layout_seed"),
        (dict(p_pe=0.9, max_pe_len=10), "p_pe"),
        (dict(eps=np.array([0.1, 1.1])), "eps"),
    ],
)
def test_bad_values_name_the_field(overrides, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        pe_jax.config("MiniGrid-FourRooms-v0", **overrides)


@pytest.mark.parametrize("field", ["count_start", "her_unique", "evaluate"])
def test_bool_fields_refuse_non_bools(field):
    for bad in (1, 0, "no"):
        with pytest.raises(ValueError, match=rf"'{field}' must be a bool, got {bad!r}"):
            pe_jax.config("MiniGrid-FourRooms-v0", **{field: bad})
    assert getattr(pe_jax.config("MiniGrid-FourRooms-v0", **{field: False}), field) is False


def test_unknown_field_and_task():
    with pytest.raises(ValueError, match="epsilon"):
        pe_jax.config("MiniGrid-FourRooms-v0", epsilon=0.1)
    with pytest.raises(ValueError, match="task"):
        pe_jax.config("MiniGrid-NoSuchTask-v0")
    with pytest.raises(ValueError, match="layout"):
        pe_jax.config("MiniGrid-LavaGapS7-v0", layout="paper")


def test_frozen_and_replace_validates():
    cfg = pe_jax.config("MiniGrid-FourRooms-v0")
    with pytest.raises(AttributeError):
        cfg.eps = 0.3  # frozen
    assert cfg.replace(eps=0.3).eps == 0.3
    with pytest.raises(ValueError, match="'eps'"):
        cfg.replace(eps=2.0)


def test_static_fields_and_leaves():
    cfg = pe_jax.config("MiniGrid-FourRooms-v0", total_steps=1000, eval_every=500)
    leaves, treedef = jax.tree_util.tree_flatten(cfg)
    assert len(leaves) >= 8  # eps, alpha, gamma, tau, p_pe, her_fraction, post_explore, seed
    cfg2 = jax.tree_util.tree_unflatten(treedef, leaves)
    assert cfg2 == cfg
    # a float hyper-parameter can be vmapped over without touching the static fields
    out = jax.vmap(lambda e: cfg.replace(eps=e).eps * 2)(jnp.array([0.0, 0.1, 0.3]))
    np.testing.assert_allclose(out, [0.0, 0.2, 0.6])
    assert "total_steps" not in [str(p) for p in jax.tree_util.tree_leaves_with_path(cfg)]


def test_max_pe_len_follows_swept_p_pe():
    cfg = pe_jax.config("MiniGrid-FourRooms-v0", p_pe=np.array([0.25, 0.75]))
    assert cfg.max_pe_len == 75


@pytest.mark.parametrize("task", ["MiniGrid-FourRooms-v0", "FetchReach-v4"])
def test_budget_must_be_whole_evaluation_intervals(task):
    # 12345 // 5000 = 2 intervals: 2345 steps of the budget would be dropped silently
    with pytest.raises(ValueError, match="'total_steps' = 12345") as err:
        pe_jax.config(task, total_steps=12345, eval_every=5000)
    msg = str(err.value)
    assert "'eval_every' = 5000" in msg
    assert "total_steps=10000 or 15000" in msg
    assert "eval_every=4115" in msg  # the divisor of 12345 nearest to 5000
    assert pe_jax.config(task, total_steps=15000, eval_every=5000).num_evals == 3
    with pytest.raises(ValueError, match="total_steps=1000 or 2000"):
        pe_jax.config(task).replace(total_steps=1500, eval_every=1000)


def test_paper_experiment_configs_are_whole_intervals():
    """Every run of every figure config (full and smoke budgets) builds under the check."""
    from experiments.arms import default_make_config
    from experiments.specs import expand, load_configs

    cfgs = load_configs()
    n = 0
    for smoke in (False, True):
        for arm in expand(cfgs, list(cfgs), smoke=smoke):
            for ov in arm.overrides:
                cfg = default_make_config(arm.task, **ov)
                assert cfg.total_steps % cfg.eval_every == 0
                n += 1
    assert n >= 20
