"""The point robot's sphere on the floor: a contact that only round-off switches on.

The robot's sphere (radius 0.5, centred 0.5 above the floor plane, no z freedom) rests on the
floor at distance exactly 0, up to the last bit of its rotated position: the z entry of the
body's rotation matrix, ``w² + z²`` of its quaternion about z, rounds to 1 or to one ulp below
it, depending on θ. MuJoCo gives a contact constraint rows only at a negative distance, so the
floor's friction (μ = 1, hundreds of newtons) acts on the sphere, and takes its planar velocity
away within the step, only in the states where that rounding comes out below 0.5. In float64
(the C engine, and the recorded mujoco-maze episodes that the C engine reproduces) that is
about a fifth of the states; it is part of the reference dynamics. A float32 backend rounds
otherwise. The MJX port's one-step velocities from the C engine's states are as often higher
as lower than the C engine's, on a GPU too since it computes the hinge's ``cos`` and ``sin``
there in float64 rounded to float32 (:mod:`envs.mjx_trig`; with XLA's float32 functions,
which round one ulp high in about a tenth of the states there, 166 faster and 75 slower,
p = 4.5e-9, on an H200); MuJoCo-Warp's (float32, a contact only below distance 0; it
normalises the body's quaternion in float32 and places the sphere with the quaternion rather
than the rotation matrix, which leaves its height at 0.5 more often) see the floor's friction
in a few per cent of the states and keep more velocity: under random actions its robot moves
about twice as fast and its PE off runs reach more of the evaluation goals (docs/benchmarks.md,
"The whole paper in one call").

The states are those of the C engine under uniform random actions (:func:`c_states`); each
backend takes one step from them with the same actions (:func:`one_step_speeds`).
``python -m tests.test_point_maze_floor`` prints the statistics for every backend installed,
and those of longer random roll-outs on each (planar speed, cells visited); with ``--states``
the MJX port state by state and the last bits of the hinge's ``cos`` / ``sin`` on the default
device (``--save FILE.npz`` keeps the arrays).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from envs import mujoco_c
from envs.mjx_trig import accurate_trig

TASK = "PointUMaze-v1"
COPIES, STEPS, EVERY = 32, 400, 25  # the C engine's roll-outs and the states taken from them
SPEED_TOL = 1e-2  # a one-step planar speed that differs from the C engine's by more than this


def _device(physics: str):
    """Where a backend's programs run: the C engine on the CPU also where a GPU is the
    default (it is a host engine), the others on the default device."""
    import jax

    return jax.devices("cpu")[0] if physics == "c" else jax.devices()[0]


def rollout(physics: str, copies: int, steps: int, seed: int = 0):
    """``(qpos, qvel, actions)``: ``(steps, copies, 3)`` states after each of ``steps``
    uniform random actions (``(steps + 1, copies, 2)``, the same for every backend with the
    same ``seed``) from ``copies`` resets on ``physics``."""
    import jax
    import jax.numpy as jnp

    import envs

    env = envs.make(TASK, physics=physics)
    k_reset, k_act = jax.random.split(jax.random.key(seed))
    bound = jnp.array([1.0, 0.25])  # the action ranges of the task
    acts = jax.random.uniform(k_act, (steps + 1, copies, 2), minval=-bound, maxval=bound)

    def body(s, a):
        s = jax.vmap(env.step)(s, a)
        return s, (s.pipeline_state.qpos, s.pipeline_state.qvel)

    with jax.default_device(_device(physics)):
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, copies))
        qpos, qvel = jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])(s0, acts[:steps])
    return np.asarray(qpos, np.float64), np.asarray(qvel, np.float64), np.asarray(acts)


def c_states(copies: int = COPIES, steps: int = STEPS, every: int = EVERY, seed: int = 0):
    """``(qpos, qvel, action)``, ``(n, 3)``, ``(n, 3)``, ``(n, 2)``: states of ``copies``
    roll-outs of ``steps`` uniform random actions on the C engine (:func:`rollout`), every
    ``every``-th step, each with the action that follows it."""
    qpos, qvel, acts = rollout("c", copies, steps, seed)
    take = np.arange(every - 1, steps, every)
    return (
        qpos[take].reshape(-1, 3),
        qvel[take].reshape(-1, 3),
        acts[take + 1].reshape(-1, 2),
    )


def cells_visited(qpos) -> np.ndarray:
    """Per copy, the number of distinct 1 × 1 cells of the plane its ``(x, y)`` visited
    (``qpos`` ``(steps, copies, 3)``)."""
    cells = np.floor(qpos[..., :2]).astype(np.int64)
    return np.array([len({tuple(c) for c in cells[:, i]}) for i in range(qpos.shape[1])])


def one_step_speeds(physics: str, qpos, qvel, action, **options) -> np.ndarray:
    """The planar speed ``‖(ẋ, ẏ)‖`` after one env step of ``physics`` (with the task's
    ``options``) from each state."""
    import jax
    import jax.numpy as jnp

    import envs

    env = envs.make(TASK, physics=physics, **options)
    with jax.default_device(_device(physics)):
        s = env.reset_to_host(qpos, qvel)
        out = jax.jit(jax.vmap(env.step))(s, jnp.asarray(action, jnp.float32))
    return np.linalg.norm(np.asarray(out.pipeline_state.qvel, np.float64)[:, :2], axis=1)


def _contacts(physics: str, qpos) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per state of ``qpos`` (velocities 0), the geom pairs ``(k, 2)`` and distances ``(k,)``
    of the contacts that ``forward`` finds on ``physics``: ``"c"`` MuJoCo C (float64),
    ``"mjx"`` the MJX port (its model, float32), ``"warp"`` MuJoCo-Warp (float32)."""
    import mujoco

    import envs

    m = envs.make(TASK, physics="c").mj_model
    d = mujoco.MjData(m)
    if physics == "mjx":
        import jax
        import jax.numpy as jnp
        from mujoco import mjx

        env = envs.make(TASK, physics="mjx")
        d0 = mjx.put_data(env.mj_model, mujoco.MjData(env.mj_model))

        def contacts(q):
            with accurate_trig():  # as the task's physics traces it
                dq = mjx.forward(env.mjx_model, d0.replace(qpos=q))
            c = getattr(dq, "_impl", dq).contact
            return c.geom, c.dist

        geom, dist = jax.jit(jax.vmap(contacts))(jnp.asarray(qpos, jnp.float32))
        return list(zip(np.asarray(geom), np.asarray(dist)))
    if physics == "warp":
        import warp
        from mujoco.mjx.third_party import mujoco_warp as mjw

        warp.config.quiet = True
        mw = mjw.put_model(m)
    out = []
    for q in qpos:
        d.qpos[:], d.qvel[:] = q, 0.0
        if physics == "warp":
            dw = mjw.put_data(m, d)
            mjw.forward(mw, dw)
            n = int(dw.nacon.numpy()[0])
            out.append((dw.contact.geom.numpy()[:n], dw.contact.dist.numpy()[:n]))
        else:
            mujoco.mj_forward(m, d)
            cons = [d.contact[k] for k in range(d.ncon)]
            out.append((np.array([[c.geom1, c.geom2] for c in cons]).reshape(-1, 2),
                        np.array([c.dist for c in cons])))  # fmt: skip
    return out


