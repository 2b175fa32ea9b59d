"""The multi-target closed loop: one UAV, ``K`` targets, missed detections, clutter and
data association inside one compiled ``lax.scan``, batched over trials by ``vmap``
(docs/multitarget.md).

Per step ``k`` of a trial (Algorithm 1 of docs/theory.md with a scan in place of one
measurement):

1. the radar scans the ``K`` true targets from UAV state ``k``
   (:func:`igtrack_jax.clutter.scan`: detections with probability ``pd``, Poisson
   clutter);
2. the association (:mod:`igtrack_jax.association`, a registry) weighs every track
   against every measurement, and each track is updated by the registered filter
   (:func:`~igtrack_jax.association.mixture_update`);
3. the errors, NEES, OSPA and GOSPA of the step (:mod:`igtrack_jax.ospa`);
4. the planner (:func:`igtrack_jax.planner.search`, the single-target planner's
   search) decides from the posterior beliefs of all tracks with a multi-target
   objective (:mod:`igtrack_jax.mt_objectives`), and ``u_0`` is applied;
5. the UAV and every target advance (the motion registry); every track is predicted.

Tracks start from the known priors (one per target, drawn as in the single-target
loop); there is no track birth or death: a track that loses its target keeps
coasting and is counted as lost.

With ``K = 1``, ``pd = 1`` and no clutter, every random number, every filter
operation and every planning value is the single-target loop's
(:func:`igtrack_jax.simulate.simulate_trial`), so the decisions and errors are the
same (tests/test_multitarget.py), as long as the gate takes every true detection: a
detection outside it (about one scan in 10^4 with the default gate probability) is a
miss here and an update there.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax import kalman
from igtrack_jax.association import (
    ASSOCIATIONS,
    DEFAULT_GATE_PROBABILITY,
    chosen_measurement,
    get_association,
    log_weights,
    mixture_update,
)
from igtrack_jax.clutter import (
    DEFAULT_MAX_CLUTTER,
    Scan,
    Sensor,
    clutter_density,
    scan,
    validate_sensor,
)
from igtrack_jax.dynamics import uav_step
from igtrack_jax.errors import (
    MAX_HORIZON,
    ValidationError,
    _show,
    check_horizon_within,
    check_int,
    check_number,
    check_seed,
)
from igtrack_jax.motions import LATENT_SIZE, truth_step
from igtrack_jax.mt_objectives import MULTI_OBJECTIVES, get_multi_objective, multi_planning_loss
from igtrack_jax.ospa import OSPA_CUTOFF, OSPA_ORDER, gospa, ospa, target_errors, target_nees
from igtrack_jax.params import (
    PAPER_HORIZON,
    PAPER_STEPS,
    PAPER_TRIALS,
    Params,
    PlannerConfig,
    validate_params,
)
from igtrack_jax.planner import search, shift_plan
from igtrack_jax.simulate import trial_keys
from igtrack_jax.targets import MultiScenario, per_target_keys, target_view, validate_multi_scenario
from igtrack_jax.trajectory import TARGET_STATE, UAV_STATE, StepField, _product_units

Array = jnp.ndarray


@dataclasses.dataclass(frozen=True)
class MultiConfig:
    """Static settings of the multi-target loop (hashable).

    Attributes:
      objective: a registered multi-target objective (:data:`~igtrack_jax.mt_objectives.MULTI_OBJECTIVES`).
      association: a registered association (``"gnn"``, ``"jpda"``).
      filter: a registered filter (:data:`~igtrack_jax.kalman.FILTERS`).
      max_horizon: static plan length; the active horizon is traced.
      trials: Monte Carlo trials ``N``.
      steps: closed-loop steps.
      planner: the planner's settings.
      max_clutter: false-alarm slots per scan (``>= 0``); a scan with more drops the
        rest and is flagged (``clutter_capped``).
      gate_probability: ``P_G`` of the chi-square gate, in ``(0, 1)``.
      ospa_cutoff: ``c`` of OSPA, GOSPA and the lost-track threshold [m], ``> 0``.
      ospa_order: ``p`` of OSPA and GOSPA, ``>= 1``.

    Raises:
      ValidationError: at construction, naming the field. The registered names are
        checked by :func:`validate_multi_config`.
    """

    objective: str = "ig"
    association: str = "gnn"
    filter: str = "cmkf"
    max_horizon: int = PAPER_HORIZON
    trials: int = PAPER_TRIALS
    steps: int = PAPER_STEPS
    planner: PlannerConfig = PlannerConfig()
    max_clutter: int = DEFAULT_MAX_CLUTTER
    gate_probability: float = DEFAULT_GATE_PROBABILITY
    ospa_cutoff: float = OSPA_CUTOFF
    ospa_order: float = OSPA_ORDER

    def __post_init__(self):
        check_int(self.max_horizon, "max_horizon", 1, MAX_HORIZON)
        check_int(self.trials, "trials", 1)
        check_int(self.steps, "steps", 1)
        check_int(self.max_clutter, "max_clutter", 0, 10_000)
        if not isinstance(self.planner, PlannerConfig):
            raise ValidationError("planner", f"must be a PlannerConfig, got {self.planner!r}")
        for name in ("objective", "association", "filter"):
            if not isinstance(getattr(self, name), str):
                raise ValidationError(name, f"must be a name (str), got {getattr(self, name)!r}")
        pg = check_number(self.gate_probability, "gate_probability")
        if not 0.0 < pg < 1.0:
            raise ValidationError("gate_probability", f"must be in (0, 1), got {_show(pg)}")
        if not check_number(self.ospa_cutoff, "ospa_cutoff") > 0:
            raise ValidationError("ospa_cutoff", f"must be > 0, got {_show(self.ospa_cutoff)}")
        if not check_number(self.ospa_order, "ospa_order") >= 1:
            raise ValidationError("ospa_order", f"must be >= 1, got {_show(self.ospa_order)}")

    def replace(self, **changes) -> "MultiConfig":
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)


def validate_multi_config(config: MultiConfig, targets: int | None = None) -> MultiConfig:
    """That ``objective``, ``association`` and ``filter`` are registered, and that the
    association accepts ``targets`` targets (``jpda``: ``K <= JPDA_MAX_TARGETS``).

    Raises:
      ValidationError: naming ``objective``, ``association``, ``filter`` or ``targets``.
    """
    if not isinstance(config, MultiConfig):
        raise ValidationError("config", f"must be a MultiConfig, got {type(config).__name__}")
    if config.objective not in MULTI_OBJECTIVES:
        raise ValidationError(
            "objective",
            f"unknown multi-target objective {config.objective!r}; "
            f"expected one of {MULTI_OBJECTIVES.names()}",
        )
    if config.association not in ASSOCIATIONS:
        raise ValidationError(
            "association",
            f"unknown association {config.association!r}; expected one of {ASSOCIATIONS.names()}",
        )
    if config.filter not in kalman.FILTERS:
        raise ValidationError(
            "filter", f"unknown filter {config.filter!r}; expected one of {kalman.FILTERS.names()}"
        )
    limit = get_association(config.association).max_targets
    if targets is not None and limit is not None and targets > limit:
        raise ValidationError(
            "targets",
            f"{config.association} takes at most {limit} targets (exact enumeration), got {targets}",
        )
    return config


def newton_iterations(config: MultiConfig) -> int:
    """The planner's Newton polish iterations: ``config.planner.newton_iterations`` or
    the multi-target objective's registered default (as for a single target)."""
    if config.planner.newton_iterations is None:
        obj = get_multi_objective(config.objective)
        return obj.polish_iterations(config.planner.hessian_update)
    return int(config.planner.newton_iterations)


