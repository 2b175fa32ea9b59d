"""Range-and-bearing radar (eqs. 4-6, docs/theory.md).

Oracles: the closed form with NumPy/``math`` for the noise-free measurement, the
definition of the wrap, and standard-normal sampling bounds for the noise.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import radar
from igtrack_jax.scenarios import GROUPS, group_params

measure_clean = jax.jit(radar.measure_clean)
measure_batch = jax.jit(jax.vmap(radar.measure, in_axes=(0, None, None, None)))


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_measure_clean_closed_form(group):
    """(r, bearing) = (sqrt(|d|^2 + h^2), atan2(d_y, d_x)) at 200 random geometries.

    Tolerance: rtol 1e-14 on r, atol 1e-14 rad on the bearing (a few roundings).
    """
    params = group_params(group)
    rng = np.random.default_rng(10)
    tgt = rng.uniform(-5000, 5000, (200, 2))
    uav = rng.uniform(-5000, 5000, (200, 2))
    got = np.asarray(jax.vmap(measure_clean, in_axes=(0, 0, None))(tgt, uav, params))
    d = tgt - uav
    np.testing.assert_allclose(
        got[:, 0], np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + 100.0**2), rtol=1e-14
    )
    np.testing.assert_allclose(got[:, 1], np.arctan2(d[:, 1], d[:, 0]), rtol=0, atol=1e-14)


def test_measure_clean_hand_values_and_quadrants():
    """Hand values: d = (300, -400), h = 100 -> r = sqrt(260000); bearings in all
    four quadrants and on the axes (rtol 1e-15)."""
    params = group_params("I")
    r, b = np.asarray(measure_clean(jnp.array([300.0, -400.0]), jnp.zeros(2), params))
    assert r == pytest.approx(math.sqrt(260000.0), rel=1e-15)
    assert b == pytest.approx(math.atan2(-400.0, 300.0), rel=1e-15)
    for d, expected in [
        ((1.0, 1.0), math.pi / 4),
        ((-1.0, 1.0), 3 * math.pi / 4),
        ((-1.0, -1.0), -3 * math.pi / 4),
        ((1.0, -1.0), -math.pi / 4),
        ((0.0, 5.0), math.pi / 2),
        ((-5.0, 0.0), math.pi),
    ]:
        # The UAV at (7, -3): only the offset matters.
        uav = jnp.array([7.0, -3.0])
        _, b = measure_clean(uav + jnp.array(d), uav, params)
        assert float(b) == pytest.approx(expected, rel=1e-15)
    # Directly overhead: slant range is the altitude.
    r0, _ = measure_clean(jnp.zeros(2), jnp.zeros(2), params)
    assert float(r0) == 100.0


def test_measurement_cov_closed_form():
    """C = diag(r^4 sigma_r^2, sigma_phi^2) (eq. 6), rtol 1e-15."""
    params = group_params("II")
    r = 734.5
    C = np.asarray(radar.measurement_cov(jnp.asarray(r), params))
    expected = np.diag([r**4 * 8e-4**2, (1e-2 * math.pi) ** 2])
    np.testing.assert_allclose(C, expected, rtol=1e-15, atol=0)


def test_wrap_angle_definition():
    """wrap(b) lies in [-pi, pi) and differs from b by an integer multiple of 2 pi
    (tolerance 1e-12 on the multiple, 1e-13 rad on fixed points)."""
    rng = np.random.default_rng(11)
    b = np.concatenate([rng.uniform(-60, 60, 2000), [math.pi, -math.pi, 0.0, 3 * math.pi]])
    w = np.asarray(jax.jit(radar.wrap_angle)(jnp.asarray(b)))
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    m = (b - w) / (2 * math.pi)
    np.testing.assert_allclose(m, np.round(m), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(radar.wrap_angle(jnp.array([1.5 * math.pi, -1.5 * math.pi, 0.3]))),
        [-0.5 * math.pi, 0.5 * math.pi, 0.3],
        rtol=0,
        atol=1e-13,
    )


def test_noisy_bearing_wraps_across_pi():
    """Target straight behind (bearing just below pi): noisy bearings stay in
    [-pi, pi), about half wrap to near -pi (fraction within 5 binomial sigma of 1/2),
    and the wrapped error has std sigma_phi (5-sigma bound as below)."""
    n = 20_000
    params = group_params("II")
    tgt, uav = jnp.array([-1000.0, 1e-9]), jnp.zeros(2)
    keys = jax.random.split(jax.random.key(3), n)
    m = np.asarray(measure_batch(keys, tgt, uav, params))
    b_true = math.atan2(1e-9, -1000.0)
    assert np.all(m[:, 1] >= -math.pi) and np.all(m[:, 1] < math.pi)
    frac = np.mean(m[:, 1] < 0)
    assert abs(frac - 0.5) < 5 * 0.5 / math.sqrt(n)
    err = np.angle(np.exp(1j * (m[:, 1] - b_true)))  # circular difference
    sp = 1e-2 * math.pi
    assert abs(err.std() / sp - 1) < 5 * math.sqrt(1 / (2 * n))


@pytest.mark.parametrize("group", ["I", "II"])
@pytest.mark.parametrize("offset", [(30.0, -40.0), (600.0, 800.0), (-2500.0, 1200.0)])
def test_noisy_measurement_statistics(group, offset):
    """Range error / (sigma_r r^2) and bearing error / sigma_phi are standard normal
    and uncorrelated, N = 20000 (r from 112 m to 2.8 km, so a wrong power of r fails).

    Bounds (5 sigma of the sampling distribution): |mean| < 5/sqrt(N),
    |std - 1| < 5 sqrt(1/(2N)), |correlation| < 5/sqrt(N).
    """
    n = 20_000
    params = group_params(group)
    g = GROUPS[group]
    uav = jnp.array([12.0, -7.0])
    tgt = uav + jnp.array(offset)
    keys = jax.random.split(jax.random.key(4), n)
    m = np.asarray(measure_batch(keys, tgt, uav, params))
    d = np.asarray(offset)
    r = math.sqrt(d @ d + 100.0**2)
    b = math.atan2(d[1], d[0])
    e1 = (m[:, 0] - r) / (g.sigma_r * r**2)
    e2 = np.angle(np.exp(1j * (m[:, 1] - b))) / g.sigma_phi
    for e in (e1, e2):
        assert abs(e.mean()) < 5 / math.sqrt(n)
        assert abs(e.std() - 1) < 5 * math.sqrt(1 / (2 * n))
    assert abs(np.corrcoef(e1, e2)[0, 1]) < 5 / math.sqrt(n)
