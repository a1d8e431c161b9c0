"""FetchReach on MJX-Warp (``impl="warp"``): buffer sizes, the per-copy state, batching.

The sizes and the batching function are checked on any CPU; the tests that build the task on
MJX-Warp need the ``warp-lang`` package (MJX-Warp also runs on the CPU, slowly) and skip
without it. Parity with the reference env runs on a GPU (``scripts/gpu/run.sh``:
``tests-fetch-warp``, ``parity-warp``).
"""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.fetch_reach import (
    GRIPPER_BODY,
    N_SUBSTEPS,
    POS_CTRL_SCALE,
    base_floor_points,
    contact_pairs,
    mjx_model_spec,
    reference_model,
    reference_start_data,
    reset_mocap_welds,
    warp_buffer_sizes,
)
from envs.mjx_warp import WarpData, over_copies

HAS_WARP = importlib.util.find_spec("warp") is not None
needs_warp = pytest.mark.skipif(not HAS_WARP, reason="needs the warp-lang package")


@pytest.fixture(scope="module")
def start():
    ref = reference_model()
    data = reference_start_data(ref)
    mujoco.mj_forward(ref, data)
    return ref, data


def _model(contacts: str, start) -> mujoco.MjModel:
    ref, data = start
    if contacts == "reference":
        return ref
    model = mjx_model_spec(contacts, base_floor_points(ref, data)).compile()
    reset_mocap_welds(model)
    return model


def _pair(model, c) -> tuple[int, int]:
    return (min(int(c.geom1), int(c.geom2)), max(int(c.geom1), int(c.geom2)))


def test_buffer_sizes_of_the_task_models(start):
    """Reduced model: 4 sphere–plane (1 contact each) and 2 box–box pairs (8 each); rows:
    the weld (6), 9 limited joints, 4 rows per condim-3 and 6 per condim-4 contact."""
    reduced = _model("reduced", start)
    assert len(contact_pairs(reduced)) == 6
    assert warp_buffer_sizes(reduced) == (4 * 1 + 2 * 8, 6 + 9 + 4 * 4 + 16 * 6)
    none = _model("none", start)
    assert contact_pairs(none) == [] and warp_buffer_sizes(none) == (0, 6 + 9)


@pytest.mark.parametrize("contacts", ["reduced", "reference"])
def test_buffer_sizes_bound_the_contacts_of_episodes(contacts, start):
    """Plain MuJoCo steps the model as the task does (mocap moved by random actions, pressed
    down onto the table half the time): every contact is of a pair :func:`contact_pairs`
    lists, and no step has more contacts or constraint rows than :func:`warp_buffer_sizes`."""
    model = _model(contacts, start)
    ncon_max, njmax = warp_buffer_sizes(model)
    pairs = set(contact_pairs(model))
    gripper = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, GRIPPER_BODY)
    rng = np.random.default_rng(0)
    seen_ncon = seen_nefc = 0
    seen_pairs = set()
    for ep in range(4):
        d = mujoco.MjData(model)
        ref_data = start[1]
        d.qpos[:], d.qvel[:], d.time = ref_data.qpos, ref_data.qvel, ref_data.time
        mujoco.mj_forward(model, d)
        for _ in range(30):
            a = rng.uniform(-1.0, 1.0, 3)
            if ep % 2:
                a[2] = -1.0  # down, onto the table
            mujoco.mj_kinematics(model, d)
            d.mocap_pos[0] = d.xpos[gripper] + POS_CTRL_SCALE * a
            d.mocap_quat[0] = d.xquat[gripper] + np.array([1.0, 0.0, 1.0, 0.0])
            for _ in range(N_SUBSTEPS):
                mujoco.mj_step(model, d)
                seen_ncon, seen_nefc = max(seen_ncon, d.ncon), max(seen_nefc, d.nefc)
                seen_pairs |= {_pair(model, c) for c in d.contact[: d.ncon]}
    assert seen_pairs <= pairs
    assert len(seen_pairs) >= 2  # the episodes do make contacts (base–floor, fingers–table)
    assert seen_ncon <= ncon_max and seen_nefc <= njmax