def floor_distances(physics: str, qpos: np.ndarray) -> np.ndarray:
    """Per state, the least sphere-floor contact distance ``forward`` finds on ``physics``
    (:func:`_contacts`; ``inf``: none)."""
    import envs

    m = envs.make(TASK, physics="c").mj_model
    pair = np.sort([m.geom("floor").id, m.geom("pointbody").id])
    out = []
    for g, x in _contacts(physics, qpos):
        sel = (np.sort(g, axis=1) == pair).all(axis=1)
        out.append(float(x[sel].min()) if sel.any() else np.inf)
    return np.array(out)


def floor_rows_fraction(qpos, physics: str = "c") -> float:
    """Of the states ``qpos``, the fraction where ``physics`` gives the sphere-floor contact
    constraint rows: a negative distance (:func:`floor_distances`)."""
    return float(np.mean(floor_distances(physics, qpos) < 0))


def speed_bias(speeds, reference) -> tuple[int, int, float]:
    """``(faster, slower, p)``: of the states whose speed differs from ``reference``'s by more
    than :data:`SPEED_TOL`, how many are faster and slower, and the two-sided sign-test p."""
    from scipy import stats

    diff = np.asarray(speeds) - np.asarray(reference)
    faster, slower = int(np.sum(diff > SPEED_TOL)), int(np.sum(diff < -SPEED_TOL))
    if faster + slower == 0:
        return 0, 0, 1.0
    return faster, slower, float(stats.binomtest(faster, faster + slower).pvalue)


