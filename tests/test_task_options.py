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
