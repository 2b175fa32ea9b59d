"""Parsing and validation of user input: plan problems (JSON), run configs (TOML), flags.

Everything a user can type goes through this module before any computation starts:
it turns text (JSON, TOML, flags) into values, checking names, types and list
syntax. The domain rules themselves (positive sigmas, ``v_min < v_max``, a
positive-definite covariance, the horizon's range, the planner's settings) live
next to the types in :mod:`igtrack_jax.params` and are applied from here, once.
Every rejection is one :class:`ConfigError` (the core's ``ValidationError``)
whose text is ``"<field>: <message>"``, the field written as a path into the
input (``params.sigma_r``, ``problems[2].target_cov``, ``planner.iterations``)
or, for a file that cannot be read or parsed, the file's name. The command line
prints that text as its one-line error and exits with status 2.

Accepted input (``docs/formats.md``):

* ``params``: only :class:`~igtrack_jax.params.Params` field names; each value a
  real number (not ``null``, a boolean or a string), checked by
  :func:`~igtrack_jax.params.validate_params` after merging with the group's values.
* ``objective`` a registered objective; ``group`` in
  :data:`~igtrack_jax.scenarios.GROUPS`.
* ``horizon`` an integer in ``[1, MAX_HORIZON]``; ``trials, steps >= 1``;
  ``seed`` an integer in ``[0, 2^63 - 1]``.
* plan problems: ``uav_state`` 4 finite numbers with speed ``> 0``; ``target_mean``
  4 finite numbers; ``target_cov`` 4x4, finite, symmetric and positive definite;
  optional ``params`` (overrides of group I) and ``warm_start`` (horizon x 2).
* run configs (TOML): keys ``group, objective, horizon, trials, steps, seed``, a
  ``[params]`` table of Params overrides and a ``[planner]`` table
  (``iterations, learning_rate``); unknown keys are rejected by name.

The precedence of a run is defaults < TOML file < command-line flags
(:func:`resolve_run`).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from igtrack_jax.errors import check_distinct
from igtrack_jax.kalman import FILTERS
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.objective_family import MixWeights, register_mix, validate_weights
from igtrack_jax.association import ASSOCIATIONS
from igtrack_jax.mt_objectives import MULTI_OBJECTIVES
from igtrack_jax.params import (
    MAX_HORIZON,
    MAX_SEED,
    PAPER_SEED,
    PARAM_FIELDS,
    Config,
    Params,
    PlannerConfig,
    Scenario,
    ValidationError,
    check_covariance_matrix,
    check_horizon,
    check_int,
    check_number,
    check_seed,
    validate_params,
)
from igtrack_jax.params import _show
from igtrack_jax.engine import PlanProblem
from igtrack_jax.trajectory import floats_per_step
from igtrack_jax.motions import MOTIONS
from igtrack_jax.scenarios import GROUPS, group_params, group_scenario

__all__ = [
    "ConfigError",
    "MAX_HORIZON",
    "MULTI_DEFAULTS",
    "MAX_SEED",
    "RUN_DEFAULTS",
    "PlanProblem",
    "RunSettings",
    "check_association",
    "check_filter",
    "check_group",
    "check_horizon",
    "check_int",
    "check_memory",
    "check_number",
    "check_objective",
    "check_params",
    "check_planner_preset",
    "check_seed",
    "load_run_toml",
    "packaged_config_path",
    "parse_coordinator",
    "parse_grid_spec",
    "parse_grid_specs",
    "parse_group_list",
    "parse_horizon_list",
    "parse_int_text",
    "parse_name_list",
    "parse_plan_input",
    "parse_plan_problem",
    "parse_run_toml",
    "read_text",
    "resolve_params",
    "resolve_distributed",
    "resolve_run",
]

#: Defaults of ``igtrack run``: group I and the defaults of :class:`Config`.
RUN_DEFAULTS: dict[str, Any] = dict(
    group="I",
    objective=Config().objective,
    horizon=Config().max_horizon,
    trials=Config().trials,
    steps=Config().steps,
    seed=PAPER_SEED,
    filter=Config().filter,
    motion=None,
)
#: Defaults of the multi-target settings of ``igtrack run`` (one target, every
#: target detected, no clutter, ``gnn``: the single-target run).
MULTI_DEFAULTS: dict[str, Any] = dict(targets=1, pd=1.0, clutter_rate=0.0, association="gnn")
RUN_DEFAULTS.update(MULTI_DEFAULTS)
RUN_KEYS = tuple(RUN_DEFAULTS) + ("params", "planner")
PLANNER_KEYS = ("preset", "iterations", "learning_rate")

PROBLEM_KEYS = (
    "objective",
    "horizon",
    "uav_state",
    "target_mean",
    "target_cov",
    "params",
    "warm_start",
)
PROBLEM_REQUIRED = ("objective", "horizon", "uav_state", "target_mean", "target_cov")


#: Invalid user input; the core's :class:`~igtrack_jax.params.ValidationError`
#: (``str(err) == f"{field}: {message}"``), so a rule broken in the core and a
#: value that is not even a number read the same way.
ConfigError = ValidationError


def nearest_name(name: str, choices) -> str | None:
    """The valid name closest to a misspelt one (``difflib``), or ``None`` if none is close."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=0.6)
    return close[0] if close else None


