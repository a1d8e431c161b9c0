"""Builds the parity states of ``tests/data``: reference states where contacts matter.

The random episodes of the parity tests rarely sample the states where the physics backends
part: FetchReach with the fingers on the table or the upper arm against the head, PointUMaze
at a wall corner where the manual collision has to choose between the bounce and staying put.
This module finds such states by stepping the references, and stores them small:

* ``fetch_reach_contacts.npz``: states of the real gymnasium-robotics ``FetchReach-v4``
  (``qpos``, ``qvel``, ``warm`` = ``qacc_warmstart``, ``goal``, float64), the action taken
  there (float32 values, stored as float64), the reference's next ``obs`` and ``next_qpos``,
  and ``kind`` (``"table"``: a finger touches the table; ``"self"``: an arm-body contact).
* ``point_umaze_corners.npz``: states of ``benchmarks.reference_loops.reference_step``
  (MuJoCo C, float64) where the manual collision fires near a corner, the action, and the
  reference's next ``qpos``/``qvel``; ``flip`` marks the states where the MJX port's physics
  step makes the other bounce-or-stay choice (found by stepping MJX beside the reference).

Run ``python -m tests.parity_states`` to rebuild both files (minutes on a CPU), or
``python -m tests.parity_states fetch`` / ``umaze`` to rebuild one. The PointUMaze states
depend on the model: they are those of the default ``maze_xml()`` (the reference's robot
``solimp``, see :data:`envs.point_umaze.GEOM_SOLIMP`).
"""

from __future__ import annotations

import pathlib

import numpy as np

DATA = pathlib.Path(__file__).parent / "data"
FETCH_FILE = DATA / "fetch_reach_contacts.npz"
UMAZE_FILE = DATA / "point_umaze_corners.npz"


def fetch_reach_contact_states(n_table: int = 8, n_self: int = 4, seed: int = 7) -> dict:
    """Step the reference with random actions until enough contact states are found."""
    import gymnasium as gym
    import gymnasium_robotics
    import pytest

    from tests.test_fetch_reach import _contact_kinds, _patch_reference

    gym.register_envs(gymnasium_robotics)
    rec = {k: [] for k in ("qpos", "qvel", "warm", "goal", "action", "obs", "next_qpos", "kind")}
    rng = np.random.default_rng(seed)
    with pytest.MonkeyPatch.context() as mp:
        _patch_reference(mp)
        env = gym.make("FetchReach-v4")
        u = env.unwrapped
        ep = 0
        while sum(k == "table" for k in rec["kind"]) < n_table or (
            sum(k == "self" for k in rec["kind"]) < n_self
        ):
            o, _ = env.reset(seed=1000 + ep)
            ep += 1
            # a downward bias reaches the table; large lateral moves fold the arm
            for _ in range(50):
                a = rng.uniform(-1.0, 1.0, 4)
                a[2] -= rng.uniform(0.0, 1.0)
                a = np.clip(a, -1.0, 1.0).astype(np.float32).astype(np.float64)
                state = (u.data.qpos.copy(), u.data.qvel.copy(), u.data.qacc_warmstart.copy())
                o, *_ = env.step(a)
                kinds = _contact_kinds(u.model, u.data)
                kind = "self" if "other" in kinds else ("table" if "table" in kinds else None)
                want = n_self if kind == "self" else n_table
                if kind is None or sum(k == kind for k in rec["kind"]) >= want:
                    continue
                for key, value in zip(("qpos", "qvel", "warm"), state):
                    rec[key].append(value)
                rec["goal"].append(o["desired_goal"].copy())
                rec["action"].append(a)
                rec["obs"].append(o["observation"].copy())
                rec["next_qpos"].append(u.data.qpos.copy())
                rec["kind"].append(kind)
            if ep > 400:
                raise RuntimeError(f"found only {rec['kind']} in {ep} episodes")
        env.close()
    return {k: np.asarray(v) for k, v in rec.items()}


def point_umaze_corner_states(n_each: int = 6, seed: int = 3) -> dict:
    """Reference states at corners where the collision fires; ``flip``: MJX chooses otherwise."""
    import jax
    import jax.numpy as jnp
    import mujoco

    import envs
    from benchmarks.reference_loops import reference_step
    from envs import point_umaze as pu

    model = mujoco.MjModel.from_xml_string(pu.maze_xml())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    cand = {k: [] for k in ("qpos", "qvel", "action", "next_qpos", "next_qvel")}
    corners = np.array([[6.4, 1.6], [6.4, 6.4], [9.6, -1.6], [9.6, 9.6], [-1.6, -1.6]])
    for _ep in range(60):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = rng.uniform(-0.1, 0.1, 3)
        data.qvel[:] = rng.uniform(0.0, 0.1, 3)
        for _ in range(300):
            a = np.array([rng.uniform(0.3, 1.0), rng.uniform(-0.25, 0.25)])
            a = a.astype(np.float32).astype(np.float64)
            q, v = data.qpos.copy(), data.qvel.copy()
            fired = reference_step(model, data, a)
            near = np.min(np.abs(corners - q[:2]).max(1)) < 1.0
            if fired and near:
                for key, value in zip(cand, (q, v, a, data.qpos.copy(), data.qvel.copy())):
                    cand[key].append(value)
    cand = {k: np.asarray(v) for k, v in cand.items()}
    n = len(cand["qpos"]) // 64 * 64
    cand = {k: v[:n] for k, v in cand.items()}
    task = envs.make("PointUMaze-v1", physics="mjx")
    step = jax.jit(jax.vmap(task.step))
    out = []
    for i in range(0, n, 64):
        s = task.reset_to_host(cand["qpos"][i : i + 64], cand["qvel"][i : i + 64])
        out.append(np.asarray(step(s, jnp.asarray(cand["action"][i : i + 64], jnp.float32)).obs))
    err = np.abs(np.concatenate(out)[:, :2] - cand["next_qpos"][:, :2]).max(1)
    order = np.argsort(-err)
    flip = order[:n_each]  # the largest MJX errors: the other choice of the collision
    calm = order[-n_each:]  # corner bounces where MJX agrees
    pick = np.concatenate([flip, calm])
    res = {k: v[pick] for k, v in cand.items()}
    res["flip"] = np.r_[np.ones(n_each, bool), np.zeros(n_each, bool)]
    res["mjx_error"] = err[pick]
    return res


def main(argv: list[str] | None = None) -> None:
    """Rebuild the data files named in ``argv`` (``fetch``, ``umaze``; none: both)."""
    import sys

    which = (sys.argv[1:] if argv is None else argv) or ["fetch", "umaze"]
    unknown = sorted(set(which) - {"fetch", "umaze"})
    if unknown:
        raise SystemExit(f"unknown data files {unknown}; choose from fetch, umaze")
    if "fetch" in which:
        fetch = fetch_reach_contact_states()
        np.savez_compressed(FETCH_FILE, **fetch)
        print(f"{FETCH_FILE.name}: {len(fetch['kind'])} states {list(fetch['kind'])}")
    if "umaze" in which:
        umaze = point_umaze_corner_states()
        np.savez_compressed(UMAZE_FILE, **umaze)
        print(f"{UMAZE_FILE.name}: {len(umaze['flip'])} states, MJX errors {umaze['mjx_error']}")


if __name__ == "__main__":
    main()
