"""Several targets: the multi-target scenario and its default layout (docs/multitarget.md).

A :class:`MultiScenario` holds ``K >= 1`` targets, each with its own initial state,
truth motion (an index into the motion registry, :mod:`igtrack_jax.motions`), circle
parameters and prior covariance, beside one UAV. ``K`` is a static size (the leading
axis of the per-target leaves); the leaves are traced, so that scenarios of one ``K``
stack into one compiled program like :class:`~igtrack_jax.params.Scenario`.

:func:`default_layout` builds the documented layout for ``K`` targets from a
single-target scenario (a paper group): target 0 is that scenario's target (so
``K = 1`` is the single-target scenario), the others start beside it on paths that
cross target 0's, so that association is hard around the crossings.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax.errors import ValidationError, _show, check_int
from igtrack_jax.motions import CIRCULAR, MOTIONS
from igtrack_jax.params import (
    Scenario,
    check_covariance_matrix,
    check_target_state,
    check_uav_state,
)
from igtrack_jax.scenarios import group_scenario

Array = jnp.ndarray

#: Lateral spacing of the rectilinear layout [m]: target ``t`` starts ``|y_t|`` =
#: ``LANE_SPACING * ceil(t / 2)`` to the side of target 0, alternately left and right.
LANE_SPACING = 40.0

#: Time between the crossings of the rectilinear layout [s]: target ``t`` meets target
#: 0's path (and target 0) at ``t * CROSSING_INTERVAL``.
CROSSING_INTERVAL = 10.0


class MultiScenario(NamedTuple):
    """Initial conditions and truth motions of ``K`` targets and one UAV.

    Attributes:
      uav0: initial UAV state ``(x, y, v, theta)`` [m, m, m/s, rad], shape (4,).
      target0: initial true target states ``(x, y, vx, vy)`` [m, m, m/s, m/s], (K, 4).
      motion: truth motion of each target, a motion-registry index, (K,) int32.
      center: centre of each circular truth [m], (K, 2).
      omega: angular velocity of each circular truth [rad/s], (K,).
      P0: prior covariance of each target, (K, 4, 4); the prior mean of target ``t``
        is drawn from ``N(target0[t], P0[t])`` per trial (tracks start from these
        known priors).
    """

    uav0: Array
    target0: Array
    motion: Array
    center: Array
    omega: Array
    P0: Array

    @property
    def targets(self) -> int:
        """The number of targets ``K`` (static)."""
        return int(np.shape(self.target0)[-2])


def target_view(scenario: MultiScenario, t: int | Array) -> Scenario:
    """Target ``t`` as a single-target :class:`~igtrack_jax.params.Scenario`
    (what the motion registry's steps read)."""
    return Scenario(
        uav0=scenario.uav0,
        target0=scenario.target0[t],
        motion=scenario.motion[t],
        center=scenario.center[t],
        omega=scenario.omega[t],
        P0=scenario.P0[t],
    )


#: ``in_axes`` that ``vmap`` a function of a per-target :class:`Scenario` over the
#: targets of a :class:`MultiScenario` converted by :func:`as_target_scenarios`.
TARGET_AXES = Scenario(None, 0, 0, 0, 0, 0)


def as_target_scenarios(scenario: MultiScenario) -> Scenario:
    """The per-target :class:`Scenario` stack (leading axis K on all leaves but
    ``uav0``), to ``vmap`` with ``in_axes=TARGET_AXES``."""
    return Scenario(*scenario)


def from_single(scenario: Scenario) -> MultiScenario:
    """A one-target :class:`MultiScenario` of a single-target scenario (the same numbers)."""
    return MultiScenario(
        uav0=jnp.asarray(scenario.uav0, float),
        target0=jnp.asarray(scenario.target0, float)[None],
        motion=jnp.asarray(scenario.motion, jnp.int32)[None],
        center=jnp.asarray(scenario.center, float)[None],
        omega=jnp.asarray(scenario.omega, float)[None],
        P0=jnp.asarray(scenario.P0, float)[None],
    )


def per_target_keys(key: Array, targets: int) -> Array:
    """Per-target keys from one key, (K,): target 0 takes ``key`` itself (so that one
    target draws exactly the single-target loop's numbers), target ``t >= 1``
    ``jax.random.fold_in(key, t)``."""
    return jnp.stack([key] + [jax.random.fold_in(key, t) for t in range(1, targets)])


def _lateral(t: int) -> float:
    """Signed lateral offset of target ``t >= 1``: +s, -s, +2s, -2s, ..."""
    k = (t + 1) // 2
    return LANE_SPACING * k * (1.0 if t % 2 else -1.0)


def default_layout(scenario: Scenario, targets: int) -> MultiScenario:
    """The documented layout of ``targets`` targets around a single-target scenario.

    Target 0 is ``scenario``'s target. Every target gets ``scenario``'s motion, prior
    covariance and circle centre. The others:

    * not circular (``"rectilinear"``, ``"random-turn"``, ...): target ``t >= 1``
      starts at ``p_0 + (0, y_t)`` with ``y_t = +-LANE_SPACING * ceil(t / 2)``
      (alternately left and right of target 0) and velocity ``v_0 + (0, -y_t /
      tau_t)``, ``tau_t = t * CROSSING_INTERVAL``: it meets target 0 at time
      ``tau_t`` (10, 20, 30, 40 s for ``t = 1..4``) and diverges after;
    * circular: target ``t`` starts on the same circle at the angle
      ``alpha_0 + 2 pi t / K`` and turns in the direction ``(-1)^t`` of target 0's
      (alternately the other way), so neighbours cross twice per revolution.

    Args:
      scenario: the single-target scenario (a paper group, :func:`~igtrack_jax.scenarios.group_scenario`).
      targets: ``K >= 1``.

    Returns:
      The :class:`MultiScenario`; with ``K = 1`` the numbers of ``scenario``.

    Raises:
      ValidationError: naming ``targets`` for ``K < 1`` or a non-integer.
    """
    K = check_int(targets, "targets", 1)
    base = jax.tree.map(lambda a: np.asarray(a), scenario)
    x0 = np.asarray(base.target0, float)
    states, omegas = [x0], [float(base.omega)]
    circular = int(base.motion) == CIRCULAR
    center = np.asarray(base.center, float)
    for t in range(1, K):
        if circular:
            off = x0[:2] - center
            radius = float(np.hypot(off[0], off[1]))
            angle = float(np.arctan2(off[1], off[0])) + 2.0 * np.pi * t / K
            w = float(base.omega) * (-1.0) ** t
            p = center + radius * np.array([np.cos(angle), np.sin(angle)])
            rel = p - center
            v = w * np.array([-rel[1], rel[0]])
            states.append(np.concatenate([p, v]))
            omegas.append(w)
        else:
            y = _lateral(t)
            tau = t * CROSSING_INTERVAL
            states.append(x0 + np.array([0.0, y, 0.0, -y / tau]))
            omegas.append(float(base.omega))
    return MultiScenario(
        uav0=jnp.asarray(base.uav0, float),
        target0=jnp.asarray(np.stack(states), float),
        motion=jnp.full((K,), int(base.motion), jnp.int32),
        center=jnp.asarray(np.broadcast_to(center, (K, 2)), float),
        omega=jnp.asarray(np.asarray(omegas), float),
        P0=jnp.asarray(np.broadcast_to(np.asarray(base.P0, float), (K, 4, 4)), float),
    )


def group_layout(group: str, targets: int, motion: str | None = None) -> MultiScenario:
    """:func:`default_layout` of a paper group's scenario (``"I"`` .. ``"IV"``)."""
    return default_layout(group_scenario(group, motion), targets)


def validate_multi_scenario(scenario: MultiScenario) -> MultiScenario:
    """The rules of :class:`MultiScenario` (concrete leaves; traced ones pass).

    ``K >= 1`` targets with every per-target leaf of leading size ``K``; ``uav0``
    finite with speed ``> 0``; ``target0``, ``center``, ``omega`` finite; every
    ``motion`` a registered motion index; every ``P0[t]`` symmetric positive definite.

    Raises:
      ValidationError: naming the field (``targets``, ``target0``, ``motion``,
        ``P0[1]``, ...).
    """
    if not isinstance(scenario, MultiScenario):
        raise ValidationError("scenario", f"must be a MultiScenario, got {type(scenario).__name__}")
    if any(isinstance(x, jax.core.Tracer) for x in scenario):
        return scenario
    target0 = np.asarray(scenario.target0, dtype=float)
    if target0.ndim != 2 or target0.shape[-1] != 4:
        raise ValidationError("target0", f"must have shape (K, 4), got {target0.shape}")
    K = target0.shape[0]
    if K < 1:
        raise ValidationError("targets", f"must be >= 1, got {K}")
    shapes = {"motion": (K,), "center": (K, 2), "omega": (K,), "P0": (K, 4, 4)}
    for name, shape in shapes.items():
        got = np.shape(getattr(scenario, name))
        if got != shape:
            raise ValidationError(name, f"must have shape {shape} for {K} targets, got {got}")
    check_uav_state(scenario.uav0, "uav0")
    check_target_state(target0, "target0")
    for name in ("center", "omega"):
        if not np.all(np.isfinite(np.asarray(getattr(scenario, name), dtype=float))):
            raise ValidationError(name, "must be finite")
    known = {m.index for m in MOTIONS.values()}
    motion = np.asarray(scenario.motion, dtype=float)
    for t, m in enumerate(motion):
        if m != np.round(m) or int(m) not in known:
            raise ValidationError(
                f"motion[{t}]", f"must be a registered motion index, got {_show(m)}"
            )
    P0 = np.asarray(scenario.P0, dtype=float)
    for t in range(K):
        check_covariance_matrix(P0[t], f"P0[{t}]")
    return scenario
