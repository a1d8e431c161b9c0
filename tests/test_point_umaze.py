"""envs.point_umaze: the MJX PointUMaze-v1 against the recorded mujoco-maze episodes.

``tests/data/point_umaze_v1.npz`` (16 episodes × 300 uniform random steps recorded from
mujoco-maze itself): ``init_qpos``/``init_qvel`` (16, 3), ``actions`` (16, 300, 2), ``obs``
(16, 301, 7) with ``obs[:, 0]`` the reset observation, ``reward``/``done`` (16, 300), ``xy``
(16, 300, 2) = ``obs[:, 1:, :2]``. State ``t`` of an episode is ``qpos = obs[t, :3]``,
``qvel = obs[t, 3:6]``, step count ``t = 1000·obs[t, 6]``.

What can be matched, and why not more (measured, see the module docstring's numbers):

* The model carries ``point.xml``'s ``solimp="0.9 0.99 0.001"`` on the robot geoms (the
  default ``geom_solimp="reference"``). With it MuJoCo C 4.0 in float64
  (``benchmarks.reference_loops.reference_step``) reproduces 4792 of the 4800 recorded steps
  to 1e-9 from the recorded states with the recorded float64 actions (99.8 %; without the
  attribute 31.9 %, a gap once put down to "another MuJoCo build": it was the missing
  attribute). The rest is round-off: the sphere rests exactly on the floor plane (distance 0,
  no z freedom), so its contact switches on or off with the last bits of each RK4 stage; the
  recording's arithmetic differs from this build's in the last bit now and then (float64
  replays meet a 1e-16 difference after a median of 30.5 steps, and the next contact switch
  parts them).
* Through the task interface states and actions are float32 (the recorded actions are
  float64, 3e-8 from float32), so both backends' task-level tests assert quantiles of the
  one-step error and how many steps whole episodes stay within a tolerance, with the numbers
  measured here; the C backend's host step is also checked in float64 against the recording.
* The kinematic step, the velocity clip, the manual segment collision with restitution, obs,
  reward and done are exact: checked on the recorded steps where MuJoCo C reproduces the
  recording to 1e-9 (1499 of them with the manual collision firing; the collision code is
  also checked against an independent complex-number version of mujoco-maze's
  ``CollisionDetector``).
* ``geom_solimp="mujoco_default"`` builds the model of the PointUMaze runs recorded before the
  attribute was added: its XML, compiled model, traced MJX step and rollouts are pinned to
  the values the model had then.

Compile budget: the default tier compiles one batched (64) ``step`` (about a minute on the
slow shared CPU); the unbatched jit, full-length replays and the gymnasium check are ``slow``.
"""

from __future__ import annotations

import hashlib
import pathlib
import platform

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

import envs
from benchmarks.reference_loops import np_detect, reference_mujoco_loop, reference_step
from envs import mujoco_c
from envs import point_umaze as pu
from envs.mujoco_c import from_bits

DATA = pathlib.Path(__file__).parent / "data" / "point_umaze_v1.npz"
BATCH = 64
FAST_COMPILE = {"xla_backend_optimization_level": 0}
#: Bound on the longest replay within 1e-3 through float32 (see
#: ``_check_episodes_follow_recording``): MJX measured 94 steps, C 22, MJX-Warp 12 (CPU build;
#: 11 with ``box_box="ccd"``).
LONGEST_1E3 = {"mjx": 40, "c": 15, "warp": 8}


@pytest.fixture(scope="module")
def golden():
    d = np.load(DATA)
    return {k: d[k] for k in d.files}


@pytest.fixture(
    scope="module",
    params=[
        "mjx",
        "c",
        pytest.param(
            "warp",
            marks=pytest.mark.skipif(
                not mujoco_c.warp_installed(), reason="warp-lang is not installed"
            ),
        ),
    ],  # fmt: skip
)
def physics(request):
    """Every task-level test runs on every physics backend (MJX-Warp where ``warp-lang`` is
    installed), with the same bounds (but :data:`LONGEST_1E3`)."""
    return request.param


@pytest.fixture(scope="module")
def task(physics):
    return envs.make("PointUMaze-v1", physics=physics)


@pytest.fixture(scope="module")
def fns(task):
    """The one compiled batched step (64 copies) shared by the default-tier tests.

    XLA's backend optimisation level 0 cuts the compile time of the MJX step by about a third
    on this CPU at no measurable run-time cost for these small batches.
    """
    step = jax.jit(jax.vmap(task.step), compiler_options=FAST_COMPILE)
    reset_to = jax.jit(jax.vmap(task.reset_to))
    reset = jax.jit(jax.vmap(task.reset))
    return step, reset_to, reset


def _step_count(obs):
    return np.rint(np.asarray(obs)[..., 6] * 1000.0).astype(np.int32)


def _one_step(fns, obs, act):
    """One step from each recorded state ``obs`` (n, 7) with ``act`` (n, 2), n % 64 == 0."""
    step, reset_to, _ = fns
    out, rew, done = [], [], []
    for i in range(0, len(obs), BATCH):
        o = obs[i : i + BATCH]
        s = reset_to(
            jnp.asarray(o[:, :3], jnp.float32),
            jnp.asarray(o[:, 3:6], jnp.float32),
            jnp.asarray(_step_count(o)),
        )
        s = step(s, jnp.asarray(act[i : i + BATCH], jnp.float32))
        out.append(np.asarray(s.obs))
        rew.append(np.asarray(s.reward))
        done.append(np.asarray(s.done))
    return np.concatenate(out), np.concatenate(rew), np.concatenate(done)


