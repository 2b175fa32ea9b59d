"""Multi-target tracking metrics in JAX: OSPA, GOSPA, per-target error, lost tracks,
per-target NEES (docs/multitarget.md).

Pure functions of fixed-size, masked point sets, so that they run inside the compiled
closed loop (one value per step) and on the host alike.

* OSPA (Schuhmacher, Vo and Vo 2008) of sets ``X`` (``m`` points) and ``Y`` (``n``
  points), ``m <= n``, cut-off ``c``, order ``p``:
  ``OSPA = ((1/n) (min_pi sum_{i<=m} d_c(x_i, y_pi(i))^p + c^p (n - m)))^(1/p)``,
  ``d_c = min(d, c)``; 0 for two empty sets.
* GOSPA with ``alpha = 2`` (Rahmathullah, Garcia-Fernandez and Svensson 2017):
  ``GOSPA = (min_pi sum_{i<=m} d_c(x_i, y_pi(i))^p + (c^p / 2)(n - m))^(1/p)``:
  localisation errors plus ``c^p / 2`` per missed or false target, not normalised.

Both take their optimal assignment from :func:`optax.assignment.hungarian_algorithm`
on the padded square matrix of ``d_c^p`` (a real point against a padding slot costs
the cardinality penalty, two padding slots 0).

Defaults (:data:`OSPA_CUTOFF`, :data:`OSPA_ORDER`): ``c = 20 m``, ``p = 2``: the
paper's tracking errors are a few metres, the default layout's targets start 40 m
apart, so an estimate more than 20 m off counts as lost rather than as a large error;
``p = 2`` makes the localisation part an RMS error in metres.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from igtrack_jax.metrics import position_nees

Array = jnp.ndarray

#: Default cut-off ``c`` of OSPA and GOSPA [m]; also the default lost-track threshold.
OSPA_CUTOFF = 20.0
#: Default order ``p`` of OSPA and GOSPA.
OSPA_ORDER = 2.0


def _safe_norm(d: Array) -> Array:
    """``|d|`` over the last axis with a finite gradient at 0."""
    s = jnp.sum(d * d, axis=-1)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def _safe_root(x: Array, p: float) -> Array:
    """``x^(1/p)`` for ``x >= 0`` with a finite gradient at 0."""
    pos = x > 0
    return jnp.where(pos, jnp.where(pos, x, 1.0) ** (1.0 / p), 0.0)


def assignment_cost(
    X: Array, Y: Array, x_mask: Array, y_mask: Array, penalty: Array, c: float, p: float
) -> Array:
    """``min_pi`` of the padded assignment cost (see the module docstring).

    Args:
      X: points (m_max, D) [m].
      Y: points (n_max, D) [m].
      x_mask: which slots of ``X`` hold points, (m_max,) bool.
      y_mask: which slots of ``Y`` hold points, (n_max,) bool.
      penalty: cost of a real point left unassigned (``c^p`` for OSPA, ``c^p / 2`` for GOSPA).
      c: cut-off [m].
      p: order.

    Returns:
      The minimum total cost [m^p].
    """
    N = max(X.shape[0], Y.shape[0])
    dtype = X.dtype
    Xp = jnp.zeros((N, X.shape[1]), dtype).at[: X.shape[0]].set(X)
    Yp = jnp.zeros((N, Y.shape[1]), dtype).at[: Y.shape[0]].set(Y)
    xm = jnp.zeros((N,), bool).at[: X.shape[0]].set(x_mask)
    ym = jnp.zeros((N,), bool).at[: Y.shape[0]].set(y_mask)
    d = jnp.minimum(_safe_norm(Xp[:, None, :] - Yp[None, :, :]), c) ** p
    both = xm[:, None] & ym[None, :]
    one = xm[:, None] ^ ym[None, :]
    cost = jnp.where(both, d, jnp.where(one, penalty, 0.0))
    # the assignment is piecewise constant: only the chosen costs carry a derivative
    rows, cols = optax.assignment.hungarian_algorithm(jax.lax.stop_gradient(cost))
    return jnp.sum(cost[rows, cols])


def ospa(
    X: Array,
    Y: Array,
    x_mask: Array | None = None,
    y_mask: Array | None = None,
    c: float = OSPA_CUTOFF,
    p: float = OSPA_ORDER,
) -> Array:
    """OSPA distance of two masked point sets [m] (module docstring); 0 if both are empty.

    Args:
      X: points (m_max, D) [m].
      Y: points (n_max, D) [m].
      x_mask: which slots of ``X`` hold points, (m_max,) bool (default: all).
      y_mask: which slots of ``Y`` hold points, (n_max,) bool (default: all).
      c: cut-off [m].
      p: order.
    """
    x_mask = jnp.ones(X.shape[:1], bool) if x_mask is None else x_mask
    y_mask = jnp.ones(Y.shape[:1], bool) if y_mask is None else y_mask
    total = assignment_cost(X, Y, x_mask, y_mask, c**p, c, p)
    n = jnp.maximum(jnp.sum(x_mask), jnp.sum(y_mask)).astype(X.dtype)
    return _safe_root(total / jnp.maximum(n, 1.0), p)


def gospa(
    X: Array,
    Y: Array,
    x_mask: Array | None = None,
    y_mask: Array | None = None,
    c: float = OSPA_CUTOFF,
    p: float = OSPA_ORDER,
) -> Array:
    """GOSPA distance (``alpha = 2``) of two masked point sets [m] (module docstring)."""
    x_mask = jnp.ones(X.shape[:1], bool) if x_mask is None else x_mask
    y_mask = jnp.ones(Y.shape[:1], bool) if y_mask is None else y_mask
    total = assignment_cost(X, Y, x_mask, y_mask, 0.5 * c**p, c, p)
    return _safe_root(total, p)


def target_errors(estimates: Array, truths: Array) -> Array:
    """Per-target position error ``|estimate_t[:2] - truth_t[:2]|`` [m]; (K, 4) x2 -> (K,)
    (track ``t`` is the track started from target ``t``'s prior)."""
    return _safe_norm(estimates[..., :2] - truths[..., :2])


def lost_tracks(errors: Array, threshold: float = OSPA_CUTOFF) -> Array:
    """Which tracks are lost: per-target error above ``threshold`` [m]; (..., K) -> bool."""
    return errors > threshold


def target_nees(estimates: Array, covs: Array, truths: Array) -> Array:
    """Per-target position NEES ``e^T P_pos^-1 e`` (:func:`igtrack_jax.metrics.position_nees`
    of each target); (K, 4), (K, 4, 4), (K, 4) -> (K,). About 2 on average for a
    consistent filter."""
    return position_nees(estimates, covs, truths)
