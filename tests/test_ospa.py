"""OSPA and GOSPA against hand-derived cases and a NumPy reference (brute force over
permutations, written from the definitions), the per-target error, lost tracks and
NEES, and finite derivatives where points coincide.

Tolerances: hand cases 1e-12 relative; the reference, 1e-10 relative (the same sums in
another order).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax.metrics import position_nees
from igtrack_jax.ospa import (
    OSPA_CUTOFF,
    OSPA_ORDER,
    gospa,
    lost_tracks,
    ospa,
    target_errors,
    target_nees,
)


def _pts(*xy):
    return jnp.asarray(np.array(xy, float).reshape(-1, 2))


def test_hand_derived_cases():
    c, p = 20.0, 2.0
    # one pair 5 m apart
    assert float(ospa(_pts(0, 0), _pts(3, 4), c=c, p=p)) == pytest.approx(5.0, rel=1e-12)
    assert float(gospa(_pts(0, 0), _pts(3, 4), c=c, p=p)) == pytest.approx(5.0, rel=1e-12)
    # a matched point and a missed target: OSPA sqrt((0 + c^2) / 2), GOSPA sqrt(c^2 / 2)
    X, Y = _pts(0, 0, 100, 0), _pts(0, 0)
    assert float(ospa(X, Y, c=c, p=p)) == pytest.approx(np.sqrt(200.0), rel=1e-12)
    assert float(gospa(X, Y, c=c, p=p)) == pytest.approx(np.sqrt(200.0), rel=1e-12)
    # beyond the cut-off: OSPA c, GOSPA c (one pair at c^p = two unassigned at c^p / 2)
    assert float(ospa(_pts(0, 0), _pts(50, 0), c=c, p=p)) == pytest.approx(c, rel=1e-12)
    assert float(gospa(_pts(0, 0), _pts(50, 0), c=c, p=p)) == pytest.approx(c, rel=1e-12)
    # the optimal pairing, not the listed order: swapped lists give 1 m errors
    X, Y = _pts(0, 0, 10, 0), _pts(11, 0, 1, 0)
    assert float(ospa(X, Y, c=c, p=p)) == pytest.approx(1.0, rel=1e-12)
    assert float(gospa(X, Y, c=c, p=p)) == pytest.approx(np.sqrt(2.0), rel=1e-12)
    # order 1: the mean (OSPA) and the sum (GOSPA) of the errors
    X, Y = _pts(0, 0, 10, 0), _pts(3, 0, 10, 4)
    assert float(ospa(X, Y, c=c, p=1.0)) == pytest.approx(3.5, rel=1e-12)
    assert float(gospa(X, Y, c=c, p=1.0)) == pytest.approx(7.0, rel=1e-12)
    # empty sets (all masked)
    none = jnp.zeros(2, bool)
    assert float(ospa(X, Y, none, none)) == 0.0 and float(gospa(X, Y, none, none)) == 0.0
    # masks: one masked estimate leaves one missed target
    m = jnp.array([True, False])
    assert float(gospa(X, Y, m, None, c=c, p=1.0)) == pytest.approx(3.0 + c / 2, rel=1e-12)
    assert float(ospa(X, Y, m, None, c=c, p=1.0)) == pytest.approx((3.0 + c) / 2, rel=1e-12)
    assert (OSPA_CUTOFF, OSPA_ORDER) == (20.0, 2.0)


def _reference(X, Y, c, p, gospa_penalty):
    """From the definitions: the smaller set's points assigned injectively into the
    larger's, every injection tried."""
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    if len(X) > len(Y):
        X, Y = Y, X
    m, n = len(X), len(Y)
    if n == 0:
        return 0.0
    best = np.inf
    for perm in itertools.permutations(range(n), m):
        cost = sum(min(np.linalg.norm(X[i] - Y[j]), c) ** p for i, j in enumerate(perm))
        best = min(best, cost)
    best = 0.0 if m == 0 else best
    if gospa_penalty:
        return (best + c**p / 2 * (n - m)) ** (1 / p)
    return ((best + c**p * (n - m)) / n) ** (1 / p)


@pytest.mark.parametrize("p", [1.0, 2.0, 3.0])
def test_against_the_numpy_reference(p):
    rng = np.random.default_rng(int(p))
    c = 15.0
    f_ospa = jax.jit(lambda X, Y, a, b: ospa(X, Y, a, b, c=c, p=p))
    f_gospa = jax.jit(lambda X, Y, a, b: gospa(X, Y, a, b, c=c, p=p))
    for _ in range(25):
        X = rng.normal(0, 12, (4, 2))
        Y = X + rng.normal(0, 6, (4, 2))
        a, b = rng.random(4) < 0.75, rng.random(4) < 0.75
        args = (jnp.asarray(X), jnp.asarray(Y), jnp.asarray(a), jnp.asarray(b))
        want_o = _reference(X[a], Y[b], c, p, False)
        want_g = _reference(X[a], Y[b], c, p, True)
        assert float(f_ospa(*args)) == pytest.approx(want_o, rel=1e-10, abs=1e-12)
        assert float(f_gospa(*args)) == pytest.approx(want_g, rel=1e-10, abs=1e-12)


def test_per_target_error_lost_tracks_and_nees():
    est = jnp.array([[3.0, 4.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0], [30.0, 0.0, 0.0, 0.0]])
    tru = jnp.zeros((3, 4))
    np.testing.assert_allclose(np.asarray(target_errors(est, tru)), [5.0, 0.0, 30.0])
    np.testing.assert_array_equal(
        np.asarray(lost_tracks(target_errors(est, tru))), [False, False, True]
    )
    covs = jnp.stack([jnp.diag(jnp.array([1.0, 4.0, 1.0, 1.0]))] * 3)
    np.testing.assert_allclose(np.asarray(target_nees(est, covs, tru)), [9 + 4, 0.0, 900.0])
    np.testing.assert_array_equal(
        np.asarray(target_nees(est, covs, tru)), np.asarray(position_nees(est, covs, tru))
    )


def test_derivatives_are_finite_where_points_coincide():
    X = _pts(0, 0, 10, 0)
    for fn in (ospa, gospa):
        g = jax.grad(lambda X: fn(X, X))(X)
        assert np.all(np.isfinite(np.asarray(g)))
    g = jax.grad(lambda e: jnp.sum(target_errors(e, jnp.zeros((2, 4)))))(jnp.zeros((2, 4)))
    assert np.all(np.isfinite(np.asarray(g)))
