"""``envs.step_where``: live copies stepped as by ``step``, dead copies keep their state and are
not simulated by the C backend (counted at ``mujoco.mj_step``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs

pytestmark = pytest.mark.xdist_group("physics_parity")

LIVE = np.array([True, False, True, True, False])


def _batch(task, n: int, seed: int):
    keys = jax.random.split(jax.random.key(seed), n)
    states = jax.vmap(task.reset)(keys)
    low, high = np.asarray(task.action_low), np.asarray(task.action_high)
    actions = jax.random.uniform(
        jax.random.key(seed + 1), (n, low.shape[0]), minval=low, maxval=high
    )
    return states, actions


def _assert_where(task, states, actions, live, got):
    ref = jax.jit(jax.vmap(task.step))(states, actions)
    for new, stepped, old in zip(
        jax.tree.leaves(got), jax.tree.leaves(ref), jax.tree.leaves(states)
    ):
        new, stepped, old = map(np.asarray, (new, stepped, old))
        np.testing.assert_array_equal(new[live], stepped[live])
        np.testing.assert_array_equal(new[~live], old[~live])


@pytest.mark.parametrize("name", ["PointUMaze-v1", "FetchReach-v4"])
def test_c_backend_skips_dead_copies(name, monkeypatch):
    task = envs.make(name, physics="c")
    states, actions = _batch(task, len(LIVE), seed=3)
    stepped = jax.jit(jax.vmap(lambda s, a, lv: envs.step_where(task, s, a, lv)))
    calls = []
    real = mujoco.mj_step

    def counting(m, d, *a, **kw):
        calls.append(1)
        return real(m, d, *a, **kw)

    monkeypatch.setattr(mujoco, "mj_step", counting)
    got = jax.block_until_ready(stepped(states, actions, jnp.asarray(LIVE)))
    assert len(calls) == int(LIVE.sum())  # one mj_step call per live copy, none for the dead
    monkeypatch.setattr(mujoco, "mj_step", real)
    _assert_where(task, states, actions, LIVE, got)


def test_all_dead_batch_steps_nothing():
    task = envs.make("PointUMaze-v1", physics="c")
    states, actions = _batch(task, 3, seed=5)
    dead = jnp.zeros((3,), bool)
    got = jax.jit(jax.vmap(lambda s, a, lv: envs.step_where(task, s, a, lv)))(states, actions, dead)
    for new, old in zip(jax.tree.leaves(got), jax.tree.leaves(states)):
        np.testing.assert_array_equal(np.asarray(new), np.asarray(old))


def test_tasks_without_step_live_select():
    """A task without ``step_live`` (a gridworld) is stepped whole, then selected."""
    task = envs.make("MiniGrid-FourRooms-v0")
    keys = jax.random.split(jax.random.key(0), len(LIVE))
    states = jax.vmap(task.reset)(keys)
    actions = jnp.array([2, 2, 0, 2, 2])
    got = jax.jit(jax.vmap(lambda s, a, lv: envs.step_where(task, s, a, lv)))(
        states, actions, jnp.asarray(LIVE)
    )
    _assert_where(task, states, actions, LIVE, got)


def test_unbatched_call():
    task = envs.make("PointUMaze-v1", physics="c")
    s = task.reset(jax.random.key(0))
    a = jnp.array([0.5, 0.1])
    np.testing.assert_array_equal(
        np.asarray(jax.jit(lambda s: envs.step_where(task, s, a, True))(s).obs),
        np.asarray(jax.jit(task.step)(s, a).obs),
    )
    np.testing.assert_array_equal(
        np.asarray(jax.jit(lambda s: envs.step_where(task, s, a, False))(s).obs), np.asarray(s.obs)
    )


def test_threaded_host_step_is_bitwise_the_single_threaded(monkeypatch):
    """The C backend splits a batch over host threads; every copy comes out the same."""
    from envs import mujoco_c

    task = envs.make("FetchReach-v4", physics="c")
    states, actions = _batch(task, 8, seed=7)
    bits = np.asarray(states.pipeline_state.state)
    outs = {}
    for n in ("1", "3"):
        monkeypatch.setenv(mujoco_c.THREADS_ENV, n)
        assert mujoco_c.host_threads() == int(n)
        outs[n] = task._host_step(bits, np.asarray(actions))
    for a, b in zip(outs["1"], outs["3"]):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad", ["0", "two", "-1"])
def test_bad_thread_count_is_refused(monkeypatch, bad):
    from envs import mujoco_c

    monkeypatch.setenv(mujoco_c.THREADS_ENV, bad)
    with pytest.raises(ValueError, match="PE_JAX_C_THREADS must be an integer >= 1"):
        mujoco_c.host_threads()
