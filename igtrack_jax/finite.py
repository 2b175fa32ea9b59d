"""Host-side check that a finished closed loop holds only finite numbers.

A non-finite number (NaN or infinity) in a state, a belief, an action or a plan
value means the run is wrong from that step on; it must never reach a result
file. :func:`first_nonfinite` scans the finished arrays of a
:class:`~igtrack_jax.simulate.Trajectory` (every field) with NumPy and returns
where the first one appeared: the earliest closed-loop step at which any trial
has one, then the lowest trial at that step, then the first field in
``Trajectory`` order. :func:`check_finite` raises :class:`NonFiniteError` with
that location. Both are pure functions of the arrays (no JAX, no I/O).

The scan is one ``np.isfinite`` pass per field; at the paper's size (200 trials
x 100 steps, about 5.4 MB of float64) it costs milliseconds against seconds of
closed loop (``docs/reliability.md`` gives the measured numbers).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["NonFinite", "NonFiniteError", "first_nonfinite", "check_finite"]


class NonFinite(NamedTuple):
    """Where the first non-finite number of a trajectory is.

    Attributes:
      field: the Trajectory field (``"estimate_cov"``, ``"plan_value"``, ...).
      trial: the trial index ``n``.
      step: the closed-loop step ``k``.
      grid: the grid point ``g`` for ``(G, N, K, ...)`` arrays, else ``None``.
      value: the offending number (``nan``, ``inf`` or ``-inf``), or ``None`` where
        only its location was kept (a metrics-only chunk of :mod:`igtrack_jax.grid`).
    """

    field: str
    trial: int
    step: int
    grid: int | None
    value: float | None

    def describe(self) -> str:
        """``"trial 3, step 7, field actions (value nan)"`` (grid point first if any)."""
        where = f"grid point {self.grid}, " if self.grid is not None else ""
        value = "" if self.value is None else f" (value {self.value})"
        return f"{where}trial {self.trial}, step {self.step}, field {self.field}{value}"


class NonFiniteError(FloatingPointError):
    """A run produced a non-finite number; ``.where`` is the :class:`NonFinite`."""

    def __init__(self, where: NonFinite, context: str = ""):
        self.where = where
        self.context = context
        text = f"non-finite value at {where.describe()}"
        super().__init__(f"{context}: {text}" if context else text)


def _fields(trajectory: Any) -> list[tuple[str, np.ndarray]]:
    if hasattr(trajectory, "_asdict"):
        items = trajectory._asdict().items()
    elif isinstance(trajectory, dict):
        items = trajectory.items()
    else:
        raise TypeError(
            f"expected a Trajectory or a mapping of arrays, got {type(trajectory).__name__}"
        )
    return [(name, np.asarray(x)) for name, x in items]


def first_nonfinite(trajectory: Any, *, batch_dims: int | None = None) -> NonFinite | None:
    """The first non-finite number of ``trajectory``, or ``None`` if all are finite.

    Args:
      trajectory: a :class:`~igtrack_jax.simulate.Trajectory` (or a mapping
        ``name -> array``) whose arrays lead with ``(N, K)`` or ``(G, N, K)``.
      batch_dims: 2 for ``(N, K, ...)``, 3 for ``(G, N, K, ...)``; by default
        the number of dimensions of the ``error`` field (``(N, K)`` or
        ``(G, N, K)``), else 2.

    Returns:
      :class:`NonFinite`: the earliest step with a non-finite number in any
      trial; at that step the lowest grid point and trial; then the first field
      in order.
    """
    fields = _fields(trajectory)
    if batch_dims is None:
        named = dict(fields)
        batch_dims = named["error"].ndim if "error" in named else 2
    if batch_dims not in (2, 3):
        raise ValueError(f"batch_dims must be 2 (N, K) or 3 (G, N, K), got {batch_dims}")
    best = None  # (step, grid, trial, field order) of the earliest hit
    for order, (name, x) in enumerate(fields):
        if x.ndim < batch_dims or not np.issubdtype(x.dtype, np.inexact):
            continue
        bad = ~np.isfinite(x)
        if x.ndim > batch_dims:
            bad = bad.reshape(bad.shape[:batch_dims] + (-1,)).any(axis=-1)
        if not bad.any():
            continue
        # earliest step first: move the step axis to the front
        lead = np.moveaxis(bad, batch_dims - 1, 0)  # (K, [G,] N)
        idx = np.unravel_index(int(np.argmax(lead.reshape(-1))), lead.shape)
        step, rest = int(idx[0]), tuple(int(i) for i in idx[1:])
        grid, trial = rest if batch_dims == 3 else (None,) + rest
        key = (step, -1 if grid is None else grid, trial, order)
        if best is None or key < best[0]:
            best = (key, name, step, grid, trial)
    if best is None:
        return None
    _, name, step, grid, trial = best
    x = dict(fields)[name]
    cell = x[(grid, trial, step) if grid is not None else (trial, step)]
    cell = np.asarray(cell).reshape(-1)
    value = float(cell[~np.isfinite(cell)][0])
    return NonFinite(name, trial, step, grid, value)


def check_finite(trajectory: Any, context: str = "", **kwargs) -> None:
    """Raise :class:`NonFiniteError` (naming ``context``) if ``trajectory`` holds a
    non-finite number (:func:`first_nonfinite`)."""
    where = first_nonfinite(trajectory, **kwargs)
    if where is not None:
        raise NonFiniteError(where, context)