def _unknown_keys_error(unknown: list[tuple[str, str, Any]], where: str) -> ConfigError:
    """One error naming every unknown key at once, each with its nearest valid name.

    ``unknown`` holds ``(field, key, valid names)``; the error's field is the unknown
    fields joined by ``", "`` (the one field when there is only one).
    """
    parts = []
    for field, key, choices in unknown:
        near = nearest_name(key, choices)
        hint = (
            f"did you mean {_join(field.rpartition('.')[0], near)!r}?" if near else "no close match"
        )
        parts.append(f"{field!r} ({hint})")
    fields = ", ".join(field for field, _, _ in unknown)
    noun = "key" if len(unknown) == 1 else f"{len(unknown)} keys"
    return ConfigError(fields, f"unknown {noun} in {where}: {', '.join(parts)}")


def _join(prefix: str, name: str) -> str:
    """Field path ``prefix.name`` (``name`` alone for an empty prefix)."""
    return f"{prefix}.{name}" if prefix else name


# --------------------------------------------------------------------------- scalars


def parse_int_text(
    text: str, field: str, *, minimum: int | None = None, maximum: int | None = None
) -> int:
    """An integer typed on the command line (decimal), range-checked as :func:`check_int`."""
    try:
        value = int(text.strip(), 10)
    except (ValueError, AttributeError):
        raise ConfigError(field, f"must be an integer, got {text!r}") from None
    return check_int(value, field, minimum=minimum, maximum=maximum)


def _check_name(value: Any, field: str, choices, kind: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(field, f"must be a string naming the {kind}, got {_show(value)}")
    if value not in choices:
        raise ConfigError(field, f"unknown {kind} {value!r}; expected one of {sorted(choices)}")
    return value


def check_objective(value: Any, field: str = "objective") -> str:
    """A name in :data:`~igtrack_jax.objectives.OBJECTIVES` (``"ig"``, ``"kf"``), or
    ``"mix:W_INFO,W_TRACE,DISCOUNT"``: the ``mix`` family with these weights, registered
    under that name (:func:`check_mix_weights_name`)."""
    if isinstance(value, str) and value.startswith(MIX_PREFIX):
        return check_mix_weights_name(value, field)
    return _check_name(value, field, OBJECTIVES, "objective")


#: The prefix of an objective name that carries ``mix`` weights (``mix:0,0.96,1``).
MIX_PREFIX = "mix:"


def check_mix_weights_name(value: str, field: str = "objective") -> str:
    """``"mix:W_INFO,W_TRACE,DISCOUNT"`` (e.g. learned by ``igtrack design``): the
    weights checked (:func:`igtrack_jax.objective_family.validate_weights`) and the
    name registered with them (:func:`~igtrack_jax.objective_family.register_mix`)."""
    parts = value[len(MIX_PREFIX) :].split(",")
    if len(parts) != 3:
        raise ConfigError(field, f"expected mix:W_INFO,W_TRACE,DISCOUNT, got {value!r}")
    w = validate_weights(
        MixWeights(*(parse_float_text(x, field) for x in parts)), f"{field}.weights"
    )
    return register_mix(value, w)


def check_run_objective(value: Any, field: str = "objective") -> str:
    """A single-target or a multi-target objective's name
    (:data:`~igtrack_jax.objectives.OBJECTIVES` or
    :data:`~igtrack_jax.mt_objectives.MULTI_OBJECTIVES`); :func:`resolve_run` checks
    that it exists for the kind of run that was asked for."""
    if isinstance(value, str) and value.startswith(MIX_PREFIX):
        return check_mix_weights_name(value, field)
    return _check_name(value, field, set(OBJECTIVES) | set(MULTI_OBJECTIVES), "objective")


def check_association(value: Any, field: str = "association") -> str:
    """A name in :data:`~igtrack_jax.association.ASSOCIATIONS` (``"gnn"``, ``"jpda"``)."""
    return _check_name(value, field, ASSOCIATIONS, "association")


def check_pd(value: Any, field: str = "pd") -> float:
    """A detection probability in ``(0, 1]``."""
    x = check_number(value, field)
    if not 0.0 < x <= 1.0:
        raise ConfigError(field, f"must be in (0, 1], got {_show(value)}")
    return x


def check_clutter_rate(value: Any, field: str = "clutter_rate") -> float:
    """A mean number of false alarms per scan, ``>= 0``."""
    x = check_number(value, field)
    if not x >= 0.0:
        raise ConfigError(field, f"must be >= 0, got {_show(value)}")
    return x


def parse_float_text(text: str, field: str) -> float:
    """A number typed on the command line, as a float (finite); ConfigError naming ``field``."""
    try:
        value = float(text.strip())
    except (ValueError, AttributeError):
        raise ConfigError(field, f"must be a number, got {text!r}") from None
    return check_number(value, field)


def check_planner_preset(value: Any, field: str = "planner") -> str:
    """A planner preset name (``PlannerConfig.preset``), else ``ConfigError`` naming ``field``."""
    PlannerConfig.preset(value, field)
    return value


def check_filter(value: Any, field: str = "filter") -> str:
    """A name in :data:`~igtrack_jax.kalman.FILTERS` (``"cmkf"``, ...)."""
    return _check_name(value, field, FILTERS, "filter")


def check_motion(value: Any, field: str = "motion") -> str:
    """A name in :data:`~igtrack_jax.motions.MOTIONS` (``"rectilinear"``, ...)."""
    return _check_name(value, field, MOTIONS, "motion")


def check_group(value: Any, field: str = "group") -> str:
    """A name in :data:`~igtrack_jax.scenarios.GROUPS` (``"I"`` .. ``"IV"``)."""
    return _check_name(value, field, GROUPS, "group")


def _split_list(text: str, field: str) -> list[str]:
    if not isinstance(text, str):
        raise ConfigError(field, f"must be a comma-separated list, got {_show(text)}")
    items = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in items):
        raise ConfigError(
            field, f"must be a non-empty comma-separated list without empty items, got {text!r}"
        )
    return items


