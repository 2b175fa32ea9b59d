"""Receding-horizon planner: multi-start projected gradient search on the action box
(Algorithm 1).

The decision variables are the normalised actions ``x = u / (accel_max, bank_max)``
in the box ``[-1, 1]^(H_max x 2)``. Three stages, all with static iteration counts:

1. every start (the warm start, straight, hard left, hard right) runs
   ``PlannerConfig.iterations`` ``optax.adam`` steps with a cosine-decayed learning rate,
   each followed by ``optax.projections.projection_box``; the best iterate is kept;
2. the best result is refined by projected damped Newton steps
   (:func:`_newton_polish`; the objective's registered default: for ``ig``,
   whose ridges Adam misses, 16 with one exact Hessian and SR1 updates, or 6
   with an exact Hessian each; 0 for ``kf``);
3. the starts and the refined candidates are re-evaluated exactly and the best
   wins (ties to the earliest), so the result is never worse than any start.

The loss is the monotone transform of :func:`~igtrack_jax.objectives.planning_loss`;
the reported value is the reported value ``J``.

A decision's actions carry a derivative on request (``decide(...,
differentiable=...)``): by the implicit function theorem at the chosen optimum
(:func:`_implicit_choice`, a ``jax.custom_vjp`` around the unchanged search; the
default) or through the unrolled iterations (docs/theory.md, "Implicit
derivative of a decision").
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from igtrack_jax.errors import check_horizon_within
from igtrack_jax.objectives import get_objective, planning_loss
from igtrack_jax.params import (
    Config,
    Params,
    PlannerConfig,
    ValidationError,
    check_covariance_matrix,
    check_target_state,
    check_uav_state,
    validate_params,
)
from igtrack_jax.validation import validate_config

Array = jnp.ndarray


class PlanResult(NamedTuple):
    """One decision.

    Attributes:
      actions: ``(H_max, 2)`` actions ``(a [m/s^2], phi [rad])``; rows past the
        horizon are the (unused) start values.
      value: the objective value ``J`` of ``actions``.
      start_values: ``(n_starts,)`` values of the starts before optimisation.
    """

    actions: Array
    value: Array
    start_values: Array


def action_scale(params: Params) -> Array:
    """``(accel_max, bank_max)``, shape (2,)."""
    return jnp.stack([params.accel_max, params.bank_max])


def starts(warm: Array, params: Params, bank_starts=PlannerConfig.bank_starts) -> Array:
    """Starting sequences, normalised, shape ``(1 + len(bank_starts), H_max, 2)``.

    The first is the warm start (clipped into the box), then the constant bank
    fractions ``bank_starts`` (``PlannerConfig.bank_starts``) at zero acceleration.
    """
    x_warm = jnp.clip(warm / action_scale(params)[None, :], -1.0, 1.0)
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


def make_optimizer(pc: PlannerConfig) -> optax.GradientTransformation:
    """Adam with a cosine-decayed step (the planner's optax value)."""
    schedule = optax.cosine_decay_schedule(
        pc.learning_rate, max(pc.iterations, 1), alpha=pc.final_lr_fraction
    )
    return optax.adam(schedule)


def _adam_init(x0, loss_x, optimizer):
    """The Adam carry at ``x0``: ``(x, opt_state, best_x, best_loss, best_J)``, and
    ``x0``'s own ``(loss, value)``."""
    loss0, J0 = loss_x(x0)
    with jax.numpy_dtype_promotion("standard"):
        carry = (x0, optimizer.init(x0), x0, loss0, J0)
    return carry, loss0, J0


def _adam_steps(carry, loss_x, optimizer, iterations):
    """``iterations`` projected Adam steps on ``carry`` (the schedule continues from
    the state's step count); the best iterate so far is tracked."""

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

    if iterations <= 0:
        return carry
    carry, _ = jax.lax.scan(step, carry, None, length=iterations)
    return carry


def _adam_finish(carry, loss_x):
    """The best of the tracked iterate and the last one: ``(x, loss, value)``."""
    x, _, best_x, best_loss, best_J = carry
    loss_last, J_last = loss_x(x)
    better = loss_last < best_loss
    return (
        jnp.where(better, x, best_x),
        jnp.where(better, loss_last, best_loss),
        jnp.where(better, J_last, best_J),
    )


def _solve_from(x0, loss_x, optimizer, iterations):
    """Projected Adam from ``x0``; returns the best iterate and its (loss, value)."""
    carry, loss0, J0 = _adam_init(x0, loss_x, optimizer)
    carry = _adam_steps(carry, loss_x, optimizer, iterations)
    return (*_adam_finish(carry, loss_x), loss0, J0)


def _screened_search(x0s, loss_x, optimizer, iterations, screen_iterations, keep):
    """Successive halving of the Adam search: every start runs
    ``screen_iterations`` steps, only the ``keep`` best (by their best loss so far)
    run the remaining ``iterations - screen_iterations`` steps of the same schedule.

    Returns per start ``(best_x, best_loss, best_J, loss0, J0)`` like a ``vmap`` of
    :func:`_solve_from`: the dropped starts keep their screened best iterate.
    """
    carry, loss0, J0 = jax.vmap(lambda x0: _adam_init(x0, loss_x, optimizer))(x0s)
    carry = jax.vmap(lambda c: _adam_steps(c, loss_x, optimizer, screen_iterations))(carry)
    best_loss = carry[3]
    _, top = jax.lax.top_k(-jnp.where(jnp.isnan(best_loss), jnp.inf, best_loss), keep)
    kept = jax.tree.map(lambda a: a[top], carry)
    kept = jax.vmap(lambda c: _adam_steps(c, loss_x, optimizer, iterations - screen_iterations))(
        kept
    )
    kx, kl, kJ = jax.vmap(lambda c: _adam_finish(c, loss_x))(kept)
    return (
        carry[2].at[top].set(kx),
        best_loss.at[top].set(kl),
        carry[4].at[top].set(kJ),
        loss0,
        J0,
    )


def _batch_minor(fn, core_ndims: tuple, out_core_ndim: int):
    """``fn`` with a ``vmap`` rule that keeps the largest mapped axis last (minor).

    ``fn(*arrays)`` must accept any number of trailing batch axes (the same on
    every argument) after each argument's ``core_ndims`` axes, and return an array
    of ``out_core_ndim`` axes followed by them. Under ``vmap`` the mapped axis goes
    to the end of every argument if it is at least as long as the current last
    batch axis, else right after the core axes; ``fn`` runs on that and the axis
    goes back to the front of the output. Nested ``vmap``s stack their axes the same
    way (the rule calls the wrapped function again), so the trials stay last
    whether a grid axis or a size-1 candidate axis surrounds them. The planner's
    small linear algebra (``n x n``, ``n = 2 (H - 1)``) is written this way because
    plain ``vmap`` puts the trials first, so that the innermost loops run over
    ``n`` (10 at ``H = 6``) and XLA:CPU spends its time on slicing, not
    arithmetic; with the trials last, every operation is a contiguous vector over
    the trials (docs/performance.md, seventh round). Not differentiable in reverse
    mode (``jax.custom_batching.custom_vmap``): the differentiable planner calls
    ``fn`` itself.
    """

    @jax.custom_batching.custom_vmap
    def wrapped(*args):
        return fn(*args)

    @wrapped.def_vmap
    def rule(axis_size, in_batched, *args):
        i = in_batched.index(True)
        batch_shape = args[i].shape[1 + core_ndims[i] :]
        last = not batch_shape or axis_size >= batch_shape[-1]
        moved = []
        for a, batched, core in zip(args, in_batched, core_ndims):
            dest = a.ndim - 1 if last and batched else (a.ndim if last else core)
            if batched:
                moved.append(jnp.moveaxis(a, 0, dest))
            else:
                a = jnp.expand_dims(a, dest)
                moved.append(
                    jnp.broadcast_to(a, a.shape[:dest] + (axis_size,) + a.shape[dest + 1 :])
                )
        out = wrapped(*moved)
        return jnp.moveaxis(out, -1 if last else out_core_ndim, 0), True

    return wrapped


def _eliminate_in_order(M: Array) -> Array:
    """Gauss-Jordan elimination of ``M`` (n, n + 1, *batch) in pivot order ``0..n-1``,
    no pivoting (a ``fori_loop``; unrolled it ran no faster in the polish); returns
    the last column, ``A^-1 b`` (n, *batch)."""
    n = M.shape[0]

    def eliminate(k, M):
        row = M[k] / M[k, k][None]
        M = M - M[:, k][:, None] * row[None]
        return M.at[k].set(row)

    return jax.lax.fori_loop(0, n, eliminate, M)[:, n]


def _solve_in_order(A: Array, b: Array) -> Array:
    """``A^-1 b`` by Gauss-Jordan elimination in a fixed pivot order, no pivoting.

    Used instead of ``jnp.linalg.solve`` (LAPACK LU) on purpose: LAPACK's
    recursive blocking depends on the matrix size, so a masked horizon
    (trailing inert variables, block ``lam I``) would round differently from a
    separate run at that horizon, and the chaotic closed loop would amplify the
    difference. Here every operation is elementwise in a fixed order and inert
    trailing variables contribute exact zeros, so sweeps stay bit-identical.
    ``A`` is the damped Newton matrix; a bad pivot yields a non-finite step,
    which the caller rejects (and then raises the damping). ``A`` (n, n, *batch),
    ``b`` (n, *batch): trailing batch axes are allowed (:func:`_batch_minor`).
    """
    return _eliminate_in_order(jnp.concatenate([A, b[:, None]], axis=1))


def _trial_point(x: Array, lam: Array, B: Array, g: Array) -> Array:
    """The projected, damped Newton trial point of :func:`_newton_polish`.

    The variables held at a bound by the gradient (``x = -1, g > 0`` or ``x = 1,
    g < 0``) are frozen, ``(B_free + lam I) p = -g_free`` is solved
    (:func:`_solve_in_order`; a failed solve gives no step) and ``x + p`` is
    projected onto the box ``[-1, 1]``.

    Args:
      x: the point (n, *batch); lam: the damping (*batch); B: the Hessian model
        (n, n, *batch); g: the gradient (n, *batch).

    Returns:
      the trial point (n, *batch).
    """
    n = x.shape[0]
    free = ~(((x <= -1.0) & (g > 0)) | ((x >= 1.0) & (g < 0)))
    Bf = jnp.where(free[:, None] & free[None, :], B, 0.0)
    eye = jnp.eye(n, dtype=bool).reshape((n, n) + (1,) * (x.ndim - 1))
    A = Bf + jnp.where(eye, jnp.where(free, lam, 1.0)[None, :], 0.0)  # + diag(lam or 1)
    rhs = -jnp.where(free, g, 0.0)
    p = _solve_in_order(A, rhs)
    p = jnp.where(jnp.all(jnp.isfinite(p), axis=0), p, 0.0)  # a failed solve: no step
    return jnp.clip(x + p, -1.0, 1.0)


_trial_point_batch_minor = _batch_minor(_trial_point, (1, 0, 2, 1), 1)


def _sums_in_order(terms: Array) -> Array:
    """``sum_i terms[i]`` over the leading axis, added one after another in a loop.

    The loop body is the same whatever the length, so the rounding is too: trailing
    exact zeros (the inert variables of a masked horizon) leave the sum
    bit-identical (see :func:`_solve_in_order`). A plain chain of additions is not
    safe here: the compiler may regroup it into a vectorised reduction whose
    grouping depends on the length.
    """
    total, _ = jax.lax.scan(lambda acc, t: (acc + t, None), jnp.zeros_like(terms[0]), terms)
    return total


def _sr1_update(B: Array, s: Array, y: Array) -> Array:
    """Symmetric-rank-one update of the Hessian model ``B`` (n, n, *batch) with the secant
    pair ``(s, y)`` (n, *batch) (Nocedal & Wright, eq. 6.24): ``B + r r^T / (r^T s)``,
    ``r = y - B s``; skipped (``B`` returned) when ``|r^T s| < 1e-8 |r| |s|`` or the pair
    is not finite. SR1 keeps negative curvature (the damping of the Newton step
    handles it). Every sum runs in a fixed order (:func:`_sums_in_order`)."""
    r = y - _sums_in_order(jnp.swapaxes(B, 0, 1) * s[:, None])  # B s, column by column
    d, rr, ss = _sums_in_order(jnp.stack([r * s, r * r, s * s], axis=1))
    ok = (d * d >= 1e-16 * (rr * ss)) & (d != 0)  # |d| >= 1e-8 |r| |s|, no square root
    ok = ok & jnp.all(jnp.isfinite(r), axis=0) & jnp.isfinite(d)
    return jnp.where(
        ok[None, None], B + r[:, None] * r[None, :] / jnp.where(ok, d, 1.0)[None, None], B
    )


_sr1_update_batch_minor = _batch_minor(_sr1_update, (2, 1, 1), 2)


def _newton_polish(
    x0, loss0, J0, loss_x, iterations, hessian_every=1, hessian_update="none", batch_minor=True
):
    """Projected Levenberg-Marquardt-damped Newton steps on the box, from ``x0``.

    Adam's fixed-size steps cannot climb the narrow ridges of the IG objective
    (a pass within ~eps of the predicted target makes ``det G`` spike), so the
    best Adam iterates are refined with second-order steps (as SQP
    would): per iteration, the gradient ``g`` and a Hessian ``B`` of the loss, the
    variables held at a bound by the gradient are
    frozen (projected Newton, Bertsekas 1982), ``(B_free + lam I) p = -g_free``
    is solved, ``x + p`` is projected onto the box and accepted only if the loss
    decreases; ``lam`` shrinks 4x on success and grows 4x on failure, so the
    loss never increases and an indefinite ``B`` is handled by damping.
    The last action row is left out: it affects no term (docs/theory.md).

    The exact Hessian (forward-over-reverse ``jax.jacfwd`` of ``jax.grad``) is
    computed on every ``hessian_every``-th iteration. In between,
    ``hessian_update`` says what ``B`` is: ``"none"`` reuses it as it is (a chord
    Newton step, with the gradient recomputed at the current point);
    ``"sr1"`` updates it with the secant pair of every trial step, accepted or
    not (:func:`_sr1_update`; the value and gradient at the trial point come
    from one reverse pass). ``batch_minor``: the solve and the update keep the
    trials last under ``vmap`` (:func:`_batch_minor`); ``False`` where the polish
    is differentiated.
    """
    shape = x0.shape
    last = x0[-1:]

    def full(z):
        return jnp.concatenate([z.reshape(shape[0] - 1, shape[1]), last], axis=0)

    flat_loss = lambda z: loss_x(full(z))[0]  # noqa: E731
    grad_fn = jax.grad(flat_loss)
    value_and_grad_fn = jax.value_and_grad(lambda z: loss_x(full(z)), has_aux=True)

    def grad_and_hessian(z):
        # forward-over-reverse: the Hessian and (as aux) the gradient in one pass
        g = grad_fn(z)
        return g, g

    hess_fn = jax.jacfwd(grad_and_hessian, has_aux=True)

    trial_point, sr1_update = (
        (_trial_point_batch_minor, _sr1_update_batch_minor)
        if batch_minor
        else (_trial_point, _sr1_update)
    )

    def damping(ok, lam):
        return jnp.clip(jnp.where(ok, lam * 0.25, lam * 4.0), 1e-10, 1e10)

    def newton_step(x, loss, J, lam, B, g):
        x_new = trial_point(x, lam, B, g)
        loss_new, J_new = loss_x(full(x_new))
        ok = loss_new < loss  # False for NaN too
        return (
            jnp.where(ok, x_new, x),
            jnp.where(ok, loss_new, loss),
            jnp.where(ok, J_new, J),
            damping(ok, lam),
        )

    def group(carry, n):
        """``n`` iterations sharing the Hessian of the first one."""
        x, loss, J, lam = carry
        B, g = hess_fn(x)
        x, loss, J, lam = newton_step(x, loss, J, lam, B, g)
        for _ in range(n - 1):
            x, loss, J, lam = newton_step(x, loss, J, lam, B, grad_fn(x))
        return (x, loss, J, lam)

    def sr1_step(x, loss, J, lam, B, g):
        x_new = trial_point(x, lam, B, g)
        (loss_new, J_new), g_new = value_and_grad_fn(x_new)
        ok = loss_new < loss  # False for NaN too
        B = sr1_update(B, x_new - x, g_new - g)
        pick = lambda a, b: jnp.where(ok, a, b)  # noqa: E731
        return (
            pick(x_new, x),
            pick(loss_new, loss),
            pick(J_new, J),
            damping(ok, lam),
            B,
            pick(g_new, g),
        )

    def sr1_group(carry, n):
        x, loss, J, lam = carry
        B, g = hess_fn(x)
        state = (x, loss, J, lam, B, g)
        if n <= _UNROLLED_SR1_STEPS:
            for _ in range(n):
                state = sr1_step(*state)
        else:  # a loop: compile time stays flat in the number of steps (docs/performance.md)
            state, _ = jax.lax.scan(lambda st, _: (sr1_step(*st), None), state, None, length=n)
        x, loss, J, lam, _, _ = state
        return (x, loss, J, lam)

    run_group = group if hessian_update == "none" else sr1_group
    k = max(1, min(int(hessian_every), iterations))
    lam0 = jnp.ones((), x0.dtype)
    carry = (x0[:-1].ravel(), loss0, J0, lam0)
    groups, rest = divmod(iterations, k)
    if groups <= _UNROLLED_GROUPS:
        # straight-line code: XLA:CPU runs a loop of a few trips much slower than
        # the same work unrolled (docs/performance.md)
        for _ in range(groups):
            carry = run_group(carry, k)
    else:
        carry, _ = jax.lax.scan(lambda c, _: (run_group(c, k), None), carry, None, length=groups)
    if rest:
        carry = run_group(carry, rest)
    z, loss, J, _ = carry
    return full(z), loss, J


#: Up to this many Hessian groups the polish is unrolled (more: a ``lax.scan``).
_UNROLLED_GROUPS = 3
#: Up to this many SR1 steps per Hessian group are unrolled (more: a ``lax.scan``).
_UNROLLED_SR1_STEPS = 6


def resolved_newton_iterations(config: Config) -> int:
    """``config.planner.newton_iterations``, or if ``None`` the objective's registered
    default for the planner's Hessian scheme (:meth:`Objective.polish_iterations
    <igtrack_jax.objectives.Objective.polish_iterations>`: 16 SR1 iterations or 6
    exact-Hessian ones for ``ig``, 0 for ``kf``)."""
    if config.planner.newton_iterations is None:
        return get_objective(config.objective).polish_iterations(config.planner.hessian_update)
    return int(config.planner.newton_iterations)


#: The derivatives of a decision's actions that ``decide(..., differentiable=...)``
#: offers (:func:`planner_gradient_mode`): ``"implicit"`` (the implicit function
#: theorem at the optimum found, :func:`_implicit_choice`) and ``"unrolled"``
#: (reverse mode through the search's iterations).
PLANNER_GRADIENTS = ("implicit", "unrolled")


def planner_gradient_mode(differentiable) -> str | None:
    """The derivative ``decide(..., differentiable=...)`` gives its actions.

    Args:
      differentiable: ``False`` (none: the actions carry no gradient), ``True``
        (the default derivative, ``"implicit"``), or a name in
        :data:`PLANNER_GRADIENTS`.

    Returns:
      ``None``, ``"implicit"`` or ``"unrolled"``.

    Raises:
      ValueError: for anything else.
    """
    if differentiable is False or differentiable is None:
        return None
    if differentiable is True:
        return "implicit"
    if isinstance(differentiable, str) and differentiable in PLANNER_GRADIENTS:
        return differentiable
    raise ValueError(
        f"differentiable: expected False, True or one of {PLANNER_GRADIENTS}, "
        f"got {differentiable!r}"
    )


def decide(
    mean,
    cov,
    uav_state,
    warm,
    horizon,
    params: Params,
    config: Config,
    *,
    differentiable: bool | str = False,
) -> PlanResult:
    """One decision (pure; ``vmap`` it for many, :func:`decide_jit` compiles it). See :func:`plan`.

    Stage 1: projected Adam from every start (``vmap``). Stage 2: projected
    damped Newton (:func:`_newton_polish`) on the ``config.planner.polish`` best Adam
    results. Both stages run in ``config.planner.dtype`` (float32 by default, for
    twice the SIMD width; ``"float64"``, as in the ``v0.1`` preset, on request). The decision itself is
    made in the inputs' dtype (float64): the starts and the refined
    candidates are compared by their exact values (the search's own with a
    float64 search, re-evaluated after a float32 one) and the best wins, ties going to the
    earliest (a start before its refinement, the warm start first), so the
    result is never worse than a start and a constant objective (``H = 1``)
    returns the warm start (docs/theory.md). ``value`` is the exact ``J``.

    Derivatives (static ``differentiable``, :func:`planner_gradient_mode`):

    * ``False`` (default): ``actions`` carry no gradient and ``jax.grad`` of
      ``value`` is the envelope gradient (the objective's derivative at the
      chosen actions held fixed, :func:`_decision`);
    * ``True`` or ``"implicit"``: the forward computation is exactly the
      default one (the same operations, bit for bit), and the chosen
      normalised actions get the derivative of the optimum by the implicit
      function theorem (:func:`_implicit_choice`, docs/theory.md): reverse mode
      only (a ``jax.custom_vjp``), no iteration is differentiated;
    * ``"unrolled"``: the search itself is differentiated (Adam with a safe
      square root, the polish without the batch-minor layout), reverse or
      forward mode; its forward values may differ from the default ones in the
      last bits (:func:`make_safe_optimizer`).

    ``gradients.closed_loop_gradient(..., through_planner=True)`` uses these.
    """
    mode = planner_gradient_mode(differentiable)
    if mode == "implicit":
        return _decide_implicit(mean, cov, uav_state, warm, horizon, params, config)
    cands, cand_J, k, n_starts, scale, loss_exact = _search(
        mean, cov, uav_state, warm, horizon, params, config, differentiable=mode is not None
    )
    return _decision(cands, cand_J, k, n_starts, scale, loss_exact, mode is not None)


def _search(mean, cov, uav_state, warm, horizon, params: Params, config: Config, differentiable):
    """The search of :func:`decide`: the candidates and the exact choice among them.

    Returns:
      ``(cands, cand_J, k, n_starts, scale, loss_exact)``: the candidates
      ``(2 n_starts, H_max, 2)`` (normalised; the starts first, then each start's
      refinement, in the input dtype), their exact values ``J`` ``(2 n_starts,)``,
      the index ``k`` of the winner, the number of starts, the action scale (2,)
      and the exact loss ``x -> (loss, J)`` of normalised actions.
    """
    loss = planning_loss(config.objective)

    def belief_loss(actions, data, horizon, params):
        m, P, s = data
        return loss(actions, m, P, s, horizon, params)

    return search_candidates(
        belief_loss,
        (mean, cov, uav_state),
        warm,
        horizon,
        params,
        config.planner,
        resolved_newton_iterations(config),
        differentiable=differentiable,
    )


def search(
    loss,
    data,
    warm,
    horizon,
    params: Params,
    planner: PlannerConfig,
    newton_iterations: int,
    *,
    differentiable: bool = False,
) -> PlanResult:
    """The planner's search for any loss on the action box (pure): the body of :func:`decide`.

    The arguments are those of :func:`search_candidates`; the result is the
    :class:`PlanResult` of the exact winner among the candidates (:func:`_decision`:
    the envelope gradient of its value by default, the unrolled search's derivative
    with ``differentiable=True``).
    """
    cands, cand_J, k, n_starts, scale, loss_exact = search_candidates(
        loss,
        data,
        warm,
        horizon,
        params,
        planner,
        newton_iterations,
        differentiable=differentiable,
    )
    return _decision(cands, cand_J, k, n_starts, scale, loss_exact, differentiable)


def search_candidates(
    loss,
    data,
    warm,
    horizon,
    params: Params,
    planner: PlannerConfig,
    newton_iterations: int,
    *,
    differentiable: bool = False,
):
    """The planner's search for any loss on the action box (pure): every start, its
    refinement, and the exact choice among them (:func:`search` makes the decision).

    Args:
      loss: ``loss(actions (H_max, 2), data, horizon, params) -> (loss, J)``, the
        value minimised and the reported value (:func:`~igtrack_jax.objectives.planning_loss`
        gives it for a registered single-target objective).
      data: a pytree of the arrays the loss reads besides the actions (the belief and
        the UAV state: ``(mean (4,), cov (4, 4), uav_state (4,))`` for :func:`decide`,
        the beliefs of several targets for :mod:`igtrack_jax.multitarget`); it is cast
        to ``planner.dtype`` for the search like ``params``.
      warm: warm-start actions (H_max, 2) [m/s^2, rad].
      horizon: active horizon (traced integer).
      params: model parameters (the action box is ``accel_max``, ``bank_max``).
      planner: the search settings.
      newton_iterations: Newton polish iterations (static).
      differentiable: differentiate through the search (see :func:`decide`).

    Returns:
      ``(cands, cand_J, k, n_starts, scale, loss_exact)``: the candidates
      ``(2 n_starts, H_max, 2)`` (normalised; the starts first, then each start's
      refinement, in the input dtype), their exact values ``J`` ``(2 n_starts,)``, the
      index ``k`` of the winner, the number of starts, the action scale (2,) and the
      exact loss ``x -> (loss, J)`` of normalised actions.
    """
    scale = action_scale(params)

    def loss_exact(x):
        return loss(x * scale[None, :], data, horizon, params)

    pc = planner
    dt = jnp.dtype(pc.dtype)
    cast = lambda t: jax.tree.map(lambda a: jnp.asarray(a).astype(dt), t)  # noqa: E731
    search_inputs = (data, params)
    if not differentiable:  # the search is not differentiated: do not even trace its tangents
        search_inputs = jax.lax.stop_gradient(search_inputs)
    data_s, params_s = cast(search_inputs)
    scale_s = action_scale(params_s)

    def loss_x(x):
        return loss(x * scale_s[None, :], data_s, horizon, params_s)

    optimizer = make_optimizer(pc) if not differentiable else make_safe_optimizer(pc, dt)
    x0s = starts(warm, params, pc.bank_starts)
    if not differentiable:
        x0s = jax.lax.stop_gradient(x0s)
    keep = x0s.shape[0] if pc.keep is None else min(pc.keep, x0s.shape[0])
    if keep < x0s.shape[0]:
        best_x, best_loss, best_J, loss0, J0 = _screened_search(
            x0s.astype(dt),
            loss_x,
            optimizer,
            pc.iterations,
            min(pc.screen_iterations, pc.iterations),
            keep,
        )
    else:
        best_x, best_loss, best_J, loss0, J0 = jax.vmap(
            lambda x0: _solve_from(x0, loss_x, optimizer, pc.iterations)
        )(x0s.astype(dt))
    if pc.polish > 0 and newton_iterations > 0 and warm.shape[0] > 1:
        m = min(pc.polish, best_loss.shape[0])
        _, top = jax.lax.top_k(-best_loss, m)
        px, pl, pJ = jax.vmap(
            lambda x, l, j: _newton_polish(
                x,
                l,
                j,
                loss_x,
                newton_iterations,
                pc.hessian_every,
                pc.hessian_update,
                batch_minor=not differentiable,
            )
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
    return cands, cand_J, k, x0s.shape[0], scale, loss_exact


def make_safe_optimizer(pc: PlannerConfig, dtype) -> optax.GradientTransformation:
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
        pc.learning_rate, max(pc.iterations, 1), alpha=pc.final_lr_fraction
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
    actions, start_values = x * scale[None, :], cand_J[:n_starts]
    if not differentiable:
        actions, start_values = jax.lax.stop_gradient((actions, start_values))
    return PlanResult(actions, value, start_values)


# ------------------------------------------------------------- implicit derivative

#: Relative eigenvalue cutoff of the implicit derivative's Hessian solve
#: (:func:`ift_solve`): curvatures below ``IFT_RCOND`` times the largest entry of
#: the free block count as flat (float64 rounding of the Hessian is ~1e-15 of it).
IFT_RCOND = 1e-10


def decision_sets(x: Array, g: Array, B: Array, x0: Array) -> tuple[Array, Array, Array, Array]:
    """The coordinates of a decision, for its implicit derivative.

    Args:
      x: the chosen normalised actions, flattened (n,).
      g: the loss gradient there (n,).
      B: the loss Hessian there (n, n).
      x0: the start the winner came from, as the search saw it (n,).

    Returns:
      Boolean masks ``(unmoved, flat, active, free)`` (n,), a partition. A
      coordinate is *flat* where the loss does not depend on it locally
      (gradient and Hessian row exactly zero): the inert last action, the
      masked rows past the horizon, an acceleration that only pushes the
      predicted speed past ``v_max``. Flat at its start value it is *unmoved*
      (the search never moved it); flat elsewhere it lies on a plateau of
      optima (``flat``). *active*: at a bound with the gradient not pointing
      into the box (``x = -1, g >= 0`` or ``x = 1, g <= 0``). *free*: the
      others, where the optimum is stationary, ``g = 0``.
    """
    flat = (g == 0.0) & jnp.all(B == 0.0, axis=1)
    unmoved = flat & (x == x0)
    active = ~flat & (((x <= -1.0) & (g >= 0.0)) | ((x >= 1.0) & (g <= 0.0)))
    return unmoved, flat & ~unmoved, active, ~(flat | active)


def ift_solve(B: Array, b: Array, free: Array, rcond: float = IFT_RCOND) -> Array:
    """``w = B_FF^+ b_F`` on the free coordinates ``F``, zero elsewhere, always finite.

    ``B`` is symmetrised and its free block decomposed, ``B_FF = Q diag(l) Q^T``
    (``jnp.linalg.eigh``); only the eigen-directions of positive curvature,
    ``l > rcond * max |B_FF|``, are inverted: along a flat (singular) or a
    negative-curvature (indefinite) direction the implicit function theorem
    gives no bounded or no meaningful derivative, and the decision is held
    fixed there (the derivative of a locally constant choice). A non-finite
    ``B`` or ``b`` gives ``w = 0``.

    Args:
      B: the Hessian of the loss at the decision (n, n).
      b: the right-hand side (n,), a cotangent of the normalised actions.
      free: the mask of the free coordinates (n,).
      rcond: the relative eigenvalue cutoff.

    Returns:
      ``w`` (n,), finite.
    """
    ok = jnp.all(jnp.isfinite(B)) & jnp.all(jnp.isfinite(b))
    both = free[:, None] & free[None, :]
    Bf = jnp.where(both & ok, 0.5 * (B + B.T), 0.0)
    s = jnp.max(jnp.abs(Bf))
    s = jnp.where(s > 0.0, s, 1.0)
    n = b.shape[0]
    # the fixed coordinates get the eigenvalue s (kept, but their right-hand side is 0)
    M = Bf + jnp.where(jnp.eye(n, dtype=bool) & ~free[None, :], s, 0.0)
    lam, Q = jnp.linalg.eigh(M)
    bf = jnp.where(free & ok, b, 0.0)
    keep = lam > rcond * s
    c = jnp.where(keep, (Q.T @ bf) / jnp.where(keep, lam, 1.0), 0.0)
    w = jnp.where(free, Q @ c, 0.0)
    return jnp.where(jnp.all(jnp.isfinite(w)) & ok, w, 0.0)


def _loss_theta(config: Config):
    """``(x, horizon, theta) -> loss`` of normalised actions ``x`` (H_max, 2),
    ``theta = (mean, cov, uav_state, params)``: the planner's exact loss."""
    loss = planning_loss(config.objective)

    def fn(x, horizon, theta):
        mean, cov, uav_state, params = theta
        return loss(x * action_scale(params)[None, :], mean, cov, uav_state, horizon, params)[0]

    return fn


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _implicit_choice(config: Config, mean, cov, uav_state, warm, horizon, params):
    """The winning candidate of the search, with the implicit derivative.

    Forward: :func:`_search` exactly as :func:`decide` runs it by default
    (no tangent is traced through it). Returns ``(x, cand_J, k)``: the chosen
    normalised actions (H_max, 2), the candidates' exact values and the index of
    the winner (these two carry no derivative).

    Reverse (:func:`_implicit_choice_bwd`), at the chosen ``x`` with
    ``theta = (mean, cov, uav_state, params)`` and the loss ``L(x, theta)``:
    on the free coordinates ``F`` (:func:`decision_sets`) the stationarity
    condition ``g_F(x, theta) = 0`` gives, by the implicit function theorem,
    ``dx_F = -B_FF^{-1} (d g_F / d theta) dtheta`` (:func:`ift_solve`), so a
    cotangent ``c`` of ``x`` pulls back to ``-d/dtheta (w . g(x, theta))`` with
    ``w = B_FF^{-1} c_F``; active coordinates stay at their bound and flat ones
    on their plateau (zero derivative); unmoved ones, and the whole of ``x``
    when a start wins unrefined, are the start's value and get its derivative
    (through ``warm`` and the box of ``params``; the constant bank starts have
    none). Every cotangent returned is finite (a non-finite entry becomes 0).
    """
    cands, cand_J, k, _, _, _ = _search(
        mean, cov, uav_state, warm, horizon, params, config, differentiable=False
    )
    return cands[k], cand_J, k


def _implicit_choice_fwd(config, mean, cov, uav_state, warm, horizon, params):
    x, cand_J, k = _implicit_choice(config, mean, cov, uav_state, warm, horizon, params)
    return (x, cand_J, k), (x, k, mean, cov, uav_state, warm, horizon, params)


def _implicit_choice_bwd(config, res, cts):
    x, k, mean, cov, uav_state, warm, horizon, params = res
    ct = cts[0]
    theta = (mean, cov, uav_state, params)
    loss_fn = _loss_theta(config)
    shape = x.shape
    flat = lambda z: loss_fn(z.reshape(shape), horizon, theta)  # noqa: E731
    z = x.ravel()
    g = jax.grad(flat)(z)
    B = jax.hessian(flat)(z)
    n_starts = 1 + len(config.planner.bank_starts)
    is_start = k < n_starts
    j = jnp.where(is_start, k, k - n_starts)
    x0 = starts(warm, params, config.planner.bank_starts)[j]
    x0 = x0.astype(jnp.dtype(config.planner.dtype)).astype(x.dtype)  # as the search saw it
    unmoved, _, _, free = decision_sets(z, g, B, x0.ravel())
    c = ct.ravel()
    w = ift_solve(B, jnp.where(is_start, 0.0, c), free)
    # -d/dtheta (w . g(x, theta)) at x held fixed
    grad_x = jax.grad(loss_fn, argnums=0)
    _, pull = jax.vjp(lambda th: grad_x(x, horizon, th), theta)
    (d_theta,) = pull(-w.reshape(shape))
    # the start's own derivative: everything if a start won, else the unmoved coordinates
    c_start = jnp.where(is_start | unmoved, c, 0.0).reshape(shape)
    _, pull_start = jax.vjp(
        lambda wm, p: starts(wm, p, config.planner.bank_starts)[j], warm, params
    )
    d_warm, d_params_start = pull_start(c_start)
    d_mean, d_cov, d_uav, d_params = d_theta
    d_params = jax.tree.map(jnp.add, d_params, d_params_start)
    finite = lambda t: jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), t)  # noqa: E731
    return (*finite((d_mean, d_cov, d_uav, d_warm)), None, finite(d_params))


