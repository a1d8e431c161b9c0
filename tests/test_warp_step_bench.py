"""benchmarks.warp_step: HLO instruction counts, the command line, the rows without warp-lang.

Fast (no task is stepped): the counts are checked on a hand-written HLO module and on small
compiled JAX loops; the MJX-Warp rows' skip is checked with ``warp_missing`` patched, so it
runs the same whether or not ``warp-lang`` is installed.
"""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import warp_step as W

HAS_WARP = importlib.util.find_spec("warp") is not None

# A module in the shape XLA prints it: a fusion (whose fused instructions must not count), a
# while of 20 iterations whose body calls a computation (``call``) and holds a reduce (its
# reducer must not count) and a conditional, tuple types with nested tuples, ``/*index=*/``
# comments and layouts, and string attributes that mention ``body=``.
HLO = """\
HloModule jit_f, entry_computation_layout={(f32[4]{0})->f32[4]{0}}

FileNames
1 "x.py"

%fused_add (p0: f32[4], p1: f32[4]) -> f32[4] {
  %p0 = f32[4]{0} parameter(0)
  %p1 = f32[4]{0} parameter(1)
  %copy.99 = f32[4]{0} copy(%p0)
  ROOT %add.9 = f32[4]{0} add(%copy.99, %p1)
}

%sum (a: f32[], b: f32[]) -> f32[] {
  %a = f32[] parameter(0)
  %b = f32[] parameter(1)
  %fusion.98 = f32[] fusion(%a, %b), kind=kLoop, calls=%fused_add
  ROOT %add.8 = f32[] add(%a, %b)
}

%helper (h: f32[4]) -> f32[4] {
  %h = f32[4]{0} parameter(0)
  %cc.1 = (f32[4]{0}, (s32[], f32[2,2]{1,0})) custom-call(%h), custom_call_target="warp_ffi_1"
  ROOT %gte.1 = f32[4]{0} get-tuple-element(%cc.1), index=0
}

%then (t: f32[4]) -> f32[4] {
  %t = f32[4]{0} parameter(0)
  ROOT %copy.5 = f32[4]{0} copy(%t)
}

%else (e: f32[4]) -> f32[4] {
  %e = f32[4]{0} parameter(0)
  ROOT %fusion.6 = f32[4]{0} fusion(%e, %e), kind=kLoop, calls=%fused_add
}

%body (arg: (s32[], f32[4], /*index=2*/(f32[4], pred[]))) -> (s32[], f32[4], (f32[4], pred[])) {
  %arg = (s32[], f32[4]{0}, /*index=2*/(f32[4]{0}, pred[])) parameter(0)
  %gte.2 = f32[4]{0} get-tuple-element(%arg), index=1
  %fusion.1 = f32[4]{0} fusion(%gte.2, %gte.2), kind=kLoop, calls=%fused_add, metadata={op_name="jit(f)/while/body/add"}
  %call.1 = f32[4]{0} call(%fusion.1), to_apply=%helper
  %copy.2 = f32[4]{0} copy(%call.1)
  %r = f32[] reduce(%copy.2, %zero), dimensions={0}, to_apply=%sum
  %p = pred[] compare(%r, %r), direction=LT
  %cond.1 = f32[4]{0} conditional(%p, %copy.2, %copy.2), true_computation=%then, false_computation=%else
  %i = s32[] get-tuple-element(%arg), index=0
  %t2 = (f32[4]{0}, pred[]) tuple(%cond.1, %p)
  ROOT %out = (s32[], f32[4]{0}, /*index=2*/(f32[4]{0}, pred[])) tuple(%i, %cond.1, %t2)
}

%cond (c: (s32[], f32[4], /*index=2*/(f32[4], pred[]))) -> pred[] {
  %c = (s32[], f32[4]{0}, /*index=2*/(f32[4]{0}, pred[])) parameter(0)
  ROOT %lt = pred[] fusion(%c), kind=kLoop, calls=%fused_add
}

ENTRY %main (x: f32[4]) -> f32[4] {
  %x = f32[4]{0} parameter(0)
  %copy.3 = f32[4]{0} copy(%x), metadata={op_name="body=%else to_apply=%helper"}
  %init = (s32[], f32[4]{0}, /*index=2*/(f32[4]{0}, pred[])) tuple(%zero, %copy.3, %copy.3)
  %while.1 = (s32[], f32[4]{0}, /*index=2*/(f32[4]{0}, pred[])) while(%init), condition=%cond, body=%body, metadata={op_name="jit(f)/while"}, backend_config={"known_trip_count":{"n":"20"}}
  %gte.9 = f32[4]{0} get-tuple-element(%while.1), index=1
  ROOT %fusion.2 = f32[4]{0} fusion(%gte.9, %gte.9), kind=kLoop, calls=%fused_add
}
"""  # noqa: E501  (HLO lines as XLA prints them)


