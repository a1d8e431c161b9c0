"""Config construction and validation shared by every agent.

``pe_jax.config(task_name, **overrides)`` returns a frozen config with the paper's defaults for
that task (``docs/replication.md``): a :class:`pe_jax.config_tabular.TabularConfig` for the
MiniGrid tasks and a :class:`pe_jax.config_deep.DeepConfig` for the MuJoCo tasks. Every value is
validated when the config is built, before anything compiles; a bad value raises ``ValueError``
naming the field. Throughout the package, "replication §N" names section N of
``docs/replication.md``, where every replication assumption (RA) is written out.

Config fields that set shapes or loop lengths are static (pytree aux data); float
hyper-parameters are array leaves, so ``jax.vmap`` can sweep them (:func:`stack_configs`).
Each field declares its bounds (:mod:`pe_jax.fields`), checked by one validator.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from pe_jax.config_deep import DeepConfig
from pe_jax.config_tabular import TabularConfig

#: The deep-agent tasks: the registered MuJoCo tasks (those with a ``physics=`` option), each
#: with a defaults row in :mod:`pe_jax.config_deep`.
DEEP_TASKS = ("FetchReach-v4", "PointUMaze-v1", "Point4Rooms-v1", "PointLongCorridor-v1")


def task_kind(task_name: str) -> str:
    """``"tabular"`` for MiniGrid ids, ``"deep"`` for the MuJoCo tasks: those whose factory
    takes ``physics=`` (``envs.takes_option``; the tasks of :data:`DEEP_TASKS`).

    Raises:
      ValueError: the name is not a registered task.
    """
    import envs

    if task_name not in envs.registered():
        raise ValueError(
            f"config field 'task': unknown task {task_name!r}; "
            f"known: {', '.join(envs.registered())}"
        )
    return "deep" if envs.takes_option(task_name, "physics") else "tabular"


def config(task_name: str, **overrides: Any):
    """The paper's config for ``task_name``, with ``overrides`` applied and validated.

    Args:
      task_name: a task id from ``envs.registered()``.
      **overrides: config fields to change (an unknown field name is an error).

    Returns:
      A frozen, validated config dataclass (a JAX pytree).
    """
    cls = TabularConfig if task_kind(task_name) == "tabular" else DeepConfig
    check_fields(cls, overrides)
    if "task" in overrides:
        raise ValueError(
            f"config field 'task': given twice ({task_name!r} and {overrides['task']!r}); "
            f"pass the task only as the first argument"
        )
    check_leaf_types(cls, overrides)
    return cls.for_task(task_name, **overrides)


def check_fields(cls: type, overrides: dict[str, Any]) -> None:
    """Raise ``ValueError`` for override names that are not fields of ``cls``."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(
            f"unknown config field(s) {unknown} for {cls.__name__}; known fields: {sorted(known)}"
        )


def check_leaf_types(cls: type, overrides: dict[str, Any]) -> None:
    """Raise ``ValueError`` for an override of an array-leaf field (a float hyper-parameter)
    that is not a real number or a real array (a string, ``None``, a list, a complex)."""
    import jax
    import jax.numpy as jnp

    for f in dataclasses.fields(cls):
        if f.name not in overrides or not f.metadata.get("pytree_node", True):
            continue
        value = overrides[f.name]
        ok = isinstance(value, int | float | np.ndarray | np.generic | jax.Array)
        dtype = getattr(value, "dtype", None)
        if ok and dtype is not None:
            ok = (jnp.issubdtype(dtype, jnp.number) or jnp.issubdtype(dtype, jnp.bool_)) and (
                not jnp.issubdtype(dtype, jnp.complexfloating)
            )
        if isinstance(value, list | tuple):
            raise ValueError(
                f"config field {f.name!r} got a {type(value).__name__}; a config holds one "
                f"value per field. For a sweep, {SWEEP_RECIPE}"
            )
        if not ok:
            raise ValueError(
                f"config field {f.name!r} must be a real number or array, got {value!r}"
            )


