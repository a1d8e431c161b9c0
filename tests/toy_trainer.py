"""A small genuinely-computing trainer with the ``pe_jax.trainer`` interface, for runner tests.

A biased random walk on ``-R .. R`` (clipped): each step moves ``+1`` with probability
``drift`` and ``-1`` otherwise, starting at ``layout_seed mod 3 - 1``; a visit counter per cell
is the "learnt" table. Per evaluation interval it records the position, the visited fraction
and the visit table; the final metrics are the position, the largest ``|pos|`` reached and the
float mean of the visit counts. Everything depends on the key, so sharding bugs (wrong key,
wrong config row, dropped padding) change results.

``TRACES`` counts how often each function is traced (once per compilation).
"""

from __future__ import annotations

import collections
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

RADIUS = 5
N_CELLS = 2 * RADIUS + 1
TRACES: collections.Counter = collections.Counter()


@struct.dataclass
class ToyConfig:
    """Random-walk config: array leaves vary per run, static fields set loop lengths."""

    drift: jax.Array  # () float32, P(step = +1)
    layout_seed: jax.Array  # () int32, sets the start cell
    num_evals: int = struct.field(pytree_node=False, default=7)
    steps_per_eval: int = struct.field(pytree_node=False, default=13)

    def __post_init__(self):
        """Validate like the real configs: read concrete leaves with ``np.asarray`` (which fails
        on a global array spanning hosts, so the runner must never rebuild a config from one)."""
        if isinstance(self.drift, jax.Array | np.ndarray | float) and not isinstance(
            self.drift, jax.core.Tracer
        ):
            if not np.all((np.asarray(self.drift) >= 0) & (np.asarray(self.drift) <= 1)):
                raise ValueError(f"config field 'drift' must lie in [0, 1], got {self.drift}")


class ToyState(NamedTuple):
    """Carried state of one run."""

    key: jax.Array  # () typed key
    pos: jax.Array  # () int32
    visits: jax.Array  # (N_CELLS,) int32
    max_abs: jax.Array  # () int32


def init(config: ToyConfig, key) -> ToyState:
    """Start cell ``layout_seed mod 3 - 1``, visit counts zero except the start."""
    TRACES["init"] += 1
    pos = (jnp.asarray(config.layout_seed, jnp.int32) % 3) - 1
    visits = jnp.zeros(N_CELLS, jnp.int32).at[pos + RADIUS].add(1)
    return ToyState(key=key, pos=pos, visits=visits, max_abs=jnp.abs(pos))


def _step(config: ToyConfig, state: ToyState, _) -> tuple[ToyState, None]:
    """One walk step: ``pos ← clip(pos ± 1, -R, R)``."""
    key, k_step = jax.random.split(state.key)
    up = jax.random.uniform(k_step) < config.drift
    pos = jnp.clip(state.pos + jnp.where(up, 1, -1), -RADIUS, RADIUS)
    return (
        ToyState(
            key=key,
            pos=pos,
            visits=state.visits.at[pos + RADIUS].add(1),
            max_abs=jnp.maximum(state.max_abs, jnp.abs(pos)),
        ),
        None,
    )


def run_evals(config: ToyConfig, state: ToyState, n: int):
    """Run ``n`` evaluation intervals of ``steps_per_eval`` steps each."""
    TRACES[f"run_evals_{n}"] += 1

    def interval(state, _):
        state, _ = jax.lax.scan(
            lambda s, x: _step(config, s, x), state, None, length=config.steps_per_eval
        )
        metrics = {
            "pos": state.pos,
            "coverage": jnp.mean(state.visits > 0),
            "visits": state.visits,
        }
        return state, metrics

    return jax.lax.scan(interval, state, None, length=n)


def final_metrics(config: ToyConfig, state: ToyState) -> dict:
    """Final position, largest ``|pos|`` reached and mean visit count."""
    TRACES["final"] += 1
    return {
        "pos": state.pos,
        "max_abs": state.max_abs,
        "mean_visits": jnp.mean(state.visits.astype(jnp.float32)) * config.drift,
    }


def make_configs(n: int, **static) -> list[ToyConfig]:
    """``n`` configs with different drifts and layout seeds."""
    return [ToyConfig(drift=0.3 + 0.05 * (i % 7), layout_seed=i, **static) for i in range(n)]
