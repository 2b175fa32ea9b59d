"""The rules that need the registries: registered objective, filter and motion names.

The types' own rules live next to the types (:mod:`igtrack_jax.params`), below every
registry; these checks sit above the modules that register
(:mod:`igtrack_jax.objectives`, :mod:`igtrack_jax.kalman`, :mod:`igtrack_jax.motions`),
so that the core's imports stay acyclic. The public host entry points call them.
"""

from __future__ import annotations

import jax
import numpy as np

from igtrack_jax import kalman, motions, objectives
from igtrack_jax import objective_family  # noqa: F401  (registers the "mix" family)
from igtrack_jax import params as _params
from igtrack_jax.errors import ValidationError
from igtrack_jax.params import Config, Scenario

__all__ = ["validate_config", "validate_scenario"]


def validate_config(config: Config) -> Config:
    """All rules of a :class:`~igtrack_jax.params.Config`: its construction checks, and
    that ``objective`` and ``filter`` name registered entries.

    Raises:
      ValidationError: naming ``objective`` or ``filter``, with the registered names.
    """
    if config.objective not in objectives.OBJECTIVES:
        raise ValidationError(
            "objective",
            f"unknown objective {config.objective!r}; "
            f"expected one of {objectives.OBJECTIVES.names()}",
        )
    if config.filter not in kalman.FILTERS:
        raise ValidationError(
            "filter", f"unknown filter {config.filter!r}; expected one of {kalman.FILTERS.names()}"
        )
    return config


def validate_scenario(scenario: Scenario) -> Scenario:
    """The rules of :func:`igtrack_jax.params.validate_scenario`, and that every
    ``motion`` index names a registered motion (:mod:`igtrack_jax.motions`).

    Raises:
      ValidationError: naming the field (``motion`` lists the registered motions).
    """
    _params.validate_scenario(scenario)
    if isinstance(scenario.motion, jax.core.Tracer):
        return scenario
    known = {m.index for m in motions.MOTIONS.values()}
    idx = np.unique(np.asarray(scenario.motion, dtype=float))
    unknown = [int(i) for i in idx if int(i) not in known]
    if unknown:
        listing = ", ".join(f"{m.index} ({m.name})" for m in motions.in_order())
        raise ValidationError(
            "motion", f"no registered motion has index {unknown[0]}; expected one of {listing}"
        )
    return scenario
