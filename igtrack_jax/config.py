"""Parsing and validation of user input: plan problems (JSON), run configs (TOML), flags.

Everything a user can type goes through this module before any computation starts,
and every rejection is one :class:`ConfigError` whose text is
``"<field>: <message>"``, the field written as a path into the input
(``params.sigma_r``, ``problems[2].target_cov``, ``planner.iterations``) or, for a
file that cannot be read or parsed, the file's name. The command line prints that
text as its one-line error and exits with status 2 (SPEC section 9).

Rules (SPEC sections 1-4, 9):

* ``params``: only :class:`~igtrack_jax.params.Params` field names; each value a
  real number (not ``null``, a boolean or a string) and finite; ``dt, altitude, g,
  sigma_r, sigma_phi, accel_max, bank_max, eps, v_min > 0``; ``q_filter,
  q_truth >= 0``; ``bank_max < pi/2`` (``tan`` of the bank angle in eq. 1); and,
  after merging with the defaults, ``v_min < v_max`` (the error names the bound
  that was set).
* ``objective`` in :data:`~igtrack_jax.objectives.OBJECTIVES`; ``group`` in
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
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.params import PARAM_FIELDS, Config, Params
from igtrack_jax.scenarios import GROUPS, group_params

__all__ = [
    "ConfigError",
    "MAX_HORIZON",
    "MAX_SEED",
    "RUN_DEFAULTS",
    "PlanProblem",
    "RunSettings",
    "check_group",
    "check_horizon",
    "check_int",
    "check_number",
    "check_objective",
    "check_params",
    "check_seed",
    "load_run_toml",
    "packaged_config_path",
    "parse_group_list",
    "parse_horizon_list",
    "parse_int_text",
    "parse_plan_input",
    "parse_plan_problem",
    "parse_run_toml",
    "read_text",
    "resolve_params",
    "resolve_run",
]

#: Largest accepted planning horizon (steps); the paper sweeps 1..10.
MAX_HORIZON = 50
#: Largest accepted integer seed (``jax.random.key`` takes a signed 64-bit integer).
MAX_SEED = 2**63 - 1

#: Params fields that must be ``> 0`` and ``>= 0``; every Params field is in one.
POSITIVE_PARAMS = ("dt", "altitude", "g", "sigma_r", "sigma_phi", "v_min", "v_max",
                   "accel_max", "bank_max", "eps")
NONNEGATIVE_PARAMS = ("q_filter", "q_truth")
assert set(POSITIVE_PARAMS) | set(NONNEGATIVE_PARAMS) == set(PARAM_FIELDS)

#: Defaults of ``igtrack run`` (SPEC section 9); the planner settings are Config's.
RUN_DEFAULTS: dict[str, Any] = dict(
    group="I", objective="ig", horizon=6, trials=200, steps=100, seed=0,
)
RUN_KEYS = tuple(RUN_DEFAULTS) + ("params", "planner")
PLANNER_KEYS = ("iterations", "learning_rate")

PROBLEM_KEYS = ("objective", "horizon", "uav_state", "target_mean", "target_cov",
                "params", "warm_start")
PROBLEM_REQUIRED = ("objective", "horizon", "uav_state", "target_mean", "target_cov")


class ConfigError(ValueError):
    """Invalid user input: ``str(err) == f"{field}: {message}"``.

    Attributes:
      field: where the problem is, as a path into the input (``params.sigma_r``,
        ``problems[2].target_cov``) or a file name.
      message: what is wrong, with the offending value.
    """

    def __init__(self, field: str, message: str):
        super().__init__(field, message)
        self.field = field
        self.message = message

    def __str__(self) -> str:
        return f"{self.field}: {self.message}"


def _join(prefix: str, name: str) -> str:
    """Field path ``prefix.name`` (``name`` alone for an empty prefix)."""
    return f"{prefix}.{name}" if prefix else name


def _show(value: Any) -> str:
    """A short JSON-like rendering of an offending value for messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# --------------------------------------------------------------------------- scalars


def check_number(value: Any, field: str) -> float:
    """A finite real number (int or float; not ``None``, bool or str) as ``float``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(field, f"must be a number, got {_show(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(field, f"must be finite, got {_show(value)}")
    return x


def check_int(value: Any, field: str, *, minimum: int | None = None,
              maximum: int | None = None) -> int:
    """An integer (not bool, not float) within ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(field, f"must be an integer, got {_show(value)}")
    n = int(value)
    if minimum is not None and n < minimum:
        raise ConfigError(field, f"must be >= {minimum}, got {n}")
    if maximum is not None and n > maximum:
        raise ConfigError(field, f"must be <= {maximum}, got {n}")
    return n


