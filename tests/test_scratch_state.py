"""States with scratch buffers (:class:`envs.Scratch`): the selects that keep a state leave
them as the newer state has them, and the deep trainer's early-stopping loops, under
``vmap``, keep each finished copy's state without selecting them."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import envs
from pe_jax import imgep_deep


class _Counter(NamedTuple):
    """A toy task state: a count that steps add to, and a scratch buffer each step rewrites."""

    n: jax.Array
    rest: envs.Scratch


class _CountTask:
    def step(self, s: _Counter, a: jax.Array) -> _Counter:
        return _Counter(s.n + a, envs.Scratch([jnp.full((3,), s.n + a)]))


def _state(n: float, scratch: float) -> _Counter:
    return _Counter(jnp.float32(n), envs.Scratch([jnp.full((3,), jnp.float32(scratch))]))


def test_select_state_selects_all_but_the_scratch():
    new, old = _state(5.0, 5.0), _state(1.0, -1.0)
    kept = envs.select_state(False, new, old)
    assert float(kept.n) == 1.0 and np.all(np.asarray(kept.rest.leaves[0]) == 5.0)
    taken = envs.select_state(True, new, old)
    assert float(taken.n) == 5.0 and np.all(np.asarray(taken.rest.leaves[0]) == 5.0)
    # step_where: the dead copy keeps its count, the scratch is the step's
    s = envs.step_where(_CountTask(), old, jnp.float32(2.0), False)
    assert float(s.n) == 1.0 and np.all(np.asarray(s.rest.leaves[0]) == 3.0)
    batch = jax.vmap(lambda s, live: envs.step_where(_CountTask(), s, jnp.float32(2.0), live))(
        jax.tree.map(lambda x: jnp.stack([x, x]), old), jnp.array([True, False])
    )
    np.testing.assert_array_equal(np.asarray(batch.n), [3.0, 1.0])
    np.testing.assert_array_equal(np.asarray(batch.rest.leaves[0]), np.full((2, 3), 3.0))
    assert repr(old.rest) == "Scratch(1 arrays)"


def test_early_stopping_loop_keeps_finished_copies_and_passes_the_scratch():
    """Under ``vmap`` each copy stops at its own limit: its count is that of the plain loop
    alone; with a scratch in the carry the loop is a masked one (no select of the scratch),
    without one ``lax.while_loop``, and both give the same counts."""

    def cond(consts, c):
        return c.n < consts

    def body(consts, c):
        return _CountTask().step(c, jnp.float32(1.0))

    limits = jnp.array([2.0, 5.0, 0.0], jnp.float32)
    c0 = jax.tree.map(lambda x: jnp.stack([x] * 3), _state(0.0, -7.0))
    run = jax.jit(jax.vmap(lambda c, lim: imgep_deep._early_stopping_loop(cond, body, c, lim)))
    out = run(c0, limits)
    np.testing.assert_array_equal(np.asarray(out.n), [2.0, 5.0, 0.0])
    # the scratch is the batch's last step's, for the copies that had stopped as well
    np.testing.assert_array_equal(np.asarray(out.rest.leaves[0])[:, 0], [3.0, 5.0, 1.0])
    assert imgep_deep._has_scratch(c0) and not imgep_deep._has_scratch(c0.n)

    def loop(n, lim):
        return imgep_deep._early_stopping_loop(lambda cs, c: c < cs, lambda cs, c: c + 1.0, n, lim)

    plain = jax.jit(jax.vmap(loop))(c0.n, limits)
    np.testing.assert_array_equal(np.asarray(plain), np.asarray(out.n))
