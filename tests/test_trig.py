"""The float32 sine, cosine and tangent kernels (igtrack_jax.trig).

Oracle: NumPy's float64 ``sin``/``cos``/``tan`` at the same float32 arguments.
Tolerances: absolute 1.2e-7 for sine and cosine (2 float32 ulp of 1; ``jnp``'s
own float32 values are within 0.6e-7) on ``|x| <= 8192``; relative 3e-7 for the
tangent on bank angles ``|x| <= 1.5``; derivatives to the same tolerances against
the exact rules. Float64 must be ``jnp``'s own functions, bit for bit.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import dynamics, trig
from igtrack_jax.scenarios import group_params

ABS_TOL_F32 = 1.2e-7
REL_TOL_TAN_F32 = 3e-7


def _grid(lo, hi, n):
    x = np.linspace(lo, hi, n).astype(np.float32)
    # add the quadrant boundaries k pi/4 and their float32 neighbours
    k = np.arange(int(lo / (np.pi / 4)), int(hi / (np.pi / 4)) + 1)
    b = (k * np.pi / 4).astype(np.float32)
    return np.concatenate(
        [x, b, np.nextafter(b, np.float32(np.inf)), np.nextafter(b, np.float32(-np.inf))]
    )


@pytest.mark.parametrize(
    "lo, hi, n",
    [(-10.0, 10.0, 400_001), (-trig.FLOAT32_ACCURATE_RANGE, trig.FLOAT32_ACCURATE_RANGE, 400_001)],
)
def test_sincos_float32_against_numpy(lo, hi, n):
    x = _grid(lo, hi, n)
    s, c = jax.jit(trig.sincos)(jnp.asarray(x))
    assert s.dtype == jnp.float32 and c.dtype == jnp.float32
    xd = x.astype(np.float64)
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(xd), rtol=0, atol=ABS_TOL_F32)
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(xd), rtol=0, atol=ABS_TOL_F32)
    # the single-function forms are the same values
    np.testing.assert_array_equal(np.asarray(jax.jit(trig.sin)(jnp.asarray(x))), np.asarray(s))
    np.testing.assert_array_equal(np.asarray(jax.jit(trig.cos)(jnp.asarray(x))), np.asarray(c))


def test_tan_float32_against_numpy():
    x = np.linspace(-1.5, 1.5, 300_001).astype(np.float32)
    t = np.asarray(jax.jit(trig.tan)(jnp.asarray(x)), np.float64)
    ref = np.tan(x.astype(np.float64))
    np.testing.assert_allclose(t, ref, rtol=REL_TOL_TAN_F32, atol=1e-30)


def test_signs_and_symmetry_float32():
    x = np.linspace(0.0, 100.0, 100_001).astype(np.float32)
    s, c = jax.jit(trig.sincos)(jnp.asarray(x))
    sn, cn = jax.jit(trig.sincos)(jnp.asarray(-x))
    np.testing.assert_array_equal(np.asarray(sn), -np.asarray(s))  # odd
    np.testing.assert_array_equal(np.asarray(cn), np.asarray(c))  # even
    assert float(trig.sin(jnp.float32(0.0))) == 0.0 and float(trig.cos(jnp.float32(0.0))) == 1.0


def test_float64_is_jnp_bit_for_bit():
    x = jnp.asarray(np.random.default_rng(0).uniform(-50, 50, 10_000))
    s, c = jax.jit(trig.sincos)(x)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jax.jit(jnp.sin)(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jax.jit(jnp.cos)(x)))
    xt = x / 40.0
    np.testing.assert_array_equal(
        np.asarray(jax.jit(trig.tan)(xt)), np.asarray(jax.jit(jnp.tan)(xt))
    )


def test_derivatives_float32_are_the_exact_rules():
    x = jnp.asarray(np.linspace(-1.45, 1.45, 2001), jnp.float32)
    xd = np.asarray(x, np.float64)
    d_sin = jax.vmap(jax.grad(trig.sin))(x)
    d_cos = jax.vmap(jax.grad(trig.cos))(x)
    dd_sin = jax.vmap(jax.grad(jax.grad(trig.sin)))(x)
    d_tan = jax.vmap(jax.grad(trig.tan))(x)
    np.testing.assert_allclose(np.asarray(d_sin, float), np.cos(xd), atol=ABS_TOL_F32)
    np.testing.assert_allclose(np.asarray(d_cos, float), -np.sin(xd), atol=ABS_TOL_F32)
    np.testing.assert_allclose(np.asarray(dd_sin, float), -np.sin(xd), atol=ABS_TOL_F32)
    np.testing.assert_allclose(
        np.asarray(d_tan, float), 1.0 / np.cos(xd) ** 2, rtol=2 * REL_TOL_TAN_F32
    )
    # forward mode (the planner's Hessian is forward over reverse) agrees with reverse
    np.testing.assert_array_equal(np.asarray(jax.vmap(jax.jacfwd(trig.sin))(x)), np.asarray(d_sin))


def test_uav_step_float32_matches_float64_model():
    """The float32 UAV step (kernels) stays within float32 rounding of the float64 one."""
    p64 = group_params("I")
    p32 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), p64)
    rng = np.random.default_rng(3)
    s = np.column_stack(
        [
            rng.uniform(-5e3, 5e3, 500),
            rng.uniform(-5e3, 5e3, 500),
            rng.uniform(25, 35, 500),
            rng.uniform(-300, 300, 500),
        ]
    )
    u = np.column_stack(
        [
            rng.uniform(-1, 1, 500) * float(p64.accel_max),
            rng.uniform(-1, 1, 500) * float(p64.bank_max),
        ]
    )
    step = jax.jit(jax.vmap(dynamics.uav_step, in_axes=(0, 0, None)))
    got = np.asarray(step(jnp.asarray(s, jnp.float32), jnp.asarray(u, jnp.float32), p32), float)
    s32 = s.astype(np.float32).astype(float)  # the same (rounded) inputs in float64
    u32 = u.astype(np.float32).astype(float)
    ref = np.asarray(step(jnp.asarray(s32), jnp.asarray(u32), p64))
    np.testing.assert_allclose(got, ref, rtol=2e-6, atol=1e-3)
