"""The C backend's two ways into the host function (:func:`envs.mujoco_c.batched_callback`):
XLA's buffers written in place (``buffer_callback``, the CPU default) and ``pure_callback``
(``PE_JAX_PURE_CALLBACK=1``, and every non-CPU backend) give bitwise the same results, nested
``vmap``, ``scan`` and the live mask of ``step_where`` included."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import mujoco_c


def _rollout(task, steps: int):
    """A jitted rollout of (2, 3) nested-vmapped copies: reset, then ``steps`` steps of fixed
    actions through :func:`envs.step_where` with half the copies dead after the first step."""
    keys = jax.random.split(jax.random.key(3), 6).reshape(2, 3)
    low, high = jnp.asarray(task.action_low), jnp.asarray(task.action_high)
    u = jax.random.uniform(jax.random.key(4), (steps, 2, 3, task.action_size))
    acts = low + (high - low) * u
    live = jnp.arange(6).reshape(2, 3) % 2 == 0

    @jax.jit
    def run(keys, acts):
        s = jax.vmap(jax.vmap(task.reset))(keys)

        def body(c, xs):
            i, a = xs
            alive = jnp.where(i == 0, jnp.ones_like(live), live)
            c = jax.vmap(jax.vmap(lambda s, a, m: envs.step_where(task, s, a, m)))(c, a, alive)
            return c, (c.obs, c.pipeline_state.state, c.pipeline_state.qpos, c.pipeline_state.qvel)

        return jax.lax.scan(body, s, (jnp.arange(steps), acts))[1]

    return jax.device_get(run(keys, acts))


@pytest.mark.parametrize("name", ["PointUMaze-v1", "FetchReach-v4"])
def test_in_place_and_pure_callbacks_give_the_same_bits(name, monkeypatch):
    task = envs.make(name, physics="c")
    assert mujoco_c._in_place_callbacks()  # the CPU default here
    in_place = _rollout(task, 4)
    monkeypatch.setenv(mujoco_c.PURE_CALLBACK_ENV, "1")
    assert not mujoco_c._in_place_callbacks()
    pure = _rollout(task, 4)
    for a, b in zip(jax.tree.leaves(in_place), jax.tree.leaves(pure)):
        assert np.array_equal(np.asarray(a).view(np.uint8), np.asarray(b).view(np.uint8))
    moved = np.asarray(in_place[2][-1]) != np.asarray(in_place[2][0])
    assert moved.any()  # the copies did move