def parse_int_text(text: str, field: str, *, minimum: int | None = None,
                   maximum: int | None = None) -> int:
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
    """A name in :data:`~igtrack_jax.objectives.OBJECTIVES` (``"ig"``, ``"kf"``)."""
    return _check_name(value, field, OBJECTIVES, "objective")


def check_group(value: Any, field: str = "group") -> str:
    """A name in :data:`~igtrack_jax.scenarios.GROUPS` (``"I"`` .. ``"IV"``)."""
    return _check_name(value, field, GROUPS, "group")


def check_horizon(value: Any, field: str = "horizon") -> int:
    """An integer planning horizon in ``[1, MAX_HORIZON]``."""
    return check_int(value, field, minimum=1, maximum=MAX_HORIZON)


def check_seed(value: Any, field: str = "seed") -> int:
    """An integer seed in ``[0, MAX_SEED]``."""
    return check_int(value, field, minimum=0, maximum=MAX_SEED)


def check_learning_rate(value: Any, field: str = "planner.learning_rate") -> float:
    """A finite learning rate ``> 0`` (Adam step on the normalised actions)."""
    x = check_number(value, field)
    if x <= 0:
        raise ConfigError(field, f"must be > 0, got {_show(value)}")
    return x


def _split_list(text: str, field: str) -> list[str]:
    if not isinstance(text, str):
        raise ConfigError(field, f"must be a comma-separated list, got {_show(text)}")
    items = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in items):
        raise ConfigError(field, f"must be a non-empty comma-separated list without "
                                 f"empty items, got {text!r}")
    return items


def parse_horizon_list(text: str, field: str = "horizons") -> list[int]:
    """``"1,2,5"`` -> ``[1, 2, 5]``: distinct integers in ``[1, MAX_HORIZON]``, order kept."""
    out: list[int] = []
    for item in _split_list(text, field):
        try:
            h = int(item, 10)
        except ValueError:
            raise ConfigError(field, f"{item!r} is not an integer (in {text!r})") from None
        if not 1 <= h <= MAX_HORIZON:
            raise ConfigError(field, f"{h} is outside [1, {MAX_HORIZON}] (in {text!r})")
        if h in out:
            raise ConfigError(field, f"{h} is repeated (in {text!r})")
        out.append(h)
    return out


def parse_group_list(text: str, field: str = "groups") -> list[str]:
    """``"I,III"`` -> ``["I", "III"]``: distinct group names, order kept."""
    out: list[str] = []
    for item in _split_list(text, field):
        if item not in GROUPS:
            raise ConfigError(field, f"unknown group {item!r}; expected names from "
                                     f"{sorted(GROUPS)} (in {text!r})")
        if item in out:
            raise ConfigError(field, f"{item} is repeated (in {text!r})")
        out.append(item)
    return out


# --------------------------------------------------------------------------- params


def check_params(overrides: Any, *, base: Params | None = None,
                 field: str = "params") -> dict[str, float]:
    """Validate a mapping of :class:`Params` overrides; returns them as floats.

    Args:
      overrides: ``{name: number}`` (a JSON object or TOML table).
      base: the parameters the overrides apply to (for the ``v_min < v_max`` check
        on the merged values); group I if omitted.
      field: path prefix for error fields (``problems[0].params``).

    Raises:
      ConfigError: naming ``<field>.<name>`` (see the module docstring for the rules).
    """
    if not isinstance(overrides, Mapping):
        raise ConfigError(field, f"must be an object/table of parameters, got {_show(overrides)}")
    out: dict[str, float] = {}
    for name, value in overrides.items():
        path = _join(field, str(name))
        if name not in PARAM_FIELDS:
            raise ConfigError(path, f"unknown parameter; expected one of {list(PARAM_FIELDS)}")
        x = check_number(value, path)
        if name in POSITIVE_PARAMS and not x > 0:
            raise ConfigError(path, f"must be > 0, got {_show(value)}")
        if name in NONNEGATIVE_PARAMS and not x >= 0:
            raise ConfigError(path, f"must be >= 0, got {_show(value)}")
        if name == "bank_max" and not x < math.pi / 2:
            raise ConfigError(path, f"must be < pi/2 (tan(bank) in eq. 1), got {_show(value)}")
        out[name] = x
    base = group_params("I") if base is None else base
    v_min = out.get("v_min", float(base.v_min))
    v_max = out.get("v_max", float(base.v_max))
    if not v_min < v_max:
        if "v_min" in out:
            raise ConfigError(_join(field, "v_min"),
                              f"must be < v_max ({v_max:g}), got {v_min:g}")
        raise ConfigError(_join(field, "v_max"), f"must be > v_min ({v_min:g}), got {v_max:g}")
    return out


def resolve_params(overrides: Any = None, *, group: str = "I",
                   field: str = "params") -> Params:
    """:class:`Params` of ``group`` with validated ``overrides`` (float64 scalar leaves)."""
    base = group_params(check_group(group))
    values = check_params({} if overrides is None else overrides, base=base, field=field)
    return group_params(group, **values)


