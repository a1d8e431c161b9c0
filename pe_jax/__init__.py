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

import envs  # noqa: F401  (applies envs.xla_flags before JAX starts a backend)
from pe_jax.config import config, stack_configs, task_kind

__version__ = "0.1.0"
__all__ = ["config", "stack_configs", "train", "trainer", "task_kind", "__version__"]


def trainer(config):
    """The trainer module for ``config``: :mod:`pe_jax.imgep` or :mod:`pe_jax.imgep_deep`.

    Both expose the same chunked interface, used by the sweep to show progress:
    ``init(config, key) -> state``, ``run_evals(config, state, n) -> (state, metrics)`` (runs
    ``n`` evaluation intervals; ``n`` static; metrics stacked over a leading axis of length
    ``n``) and ``final_metrics(config, state) -> dict``. ``train(config, key)`` equals
    ``init`` followed by ``run_evals`` over ``config.num_evals`` intervals, with the final
    metrics merged in.
    """
    from pe_jax.config_tabular import TabularConfig

    if isinstance(config, TabularConfig):
        from pe_jax import imgep

        return imgep
    from pe_jax.config_deep import DeepConfig

    if isinstance(config, DeepConfig):
        from pe_jax import imgep_deep

        return imgep_deep
    raise TypeError(f"expected a config from pe_jax.config(...), got {type(config).__name__}")


def train(config, key):
    """Run the whole IMGEP loop of ``config`` from ``key``: ``(final_state, metrics)``.

    Dispatches on the config type: tabular Q-learning for the MiniGrid tasks
    (:func:`pe_jax.imgep.train_tabular`), DDPG + HER for the MuJoCo tasks
    (:func:`pe_jax.imgep_deep.train_deep`). Pure and jit-able; not jitted here.

    One config per call: a sweep is ``jax.vmap(train)(pe_jax.stack_configs(configs), keys)``
    (a list of configs passed to ``jax.vmap`` directly fails in JAX's own rank check, before
    ``train`` runs).
    """
    if isinstance(config, list | tuple):
        raise TypeError(
            f"train runs one config, got a {type(config).__name__} of {len(config)}; "
            f"stack them with pe_jax.stack_configs(configs) and vmap: "
            f"jax.vmap(pe_jax.train)(pe_jax.stack_configs(configs), keys)"
        )
    from pe_jax.config_tabular import TabularConfig

    if isinstance(config, TabularConfig):
        from pe_jax.imgep import train_tabular

        return train_tabular(config, key)
    from pe_jax.config_deep import DeepConfig

    if isinstance(config, DeepConfig):
        from pe_jax.imgep_deep import train_deep

        return train_deep(config, key)
    raise TypeError(f"train expects a config from pe_jax.config(...), got {type(config).__name__}")
