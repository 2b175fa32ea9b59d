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
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax.errors import (  # noqa: F401  (re-exported: the old import paths)
    MAX_HORIZON,
    MAX_SEED,
    ValidationError,
    _concrete,
    _show,
    check_horizon,
    check_int,
    check_number,
    check_seed,
)

Array = jnp.ndarray


class Params(NamedTuple):
    """Numeric model parameters (``docs/theory.md``). Every leaf is a scalar array.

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
      turn_rate_max: largest turn rate of the manoeuvring ``"random-turn"`` truth [rad/s]
        (:func:`igtrack_jax.motions.random_turn_step`).
      turn_interval: mean time between its manoeuvres [s].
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
    turn_rate_max: Array = 0.2
    turn_interval: Array = 10.0


PARAM_FIELDS = Params._fields

#: The label and unit of every :class:`Params` field, ``{field: (label, unit)}``: the
#: words of the field's entry above and its SI unit (``"1"``: dimensionless). Figures
#: and tables label a swept field with it (:data:`igtrack_jax.scenarios.FIELD_UNITS`
#: adds the scenario knobs and the other grid coordinates); every field has an entry.
PARAM_UNITS: dict[str, tuple[str, str]] = {
    "dt": ("time step", "s"),
    "altitude": ("UAV altitude", "m"),
    "g": ("gravity", "m/s^2"),
    "sigma_r": ("range noise coefficient", "1/m"),
    "sigma_phi": ("bearing noise std", "rad"),
    "v_min": ("lowest UAV speed", "m/s"),
    "v_max": ("highest UAV speed", "m/s"),
    "accel_max": ("acceleration bound", "m/s^2"),
    "bank_max": ("bank-angle bound", "rad"),
    "q_filter": ("filter process-noise intensity", "m^2/s^3"),
    "q_truth": ("truth process-noise intensity", "m^2/s^3"),
    "eps": ("regularisation length", "m"),
    "turn_rate_max": ("largest turn rate", "rad/s"),
    "turn_interval": ("mean time between manoeuvres", "s"),
}


class Scenario(NamedTuple):
    """Initial conditions and truth motion of one group (``docs/theory.md``).

    Attributes:
      uav0: initial UAV state ``(x, y, v, theta)`` [m, m, m/s, rad], shape (4,).
      target0: initial true target state ``(x, y, vx, vy)``, shape (4,).
      motion: the truth motion, an integer index into the motion registry
        (:func:`igtrack_jax.motions.motion_index`; 0 ``"rectilinear"``, 1
        ``"circular"``, 2 ``"random-turn"``). Traced, so that scenarios of different
        motions share one compiled program.
      center: centre of the circular truth [m], shape (2,).
      omega: angular velocity of the circular truth [rad/s] (counter-clockwise > 0).
      P0: initial belief covariance, shape (4, 4); the initial mean is drawn
        from ``N(target0, P0)`` per trial.
    """

    uav0: Array
    target0: Array
    motion: Array
    center: Array
    omega: Array
    P0: Array


#: The paper's Monte Carlo sizes and horizon (Table 2): 200 trials x 100 steps, H = 6, seed 0.
PAPER_TRIALS = 200
PAPER_STEPS = 100
PAPER_HORIZON = 6
PAPER_SEED = 0

PLANNER_DTYPES = ("float64", "float32")

#: What the Newton polish does to its Hessian model between exact Hessians
#: (``PlannerConfig.hessian_update``): reuse it, or a symmetric-rank-one update.
HESSIAN_UPDATES = ("none", "sr1")


def default_P0() -> Array:
    """The default initial belief covariance ``P0 = I`` (the 4x4 identity: 1 m^2 on
    position, 1 m^2/s^2 on velocity; the paper gives none, see ``docs/deviations.md``)."""
    return jnp.eye(4)


def as_params(**overrides) -> Params:
    """Build :class:`Params` with float leaves; unknown names raise ``TypeError``.

    Values are not range-checked here (they may be tracers); the public entry
    points check them with :func:`validate_params`.
    """
    base = Params()._asdict()
    unknown = set(overrides) - set(base)
    if unknown:
        raise TypeError(f"unknown parameter(s): {sorted(unknown)}")
    base.update(overrides)
    return Params(**{k: jnp.asarray(v, dtype=float) for k, v in base.items()})


# --------------------------------------------------------------------------- domain rules
#
# Each rule is written once, here, next to the types; the public host-side entry
# points (``igtrack_jax.run``, ``run_grid``, ``plan``, ``solve_problems``) call the
# validators, and the command line turns text into values and lets these errors
# through as its one-line message (exit status 2).


#: Params fields that must be ``> 0``, and ``>= 0``; every field is in one of them.
POSITIVE_PARAMS = (
    "dt",
    "altitude",
    "g",
    "sigma_r",
    "sigma_phi",
    "v_min",
    "v_max",
    "accel_max",
    "bank_max",
    "eps",
    "turn_interval",
)
NONNEGATIVE_PARAMS = ("q_filter", "q_truth", "turn_rate_max")
assert set(POSITIVE_PARAMS) | set(NONNEGATIVE_PARAMS) == set(PARAM_FIELDS)


def validate_planner_config(planner: "PlannerConfig") -> "PlannerConfig":
    """The rules of :class:`PlannerConfig` (called at construction).

    ``iterations`` an integer in ``[0, 100000]`` (0: the starts only); ``learning_rate > 0`` finite;
    ``final_lr_fraction`` in ``[0, 1]``; ``polish >= 0``; ``newton_iterations``
    ``None`` or an integer in ``[0, 1000]``; ``dtype`` in ``PLANNER_DTYPES``;
    every bank start a fraction in ``[-1, 1]``.
    """
    check_int(planner.iterations, "planner.iterations", 0, 100_000)
    if check_number(planner.learning_rate, "planner.learning_rate") <= 0:
        raise ValidationError(
            "planner.learning_rate", f"must be > 0, got {_show(planner.learning_rate)}"
        )
    f = check_number(planner.final_lr_fraction, "planner.final_lr_fraction")
    if not 0.0 <= f <= 1.0:
        raise ValidationError("planner.final_lr_fraction", f"must be in [0, 1], got {f:g}")
    check_int(planner.polish, "planner.polish", 0)
    if planner.keep is not None:
        check_int(planner.keep, "planner.keep", 1)
    check_int(planner.screen_iterations, "planner.screen_iterations", 0, 100_000)
    check_int(planner.hessian_every, "planner.hessian_every", 1, 1000)
    if planner.hessian_update not in HESSIAN_UPDATES:
        raise ValidationError(
            "planner.hessian_update",
            f"must be one of {list(HESSIAN_UPDATES)}, got {_show(planner.hessian_update)}",
        )
    if planner.newton_iterations is not None:
        check_int(planner.newton_iterations, "planner.newton_iterations", 0, 1000)
    if planner.dtype not in PLANNER_DTYPES:
        raise ValidationError(
            "planner.dtype", f"must be one of {list(PLANNER_DTYPES)}, got {_show(planner.dtype)}"
        )
    for i, b in enumerate(planner.bank_starts):
        if not -1.0 <= check_number(b, f"planner.bank_starts[{i}]") <= 1.0:
            raise ValidationError(
                f"planner.bank_starts[{i}]", f"must be a fraction of bank_max in [-1, 1], got {b:g}"
            )
    return planner


def validate_params(params: Params, *, pairs: bool = True) -> Params:
    """The rules of :class:`Params` (every element of a swept leaf is checked).

    Every value finite; ``dt, altitude, g, sigma_r, sigma_phi, v_min, v_max,
    accel_max, bank_max, eps > 0``; ``q_filter, q_truth >= 0``;
    ``bank_max < pi/2`` (``tan`` of the bank angle in eq. 1); ``v_min < v_max``.
    Traced leaves (inside ``jit``) are not checked. ``pairs=False`` skips the
    rules between fields (``v_min < v_max``), for values that a later merge
    may still complete.

    Raises:
      ValidationError: naming the field (``sigma_r``; ``v_max`` for a bad pair).
    """
    if not isinstance(params, Params):
        raise ValidationError("params", f"must be a Params, got {type(params).__name__}")
    vals = {name: _concrete(getattr(params, name)) for name in PARAM_FIELDS}
    for name, x in vals.items():
        if x is None:
            continue
        bad = ~np.isfinite(x)
        if np.any(bad):
            raise ValidationError(name, f"must be finite, got {_show(x[bad].ravel()[0])}")
        if name in POSITIVE_PARAMS and not np.all(x > 0):
            raise ValidationError(name, f"must be > 0, got {_show(x[~(x > 0)].ravel()[0])}")
        if name in NONNEGATIVE_PARAMS and not np.all(x >= 0):
            raise ValidationError(name, f"must be >= 0, got {_show(x[~(x >= 0)].ravel()[0])}")
    bank = vals["bank_max"]
    if bank is not None and not np.all(bank < math.pi / 2):
        raise ValidationError(
            "bank_max",
            f"must be < pi/2 (tan of the bank angle in eq. 1), "
            f"got {_show(bank[~(bank < math.pi / 2)].ravel()[0])}",
        )
    lo, hi = vals["v_min"], vals["v_max"]
    if pairs and lo is not None and hi is not None and not np.all(lo < hi):
        raise ValidationError(
            "v_max", f"must be > v_min ({_show(np.max(lo))}), got {_show(np.min(hi))}"
        )
    return params


def check_covariance_matrix(P: Any, field: str) -> np.ndarray:
    """A (..., 4, 4) finite, symmetric, positive-definite matrix (or a stack of them).

    Symmetry tolerance: ``|P - P^T| <= 1e-9 max(1, max|P|)`` elementwise (text
    round-off); positive definiteness: a Cholesky factorisation succeeds and the
    smallest eigenvalue is ``> 1e-12 max|P|``. Returns the symmetrised matrix.
    """
    P = np.asarray(P, dtype=float)
    if P.shape[-2:] != (4, 4):
        raise ValidationError(field, f"must be a 4x4 matrix, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValidationError(field, "must be finite")
    scale = max(1.0, float(np.max(np.abs(P))))
    asym = np.abs(P - np.swapaxes(P, -1, -2))
    if float(np.max(asym)) > 1e-9 * scale:
        idx = np.unravel_index(int(np.argmax(asym)), P.shape)
        i, j = idx[-2], idx[-1]
        Pm = P[idx[:-2]]
        raise ValidationError(
            field, f"must be symmetric; [{i}][{j}] = {Pm[i, j]:g} but [{j}][{i}] = {Pm[j, i]:g}"
        )
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    lam_min = float(np.min(np.linalg.eigvalsh(P)))
    try:
        np.linalg.cholesky(P)
        ok = lam_min > 1e-12 * float(np.max(np.abs(P)))
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        raise ValidationError(
            field, f"must be positive definite; smallest eigenvalue {lam_min:.6g}"
        )
    return P


def check_uav_state(s: Any, field: str = "uav_state") -> np.ndarray:
    """A (..., 4) finite UAV state ``(x, y, v, theta)`` with speed ``v > 0``."""
    s = np.asarray(s, dtype=float)
    if s.shape[-1:] != (4,):
        raise ValidationError(field, f"must hold 4 numbers (x, y, v, theta), got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValidationError(field, "must be finite")
    if not np.all(s[..., 2] > 0):
        raise ValidationError(
            f"{field}[2]", f"the speed v must be > 0, got {float(np.min(s[..., 2])):g}"
        )
    return s


def check_target_state(m: Any, field: str = "target_mean") -> np.ndarray:
    """A (..., 4) finite target state ``(x, y, vx, vy)``."""
    m = np.asarray(m, dtype=float)
    if m.shape[-1:] != (4,):
        raise ValidationError(field, f"must hold 4 numbers (x, y, vx, vy), got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValidationError(field, "must be finite")
    return m


def validate_scenario(scenario: Scenario) -> Scenario:
    """The rules of :class:`Scenario` (every element of a swept leaf is checked).

    ``uav0`` finite with speed ``> 0``; ``target0``, ``center``, ``omega``
    finite; ``motion`` a non-negative integer; ``P0`` symmetric positive definite.
    Traced leaves (inside ``jit``) are not checked. That ``motion`` names a
    registered motion is checked by :func:`igtrack_jax.validation.validate_scenario`,
    above the registry.
    """
    if not isinstance(scenario, Scenario):
        raise ValidationError("scenario", f"must be a Scenario, got {type(scenario).__name__}")
    if any(isinstance(x, jax.core.Tracer) for x in scenario):
        return scenario
    check_uav_state(scenario.uav0, "uav0")
    check_target_state(scenario.target0, "target0")
    motion = np.asarray(scenario.motion, dtype=float)
    if not np.all((motion >= 0) & (motion == np.round(motion))):
        raise ValidationError(
            "motion", f"must be a motion index (an integer >= 0), got {_show(motion)}"
        )
    for name in ("center", "omega"):
        if not np.all(np.isfinite(np.asarray(getattr(scenario, name), dtype=float))):
            raise ValidationError(name, "must be finite")
    check_covariance_matrix(scenario.P0, "P0")
    return scenario


# --------------------------------------------------------------------------- static configuration


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Static settings of the receding-horizon planner (hashable).

    Attributes:
      iterations: projected-Adam iterations per start.
      learning_rate: initial Adam step on the normalised actions (box = [-1, 1]).
      final_lr_fraction: the cosine schedule decays to ``learning_rate * this``.
      polish: how many of the best Adam results get Newton refinement.
      newton_iterations: projected damped-Newton iterations per polished result;
        ``None`` takes the objective's registered default for the Hessian scheme
        (``ig``: 16 with ``hessian_update = "sr1"``, 6 with ``"none"``; ``kf``: 0).
      dtype: dtype of the search (``"float64"`` or ``"float32"``); the filter,
        the decision among candidates and every reported value stay in the
        input dtype (float64).
      bank_starts: constant bank fractions (of ``bank_max``, zero acceleration)
        used as starts besides the warm start.
      keep: how many starts run the whole Adam schedule; the others stop after
        ``screen_iterations`` (successive halving: every start runs the screen,
        the ``keep`` best by their best loss so far go on). ``None``: all starts.
      screen_iterations: Adam iterations of the screen (of the same schedule).
      hessian_every: the Newton polish computes the exact Hessian on every
        ``hessian_every``-th iteration.
      hessian_update: the Hessian model between exact ones (``HESSIAN_UPDATES``):
        ``"sr1"`` updates it with the secant pair of every trial step
        (symmetric rank one), ``"none"`` reuses it unchanged (chord steps).

    The defaults are the fast planner (14 Adam iterations, one full search,
    float32 search, one exact Hessian and SR1 updates in a 16-iteration ``ig``
    Newton polish);
    ``PlannerConfig.preset("v0.1")`` is the earlier planner (20 iterations, every
    start searched fully in float64, exact Hessian every Newton step).
    """

    iterations: int = 14
    learning_rate: float = 0.3
    final_lr_fraction: float = 0.02
    polish: int = 1
    newton_iterations: int | None = None
    dtype: str = "float32"
    bank_starts: tuple = (0.0, 1.0, -1.0)
    keep: int | None = 1
    screen_iterations: int = 5
    hessian_every: int = 16
    hessian_update: str = "sr1"

    def __post_init__(self):
        # keep the dataclass hashable (it is part of a static jit argument)
        object.__setattr__(self, "bank_starts", tuple(float(b) for b in self.bank_starts))
        validate_planner_config(self)

    @classmethod
    def preset(cls, name: str, field: str = "preset") -> "PlannerConfig":
        """Named settings: ``"default"`` (``PlannerConfig()``) or ``"v0.1"`` (the
        planner of release 0.1: every start runs all 20 Adam iterations in
        float64, the Hessian is recomputed on every Newton iteration; about 2.5-2.9x
        slower, and within 1% of the SLSQP reference as often as the default on
        closed-loop decision problems, docs/performance.md).

        Raises:
          ValidationError: naming ``field`` for an unknown name.
        """
        if not isinstance(name, str) or name not in PLANNER_PRESETS:
            raise ValidationError(
                field,
                f"unknown planner preset {_show(name)}; expected one of {list(PLANNER_PRESETS)}",
            )
        return cls(**PLANNER_PRESETS[name])

    @property
    def preset_name(self) -> str | None:
        """The name of the preset these settings equal, or ``None`` (changed settings)."""
        return next((name for name in PLANNER_PRESETS if PlannerConfig.preset(name) == self), None)

    def replace(self, **changes) -> "PlannerConfig":
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def starts(self) -> int:
        """Number of starts: the warm start plus one per bank fraction."""
        return 1 + len(self.bank_starts)

    def to_dict(self) -> dict:
        """Plain ``{name: value}`` (for summaries); ``bank_starts`` as a list."""
        d = dataclasses.asdict(self)
        d["bank_starts"] = list(self.bank_starts)
        return d