def _replay(fns, golden, n_steps):
    """Whole episodes from the recorded initial states (16 episodes tiled to 64 copies)."""
    step, reset_to, _ = fns
    reps = BATCH // 16
    s = reset_to(
        jnp.asarray(np.tile(golden["init_qpos"], (reps, 1)), jnp.float32),
        jnp.asarray(np.tile(golden["init_qvel"], (reps, 1)), jnp.float32),
        jnp.zeros(BATCH, jnp.int32),
    )
    np.testing.assert_allclose(np.asarray(s.obs)[:16], golden["obs"][:, 0], atol=1e-7)
    actions = np.tile(golden["actions"], (reps, 1, 1))
    xy, rew, done = [], [], []
    for t in range(n_steps):
        s = step(s, jnp.asarray(actions[:, t], jnp.float32))
        xy.append(np.asarray(s.obs[:16, :2]))
        rew.append(np.asarray(s.reward[:16]))
        done.append(np.asarray(s.done[:16]))
    return np.stack(xy, 1), np.stack(rew, 1), np.stack(done, 1)


def _steps_within(err, tol):
    """Per episode: number of leading steps with ``err <= tol`` (err: (episodes, steps))."""
    bad = err > tol
    return np.where(bad.any(1), bad.argmax(1), err.shape[1])


# --- golden data and MuJoCo C reference ---------------------------------------------------


def test_golden_file_layout(golden):
    assert golden["obs"].shape == (16, 301, 7) and golden["actions"].shape == (16, 300, 2)
    np.testing.assert_array_equal(golden["obs"][:, 0, :3], golden["init_qpos"])
    np.testing.assert_array_equal(golden["obs"][:, 0, 3:6], golden["init_qvel"])
    np.testing.assert_array_equal(golden["xy"], golden["obs"][:, 1:, :2])
    t = np.broadcast_to(np.arange(301) * 0.001, (16, 301))
    np.testing.assert_allclose(golden["obs"][:, :, 6], t, atol=1e-12)
    # the recorded resets: qpos ~ U(-0.1, 0.1), qvel ~ U[0, 0.1)
    assert np.all(np.abs(golden["init_qpos"]) < 0.1)
    assert np.all((golden["init_qvel"] >= 0.0) & (golden["init_qvel"] < 0.1))


def _c_one_step(golden, xml=None):
    """MuJoCo C (float64) + NumPy collision, one step from every recorded state.

    Returns the next ``[qpos, qvel]`` (16, 300, 6) and whether the manual collision fired.
    """
    model = mujoco.MjModel.from_xml_string(xml or pu.maze_xml())
    data = mujoco.MjData(model)
    out = np.zeros((16, 300, 6))
    fired = np.zeros((16, 300), bool)
    for e in range(16):
        for t in range(300):
            o = golden["obs"][e, t]
            data.qpos[:], data.qvel[:] = o[:3], o[3:6]
            mujoco.mj_forward(model, data)
            fired[e, t] = reference_step(model, data, golden["actions"][e, t])
            out[e, t] = np.r_[data.qpos, data.qvel]
    return out, fired


def test_reference_logic_exact_where_physics_agrees(golden):
    """Kinematics, clip, manual collision, obs: exact on the steps where MuJoCo C agrees.

    MuJoCo C 4.0 float64 (this model, ``reference_step``, the recorded float64 actions)
    reproduces 4792 of the 4800 recorded steps to 1e-9 in every observation entry (measured:
    99.8 %), among them 1499 of the 1506 steps where the manual collision fires; the one-step
    position error is 0 at the 99 % quantile, max 1.0e-2 (8 steps part, each where a contact
    switches on round-off). Before the robot geoms carried ``point.xml``'s ``solimp`` (the
    model of ``geom_solimp="mujoco_default"``, checked here too): 1532 steps (31.9 %), 4 of
    1507 with the collision firing, position median 1.2e-6, 90 % 3.4e-4, max 5.9e-2.
    """
    out, fired = _c_one_step(golden)
    err = np.abs(out - golden["obs"][:, 1:, :6]).max(-1)
    exact = err < 1e-9
    assert exact.sum() >= 4785, exact.sum()  # measured 4792 of 4800 (99.8 %)
    assert fired.sum() > 1000  # measured 1506: the random walk hits the walls a lot
    assert (exact & fired).sum() >= 1490  # measured 1499
    pos = np.abs(out[..., :2] - golden["xy"]).max(-1)
    assert (pos > 1e-9).sum() <= 12, (pos > 1e-9).sum()  # measured 8
    assert pos.max() < 0.05  # measured 1.0e-2
    # the model of the runs recorded before the attribute: 31.9 % (1532 steps)
    old, _ = _c_one_step(golden, pu.maze_xml(geom_solimp="mujoco_default"))
    old_exact = np.abs(old - golden["obs"][:, 1:, :6]).max(-1) < 1e-9
    assert 0.30 < old_exact.mean() < 0.34, old_exact.mean()


