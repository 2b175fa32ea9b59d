"""The paper's four sensor/target groups as presets (docs/theory.md)."""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax.errors import ValidationError
from igtrack_jax.motions import CIRCULAR, motion_index
from igtrack_jax.params import PARAM_UNITS, Params, Scenario, as_params, default_P0


class Group(NamedTuple):
    """A named preset: motion kind and the parameters that differ between groups."""

    name: str
    motion: str  # a registered motion: "rectilinear" | "circular"
    sigma_r: float
    sigma_phi: float
    q_filter: float


GROUPS: dict[str, Group] = {
    "I": Group("I", "rectilinear", 1e-4, 5e-3 * jnp.pi, 1.0),
    "II": Group("II", "rectilinear", 8e-4, 1e-2 * jnp.pi, 1.0),
    "III": Group("III", "circular", 1e-4, 5e-3 * jnp.pi, 5.0),
    "IV": Group("IV", "circular", 8e-4, 1e-2 * jnp.pi, 5.0),
}

#: The initial layouts of :func:`motion_scenario`: the circular one, and the
#: rectilinear one used by every other motion.
LAYOUTS = ("rectilinear", "circular")


def group_params(group: str, **overrides) -> Params:
    """:class:`Params` of a group (the group table of docs/theory.md), with optional overrides."""
    g = _lookup(group)
    values = dict(sigma_r=g.sigma_r, sigma_phi=g.sigma_phi, q_filter=g.q_filter)
    values.update(overrides)
    return as_params(**values)


def motion_scenario(motion: str) -> Scenario:
    """Initial conditions for a registered truth motion (docs/theory.md).

    ``"circular"``: UAV ``(0, 100, 30, 0)``, target on the radius-200 m circle about
    the origin, ``omega = 0.1`` rad/s counter-clockwise, from ``(0, 200)``, velocity
    ``(-20, 0)`` m/s. Every other motion (``"rectilinear"``, ``"random-turn"``, a
    user's) starts from the rectilinear layout: UAV ``(0, 50, 30, 0)``, target from
    ``(0, 0)`` at ``(15, 0)`` m/s.

    Raises:
      ValidationError: naming ``motion`` for an unregistered name.
    """
    index = motion_index(motion)
    if index == CIRCULAR:
        uav0, target0 = (0.0, 100.0, 30.0, 0.0), (0.0, 200.0, -20.0, 0.0)
    else:
        uav0, target0 = (0.0, 50.0, 30.0, 0.0), (0.0, 0.0, 15.0, 0.0)
    return Scenario(
        uav0=jnp.asarray(uav0, dtype=float),
        target0=jnp.asarray(target0, dtype=float),
        motion=jnp.asarray(index, dtype=jnp.int32),
        center=jnp.zeros(2, dtype=float),
        omega=jnp.asarray(0.1, dtype=float),
        P0=default_P0().astype(float),
    )


def with_motion(scenario: Scenario, motion: str) -> Scenario:
    """``scenario`` with its truth motion replaced by the registered ``motion`` (the
    initial conditions kept).

    Raises:
      ValidationError: naming ``motion`` for an unregistered name.
    """
    return scenario._replace(
        motion=jnp.full(jnp.shape(scenario.motion), motion_index(motion), dtype=jnp.int32)
    )


def group_scenario(group: str, motion: str | None = None) -> Scenario:
    """The :class:`Scenario` of a group; ``motion`` replaces its truth motion (a
    registered name; the group's initial conditions kept)."""
    scenario = motion_scenario(_lookup(group).motion)
    return scenario if motion is None else with_motion(scenario, motion)


