"""MJX FetchReach against the real gymnasium-robotics ``FetchReach-v4``, stepped in the same test.

The reference runs ``N_EP`` episodes of 50 uniformly random actions (its own reset and goal);
the port replays them from its own start state with the reference's goals, and also takes one
step from injected reference states. One ``jax.jit`` of the unbatched step serves every
default-tier test (module fixture), so the default tier compiles the physics step once. The
default tier checks vmap on ``reset`` and on ``reset_to`` (the kinematics) over 64 keys/states;
the vmapped full step, a second ~30 s compile of the physics, is in the slow tier. (Without
:mod:`envs.xla_flags` a vmapped step on the CPU is ~150x slower than with it: XLA's CPU fusion
emitters recompute MJX's kinematic chain per output element.)

gymnasium-robotics 1.4.2's joint helpers (``mujoco_utils.set_joint_qpos`` etc.) test
``joint_type in (mjtJoint.mjJNT_HINGE, mjtJoint.mjJNT_SLIDE)``; with mujoco 4 the enum no
longer equals the ``np.int32`` read from the model, so the assertion fails and the reference
cannot even be built. :func:`_patch_reference` swaps, for the duration of the fixture, the
``mujoco`` module those helpers see for a proxy whose ``mjtJoint`` values are plain ints; the
installed package is not touched.
"""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.fetch_reach import FetchReach

# One xdist worker runs this module (``--dist loadgroup``): its module fixtures (the reference
# episodes, the jitted steps) are built once, not once per worker.
pytestmark = pytest.mark.xdist_group("fetch_reach")

N_EP = 16  # reference episodes
N_VMAP = 64
T = 50
# Largest grip-position deviation (m) from the reference, measured on this CPU (float32 MJX,
# 4 solver iterations) and given a margin; see the report in each test's docstring.
EPISODE_BOUND = 0.02  # any episode (measured 2.1e-3 here; up to 9e-3 seen with arm–head contact)
FREE_EPISODE_BOUND = 1e-4  # episodes whose only contact is base–floor (measured 1.6e-5)
ONE_STEP_BOUND = 1e-4  # one step from an injected reference state (measured 3.6e-6)


class _IntJointTypes:
    mjJNT_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
    mjJNT_BALL = int(mujoco.mjtJoint.mjJNT_BALL)
    mjJNT_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
    mjJNT_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)


class _MujocoProxy(types.ModuleType):
    """``mujoco`` with ``mjtJoint`` members as ints (everything else forwarded)."""

    mjtJoint = _IntJointTypes

    def __getattr__(self, name):
        return getattr(mujoco, name)


def _patch_reference(mp: pytest.MonkeyPatch) -> None:
    from gymnasium_robotics.utils import mujoco_utils

    mp.setattr(mujoco_utils, "mujoco", _MujocoProxy("mujoco"))


def _contact_kinds(model, data) -> set[str]:
    """Which kinds of contact the reference has right now: base/floor, fingers/table, other."""
    kinds = set()
    name = lambda g: mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
    for c in data.contact[: data.ncon]:
        pair = {name(c.geom1), name(c.geom2)}
        if pair == {"floor0", "robot0:base_link"}:
            kinds.add("base")
        elif any("finger" in n for n in pair) and "" in pair:  # the table geom is unnamed
            kinds.add("table")
        else:
            kinds.add("other")
    return kinds


# MJX is the accelerator's backend (the CPU default is the C engine): its compilation costs
# this CPU minutes, so its side of these tests runs in the slow tier (`make test-all`);
# tests/test_physics_parity.py keeps the two backends side by side in the default tier.
@pytest.fixture(scope="module", params=[pytest.param("mjx", marks=pytest.mark.slow), "c"])
def physics(request) -> str:
    """Every task-level test runs on both physics backends, with the same bounds."""
    return request.param


@pytest.fixture(scope="module")
def task(physics) -> FetchReach:
    return envs.make("FetchReach-v4", physics=physics)


