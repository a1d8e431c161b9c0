"""Config fields with declared bounds, and the one validator of every config.

A config dataclass declares each field with :func:`static` (pytree aux data: shapes, loop
lengths, switches) or :func:`leaf` (an array leaf: a float hyper-parameter that ``jax.vmap``
may sweep), each with its check: :class:`Int`, :class:`Real`, :class:`Bool`, :class:`Choice`
or :class:`Bounds` (a leaf's range). :func:`validate` runs every declared check and raises
``ValueError`` naming the field; the config's ``__post_init__`` adds only the checks that
involve several fields.

A leaf is checked only when it is a concrete number or array: inside a transformation it is a
tracer (or a placeholder such as ``custom_vmap``'s ``bool`` "batched" flags, or a global array
that this process cannot read whole), and it is skipped on its own, without switching off the
checks of the other leaves.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np
from flax import struct

__all__ = [
    "Bool",
    "Bounds",
    "Choice",
    "Int",
    "Real",
    "check_bool",
    "check_budget",
    "check_choice",
    "check_int",
    "check_range",
    "is_concrete",
    "leaf",
    "static",
    "validate",
]


# --- the checks -------------------------------------------------------------------------


def is_concrete(value: Any) -> bool:
    """True for a concrete number or array: not a tracer, not a Python ``bool`` placeholder
    (``custom_vmap`` rebuilds a config with a "batched" flag per leaf), not a global array
    spread over several hosts."""
    import jax

    if type(value) is bool or isinstance(value, jax.core.Tracer):
        return False
    if isinstance(value, jax.Array) and not value.is_fully_addressable:
        return False
    return isinstance(value, int | float | np.ndarray | np.generic | jax.Array)


def check_range(
    field: str,
    value: Any,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Check ``lo <= value <= hi`` elementwise (open bounds on request); NaN is rejected.

    Works for Python numbers and arrays (a sweep over a hyper-parameter passes an array).
    """
    if isinstance(value, str | bytes):  # np.asarray would parse "2" as 2.0
        raise ValueError(f"config field {field!r} must be a number, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"config field {field!r} must be a number, got {value!r}") from None
    bad = np.isnan(arr) | ((arr <= lo) if lo_open else (arr < lo))
    bad |= (arr >= hi) if hi_open else (arr > hi)
    if np.any(bad):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"config field {field!r} must lie in {lb}{lo}, {hi}{rb}, got {value!r}")


def check_int(field: str, value: Any, lo: int = 1, hi: float = math.inf) -> None:
    """Check that ``value`` is a Python int with ``lo <= value <= hi``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"config field {field!r} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"config field {field!r} must lie in [{lo}, {hi}], got {value!r}")


def check_choice(field: str, value: Any, choices: Any) -> None:
    """Check that ``value`` is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"config field {field!r} must be one of {choices}, got {value!r}")


def check_bool(field: str, value: Any) -> None:
    """Check that ``value`` is a bool (Python or NumPy; ``0``/``1`` and strings are refused)."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"config field {field!r} must be a bool, got {value!r}")


def check_budget(total_steps: int, eval_every: int) -> None:
    """Check that ``total_steps`` is a whole number of evaluation intervals ``eval_every``.

    A run trains ``num_evals = total_steps // eval_every`` intervals, so a remainder would be
    dropped silently; the message names the nearest budgets (multiples of ``eval_every``) and
    the nearest intervals that divide ``total_steps``.
    """
    if total_steps % eval_every == 0:
        return
    below = total_steps // eval_every * eval_every
    budgets = [b for b in (below, below + eval_every) if b > 0]
    small = [d for d in range(1, math.isqrt(total_steps) + 1) if total_steps % d == 0]
    divisors = sorted({*small, *(total_steps // d for d in small)})
    best = min(abs(d - eval_every) for d in divisors)
    intervals = [d for d in divisors if abs(d - eval_every) == best]
    raise ValueError(
        f"config field 'total_steps' = {total_steps} is not a multiple of config field "
        f"'eval_every' = {eval_every} (the run would train {total_steps // eval_every} "
        f"intervals of {eval_every} steps); nearest valid: total_steps="
        f"{' or '.join(map(str, budgets))}, or eval_every={' or '.join(map(str, intervals))}"
    )


# --- declared bounds --------------------------------------------------------------------


class Int(NamedTuple):
    """A static int in ``[lo, hi]``; ``hi`` may name another field (its value is the bound).
    ``optional``: ``None`` is allowed too."""

    lo: int = 1
    hi: float | str = math.inf
    optional: bool = False

    def check(self, name: str, value: Any, config: Any) -> None:
        """Raise ``ValueError`` naming ``name`` if ``value`` breaks the bounds."""
        if self.optional and value is None:
            return
        hi = getattr(config, self.hi) if isinstance(self.hi, str) else self.hi
        check_int(name, value, self.lo, hi)


class Real(NamedTuple):
    """A static real number (not an array, not a bool) in ``lo .. hi`` (open ends on request);
    ``optional``: ``None`` is allowed too."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    optional: bool = False

    def check(self, name: str, value: Any, config: Any) -> None:
        """Raise ``ValueError`` naming ``name`` if ``value`` is not such a number."""
        del config
        if self.optional and value is None:
            return
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            kind = "a number or None" if self.optional else "a number"
            raise ValueError(f"config field {name!r} must be {kind}, got {value!r}")
        check_range(name, value, self.lo, self.hi, lo_open=self.lo_open, hi_open=self.hi_open)


class Bool(NamedTuple):
    """A static bool."""

    def check(self, name: str, value: Any, config: Any) -> None:
        """Raise ``ValueError`` naming ``name`` unless ``value`` is a bool."""
        del config
        check_bool(name, value)


class Choice(NamedTuple):
    """A static value out of ``options``."""

    options: tuple[Any, ...]

    def check(self, name: str, value: Any, config: Any) -> None:
        """Raise ``ValueError`` naming ``name`` unless ``value`` is one of the options."""
        del config
        check_choice(name, value, self.options)


class Bounds(NamedTuple):
    """An array leaf in ``lo .. hi`` elementwise (NaN refused; ``hi_open`` for values whose
    infinity would give NaN results); ``integer``: whole numbers only. Checked only when
    concrete (:func:`is_concrete`)."""

    lo: float = 0.0
    hi: float = math.inf
    hi_open: bool = False
    integer: bool = False

    def check(self, name: str, value: Any, config: Any) -> None:
        """Raise ``ValueError`` naming ``name`` if a concrete ``value`` breaks the bounds."""
        del config
        if not is_concrete(value):
            return
        check_range(name, value, self.lo, self.hi, hi_open=self.hi_open)
        if self.integer:
            arr = np.asarray(value)
            if not np.all(arr == np.round(arr)):
                raise ValueError(f"config field {name!r} must be an integer, got {value!r}")


def static(default: Any = dataclasses.MISSING, check: Any = None) -> Any:
    """A static (aux-data) config field with its declared ``check``."""
    return struct.field(pytree_node=False, default=default, metadata={"check": check})


def leaf(default: Any, check: Bounds) -> Any:
    """An array-leaf config field (vmap-able) with its declared :class:`Bounds`."""
    return struct.field(pytree_node=True, default=default, metadata={"check": check})


def validate(config: Any) -> None:
    """Run the declared check of every field of ``config``, in field order.

    Raises:
      ValueError: the first field that breaks its check (the message names it).
    """
    for f in dataclasses.fields(config):
        check = f.metadata.get("check")
        if check is not None:
            check.check(f.name, getattr(config, f.name), config)