@needs_warp
@pytest.mark.parametrize("contacts", ["reduced", "none", "reference"])
def test_contact_pairs_are_mujoco_warps(contacts, start):
    """The pairs are those MuJoCo-Warp's own broadphase filter keeps."""
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw

    model = _model(contacts, start)
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(model)
    host = lambda x: x.numpy() if hasattr(x, "numpy") else np.asarray(x)  # noqa: E731
    kept = host(m.nxn_pairid_filtered)[:, 0] > -2
    theirs = {tuple(int(g) for g in p) for p in host(m.nxn_geom_pair_filtered)[kept]}
    if model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT):
        theirs = set()
    assert set(contact_pairs(model)) == theirs


def _state(x: jax.Array) -> WarpData:
    """A :class:`WarpData` of one copy whose leaves are built from the scalar ``x``."""
    v = lambda k: jnp.full((k,), x)  # noqa: E731
    return WarpData(
        time=x,
        qpos=v(3),
        qvel=v(3),
        act=v(0),
        qacc_warmstart=v(3),
        mocap_pos=v(3)[None],
        mocap_quat=v(4)[None],
        xpos=v(3)[None],
        xquat=v(4)[None],
    )


def test_over_copies_runs_once_on_the_whole_batch():
    """Under nested vmaps, a batched while loop and a select, the wrapped function sees one
    explicit batch of all copies (``n`` = the product of the batch sizes) and gives each copy
    what the function of one copy would; unbatched arguments are broadcast."""
    seen = []

    def fn(n, w, a):
        seen.append((n, w.qpos.shape, a.shape))
        return w.replace(qpos=w.qpos + a[:, None], time=w.time + 1.0), jnp.sum(w.qvel, -1) * a

    step = over_copies(fn)
    w1, out1 = step(_state(jnp.float32(2.0)), jnp.float32(3.0))  # one copy, no vmap
    assert seen[-1] == (1, (1, 3), (1,))
    np.testing.assert_array_equal(w1.qpos, [5.0, 5.0, 5.0])
    assert float(out1) == 18.0

    def copy(x, a, stop):
        def body(c):
            w, t = c
            nxt, _ = step(w, a)
            return jax.tree.map(lambda n, o: jnp.where(t < stop, n, o), nxt, w), t + 1

        return jax.lax.while_loop(lambda c: c[1] < stop, body, (_state(x), 0))[0]

    xs = jnp.arange(6.0).reshape(3, 2)
    stops = jnp.array([[1, 2], [3, 1], [2, 2]])
    seen.clear()
    got = jax.jit(jax.vmap(jax.vmap(copy, in_axes=(0, None, 0)), in_axes=(0, 0, 0)))(
        xs, jnp.array([1.0, 2.0, 3.0]), stops
    )
    assert {s[0] for s in seen} >= {6} and max(s[0] for s in seen) == 6
    a = np.array([1.0, 2.0, 3.0])[:, None]
    np.testing.assert_array_equal(got.time, np.asarray(xs) + np.asarray(stops))
    np.testing.assert_array_equal(got.qpos[..., 0], np.asarray(xs) + np.asarray(stops) * a)


@pytest.fixture(scope="module")
def warp_task():
    if not HAS_WARP:
        pytest.skip("needs the warp-lang package")
    return envs.make("FetchReach-v4", impl="warp")


@needs_warp
def test_warp_task_state_and_buffers(warp_task):
    """The state is a :class:`WarpData` of one copy; the batch's contact buffer is sized for
    its copies, the constraint rows for one copy."""
    task = warp_task
    s = task.reset(jax.random.key(0))
    assert isinstance(s.pipeline_state, WarpData)
    assert s.pipeline_state.qpos.shape == (task.mj_model.nq,)
    assert (task.warp_ncon, task.warp_njmax) == warp_buffer_sizes(task.mj_model)
    d = task.warp_data(7)
    assert d._impl.naconmax == 7 * task.warp_ncon
    assert d._impl.contact__pos.shape == (7 * task.warp_ncon, 3)
    assert d._impl.njmax == task.warp_njmax


