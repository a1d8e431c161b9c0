"""``envs.make``'s errors for task options: unknown names and options that contradict the id."""

from __future__ import annotations

import pytest

import envs


@pytest.mark.parametrize(
    ("name", "option"),
    [("PointUMaze-v1", "solver_iteration"), ("FetchReach-v4", "contact")],
)
def test_mjx_unknown_option_is_a_value_error_naming_task_and_options(name, option):
    # was Python's TypeError "__init__() got an unexpected keyword argument"; the check runs
    # before the MuJoCo model is built
    with pytest.raises(ValueError, match=rf"{name}: unknown option\(s\) \['{option}'\]") as e:
        envs.make(name, **{option: 1})
    assert "episode_length" in str(e.value)  # the options the task does have are listed
    assert "'physics'" in str(e.value)


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("MiniGrid-LavaGapS5-v0", {"size": 7}),
        ("MiniGrid-LavaCrossingS9N1-v0", {"num_crossings": 3}),
        ("MiniGrid-SimpleCrossingS9N1-v0", {"lava": True}),
    ],
)
def test_option_contradicting_the_task_id_is_refused(name, options):
    # size=7 on the S5 id built an S7 board under the S5 name (results would be mislabelled)
    with pytest.raises(ValueError, match="contradicts its name"):
        envs.make(name, **options)


def test_option_equal_to_the_fixed_value_is_accepted():
    task = envs.make("MiniGrid-LavaGapS5-v0", size=5)
    assert (task.width, task.max_steps) == (5, 4 * 5 * 5)
    other = envs.make("MiniGrid-LavaGapS5-v0", max_steps=20)  # a free option still works
    assert other.max_steps == 20


def test_point_umaze_physics_option():
    from envs.point_umaze import PointUMazeC

    c = envs.make("PointUMaze-v1", physics="c")
    assert isinstance(c, PointUMazeC) and c.backend == "c"
    assert (c.mj_model.opt.iterations, c.mj_model.opt.ls_iterations) == (100, 50)  # MuJoCo's
    m = envs.make("PointUMaze-v1", physics="mjx", solver_iterations=7)
    assert m.backend == "mjx" and m.mj_model.opt.iterations == 7
    assert envs.make("PointUMaze-v1", physics="c", ls_iterations=9).mj_model.opt.ls_iterations == 9
    auto = envs.make("PointUMaze-v1")
    import jax

    assert auto.backend == ("c" if jax.default_backend() == "cpu" else "mjx")
    with pytest.raises(ValueError, match="physics must be one of"):
        envs.make("PointUMaze-v1", physics="C")
    with pytest.raises(ValueError, match="solver_iterations must be >= 1"):
        envs.make("PointUMaze-v1", physics="c", solver_iterations=0)


def test_takes_option_reads_the_factory_without_building_the_task():
    import envs

    assert envs.takes_option("PointUMaze-v1", "physics")
    assert envs.takes_option("FetchReach-v4", "physics")
    assert not envs.takes_option("MiniGrid-FourRooms-v0", "physics")
    assert not envs.takes_option("NoSuchTask-v0", "physics")


@pytest.mark.parametrize("warp_installed", [True, False])
def test_auto_physics_picks_warp_on_a_gpu_where_it_is_installed(monkeypatch, warp_installed):
    """``physics="auto"``: the C engine on the CPU; on a GPU MJX-Warp for FetchReach where
    ``warp-lang`` is found, MJX otherwise and for every point maze, PointUMaze too, whose
    MJX-Warp (``physics="warp"``) departs from the reference's floor contact."""
    import importlib.util

    from envs import mujoco_c

    real_find = importlib.util.find_spec

    def find_spec(name, *a, **k):
        if name == "warp":
            return object() if warp_installed else None
        return real_find(name, *a, **k)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    monkeypatch.setattr(mujoco_c.jax, "default_backend", lambda: "cpu")
    assert mujoco_c.resolve_physics("FetchReach-v4", "auto") == "c"
    assert not mujoco_c.warp_usable()
    monkeypatch.setattr(mujoco_c.jax, "default_backend", lambda: "gpu")
    assert mujoco_c.warp_usable() is warp_installed
    expected = "warp" if warp_installed else "mjx"
    assert mujoco_c.resolve_physics("FetchReach-v4", "auto") == expected
    assert mujoco_c.resolve_physics("PointUMaze-v1", "auto") == "mjx"
    assert mujoco_c.resolve_physics("PointUMaze-v1", "warp") == "warp"
    assert mujoco_c.WARP_AUTO_TASKS <= mujoco_c.WARP_TASKS
    assert mujoco_c.resolve_physics("Point4Rooms-v1", "auto") == "mjx"  # no MJX-Warp backend
    # asked for by name, impl or physics, the choice does not depend on the machine
    assert mujoco_c.resolve_physics("FetchReach-v4", "auto", "jax") == "mjx"
    assert mujoco_c.resolve_physics("FetchReach-v4", "mjx") == "mjx"
    assert mujoco_c.resolve_physics("FetchReach-v4", "auto", "warp") == "warp"


def test_warp_physics_is_refused_for_the_point_mazes_without_it():
    for name in ("Point4Rooms-v1", "PointLongCorridor-v1"):
        with pytest.raises(ValueError, match="physics='warp' .* not available for this task"):
            envs.make(name, physics="warp")


def test_warp_physics_without_warp_lang_is_a_clear_error(monkeypatch):
    from envs import mujoco_c

    monkeypatch.setattr(mujoco_c, "warp_installed", lambda: False)
    for name in ("PointUMaze-v1", "FetchReach-v4"):
        with pytest.raises(ValueError, match="MJX-Warp needs warp-lang, which is not installed"):
            envs.make(name, physics="warp")
    with pytest.raises(ValueError, match="needs warp-lang"):
        envs.make("FetchReach-v4", impl="warp")