# --------------------------------------------------------------------------- the record


def multitarget_step_fields(targets: int, max_clutter: int) -> tuple[StepField, ...]:
    """The per-step record of the multi-target loop for ``K`` targets and
    ``M = K + max_clutter`` measurement slots (:class:`~igtrack_jax.trajectory.StepField`
    entries: names, axes, units, descriptions)."""
    tg = tuple(str(t) for t in range(targets))
    slots = tuple(str(j) for j in range(targets + max_clutter))
    T, TU = TARGET_STATE
    U, UU = UAV_STATE
    return (
        StepField("truth", (("target", tg), ("state", T)), list(TU), "true state of each target"),
        StepField(
            "estimate",
            (("target", tg), ("state", T)),
            list(TU),
            "posterior mean of each track after the update",
        ),
        StepField(
            "estimate_cov",
            (("target", tg), ("state_row", T), ("state_col", T)),
            _product_units(TU),
            "posterior covariance of each track",
        ),
        StepField("uav", (("uav_state", U),), list(UU), "UAV state the radar scanned from"),
        StepField(
            "actions", (("action", ("a", "phi")),), ["m/s^2", "rad"], "action applied at step k"
        ),
        StepField(
            "measurements",
            (("slot", slots), ("measurement", ("r_m", "b_m"))),
            ["m", "rad"],
            "the scan: slot t < K target t's detection, then the false alarms",
        ),
        StepField("measurement_mask", (("slot", slots),), "1", "slot holds a measurement", "bool"),
        StepField(
            "measurement_origin",
            (("slot", slots),),
            "1",
            "true origin of each slot: target index, -1 false alarm or empty",
            "int32",
        ),
        StepField(
            "association",
            (("target", tg),),
            "1",
            "slot each track took (largest association weight), -1 a miss",
            "int32",
        ),
        StepField("miss_probability", (("target", tg),), "1", "association weight of a miss"),
        StepField("error", (("target", tg),), "m", "position error of each track"),
        StepField("nees", (("target", tg),), "1", "position NEES of each track"),
        StepField("ospa", (), "m", "OSPA of the track estimates against the true targets"),
        StepField("gospa", (), "m", "GOSPA (alpha = 2) of the estimates against the targets"),
        StepField("clutter_count", (), "1", "Poisson draw of false alarms", "int32"),
        StepField("clutter_capped", (), "1", "the draw exceeded max_clutter", "bool"),
        StepField("plan_value", (), None, "multi-target objective value J of the decision"),
    )


