"""Planning objectives on the nominal belief (eqs. 17-28, docs/theory.md).

An objective is a pure function

    value = fn(actions, mean, cov, uav_state, horizon, params)

with ``actions`` of shape ``(H_max, 2)`` (rows ``(a, phi)``), the current belief
``mean`` (4,) and ``cov`` (4, 4), the UAV state (4,), a traced integer
``horizon <= H_max`` (terms ``i > horizon`` are masked out) and
:class:`~igtrack_jax.params.Params`. It returns the reported value ``J`` (a positive
scalar). It is registered in :data:`OBJECTIVES` with its sense (maximise or
minimise); adding an objective is writing one such function and calling
:func:`register`.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from igtrack_jax.dynamics import process_noise, transition_matrix, uav_step, uav_step_entries
from igtrack_jax.information import det2, fisher_entries, fisher_information
from igtrack_jax.kalman import (
    covariance_update,
    predicted_cov,
    predicted_cov_entries,
    symmetrize,
)
from igtrack_jax.params import Params
from igtrack_jax.registry import Registry

Array = jnp.ndarray


def nominal_offsets(actions: Array, mean: Array, uav_state: Array, params: Params) -> Array:
    """Predicted offsets ``d_i = (A^i mu)[:2] - s_u_i[:2]``, ``i = 1..H_max`` (eq. 30).

    ``s_u_i = f(s_u_{i-1}, u_{i-1})`` (eq. 1). Because eq. (1) moves the UAV with
    the speed and heading from before the step, ``d_1`` depends on no action and
    ``u_{H-1}`` on no offset (docs/theory.md).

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
    kept = jnp.where(idx <= jnp.asarray(horizon, idx.dtype), terms, 0.0)

    def add(acc, t):
        return acc + t, None

    total, _ = jax.lax.scan(add, jnp.zeros((), terms.dtype), kept)
    return total


