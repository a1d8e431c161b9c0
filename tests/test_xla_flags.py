"""envs.xla_flags: the CPU flag is added once, never overrides the user's choice."""

import pytest

from envs import xla_flags


@pytest.fixture(autouse=True)
def _backend_not_started(request, monkeypatch):
    if request.node.name != "test_warns_when_backend_already_started":
        monkeypatch.setattr(xla_flags, "_backends_started", lambda: False)


def test_apply_appends_once(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=4")
    monkeypatch.delenv("PE_JAX_KEEP_XLA_FLAGS", raising=False)
    xla_flags.apply()
    xla_flags.apply()
    flags = xla_flags.os.environ["XLA_FLAGS"].split()
    assert flags[0] == "--xla_force_host_platform_device_count=4"
    assert flags.count("--xla_cpu_use_fusion_emitters=false") == 1
    assert xla_flags.active()


def test_user_setting_wins(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    xla_flags.apply()
    assert xla_flags.os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"
    assert not xla_flags.active()


def test_opt_out(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("PE_JAX_KEEP_XLA_FLAGS", "1")
    xla_flags.apply()
    assert xla_flags.os.environ["XLA_FLAGS"] == ""


def test_test_process_has_the_flag():
    # conftest applies it before JAX starts, as every entry point of the project does.
    assert xla_flags.active() == xla_flags.supported()
    assert xla_flags.supported()  # the pinned jaxlib (pyproject.toml) has the flag


def test_warns_when_backend_already_started(monkeypatch):
    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()  # the backend has started in this process
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.delenv("PE_JAX_KEEP_XLA_FLAGS", raising=False)
    with pytest.warns(RuntimeWarning, match="no effect"):
        xla_flags.apply()


def test_only_jaxlib_releases_that_know_the_flag():
    assert xla_flags.supported("0.10.2")
    assert not xla_flags.supported("0.11.2")  # XLA aborts on the unknown flag there
    assert not xla_flags.supported("0.9.0")


def test_not_applied_on_a_jaxlib_without_the_flag(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setattr(xla_flags, "supported", lambda version=None: False)
    xla_flags.apply()
    assert xla_flags.os.environ["XLA_FLAGS"] == ""
