"""The performance benchmark (``igtrack bench``; docs/performance.md).

Everything runs in ONE process, side by side, on the machine at hand, and is
written to ``bench.json``, ``bench.md`` and the figure ``bench_scaling.png`` and
``bench_scaling.pdf`` (atomically, through :mod:`igtrack_jax.app.formats`). Five
measurements:

1. **Batched engine** (:func:`igtrack_jax.engine.run`): group I, ``ig`` and
   ``kf``, ``H = 6``, all trials in one compiled call. Each configuration is run
   twice with the same seed: the first run gives the compile time (AOT, apart
   from the run), the second, warm run the decisions per second (``N K`` decisions
   over its wall time, which includes the filter and the simulation).
2. **Single-decision latency**: :func:`igtrack_jax.planner.plan` (jitted, warm) on
   beliefs of the engine's own closed loop (random ``(trial, step)``), each call
   timed with ``block_until_ready``; median and 90th percentile. The first call
   (compilation) is reported apart.
3. **SciPy reference at equal quality**: a sample of decision problems (belief
   mean and covariance, UAV state at random ``(trial, step)`` of the warm run),
   solved by :func:`igtrack_jax.app.reference.solve_many` (multi-start SLSQP, one
   problem after another) and by ONE jitted ``vmap`` of
   :func:`igtrack_jax.planner.decide` (compiled apart). Both solvers get the
   *same starts*: the zero warm start (the closed loop's shifted previous plan is
   not recorded) and the constant bank fractions ``Config.bank_starts``; SciPy's
   random starts are switched off (``n_random = 0``, :data:`REFERENCE_RANDOM_STARTS`).
   We report decisions per second of each, the mean objective value ``J`` each
   reaches, the median ratio ``J_jax / J_scipy``, the share of problems where JAX
   is within 1% of SciPy (or better) and the speed ratio. The JAX values are also
   re-evaluated with the independent NumPy objective (a consistency check).
4. **Scaling** (``ig``): engine wall time against the trials ``N`` at fixed steps,
   and against the horizon ``H`` at fixed ``N``; every configuration compiled apart
   (``Config(max_horizon=H)``, no masking) and timed warm. The exponent is the
   least-squares slope on log-log axes; for ``N`` over the points ``N >= 10``
   only (``N = 1`` is dominated by per-call overhead).
5. **IG/KF cost ratio**: per decision (from 1. and 2.) and per objective
   evaluation (``jit(vmap(value_and_grad(objective)))`` and the value alone on a
   batch of random action sequences), beside the paper's claim (IG decides in
   about half the time of KF: 0.10-0.20 s against 0.22-0.29 s per decision, MATLAB
   fmincon, its Table 2) and its Table 1 operation counts.

7. **Several targets** (docs/multitarget.md): the multi-target closed loop at
   ``K = 3`` targets, ``pd = 0.9``, one false alarm per scan (:data:`MULTI_SETTING`),
   ``ig``, with ``gnn`` and with ``jpda``, at the section-1 sizes, compiled apart and
   timed warm, each beside a warm single-target ``ig`` run made just before it: the
   ratio of decisions per second (one decision plans for all three targets).

Timings on a shared machine are noisy; the machine, versions and planner settings
are recorded with the numbers. Compile times are those of the first compilation
in this process (``compile_cached`` marks a configuration some earlier call in
the process had already compiled). This is the study layer: it writes files and
shows a ``tqdm`` progress bar on a terminal (standard error), and prints nothing;
:func:`format_summary` gives the lines the CLI prints.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from igtrack_jax import engine, metrics, planner, scenarios
from igtrack_jax.app import measure, reference
from igtrack_jax.app.command import (
    Command,
    prepare_out_dir,
    report,
)
from igtrack_jax.app.common import PAPER_OBJECTIVES
from igtrack_jax.app.formats import json_dumps, write_files, write_text
from igtrack_jax.app.inputs import check_out_dir
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.simulate import simulate_batch_jit
from igtrack_jax.simulate import trial_keys as _trial_keys

__all__ = [
    "Sizes",
    "FULL",
    "QUICK",
    "TARGETS",
    "run_bench",
    "format_summary",
    "scaling_figure_files",
]

#: The group, horizon and seed of every measurement.
GROUP = "I"
HORIZON = 6
SEED = 0

#: SciPy's random starts, off: both solvers start from the same sequences.
REFERENCE_RANDOM_STARTS = 0

#: The earlier planner the default is timed against (section 0), side by side.
BASELINE_PRESET = "v0.1"

#: "Within 1%": ``J_jax >= (1 - tol) J_scipy`` (maximised) or ``<= (1 + tol) J_scipy``.
QUALITY_TOLERANCE = 0.01

#: Warm-up calls before the single-decision latency is timed (after the first call).
LATENCY_WARMUP = 3

#: The paper's claim (Table 2, MATLAB R2016b fmincon): seconds per decision.
PAPER_DECISION_TIME_S = {"ig": (0.10, 0.20), "kf": (0.22, 0.29)}
PAPER_TIME_RATIO = 0.5


def paper_operation_counts(horizon: int) -> dict[str, dict[str, int]]:
    """The paper's Table 1 operation counts of one objective evaluation over ``H`` steps.

    IG: ``30H - 2`` additions, ``59H`` multiplications; KF: ``273H - 1`` additions,
    ``635H`` multiplications, ``H`` sines and ``H`` cosines. ``total`` is their sum.
    """
    H = int(horizon)
    ig = {"additions": 30 * H - 2, "multiplications": 59 * H, "sin": 0, "cos": 0}
    kf = {"additions": 273 * H - 1, "multiplications": 635 * H, "sin": H, "cos": H}
    for d in (ig, kf):
        d["total"] = sum(d.values())
    return {"ig": ig, "kf": kf}


class Sizes(NamedTuple):
    """Problem sizes of one benchmark run.

    Attributes:
      trials, steps: the batched engine runs of section 1 (and the source of beliefs).
      latency_calls: timed single decisions per objective (section 2).
      reference_problems: decision problems per objective solved by both planners.
      jax_repeats: timed repeats of the vmapped JAX call (the median is reported).
      scaling_steps: steps of every scaling run.
      scaling_trials: the ``N`` of the trials scan (``H = 6``).
      scaling_horizons: the ``H`` of the horizon scan.
      scaling_fixed_trials: ``N`` of the horizon scan.
      fit_min_trials: smallest ``N`` in the trials fit.
      objective_batch: action sequences per objective-evaluation call (section 5).
      objective_repeats: timed calls per objective function (median reported).
    """

    trials: int
    steps: int
    latency_calls: int
    reference_problems: int
    jax_repeats: int
    scaling_steps: int
    scaling_trials: tuple
    scaling_horizons: tuple
    scaling_fixed_trials: int
    fit_min_trials: int
    objective_batch: int
    objective_repeats: int
    preset_repeats: int = 5


#: The full benchmark (the paper's Monte Carlo size in section 1).
FULL = Sizes(
    trials=200,
    steps=100,
    latency_calls=100,
    reference_problems=100,
    jax_repeats=5,
    scaling_steps=20,
    scaling_trials=(1, 10, 100, 1000),
    scaling_horizons=(1, 2, 4, 6, 8, 10),
    scaling_fixed_trials=100,
    fit_min_trials=10,
    objective_batch=1200,
    objective_repeats=30,
)

#: A smoke run (about a minute on two idle cores, most of it compilation). The
#: batched runs are also the ``N = 100, H = 6`` scaling point (one compilation),
#: and both fits have two points.
QUICK = Sizes(
    trials=100,
    steps=20,
    latency_calls=50,
    reference_problems=20,
    jax_repeats=3,
    scaling_steps=20,
    scaling_trials=(1, 10, 100),
    scaling_horizons=(3, 6),
    scaling_fixed_trials=100,
    fit_min_trials=10,
    objective_batch=1200,
    objective_repeats=20,
)

#: The multi-target setting of section 7: targets, detection probability, clutter rate.
MULTI_SETTING = dict(targets=3, pd=0.9, clutter_rate=1.0)
#: Section 7's target: multi-target decisions/s at least this share of single-target ones.
TARGET_MULTI_SHARE = 1.0 / 3.0

#: The targets of ``bench.md``: key -> description.
TARGETS = {
    "batched_ig_decisions_per_s": "batched ig, H = 6: >= 10,000 decisions/s",
    "speedup_vs_scipy": ">= 100x SciPy decisions/s at equal or better mean objective "
    "(each objective)",
    "single_decision_latency": "single warm decision (median) <= 2 ms (each objective)",
    "compile_time": "compile <= 15 s per configuration (the slowest one)",
    "scaling_exponents": "scaling exponents near 1 (0.8 <= exponent <= 1.2, N and H)",
    "speedup_vs_baseline": "default planner >= 2.3x the v0.1 preset's ig decisions/s "
    "(section 0, wall), at no fewer problems within 1% of SLSQP",
    "default_decisions_per_s": "default planner >= 20,000 ig and >= 15,000 kf decisions/s "
    "(section 0, wall, one device; full size: 200 x 100)",
    "multitarget_share": "3 targets, pd 0.9, clutter 1: >= 1/3 of the single-target ig "
    "decisions/s (section 7, each association)",
}
TARGET_BASELINE_SPEEDUP = 2.3
TARGET_DECISIONS_PER_S = 10_000.0
#: Section 0's default planner, decisions per wall second, per objective.
TARGET_DEFAULT_DECISIONS_PER_S = {"ig": 20_000.0, "kf": 15_000.0}
TARGET_SPEEDUP = 100.0
TARGET_LATENCY_S = 2e-3
TARGET_COMPILE_S = 15.0
TARGET_EXPONENT = (0.8, 1.2)


# --------------------------------------------------------------------------- helpers


def _out_dir(out_dir) -> Path:
    """Validate and create the output directory; ConfigError naming ``out``."""
    return check_out_dir(out_dir, "out")


def _check_sizes(sizes: Sizes) -> Sizes:
    if not isinstance(sizes, Sizes):
        raise TypeError(f"_sizes: expected Sizes, got {type(sizes).__name__}")
    for name in (
        "trials",
        "steps",
        "latency_calls",
        "reference_problems",
        "jax_repeats",
        "scaling_steps",
        "scaling_fixed_trials",
        "objective_batch",
        "objective_repeats",
    ):
        if int(getattr(sizes, name)) < 1:
            raise ValueError(f"_sizes.{name}: must be >= 1")
    if len([n for n in sizes.scaling_trials if n >= sizes.fit_min_trials]) < 2:
        raise ValueError("_sizes.scaling_trials: need two values >= fit_min_trials")
    if len(sizes.scaling_horizons) < 2 or max(sizes.scaling_horizons) < 1:
        raise ValueError("_sizes.scaling_horizons: need two horizons >= 1")
    if sizes.reference_problems > sizes.trials * sizes.steps:
        raise ValueError("_sizes.reference_problems: more than trials * steps beliefs")
    return sizes


def _version() -> str:
    from igtrack_jax import __version__

    return __version__


def machine_info() -> dict[str, Any]:
    """:func:`igtrack_jax.app.measure.machine_info` plus the load average at the end."""
    from igtrack_jax.app import xla_threads

    return {
        **measure.machine_info(),
        "load_average": _load_average(),
        "xla_cpu_threads": xla_threads.applied_threads(),
    }


def _load_average() -> list[float] | None:
    """The 1, 5 and 15-minute load averages (a shared machine's timings are noisy)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def planner_info(config: Config) -> dict[str, Any]:
    """The planner settings used throughout (``config.planner``), the filter, the
    number of starts and the warm start."""
    out = {"filter": config.filter, **config.planner.to_dict()}
    out["starts"] = config.planner.starts
    out["warm_start"] = "zeros in sections 2, 3, 5 (the closed loop uses its shifted plan)"
    return out


def _percentile(xs: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs, dtype=float), q))


