"""A parameterised planning objective that holds ``ig`` and ``kf`` as special cases.

The family ``mix`` weighs the logarithm of a (discounted) information term against the
logarithm of a (discounted) covariance-trace term of the same nominal rollout
(eqs. 19, 25-28, 32; docs/design.md):

    ``I_g = sum_{i=1..H} g^(i-1) det G_i``      (information, ``G_i`` of eq. 25)
    ``T_g = sum_{i=1..H} g^(i-1) tr P_i``       (predicted KF covariance, eq. 19)
    ``L   = w_trace log T_g - w_info log I_g``  (minimised)

The logarithms are the normalisation: each term becomes unit-free and a change of
units (or of the noise levels) shifts it by a constant that no action changes. The
registered value is ``J = exp(L)``, minimised, so that the planner's loss
``log J`` (:func:`igtrack_jax.objectives.planning_loss`) is ``L`` itself. With
``(w_info, w_trace, g) = (1, 0, 1)`` the loss is ``-log J_ig``, the ``ig`` planner's,
and with ``(0, 1, 1)`` it is ``log J_kf``, the ``kf`` planner's; only the rounding of
``log(exp(L))`` differs (about one unit in the last place of ``L``).

The weights are a pytree (:class:`MixWeights`) so that they can be traced and
learned: the planner reads them from its ``params`` argument when that is a
:class:`WeightedParams` (the model parameters plus the weights, one pytree, which
the planner's implicit derivative differentiates like any ``Params`` leaf); with a
plain :class:`~igtrack_jax.params.Params` the registered ``mix`` uses
:data:`DEFAULT_WEIGHTS`. A set of learned weights becomes an ordinary named
objective with :func:`register_mix` (constant weights), usable by name everywhere
an objective name is.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax.dynamics import uav_step_entries
from igtrack_jax.errors import ValidationError, check_number
from igtrack_jax.information import fisher_entries
from igtrack_jax.kalman import symmetrize
from igtrack_jax.objectives import OBJECTIVES, kf_entries_step, register_objective
from igtrack_jax.params import Params

Array = jnp.ndarray

#: ``|L|`` is clipped here before ``exp`` so that ``J`` stays finite in a float32
#: search (``exp(88.7)`` overflows float32); the paper's groups give ``|L| < 50``
#: for weights in ``[0, 1]`` (docs/design.md).
LOSS_CLIP = 80.0


class MixWeights(NamedTuple):
    """The weights of the ``mix`` family (every leaf a scalar, traced).

    Attributes:
      w_info: weight of ``-log I_g`` (>= 0).
      w_trace: weight of ``log T_g`` (>= 0); ``w_info + w_trace > 0``.
      discount: per-step discount ``g`` in ``(0, 1]``: term ``i`` counts
        ``g^(i-1)`` (1: every step of the horizon alike, as in ``ig`` and ``kf``).
    """

    w_info: Array = 1.0
    w_trace: Array = 1.0
    discount: Array = 1.0


#: The bounds each weight is kept in (inclusive), e.g. by a design's projection.
WEIGHT_BOUNDS: dict[str, tuple[float, float]] = {
    "w_info": (0.0, 1.0),
    "w_trace": (0.0, 1.0),
    "discount": (0.05, 1.0),
}

#: Weights of the registered ``mix`` when the planner gets a plain ``Params``:
#: both criteria alike, no discount.
DEFAULT_WEIGHTS = MixWeights(1.0, 1.0, 1.0)
#: The special cases: ``ig``'s planning loss and ``kf``'s.
IG_WEIGHTS = MixWeights(1.0, 0.0, 1.0)
KF_WEIGHTS = MixWeights(0.0, 1.0, 1.0)


class WeightedParams(NamedTuple):
    """Model parameters and ``mix`` weights as one pytree (what the planner receives
    when the weights are traced).

    Every :class:`~igtrack_jax.params.Params` field reads through (``wp.dt`` is
    ``wp.params.dt``), so the planner, the dynamics and the radar model use it as
    they use ``Params``; ``weights`` is read by :func:`mix_objective`.
    """

    params: Params
    weights: MixWeights

    def __getattr__(self, name):
        # only called for names that are not the two fields: the Params leaves
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.params, name)


def _scalar(x):
    """A 0-d array as its Python number (other values unchanged, for the checks)."""
    if isinstance(x, (np.ndarray, jax.Array)) and np.ndim(x) == 0:
        return np.asarray(x).item()
    return x


def validate_weights(weights: MixWeights, field: str = "weights") -> MixWeights:
    """Concrete weights in their domain: finite, ``w_info, w_trace >= 0`` with a
    positive sum, ``0 < discount <= 1``. Returns float arrays.

    Raises:
      ValidationError: naming ``field.<leaf>``.
    """
    if not isinstance(weights, MixWeights):
        raise ValidationError(field, f"must be MixWeights, got {type(weights).__name__}")
    vals = {
        n: check_number(_scalar(getattr(weights, n)), f"{field}.{n}") for n in MixWeights._fields
    }
    for n in ("w_info", "w_trace"):
        if vals[n] < 0:
            raise ValidationError(f"{field}.{n}", f"must be >= 0, got {vals[n]:g}")
    if vals["w_info"] + vals["w_trace"] <= 0:
        raise ValidationError(f"{field}.w_trace", "w_info + w_trace must be > 0")
    if not 0.0 < vals["discount"] <= 1.0:
        raise ValidationError(f"{field}.discount", f"must be in (0, 1], got {vals['discount']:g}")
    return MixWeights(**{n: jnp.asarray(v, dtype=float) for n, v in vals.items()})


def rollout_terms(actions, mean, cov, uav_state, params) -> tuple[Array, Array]:
    """Per-step terms of the nominal rollout: ``det G_i`` and ``tr P_i``, ``i = 1..H_max``.

    One scan with the entry forms of :func:`igtrack_jax.objectives.ig_objective`
    (eqs. 1, 25, 32) and of the KF recursion
    (:func:`igtrack_jax.objectives.kf_entries_step`, eqs. 7-13, 19).

    Args:
      actions: (H_max, 2); mean (4,); cov (4, 4); uav_state (4,); params: Params
        (or :class:`WeightedParams`).

    Returns:
      ``(dets, traces)``, each (H_max,): ``det G_i`` [m^-4] and ``tr P_i`` [m^2 + m^2/s^2].
    """
    T = params.dt
    q = params.q_filter
    q3, q2, q1 = q * T**3 / 3, q * T**2 / 2, q * T
    tvx, tvy = mean[2], mean[3]
    P = symmetrize(cov)
    P0 = (P[0, 0], P[0, 1], P[0, 2], P[0, 3], P[1, 1], P[1, 2], P[1, 3], P[2, 2], P[2, 3], P[3, 3])

    def step(carry, u):
        x, y, v, th, tx, ty, G00, G01, G11, Pe = carry
        x, y, v, th = uav_step_entries(x, y, v, th, u[0], u[1], params)  # eq. (1)
        tx, ty = tx + T * tvx, ty + T * tvy  # mu_i = A mu_{i-1}
        F00, F01, F11 = fisher_entries(tx - x, ty - y, params)
        G00, G01, G11 = G00 + F00, G01 + F01, G11 + F11  # eq. (25)
        det = G00 * G11 - G01 * G01
        Pe = kf_entries_step(Pe, tx - x, ty - y, params, T, (q3, q2, q1))
        tr = Pe[0] + Pe[4] + Pe[7] + Pe[9]
        return (x, y, v, th, tx, ty, G00, G01, G11, Pe), (det, tr)

    zero = jnp.zeros((), mean.dtype)
    init = (uav_state[0], uav_state[1], uav_state[2], uav_state[3], mean[0], mean[1])
    init = init + (zero, zero, zero, P0)
    _, (dets, traces) = jax.lax.scan(step, init, actions)
    return dets, traces


def _weighted_sum(terms: Array, c: Array) -> Array:
    """``sum_i c_i terms_i`` added in order (masked terms have ``c_i = 0``)."""

    def add(acc, tc):
        return acc + tc[0] * tc[1], None

    total, _ = jax.lax.scan(add, jnp.zeros((), terms.dtype), (terms, c))
    return total


def mix_loss(actions, mean, cov, uav_state, horizon, params, weights: MixWeights) -> Array:
    """The family's loss ``L = w_trace log T_g - w_info log I_g`` (see the module docstring).

    ``I_g`` and ``T_g`` are floored at the smallest normal float before the log (as
    the planner floors ``J``); a zero weight multiplies a finite log.

    Returns:
      ``L``, a scalar (unit-free).
    """
    dets, traces = rollout_terms(actions, mean, cov, uav_state, params)
    dtype = dets.dtype
    idx = jnp.arange(1, actions.shape[0] + 1)
    keep = idx <= jnp.asarray(horizon, idx.dtype)
    g = jnp.asarray(weights.discount, dtype)
    c = jnp.where(keep, g ** (idx - 1).astype(dtype), 0.0)
    tiny = jnp.finfo(dtype).tiny
    log_info = jnp.log(jnp.maximum(_weighted_sum(dets, c), tiny))
    log_trace = jnp.log(jnp.maximum(_weighted_sum(traces, c), tiny))
    w_info = jnp.asarray(weights.w_info, dtype)
    w_trace = jnp.asarray(weights.w_trace, dtype)
    return w_trace * log_trace - w_info * log_info


def _value(L: Array) -> Array:
    return jnp.exp(jnp.clip(L, -LOSS_CLIP, LOSS_CLIP))


def mix_objective(actions, mean, cov, uav_state, horizon, params) -> Array:
    """The registered ``mix``: ``J = exp(L)`` (minimised), ``L`` of :func:`mix_loss`.

    The weights are ``params.weights`` for a :class:`WeightedParams` (traced, learnable),
    else :data:`DEFAULT_WEIGHTS`.
    """
    weights = params.weights if isinstance(params, WeightedParams) else DEFAULT_WEIGHTS
    return _value(mix_loss(actions, mean, cov, uav_state, horizon, params, weights))


def fixed_mix(weights: MixWeights):
    """The objective function of ``mix`` with constant ``weights`` (for :func:`register_mix`)."""
    w = MixWeights(*(float(x) for x in validate_weights(weights)))

    def fn(actions, mean, cov, uav_state, horizon, params):
        return _value(mix_loss(actions, mean, cov, uav_state, horizon, params, w))

    return fn


#: Polish iterations of the family: those of ``ig`` (its information term has the
#: same narrow ridges); ``kf``'s special case is reproduced with 0
#: (``PlannerConfig(newton_iterations=0)``).
MIX_NEWTON_ITERATIONS = 6
MIX_QUASI_NEWTON_ITERATIONS = 16


def register_mix(name: str, weights: MixWeights, description: str = "") -> str:
    """Register ``name`` as the ``mix`` objective with constant ``weights``.

    Registering the same weights under a name already taken by an identical
    registration is a no-op (so a learned objective can be loaded twice in one
    process); other re-registrations raise.

    Returns:
      ``name``.

    Raises:
      ValidationError: for bad weights (naming ``weights.<leaf>``) or a name taken by
        another objective.
    """
    w = validate_weights(weights)
    desc = description or "mix with weights " + ", ".join(
        f"{n}={float(getattr(w, n)):.6g}" for n in MixWeights._fields
    )
    if name in OBJECTIVES and OBJECTIVES[name].description == desc:
        return name
    register_objective(
        name,
        fixed_mix(w),
        maximize=False,
        newton_iterations=MIX_NEWTON_ITERATIONS,
        quasi_newton_iterations=MIX_QUASI_NEWTON_ITERATIONS,
        description=desc,
    )
    return name


def project_weights(weights: MixWeights, bounds=WEIGHT_BOUNDS) -> MixWeights:
    """Clip every weight into its bounds (traceable)."""
    return MixWeights(*(jnp.clip(getattr(weights, n), *bounds[n]) for n in MixWeights._fields))


def weights_to_dict(weights: MixWeights) -> dict[str, float]:
    """``{leaf: float}`` (for files)."""
    return {n: float(np.asarray(getattr(weights, n))) for n in MixWeights._fields}


register_objective(
    "mix",
    mix_objective,
    maximize=False,
    newton_iterations=MIX_NEWTON_ITERATIONS,
    quasi_newton_iterations=MIX_QUASI_NEWTON_ITERATIONS,
    description="w_trace log(sum g^(i-1) tr P_i) - w_info log(sum g^(i-1) det G_i) "
    "(weights learnable; ig and kf as special cases)",
)
