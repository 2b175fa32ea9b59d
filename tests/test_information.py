"""Fisher information of one radar measurement about the target position (eqs. 26, 32).

Oracles: the paper's closed-form determinant (eq. 32) times the documented model
regularisation factor, and eq. (26) assembled from ``jax.jacfwd`` of the
measurement function ``eta(s)`` and of its covariance ``C(s)`` (independent of the
package's hand-derived formula).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import information
from igtrack_jax.scenarios import GROUPS, group_params

fim = jax.jit(jax.vmap(information.fisher_information, in_axes=(0, None)))
fdet = jax.jit(jax.vmap(information.fisher_det, in_axes=(0, None)))
det2 = jax.jit(jax.vmap(information.det2))


def _offsets(rng, n, lo, hi):
    """Ground offsets with log-uniform distance in [lo, hi] m and uniform angle."""
    dist = np.exp(rng.uniform(math.log(lo), math.log(hi), n))
    ang = rng.uniform(-math.pi, math.pi, n)
    return np.stack([dist * np.cos(ang), dist * np.sin(ang)], axis=1)


def _eq32(d, sr, sp, h=100.0):
    """Eq. (32): det F = (8 r^2 sigma_r^2 + 1) / (r^6 sigma_r^2 sigma_phi^2)."""
    r2 = np.sum(d**2, axis=-1) + h**2
    return (8 * r2 * sr**2 + 1) / (r2**3 * sr**2 * sp**2)


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_det_equals_regularised_eq32(group):
    """det F = eq. 32 * (|d|^2/(|d|^2 + eps^2))^2 at 400 offsets from 1 mm to 20 km.

    fisher_det: rtol 1e-12 (same closed form, a few roundings).
    det2(fisher_information): rtol 1e-6. F = alpha d d^T + beta w w^T has eigenvalues
    alpha |d|^2 and beta |w|^2 whose ratio reaches ~1e8-1e9 at 1 mm (the bearing
    term dominates); the 2x2 determinant's cancellation error is about that condition
    number times 1e-16 (measured: 8e-8 in group II); 1e-6 leaves margin.
    """
    g = GROUPS[group]
    params = group_params(group)
    d = _offsets(np.random.default_rng(20), 400, 1e-3, 2e4)
    n2 = np.sum(d**2, axis=1)
    expected = _eq32(d, g.sigma_r, g.sigma_phi) * (n2 / (n2 + 1.0)) ** 2
    np.testing.assert_allclose(np.asarray(fdet(d, params)), expected, rtol=1e-12)
    F = fim(d, params)
    np.testing.assert_allclose(np.asarray(det2(F)), expected, rtol=1e-6)
    # det2 itself against NumPy's LU determinant (rtol 1e-6, same conditioning).
    np.testing.assert_allclose(np.asarray(det2(F)), np.linalg.det(np.asarray(F)), rtol=1e-6)


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_det_within_two_percent_of_eq32_beyond_10m(group):
    """For |d| >= 10 m, |det F / eq. 32 - 1| <= 2 % (docs/theory.md; the factor is
    (100/101)^2 = 0.9803 at exactly 10 m, so the bound is nearly tight there)."""
    g = GROUPS[group]
    params = group_params(group)
    d = _offsets(np.random.default_rng(21), 300, 10.0, 2e4)
    d = np.vstack([d, [[10.0, 0.0], [0.0, -10.0]]])
    ratio = np.asarray(fdet(d, params)) / _eq32(d, g.sigma_r, g.sigma_phi)
    assert np.all(np.abs(ratio - 1) <= 0.02)
    ratio_fim = np.asarray(det2(fim(d, params))) / _eq32(d, g.sigma_r, g.sigma_phi)
    assert np.all(np.abs(ratio_fim - 1) <= 0.02)


def test_overhead_carries_no_information_but_is_finite():
    """At d = 0: F = 0 and det F = 0 exactly (the bearing term vanishes, range term
    has d d^T = 0); gradients of det F and of F are finite (exact zeros at d = 0)."""
    params = group_params("II")
    d0 = jnp.zeros(2)
    np.testing.assert_array_equal(np.asarray(information.fisher_information(d0, params)), 0.0)
    assert float(information.fisher_det(d0, params)) == 0.0
    gdet = jax.grad(information.fisher_det)(d0, params)
    jF = jax.jacfwd(information.fisher_information)(d0, params)
    assert np.all(np.isfinite(np.asarray(gdet))) and np.all(np.isfinite(np.asarray(jF)))


def _eq26(s, p, sigma_r, sigma_phi, h=100.0):
    """Eq. (26) for a Gaussian with mean eta(s) and covariance C(s), s = target position.

    [F]_ij = (d eta/d s_i)^T C^-1 (d eta/d s_j) + 1/2 tr(C^-1 dC/ds_i C^-1 dC/ds_j),
    derivatives by jax.jacfwd of
    eta(s) = (sqrt(|s - p|^2 + h^2), atan2(s_y - p_y, s_x - p_x)),
    C(s) = diag(r(s)^4 sigma_r^2, sigma_phi^2).
    """

    def eta(s):
        d = s - p
        return jnp.stack([jnp.sqrt(d @ d + h**2), jnp.arctan2(d[1], d[0])])

    def cov(s):
        r = eta(s)[0]
        return jnp.diag(jnp.stack([r**4 * sigma_r**2, sigma_phi**2 + 0.0 * r]))

    J = jax.jacfwd(eta)(s)  # (2 measurements, 2 coordinates)
    dC = jax.jacfwd(cov)(s)  # (2, 2, 2 coordinates)
    Ci = jnp.linalg.inv(cov(s))
    mean_term = J.T @ Ci @ J
    cov_term = 0.5 * jnp.einsum("ab,bci,cd,daj->ij", Ci, dC, Ci, dC)
    return mean_term + cov_term


eq26 = jax.jit(jax.vmap(_eq26, in_axes=(0, 0, None, None)))


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_fim_equals_eq26_from_autodiff(group):
    """F(d) equals eq. (26) built by autodiff, away from overhead.

    (a) eps = 1e-12 m (regularisation negligible: relative effect eps^2/|d|^2 <= 1e-24)
        at |d| in [1 m, 20 km]: rtol 1e-9 on each entry relative to ||F||_2.
    (b) the default eps = 1 m at |d| in [1 km, 20 km]: only the bearing term
        changes, by a relative factor 1 - (|d|^2/(|d|^2 + 1))^2 <= 2e-6, so the
        tolerance is 2.1e-6 relative to ||F||_2.
    """
    g = GROUPS[group]
    rng = np.random.default_rng(22)
    for eps, lo, tol in [(1e-12, 1.0, 1e-9), (1.0, 1e3, 2.1e-6)]:
        params = group_params(group, eps=eps)
        d = _offsets(rng, 200, lo, 2e4)
        p = rng.uniform(-3000, 3000, (200, 2))
        got = np.asarray(fim(d, params))
        ref = np.asarray(eq26(p + d, p, g.sigma_r, g.sigma_phi))
        scale = np.linalg.norm(ref, ord=2, axis=(1, 2))[:, None, None]
        assert np.all(np.abs(got - ref) <= tol * scale), np.max(np.abs(got - ref) / scale)
        # Symmetric positive semidefinite by construction of eq. (26).
        np.testing.assert_array_equal(got, np.swapaxes(got, 1, 2))
        assert np.all(np.linalg.eigvalsh(ref) > 0)
