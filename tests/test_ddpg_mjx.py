"""DDPG + HER on the MJX tasks FetchReach and PointUMaze (slow tier: MJX is slow on a CPU)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import pe_jax

pytestmark = pytest.mark.slow


def test_fetch_reach_imgep_smoke():
    """The IMGEP arm (PE on) runs on FetchReach: metrics finite, bins visited, budget kept."""
    cfg = pe_jax.config(
        "FetchReach-v4", total_steps=600, eval_every=300, hidden=(32, 32), n_batches=4
    )
    state, m = jax.jit(pe_jax.train)(cfg, jax.random.key(0))
    assert np.asarray(m["env_steps"])[-1] >= 600
    assert m["visit_counts"].shape == (20, 20, 20)
    assert int(np.asarray(m["coverage"])[-1]) > 1
    for k in ("success", "task_success", "entropy", "actor_loss", "critic_loss"):
        assert np.all(np.isfinite(np.asarray(m[k]))), k
    assert not np.any(np.asarray(m["nonfinite"]))
    lengths = np.asarray(state.buffer.data.length[: int(state.buffer.size)])
    assert lengths[0] == cfg.go_limit and lengths[1] == 0  # goal-space initialisation cycle
    assert lengths.max() <= cfg.slot_len


def test_plain_ddpg_her_fetch_reach_learns():
    """Reference check: plain DDPG + HER (imgep=False) with the reference's own settings
    (batch 256, exploration random_eps 0.3 and noise_eps 0.2, schedule 10 cycles x 2
    episodes x 40 updates per 1000-step epoch) reaches >= 0.9 task success within 5k env
    steps and >= 0.95 by 10k, averaged over 3 seeds (the reference reaches 0.9 after its
    first 1000-step epoch with these settings). The paper's Table 5 exploration (0.01/0.01)
    is meant for the IMGEP arms; plain DDPG with it explores less and learns later (measured:
    mean 0.87 at 4k, 0.98 at 6k)."""
    cfg = pe_jax.config(
        "FetchReach-v4",
        imgep=False,
        total_steps=10_000,
        eval_every=1_000,
        batch_size=256,
        random_eps=0.3,
        noise_eps=0.2,
        eval_goal_set=False,
        n_test_rollouts=20,
    )
    keys = jax.random.split(jax.random.key(0), 3)
    _, m = jax.jit(jax.vmap(pe_jax.train, in_axes=(None, 0)))(cfg, keys)
    ts = np.asarray(m["task_success"]).mean(0)  # (10,) mean over seeds per epoch
    print("task success per epoch, mean of 3 seeds:", np.round(ts, 3))
    assert not np.any(np.asarray(m["nonfinite"]))
    assert ts[:5].max() >= 0.9, ts
    assert ts[-1] >= 0.95, ts


def test_point_umaze_imgep_smoke():
    """IMGEP with PE on PointUMaze (small budget): metrics finite, 100 x 100 bins counted."""
    cfg = pe_jax.config(
        "PointUMaze-v1", total_steps=1_000, eval_every=500, hidden=(32, 32), n_batches=4
    )
    state, m = jax.jit(pe_jax.train)(cfg, jax.random.key(0))
    assert np.asarray(m["env_steps"])[-1] >= 1_000
    assert m["visit_counts"].shape == (100, 100)
    assert int(np.asarray(m["coverage"])[-1]) > 1
    for k in ("success", "task_success", "entropy", "actor_loss", "critic_loss"):
        assert np.all(np.isfinite(np.asarray(m[k]))), k
    assert not np.any(np.asarray(m["nonfinite"]))
    # every stored state is inside the goal box's bins (xy in [-2, 10])
    assert int(np.asarray(m["visit_counts"]).sum()) == int(np.asarray(m["env_steps"])[-1]) + int(
        (np.asarray(state.buffer.data.length) > 0).sum()
    )


@pytest.mark.parametrize(
    "task, spread", [("FetchReach-v4", 0.08), ("PointUMaze-v1", 1.5)], ids=["fetch", "umaze"]
)
def test_early_stop_rollout_mjx(task, spread):
    """Early-stopping rollouts vs the reference fixed-length scan on an MJX task, PE on and
    off x 2 seeds, vmapped: same first actions, same lengths, states equal up to the drift
    that XLA's rounding of the MJX step gives in another program (measured as the
    reference's own difference between a 4-wide and a 2-wide vmap of the same lanes); the
    unwritten tail zero. (On the toy task the two are bitwise equal: tests/test_ddpg.py.)"""
    import jax.numpy as jnp

    from pe_jax import imgep_deep

    cfg = pe_jax.config(task, hidden=(32, 32))
    st = imgep_deep._static(cfg)
    agent = jax.vmap(lambda k: imgep_deep.init(cfg, k).agent)(
        jax.random.split(jax.random.key(0), 4)
    )
    ag0 = st.task.reset(jax.random.key(1)).info["achieved_goal"]
    goals = (
        ag0 + jax.random.uniform(jax.random.key(2), (4, ag0.shape[0]), minval=-1, maxval=1) * spread
    )
    pe = jnp.asarray([1.0, 1.0, 0.0, 0.0])
    keys = jax.random.split(jax.random.key(3), 4)

    def roll(c, a, k, g, p):
        c = c.replace(post_explore=p)
        return imgep_deep._rollout(c, st, a, k, g, jnp.zeros((), bool), jnp.ones((), bool))

    args = (agent, keys, goals, pe)
    f = jax.jit(jax.vmap(roll, in_axes=(None, 0, 0, 0, 0)))
    new = f(cfg.replace(early_stop=True), *args)
    ref_cfg = cfg.replace(early_stop=False)
    ref = f(ref_cfg, *args)
    ref2 = f(ref_cfg, *jax.tree.map(lambda x: x[:2], args))
    L = np.asarray(ref.length)
    np.testing.assert_array_equal(np.asarray(new.length), L)
    print(task, "lengths", L)
    assert L.min() < cfg.go_limit  # some episodes end early (goal reached, PE or not)
    np.testing.assert_array_equal(np.asarray(new.actions)[:, 0], np.asarray(ref.actions)[:, 0])
    drift = np.abs(np.asarray(ref2.obs) - np.asarray(ref.obs)[:2]).max()
    ok = np.arange(cfg.slot_len + 1)[None, :] <= L[:, None]
    diff = np.abs(np.asarray(new.obs) - np.asarray(ref.obs))
    print(
        task, "reference drift across vmap widths", drift, "early-stop vs reference", diff[ok].max()
    )
    assert diff[ok].max() <= max(10 * drift, 1e-5)
    assert not np.any(np.asarray(new.obs)[~ok])


def test_early_stop_matches_reference_point_umaze():
    """On PointUMaze XLA computes the MJX step to the same floats in both loop structures, so
    the early-stopping rollout and evaluation give bitwise the reference's metrics and final
    state (replay slots on their valid part), PE on and off x 2 seeds vmapped, task defaults
    with small networks and few updates."""
    from tests.test_ddpg import _pe_lanes, assert_same_training

    def make(**kw):
        return pe_jax.config(
            "PointUMaze-v1",
            total_steps=1_000,
            eval_every=500,
            hidden=(32, 32),
            n_batches=4,
            n_test_rollouts=4,
            **kw,
        )

    cfgs, keys = _pe_lanes(make)
    length, m = assert_same_training(cfgs, keys)
    real = length[:, 2:][length[:, 2:] > 0]
    print("PointUMaze stored lengths", np.bincount(real, minlength=cfgs[0].slot_len + 1))
    assert real.min() < cfgs[0].go_limit  # some episodes ended early