@needs_warp
@pytest.mark.slow
def test_warp_batched_steps_equal_one_copy(warp_task):
    """vmap, nested vmap with a masked while loop (``envs.step_where``), and one copy give the
    same states (MuJoCo-Warp on the CPU: slow to compile)."""
    task = warp_task
    keys = jax.random.split(jax.random.key(1), 4)
    actions = jax.random.uniform(jax.random.key(2), (4, 3, 4), minval=-1.0, maxval=1.0)
    step1 = jax.jit(task.step)
    singles = []
    for i in range(4):
        s = task.reset(keys[i])
        for t in range(i % 3 + 1):
            s = step1(s, actions[i, t])
        singles.append(s)

    def copy(key, acts, n):
        def body(c):
            s, t = c
            return envs.step_where(task, s, acts[t], t < n), t + 1

        return jax.lax.while_loop(lambda c: c[1] < n, body, (task.reset(key), 0))[0]

    nested = jax.jit(jax.vmap(jax.vmap(copy)))(
        keys.reshape(2, 2), actions.reshape(2, 2, 3, 4), (jnp.arange(4) % 3 + 1).reshape(2, 2)
    )
    for i in range(4):
        row = jax.tree.map(lambda x, i=i: x[i // 2, i % 2], nested)
        for a, b in zip(jax.tree.leaves(singles[i]), jax.tree.leaves(row)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6, rtol=1e-6)


def test_warp_velocities_and_calls_options_are_checked():
    with pytest.raises(ValueError, match="warp_velocities must be one of"):
        envs.make("FetchReach-v4", physics="mjx", warp_velocities="sometimes")
    with pytest.raises(ValueError, match="warp_calls must be one of"):
        envs.make("FetchReach-v4", physics="mjx", warp_calls="env")
    for physics in ("mjx", "c"):
        with pytest.raises(ValueError, match="is an MJX-Warp option"):
            envs.make("FetchReach-v4", physics=physics, warp_velocities="carry")
        with pytest.raises(ValueError, match="is an MJX-Warp option"):
            envs.make("FetchReach-v4", physics=physics, warp_calls="substep")


def test_multi_step_checks_its_arguments():
    from envs import mjx_warp

    with pytest.raises(ValueError, match="n must be >= 1"):
        mjx_warp.multi_step(0)
    with pytest.raises(ValueError, match="velocities must be one of"):
        mjx_warp.multi_step(2, "sometimes")
    if not HAS_WARP:
        assert not mjx_warp.available()
        with pytest.raises(RuntimeError, match="needs mujoco-mjx's MJX-Warp step wrapper"):
            mjx_warp.multi_step(2)


def _warp_arrays(d) -> dict:
    import dataclasses

    import warp as wp

    return {
        f.name: getattr(d, f.name).numpy()
        for f in dataclasses.fields(d)
        if isinstance(getattr(d, f.name), wp.array)
    }


@needs_warp
def test_step_after_velocities_is_mujoco_warps_step(warp_task):
    """After kinematics, ``com_pos`` and ``com_vel`` of a state, the step that skips them
    (:func:`envs.mjx_warp._step_after_velocities`, each substep of ``warp_calls="step"``)
    writes every array of MuJoCo-Warp's ``Data`` as MuJoCo-Warp's own ``step`` does, bit for
    bit, over three steps of three copies. Without those terms computed first it does not: the
    step really skips them."""
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw

    from envs import mjx_warp

    mm = warp_task.mj_model
    md = mujoco.MjData(mm)
    md.qvel[:] = np.random.default_rng(0).normal(size=mm.nv) * 0.1
    mujoco.mj_forward(mm, md)
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(mm)

        def run(step, first: bool):
            d = mjw.put_data(mm, md, nworld=3, nconmax=64, njmax=128)
            wp.copy(d.qpos, wp.array(np.tile(md.qpos + 0.05, (3, 1)), dtype=float))
            for _ in range(3):
                if first:
                    mjw.kinematics(m, d)
                    mjw.com_pos(m, d)
                    mjw.com_vel(m, d)
                step(m, d)
            return _warp_arrays(d)

        ref = run(mjw.step, True)
        new = run(mjx_warp._step_after_velocities(), True)
        stale = run(mjx_warp._step_after_velocities(), False)
    assert ref.keys() == new.keys() and len(ref) > 100
    for name in ref:
        np.testing.assert_array_equal(new[name], ref[name], err_msg=name)
    assert not np.array_equal(stale["qpos"], ref["qpos"])


@needs_warp
@pytest.mark.slow
@pytest.mark.parametrize("velocities", ["refresh", "carry"])
def test_substeps_in_one_call_equal_a_call_each(warp_task, velocities):
    """``warp_calls="step"`` (the 20 substeps in one MJX-Warp call) follows ``"substep"`` (a
    call each) to float32 rounding over 10 random steps: the same MuJoCo-Warp kernels in the
    same order, MuJoCo-Warp's ``com_vel`` for MJX's JAX one."""
    kw = {"impl": "warp", "warp_velocities": velocities}
    each = envs.make("FetchReach-v4", warp_calls="substep", **kw)
    one = warp_task if velocities == "refresh" else envs.make("FetchReach-v4", **kw)
    assert one.warp_calls == "step"  # the default
    keys = jax.random.split(jax.random.key(5), 3)
    actions = jax.random.uniform(jax.random.key(6), (10, 3, 4), minval=-1.0, maxval=1.0)

    def run(task):
        def body(s, a):
            s = jax.vmap(task.step)(s, a)
            return s, (s.obs, s.pipeline_state.qvel)

        return jax.jit(lambda: jax.lax.scan(body, jax.vmap(task.reset)(keys), actions)[1])()

    (obs_a, qvel_a), (obs_b, qvel_b) = run(each), run(one)
    np.testing.assert_allclose(np.asarray(obs_b), np.asarray(obs_a), atol=2e-6)
    np.testing.assert_allclose(np.asarray(qvel_b), np.asarray(qvel_a), atol=2e-3, rtol=1e-5)


@needs_warp
@pytest.mark.slow
def test_carried_velocities_follow_the_refreshed_ones(warp_task):
    """``warp_velocities="carry"`` (one MJX-Warp call a substep) stays within 1e-4 m of the
    grip of ``"refresh"`` over 10 random steps; it is not the same program (a difference is
    there). The reference bounds are checked on the GPU (``run.sh tests-fetch-carry``)."""
    carry = envs.make("FetchReach-v4", impl="warp", warp_velocities="carry")
    keys = jax.random.split(jax.random.key(3), 3)
    actions = jax.random.uniform(jax.random.key(4), (10, 3, 4), minval=-1.0, maxval=1.0)

    def grips(task):
        def body(s, a):
            s = jax.vmap(task.step)(s, a)
            return s, s.obs[:, :3]

        return jax.jit(lambda: jax.lax.scan(body, jax.vmap(task.reset)(keys), actions)[1])()

    a, b = np.asarray(grips(warp_task)), np.asarray(grips(carry))
    dev = np.abs(a - b).max()
    assert 0 < dev < 1e-4, dev


@needs_warp
@pytest.mark.slow
@pytest.mark.xfail(
    condition=jax.default_backend() == "gpu",
    reason="MuJoCo-Warp's GPU kernels are not run-to-run deterministic (its contacts are "
    "counted with atomics, so their order varies; an H200 gave different states here)",
    strict=False,
)
def test_warp_roll_outs_are_bitwise_reproducible(warp_task):
    """The same batched roll-out (16 copies, 10 env steps of fixed random actions), compiled
    twice and run twice, gives bitwise the same states: the project's rule for one device. It
    holds on MuJoCo-Warp's CPU build and not on a GPU (an H200, ``run.sh bench
    tests-warp-repro``), where it is an expected failure: MuJoCo-Warp 3.17 has no
    deterministic mode."""
    task = warp_task
    keys = jax.random.split(jax.random.key(3), 16)
    actions = jax.random.uniform(jax.random.key(4), (10, 16, 4), minval=-1.0, maxval=1.0)

    def roll_out(keys, actions):
        s = jax.vmap(task.reset)(keys)
        return jax.lax.scan(lambda s, a: (jax.vmap(task.step)(s, a), None), s, actions)[0]

    runs = []
    for _ in range(2):
        jax.clear_caches()  # a second compilation, as a second process would make
        runs.append(jax.block_until_ready(jax.jit(roll_out)(keys, actions)))
    runs.append(jax.jit(roll_out)(keys, actions))  # the same executable again
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(runs[0])]
    which = ("compiled again", "the same executable again")
    for name, other in zip(which, runs[1:]):
        for path, a, b in zip(paths, jax.tree.leaves(runs[0]), jax.tree.leaves(other)):
            a, b = np.asarray(a), np.asarray(b)
            differ = int(np.sum(~((a == b) | (np.isnan(a) & np.isnan(b)))))
            assert a.dtype == b.dtype and differ == 0, f"{name}: {path}: {differ} values differ"
