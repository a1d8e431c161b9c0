"""XLA flags the project needs on the CPU, applied before JAX starts its CPU backend.

XLA's CPU "fusion emitters" (the default since 2025) compile MJX's kinematic chain (a
``concatenate`` of quaternion products per tree level) into loop fusions that recompute their
operands for every output element: ``mjx.kinematics`` of ``FetchReach-v4`` takes 9 ms for one
copy and 450 ms for 16 vmapped copies, against 0.7 ms with the older emitters
(``--xla_cpu_use_fusion_emitters=false``). The flag leaves GPU and TPU backends alone and does
not change the gridworld or tabular throughput measurably.

:func:`apply` appends the flag to ``XLA_FLAGS`` unless the user already set
``xla_cpu_use_fusion_emitters`` there, set ``PE_JAX_KEEP_XLA_FLAGS=1``, or runs a jaxlib that
no longer knows the flag (:func:`supported`; XLA would abort on it). XLA reads
``XLA_FLAGS`` once, when the first backend starts, so the flag takes effect only if
``envs`` or ``pe_jax`` is imported before the first JAX computation; :func:`active` says
whether it is set, and :func:`apply` warns when the CPU backend had already started without it.
"""

from __future__ import annotations

import os
import sys
import warnings

CPU_FLAGS = ("--xla_cpu_use_fusion_emitters=false",)
# XLA aborts the process on a flag it does not know, and jaxlib 0.11 dropped this one (seen on
# jaxlib 0.11.2: "Unknown flag in XLA_FLAGS"), so it is applied only to the jaxlib releases
# known to have it: the project's pin (0.10.x).
SUPPORTED_JAXLIB = ((0, 10),)


def supported(version: str | None = None) -> bool:
    """Whether the installed (or the given) jaxlib version takes :data:`CPU_FLAGS`."""
    if version is None:
        try:
            from importlib.metadata import version as dist_version

            version = dist_version("jaxlib")
        except Exception:  # not installed: nothing to configure
            return False
    parts = tuple(int(p) for p in version.split(".")[:2] if p.isdigit())
    return parts in SUPPORTED_JAXLIB


def apply() -> None:
    """Append :data:`CPU_FLAGS` to ``XLA_FLAGS`` (idempotent; see the module docstring)."""
    if os.environ.get("PE_JAX_KEEP_XLA_FLAGS", "") not in ("", "0") or not supported():
        return
    flags = os.environ.get("XLA_FLAGS", "")
    missing = [flag for flag in CPU_FLAGS if flag.split("=", 1)[0] not in flags]
    if not missing:
        return
    os.environ["XLA_FLAGS"] = " ".join([flags, *missing]).strip()
    if _backends_started():
        warnings.warn(
            "JAX started its backends before `envs`/`pe_jax` was imported, so XLA_FLAGS "
            f"{' '.join(missing)} has no effect in this process: vmapped MJX steps on the CPU "
            "run ~100x slower. Import envs or pe_jax before the first JAX computation, or set "
            "XLA_FLAGS yourself.",
            RuntimeWarning,
            stacklevel=3,
        )


def _backends_started() -> bool:
    """Whether JAX has already started its backends (then ``XLA_FLAGS`` is read already)."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - private module moved
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else False


def active() -> bool:
    """Whether every flag of :data:`CPU_FLAGS` is in ``XLA_FLAGS`` of this process."""
    flags = os.environ.get("XLA_FLAGS", "")
    return all(flag in flags for flag in CPU_FLAGS)
