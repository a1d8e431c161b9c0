"""The physics backend of a MuJoCo arm in its results files, parts and checkpoints.

``physics="auto"`` makes a MuJoCo task run on the C engine on a CPU and on MJX on an
accelerator, and the arm's spec hash does not say which: results files record it, parts of one
arm made on different backends are not merged, ``--list`` flags them, and a checkpoint of the
other backend is not resumed. Files without the entry predate the option: MuJoCo ones are MJX.
The same holds for the fingerprint of the task's compiled MuJoCo model: files without it
predate it and were made with the point robot's earlier geoms (``geom_solimp="mujoco_default"``).
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

import envs
import pe_jax
from envs import mujoco_c
from experiments import checkpoint as C
from experiments import results as R
from experiments import runner
from experiments.listing import arm_status
from experiments.specs import ArmSpec
from tests import toy_trainer as toy
from tests.sweep_fixtures import curves

MAZE = "PointUMaze-v1"
#: The models of the maze: as built now on each backend, and as files without the entry had it.
NOW = {p: R.task_model(MAZE, (("physics", p),)) for p in ("c", "mjx")}
OLD = {p: R.legacy_model(MAZE, (), p) for p in ("c", "mjx")}


def _label(physics: str, model: dict) -> str:
    return R.engine_label(physics, model[physics])


def _arm(task=MAZE, n_runs=4) -> ArmSpec:
    return ArmSpec(
        config="figX",
        task=task,
        task_label=task,
        arm="a",
        arm_label="a",
        seed=0,
        overrides=({},) * n_runs,
        grid=({},) * n_runs,
        group=(0,) * n_runs,
        rep=tuple(range(n_runs)),
        smoke=False,
    )


def _part_meta(arm: ArmSpec, p: int, count: int, idx, physics="absent", model="absent") -> dict:
    meta = {
        "spec": arm.spec(),
        "spec_hash": R.spec_hash(arm.spec()),
        "n_runs": len(idx),
        "num_evals": 3,
        "host": {"index": p, "count": count, "shard": True},
        "configs": [{"task": arm.task, "task_options": []} for _ in idx],
    }
    if physics != "absent":
        meta[R.PHYSICS_KEY] = physics
    if model != "absent":
        meta[R.MODEL_KEY] = model
    return meta


def _arrays(idx, level):
    return {**curves(len(idx), level=level), "run_index": np.asarray(idx, np.int32)}


def _write_legacy(path, arrays, meta):
    """A results file as written before the ``physics=`` option: no physics entry."""
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {**meta, "format_version": R.FORMAT_VERSION, "complete": True}
    np.savez_compressed(path, **arrays, **{R.META_KEY: np.array(json.dumps(doc))})
    return path


def _write_part(out, arm, p, count, idx, physics, level=0.0, model="absent"):
    """A part as the sweep writes it (``R.write``: the model it builds now, unless ``model``
    says another), or with ``physics="absent"`` as written before both entries existed."""
    path = arm.path(out, f".host{p}of{count}")
    if physics == "absent":
        return _write_legacy(path, _arrays(idx, level), _part_meta(arm, p, count, idx))
    meta = _part_meta(arm, p, count, idx, physics, model)
    return R.write(path, _arrays(idx, level), meta)


def test_results_file_records_the_physics_its_task_resolves_to(tmp_path):
    arm = _arm(n_runs=2)
    meta = _part_meta(arm, 0, 1, [0, 1])
    meta["configs"] = [{"task": MAZE, "task_options": [["physics", "mjx"]]}] * 2
    got = R.load(R.write(tmp_path / "mjx.npz", curves(2), meta)).meta
    assert got[R.PHYSICS_KEY] == "mjx"
    # default options: what envs.make resolves "auto" to on this machine
    meta["configs"] = [{"task": MAZE, "task_options": []}] * 2
    got = R.load(R.write(tmp_path / "auto.npz", curves(2), meta)).meta
    assert got[R.PHYSICS_KEY] == envs.make(MAZE).physics
    assert got[R.PHYSICS_KEY] == ("c" if jax.default_backend() == "cpu" else "mjx")
    # a task without a physics backend records none
    grid = _arm("MiniGrid-LavaGapS5-v0", n_runs=2)
    got = R.load(R.write(tmp_path / "grid.npz", curves(2), _part_meta(grid, 0, 1, [0, 1]))).meta
    assert R.PHYSICS_KEY in got and got[R.PHYSICS_KEY] is None
    assert R.recorded_physics(got) is None


def test_files_without_the_entry_count_as_mjx_on_mujoco_tasks_only():
    assert R.recorded_physics({"spec": {"task": MAZE}}) == "mjx"
    assert R.recorded_physics({"spec": {"task": "FetchReach-v4"}}) == "mjx"
    assert R.recorded_physics({"spec": {"task": "MiniGrid-FourRooms-v0"}}) is None
    assert R.recorded_physics({"spec": {"task": MAZE}, R.PHYSICS_KEY: "c"}) == "c"


def test_parts_made_on_different_physics_are_not_merged(tmp_path):
    """The recorded MJX parts 0-3 of an arm and parts 4-5 run later on a CPU (C engine) were
    merged into one arm of mixed physics."""
    arm = _arm(n_runs=6)
    legacy = [_write_part(tmp_path, arm, p, 6, [p], "absent", level=0.9) for p in range(4)]
    new = [_write_part(tmp_path, arm, p, 6, [p], "c", level=0.1) for p in (4, 5)]
    before = {p: p.read_bytes() for p in legacy + new}
    problems: dict = {}
    assert R.load_dir(tmp_path, problems) == {}
    assert sorted(problems) == sorted(legacy + new)
    msg = problems[new[0]]
    assert "figX/PointUMaze-v1__a" in msg
    mix = f"parts 0, 1, 2, 3 of 6 on {_label('mjx', OLD)}, parts 4, 5 of 6 on {_label('c', NOW)}"
    assert mix in msg, msg
    assert "task_options" in msg and "redo the arm" in msg
    assert {p: p.read_bytes() for p in before} == before  # nothing on disk changed
    assert R.load_incomplete_parts(tmp_path) == {}
    # parts 4-5 redone on MJX with the recorded parts' model: one arm, all MJX, that model
    for p in (4, 5):
        _write_part(tmp_path, arm, p, 6, [p], "mjx", level=0.5, model=OLD["mjx"])
    got = R.load_dir(tmp_path)[("figX", MAZE, "a")]
    assert got.meta[R.PHYSICS_KEY] == "mjx" and got.meta[R.MODEL_KEY] == OLD["mjx"]
    assert [q[R.PHYSICS_KEY] for q in got.meta["parts"]] == ["mjx"] * 6
    assert [q[R.MODEL_KEY] for q in got.meta["parts"]] == [OLD["mjx"]] * 6
    np.testing.assert_allclose(got.arrays["success"][:, 0], [0.9] * 4 + [0.5] * 2)


def test_list_shows_the_physics_and_flags_a_mix(tmp_path):
    arm = _arm(n_runs=4)
    for p in (0, 1):
        _write_part(tmp_path, arm, p, 4, [p], "absent")
    status = arm_status(arm, tmp_path)
    assert status.startswith(f"2/4 parts done (0, 1), physics {_label('mjx', OLD)}, another"), (
        status
    )
    _write_part(tmp_path, arm, 2, 4, [2], "c")
    status = arm_status(arm, tmp_path)
    assert status.startswith("3/4 parts done (0, 1, 2), MIXED PHYSICS (")
    mix = f"parts 0, 1 of 4 on {_label('mjx', OLD)}, part 2 of 4 on {_label('c', NOW)}"
    assert mix in status and "not merged" in status
    _write_part(tmp_path, arm, 3, 4, [3], "c")
    assert arm_status(arm, tmp_path).startswith("done (4 hosts), MIXED PHYSICS (")
    whole = _arm(n_runs=2)._replace(arm="b")
    meta = _part_meta(whole, 0, 1, [0, 1], physics="c")
    del meta["host"]
    R.write(whole.path(tmp_path), curves(2), meta)
    assert arm_status(whole, tmp_path) == f"done, physics {_label('c', NOW)}"
    grid = _arm("MiniGrid-LavaGapS5-v0", n_runs=2)
    R.write(grid.path(tmp_path), curves(2), {**_part_meta(grid, 0, 1, [0, 1]), "host": {}})
    assert arm_status(grid, tmp_path) == "done"


class Stop(Exception):
    """Raised by a test hook to interrupt an arm."""


def _saved_at_2(path, configs, keys, **ck):
    def stop(done):
        if done == 2:
            raise Stop

    save = C.ArmCheckpoint(path, every_s=0, identity={"spec_hash": "a"}, on_save=stop, **ck)
    with pytest.raises(Stop):
        runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=save)


def _rerun(path, configs, keys, physics):
    logs: list[str] = []
    ck = C.ArmCheckpoint(
        path, every_s=1e9, identity={"spec_hash": "a"}, log=logs.append, physics=physics
    )
    runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)
    return ck, logs


@pytest.mark.parametrize(
    "saved, current, resumed",
    [
        ("mjx", "c", False),
        ("c", "mjx", False),
        ("c", "c", True),
        (None, "c", False),
        (None, "mjx", True),
    ],  # fmt: skip
)
def test_checkpoint_of_the_other_physics_is_ignored(tmp_path, saved, current, resumed):
    """A checkpoint made on MJX was resumed by a run on the C engine (and the other way) when
    nothing else differed; one without the entry predates the option and is an MJX one."""
    configs = toy.make_configs(2, num_evals=4, steps_per_eval=3)
    keys = jax.random.split(jax.random.key(3), 2)
    path = tmp_path / "m.ckpt"
    _saved_at_2(path, configs, keys, physics=saved)
    ck, logs = _rerun(path, configs, keys, current)
    assert ck.resumed_from == (2 if resumed else 0), logs
    if not resumed:
        shown = json.dumps(saved or "mjx")
        assert f'physics: {shown} != "{current}"' in logs[0] and "ignored" in logs[0], logs


def test_a_part_about_to_run_on_the_other_physics_is_named(tmp_path):
    from experiments.parts import physics_clash

    arm = _arm(n_runs=4)
    assert physics_clash(arm, tmp_path, _label("c", NOW)) is None  # no parts yet
    for p in (0, 1):
        _write_part(tmp_path, arm, p, 4, [p], "absent")
    assert physics_clash(arm, tmp_path, _label("mjx", OLD)) is None
    for now in (_label("c", NOW), _label("mjx", NOW)):  # another backend, or model
        msg = physics_clash(arm, tmp_path, now)
        on_disk = f"figX/PointUMaze-v1__a: parts 0, 1 of 4 on {_label('mjx', OLD)} on disk"
        assert msg.startswith(on_disk), msg
        assert repr(now) in msg and "not merged" in msg


def test_sweep_skips_a_part_that_would_not_merge_with_the_parts_on_disk(tmp_path):
    """``run_one`` with ``--shard`` does not compute a part whose physics differs from the
    parts already done (its results could never be merged), and changes nothing on disk."""
    from experiments import arms as A

    arm = _arm(n_runs=4)
    for p in (0, 1):
        _write_part(tmp_path, arm, p, 4, [p], "absent")  # recorded on MJX
    before = {f: f.read_bytes() for f in tmp_path.rglob("*.npz")}
    ran, lines = [], []

    def run_arm(*a, **k):  # never reached
        ran.append(1)
        raise AssertionError("the part was computed")

    out = A.run_one(
        arm,
        tmp_path,
        shard=(2, 4),
        make_config=lambda task, **ov: pe_jax.config(
            task, total_steps=2000, eval_every=1000, task_options=(("physics", "c"),)
        ),
        run_arm=run_arm,
        progress=False,
        log=lines.append,
    )
    assert out.status == "unavailable" and not ran
    assert "not merged" in out.message and "parts 0, 1 of 4 on mjx" in out.message
    assert any(line.startswith("[skip] figX/PointUMaze-v1__a part 2/4") for line in lines)
    after = {f: f.read_bytes() for f in tmp_path.rglob("*.npz*") if f.suffix != ".lock"}
    assert after == before  # no results file changed, no checkpoint written


def test_the_model_fingerprint_names_what_a_backend_takes_beyond_the_model():
    """A backend's own options (``physics_options``: the point mazes' box-box collider, which
    the Warp model alone carries) enter the fingerprint; without them it is the model's."""
    task = envs.make(MAZE, physics="c")
    assert not getattr(task, "physics_options", ())
    alone = R.model_fingerprint(task.mj_model)
    assert R.model_fingerprint(task.mj_model, ()) == alone == NOW["c"]
    primitive = R.model_fingerprint(task.mj_model, (("box_box", "primitive"),))
    ccd = R.model_fingerprint(task.mj_model, (("box_box", "ccd"),))
    assert len({alone, primitive, ccd}) == 3


