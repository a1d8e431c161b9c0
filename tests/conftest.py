"""Shared pytest setup: the tests run on the CPU (float32, x64 off).

A persistent XLA compilation cache inside the checkout (``.jax_cache/``, git-ignored) lets
the test workers, and the processes they start, share compiled programs within a run and
across runs of one checkout; a fresh clone starts cold. It changes compile time only, never results.

The default tier (``-m "not slow"``) compiles with XLA's backend (LLVM) optimisation at level 1
instead of XLA's default 3 (``--xla_backend_optimization_level``, added to ``XLA_FLAGS`` for the
tests and the processes they start): compiling is most of its cold time, and level 1 compiles
the trainers about twice as fast. The tests compare programs with each other or with
references, each side compiled alike, so they test the same behaviour. The slow tier's long
runs are run-bound, so a run that includes it keeps XLA's default. ``PE_JAX_TEST_XLA_OPT_LEVEL``
sets the level for any run (``3``: XLA's default); an ``XLA_FLAGS`` that already sets the
level is kept.
"""

import os
from pathlib import Path

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

from envs import xla_flags  # noqa: E402

xla_flags.apply()  # before the first JAX computation (see envs/xla_flags.py)

import jax  # noqa: E402

_CACHE = Path(__file__).resolve().parents[1] / ".jax_cache"
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
# the same cache for the processes the tests start (sweeps, workers, hosts), which compile
# the programs the tests and each other compile
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "2.0")

#: XLA's backend optimisation level of the default tier's programs (module docstring).
DEFAULT_TIER_XLA_OPT_LEVEL = "1"


def pytest_configure(config):
    """Set XLA's backend optimisation level (module docstring) before the first JAX
    computation, which no import above makes."""
    level = os.environ.get("PE_JAX_TEST_XLA_OPT_LEVEL")
    if level is None and "not slow" in (config.getoption("markexpr", "") or ""):
        level = DEFAULT_TIER_XLA_OPT_LEVEL
    flags = os.environ.get("XLA_FLAGS", "")
    if level and "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_optimization_level={level}".strip()


@pytest.fixture
def no_run(monkeypatch):
    """``experiments.sweep.main`` must stop before :func:`experiments.sweep.run_sweep`."""
    from experiments import sweep
    from tests.sweep_fixtures import tripwire

    monkeypatch.setattr(sweep, "run_sweep", tripwire)
