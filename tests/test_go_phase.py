"""The go phase of the deep IMGEP (``go_phase``): episode lengths and post-exploration steps
against a NumPy reference of Algorithm 1, PE on and off, on the pure-JAX toy tasks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import pe_jax
from pe_jax import imgep_deep
from pe_jax.agents import ddpg
from tests.test_ddpg import _pe_lanes, assert_same_training
from tests.test_ddpg_toy import ToyReach, toy_config

N = 24  # episodes per case
TERM = "ToyReachTermNear-v0"  # terminates at x[0] >= 0.1: within reach of post-exploration
if TERM not in envs.registered():
    envs.register(TERM, "tests.test_ddpg_toy", "make_toy", terminate_at=0.1)


def reference_episode(succ, term, go_limit, n_pe, pe_on, go_phase):
    """``(go_len, length)`` of one episode by Algorithm 1, from ``succ[t]`` (the step ``t``
    ends within the threshold of the goal) and ``term[t]`` (the step ``t`` enters a terminal
    state), both known for the stored steps only.

    ``until_reached``: go until the goal is reached, a terminal state or ``go_limit`` steps;
    ``full_episode``: go for ``go_limit`` steps (or until a terminal state), the goal counted
    as reached if any go step reached it. Then, if the goal was reached, post-explore ``n_pe``
    steps (or until a terminal state), unless the episode is over.
    """
    go_len, reached = go_limit, False
    for t in range(go_limit):
        reached |= bool(succ[t])
        if term[t] or (succ[t] and go_phase == "until_reached"):
            go_len = t + 1
            break
    length = go_len
    if reached and pe_on and not term[go_len - 1]:
        for _ in range(n_pe):
            length += 1
            if term[length - 1]:
                break
    return go_len, length


def _episodes(go_phase, post_explore, task="ToyReach-v0", seed=0):
    """``N`` go + post-exploration episodes of an untrained actor without exploration noise
    (go actions are the actor's, post-exploration actions uniform random), goals spread
    around the start so that some are reached early, some late and some never."""
    cfg = toy_config(
        task=task, go_phase=go_phase, post_explore=post_explore, random_eps=0.0, noise_eps=0.0
    )
    st = imgep_deep._static(cfg)
    agent = imgep_deep.init(cfg, jax.random.key(seed)).agent
    k_goal, k_roll = jax.random.split(jax.random.key(seed + 1))
    radius = jnp.linspace(0.0, 0.8, N)[:, None]
    goals = radius * jax.random.normal(k_goal, (N, 2)) / jnp.sqrt(2.0)
    no, yes = jnp.zeros((), bool), jnp.ones((), bool)

    def roll(k, g):
        return imgep_deep._rollout(cfg, st, agent, k, g, no, yes)

    eps = jax.jit(jax.vmap(roll))(jax.random.split(k_roll, N), goals)
    pi = jax.vmap(
        lambda obs, g: jax.vmap(lambda o: ddpg.act_deterministic(st.spec, agent, o, g, st.box))(
            obs[:-1]
        )
    )(eps.obs, eps.g)
    return cfg, st, jax.tree.map(np.asarray, eps), np.asarray(pi)


# post_explore is a config leaf: its two values share one compiled program per task and
# go phase, compiled once on the one xdist worker of the group.
@pytest.mark.xdist_group("go_phase_episode_lengths")
@pytest.mark.parametrize("task", ["ToyReach-v0", TERM])
@pytest.mark.parametrize("go_phase", ["until_reached", "full_episode"])
@pytest.mark.parametrize("post_explore", [1.0, 0.0])
def test_episode_lengths_and_post_exploration_steps(task, go_phase, post_explore):
    cfg, st, eps, pi = _episodes(go_phase, post_explore, task)
    toy = ToyReach(terminate_at=0.1 if task == TERM else None)
    n_reached = n_full = n_term = 0
    for i in range(N):
        L = int(eps.length[i])
        ag_next = eps.ag[i, 1 : L + 1]
        succ = np.zeros(cfg.slot_len, bool)
        term = np.zeros(cfg.slot_len, bool)
        succ[:L] = np.asarray(toy.success(jnp.asarray(ag_next), jnp.asarray(eps.g[i])))
        if toy.terminate_at is not None:
            term[:L] = ag_next[:, 0] >= toy.terminate_at
        go_len, length = reference_episode(
            succ, term, cfg.go_limit, cfg.n_pe, post_explore > 0, go_phase
        )
        assert L == length, (i, L, length)
        # go steps act with the actor, post-exploration steps uniformly at random
        is_pi = np.all(np.abs(eps.actions[i, :L] - pi[i, :L]) < 1e-5, axis=-1)
        np.testing.assert_array_equal(is_pi, np.arange(L) < go_len, err_msg=str(i))
        assert not np.any(eps.actions[i, L:]) and not np.any(eps.obs[i, L + 1 :])
        n_reached += bool(np.any(succ[:go_len]))
        n_full += go_len == cfg.go_limit
        n_term += bool(np.any(term[:L]))
    # not vacuous: goals reached and not reached, full-length and shorter go phases
    assert 0 < n_reached < N
    if go_phase == "until_reached":
        assert 0 < n_full < N
    elif toy.terminate_at is None:
        assert n_full == N
    if toy.terminate_at is not None and post_explore:
        assert n_term > 0, "no episode terminated"


def test_full_episode_goes_on_after_reaching():
    """The same episodes: where ``until_reached`` stops at the goal, ``full_episode`` keeps
    the actor's go steps up to ``go_limit``, the first steps identical."""
    cfg, _, short, _ = _episodes("until_reached", 1.0)
    _, _, full, _ = _episodes("full_episode", 1.0)
    reached = short.length != cfg.go_limit
    assert np.any(reached)
    for i in np.flatnonzero(reached):
        n = int(short.length[i]) - cfg.n_pe  # go steps of the short episode
        np.testing.assert_array_equal(full.actions[i, :n], short.actions[i, :n])
        assert full.length[i] == cfg.go_limit + cfg.n_pe


def test_go_phase_is_validated_and_defaults_to_until_reached():
    assert toy_config().go_phase == "until_reached"
    assert pe_jax.config("PointUMaze-v1").go_phase == "until_reached"
    with pytest.raises(ValueError, match="'go_phase' must be one of"):
        toy_config(go_phase="whole")


def test_full_episode_training_equals_the_reference_scans():
    """The whole training with ``go_phase="full_episode"``, PE on and off, 2 seeds each: the
    early-stopping loops equal the fixed-length reference scans bitwise; PE off's episodes
    all run ``go_limit`` steps (the reference HER roll-out)."""
    cfgs, keys = _pe_lanes(lambda **kw: toy_config(go_phase="full_episode", **kw))
    length, m = assert_same_training(cfgs, keys)
    go_limit, n_pe = cfgs[0].go_limit, cfgs[0].n_pe
    stored = length[:, 2:]  # the first cycle holds the goal-space initialisation episode
    assert np.all(stored[2:][stored[2:] > 0] == go_limit)  # PE off
    on = stored[:2][stored[:2] > 0]
    assert set(np.unique(on)) <= {go_limit, go_limit + n_pe} and np.any(on == go_limit + n_pe)
