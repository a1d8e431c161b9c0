"""envs.gym_adapter.GymAdapter: passes gymnasium's env checker, and stepping it replays
MiniGrid itself on an injected board."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import minigrid  # noqa: F401  (registers the MiniGrid ids)
import numpy as np
import pytest
from brax.envs.base import State
from gymnasium.utils.env_checker import check_env

import envs
from envs import gridworld as gw
from envs.gym_adapter import GymAdapter


@pytest.mark.parametrize(
    "name", ["MiniGrid-FourRooms-v0", "MiniGrid-LavaGapS7-v0", "MiniGrid-LavaCrossingS9N1-v0"]
)
def test_check_env_gridworlds(name):
    env = GymAdapter(envs.make(name), seed=0)
    check_env(env, skip_render_check=True)
    assert env.action_space == gym.spaces.Discrete(7)


def test_check_env_fixed_layout_and_render():
    env = GymAdapter(envs.make("MiniGrid-FourRooms-v0", layout="paper"), render_mode="ansi")
    check_env(env)
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, [11, 11, 2])
    text = env.render().splitlines()
    assert len(text) == 19 and text[11][11] == "<" and text[7][2] == "G"
    assert sum(r.count("#") for r in text) == 19 * 19 - 260


def test_adapter_replays_minigrid():
    """Same board (injected through ``options``), same actions: same transitions."""
    name = "MiniGrid-LavaCrossingS9N2-v0"
    ref = gym.make(name).unwrapped
    env = GymAdapter(envs.make(name))
    rng = np.random.default_rng(0)
    for seed in range(5):
        ref.reset(seed=seed)
        obs, _ = env.reset(options={"layout": gw.Layout.from_minigrid(ref)})
        np.testing.assert_array_equal(obs, [*ref.agent_pos, ref.agent_dir])
        for a in rng.choice(7, size=ref.max_steps + 5, p=[0.2, 0.2, 0.52, 0.02, 0.02, 0.02, 0.02]):
            _, r_ref, term_ref, trunc_ref, _ = ref.step(int(a))
            obs, r, term, trunc, info = env.step(int(a))
            np.testing.assert_array_equal(obs, [*ref.agent_pos, ref.agent_dir])
            assert (term, trunc) == (term_ref, trunc_ref)
            assert r == pytest.approx(r_ref, abs=1e-6)
            assert info["step_count"] == ref.step_count


def test_seeding_and_errors():
    env = GymAdapter(envs.make("MiniGrid-FourRooms-v0"), seed=5)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(0)
    first, _ = env.reset()  # the constructor's seed
    again, _ = env.reset(seed=5)
    np.testing.assert_array_equal(first, again)
    boards = {tuple(env.reset()[0]) for _ in range(6)}
    assert len(boards) > 1  # later resets continue the stream
    for bad in (7, -1, 2.5, np.float32(2.0), "2", np.array([2])):
        with pytest.raises(ValueError, match="not in"):
            env.step(bad)
    with pytest.raises(ValueError, match="render_mode"):
        GymAdapter(envs.make("MiniGrid-FourRooms-v0"), render_mode="human")


class ToyReach:
    """A 2-D point that moves by ``0.1·a`` towards a goal: a minimal Brax-style task."""

    observation_size = 4
    action_size = 2
    goal_dim = 2
    action_low = np.array([-1.0, -1.0], np.float32)
    action_high = np.array([1.0, 1.0], np.float32)
    episode_length = 20

    def _state(self, xy, goal, t, reward):
        term = jnp.linalg.norm(xy - goal) < 0.05
        trunc = t >= self.episode_length
        info = {
            "achieved_goal": xy,
            "desired_goal": goal,
            "step_count": t,
            "terminated": term,
            "truncated": trunc,
            "success": term,
        }
        return State(
            pipeline_state=None,
            obs=jnp.concatenate([xy, goal]),
            reward=jnp.asarray(reward, jnp.float32),
            done=(term | trunc).astype(jnp.float32),
            info=info,
        )

    def reset(self, key):
        goal = jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)
        return self._state(jnp.zeros(2), goal, jnp.int32(0), 0.0)

    def step(self, state, action):
        xy = state.info["achieved_goal"] + 0.1 * jnp.clip(action, -1.0, 1.0)
        goal = state.info["desired_goal"]
        return self._state(xy, goal, state.info["step_count"] + 1, -jnp.linalg.norm(xy - goal))


@pytest.mark.parametrize("goal_dict", [False, True])
def test_check_env_continuous(goal_dict):
    env = GymAdapter(ToyReach(), seed=1, goal_dict=goal_dict)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=2)
    flat = obs["observation"] if goal_dict else obs
    assert flat.shape == (4,) and flat.dtype == np.float32
    _, reward, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
    assert isinstance(reward, float) and isinstance(term, bool) and isinstance(trunc, bool)
    assert int(info["step_count"]) == 1 and "success" in info
    for _ in range(ToyReach.episode_length - 1):
        _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
    assert trunc


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.zeros(3, np.float32), r"shape \(2,\)"),
        (np.zeros((1, 2), np.float32), r"shape \(2,\)"),
        (0.5, r"shape \(2,\)"),
        (np.array([np.nan, 0.0]), "finite"),
        (np.array([np.inf, 0.0]), "finite"),
        (np.array(["a", "b"]), "real array"),
    ],
)
def test_continuous_invalid_actions_are_refused(bad, match):
    env = GymAdapter(ToyReach(), seed=0)
    env.reset()
    with pytest.raises(ValueError, match=match):
        env.step(bad)
    _, _, _, _, info = env.step(np.zeros(2, np.float32))  # the state was not touched
    assert int(info["step_count"]) == 1


@pytest.mark.slow
def test_check_env_point_umaze():
    env = GymAdapter(envs.make("PointUMaze-v1"), seed=0)
    check_env(env, skip_render_check=True)