def parse_horizon_list(text: str, field: str = "horizons") -> list[int]:
    """``"1,2,5"`` -> ``[1, 2, 5]``: distinct integers in ``[1, MAX_HORIZON]``, order kept."""

    def one(item: str) -> int:
        try:
            h = int(item, 10)
        except ValueError:
            raise ConfigError(field, f"{item!r} is not an integer (in {text!r})") from None
        if not 1 <= h <= MAX_HORIZON:
            raise ConfigError(field, f"{h} is outside [1, {MAX_HORIZON}] (in {text!r})")
        return h

    return check_distinct(_split_list(text, field), field, one, within=text)


def parse_group_list(text: str, field: str = "groups") -> list[str]:
    """``"I,III"`` -> ``["I", "III"]``: distinct group names, order kept."""

    def one(item: str) -> str:
        if item not in GROUPS:
            raise ConfigError(
                field, f"unknown group {item!r}; expected names from {sorted(GROUPS)} (in {text!r})"
            )
        return item

    return check_distinct(_split_list(text, field), field, one, within=text)


# --------------------------------------------------------------------------- params


def check_params(
    overrides: Any, *, base: Params | None = None, field: str = "params", pairs: bool = True
) -> dict[str, float]:
    """Validate a mapping of :class:`Params` overrides; returns them as floats.

    Here: known names and real, finite numbers (text -> values). The domain rules
    (signs, ``bank_max < pi/2``, ``v_min < v_max``) are the core's
    :func:`~igtrack_jax.params.validate_params`, applied to ``base`` with the
    overrides.

    Args:
      overrides: ``{name: number}`` (a JSON object or TOML table).
      base: the parameters the overrides apply to; group I if omitted.
      field: path prefix for error fields (``problems[0].params``).
      pairs: also check the rules between fields (``v_min < v_max``).

    Raises:
      ConfigError: naming ``<field>.<name>``.
    """
    if not isinstance(overrides, Mapping):
        raise ConfigError(field, f"must be an object/table of parameters, got {_show(overrides)}")
    out: dict[str, float] = {}
    for name, value in overrides.items():
        path = _join(field, str(name))
        if name not in PARAM_FIELDS:
            near = nearest_name(name, PARAM_FIELDS)
            hint = f"did you mean {_join(field, near)!r}? " if near else ""
            raise ConfigError(
                path, f"unknown parameter; {hint}expected one of {list(PARAM_FIELDS)}"
            )
        out[name] = check_number(value, path)
    base = group_params("I") if base is None else base
    merged = base._replace(**{k: np.float64(v) for k, v in out.items()})
    try:
        validate_params(merged, pairs=pairs)
    except ValidationError as err:
        # a bad pair is named by the bound that was set
        if err.field == "v_max" and "v_min" in out:
            err = ValidationError(
                "v_min", f"must be < v_max ({float(merged.v_max):g}), got {out['v_min']:g}"
            )
        raise err.within(field) from None
    return out


def resolve_params(overrides: Any = None, *, group: str = "I", field: str = "params") -> Params:
    """:class:`Params` of ``group`` with validated ``overrides`` (float64 scalar leaves)."""
    base = group_params(check_group(group))
    values = check_params({} if overrides is None else overrides, base=base, field=field)
    return group_params(group, **values)


def params_dict(params: Params) -> dict[str, float]:
    """``{name: float}`` of a :class:`Params` (for summaries)."""
    return {k: float(v) for k, v in params._asdict().items()}


# --------------------------------------------------------------------------- files


#: Largest input file (plan JSON, run TOML, standard input) read, in bytes.
MAX_INPUT_BYTES = 16 * 2**20