def test_counts_of_a_hand_written_module():
    comps, entry = W.parse_hlo(HLO)
    assert entry == "main"
    ops = {i["name"]: i["opcode"] for i in comps["body"]}
    assert ops["arg"] == "parameter" and ops["call.1"] == "call"
    assert {i["name"]: i["opcode"] for i in comps["helper"]}["cc.1"] == "custom-call"
    assert ops["out"] == "tuple" and ops["cond.1"] == "conditional"
    c = W.hlo_counts(HLO)
    # one iteration: body fusion.1, the cond's fusion, else's fusion.6; copy.2 and then's copy.5;
    # the helper's custom-call (through call.1); not the fused copy.99 nor the reducer's fusion.
    assert {k: c["loop"][k] for k in W.KINDS} == {
        "fusion": 3,
        "copy": 2,
        "custom-call": 1,
        "while": 0,
    }
    assert c["loop"]["custom_call_targets"] == {"warp_ffi_1": 1}
    assert {k: c["overall"][k] for k in W.KINDS} == {
        "fusion": 4,
        "copy": 3,
        "custom-call": 1,
        "while": 1,
    }
    assert c["loops"] == 1
    assert W.hlo_counts(HLO, trip_count=7) == {
        "overall": c["overall"],
        "loop": None,
        "loops": 0,
    }
    with pytest.raises(ValueError, match="ENTRY"):
        W.hlo_counts(HLO.replace("ENTRY ", ""))


def _callback(x):
    return jax.pure_callback(np.sin, jax.ShapeDtypeStruct(x.shape, x.dtype), x)


@pytest.mark.parametrize("outer", [3, 20])
def test_counts_of_a_compiled_loop(outer):
    """An outer ``fori_loop`` of ``outer`` iterations around an inner one of 20 whose body
    makes two host callbacks (custom-calls) and one more after the inner loop: the inner loop is
    found (also when the outer has 20 iterations too), with its 2 custom-calls, no loop inside,
    and the whole program has 3 custom-calls and 2 loops."""

    def inner(i, x):
        return _callback(jnp.cos(_callback(x) * i)) + 1.0

    def f(x):
        def outer_body(i, x):
            return _callback(jax.lax.fori_loop(0, 20, inner, x)) * 0.5

        return jax.lax.fori_loop(0, outer, outer_body, x)

    text = jax.jit(f).lower(jnp.ones(8)).compile().as_text()
    c = W.hlo_counts(text)
    assert c["loops"] == (2 if outer == 20 else 1)
    assert c["loop"]["custom-call"] == 2 and c["loop"]["while"] == 0
    assert c["overall"]["custom-call"] == 3 and c["overall"]["while"] == 2
    assert 1 <= c["loop"]["fusion"] <= c["overall"]["fusion"]
    assert c["loop"]["copy"] <= c["overall"]["copy"]
    assert W.hlo_counts(text, trip_count=outer)["loop"]["custom-call"] == (2 if outer == 20 else 3)


@pytest.mark.parametrize(
    "argv",
    [
        ["--n", "0"],
        ["--n", "20", "-4"],
        ["--n", "x"],
        ["--n"],
        ["--steps", "0"],
        ["--repeats", "0"],
    ],
)
def test_cli_rejects_bad_numbers(argv, capsys):
    with pytest.raises(SystemExit) as e:
        W.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "expected an integer >= 1" in err or "expected at least one argument" in err


def test_run_rejects_bad_sizes():
    with pytest.raises(ValueError, match="batch sizes"):
        W.run([4, 0], jax_rows=False)
    with pytest.raises(ValueError, match="steps"):
        W.run([4], steps=0, jax_rows=False)


def test_without_warp_the_warp_rows_are_skipped(monkeypatch, capsys):
    monkeypatch.setattr(W, "warp_missing", lambda: "warp-lang is not installed (test)")
    lines = []
    rows, skipped = W.run([2], steps=1, repeats=1, jax_rows=False, log=lines.append)
    assert rows == []
    assert len(skipped) == 1 and lines == skipped
    assert all(name in skipped[0] for name in W.WARP_ROWS)
    assert "warp-lang is not installed (test)" in skipped[0]
    with pytest.raises(SystemExit, match="nothing to time"):
        W.main(["--n", "2", "--no-jax"])


