"""envs.xla_flags: the CPU flag is added once, never overrides the user's choice."""

from envs import xla_flags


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
    assert xla_flags.active()