@pytest.fixture(scope="module")
def states():
    return c_states()


def test_the_c_engine_feels_the_floor_in_some_states_only(states):
    """The reference dynamics: the floor's friction acts in some states, by round-off, not in
    all or none (a model where the sphere sat into or above the floor would fail here)."""
    frac = floor_rows_fraction(states[0])
    assert 0.05 < frac < 0.5, frac


def test_ulp_offsets_and_sums_below_one():
    ref = np.array([1.0, 0.5, -0.25, 0.75], np.float32)
    vals = np.nextafter(ref, np.float32(np.inf))  # one ulp up in value: -0.25's magnitude down
    vals[3] = ref[3]
    assert ulp_offsets(vals, ref) == {-1: 1, 0: 1, 1: 2}
    w = np.float32(np.cos(np.float32(0.3)))
    z = np.float32(np.sin(np.float32(0.3)))
    assert below_one([1.0, 0.0], [0.0, 1.0]) == 0.0
    assert below_one([np.nextafter(np.float32(1), np.float32(0))], [0.0]) == 1.0
    assert below_one([w], [z]) == float(w * w + z * z < 1)


def test_warp_sphere_heights_follow_the_quaternion_formula():
    theta = np.linspace(-np.pi, np.pi, 101)
    w, z = np.cos(theta / 2).astype(np.float32), np.sin(theta / 2).astype(np.float32)
    h = warp_sphere_heights(w, z)
    assert h.dtype == np.float32
    np.testing.assert_allclose(h, 0.5, atol=1e-7)  # a rotation about z keeps the height
    assert warp_sphere_heights(np.float32([2.0]), np.float32([0.0]))[0] == 0.5  # normalised


def test_speed_bias_counts_and_tests():
    assert speed_bias([1.0, 2.0, 3.0, 3.0], [1.0, 1.0, 1.0, 4.0])[:2] == (2, 1)
    assert speed_bias([1.0], [1.0]) == (0, 0, 1.0)
    assert speed_bias(np.ones(40), np.zeros(40))[2] < 1e-10


@pytest.mark.slow
def test_the_mjx_port_keeps_as_much_velocity_as_the_c_engine(states):
    """MJX (float32) differs from the C engine in the states where the floor's contact
    switches, but as often faster as slower."""
    c = one_step_speeds("c", *states)
    faster, slower, p = speed_bias(one_step_speeds("mjx", *states), c)
    assert faster + slower > 50 and p > 1e-3, (faster, slower, p)


@pytest.mark.slow
@pytest.mark.skipif(not mujoco_c.warp_installed(), reason="warp-lang is not installed")
@pytest.mark.xfail(
    strict=True,
    reason="MuJoCo-Warp in float32 gives the sphere-floor contact rows in a few per cent of "
    "the states, the C engine in about a fifth: its robot keeps more velocity",
)
def test_mujoco_warp_keeps_as_much_velocity_as_the_c_engine(states):
    c = one_step_speeds("c", *states)
    faster, slower, p = speed_bias(one_step_speeds("warp", *states), c)
    assert faster + slower > 50 and p > 1e-3, (faster, slower, p)


def ulp_offsets(values: np.ndarray, reference: np.ndarray) -> dict[int, int]:
    """How many of ``values`` lie k ulps from ``reference`` (float32, same signs), per k."""
    k = np.abs(values).view(np.int32).astype(np.int64) - np.abs(reference).view(np.int32)
    keys, counts = np.unique(k, return_counts=True)
    return {int(a): int(b) for a, b in zip(keys, counts)}


def below_one(w: np.ndarray, z: np.ndarray) -> float:
    """The fraction of ``w·w + z·z`` (float32, no fused multiply-add) below 1."""
    w, z = np.asarray(w, np.float32), np.asarray(z, np.float32)
    return float(np.mean(w * w + z * z < np.float32(1)))


