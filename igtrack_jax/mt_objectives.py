"""Planning objectives for several targets (docs/multitarget.md).

A multi-target objective is a pure function

    value = fn(actions, means, covs, uav_state, horizon, params, sensor)

with ``actions`` (H_max, 2), the posterior beliefs of the ``K`` tracks ``means``
(K, 4) and ``covs`` (K, 4, 4), the UAV state (4,), a traced horizon, the model
:class:`~igtrack_jax.params.Params` and the :class:`~igtrack_jax.clutter.Sensor`. It
returns a positive ``J`` and is registered in :data:`MULTI_OBJECTIVES` with its sense,
like the single-target objectives of :mod:`igtrack_jax.objectives` (the same
:class:`~igtrack_jax.objectives.Objective` entries; names may repeat a single-target
name: the two registries are separate).

Each built-in evaluates a paper criterion per target with the *expected* information of
a scan that detects the target with probability ``pd``, which is ``pd F(d)``:

* ``"ig"``: ``J = sum_t sum_i det(pd G_{t,i}) = pd^2 sum_t J_ig(t)`` (maximised);
* ``"kf"``: ``J = sum_t sum_i tr P_{t,i}`` with the update of expected information
  ``P^-1 = Pb^-1 + pd H^T R^-1 H``, i.e. the noise ``R / pd`` (minimised);
* ``"kf-worst"``: ``J = max_t sum_i tr P_{t,i}``, the worst-tracked target (minimised);
* ``"ig-worst"``: ``J = min_t pd^2 J_ig(t)``, the least-informed target (maximised).

With ``K = 1`` and ``pd = 1`` every factor is an exact 1, so ``"ig"`` and ``"kf"`` are
the single-target ``"ig"`` and ``"kf"`` to the last bit.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from igtrack_jax.clutter import Sensor
from igtrack_jax.objectives import (
    Objective,
    ig_objective,
    kf_objective,
    log_loss,
    objective_entry,
)
from igtrack_jax.params import Params
from igtrack_jax.registry import Registry

Array = jnp.ndarray


def per_target(fn: Callable) -> Callable:
    """A single-target objective ``fn(actions, mean, cov, uav_state, horizon, params)``
    evaluated for every target: ``(actions, means (K, 4), covs (K, 4, 4), ...) -> (K,)``.

    A ``vmap`` over the targets (the UAV's rollout, which depends on no target, is
    computed once); for one target (a static size) the plain call, so that ``K = 1``
    runs the single-target arithmetic itself (a ``vmap`` of size 1 may fuse, and round,
    differently).
    """
    batched = jax.vmap(fn, in_axes=(None, 0, 0, None, None, None))

    def terms(actions, means, covs, uav_state, horizon, params):
        if means.shape[0] == 1:
            return fn(actions, means[0], covs[0], uav_state, horizon, params)[None]
        return batched(actions, means, covs, uav_state, horizon, params)

    return terms


def detection_params(params: Params, pd: Array) -> Params:
    """``params`` with the radar noise of a scan of expected information ``pd F``:
    ``sigma_r / sqrt(pd)``, ``sigma_phi / sqrt(pd)`` (the noise covariance ``R / pd``)."""
    root = jnp.sqrt(pd)
    return params._replace(sigma_r=params.sigma_r / root, sigma_phi=params.sigma_phi / root)


def ig_terms(actions, means, covs, uav_state, horizon, params: Params, sensor: Sensor) -> Array:
    """``pd^2 J_ig(t)`` per target (K,): the IG criterion of the expected information."""
    J = per_target(ig_objective)(actions, means, covs, uav_state, horizon, params)
    return (sensor.pd * sensor.pd) * J


def kf_terms(actions, means, covs, uav_state, horizon, params: Params, sensor: Sensor) -> Array:
    """``sum_i tr P_{t,i}`` per target (K,) with the noise ``R / pd`` (:func:`detection_params`)."""
    return per_target(kf_objective)(
        actions, means, covs, uav_state, horizon, detection_params(params, sensor.pd)
    )


def mt_ig_objective(actions, means, covs, uav_state, horizon, params, sensor) -> Array:
    """``J = sum_t pd^2 J_ig(t)`` (maximised)."""
    return jnp.sum(ig_terms(actions, means, covs, uav_state, horizon, params, sensor))


def mt_kf_objective(actions, means, covs, uav_state, horizon, params, sensor) -> Array:
    """``J = sum_t sum_i tr P_{t,i}`` with the noise ``R / pd`` (minimised) [m^2 + m^2/s^2]."""
    return jnp.sum(kf_terms(actions, means, covs, uav_state, horizon, params, sensor))


def kf_worst_objective(actions, means, covs, uav_state, horizon, params, sensor) -> Array:
    """``J = max_t sum_i tr P_{t,i}`` (minimised): the worst-tracked target's criterion."""
    return jnp.max(kf_terms(actions, means, covs, uav_state, horizon, params, sensor))


def ig_worst_objective(actions, means, covs, uav_state, horizon, params, sensor) -> Array:
    """``J = min_t pd^2 J_ig(t)`` (maximised): the least-informed target's criterion."""
    return jnp.min(ig_terms(actions, means, covs, uav_state, horizon, params, sensor))


#: Registry of multi-target objectives: name -> :class:`~igtrack_jax.objectives.Objective`.
MULTI_OBJECTIVES: Registry[Objective] = Registry("objective")


def register_multi_objective(
    name: str,
    fn: Callable,
    *,
    maximize: bool,
    description: str = "",
    newton_iterations: int = 0,
    quasi_newton_iterations: int | None = None,
) -> None:
    """Add a multi-target objective (see the module docstring for ``fn``).

    Raises:
      ValidationError: naming ``objective`` if the name is taken.
    """
    MULTI_OBJECTIVES.register(
        name,
        objective_entry(
            fn,
            maximize=maximize,
            description=description,
            newton_iterations=newton_iterations,
            quasi_newton_iterations=quasi_newton_iterations,
        ),
    )


def get_multi_objective(name: str) -> Objective:
    """The registered multi-target objective ``name`` (``ValidationError`` naming
    ``objective`` if none)."""
    return MULTI_OBJECTIVES.get(name)


def multi_planning_loss(name: str) -> Callable:
    """The loss the planner minimises for multi-target objective ``name``:
    ``loss(actions, (means, covs, uav_state, sensor), horizon, params) -> (loss, J)``
    with ``loss = -log J`` (maximised) or ``log J`` (minimised), ``J`` floored at the
    smallest normal float (as :func:`igtrack_jax.objectives.planning_loss`)."""
    obj = get_multi_objective(name)

    def loss(actions, data, horizon, params):
        means, covs, uav_state, sensor = data
        J = obj.fn(actions, means, covs, uav_state, horizon, params, sensor)
        return log_loss(J, obj.maximize), J

    return loss


register_multi_objective(
    "ig",
    mt_ig_objective,
    maximize=True,
    newton_iterations=6,
    quasi_newton_iterations=16,
    description="sum over targets of the IG criterion of the expected information pd F",
)
register_multi_objective(
    "kf",
    mt_kf_objective,
    maximize=False,
    description="sum over targets of the KF trace criterion with the noise R / pd",
)
register_multi_objective(
    "kf-worst",
    kf_worst_objective,
    maximize=False,
    description="largest per-target KF trace criterion (the worst-tracked target)",
)
register_multi_objective(
    "ig-worst",
    ig_worst_objective,
    maximize=True,
    newton_iterations=6,
    quasi_newton_iterations=16,
    description="smallest per-target IG criterion (the least-informed target)",
)
