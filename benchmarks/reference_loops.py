"""Reference step loops: plain MuJoCo C + NumPy, one copy at a time, in Python.

The CPU baselines of ``benchmarks/bench_mjx.py`` and the independent references of the parity
tests (``tests/test_point_umaze.py``): they are not part of any task (``envs`` never imports
this module), they restate mujoco-maze's step logic on MuJoCo C data in float64, one scalar
operation at a time, so that the tasks (MJX, or the batched C backend of
``envs.mujoco_c``) can be checked against them.

* :func:`np_detect`: mujoco-maze's ``CollisionDetector.detect`` on NumPy arrays;
* :func:`reference_step`: one ``PointUMaze-v1`` step in place on an ``MjData``;
* :func:`reference_mujoco_loop`: env steps per second of :func:`reference_step`.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from envs.point_umaze import (
    EPISODE_LENGTH,
    RESET_NOISE,
    RESTITUTION,
    VELOCITY_LIMIT,
    maze_xml,
    wall_segments,
)

__all__ = ["np_detect", "reference_mujoco_loop", "reference_step"]

#: Moves shorter than this are no moves (``CollisionDetector.detect``).
_MIN_MOVE = 1e-8
_SEGMENTS = wall_segments()


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return a[0] * b[1] - a[1] * b[0]


def np_detect(old: np.ndarray, new: np.ndarray, segs: np.ndarray):
    """The nearest crossing of the move ``old → new`` with ``segs``: ``None`` or ``(h, r)``.

    ``h`` the crossing point, ``r`` the mirror image of ``new`` in the segment's line (the
    rules of :func:`envs.point_umaze.detect_crossing`).
    """
    m = new - old
    if np.hypot(m[0], m[1]) <= _MIN_MOVE:
        return None
    best = None
    for p1, p2 in segs:
        v = p2 - p1
        if _cross(v, old - p1) * _cross(v, new - p1) > 0:
            continue
        if _cross(m, p1 - old) * _cross(m, p2 - old) > 0:
            continue
        den = _cross(v, m)
        if den == 0.0:
            continue
        h = old + _cross(v, p2 - old) / den * m
        proj = p1 + v * (np.dot(new - p1, v) / np.dot(v, v))
        dist = np.hypot(*(h - old))
        if best is None or dist < best[0]:
            best = (dist, h, 2.0 * proj - new)
    return None if best is None else best[1:]


def reference_step(model: mujoco.MjModel, data: mujoco.MjData, action: np.ndarray) -> bool:
    """One mujoco-maze step in place on MuJoCo C data (float64, NumPy collision).

    Kinematic update, velocity clip, ``mj_step`` with the model's RK4, manual collision (the
    sequence of :meth:`envs.point_umaze.PointUMaze.step`). Returns whether the manual
    collision fired.
    """
    old = data.qpos[:2].copy()
    q = data.qpos.copy()
    q[2] += action[1]
    if q[2] < -np.pi:
        q[2] += 2 * np.pi
    elif q[2] > np.pi:
        q[2] -= 2 * np.pi
    q[0] += np.cos(q[2]) * action[0]
    q[1] += np.sin(q[2]) * action[0]
    data.qpos[:] = q
    data.qvel[:] = np.clip(data.qvel, -VELOCITY_LIMIT, VELOCITY_LIMIT)
    mujoco.mj_step(model, data)
    new = data.qpos[:2].copy()
    hit = np_detect(old, new, _SEGMENTS)
    if hit is None:
        return False
    h, r = hit
    p = h + RESTITUTION * (r - h)
    data.qpos[:2] = old if np_detect(old, p, _SEGMENTS) is not None else p
    return True


def reference_mujoco_loop(n_steps: int, seed: int) -> float:
    """Env steps per second of plain MuJoCo C + the same kinematic/collision logic in Python.

    One model, uniform random actions in the action box, resetting as the task does every
    ``EPISODE_LENGTH`` steps. Returns ``n_steps / wall-clock seconds``
    (``time.perf_counter``).
    """
    rng = np.random.default_rng(seed)
    model = mujoco.MjModel.from_xml_string(maze_xml())
    data = mujoco.MjData(model)
    lo, hi = np.array([-1.0, -0.25]), np.array([1.0, 0.25])
    actions = rng.uniform(lo, hi, size=(n_steps, 2))

    def reset():
        data.qpos[:] = rng.uniform(-RESET_NOISE, RESET_NOISE, 3)
        data.qvel[:] = rng.uniform(0.0, RESET_NOISE, 3)
        mujoco.mj_forward(model, data)

    reset()
    t0 = time.perf_counter()
    for k in range(n_steps):
        if k and k % EPISODE_LENGTH == 0:
            reset()
        reference_step(model, data, actions[k])
    return n_steps / (time.perf_counter() - t0)