def test_reference_replays_the_recorded_episodes(golden):
    """Whole episodes in float64 from the recorded initial states with the recorded actions.

    Measured (``reference_step``; per episode, the leading steps within the tolerance of the
    recorded xy): 1e-9 ``[126 31 300 12 54 93 17 12 37 59 30 14 14 76 18 22]`` (median 30.5;
    episode 2 all 300 steps), 1e-3 median 33, 1e-1 median 63.5, 1.0 median 111. The first
    difference is 1e-16 (a last-bit difference of the recording's arithmetic), which the
    round-off switching of the sphere-floor contact turns into 1e-3 to 1 one step later.
    Without the reference ``solimp``: 1e-9 median 1 (max 3), 1e-3 median 6 (max 91), 1e-1
    median 25.5, 1.0 median 87.
    """
    model = mujoco.MjModel.from_xml_string(pu.maze_xml())
    xy = np.zeros((16, 300, 2))
    for e in range(16):
        data = mujoco.MjData(model)
        data.qpos[:], data.qvel[:] = golden["init_qpos"][e], golden["init_qvel"][e]
        for t in range(300):
            reference_step(model, data, golden["actions"][e, t])
            xy[e, t] = data.qpos[:2]
    err = np.abs(xy - golden["xy"]).max(-1)
    k9 = _steps_within(err, 1e-9)
    assert k9.max() == 300 and np.median(k9) >= 25, k9  # measured max 300, median 30.5
    assert np.median(_steps_within(err, 1e-3)) >= 28  # measured 33
    assert np.median(_steps_within(err, 1e-1)) >= 50  # measured 63.5


def test_c_backend_host_step_reproduces_recording_in_float64(golden):
    """The C backend's host step (``PointUMazeC._host_step``) on float64 states and the
    recorded float64 actions: the reference's numbers (it is the same computation), here
    through the task's own code. One step from every recorded state: the position to 1e-9 in
    4791 of 4800 steps, every entry in 4763 (the states start with a zero solver warm start,
    where the reference loop above carries the previous step's, which moves velocities within
    the solver's tolerance); whole episodes, where the warm start is carried: exactly the
    reference loop's numbers (within 1e-9 for a median of 30.5 steps, episode 2 all 300).

    Through ``jit`` the task takes float32 states and actions; the task-level tests below
    measure that path.
    """
    task = envs.make("PointUMaze-v1", physics="c")
    obs = golden["obs"][:, :300].reshape(-1, 7)
    bits, _, _ = task._host_reset_to(obs[:, :3], obs[:, 3:6])
    bits, qpos, qvel = task._host_step(bits, golden["actions"].reshape(-1, 2))
    err = np.abs(np.c_[qpos, qvel] - golden["obs"][:, 1:, :6].reshape(-1, 6)).max(1)
    pos = np.abs(qpos[:, :2] - golden["xy"].reshape(-1, 2)).max(1)
    assert (pos > 1e-9).sum() <= 12, (pos > 1e-9).sum()  # measured 9
    assert (err < 1e-9).sum() >= 4750, (err < 1e-9).sum()  # measured 4763
    np.testing.assert_array_equal(from_bits(bits)[:, 1:7], np.c_[qpos, qvel])
    bits, _, _ = task._host_reset_to(golden["init_qpos"], golden["init_qvel"])
    xy = np.zeros((16, 300, 2))
    for t in range(300):
        bits, qpos, _ = task._host_step(bits, golden["actions"][:, t])
        xy[:, t] = qpos[:, :2]
    k9 = _steps_within(np.abs(xy - golden["xy"]).max(-1), 1e-9)
    assert k9.max() == 300 and np.median(k9) >= 25, k9  # measured max 300, median 30.5


# --- the model of the runs recorded before the reference solimp ------------------------------

#: sha256 (first 16 hex digits) of what ``PointUMaze-v1`` was before the robot geoms carried
#: ``point.xml``'s ``solimp``, with mujoco 4.0.0, jax 0.10.2, numpy 2.4 on an x86-64 CPU:
#: the XML text, the compiled model (``mj_saveModel``), the traced batched MJX step (jaxpr
#: text and its constants), 100 C steps and 30 MJX steps of 16 copies (:func:`_pin_hashes`).
#: ``geom_solimp="mujoco_default"`` must give them all: the recorded runs then rerun bit for
#: bit.
MUJOCO_DEFAULT_PINS = {
    "xml": "eff93b069222c7bb",
    "mjb": "62f17442552bc7b4",
    "mjx_jaxpr": "59b258cbbb5312d2",
    "mjx_consts": "165ae4bfe391e37d",
    "c_rollout": "79169a3c8880f704",
    "mjx_rollout": "489ec7bd3d433675",
}

#: The MJX float32 rollout's hash depends on the code XLA generates for the host CPU as well
#: (the traced program, its constants and the C rollout above are the same everywhere): the
#: hashes that model gave, by CPU. Another CPU may give another one.
MJX_ROLLOUT_BY_CPU = {
    "489ec7bd3d433675": "the machine of the recorded runs",
    "38282867e362b5bd": "AMD EPYC with AVX-512 (2 cores), the same traced program",
}