MULTI_FIELD_NAMES = tuple(f.name for f in multitarget_step_fields(1, 0))

MultiTrajectory = NamedTuple("MultiTrajectory", [(name, Array) for name in MULTI_FIELD_NAMES])
MultiTrajectory.__module__ = __name__
MultiTrajectory.__doc__ = (
    "Per-step records of the multi-target loop (leading axes (N, steps) from a batch), "
    "one attribute per :func:`multitarget_step_fields` entry: " + ", ".join(MULTI_FIELD_NAMES) + "."
)


def floats_per_step(targets: int, max_clutter: int) -> int:
    """Numbers per trial and step of the record (for memory estimates)."""
    return sum(f.size for f in multitarget_step_fields(targets, max_clutter))


# --------------------------------------------------------------------------- the loop


class MultiLoopState(NamedTuple):
    """The scan carry: UAV (4,), truths (K, 4), motion latents (K, LATENT_SIZE),
    predicted means (K, 4) and covariances (K, 4, 4), warm start (H_max, 2)."""

    uav: Array
    truth: Array
    motion: Array
    mean: Array
    cov: Array
    warm: Array


def initial_multi_state(key: Array, scenario: MultiScenario, config: MultiConfig):
    """Initial carry: track ``t``'s prior mean is ``target0[t] + chol(P0[t]) e_t``,
    ``e_t ~ N(0, I)`` from :func:`~igtrack_jax.targets.per_target_keys` (target 0: the
    single-target loop's draw)."""
    K = scenario.target0.shape[0]
    dtype = scenario.target0.dtype
    keys = per_target_keys(key, K)
    means = []
    for t in range(K):
        L = jnp.linalg.cholesky(scenario.P0[t])
        means.append(scenario.target0[t] + L @ jax.random.normal(keys[t], (4,), dtype))
    return MultiLoopState(
        uav=scenario.uav0,
        truth=scenario.target0,
        motion=jnp.zeros((K, LATENT_SIZE), dtype),
        mean=jnp.stack(means),
        cov=scenario.P0,
        warm=jnp.zeros((config.max_horizon, 2), dtype),
    )


