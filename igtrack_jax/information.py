"""Fisher information of one radar measurement about the target position (eqs. 26, 32)."""

from __future__ import annotations

import jax.numpy as jnp

from igtrack_jax.params import Params

Array = jnp.ndarray


def fisher_entries(dx: Array, dy: Array, params: Params) -> tuple[Array, Array, Array]:
    """The three distinct entries ``(F00, F01, F11)`` of :func:`fisher_information`.

    Scalar (elementwise) form used inside the planner's hot loop:
    ``F00 = alpha dx^2 + beta dy^2``, ``F11 = alpha dy^2 + beta dx^2``,
    ``F01 = (alpha - beta) dx dy`` with ``alpha = 1/(r^6 sigma_r^2) + 8/r^4`` and
    ``beta = 1/(sigma_phi^2 (|d|^2 + eps^2)^2)`` (so that ``beta w`` matches eq. 26).
    """
    n2 = dx * dx + dy * dy
    r2 = n2 + params.altitude**2
    alpha = 1.0 / (r2**3 * params.sigma_r**2) + 8.0 / r2**2
    beta = 1.0 / (params.sigma_phi**2 * (n2 + params.eps**2) ** 2)
    return (
        alpha * dx * dx + beta * dy * dy,
        (alpha - beta) * dx * dy,
        alpha * dy * dy + beta * dx * dx,
    )


def fisher_information(d: Array, params: Params) -> Array:
    """``F(d)``, the 2x2 FIM of one measurement about the target ground position.

    Eq. (26) with ``s`` = target position and ``C = diag(r^4 sigma_r^2, sigma_phi^2)``:

    ``F = (1/(r^6 sigma_r^2) + 8/r^4) d d^T + (1/sigma_phi^2) w w^T``,
    ``w = (-d_y, d_x) / (|d|^2 + eps^2)``,

    the first term from the range (mean plus the covariance's dependence on
    ``r``), the second from the bearing. The ``eps`` in ``w`` (docs/theory.md)
    keeps ``F`` and its gradient finite directly overhead; ``r`` is not
    regularised (it is at least the altitude).

    Args:
      d: ground offset ``target - uav`` [m], shape (2,).
    Returns:
      ``F`` [1/m^2], shape (2, 2).
    """
    n2 = d[0] ** 2 + d[1] ** 2
    r2 = n2 + params.altitude**2
    alpha = 1.0 / (r2**3 * params.sigma_r**2) + 8.0 / r2**2
    w = jnp.stack([-d[1], d[0]]) / (n2 + params.eps**2)
    return alpha * jnp.outer(d, d) + jnp.outer(w, w) / params.sigma_phi**2


def fisher_det(d: Array, params: Params) -> Array:
    """``det F(d)`` in closed form: eq. (32) times ``(|d|^2/(|d|^2 + eps^2))^2``."""
    n2 = d[0] ** 2 + d[1] ** 2
    r2 = n2 + params.altitude**2
    s2r, s2p = params.sigma_r**2, params.sigma_phi**2
    eq32 = (8.0 * r2 * s2r + 1.0) / (r2**3 * s2r * s2p)
    return eq32 * (n2 / (n2 + params.eps**2)) ** 2


def det2(G: Array) -> Array:
    """Determinant of a symmetric 2x2 matrix, ``G00 G11 - G01^2``."""
    return G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