@pytest.fixture(scope="module")
def reference():
    """N_EP reference episodes: actions, observations, goals, rewards and injected states."""
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    with pytest.MonkeyPatch.context() as mp:
        _patch_reference(mp)
        env = gym.make("FetchReach-v4")
        u = env.unwrapped
        rng = np.random.default_rng(20240607)
        rec = {k: [] for k in ("actions", "obs", "goal", "reward", "success", "truncated")}
        rec.update({k: [] for k in ("qpos", "qvel", "warm", "kinds")})
        for ep in range(N_EP):
            o, _ = env.reset(seed=ep)
            actions = rng.uniform(-1.0, 1.0, (T, 4))
            obs, rew, suc, trunc, qpos, qvel, warm, kinds = (
                [o["observation"]],
                [],
                [],
                [],
                [],
                [],
                [],
                set(),
            )
            for a in actions:
                qpos.append(u.data.qpos.copy())
                qvel.append(u.data.qvel.copy())
                warm.append(u.data.qacc_warmstart.copy())
                o, r, terminated, truncated, info = env.step(a)
                assert not terminated
                kinds |= _contact_kinds(u.model, u.data)
                obs.append(o["observation"])
                rew.append(r)
                suc.append(info["is_success"])
                trunc.append(truncated)
            for k, v in zip(
                (
                    "actions",
                    "obs",
                    "goal",
                    "reward",
                    "success",
                    "truncated",
                    "qpos",
                    "qvel",
                    "warm",
                ),
                (actions, obs, o["desired_goal"], rew, suc, trunc, qpos, qvel, warm),
            ):
                rec[k].append(np.asarray(v))
            rec["kinds"].append(kinds)
        out = {k: (np.stack(v) if k != "kinds" else v) for k, v in rec.items()}
        out["initial_gripper_xpos"] = u.initial_gripper_xpos.copy()
        out["initial_qpos"] = u.initial_qpos.copy()
        out["initial_qvel"] = u.initial_qvel.copy()
        out["compute_reward"] = u.compute_reward
        env.close()
    return out


@pytest.fixture(scope="module")
def step1(task):
    return jax.jit(task.step)


@pytest.fixture(scope="module")
def reset_to1(task):
    return jax.jit(task.reset_to)


@pytest.fixture(scope="module")
def episodes(task, reference, step1):
    """The port replaying every reference episode: obs (N_EP, T+1, 10), rewards, flags."""
    keys = jax.random.split(jax.random.key(3), N_EP)
    actions = jnp.asarray(reference["actions"], jnp.float32)
    rec = {k: [] for k in ("obs", "reward", "success", "truncated", "terminated", "done")}
    step_count = []
    for ep in range(N_EP):
        state = task.reset(keys[ep])
        goal = jnp.asarray(reference["goal"][ep], jnp.float32)
        state = state.replace(info={**state.info, "desired_goal": goal})
        ep_rec = {k: [] for k in rec}
        ep_rec["obs"].append(np.asarray(state.obs))
        for t in range(T):
            state = step1(state, actions[ep, t])
            ep_rec["obs"].append(np.asarray(state.obs))
            ep_rec["reward"].append(np.asarray(state.reward))
            ep_rec["done"].append(np.asarray(state.done))
            for k in ("success", "truncated", "terminated"):
                ep_rec[k].append(np.asarray(state.info[k]))
        for k in rec:
            rec[k].append(np.stack(ep_rec[k]))
        step_count.append(int(state.info["step_count"]))
    out = {k: np.stack(v) for k, v in rec.items()}
    out["step_count"] = np.array(step_count)
    return out


def test_start_state_is_the_reference_start(task, reference):
    """``_env_setup`` reproduced on the CPU: the same qpos, qvel and gripper position, bitwise."""
    np.testing.assert_array_equal(task.start_qpos, reference["initial_qpos"])
    np.testing.assert_array_equal(task.start_qvel, reference["initial_qvel"])
    np.testing.assert_array_equal(task.initial_gripper_xpos, reference["initial_gripper_xpos"])
    state = task.reset(jax.random.key(0))
    np.testing.assert_allclose(np.asarray(state.obs), reference["obs"][0, 0], atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(task.goal_low), reference["initial_gripper_xpos"] - 0.15, atol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(task.goal_high), reference["initial_gripper_xpos"] + 0.15, atol=1e-6
    )