def _sha(*blobs: bytes) -> str:
    h = hashlib.sha256()
    for b in blobs:
        h.update(b)
    return h.hexdigest()[:16]


def _pin_hashes(rollout_mjx: bool = False, **options) -> dict:
    """The hashes of :data:`MUJOCO_DEFAULT_PINS` for ``PointUMaze-v1`` with ``options``."""
    out = {}
    xml = pu.maze_xml(**options)
    out["xml"] = _sha(xml.encode())
    model = mujoco.MjModel.from_xml_string(xml)
    buf = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    out["mjb"] = _sha(buf.tobytes())
    task = envs.make("PointUMaze-v1", physics="mjx", **options)
    s = jax.vmap(task.reset)(jax.random.split(jax.random.key(0), 8))
    closed = jax.make_jaxpr(jax.vmap(task.step))(s, jnp.zeros((8, 2), jnp.float32))
    out["mjx_jaxpr"] = _sha(str(closed.jaxpr).encode())
    out["mjx_consts"] = _sha(*(np.asarray(c).tobytes() for c in closed.consts))
    acts = np.random.default_rng(0).uniform([-1, -0.25], [1, 0.25], (100, 16, 2))
    acts = jnp.asarray(acts.astype(np.float32))
    keys = jax.random.split(jax.random.key(1), 16)
    task_c = envs.make("PointUMaze-v1", physics="c", **options)
    step = jax.jit(jax.vmap(task_c.step))
    s, blobs = jax.jit(jax.vmap(task_c.reset))(keys), []
    for a in acts:
        s = step(s, a)
        blobs += [np.asarray(s.pipeline_state.state).tobytes(), np.asarray(s.obs).tobytes()]
    out["c_rollout"] = _sha(*blobs)
    if rollout_mjx:
        step = jax.jit(jax.vmap(task.step), compiler_options=FAST_COMPILE)
        s, blobs = jax.jit(jax.vmap(task.reset))(keys), []
        for a in acts[:30]:
            s = step(s, a)
            blobs.append(np.asarray(s.obs).tobytes())
        out["mjx_rollout"] = _sha(*blobs)
    return out


def _pinned_platform() -> bool:
    return (
        mujoco.__version__ == "4.0.0"
        and jax.__version__ == "0.10.2"
        and jax.default_backend() == "cpu"
        and platform.machine() == "x86_64"
    )