#: The named :meth:`PlannerConfig.preset` settings (changes from the field defaults).
PLANNER_PRESETS: dict[str, dict] = {
    "default": {},
    "v0.1": dict(
        iterations=20,
        learning_rate=0.3,
        final_lr_fraction=0.02,
        polish=1,
        newton_iterations=None,
        dtype="float64",
        bank_starts=(0.0, 1.0, -1.0),
        keep=None,
        screen_iterations=0,
        hessian_every=1,
        hessian_update="none",
    ),
}


@dataclasses.dataclass(frozen=True)
class Config:
    """Static configuration: values that fix shapes or control flow (hashable).

    Attributes:
      objective: a registered objective name (``"ig"``, ``"kf"``, ...; see
        :func:`igtrack_jax.objectives.get_objective`).
      filter: a registered filter name (``"cmkf"``, ...; see
        :func:`igtrack_jax.kalman.get_filter`).
      max_horizon: static horizon length of the plan arrays; the actual horizon
        is a traced integer ``<= max_horizon`` (a mask hides the rest).
      trials: Monte Carlo trials ``N``.
      steps: closed-loop steps ``K``.
      planner: the planner's settings (:class:`PlannerConfig`).

    Raises:
      ValidationError: at construction, naming the field (``trials``,
        ``max_horizon``, ``planner.iterations``, ...). Whether ``objective``
        and ``filter`` are registered is checked by :func:`validate_config`,
        which the public entry points call.
    """

    objective: str = "ig"
    filter: str = "cmkf"
    max_horizon: int = PAPER_HORIZON
    trials: int = PAPER_TRIALS
    steps: int = PAPER_STEPS
    planner: PlannerConfig = PlannerConfig()

    def __post_init__(self):
        check_int(self.max_horizon, "max_horizon", 1, MAX_HORIZON)
        check_int(self.trials, "trials", 1)
        check_int(self.steps, "steps", 1)
        if not isinstance(self.planner, PlannerConfig):
            raise ValidationError("planner", f"must be a PlannerConfig, got {self.planner!r}")
        for name in ("objective", "filter"):
            if not isinstance(getattr(self, name), str):
                raise ValidationError(name, f"must be a name (str), got {getattr(self, name)!r}")

    def replace(self, **changes) -> "Config":
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)


def __getattr__(name: str):
    # ``params.validate_config`` moved above the registries (igtrack_jax.validation);
    # a module-level __getattr__ keeps the old import path for one release without an
    # import cycle (the one function-local import of this module, by necessity).
    if name == "validate_config":
        from igtrack_jax.validation import validate_config

        return validate_config
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