_implicit_choice.defvjp(_implicit_choice_fwd, _implicit_choice_bwd)


def _decide_implicit(mean, cov, uav_state, warm, horizon, params, config) -> PlanResult:
    """:func:`decide` with the implicit derivative (``differentiable="implicit"``).

    The forward values are those of the default :func:`decide` bit for bit: the
    actions are ``x * scale`` of the same ``x``, and the value and the start
    values add an exact zero (``J - stop_gradient(J)``) to the search's own
    numbers, as in :func:`_decision`, so that their derivatives are those of
    ``J`` at the (implicitly differentiated) actions and at the starts.
    """
    x, cand_J, k = _implicit_choice(config, mean, cov, uav_state, warm, horizon, params)
    cand_J = jax.lax.stop_gradient(cand_J)
    scale = action_scale(params)
    loss = planning_loss(config.objective)

    def exact_J(xx):
        return loss(xx * scale[None, :], mean, cov, uav_state, horizon, params)[1]

    def exact_zero(J):
        delta = J - jax.lax.stop_gradient(J)
        return jnp.where(delta == 0.0, delta, 0.0)  # a non-finite J leaves the value as is

    n_starts = 1 + len(config.planner.bank_starts)
    value = cand_J[k] + exact_zero(exact_J(x))
    x0s = starts(warm, params, config.planner.bank_starts)
    start_values = cand_J[:n_starts] + exact_zero(jax.vmap(exact_J)(x0s))
    return PlanResult(x * scale[None, :], value, start_values)