@pytest.mark.parametrize("rollout_mjx", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_mujoco_default_solimp_is_the_model_of_the_recorded_runs(rollout_mjx):
    """``geom_solimp="mujoco_default"``: the XML, model, traced MJX step and rollouts of the
    runs recorded before the reference ``solimp`` (:data:`MUJOCO_DEFAULT_PINS`); the default
    model differs from it in the robot geoms' ``solimp`` only (the traced program is the
    same, its constants are not)."""
    if not _pinned_platform():
        pytest.skip("pins of mujoco 4.0.0 / jax 0.10.2 on an x86-64 CPU")
    old = _pin_hashes(rollout_mjx, geom_solimp="mujoco_default")
    if rollout_mjx:
        assert old.pop("mjx_rollout") in MJX_ROLLOUT_BY_CPU
    want = {k: v for k, v in MUJOCO_DEFAULT_PINS.items() if k in old}
    assert old == want
    new = pu.maze_xml()
    assert new.count('solimp="0.9 0.99 0.001"') == 2
    assert new.replace(' solimp="0.9 0.99 0.001"', "") == pu.maze_xml(geom_solimp="mujoco_default")
    m_new = mujoco.MjModel.from_xml_string(new)
    robot = [m_new.geom(n).id for n in ("pointbody", "pointarrow")]
    np.testing.assert_array_equal(m_new.geom_solimp[robot, :3], [[0.9, 0.99, 0.001]] * 2)
    floor = m_new.geom("floor").id
    np.testing.assert_allclose(m_new.geom_solimp[floor], [0.9, 0.95, 0.001, 0.5, 2.0])
    assert envs.make("PointUMaze-v1", physics="c").geom_solimp == "reference"
    with pytest.raises(ValueError, match="geom_solimp"):
        envs.make("PointUMaze-v1", physics="c", geom_solimp="rllab")


# --- manual collision, against an independent complex-number version --------------------


def _complex_detect(old, new, segs):
    """mujoco-maze's ``CollisionDetector.detect`` logic written on Python complex numbers."""
    m1, m2 = complex(*old), complex(*new)
    if abs(m2 - m1) <= 1e-8:
        return None

    def splits(a1, a2, b1, b2):
        c = (a2 - a1).conjugate()
        return (c * (b1 - a1)).imag * (c * (b2 - a1)).imag <= 0.0

    best = None
    for (x1, y1), (x2, y2) in segs:
        p1, p2 = complex(x1, y1), complex(x2, y2)
        if not (splits(p1, p2, m1, m2) and splits(m1, m2, p1, p2)):
            continue
        v1 = (p2 - p1).conjugate()
        a, b = (v1 * (m2 - m1)).imag, (v1 * (p2 - m1)).imag
        if a == 0:
            continue
        point = m1 + b / a * (m2 - m1)
        nv = -(p2 - p1)
        proj = p1 + nv * (((m2 - p1).conjugate() * nv).real / abs(nv) ** 2)
        refl = m2 + 2.0 * (proj - m2)
        d = abs(point - m1)
        if best is None or d < best[0]:
            best = (d, point, refl)
    return best


def _complex_resolve(old, new, segs):
    hit = _complex_detect(old, new, segs)
    if hit is None:
        return np.asarray(new)
    _, point, refl = hit
    p = point + 0.8 * (refl - point)
    p = np.array([p.real, p.imag])
    return np.asarray(old) if _complex_detect(old, p, segs) is not None else p


def test_wall_segments_facts():
    segs = pu.wall_segments()
    assert segs.shape == (16, 2, 2)  # 16 block faces border a free cell in the U maze
    # every segment lies on a block square grown by 0.4: |coordinate - 4k| = 2.4 on one axis
    for p, q in segs:
        axis = 0 if p[0] == q[0] else 1
        assert p[axis] == q[axis] and np.isclose(abs(p[axis] % 4.0 - 2.0), 0.4)
        assert np.isclose(np.abs(p - q).max(), 4.8)


def test_manual_collision_matches_complex_reference():
    rng = np.random.default_rng(1)
    segs = pu.wall_segments()
    old = rng.uniform(-1.6, 9.6, size=(4000, 2))
    new = old + rng.normal(0.0, 1.0, size=(4000, 2))
    ours = np.asarray(
        jax.jit(jax.vmap(pu.resolve_collision, in_axes=(0, 0, None)))(
            jnp.asarray(old, jnp.float32), jnp.asarray(new, jnp.float32), jnp.asarray(segs)
        )
    )
    ref = np.stack([_complex_resolve(o, n, segs) for o, n in zip(old, new)])
    moved = np.abs(ref - new).max(1) > 0
    assert moved.sum() > 500  # the sample exercises the collision
    np.testing.assert_allclose(ours, ref, atol=2e-5)
    npy = np.stack(
        [
            n if (h := np_detect(o, n, segs)) is None else _np_bounce(o, h, segs)
            for o, n in zip(old, new)
        ]
    )
    np.testing.assert_allclose(npy, ref, atol=1e-12)


def _np_bounce(old, hit, segs):
    h, r = hit
    p = h + 0.8 * (r - h)
    return old if np_detect(old, p, segs) is not None else p


# --- parity of the MJX task with the recording ----------------------------------------------


def _check_one_step_parity_first_60_steps(fns, golden):
    """One step from every recorded state of the first 60 steps (960 transitions).

    Measured (float32 states and actions through the task vs the recording; position = max
    over x, y; the bounds are those set before the reference ``solimp``, whose numbers follow
    in brackets). MJX: first 60 steps: position median 5.3e-5 (9.4e-5), 90 % 4.4e-3 (4.5e-3),
    max 0.036 (0.029), θ 90 % 3.3e-3 (3.6e-3); all 4800 transitions (slow test below):
    position median 7.5e-5 (1.4e-4), 90 % 6.2e-3 (6.3e-3), 99 % 2.3e-2 (2.2e-2), max 0.23
    (0.23); θ median 8.5e-5 (1.1e-4), 90 % 4.8e-3 (5.1e-3); velocity median 0.039 (0.044),
    90 % 0.73 (0.73), max 10.3 (9.9). C backend (float32 inputs): first 60 median 1.7e-5,
    90 % 4.2e-3, max 0.029; all 4800 median 1.1e-5, 90 % 5.2e-3, max 0.056 (its float64
    numbers: the tests above). The time entry is exact (2.8e-8, float32) and reward/done are
    equal everywhere.
    """
    n = 60
    obs = golden["obs"][:, :n].reshape(-1, 7)
    act = golden["actions"][:, :n].reshape(-1, 2)
    out, rew, done = _one_step(fns, obs, act)
    ref = golden["obs"][:, 1 : n + 1].reshape(-1, 7)
    np.testing.assert_allclose(out[:, 6], ref[:, 6], atol=1e-7)  # t ↦ 0.001·t
    pos = np.abs(out[:, :2] - ref[:, :2]).max(1)
    theta = np.abs(out[:, 2] - ref[:, 2])
    assert np.quantile(pos, 0.5) < 5e-4, np.quantile(pos, 0.5)  # measured MJX 5.3e-5
    assert np.quantile(pos, 0.9) < 1.5e-2, np.quantile(pos, 0.9)  # measured MJX 4.4e-3
    assert pos.max() < 0.1, pos.max()  # measured MJX 0.036
    assert np.quantile(theta, 0.9) < 1.5e-2  # measured MJX 3.3e-3
    np.testing.assert_allclose(rew, golden["reward"][:, :n].reshape(-1))
    np.testing.assert_array_equal(done.astype(bool), golden["done"][:, :n].reshape(-1))


def _check_episodes_follow_recording(fns, golden, backend):
    """Whole episodes from the recorded initial states, first 40 steps (300 in the slow tier).

    Measured over 300 steps (float32 states and actions through the task; per episode, the
    number of leading steps within the tolerance of the recorded xy). MJX: 1e-3:
    ``[94 4 4 5 4 6 1 10 3 22 4 5 2 1 2 10]`` (median 4, max 94; before the reference
    ``solimp`` median 4, max 53); 1e-2: median 12.5, max 95; 1e-1: median 25.5 (23), max
    107; 1.0: median 83 (85.5), max 244. C backend: 1e-3: median 7, max 22 (before: median 5,
    max 42); 1e-1: median 21 (24); 1.0: median 84.5 (106.5). Float64 replays of the C engine
    (tests above) stay within 1e-9 for a median of 30.5 steps; through float32 the inputs are
    off by up to 3e-8 (the recorded actions are float64) and the round-off-switched floor
    contact parts the replays within a few steps, so the longest C replay within 1e-3 is an
    accident of those last bits: its bound is :data:`LONGEST_1E3` (was 40 for both backends,
    which the C backend met with 42 steps before the reference ``solimp`` and 22 after).
    """
    n = 40
    xy, rew, done = _replay(fns, golden, n)
    err = np.abs(xy - golden["xy"][:, :n]).max(-1)
    k3 = _steps_within(err, 1e-3)
    k1 = _steps_within(err, 1e-1)
    assert k3.max() >= min(n, LONGEST_1E3[backend]), k3  # measured MJX 94, C 22
    assert np.median(k3) >= 2, k3  # measured MJX 4, C 7
    assert np.median(k1) >= 12, k1  # measured MJX 25.5, C 21
    np.testing.assert_allclose(rew, golden["reward"][:, :n])
    np.testing.assert_array_equal(done.astype(bool), golden["done"][:, :n])
    _assert_in_free_area(xy)


def test_mjx_step(fns, golden, task):
    """Every default-tier check of the compiled MJX step, in one test.

    One test so that ``pytest -n 2`` compiles the batched step once, on one worker (the
    compile is the expensive part); each check is its own function below.
    """
    _check_one_step_parity_first_60_steps(fns, golden)
    _check_episodes_follow_recording(fns, golden, task.backend)
    _check_vmap_equals_loop_and_compiles_once(fns)
    _check_goal_reward_and_truncation(fns)


# --- the functional contract ----------------------------------------------------------------


def test_static_facts(task):
    assert task.observation_size == 7 and task.action_size == 2 and task.goal_dim == 2
    np.testing.assert_array_equal(task.action_low, [-1.0, -0.25])
    np.testing.assert_array_equal(task.action_high, [1.0, 0.25])
    np.testing.assert_array_equal(task.goal_low, [-2.0, -2.0])
    np.testing.assert_array_equal(task.goal_high, [10.0, 10.0])
    assert task.success_threshold == 0.6 and task.episode_length == 1000
    np.testing.assert_array_equal(task.goal, [0.0, 8.0])
    g = task.eval_goals
    assert g.shape == (112, 2)
    assert np.all((g >= -2.0) & (g <= 10.0))
    # no goal inside the middle block grown by the robot radius: x ≤ 6.4 and 1.6 ≤ y ≤ 6.4
    assert not np.any((g[:, 0] < 6.4) & (g[:, 1] > 1.6) & (g[:, 1] < 6.4))
    assert len({tuple(p) for p in g}) == 112
    np.testing.assert_allclose(np.sort(np.unique(g[:, 0])), np.arange(-1.5, 10.0, 1.0))
    # success broadcasts over leading axes
    ag = jnp.zeros((4, 3, 2))
    assert task.success(ag, jnp.array([0.0, 0.6])).shape == (4, 3)
    assert bool(task.success(jnp.array([0.0, 8.0]), jnp.array([0.36, 8.48])))  # 0.6 exactly
    assert not bool(task.success(jnp.array([0.0, 8.0]), jnp.array([0.0, 8.61])))


def test_reset_noise_distribution(fns, task):
    _, _, reset = fns
    keys = jax.random.split(jax.random.key(7), 2000)
    s = reset(keys)
    q = np.asarray(s.pipeline_state.qpos)
    v = np.asarray(s.pipeline_state.qvel)
    assert np.all(np.abs(q) <= 0.1) and np.all((v >= 0.0) & (v < 0.1))
    for i in range(3):
        assert stats.kstest(q[:, i], stats.uniform(-0.1, 0.2).cdf).pvalue > 1e-3
        assert stats.kstest(v[:, i], stats.uniform(0.0, 0.1).cdf).pvalue > 1e-3
    np.testing.assert_array_equal(np.asarray(s.obs)[:, :3], q)
    assert np.all(np.asarray(s.obs)[:, 6] == 0.0)
    assert np.all(np.asarray(s.info["step_count"]) == 0)
    np.testing.assert_array_equal(np.asarray(s.info["desired_goal"])[0], [0.0, 8.0])
    # different keys, different starts; the same key, the same start
    assert len(np.unique(q, axis=0)) == len(q)
    s2 = reset(keys)
    np.testing.assert_array_equal(np.asarray(s2.obs), np.asarray(s.obs))


def _check_vmap_equals_loop_and_compiles_once(fns):
    """64 keys in one batch equal each key run alone (in a batch of copies of it)."""
    step, _, reset = fns
    keys = jax.random.split(jax.random.key(3), BATCH)
    k_act = jax.random.split(jax.random.key(4), 3)
    lo, hi = jnp.array([-1.0, -0.25]), jnp.array([1.0, 0.25])
    acts = [jax.random.uniform(k, (BATCH, 2), minval=lo, maxval=hi) for k in k_act]
    s = reset(keys)
    for a in acts:
        s = step(s, a)
    for i in (17, 63):
        si = reset(jnp.broadcast_to(keys[i], (BATCH,)))
        for a in acts:
            si = step(si, jnp.broadcast_to(a[i], (BATCH, 2)))
        np.testing.assert_allclose(np.asarray(si.obs[0]), np.asarray(s.obs[i]), atol=1e-6)
        np.testing.assert_array_equal(np.asarray(si.obs[0]), np.asarray(si.obs[BATCH - 1]))
    assert step._cache_size() == 1  # every call above reused one compilation
    assert int(s.info["step_count"][0]) == 3
    assert s.info["terminated"].dtype == jnp.bool_ and s.done.dtype == jnp.float32


def _check_goal_reward_and_truncation(fns):
    """Reaching (0, 8) gives reward 1 and terminates; t = 1000 truncates."""
    step, reset_to, _ = fns
    qpos = np.zeros((BATCH, 3), np.float32)
    qpos[0, :2] = [0.0, 8.0]  # on the goal
    qpos[1, :2] = [0.0, 7.3]  # 0.7 away, out of reach of a zero action
    qpos[2, :2] = [0.0, 7.3]  # forward 0.5 along +y
    qpos[2, 2] = np.pi / 2
    qpos[3:, :2] = [0.0, 8.0]
    count = np.zeros(BATCH, np.int32)
    count[3] = 999
    s = reset_to(jnp.asarray(qpos), jnp.zeros((BATCH, 3)), jnp.asarray(count))
    a = np.zeros((BATCH, 2), np.float32)
    a[2, 0] = 0.5
    s = step(s, jnp.asarray(a))
    r = np.asarray(s.reward)
    np.testing.assert_allclose(r[:4], [1.0, -0.0001, 1.0, 1.0], rtol=1e-6)
    term = np.asarray(s.info["terminated"])
    trunc = np.asarray(s.info["truncated"])
    np.testing.assert_array_equal(term[:4], [True, False, True, True])
    np.testing.assert_array_equal(trunc[:4], [False, False, False, True])
    np.testing.assert_array_equal(np.asarray(s.info["success"]), term)
    np.testing.assert_array_equal(np.asarray(s.done), (term | trunc).astype(np.float32))
    np.testing.assert_allclose(np.asarray(s.info["achieved_goal"]), np.asarray(s.obs[:, :2]))


def _assert_in_free_area(xy):
    """The robot's centre stays in the free area shrunk by the collision radius 0.4."""
    x, y = xy[..., 0], xy[..., 1]
    assert np.all((xy >= -1.6 - 1e-4) & (xy <= 9.6 + 1e-4))
    assert not np.any((x < 6.4 - 1e-4) & (y > 1.6 + 1e-4) & (y < 6.4 - 1e-4))


@pytest.mark.slow
def test_walls_hold_the_robot(fns):
    """Driving forward into the walls for 100 steps never leaves the grown free area."""
    step, _, reset = fns
    s = reset(jax.random.split(jax.random.key(11), BATCH))
    keys = jax.random.split(jax.random.key(12), 100)
    lo, hi = jnp.array([0.5, -0.25]), jnp.array([1.0, 0.25])
    for k in keys:
        s = step(s, jax.random.uniform(k, (BATCH, 2), minval=lo, maxval=hi))
        _assert_in_free_area(np.asarray(s.obs[:, :2]))
    assert np.all(np.isfinite(np.asarray(s.obs)))


def test_reference_mujoco_loop_runs():
    assert reference_mujoco_loop(200, seed=0) > 0.0


# --- slow tier ------------------------------------------------------------------------------


@pytest.mark.slow
def test_one_step_parity_all(fns, golden):
    """All 4800 recorded transitions (measured numbers in the default-tier test above)."""
    obs = golden["obs"][:, :300].reshape(-1, 7)
    out, rew, _ = _one_step(fns, obs, golden["actions"].reshape(-1, 2))
    ref = golden["obs"][:, 1:].reshape(-1, 7)
    pos = np.abs(out[:, :2] - ref[:, :2]).max(1)
    vel = np.abs(out[:, 3:6] - ref[:, 3:6]).max(1)
    # Warp: box_box="primitive" (default); "ccd" measured 4.3e-7, 5.6e-3, 0.083 and 0.012
    assert np.quantile(pos, 0.5) < 5e-4  # measured MJX 7.5e-5, C 1.1e-5, Warp 3.9e-7
    assert np.quantile(pos, 0.9) < 1.5e-2  # measured MJX 6.2e-3, C 5.2e-3, Warp 4.0e-3
    assert pos.max() < 0.5  # measured MJX 0.23, C 0.056, Warp 0.056
    assert np.quantile(vel, 0.5) < 0.2  # measured MJX 0.039, C 9.6e-3, Warp 2.8e-3
    np.testing.assert_allclose(rew, golden["reward"].reshape(-1))


@pytest.mark.slow
def test_episodes_full_length(fns, golden, task):
    xy, rew, done = _replay(fns, golden, 300)
    err = np.abs(xy - golden["xy"]).max(-1)
    k3 = _steps_within(err, 1e-3)
    assert k3.max() >= LONGEST_1E3[task.backend], k3  # measured max MJX 94, C 22
    assert np.median(k3) >= 2, k3  # measured median MJX 4, C 7
    assert np.median(_steps_within(err, 1e-1)) >= 12  # measured MJX 25.5, C 21
    assert np.median(_steps_within(err, 1.0)) >= 50  # measured MJX 83, C 84.5, Warp 86 (50.5 ccd)
    np.testing.assert_allclose(rew, golden["reward"])
    np.testing.assert_array_equal(done.astype(bool), golden["done"])
    _assert_in_free_area(xy)


@pytest.mark.slow
def test_unbatched_jit_equals_batched(fns, task, golden):
    step, reset_to, _ = fns
    one = jax.jit(task.step)
    o = golden["obs"][:, 10]
    sb = reset_to(
        jnp.asarray(np.tile(o[:, :3], (4, 1))),
        jnp.asarray(np.tile(o[:, 3:6], (4, 1))),
        jnp.full(BATCH, 10, jnp.int32),
    )
    a = jnp.asarray(np.tile(golden["actions"][:, 10], (4, 1)), jnp.float32)
    ob = np.asarray(step(sb, a).obs)
    for i in range(3):
        si = task.reset_to(o[i, :3], o[i, 3:6], 10)
        np.testing.assert_allclose(np.asarray(one(si, a[i]).obs), ob[i], atol=1e-6)
    assert one._cache_size() == 1


@pytest.mark.slow
def test_gym_adapter_check_env(task):
    gym_adapter = pytest.importorskip("envs.gym_adapter")
    from gymnasium.utils.env_checker import check_env

    env = gym_adapter.GymAdapter(task, seed=0)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (7,) and obs.dtype == np.float32
    _, r, term, trunc, info = env.step(np.array([0.5, 0.1], np.float32))
    assert np.isclose(r, -0.0001) and not term and not trunc and info["step_count"] == 1


# --- MJX-Warp's box-box collider ------------------------------------------------------------


def _arrow_contact_states(golden, n=64):
    """The first ``n`` recorded states in which the C engine finds a contact of the robot's
    arrow (a box) with a block, and the C engine's one physics step (RK4, the Warp task's
    solver caps 10/10, float64) from each."""
    mj_model = envs.make("PointUMaze-v1", physics="c").mj_model
    mj_model.opt.iterations = mj_model.opt.ls_iterations = 10
    data = mujoco.MjData(mj_model)
    arrow = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, "pointarrow")
    states, after = [], []
    for o in golden["obs"][:, :300].reshape(-1, 7):
        mujoco.mj_resetData(mj_model, data)
        data.qpos[:], data.qvel[:] = o[:3], o[3:6]
        mujoco.mj_forward(mj_model, data)
        if not any(arrow in (c.geom[0], c.geom[1]) for c in data.contact[: data.ncon]):
            continue
        mujoco.mj_step(mj_model, data)
        states.append(o[:6])
        after.append(np.r_[data.qpos, data.qvel])
        if len(states) == n:
            break
    return np.array(states), np.array(after)


