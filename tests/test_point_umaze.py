"""envs.point_umaze: the MJX PointUMaze-v1 against the recorded mujoco-maze episodes.

``tests/data/point_umaze_v1.npz`` (16 episodes × 300 uniform random steps recorded from
mujoco-maze itself): ``init_qpos``/``init_qvel`` (16, 3), ``actions`` (16, 300, 2), ``obs``
(16, 301, 7) with ``obs[:, 0]`` the reset observation, ``reward``/``done`` (16, 300), ``xy``
(16, 300, 2) = ``obs[:, 1:, :2]``. State ``t`` of an episode is ``qpos = obs[t, :3]``,
``qvel = obs[t, 3:6]``, step count ``t = 1000·obs[t, 6]``.

What can be matched, and why not more (measured, see the module docstring's numbers):

* The recorded physics comes from another MuJoCo build. Its zero-distance sphere-floor contact
  (the sphere rests exactly on the plane, the body has no z freedom) switches on and off from
  round-off in each RK4 stage, and its box-box contacts differ from MJX's; so even MuJoCo C 4.0
  in float64 (``benchmarks.reference_loops.reference_step``, same model) matches only part of
  the recorded steps exactly.
  The parity tests therefore assert quantiles of the one-step error and how many steps whole
  episodes stay within a tolerance, with the numbers measured here.
* The kinematic step, the velocity clip, the manual segment collision with restitution, obs,
  reward and done are exact: checked on the recorded steps where MuJoCo C reproduces the
  recording to 1e-9 (a few of them with the manual collision firing; the collision code is
  also checked against an independent complex-number version of mujoco-maze's
  ``CollisionDetector``).

Compile budget: the default tier compiles one batched (64) ``step`` (about a minute on the
slow shared CPU); the unbatched jit, full-length replays and the gymnasium check are ``slow``.
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

import envs
from benchmarks.reference_loops import np_detect, reference_mujoco_loop, reference_step
from envs import point_umaze as pu

DATA = pathlib.Path(__file__).parent / "data" / "point_umaze_v1.npz"
BATCH = 64
FAST_COMPILE = {"xla_backend_optimization_level": 0}


@pytest.fixture(scope="module")
def golden():
    d = np.load(DATA)
    return {k: d[k] for k in d.files}


@pytest.fixture(scope="module", params=["mjx", "c"])
def physics(request):
    """Every task-level test runs on both physics backends, with the same bounds."""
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

    MuJoCo C 4.0 float64 (this model, ``reference_step``) reproduces 1532 of the 4800
    recorded steps to 1e-9 in every observation entry (measured: 31.9 %), among them 4 of the
    1507 steps where the manual collision fires (near a wall the contact forces differ: the
    recording's MuJoCo build; see the module docstring).
    """
    out, fired = _c_one_step(golden)
    err = np.abs(out - golden["obs"][:, 1:, :6]).max(-1)
    exact = err < 1e-9
    assert exact.mean() > 0.30  # measured 0.319
    assert fired.sum() > 1000  # measured 1507: the random walk hits the walls a lot
    assert (exact & fired).sum() >= 3  # measured 4
    # the physics-level agreement of MuJoCo C with the recording (float64, same model)
    pos = np.abs(out[..., :2] - golden["xy"]).max(-1)
    assert np.quantile(pos, 0.5) < 1e-5  # measured 1.2e-6
    assert np.quantile(pos, 0.9) < 1e-3  # measured 3.4e-4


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

    Measured (float32 MJX vs the recording; position = max over x, y):
    first 60 steps: position median 9.4e-5, 90 % 4.5e-3, max 0.029; all 4800 transitions
    (slow test below): position median 1.4e-4, 90 % 6.3e-3, 99 % 2.2e-2, max 0.23; θ median
    1.1e-4, 90 % 5.1e-3; velocity median 0.044, 90 % 0.73, max 9.9. MuJoCo C float64 on the
    same model: position median 1.2e-6, 90 % 3.4e-4, max 0.059. The time entry is exact
    (2.8e-8, float32) and reward/done are equal everywhere.
    """
    n = 60
    obs = golden["obs"][:, :n].reshape(-1, 7)
    act = golden["actions"][:, :n].reshape(-1, 2)
    out, rew, done = _one_step(fns, obs, act)
    ref = golden["obs"][:, 1 : n + 1].reshape(-1, 7)
    np.testing.assert_allclose(out[:, 6], ref[:, 6], atol=1e-7)  # t ↦ 0.001·t
    pos = np.abs(out[:, :2] - ref[:, :2]).max(1)
    theta = np.abs(out[:, 2] - ref[:, 2])
    assert np.quantile(pos, 0.5) < 5e-4, np.quantile(pos, 0.5)  # measured 9.4e-5
    assert np.quantile(pos, 0.9) < 1.5e-2, np.quantile(pos, 0.9)  # measured 4.5e-3
    assert pos.max() < 0.1, pos.max()  # measured 0.029
    assert np.quantile(theta, 0.9) < 1.5e-2  # measured 3.6e-3
    np.testing.assert_allclose(rew, golden["reward"][:, :n].reshape(-1))
    np.testing.assert_array_equal(done.astype(bool), golden["done"][:, :n].reshape(-1))


def _check_episodes_follow_recording(fns, golden):
    """Whole episodes from the recorded initial states, first 40 steps (300 in the slow tier).

    Measured over 300 steps (float32 MJX; per episode, the number of leading steps within the
    tolerance of the recorded xy): 1e-3: ``[53 4 4 4 2 4 1 10 3 3 3 4 4 1 4 11]`` (median 4,
    max 53); 1e-2: median 11, max 95; 1e-1: median 24, max 113; 1.0: median 94, max 182.
    MuJoCo C float64 on the same model does no better (1e-3: median 6, max 91; 1e-1: median
    25.5, max 108): the divergence comes from the contacts of the recording's MuJoCo build
    (chaotic near walls), not from float32.
    """
    n = 40
    xy, rew, done = _replay(fns, golden, n)
    err = np.abs(xy - golden["xy"][:, :n]).max(-1)
    k3 = _steps_within(err, 1e-3)
    k1 = _steps_within(err, 1e-1)
    assert k3.max() == n, k3  # episode 0 stays within 1e-3 for 53 steps
    assert np.median(k3) >= 2, k3  # measured 4
    assert np.median(k1) >= 12, k1  # measured 24
    np.testing.assert_allclose(rew, golden["reward"][:, :n])
    np.testing.assert_array_equal(done.astype(bool), golden["done"][:, :n])
    _assert_in_free_area(xy)


def test_mjx_step(fns, golden):
    """Every default-tier check of the compiled MJX step, in one test.

    One test so that ``pytest -n 2`` compiles the batched step once, on one worker (the
    compile is the expensive part); each check is its own function below.
    """
    _check_one_step_parity_first_60_steps(fns, golden)
    _check_episodes_follow_recording(fns, golden)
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
    assert np.quantile(pos, 0.5) < 5e-4  # measured 1.4e-4
    assert np.quantile(pos, 0.9) < 1.5e-2  # measured 6.3e-3
    assert pos.max() < 0.5  # measured 0.23
    assert np.quantile(vel, 0.5) < 0.2  # measured 0.044
    np.testing.assert_allclose(rew, golden["reward"].reshape(-1))


@pytest.mark.slow
def test_episodes_full_length(fns, golden):
    xy, rew, done = _replay(fns, golden, 300)
    err = np.abs(xy - golden["xy"]).max(-1)
    k3 = _steps_within(err, 1e-3)
    assert k3.max() >= 40 and np.median(k3) >= 2, k3  # measured max 53, median 4
    assert np.median(_steps_within(err, 1e-1)) >= 12  # measured 24
    assert np.median(_steps_within(err, 1.0)) >= 50  # measured 94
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
