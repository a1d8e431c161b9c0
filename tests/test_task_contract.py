"""Every registered task satisfies the contract of ``envs.base`` (its ``Protocol`` classes)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

import envs
from envs import base


def _action(task):
    if isinstance(task, base.GridTaskFacts):
        return jnp.int32(2)
    return jnp.zeros((int(task.action_size),), jnp.float32)


MUJOCO = ("PointUMaze-v1", "Point4Rooms-v1", "PointLongCorridor-v1", "FetchReach-v4")
CASES = [(name, {}) for name in envs.registered()] + [
    (name, {"physics": p}) for name in MUJOCO for p in ("mjx", "c")
]


@pytest.mark.parametrize(
    ("name", "options"), CASES, ids=[n + "".join(f"-{v}" for v in o.values()) for n, o in CASES]
)
def test_registered_task_satisfies_the_contract(name, options):
    task = envs.make(name, **options)
    assert isinstance(task, base.Task)
    assert isinstance(task, base.GridTaskFacts) != isinstance(task, base.GoalTaskFacts)
    # shapes only: traced, never compiled
    state = jax.eval_shape(task.reset, jax.random.key(0))
    assert base.contract_problems(task, state) == []
    nxt = jax.eval_shape(task.step, state, _action(task))
    assert base.contract_problems(task, nxt) == []
    # step maps a state to a state of the same structure (scan/while_loop carry)
    assert jax.tree.structure(nxt) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(nxt), jax.tree.leaves(state)):
        assert (a.shape, a.dtype) == (b.shape, b.dtype)


def test_checked_task_satisfies_the_contract():
    task = envs.make("MiniGrid-LavaGapS5-v0", checked=True)
    assert isinstance(task, base.GridTaskFacts)
    state = jax.eval_shape(task.reset, jax.random.key(0))
    assert base.contract_problems(task, jax.eval_shape(task.step, state, jnp.int32(1))) == []


def test_contract_problems_names_what_is_wrong():
    task = envs.make("MiniGrid-LavaGapS5-v0")
    state = task.reset(jax.random.key(0))
    bad = state.replace(pos=state.pos.astype(jnp.float32))
    assert base.contract_problems(task, bad) == ["pos: (2,) float32, want (2,) int32"]
    assert "satisfies neither" in base.contract_problems(object(), state)[0]