def test_no_warp_times_the_mjx_jax_row_alone(monkeypatch, capsys):
    """``warp_rows=False`` builds no MJX-Warp task even where warp-lang is installed, skips
    nothing and times the MJX-JAX row alone; it refuses to leave no row, or variants."""
    built, timed = [], []
    monkeypatch.setattr(W, "warp_missing", lambda: None)  # as if warp-lang were installed
    monkeypatch.setattr(W.envs, "make", lambda task, physics: built.append(physics) or physics)
    monkeypatch.setattr(W, "env_step_program", lambda task, n, steps: (task, (n,)))
    monkeypatch.setattr(W, "solver_iterations", lambda task, n, steps: {"task": task, "n": n})
    monkeypatch.setattr(
        W,
        "time_program",
        lambda fn, args, repeats, trace, label, trip: (
            timed.append((fn, label))
            or {"compile_s": 0.1, "run_s": 0.02, "runs_s": [0.02], "hlo": {}}
        ),
    )
    rows, skipped = W.run([2, 3], steps=2, repeats=1, warp_rows=False, log=lambda s: None,
                          task_id="PointUMaze-v1")  # fmt: skip
    assert built == ["mjx"] and skipped == []
    assert [r["row"] for r in rows] == [W.ROW_JAX, W.ROW_JAX] and [r["n"] for r in rows] == [2, 3]
    assert [fn for fn, _ in timed] == ["mjx", "mjx"]
    assert [r["solver_iterations"] for r in rows] == [
        {"task": "mjx", "n": 2},
        {"task": "mjx", "n": 3},
    ]
    assert rows[0]["ms_per_env_step"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="nothing to time"):
        W.run([2], jax_rows=False, warp_rows=False)
    with pytest.raises(ValueError, match="warp_rows=False leaves them out"):
        W.run([2], warp_rows=False, variants=[{"warp_calls": "step"}])
    for argv in (["--no-warp", "--no-jax"], ["--no-warp", "--variant", "warp_calls=step"]):
        with pytest.raises(SystemExit) as e:
            W.main(argv)
        assert e.value.code == 2 and "--no-warp leaves the MJX-JAX row alone" in (
            capsys.readouterr().err
        )


def test_warp_missing_follows_find_spec():
    assert (W.warp_missing() is None) == HAS_WARP


