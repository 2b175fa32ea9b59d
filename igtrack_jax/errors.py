"""The base of the core: the validation error and the scalar checks (a leaf module).

Every rule of the package raises :class:`ValidationError` naming the field, so that an
error reads the same from Python and from the command line (one line, exit status 2).
This module imports nothing from the package; the types' rules sit next to the types
(:mod:`igtrack_jax.params`), the checks of registered names above the registries
(:mod:`igtrack_jax.validation`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import jax
import numpy as np

#: Largest accepted planning horizon [steps] (the paper sweeps 1..10).
MAX_HORIZON = 50

#: Largest accepted integer seed (``jax.random.key`` takes a signed 64-bit integer).
MAX_SEED = 2**63 - 1


class ValidationError(ValueError):
    """An invalid value: ``str(err) == f"{field}: {message}"``.

    Attributes:
      field: where the problem is, as a path (``sigma_r``, ``planner.iterations``,
        ``params.sigma_r``, ``problems[2].target_cov``) or a file name.
      message: what is wrong, with the offending value.
    """

    def __init__(self, field: str, message: str):
        super().__init__(field, message)
        self.field = field
        self.message = message

    def __str__(self) -> str:
        return f"{self.field}: {self.message}"

    def within(self, prefix: str) -> "ValidationError":
        """The same error with its field under ``prefix`` (``prefix.field``)."""
        return ValidationError(f"{prefix}.{self.field}" if prefix else self.field, self.message)


def _show(value: Any) -> str:
    """A short rendering of an offending value for messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    try:
        if isinstance(value, (np.ndarray, jax.Array)) and np.ndim(value) > 0:
            text = np.array2string(np.asarray(value), threshold=6, precision=6)
        else:
            text = repr(value.item() if hasattr(value, "item") and np.ndim(value) == 0 else value)
    except (ValueError, RecursionError):  # a huge integer, a deeply nested list
        text = f"<{type(value).__name__}>"
    return text if len(text) <= 60 else text[:57] + "..."


def _concrete(x: Any) -> np.ndarray | None:
    """``x`` as a NumPy array, or ``None`` for a tracer (checked by no rule)."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x, dtype=float)


def check_int(
    value: Any, field: str, minimum: int | None = None, maximum: int | None = None
) -> int:
    """An integer (not bool, not float) within ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(field, f"must be an integer, got {_show(value)}")
    n = int(value)
    if minimum is not None and n < minimum:
        raise ValidationError(field, f"must be >= {minimum}, got {n}")
    if maximum is not None and n > maximum:
        raise ValidationError(field, f"must be <= {maximum}, got {n}")
    return n


def check_horizon(value: Any, field: str = "horizon") -> int:
    """An integer planning horizon in ``[1, MAX_HORIZON]``."""
    return check_int(value, field, 1, MAX_HORIZON)


def check_seed(value: Any, field: str = "seed") -> int:
    """An integer seed in ``[0, MAX_SEED]``."""
    return check_int(value, field, 0, MAX_SEED)


def check_number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValidationError(field, f"must be a number, got {_show(value)}")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond the float range (JSON/TOML allow them)
        raise ValidationError(field, f"must be finite, got {_show(value)}") from None
    if not math.isfinite(x):
        raise ValidationError(field, f"must be finite, got {_show(value)}")
    return x


def check_distinct(
    values: Iterable,
    field: str,
    check: Callable[[Any], Any] | None = None,
    *,
    within: str | None = None,
) -> list:
    """The rule of every list setting (groups, horizons, objectives, grid values, ...):
    at least one item, each checked by ``check(item)`` (which returns the checked value
    or raises :class:`ValidationError`), none twice; the order kept.

    Args:
      values: the items.
      field: the field named by the errors.
      check: the rule of one item (default: the item as it is).
      within: the text the items came from, quoted in the messages (``(in '1,1')``).

    Raises:
      ValidationError: naming ``field``: ``must not be empty`` or ``X is repeated``.
    """
    suffix = f" (in {within!r})" if within is not None else ""
    out: list = []
    for item in values:
        value = item if check is None else check(item)
        if value in out:
            shown = f"{value:g}" if isinstance(value, float) else str(value)
            raise ValidationError(field, f"{shown} is repeated{suffix}")
        out.append(value)
    if not out:
        raise ValidationError(field, f"must not be empty{suffix}")
    return out


def check_horizon_within(value: Any, max_horizon: int, field: str = "horizon") -> int:
    """A planning horizon in ``[1, max_horizon]`` (the program's static length):
    :func:`check_horizon`, then the bound ``<= max_horizon``."""
    h = check_horizon(value, field)
    if h > max_horizon:
        raise ValidationError(field, f"must be <= max_horizon ({max_horizon}), got {h}")
    return h
