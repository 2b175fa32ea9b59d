"""The per-step record of the closed loop, declared once.

:data:`STEP_FIELDS` lists every number the closed loop records at each step: its name,
its shape per step, the names and components of its axes, its units, dtype and
description. :class:`Trajectory` (the record's type), the file formats (the labels of
``results.npz`` and ``summary.json``'s ``arrays``), the memory estimates
(:func:`floats_per_step`), the non-finite check, ``load_run`` and the figures read this
declaration, so adding a field is one line here plus the line of the closed loop
(:func:`igtrack_jax.simulate.simulate_trial`) that computes it.

Shapes: a field of per-step shape ``s`` is ``(K, *s)`` from one trial, ``(N, K, *s)``
from a batch and ``(G, N, K, *s)`` from a grid (``K`` steps, ``N`` trials, ``G`` grid
points).
"""

from __future__ import annotations

from math import prod
from typing import Any, NamedTuple

import jax.numpy as jnp

Array = jnp.ndarray

#: Target state components and their units.
TARGET_STATE = (("x", "y", "vx", "vy"), ("m", "m", "m/s", "m/s"))
#: UAV state components and their units.
UAV_STATE = (("x", "y", "v", "theta"), ("m", "m", "m/s", "rad"))


def _product_units(units) -> list[list[str]]:
    """Units of ``a_i b_j`` for components of units ``units`` (a covariance's)."""

    def times(a: str, b: str) -> str:
        pa = a.split("/", 1)
        pb = b.split("/", 1)
        num = pa[0] if pa[0] == pb[0] else f"{pa[0]} {pb[0]}"
        num = f"{pa[0]}^2" if pa[0] == pb[0] else num
        den = [d for d in (pa[1] if len(pa) > 1 else None, pb[1] if len(pb) > 1 else None) if d]
        if len(den) == 2 and den[0] == den[1]:
            return f"{num}/{den[0]}^2"
        return f"{num}/{den[0]}" if den else num

    return [[times(a, b) for b in units] for a in units]


class StepField(NamedTuple):
    """One field of the per-step record.

    Attributes:
      name: the :class:`Trajectory` attribute and the ``results.npz`` entry.
      axes: ``((dim, components), ...)`` of the per-step axes (empty for a scalar);
        the per-step shape is ``tuple(len(c) for _, c in axes)``.
      units: a unit string (scalar), a list beside the components, or a nested list
        (matrix); ``None`` where the run decides it (``plan_value``: the objective's).
      description: one line: what the number is at step ``k``.
      dtype: the NumPy dtype name of the field.
    """

    name: str
    axes: tuple
    units: Any
    description: str
    dtype: str = "float64"

    @property
    def shape(self) -> tuple[int, ...]:
        """The per-step shape, ``()`` for a scalar."""
        return tuple(len(c) for _, c in self.axes)

    @property
    def size(self) -> int:
        """Numbers per trial and step."""
        return prod(self.shape)


_T, _TU = TARGET_STATE
_U, _UU = UAV_STATE

#: The per-step record, in :class:`Trajectory` order.
STEP_FIELDS: tuple[StepField, ...] = (
    StepField("truth", (("state", _T),), list(_TU), "true target state at step k"),
    StepField(
        "estimate", (("state", _T),), list(_TU), "posterior belief mean after the update at step k"
    ),
    StepField(
        "estimate_cov",
        (("state_row", _T), ("state_col", _T)),
        _product_units(_TU),
        "posterior belief covariance at step k",
    ),
    StepField(
        "uav", (("uav_state", _U),), list(_UU), "UAV state the radar measured from at step k"
    ),
    StepField(
        "actions",
        (("action", ("a", "phi")),),
        ["m/s^2", "rad"],
        "action applied at step k (acceleration, bank angle)",
    ),
    StepField(
        "measurements",
        (("measurement", ("r_m", "b_m")),),
        ["m", "rad"],
        "slant range and bearing measured at step k",
    ),
    StepField("error", (), "m", "tracking error |estimate[:2] - truth[:2]| at step k"),
    StepField(
        "plan_value",
        (),
        None,
        "objective value J of the decision at step k (ig: sum of det G_i, maximised; "
        "kf: sum of tr P_i, minimised)",
    ),
)

#: The field names, in order.
STEP_FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in STEP_FIELDS)

Trajectory = NamedTuple("Trajectory", [(f.name, Array) for f in STEP_FIELDS])
Trajectory.__module__ = __name__
Trajectory.__doc__ = (
    "Per-step records of one trial (leading axis K; more under ``vmap``), one attribute "
    "per :data:`STEP_FIELDS` entry.\n\n"
    "Index ``k`` holds step ``k`` of docs/theory.md: ``uav[k]`` is the state the radar "
    "measured from, ``actions[k]`` the action applied there.\n\n"
    "Attributes:\n"
    + "".join(
        f"  {f.name}: {f.description} ({', '.join(['K', *map(str, f.shape)])}).\n"
        for f in STEP_FIELDS
    )
)


def step_field(name: str) -> StepField:
    """The :class:`StepField` called ``name`` (``KeyError`` if none)."""
    for f in STEP_FIELDS:
        if f.name == name:
            return f
    raise KeyError(name)


def floats_per_step() -> int:
    """Numbers per trial and step in a :class:`Trajectory` (34 for the fields above)."""
    return sum(f.size for f in STEP_FIELDS)
