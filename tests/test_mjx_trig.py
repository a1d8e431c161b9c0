"""envs.mjx_trig: float32 sine and cosine rounded from float64 for MJX on accelerators.

Reference: NumPy's float64 ``sin`` / ``cos`` rounded to float32. The GPU's own float32 values,
which round one ulp high in about a tenth of the floor test's states, are not reachable here
(CI has no GPU); ``python -m tests.test_point_maze_floor`` on a GPU shows what they did to the
floor contact, and that these functions undo it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import mjx_trig as T


def _angles(n: int = 20000) -> np.ndarray:
    rng = np.random.default_rng(0)
    # the hinge's half-angles, the kinematic update's angles, and values far outside them
    return np.concatenate(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(-50, 50, n // 4), [0.0, -0.0, 1e-30]]
    ).astype(np.float32)


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_float32_values_are_float64_values_rounded(name):
    x = _angles()
    got = np.asarray(jax.jit(getattr(T, name))(jnp.asarray(x)))
    ref = getattr(np, name)(x.astype(np.float64)).astype(np.float32)
    assert got.dtype == np.float32
    assert np.array_equal(got.view(np.uint32), ref.view(np.uint32))


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_under_vmap_and_grad(name):
    x = jnp.asarray(_angles(64)[:64])
    f = getattr(T, name)
    np.testing.assert_array_equal(np.asarray(jax.vmap(f)(x)), np.asarray(f(x)))
    d = np.asarray(jax.vmap(jax.grad(f))(x))
    x64 = np.asarray(x, np.float64)
    exact = np.cos(x64) if name == "sin" else -np.sin(x64)
    np.testing.assert_allclose(d, exact, rtol=1e-6, atol=1e-7)


def test_other_dtypes_are_the_native_functions():
    x = jnp.asarray([0.3, 1.2], jnp.bfloat16)
    assert T.sin(x).dtype == jnp.bfloat16
    np.testing.assert_array_equal(np.asarray(T.cos(x)), np.asarray(T._NATIVE_COS(x)))


def test_the_context_swaps_and_restores_jnp(monkeypatch):
    native = (jnp.sin, jnp.cos)
    with T.accurate_trig(True):
        assert (jnp.sin, jnp.cos) == (T.sin, T.cos)
    assert (jnp.sin, jnp.cos) == native
    with pytest.raises(RuntimeError), T.accurate_trig(True):
        raise RuntimeError("inside")
    assert (jnp.sin, jnp.cos) == native
    with T.accurate_trig(False):
        assert (jnp.sin, jnp.cos) == native
    monkeypatch.setenv(T.ENV_VAR, "f64")
    with T.accurate_trig():
        assert jnp.sin is T.sin
    assert (jnp.sin, jnp.cos) == native


def test_mode_and_backends(monkeypatch):
    monkeypatch.delenv(T.ENV_VAR, raising=False)
    assert T.mode() == "auto"
    assert T.use_f64("cpu") is False and T.use_f64("gpu") is True and T.use_f64("tpu") is True
    monkeypatch.setenv(T.ENV_VAR, " F64 ")
    assert T.use_f64("cpu") is True
    monkeypatch.setenv(T.ENV_VAR, "native")
    assert T.use_f64("gpu") is False
    monkeypatch.setenv(T.ENV_VAR, "double")
    with pytest.raises(ValueError, match="PE_JAX_MJX_TRIG must be one of"):
        T.mode()


@pytest.mark.parametrize("mode", ["native", "f64"])
def test_point_umaze_traces_float64_trig_only_where_asked(monkeypatch, mode):
    """The MJX task's step, lowered (not compiled): float64 operations (the hinge's and the
    kinematic update's ``cos`` / ``sin``) with ``f64``, none with ``native``, the CPU's
    default."""
    monkeypatch.setenv(T.ENV_VAR, mode)
    env = envs.make("PointUMaze-v1", physics="mjx")
    s = env.reset_to_host(np.zeros((2, 3)), np.zeros((2, 3)))
    text = jax.jit(jax.vmap(env.step)).lower(s, jnp.zeros((2, 2), jnp.float32)).as_text()
    f64_ops = [ln for ln in text.splitlines() if "f64" in ln]
    if mode == "native":
        assert f64_ops == []
    else:
        assert any("cosine" in ln for ln in f64_ops) and any("sine" in ln for ln in f64_ops)


@pytest.mark.slow
def test_point_umaze_step_with_float64_rounded_trig(monkeypatch):
    """The MJX task traced with the float64-rounded functions (as on a GPU) steps the same
    states to within float32 round-off of the CPU's own functions: the same physics, other
    last bits."""
    qpos = np.array([[0.2, -0.1, 3.0], [1.0, 2.0, -2.9], [0.0, 0.0, 0.01]])
    qvel = np.array([[0.5, -0.3, 0.2], [0.0, 0.1, -0.4], [0.0, 0.0, 0.0]])
    act = np.array([[0.8, 0.2], [-0.5, -0.25], [1.0, 0.0]], np.float32)

    def step():
        env = envs.make("PointUMaze-v1", physics="mjx")
        s = env.reset_to_host(qpos, qvel)
        out = jax.jit(jax.vmap(env.step))(s, jnp.asarray(act))
        return np.asarray(out.pipeline_state.qpos), np.asarray(out.pipeline_state.qvel)

    monkeypatch.setenv(T.ENV_VAR, "native")
    q_native, v_native = step()
    monkeypatch.setenv(T.ENV_VAR, "f64")
    q_f64, v_f64 = step()
    assert (jnp.sin, jnp.cos) == (T._NATIVE_SIN, T._NATIVE_COS)
    np.testing.assert_allclose(q_f64, q_native, rtol=0, atol=1e-4)
    assert np.all(np.isfinite(v_f64))
