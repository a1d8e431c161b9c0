"""``python -m benchmarks.time_arm``: bad command lines fail before anything compiles."""

from __future__ import annotations

import re

import pytest

from tests.sweep_fixtures import Reached, options, tripwire


@pytest.mark.parametrize(
    "argv", [["--chunks", "0"], ["--chunk-evals", "0"], ["--chunk-evals", "-1"], ["--seeds", "0"]]
)
def test_time_arm_bad_counts_fail_before_compiling(monkeypatch, argv, capsys):
    """``time_arm --chunks 0`` compiled the arm's init, then died in ``statistics.median([])``;
    ``--chunk-evals 0`` compiled a zero-length program, then IndexError; ``--seeds 0`` built an
    arm of no runs and died with an IndexError traceback."""
    from benchmarks import time_arm as T

    monkeypatch.setattr(T, "time_arm", tripwire)
    with pytest.raises(SystemExit) as e:
        T.main(argv)
    assert e.value.code == 2 and argv[0] in capsys.readouterr().err


def test_time_arm_unknown_figure_is_a_cli_error(monkeypatch, capsys):
    """``time_arm --figure fig7`` died with expand's ValueError traceback."""
    from benchmarks import time_arm as T

    monkeypatch.setattr(T, "time_arm", tripwire)
    with pytest.raises(SystemExit) as e:
        T.main(["--figure", "fig7"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--figure" in err and "fig7" in err
    with pytest.raises(Reached):  # a known figure goes on
        T.main(["--figure", "fig4", "--task", "MiniGrid-FourRooms-v0"])


def test_time_arm_usage_docstring_lists_every_option(capsys):
    """The usage block of the module docstring names every option of ``--help``."""
    import importlib

    mod = importlib.import_module("benchmarks.time_arm")
    opts = options(mod.main, capsys)
    usage = mod.__doc__.split("Usage::")[1].split("\n\n")[1]
    assert opts and not sorted(o for o in opts if o not in usage)


def test_time_arm_physics_is_a_choice(monkeypatch, capsys):
    """``--physics`` takes the MuJoCo tasks' backends only, and reaches :func:`time_arm`."""
    from benchmarks import time_arm as T

    monkeypatch.setattr(T, "time_arm", tripwire)
    with pytest.raises(SystemExit) as e:
        T.main(["--physics", "gpu"])
    assert e.value.code == 2 and "--physics" in capsys.readouterr().err
    got = _kwargs_of_main(monkeypatch, ["--physics", "c", "--breakdown"])
    assert got["physics"] == "c" and got["breakdown"] is True


def _kwargs_of_main(monkeypatch, argv):
    """The keyword arguments ``main(argv)`` calls :func:`time_arm` with (nothing runs)."""
    from benchmarks import time_arm as T

    got = {}

    def record(*args, **kwargs):
        got.update(kwargs)
        raise Reached

    monkeypatch.setattr(T, "time_arm", record)
    with pytest.raises(Reached):
        T.main(argv)
    return got


def test_time_arm_set_overrides_reach_the_configs_and_bad_ones_fail_first(monkeypatch, capsys):
    """``--set KEY=VALUE`` reaches :func:`time_arm` as JSON values; an unknown field or a
    malformed item is a command-line error before anything compiles."""
    from benchmarks import time_arm as T

    monkeypatch.setattr(T, "time_arm", tripwire)
    for bad in (["--set", "no_such_field=1"], ["--set", "early_stop"]):
        with pytest.raises(SystemExit) as e:
            T.main(["--figure", "go_phase", "--task", "PointUMaze-v1", *bad])
        assert e.value.code == 2 and "--set" in capsys.readouterr().err
    argv = ["--figure", "go_phase", "--task", "PointUMaze-v1", "--set", "early_stop=false"]
    assert _kwargs_of_main(monkeypatch, argv)["overrides"] == {"early_stop": False}


def test_time_arm_overrides_change_the_timed_configs(monkeypatch):
    """The override is in every run's config that the arm is planned with."""
    from benchmarks import time_arm as T

    seen = []

    def plan(configs, keys):
        seen.extend(configs)
        raise Reached

    monkeypatch.setattr(T.RU, "plan_arm", plan)
    with pytest.raises(Reached):
        T.time_arm("go_phase", "PointUMaze-v1", smoke=True, overrides={"early_stop": False})
    assert seen and all(c.early_stop is False for c in seen)


def test_time_arm_times_a_gridworld_arm_and_refuses_its_breakdown(capsys):
    """A tabular arm (no gradient steps) is timed like a deep one; ``--breakdown``, which
    splits a deep interval, is refused for it before anything compiles."""
    from benchmarks import time_arm as T

    with pytest.raises(SystemExit, match="tabular"):
        T.time_arm("fig3", "MiniGrid-FourRooms-v0", "pe_on", smoke=True, breakdown=True)
    import jax

    jax.clear_caches()  # compiled anew here, whatever an earlier test of this process compiled
    assert (
        T.main(["--figure", "fig3", "--task", "MiniGrid-FourRooms-v0", "--smoke", "--chunks", "2"])
        == 0
    )
    line = capsys.readouterr().out
    assert (
        "fig3/MiniGrid-FourRooms-v0__pe_on" in line
        and "per eval interval" in line
        and "CPU (" in line
        and "physics" not in line
    )
    # the compilation split by stage, the stages summing to the total
    import re

    total, trace, lower, xla = map(
        float,
        re.search(r"compile ([\d.]+) s \(trace ([\d.]+) s, lower ([\d.]+) s, xla ([\d.]+) s\)",
                  line).groups(),
    )  # fmt: skip
    assert total > 0 and abs(trace + lower + xla - total) <= 0.15


def test_time_arm_traces_one_more_chunk(tmp_path, capsys):
    """``--trace DIR`` writes a profiler trace of one more chunk (after the timed ones, which
    it leaves as they were) and prints its summary, labelled with the arm (on the CPU: no
    accelerator plane)."""
    from benchmarks import time_arm as T

    argv = ["--figure", "fig3", "--task", "MiniGrid-FourRooms-v0", "--smoke", "--chunks", "1"]
    assert T.main([*argv, "--trace", str(tmp_path / "tr")]) == 0
    out = capsys.readouterr().out
    assert list((tmp_path / "tr").rglob("*.xplane.pb"))
    assert "fig3/MiniGrid-FourRooms-v0__pe_on chunk: no accelerator plane" in out
    assert "chunks " in out and out.count(" s (env steps") == 1  # one timed chunk


def test_time_arm_digests_repeat_and_tell_states_apart(capsys):
    """``--digest``: the same command run twice prints the same state and metrics digests; one
    more chunk gives another state (and another digest)."""
    from benchmarks import time_arm as T

    argv = ["--figure", "fig3", "--task", "MiniGrid-FourRooms-v0", "--smoke", "--digest"]
    lines = []
    for chunks in ("1", "1", "2"):
        assert T.main([*argv, "--chunks", chunks]) == 0
        out = capsys.readouterr().out
        found = re.findall(r"state sha256 ([0-9a-f]{16}), metrics sha256 ([0-9a-f]{16})", out)
        assert len(found) == 1, out
        lines.append(found[0])
    assert lines[0] == lines[1]
    assert lines[2][0] != lines[0][0]