def test_variants_parse_and_name_their_rows():
    import argparse

    from benchmarks import warp_step as WS

    v = WS.parse_variant("warp_calls=step, iterations=8")
    assert v == {"warp_calls": "step", "iterations": 8}
    assert WS.variant_row(v) == "env step (warp, warp_calls=step iterations=8)"
    for bad in ("warp_calls", "=step", "warp_calls=", "a=1,b"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected KEY=VALUE"):
            WS.parse_variant(bad)
    args = WS.parser().parse_args(["--variant", "warp_calls=step", "--variant", "a=b"])
    assert args.variant == [{"warp_calls": "step"}, {"a": "b"}]


def test_point_umaze_rows_checks_and_table(monkeypatch, capsys):
    """``--task PointUMaze-v1``: its MJX-Warp rows are the env step and the physics alone;
    FetchReach's variants and unknown tasks are refused; the table says what the physics
    leaves of the env step."""
    with pytest.raises(ValueError, match="task must be one of"):
        W.run([2], jax_rows=False, task_id="Point4Rooms-v1")
    with pytest.raises(ValueError, match="variants are FetchReach options"):
        W.run([2], jax_rows=False, variants=[{"warp_calls": "step"}], task_id="PointUMaze-v1")
    with pytest.raises(SystemExit) as e:
        W.main(["--task", "PointUMaze-v1", "--variant", "warp_calls=step"])
    assert e.value.code == 2 and "--variant takes FetchReach options" in capsys.readouterr().err
    monkeypatch.setattr(W, "warp_missing", lambda: "warp-lang is not installed (test)")
    rows, skipped = W.run([2], steps=1, repeats=1, jax_rows=False, log=lambda s: None,
                          task_id="PointUMaze-v1")  # fmt: skip
    assert rows == [] and W.ROW_RK4 in skipped[0] and W.ROW_FIX not in skipped[0]
    counts = {k: 1 for k in W.KINDS}
    fake = [
        {"row": name, "n": 20, "task": "PointUMaze-v1", "compile_s": 1.0, "ms_per_env_step": ms,
         "ms_per_substep": None, "pct_of_warp_step": None, "env_steps_per_s": None,
         "hlo": {"loop": counts, "overall": counts}}
        for name, ms in ((W.ROW_WARP, 2.0), (W.ROW_RK4, 1.5))
    ]  # fmt: skip
    assert W.rest_of_step(fake, 20) == pytest.approx(0.5)
    text = W.table(fake)
    assert "env step - mjx.step: kinematic update, collision, reward, loop) 0.5 ms (25.0 %)" in text
    assert "in one iteration of the env-step loop" in text


def test_fetch_reach_rest_is_taken_from_the_step_with_a_call_a_substep():
    """Rows 2-4 are the parts of the env step with a MJX-Warp call a substep: the rest line
    is that row less rows 2 and 3, and absent without it (the default step is one call)."""
    counts = {k: 1 for k in W.KINDS}

    def fake(names_ms):
        return [
            {"row": name, "n": 20, "compile_s": 1.0, "ms_per_env_step": ms,
             "ms_per_substep": None, "pct_of_warp_step": None, "env_steps_per_s": None,
             "hlo": {"loop": counts, "overall": counts}}
            for name, ms in names_ms
        ]  # fmt: skip

    parts = ((W.ROW_STEP, 8.0), (W.ROW_FIX, 2.0))
    rows = fake(((W.ROW_WARP, 9.0), (W.ROW_SUBSTEP, 11.0), *parts))
    assert W.ROW_SUBSTEP == "env step (warp, warp_calls=substep)"
    assert W.rest_of_step(rows, 20) == pytest.approx(1.0)
    assert f"({W.ROW_SUBSTEP} - rows 2 and 3: " in W.table(rows)
    assert W.rest_of_step(fake(((W.ROW_WARP, 9.0), *parts)), 20) is None


@pytest.mark.skipif(not HAS_WARP, reason="warp-lang is not installed")
def test_carried_point_maze_physics_equals_the_rebuilt_one_without_its_rebuild():
    """PointUMaze's physics with the batch's ``mjx.Data`` carried from step to step gives
    the state of the physics that rebuilds it from the copies' ``WarpData`` each step, bit
    for bit, and its step loop has none of the rebuild's fusions (broadcasts of one copy's
    fields)."""
    import envs

    task = envs.make("PointUMaze-v1", physics="warp")
    rebuilt_fn, rebuilt_args = W.physics_program(task, 3, 6)
    carried_fn, carried_args = W.carried_physics_program(task, 3, 6)
    a, b = jax.jit(rebuilt_fn)(*rebuilt_args), jax.jit(carried_fn)(*carried_args)
    for field in ("time", "qpos", "qvel", "qacc_warmstart", "xpos", "xquat"):
        x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        assert x.shape[0] == 3 and np.array_equal(x, y), field
    assert not np.array_equal(np.asarray(a.qpos), np.asarray(rebuilt_args[0].qpos))  # it moved
    counts = [
        W.hlo_counts(jax.jit(fn).lower(*args).compile().as_text(), 6)["loop"]
        for fn, args in ((rebuilt_fn, rebuilt_args), (carried_fn, carried_args))
    ]
    assert counts[0]["fusion"] > 50 and counts[1]["fusion"] == 0, counts
    assert counts[0]["custom-call"] == counts[1]["custom-call"] == 1, counts


@pytest.mark.slow  # three MJX programs compiled: ~16 s
def test_solver_iterations_of_the_point_maze_roll_out():
    """The MJX-JAX row's Newton iterations: the first RK4 stage's count is MJX's own
    ``solver_niter`` of ``forward`` from the same state; the summary is ordered and capped."""
    from mujoco import mjx

    import envs
    from envs import point_umaze as PU
    from envs.mjx_linalg import plain_cholesky
    from envs.mjx_trig import accurate_trig

    task = envs.make("PointUMaze-v1", physics="mjx")
    data = W._states(task, 2, 0).pipeline_state
    got = jax.jit(jax.vmap(lambda d: PU.rk4_solver_iterations(task.mjx_model, d)))(data)
    assert got.shape == (2, 4) and got.dtype == jnp.int32

    def own(d):
        with plain_cholesky(), accurate_trig():
            return mjx.forward(task.mjx_model, d)._impl.solver_niter

    np.testing.assert_array_equal(np.asarray(got)[:, 0], np.asarray(jax.jit(jax.vmap(own))(data)))
    it = W.solver_iterations(task, 2, 2)
    assert it["cap"] == task.mj_model.opt.iterations == 10
    assert 0 <= it["mean"] <= it["batch_max"] <= it["max"] <= it["cap"]
    row = {"row": W.ROW_JAX, "n": 2, "task": "PointUMaze-v1", "compile_s": 1.0,
           "ms_per_env_step": 1.0, "ms_per_substep": None, "pct_of_warp_step": None,
           "env_steps_per_s": None, "solver_iterations": it,
           "hlo": {"loop": None, "overall": {k: 1 for k in W.KINDS}}}  # fmt: skip
    assert f"Newton iterations a RK4 stage {it['mean']:.2f} per copy" in W.table([row])