def test_whole_episodes_follow_the_reference(reference, episodes):
    """16 episodes × 50 random actions: grip position within the measured bounds.

    Measured here (float32, iterations 4): episodes with no contact but the base on the floor
    stay within ~1e-5 m; episodes where the fingers meet the table within ~2.5e-3 m; the
    largest deviation comes from the rare arm–head self-contact, which the port drops (~9e-3 m).
    """
    ref_pos, pos = reference["obs"][:, :, :3], episodes["obs"][:, :, :3]
    dev = np.linalg.norm(pos - ref_pos, axis=-1).max(axis=1)  # (N_EP,)
    kinds = reference["kinds"]
    free = np.array([k <= {"base"} for k in kinds])
    table = np.array([("table" in k) and ("other" not in k) for k in kinds])
    print(
        f"\nFetchReach parity: largest grip deviation {dev.max():.2e} m over {N_EP} episodes; "
        f"base-only episodes ({free.sum()}) {dev[free].max(initial=0):.2e}, "
        f"table-contact episodes ({table.sum()}) {dev[table].max(initial=0):.2e}, "
        f"self-contact episodes ({(~free & ~table).sum()}) {dev[~free & ~table].max(initial=0):.2e}"
    )
    assert free.sum() >= 2 and table.sum() >= 2, "the random episodes should cover both cases"
    assert dev[free].max() < FREE_EPISODE_BOUND
    assert dev.max() < EPISODE_BOUND
    # The rest of the observation (finger qpos, velocities·dt) follows too.
    # (measured 1.0e-4: the velocity·dt entries, differentiated by the solver's 4 iterations)
    assert np.abs(episodes["obs"][free] - reference["obs"][free]).max() < 5e-4


def test_rewards_success_and_time_limit(task, reference, episodes):
    """Reward ``-(d > 0.05)``, success ``d < 0.05``, truncation at 50, never terminated."""
    ref_pos = reference["obs"][:, 1:, :3]
    d_ref = np.linalg.norm(ref_pos - reference["goal"][:, None], axis=-1)
    # Where the two trajectories straddle the threshold, the flags may legitimately differ.
    clear = np.abs(d_ref - task.success_threshold) > EPISODE_BOUND
    np.testing.assert_array_equal(episodes["reward"][clear], reference["reward"][clear])
    np.testing.assert_array_equal(episodes["success"][clear], reference["success"][clear] > 0)
    assert clear.mean() > 0.8
    np.testing.assert_array_equal(episodes["truncated"], reference["truncated"])
    assert episodes["truncated"][:, -1].all() and not episodes["truncated"][:, :-1].any()
    np.testing.assert_array_equal(episodes["done"], episodes["truncated"].astype(np.float32))
    assert not episodes["terminated"].any()
    np.testing.assert_array_equal(episodes["step_count"], T)


def test_one_step_from_injected_reference_states(task, reference, reset_to1, step1):
    """From reference states (qpos, qvel, warm start) one step lands on the reference."""
    rng = np.random.default_rng(5)
    devs = []
    for ep in range(N_EP):
        for t in rng.choice(T, 2, replace=False):
            state = reset_to1(
                reference["qpos"][ep, t],
                reference["qvel"][ep, t],
                reference["goal"][ep],
                reference["warm"][ep, t],
                t,
            )
            # reset_to reproduces the reference observation of the injected state.
            np.testing.assert_allclose(np.asarray(state.obs), reference["obs"][ep, t], atol=2e-6)
            nxt = step1(state, jnp.asarray(reference["actions"][ep, t], jnp.float32))
            assert int(nxt.info["step_count"]) == t + 1
            ref_pos = reference["obs"][ep, t + 1, :3]
            devs.append(np.linalg.norm(np.asarray(nxt.obs[:3]) - ref_pos))
    devs = np.array(devs)
    print(f"\nFetchReach one-step parity: largest grip deviation {devs.max():.2e} m")
    assert devs.max() < ONE_STEP_BOUND
    assert np.median(devs) < 1e-5


