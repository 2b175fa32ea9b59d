"""UAV kinematics (eq. 1), constant-velocity model (eqs. 2-3) and truth motion (docs/theory.md).

Oracles: hand computation with Python's ``math`` (UAV step), the documented closed form
and Van Loan's matrix-exponential discretisation (A, Q), the analytic circle and
straight line (truth motion), and sample-covariance bounds (process noise).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from scipy import stats

from igtrack_jax import dynamics
from igtrack_jax.motions import truth_step
from igtrack_jax.params import as_params
from igtrack_jax.scenarios import group_params, motion_scenario

# Rounding-level tolerance for a handful of float64 operations.
RTOL_EXACT = 1e-13

uav_step = jax.jit(dynamics.uav_step)


def _hand_step(s, u, T=0.5, g=9.81, v_min=25.0, v_max=35.0):
    """Eq. (1) written out with Python floats (the docs/theory.md formulas)."""
    x, y, v, th = s
    a, phi = u
    return [
        x + v * T * math.cos(th),
        y + v * T * math.sin(th),
        min(max(v + a * T, v_min), v_max),
        th + g * T * math.tan(phi) / v,
    ]


@pytest.mark.parametrize(
    "s, u",
    [
        ((10.0, -5.0, 30.0, 0.3), (2.0, 0.2)),  # speed inside the bounds: 31
        ((0.0, 50.0, 30.0, 0.0), (0.0, 0.0)),  # straight and level
        ((-3.0, 7.0, 34.0, -1.2), (5.0, 0.5)),  # 36.5 clipped to v_max = 35
        ((1.0, 2.0, 26.0, 2.5), (-5.0, -0.7)),  # 23.5 clipped to v_min = 25
        ((0.0, 0.0, 25.0, 3.1), (0.0, math.pi / 4)),  # heading leaves [-pi, pi)
    ],
)
def test_uav_step_matches_hand_computation(s, u):
    """Every component of eq. (1) against the written-out formula, rtol 1e-13."""
    params = as_params()
    got = np.asarray(uav_step(jnp.array(s), jnp.array(u), params))
    np.testing.assert_allclose(got, _hand_step(s, u), rtol=RTOL_EXACT, atol=1e-12)


def test_uav_step_clips_speed_at_both_bounds():
    """v' = clip(v + a T, 25, 35): exactly the bound when exceeded (tolerance 0)."""
    params = as_params()
    up = uav_step(jnp.array([0.0, 0.0, 34.0, 0.0]), jnp.array([5.0, 0.0]), params)
    down = uav_step(jnp.array([0.0, 0.0, 26.0, 0.0]), jnp.array([-5.0, 0.0]), params)
    inside = uav_step(jnp.array([0.0, 0.0, 30.0, 0.0]), jnp.array([4.0, 0.0]), params)
    assert float(up[2]) == 35.0
    assert float(down[2]) == 25.0
    assert float(inside[2]) == 32.0  # 30 + 4 * 0.5, exact in binary
    # Custom bounds are honoured (they are Params leaves, not constants).
    p2 = as_params(v_min=10.0, v_max=12.0)
    assert float(uav_step(jnp.array([0.0, 0.0, 11.0, 0.0]), jnp.array([5.0, 0.0]), p2)[2]) == 12.0
    assert float(uav_step(jnp.array([0.0, 0.0, 11.0, 0.0]), jnp.array([-5.0, 0.0]), p2)[2]) == 10.0


def test_uav_turn_and_position_use_pre_update_speed_and_heading():
    """theta' uses v (not v'), x' uses v and theta (not v', theta'); rtol 1e-13.

    With v = 34, a = 5 the post-update speed would be 35 (clipped) or 36.5; the
    three candidate turn rates differ by > 2 %, far above the tolerance.
    """
    params = as_params()
    s = jnp.array([0.0, 0.0, 34.0, 0.4])
    u = jnp.array([5.0, 0.6])
    out = np.asarray(uav_step(s, u, params))
    turn = 9.81 * 0.5 * math.tan(0.6)
    assert out[3] == pytest.approx(0.4 + turn / 34.0, rel=RTOL_EXACT)
    assert abs(out[3] - (0.4 + turn / 35.0)) > 1e-3
    assert out[0] == pytest.approx(34.0 * 0.5 * math.cos(0.4), rel=RTOL_EXACT)
    assert out[1] == pytest.approx(34.0 * 0.5 * math.sin(0.4), rel=RTOL_EXACT)


