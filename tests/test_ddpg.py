"""DDPG pieces against NumPy references, and a one-step goal bandit with a known value."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pe_jax import replay
from pe_jax.agents import ddpg
from tests.test_ddpg_toy import toy_config


class NpNormalizer:
    """NumPy port of the reference ``normalizer`` (eps 0.01, count starting at 1)."""

    def __init__(self, size, eps=1e-2, clip_range=5.0):
        self.eps, self.clip = eps, clip_range
        self.total_sum = np.zeros(size, np.float32)
        self.total_sumsq = np.zeros(size, np.float32)
        self.total_count = np.ones(1, np.float32)
        self.mean = np.zeros(size, np.float32)
        self.std = np.ones(size, np.float32)

    def update(self, v):
        v = v.reshape(-1, self.total_sum.shape[0])
        self.total_sum += v.sum(0)
        self.total_sumsq += (v**2).sum(0)
        self.total_count[0] += v.shape[0]
        self.mean = self.total_sum / self.total_count
        self.std = np.sqrt(
            np.maximum(np.square(self.eps), self.total_sumsq / self.total_count - self.mean**2)
        )

    def normalize(self, v):
        return np.clip((v - self.mean) / self.std, -self.clip, self.clip)


def test_normaliser_matches_reference():
    rng = np.random.default_rng(0)
    ref = NpNormalizer(4)
    norm = ddpg.normaliser_init(4)
    x0 = rng.normal(size=(20, 4)).astype(np.float32) * 20
    np.testing.assert_allclose(
        np.asarray(ddpg.normalise(norm, jnp.asarray(x0), 0.01, 5.0)), ref.normalize(x0)
    )  # initial statistics: mean 0, std 1
    for i in range(5):
        v = rng.normal(size=(30, 4)) * [1.0, 0.001, 10.0, 3.0] + [i, 0.0, -i, 2 * i]
        v = v.astype(np.float32)
        ref.update(v)
        norm = ddpg.normaliser_update(norm, jnp.asarray(v))
        x = rng.normal(size=(20, 4)).astype(np.float32) * 20
        np.testing.assert_allclose(
            np.asarray(ddpg.normalise(norm, jnp.asarray(x), 0.01, 5.0)),
            ref.normalize(x),
            rtol=1e-4,
            atol=1e-4,
        )
    mean, std = ddpg.normaliser_stats(norm, 0.01)
    np.testing.assert_allclose(np.asarray(mean), ref.mean, rtol=1e-5)
    assert float(std[1]) == np.float32(0.01)  # tiny-variance column hits the eps floor


def _np_mlp(params, x):
    p = params["params"]
    layers = sorted(p, key=lambda k: int(k.split("_")[1]))
    for i, name in enumerate(layers):
        x = x @ np.asarray(p[name]["kernel"], np.float64) + np.asarray(p[name]["bias"])
        if i < len(layers) - 1:
            x = np.maximum(x, 0)
    return x


def _setup(seed=0, B=64):
    spec = ddpg.make_spec((32, 16), obs_dim=3, goal_dim=2, action_dim=2)
    box = ddpg.action_box(np.asarray([-1.0, -0.25]), np.asarray([1.0, 0.25]))
    state = ddpg.init(spec, jax.random.key(seed))
    # distinct targets so the test sees which network is used where
    state = state._replace(
        actor_target=ddpg.init(spec, jax.random.key(seed + 1)).actor,
        critic_target=ddpg.init(spec, jax.random.key(seed + 2)).critic,
    )
    rng = np.random.default_rng(seed)
    batch = ddpg.Batch(
        x_tm1=jnp.asarray(rng.normal(size=(B, 5)), jnp.float32),
        a_tm1=jnp.asarray(rng.uniform(-1, 1, (B, 2)) * [1, 0.25], jnp.float32),
        r_t=jnp.asarray(-1.0 * (rng.uniform(size=B) < 0.7), jnp.float32),
        x_t=jnp.asarray(rng.normal(size=(B, 5)), jnp.float32),
    )
    return spec, box, state, batch


def test_losses_match_numpy():
    spec, box, state, b = _setup()
    gamma, l2 = 0.98, 1.0
    c, m = np.asarray(box.centre), np.asarray(box.scale)
    x, a, r, x2 = (np.asarray(v, np.float64) for v in b)

    def np_actor(params, x):
        return c + m * np.tanh(_np_mlp(params, x))

    def np_critic(params, x, a):
        return _np_mlp(params, np.concatenate([x, (a - c) / m], -1))[:, 0]

    q_next = np_critic(state.critic_target, x2, np_actor(state.actor_target, x2))
    y = np.clip(r + gamma * q_next, -1 / (1 - gamma), 0)
    ref_critic = np.mean((y - np_critic(state.critic, x, a)) ** 2)
    pi = np_actor(state.actor, x)
    ref_actor = -np.mean(np_critic(state.critic, x, pi)) + l2 * np.mean(((pi - c) / m) ** 2)

    y_j = ddpg.critic_target(spec, state, b, gamma, box)
    np.testing.assert_allclose(np.asarray(y_j), y, rtol=1e-4, atol=1e-5)
    lc = ddpg.critic_loss(state.critic, spec, b, y_j, box)
    la = ddpg.actor_loss(state.actor, state.critic, spec, b, l2, box)
    np.testing.assert_allclose(float(lc), ref_critic, rtol=1e-4)
    np.testing.assert_allclose(float(la), ref_actor, rtol=1e-4)
    # the update returns the losses at the pre-update parameters and changes both networks
    new, la2, lc2 = ddpg.update(
        spec, state, b, gamma=gamma, action_l2=l2, lr_actor=1e-3, lr_critic=1e-3, box=box
    )
    np.testing.assert_allclose([float(la2), float(lc2)], [ref_actor, ref_critic], rtol=1e-4)
    # first Adam step moves every parameter by ~lr (|m_hat / sqrt(v_hat)| = 1)
    step = jax.tree.map(lambda p, q: jnp.abs(p - q), new.critic, state.critic)
    assert np.allclose(np.asarray(step["params"]["Dense_0"]["kernel"]).max(), 1e-3, rtol=1e-2)
    # targets untouched by the gradient step, averaged by soft update
    assert new.critic_target is state.critic_target
    soft = ddpg.soft_update_targets(new, 0.95)
    k = "Dense_1"
    np.testing.assert_allclose(
        np.asarray(soft.actor_target["params"][k]["kernel"]),
        0.95 * np.asarray(state.actor_target["params"][k]["kernel"])
        + 0.05 * np.asarray(new.actor["params"][k]["kernel"]),
        rtol=1e-6,
    )


def test_torch_like_init_and_actor_range():
    spec, box, state, b = _setup()
    w = np.asarray(state.actor["params"]["Dense_0"]["kernel"])
    bias = np.asarray(state.actor["params"]["Dense_0"]["bias"])
    bound = 1 / np.sqrt(5)
    assert np.abs(w).max() <= bound and np.abs(w).max() > 0.8 * bound
    assert np.abs(bias).max() <= bound and np.abs(bias).max() > 0.5 * bound
    a = ddpg.actor_apply(spec.actor_net, state.actor, b.x_tm1 * 100, box)
    assert np.all(np.abs(np.asarray(a)) <= np.asarray(box.high) + 1e-6)


def test_explore_action_statistics():
    box = ddpg.action_box(np.asarray([-1.0, -0.25]), np.asarray([1.0, 0.25]))
    pi = jnp.zeros((100_000, 2))
    a = np.asarray(ddpg.explore_action(jax.random.key(0), pi, box, 0.1, 0.3))
    # 30% uniform on the box: |a0| > 0.5 only from those (noise std 0.1)
    assert abs(np.mean(np.abs(a[:, 0]) > 0.5) - 0.3 * 0.5) < 0.01
    core = a[np.abs(a[:, 0]) < 0.02]  # mostly Gaussian rows
    assert np.all(np.abs(a) <= [1.0, 0.25])
    assert 0.015 < np.std(a[np.abs(a[:, 1]) < 0.05, 1]) < 0.03  # noise std 0.1 * 0.25
    assert len(core) > 0


def test_one_step_goal_bandit_learns_known_value():
    """Every transition: goal A is reached (r = 0), goal B never (r = -1). With no relabelling
    and a constant next state, Q(A) = 0 and Q(B) = -1 / (1 - gamma)."""
    gamma = 0.5
    gA, gB = np.asarray([0.5, 0.5], np.float32), np.asarray([-0.5, -0.5], np.float32)
    n = 64
    goals = np.where((np.arange(n) % 2 == 0)[:, None], gA, gB)
    data = replay.Episodes(
        obs=np.zeros((n, 2, 1), np.float32),
        ag=np.broadcast_to(gA, (n, 2, 2)).copy(),
        g=goals,
        actions=np.random.default_rng(0).uniform(-1, 1, (n, 1, 1)).astype(np.float32),
        length=np.ones((n,), np.int32),
    )
    spec = ddpg.make_spec((32, 32), obs_dim=1, goal_dim=2, action_dim=1)
    box = ddpg.action_box(np.asarray([-1.0]), np.asarray([1.0]))

    def success(ag, g):
        return jnp.linalg.norm(ag - g, axis=-1) < 0.1

    def train(key):
        state = ddpg.init(spec, key)
        state = ddpg.update_normalisers(spec, state, jnp.zeros((n, 1)), jnp.asarray(goals))

        def cycle(state, k):
            def step(state, k):
                tr = replay.sample_her_transitions(k, data, 64, 0.0, success)
                batch = ddpg.make_batch(spec, state, tr)
                state, _, _ = ddpg.update(
                    spec,
                    state,
                    batch,
                    gamma=gamma,
                    action_l2=1.0,
                    lr_actor=1e-3,
                    lr_critic=1e-3,
                    box=box,
                )
                return state, None

            state, _ = jax.lax.scan(step, state, jax.random.split(k, 10))
            return ddpg.soft_update_targets(state, 0.8), None

        state, _ = jax.lax.scan(cycle, state, jax.random.split(key, 150))
        x = ddpg.preprocess(spec, state, jnp.zeros((2, 1)), jnp.stack([gA, gB]))
        a = jnp.asarray([[0.7], [-0.3]])
        return ddpg.critic_apply(spec.critic_net, state.critic, x, a, box)

    q = np.asarray(jax.jit(train)(jax.random.key(0)))
    np.testing.assert_allclose(q, [0.0, -1.0 / (1.0 - gamma)], atol=0.1)


# --- early-stopping rollout / evaluation against the reference fixed-length scans ---------


def _stack_configs(cfgs):
    """One config whose array leaves are stacked over ``cfgs`` (static fields equal)."""
    return jax.tree.map(lambda *v: jnp.stack([jnp.asarray(x) for x in v]), *cfgs)


def _train_lanes(cfgs, keys):
    """``pe_jax.train`` vmapped over (config, key) lanes, freshly traced."""
    import pe_jax

    cfg = _stack_configs(cfgs)
    return jax.jit(jax.vmap(lambda c, k: pe_jax.train(c, k)))(cfg, keys)


def assert_same_training(cfgs, keys):
    """Early-stopping loops vs the reference scans, vmapped over ``len(keys)`` lanes: metrics
    and final state bitwise equal; the replay slots equal on their valid part (states ``t <=
    length``, actions ``t < length``) and zero after it (the reference keeps discarded steps
    there, which nothing reads). Returns the stored lengths ``(lanes, E)`` and the metrics."""
    new_state, new_m = _train_lanes([c.replace(early_stop=True) for c in cfgs], keys)
    ref_state, ref_m = _train_lanes([c.replace(early_stop=False) for c in cfgs], keys)
    assert new_m.keys() == ref_m.keys()
    for k in ref_m:
        np.testing.assert_array_equal(np.asarray(new_m[k]), np.asarray(ref_m[k]), err_msg=k)
    nd, rd = new_state.buffer.data, ref_state.buffer.data
    rest_new = new_state.replace(
        buffer=new_state.buffer._replace(data=nd._replace(obs=None, ag=None, actions=None))
    )
    rest_ref = ref_state.replace(
        buffer=ref_state.buffer._replace(data=rd._replace(obs=None, ag=None, actions=None))
    )
    leaves_new, tree_new = jax.tree.flatten(rest_new)
    leaves_ref, tree_ref = jax.tree.flatten(rest_ref)
    assert tree_new == tree_ref
    for a, b in zip(leaves_new, leaves_ref, strict=True):
        if jnp.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    length = np.asarray(nd.length)  # (lanes, E)
    T = nd.actions.shape[2]
    state_ok = np.arange(T + 1)[None, None, :] <= length[..., None]
    act_ok = np.arange(T)[None, None, :] < length[..., None]
    for name, ok in (("obs", state_ok), ("ag", state_ok), ("actions", act_ok)):
        a, b = np.asarray(getattr(nd, name)), np.asarray(getattr(rd, name))
        np.testing.assert_array_equal(a[ok], b[ok], err_msg=name)
        assert not np.any(a[~ok]), name  # the unwritten tail stays zero
    return length, new_m


def _pe_lanes(make_cfg, seed=0):
    """Configs and keys of 4 lanes: (PE on, PE off) x 2 seeds."""
    cfgs = [make_cfg(post_explore=pe) for pe in (1.0, 0.0) for _ in range(2)]
    keys = jax.random.split(jax.random.key(seed), 2)
    return cfgs, jnp.concatenate([keys, keys])


def test_early_stop_matches_reference_toy_imgep():
    """IMGEP, PE on and off, 2 seeds each, on the toy task (episodes end at the goal)."""
    cfgs, keys = _pe_lanes(toy_config)
    length, _ = assert_same_training(cfgs, keys)
    cfg = cfgs[0]
    real = length[:, 2:][length[:, 2:] > 0]
    assert real.min() < cfg.go_limit  # some episodes ended early: the test is not vacuous
    assert np.any(length[:2] > cfg.go_limit) and np.all(length[2:] <= cfg.go_limit)


def test_early_stop_matches_reference_toy_variants():
    """Terminating task, an adaptive PE rule and the 'any' evaluation rule (whose loop stops
    at the first hit), PE on and off, 2 seeds each."""
    cfgs, keys = _pe_lanes(
        lambda **kw: toy_config(
            task="ToyReachTerm-v0", eval_success="any", pe_rule="quantile", **kw
        ),
        seed=1,
    )
    _, m = assert_same_training(cfgs, keys)
    assert np.any(np.asarray(m["success"]) > 0)  # some evaluation episodes stopped early


@pytest.mark.slow
def test_early_stop_matches_reference_toy_plain():
    """Plain DDPG + HER (full-length episodes unless the task terminates)."""
    cfgs, keys = _pe_lanes(
        lambda **kw: toy_config(task="ToyReachTerm-v0", imgep=False, **kw), seed=3
    )
    assert_same_training(cfgs, keys)
