"""Receding-horizon planner: multi-start projected Adam on the action box (Algorithm 1).

The decision variables are the normalised actions ``x = u / (accel_max, bank_max)``
in the box ``[-1, 1]^(H_max x 2)``. Each start runs a fixed number of
``optax.adam`` steps with a cosine-decayed learning rate, each followed by
``optax.projections.projection_box``; the best iterate of every start is
kept (so the result is never worse than any start), and the best start wins.
The loss is the monotone transform of :func:`~igtrack_jax.objectives.planning_loss`;
the reported value is the SPEC value ``J``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from igtrack_jax.objectives import planning_loss
from igtrack_jax.params import Config, Params

Array = jnp.ndarray

#: Constant bank fractions of the fixed starts (besides the warm start):
#: straight, hard left/right, half left/right (acceleration 0).
BANK_STARTS = (0.0, 1.0, -1.0, 0.5, -0.5)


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


def starts(warm: Array, horizon: Array, params: Params) -> Array:
    """Starting sequences, normalised, shape ``(1 + len(BANK_STARTS), H_max, 2)``.

    The first is the warm start (clipped into the box), then constant bank
    fractions :data:`BANK_STARTS` at zero acceleration.
    """
    x_warm = jnp.clip(warm / action_scale(params), -1.0, 1.0)
    fixed = jnp.stack(
        [jnp.broadcast_to(jnp.array([0.0, b], warm.dtype), warm.shape) for b in BANK_STARTS]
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
        J0,
    )


def plan_impl(mean, cov, uav_state, warm, horizon, params: Params, config: Config) -> PlanResult:
    """One decision (pure, unjitted; ``vmap`` it for many). See :func:`plan`."""
    loss = planning_loss(config.objective)
    scale = action_scale(params)

    def loss_x(x):
        return loss(x * scale, mean, cov, uav_state, horizon, params)

    optimizer = make_optimizer(config)
    x0s = starts(warm, horizon, params)
    best_x, best_loss, best_J, J0 = jax.vmap(
        lambda x0: _solve_from(x0, loss_x, optimizer, config.iterations)
    )(x0s)
    # argmin returns the first minimiser: with a constant objective (H = 1)
    # that is the warm start (SPEC section 2).
    k = jnp.argmin(best_loss)
    return PlanResult(best_x[k] * scale, best_J[k], J0)


def _plan(mean, cov, uav_state, warm, horizon, params, config):
    return plan_impl(mean, cov, uav_state, warm, horizon, params, config)


_plan_jit = jax.jit(_plan, static_argnames=("config",))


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
