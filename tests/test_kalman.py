"""Converted-measurement Kalman filter (eqs. 7-13, 18; docs/theory.md).

Oracles: ``jax.jacfwd`` of the conversion written independently, the documented model
formulas written out in NumPy, the information-form KF update with explicit
inverses (NumPy), and a Monte Carlo NEES bound for the converted measurement.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from igtrack_jax.motions import truth_step
from igtrack_jax import dynamics, kalman, radar
from igtrack_jax.scenarios import GROUPS, group_params, group_scenario

H_ALT = 100.0
EPS = 1.0
#: Slant range below which the ground range is floored at eps: r^2 - h^2 < eps^2.
R_FLOOR = math.sqrt(H_ALT**2 + EPS**2)


def _np_R(r_m, b, sr, sp, h=H_ALT, eps=EPS):
    """docs/theory.md in NumPy: R = J C_m J^T with the floored rho_m."""
    rho = math.sqrt(max(r_m**2 - h**2, eps**2))
    c, s = math.cos(b), math.sin(b)
    J = np.array([[r_m / rho * c, -rho * s], [r_m / rho * s, rho * c]])
    C = np.diag([r_m**4 * sr**2, sp**2])
    return J, J @ C @ J.T, rho


def _spd(rng, n, scale):
    """A random symmetric positive definite n x n matrix, eigenvalues in scale*[0.1, 10]."""
    Qm, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return Qm @ np.diag(scale * np.exp(rng.uniform(math.log(0.1), math.log(10), n))) @ Qm.T


def _info_update(mu, P, z, R):
    """Information-form KF update with H = [I 0] (NumPy, explicit inverses):
    P+ = (P^-1 + H^T R^-1 H)^-1, mu+ = P+ (P^-1 mu + H^T R^-1 z)."""
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    Pi, Ri = np.linalg.inv(P), np.linalg.inv(R)
    Pp = np.linalg.inv(Pi + H.T @ Ri @ H)
    return Pp @ (Pi @ mu + H.T @ Ri @ z), Pp


def test_ground_range_floor():
    """rho_m = sqrt(r_m^2 - h^2) above the floor, eps below it (rtol 1e-14)."""
    params = group_params("I")
    r = np.array([20.0, 99.0, 100.0, 100.004, R_FLOOR + 1e-6, 100.1, 150.0, 3000.0])
    got = np.asarray(jax.vmap(kalman.ground_range, in_axes=(0, None))(r, params))
    expected = np.sqrt(np.maximum(r**2 - H_ALT**2, EPS**2))
    np.testing.assert_allclose(got, expected, rtol=1e-14)
    assert np.all(got[:4] == 1.0)


def _z_conv(m, h=H_ALT):
    """The unfloored conversion z(r_m, b_m) = sqrt(r_m^2 - h^2) (cos b_m, sin b_m)."""
    rho = jnp.sqrt(m[0] ** 2 - h**2)
    return rho * jnp.stack([jnp.cos(m[1]), jnp.sin(m[1])])


def _pkg_jacobian(r, b, params):
    rho = kalman.ground_range(r, params)
    return kalman.conversion_jacobian(r, rho, jnp.cos(b), jnp.sin(b))


pkg_jacobian = jax.jit(jax.vmap(_pkg_jacobian, in_axes=(0, 0, None)))


def test_conversion_jacobian_matches_autodiff_outside_floor():
    """Outside the floored region, J equals jax.jacfwd of z(r_m, b_m).

    300 draws with r_m from 1.001 R_floor (r/rho ~ 22) to 20 km; rtol 1e-11 of ||J||_2.
    """
    params = group_params("I")
    rng = np.random.default_rng(30)
    r = np.concatenate(
        [np.exp(rng.uniform(math.log(R_FLOOR * 1.001), math.log(2e4), 298)), [R_FLOOR * 1.001, 2e4]]
    )
    b = rng.uniform(-math.pi, math.pi, 300)
    got = np.asarray(pkg_jacobian(r, b, params))
    ref = np.asarray(jax.vmap(jax.jacfwd(_z_conv))(jnp.stack([r, b], axis=1)))
    scale = np.linalg.norm(ref, ord=2, axis=(1, 2))[:, None, None]
    assert np.all(np.abs(got - ref) <= 1e-11 * scale)


def test_conversion_jacobian_in_floored_region_follows_spec():
    """Inside the floor (r_m < sqrt(h^2 + eps^2)), J = [[(r/eps) c, -eps s], [(r/eps) s, eps c]]
    (the documented formula, not the zero derivative of the floor); rtol 1e-14."""
    params = group_params("II")
    rng = np.random.default_rng(31)
    r = rng.uniform(20.0, 100.004, 100)
    b = rng.uniform(-math.pi, math.pi, 100)
    got = np.asarray(pkg_jacobian(r, b, params))
    ref = np.stack([_np_R(ri, bi, 8e-4, 1e-2 * math.pi)[0] for ri, bi in zip(r, b)])
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-14)
    # Range column nonzero: the floor's own derivative (0) is not used.
    assert np.all(np.linalg.norm(got[:, :, 0], axis=1) > 10.0)


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_convert_and_converted_cov(group):
    """convert: z = uav + rho_m (cos b, sin b), R = J C_m J^T with C_m at the measured
    range (NumPy oracle), both sides of the floor; rtol 1e-12 (R relative to ||R||_2)."""
    g = GROUPS[group]
    params = group_params(group)
    rng = np.random.default_rng(32)
    r = np.concatenate([rng.uniform(30.0, 100.004, 20), rng.uniform(100.01, 8000.0, 80)])
    b = rng.uniform(-math.pi, math.pi, 100)
    uav = rng.uniform(-1000, 1000, (100, 2))
    z, R = jax.jit(jax.vmap(kalman.convert, in_axes=(0, 0, None)))(np.stack([r, b], 1), uav, params)
    z, R = np.asarray(z), np.asarray(R)
    for i in range(100):
        _, Rref, rho = _np_R(r[i], b[i], g.sigma_r, g.sigma_phi)
        zref = uav[i] + rho * np.array([math.cos(b[i]), math.sin(b[i])])
        np.testing.assert_allclose(z[i], zref, rtol=1e-13, atol=1e-10)
        assert np.max(np.abs(R[i] - Rref)) <= 1e-12 * np.linalg.norm(Rref, 2)
        np.testing.assert_array_equal(R[i], R[i].T)


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_predicted_cov_is_R_at_noise_free_measurement(group):
    """predicted_cov(d) = R at r = sqrt(|d|^2 + h^2), b = atan2(d_y, d_x) (NumPy oracle),
    including |d| < eps (floored) and d = 0 (bearing atan2(0, 0) = 0); rtol 1e-12.

    Within kalman.DIRECTION_GUARD_M (1e-6 m) of overhead the package documents a fixed
    bearing 0 instead of atan2 (so gradients stay finite); there the oracle uses b = 0.
    """
    g = GROUPS[group]
    params = group_params(group)
    rng = np.random.default_rng(33)
    dist = np.concatenate(
        [[0.0, 1e-9, 2e-6, 0.999, 1.001], np.exp(rng.uniform(0, math.log(2e4), 95))]
    )
    ang = rng.uniform(-math.pi, math.pi, 100)
    d = np.stack([dist * np.cos(ang), dist * np.sin(ang)], 1)
    d[0] = 0.0
    R = np.asarray(jax.jit(jax.vmap(kalman.predicted_cov, in_axes=(0, None)))(d, params))
    for i in range(100):
        r = math.sqrt(d[i] @ d[i] + H_ALT**2)
        b = math.atan2(d[i, 1], d[i, 0]) if dist[i] > kalman.DIRECTION_GUARD_M else 0.0
        _, Rref, _ = _np_R(r, b, g.sigma_r, g.sigma_phi)
        assert np.max(np.abs(R[i] - Rref)) <= 1e-12 * np.linalg.norm(Rref, 2), i


def test_predict_matches_numpy():
    """predict: (A mu, A P A^T + Q(q_filter)) with the closed-form A, Q; rtol 1e-13."""
    params = group_params("III")
    rng = np.random.default_rng(34)
    mu, P = rng.normal(size=4) * 100, _spd(rng, 4, 50.0)
    T, q = 0.5, 5.0
    A = np.block([[np.eye(2), T * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    Q = q * np.block(
        [[T**3 / 3 * np.eye(2), T**2 / 2 * np.eye(2)], [T**2 / 2 * np.eye(2), T * np.eye(2)]]
    )
    m2, P2 = kalman.predict(jnp.asarray(mu), jnp.asarray(P), params)
    np.testing.assert_allclose(np.asarray(m2), A @ mu, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(P2), A @ P @ A.T + Q, rtol=1e-13)


def test_linear_update_equals_information_form():
    """Joseph-form update (package) vs the information form (NumPy), 200 random
    problems with prior/measurement scales from 1e-2 to 1e4 m^2.

    Tolerance: 1e-9 relative to ||P+||_2 (covariance) and to the prior std scale
    (mean); both forms are exact in exact arithmetic and the problems have
    condition numbers <= ~1e8.
    """
    rng = np.random.default_rng(35)
    upd = jax.jit(kalman.linear_update)
    for _ in range(200):
        sP, sR = 10.0 ** rng.uniform(-1, 3), 10.0 ** rng.uniform(-2, 4)
        P, R = _spd(rng, 4, sP), _spd(rng, 2, sR)
        mu = rng.normal(size=4) * 100
        z = mu[:2] + rng.normal(size=2) * math.sqrt(sR)
        m_ref, P_ref = _info_update(mu, P, z, R)
        m, Pn = upd(jnp.asarray(mu), jnp.asarray(P), jnp.asarray(z), jnp.asarray(R))
        m, Pn = np.asarray(m), np.asarray(Pn)
        assert np.max(np.abs(Pn - P_ref)) <= 1e-9 * np.linalg.norm(P_ref, 2)
        assert np.max(np.abs(m - m_ref)) <= 1e-9 * (np.abs(mu).max() + math.sqrt(sP * 10))


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_cmkf_update_equals_information_form_on_converted_measurement(group):
    """cmkf_update = information-form update with the NumPy (z, R) of docs/theory.md, on
    realistic priors (P0 and a predicted P0) and measurements from 30 m to 5 km,
    floored ones included; tolerance 1e-8 relative to ||P+||_2 (condition up to ~1e10
    in the floored region, where R has a centimetre cross-bearing std)."""
    g = GROUPS[group]
    params = group_params(group)
    rng = np.random.default_rng(36)
    upd = jax.jit(kalman.cmkf_update)
    P0 = np.diag([100.0, 100.0, 25.0, 25.0])
    for i in range(60):
        r = rng.uniform(60.0, 100.004) if i < 15 else rng.uniform(100.01, 5000.0)
        b = rng.uniform(-math.pi, math.pi)
        uav = rng.uniform(-500, 500, 2)
        mu = np.concatenate(
            [
                uav
                + math.sqrt(max(r**2 - 1e4, 1.0)) * np.array([math.cos(b), math.sin(b)])
                + rng.normal(size=2) * 10,
                rng.normal(size=2) * 5,
            ]
        )
        P = P0 if i % 2 else np.asarray(kalman.predict(jnp.asarray(mu), jnp.asarray(P0), params)[1])
        _, R, rho = _np_R(r, b, g.sigma_r, g.sigma_phi)
        z = uav + rho * np.array([math.cos(b), math.sin(b)])
        m_ref, P_ref = _info_update(mu, P, z, R)
        m, Pn = upd(jnp.asarray(mu), jnp.asarray(P), jnp.array([r, b]), jnp.asarray(uav), params)
        m, Pn = np.asarray(m), np.asarray(Pn)
        assert np.max(np.abs(Pn - P_ref)) <= 1e-8 * np.linalg.norm(P_ref, 2), i
        assert np.max(np.abs(m - m_ref)) <= 1e-8 * (np.abs(mu).max() + 30.0), i


@jax.jit
def _run_filter(init, keys, sc, params):
    """Predict/update on simulated radar data; the UAV flies straight (a = phi = 0).

    Compiled once for all groups (scenario and params are traced arguments)."""

    def body(carry, key):
        x, s, mu, P, first = carry
        m = radar.measure(key[0], x[:2], s[:2], params)
        mu_p, P_p = kalman.predict(mu, P, params)
        mu_p = jnp.where(first, mu, mu_p)  # no prediction before the first update
        P_p = jnp.where(first, P, P_p)
        mu, P = kalman.cmkf_update(mu_p, P_p, m, s[:2], params)
        x, _ = truth_step(key[1], x, jnp.zeros(2), sc, params)
        s = dynamics.uav_step(s, jnp.zeros(2), params)
        return (x, s, mu, P, jnp.array(False)), (P, mu, m[0])

    _, out = jax.lax.scan(body, init, keys)
    return out


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_filter_posteriors_symmetric_positive_definite(group):
    """100 predict/update steps on simulated radar data (UAV flying straight over the
    target's track, so |d| gets small and group II/IV produce floored steps):
    every posterior covariance is symmetric (rtol 1e-12 of ||P||) with all
    eigenvalues > 0, and the mean stays finite."""
    params = group_params(group)
    sc = group_scenario(group)
    keys = jax.random.split(jax.random.key(37), (100, 2))
    init = (
        sc.target0,
        sc.uav0,
        sc.target0 + jnp.array([5.0, -5.0, 1.0, 1.0]),
        sc.P0,
        jnp.array(True),
    )
    Ps, mus, rms = _run_filter(init, keys, sc, params)
    Ps, mus = np.asarray(Ps), np.asarray(mus)
    norms = np.linalg.norm(Ps, 2, axis=(1, 2))
    assert np.all(np.abs(Ps - np.swapaxes(Ps, 1, 2)).max(axis=(1, 2)) <= 1e-12 * norms)
    assert np.all(np.linalg.eigvalsh(Ps).min(axis=1) > 0)
    assert np.all(np.isfinite(mus))
    if group in ("II", "IV"):
        # The scenario really exercises the floored conversion.
        assert np.any(np.asarray(rms) < R_FLOOR)


def test_converted_measurement_error_has_covariance_R():
    """Monte Carlo, group I, d = (150, 200) m (r = 269 m, range std 7.2 m, bearing std
    3.9 m: the conversion is close to linear). e = convert(measure(...)).z - truth,
    N = 20000:

    * NEES with R at the noise-free measurement (predicted_cov(d)): sum e^T R^-1 e
      inside the chi-square(2N) central 1 - 1e-6 interval; each mean component within
      5 sigma (sqrt(R_ii / N); the conversion's own radial bias, about
      -rho sigma_phi^2 / 2 - h^2 sigma_rho^2 / (2 rho^3) = -0.05 m, is ~1 sigma of it);
      sample covariance entries within 5 sigma of R (sampling std
      sqrt((R_ii R_jj + R_ij^2) / N)). Measured: mean NEES 1.978 (2 +- 0.014).
    * with the package's R from the *measured* range (the paper's choice) the mean
      NEES is within 10 % of 2: using r_m instead of r in R changes it by terms of
      order 63 (sigma_r r)^2 / 2 ~ 2 % here. Measured: 2.003.
    """
    n = 20_000
    params = group_params("I")
    uav = jnp.array([10.0, -20.0])
    d = np.array([150.0, 200.0])
    tgt = uav + jnp.asarray(d)
    keys = jax.random.split(jax.random.key(38), n)

    def one(key):
        return kalman.convert(radar.measure(key, tgt, uav, params), uav, params)

    z, R_meas = jax.jit(jax.vmap(one))(keys)
    e = np.asarray(z) - np.asarray(tgt)
    R = np.asarray(kalman.predicted_cov(jnp.asarray(d), params))
    Ri = np.linalg.inv(R)
    nees = np.einsum("ni,ij,nj->n", e, Ri, e)
    lo, hi = stats.chi2.ppf([0.5e-6, 1 - 0.5e-6], df=2 * n)
    assert lo < nees.sum() < hi, nees.mean()
    assert np.all(np.abs(e.mean(axis=0)) < 5 * np.sqrt(np.diag(R) / n))
    S = np.cov(e.T)
    sd = np.sqrt((np.outer(np.diag(R), np.diag(R)) + R**2) / n)
    assert np.all(np.abs(S - R) < 5 * sd), (S, R)
    nees_meas = np.einsum("ni,nij,nj->n", e, np.linalg.inv(np.asarray(R_meas)), e)
    assert abs(nees_meas.mean() / 2 - 1) < 0.10, nees_meas.mean()
