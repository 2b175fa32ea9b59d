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
"""

from importlib.metadata import PackageNotFoundError, version as _version

from igtrack_jax.engine import (
    PlanProblem,
    PlanSolution,
    RunOutput,
    clear_cache,
    run,
    run_grid,
    solve_problems,
)
from igtrack_jax.grid import (
    GRID_FIELDS,
    ChunkedRun,
    Grid,
    SweepResult,
    make_grid,
    run_chunked,
    run_sweep,
    sweep_grid,
)
from igtrack_jax.finite import NonFinite, NonFiniteError, check_finite, first_nonfinite
from igtrack_jax.kalman import FILTERS, Filter, get_filter, register_filter
from igtrack_jax.metrics import (
    avg_tracking_error,
    mean_confidence_interval,
    per_trial_error,
    position_nees,
    rmse_per_step,
)
from igtrack_jax.motions import MOTIONS, Motion, get_motion, motion_index, register_motion
from igtrack_jax.objectives import OBJECTIVES, Objective, get_objective, register_objective
from igtrack_jax.params import (
    Config,
    Params,
    PlannerConfig,
    Scenario,
    ValidationError,
    as_params,
    validate_params,
)
from igtrack_jax.planner import PlanResult, plan
from igtrack_jax.scenarios import (
    GROUPS,
    SCENARIO_KNOBS,
    apply_knobs,
    group_params,
    group_scenario,
    motion_scenario,
    stack,
    with_motion,
)
from igtrack_jax.simulate import (
    Decision,
    PolicyInput,
    fixed_actions,
    planner_policy,
    simulate_trial,
    trial_keys,
)
from igtrack_jax.trajectory import STEP_FIELDS, StepField, Trajectory
from igtrack_jax.validation import validate_config, validate_scenario

try:
    __version__ = _version("igtrack_jax")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+unknown"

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
    "__version__",
]