def simulate_multitarget_trial(
    key: Array,
    scenario: MultiScenario,
    params: Params,
    sensor: Sensor,
    horizon: Array,
    config: MultiConfig,
) -> MultiTrajectory:
    """One trial of ``config.steps`` steps (module docstring).

    Keys: as :func:`igtrack_jax.simulate.simulate_trial` (``init, steps = split(key)``,
    one key per step, split into the measurement and the motion keys), spread over
    the targets by :func:`~igtrack_jax.targets.per_target_keys`; the detection and
    clutter draws take ``fold_in(step_key, 1)``.

    Args:
      key: PRNG key of the trial.
      scenario: the targets and the UAV (traced leaves, static ``K``).
      params: model parameters (traced).
      sensor: ``pd``, ``clutter_rate``, ``clutter_radius`` (traced).
      horizon: active planning horizon (traced integer).
      config: static settings.

    Returns:
      The stacked :class:`MultiTrajectory`, leading axis ``config.steps``.
    """
    K = scenario.target0.shape[0]
    filt = kalman.get_filter(config.filter)
    weigh = get_association(config.association).weights
    loss = multi_planning_loss(config.objective)
    n_newton = newton_iterations(config)
    density = clutter_density(sensor)
    c, p = float(config.ospa_cutoff), float(config.ospa_order)
    init_key, steps_key = jax.random.split(key)
    step_keys = jax.random.split(steps_key, config.steps)

    def step(state: MultiLoopState, inp):
        k, k_key = inp
        meas_key, motion_key = jax.random.split(k_key)
        uav_pos = state.uav[:2]
        # 1. the scan
        sc: Scan = scan(
            per_target_keys(meas_key, K),
            jax.random.fold_in(k_key, 1),
            state.truth,
            uav_pos,
            params,
            sensor,
            config.max_clutter,
        )
        # 2. association and update
        w = log_weights(
            state.mean,
            state.cov,
            sc.measurements,
            sc.mask,
            uav_pos,
            params,
            sensor.pd,
            density,
            config.gate_probability,
        )
        beta = weigh(w)
        mean, cov = jax.vmap(mixture_update, in_axes=(None, 0, 0, 0, None, None, None))(
            filt.update, state.mean, state.cov, beta, sc.measurements, uav_pos, params
        )
        # 3. metrics
        err = target_errors(mean, state.truth)
        nees = target_nees(mean, cov, state.truth)
        est, tru = mean[:, :2], state.truth[:, :2]
        d_ospa, d_gospa = ospa(est, tru, c=c, p=p), gospa(est, tru, c=c, p=p)
        # 4. decide from the posterior beliefs
        res = search(
            loss,
            (mean, cov, state.uav, sensor),
            state.warm,
            horizon,
            params,
            config.planner,
            n_newton,
        )
        u0 = res.actions[0]
        # 5. advance the UAV and the targets; predict the tracks
        uav_next = uav_step(state.uav, u0, params)
        motion_keys = per_target_keys(motion_key, K)
        moved = [
            truth_step(
                motion_keys[t], state.truth[t], state.motion[t], target_view(scenario, t), params
            )
            for t in range(K)
        ]
        truth_next = jnp.stack([m[0] for m in moved])
        latent_next = jnp.stack([m[1] for m in moved])
        mean_p, cov_p = jax.vmap(filt.predict, in_axes=(0, 0, None))(mean, cov, params)
        nxt = MultiLoopState(
            uav_next, truth_next, latent_next, mean_p, cov_p, shift_plan(res.actions, horizon)
        )
        rec = MultiTrajectory(
            truth=state.truth,
            estimate=mean,
            estimate_cov=cov,
            uav=state.uav,
            actions=u0,
            measurements=sc.measurements,
            measurement_mask=sc.mask,
            measurement_origin=sc.origin,
            association=chosen_measurement(beta),
            miss_probability=beta[:, 0],
            error=err,
            nees=nees,
            ospa=d_ospa,
            gospa=d_gospa,
            clutter_count=sc.clutter_count,
            clutter_capped=sc.capped,
            plan_value=res.value,
        )
        return nxt, rec

    steps = jnp.arange(config.steps)
    init = initial_multi_state(init_key, scenario, config)
    _, traj = jax.lax.scan(step, init, (steps, step_keys))
    return traj


