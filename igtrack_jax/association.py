"""Data association of ``K`` tracks with one scan, as a registry like the filters
(docs/multitarget.md).

Every method sees the same numbers, computed by :func:`log_weights` in the converted
(Cartesian ground) measurement space of the paper's filter: for track ``i`` with
predicted mean ``m_i`` and covariance ``P_i`` and measurement ``j`` converted to
``z_j`` with covariance ``R_j`` (eqs. 9-13),

    ``nu_ij = z_j - m_i[:2]``, ``S_ij = P_i[:2, :2] + R_j``,
    ``d2_ij = nu_ij^T S_ij^-1 nu_ij``, ``g_ij = N(nu_ij; 0, S_ij)``,

the log weight of "track ``i`` took measurement ``j``" is ``log(pd g_ij)`` inside the
gate ``d2_ij <= gamma`` (``gamma`` the chi-square(2) quantile of the gate probability
``P_G``) and :data:`NEG` outside it or for an empty slot; "track ``i`` missed" has
``log(1 - pd P_G)``; "measurement ``j`` is a false alarm" has ``log lambda_c``, the
clutter density (floored at :data:`DENSITY_FLOOR`, so that an ungated measurement
without clutter is still explained).

A method maps these to association weights ``beta`` (K, M + 1): column 0 the
probability (or indicator) that track ``i`` missed, column ``1 + j`` that it took
measurement ``j``; each row sums to 1. :func:`mixture_update` then applies the
registered filter's update once per hypothesis and merges them by moment matching,
so any filter of :mod:`igtrack_jax.kalman` works (with 0/1 weights the result *is*
that filter's update, bit for bit).

Built in: ``"gnn"`` (global nearest neighbour: the most likely joint assignment,
exact, :func:`optax.assignment.hungarian_algorithm`) and ``"jpda"`` (joint
probabilistic data association: marginal probabilities over all joint events,
computed exactly by a sum over track subsets, for ``K <= JPDA_MAX_TARGETS``).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from igtrack_jax.kalman import convert, inv2_sym
from igtrack_jax.params import Params
from igtrack_jax.registry import Registry

Array = jnp.ndarray

#: A finite stand-in for ``log 0`` (no ``-inf``: no NaN in sums or gradients).
NEG = -1e30

#: Floor of the clutter density in the weights [1/m^2] (an ungated measurement in a
#: clutter-free scan is explained as a false alarm rather than making every joint
#: event impossible).
DENSITY_FLOOR = 1e-300

#: Assignment cost of a forbidden pair in :func:`gnn_weights` (finite, far above any
#: log-likelihood ratio, which lies within about +-1500).
FORBIDDEN = 1e6

#: The largest ``K`` the exact JPDA accepts: its sum over joint events runs over the
#: ``2^K`` subsets of tracks (memory and time ``O(M K 2^K)`` per scan).
JPDA_MAX_TARGETS = 10

#: Default gate probability ``P_G``.
DEFAULT_GATE_PROBABILITY = 0.9999


def gate_threshold(gate_probability: float) -> float:
    """``gamma``: the chi-square(2) quantile ``-2 ln(1 - P_G)`` of the gate probability."""
    return -2.0 * math.log1p(-gate_probability)


class Weights(NamedTuple):
    """The log weights of one scan (see the module docstring).

    Attributes:
      assign: ``log(pd g_ij)`` inside the gate, :data:`NEG` outside or for an
        empty slot, (K, M).
      miss: ``log(1 - pd P_G)`` per track (:data:`NEG` where it is 0), (K,).
      clutter: ``log lambda_c`` per slot (0 for an empty slot, which every event
        leaves alone), (M,).
      gated: ``d2_ij <= gamma`` and slot ``j`` holds a measurement, (K, M) bool.
    """

    assign: Array
    miss: Array
    clutter: Array
    gated: Array


def log_weights(
    means: Array,
    covs: Array,
    measurements: Array,
    mask: Array,
    uav_pos: Array,
    params: Params,
    pd: Array,
    density: Array,
    gate_probability: float,
) -> Weights:
    """The association's log weights (module docstring).

    Args:
      means: predicted track means (K, 4) [m, m/s].
      covs: their covariances (K, 4, 4).
      measurements: ``(r_m, b_m)`` per slot (M, 2) [m, rad].
      mask: which slots hold a measurement (M,) bool.
      uav_pos: UAV ground position (2,) [m].
      params: model parameters.
      pd: detection probability.
      density: clutter density [1/m^2].
      gate_probability: ``P_G`` (static).
    """
    z, R = jax.vmap(convert, in_axes=(0, None, None))(measurements, uav_pos, params)

    def pair(m, P, zj, Rj):
        S = P[:2, :2] + Rj
        S = 0.5 * (S + S.T)
        nu = zj - m[:2]
        Si = inv2_sym(S)
        d2 = nu[0] * (Si[0, 0] * nu[0] + Si[0, 1] * nu[1]) + nu[1] * (
            Si[1, 0] * nu[0] + Si[1, 1] * nu[1]
        )
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        logg = -0.5 * d2 - math.log(2.0 * math.pi) - 0.5 * jnp.log(det)
        return d2, logg

    d2, logg = jax.vmap(lambda m, P: jax.vmap(lambda zj, Rj: pair(m, P, zj, Rj))(z, R))(means, covs)
    gated = mask[None, :] & (d2 <= gate_threshold(gate_probability))
    logpd = jnp.log(pd)
    assign = jnp.where(gated, logpd + logg, NEG)
    q = 1.0 - pd * gate_probability
    miss = jnp.where(q > 0, jnp.log(jnp.where(q > 0, q, 1.0)), NEG)
    miss = jnp.broadcast_to(miss, (means.shape[0],))
    clutter = jnp.where(mask, jnp.log(jnp.maximum(density, DENSITY_FLOOR)), 0.0)
    return Weights(assign, miss, clutter, gated)


# --------------------------------------------------------------------------- methods


def gnn_weights(w: Weights) -> Array:
    """Global nearest neighbour: the joint assignment of largest weight, as 0/1 ``beta``.

    Minimises ``sum_i c_i(a_i)`` over joint assignments (each measurement to at most
    one track) with the costs ``c_i(j) = -(assign_ij - clutter_j)`` (the negative log
    likelihood ratio of target against clutter; forbidden outside the gate) and
    ``c_i(miss) = -miss_i``, solved exactly by the Hungarian algorithm on the
    ``K x (M + K)`` matrix whose last ``K`` columns are the tracks' own miss columns.

    Returns:
      ``beta`` (K, M + 1), one 1 per row.
    """
    K, M = w.assign.shape
    c_meas = jnp.where(w.gated, -(w.assign - w.clutter[None, :]), FORBIDDEN)
    eye = jnp.eye(K, dtype=bool)
    c_miss = jnp.where(eye, -w.miss[:, None], FORBIDDEN)
    cost = jax.lax.stop_gradient(jnp.concatenate([c_meas, c_miss], axis=1))  # 0/1 result
    rows, cols = optax.assignment.hungarian_algorithm(cost)
    col = jnp.zeros((K,), jnp.int32).at[rows].set(cols.astype(jnp.int32))
    took = (col < M) & jnp.take_along_axis(w.gated, jnp.minimum(col, M - 1)[:, None], 1)[:, 0]
    choice = jnp.where(took, col + 1, 0)
    return (jnp.arange(M + 1, dtype=jnp.int32)[None, :] == choice[:, None]).astype(w.assign.dtype)


def log_partition(assign: Array, miss: Array, clutter: Array) -> Array:
    """``log Z``, the log of the sum of the weights of all joint events.

    A joint event gives each track one measurement or a miss, each measurement to
    at most one track; its weight is the product of the chosen ``exp(assign_ij)``,
    ``exp(miss_i)`` of the tracks that missed and ``exp(clutter_j)`` of the
    measurements no track took. The sum runs over the measurements one at a time
    with the subset ``S`` of tracks already assigned as the state (``2^K`` states):
    ``F_j(S) = F_{j-1}(S) + clutter_j`` (log-sum-exp) ``sum_{i in S}
    F_{j-1}(S - {i}) + assign_ij``, and ``Z = sum_S F_M(S) prod_{i not in S} exp(miss_i)``:
    every event counted once, exactly.
    """
    K, M = assign.shape
    n = 1 << K
    subsets = jnp.arange(n)
    member = (subsets[:, None] >> jnp.arange(K)[None, :]) & 1 == 1  # (2^K, K)
    without = subsets[:, None] ^ (1 << jnp.arange(K))[None, :]  # S - {i} (if i in S)
    F0 = jnp.where(subsets == 0, 0.0, NEG).astype(assign.dtype)

    def step(F, inp):
        a, c = inp  # a (K,), c ()
        take = jnp.where(member, F[without] + a[None, :], NEG)  # (2^K, K)
        opts = jnp.concatenate([(F + c)[:, None], take], axis=1)
        return jax.nn.logsumexp(opts, axis=1), None

    # unrolled: XLA:CPU runs a loop of a few dozen small trips slower than straight-line code
    F, _ = jax.lax.scan(step, F0, (assign.T, clutter), unroll=True)
    missed = jnp.sum(jnp.where(member, 0.0, miss[None, :]), axis=1)
    return jax.nn.logsumexp(F + missed)


def jpda_weights(w: Weights) -> Array:
    """Joint probabilistic data association: the marginal probabilities ``beta``.

    ``beta_ij = P(track i took measurement j | scan)`` and ``beta_i0 = P(track i
    missed)``, over all joint events (:func:`log_partition`), computed exactly as
    the derivatives of ``log Z`` with respect to the log weights (the derivative of
    a log-sum of event weights by one factor's log is the total probability of the
    events that contain it). ``K <= JPDA_MAX_TARGETS`` (checked by the closed loop).

    Returns:
      ``beta`` (K, M + 1), rows summing to 1.
    """
    d_assign, d_miss = jax.grad(log_partition, argnums=(0, 1))(w.assign, w.miss, w.clutter)
    return jnp.concatenate([d_miss[:, None], d_assign], axis=1)


class Association(NamedTuple):
    """A registered association method.

    Attributes:
      weights: ``weights(w: Weights) -> beta (K, M + 1)`` (pure JAX).
      description: one line for listings.
      max_targets: the largest ``K`` it accepts (``None``: any).
    """

    weights: Callable
    description: str = ""
    max_targets: int | None = None


#: Registry of association methods: name -> :class:`Association`.
ASSOCIATIONS: Registry[Association] = Registry("association")


def register_association(
    name: str, weights: Callable, *, description: str = "", max_targets: int | None = None
) -> None:
    """Add an association method: ``weights(w: Weights) -> beta (K, M + 1)``.

    Raises:
      ValidationError: if the name is taken.
    """
    ASSOCIATIONS.register(name, Association(weights, description, max_targets))


def get_association(name: str) -> Association:
    """The registered :class:`Association` called ``name`` (``ValidationError`` if none)."""
    return ASSOCIATIONS.get(name)


register_association(
    "gnn",
    gnn_weights,
    description="global nearest neighbour: exact most likely joint assignment (Hungarian)",
)
register_association(
    "jpda",
    jpda_weights,
    description="joint probabilistic data association, exact over all joint events",
    max_targets=JPDA_MAX_TARGETS,
)


# --------------------------------------------------------------------------- update


def mixture_update(
    update: Callable,
    mean: Array,
    cov: Array,
    beta: Array,
    measurements: Array,
    uav_pos: Array,
    params: Params,
) -> tuple[Array, Array]:
    """One track's update with association weights ``beta`` (M + 1,).

    Each hypothesis ``j`` gives the filter's posterior ``(m_j, P_j)`` (``update`` of
    the registered filter; the prior for the miss, ``j = 0``); the result is their
    moment-matched mixture

        ``m = sum_j beta_j m_j``, ``P = sum_j beta_j (P_j + (m_j - m)(m_j - m)^T)``,

    which with one ``beta_j = 1`` and the others 0 is exactly ``(m_j, P_j)`` (every
    other term an exact zero), and for a linear filter with one gain is the PDA
    filter's update.

    Args:
      update: ``update(mean, cov, measurement, uav_pos, params) -> (mean, cov)``.
      mean: predicted mean (4,) [m, m/s].
      cov: predicted covariance (4, 4).
      beta: weights (M + 1,), entry 0 the miss.
      measurements: ``(r_m, b_m)`` per slot (M, 2) [m, rad].
      uav_pos: UAV ground position (2,) [m].
      params: model parameters.

    Returns:
      The posterior ``(mean (4,), cov (4, 4))``.
    """
    ms, Ps = jax.vmap(update, in_axes=(None, None, 0, None, None))(
        mean, cov, measurements, uav_pos, params
    )
    ms = jnp.concatenate([mean[None], ms], axis=0)
    Ps = jnp.concatenate([cov[None], Ps], axis=0)
    m = jnp.sum(beta[:, None] * ms, axis=0)
    dm = ms - m[None, :]
    spread = dm[:, :, None] * dm[:, None, :]
    P = jnp.sum(beta[:, None, None] * (Ps + spread), axis=0)
    return m, 0.5 * (P + P.T)


def chosen_measurement(beta: Array) -> Array:
    """The slot each track took (the largest weight), ``-1`` for a miss; (K,) int32."""
    return (jnp.argmax(beta, axis=1) - 1).astype(jnp.int32)
