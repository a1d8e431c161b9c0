"""pe_jax: intrinsically motivated goal exploration (IMGEP) with post-exploration in JAX.

The public entry points::

    cfg = pe_jax.config("MiniGrid-FourRooms-v0", eps=0.1)
    state, metrics = jax.jit(pe_jax.train)(cfg, jax.random.key(seed))

``train`` is pure: ``jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))(cfg, keys)`` runs many
seeds in one compiled call, and a sweep over hyper-parameters is a vmap over stacked configs::

    cfgs = pe_jax.stack_configs([pe_jax.config("MiniGrid-FourRooms-v0", eps=e) for e in values])
    state, metrics = jax.jit(jax.vmap(pe_jax.train))(cfgs, jax.random.split(key, len(values)))
"""

from __future__ import annotations

import importlib

import envs  # noqa: F401  (applies envs.xla_flags before JAX starts a backend)
from pe_jax.config import config, stack_configs, task_kind
from pe_jax.config_deep import DeepConfig
from pe_jax.config_tabular import TabularConfig
from pe_jax.contract import Trainer

__version__ = "0.1.0"
__all__ = ["Trainer", "config", "stack_configs", "train", "trainer", "task_kind", "__version__"]

#: The trainer module of each config class (imported on first use).
TRAINERS: dict[type, str] = {TabularConfig: "pe_jax.imgep", DeepConfig: "pe_jax.imgep_deep"}


def trainer(config) -> Trainer:
    """The trainer of ``config``: :mod:`pe_jax.imgep` (tabular Q-learning, MiniGrid tasks) or
    :mod:`pe_jax.imgep_deep` (DDPG + HER, MuJoCo tasks), both a :class:`pe_jax.contract.Trainer`.

    The interface, used by the sweep to show progress: ``init(config, key) -> state``,
    ``run_evals(config, state, n) -> (state, metrics)`` (``n`` evaluation intervals, ``n``
    static, metrics stacked over a leading axis of length ``n``),
    ``final_metrics(config, state) -> dict`` and ``train(config, key)``, which equals ``init``
    followed by ``run_evals`` over ``config.num_evals`` intervals with the final metrics merged
    in (:func:`pe_jax.contract.merge_metrics`).

    Raises:
      TypeError: ``config`` is not a config from :func:`pe_jax.config` (a list of configs
        names :func:`pe_jax.stack_configs`).
    """
    if isinstance(config, list | tuple):
        raise TypeError(
            f"a trainer runs one config, got a {type(config).__name__} of {len(config)}; "
            f"stack them with pe_jax.stack_configs(configs) and vmap: "
            f"jax.vmap(pe_jax.train)(pe_jax.stack_configs(configs), keys)"
        )
    module = TRAINERS.get(type(config))
    if module is None:
        raise TypeError(f"expected a config from pe_jax.config(...), got {type(config).__name__}")
    return importlib.import_module(module)


def train(config, key):
    """Run the whole IMGEP loop of ``config`` from ``key``: ``(final_state, metrics)``.

    ``trainer(config).train(config, key)``: tabular Q-learning for the MiniGrid tasks, DDPG +
    HER for the MuJoCo tasks. Pure and jit-able; not jitted here.

    One config per call: a sweep is ``jax.vmap(train)(pe_jax.stack_configs(configs), keys)``
    (a list of configs passed to ``jax.vmap`` directly fails in JAX's own rank check, before
    ``train`` runs).
    """
    return trainer(config).train(config, key)