@pytest.mark.skipif(not mujoco_c.warp_installed(), reason="warp-lang is not installed")
def test_point_maze_parts_made_with_the_two_warp_colliders_have_two_models():
    """On MJX-Warp the collider is part of the task's model fingerprint, so a part made with
    ``box_box="ccd"`` is not merged with one made with the default primitive."""
    model = R.task_model(MAZE, (("physics", "warp"),))
    assert model == R.task_model(MAZE, (("box_box", "primitive"), ("physics", "warp")))
    assert model != R.task_model(MAZE, (("box_box", "ccd"), ("physics", "warp")))
    assert model != NOW["c"]  # the same mj_model: the collider tells the backends' models apart


def test_the_model_fingerprint_tells_the_point_robots_geoms_apart():
    """The robot geoms' ``solimp`` is the one difference between the maze's model now and as
    its earlier files had it; the fingerprint sees it, and only it, on both backends."""
    assert NOW["c"] != OLD["c"] and NOW["mjx"] != OLD["mjx"]
    assert OLD["c"] == R.task_model(MAZE, (("geom_solimp", "mujoco_default"), ("physics", "c")))
    assert R.task_model(MAZE, (("geom_solimp", "reference"), ("physics", "c"))) == NOW["c"]
    # the same model built again, or by hand from the same XML, has the same fingerprint
    import mujoco

    task = envs.make(MAZE, physics="c")
    rebuilt = mujoco.MjModel.from_xml_string(task.maze.xml())
    assert R.model_fingerprint(rebuilt) == R.model_fingerprint(task.mj_model)
    changed = mujoco.MjModel.from_xml_string(task.maze.xml())
    changed.geom_friction[0, 0] += 1e-9
    assert R.model_fingerprint(changed) != R.model_fingerprint(task.mj_model)
    # a task without the option had the model it has now; a gridworld has none
    assert R.legacy_model("FetchReach-v4", (), "c") == R.task_model("FetchReach-v4")
    assert R.task_model("MiniGrid-FourRooms-v0") is None
    assert R.recorded_model({"spec": {"task": "MiniGrid-FourRooms-v0"}}) is None
    assert R.recorded_model({"spec": {"task": MAZE}, R.PHYSICS_KEY: "c"}) == OLD["c"]
    assert R.recorded_model({"spec": {"task": MAZE}, R.MODEL_KEY: "x"}) == "x"