@pytest.mark.skipif(not mujoco_c.warp_installed(), reason="warp-lang is not installed")
def test_warp_box_box_primitive_follows_the_c_engine_where_the_arrow_touches_a_block(golden):
    """With ``box_box="primitive"`` (the default) MJX-Warp's step from a state where the
    arrow touches a block lands where the C engine's does (float32 against float64), and
    with MuJoCo-Warp's general convex collision (``"ccd"``) it does not: measured median
    error 5.7e-6 against 0.044 over the first 64 such recorded states. The task's own
    ``mj_model`` keeps its flags (the model is the C engine's, whatever the collider)."""
    states, want = _arrow_contact_states(golden)
    assert len(states) == 64
    medians = {}
    for box_box in pu.BOX_BOX:
        task = envs.make("PointUMaze-v1", physics="warp", box_box=box_box)
        assert task.mj_model.opt.disableflags == 0
        native_off = int(task.mjx_model.opt.disableflags) & mujoco.mjtDisableBit.mjDSBL_NATIVECCD
        assert bool(native_off) == (box_box == "primitive")
        s = jax.jit(jax.vmap(task.reset_to))(
            jnp.asarray(states[:, :3], jnp.float32),
            jnp.asarray(states[:, 3:], jnp.float32),
            jnp.zeros(len(states), jnp.int32),
        )
        w = jax.jit(jax.vmap(task._physics))(s.pipeline_state)
        got = np.c_[np.asarray(w.qpos), np.asarray(w.qvel)]
        medians[box_box] = float(np.median(np.abs(got - want).max(1)))
    assert medians["primitive"] < 1e-4, medians
    assert medians["ccd"] > 100 * medians["primitive"], medians


def test_box_box_option_is_checked():
    with pytest.raises(ValueError, match="box_box must be one of"):
        envs.make("PointUMaze-v1", physics="mjx", box_box="gjk")