def test_jit_compiles_once_and_is_deterministic(task, step1, reset_to1, caplog):
    """No recompile for states from reset, step or reset_to; same inputs, bitwise-equal outputs."""
    s0 = task.reset(jax.random.key(1))
    injected = reset_to1(task.start_qpos, task.start_qvel, np.zeros(3), None, 0)
    with jax.log_compiles(), caplog.at_level("DEBUG"):
        s = s0
        for a in (0.3, -0.7, 1.5):  # 1.5 is clipped to 1, as the reference does
            s = step1(s, jnp.full((4,), a, jnp.float32))
        step1(injected, jnp.ones(4, jnp.float32))
    compiles = [
        r for r in caplog.records if "Compiling" in r.getMessage() and "step" in r.getMessage()
    ]
    assert len(compiles) <= 1  # 0 when an earlier test already compiled it
    again = s0
    for a in (0.3, -0.7, 1.5):
        again = step1(again, jnp.full((4,), a, jnp.float32))
    np.testing.assert_array_equal(np.asarray(again.obs), np.asarray(s.obs))


def test_vmap_equals_loop_reset_and_kinematics(task, reference, reset_to1):
    """vmap over 64 keys (reset) and 64 injected states (reset_to) equals a loop on a few."""
    keys = jax.random.split(jax.random.key(11), N_VMAP)
    batched = jax.vmap(task.reset)(keys)
    goals = np.asarray(batched.info["desired_goal"])
    assert len(np.unique(goals[:, 0])) == N_VMAP  # different keys, different goals
    ep, t = np.arange(N_VMAP) % N_EP, np.arange(N_VMAP) % T
    args = (
        reference["qpos"][ep, t],
        reference["qvel"][ep, t],
        reference["goal"][ep],
        reference["warm"][ep, t],
        t,
    )
    injected = jax.jit(jax.vmap(task.reset_to))(*(jnp.asarray(x) for x in args))
    for i in (0, 17, 63):
        for single, many in (
            (task.reset(keys[i]), batched),
            (reset_to1(*(x[i] for x in args)), injected),
        ):
            row = jax.tree.map(lambda x, i=i: x[i], many)
            for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(row)):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6, rtol=1e-6)


@pytest.mark.slow
def test_vmap_equals_loop_step(task, step1):
    """vmap of the full step over a few states equals the unbatched step (slow: a second
    compile of the physics step)."""
    n = 4
    keys = jax.random.split(jax.random.key(12), n)
    actions = jax.random.uniform(jax.random.key(13), (n, 4), minval=-1.0, maxval=1.0)
    batched = jax.jit(jax.vmap(task.step))(jax.vmap(task.reset)(keys), actions)
    for i in range(n):
        single = step1(task.reset(keys[i]), actions[i])
        row = jax.tree.map(lambda x, i=i: x[i], batched)
        # The state and outputs; solver internals (qacc after 4 iterations) differ at ~1e-4 in
        # float32 between batched and unbatched reductions, so they are not compared.
        pick = lambda s: (s.obs, s.reward, s.info, s.pipeline_state.qpos, s.pipeline_state.qvel)
        for a, b in zip(jax.tree.leaves(pick(single)), jax.tree.leaves(pick(row))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5, rtol=1e-5)


def test_desired_goal_distribution(task, reference):
    """Goals are ``initial gripper pos + U(-0.15, 0.15)^3``, as the reference's ``_sample_goal``."""
    from scipy import stats

    keys = jax.random.split(jax.random.key(7), 20000)
    goals = np.asarray(jax.jit(jax.vmap(lambda k: task.reset(k).info["desired_goal"]))(keys))
    centre = reference["initial_gripper_xpos"]
    low, high = centre - 0.15, centre + 0.15
    assert (goals >= low - 1e-6).all() and (goals <= high + 1e-6).all()
    for i in range(3):
        assert stats.kstest(goals[:, i], stats.uniform(low[i], 0.3).cdf).pvalue > 1e-3
    assert abs(np.corrcoef(goals.T)[0, 1]) < 0.05
    # The reference's own goals (64 resets) lie in the same box.
    assert (reference["goal"] >= low - 1e-9).all() and (reference["goal"] <= high + 1e-9).all()
    # Same key, same goal.
    np.testing.assert_array_equal(np.asarray(task.reset(keys[0]).info["desired_goal"]), goals[0])


