"""pe_jax.stack_configs: the recipe for a sweep over hyper-parameters as one vmap."""

import jax
import numpy as np
import pytest

import pe_jax

TASK = "MiniGrid-LavaGapS5-v0"
SMALL = dict(total_steps=400, eval_every=200)


def test_vmap_over_stacked_eps_equals_separate_runs_bitwise():
    values = [0.0, 0.1, 0.3]
    configs = [pe_jax.config(TASK, eps=e, **SMALL) for e in values]
    keys = jax.random.split(jax.random.key(3), len(values))
    stacked = pe_jax.stack_configs(configs)
    assert np.asarray(stacked.eps).shape == (3,) and stacked.total_steps == 400
    _, swept = jax.jit(jax.vmap(pe_jax.train))(stacked, keys)
    one = jax.jit(pe_jax.train)
    for i, cfg in enumerate(configs):
        _, ref = one(cfg, keys[i])
        assert set(ref) == set(swept)
        for name, value in ref.items():
            got = np.asarray(swept[name][i])
            assert got.tobytes() == np.asarray(value).tobytes(), (values[i], name)
    # the three values give three different runs
    assert len({np.asarray(swept["visit_counts"][i]).tobytes() for i in range(3)}) == 3


def test_stack_configs_names_a_differing_static_field():
    a = pe_jax.config(TASK, **SMALL)
    with pytest.raises(ValueError, match=r"'go_limit' differs: configs\[0\].go_limit = 100"):
        pe_jax.stack_configs([a, a.replace(go_limit=20)])
    with pytest.raises(ValueError, match="at least one config"):
        pe_jax.stack_configs([])


def test_a_list_field_names_the_recipe():
    with pytest.raises(ValueError, match=r"'eps' got a list.*pe_jax\.stack_configs"):
        pe_jax.config(TASK, eps=[0.0, 0.1, 0.3])


def test_an_array_field_names_the_recipe():
    cfg = pe_jax.config(TASK, eps=np.array([0.0, 0.1, 0.3]), **SMALL)
    with pytest.raises(ValueError, match=r"'eps' has shape \(3,\).*pe_jax\.stack_configs"):
        jax.jit(pe_jax.train)(cfg, jax.random.key(0))


def test_train_given_a_list_names_the_recipe():
    configs = [pe_jax.config(TASK, eps=e, **SMALL) for e in (0.0, 0.1)]
    with pytest.raises(TypeError, match=r"pe_jax\.stack_configs"):
        pe_jax.train(configs, jax.random.key(0))