def test_a_results_file_records_the_model_of_its_backend(tmp_path):
    arm = _arm(n_runs=2)
    for physics in ("c", "mjx"):
        meta = _part_meta(arm, 0, 1, [0, 1], physics=physics)
        got = R.load(R.write(tmp_path / f"{physics}.npz", curves(2), meta)).meta
        assert got[R.MODEL_KEY] == NOW[physics]
    meta = _part_meta(arm, 0, 1, [0, 1], physics="c")
    meta["configs"] = [{"task": MAZE, "task_options": [["geom_solimp", "mujoco_default"]]}] * 2
    assert R.load(R.write(tmp_path / "old.npz", curves(2), meta)).meta[R.MODEL_KEY] == OLD["c"]


def test_parts_of_two_models_of_one_backend_are_not_merged(tmp_path):
    """Parts 0-1 recorded on the C engine before the point robot's geoms changed, and parts
    2-3 run now on the C engine, would have been merged into one arm of two models."""
    arm = _arm(n_runs=4)
    old = [_write_part(tmp_path, arm, p, 4, [p], "absent") for p in (0, 1)]
    for path in old:  # recorded on the C engine, before the model entry
        res = R.load(path)
        _write_legacy(path, res.arrays, {**res.meta, R.PHYSICS_KEY: "c"})
    new = [_write_part(tmp_path, arm, p, 4, [p], "c") for p in (2, 3)]
    problems: dict = {}
    assert R.load_dir(tmp_path, problems) == {}
    mix = f"parts 0, 1 of 4 on {_label('c', OLD)}, parts 2, 3 of 4 on {_label('c', NOW)}"
    assert mix in problems[new[0]], problems
    assert "MIXED PHYSICS" in arm_status(arm, tmp_path)


