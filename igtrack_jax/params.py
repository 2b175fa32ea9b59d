"""Parameters (swept, traced), scenarios (initial conditions) and configuration (static).

Three kinds of data, never mixed (see ``docs/architecture.md``):

* :class:`Params` -- a pytree of numbers that ``vmap``/``grad`` may sweep:
  sigmas, altitude, time step, bounds, process-noise intensities.
* :class:`Scenario` -- a pytree of the initial conditions and the truth motion
  of one group (also traced, so several groups can share one compiled call).
* :class:`Config` -- hashable static values that fix shapes or control flow:
  trials, steps, maximum horizon, optimizer iterations, objective and filter names.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp

Array = jnp.ndarray


class Params(NamedTuple):
    """Numeric model parameters (SPEC sections 1-5). Every leaf is a scalar array.

    Attributes:
      dt: time step ``T`` [s].
      altitude: UAV altitude ``h`` [m].
      g: gravity [m/s^2].
      sigma_r: range noise coefficient [1/m]; range std is ``sigma_r r^2`` (eq. 6).
      sigma_phi: bearing noise std [rad].
      v_min, v_max: UAV speed bounds [m/s] (eq. 1).
      accel_max: forward-acceleration bound, ``|a| <= accel_max`` [m/s^2].
      bank_max: bank-angle bound, ``|phi| <= bank_max`` [rad].
      q_filter: filter process-noise intensity [m^2/s^3] (eq. 2, ``Q(q)``).
      q_truth: truth process-noise intensity for rectilinear motion [m^2/s^3].
      eps: regularisation length [m] (range floor in the conversion, bearing term of F).
    """

    dt: Array = 0.5
    altitude: Array = 100.0
    g: Array = 9.81
    sigma_r: Array = 1e-4
    sigma_phi: Array = 5e-3 * jnp.pi
    v_min: Array = 25.0
    v_max: Array = 35.0
    accel_max: Array = 5.0
    bank_max: Array = jnp.pi / 4
    q_filter: Array = 1.0
    q_truth: Array = 0.01
    eps: Array = 1.0


PARAM_FIELDS = Params._fields


class Scenario(NamedTuple):
    """Initial conditions and truth motion of one group (SPEC sections 2-3, 5).

    Attributes:
      uav0: initial UAV state ``(x, y, v, theta)`` [m, m, m/s, rad], shape (4,).
      target0: initial true target state ``(x, y, vx, vy)``, shape (4,).
      circular: 1.0 for the circular truth, 0.0 for the noisy rectilinear one.
      center: centre of the circular truth [m], shape (2,).
      omega: angular velocity of the circular truth [rad/s] (counter-clockwise > 0).
      P0: initial belief covariance, shape (4, 4); the initial mean is drawn
        from ``N(target0, P0)`` per trial.
    """

    uav0: Array
    target0: Array
    circular: Array
    center: Array
    omega: Array
    P0: Array


@dataclasses.dataclass(frozen=True)
class Config:
    """Static configuration: values that fix shapes or control flow (hashable).

    Attributes:
      objective: name in :data:`igtrack_jax.objectives.OBJECTIVES` (``"ig"``, ``"kf"``).
      filter: name in :data:`igtrack_jax.kalman.FILTERS`.
      max_horizon: static horizon length of the plan arrays; the actual horizon
        is a traced integer ``<= max_horizon`` (a mask hides the rest).
      trials: Monte Carlo trials ``N``.
      steps: closed-loop steps ``K``.
      iterations: projected-Adam iterations per start.
      learning_rate: initial Adam step on the normalised actions (box = [-1, 1]).
      final_lr_fraction: the cosine schedule decays to ``learning_rate * this``.
      polish: how many of the best Adam results get Newton refinement.
      newton_iterations: projected damped-Newton iterations per polished result;
        ``None`` takes the objective's registered default (6 for ``ig``, 0 for ``kf``).
      planner_dtype: dtype of the planner's search (``"float32"`` or
        ``"float64"``); the filter, the decision among candidates and every
        reported value stay in the input dtype (float64).
      bank_starts: constant bank fractions (of ``bank_max``, zero acceleration)
        used as starts besides the warm start.
    """

    objective: str = "ig"
    filter: str = "cmkf"
    max_horizon: int = 6
    trials: int = 200
    steps: int = 100
    iterations: int = 20
    learning_rate: float = 0.3
    final_lr_fraction: float = 0.02
    polish: int = 1
    newton_iterations: int | None = None
    planner_dtype: str = "float64"
    bank_starts: tuple = (0.0, 1.0, -1.0)

    def __post_init__(self):
        # keep the dataclass hashable (it is a static jit argument)
        object.__setattr__(self, "bank_starts", tuple(float(b) for b in self.bank_starts))

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)


def default_P0() -> Array:
    """``P0 = diag(10^2, 10^2, 5^2, 5^2)`` (SPEC section 5)."""
    return jnp.diag(jnp.array([100.0, 100.0, 25.0, 25.0]))


def as_params(**overrides) -> Params:
    """Build :class:`Params` with float leaves; unknown names raise ``TypeError``."""
    base = Params()._asdict()
    unknown = set(overrides) - set(base)
    if unknown:
        raise TypeError(f"unknown parameter(s): {sorted(unknown)}")
    base.update(overrides)
    return Params(**{k: jnp.asarray(v, dtype=float) for k, v in base.items()})
