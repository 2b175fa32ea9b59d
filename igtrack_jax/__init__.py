"""igtrack_jax: JAX-vectorized Monte Carlo engine for information-driven UAV target tracking."""

from importlib.metadata import PackageNotFoundError, version as _version

from igtrack_jax.params import Config, Params, Scenario, as_params
from igtrack_jax.scenarios import GROUPS, group_params, group_scenario, motion_scenario
from igtrack_jax.objectives import OBJECTIVES, get_objective, register
from igtrack_jax.kalman import FILTERS, get_filter
from igtrack_jax.planner import PlanResult, plan, plan_many
from igtrack_jax.simulate import Trajectory, run_batch, run_grid, simulate_trial, trial_keys

try:
    __version__ = _version("igtrack_jax")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = [
    "Config", "Params", "Scenario", "as_params",
    "GROUPS", "group_params", "group_scenario", "motion_scenario",
    "OBJECTIVES", "get_objective", "register",
    "FILTERS", "get_filter",
    "PlanResult", "plan", "plan_many",
    "Trajectory", "run_batch", "run_grid", "simulate_trial", "trial_keys",
    "__version__",
]