def warp_sphere_heights(w: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The sphere centre's height (float32) as MuJoCo-Warp's kinematics computes it from the
    hinge quaternion ``(w, 0, 0, z)``: the quaternion normalised in float32, then the geom's
    offset ``v = (0, 0, 0.5)`` rotated by it as ``2 (u·v) u + (s² − u·u) v`` (MuJoCo C: the
    rotation matrix's ``w² + z²`` times 0.5). Plain float32 operations, no fused
    multiply-add."""
    w, z = np.asarray(w, np.float32), np.asarray(z, np.float32)
    n = np.sqrt(w * w + z * z)
    w, z = w / n, z / n
    half = np.float32(0.5)
    return np.float32(2) * ((z * half) * z) + (w * w - z * z) * half


def state_table() -> dict[str, np.ndarray]:
    """Per C-engine state (:func:`c_states`): the states and actions, ``cos(θ/2)`` / ``sin(θ/2)``
    in float32 as JAX computes them on the default device (``*_native``), as :mod:`envs.mjx_trig`
    does (``*_f64``) and rounded from NumPy's float64 (``*_rounded``), the one-step planar speeds
    of the C engine and the MJX port, and their sphere-floor distances before the step
    (:func:`floor_distances`); ``device``: the JAX device's kind."""
    import jax
    import jax.numpy as jnp

    from envs import mjx_trig

    qpos, qvel, act = c_states()
    half = jnp.asarray(qpos[:, 2], jnp.float32) / 2
    res: dict[str, np.ndarray] = dict(qpos=qpos, qvel=qvel, action=act)
    res["device"] = np.array(str(jax.devices()[0].device_kind))
    h64 = np.asarray(half, np.float64)
    res["w_rounded"], res["z_rounded"] = (
        np.cos(h64).astype(np.float32),
        np.sin(h64).astype(np.float32),
    )
    res["w_native"] = np.asarray(jax.jit(jnp.cos)(half))
    res["z_native"] = np.asarray(jax.jit(jnp.sin)(half))
    res["w_f64"] = np.asarray(jax.jit(mjx_trig.cos)(half))
    res["z_f64"] = np.asarray(jax.jit(mjx_trig.sin)(half))
    res["c_speed"] = one_step_speeds("c", qpos, qvel, act)
    res["mjx_speed"] = one_step_speeds("mjx", qpos, qvel, act)
    res["c_floor"] = floor_distances("c", qpos)
    res["mjx_floor"] = floor_distances("mjx", qpos)
    return res


def state_report(res: dict[str, np.ndarray]) -> list[str]:
    """The printed lines for :func:`state_table`'s arrays: the factors' ulps from the rounded
    values, how often ``w² + z²`` rounds below 1 from them, and the speeds by contact."""
    from envs import mjx_trig

    n = len(res["qpos"])
    lines = [f"{n} C-engine states; JAX on {res['device']}; the task's trig: {mjx_trig.mode()}"
             f" ({'float64-rounded' if mjx_trig.use_f64() else 'XLA float32'} here)"]  # fmt: skip
    for tag in ("native", "f64"):
        w, z = res[f"w_{tag}"], res[f"z_{tag}"]
        lines.append(
            f"{tag:6s} cos(θ/2) ulps from rounded {ulp_offsets(w, res['w_rounded'])}, "
            f"|sin(θ/2)| {ulp_offsets(z, res['z_rounded'])}; w²+z² < 1 in {below_one(w, z):.1%}"
        )
    wr, zr = res["w_rounded"], res["z_rounded"]
    lines.append(
        f"rounded: w²+z² < 1 in {below_one(wr, zr):.1%}; MuJoCo-Warp's normalise-then-rotate "
        f"puts the sphere below 0.5 in {np.mean(warp_sphere_heights(wr, zr) < 0.5):.1%}"
    )
    cf, mf = res["c_floor"] < 0, res["mjx_floor"] < 0
    faster, slower, p = speed_bias(res["mjx_speed"], res["c_speed"])
    lines.append(
        f"floor contact before the step: C {cf.mean():.1%}, MJX {mf.mean():.1%}; one-step speed "
        f"MJX {res['mjx_speed'].mean():.4f} against C {res['c_speed'].mean():.4f}: {faster} "
        f"faster, {slower} slower (p = {p:.2g})"
    )
    diff = res["mjx_speed"] - res["c_speed"]
    for name, sel in (("both", cf & mf), ("C only", cf & ~mf), ("MJX only", ~cf & mf),
                      ("neither", ~cf & ~mf)):  # fmt: skip
        d = diff[sel]
        lines.append(
            f"  contact {name:8s}: {int(sel.sum()):3d} states, {int(np.sum(d > SPEED_TOL)):3d} "
            f"faster, {int(np.sum(d < -SPEED_TOL)):3d} slower"
        )
    return lines


def main(argv: list[str]) -> int:
    """Print the floor statistics of every installed backend against the C engine.

    ``--backends mjx,warp`` chooses the backends compared (default: the installed ones);
    ``--matmul-precision highest`` computes JAX's float32 matrix products in full float32
    (``jax_default_matmul_precision``; on a GPU the default may take TF32 for them).
    ``--states`` prints :func:`state_report` instead (the MJX port state by state, and the
    hinge's ``cos`` / ``sin`` on the default device against float64 rounded), ``--save FILE``
    writes :func:`state_table`'s arrays to an ``.npz``."""
    import argparse

    import jax

    ap = argparse.ArgumentParser(prog="python -m tests.test_point_maze_floor")
    ap.add_argument("--backends", default=None, help="comma-separated: mjx, warp")
    ap.add_argument("--matmul-precision", default=None, choices=("default", "high", "highest"))
    ap.add_argument(
        "--states",
        action="store_true",
        help="instead: the MJX port state by state and the hinge's cos/sin bits (state_table)",
    )
    ap.add_argument("--save", default=None, help="with --states: write its arrays to this .npz")
    args = ap.parse_args(argv)
    if args.save and not args.states:
        ap.error("--save goes with --states")
    if args.states:
        res = state_table()
        print("\n".join(state_report(res)))
        if args.save:
            np.savez(args.save, **res)
            print(f"saved {args.save}")
        return 0
    installed = ["mjx", *(["warp"] if mujoco_c.warp_installed() else [])]
    backends = installed if args.backends is None else args.backends.split(",")
    unknown = sorted(set(backends) - {"mjx", "warp"})
    if unknown or ("warp" in backends and "warp" not in installed):
        ap.error(f"--backends: {args.backends!r}: mjx, or warp where warp-lang is installed")
    if args.matmul_precision is not None:
        jax.config.update("jax_default_matmul_precision", args.matmul_precision)
        print(f"jax_default_matmul_precision={args.matmul_precision}")
    qpos, qvel, action = c_states()
    print(f"{len(qpos)} states of the C engine under random actions")
    print(f"C engine: sphere-floor contact rows in {floor_rows_fraction(qpos):.1%} of them")
    c = one_step_speeds("c", qpos, qvel, action)
    for physics in backends:
        speeds = one_step_speeds(physics, qpos, qvel, action)
        faster, slower, p = speed_bias(speeds, c)
        rows = floor_rows_fraction(qpos, physics)
        print(f"{physics}: sphere-floor contact below distance 0 in {rows:.1%} of them")
        print(
            f"{physics}: mean one-step speed {speeds.mean():.4f} against the C engine's "
            f"{c.mean():.4f}; of the states differing by > {SPEED_TOL}, {faster} faster and "
            f"{slower} slower (sign test p = {p:.2g})"
        )
    if "warp" in backends:  # the solver's caps and the arrow-block collider are not the cause
        for options in ({"solver_iterations": 100, "ls_iterations": 50}, {"box_box": "ccd"}):
            faster, slower, p = speed_bias(
                one_step_speeds("warp", qpos, qvel, action, **options), c
            )
            print(f"warp with {options}: {faster} faster and {slower} slower (p = {p:.2g})")
    copies, steps = 64, 1000
    print(f"{copies} roll-outs of {steps} random actions, the same on every backend:")
    for physics in ["c", *backends]:
        qpos, qvel, _ = rollout(physics, copies, steps)
        speed = np.linalg.norm(qvel[..., :2], axis=-1).mean()
        cells = cells_visited(qpos)
        print(
            f"{physics}: mean planar speed {speed:.3f}; cells visited {cells.mean():.1f} "
            f"± {cells.std(ddof=1) / np.sqrt(copies):.1f} (standard error)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
