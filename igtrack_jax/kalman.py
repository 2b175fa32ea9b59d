"""Converted-measurement Kalman filter (eqs. 7-13, 18; docs/theory.md).

A filter is a pair of pure functions behind the :data:`FILTERS` registry:
``predict(mean, cov, params) -> (mean, cov)`` and
``update(mean, cov, measurement, uav_pos, params) -> (mean, cov)``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp
import numpy as np

from igtrack_jax.dynamics import process_noise, transition_matrix
from igtrack_jax.params import Params
from igtrack_jax.registry import Registry

Array = jnp.ndarray

#: Directions closer than this to overhead [m] fall back to a fixed bearing in
#: the *predicted* measurement covariance, so its gradient stays finite at d = 0
#: (the bearing of an exactly overhead target is undefined).
DIRECTION_GUARD_M = 1e-6

#: Position selector ``H = [I 0]`` (eq. 8). A NumPy constant, so that importing the
#: package creates no JAX array (and starts no backend: ``jax.distributed.initialize``
#: must run before that).
H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def matmul(A: Array, B: Array) -> Array:
    """``A @ B`` for a matrix ``A`` (m, n) and a matrix (n, p) or vector (n,) ``B``,
    summed over ``k = 0..n-1`` in that order with elementwise operations.

    The filter's products are this instead of ``@``: under ``vmap`` a ``@`` of small
    matrices becomes a batched matrix product, which XLA:CPU hands to a library whose
    summation order depends on the batch size and on the number of threads. The
    filter's estimates then differed in their last bits between ``N = 200`` and
    ``N = 104`` trials, and between one and two runtime threads (docs/performance.md,
    tenth round). Here every entry is the same expression whatever the batch.
    """
    A, B = jnp.asarray(A), jnp.asarray(B)
    if B.ndim == 1:
        total = A[:, 0] * B[0]
        for k in range(1, A.shape[1]):
            total = total + A[:, k] * B[k]
        return total
    total = A[:, 0, None] * B[0][None, :]
    for k in range(1, A.shape[1]):
        total = total + A[:, k, None] * B[k][None, :]
    return total


def symmetrize(P: Array) -> Array:
    """``(P + P^T) / 2``."""
    return 0.5 * (P + jnp.swapaxes(P, -1, -2))


def ground_range(r_m: Array, params: Params) -> Array:
    """``rho_m = sqrt(max(r_m^2 - h^2, eps^2))`` [m] (docs/theory.md)."""
    return jnp.sqrt(jnp.maximum(r_m**2 - params.altitude**2, params.eps**2))


def conversion_jacobian(r_m: Array, rho_m: Array, c: Array, s: Array) -> Array:
    """``J = d z / d (r_m, b_m)`` of ``z = rho_m (cos b, sin b)``, ``rho = sqrt(r^2 - h^2)``.

    ``J = [[(r/rho) cos b, -rho sin b], [(r/rho) sin b, rho cos b]]``, evaluated
    with the floored ``rho_m`` (docs/theory.md; the paper's eq. 11 has ``h/r``).
    """
    k = r_m / rho_m
    return jnp.array([[k * c, -rho_m * s], [k * s, rho_m * c]])


def converted_cov_entries(
    r_m: Array, c: Array, s: Array, params: Params
) -> tuple[Array, Array, Array]:
    """Entries ``(R00, R01, R11)`` of ``R = J C_m J^T`` (eq. 13) in closed form.

    With ``k = r_m/rho_m``, ``C1 = r_m^4 sigma_r^2``, ``C2 = sigma_phi^2``:
    ``R00 = k^2 c^2 C1 + rho^2 s^2 C2``, ``R01 = (k^2 C1 - rho^2 C2) c s``,
    ``R11 = k^2 s^2 C1 + rho^2 c^2 C2`` (``c, s`` = cosine, sine of the bearing).
    """
    rho2 = r_m**2 - params.altitude**2
    rho2 = jnp.maximum(rho2, params.eps**2)  # = ground_range(r_m)^2
    kk = r_m**2 / rho2  # (r/rho)^2
    a = kk * r_m**4 * params.sigma_r**2  # range variance mapped to ground
    b = rho2 * params.sigma_phi**2  # cross-range variance
    return a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c


def converted_cov(r_m: Array, c: Array, s: Array, params: Params) -> Array:
    """``R = J C_m J^T`` (eq. 13), ``C_m = diag(r_m^4 sigma_r^2, sigma_phi^2)``, (2, 2)."""
    R00, R01, R11 = converted_cov_entries(r_m, c, s, params)
    return jnp.stack([jnp.stack([R00, R01]), jnp.stack([R01, R11])])


def convert(measurement: Array, uav_pos: Array, params: Params) -> tuple[Array, Array]:
    """Convert ``(r_m, b_m)`` to an absolute ground position and its covariance.

    Returns:
      ``z = uav_pos + rho_m (cos b_m, sin b_m)`` [m], shape (2,), and
      ``R = J C_m J^T`` [m^2], shape (2, 2) (eqs. 9-13).
    """
    r_m, b_m = measurement[0], measurement[1]
    c, s = jnp.cos(b_m), jnp.sin(b_m)
    rho_m = ground_range(r_m, params)
    z = uav_pos + rho_m * jnp.stack([c, s])
    return z, converted_cov(r_m, c, s, params)


def predicted_cov_entries(dx: Array, dy: Array, params: Params) -> tuple[Array, Array, Array]:
    """Entries of :func:`predicted_cov` for the ground offset ``(dx, dy)``."""
    n2 = dx * dx + dy * dy
    far = n2 > DIRECTION_GUARD_M**2
    n = jnp.sqrt(jnp.where(far, n2, 1.0))
    c = jnp.where(far, dx / n, 1.0)
    s = jnp.where(far, dy / n, 0.0)
    r = jnp.sqrt(n2 + params.altitude**2)
    return converted_cov_entries(r, c, s, params)


def predicted_cov(d: Array, params: Params) -> Array:
    """``R(d)`` at the noise-free measurement of ground offset ``d`` (docs/theory.md).

    Same as :func:`converted_cov` with ``r_m = sqrt(|d|^2 + h^2)`` and the
    bearing ``atan2(d_y, d_x)``, whose cosine and sine are taken as ``d/|d|``
    (with a fixed direction within :data:`DIRECTION_GUARD_M` of overhead) so
    that gradients are finite everywhere.
    """
    R00, R01, R11 = predicted_cov_entries(d[0], d[1], params)
    return jnp.stack([jnp.stack([R00, R01]), jnp.stack([R01, R11])])


def predict(mean: Array, cov: Array, params: Params) -> tuple[Array, Array]:
    """KF prediction with ``A`` and ``Q(q_filter)`` (eqs. 2-3)."""
    A = transition_matrix(params.dt)
    Q = process_noise(params.q_filter, params.dt)
    return matmul(A, mean), symmetrize(matmul(matmul(A, cov), A.T) + Q)


def inv2_sym(S: Array) -> Array:
    """Inverse of a symmetric positive-definite 2x2 matrix by its adjugate.

    Closed form instead of a LAPACK call: batched 2x2 factorisations are
    slow on CPU, and this is exact up to rounding (``S`` here is at least
    ``H P H^T`` plus a PD ``R``, so ``det S > 0``).
    """
    a, b, c = S[0, 0], 0.5 * (S[0, 1] + S[1, 0]), S[1, 1]
    det = a * c - b * b
    return jnp.stack([jnp.stack([c, -b]), jnp.stack([-b, a])]) / det


def gain(cov: Array, R: Array) -> Array:
    """Kalman gain ``K = P H^T (H P H^T + R)^-1``, shape (4, 2)."""
    return matmul(cov[:, :2], inv2_sym(cov[:2, :2] + R))


def covariance_update(cov: Array, R: Array) -> Array:
    """Posterior covariance ``P - K (H P H^T + R) K^T = P - P H^T S^-1 H P`` (4, 4).

    The short form used inside the planning objective (eq. 19), symmetrised;
    equal to the information form ``(P^-1 + H^T R^-1 H)^-1`` of docs/theory.md.
    """
    PHt = cov[:, :2]
    return symmetrize(cov - matmul(matmul(PHt, inv2_sym(cov[:2, :2] + R)), PHt.T))


def linear_update(mean: Array, cov: Array, z: Array, R: Array) -> tuple[Array, Array]:
    """KF update with ``H = [I 0]`` in Joseph form (eq. 18).

    Args:
      mean: prior mean (4,); cov: prior covariance (4, 4);
      z: position measurement (2,); R: its covariance (2, 2).
    Returns:
      Posterior mean (4,) and symmetric covariance (4, 4).
    """
    K = gain(cov, R)
    mean_new = mean + matmul(K, z - mean[:2])
    IKH = jnp.eye(4, dtype=cov.dtype) - matmul(K, jnp.asarray(H_POS, dtype=cov.dtype))
    # Joseph form: stays symmetric positive definite under rounding.
    cov_new = matmul(matmul(IKH, cov), IKH.T) + matmul(matmul(K, R), K.T)
    return mean_new, symmetrize(cov_new)


def cmkf_update(
    mean: Array, cov: Array, measurement: Array, uav_pos: Array, params: Params
) -> tuple[Array, Array]:
    """Converted-measurement update: :func:`convert`, then :func:`linear_update`."""
    z, R = convert(measurement, uav_pos, params)
    return linear_update(mean, cov, z, R)


class Filter(NamedTuple):
    """A filter as two pure functions (see the module docstring).

    Attributes:
      predict: ``predict(mean, cov, params) -> (mean, cov)``.
      update: ``update(mean, cov, measurement, uav_pos, params) -> (mean, cov)``.
      description: one line for listings.
    """

    predict: Callable
    update: Callable
    description: str = ""


#: Registry of filters: name -> :class:`Filter`.
FILTERS: Registry[Filter] = Registry("filter")


def register_filter(
    name: str, predict: Callable, update: Callable, *, description: str = ""
) -> None:
    """Add a filter: its ``predict`` and ``update`` functions (pure, jit-able).

    Raises:
      ValidationError: if the name is taken.
    """
    FILTERS.register(name, Filter(predict, update, description))


def get_filter(name: str) -> Filter:
    """The registered :class:`Filter` called ``name`` (``ValidationError`` if none)."""
    return FILTERS.get(name)


register_filter(
    "cmkf", predict, cmkf_update, description="converted-measurement Kalman filter (eqs. 7-13, 18)"
)


# --------------------------------------------------------------- further filters
#
# Options beside the paper's converted-measurement filter (the default). Both keep
# the Filter(predict, update) shape and the linear CV prediction above.


def wrap_to_pi(b: Array) -> Array:
    """Wrap an angle to ``(-pi, pi]`` (the bearing innovation of :func:`ekf_update`)."""
    return jnp.pi - jnp.mod(jnp.pi - b, 2 * jnp.pi)


def predicted_measurement(mean: Array, uav_pos: Array, params: Params):
    """Predicted ``(r, b)`` at the predicted position and its Jacobian ``(2, 4)``.

    ``d = mean[:2] - uav_pos``, ``r = sqrt(|d|^2 + h^2)``, ``b = atan2(d_y, d_x)``;
    rows ``dr/dx = (d/r, 0, 0)`` and ``db/dx = (-d_y, d_x, 0, 0) / (|d|^2 + eps^2)``
    (the bearing row regularised as the FIM's bearing term, so it is finite,
    and 0 exactly overhead, where the bearing carries no information about the
    position). Within :data:`DIRECTION_GUARD_M` of overhead the bearing is
    evaluated at a fixed direction so that its derivative stays finite.
    """
    dx, dy = mean[0] - uav_pos[0], mean[1] - uav_pos[1]
    n2 = dx * dx + dy * dy
    r = jnp.sqrt(n2 + params.altitude**2)
    far = n2 > DIRECTION_GUARD_M**2
    b = jnp.arctan2(jnp.where(far, dy, 0.0), jnp.where(far, dx, 1.0))
    q = n2 + params.eps**2
    zero = jnp.zeros((), mean.dtype)
    Hx = jnp.stack(
        [jnp.stack([dx / r, dy / r, zero, zero]), jnp.stack([-dy / q, dx / q, zero, zero])]
    )
    return r, b, Hx


def ekf_update(
    mean: Array, cov: Array, measurement: Array, uav_pos: Array, params: Params
) -> tuple[Array, Array]:
    """EKF update on the raw ``(r_m, b_m)`` measurement (an option; not the paper's filter).

    Measurement model ``z = (r, b) + v``, ``v ~ N(0, C(r))``,
    ``C = diag(sigma_r^2 r^4, sigma_phi^2)`` evaluated at the *predicted* slant range
    ``r(mean)``; innovation ``nu = (r_m - r, wrap(b_m - b))`` with the bearing
    wrapped to ``(-pi, pi]``; linearisation ``Hx`` of :func:`predicted_measurement`;
    ``S = Hx P Hx^T + C``, ``K = P Hx^T S^-1``, Joseph-form covariance
    ``(I - K Hx) P (I - K Hx)^T + K C K^T``, symmetrised. Finite everywhere:
    ``r >= h > 0``, the bearing row is regularised, and ``S >= C`` is positive definite.
    """
    r, b, Hx = predicted_measurement(mean, uav_pos, params)
    C = jnp.diag(jnp.stack([params.sigma_r**2 * r**4, params.sigma_phi**2]))
    nu = jnp.stack([measurement[0] - r, wrap_to_pi(measurement[1] - b)])
    PHt = matmul(cov, Hx.T)
    K = matmul(PHt, inv2_sym(matmul(Hx, PHt) + C))
    mean_new = mean + matmul(K, nu)
    IKH = jnp.eye(4, dtype=cov.dtype) - matmul(K, Hx)
    cov_new = matmul(matmul(IKH, cov), IKH.T) + matmul(matmul(K, C), K.T)
    return mean_new, symmetrize(cov_new)


def cmkf_pred_update(
    mean: Array, cov: Array, measurement: Array, uav_pos: Array, params: Params
) -> tuple[Array, Array]:
    """Converted-measurement update with ``R`` at the *predicted* position.

    The converted position ``z`` is :func:`convert`'s; its covariance is
    :func:`predicted_cov` of the predicted offset ``mean[:2] - uav_pos`` (the
    noise-free measurement there) instead of the measured range. This removes
    the paper filter's overconfidence when the measured slant range falls
    below the altitude (``z`` is then put 1 m from the UAV, but ``R`` keeps the
    predicted cross-range spread).
    """
    z, _ = convert(measurement, uav_pos, params)
    R = predicted_cov(mean[:2] - uav_pos, params)
    return linear_update(mean, cov, z, R)


register_filter(
    "ekf",
    predict,
    ekf_update,
    description="EKF on the raw (range, bearing), noise at the predicted range",
)
register_filter(
    "cmkf-pred",
    predict,
    cmkf_pred_update,
    description="converted-measurement filter, R at the predicted position",
)
