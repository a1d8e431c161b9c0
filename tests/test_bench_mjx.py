"""``benchmarks.bench_mjx``: which task each ``--impl``/``--physics`` pair builds."""

import pytest

import envs
from benchmarks import bench_mjx
from envs import mujoco_c


def test_impl_names_the_physics_unless_physics_is_given():
    opts = bench_mjx.task_options
    assert opts("FetchReach-v4", None, None) == {"physics": "mjx"}
    assert opts("FetchReach-v4", "jax", None) == {"physics": "mjx", "impl": "jax"}
    assert opts("FetchReach-v4", "warp", None) == {"physics": "warp", "impl": "warp"}
    assert opts("FetchReach-v4", "warp", "auto") == {"physics": "auto", "impl": "warp"}
    assert opts("FetchReach-v4", None, "c") == {"physics": "c"}
    # impl is FetchReach's option: the other task keeps its physics
    assert opts("PointUMaze-v1", "warp", None) == {"physics": "mjx"}
    assert opts("PointUMaze-v1", "warp", "c") == {"physics": "c"}


def test_a_physics_that_disagrees_with_impl_is_rejected_by_the_task():
    with pytest.raises(ValueError, match="does not apply to physics='mjx'"):
        envs.make("FetchReach-v4", **bench_mjx.task_options("FetchReach-v4", "warp", "mjx"))


@pytest.mark.skipif(not mujoco_c.warp_installed(), reason="warp-lang is not installed")
def test_impl_warp_builds_the_warp_task():
    task = envs.make("FetchReach-v4", **bench_mjx.task_options("FetchReach-v4", "warp", None))
    assert task.backend == "warp" and task.impl == "warp"
