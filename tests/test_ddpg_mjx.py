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
    "task, overrides",
    [
        ("FetchReach-v4", dict(total_steps=600, eval_every=300)),
        ("PointUMaze-v1", dict(total_steps=1_000, eval_every=500)),
    ],
)
def test_early_stop_matches_reference_mjx(task, overrides):
    """The early-stopping rollout and evaluation loops give bitwise the reference scans'
    metrics and final state (replay slots on their valid part), PE on and off x 2 seeds
    vmapped, with the task's defaults (small networks and few updates)."""
    from tests.test_ddpg import _pe_lanes, assert_same_training

    def make(**kw):
        return pe_jax.config(
            task, hidden=(32, 32), n_batches=4, n_test_rollouts=4, **overrides, **kw
        )

    cfgs, keys = _pe_lanes(make)
    length, m = assert_same_training(cfgs, keys)
    cfg = cfgs[0]
    print(task, "stored lengths", np.bincount(length[:, 2:].ravel(), minlength=cfg.slot_len + 1))
    real = length[:, 2:][length[:, 2:] > 0]
    assert real.min() < cfg.go_limit  # some episodes ended early
