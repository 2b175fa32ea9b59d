"""Range-and-bearing radar (eqs. 4-6, docs/theory.md)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from igtrack_jax.params import Params

Array = jnp.ndarray


def wrap_angle(b: Array) -> Array:
    """Wrap an angle to ``[-pi, pi)``."""
    return jnp.mod(b + jnp.pi, 2 * jnp.pi) - jnp.pi


def slant_range(d: Array, params: Params) -> Array:
    """``r = sqrt(|d|^2 + h^2)`` [m] for a ground offset ``d`` (2,) (eq. 5)."""
    return jnp.sqrt(d[0] ** 2 + d[1] ** 2 + params.altitude**2)


def measure_clean(target_pos: Array, uav_pos: Array, params: Params) -> Array:
    """Noise-free measurement ``eta = (r, bearing)`` (eq. 5), shape (2,).

    ``bearing = atan2(d_y, d_x)`` with ``d = target_pos - uav_pos``.
    """
    d = target_pos - uav_pos
    return jnp.stack([slant_range(d, params), jnp.arctan2(d[1], d[0])])


def measurement_cov(r: Array, params: Params) -> Array:
    """``C = diag(r^4 sigma_r^2, sigma_phi^2)`` (eq. 6), shape (2, 2)."""
    return jnp.diag(jnp.stack([r**4 * params.sigma_r**2, params.sigma_phi**2]))


def measure(key: Array, target_pos: Array, uav_pos: Array, params: Params) -> Array:
    """Noisy measurement ``(r_m, bearing_m)`` (eq. 4), shape (2,).

    ``r_m = r + sigma_r r^2 e1``, ``bearing_m = wrap(bearing + sigma_phi e2)``,
    ``e1, e2 ~ N(0, 1)`` independent.
    """
    r, b = measure_clean(target_pos, uav_pos, params)
    e = jax.random.normal(key, (2,), dtype=r.dtype)
    return jnp.stack([r + params.sigma_r * r**2 * e[0], wrap_angle(b + params.sigma_phi * e[1])])
