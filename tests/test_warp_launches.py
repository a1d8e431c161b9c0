"""benchmarks.warp_launches: the launch log's parsing, counting and the kernel chain's rows.

The parsing runs everywhere; what launches Warp kernels needs ``warp-lang`` (on the CPU here).
"""

from __future__ import annotations

import importlib.util

import pytest

from benchmarks import warp_launches as L

HAS_WARP = importlib.util.find_spec("warp") is not None
needs_warp = pytest.mark.skipif(not HAS_WARP, reason="warp-lang is not installed")


def test_parse_launch_reads_every_form_of_dim_and_ignores_other_messages():
    assert L.parse_launch("kernel: _cfrc dim: [20, 2] inputs: [] outputs: [] device: cpu") == (
        "_cfrc",
        (20, 2),
    )
    assert L.parse_launch("kernel: k dim: (20, 0) inputs: []") == ("k", (20, 0))
    assert L.parse_launch("kernel: ccd dim: 3260 inputs: []") == ("ccd", (3260,))
    assert L.parse_launch("Module smooth load on device 'cpu' took 5 ms") is None


@needs_warp
def test_count_launches_counts_what_runs_apart_from_empty_launches_and_restores_warp():
    import warp as wp

    bump = L._bump_kernel()
    a = wp.zeros(4, dtype=wp.float32, device="cpu")
    logger, flag = wp.get_logger(), wp.config.print_launches

    def call():
        for _ in range(3):
            wp.launch(bump, dim=4, inputs=[a], device="cpu")
        wp.launch(bump, dim=(4, 0), inputs=[a], device="cpu")

    out = L.count_launches(call)
    assert (out["launches"], out["empty"]) == (4, 1)
    [(name, count)] = out["kernels"].items()  # the kernel is defined inside a function
    assert name.endswith("bump") and count == 3
    assert a.numpy().tolist() == [3.0] * 4  # the launches ran; the empty one did nothing
    assert wp.get_logger() is logger and wp.config.print_launches == flag


@needs_warp
def test_chain_floor_on_the_cpu_times_the_stream_only():
    rows = L.chain_floor(5, 8, 2, device="cpu")
    assert [r["mode"] for r in rows] == ["stream"]
    r = rows[0]
    assert (r["k"], r["n"], r["repeats"]) == (5, 8, 2)
    assert r["ms_min"] <= r["ms"] and r["us_per_kernel"] == pytest.approx(1e3 * r["ms"] / 5)
    with pytest.raises(ValueError, match="k, n and repeats"):
        L.chain_floor(0, 8, 2, device="cpu")


@needs_warp
def test_point_umaze_physics_launches_one_rk4_step():
    """One physics call is MuJoCo's RK4: four evaluations (the velocity-acceleration
    accumulation once per stage), one advance of time; most launches of features the maze
    lacks are empty."""
    out = L.physics_launches("PointUMaze-v1", 3)
    k = out["kernels"]
    assert k["_rk_accumulate_velocity_acceleration"] == 4
    assert k["_next_time_builder__locals___next_time"] == 1
    assert k["_cinert"] == 4  # the model's smooth dynamics, once per stage
    assert out["non_empty"] == sum(k.values()) and 0 < out["empty"] < out["launches"]
    assert out["per_substep"] == out["non_empty"]  # one RK4 step


def test_physics_launches_rejects_other_tasks():
    with pytest.raises(ValueError, match="task must be one of"):
        L.physics_launches("MiniGrid-FourRooms-v0", 3)


def test_main_without_warp_exits_with_the_reason(monkeypatch):
    monkeypatch.setattr("benchmarks.warp_step.warp_missing", lambda: "no module 'warp'")
    with pytest.raises(SystemExit, match="no module 'warp'"):
        L.main(["--n", "3"])
    with pytest.raises(SystemExit):
        L.main(["--n", "0"])