@pytest.mark.parametrize(
    "saved, current, legacy, resumed",
    [("m1", "m2", None, False), ("m1", "m1", None, True), (None, "m1", "m1", True),
     (None, "m2", "m1", False)],
)  # fmt: skip
def test_checkpoint_of_another_model_is_ignored(tmp_path, saved, current, legacy, resumed):
    """A checkpoint saved with another model is not resumed; one saved without the entry
    counts as made with the task's legacy model."""
    configs = toy.make_configs(2, num_evals=4, steps_per_eval=3)
    keys = jax.random.split(jax.random.key(3), 2)
    path = tmp_path / "m.ckpt"
    _saved_at_2(path, configs, keys, model=saved)
    logs: list[str] = []
    ck = C.ArmCheckpoint(
        path, every_s=1e9, identity={"spec_hash": "a"}, log=logs.append, model=current,
        legacy_model=legacy,
    )  # fmt: skip
    runner.run_arm(configs, keys, trainer=toy, chunk_evals=1, checkpoint=ck)
    assert ck.resumed_from == (2 if resumed else 0), logs
    if not resumed:
        assert "model:" in logs[0] and "ignored" in logs[0], logs


def test_list_says_when_the_recorded_model_is_not_the_tasks_now(tmp_path):
    arm = _arm(n_runs=2)
    for p in (0, 1):
        _write_part(tmp_path, arm, p, 2, [p], "absent")  # the earlier model, on MJX
    assert arm_status(arm, tmp_path) == (
        f"done (2 hosts), physics {_label('mjx', OLD)}, another model than the task's now "
        f"(model {NOW['mjx']}): a rerun would give other numbers"
    )
    now = _arm(n_runs=2)._replace(arm="b")
    for p in (0, 1):
        _write_part(tmp_path, now, p, 2, [p], "c")  # the model the task builds now
    assert arm_status(now, tmp_path) == f"done (2 hosts), physics {_label('c', NOW)}"


def test_a_recorded_backend_is_put_into_options_that_leave_it_to_auto():
    """The model a file of each backend would have here is built on that backend: its name
    goes into ``physics`` where the options say ``"auto"`` and no ``impl`` names it."""
    for physics in R.PHYSICS_NAMES:
        assert R._on_backend((), physics) == {"physics": physics}
    assert R._on_backend((("impl", "warp"),), "warp") == {"impl": "warp"}
    assert R._on_backend((("physics", "c"),), "mjx") == {"physics": "c"}
    assert R._on_backend((), None) == {}