SWEEP_RECIPE = (
    "build one config per value and stack them: "
    "cfgs = pe_jax.stack_configs([pe_jax.config(task, eps=e) for e in values]); "
    "jax.jit(jax.vmap(pe_jax.train))(cfgs, jax.random.split(key, len(values)))"
)


def check_scalar_leaves(config: Any) -> None:
    """Raise ``ValueError`` for an array leaf of ``config`` that is not a scalar.

    A trainer runs one config; a sweep is a vmap over a config whose leaves have a leading
    run axis, built by :func:`stack_configs`. Shapes are static, so this also works on
    tracers (inside ``jit``/``vmap``).
    """
    for f in dataclasses.fields(config):
        if not f.metadata.get("pytree_node", True):
            continue
        value = getattr(config, f.name)
        shape = getattr(value, "shape", ())
        if shape != ():
            raise ValueError(
                f"config field {f.name!r} has shape {tuple(shape)}; a trainer runs one config "
                f"(vmap over stacked configs for a sweep): {SWEEP_RECIPE}"
            )


def stack_configs(configs: Sequence[Any]) -> Any:
    """Stack configs into one whose array leaves have a leading run axis, for ``jax.vmap``.

    ``stacked.leaf[i] == configs[i].leaf`` (as the NumPy array of JAX's dtype); the static
    fields (shapes, loop lengths, switches) must be equal across the configs, so one compiled
    program runs them all. Example, a sweep over ε with one seed per value::

        values = [0.0, 0.1, 0.3]
        cfgs = pe_jax.stack_configs([pe_jax.config("MiniGrid-FourRooms-v0", eps=e)
                                     for e in values])
        keys = jax.random.split(jax.random.key(seed), len(values))  # seed: yours
        state, metrics = jax.jit(jax.vmap(pe_jax.train))(cfgs, keys)
        # metrics["success"][i] is the run of eps = values[i], bit for bit

    Seeds and values together: stack ``n_values * n_seeds`` configs (or vmap twice).

    Raises:
      ValueError: an empty list, a non-config entry, or configs whose static fields differ
        (the message names the field and both values).
    """
    import jax

    configs = list(configs)
    if not configs:
        raise ValueError("stack_configs needs at least one config")
    first = configs[0]
    if not dataclasses.is_dataclass(first) or not hasattr(first, "replace"):
        raise ValueError(f"stack_configs takes configs from pe_jax.config(...), got {first!r}")
    static = [f.name for f in dataclasses.fields(first) if not f.metadata.get("pytree_node", True)]
    for i, cfg in enumerate(configs[1:], start=1):
        if type(cfg) is not type(first):
            raise ValueError(
                f"configs[{i}] is a {type(cfg).__name__}, configs[0] a {type(first).__name__}; "
                f"stacked configs must be of one kind (one task)"
            )
        for name in static:
            a, b = getattr(first, name), getattr(cfg, name)
            if a != b:
                raise ValueError(
                    f"config field {name!r} differs: configs[0].{name} = {a!r}, "
                    f"configs[{i}].{name} = {b!r}; static fields set the compiled program and "
                    f"must be equal in stacked configs (pass {name}= explicitly to every config)"
                )
    leaves0, treedef = jax.tree.flatten(first)
    columns = zip(*(jax.tree.leaves(c) for c in configs), strict=True)
    stacked = [np.stack([_canonical(x) for x in col]) for col in columns]
    assert len(stacked) == len(leaves0)
    return jax.tree.unflatten(treedef, stacked)


def _canonical(x: Any) -> np.ndarray:
    """``x`` as a NumPy array of the dtype JAX gives it (float32/int32 unless x64 is on)."""
    import jax

    arr = np.asarray(x)
    return arr.astype(jax.dtypes.canonicalize_dtype(arr.dtype), copy=False)
