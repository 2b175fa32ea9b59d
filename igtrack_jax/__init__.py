"""igtrack_jax: a JAX-vectorized Monte Carlo engine for information-driven UAV target tracking.

The numerical core (this package's top-level modules) is pure JAX; the command
line, files, plots, studies and the benchmark live in :mod:`igtrack_jax.app`,
which the core never imports. Importing :mod:`igtrack_jax` does not change
JAX's global settings: enable float64 yourself
(``jax.config.update("jax_enable_x64", True)``), as the command line and the
tests do.

Main entry points:

* :func:`run` -- all trials of one configuration in one compiled call
  (:class:`RunOutput`); :func:`run_grid` -- a stacked grid of configurations
  (:func:`stack`).
* :func:`sweep_grid` -- the Cartesian product of Params fields, scenario knobs,
  groups and horizons, chunked and sharded (:mod:`igtrack_jax.grid`);
  :func:`run_chunked` -- one configuration in bounded memory.
* :func:`plan` -- one decision; :func:`solve_problems` -- many, batched.
* :func:`group_params`, :func:`group_scenario` -- the paper's four groups.
* the metrics (:func:`avg_tracking_error`, :func:`rmse_per_step`, ...).
* the registries: :func:`register_objective` / :func:`get_objective`,
  :func:`register_filter` / :func:`get_filter` and :func:`register_motion` /
  :func:`get_motion` (target motions; :func:`with_motion` selects one).
* :func:`simulate_trial` -- the one closed loop, with a policy argument
  (:func:`planner_policy` by default, :func:`fixed_actions`, or your own).
* :func:`run_multitarget` -- several targets with missed detections, clutter and data
  association (:class:`MultiConfig`, :func:`group_layout`, :func:`as_sensor`;
  docs/multitarget.md).
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version as _version

#: Where each public name lives: the package imports a module (and with it JAX) the
#: first time one of its names is used, so that ``import igtrack_jax`` and the
#: application's signal handling (:mod:`igtrack_jax.app.signals`) load without JAX
#: and the command line can install its handler before the long JAX import.
_LAZY = {
    "PlanProblem": "engine",
    "PlanSolution": "engine",
    "RunOutput": "engine",
    "clear_cache": "engine",
    "run": "engine",
    "run_grid": "engine",
    "solve_problems": "engine",
    "GRID_FIELDS": "grid",
    "ChunkedRun": "grid",
    "Grid": "grid",
    "SweepResult": "grid",
    "make_grid": "grid",
    "run_chunked": "grid",
    "run_sweep": "grid",
    "sweep_grid": "grid",
    "NonFinite": "finite",
    "NonFiniteError": "finite",
    "check_finite": "finite",
    "first_nonfinite": "finite",
    "FILTERS": "kalman",
    "Filter": "kalman",
    "get_filter": "kalman",
    "register_filter": "kalman",
    "avg_tracking_error": "metrics",
    "mean_confidence_interval": "metrics",
    "per_trial_error": "metrics",
    "position_nees": "metrics",
    "rmse_per_step": "metrics",
    "MOTIONS": "motions",
    "Motion": "motions",
    "get_motion": "motions",
    "motion_index": "motions",
    "register_motion": "motions",
    "OBJECTIVES": "objectives",
    "Objective": "objectives",
    "get_objective": "objectives",
    "register_objective": "objectives",
    "Config": "params",
    "Params": "params",
    "PlannerConfig": "params",
    "Scenario": "params",
    "ValidationError": "params",
    "as_params": "params",
    "validate_params": "params",
    "PlanResult": "planner",
    "plan": "planner",
    "GROUPS": "scenarios",
    "SCENARIO_KNOBS": "scenarios",
    "apply_knobs": "scenarios",
    "group_params": "scenarios",
    "group_scenario": "scenarios",
    "motion_scenario": "scenarios",
    "stack": "scenarios",
    "with_motion": "scenarios",
    "Decision": "simulate",
    "PolicyInput": "simulate",
    "fixed_actions": "simulate",
    "planner_policy": "simulate",
    "simulate_trial": "simulate",
    "trial_keys": "simulate",
    "STEP_FIELDS": "trajectory",
    "StepField": "trajectory",
    "Trajectory": "trajectory",
    "validate_config": "validation",
    "validate_scenario": "validation",
    "MultiScenario": "targets",
    "default_layout": "targets",
    "group_layout": "targets",
    "Sensor": "clutter",
    "as_sensor": "clutter",
    "ASSOCIATIONS": "association",
    "get_association": "association",
    "register_association": "association",
    "MULTI_OBJECTIVES": "mt_objectives",
    "get_multi_objective": "mt_objectives",
    "register_multi_objective": "mt_objectives",
    "MultiConfig": "multitarget",
    "MultiTrajectory": "multitarget",
    "run_multitarget": "multitarget",
}

try:
    __version__ = _version("igtrack_jax")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+unknown"


def __getattr__(name: str):
    """A public name, or a submodule such as ``igtrack_jax.engine``, on first use."""
    module = _LAZY.get(name)
    if module is not None:
        value = getattr(import_module(f"{__name__}.{module}"), name)
        globals()[name] = value  # later lookups skip this function
        return value
    try:
        return import_module(f"{__name__}.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"{__name__}.{name}":
            raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


__all__ = [
    # running
    "run",
    "run_grid",
    "RunOutput",
    "Trajectory",
    "trial_keys",
    "clear_cache",
    # the closed loop and its record
    "simulate_trial",
    "PolicyInput",
    "Decision",
    "planner_policy",
    "fixed_actions",
    "STEP_FIELDS",
    "StepField",
    # grid sweeps, chunked and sharded runs
    "make_grid",
    "run_sweep",
    "sweep_grid",
    "Grid",
    "SweepResult",
    "GRID_FIELDS",
    "run_chunked",
    "ChunkedRun",
    "SCENARIO_KNOBS",
    "apply_knobs",
    # numerical failures
    "NonFinite",
    "NonFiniteError",
    "first_nonfinite",
    "check_finite",
    # planning
    "plan",
    "solve_problems",
    "PlanProblem",
    "PlanResult",
    "PlanSolution",
    # types and their rules
    "Config",
    "PlannerConfig",
    "Params",
    "Scenario",
    "as_params",
    "ValidationError",
    "validate_config",
    "validate_params",
    "validate_scenario",
    # presets
    "GROUPS",
    "group_params",
    "group_scenario",
    "motion_scenario",
    "with_motion",
    "stack",
    # metrics
    "avg_tracking_error",
    "rmse_per_step",
    "per_trial_error",
    "mean_confidence_interval",
    "position_nees",
    # registries
    "OBJECTIVES",
    "Objective",
    "register_objective",
    "get_objective",
    "FILTERS",
    "Filter",
    "register_filter",
    "get_filter",
    "MOTIONS",
    "Motion",
    "register_motion",
    "get_motion",
    "motion_index",
    # several targets (docs/multitarget.md)
    "run_multitarget",
    "MultiConfig",
    "MultiTrajectory",
    "MultiScenario",
    "default_layout",
    "group_layout",
    "Sensor",
    "as_sensor",
    "ASSOCIATIONS",
    "register_association",
    "get_association",
    "MULTI_OBJECTIVES",
    "register_multi_objective",
    "get_multi_objective",
    "__version__",
]