def test_static_facts(task, reference, physics):
    """Sizes, action box, goal box, threshold, evaluation grid, broadcasting success/reward."""
    assert task.observation_size == 10 and task.action_size == 4 and task.goal_dim == 3
    np.testing.assert_array_equal(np.asarray(task.action_low), -np.ones(4))
    np.testing.assert_array_equal(np.asarray(task.action_high), np.ones(4))
    assert task.success_threshold == 0.05 and task.episode_length == 50
    assert task.dt == pytest.approx(0.04) and task.backend == physics
    grid = np.asarray(task.eval_goals)
    assert grid.shape == (125, 3)
    assert (grid > np.asarray(task.goal_low)).all() and (grid < np.asarray(task.goal_high)).all()
    for i in range(3):
        assert len(np.unique(np.round(grid[:, i], 6))) == 5
    np.testing.assert_allclose(grid.mean(0), reference["initial_gripper_xpos"], atol=1e-5)
    rng = np.random.default_rng(0)
    ag = rng.uniform(-0.1, 0.1, (7, 5, 3))
    g = rng.uniform(-0.1, 0.1, (5, 3))
    assert task.success(ag, g).shape == (7, 5)
    np.testing.assert_array_equal(
        np.asarray(task.reward(ag, g)),
        reference["compute_reward"](ag, np.broadcast_to(g, ag.shape), {}),
    )
    np.testing.assert_array_equal(
        np.asarray(task.success(ag, g)), np.linalg.norm(ag - g, axis=-1) < 0.05
    )


def test_physics_options():
    """``physics=`` picks the backend; ``impl=`` is MJX's and implies it; bad values raise."""
    from envs.fetch_reach import FetchReachC

    assert isinstance(envs.make("FetchReach-v4", physics="c"), FetchReachC)
    auto = envs.make("FetchReach-v4")  # auto: the C engine on the CPU
    assert auto.backend == ("c" if jax.default_backend() == "cpu" else auto.physics)
    assert auto.backend in ("c", "mjx", "warp")
    with pytest.raises(ValueError, match="physics must be one of"):
        envs.make("FetchReach-v4", physics="gpu")
    with pytest.raises(ValueError, match="impl='jax' is 'mjx' physics; it does not apply to"):
        envs.make("FetchReach-v4", physics="c", impl="jax")
    with pytest.raises(ValueError, match="does not apply to physics='warp'"):
        envs.make("FetchReach-v4", physics="warp", impl="jax")
    with pytest.raises(ValueError, match="impl must be one of"):
        envs.make("FetchReach-v4", impl="cuda")
    with pytest.raises(ValueError, match="impl must be one of"):
        FetchReach(impl="cuda")
    mjx_task = envs.make("FetchReach-v4", impl="jax")  # impl names MJX under auto
    assert mjx_task.backend == "mjx" and mjx_task.impl == "jax"
    explicit = envs.make("FetchReach-v4", physics="mjx")
    assert explicit.backend == "mjx" and explicit.impl == "jax"
    c = FetchReachC()
    assert c.contacts == "all" and c.mj_model.opt.iterations == 100  # the reference's
    assert c.mj_model.opt.ls_iterations == 50
    reduced = FetchReachC(contacts="reduced", iterations=4)
    assert reduced.mj_model.opt.iterations == 4 and reduced.contacts == "reduced"


def test_options():
    """Bad options raise; the other contact modes build (MJX accepts the edited models)."""
    with pytest.raises(ValueError, match="contacts"):
        FetchReach(contacts="mesh")
    with pytest.raises(ValueError, match="iterations"):
        FetchReach(iterations=0)
    for contacts in ("none", "all"):
        model = FetchReach(contacts=contacts).mj_model
        meshes = model.geom_type == int(mujoco.mjtGeom.mjGEOM_MESH)
        assert (model.geom_margin[meshes] == 0).all()
    assert (
        FetchReach(contacts="none").mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    )


def test_gym_adapter_check_env(task, step1):
    """gymnasium's ``check_env`` passes on ``GymAdapter(task)`` (skipped without the adapter)."""
    gym_adapter = pytest.importorskip("envs.gym_adapter")
    from gymnasium.utils.env_checker import check_env

    env = gym_adapter.GymAdapter(task, seed=0)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (10,) and obs.dtype == np.float32
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (10,) and reward in (0.0, -1.0) and not terminated and not truncated
