"""Receding-horizon planner: multi-start projected gradient search on the action box
(Algorithm 1).

The decision variables are the normalised actions ``x = u / (accel_max, bank_max)``
in the box ``[-1, 1]^(H_max x 2)``. Three stages, all with static iteration counts:

1. every start (the warm start, straight, hard left, hard right) runs
   ``Config.iterations`` ``optax.adam`` steps with a cosine-decayed learning rate,
   each followed by ``optax.projections.projection_box``; the best iterate is kept;
2. the best result is refined by projected damped Newton steps
   (:func:`_newton_polish`; the objective's registered default: 6 for ``ig``,
   whose ridges Adam misses, 0 for ``kf``);
3. the starts and the refined candidates are re-evaluated exactly and the best
   wins (ties to the earliest), so the result is never worse than any start.

The loss is the monotone transform of :func:`~igtrack_jax.objectives.planning_loss`;
the reported value is the SPEC value ``J``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from igtrack_jax.objectives import get_objective, planning_loss
from igtrack_jax.params import Config, Params

Array = jnp.ndarray


class PlanResult(NamedTuple):
    """One decision.

    Attributes:
      actions: ``(H_max, 2)`` actions ``(a [m/s^2], phi [rad])``; rows past the
        horizon are the (unused) start values.
      value: the SPEC objective value ``J`` of ``actions``.
      start_values: ``(n_starts,)`` SPEC values of the starts before optimisation.
    """

    actions: Array
    value: Array
    start_values: Array


def action_scale(params: Params) -> Array:
    """``(accel_max, bank_max)``, shape (2,)."""
    return jnp.stack([params.accel_max, params.bank_max])


def starts(warm: Array, params: Params, bank_starts=Config.bank_starts) -> Array:
    """Starting sequences, normalised, shape ``(1 + len(bank_starts), H_max, 2)``.

    The first is the warm start (clipped into the box), then the constant bank
    fractions ``bank_starts`` (``Config.bank_starts``) at zero acceleration.
    """
    x_warm = jnp.clip(warm / action_scale(params), -1.0, 1.0)
    fixed = jnp.stack(
        [jnp.broadcast_to(jnp.array([0.0, b], warm.dtype), warm.shape) for b in bank_starts]
    )
    return jnp.concatenate([x_warm[None], fixed], axis=0)


def shift_plan(actions: Array, horizon: Array) -> Array:
    """Warm start for the next decision: drop ``u_0``, repeat the last active action.

    ``new[i] = actions[min(i + 1, horizon - 1)]``, shape ``(H_max, 2)``.
    """
    idx = jnp.minimum(jnp.arange(actions.shape[0]) + 1, jnp.maximum(horizon - 1, 0))
    return actions[idx]


def make_optimizer(config: Config) -> optax.GradientTransformation:
    """Adam with a cosine-decayed step (the planner's optax value)."""
    schedule = optax.cosine_decay_schedule(
        config.learning_rate, max(config.iterations, 1), alpha=config.final_lr_fraction
    )
    return optax.adam(schedule)


def _solve_from(x0, loss_x, optimizer, iterations):
    """Projected Adam from ``x0``; returns the best iterate and its (loss, value)."""

    def step(carry, _):
        x, opt_state, best_x, best_loss, best_J = carry
        (loss, J), g = jax.value_and_grad(loss_x, has_aux=True)(x)
        better = loss < best_loss
        best_x = jnp.where(better, x, best_x)
        best_loss = jnp.where(better, loss, best_loss)
        best_J = jnp.where(better, J, best_J)
        # optax mixes its int32 step count with floats; allow that even when the
        # caller (the test-suite) runs with strict promotion.
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = optimizer.update(g, opt_state, x)
        x = optax.projections.projection_box(optax.apply_updates(x, updates), -1.0, 1.0)
        return (x, opt_state, best_x, best_loss, best_J), None

    loss0, J0 = loss_x(x0)
    with jax.numpy_dtype_promotion("standard"):
        init = (x0, optimizer.init(x0), x0, loss0, J0)
    (x, _, best_x, best_loss, best_J), _ = jax.lax.scan(step, init, None, length=iterations)
    loss_last, J_last = loss_x(x)
    better = loss_last < best_loss
    return (
        jnp.where(better, x, best_x),
        jnp.where(better, loss_last, best_loss),
        jnp.where(better, J_last, best_J),
        loss0,
        J0,
    )


def _solve_in_order(A: Array, b: Array) -> Array:
    """``A^-1 b`` by Gauss-Jordan elimination in a fixed pivot order, no pivoting.

    Used instead of ``jnp.linalg.solve`` (LAPACK LU) on purpose: LAPACK's
    recursive blocking depends on the matrix size, so a masked horizon
    (trailing inert variables, block ``lam I``) would round differently from a
    separate run at that horizon, and the chaotic closed loop would amplify the
    difference. Here every operation is elementwise in a fixed order and inert
    trailing variables contribute exact zeros, so sweeps stay bit-identical.
    ``A`` is the damped Newton matrix; a bad pivot yields a non-finite step,
    which the caller rejects (and then raises the damping).
    """
    n = A.shape[0]
    M = jnp.concatenate([A, b[:, None]], axis=1)

    def eliminate(k, M):
        row = M[k] / M[k, k]
        M = M - M[:, k][:, None] * row[None, :]
        return M.at[k].set(row)

    return jax.lax.fori_loop(0, n, eliminate, M)[:, n]


def _newton_polish(x0, loss0, J0, loss_x, iterations):
    """Projected Levenberg-Marquardt-damped Newton steps on the box, from ``x0``.

    Adam's fixed-size steps cannot climb the narrow ridges of the IG objective
    (a pass within ~eps of the predicted target makes ``det G`` spike), so the
    best Adam iterates are refined with exact second-order steps (as SQP
    would): per iteration, the gradient ``g`` and Hessian ``B`` of the loss
    (forward-over-reverse ``jax.jacfwd`` of ``jax.grad``), the variables held at a bound by the gradient are
    frozen (projected Newton, Bertsekas 1982), ``(B_free + lam I) p = -g_free``
    is solved, ``x + p`` is projected onto the box and accepted only if the loss
    decreases; ``lam`` shrinks 4x on success and grows 4x on failure, so the
    loss never increases and an indefinite ``B`` is handled by damping.
    The last action row is left out: it affects no term (SPEC section 2).
    """
    shape = x0.shape
    last = x0[-1:]

    def full(z):
        return jnp.concatenate([z.reshape(shape[0] - 1, shape[1]), last], axis=0)

    flat_loss = lambda z: loss_x(full(z))[0]  # noqa: E731
    grad_fn = jax.grad(flat_loss)

    def grad_and_hessian(z):
        # forward-over-reverse: the Hessian and (as aux) the gradient in one pass
        g = grad_fn(z)
        return g, g

    hess_fn = jax.jacfwd(grad_and_hessian, has_aux=True)

    def step(carry, _):
        x, loss, J, lam = carry
        B, g = hess_fn(x)
        held = ((x <= -1.0) & (g > 0)) | ((x >= 1.0) & (g < 0))
        free = ~held
        Bf = jnp.where(free[:, None] & free[None, :], B, 0.0)
        A = Bf + jnp.diag(jnp.where(free, lam, 1.0))
        p = _solve_in_order(A, -jnp.where(free, g, 0.0))
        p = jnp.where(jnp.all(jnp.isfinite(p)), p, 0.0)  # a failed solve: no step
        x_new = jnp.clip(x + p, -1.0, 1.0)
        loss_new, J_new = loss_x(full(x_new))
        ok = loss_new < loss  # False for NaN too
        return (
            jnp.where(ok, x_new, x),
            jnp.where(ok, loss_new, loss),
            jnp.where(ok, J_new, J),
            jnp.clip(jnp.where(ok, lam * 0.25, lam * 4.0), 1e-10, 1e10),
        ), None

    lam0 = jnp.ones((), x0.dtype)
    (z, loss, J, _), _ = jax.lax.scan(step, (x0[:-1].ravel(), loss0, J0, lam0), None,
                                      length=iterations)
    return full(z), loss, J


def resolved_newton_iterations(config: Config) -> int:
    """``config.newton_iterations``, or the objective's registered default if ``None``."""
    if config.newton_iterations is None:
        return get_objective(config.objective).newton_iterations
    return int(config.newton_iterations)


def plan_impl(mean, cov, uav_state, warm, horizon, params: Params, config: Config, *,
              differentiable: bool = False) -> PlanResult:
    """One decision (pure, unjitted; ``vmap`` it for many). See :func:`plan`.

    Stage 1: projected Adam from every start (``vmap``). Stage 2: projected
    damped Newton (:func:`_newton_polish`) on the ``config.polish`` best Adam
    results. Both stages run in ``config.planner_dtype`` (float64 by default;
    float32 is an opt-in speed mode with twice the SIMD width). The decision itself is
    made in the inputs' dtype (float64): the starts and the refined
    candidates are compared by their exact values (the search's own with a
    float64 search, re-evaluated after a float32 one) and the best wins, ties going to the
    earliest (a start before its refinement, the warm start first), so the
    result is never worse than a start and a constant objective (``H = 1``)
    returns the warm start (SPEC section 2). ``value`` is the exact SPEC ``J``.

    Derivatives (see :func:`_decision`): by default ``actions`` carry no
    gradient and ``jax.grad`` of ``value`` is the envelope gradient (the
    objective's derivative at the chosen actions held fixed). With the static
    ``differentiable=True`` the search itself is differentiated (Adam with a
    safe square root; used by ``gradients.closed_loop_gradient(...,
    through_planner=True)``).
    """
    loss = planning_loss(config.objective)
    newton_iterations = resolved_newton_iterations(config)
    scale = action_scale(params)

    def loss_exact(x):
        return loss(x * scale, mean, cov, uav_state, horizon, params)

    dt = jnp.dtype(config.planner_dtype)
    cast = lambda t: jax.tree.map(lambda a: jnp.asarray(a).astype(dt), t)  # noqa: E731
    search_inputs = (mean, cov, uav_state, params)
    if not differentiable:  # the search is not differentiated: do not even trace its tangents
        search_inputs = jax.lax.stop_gradient(search_inputs)
    mean_s, cov_s, uav_s, params_s = cast(search_inputs)
    scale_s = action_scale(params_s)

    def loss_x(x):
        return loss(x * scale_s, mean_s, cov_s, uav_s, horizon, params_s)

    optimizer = make_optimizer(config) if not differentiable else make_safe_optimizer(config, dt)
    x0s = starts(warm, params, config.bank_starts)
    if not differentiable:
        x0s = jax.lax.stop_gradient(x0s)
    best_x, best_loss, best_J, loss0, J0 = jax.vmap(
        lambda x0: _solve_from(x0, loss_x, optimizer, config.iterations)
    )(x0s.astype(dt))
    if config.polish > 0 and newton_iterations > 0 and warm.shape[0] > 1:
        m = min(config.polish, best_loss.shape[0])
        _, top = jax.lax.top_k(-best_loss, m)
        px, pl, pJ = jax.vmap(
            lambda x, l, j: _newton_polish(x, l, j, loss_x, newton_iterations)
        )(best_x[top], best_loss[top], best_J[top])
        best_x = best_x.at[top].set(px)
        best_loss, best_J = best_loss.at[top].set(pl), best_J.at[top].set(pJ)
    # Exact decision among starts (first) and refined candidates.
    cands = jnp.concatenate([x0s, best_x.astype(x0s.dtype)], axis=0)
    if dt == jnp.result_type(x0s):
        # the search ran in the input dtype: its values are already exact
        cand_loss = jnp.concatenate([loss0, best_loss])
        cand_J = jnp.concatenate([J0, best_J])
    else:
        cand_loss, cand_J = jax.vmap(loss_exact)(cands)
    cand_loss = jnp.where(jnp.isnan(cand_loss), jnp.inf, cand_loss)
    k = jnp.argmin(cand_loss)  # first minimiser
    return _decision(cands, cand_J, k, x0s.shape[0], scale, loss_exact, differentiable)


def make_safe_optimizer(config: Config, dtype) -> optax.GradientTransformation:
    """:func:`make_optimizer` whose square root is differentiable at a zero moment.

    Adam's ``sqrt(nu)`` has an infinite derivative at ``nu = 0``, which occurs on
    the rows whose gradient is zero by design (masked rows, the inert last
    action); reverse mode then multiplies ``inf`` by a zero cotangent (NaN).
    ``eps_root = finfo(dtype).tiny`` (the smallest normal number) makes that
    derivative finite; it changes the forward iterates only where
    ``nu < ~tiny / eps_machine`` (gradients below ~1e-146 in float64), i.e. it
    leaves them bit-identical in practice, and on the zero rows exactly.
    """
    schedule = optax.cosine_decay_schedule(
        config.learning_rate, max(config.iterations, 1), alpha=config.final_lr_fraction
    )
    return optax.adam(schedule, eps_root=float(jnp.finfo(dtype).tiny))


def _decision(cands, cand_J, k, n_starts, scale, loss_exact, differentiable) -> PlanResult:
    """The :class:`PlanResult` of candidate ``k``, with well-defined derivatives.

    Forward values are bit-identical to ``(cands[k] * scale, cand_J[k])``. The
    value is ``stop_gradient(cand_J[k]) + (J - stop_gradient(J))`` with
    ``J = J(x_k, params)`` re-evaluated at the chosen normalised actions: its
    forward part adds an exact zero, its derivative is that of ``J``. Unless
    ``differentiable``, ``x_k`` is held fixed (``stop_gradient``), so
    ``jax.grad`` of the value is the envelope-theorem gradient
    ``dJ/dp (x*, p)`` at fixed *normalised* actions (for ``accel_max`` and
    ``bank_max`` this includes the shadow price of the box bounds), and the
    returned actions carry no gradient: the argmin selection is piecewise
    constant and an iterative solver's derivative is not that of its optimum.
    """
    x = cands[k]
    if not differentiable:
        x = jax.lax.stop_gradient(x)
    _, J = loss_exact(x)
    delta = J - jax.lax.stop_gradient(J)
    delta = jnp.where(delta == 0.0, delta, 0.0)  # a non-finite J leaves the value as is
    value = jax.lax.stop_gradient(cand_J[k]) + delta
    actions, start_values = x * scale, cand_J[:n_starts]
    if not differentiable:
        actions, start_values = jax.lax.stop_gradient((actions, start_values))
    return PlanResult(actions, value, start_values)


_plan_jit = jax.jit(plan_impl, static_argnames=("config",))


def plan_many_impl(mean, cov, uav_state, warm, horizon, params: Params,
                   config: Config) -> PlanResult:
    """:func:`plan_impl` ``vmap``-ped over problems (pure, unjitted).

    Leading axis ``B`` on ``mean`` (B, 4), ``cov`` (B, 4, 4), ``uav_state`` (B, 4),
    ``warm`` (B, H_max, 2) and every ``params`` leaf (B,); ``horizon`` is shared.
    """
    return jax.vmap(lambda m, P, s, w, prm: plan_impl(m, P, s, w, horizon, prm, config))(
        mean, cov, uav_state, warm, params)


#: Jitted :func:`plan_many_impl`: many decisions in one compiled call.
plan_many = jax.jit(plan_many_impl, static_argnames=("config",))


def plan(
    mean: Array,
    cov: Array,
    uav_state: Array,
    params: Params,
    *,
    config: Config = Config(),
    warm: Array | None = None,
    horizon: Array | int | None = None,
) -> PlanResult:
    """Best action sequence for one belief, jit-compiled (also fine under ``vmap``).

    Args:
      mean: target mean ``(x, y, vx, vy)``, shape (4,); cov: (4, 4).
      uav_state: ``(x, y, v, theta)``, shape (4,).
      params: model parameters.
      config: static settings (objective, ``max_horizon``, iterations, ...).
      warm: warm-start actions ``(max_horizon, 2)``; zeros if omitted.
      horizon: active horizon ``<= config.max_horizon`` (traced); default the maximum.

    Returns:
      :class:`PlanResult`; apply ``actions[0]``.
    """
    dtype = jnp.result_type(mean, float)
    if warm is None:
        warm = jnp.zeros((config.max_horizon, 2), dtype)
    if horizon is None:
        horizon = config.max_horizon
    return _plan_jit(mean, cov, uav_state, warm, jnp.asarray(horizon), params, config)
