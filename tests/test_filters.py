"""The optional filters ``ekf`` and ``cmkf-pred`` (kalman.py, next to the default ``cmkf``).

Oracles: NumPy re-implementations written from the docstrings in the *information*
form (``P+ = (P^-1 + Hx^T C^-1 Hx)^-1``, ``mu+ = mu + P+ Hx^T C^-1 nu``: a different
arrangement from the package's Joseph form), on random inputs, rtol 1e-10; a Monte
Carlo NEES test in a nearly linear-Gaussian case (far target, small noise), where
a correct EKF must be consistent, against the chi-square 95% band; and hypothesis
finiteness over the feasible space.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import stats

from helpers import finite
from igtrack_jax import dynamics, kalman, radar
from igtrack_jax.kalman import FILTERS, Filter, get_filter
from igtrack_jax.params import Config, PlannerConfig, default_P0
from igtrack_jax.scenarios import GROUPS, group_params, group_scenario


# ----------------------------------------------------------------- NumPy oracles


def np_wrap(x):
    """Wrap to (-pi, pi]."""
    return x - 2 * math.pi * math.ceil((x - math.pi) / (2 * math.pi))


def np_info_update(mu, P, Hx, C, nu):
    Ci = np.linalg.inv(C)
    Pp = np.linalg.inv(np.linalg.inv(P) + Hx.T @ Ci @ Hx)
    return mu + Pp @ Hx.T @ Ci @ nu, Pp


def np_ekf(mu, P, z, uav, p):
    """EKF on (r, b): h(x) = (sqrt(|d|^2 + h^2), atan2(d_y, d_x)), d = x[:2] - uav,
    Jacobian rows (d/r, 0, 0) and (-d_y, d_x, 0, 0)/(|d|^2 + eps^2),
    C = diag(sigma_r^2 r^4, sigma_phi^2) at the predicted r."""
    d = mu[:2] - uav
    n2 = float(d @ d)
    r = math.sqrt(n2 + p["altitude"] ** 2)
    b = math.atan2(d[1], d[0])
    q = n2 + p["eps"] ** 2
    Hx = np.array([[d[0] / r, d[1] / r, 0, 0], [-d[1] / q, d[0] / q, 0, 0]])
    C = np.diag([p["sigma_r"] ** 2 * r**4, p["sigma_phi"] ** 2])
    nu = np.array([z[0] - r, np_wrap(z[1] - b)])
    return np_info_update(mu, P, Hx, C, nu)


def np_cmkf_pred(mu, P, z, uav, p):
    """Converted position (floored ground range) with R = J C J^T at the
    noise-free measurement of the predicted offset."""
    h, eps = p["altitude"], p["eps"]
    rho_m = math.sqrt(max(z[0] ** 2 - h**2, eps**2))
    zc = uav + rho_m * np.array([math.cos(z[1]), math.sin(z[1])])
    d = mu[:2] - uav
    r = math.sqrt(float(d @ d) + h**2)
    b = math.atan2(d[1], d[0])
    rho = math.sqrt(max(r**2 - h**2, eps**2))
    c, s = math.cos(b), math.sin(b)
    J = np.array([[r / rho * c, -rho * s], [r / rho * s, rho * c]])
    R = J @ np.diag([r**4 * p["sigma_r"] ** 2, p["sigma_phi"] ** 2]) @ J.T
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    return np_info_update(mu, P, H, R, zc - mu[:2])


def _np_params(params):
    return {k: float(v) for k, v in params._asdict().items()}


def _random_case(rng, d_min=50.0, d_max=5000.0):
    uav = rng.uniform(-300, 300, 2)
    dist = math.exp(rng.uniform(math.log(d_min), math.log(d_max)))
    ang = rng.uniform(-math.pi, math.pi)
    mu = np.concatenate(
        [uav + dist * np.array([math.cos(ang), math.sin(ang)]), rng.normal(0, 10, 2)]
    )
    Qm, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    P = Qm @ np.diag(np.exp(rng.uniform(0, math.log(200), 4))) @ Qm.T
    P = 0.5 * (P + P.T)
    true_pos = mu[:2] + np.linalg.cholesky(P[:2, :2]) @ rng.normal(size=2)
    return mu, P, true_pos, uav


def test_registry():
    """cmkf stays the default; ekf and cmkf-pred are registered Filter pairs."""
    assert Config().filter == "cmkf"
    assert {"cmkf", "ekf", "cmkf-pred"} <= set(FILTERS)
    assert get_filter("ekf")[:2] == Filter(kalman.predict, kalman.ekf_update)[:2]
    assert get_filter("cmkf-pred")[:2] == Filter(kalman.predict, kalman.cmkf_pred_update)[:2]


def test_wrap_to_pi():
    """wrap_to_pi maps to (-pi, pi]: pi stays pi, -pi becomes pi (exact), and
    x - wrap(x) is a multiple of 2 pi (1e-12)."""
    x = np.array([-10.0, -math.pi, -1.0, 0.0, 1.0, math.pi, 3 * math.pi, 7.5])
    w = np.asarray(kalman.wrap_to_pi(jnp.asarray(x)))
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    assert w[1] == pytest.approx(math.pi, abs=1e-15) and w[5] == pytest.approx(math.pi, abs=1e-15)
    k = (x - w) / (2 * math.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)


_ekf = jax.jit(kalman.ekf_update)
_cmkf_pred = jax.jit(kalman.cmkf_pred_update)


@pytest.mark.parametrize("group", sorted(GROUPS))
@pytest.mark.parametrize("name", ["ekf", "cmkf-pred"])
def test_update_matches_numpy_information_form(group, name):
    """20 random cases per group (50 m - 5 km, random SPD prior, noisy measurement of a
    point drawn from the prior, bearings across the +-pi cut): mean and covariance
    equal the NumPy information-form oracle, rtol 1e-10 (atol 1e-10 of max|P| for
    near-zero off-diagonal entries)."""
    params = group_params(group)
    p = _np_params(params)
    rng = np.random.default_rng(700 + sorted(GROUPS).index(group))
    fn, oracle = (_ekf, np_ekf) if name == "ekf" else (_cmkf_pred, np_cmkf_pred)
    for _ in range(20):
        mu, P, true_pos, uav = _random_case(rng)
        r, b = np.asarray(radar.measure_clean(jnp.asarray(true_pos), jnp.asarray(uav), params))
        z = np.array(
            [r + p["sigma_r"] * r**2 * rng.normal(), np_wrap(b + p["sigma_phi"] * rng.normal())]
        )
        m_got, P_got = (np.asarray(x) for x in fn(mu, P, z, uav, params))
        m_want, P_want = oracle(mu, P, z, uav, p)
        np.testing.assert_allclose(m_got, m_want, rtol=1e-10, atol=1e-10 * np.abs(m_want).max())
        np.testing.assert_allclose(P_got, P_want, rtol=1e-10, atol=1e-10 * np.abs(P_want).max())


def _nees(err, P):
    return np.einsum("...i,...ij,...j->...", err, np.linalg.inv(P), err)


def test_ekf_nees_consistent_in_nearly_linear_case():
    """Single EKF update, target 3 km from the UAV, sigma_r = 1e-6 1/m (range std 9 m),
    sigma_phi = 1e-3 rad (3 m cross-range), prior position std ~2 m, velocity std 1 m/s:
    the truth is drawn from the prior and measured with the radar model; the
    average 4-state NEES over 4000 trials lies in the chi-square 95% band
    [chi2(0.025, 4N)/N, chi2(0.975, 4N)/N] = [3.913, 4.088] (measured: 3.964) (linearisation error
    here ~(2 m / 3 km)^2, far inside the band)."""
    params = group_params("I", sigma_r=1e-6, sigma_phi=1e-3)
    N = 4000
    key = jax.random.key(5)
    k1, k2 = jax.random.split(key)
    uav = jnp.array([0.0, 0.0])
    mu = jnp.array([3000.0 * math.cos(0.7), 3000.0 * math.sin(0.7), 10.0, -5.0])
    P = jnp.diag(jnp.array([4.0, 4.0, 1.0, 1.0]))
    truth = mu[None, :] + jax.random.normal(k1, (N, 4)) @ jnp.linalg.cholesky(P).T
    z = jax.vmap(lambda k, x: radar.measure(k, x[:2], uav, params))(jax.random.split(k2, N), truth)
    m_post, P_post = jax.vmap(lambda zz: kalman.ekf_update(mu, P, zz, uav, params))(z)
    nees = _nees(np.asarray(truth - m_post), np.asarray(P_post))
    lo, hi = stats.chi2.ppf([0.025, 0.975], 4 * N) / N
    print(f"\n[ekf nees] single update mean {nees.mean():.4f}, band [{lo:.4f}, {hi:.4f}]")
    assert lo <= nees.mean() <= hi


def test_ekf_nees_consistent_over_a_tracking_run():
    """25 predict/update steps of a constant-velocity truth with the filter's own
    process noise (q_truth = q_filter = 0.05), UAV fixed 3 km away, small radar
    noise as above, 1000 trials: the final-step average 4-state NEES lies in the
    chi-square 95% band [chi2(0.025, 4N)/N, chi2(0.975, 4N)/N] = [3.827, 4.177] (measured: 3.972)."""
    params = group_params("I", sigma_r=1e-6, sigma_phi=1e-3, q_filter=0.05, q_truth=0.05)
    N, K = 1000, 25
    uav = jnp.array([-3000.0, 0.0])
    P0 = jnp.diag(jnp.array([4.0, 4.0, 1.0, 1.0]))
    mu0 = jnp.array([0.0, 0.0, 5.0, 3.0])

    def trial(key):
        k0, kk = jax.random.split(key)
        x = mu0 + jnp.linalg.cholesky(P0) @ jax.random.normal(k0, (4,))

        def step(carry, k):
            x, m, P = carry
            km, kx = jax.random.split(k)
            z = radar.measure(km, x[:2], uav, params)
            m, P = kalman.ekf_update(m, P, z, uav, params)
            e = x - m
            nees = e @ jnp.linalg.solve(P, e)
            x = dynamics.rectilinear_step(kx, x, params)
            m, P = kalman.predict(m, P, params)
            return (x, m, P), nees

        _, nees = jax.lax.scan(step, (x, mu0, P0), jax.random.split(kk, K))
        return nees

    nees = np.asarray(jax.jit(jax.vmap(trial))(jax.random.split(jax.random.key(11), N)))
    lo, hi = stats.chi2.ppf([0.025, 0.975], 4 * N) / N
    print(
        f"\n[ekf nees] run: final step {nees[:, -1].mean():.4f}, all steps "
        f"{nees.mean():.4f}, band [{lo:.4f}, {hi:.4f}]"
    )
    assert lo <= nees[:, -1].mean() <= hi


# ------------------------------------------------------------------- finiteness

SETTINGS = settings(max_examples=50, deadline=None, derandomize=True)
PARAMS = {g: group_params(g) for g in sorted(GROUPS)}
_upd = {
    n: jax.jit(
        lambda m, P, z, u, p, f=get_filter(n).update: (
            f(m, P, z, u, p),
            jax.jacfwd(lambda mm: f(mm, P, z, u, p)[0])(m),
            jax.grad(lambda pp: jnp.sum(f(m, P, z, u, pp)[0]) + jnp.sum(f(m, P, z, u, pp)[1]))(p),
        )
    )
    for n in ("ekf", "cmkf-pred")
}


@SETTINGS
@given(
    name=st.sampled_from(["ekf", "cmkf-pred"]),
    group=st.sampled_from(sorted(GROUPS)),
    dist=st.floats(0.0, 2e4),
    ang=st.floats(-math.pi, math.pi),
    pred_off=st.floats(0.0, 20.0),
    range_factor=st.floats(0.5, 1.5),
    bearing_noise=st.floats(-0.1, 0.1),
)
@example(
    name="ekf", group="I", dist=0.0, ang=0.0, pred_off=0.0, range_factor=1.0, bearing_noise=0.0
)
@example(
    name="ekf", group="II", dist=0.0, ang=0.0, pred_off=0.0, range_factor=0.5, bearing_noise=0.1
)
@example(
    name="cmkf-pred",
    group="IV",
    dist=0.0,
    ang=0.0,
    pred_off=0.0,
    range_factor=0.5,
    bearing_noise=0.0,
)
@example(
    name="ekf", group="IV", dist=1e-7, ang=0.5, pred_off=0.0, range_factor=0.9, bearing_noise=0.05
)
@example(
    name="cmkf-pred",
    group="III",
    dist=2e4,
    ang=math.pi,
    pred_off=20.0,
    range_factor=1.5,
    bearing_noise=-0.1,
)
def test_updates_finite(name, group, dist, ang, pred_off, range_factor, bearing_noise):
    """From overhead (0 m, also with the *prediction* exactly overhead) to 20 km, ranges
    scaled 0.5-1.5 (the r_m < h region included), bearings perturbed: the posterior
    mean and covariance, the Jacobian of the mean w.r.t. the prior mean and the
    gradient w.r.t. every Params leaf are finite; the covariance is symmetric
    with positive eigenvalues."""
    params = PARAMS[group]
    uav = jnp.array([3.0, -4.0])
    tgt = uav + jnp.array([dist * math.cos(ang), dist * math.sin(ang)])
    r, b = radar.measure_clean(tgt, uav, params)
    z = jnp.stack([r * range_factor, radar.wrap_angle(b + bearing_noise)])
    prior = jnp.concatenate([tgt + pred_off * jnp.array([0.6, -0.8]), jnp.array([15.0, 0.0])])
    (m, P), jac, gp = _upd[name](prior, default_P0(), z, uav, params)
    assert finite((m, P, jac, gp))
    P = np.asarray(P)
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0.0


@pytest.mark.parametrize("name", ["ekf", "cmkf-pred"])
def test_closed_loop_runs_with_filter(name):
    """engine.run with Config(filter=name) (2 trials x 5 steps, groups II and IV): finite errors."""
    from igtrack_jax.engine import run

    for group in ("II", "IV"):
        out = run(
            group_scenario(group),
            group_params(group),
            Config(
                filter=name, trials=2, steps=5, max_horizon=3, planner=PlannerConfig(iterations=5)
            ),
        )
        assert np.all(np.isfinite(out.trajectory.error))
        assert np.all(np.isfinite(out.trajectory.estimate_cov))
