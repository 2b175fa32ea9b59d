"""The paper's four sensor/target groups as presets (docs/theory.md)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from igtrack_jax.params import Params, Scenario, as_params, default_P0


class Group(NamedTuple):
    """A named preset: motion kind and the parameters that differ between groups."""

    name: str
    motion: str  # "rectilinear" | "circular"
    sigma_r: float
    sigma_phi: float
    q_filter: float


GROUPS: dict[str, Group] = {
    "I": Group("I", "rectilinear", 1e-4, 5e-3 * jnp.pi, 1.0),
    "II": Group("II", "rectilinear", 8e-4, 1e-2 * jnp.pi, 1.0),
    "III": Group("III", "circular", 1e-4, 5e-3 * jnp.pi, 5.0),
    "IV": Group("IV", "circular", 8e-4, 1e-2 * jnp.pi, 5.0),
}

MOTIONS = ("rectilinear", "circular")


def group_params(group: str, **overrides) -> Params:
    """:class:`Params` of a group (the group table of docs/theory.md), with optional overrides."""
    g = _lookup(group)
    values = dict(sigma_r=g.sigma_r, sigma_phi=g.sigma_phi, q_filter=g.q_filter)
    values.update(overrides)
    return as_params(**values)


def motion_scenario(motion: str) -> Scenario:
    """Initial conditions of a truth motion (docs/theory.md).

    rectilinear: UAV ``(0, 50, 30, 0)``, target from ``(0, 0)`` at ``(15, 0)`` m/s.
    circular: UAV ``(0, 100, 30, 0)``, target on the radius-200 m circle about the
    origin, ``omega = 0.1`` rad/s counter-clockwise, from ``(0, 200)``, velocity
    ``(-20, 0)`` m/s.
    """
    if motion == "rectilinear":
        uav0, target0, circ = (0.0, 50.0, 30.0, 0.0), (0.0, 0.0, 15.0, 0.0), 0.0
    elif motion == "circular":
        uav0, target0, circ = (0.0, 100.0, 30.0, 0.0), (0.0, 200.0, -20.0, 0.0), 1.0
    else:
        raise ValueError(f"motion: unknown motion {motion!r}; expected one of {MOTIONS}")
    return Scenario(
        uav0=jnp.asarray(uav0, dtype=float),
        target0=jnp.asarray(target0, dtype=float),
        circular=jnp.asarray(circ, dtype=float),
        center=jnp.zeros(2, dtype=float),
        omega=jnp.asarray(0.1, dtype=float),
        P0=default_P0().astype(float),
    )


def group_scenario(group: str) -> Scenario:
    """The :class:`Scenario` of a group."""
    return motion_scenario(_lookup(group).motion)


def stack(trees):
    """Stack a list of equally-shaped pytrees along a new leading axis (for ``vmap``)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _lookup(group: str) -> Group:
    try:
        return GROUPS[group]
    except KeyError:
        raise ValueError(
            f"group: unknown group {group!r}; expected one of {sorted(GROUPS)}"
        ) from None