def params_dict(params: Params) -> dict[str, float]:
    """``{name: float}`` of a :class:`Params` (for summaries)."""
    return {k: float(v) for k, v in params._asdict().items()}


# --------------------------------------------------------------------------- files


def read_text(path: str | Path, field: str | None = None) -> str:
    """The text of a file (``"-"`` reads standard input); unreadable -> ConfigError."""
    import sys

    if str(path) == "-":
        return sys.stdin.read()
    name = field or str(path)
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(name, "no such file") from None
    except IsADirectoryError:
        raise ConfigError(name, "is a directory, expected a file") from None
    except UnicodeDecodeError as e:
        raise ConfigError(name, f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise ConfigError(name, f"cannot read: {e.strerror or e}") from None


def _source_name(source: str | Path) -> str:
    return "<stdin>" if str(source) == "-" else str(source)


# --------------------------------------------------------------------------- plan problems


class PlanProblem(NamedTuple):
    """One validated planning problem (``igtrack plan``, SPEC section 9).

    Attributes:
      objective: objective name.
      horizon: planning horizon ``H`` (steps).
      uav_state: ``(x, y, v, theta)`` [m, m, m/s, rad], float64 (4,).
      target_mean: ``(x, y, vx, vy)`` [m, m/s], float64 (4,).
      target_cov: (4, 4) symmetric positive definite, float64.
      params: the model parameters (group I with the problem's overrides).
      warm_start: ``(H, 2)`` actions ``(a, phi)`` to start from, or ``None``.
    """

    objective: str
    horizon: int
    uav_state: np.ndarray
    target_mean: np.ndarray
    target_cov: np.ndarray
    params: Params
    warm_start: np.ndarray | None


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
    """A 4x4 finite, symmetric, positive-definite matrix.

    Symmetry tolerance: ``|P - P^T| <= 1e-9 max(1, max|P|)`` elementwise (JSON
    round-off); the matrix is then symmetrised. Positive definiteness: a Cholesky
    factorisation succeeds and the smallest eigenvalue is ``> 1e-12 max|P|``.
    """
    P = _check_matrix(value, field, 4, 4)
    scale = max(1.0, float(np.max(np.abs(P))))
    asym = float(np.max(np.abs(P - P.T)))
    if asym > 1e-9 * scale:
        i, j = np.unravel_index(int(np.argmax(np.abs(P - P.T))), P.shape)
        raise ConfigError(field, f"must be symmetric; [{i}][{j}] = {P[i, j]:g} but "
                                 f"[{j}][{i}] = {P[j, i]:g}")
    P = 0.5 * (P + P.T)
    lam_min = float(np.linalg.eigvalsh(P)[0])
    try:
        np.linalg.cholesky(P)
        ok = lam_min > 1e-12 * float(np.max(np.abs(P)))
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        raise ConfigError(field, f"must be positive definite; smallest eigenvalue {lam_min:.6g}")
    return P


def parse_plan_problem(obj: Any, prefix: str = "") -> PlanProblem:
    """Validate one problem object; error fields are ``<prefix>.<key>`` paths."""
    where = prefix or "problem"
    if not isinstance(obj, Mapping):
        raise ConfigError(where, f"must be an object, got {_show(obj)}")
    for key in obj:
        if key not in PROBLEM_KEYS:
            raise ConfigError(_join(prefix, str(key)),
                              f"unknown field; expected some of {list(PROBLEM_KEYS)}")
    for key in PROBLEM_REQUIRED:
        if key not in obj:
            raise ConfigError(_join(prefix, key), "is required")
    objective = check_objective(obj["objective"], _join(prefix, "objective"))
    horizon = check_horizon(obj["horizon"], _join(prefix, "horizon"))
    uav = _check_vector(obj["uav_state"], _join(prefix, "uav_state"), 4)
    if not uav[2] > 0:
        raise ConfigError(_join(prefix, "uav_state") + "[2]",
                          f"the speed v must be > 0, got {uav[2]:g}")
    mean = _check_vector(obj["target_mean"], _join(prefix, "target_mean"), 4)
    cov = check_covariance(obj["target_cov"], _join(prefix, "target_cov"))
    params = resolve_params(obj.get("params", {}), group="I", field=_join(prefix, "params"))
    warm = None
    if obj.get("warm_start") is not None:
        warm = _check_matrix(obj["warm_start"], _join(prefix, "warm_start"), horizon, 2)
    return PlanProblem(objective, horizon, uav, mean, cov, params, warm)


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
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(name, f"invalid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    if not isinstance(obj, dict):
        raise ConfigError(name, f"must hold a JSON object (one problem or "
                                f'{{"problems": [...]}}), got {type(obj).__name__}')
    if "problems" not in obj:
        return [parse_plan_problem(obj, "")]
    extra = [k for k in obj if k != "problems"]
    if extra:
        raise ConfigError(str(extra[0]), 'unknown field beside "problems"')
    problems = obj["problems"]
    if not isinstance(problems, list) or not problems:
        raise ConfigError("problems", f"must be a non-empty list of problems, got {_show(problems)}")
    return [parse_plan_problem(p, f"problems[{i}]") for i, p in enumerate(problems)]


# --------------------------------------------------------------------------- run configs


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """A resolved, validated ``igtrack run`` configuration.

    Attributes:
      group, objective, horizon, trials, steps, seed: as on the command line.
      params: validated Params overrides on top of the group's values.
      iterations, learning_rate: planner settings (projected-Adam iterations
        per start and initial step).
    """

    group: str
    objective: str
    horizon: int
    trials: int
    steps: int
    seed: int
    params: Mapping[str, float] = dataclasses.field(default_factory=dict)
    iterations: int = Config().iterations
    learning_rate: float = Config().learning_rate

    def model_params(self) -> Params:
        """The group's :class:`Params` with the overrides."""
        return group_params(self.group, **dict(self.params))

    def config(self) -> Config:
        """The static :class:`Config` (``max_horizon = horizon``)."""
        return Config(objective=self.objective, max_horizon=self.horizon,
                      trials=self.trials, steps=self.steps,
                      iterations=self.iterations, learning_rate=self.learning_rate)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration for ``summary.json`` (full params, planner)."""
        cfg = self.config()
        return dict(
            group=self.group, objective=self.objective, horizon=self.horizon,
            trials=self.trials, steps=self.steps, seed=self.seed,
            params=params_dict(self.model_params()),
            planner=dict(iterations=cfg.iterations, learning_rate=cfg.learning_rate,
                         final_lr_fraction=cfg.final_lr_fraction),
            filter=cfg.filter,
        )


def _check_run_value(key: str, value: Any, field: str) -> Any:
    if key == "group":
        return check_group(value, field)
    if key == "objective":
        return check_objective(value, field)
    if key == "horizon":
        return check_horizon(value, field)
    if key in ("trials", "steps"):
        return check_int(value, field, minimum=1)
    if key == "seed":
        return check_seed(value, field)
    raise AssertionError(key)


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
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key not in RUN_KEYS:
            raise ConfigError(key, f"unknown key in {name}; expected some of {list(RUN_KEYS)}")
        if key == "params":
            if not isinstance(value, dict):
                raise ConfigError("params", f"must be a table ([params]), got {_show(value)}")
            # Per-field checks now; the bounds pair against an infinite base passes.
            check_params(value, base=Params(v_min=-math.inf, v_max=math.inf), field="params")
            out["params"] = {k: float(v) for k, v in value.items()}
        elif key == "planner":
            if not isinstance(value, dict):
                raise ConfigError("planner", f"must be a table ([planner]), got {_show(value)}")
            planner = {}
            for pk, pv in value.items():
                field = f"planner.{pk}"
                if pk == "iterations":
                    planner[pk] = check_int(pv, field, minimum=1, maximum=100_000)
                elif pk == "learning_rate":
                    planner[pk] = check_learning_rate(pv, field)
                else:
                    raise ConfigError(field, f"unknown key in {name}; expected some of "
                                             f"{list(PLANNER_KEYS)}")
            out["planner"] = planner
        else:
            out[key] = _check_run_value(key, value, key)
    return out


def load_run_toml(path: str | Path) -> dict[str, Any]:
    """Read and validate a run config file (see :func:`parse_run_toml`)."""
    return parse_run_toml(read_text(path), path)


def resolve_run(file_values: Mapping[str, Any] | None = None,
                flag_values: Mapping[str, Any] | None = None) -> RunSettings:
    """Defaults < config file < flags, validated.

    Args:
      file_values: output of :func:`parse_run_toml` (or ``None``).
      flag_values: ``{key: value}`` of the flags given (``None`` values ignored);
        keys among ``group, objective, horizon, trials, steps, seed``.
    """
    values = dict(RUN_DEFAULTS)
    file_values = dict(file_values or {})
    overrides = file_values.pop("params", {})
    planner = file_values.pop("planner", {})
    values.update(file_values)
    for key, value in (flag_values or {}).items():
        if value is not None:
            if key not in RUN_DEFAULTS:
                raise ConfigError(key, "unknown setting")
            values[key] = value
    checked = {k: _check_run_value(k, v, k) for k, v in values.items()}
    params = check_params(overrides, base=group_params(checked["group"]), field="params")
    return RunSettings(**checked, params=params, **planner)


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
            raise ConfigError(field, f"cannot create directory {str(path)!r}: "
                                     f"{err.strerror or err}") from None
    return path