def simulate_multitarget_batch(keys, scenario, params, sensor, horizon, config: MultiConfig):
    """``vmap`` of :func:`simulate_multitarget_trial` over trial keys (N, ...): (N, steps, ...)."""
    return jax.vmap(simulate_multitarget_trial, in_axes=(0, None, None, None, None, None))(
        keys, scenario, params, sensor, horizon, config
    )


#: Jitted :func:`simulate_multitarget_batch` (``config`` static): one compiled program.
simulate_multitarget_batch_jit = jax.jit(simulate_multitarget_batch, static_argnames=("config",))


def run_multitarget(
    scenario: MultiScenario,
    params: Params,
    sensor: Sensor = Sensor(),
    *,
    config: MultiConfig = MultiConfig(),
    seed: int = 0,
    horizon: int | None = None,
) -> MultiTrajectory:
    """All ``config.trials`` trials of a multi-target run in one compiled call.

    Args:
      scenario: the targets and the UAV (:func:`~igtrack_jax.targets.group_layout`).
      params: model parameters (:func:`~igtrack_jax.scenarios.group_params`).
      sensor: detection and clutter (:func:`~igtrack_jax.clutter.as_sensor`).
      config: static settings.
      seed: integer seed of the trial keys (the single-target runs' keys).
      horizon: active horizon ``<= config.max_horizon``; default the maximum.

    Returns:
      :class:`MultiTrajectory` of NumPy arrays ``(N, steps, ...)``.

    Raises:
      ValidationError: naming the bad field, before any compilation.
      FloatingPointError: if a floating-point record holds a NaN or an infinity.
    """
    validate_multi_scenario(scenario)
    K = scenario.targets
    validate_multi_config(config, K)
    validate_params(params)
    sensor = validate_sensor(Sensor(*(jnp.asarray(x, dtype=float) for x in sensor)))
    check_seed(seed)
    h = config.max_horizon if horizon is None else check_horizon_within(horizon, config.max_horizon)
    keys = trial_keys(seed, config.trials)
    scenario = MultiScenario(
        *(jnp.asarray(x, jnp.int32 if i == 2 else float) for i, x in enumerate(scenario))
    )
    out = simulate_multitarget_batch_jit(keys, scenario, params, sensor, jnp.asarray(h), config)
    out = MultiTrajectory(*(np.asarray(x) for x in jax.device_get(out)))
    for name, x in zip(MULTI_FIELD_NAMES, out):
        if x.dtype.kind == "f" and not np.all(np.isfinite(x)):
            n = int(np.argwhere(~np.isfinite(x))[0][0])
            raise FloatingPointError(f"{name}: non-finite value in trial {n}")
    return out


def lost_track_rate(error: np.ndarray, threshold: float = OSPA_CUTOFF) -> float:
    """Fraction of (trial, target) pairs whose track is lost at the last step
    (error above ``threshold`` [m]); ``error`` (N, steps, K)."""
    return float(np.mean(np.asarray(error)[:, -1, :] > threshold))


__all__ = [
    "MultiConfig",
    "MultiTrajectory",
    "floats_per_step",
    "lost_track_rate",
    "multitarget_step_fields",
    "run_multitarget",
    "simulate_multitarget_batch",
    "simulate_multitarget_trial",
    "validate_multi_config",
]
