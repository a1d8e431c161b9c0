"""The physics backends (``physics="mjx"``, ``physics="c"``) against the references and each other.

Parity states the random episodes of ``test_fetch_reach`` / ``test_point_umaze`` rarely
sample, stored in ``tests/data`` by ``tests/parity_states.py`` (``python -m
tests.parity_states`` rebuilds them):

* ``fetch_reach_contacts.npz``: states of the real gymnasium-robotics ``FetchReach-v4`` where
  the step ends with the fingers on the table (8) or an arm-body contact (4), with the
  reference's next observation and ``qpos``;
* ``point_umaze_corners.npz``: corner states of the MuJoCo C reference loop
  (``benchmarks.reference_loops.reference_step``, the default model: the robot geoms carry
  ``point.xml``'s ``solimp``) where the manual collision fires, 6 of them where the MJX port
  makes the other bounce-or-stay choice, with the reference's next state.

The C backend must pass them with the tests' bounds (it reproduces the references to the
last bit: the whole step runs on MuJoCo C in float64 from the exact state); the MJX port
cannot (reduced contacts, 4 solver iterations, float32), so those cases are expected
failures with the measured error in the reason. Then both backends step the same actions from
the same states and must agree within the parity bounds of the reference tests.
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.mujoco_c import from_bits

DATA = pathlib.Path(__file__).parent / "data"
BATCH = 64
FAST_COMPILE = {"xla_backend_optimization_level": 0}
ONE_STEP_BOUND = 1e-4  # test_fetch_reach: one step from an injected reference state
UMAZE_ONE_STEP_MAX = 0.5  # test_point_umaze: largest one-step position error
UMAZE_C_BOUND = 2e-6  # the C engine against the reference loop (it is bitwise equal)

pytestmark = pytest.mark.xdist_group("physics_parity")


@pytest.fixture(scope="module")
def fetch_data():
    d = np.load(DATA / "fetch_reach_contacts.npz")
    return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def umaze_data():
    d = np.load(DATA / "point_umaze_corners.npz")
    return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def fetch_tasks():
    return {p: envs.make("FetchReach-v4", physics=p) for p in ("mjx", "c")}


@pytest.fixture(scope="module")
def umaze_tasks():
    return {p: envs.make("PointUMaze-v1", physics=p) for p in ("mjx", "c")}


@pytest.fixture(scope="module")
def fetch_steps(fetch_tasks):
    return {p: jax.jit(t.step) for p, t in fetch_tasks.items()}


@pytest.fixture(scope="module")
def umaze_steps(umaze_tasks):
    return {
        p: jax.jit(jax.vmap(t.step), compiler_options=FAST_COMPILE) for p, t in umaze_tasks.items()
    }


def _fetch_one_step(task, step, d):
    """One step from each stored state: next observations (n, 10) and states."""
    obs, states = [], []
    for i in range(len(d["qpos"])):
        s = task.reset_to_host(d["qpos"][i], d["qvel"][i], d["goal"][i], d["warm"][i])
        s = step(s, jnp.asarray(d["action"][i], jnp.float32))
        obs.append(np.asarray(s.obs))
        states.append(s)
    return np.stack(obs), states


def _pad(x, n=BATCH):
    return np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)])


def _umaze_one_step(task, step, qpos, qvel, action):
    """One step of each state (n ≤ 64, padded to the shared batch): the next state."""
    n = len(qpos)
    s = task.reset_to_host(_pad(qpos), _pad(qvel))
    s = step(s, jnp.asarray(_pad(action), jnp.float32))
    return s, n


# --- FetchReach: contact states of the real FetchReach-v4 --------------------------------------


# MJX's side of these two tests is an expected failure that documents the gap it has on such
# states; it costs a minute of MJX compilation, so it runs in the slow tier.
_C_AND_MJX = ["c", pytest.param("mjx", marks=pytest.mark.slow)]


@pytest.mark.parametrize("kind", ["table", "self"])
@pytest.mark.parametrize("physics", _C_AND_MJX)
def test_fetch_reach_contact_states(physics, kind, fetch_data, fetch_tasks, fetch_steps):
    """One step from reference states whose step ends in contact: grip within 1e-4 m."""
    sel = fetch_data["kind"] == kind
    assert sel.sum() >= 4
    d = {k: v[sel] for k, v in fetch_data.items()}
    obs, states = _fetch_one_step(fetch_tasks[physics], fetch_steps[physics], d)
    dev = np.linalg.norm(obs[:, :3] - d["obs"][:, :3], axis=-1)
    print(f"\nFetchReach {physics} {kind}-contact one-step deviation: max {dev.max():.2e} m")
    if physics == "c":
        # float64 state: the reference's next qpos to the last bit
        nq = fetch_tasks["c"].mj_model.nq
        for s, ref in zip(states, d["next_qpos"]):
            qpos = from_bits(np.asarray(s.pipeline_state.state))[1 : 1 + nq]
            np.testing.assert_array_equal(qpos, ref)
    if physics == "mjx" and dev.max() >= ONE_STEP_BOUND:
        pytest.xfail(
            f"MJX port (reduced contacts, 4 solver iterations, float32) is off by "
            f"{dev.max():.1e} m on {kind}-contact states (bound {ONE_STEP_BOUND})"
        )
    assert dev.max() < ONE_STEP_BOUND


# --- PointUMaze: corner bounces of the MuJoCo C reference loop --------------------------------


@pytest.mark.parametrize("physics", _C_AND_MJX)
def test_point_umaze_corner_states(physics, umaze_data, umaze_tasks, umaze_steps):
    """One step from corner states where the collision fires: the reference's next position.

    Measured: C max 4.6e-7 (the float32 observation's rounding; the float64 state agrees to
    1e-12); MJX on the 6 ``flip`` states 0.47 to 0.55 (the states built on the model before
    the reference ``solimp``: 0.44 to 0.79), an expected failure.
    """
    d = umaze_data
    s, n = _umaze_one_step(
        umaze_tasks[physics], umaze_steps[physics], d["qpos"], d["qvel"], d["action"]
    )
    xy = np.asarray(s.obs[:n, :2])
    err = np.abs(xy - d["next_qpos"][:, :2]).max(1)
    print(f"\nPointUMaze {physics} corner one-step error: max {err.max():.2e}")
    if physics == "c":
        assert err.max() < UMAZE_C_BOUND
        # the float64 state: the reference loop's next position to round-off (the stored
        # states lack the solver warm start, which moves contact velocities, not positions)
        full = from_bits(np.asarray(s.pipeline_state.state[:n]))
        np.testing.assert_allclose(full[:, 1:4], d["next_qpos"], rtol=0, atol=1e-12)
    if physics == "mjx" and err.max() >= UMAZE_ONE_STEP_MAX:
        pytest.xfail(
            "MJX port's physics step lands off the C engine's before the wall test on corner "
            f"states, which flips the bounce-or-stay choice: one-step error {err.max():.2f} "
            f"(bound {UMAZE_ONE_STEP_MAX})"
        )
    assert err.max() < UMAZE_ONE_STEP_MAX


# --- the two backends on the same actions ------------------------------------------------------


# compiles FetchReach on MJX (about a minute on a 2-core CPU): slow tier
@pytest.mark.slow
def test_fetch_reach_backends_agree_on_episodes(fetch_tasks, fetch_steps):
    """From the start state, the same 3 × 50 random actions: grip positions within 1e-4 m.

    Contact-free start: the MJX port's bound against the reference for base-only episodes
    (``FREE_EPISODE_BOUND`` of test_fetch_reach); episodes that reach the table are allowed the
    whole-episode bound 0.02.
    """
    rng = np.random.default_rng(4)
    devs = []
    for ep in range(3):
        key = jax.random.key(ep)
        states = {p: fetch_tasks[p].reset(key) for p in fetch_tasks}
        np.testing.assert_allclose(
            np.asarray(states["mjx"].obs), np.asarray(states["c"].obs), atol=1e-6
        )
        np.testing.assert_array_equal(
            np.asarray(states["mjx"].info["desired_goal"]),
            np.asarray(states["c"].info["desired_goal"]),
        )
        dev = 0.0
        for _ in range(50):
            a = jnp.asarray(rng.uniform(-1.0, 1.0, 4) * [1, 1, 0.3, 1], jnp.float32)
            states = {p: fetch_steps[p](states[p], a) for p in states}
            d = np.linalg.norm(np.asarray(states["mjx"].obs[:3] - states["c"].obs[:3]))
            dev = max(dev, float(d))
        assert float(states["mjx"].info["step_count"]) == float(states["c"].info["step_count"])
        devs.append(dev)
    print(f"\nFetchReach mjx vs c, 3 episodes: largest grip deviation {max(devs):.2e} m")
    assert max(devs) < 0.02
    assert np.median(devs) < 1e-4


def test_point_umaze_backends_agree_one_step(umaze_tasks, umaze_steps):
    """One step from 64 recorded states with the recorded actions: the bounds of the recording.

    The MJX port against MuJoCo C: median and 90 % of the one-step position difference within
    the bounds the recording test sets for the port (5e-4, 1.5e-2), reward and done equal where
    both are clear of the goal threshold. Measured: median 4.9e-5, 90 % 5.1e-3, max 2.3e-2
    (before the robot geoms carried the reference ``solimp``: 1.7e-4, 5.1e-3, 2.4e-2).
    """
    g = np.load(DATA / "point_umaze_v1.npz")
    obs = g["obs"][:, 20:24].reshape(-1, 7)
    act = g["actions"][:, 20:24].reshape(-1, 2)
    out = {}
    for p in umaze_tasks:
        s, _ = _umaze_one_step(umaze_tasks[p], umaze_steps[p], obs[:, :3], obs[:, 3:6], act)
        out[p] = s
    diff = np.abs(np.asarray(out["mjx"].obs[:, :2]) - np.asarray(out["c"].obs[:, :2])).max(1)
    print(f"\nPointUMaze mjx vs c one step: median {np.median(diff):.2e}, max {diff.max():.2e}")
    assert np.median(diff) < 5e-4
    assert np.quantile(diff, 0.9) < 1.5e-2
    np.testing.assert_array_equal(np.asarray(out["mjx"].reward), np.asarray(out["c"].reward))
    np.testing.assert_array_equal(np.asarray(out["mjx"].done), np.asarray(out["c"].done))


def test_c_backend_is_reproducible_and_batch_independent(umaze_tasks, fetch_tasks, fetch_steps):
    """Same inputs, bitwise the same outputs; a batched step equals the copies one by one."""
    task = umaze_tasks["c"]
    step = jax.jit(jax.vmap(task.step))
    keys = jax.random.split(jax.random.key(5), 8)
    acts = jax.random.uniform(jax.random.key(6), (8, 2), minval=-1.0, maxval=1.0)
    s = jax.vmap(task.reset)(keys)
    a, b = step(s, acts), step(s, acts)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    one = jax.jit(task.step)
    for i in (0, 5):
        single = one(task.reset(keys[i]), acts[i])
        for x, y in zip(jax.tree.leaves(single), jax.tree.leaves(a)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[i])
    # nested vmap (seeds × episodes, as the trainer batches) equals the flat batch
    nested = jax.jit(jax.vmap(jax.vmap(task.step)))
    s2 = jax.tree.map(lambda x: x.reshape(2, 4, *x.shape[1:]), s)
    out = nested(s2, acts.reshape(2, 4, 2))
    np.testing.assert_array_equal(
        np.asarray(out.pipeline_state.state).reshape(8, -1), np.asarray(a.pipeline_state.state)
    )
    # a scan of C steps (the trainer's rollouts) equals the steps called one by one
    fr = fetch_tasks["c"]
    actions = jax.random.uniform(jax.random.key(7), (5, 4), minval=-1.0, maxval=1.0)
    scanned = jax.jit(lambda s, a: jax.lax.scan(lambda c, x: (fr.step(c, x), None), s, a)[0])(
        fr.reset(jax.random.key(0)), actions
    )
    looped = fr.reset(jax.random.key(0))
    for x in actions:
        looped = fetch_steps["c"](looped, x)
    np.testing.assert_array_equal(
        np.asarray(scanned.pipeline_state.state), np.asarray(looped.pipeline_state.state)
    )


def test_c_backend_in_a_vmapped_while_loop(umaze_tasks):
    """Lanes of a vmapped ``while_loop`` (the trainer's early-stopping rollouts) that stop at
    different steps equal each lane looped alone: stopped lanes keep their state."""
    task = umaze_tasks["c"]
    keys = jax.random.split(jax.random.key(8), 4)
    limits = jnp.array([1, 3, 2, 5])
    a = jnp.array([0.5, 0.1], jnp.float32)

    def run(key, limit):
        def cond(c):
            return c[1] < limit

        def body(c):
            return task.step(c[0], a), c[1] + 1

        return jax.lax.while_loop(cond, body, (task.reset(key), 0))[0]

    out = jax.jit(jax.vmap(run))(keys, limits)
    for i in range(4):
        s = task.reset(keys[i])
        for _ in range(int(limits[i])):
            s = task.step(s, a)
        np.testing.assert_array_equal(
            np.asarray(s.pipeline_state.state), np.asarray(out.pipeline_state.state[i])
        )
        assert int(out.info["step_count"][i]) == int(limits[i])