def stack(trees):
    """Stack a list of equally-shaped pytrees along a new leading axis (for ``vmap``)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _lookup(group: str) -> Group:
    try:
        return GROUPS[group]
    except KeyError:
        raise ValidationError(
            "group", f"unknown group {group!r}; expected one of {sorted(GROUPS)}"
        ) from None


# --------------------------------------------------------------------------- scenario knobs
#
# A knob is a named number that changes a Scenario: a pure function
# ``(scenario, value) -> scenario`` written with jnp only (so it also works on traced
# values), and a rule on its values. The grid API (igtrack_jax.grid) sweeps knobs beside
# the numeric Params fields.


def set_p0_pos(scenario: Scenario, value) -> Scenario:
    """Position block of ``P0`` set to ``value * I2`` [m^2] (the rest of ``P0`` kept)."""
    v = jnp.asarray(value, dtype=scenario.P0.dtype)
    return scenario._replace(P0=scenario.P0.at[:2, :2].set(v * jnp.eye(2, dtype=v.dtype)))


def set_p0_vel(scenario: Scenario, value) -> Scenario:
    """Velocity block of ``P0`` set to ``value * I2`` [m^2/s^2] (the rest kept)."""
    v = jnp.asarray(value, dtype=scenario.P0.dtype)
    return scenario._replace(P0=scenario.P0.at[2:, 2:].set(v * jnp.eye(2, dtype=v.dtype)))


def set_p0_scale(scenario: Scenario, value) -> Scenario:
    """``P0 = value * P0`` (dimensionless); on a preset, ``value`` times the default ``P0``."""
    return scenario._replace(P0=jnp.asarray(value, dtype=scenario.P0.dtype) * scenario.P0)


def set_uav_heading(scenario: Scenario, value) -> Scenario:
    """Initial UAV heading ``theta_0`` [rad] (from the x axis, counter-clockwise)."""
    return scenario._replace(uav0=scenario.uav0.at[3].set(value))


def set_uav_speed(scenario: Scenario, value) -> Scenario:
    """Initial UAV airspeed ``v_0`` [m/s] (eq. 1 clips it into ``[v_min, v_max]`` from
    the first action on)."""
    return scenario._replace(uav0=scenario.uav0.at[2].set(value))


def _circular_velocity(scenario: Scenario):
    """Velocity of a point on the circle: ``omega x (p - center)`` [m/s]."""
    off = scenario.target0[:2] - scenario.center
    return scenario.omega * jnp.stack([-off[1], off[0]])


def set_target_speed(scenario: Scenario, value) -> Scenario:
    """Target speed [m/s].

    Rectilinear truth: the initial velocity is rescaled to ``value`` along its
    direction (``+x`` if it was zero). Circular truth: ``omega`` is rescaled so that
    ``|omega| R = value`` (``R`` the radius of the start point about the centre, sign
    of ``omega`` kept) and the initial velocity is set to ``omega x (p - center)``.
    """
    v = jnp.asarray(value, dtype=scenario.target0.dtype)
    vel = scenario.target0[2:]
    norm = jnp.linalg.norm(vel)
    unit = jnp.where(
        norm > 0, vel / jnp.where(norm > 0, norm, 1.0), jnp.array([1.0, 0.0], dtype=vel.dtype)
    )
    radius = jnp.linalg.norm(scenario.target0[:2] - scenario.center)
    sign = jnp.where(scenario.omega < 0, -1.0, 1.0)
    circ = scenario.motion == CIRCULAR
    omega = jnp.where(circ, sign * v / radius, scenario.omega)
    out = scenario._replace(omega=omega)
    new_vel = jnp.where(circ, _circular_velocity(out), v * unit)
    return out._replace(target0=scenario.target0.at[2:].set(new_vel))


def set_circle_direction(scenario: Scenario, value) -> Scenario:
    """Turn direction of the circular truth: ``+1`` counter-clockwise, ``-1`` clockwise.

    Sets ``omega = value * |omega|`` and the initial velocity to
    ``omega x (p - center)``, i.e. flips both for ``-1`` from a counter-clockwise
    preset. No effect on a rectilinear truth.
    """
    d = jnp.asarray(value, dtype=scenario.target0.dtype)
    circ = scenario.motion == CIRCULAR
    out = scenario._replace(omega=jnp.where(circ, d * jnp.abs(scenario.omega), scenario.omega))
    vel = jnp.where(circ, _circular_velocity(out), scenario.target0[2:])
    return out._replace(target0=scenario.target0.at[2:].set(vel))


class Knob(NamedTuple):
    """A named scenario number: ``apply(scenario, value) -> scenario``, its unit, its
    rule (``rule`` text; ``valid(values) -> bool array`` on a NumPy array) and its
    label (words for an axis or a table heading)."""

    name: str
    apply: Callable
    unit: str
    rule: str
    valid: Callable
    label: str = ""


def _positive(x):
    return x > 0


def _nonnegative(x):
    return x >= 0


def _finite(x):
    return np.isfinite(x)


def _direction(x):
    return (x == 1.0) | (x == -1.0)


#: The scenario knobs, in the order they are applied to a grid point (``p0_scale``
#: before the blocks it scales, ``target_speed`` before ``circle_direction``).
SCENARIO_KNOBS: dict[str, Knob] = {
    k.name: k
    for k in (
        Knob("p0_scale", set_p0_scale, "1", "> 0", _positive, "scale of P0"),
        Knob("p0_pos", set_p0_pos, "m^2", "> 0", _positive, "P0 position variance"),
        Knob("p0_vel", set_p0_vel, "m^2/s^2", "> 0", _positive, "P0 velocity variance"),
        Knob("uav_heading", set_uav_heading, "rad", "finite", _finite, "initial UAV heading"),
        Knob("uav_speed", set_uav_speed, "m/s", "> 0", _positive, "initial UAV speed"),
        Knob("target_speed", set_target_speed, "m/s", ">= 0", _nonnegative, "target speed"),
        Knob(
            "circle_direction",
            set_circle_direction,
            "1",
            "+1 or -1",
            _direction,
            "circle direction (+1 counter-clockwise)",
        ),
    )
}

#: The label and unit of every coordinate a grid sweep can have, ``{name: (label,
#: unit)}``: the :class:`~igtrack_jax.params.Params` fields
#: (:data:`~igtrack_jax.params.PARAM_UNITS`), the scenario knobs (their ``label`` and
#: ``unit``), the horizon, and the named coordinates ``group``, ``motion``,
#: ``objective`` and ``filter`` (unit ``""``: a name, not a number). Units are SI;
#: ``"1"`` is dimensionless. The figures of a sweep label their axes with it.
FIELD_UNITS: dict[str, tuple[str, str]] = {
    **PARAM_UNITS,
    **{k.name: (k.label, k.unit) for k in SCENARIO_KNOBS.values()},
    "horizon": ("planning horizon H", "steps"),
    "group": ("group", ""),
    "motion": ("target motion", ""),
    "objective": ("objective", ""),
    "filter": ("filter", ""),
}


def apply_knobs(scenario: Scenario, values: dict) -> Scenario:
    """Apply ``{knob: value}`` to ``scenario`` in :data:`SCENARIO_KNOBS` order."""
    for name, knob in SCENARIO_KNOBS.items():
        if name in values:
            scenario = knob.apply(scenario, values[name])
    return scenario
