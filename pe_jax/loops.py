"""Loop and indexing machinery that stays cheap under ``jax.vmap``.

``lax.while_loop`` under ``vmap`` with a batched predicate selects the whole carry between
old and new every iteration, and a gather or scatter on a batched table becomes one with an
extra index column (run element by element by XLA's CPU backend). The functions here keep
both cheap with ``jax.custom_batching.custom_vmap`` rules:

* :func:`masked_while`: a while loop whose body masks its own writes, so under ``vmap`` the
  loop runs until every member is done with no per-iteration select of the carry;
* :func:`take`, :func:`add_at`, :func:`set_at`, :func:`min_at`: ``x[idx]`` and
  ``x.at[idx].add/set/min`` along axis 0 with the batch folded into the index (one-index
  gathers and scatters at every level of ``vmap``).

Each equals its plain form bit for bit (the tests compare them under nested ``vmap``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap

__all__ = ["add_at", "masked_while", "min_at", "set_at", "take"]


def masked_while(
    cond_fun: Callable[[Any, Any], jax.Array],
    body_fun: Callable[[Any, Any, jax.Array], Any],
    init_val: Any,
    consts: Any = (),
) -> Any:
    """``while cond_fun(consts, c): c = body_fun(consts, c, True)``, vmap-friendly.

    ``lax.while_loop`` under ``vmap`` with a batched predicate selects the *whole* carry
    between old and new every iteration; with a Q-table in the carry that copies megabytes per
    step. Here, under ``vmap``, the loop runs until every batch member is done and calls
    ``body_fun(consts, c, active)`` with each member's flag: the body itself must leave its
    carry unchanged where ``active`` is false (masking its writes), and no select is done.
    Nested ``vmap`` is handled recursively. All arrays the functions use must come in through
    ``init_val`` or ``consts`` (no closed-over tracers).
    """

    @custom_vmap
    def loop(consts, carry):
        return lax.while_loop(
            lambda c: cond_fun(consts, c),
            lambda c: body_fun(consts, c, jnp.bool_(True)),
            carry,
        )

    @loop.def_vmap
    def _rule(axis_size, in_batched, consts, carry):
        def bcast(x, b):
            return x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))

        consts = jax.tree.map(bcast, consts, in_batched[0])
        carry = jax.tree.map(bcast, carry, in_batched[1])

        def bcond(cs, c):
            return jnp.any(jax.vmap(cond_fun)(cs, c))

        def bbody(cs, c, active):
            act = jax.vmap(cond_fun)(cs, c) & active
            return jax.vmap(body_fun)(cs, c, act)

        out = masked_while(bcond, bbody, carry, consts)
        return out, jax.tree.map(lambda _: True, out)

    return loop(consts, init_val)


def _fold_batch(axis_size: int, x: jax.Array, idx: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``x`` ``(B, N, ...)`` → ``(B·N, ...)`` and ``idx`` ``(B, ...)`` → ``idx + b·N`` (indices
    outside ``[0, N)`` → ``B·N``, out of range)."""
    n = x.shape[1]
    off = (jnp.arange(axis_size, dtype=idx.dtype) * n).reshape((axis_size,) + (1,) * (idx.ndim - 1))
    flat_idx = jnp.where((idx >= 0) & (idx < n), idx + off, axis_size * n)
    return x.reshape((axis_size * n,) + x.shape[2:]), flat_idx


def _bcast(axis_size: int, x: jax.Array, batched: bool) -> jax.Array:
    return x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape)


@custom_vmap
def take(x: jax.Array, idx: jax.Array) -> jax.Array:
    """``x[idx]`` along axis 0 (``idx`` int32 of any shape, which must be in range),
    vmap-friendly.

    Under ``vmap`` a gather from a batched table becomes a gather with one more index column,
    which XLA's CPU backend runs element by element with a multi-dimensional index; here the
    batch is folded into the index instead (``x`` ``(B, N, ...)`` → ``(B·N, ...)``,
    ``idx + b·N``), so every level of ``vmap`` stays a one-index gather.
    """
    return x.at[idx].get(mode="promise_in_bounds")


@take.def_vmap
def _take_vmap(axis_size, in_batched, x, idx):
    x_b, idx_b = in_batched
    if not x_b:
        return take(x, idx), idx_b
    idx = _bcast(axis_size, idx, idx_b)
    n = x.shape[1]
    off = (jnp.arange(axis_size, dtype=idx.dtype) * n).reshape((axis_size,) + (1,) * (idx.ndim - 1))
    return take(x.reshape((axis_size * n,) + x.shape[2:]), idx + off), True


def _scatter_op(op: str):
    def plain(x, idx, vals):
        ref = x.at[idx]
        return getattr(ref, op)(vals, mode="drop")

    f = custom_vmap(plain)

    @f.def_vmap
    def _rule(axis_size, in_batched, x, idx, vals):
        x = _bcast(axis_size, x, in_batched[0])
        idx = _bcast(axis_size, idx, in_batched[1])
        vals = _bcast(axis_size, vals, in_batched[2])
        flat, flat_idx = _fold_batch(axis_size, x, idx)
        return f(flat, flat_idx, vals).reshape(x.shape), True

    return f


_add_at = _scatter_op("add")
_set_at = _scatter_op("set")
_min_at = _scatter_op("min")


def add_at(x: jax.Array, idx: jax.Array, vals: jax.Array) -> jax.Array:
    """``x.at[idx].add(vals)`` along axis 0; indices ``>= N`` are dropped (negative ones are not
    allowed). Vmap-friendly like :func:`take` (the batch is folded into the index)."""
    return _add_at(x, idx, vals)


def set_at(x: jax.Array, idx: jax.Array, vals: jax.Array) -> jax.Array:
    """``x.at[idx].set(vals)`` along axis 0, indices ``>= N`` dropped (see :func:`add_at`;
    with duplicate indices, which value wins is unspecified)."""
    return _set_at(x, idx, vals)


def min_at(x: jax.Array, idx: jax.Array, vals: jax.Array) -> jax.Array:
    """``x.at[idx].min(vals)`` along axis 0, indices ``>= N`` dropped (see :func:`add_at`)."""
    return _min_at(x, idx, vals)