def test_uav_heading_is_not_wrapped():
    """100 steps at full bank: theta = 100 g T tan(pi/4) / v = 16.35 rad, not wrapped.

    Tolerance 1e-11 absolute (100 additions of a ~0.16 rad increment).
    """
    params = as_params()
    u = jnp.array([0.0, math.pi / 4])

    def body(s, _):
        s = dynamics.uav_step(s, u, params)
        return s, s[3]

    _, thetas = jax.jit(lambda s0: jax.lax.scan(body, s0, None, length=100))(
        jnp.array([0.0, 0.0, 30.0, 0.0])
    )
    inc = 9.81 * 0.5 * math.tan(math.pi / 4) / 30.0
    expected = inc * np.arange(1, 101)
    np.testing.assert_allclose(np.asarray(thetas), expected, rtol=0, atol=1e-11)
    assert thetas[-1] > 2 * math.pi


@pytest.mark.parametrize("dt", [0.5, 0.1, 1.3])
def test_transition_matrix_closed_form(dt):
    """A = [[I, T I], [0, I]] (eq. 3), exact; and A^n = [[I, nT I], [0, I]] (rtol 1e-13)."""
    T = dt
    expected = np.array([[1, 0, T, 0], [0, 1, 0, T], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    A = np.asarray(dynamics.transition_matrix(jnp.asarray(dt)))
    np.testing.assert_array_equal(A, expected)
    An = np.linalg.matrix_power(A, 7)
    np.testing.assert_allclose(An[:2, 2:], 7 * T * np.eye(2), rtol=RTOL_EXACT)


@pytest.mark.parametrize("q, dt", [(1.0, 0.5), (5.0, 0.5), (0.01, 0.5), (2.3, 1.7)])
def test_process_noise_closed_form_and_van_loan(q, dt):
    """Q(q) equals the documented closed form (rtol 1e-14) and Van Loan's discretisation
    of continuous white-noise acceleration of intensity q (rtol 1e-10, expm accuracy).
    """
    T = dt
    I2 = np.eye(2)
    closed = q * np.block([[T**3 / 3 * I2, T**2 / 2 * I2], [T**2 / 2 * I2, T * I2]])
    Q = np.asarray(dynamics.process_noise(jnp.asarray(q), jnp.asarray(dt)))
    np.testing.assert_allclose(Q, closed, rtol=1e-14)

    # Van Loan (1978): M = [[-F, G q G^T], [0, F^T]] T, expm(M) = [[., B12], [0, B22]],
    # Phi = B22^T, Q_d = Phi B12.
    F = np.block([[np.zeros((2, 2)), I2], [np.zeros((2, 2)), np.zeros((2, 2))]])
    G = np.vstack([np.zeros((2, 2)), I2])
    M = np.block([[-F, q * G @ G.T], [np.zeros((4, 4)), F.T]]) * T
    E = scipy.linalg.expm(M)
    Phi = E[4:, 4:].T
    Qd = Phi @ E[:4, 4:]
    np.testing.assert_allclose(
        Phi, np.asarray(dynamics.transition_matrix(jnp.asarray(dt))), rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(Q, Qd, rtol=1e-10, atol=1e-14)


def test_circular_truth_stays_on_circle():
    """Circular truth (radius 200 m, omega = 0.1 rad/s CCW from (0, 200)) over 100 steps.

    Radius and speed 20 m/s to 1e-9 (relative); the position equals the analytic
    200 (cos(pi/2 + omega T k), sin(...)) to 1e-9 * 200 m; velocity is omega x position.
    ``motions.truth_step`` with the circular motion gives the same path (tolerance 0:
    the other motions' branches must be discarded).
    """
    sc = motion_scenario("circular")
    params = group_params("III")
    keys = jax.random.split(jax.random.key(0), 100)

    def body(x, key):
        a = dynamics.circular_step(x, sc, params)
        b, _ = truth_step(key, x, jnp.zeros(2), sc, params)
        return a, (a, b)

    _, (path, path_truth) = jax.jit(lambda x0: jax.lax.scan(body, x0, keys))(sc.target0)
    path = np.asarray(path)
    k = np.arange(1, 101)
    ang = math.pi / 2 + 0.1 * 0.5 * k
    expected = 200.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    radius = np.hypot(path[:, 0], path[:, 1])
    speed = np.hypot(path[:, 2], path[:, 3])
    np.testing.assert_allclose(radius, 200.0, rtol=1e-9)
    np.testing.assert_allclose(speed, 20.0, rtol=1e-9)
    np.testing.assert_allclose(path[:, :2], expected, rtol=0, atol=200 * 1e-9)
    vel_expected = 0.1 * np.stack([-path[:, 1], path[:, 0]], axis=1)
    np.testing.assert_allclose(path[:, 2:], vel_expected, rtol=0, atol=20 * 1e-9)
    # Angle advanced: 100 steps of omega T = 0.05 rad, i.e. 5 rad in total.
    advanced = np.unwrap(np.arctan2(path[:, 1], path[:, 0]))[-1] - math.pi / 2
    assert advanced == pytest.approx(5.0, abs=1e-9)
    np.testing.assert_array_equal(np.asarray(path_truth), path)


def test_rectilinear_truth_without_noise_is_exactly_linear():
    """q_truth = 0: x_k = x_0 + k T v_0 with constant velocity (atol 1e-10 m, rounding)."""
    sc = motion_scenario("rectilinear")
    params = group_params("I", q_truth=0.0)
    keys = jax.random.split(jax.random.key(1), 100)

    def body(x, key):
        x, _ = truth_step(key, x, jnp.zeros(2), sc, params)
        return x, x

    _, path = jax.jit(lambda x0: jax.lax.scan(body, x0, keys))(sc.target0)
    path = np.asarray(path)
    k = np.arange(1, 101)[:, None]
    np.testing.assert_allclose(path[:, :2], k * 0.5 * np.array([15.0, 0.0]), rtol=0, atol=1e-10)
    np.testing.assert_array_equal(path[:, 2:], np.broadcast_to([15.0, 0.0], (100, 2)))


def test_rectilinear_process_noise_has_covariance_Q():
    """w = rectilinear_step(key, x) - A x ~ N(0, Q(q_truth)), N = 40000 samples.

    Whitened by the Cholesky factor of the closed-form Q (NumPy), the samples must be
    standard normal: each mean within 5/sqrt(N), each covariance entry within
    5 sigma of its sampling std (sqrt(2/N) diagonal, sqrt(1/N) off-diagonal), and the
    total sum of squares inside the chi-square(4N) central 1 - 1e-6 interval.
    """
    n = 40_000
    q, T = 0.01, 0.5
    params = group_params("I", q_truth=q)
    x = jnp.array([3.0, -2.0, 15.0, 1.0])
    keys = jax.random.split(jax.random.key(2), n)
    step = jax.jit(jax.vmap(dynamics.rectilinear_step, in_axes=(0, None, None)))
    nxt = np.asarray(step(keys, x, params))
    A = np.array([[1, 0, T, 0], [0, 1, 0, T], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    w = nxt - A @ np.asarray(x)
    I2 = np.eye(2)
    Q = q * np.block([[T**3 / 3 * I2, T**2 / 2 * I2], [T**2 / 2 * I2, T * I2]])
    L = np.linalg.cholesky(Q)
    y = np.linalg.solve(L, w.T).T  # whitened, should be N(0, I_4)

    assert np.all(np.abs(y.mean(axis=0)) < 5 / math.sqrt(n))
    S = y.T @ y / n
    sd = np.where(np.eye(4, dtype=bool), math.sqrt(2 / n), math.sqrt(1 / n))
    assert np.all(np.abs(S - np.eye(4)) < 5 * sd), S
    ss = float(np.sum(y**2))
    lo, hi = stats.chi2.ppf([0.5e-6, 1 - 0.5e-6], df=4 * n)
    assert lo < ss < hi
