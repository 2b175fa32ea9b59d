"""Planning objectives on the nominal belief (eqs. 17-28, SPEC section 7).

An objective is a pure function

    value = fn(actions, mean, cov, uav_state, horizon, params)

with ``actions`` of shape ``(H_max, 2)`` (rows ``(a, phi)``), the current belief
``mean`` (4,) and ``cov`` (4, 4), the UAV state (4,), a traced integer
``horizon <= H_max`` (terms ``i > horizon`` are masked out) and
:class:`~igtrack_jax.params.Params`. It returns the SPEC value ``J`` (a positive
scalar). It is registered in :data:`OBJECTIVES` with its sense (maximise or
minimise); adding an objective is writing one such function and calling
:func:`register`.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from igtrack_jax.dynamics import process_noise, transition_matrix, uav_step
from igtrack_jax.information import det2, fisher_information
from igtrack_jax.kalman import linear_update, predicted_cov, symmetrize
from igtrack_jax.params import Params

Array = jnp.ndarray


def nominal_offsets(actions: Array, mean: Array, uav_state: Array, params: Params) -> Array:
    """Predicted offsets ``d_i = (A^i mu)[:2] - s_u_i[:2]``, ``i = 1..H_max`` (eq. 30).

    ``s_u_i = f(s_u_{i-1}, u_{i-1})`` (eq. 1). Because eq. (1) moves the UAV with
    the speed and heading from before the step, ``d_1`` depends on no action and
    ``u_{H-1}`` on no offset (SPEC section 2).

    Returns:
      ``d``, shape (H_max, 2) [m].
    """
    A = transition_matrix(params.dt)

    def step(carry, u):
        s, mu = carry
        s, mu = uav_step(s, u, params), A @ mu
        return (s, mu), mu[:2] - s[:2]

    _, d = jax.lax.scan(step, (uav_state, mean), actions)
    return d


def _masked_sum(terms: Array, horizon: Array) -> Array:
    """``sum_{i=1..horizon} terms[i-1]``, added in order (so a masked long horizon
    gives bit-identical sums to a short one)."""
    idx = jnp.arange(1, terms.shape[0] + 1)
    kept = jnp.where(idx <= horizon, terms, 0.0)

    def add(acc, t):
        return acc + t, None

    total, _ = jax.lax.scan(add, jnp.zeros((), terms.dtype), kept)
    return total


def ig_objective(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """IG criterion ``J = sum_{i=1..H} det(G_i)``, ``G_i = G_{i-1} + F(d_i)`` (eqs. 25-28, 32).

    Maximised. Independent of ``cov`` (the FIM depends on geometry only).
    """
    del cov
    d = nominal_offsets(actions, mean, uav_state, params)
    F = jax.vmap(fisher_information, in_axes=(0, None))(d, params)

    def accumulate(G, Fi):
        G = G + Fi
        return G, det2(G)

    _, dets = jax.lax.scan(accumulate, jnp.zeros((2, 2), F.dtype), F)
    return _masked_sum(dets, horizon)


def kf_objective(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """KF criterion ``J = sum_{i=1..H} tr(P_i)`` (eq. 19). Minimised.

    ``P_i = ((A P_{i-1} A^T + Q)^{-1} + H^T R(d_i)^{-1} H)^{-1}``, ``P_0 = P_k``,
    computed in the equivalent Joseph covariance form (no 4x4 inverses).
    """
    d = nominal_offsets(actions, mean, uav_state, params)
    A = transition_matrix(params.dt)
    Q = process_noise(params.q_filter, params.dt)

    def step(P, di):
        P = symmetrize(A @ P @ A.T + Q)
        _, P = linear_update(jnp.zeros(4, P.dtype), P, jnp.zeros(2, P.dtype), predicted_cov(di, params))
        return P, jnp.trace(P)

    _, traces = jax.lax.scan(step, cov, d)
    return _masked_sum(traces, horizon)


class Objective(NamedTuple):
    """A registered objective: the SPEC value function and its sense."""

    fn: Callable
    maximize: bool
    description: str


OBJECTIVES: dict[str, Objective] = {}


def register(name: str, fn: Callable, *, maximize: bool, description: str = "") -> None:
    """Add an objective to :data:`OBJECTIVES` (see the module docstring for ``fn``)."""
    OBJECTIVES[name] = Objective(fn, maximize, description)


register("ig", ig_objective, maximize=True,
         description="sum of determinants of the cumulative FIM (eq. 28, 32)")
register("kf", kf_objective, maximize=False,
         description="sum of traces of the predicted KF covariance (eq. 19)")


def get_objective(name: str) -> Objective:
    try:
        return OBJECTIVES[name]
    except KeyError:
        raise ValueError(
            f"objective: unknown objective {name!r}; expected one of {sorted(OBJECTIVES)}"
        ) from None


def planning_loss(name: str) -> Callable:
    """The loss the planner *minimises* for objective ``name``.

    ``-log J`` for a maximised objective, ``log J`` for a minimised one: a
    monotone transform, so the optimum is unchanged, but the IG value, which
    falls like ``r^-6`` with distance, becomes well scaled for gradient steps.
    ``J`` is floored at the smallest normal float so the log is finite.
    """
    obj = get_objective(name)
    sign = -1.0 if obj.maximize else 1.0

    def loss(actions, mean, cov, uav_state, horizon, params):
        J = obj.fn(actions, mean, cov, uav_state, horizon, params)
        tiny = jnp.finfo(J.dtype).tiny
        return sign * jnp.log(jnp.maximum(J, tiny)), J

    return loss