def read_text(path: str | Path, field: str | None = None, *, limit: int = MAX_INPUT_BYTES) -> str:
    """The UTF-8 text of a file (``"-"`` reads standard input), at most ``limit`` bytes.

    Raises:
      ConfigError: naming the file (``<stdin>`` for ``"-"``) if it is missing, a
        directory, unreadable, larger than ``limit`` or not UTF-8.
    """
    import sys

    name = field or ("<stdin>" if str(path) == "-" else str(path))
    try:
        if str(path) == "-":
            stream = getattr(sys.stdin, "buffer", sys.stdin)
            data = stream.read(limit + 1)
        else:
            with open(path, "rb") as fh:
                data = fh.read(limit + 1)
    except FileNotFoundError:
        raise ConfigError(name, "no such file") from None
    except IsADirectoryError:
        raise ConfigError(name, "is a directory, expected a file") from None
    except OSError as e:
        raise ConfigError(name, f"cannot read: {e.strerror or e}") from None
    if len(data) > limit:
        raise ConfigError(name, f"is larger than the input limit of {limit} bytes")
    if isinstance(data, str):  # a text stream without a buffer (tests)
        return data
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(name, f"not UTF-8 text ({e.reason} at byte {e.start})") from None


def _source_name(source: str | Path) -> str:
    return "<stdin>" if str(source) == "-" else str(source)


# --------------------------------------------------------------------------- plan problems


def _check_vector(value: Any, field: str, n: int) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ConfigError(field, f"must be a list of {n} numbers, got {_show(value)}")
    return np.array([check_number(v, f"{field}[{i}]") for i, v in enumerate(value)])


def _check_matrix(value: Any, field: str, rows: int, cols: int) -> np.ndarray:
    shape_msg = f"must be a {rows}x{cols} array (a list of {rows} lists of {cols} numbers)"
    if not isinstance(value, (list, tuple)) or len(value) != rows:
        raise ConfigError(field, f"{shape_msg}, got {_show(value)}")
    out = np.empty((rows, cols))
    for i, row in enumerate(value):
        if not isinstance(row, (list, tuple)) or len(row) != cols:
            raise ConfigError(f"{field}[{i}]", f"{shape_msg}; this row is {_show(row)}")
        for j, v in enumerate(row):
            out[i, j] = check_number(v, f"{field}[{i}][{j}]")
    return out


def check_covariance(value: Any, field: str = "target_cov") -> np.ndarray:
    """A 4x4 list of lists of numbers that is a covariance
    (:func:`~igtrack_jax.params.check_covariance_matrix`); returns it symmetrised."""
    return check_covariance_matrix(_check_matrix(value, field, 4, 4), field)


def parse_plan_problem(obj: Any, prefix: str = "") -> PlanProblem:
    """Validate one problem object; error fields are ``<prefix>.<key>`` paths."""
    where = prefix or "problem"
    if not isinstance(obj, Mapping):
        raise ConfigError(where, f"must be an object, got {_show(obj)}")
    for key in obj:
        if key not in PROBLEM_KEYS:
            raise ConfigError(
                _join(prefix, str(key)), f"unknown field; expected some of {list(PROBLEM_KEYS)}"
            )
    for key in PROBLEM_REQUIRED:
        if key not in obj:
            raise ConfigError(_join(prefix, key), "is required")
    objective = check_objective(obj["objective"], _join(prefix, "objective"))
    horizon = check_horizon(obj["horizon"], _join(prefix, "horizon"))
    uav = _check_vector(obj["uav_state"], _join(prefix, "uav_state"), 4)
    if not uav[2] > 0:
        raise ConfigError(
            _join(prefix, "uav_state") + "[2]", f"the speed v must be > 0, got {uav[2]:g}"
        )
    mean = _check_vector(obj["target_mean"], _join(prefix, "target_mean"), 4)
    cov = check_covariance(obj["target_cov"], _join(prefix, "target_cov"))
    params = resolve_params(obj.get("params", {}), group="I", field=_join(prefix, "params"))
    warm = None
    if obj.get("warm_start") is not None:
        warm = _check_matrix(obj["warm_start"], _join(prefix, "warm_start"), horizon, 2)
    return PlanProblem(objective, horizon, uav, mean, cov, params, warm)


class _DuplicateKey(ValueError):
    pass


