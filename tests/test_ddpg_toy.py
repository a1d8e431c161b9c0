"""A tiny pure-JAX goal-reaching point mass with the continuous-task contract (envs.base),
registered as ``"ToyReach-v0"`` for the DDPG tests, and the trainer tests that run on it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

import envs

TOY = "ToyReach-v0"


class ToyReach:
    """Point mass in [-1, 1]^2: ``x' = clip(x + 0.1 a, -1, 1)``, ``a ∈ [-1, 1]^2``.

    Start ``U(-0.05, 0.05)^2``; goal uniform in the box; success ``|x - g| < 0.1``;
    observation ``x``; achieved goal ``x``; never terminates.
    """

    observation_size = 2
    action_size = 2
    goal_dim = 2
    success_threshold = 0.1

    def __init__(self, episode_length: int = 20, terminate_at: float | None = None):
        self.episode_length = episode_length
        self.terminate_at = terminate_at  # terminate when x[0] >= this (tests)
        self.action_low = jnp.array([-1.0, -1.0])
        self.action_high = jnp.array([1.0, 1.0])
        self.goal_low = jnp.array([-1.0, -1.0])
        self.goal_high = jnp.array([1.0, 1.0])
        g = jnp.array([-0.6, 0.0, 0.6])
        self.eval_goals = jnp.stack(jnp.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)

    def success(self, ag, g):
        return jnp.linalg.norm(ag - g, axis=-1) < self.success_threshold

    def _state(self, x, g, t):
        term = jnp.zeros((), bool) if self.terminate_at is None else x[0] >= self.terminate_at
        info = {
            "achieved_goal": x,
            "desired_goal": g,
            "step_count": t,
            "terminated": term,
            "truncated": t >= self.episode_length,
            "success": self.success(x, g),
        }
        r = self.success(x, g).astype(jnp.float32) - 1.0
        done = (term | info["truncated"]).astype(jnp.float32)
        return State(pipeline_state=None, obs=x, reward=r, done=done, metrics={}, info=info)

    def reset(self, key):
        k1, k2 = jax.random.split(key)
        x = jax.random.uniform(k1, (2,), minval=-0.05, maxval=0.05)
        g = jax.random.uniform(k2, (2,), minval=-1.0, maxval=1.0)
        return self._state(x, g, jnp.zeros((), jnp.int32))

    def step(self, state, action):
        x = jnp.clip(state.obs + 0.1 * jnp.clip(action, -1, 1), -1.0, 1.0)
        return self._state(x, state.info["desired_goal"], state.info["step_count"] + 1)


def make_toy(**opts):
    """Factory for the registry."""
    return ToyReach(**opts)


if TOY not in envs.registered():
    envs.register(TOY, "tests.test_ddpg_toy", "make_toy")
    envs.register("ToyReachTerm-v0", "tests.test_ddpg_toy", "make_toy", terminate_at=0.3)


def toy_config(**overrides):
    """A small DeepConfig on the toy task (fast to compile)."""
    from pe_jax.config_deep import DeepConfig

    task = overrides.pop("task", TOY)
    base = dict(
        total_steps=400,
        eval_every=200,
        go_limit=20,
        n_pe=10,
        n_bins=10,
        batch_size=32,
        hidden=(32, 32),
        n_batches=4,
        tau=0.5,
        random_eps=0.3,
        noise_eps=0.2,
    )
    base.update(overrides)
    return DeepConfig.for_task(task, **base)


# --- trainer tests on the toy task ------------------------------------------------------


def _run(cfg, key):
    import pe_jax

    return jax.jit(pe_jax.train)(cfg, key)


def test_config_validation():
    from pe_jax.config_deep import DeepConfig

    with pytest.raises(ValueError, match="gamma"):
        toy_config(gamma=1.0)
    with pytest.raises(ValueError, match="random_eps"):
        toy_config(random_eps=1.5)
    with pytest.raises(ValueError, match="pe_rule"):
        toy_config(pe_rule="sometimes")
    with pytest.raises(ValueError, match="task"):
        DeepConfig.for_task("NoSuchTask-v0")
    cfg = toy_config()
    assert cfg.num_evals == 2 and cfg.slot_len == 30


@pytest.mark.parametrize("field", ["imgep", "eval_goal_set"])
@pytest.mark.parametrize("bad", [1, "yes", None])
def test_bool_fields_refuse_non_bools(field, bad):
    # the message names the field and shows the value that was given for it
    with pytest.raises(ValueError, match=rf"'{field}' must be a bool, got {bad!r}"):
        toy_config(**{field: bad})
    assert getattr(toy_config(**{field: False}), field) is False


@pytest.mark.parametrize("field", ["lr_actor", "lr_critic", "action_l2", "noise_eps"])
def test_infinite_scales_are_refused(field):
    # an infinite step size / L2 weight / noise scale turns the first update or action into
    # inf / NaN; the config refuses it (naming the field) before anything is compiled
    with pytest.raises(ValueError, match=rf"'{field}' must lie in \[0.0, inf\)"):
        toy_config(**{field: float("inf")})
    assert getattr(toy_config(**{field: 1e3}), field) == 1e3


def test_train_metrics_and_budget():
    cfg = toy_config()
    state, m = _run(cfg, jax.random.key(1))
    assert m["env_steps"].shape == (2,)
    steps = np.asarray(m["env_steps"])
    assert steps[0] >= 200 and steps[1] >= 400
    # a cycle never exceeds n_rollouts * slot_len steps past the evaluation point
    assert steps[0] < 200 + 2 * cfg.slot_len
    # env_steps equals the sum of stored episode lengths (buffer never wrapped here)
    assert int(jnp.sum(state.buffer.data.length)) == steps[-1]
    # every stored state (start included) was counted in a bin
    n_eps = int(jnp.sum(state.buffer.data.length > 0))
    assert int(jnp.sum(m["visit_counts"])) == steps[-1] + n_eps
    assert m["visit_counts"].shape == (10, 10)
    for k in ("success", "task_success", "entropy", "actor_loss", "critic_loss"):
        assert np.all(np.isfinite(np.asarray(m[k]))), k
    assert not np.any(np.asarray(m["nonfinite"]))
    assert np.all(np.asarray(m["coverage"]) >= 1)


def test_post_explore_phase_lengths():
    """With PE on, an episode that reached its goal has go + n_pe steps; with PE off, go only."""
    cfg_on = toy_config(post_explore=1.0)
    cfg_off = toy_config(post_explore=0.0)
    s_on, _ = _run(cfg_on, jax.random.key(3))
    s_off, _ = _run(cfg_off, jax.random.key(3))
    from pe_jax import imgep_deep

    task = imgep_deep._task(TOY)
    for s, pe in ((s_on, True), (s_off, False)):
        d = s.buffer.data
        n = int(s.buffer.size)
        L = np.asarray(d.length[:n])
        ag = np.asarray(d.ag[:n])
        g = np.asarray(d.g[:n])
        for e in range(2, n):  # slot 0: goal-space initialisation episode; 1: empty
            hits = np.asarray(task.success(jnp.asarray(ag[e, 1:]), jnp.asarray(g[e])))
            first = np.argmax(hits[: cfg_on.go_limit]) if hits[: cfg_on.go_limit].any() else None
            if first is None:
                assert L[e] == cfg_on.go_limit
            else:
                assert L[e] == first + 1 + (cfg_on.n_pe if pe else 0)
        assert L[0] == cfg_on.go_limit and L[1] == 0


def test_termination_ends_episode():
    """A terminal state ends the episode: the valid length stops at the first terminal step."""
    from pe_jax import imgep_deep

    cfg = toy_config(task="ToyReachTerm-v0", imgep=False, random_eps=1.0)
    st = imgep_deep._static(cfg)
    agent = imgep_deep.init(cfg, jax.random.key(0)).agent
    roll = jax.jit(
        jax.vmap(
            lambda k: imgep_deep._rollout(
                cfg, st, agent, k, jnp.zeros((2,)), jnp.ones((), bool), jnp.ones((), bool)
            )
        )
    )
    eps = roll(jax.random.split(jax.random.key(1), 64))
    n_term = 0
    for e in range(64):
        L = int(eps.length[e])
        xs = np.asarray(eps.ag[e, : L + 1, 0])
        assert not np.any(xs[1:L] >= 0.3)  # no terminal state before the last valid step
        assert L == cfg.go_limit or xs[L] >= 0.3
        n_term += L < cfg.go_limit
    assert n_term > 0


def test_determinism_and_seeds_differ():
    cfg = toy_config()
    _, m1 = _run(cfg, jax.random.key(7))
    _, m2 = _run(cfg, jax.random.key(7))
    _, m3 = _run(cfg, jax.random.key(8))
    for k in m1:
        np.testing.assert_array_equal(np.asarray(m1[k]), np.asarray(m2[k]))
    assert not np.array_equal(np.asarray(m1["visit_counts"]), np.asarray(m3["visit_counts"]))
    assert not np.array_equal(np.asarray(m1["critic_loss"]), np.asarray(m3["critic_loss"]))


def test_vmap_equals_loop():
    import pe_jax

    cfg = toy_config()
    keys = jax.random.split(jax.random.key(11), 2)
    _, mv = jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))(cfg, keys)
    for i in range(2):
        _, mi = _run(cfg, keys[i])
        for k in ("env_steps", "coverage", "visit_counts", "nonfinite"):
            np.testing.assert_array_equal(np.asarray(mv[k][i]), np.asarray(mi[k]), err_msg=k)
        for k in ("critic_loss", "actor_loss", "entropy", "success", "task_success"):
            np.testing.assert_allclose(
                np.asarray(mv[k][i]), np.asarray(mi[k]), rtol=1e-4, atol=1e-5, err_msg=k
            )


def test_chunked_equals_unchunked():
    import pe_jax

    cfg = toy_config()
    tr = pe_jax.trainer(cfg)
    key = jax.random.key(5)
    _, full = jax.jit(pe_jax.train)(cfg, key)
    state = jax.jit(tr.init)(cfg, key)
    run = jax.jit(tr.run_evals, static_argnums=2)
    state, m1 = run(cfg, state, 1)
    state, m2 = run(cfg, state, 1)
    fin = tr.final_metrics(cfg, state)
    for k in m1:
        np.testing.assert_array_equal(
            np.concatenate([np.asarray(m1[k]), np.asarray(m2[k])]), np.asarray(full[k]), err_msg=k
        )
    np.testing.assert_array_equal(np.asarray(fin["visit_counts"]), np.asarray(full["visit_counts"]))


def test_compiles_once_across_post_explore():
    import pe_jax

    f = jax.jit(pe_jax.train)
    key = jax.random.key(0)
    _, m_on = f(toy_config(post_explore=1.0), key)
    n = f._cache_size()
    _, m_off = f(toy_config(post_explore=0.0, tau=0.0, noise_eps=0.1), key)
    assert f._cache_size() == n  # PE off is the same compiled program
    assert not np.array_equal(np.asarray(m_on["visit_counts"]), np.asarray(m_off["visit_counts"]))


@pytest.mark.slow
def test_plain_ddpg_her_learns_toy():
    """imgep=False on the toy task: the agent learns to reach its goals (2 seeds).

    Measured: eval-set success 1.0 / 1.0 and task success 0.7 / 0.8 at 6000 steps.
    """
    import pe_jax

    cfg = toy_config(
        imgep=False,
        total_steps=6000,
        eval_every=1000,
        batch_size=256,
        n_batches=40,
        hidden=(64, 64),
        random_eps=0.3,
        noise_eps=0.2,
    )
    keys = jax.random.split(jax.random.key(0), 2)
    _, m = jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))(cfg, keys)
    assert float(np.mean(m["success"][:, -1])) >= 0.9, m["success"]
    assert float(np.mean(m["task_success"][:, -1])) >= 0.6, m["task_success"]
    assert float(np.mean(m["success"][:, 0])) <= 0.5  # it was learnt, not given
