"""Derivatives with respect to :class:`~igtrack_jax.params.Params`: planning values and
closed-loop tracking metrics.

Three derivatives, each checked against central finite differences of the same
function in ``tests/test_gradients.py`` (see ``docs/objectives.md``):

* :func:`value_gradient` -- the envelope-theorem gradient of a decision's value,
  ``dV/dp = dJ/dp (x*, p)``: the objective's derivative with the chosen
  (normalised) actions ``x*`` held fixed. This is also what
  ``jax.grad(lambda p: plan(..., p).value)`` returns (the planner re-evaluates
  its reported value at ``stop_gradient(x*)``, see ``planner._decision``).
* :func:`closed_loop_gradient` with ``through_planner=False`` -- the
  *fixed-flight* sensitivity of a closed-loop metric: the derivative of the
  metric with the action sequence the planner chose held fixed ("how tracking
  changes with the sensor along the same flight"). It is the derivative of
  :func:`replay` along the recorded actions, whose finite differences are its
  oracle (finite differences of the closed loop itself would re-plan and
  measure a different quantity).
* :func:`closed_loop_gradient` with ``through_planner=True`` -- *the
  closed-loop gradient*: the derivative of the closed loop *including* the
  planner's reaction to ``params`` (it differs from the fixed-flight one by the
  term through the re-planned actions). By default (``planner_gradient=
  "implicit"``) each decision's actions are differentiated by the implicit
  function theorem at the optimum the planner found (``planner._implicit_choice``,
  docs/theory.md, "Implicit derivative of a decision"); ``"unrolled"``
  differentiates the search's iterations instead (Adam with a safe square root,
  the Newton polish, the argmin selection as piecewise constant). Meaningful
  only over short loops (the receding-horizon loop is chaotic; see
  ``docs/objectives.md`` for the measured horizon of validity).

Everything here is pure JAX and imports only core modules.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from igtrack_jax.objectives import get_objective
from igtrack_jax.params import Config, Params, Scenario
from igtrack_jax.planner import PLANNER_GRADIENTS, action_scale, plan
from igtrack_jax.simulate import fixed_actions, simulate_batch_jit, simulate_trial
from igtrack_jax.trajectory import Trajectory

Array = jnp.ndarray


# ------------------------------------------------------------------ value gradient


def _fixed_action_value(params, actions, mean, cov, uav_state, horizon, objective):
    fn = get_objective(objective).fn
    scale = action_scale(params)
    x = jax.lax.stop_gradient(actions / scale[None, :])  # the decision, normalised, held fixed
    return fn(x * scale[None, :], mean, cov, uav_state, horizon, params)


_fixed_action_grad_jit = jax.jit(
    jax.value_and_grad(_fixed_action_value), static_argnames=("objective",)
)


def fixed_action_gradient(
    actions: Array,
    mean: Array,
    cov: Array,
    uav_state: Array,
    horizon,
    params: Params,
    objective: str,
) -> tuple[Array, Params]:
    """``(J, dJ/dp)`` of ``objective`` at the *normalised* actions
    ``x = actions / (accel_max, bank_max)`` held fixed: ``J(x scale(p), p)``.

    For every leaf but ``accel_max`` and ``bank_max`` this is the derivative at
    fixed physical actions; for those two it moves the actions with the box
    (an action at a bound stays at the bound), which is what the envelope
    theorem needs (:func:`value_gradient`).
    """
    return _fixed_action_grad_jit(
        params,
        jnp.asarray(actions),
        jnp.asarray(mean),
        jnp.asarray(cov),
        jnp.asarray(uav_state),
        jnp.asarray(horizon),
        objective,
    )


def value_gradient(
    mean: Array,
    cov: Array,
    uav_state: Array,
    params: Params,
    *,
    config: Config = Config(),
    warm: Array | None = None,
    horizon: Array | int | None = None,
) -> Params:
    """Envelope-theorem gradient of the planner's value ``V(p) = J(x*(p), p)``.

    ``dV/dp = dJ/dp`` at the planner's chosen normalised actions ``x*``
    (``u = x* (accel_max, bank_max)``) held fixed. At an exact optimum this is
    the derivative of the optimal value (the envelope theorem, with the box
    bounds' shadow prices entering through ``accel_max`` and ``bank_max``);
    for the planner's approximate optimum it is exactly the derivative of the
    objective at the returned actions, which the tests check against central
    differences of ``J(x* scale(p), p)``. It equals
    ``jax.grad(lambda p: plan(..., p).value)`` (to rounding: here ``x*`` is
    recovered as ``actions / scale``), but compiles only the jitted ``plan``
    (cached) and one objective gradient.

    Args: as :func:`igtrack_jax.planner.plan`.
    Returns:
      A :class:`Params` pytree of ``dV/dp`` (zero for leaves the objective does
      not use, e.g. ``q_truth``; ``q_filter`` only for covariance-based objectives).
    """
    return value_and_gradient(
        mean, cov, uav_state, params, config=config, warm=warm, horizon=horizon
    )[1]


def value_and_gradient(
    mean, cov, uav_state, params: Params, *, config: Config = Config(), warm=None, horizon=None
) -> tuple[Array, Params]:
    """``(V, dV/dp)`` of :func:`value_gradient`; ``V`` is ``plan(...).value``."""
    mean = jnp.asarray(mean)
    dtype = jnp.result_type(mean, float)
    params = jax.tree.map(lambda a: jnp.asarray(a, dtype), params)
    if horizon is None:
        horizon = config.max_horizon
    res = plan(mean, cov, uav_state, params, config=config, warm=warm, horizon=horizon)
    _, grad = fixed_action_gradient(
        res.actions, mean, cov, uav_state, horizon, params, config.objective
    )
    return res.value, grad


# ------------------------------------------------------------------ fixed flight


def replay(
    key: Array, scenario: Scenario, params: Params, actions: Array, config: Config
) -> Trajectory:
    """The closed loop of one trial along a *given* action sequence ``actions`` (K, 2):
    :func:`igtrack_jax.simulate.simulate_trial` with the
    :func:`~igtrack_jax.simulate.fixed_actions` policy (``K == config.steps``).

    Same random numbers as the planned loop, so replaying a trial's recorded actions
    at the same ``params`` reproduces its truth, measurements, estimates and errors
    exactly. Differentiable in ``params``: this is the fixed-flight closed loop.
    """
    if actions.shape[-2] != config.steps:
        raise ValueError(f"actions: {actions.shape[-2]} steps, but config.steps is {config.steps}")
    return simulate_trial(
        key, scenario, params, config.max_horizon, config, policy=fixed_actions(actions)
    )


def replay_batch(keys, scenario, params, actions, config: Config) -> Trajectory:
    """``vmap`` of :func:`replay` over trials: keys (N,), actions (N, K, 2)."""
    return jax.vmap(replay, in_axes=(0, None, None, 0, None))(
        keys, scenario, params, actions, config
    )


# ------------------------------------------------------- closed loop through planner


def closed_loop(
    key: Array,
    scenario: Scenario,
    params: Params,
    horizon: Array,
    config: Config,
    *,
    differentiable: bool | str = False,
):
    """One trial of the closed loop returning ``(errors (K,), actions (K, 2))``.

    It is :func:`igtrack_jax.simulate.simulate_trial` keeping the errors (K,) [m]
    and the applied actions (K, 2): with ``differentiable=False`` exactly what it
    computes (tested bit for bit). Otherwise the decisions' actions carry a
    derivative, so that ``jax.grad`` sees the planner's reaction to ``params``:
    ``True`` or ``"implicit"`` the implicit one (the same forward values bit for
    bit), ``"unrolled"`` the search's iterations differentiated
    (:func:`igtrack_jax.planner.decide`).
    """
    return simulate_trial(
        key,
        scenario,
        params,
        horizon,
        config,
        record=lambda rec: (rec.error, rec.actions),
        differentiable=differentiable,
    )


# ------------------------------------------------------------------------ metrics


def mean_error(error: Array) -> Array:
    """Average tracking error ``mean_n mean_k e[n, k]`` [m] of errors (N, K)."""
    return jnp.mean(error)


def final_rmse(error: Array) -> Array:
    """Final-step RMSE ``sqrt(mean_n e[n, K-1]^2)`` [m] of errors (N, K)."""
    return jnp.sqrt(jnp.mean(error[:, -1] ** 2))


METRICS: dict[str, Callable] = {"mean_error": mean_error, "final_rmse": final_rmse}


def _metric_fn(metric) -> Callable:
    if callable(metric):
        return metric
    try:
        return METRICS[metric]
    except KeyError:
        raise ValueError(
            f"metric: unknown metric {metric!r}; expected one of {sorted(METRICS)} or a callable"
        ) from None


def _fixed_flight(metric, keys, scenario, params, actions, config):
    return metric(replay_batch(keys, scenario, params, actions, config).error)


def _through_planner(metric, keys, scenario, params, horizon, config, planner_gradient):
    err, _ = jax.vmap(
        lambda k: closed_loop(k, scenario, params, horizon, config, differentiable=planner_gradient)
    )(keys)
    return metric(err)


_fixed_jit = jax.jit(
    jax.value_and_grad(_fixed_flight, argnums=3), static_argnames=("metric", "config")
)
_through_jit = jax.jit(
    jax.value_and_grad(_through_planner, argnums=3),
    static_argnames=("metric", "config", "planner_gradient"),
)
_replay_metric_jit = jax.jit(_fixed_flight, static_argnames=("metric", "config"))


def closed_loop_actions(keys, scenario, params, horizon, config: Config) -> Array:
    """The actions (N, K, 2) the closed loop applies (``simulate_batch_jit``, forward only)."""
    return simulate_batch_jit(keys, scenario, params, jnp.asarray(horizon), config).actions


def closed_loop_gradient(
    metric,
    keys: Array,
    scenario: Scenario,
    params: Params,
    horizon,
    config: Config,
    *,
    through_planner: bool = False,
    actions: Array | None = None,
    planner_gradient: str = "implicit",
) -> tuple[Array, Params]:
    """Value and ``Params`` gradient of a closed-loop metric.

    Args:
      metric: ``"mean_error"``, ``"final_rmse"`` (see :data:`METRICS`) or a
        hashable callable ``errors (N, K) -> scalar``.
      keys: trial keys (N,) (e.g. ``simulate.trial_keys(seed, N)``).
      scenario: initial conditions (as :func:`igtrack_jax.simulate.simulate_batch_jit`).
      params: model parameters, the point of the derivative.
      horizon: planning horizon.
      config: static settings.
      through_planner: ``False`` (default): the fixed-flight derivative, with the
        planner's action sequence held fixed (computed once by the closed
        loop at ``params``, then :func:`replay` is differentiated). ``True``:
        the closed-loop gradient, with the planner's reaction (short loops only;
        ``actions`` must then be ``None``).
      actions: optional recorded actions (N, K, 2) to hold fixed instead of
        re-running the closed loop.
      planner_gradient: with ``through_planner=True``, how each decision is
        differentiated: ``"implicit"`` (default; the implicit function theorem at
        the optimum found, reverse mode, the forward loop bit for bit that of
        ``simulate_batch_jit``) or ``"unrolled"`` (the search's iterations; far
        longer to compile, see docs/theory.md).

    Returns:
      ``(metric value, Params of d metric / d p)``. The value is the closed loop's
      metric at ``params`` (the same number either way: replaying the recorded
      actions reproduces the closed loop exactly).
    """
    metric = _metric_fn(metric)
    dtype = jnp.result_type(scenario.target0, float)
    params = jax.tree.map(lambda a: jnp.asarray(a, dtype), params)
    horizon = jnp.asarray(horizon)
    if through_planner:
        if actions is not None:
            raise ValueError("actions: not used with through_planner=True")
        if planner_gradient not in PLANNER_GRADIENTS:
            raise ValueError(
                f"planner_gradient: expected one of {PLANNER_GRADIENTS}, got {planner_gradient!r}"
            )
        return _through_jit(metric, keys, scenario, params, horizon, config, planner_gradient)
    if actions is None:
        actions = closed_loop_actions(keys, scenario, params, horizon, config)
    return _fixed_jit(metric, keys, scenario, params, jnp.asarray(actions), config)


def replay_metric(metric, keys, scenario, params, actions, config: Config) -> Array:
    """The metric of :func:`replay_batch` along fixed ``actions`` (N, K, 2), jitted:
    the function whose central differences check the fixed-flight derivative."""
    return _replay_metric_jit(_metric_fn(metric), keys, scenario, params, actions, config)


# ---------------------------------------------------------------- finite differences


def central_difference(
    fn: Callable[[Params], Array], params: Params, leaf: str, step: float
) -> Array:
    """``(fn(p + step e_leaf) - fn(p - step e_leaf)) / (2 step)`` for one Params leaf."""
    base = getattr(params, leaf)
    up = fn(params._replace(**{leaf: base + step}))
    down = fn(params._replace(**{leaf: base - step}))
    return (up - down) / (2.0 * step)
