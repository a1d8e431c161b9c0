"""``envs.make(..., checked=True)``: steps that refuse invalid actions (``envs.checked``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import checkify

import envs
from tests.test_gym_adapter import ToyReach


@pytest.fixture(scope="module")
def grid():
    return envs.make("MiniGrid-FourRooms-v0", layout="paper"), envs.make(
        "MiniGrid-FourRooms-v0", layout="paper", checked=True
    )


def test_unchecked_gridworld_accepts_invalid_actions(grid):
    # the documented contract of the plain task: no check under jit
    plain, _ = grid
    s = plain.reset(jax.random.key(0))
    for bad in (7, -1):
        nxt = plain.step(s, bad)
        np.testing.assert_array_equal(np.asarray(nxt.pos), np.asarray(s.pos))
        assert int(nxt.step_count) == 1


@pytest.mark.parametrize("bad", [7, -1])
def test_checked_gridworld_refuses_out_of_range_eagerly(grid, bad):
    _, checked = grid
    s = checked.reset(jax.random.key(0))
    with pytest.raises(checkify.JaxRuntimeError, match=r"action must be in \[0, 7\)"):
        checked.step(s, jnp.int32(bad))


def test_checked_gridworld_refuses_float_while_tracing(grid):
    _, checked = grid
    s = checked.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="action must be an integer"):
        checked.step(s, 2.5)
    with pytest.raises(ValueError, match="action must be an integer"):
        jax.jit(checkify.checkify(checked.step))(s, 2.5)


def test_checked_gridworld_under_jit_vmap(grid):
    plain, checked = grid
    s = jax.vmap(checked.reset)(jax.random.split(jax.random.key(1), 4))
    step = jax.jit(checkify.checkify(jax.vmap(checked.step)))
    err, out = step(s, jnp.array([0, 1, 2, 6], jnp.int32))
    err.throw()  # all valid: no error
    ref = jax.vmap(plain.step)(s, jnp.array([0, 1, 2, 6], jnp.int32))
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    err, _ = step(s, jnp.array([0, 1, 9, 6], jnp.int32))
    with pytest.raises(checkify.JaxRuntimeError, match="got 9"):
        err.throw()
    assert checked.n_actions == 7 and checked.max_steps == plain.max_steps  # facts forwarded


def test_checked_continuous_task():
    from envs.checked import CheckedTask

    task = CheckedTask(ToyReach())
    s = task.reset(jax.random.key(0))
    step = jax.jit(checkify.checkify(task.step))
    err, out = step(s, jnp.array([0.5, -0.5]))
    err.throw()
    np.testing.assert_allclose(np.asarray(out.info["achieved_goal"]), [0.05, -0.05], atol=1e-7)
    err, _ = step(s, jnp.array([jnp.nan, 0.0]))
    with pytest.raises(checkify.JaxRuntimeError, match="action must be finite"):
        err.throw()
    with pytest.raises(ValueError, match=r"action must have shape \(2,\)"):
        task.step(s, jnp.zeros(3))


def test_make_checked_option_is_validated():
    with pytest.raises(ValueError, match="checked must be True or False"):
        envs.make("MiniGrid-FourRooms-v0", checked="yes")
