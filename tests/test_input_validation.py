"""Bad input gets a clear error naming the field: configs, trainers given a swept leaf, the
gymnasium adapter and the gridworld's options.

Fast (no MJX task is compiled): configs are only built and the trainers run on tiny
gridworld or toy configs.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import pe_jax

TAB = "MiniGrid-FourRooms-v0"
DEEP = "FetchReach-v4"  # only configs are built: no MJX model is loaded or compiled
INF = math.inf


# --- config validation ------------------------------------------------------------------


def test_deep_unreadable_leaf_does_not_switch_off_the_other_checks():
    """One leaf that is not a number (``None``, a placeholder as in a vmap ``in_axes`` tree)
    used to skip the range checks of *every* leaf: ``gamma=5`` was accepted."""
    cfg = pe_jax.config(DEEP)
    with pytest.raises(ValueError, match="'gamma'"):
        cfg.replace(tau=None, gamma=5.0)
    with pytest.raises(ValueError, match="'random_eps'"):
        cfg.replace(lr_actor=None, random_eps=2.0)
    assert cfg.replace(tau=None).tau is None  # placeholders themselves stay allowed


@pytest.mark.parametrize(
    "task, overrides, field",
    [
        (TAB, dict(eps="0.1"), "eps"),
        (TAB, dict(alpha=None), "alpha"),
        (TAB, dict(eps=[0.1, 5.0]), "eps"),
        (TAB, dict(tau=(0.1,)), "tau"),
        (TAB, dict(layout_seed="3"), "layout_seed"),
        (TAB, dict(gamma=1 + 2j), "gamma"),
        (DEEP, dict(gamma="0.9"), "gamma"),
        (DEEP, dict(lr_actor=None), "lr_actor"),
        (DEEP, dict(tau=[0.1, 0.2]), "tau"),
    ],
)
def test_config_refuses_non_numeric_leaves(task, overrides, field):
    """``pe_jax.config`` accepted strings, ``None``, lists and complex numbers for the float
    hyper-parameters silently (the run then failed inside the trace, or never)."""
    with pytest.raises(ValueError, match=f"'{field}'"):
        pe_jax.config(task, **overrides)


def test_config_still_accepts_numbers_and_arrays():
    for v in (0, 0.3, np.float32(0.3), np.array([0.0, 0.3]), jnp.asarray(0.3), True):
        pe_jax.config(TAB, eps=v)
    pe_jax.config(DEEP, tau=np.array([0.0, 0.5]), post_explore=jnp.asarray(0.0))


@pytest.mark.parametrize(
    "task, overrides, field",
    [
        (TAB, dict(p_pe=INF), "p_pe"),  # was OverflowError: cannot convert float infinity
        (TAB, dict(p_pe=INF, pe_rule="novelty"), "p_pe"),  # was accepted
        (TAB, dict(tau=INF), "tau"),  # was accepted; p(g) is NaN where n(g) = 1
        (TAB, dict(pe_beta=INF, pe_rule="novelty"), "pe_beta"),  # NaN lengths
        (DEEP, dict(tau=INF), "tau"),
        (DEEP, dict(pe_beta=INF, pe_rule="novelty"), "pe_beta"),
        (DEEP, dict(pe_scale_cap=INF, pe_rule="novelty"), "pe_scale_cap"),  # OverflowError
        (DEEP, dict(buffer_slack=INF), "buffer_slack"),  # OverflowError at init, late
    ],
)
def test_infinite_values_name_the_field(task, overrides, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        pe_jax.config(task, **overrides)


def test_infinite_tau_would_give_nan_goal_probabilities():
    """Why ``tau = inf`` is refused: ``(1/n)^tau`` is computed as ``exp(-tau log n)``, NaN at
    ``n = 1`` (``inf · 0``)."""
    from pe_jax import goal_bins, goal_space

    counts = jnp.array([0, 1, 3], jnp.int32)
    assert np.isnan(np.asarray(goal_space.goal_probs(goal_space.GoalSpace(counts), INF))).any()
    assert np.isnan(np.asarray(goal_bins.bin_probs(counts, INF))).any()


def test_infinite_cap_with_explicit_slot_is_fine():
    cfg = pe_jax.config(DEEP, pe_rule="novelty", pe_scale_cap=INF, max_pe_len=60)
    assert cfg.pe_slot_len == 60
    assert pe_jax.config(TAB, pe_rule="novelty", pe_scale_cap=INF).max_pe_len == 100


@pytest.mark.parametrize("task", [TAB, DEEP])
def test_task_given_twice(task):
    """``pe_jax.config(name, task=...)`` was a ``TypeError`` about ``for_task`` arguments."""
    with pytest.raises(ValueError, match="'task'"):
        pe_jax.config(task, task="MiniGrid-LavaGapS5-v0")


# --- pe_jax.train with a swept leaf that is not vmapped ----------------------------------


def test_tabular_train_refuses_non_scalar_leaf():
    """A config holding a sweep (``eps`` of shape ``(2,)``) given to ``train`` without a vmap
    over it failed inside the trace ("Cannot broadcast to shape with fewer dimensions")."""
    cfg = pe_jax.config(
        "MiniGrid-LavaGapS5-v0", total_steps=200, eval_every=100, eps=np.array([0.1, 0.3])
    )
    with pytest.raises(ValueError, match="'eps'.*shape \\(2,\\)"):
        jax.jit(pe_jax.train)(cfg, jax.random.key(0))
    with pytest.raises(ValueError, match="'eps'"):
        jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))(cfg, jax.random.split(jax.random.key(0)))


def test_deep_init_refuses_non_scalar_leaf():
    from tests.test_ddpg_toy import toy_config

    cfg = toy_config(gamma=np.array([0.9, 0.98]))
    with pytest.raises(ValueError, match="'gamma'.*shape \\(2,\\)"):
        pe_jax.trainer(cfg).init(cfg, jax.random.key(0))


def test_vmapped_sweep_still_runs_init():
    """The documented sweep: leaves vmapped over, each trace sees scalars."""
    cfg = pe_jax.config("MiniGrid-LavaGapS5-v0", total_steps=200, eval_every=100)
    init = pe_jax.trainer(cfg).init
    keys = jax.random.split(jax.random.key(0), 2)
    st = jax.vmap(lambda e, k: init(cfg.replace(eps=e), k))(jnp.array([0.1, 0.3]), keys)
    assert st.counts.shape[0] == 2


# --- envs ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grid_env():
    from envs.gym_adapter import GymAdapter

    return GymAdapter(envs.make("MiniGrid-LavaGapS5-v0"), seed=0)


@pytest.mark.parametrize("bad", [2.7, 2.0, "2", np.array([2]), np.float32(1.0)])
def test_gym_adapter_refuses_non_integer_actions(grid_env, bad):
    """A fractional action was truncated (2.7 -> forward) and "2" parsed, silently; a (1,)
    array raised a bare ``TypeError``. ``Discrete(7).contains`` refuses all of them."""
    grid_env.reset()
    assert not grid_env.action_space.contains(bad)
    with pytest.raises(ValueError, match="not in Discrete"):
        grid_env.step(bad)


@pytest.mark.parametrize(
    "good, same_as",
    [(2, 2), (np.int64(2), 2), (np.array(2, np.int32), 2), (jnp.int32(2), 2), (True, 1)],
)
def test_gym_adapter_accepts_integer_actions(grid_env, good, same_as):
    grid_env.reset(seed=3)
    obs, *_ = grid_env.step(good)
    grid_env.reset(seed=3)
    ref, *_ = grid_env.step(same_as)
    np.testing.assert_array_equal(obs, ref)


@pytest.mark.parametrize("field", ["buffer_slack", "clip_obs", "clip_range", "norm_eps"])
def test_deep_float_fields_refuse_numeric_strings(field):
    """``check_range`` parsed ``"2"`` as 2.0, so ``buffer_slack="2"`` passed and failed later
    in ``buffer_episodes`` (``'2' * size / slot_len``: a ``TypeError``)."""
    with pytest.raises(ValueError, match=f"'{field}' must be a number"):
        pe_jax.config(DEEP, **{field: "2"})


def test_deep_fixed_rule_refuses_a_slot_shorter_than_n_pe():
    """``max_pe_len`` is the post-exploration slot, and adaptive lengths are clipped to it, but
    the fixed rule's ``n_pe`` was not: with ``n_pe=5, max_pe_len=1`` on the toy task a goal
    reached at step 1 gave episodes of 1 + 5 steps under ``"fixed"`` and 1 + 1 under
    ``"quantile"`` with ``q = 1`` (documented to be exactly ``fixed``). The tabular config
    refuses the same mismatch ("raise max_pe_len")."""
    from tests.test_ddpg_toy import toy_config

    with pytest.raises(ValueError, match="'max_pe_len'"):
        toy_config(n_pe=5, max_pe_len=1)
    with pytest.raises(ValueError, match="'max_pe_len'"):
        pe_jax.config(DEEP, max_pe_len=10)  # FetchReach n_pe = 30
    assert toy_config(n_pe=5, max_pe_len=5).pe_slot_len == 5
    assert toy_config(n_pe=5, max_pe_len=1, pe_rule="quantile").pe_slot_len == 1
    assert toy_config(n_pe=5, max_pe_len=8).slot_len == 28


@pytest.mark.parametrize("bad", [True, 2.5, "100", 0])
def test_gridworld_max_steps_must_be_a_positive_int(bad):
    """``max_steps=True`` was taken as 1 (a bool is an ``int``), silently."""
    with pytest.raises(ValueError, match="max_steps must be a positive int"):
        envs.make("MiniGrid-LavaGapS5-v0", max_steps=bad)
    assert envs.make("MiniGrid-LavaGapS5-v0", max_steps=np.int64(7)).max_steps == 7


def test_deep_task_options_must_be_hashable():
    """An unhashable option value (a list) was accepted and failed when the trainer built the
    task (``TypeError: unhashable type: 'list'``, from the task cache / jit's static data)."""
    with pytest.raises(ValueError, match="'task_options'"):
        pe_jax.config(DEEP, task_options=(("contacts", ["none"]),))
    assert pe_jax.config(DEEP, task_options=(("contacts", "none"),)).task_options


def test_deep_novelty_slot_default_does_not_depend_on_the_builder():
    """``max_pe_len=None`` means ``ceil(n_pe · max(1, pe_scale_cap))`` with ``pe_rule="novelty"``
    (class docstring), but only ``for_task`` applied it: ``cfg.replace(pe_rule="novelty")`` kept a
    slot of ``n_pe``, so novelty could never lengthen post-exploration."""
    built = pe_jax.config(DEEP, pe_rule="novelty")
    replaced = pe_jax.config(DEEP).replace(pe_rule="novelty")
    assert built.pe_slot_len == 60  # ceil(30 · 2)
    assert replaced.pe_slot_len == built.pe_slot_len
    assert replaced.slot_len == built.slot_len
    assert pe_jax.config(DEEP).replace(pe_rule="quantile").pe_slot_len == 30
    with pytest.raises(ValueError, match="'pe_scale_cap'"):
        pe_jax.config(DEEP).replace(pe_rule="novelty", pe_scale_cap=INF)


def test_config_classes_refuse_the_other_kind_of_task():
    """``DeepConfig.for_task`` accepted a MiniGrid id (the trainer then failed at trace time:
    a ``GridTask`` has no ``observation_size``); ``TabularConfig.for_task`` on a continuous
    task built the task first and failed with an ``AttributeError`` (no ``max_steps``)."""
    import tests.test_ddpg_toy  # noqa: F401  (registers ToyReach-v0, a pure-JAX task)
    from pe_jax.config_deep import DeepConfig
    from pe_jax.config_tabular import TabularConfig

    with pytest.raises(ValueError, match="'task'"):
        DeepConfig.for_task("MiniGrid-FourRooms-v0")
    with pytest.raises(ValueError, match="'task'"):
        TabularConfig.for_task("ToyReach-v0")
    assert DeepConfig.for_task("ToyReach-v0").task == "ToyReach-v0"


@pytest.mark.parametrize("field", ["buffer_slack", "clip_obs", "clip_range", "norm_eps"])
def test_deep_static_float_fields_must_be_numbers(field):
    """These static fields are floats; an array was accepted (elementwise range check) and
    then clipped or normalised per dimension, silently."""
    with pytest.raises(ValueError, match=f"'{field}' must be a number"):
        pe_jax.config(DEEP, **{field: np.array([2.0, 3.0])})
    assert getattr(pe_jax.config(DEEP, **{field: np.float32(2.0)}), field) == 2.0
    assert getattr(pe_jax.config(DEEP, **{field: 2}), field) == 2