def ig_objective(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """IG criterion ``J = sum_{i=1..H} det(G_i)``, ``G_i = G_{i-1} + F(d_i)`` (eqs. 25-28, 32).

    Maximised. Independent of ``cov`` (the FIM depends on geometry only).
    Written on the scalar entries of the symmetric 2x2 matrices (no stacking or
    generic ``det``), so that under ``vmap`` the whole rollout and its gradient
    fuse into a few elementwise loops.
    """
    del cov
    T = params.dt
    tx, ty, tvx, tvy = mean[0], mean[1], mean[2], mean[3]
    idx = jnp.arange(1, actions.shape[0] + 1)
    horizon = jnp.asarray(horizon, idx.dtype)

    def step(carry, inp):
        x, y, v, th, tx, ty, G00, G01, G11, J = carry
        u, i = inp
        x, y, v, th = uav_step_entries(x, y, v, th, u[0], u[1], params)  # eq. (1)
        tx, ty = tx + T * tvx, ty + T * tvy  # mu_i = A mu_{i-1}
        F00, F01, F11 = fisher_entries(tx - x, ty - y, params)
        G00, G01, G11 = G00 + F00, G01 + F01, G11 + F11  # eq. (25)
        J = J + jnp.where(i <= horizon, G00 * G11 - G01 * G01, 0.0)
        return (x, y, v, th, tx, ty, G00, G01, G11, J), None

    zero = jnp.zeros((), mean.dtype)
    init = (uav_state[0], uav_state[1], uav_state[2], uav_state[3], tx, ty, zero, zero, zero, zero)
    carry, _ = jax.lax.scan(step, init, (actions, idx))
    return carry[-1]


def ig_objective_matrix(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """Cross-check twin of :func:`ig_objective`, written with 2x2 matrices (readable; tests only)."""
    del cov
    d = nominal_offsets(actions, mean, uav_state, params)
    F = jax.vmap(fisher_information, in_axes=(0, None))(d, params)

    def accumulate(G, Fi):
        G = G + Fi
        return G, det2(G)

    _, dets = jax.lax.scan(accumulate, jnp.zeros((2, 2), F.dtype), F)
    return _masked_sum(dets, horizon)


def kf_entries_step(Pe, dx, dy, params: Params, T, q_blocks) -> tuple:
    """One step of the KF criterion's covariance recursion (eq. 19) on the ten distinct
    entries ``Pe = (p00, p01, p02, p03, p11, p12, p13, p22, p23, p33)`` of the symmetric
    ``P``: predict ``A P A^T + Q``, then update with ``R(d)`` at the ground offset
    ``(dx, dy)`` [m] in the covariance form ``P - M S^-1 M^T``.

    Args:
      Pe: the entries of ``P_{i-1}``.
      dx: target minus UAV position at step ``i``, x [m].
      dy: the same, y [m].
      params: model parameters.
      T: the step time [s].
      q_blocks: ``(q T^3 / 3, q T^2 / 2, q T)``, the blocks of ``Q(q)``.

    Returns:
      The entries of ``P_i``, in the same order.
    """
    q3, q2, q1 = q_blocks
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = Pe
    # predict: A P A^T + Q with A = [[I, T I], [0, I]]
    p00, p01, p11, p02, p03, p12, p13, p22, p33 = (
        p00 + 2 * T * p02 + T * T * p22 + q3,
        p01 + T * (p03 + p12) + T * T * p23,
        p11 + 2 * T * p13 + T * T * p33 + q3,
        p02 + T * p22 + q2,
        p03 + T * p23,
        p12 + T * p23,
        p13 + T * p33 + q2,
        p22 + q1,
        p33 + q1,
    )
    # update with R(d_i): P - M S^-1 M^T, M = P H^T (rows m_i = (P_i0, P_i1))
    R00, R01, R11 = predicted_cov_entries(dx, dy, params)
    s00, s01, s11 = p00 + R00, p01 + R01, p11 + R11
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    m = ((p00, p01), (p01, p11), (p02, p12), (p03, p13))
    w = tuple((a * i00 + b * i01, a * i01 + b * i11) for a, b in m)  # M S^-1

    def dP(i, j):
        return w[i][0] * m[j][0] + w[i][1] * m[j][1]

    Pe = (
        p00 - dP(0, 0),
        p01 - dP(0, 1),
        p02 - dP(0, 2),
        p03 - dP(0, 3),
        p11 - dP(1, 1),
        p12 - dP(1, 2),
        p13 - dP(1, 3),
        p22 - dP(2, 2),
        p23 - dP(2, 3),
        p33 - dP(3, 3),
    )
    return Pe


def kf_objective(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """KF criterion ``J = sum_{i=1..H} tr(P_i)`` (eq. 19). Minimised.

    ``P_i = ((A P_{i-1} A^T + Q)^{-1} + H^T R(d_i)^{-1} H)^{-1}``, ``P_0 = P_k``,
    computed in the equivalent covariance form ``P - P H^T S^-1 H P``,
    ``S = H P H^T + R`` (no 4x4 inverses), on the ten distinct entries of the
    symmetric ``P`` so that the rollout fuses under ``vmap`` (see
    :func:`kf_objective_matrix` for the matrix form).
    """
    T = params.dt
    q = params.q_filter
    q3, q2, q1 = q * T**3 / 3, q * T**2 / 2, q * T  # Q(q) blocks
    idx = jnp.arange(1, actions.shape[0] + 1)
    horizon = jnp.asarray(horizon, idx.dtype)
    P = symmetrize(cov)
    P0 = (P[0, 0], P[0, 1], P[0, 2], P[0, 3], P[1, 1], P[1, 2], P[1, 3], P[2, 2], P[2, 3], P[3, 3])

    def step(carry, inp):
        x, y, v, th, tx, ty, Pe, J = carry
        u, i = inp
        x, y, v, th = uav_step_entries(x, y, v, th, u[0], u[1], params)  # eq. (1)
        tx, ty = tx + T * mean[2], ty + T * mean[3]
        Pe = kf_entries_step(Pe, tx - x, ty - y, params, T, (q3, q2, q1))
        tr = Pe[0] + Pe[4] + Pe[7] + Pe[9]
        J = J + jnp.where(i <= horizon, tr, 0.0)
        return (x, y, v, th, tx, ty, Pe, J), None

    zero = jnp.zeros((), mean.dtype)
    init = (uav_state[0], uav_state[1], uav_state[2], uav_state[3], mean[0], mean[1], P0, zero)
    carry, _ = jax.lax.scan(step, init, (actions, idx))
    return carry[-1]


def kf_objective_matrix(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """Cross-check twin of :func:`kf_objective`, written with 4x4 matrices (readable; tests only)."""
    d = nominal_offsets(actions, mean, uav_state, params)
    A = transition_matrix(params.dt)
    Q = process_noise(params.q_filter, params.dt)

    def step(P, di):
        P = covariance_update(symmetrize(A @ P @ A.T + Q), predicted_cov(di, params))
        return P, jnp.trace(P)

    _, traces = jax.lax.scan(step, cov, d)
    return _masked_sum(traces, horizon)


class Objective(NamedTuple):
    """A registered objective: the value function, its sense, and how many
    projected-Newton polish iterations the planner gives it by default (0 for
    smooth landscapes that Adam alone solves; see ``planner._newton_polish``).

    ``newton_iterations`` counts polish iterations with an exact Hessian each
    (``PlannerConfig.hessian_update = "none"``, the ``v0.1`` planner);
    ``quasi_newton_iterations`` those of the default polish, one exact Hessian
    and then symmetric-rank-one updates (``"sr1"``), whose steps are cheaper and
    weaker, so an objective may want more of them (``None``: as many as
    ``newton_iterations``).
    """

    fn: Callable
    maximize: bool
    description: str
    newton_iterations: int = 0
    quasi_newton_iterations: int | None = None

    def polish_iterations(self, hessian_update: str) -> int:
        """The default number of polish iterations for the planner's
        ``hessian_update`` (``"sr1"``: ``quasi_newton_iterations`` if set)."""
        if hessian_update == "sr1" and self.quasi_newton_iterations is not None:
            return int(self.quasi_newton_iterations)
        return int(self.newton_iterations)


#: Registry of objectives: name -> :class:`Objective`.
OBJECTIVES: Registry[Objective] = Registry("objective")


def register_objective(
    name: str,
    fn: Callable,
    *,
    maximize: bool,
    description: str = "",
    newton_iterations: int = 0,
    quasi_newton_iterations: int | None = None,
) -> None:
    """Add an objective (see the module docstring for ``fn``'s signature).

    Args:
      name: the new name (names are never re-bound).
      fn: ``fn(actions, mean, cov, uav_state, horizon, params) -> J``, pure and
        differentiable, ``J > 0``.
      maximize: whether the planner maximises ``J`` (else it minimises it).
      description: one line for listings.
      newton_iterations: projected-Newton polish iterations the planner gives it
        by default (``PlannerConfig.newton_iterations = None``) when every
        iteration computes the exact Hessian (``hessian_update = "none"``).
      quasi_newton_iterations: the same for the default polish (one exact
        Hessian, then SR1 updates, ``hessian_update = "sr1"``); ``None``: as
        many as ``newton_iterations``.

    Raises:
      ValidationError: if the name is taken.
    """
    OBJECTIVES.register(
        name,
        objective_entry(
            fn,
            maximize=maximize,
            description=description,
            newton_iterations=newton_iterations,
            quasi_newton_iterations=quasi_newton_iterations,
        ),
    )


def objective_entry(
    fn: Callable,
    *,
    maximize: bool,
    description: str = "",
    newton_iterations: int = 0,
    quasi_newton_iterations: int | None = None,
) -> Objective:
    """The :class:`Objective` of a registration (the arguments of
    :func:`register_objective`, for any objective registry)."""
    quasi = None if quasi_newton_iterations is None else int(quasi_newton_iterations)
    return Objective(fn, bool(maximize), description, int(newton_iterations), quasi)


def get_objective(name: str) -> Objective:
    """The registered :class:`Objective` called ``name`` (``ValidationError`` if none)."""
    return OBJECTIVES.get(name)


# The IG landscape has narrow ridges (a pass within ~eps of the predicted target
# makes det G spike) that Adam's fixed-size steps miss: polish with Newton; the
# SR1 polish needs 16 of its cheaper steps to match 6 exact ones (docs/performance.md).
register_objective(
    "ig",
    ig_objective,
    maximize=True,
    newton_iterations=6,
    quasi_newton_iterations=16,
    description="sum of determinants of the cumulative FIM (eq. 28, 32)",
)
register_objective(
    "kf",
    kf_objective,
    maximize=False,
    newton_iterations=0,
    description="sum of traces of the predicted KF covariance (eq. 19)",
)


def planning_loss(name: str) -> Callable:
    """The loss the planner *minimises* for objective ``name``.

    ``-log J`` for a maximised objective, ``log J`` for a minimised one: a
    monotone transform, so the optimum is unchanged, but the IG value, which
    falls like ``r^-6`` (``r^-4`` beyond ``1/(sqrt(8) sigma_r)``) with distance, becomes well scaled for gradient steps.
    ``J`` is floored at the smallest normal float so the log is finite.
    """
    obj = get_objective(name)

    def loss(actions, mean, cov, uav_state, horizon, params):
        J = obj.fn(actions, mean, cov, uav_state, horizon, params)
        return log_loss(J, obj.maximize), J

    return loss


def log_loss(J, maximize: bool):
    """The planner's loss of a value ``J``: ``-log J`` if ``maximize``, else ``log J``,
    with ``J`` floored at the smallest normal float so that the log is finite."""
    sign = -1.0 if maximize else 1.0
    tiny = jnp.finfo(J.dtype).tiny
    return sign * jnp.log(jnp.maximum(J, tiny))


# ----------------------------------------------------------------- more objectives
#
# Three further criteria on the same nominal belief (research options; the two
# above are the paper's). Each masks the terms i > horizon with jnp.where so a
# masked term adds an exact zero, and each returns a positive J.


def _prior_position_cov(cov: Array) -> tuple[Array, Array, Array]:
    """Entries ``(p00, p01, p11)`` of the symmetrised position block ``P_k[:2, :2]``."""
    return cov[0, 0], 0.5 * (cov[0, 1] + cov[1, 0]), cov[1, 1]


def ig_logdet_objective(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """Bayesian log-det criterion: ``J = sum_{i=1..H} log det(I + P G_i)``. Maximised.

    ``P = P_k[:2, :2]`` (the posterior position covariance), ``G_i`` the
    cumulative position FIM of :func:`ig_objective`. With the prior position
    information ``J0 = P^{-1}`` this is

        ``J = sum_{i=1..H} log det(J0 + G_i) - H log det J0``,

    the criterion ``sum_i log det(J0 + G_i)`` shifted by a term that depends on
    no action (so the same argmax), chosen so that ``J >= 0`` (``= 0`` only if
    every ``G_i = 0``) and the planner's ``-log J`` applies as for the other
    objectives; the reported value is this ``J`` [nats x 2: ``log det(I + P G_i)``
    is twice the Gaussian information gain about the position]. Evaluated as
    ``log1p(tr(P G) + det P det G)`` (``det(I + M) = 1 + tr M + det M`` for 2x2),
    whose terms are all ``>= 0``: no cancellation, exactly 0 for ``G = 0``.
    """
    p00, p01, p11 = _prior_position_cov(cov)
    detP = p00 * p11 - p01 * p01
    d = nominal_offsets(actions, mean, uav_state, params)
    idx = jnp.arange(1, actions.shape[0] + 1)
    horizon = jnp.asarray(horizon, idx.dtype)

    def step(carry, inp):
        G00, G01, G11, J = carry
        di, i = inp
        F00, F01, F11 = fisher_entries(di[0], di[1], params)
        G00, G01, G11 = G00 + F00, G01 + F01, G11 + F11
        trPG = p00 * G00 + 2.0 * p01 * G01 + p11 * G11
        term = jnp.log1p(trPG + detP * (G00 * G11 - G01 * G01))
        J = J + jnp.where(i <= horizon, term, 0.0)
        return (G00, G01, G11, J), None

    zero = jnp.zeros((), mean.dtype)
    carry, _ = jax.lax.scan(step, (zero, zero, zero, zero), (d, idx))
    return carry[-1]


def _solve2_sym(S00, S01, S11, b0, b1):
    """``S^{-1} b`` for a symmetric 2x2 ``S`` (closed form)."""
    det = S00 * S11 - S01 * S01
    return (S11 * b0 - S01 * b1) / det, (S00 * b1 - S01 * b0) / det


def pcrlb_objective(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """Posterior Cramer-Rao bound: ``J = sum_{i=1..H} tr([J_i^{-1}]_pos)``. Minimised.

    The PCRLB recursion on the 4-state CV target (Tichavsky et al. 1998),

        ``J_i = (A J_{i-1}^{-1} A^T + Q)^{-1} + H^T F(d_i) H``,  ``J_0 = P_k^{-1}``,

    with ``F(d_i)`` the radar's 2x2 position FIM (``information.fisher_information``,
    including the range-variance term ``8/r^4``) at the nominal offset. In the
    covariance form ``P_i = J_i^{-1}`` this is (no 4x4 inverse, and valid for a
    singular ``F``, e.g. 0 directly overhead):

        ``Pb = A P_{i-1} A^T + Q``, ``M = Pb H^T``, ``S = H Pb H^T``,
        ``P_i = Pb - M (I + F S)^{-1} F M^T``,

    using ``(Pb^{-1} + H^T F H)^{-1} = Pb - M (F^{-1} + S)^{-1} M^T`` and
    ``(F^{-1} + S)^{-1} = (I + F S)^{-1} F`` (symmetric). ``I + F S`` is
    invertible (``F S`` has non-negative eigenvalues); its inverse is the 2x2
    closed form. The value is the position-block trace ``P_i[0,0] + P_i[1,1]``
    [m^2], summed; ``P_i`` is symmetrised each step.
    """
    A = transition_matrix(params.dt)
    Q = process_noise(params.q_filter, params.dt)
    d = nominal_offsets(actions, mean, uav_state, params)
    idx = jnp.arange(1, actions.shape[0] + 1)
    horizon = jnp.asarray(horizon, idx.dtype)
    eye2 = jnp.eye(2, dtype=cov.dtype)

    def step(carry, inp):
        P, J = carry
        di, i = inp
        Pb = symmetrize(A @ P @ A.T + Q)
        M = Pb[:, :2]
        S = Pb[:2, :2]
        F = fisher_information(di, params)
        B = eye2 + F @ S  # I + F S
        detB = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
        Binv = jnp.stack([jnp.stack([B[1, 1], -B[0, 1]]), jnp.stack([-B[1, 0], B[0, 0]])]) / detB
        W = symmetrize(Binv @ F)  # (F^-1 + S)^-1
        P = symmetrize(Pb - M @ W @ M.T)
        J = J + jnp.where(i <= horizon, P[0, 0] + P[1, 1], 0.0)
        return (P, J), None

    zero = jnp.zeros((), mean.dtype)
    (_, J), _ = jax.lax.scan(step, (symmetrize(cov), zero), (d, idx))
    return J


def _det4_sym_blocks(A, B, C):
    """Determinant of the symmetric 4x4 ``[[A, B], [B, C]]`` from the 2x2 blocks
    ``A, B, C`` given as entry triples ``(x00, x01, x11)`` (each block symmetric).

    Laplace expansion along the first two rows: a polynomial in the entries (no
    division, no pivoting), so it is finite with a finite gradient everywhere,
    including at singular matrices (where ``jnp.linalg.det``'s derivative is not).
    """
    a00, a01, a11 = A
    b00, b01, b11 = B
    c00, c01, c11 = C
    # rows 0,1 = [a00 a01 b00 b01; a01 a11 b01 b11]; rows 2,3 = [b00 b01 c00 c01; b01 b11 c01 c11]
    top = ((a00, a01, b00, b01), (a01, a11, b01, b11))
    bot = ((b00, b01, c00, c01), (b01, b11, c01, c11))

    def minor(rows, j, k):
        return rows[0][j] * rows[1][k] - rows[0][k] * rows[1][j]

    # (S, complement, sign) with sign (-1)^(0+1+j+k) for 0-based columns j < k
    pairs = (
        ((0, 1), (2, 3), 1.0),
        ((0, 2), (1, 3), -1.0),
        ((0, 3), (1, 2), 1.0),
        ((1, 2), (0, 3), 1.0),
        ((1, 3), (0, 2), -1.0),
        ((2, 3), (0, 1), 1.0),
    )
    total = 0.0
    for (j, k), (l, m), sign in pairs:
        total = total + sign * minor(top, j, k) * minor(bot, l, m)
    return total


def ig4_objective(actions, mean, cov, uav_state, horizon, params: Params) -> Array:
    """4-state IG criterion: ``J = sum_{i=2..H} det(G4_i)``. Maximised.

    Eqs. 20-24 read as information about the *whole* current state
    ``x_k = (x, y, vx, vy)`` instead of its position only. The noise-free
    measurement at step ``k + i`` depends on ``x_k`` through the predicted
    position ``H A^i x_k = pos + i T vel`` (``A^i = [[I, iT I], [0, I]]``), so
    by the chain rule (eq. 26 with ``s = x_k``) one measurement adds

        ``(H A^i)^T F(d_i) (H A^i) = [[F, t_i F], [t_i F, t_i^2 F]] = (c_i c_i^T) kron F(d_i)``,

    ``c_i = (1, t_i)``, ``t_i = i T``, and the cumulative 4x4 FIM is
    ``G4_i = sum_{j<=i} (c_j c_j^T) kron F(d_j)`` (``G4_0 = 0``), i.e. the blocks
    ``[[sum F_j, sum t_j F_j], [sum t_j F_j, sum t_j^2 F_j]]``.

    ``G4_1`` has rank 2 (one measurement cannot observe the velocity), so
    ``det G4_1 = 0`` identically; the sum therefore starts at ``i = 2`` (the
    ``i = 1`` term is an exact 0 instead of rounding noise). No prior is added:
    like ``ig`` the criterion depends on geometry only (not on ``cov``). For
    ``H = 1`` the value is 0 and the objective is constant (the planner
    returns its warm start, as for ``ig`` at ``H = 1``); for ``H >= 2``
    ``det G4_H > 0`` whenever two offsets carry full-rank FIMs. ``det`` is the
    polynomial Laplace expansion (:func:`_det4_sym_blocks`) [m^-4 (m/s)^-4].
    """
    del cov
    d = nominal_offsets(actions, mean, uav_state, params)
    idx = jnp.arange(1, actions.shape[0] + 1)
    horizon = jnp.asarray(horizon, idx.dtype)
    T = params.dt

    def step(carry, inp):
        A, B, C, J = carry
        di, i = inp
        t = i.astype(mean.dtype) * T
        F00, F01, F11 = fisher_entries(di[0], di[1], params)
        A = (A[0] + F00, A[1] + F01, A[2] + F11)
        B = (B[0] + t * F00, B[1] + t * F01, B[2] + t * F11)
        C = (C[0] + t * t * F00, C[1] + t * t * F01, C[2] + t * t * F11)
        term = _det4_sym_blocks(A, B, C)
        J = J + jnp.where((i <= horizon) & (i >= 2), term, 0.0)
        return (A, B, C, J), None

    zero = jnp.zeros((), mean.dtype)
    z3 = (zero, zero, zero)
    carry, _ = jax.lax.scan(step, (z3, z3, z3, zero), (d, idx))
    return carry[-1]


# newton_iterations measured against multi-start SLSQP (reference.solve) on 48
# seeded problems per objective (horizons 3 and 6, all groups, near/far/overhead):
# ig-logdet and pcrlb are smooth (48/48 within 1% with Adam alone, 0 polish);
# ig-4x4 has the IG ridges, squared (47/48 with 6 Newton steps, 48/48 with 12).
register_objective(
    "ig-logdet",
    ig_logdet_objective,
    maximize=True,
    newton_iterations=0,
    description="sum of log det(I + P_pos G_i): Bayesian D-optimal information gain",
)
register_objective(
    "pcrlb",
    pcrlb_objective,
    maximize=False,
    newton_iterations=0,
    description="sum of position traces of the posterior Cramer-Rao bound",
)
register_objective(
    "ig-4x4",
    ig4_objective,
    maximize=True,
    newton_iterations=12,
    description="sum of det of the cumulative 4x4 FIM about (position, velocity)",
)