def _fit_exponent(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Least-squares slope of ``log y`` against ``log x``."""
    lx, ly = np.log(np.asarray(xs, dtype=float)), np.log(np.asarray(ys, dtype=float))
    slope, _ = np.polyfit(lx, ly, 1)
    return float(slope)


def _ratio(a: float, b: float) -> float:
    return float(a) / float(b) if b > 0 else float("inf")


def _engine_config(objective: str, trials: int, steps: int, horizon: int) -> Config:
    return Config(
        objective=objective, max_horizon=int(horizon), trials=int(trials), steps=int(steps)
    )


def _engine_twice(
    objective: str, trials: int, steps: int, horizon: int, cache: dict
) -> dict[str, Any]:
    """Compile-and-run, then the warm run, of one engine configuration (memoised in
    ``cache`` by the configuration, so the quick run's shared points compile once)."""
    key = (objective, int(trials), int(steps), int(horizon))
    if key in cache:
        return cache[key]
    scenario, params = scenarios.group_scenario(GROUP), scenarios.group_params(GROUP)
    config = _engine_config(objective, trials, steps, horizon)
    first = engine.run(scenario, params, config, seed=SEED)
    warm = engine.run(scenario, params, config, seed=SEED)
    out = {
        "objective": objective,
        "trials": int(trials),
        "steps": int(steps),
        "horizon": int(horizon),
        "decisions": int(warm.decisions),
        "compile_time_s": float(first.compile_time_s),
        "compile_cached": not bool(getattr(first, "compiled_now", first.compile_time_s > 0)),
        "first_run_time_s": float(first.run_time_s),
        "run_time_s": float(warm.run_time_s),
        "decision_time_s": float(warm.decision_time_s),
        "decisions_per_s": _ratio(warm.decisions, warm.run_time_s),
        "_trajectory": warm.trajectory,
    }
    cache[key] = out
    return out


def _public(d: dict) -> dict:
    return {k: v for k, v in d.items() if not k.startswith("_")}


def _belief_indices(rng: np.random.Generator, trials: int, steps: int, n: int):
    """``n`` distinct random ``(trial, step)`` pairs (``n <= trials * steps``)."""
    flat = rng.choice(trials * steps, size=n, replace=False)
    return [(int(i // steps), int(i % steps)) for i in flat]


# --------------------------------------------------------------------------- stages


def _latency(traj, objective: str, calls: int, rng) -> dict[str, Any]:
    """Median and p90 of warm single decisions on closed-loop beliefs
    (:func:`igtrack_jax.app.measure.decision_latency`)."""
    params = scenarios.group_params(GROUP)
    config = Config(objective=objective, max_horizon=HORIZON)
    n_trials, n_steps = traj.estimate.shape[:2]
    idx = _belief_indices(rng, n_trials, n_steps, min(calls, n_trials * n_steps))
    beliefs = [(traj.estimate[n, k], traj.estimate_cov[n, k], traj.uav[n, k]) for n, k in idx]
    return measure.decision_latency(beliefs, params, config, calls=calls, warmup=LATENCY_WARMUP)


def _reference_settings() -> dict[str, Any]:
    """The SLSQP settings :func:`reference.solve` uses by default (maxiter, ftol)."""
    import inspect

    sig = inspect.signature(reference.solve).parameters
    return {k: sig[k].default for k in ("maxiter", "ftol") if k in sig}


def _reference(traj, objective: str, n: int, repeats: int, rng) -> dict[str, Any]:
    """The same closed-loop decision problems, SciPy SLSQP vs one vmapped JAX call."""
    params = scenarios.group_params(GROUP)
    config = Config(objective=objective, max_horizon=HORIZON)
    n_trials, n_steps = traj.estimate.shape[:2]
    idx = _belief_indices(rng, n_trials, n_steps, n)
    mean = np.stack([traj.estimate[i, k] for i, k in idx])
    cov = np.stack([traj.estimate_cov[i, k] for i, k in idx])
    uav = np.stack([traj.uav[i, k] for i, k in idx])
    warm = np.zeros((n, HORIZON, 2))

    # JAX: one vmapped call, compiled apart, timed warm (median of `repeats`).
    args = (
        jnp.asarray(mean),
        jnp.asarray(cov),
        jnp.asarray(uav),
        jnp.asarray(warm),
        jnp.asarray(HORIZON),
        scenarios.stack([params] * n),
    )
    compile_s, jax_time, res = measure.time_compiled(planner.decide_many_jit, args, repeats, config)
    J_jax = np.asarray(res.value, dtype=float)
    actions_jax = np.asarray(res.actions, dtype=float)
    base_config = config.replace(planner=PlannerConfig.preset(BASELINE_PRESET))
    _, base_time, base_res = measure.time_compiled(
        planner.decide_many_jit, args, repeats, base_config
    )
    J_base = np.asarray(base_res.value, dtype=float)

    # SciPy: the same problems and the same starts (zero warm start + bank fractions).
    problems = [
        dict(mean=mean[j], cov=cov[j], uav=uav[j], horizon=HORIZON, params=params) for j in range(n)
    ]
    many = reference.solve_many(
        problems, objective, warm=np.zeros((HORIZON, 2)), n_random=REFERENCE_RANDOM_STARTS
    )
    J_ref = np.asarray(many.values, dtype=float)

    # Consistency: the JAX plans' values by the independent NumPy objective.
    J_check = np.array(
        [
            float(reference.value(objective, actions_jax[j], mean[j], cov[j], uav[j], params))
            for j in range(n)
        ]
    )
    check_err = float(np.max(np.abs(J_check - J_jax) / np.maximum(np.abs(J_check), 1e-300)))

    maximize = OBJECTIVES[objective].maximize
    ratio = J_jax / J_ref
    if maximize:
        within = J_jax >= (1.0 - QUALITY_TOLERANCE) * J_ref
        better = J_jax > (1.0 + QUALITY_TOLERANCE) * J_ref
        mean_ok = float(np.mean(J_jax)) >= (1.0 - QUALITY_TOLERANCE) * float(np.mean(J_ref))
    else:
        within = J_jax <= (1.0 + QUALITY_TOLERANCE) * J_ref
        better = J_jax < (1.0 - QUALITY_TOLERANCE) * J_ref
        mean_ok = float(np.mean(J_jax)) <= (1.0 + QUALITY_TOLERANCE) * float(np.mean(J_ref))
    jax_dps = _ratio(n, jax_time)
    scipy_dps = _ratio(n, many.time_s)
    base_within = (
        J_base >= (1.0 - QUALITY_TOLERANCE) * J_ref
        if maximize
        else J_base <= (1.0 + QUALITY_TOLERANCE) * J_ref
    )
    return {
        "problems": int(n),
        "sense": "maximise" if maximize else "minimise",
        "starts": config.planner.starts,
        "jax": {
            "compile_time_s": compile_s,
            "time_s": jax_time,
            "repeats": int(repeats),
            "decisions_per_s": jax_dps,
            "mean_value": float(np.mean(J_jax)),
        },
        "scipy": {
            "time_s": float(many.time_s),
            "decisions_per_s": scipy_dps,
            "mean_value": float(np.mean(J_ref)),
            "mean_nfev": float(np.mean([r.nfev for r in many.results])),
            "random_starts": REFERENCE_RANDOM_STARTS,
            **_reference_settings(),
        },
        "speed_ratio": _ratio(jax_dps, scipy_dps),
        "median_value_ratio": float(np.median(ratio)),
        "geometric_mean_value_ratio": float(np.exp(np.mean(np.log(ratio)))),
        "share_within_1pct": float(np.mean(within)),
        "share_jax_better_by_1pct": float(np.mean(better)),
        "mean_value_equal_or_better": bool(mean_ok),
        "jax_value_check_max_rel_err": check_err,
        "baseline": {
            "preset": BASELINE_PRESET,
            "time_s": float(base_time),
            "decisions_per_s": _ratio(n, base_time),
            "mean_value": float(np.mean(J_base)),
            "median_value_ratio": float(np.median(J_base / J_ref)),
            "share_within_1pct": float(np.mean(base_within)),
        },
    }


def _scaling(sizes: Sizes, cache: dict, bar) -> dict[str, Any]:
    """Engine wall time vs ``N`` (``H = 6``) and vs ``H`` (``N`` fixed), ``ig``, warm."""
    K = sizes.scaling_steps
    trial_points = []
    for N in sizes.scaling_trials:
        bar.set_postfix_str(f"N = {N}")
        trial_points.append(_public(_engine_twice("ig", N, K, HORIZON, cache)))
        bar.update(1)
    horizon_points = []
    for H in sizes.scaling_horizons:
        bar.set_postfix_str(f"H = {H}")
        horizon_points.append(_public(_engine_twice("ig", sizes.scaling_fixed_trials, K, H, cache)))
        bar.update(1)
    fit_n = [p for p in trial_points if p["trials"] >= sizes.fit_min_trials]
    # H = 1 is degenerate (constant objective, no Newton polish): fit over H >= 2
    fit_h = [p for p in horizon_points if p["horizon"] >= 2]
    if len(fit_h) < 2:
        fit_h = horizon_points
    return {
        "objective": "ig",
        "steps": K,
        "trials": {
            "horizon": HORIZON,
            "points": trial_points,
            "exponent": _fit_exponent(
                [p["trials"] for p in fit_n], [p["run_time_s"] for p in fit_n]
            ),
            "fit_over": [p["trials"] for p in fit_n],
            "note": f"least squares on log-log over N >= {sizes.fit_min_trials}; "
            "N = 1 is dominated by per-call overhead",
        },
        "horizon": {
            "trials": sizes.scaling_fixed_trials,
            "points": horizon_points,
            "exponent": _fit_exponent(
                [p["horizon"] for p in fit_h], [p["run_time_s"] for p in fit_h]
            ),
            "fit_over": [p["horizon"] for p in fit_h],
            "note": "least squares on log-log over H >= 2 (H = 1 is degenerate: a constant "
            "objective, no Newton polish); each H compiled with max_horizon = H "
            "(no masked work); the Newton polish's Hessian has 2(H-1) directions, "
            "so its cost grows faster than linearly",
        },
    }


def _objective_costs(traj, batch: int, repeats: int, rng) -> dict[str, Any]:
    """Time of one objective evaluation (value and gradient; value alone), per sequence."""
    params = scenarios.group_params(GROUP)
    n, k = _belief_indices(rng, traj.estimate.shape[0], traj.estimate.shape[1], 1)[0]
    mean, cov, uav = (
        jnp.asarray(traj.estimate[n, k]),
        jnp.asarray(traj.estimate_cov[n, k]),
        jnp.asarray(traj.uav[n, k]),
    )
    scale = np.array([float(params.accel_max), float(params.bank_max)])
    actions = jnp.asarray(rng.uniform(-1.0, 1.0, size=(batch, HORIZON, 2)) * scale)
    horizon = jnp.asarray(HORIZON)
    out: dict[str, Any] = {
        "batch": int(batch),
        "repeats": int(repeats),
        "belief": {"trial": n, "step": k},
    }
    for name in PAPER_OBJECTIVES:
        fn = OBJECTIVES[name].fn
        in_axes = (0, None, None, None, None, None)
        vg = jax.jit(jax.vmap(jax.value_and_grad(fn), in_axes=in_axes))
        v = jax.jit(jax.vmap(fn, in_axes=in_axes))
        args = (actions, mean, cov, uav, horizon, params)
        c_vg, t_vg, _ = measure.time_compiled(vg, args, repeats)
        c_v, t_v, _ = measure.time_compiled(v, args, repeats)
        out[name] = {
            "value_and_grad": {
                "compile_time_s": c_vg,
                "batch_time_s": t_vg,
                "per_evaluation_s": t_vg / batch,
            },
            "value": {"compile_time_s": c_v, "batch_time_s": t_v, "per_evaluation_s": t_v / batch},
        }
    return out


def _cost_ratios(eng, lat, evals) -> dict[str, Any]:
    ops = paper_operation_counts(HORIZON)
    paper_ig, paper_kf = PAPER_DECISION_TIME_S["ig"], PAPER_DECISION_TIME_S["kf"]
    return {
        "per_decision_batched": _ratio(eng["ig"]["decision_time_s"], eng["kf"]["decision_time_s"]),
        "per_decision_single": _ratio(lat["ig"]["median_s"], lat["kf"]["median_s"]),
        "per_evaluation_value_and_grad": _ratio(
            evals["ig"]["value_and_grad"]["per_evaluation_s"],
            evals["kf"]["value_and_grad"]["per_evaluation_s"],
        ),
        "per_evaluation_value": _ratio(
            evals["ig"]["value"]["per_evaluation_s"], evals["kf"]["value"]["per_evaluation_s"]
        ),
        "paper": {
            "claim_time_ratio": PAPER_TIME_RATIO,
            "decision_time_s": {k: list(v) for k, v in PAPER_DECISION_TIME_S.items()},
            "decision_time_ratio_range": [paper_ig[0] / paper_kf[1], paper_ig[1] / paper_kf[0]],
            "table1_operations_H6": ops,
            "table1_total_ratio": ops["ig"]["total"] / ops["kf"]["total"],
            "table1_multiplication_ratio": (
                ops["ig"]["multiplications"] / ops["kf"]["multiplications"]
            ),
        },
    }


def _versus_baseline(sizes: Sizes, eng: dict, ref: dict) -> dict[str, Any]:
    """Section 0: the batched engine (group I, ``sizes.trials x steps``) with the
    default planner and with :data:`BASELINE_PRESET`, both compiled first, then
    timed in alternation (``sizes.preset_repeats`` warm runs each, process CPU time
    beside wall time); the ratio of the medians is the speed-up. Quality: the
    section-3 problems solved by both, against SLSQP."""
    scenario, params = scenarios.group_scenario(GROUP), scenarios.group_params(GROUP)
    out: dict[str, Any] = {"baseline_preset": BASELINE_PRESET}
    for o in PAPER_OBJECTIVES:
        base = _engine_config(o, sizes.trials, sizes.steps, HORIZON)
        configs = {
            "default": base,
            BASELINE_PRESET: base.replace(planner=PlannerConfig.preset(BASELINE_PRESET)),
        }
        args = engine._as_arrays(
            (_trial_keys(SEED, sizes.trials), scenario, params, jnp.asarray(HORIZON))
        )
        exes = {k: engine.compiled(simulate_batch_jit, args, c) for k, c in configs.items()}
        wall = {k: [] for k in configs}
        cpu = {k: [] for k in configs}
        for k, (exe, _, _) in exes.items():  # one untimed warm-up each
            jax.block_until_ready(exe(*args))
        for _ in range(sizes.preset_repeats):
            for k, (exe, _, _) in exes.items():
                t0, c0 = time.perf_counter(), time.process_time()
                jax.block_until_ready(exe(*args))
                wall[k].append(time.perf_counter() - t0)
                cpu[k].append(time.process_time() - c0)
        decisions = sizes.trials * sizes.steps
        row: dict[str, Any] = {}
        for k in configs:
            w, c = float(np.median(wall[k])), float(np.median(cpu[k]))
            row[k] = {
                "decisions_per_s": _ratio(decisions, w),
                "decisions_per_cpu_s": _ratio(decisions, c),
                "median_wall_s": w,
                "median_cpu_s": c,
                "wall_s": wall[k],
                "cpu_s": cpu[k],
                "compile_time_s": float(exes[k][1]),
            }
        row["default"]["share_within_1pct"] = ref[o]["share_within_1pct"]
        row["default"]["median_value_ratio"] = ref[o]["median_value_ratio"]
        row[BASELINE_PRESET]["share_within_1pct"] = ref[o]["baseline"]["share_within_1pct"]
        row[BASELINE_PRESET]["median_value_ratio"] = ref[o]["baseline"]["median_value_ratio"]
        row["speedup_wall"] = _ratio(
            row["default"]["decisions_per_s"], row[BASELINE_PRESET]["decisions_per_s"]
        )
        row["speedup_cpu"] = _ratio(
            row["default"]["decisions_per_cpu_s"], row[BASELINE_PRESET]["decisions_per_cpu_s"]
        )
        row["decisions"] = decisions
        out[o] = row
    return out


#: Planner ablations of the breakdown (section 6): name -> PlannerConfig changes. Each
#: adds one stage to the previous, so the differences are the stages' costs.
BREAKDOWN = (
    (
        "filter, simulation and exact selection of the starts",
        dict(iterations=0, newton_iterations=0),
    ),
    ("+ projected Adam (all starts)", dict(newton_iterations=0)),
    ("+ Newton polish if the objective has one (the default planner)", dict()),
)
#: The default planner with a float64 search (``PlannerConfig.dtype``).
SPEED_MODE = ("default planner, float64 search", dict(dtype="float64"))


def _breakdown(
    sizes: Sizes, eng: dict, objectives: Sequence[str], speed_mode: bool, bar
) -> dict[str, Any]:
    """Where a decision's time goes: the engine (group I, ``sizes.trials x steps``)
    with the planner's stages added one by one, warm runs, compile apart."""
    scenario, params = scenarios.group_scenario(GROUP), scenarios.group_params(GROUP)
    out: dict[str, Any] = {}
    for o in objectives:
        rows = []
        variants = list(BREAKDOWN) + ([SPEED_MODE] if speed_mode else [])
        for name, changes in variants:
            bar.set_postfix_str(f"breakdown {o}: {name}")
            if not changes and o in eng:  # the default planner: section 1's run
                t, c = eng[o]["decision_time_s"], eng[o]["compile_time_s"]
            else:
                config = _engine_config(o, sizes.trials, sizes.steps, HORIZON)
                config = config.replace(planner=config.planner.replace(**changes))
                first = engine.run(scenario, params, config, seed=SEED)
                warm = engine.run(scenario, params, config, seed=SEED)
                t, c = warm.decision_time_s, first.compile_time_s
            rows.append(
                {
                    "stage": name,
                    "changes": changes,
                    "decision_time_s": float(t),
                    "compile_time_s": float(c),
                }
            )
        base = 0.0
        for row in rows[: len(BREAKDOWN)]:
            row["stage_time_s"] = row["decision_time_s"] - base
            base = row["decision_time_s"]
        out[o] = rows
        bar.update(1)
    return out


def _multitarget(sizes: Sizes, bar=None) -> dict[str, Any]:
    """Section 7: the multi-target loop beside the single-target one (module docstring)."""
    from igtrack_jax import multitarget as mt
    from igtrack_jax.clutter import Sensor, as_sensor
    from igtrack_jax.targets import MultiScenario, group_layout

    K = MULTI_SETTING["targets"]
    scenario = group_layout(GROUP, K)
    scenario = MultiScenario(
        *(jnp.asarray(x, jnp.int32 if i == 2 else float) for i, x in enumerate(scenario))
    )
    params = scenarios.group_params(GROUP)
    sensor = Sensor(
        *(
            jnp.asarray(x, dtype=float)
            for x in as_sensor(pd=MULTI_SETTING["pd"], clutter_rate=MULTI_SETTING["clutter_rate"])
        )
    )
    keys = _trial_keys(SEED, sizes.trials)
    h = jnp.asarray(HORIZON)
    single_scenario = scenarios.group_scenario(GROUP)
    single_config = _engine_config("ig", sizes.trials, sizes.steps, HORIZON)
    out: dict[str, Any] = {
        **MULTI_SETTING,
        "objective": "ig",
        "trials": sizes.trials,
        "steps": sizes.steps,
        "associations": {},
    }
    for a in ("gnn", "jpda"):
        if bar is not None:
            bar.set_postfix_str(f"several targets, {a}")
        config = mt.MultiConfig(
            objective="ig",
            association=a,
            max_horizon=HORIZON,
            trials=sizes.trials,
            steps=sizes.steps,
        )
        t0 = time.perf_counter()
        compiled = mt.simulate_multitarget_batch_jit.lower(
            keys, scenario, params, sensor, h, config=config
        ).compile()
        compile_s = time.perf_counter() - t0
        single = engine.run(single_scenario, params, single_config, seed=SEED)  # warm
        t0 = time.perf_counter()
        res = jax.block_until_ready(compiled(keys, scenario, params, sensor, h))
        run_s = time.perf_counter() - t0
        gospa = float(np.asarray(res.gospa).mean())
        decisions = sizes.trials * sizes.steps
        multi_dps = _ratio(decisions, run_s)
        single_dps = _ratio(single.decisions, single.run_time_s)
        out["associations"][a] = {
            "compile_time_s": compile_s,
            "run_time_s": run_s,
            "decisions_per_s": multi_dps,
            "single_target_decisions_per_s": single_dps,
            "share_of_single": _ratio(multi_dps, single_dps),
            "mean_gospa_m": gospa,
        }
        if bar is not None:
            bar.update(1)
    return out


def _targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    eng, lat, ref, sc = (
        result["engine"],
        result["latency"],
        result["reference"],
        result["scaling"],
    )
    compiles = [("engine " + o, eng[o]["compile_time_s"]) for o in PAPER_OBJECTIVES]
    compiles += [
        (f"scaling N={p['trials']} H={p['horizon']}", p["compile_time_s"])
        for p in sc["trials"]["points"] + sc["horizon"]["points"]
    ]
    compiles += [("plan " + o, lat[o]["first_call_s"]) for o in PAPER_OBJECTIVES]
    compiles += [("vmapped plan " + o, ref[o]["jax"]["compile_time_s"]) for o in PAPER_OBJECTIVES]
    worst_name, worst = max(compiles, key=lambda c: c[1])
    speed = {o: ref[o]["speed_ratio"] for o in PAPER_OBJECTIVES}
    quality = {o: ref[o]["mean_value_equal_or_better"] for o in PAPER_OBJECTIVES}
    lat_s = {o: lat[o]["median_s"] for o in PAPER_OBJECTIVES}
    lo, hi = TARGET_EXPONENT
    exps = {"N": sc["trials"]["exponent"], "H": sc["horizon"]["exponent"]}
    dps = eng["ig"]["decisions_per_s"]
    vs = result["versus_baseline"]
    return [
        {
            "key": "batched_ig_decisions_per_s",
            "target": TARGETS["batched_ig_decisions_per_s"],
            "measured": f"{dps:,.0f} decisions/s",
            "met": bool(dps >= TARGET_DECISIONS_PER_S),
        },
        {
            "key": "speedup_vs_scipy",
            "target": TARGETS["speedup_vs_scipy"],
            "measured": ", ".join(
                f"{o}: {speed[o]:,.0f}x, mean J {'ok' if quality[o] else 'worse'}"
                for o in PAPER_OBJECTIVES
            ),
            "met": bool(all(speed[o] >= TARGET_SPEEDUP and quality[o] for o in PAPER_OBJECTIVES)),
        },
        {
            "key": "single_decision_latency",
            "target": TARGETS["single_decision_latency"],
            "measured": ", ".join(f"{o}: {1e3 * lat_s[o]:.2f} ms" for o in PAPER_OBJECTIVES),
            "met": bool(all(t <= TARGET_LATENCY_S for t in lat_s.values())),
        },
        {
            "key": "compile_time",
            "target": TARGETS["compile_time"],
            "measured": f"{worst:.1f} s ({worst_name})",
            "met": bool(worst <= TARGET_COMPILE_S),
        },
        {
            "key": "speedup_vs_baseline",
            "target": TARGETS["speedup_vs_baseline"],
            "measured": ", ".join(
                f"{o}: {vs[o]['speedup_wall']:.2f}x wall, {vs[o]['speedup_cpu']:.2f}x CPU, within "
                f"1% {100 * vs[o]['default']['share_within_1pct']:.0f}% vs "
                f"{100 * vs[o][vs['baseline_preset']]['share_within_1pct']:.0f}%"
                for o in PAPER_OBJECTIVES
            ),
            "met": bool(
                vs["ig"]["speedup_wall"] >= TARGET_BASELINE_SPEEDUP
                and all(
                    vs[o]["default"]["share_within_1pct"]
                    >= vs[o][vs["baseline_preset"]]["share_within_1pct"]
                    for o in PAPER_OBJECTIVES
                )
            ),
        },
        {
            "key": "default_decisions_per_s",
            "target": TARGETS["default_decisions_per_s"],
            "measured": ", ".join(
                f"{o}: {vs[o]['default']['decisions_per_s']:,.0f} decisions/s"
                for o in PAPER_OBJECTIVES
            ),
            "met": bool(
                all(
                    vs[o]["default"]["decisions_per_s"] >= TARGET_DEFAULT_DECISIONS_PER_S[o]
                    for o in PAPER_OBJECTIVES
                )
            ),
        },
        {
            "key": "multitarget_share",
            "target": TARGETS["multitarget_share"],
            "measured": ", ".join(
                f"{a}: {x['share_of_single']:.2f} ({_int(x['decisions_per_s'])} vs "
                f"{_int(x['single_target_decisions_per_s'])} decisions/s)"
                for a, x in result["multitarget"]["associations"].items()
            ),
            "met": bool(
                all(
                    x["share_of_single"] >= TARGET_MULTI_SHARE
                    for x in result["multitarget"]["associations"].values()
                )
            ),
        },
        {
            "key": "scaling_exponents",
            "target": TARGETS["scaling_exponents"],
            "measured": ", ".join(f"{k}: {v:.2f}" for k, v in exps.items()),
            "met": bool(all(lo <= v <= hi for v in exps.values())),
        },
    ]


# --------------------------------------------------------------------------- entry


def run_bench(
    out_dir, *, quick: bool = False, quiet: bool = False, _sizes: Sizes | None = None
) -> dict[str, Any]:
    """Run the whole benchmark in this process; write ``bench.json``, ``bench.md``,
    ``bench_scaling.png`` and ``bench_scaling.pdf`` to ``out_dir``.

    Args:
      out_dir: output directory (created if missing).
      quick: the small sizes :data:`QUICK` instead of :data:`FULL`.
      quiet: no progress bar (it is also hidden when standard error is no terminal).
      _sizes: explicit :class:`Sizes` (tests), overriding ``quick``.

    Returns:
      The result dictionary written to ``bench.json``.

    Raises:
      ConfigError: naming ``out`` if ``out_dir`` is a file or cannot be created.
    """
    t_start = time.perf_counter()
    load_start = _load_average()
    out = _out_dir(out_dir)
    sizes = _check_sizes(_sizes if _sizes is not None else (QUICK if quick else FULL))
    rng = np.random.default_rng(SEED)
    cache: dict = {}
    n_scaling = len(sizes.scaling_trials) + len(sizes.scaling_horizons)
    # the stage breakdown costs three compilations per objective: full mode only
    breakdown_objectives = () if quick or _sizes is not None else PAPER_OBJECTIVES
    stages = 2 + 2 + 2 + 1 + n_scaling + 1 + len(breakdown_objectives) + 2
    bar = tqdm(
        total=stages,
        desc="igtrack bench",
        unit="stage",
        leave=False,
        disable=bool(quiet) or not sys.stderr.isatty(),
    )
    try:
        eng, lat, ref = {}, {}, {}
        for o in PAPER_OBJECTIVES:
            bar.set_postfix_str(f"engine {o}")
            eng[o] = _engine_twice(o, sizes.trials, sizes.steps, HORIZON, cache)
            bar.update(1)
        for o in PAPER_OBJECTIVES:
            bar.set_postfix_str(f"latency {o}")
            lat[o] = _latency(eng[o]["_trajectory"], o, sizes.latency_calls, rng)
            bar.update(1)
        for o in PAPER_OBJECTIVES:
            bar.set_postfix_str(f"SciPy vs JAX {o}")
            ref[o] = _reference(
                eng[o]["_trajectory"], o, sizes.reference_problems, sizes.jax_repeats, rng
            )
            bar.update(1)
        bar.set_postfix_str(f"default vs {BASELINE_PRESET}")
        versus = _versus_baseline(sizes, eng, ref)
        bar.update(1)
        scaling = _scaling(sizes, cache, bar)
        bar.set_postfix_str("objective evaluations")
        evals = _objective_costs(
            eng["ig"]["_trajectory"], sizes.objective_batch, sizes.objective_repeats, rng
        )
        bar.update(1)
        breakdown = _breakdown(
            sizes, eng, breakdown_objectives, speed_mode=not quick and _sizes is None, bar=bar
        )
        multi = _multitarget(sizes, bar)
    finally:
        bar.close()

    engine_out = {}
    for o in PAPER_OBJECTIVES:
        traj = eng[o]["_trajectory"]
        engine_out[o] = {
            **_public(eng[o]),
            "avg_tracking_error_m": float(metrics.avg_tracking_error(traj.error)),
        }
    result: dict[str, Any] = {
        "version": _version(),
        "mode": "custom" if _sizes is not None else ("quick" if quick else "full"),
        "group": GROUP,
        "horizon": HORIZON,
        "seed": SEED,
        "machine": {**machine_info(), "load_average_at_start": load_start},
        "planner": planner_info(Config()),
        "sizes": {k: (list(v) if isinstance(v, tuple) else v) for k, v in sizes._asdict().items()},
        "versus_baseline": versus,
        "engine": engine_out,
        "latency": lat,
        "reference": ref,
        "scaling": scaling,
        "objective_evaluation": evals,
        "breakdown": breakdown,
        "multitarget": multi,
    }
    result["cost_ratio"] = _cost_ratios(engine_out, lat, evals)
    result["targets"] = _targets(result)
    result["files"] = ["bench.json", "bench.md", f"{FIGURE}.png", f"{FIGURE}.pdf"]
    result["wall_time_s"] = time.perf_counter() - t_start

    text = json_dumps(result)  # serialise (and check finiteness) before any write
    write_files(scaling_figure_files(scaling, out))
    write_text(out / "bench.md", _markdown(result))
    write_text(out / "bench.json", text)
    return result


# --------------------------------------------------------------------------- output

#: File stem of the benchmark's figure (written as ``.png`` and ``.pdf``).
FIGURE = "bench_scaling"


def scaling_figure_files(scaling: dict[str, Any], out_dir) -> dict[Path, bytes]:
    """The scaling figure, serialised: ``{out_dir/bench_scaling.png: bytes,
    out_dir/bench_scaling.pdf: bytes}`` (for :func:`igtrack_jax.app.formats.write_files`).

    Drawn from the ``scaling`` section alone, so a saved ``bench.json`` redraws it
    without measuring anything: ``scaling_figure_files(json.load(f)["scaling"], DIR)``.
    The PNG is at the figure's own resolution (:data:`igtrack_jax.app.plots.DPI`).

    Args:
      scaling: ``result["scaling"]`` of :func:`run_bench` (or of ``bench.json``).
      out_dir: the directory of the two files.
    """
    from igtrack_jax.app.plots import DPI, figure_files

    return figure_files(_scaling_figure(scaling), Path(out_dir) / FIGURE, dpi=DPI)


def _scaling_figure(scaling: dict[str, Any]):
    """Warm wall time vs ``N`` and vs ``H`` (log-log), with the fitted power laws."""
    from matplotlib.figure import Figure

    from igtrack_jax.app.plots import DPI, OBJECTIVE_COLORS, plain_log_axis

    fig = Figure(figsize=(9.0, 3.8), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, 2)
    color = OBJECTIVE_COLORS.get("ig", "tab:blue")
    panels = (
        (
            "trials",
            "trials",
            "trials N",
            f"H = {scaling['trials']['horizon']}, {scaling['steps']} steps",
        ),
        (
            "horizon",
            "horizon",
            "planning horizon H",
            f"N = {scaling['horizon']['trials']}, {scaling['steps']} steps",
        ),
    )
    for ax, (section, field, xlabel, title) in zip(axes, panels):
        s = scaling[section]
        x = np.array([p[field] for p in s["points"]], dtype=float)
        y = np.array([p["run_time_s"] for p in s["points"]], dtype=float)
        ax.loglog(x, y, "o-", color=color, label="IG engine (warm run)")
        fx = np.array(s["fit_over"], dtype=float)
        fy = np.array([p["run_time_s"] for p in s["points"] if p[field] in s["fit_over"]])
        c = np.exp(np.mean(np.log(fy)) - s["exponent"] * np.mean(np.log(fx)))
        grid = np.geomspace(fx.min(), fx.max(), 20)
        ax.loglog(
            grid,
            c * grid ** s["exponent"],
            "--",
            color="k",
            lw=1,
            label=f"fit: exponent {s['exponent']:.2f}",
        )
        plain_log_axis(ax.yaxis)
        ax.set_xticks(x, [f"{v:g}" for v in x])  # the measured points
        ax.set_xticks([], minor=True)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("wall time of the batch [s]")
        ax.set_title(f"Engine time vs {xlabel.split()[-1]} ({title})", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def _ms(seconds: float) -> str:
    """Milliseconds, three significant digits, zeros kept (``2.00``, ``0.171``, ``123``)."""
    return f"{1e3 * seconds:#.3g}".rstrip(".")


def _g(x: float) -> str:
    return f"{x:.3g}"


def _int(x: float) -> str:
    return f"{x:,.0f}"


def _markdown(r: dict[str, Any]) -> str:
    m, pl, eng, lat, ref = r["machine"], r["planner"], r["engine"], r["latency"], r["reference"]
    sc, ev, cr = r["scaling"], r["objective_evaluation"], r["cost_ratio"]
    L = [f"# igtrack bench ({r['mode']} mode)", ""]
    if r["mode"] != "full":
        L += [
            f"**{r['mode'].capitalize()} mode**: small sizes, a smoke run; the full "
            "benchmark is `igtrack bench --out DIR`.",
            "",
        ]
    L += [
        f"igtrack_jax {r['version']}; group {r['group']}, H = {r['horizon']}, seed {r['seed']}; "
        f"wall time {r['wall_time_s']:.1f} s.",
        "",
        f"Machine: {m['platform']}, {m['cpu_count']} CPUs ({m['processor']}); Python "
        f"{m['python']}, jax {m['jax_version']}, jaxlib {m['jaxlib_version']}, backend "
        f"{m['backend']}, devices {', '.join(m['devices'])}, dtype {m['dtype']}; XLA:CPU "
        f"runtime threads {m.get('xla_cpu_threads') or 'XLA default (one per CPU)'}; load average "
        f"(1, 5, 15 min) {m['load_average_at_start']} at the start, {m['load_average']} at "
        "the end.",
        "",
        f"Planner settings (`Config`, default): {pl['starts']} starts; "
        + ", ".join(f"{k} = {v}" for k, v in pl.items() if k not in ("starts", "warm_start"))
        + ".",
        "",
        "## Targets",
        "",
        "| target | measured | met |",
        "|---|---|---|",
    ]
    L += [
        f"| {t['target']} | {t['measured']} | {'met' if t['met'] else 'not met'} |"
        for t in r["targets"]
    ]
    vs = r["versus_baseline"]
    b = vs["baseline_preset"]
    L += [
        "",
        f"## 0. Default planner vs the `{b}` preset (same process, alternating runs)",
        "",
        "| objective | planner | decisions/s (wall) | decisions per CPU-s | "
        "speed-up wall / CPU | within 1% of SLSQP (section 3) | median J ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for o in PAPER_OBJECTIVES:
        x = vs[o]
        for k in ("default", b):
            y = x[k]
            sp = (
                f"**{x['speedup_wall']:.2f}x / {x['speedup_cpu']:.2f}x**" if k == "default" else "1"
            )
            L.append(
                f"| {o} | {k} | {_int(y['decisions_per_s'])} | "
                f"{_int(y['decisions_per_cpu_s'])} | {sp} | "
                f"{100 * y['share_within_1pct']:.0f}% | {y['median_value_ratio']:.4f} |"
            )
    L += [
        "",
        f"Group I, {vs['ig']['decisions']} decisions per run, medians of the timed "
        "runs; the CPU-time rate is the steadier figure on a shared machine.",
        "",
    ]
    L += [
        "",
        "## 1. Batched engine (warm run; compile apart)",
        "",
        "| objective | N x K | decisions/s | time per decision [ms] | warm run [s] | "
        "compile [s] | avg tracking error [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for o, e in eng.items():
        L.append(
            f"| {o} | {e['trials']} x {e['steps']} | {_int(e['decisions_per_s'])} | "
            f"{_ms(e['decision_time_s'])} | {e['run_time_s']:.3f} | "
            f"{e['compile_time_s']:.1f} | {e['avg_tracking_error_m']:.3f} |"
        )
    L += [
        "",
        "The time per decision includes the filter and the simulation.",
        "",
        "## 2. Single-decision latency (`planner.plan`, jitted, warm)",
        "",
        "| objective | calls | median [ms] | p90 [ms] | min [ms] | first call (compile) [s] |",
        "|---|---|---|---|---|---|",
    ]
    for o, t in lat.items():
        L.append(
            f"| {o} | {t['calls']} | {_ms(t['median_s'])} | {_ms(t['p90_s'])} | "
            f"{_ms(t['min_s'])} | {t['first_call_s']:.2f} |"
        )
    L += [
        "",
        "Beliefs from the engine's own closed loop (random trial and step).",
        "",
        "## 3. JAX (one vmapped call) vs the SciPy SLSQP reference, same problems",
        "",
        "| objective | problems | JAX decisions/s | SciPy decisions/s | speed ratio | "
        "mean J, JAX | mean J, SciPy | median J ratio | within 1% | JAX compile [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o, x in ref.items():
        L.append(
            f"| {o} ({x['sense']}) | {x['problems']} | {_int(x['jax']['decisions_per_s'])} | "
            f"{_g(x['scipy']['decisions_per_s'])} | {_int(x['speed_ratio'])}x | "
            f"{_g(x['jax']['mean_value'])} | {_g(x['scipy']['mean_value'])} | "
            f"{x['median_value_ratio']:.4f} | {100 * x['share_within_1pct']:.0f}% | "
            f"{x['jax']['compile_time_s']:.1f} |"
        )
    any_ref = next(iter(ref.values()))
    L += [
        "",
        f"Problems: beliefs (mean, covariance) and UAV states at random (trial, step) of "
        f"the section-1 runs. Both solvers start from the same {any_ref['starts']} sequences "
        "(zero warm start and the bank fractions; SciPy's random starts off). "
        "\"Within 1%\": JAX's J no more than 1% worse than SciPy's (or better). "
        "J ratio = J_JAX / J_SciPy (ig is maximised, kf minimised). The JAX plans' values "
        "re-evaluated by the NumPy objective agree to "
        + ", ".join(f"{o}: {x['jax_value_check_max_rel_err']:.1e}" for o, x in ref.items())
        + " (max relative difference).",
        "",
        "## 4. Scaling (ig, warm runs, each configuration compiled apart)",
        "",
        f"Trials (H = {sc['trials']['horizon']}, {sc['steps']} steps): exponent "
        f"**{sc['trials']['exponent']:.2f}** ({sc['trials']['note']}).",
        "",
        "| N | warm run [s] | decisions/s | compile [s] |",
        "|---|---|---|---|",
    ]
    for p in sc["trials"]["points"]:
        L.append(
            f"| {p['trials']} | {p['run_time_s']:.4f} | {_int(p['decisions_per_s'])} | "
            f"{p['compile_time_s']:.1f} |"
        )
    L += [
        "",
        f"Horizon (N = {sc['horizon']['trials']}, {sc['steps']} steps): exponent "
        f"**{sc['horizon']['exponent']:.2f}** ({sc['horizon']['note']}).",
        "",
        "| H | warm run [s] | decisions/s | compile [s] |",
        "|---|---|---|---|",
    ]
    for p in sc["horizon"]["points"]:
        L.append(
            f"| {p['horizon']} | {p['run_time_s']:.4f} | {_int(p['decisions_per_s'])} | "
            f"{p['compile_time_s']:.1f} |"
        )
    L += [
        "",
        "A configuration shared by two measurements is compiled once; its compile "
        "time is shown for both.",
        "",
        "![scaling](bench_scaling.png)",
        "",
        "## 5. IG/KF cost ratio",
        "",
    ]
    ops, paper = cr["paper"]["table1_operations_H6"], cr["paper"]
    L += [
        "| measure | IG | KF | IG/KF |",
        "|---|---|---|---|",
        f"| decision, batched engine [ms] | {_ms(eng['ig']['decision_time_s'])} | "
        f"{_ms(eng['kf']['decision_time_s'])} | {cr['per_decision_batched']:.2f} |",
        f"| decision, single warm (median) [ms] | {_ms(lat['ig']['median_s'])} | "
        f"{_ms(lat['kf']['median_s'])} | {cr['per_decision_single']:.2f} |",
        f"| objective value + gradient, per sequence [us] | "
        f"{1e6 * ev['ig']['value_and_grad']['per_evaluation_s']:.3g} | "
        f"{1e6 * ev['kf']['value_and_grad']['per_evaluation_s']:.3g} | "
        f"{cr['per_evaluation_value_and_grad']:.2f} |",
        f"| objective value, per sequence [us] | "
        f"{1e6 * ev['ig']['value']['per_evaluation_s']:.3g} | "
        f"{1e6 * ev['kf']['value']['per_evaluation_s']:.3g} | "
        f"{cr['per_evaluation_value']:.2f} |",
        f"| paper: decision time, MATLAB fmincon [s] | "
        f"{paper['decision_time_s']['ig'][0]}-{paper['decision_time_s']['ig'][1]} | "
        f"{paper['decision_time_s']['kf'][0]}-{paper['decision_time_s']['kf'][1]} | "
        f"about {paper['claim_time_ratio']} |",
        f"| paper Table 1 (H = {r['horizon']}): additions + multiplications (+ sin, cos) | "
        f"{ops['ig']['additions']} + {ops['ig']['multiplications']} | "
        f"{ops['kf']['additions']} + {ops['kf']['multiplications']} + {ops['kf']['sin']} + "
        f"{ops['kf']['cos']} | {paper['table1_total_ratio']:.3f} |",
        "",
        f"Objective evaluations: a batch of {ev['batch']} random action sequences on one "
        "closed-loop belief, `jit(vmap(value_and_grad(objective)))` and `jit(vmap(objective))`, "
        f"median of {ev['repeats']} calls.",
        "",
    ]
    mt = r.get("multitarget")
    if mt:
        L += [
            "## 7. Several targets beside one",
            "",
            f"Group {r['group']}, {mt['targets']} targets, pd = {mt['pd']:g}, "
            f"{mt['clutter_rate']:g} false alarm per scan, objective {mt['objective']}, "
            f"{mt['trials']} x {mt['steps']}; each multi-target run beside a warm single-target "
            "ig run made just before it.",
            "",
            "| association | decisions/s | single-target decisions/s | share | compile [s] "
            "| mean GOSPA [m] |",
            "|---|---|---|---|---|---|",
        ]
        for a, x in mt["associations"].items():
            L.append(
                f"| {a} | {_int(x['decisions_per_s'])} | "
                f"{_int(x['single_target_decisions_per_s'])} | {x['share_of_single']:.2f} | "
                f"{x['compile_time_s']:.1f} | {x['mean_gospa_m']:.3g} |"
            )
        L.append("")
    if not r.get("breakdown"):
        return "\n".join(L)
    L += [
        "## 6. Where a decision's time goes (planner stages added one by one)",
        "",
        f"Group {r['group']}, H = {r['horizon']}, the section-1 sizes; warm runs, time per "
        "decision of the whole closed loop. *Stage* is the difference from the row above.",
        "",
        "| objective | planner | time per decision [ms] | stage [ms] | compile [s] |",
        "|---|---|---|---|---|",
    ]
    for o, rows in r.get("breakdown", {}).items():
        for row in rows:
            stage = _ms(row["stage_time_s"]) if "stage_time_s" in row else "-"
            L.append(
                f"| {o} | {row['stage']} | {_ms(row['decision_time_s'])} | {stage} | "
                f"{row['compile_time_s']:.1f} |"
            )
    L.append("")
    return "\n".join(L)


def format_summary(result: dict[str, Any]) -> str:
    """A few lines with the key numbers and ratios (what ``igtrack bench`` prints)."""
    eng, lat, ref, sc, cr = (
        result["engine"],
        result["latency"],
        result["reference"],
        result["scaling"],
        result["cost_ratio"],
    )
    met = sum(t["met"] for t in result["targets"])
    vs = result["versus_baseline"]
    lines = [
        f"igtrack bench ({result['mode']} mode): {result['wall_time_s']:.1f} s; "
        f"{met}/{len(result['targets'])} targets met",
        f"  default vs {vs['baseline_preset']}: "
        + "; ".join(
            f"{o} {vs[o]['speedup_wall']:.2f}x (wall), {vs[o]['speedup_cpu']:.2f}x (CPU), "
            f"{_int(vs[o]['default']['decisions_per_s'])} vs "
            f"{_int(vs[o][vs['baseline_preset']]['decisions_per_s'])} decisions/s"
            for o in PAPER_OBJECTIVES
        ),
        "  batched engine: "
        + "; ".join(
            f"{o} {_int(e['decisions_per_s'])} decisions/s (compile {e['compile_time_s']:.1f} s)"
            for o, e in eng.items()
        ),
        "  single warm decision (median): "
        + "; ".join(f"{o} {_ms(t['median_s'])} ms" for o, t in lat.items()),
        "  vs SciPy SLSQP: "
        + "; ".join(
            f"{o} {_int(x['speed_ratio'])}x faster, median J ratio "
            f"{x['median_value_ratio']:.3f}, {100 * x['share_within_1pct']:.0f}% within 1%"
            for o, x in ref.items()
        ),
        f"  scaling exponents: N {sc['trials']['exponent']:.2f}, H {sc['horizon']['exponent']:.2f}",
        "  several targets (K = 3, pd 0.9, clutter 1): "
        + "; ".join(
            f"{a} {_int(x['decisions_per_s'])} decisions/s, {x['share_of_single']:.2f} of "
            "single-target"
            for a, x in result["multitarget"]["associations"].items()
        ),
        f"  IG/KF time: per decision {cr['per_decision_batched']:.2f} (batched), "
        f"{cr['per_decision_single']:.2f} (single); per evaluation "
        f"{cr['per_evaluation_value_and_grad']:.2f} (value+grad), "
        f"{cr['per_evaluation_value']:.2f} (value); paper about "
        f"{cr['paper']['claim_time_ratio']}, Table 1 ops {cr['paper']['table1_total_ratio']:.2f}",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- igtrack bench


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke run, ~1 min)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")


def cmd_bench(args, t_start: float) -> int:
    """``igtrack bench``: validate, then ``igtrack_jax.app.bench.run_bench``."""
    from igtrack_jax.app.exe_cache import set_executable_store

    out_dir = prepare_out_dir(args.out)
    # the bench measures compilation: neither the program store nor JAX's
    # persistent cache may answer it
    set_executable_store(None)
    jax.config.update("jax_enable_compilation_cache", False)
    result = run_bench(out_dir, quick=args.quick, quiet=args.quiet)
    if not args.quiet:
        print(format_summary(result))
    report(out_dir, None, args.quiet, t_start)
    return 0


COMMAND = Command(
    name="bench",
    help="the performance comparison",
    description="Benchmark the engine: batched decisions/s, single-decision latency, JAX vs "
    "SciPy SLSQP on the same problems, scaling in N and H, the IG/KF cost ratio. "
    "Every program is compiled afresh (the compile cache is not used).",
    examples=["igtrack bench --out out/bench", "igtrack bench --quick --out out/bench-quick"],
    files=["DIR/bench.md, DIR/bench.json, DIR/bench_scaling.{png,pdf}"],
    arguments=_arguments,
    main=cmd_bench,
)