#: Jitted :func:`decide` (``config`` static).
decide_jit = jax.jit(decide, static_argnames=("config",))


def decide_many(mean, cov, uav_state, warm, horizon, params: Params, config: Config) -> PlanResult:
    """:func:`decide` ``vmap``-ped over problems (pure).

    Leading axis ``B`` on ``mean`` (B, 4), ``cov`` (B, 4, 4), ``uav_state`` (B, 4),
    ``warm`` (B, H_max, 2) and every ``params`` leaf (B,); ``horizon`` is shared.
    """
    return jax.vmap(lambda m, P, s, w, prm: decide(m, P, s, w, horizon, prm, config))(
        mean, cov, uav_state, warm, params
    )


#: Jitted :func:`decide_many`: many decisions in one compiled call.
decide_many_jit = jax.jit(decide_many, static_argnames=("config",))


def _is_traced(*trees) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(trees))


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

    The inputs are checked first (on concrete values; a traced call is not):
    ``ValidationError`` (a ``ValueError``) names the bad field.

    Args:
      mean: target mean ``(x, y, vx, vy)`` [m, m/s], shape (4,).
      cov: target covariance, shape (4, 4), symmetric positive definite.
      uav_state: ``(x, y, v, theta)`` [m, m, m/s, rad], shape (4,), ``v > 0``.
      params: model parameters.
      config: static settings (objective, ``max_horizon``, ``planner``).
      warm: warm-start actions ``(max_horizon, 2)``; zeros if omitted.
      horizon: active horizon ``<= config.max_horizon`` (traced); default the maximum.

    Returns:
      :class:`PlanResult`; apply ``actions[0]``.

    Example:
      >>> import jax; jax.config.update("jax_enable_x64", True)
      >>> import jax.numpy as jnp, igtrack_jax as ig
      >>> res = ig.plan(jnp.array([0., 0., 15., 0.]), jnp.eye(4),
      ...               jnp.array([0., 50., 30., 0.]), ig.group_params("I"))
      >>> res.actions.shape
      (6, 2)
    """
    dtype = jnp.result_type(mean, float)
    if warm is None:
        warm = jnp.zeros((config.max_horizon, 2), dtype)
    if horizon is None:
        horizon = config.max_horizon
    if not _is_traced(mean, cov, uav_state, params, warm, horizon):
        validate_config(config)
        validate_params(params)
        check_target_state(mean, "mean")
        check_covariance_matrix(cov, "cov")
        check_uav_state(uav_state, "uav_state")
        check_horizon_within(int(horizon), config.max_horizon, "horizon")
        if np.shape(warm) != (config.max_horizon, 2):
            raise ValidationError(
                "warm", f"must have shape ({config.max_horizon}, 2), got {np.shape(warm)}"
            )
    return decide_jit(mean, cov, uav_state, warm, jnp.asarray(horizon), params, config)


def __getattr__(name: str):
    # The batched planning service moved to the host layer (igtrack_jax.engine), which
    # this module sits below; a module-level __getattr__ keeps the old import path for
    # one release without an import cycle (the one function-local import here).
    if name in ("solve_problems", "PlanProblem", "PlanSolution"):
        from igtrack_jax import engine

        return getattr(engine, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