def _no_duplicate_keys(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def parse_plan_input(text: str, source: str | Path = "-") -> list[PlanProblem]:
    """Parse ``igtrack plan`` input: one problem, or ``{"problems": [...]}``.

    Args:
      text: the JSON text.
      source: its file name (``"-"`` for stdin), named in a JSON syntax error.

    Returns:
      The problems, in input order.
    """
    name = _source_name(source)
    try:
        obj = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as e:
        raise ConfigError(
            name, f"invalid JSON: {e.msg} at line {e.lineno} column {e.colno}"
        ) from None
    except _DuplicateKey as e:
        raise ConfigError(
            name, f"invalid JSON: key {e.args[0]!r} appears twice in one object"
        ) from None
    except RecursionError:
        raise ConfigError(name, "invalid JSON: nested too deeply") from None
    except ValueError as e:  # e.g. an integer with more digits than Python converts
        raise ConfigError(name, f"invalid JSON: {' '.join(str(e).split())[:120]}") from None
    if not isinstance(obj, dict):
        raise ConfigError(
            name,
            f"must hold a JSON object (one problem or "
            f'{{"problems": [...]}}), got {type(obj).__name__}',
        )
    if "problems" not in obj:
        return [parse_plan_problem(obj, "")]
    extra = [k for k in obj if k != "problems"]
    if extra:
        raise ConfigError(str(extra[0]), 'unknown field beside "problems"')
    problems = obj["problems"]
    if not isinstance(problems, list) or not problems:
        raise ConfigError(
            "problems", f"must be a non-empty list of problems, got {_show(problems)}"
        )
    return [parse_plan_problem(p, f"problems[{i}]") for i, p in enumerate(problems)]


# --------------------------------------------------------------------------- run configs


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """A resolved, validated ``igtrack run`` configuration.

    Attributes:
      group, objective, horizon, trials, steps, seed, filter: as on the command line.
      motion: the target motion replacing the group's (a registered name), or
        ``None``: the group's own.
      params: validated Params overrides on top of the group's values.
      planner_preset: the planner's named settings (``PlannerConfig.preset``).
      iterations, learning_rate: planner settings (projected-Adam iterations
        per start and initial step); ``None`` keeps the preset's.
      targets, pd, clutter_rate, association: the multi-target settings (``K``
        targets in the group's default layout, detection probability, mean false
        alarms per scan, data association). With their defaults (1, 1, 0, ``gnn``)
        the run is the single-target one (:attr:`multitarget` is False).
    """

    group: str
    objective: str
    horizon: int
    trials: int
    steps: int
    seed: int
    filter: str = Config().filter
    motion: str | None = None
    params: Mapping[str, float] = dataclasses.field(default_factory=dict)
    planner_preset: str = "default"
    iterations: int | None = None
    learning_rate: float | None = None
    targets: int = MULTI_DEFAULTS["targets"]
    pd: float = MULTI_DEFAULTS["pd"]
    clutter_rate: float = MULTI_DEFAULTS["clutter_rate"]
    association: str = MULTI_DEFAULTS["association"]

    @property
    def multitarget(self) -> bool:
        """Whether the run goes through the multi-target loop: several targets, missed
        detections (``pd < 1``) or clutter (``clutter_rate > 0``)."""
        return self.targets > 1 or self.pd < 1.0 or self.clutter_rate > 0.0

    def multi_scenario(self):
        """The group's default layout of ``targets`` targets
        (:func:`igtrack_jax.targets.group_layout`)."""
        from igtrack_jax.targets import group_layout

        return group_layout(self.group, self.targets, self.motion)

    def sensor(self):
        """The :class:`~igtrack_jax.clutter.Sensor` (``pd``, ``clutter_rate``, the
        default surveillance radius)."""
        from igtrack_jax.clutter import as_sensor

        return as_sensor(pd=self.pd, clutter_rate=self.clutter_rate)

    def multi_config(self):
        """The static :class:`~igtrack_jax.multitarget.MultiConfig`."""
        from igtrack_jax.multitarget import MultiConfig

        return MultiConfig(
            objective=self.objective,
            association=self.association,
            filter=self.filter,
            max_horizon=self.horizon,
            trials=self.trials,
            steps=self.steps,
            planner=self.config().planner,
        )

    def step_floats(self) -> int:
        """Numbers per trial and step of the run's record (for :func:`check_memory`)."""
        if not self.multitarget:
            return STEP_FLOATS
        from igtrack_jax.multitarget import floats_per_step as multi_floats

        return multi_floats(self.targets, self.multi_config().max_clutter)

    def model_params(self) -> Params:
        """The group's :class:`Params` with the overrides."""
        return group_params(self.group, **dict(self.params))

    def scenario(self) -> Scenario:
        """The group's :class:`Scenario`, with ``motion`` if one was given."""
        return group_scenario(self.group, self.motion)

    @property
    def motion_name(self) -> str:
        """The target motion that runs: ``motion``, or the group's own."""
        return self.motion or GROUPS[self.group].motion

    def config(self) -> Config:
        """The static :class:`Config` (``max_horizon = horizon``); for a multi-target
        run see :meth:`multi_config`."""
        return Config(
            objective=self.objective if self.objective in OBJECTIVES else Config().objective,
            filter=self.filter,
            max_horizon=self.horizon,
            trials=self.trials,
            steps=self.steps,
            planner=_run_planner(
                self.planner_preset, iterations=self.iterations, learning_rate=self.learning_rate
            ),
        )

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration for ``summary.json`` (full params, planner; a
        multi-target run adds ``targets``, ``pd``, ``clutter_rate``, ``clutter_radius``,
        ``max_clutter``, ``association``, ``gate_probability``, ``ospa_cutoff`` and
        ``ospa_order``)."""
        cfg = self.config()
        out = dict(
            group=self.group,
            motion=self.motion_name,
            objective=self.objective,
            horizon=self.horizon,
            trials=self.trials,
            steps=self.steps,
            seed=self.seed,
            params=params_dict(self.model_params()),
            planner={"preset": cfg.planner.preset_name, **cfg.planner.to_dict()},
            filter=cfg.filter,
        )
        if self.multitarget:
            mc = self.multi_config()
            out.update(
                targets=self.targets,
                pd=self.pd,
                clutter_rate=self.clutter_rate,
                clutter_radius=float(self.sensor().clutter_radius),
                max_clutter=mc.max_clutter,
                association=self.association,
                gate_probability=mc.gate_probability,
                ospa_cutoff=mc.ospa_cutoff,
                ospa_order=mc.ospa_order,
            )
        return out


def _check_run_value(key: str, value: Any, field: str) -> Any:
    if key == "group":
        return check_group(value, field)
    if key == "objective":
        return check_run_objective(value, field)
    if key == "targets":
        return check_int(value, field, minimum=1)
    if key == "pd":
        return check_pd(value, field)
    if key == "clutter_rate":
        return check_clutter_rate(value, field)
    if key == "association":
        return check_association(value, field)
    if key == "horizon":
        return check_horizon(value, field)
    if key in ("trials", "steps"):
        return check_int(value, field, minimum=1)
    if key == "seed":
        return check_seed(value, field)
    if key == "filter":
        return check_filter(value, field)
    if key == "motion":
        return None if value is None else check_motion(value, field)
    raise AssertionError(key)


def _run_planner(planner_preset: str = "default", **changes) -> PlannerConfig:
    """The preset's :class:`PlannerConfig` with the run config's changes
    (``iterations``, ``learning_rate``; ``None`` keeps the preset's value)."""
    changes = {k: v for k, v in changes.items() if v is not None}
    return PlannerConfig.preset(planner_preset).replace(**changes)


def parse_run_toml(text: str, source: str | Path = "<config>") -> dict[str, Any]:
    """Parse and validate a run config (TOML); returns only the keys it sets.

    ``params`` values are checked one by one here; the merged ``v_min < v_max``
    check waits for :func:`resolve_run`, which knows the final group.
    """
    name = _source_name(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(name, f"invalid TOML: {e}") from None
    except RecursionError:
        raise ConfigError(name, "invalid TOML: nested too deeply") from None
    except ValueError as e:  # e.g. an integer with more digits than Python converts
        raise ConfigError(name, f"invalid TOML: {' '.join(str(e).split())[:120]}") from None
    unknown = [(str(k), str(k), RUN_KEYS) for k in data if k not in RUN_KEYS]
    for table, valid in (("params", PARAM_FIELDS), ("planner", PLANNER_KEYS)):
        if isinstance(data.get(table), dict):
            unknown += [(f"{table}.{k}", str(k), valid) for k in data[table] if k not in valid]
    if unknown:  # every unknown key at once, before any value is checked
        raise _unknown_keys_error(unknown, name)
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key == "params":
            if not isinstance(value, dict):
                raise ConfigError("params", f"must be a table ([params]), got {_show(value)}")
            # Each field now; the pair v_min < v_max when the file sets both (else
            # resolve_run checks it against the final group's values).
            check_params(value, field="params", pairs={"v_min", "v_max"} <= set(value))
            out["params"] = {k: float(v) for k, v in value.items()}
        elif key == "planner":
            if not isinstance(value, dict):
                raise ConfigError("planner", f"must be a table ([planner]), got {_show(value)}")
            planner = {}
            for pk, pv in value.items():
                field = f"planner.{pk}"
                if pk == "preset":
                    planner["planner_preset"] = check_planner_preset(pv, field)
                elif pk == "iterations":
                    planner[pk] = check_int(pv, field)
                elif pk == "learning_rate":
                    planner[pk] = check_number(pv, field)
                else:  # pragma: no cover - unknown keys are reported above
                    raise _unknown_keys_error([(field, pk, PLANNER_KEYS)], name)
            try:  # the planner's rules (PlannerConfig's own)
                _run_planner(**planner)
            except ValidationError as err:
                raise ConfigError(err.field, err.message) from None
            out["planner"] = planner
        else:
            out[key] = _check_run_value(key, value, key)
    return out


def packaged_configs() -> dict[str, Path]:
    """The packaged run configs by name: ``{"group_I": path, ...}``."""
    return {f"group_{g}": packaged_config_path(g) for g in GROUPS}


def resolve_config_path(name: str | Path) -> Path:
    """A ``--config`` value as a path: an existing file, or a packaged config's name
    (``group_III``, ``group_III.toml`` or just ``III``) when no such file exists."""
    path = Path(name)
    if path.exists():
        return path
    stem = path.name[:-5] if path.name.endswith(".toml") else path.name
    packaged = packaged_configs()
    for key in (stem, f"group_{stem}"):
        if str(path.parent) == "." and key in packaged:
            return packaged[key]
    return path


def load_run_toml(path: str | Path) -> dict[str, Any]:
    """Read and validate a run config file (see :func:`parse_run_toml`); a packaged
    config may be named instead of a path (:func:`resolve_config_path`).

    Raises:
      ConfigError: naming ``path``; when it is neither a file nor a packaged config's
        name, the message lists the packaged names (and the nearest one).
    """
    resolved = resolve_config_path(path)
    if not resolved.exists() and not resolved.is_symlink():
        names = list(packaged_configs())
        near = nearest_name(Path(path).name.removesuffix(".toml"), names)
        hint = f"did you mean {near!r}? " if near else ""
        raise ConfigError(
            str(path),
            f"no such file, and not a packaged config; {hint}"
            f"packaged configs: {', '.join(names)} (`igtrack configs` lists them)",
        )
    return parse_run_toml(read_text(resolved, str(path)), path)


def resolve_run(
    file_values: Mapping[str, Any] | None = None, flag_values: Mapping[str, Any] | None = None
) -> RunSettings:
    """Defaults < config file < flags, validated.

    Args:
      file_values: output of :func:`parse_run_toml` (or ``None``).
      flag_values: ``{key: value}`` of the flags given (``None`` values ignored);
        keys among ``group, objective, horizon, trials, steps, seed, filter`` and
        ``planner`` (a preset name; the file's ``iterations`` and
        ``learning_rate``, if any, still apply on top of it).
    """
    values = dict(RUN_DEFAULTS)
    file_values = dict(file_values or {})
    flag_values = dict(flag_values or {})
    overrides = file_values.pop("params", {})
    planner = dict(file_values.pop("planner", {}))
    preset = flag_values.pop("planner", None)
    if preset is not None:
        planner["planner_preset"] = check_planner_preset(preset, "planner")
    values.update(file_values)
    for key, value in flag_values.items():
        if value is not None:
            if key not in RUN_DEFAULTS:
                raise ConfigError(key, "unknown setting")
            values[key] = value
    checked = {k: _check_run_value(k, v, k) for k, v in values.items()}
    params = check_params(overrides, base=group_params(checked["group"]), field="params")
    settings = RunSettings(**checked, params=params, **planner)
    _check_run_kind(settings)
    return settings


def _check_run_kind(settings: RunSettings) -> None:
    """The objective exists for the kind of run asked for (single- or multi-target),
    and a multi-target run's settings hold together (the association's target limit)."""
    name = settings.objective
    if settings.multitarget:
        from igtrack_jax.multitarget import validate_multi_config

        if name not in MULTI_OBJECTIVES:
            raise ConfigError(
                "objective",
                f"{name!r} is a single-target objective; with several targets, pd < 1 or "
                f"clutter choose one of {sorted(MULTI_OBJECTIVES)}",
            )
        validate_multi_config(settings.multi_config(), settings.targets)
    elif name not in OBJECTIVES:
        raise ConfigError(
            "objective",
            f"{name!r} is a multi-target objective; it needs targets > 1, pd < 1 or "
            f"clutter_rate > 0 (single-target objectives: {sorted(OBJECTIVES)})",
        )


def packaged_config_path(group: str) -> Path:
    """Path of the packaged run config of a group (``igtrack_jax/data/group_<G>.toml``)."""
    check_group(group)
    return Path(str(resources.files("igtrack_jax") / "data" / f"group_{group}.toml"))


def check_out_dir(out_dir, field: str = "out", *, create: bool = True):
    """Validate an output directory (and create it with its parents if ``create``).

    Raises :class:`ConfigError` naming ``field`` if it is missing or empty, exists as
    something other than a directory, or cannot be created. Returns a ``Path``.
    """
    from pathlib import Path

    if out_dir is None or (isinstance(out_dir, str) and not out_dir.strip()):
        raise ConfigError(field, "an output directory is required")
    path = Path(out_dir)
    if path.exists() and not path.is_dir():
        raise ConfigError(field, f"{str(path)!r} exists and is not a directory")
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(
                field, f"cannot create directory {str(path)!r}: {err.strerror or err}"
            ) from None
        # permission bits do not stop root, and a read-only file system shows no
        # bits at all: try to create (and at once remove) a file there
        import tempfile

        try:
            with tempfile.TemporaryFile(dir=path):
                pass
        except OSError as err:
            raise ConfigError(
                field, f"cannot write in {str(path)!r}: {err.strerror or err}"
            ) from None
    return path


# --------------------------------------------------------------------------- grid sweeps, scaling


#: The multi-target settings, swept by ``igtrack multitarget`` (name -> its flag).
MULTI_SWEEP_FLAGS = {
    "targets": "--targets",
    "pd": "--pd",
    "clutter_rate": "--clutter-rate",
    "association": "--associations",
}


def parse_grid_spec(text: str, field: str = "grid") -> tuple[str, list[float]]:
    """``"sigma_r=1e-4,8e-4"`` -> ``("sigma_r", [1e-4, 8e-4])`` (text -> values only).

    The name must be non-empty and every item a finite decimal number; whether the
    name is a grid field and the values are in its range is the core's rule
    (:func:`igtrack_jax.grid.make_grid`). Errors name the field (``sigma_r``), or
    ``grid`` when there is no name.
    """
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError(field, f"must read NAME=V1,V2,..., got {text!r}")
    name, _, values = text.partition("=")
    name = name.strip()
    if not name:
        raise ConfigError(field, f"the field name is missing in {text!r}")
    if name in MULTI_SWEEP_FLAGS:
        raise ConfigError(
            name,
            "is a multi-target setting, not a grid field; sweep it with 'igtrack multitarget "
            f"{MULTI_SWEEP_FLAGS[name]} ...' (groups x targets x pd x clutter x objective x "
            "association)",
        )
    if not values.strip():
        raise ConfigError(name, f"needs at least one value, got an empty list in {text!r}")
    out = []
    for item in _split_list(values, name):
        try:
            x = float(item)
        except ValueError:
            raise ConfigError(name, f"{item!r} is not a number (in {text!r})") from None
        out.append(check_number(x, name))
    return name, out


def parse_grid_specs(texts) -> list[tuple[str, list[float]]]:
    """Every ``--grid`` flag, in order (:func:`parse_grid_spec`); a name given twice
    is rejected by the core."""
    return [parse_grid_spec(t) for t in (texts or [])]


def parse_name_list(text: str, field: str, check) -> list[str]:
    """``"ig,kf"`` -> ``["ig", "kf"]``: distinct names, each checked by ``check(name, field)``."""

    def one(item: str) -> str:
        check(item, field)
        return item

    return check_distinct(_split_list(text, field), field, one, within=text)


def parse_coordinator(text: str, field: str = "coordinator") -> str:
    """``"HOST:PORT"`` (the port an integer in ``[1, 65535]``), returned stripped."""
    if not isinstance(text, str) or ":" not in text:
        raise ConfigError(field, f"must read HOST:PORT, got {text!r}")
    host, _, port = text.strip().rpartition(":")
    if not host:
        raise ConfigError(field, f"the host is missing in {text!r}")
    parse_int_text(port, field, minimum=1, maximum=65535)
    return text.strip()


def resolve_distributed(
    coordinator: str | None, num_processes: str | None, process_id: str | None, auto: bool = False
) -> dict | None:
    """The ``jax.distributed`` settings of ``--coordinator/--num-processes/--process-id``
    (all three, or none) or ``--distributed`` (detect them from the cluster's
    environment); ``None`` for a single process.

    Returns:
      ``{"coordinator", "num_processes", "process_id"}`` (``None`` values: detect).
    """
    given = [x is not None for x in (coordinator, num_processes, process_id)]
    if not any(given):
        return {"coordinator": None, "num_processes": None, "process_id": None} if auto else None
    if not all(given):
        missing = [
            n for n, g in zip(("--coordinator", "--num-processes", "--process-id"), given) if not g
        ][0]
        raise ConfigError(
            missing,
            "is required with --coordinator, --num-processes and "
            "--process-id (give all three, or --distributed alone)",
        )
    n = parse_int_text(num_processes, "num_processes", minimum=1)
    return {
        "coordinator": parse_coordinator(coordinator),
        "num_processes": n,
        "process_id": parse_int_text(process_id, "process_id", minimum=0, maximum=n - 1),
    }


# --------------------------------------------------------------------------- memory

#: Floats per trial and step of a trajectory's per-step arrays (the step record's
#: declaration, :func:`igtrack_jax.trajectory.floats_per_step`).
STEP_FLOATS = floats_per_step()

#: Floats per trial of a metrics-only run's summaries: mean error, final error, mean
#: NEES.
SUMMARY_FLOATS = 3


def available_memory_bytes() -> int | None:
    """Memory available to a new allocation [bytes]: ``MemAvailable`` of
    ``/proc/meminfo`` where there is one, else ``os.sysconf``'s available physical
    pages; ``None`` if neither is known."""
    import os

    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def check_memory(
    trials: int,
    steps: int,
    *,
    grid: int = 1,
    field: str = "trials",
    available: int | None = None,
    metrics_only: bool = False,
    floats: int | None = None,
) -> int:
    """Refuse sizes whose per-step arrays cannot fit in memory.

    The estimate is ``grid * trials * steps * STEP_FLOATS * 8`` bytes (float64),
    a lower bound of what the run holds at once (the output arrays alone); with
    ``metrics_only`` (grid sweeps and chunked runs that keep summaries only) it is
    ``grid * trials * SUMMARY_FLOATS * 8`` bytes, the per-trial summaries.

    Returns:
      The estimate [bytes].

    Raises:
      ConfigError: naming ``field`` when the estimate exceeds ``available``
        (default :func:`available_memory_bytes`).

    ``floats`` replaces ``STEP_FLOATS`` (a multi-target run's record,
    :meth:`RunSettings.step_floats`).
    """
    step_floats = STEP_FLOATS if floats is None else int(floats)
    avail = available_memory_bytes() if available is None else available
    if metrics_only:
        need = int(grid) * int(trials) * SUMMARY_FLOATS * 8
        size, dims, floats = f"{trials}", "N", SUMMARY_FLOATS
        what = ("trials", "per-trial summaries")
    else:
        need = int(grid) * int(trials) * int(steps) * step_floats * 8
        size, dims, floats = f"{trials} x {steps}", "N*K", step_floats
        what = ("trial-steps", "per-step arrays")
    if avail is not None and need > avail:
        if grid != 1:
            size, dims = f"{grid} x {size}", f"G*{dims}"
        raise ConfigError(
            field,
            f"{size} {what[0]} need an estimated {_gib(need)} for the "
            f"{what[1]} ({dims}*{floats}*8 bytes), more than the "
            f"{_gib(avail)} of memory available",
        )
    return need
