"""Shared pytest setup: the tests run on the CPU (float32, x64 off).

A persistent XLA compilation cache inside the checkout (``.jax_cache/``, git-ignored) lets
the test workers, and the processes they start, share compiled programs within a run and
across runs of one checkout; a fresh clone starts cold. It changes compile time only, never results.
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


@pytest.fixture
def no_run(monkeypatch):
    """``experiments.sweep.main`` must stop before :func:`experiments.sweep.run_sweep`."""
    from experiments import sweep
    from tests.sweep_fixtures import tripwire

    monkeypatch.setattr(sweep, "run_sweep", tripwire)
