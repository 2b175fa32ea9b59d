"""Paper-reproduction studies: Table 2 (:func:`table2`) and the horizon study (:func:`sweep`).

This is the study layer (STYLE section 8): it runs the engine, writes JSON,
Markdown, NumPy and PNG files (atomically, through :mod:`igtrack_jax.io`) and
shows a ``tqdm`` progress bar on a terminal; it prints nothing else. The CLI
subcommands ``igtrack table2`` and ``igtrack sweep`` call these functions.

**Table 2** (paper Table 2, Figs. 1-6): the four groups (SPEC section 4) x the
two objectives ``ig`` and ``kf`` (SPEC section 7). Each of the eight cells is
one compiled, batched call of :func:`igtrack_jax.engine.run` (all trials at
once), so every cell has its own measured decision time; compilation is timed
apart. Per cell we record

* the average tracking error (SPEC section 8) with a 95% confidence interval
  over the trials (the per-trial time averages are the samples),
* the RMSE per step,
* the decision time per step *amortised over the batch* (the batched run's
  wall time divided by its ``N*K`` decisions; ``RunOutput.decision_time_s``),
* the latency of a *single warm decision*: :func:`igtrack_jax.planner.plan`
  on one belief of the run (trial 0, step ``K // 2``), called
  :data:`LATENCY_CALLS` times after :data:`LATENCY_WARMUP` warm-up calls, each
  timed with ``block_until_ready``; the median is reported. The planner runs a
  fixed number of iterations, so the latency does not depend on the belief or
  the warm start (zeros here),
* the compile times (closed loop and single planner),

beside the paper's Table 2 figures of the same cell (mean and range of its ten
rows, from the packaged ``igtrack_jax/data/table2.json``). The paper's decision
times come from MATLAB fmincon on one belief at a time; the comparable figure
is our single-decision latency, the amortised one shows what batching buys.

**Horizon study** (paper Figs. 7-8): for each group (default: rectilinear I and
circular III), the accuracy at *all* horizons and trials comes from ONE
compiled, batched call: ``Config(max_horizon=max(horizons))``, the group's
scenario and params stacked ``len(horizons)`` times
(:func:`igtrack_jax.scenarios.stack`) and :func:`igtrack_jax.engine.run_many`
with the horizons as the grid axis. The plan arrays have the static length
``max(horizons)`` and the actual horizon is a traced integer with a mask
(STYLE section 3), so the whole sweep compiles once per group. A batched run
cannot time one horizon, so the decision time per horizon comes from separate
runs, one :func:`igtrack_jax.engine.run` per horizon with
``Config(max_horizon=h)`` (``timing_trials`` trials), compile time apart. When
``timing_trials == trials`` those runs repeat the batched ones with the same
trial keys; their average error is recorded beside the batched one, and the
largest difference of their error arrays as a self-check
(``batched_vs_separate_max_abs_error_diff_m``). At small sizes the two agree to
rounding (the tests require 1e-9 m); at full size XLA vectorises a 2000-trial
grid differently from a 200-trial run, the filter's arithmetic then differs in
the last bits (about 1e-13 m at the first step), and the chaotic closed loop
amplifies that in a few trials: single paths may differ by metres while the
averages agree within their confidence intervals.

Note (SPEC section 2): ``H = 1`` is degenerate. The first predicted offset
depends on no action, so a one-step plan has a constant objective and the
planner returns its warm start: the UAV keeps its initial heading and speed
(flies straight). An ``H``-step plan steers ``H - 1`` reward terms.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from importlib import resources
from pathlib import Path
from collections.abc import Iterable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from igtrack_jax import engine, metrics, plots, scenarios
from igtrack_jax.config import (
    ConfigError,
    check_group,
    check_horizon,
    check_int,
    check_out_dir,
    check_objective,
    check_seed,
)
from igtrack_jax.io import write_figure, write_json, write_npz, write_text
from igtrack_jax.params import Config
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.planner import plan, resolved_newton_iterations

__all__ = ["table2", "sweep", "paper_table2", "machine_info", "TABLE2_OBJECTIVES",
           "LATENCY_CALLS", "LATENCY_WARMUP", "CONFIDENCE"]

#: The two objectives of Table 2, in table order.
TABLE2_OBJECTIVES = ("ig", "kf")

#: Timed single-planner calls per cell (the median is reported).
LATENCY_CALLS = 50

#: Untimed single-planner calls before timing (the first one compiles).
LATENCY_WARMUP = 3

#: Level of the confidence intervals of the average tracking error.
CONFIDENCE = 0.95

#: Trial whose trajectories are drawn, and whose belief times the single decision.
FIGURE_TRIAL = 0


# --------------------------------------------------------------------------- helpers


def _version() -> str:
    from igtrack_jax import __version__

    return __version__


def machine_info() -> dict[str, Any]:
    """Where the numbers were measured (:func:`igtrack_jax.engine.machine_info`)."""
    return engine.machine_info()


def paper_table2() -> dict[str, Any]:
    """The paper's Table 2 as packaged (``igtrack_jax/data/table2.json``)."""
    text = resources.files("igtrack_jax").joinpath("data", "table2.json").read_text("utf-8")
    return json.loads(text)


def _summary(rows: Sequence[float]) -> dict[str, Any]:
    rows = [float(r) for r in rows]
    return {"mean": float(np.mean(rows)), "min": min(rows), "max": max(rows), "rows": rows}


def _ci(samples: np.ndarray) -> dict[str, float]:
    mean, low, high = metrics.mean_confidence_interval(samples, CONFIDENCE)
    return {"mean": mean, "ci95_low": low, "ci95_high": high}


def _config_dict(config: Config) -> dict[str, Any]:
    return {
        "objective": config.objective, "filter": config.filter,
        "max_horizon": config.max_horizon, "trials": config.trials, "steps": config.steps,
        "iterations": config.iterations, "learning_rate": config.learning_rate,
        "final_lr_fraction": config.final_lr_fraction, "starts": 1 + len(config.bank_starts),
        "newton_iterations": resolved_newton_iterations(config), "planner_dtype": config.planner_dtype,
    }


def _planner_dict(config: Config) -> dict[str, Any]:
    d = _config_dict(config)
    return {k: d[k] for k in ("filter", "iterations", "learning_rate",
                              "final_lr_fraction", "starts", "newton_iterations",
                              "planner_dtype")}


def _progress(total: int, desc: str, quiet: bool):
    # tqdm writes to stderr: show the bar only when that is a terminal.
    return tqdm(total=total, desc=desc, unit="run", leave=False,
                disable=bool(quiet) or not sys.stderr.isatty())


def _out_dir(out_dir) -> Path:
    return check_out_dir(out_dir, "out", create=False)


def _make_dir(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError("out", f"cannot create {str(path)!r}: {err.strerror or err}") from None


def _dtype_name(x: np.ndarray) -> str:
    return str(np.asarray(x).dtype)


def _single_decision_latency(traj, step: int, params, config: Config, horizon: int):
    """Median wall time [s] of one warm :func:`plan` call on the belief of
    trial :data:`FIGURE_TRIAL` at ``step``, and the first call's time (compile)."""
    n = FIGURE_TRIAL
    mean = jnp.asarray(traj.estimate[n, step])
    cov = jnp.asarray(traj.estimate_cov[n, step])
    uav = jnp.asarray(traj.uav[n, step])
    warm = jnp.zeros((config.max_horizon, 2), mean.dtype)
    h = jnp.asarray(horizon)

    def call(_i):
        return jax.block_until_ready(plan(mean, cov, uav, params, config=config,
                                          warm=warm, horizon=h))

    first, times = engine.time_calls(call, LATENCY_CALLS, LATENCY_WARMUP - 1)
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "calls": LATENCY_CALLS,
        "first_call_s": first,
        "belief": {"trial": n, "step": int(step)},
    }


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.3g}"


def _m(x: float) -> str:
    return f"{x:.3g}"


# --------------------------------------------------------------------------- Table 2


def _check_common(trials, steps, seed) -> tuple[int, int, int]:
    return (check_int(trials, "trials", minimum=1), check_int(steps, "steps", minimum=1),
            check_seed(seed))


def table2(out_dir, *, trials: int = 200, steps: int = 100, seed: int = 0,
           horizon: int = 6, quiet: bool = False) -> dict[str, Any]:
    """Reproduce the paper's Table 2 and Figs. 1-6 into ``out_dir``.

    Runs the four groups x ``ig``/``kf`` (eight compiled batched runs of
    ``trials`` trials and ``steps`` steps at horizon ``horizon``, all with the
    same trial keys from ``seed``), times a single warm decision per cell, and
    writes atomically into ``out_dir`` (created if missing):

    * ``table2.json`` -- the returned dict: ``settings``, ``machine``,
      ``cells[group][objective]`` (``avg_tracking_error_m`` {mean, ci95_low,
      ci95_high}, ``rmse_per_step_m`` (K,), ``decision_time_s`` (amortised),
      ``single_decision_latency_s`` {median_s, ...}, ``compile_time_s``,
      ``run_time_s``, ``decisions``, ``paper`` {avg_tracking_error_m,
      decision_time_s: {mean, min, max, rows}}), ``ratios[group]`` (IG/KF
      decision time, ours and the paper's), ``files``;
    * ``table2.md`` -- the table beside the paper's, with a header (settings,
      machine, dtype) and the IG/KF decision-time ratios;
    * ``table2_errors.npz`` -- ``error_<group>_<objective>`` (N, K) [m];
    * ``trajectories_rectilinear.png``, ``trajectories_circular.png`` (Figs. 1, 4),
      ``rmse_per_step.png`` (Figs. 2a-6a), ``decision_time.png`` (the b panels).

    Args:
      out_dir: output directory.
      trials, steps: Monte Carlo trials ``N`` and closed-loop steps ``K`` (>= 1).
      seed: integer seed of the trial keys.
      horizon: planning horizon ``H`` (>= 1).
      quiet: hide the progress bar (it is hidden anyway when stderr is no terminal).

    Returns:
      The dict written to ``table2.json``.

    Raises:
      ConfigError: on invalid input (naming the field), before any work.
    """
    trials, steps, seed = _check_common(trials, steps, seed)
    horizon = check_horizon(horizon)
    out = _out_dir(out_dir)
    _make_dir(out)
    groups = list(scenarios.GROUPS)
    paper = paper_table2()["groups"]
    t_start = time.perf_counter()

    cells: dict[str, dict[str, Any]] = {g: {} for g in groups}
    trajs: dict[tuple[str, str], Any] = {}
    dtype = None
    base = Config(max_horizon=horizon, trials=trials, steps=steps)
    with _progress(len(groups) * len(TABLE2_OBJECTIVES), "table2", quiet) as bar:
        for g in groups:
            scenario, params = scenarios.group_scenario(g), scenarios.group_params(g)
            for obj in TABLE2_OBJECTIVES:
                bar.set_postfix_str(f"group {g} {obj}")
                config = base.replace(objective=obj)
                res = engine.run(scenario, params, config, seed=seed)
                traj = res.trajectory
                dtype = dtype or _dtype_name(traj.error)
                latency = _single_decision_latency(traj, steps // 2, params, config, horizon)
                pg = paper[g]
                cells[g][obj] = {
                    "group": g,
                    "motion": scenarios.GROUPS[g].motion,
                    "objective": obj,
                    "avg_tracking_error_m": _ci(metrics.per_trial_error(traj.error)),
                    "rmse_per_step_m": metrics.rmse_per_step(traj.error).tolist(),
                    "final_rmse_m": float(metrics.rmse_per_step(traj.error)[-1]),
                    "decision_time_s": res.decision_time_s,
                    "single_decision_latency_s": latency,
                    "compile_time_s": res.compile_time_s,
                    "run_time_s": res.run_time_s,
                    "decisions": res.decisions,
                    "paper": {
                        "avg_tracking_error_m": _summary(pg["avg_tracking_error_m"][obj]),
                        "decision_time_s": _summary(pg["decision_time_s"][obj]),
                    },
                }
                trajs[(g, obj)] = traj
                bar.update(1)

    ratios = {}
    for g in groups:
        ig, kf = cells[g]["ig"], cells[g]["kf"]
        ratios[g] = {
            "amortised": ig["decision_time_s"] / kf["decision_time_s"],
            "single_decision": (ig["single_decision_latency_s"]["median_s"]
                                / kf["single_decision_latency_s"]["median_s"]),
            "paper": (ig["paper"]["decision_time_s"]["mean"]
                      / kf["paper"]["decision_time_s"]["mean"]),
        }

    files = ["table2.json", "table2.md", "table2_errors.npz",
             "trajectories_rectilinear.png", "trajectories_circular.png",
             "rmse_per_step.png", "decision_time.png"]
    result = {
        "study": "table2",
        "version": _version(),
        "settings": {
            "trials": trials, "steps": steps, "horizon": horizon, "seed": seed,
            "dtype": dtype, "groups": groups, "objectives": list(TABLE2_OBJECTIVES),
            "planner": _planner_dict(base),
            "latency": {"calls": LATENCY_CALLS, "warmup": LATENCY_WARMUP,
                        "belief": {"trial": FIGURE_TRIAL, "step": steps // 2}},
            "confidence": CONFIDENCE,
        },
        "machine": machine_info(),
        "cells": cells,
        "ratios": ratios,
        "paper_source": paper_table2()["source"],
        "files": files,
    }

    dt = float(scenarios.group_params("I").dt)
    _write_table2_figures(out, trajs, cells, dt)
    write_npz(out / "table2_errors.npz",
              **{f"error_{g}_{o}": t.error for (g, o), t in trajs.items()})
    write_text(out / "table2.md", _table2_markdown(result))
    result["wall_time_s"] = time.perf_counter() - t_start
    write_json(out / "table2.json", result)
    return result


def _paths(traj) -> dict[str, np.ndarray]:
    n = FIGURE_TRIAL
    return {"uav": traj.uav[n], "truth": traj.truth[n], "estimate": traj.estimate[n]}


def _write_table2_figures(out: Path, trajs, cells, dt: float) -> None:
    for name, g in (("rectilinear", "I"), ("circular", "III")):
        fig = plots.trajectory_figure(
            {o: _paths(trajs[(g, o)]) for o in TABLE2_OBJECTIVES},
            title=f"Group {g} ({name} target), trial {FIGURE_TRIAL}",
        )
        write_figure(out / f"trajectories_{name}.png", fig)
    rmse = {g: {o: np.asarray(cells[g][o]["rmse_per_step_m"]) for o in TABLE2_OBJECTIVES}
            for g in cells}
    titles = {g: f"Group {g} ({scenarios.GROUPS[g].motion})" for g in cells}
    write_figure(out / "rmse_per_step.png", plots.rmse_figure(rmse, dt=dt, titles=titles))
    times = {g: {o: {"amortised": c["decision_time_s"],
                     "latency": c["single_decision_latency_s"]["median_s"],
                     "paper": c["paper"]["decision_time_s"]["mean"]}
                 for o, c in cells[g].items()} for g in cells}
    write_figure(out / "decision_time.png", plots.decision_time_figure(times))


def _header(title: str, result: dict[str, Any], extra: Iterable[str] = ()) -> list[str]:
    s, m = result["settings"], result["machine"]
    p = s["planner"]
    lines = [
        f"# {title}",
        "",
        f"- trials N = {s['trials']}, steps K = {s['steps']}, seed = {s['seed']}"
        + (f", horizon H = {s['horizon']}" if "horizon" in s else ""),
        *extra,
        f"- machine: {m['platform']} ({m['processor']}), {m['cpu_count']} CPUs; "
        f"Python {m['python']}, jax {m['jax_version']}, device {m['device']}",
        f"- dtype: {s['dtype']}",
        f"- planner: filter {p['filter']}, {p['starts']} starts x {p['iterations']} "
        f"projected-Adam iterations (learning rate {p['learning_rate']:g}), then a "
        f"projected-Newton polish of the best start ("
        + ", ".join(f"{name}: {o.newton_iterations} iterations" for name, o in OBJECTIVES.items() if name in ("ig", "kf"))
        + f"); search dtype {p.get('planner_dtype', 'float64')}",
        f"- igtrack_jax {result['version']}",
        "",
    ]
    return lines


def _sep(row: dict[str, Any]) -> str:
    e = row.get("separate_run_avg_tracking_error_m")
    return "-" if e is None else _m(e["mean"])


def _table2_markdown(result: dict[str, Any]) -> str:
    s = result["settings"]
    lines = _header("Table 2: decision time and average tracking error", result)
    lines += [
        "Error: average tracking error `mean_n mean_k |mu_k[:2] - truth_k[:2]|` "
        f"with a {int(100 * s['confidence'])}% confidence interval over the trials. "
        "Decision time per step: *batched* is the batched closed loop's wall time "
        "divided by its N*K decisions (compilation excluded); *single* is the median "
        f"of {s['latency']['calls']} warm single-decision planner calls "
        f"(belief of trial {s['latency']['belief']['trial']}, step "
        f"{s['latency']['belief']['step']}). The paper's figures (MATLAB R2016b, "
        "fmincon) are the mean of its ten rows with their [min, max]. Compile: the "
        "compile time of the closed loop's executable; the group parameters are traced, "
        "so the four groups share one executable per objective (compiled once, for "
        "the first group, and reused).",
        "",
        "| group | objective | error [m]: ours, mean [95% CI] | error [m]: paper, mean [range] "
        "| decision time [ms]: ours, batched (amortised) | ours, single decision "
        "| paper, mean [range] | compile [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for g, row in result["cells"].items():
        for o, c in row.items():
            e, pe, pt = c["avg_tracking_error_m"], c["paper"]["avg_tracking_error_m"], \
                c["paper"]["decision_time_s"]
            lat = c["single_decision_latency_s"]["median_s"]
            lines.append(
                f"| {g} ({c['motion']}) | {o.upper()} "
                f"| {_m(e['mean'])} [{_m(e['ci95_low'])}, {_m(e['ci95_high'])}] "
                f"| {_m(pe['mean'])} [{_m(pe['min'])}, {_m(pe['max'])}] "
                f"| {_ms(c['decision_time_s'])} | {_ms(lat)} "
                f"| {_ms(pt['mean'])} [{_ms(pt['min'])}, {_ms(pt['max'])}] "
                f"| {c['compile_time_s']:.1f} |"
            )
    lines += [
        "",
        "IG/KF ratio of the decision time (the paper reports about 0.5):",
        "",
        "| group | ours, batched | ours, single decision | paper (ratio of means) |",
        "|---|---|---|---|",
    ]
    for g, r in result["ratios"].items():
        lines.append(f"| {g} | {r['amortised']:.2f} | {r['single_decision']:.2f} "
                     f"| {r['paper']:.2f} |")
    lines += [
        "",
        "Figures: `trajectories_rectilinear.png` (Fig. 1, group I), "
        "`trajectories_circular.png` (Fig. 4, group III), `rmse_per_step.png` "
        "(Figs. 2a, 3a, 5a, 6a), `decision_time.png` (the b panels).",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- sweep


def _check_horizons(horizons) -> list[int]:
    if isinstance(horizons, (str, bytes)) or not isinstance(horizons, Iterable):
        raise ConfigError("horizons", f"must be a sequence of integers, got {horizons!r}")
    hs = list(horizons)
    if not hs:
        raise ConfigError("horizons", "must not be empty")
    out: list[int] = []
    for i, h in enumerate(hs):
        try:
            h = check_horizon(h, "horizons")
        except ConfigError as err:
            raise ConfigError("horizons", f"item {i}: {err.message}") from None
        if h in out:
            raise ConfigError("horizons", f"item {i}: {h} is repeated")
        out.append(h)
    return out


def _check_groups(groups) -> list[str]:
    if isinstance(groups, str):
        groups = [groups]
    if not isinstance(groups, Iterable):
        raise ConfigError("groups", f"must be a sequence of group names, got {groups!r}")
    gs = list(groups)
    if not gs:
        raise ConfigError("groups", "must not be empty")
    out: list[str] = []
    for g in gs:
        g = check_group(g, "groups")
        if g in out:
            raise ConfigError("groups", f"{g} is repeated")
        out.append(g)
    return out


def sweep(out_dir, *, horizons: Sequence[int] = tuple(range(1, 11)), trials: int = 200,
          steps: int = 100, seed: int = 0, groups: Sequence[str] = ("I", "III"),
          objective: str = "ig", quiet: bool = False,
          timing_trials: int | None = None) -> dict[str, Any]:
    """The horizon study (paper Figs. 7-8) into ``out_dir``.

    Per group: one compiled batched call of all horizons and trials for the
    accuracy (see the module docstring), then one timed run per horizon with
    ``Config(max_horizon=h)`` for the decision time. Writes atomically into
    ``out_dir`` (created if missing):

    * ``sweep.json`` -- the returned dict: ``settings``, ``machine``, ``notes``,
      ``groups[group]`` with ``batched`` (compile/run time of the one call),
      ``horizons``: a list of {``horizon``, ``avg_tracking_error_m`` {mean,
      ci95_low, ci95_high}, ``final_rmse_m``, ``rmse_per_step_m`` (K,),
      ``decision_time_s``, ``compile_time_s``, ``run_time_s``, ``timing_trials``},
      and ``batched_vs_separate_max_abs_error_diff_m`` (or null), ``files``;
    * ``sweep.md`` -- a table per group;
    * ``sweep_errors.npz`` -- ``horizons`` (G,), ``error_<group>`` (G, N, K) [m]
      from the batched call;
    * ``sweep_<group>.png`` per group: RMSE per step for each horizon, average
      error and decision time vs horizon.

    Args:
      out_dir: output directory.
      horizons: distinct planning horizons (each >= 1), the grid axis.
      trials, steps: Monte Carlo trials and steps of the accuracy runs (>= 1).
      seed: integer seed (the same trial keys at every horizon).
      groups: group names (default ``("I", "III")``: rectilinear and circular).
      objective: planning objective (``"ig"`` or ``"kf"``).
      quiet: hide the progress bar.
      timing_trials: trials of each timed run (default ``trials``).

    Returns:
      The dict written to ``sweep.json``.

    Raises:
      ConfigError: on invalid input (naming the field), before any work.
    """
    hs = _check_horizons(horizons)
    gs = _check_groups(groups)
    objective = check_objective(objective)
    trials, steps, seed = _check_common(trials, steps, seed)
    timing_trials = trials if timing_trials is None else check_int(
        timing_trials, "timing_trials", minimum=1)
    out = _out_dir(out_dir)
    _make_dir(out)
    t_start = time.perf_counter()

    G = len(hs)
    h_max = max(hs)
    batched_config = Config(objective=objective, max_horizon=h_max, trials=trials, steps=steps)
    results: dict[str, Any] = {}
    errors: dict[str, np.ndarray] = {}
    dtype = None
    with _progress(len(gs) * (1 + G), "sweep", quiet) as bar:
        for g in gs:
            scenario, params = scenarios.group_scenario(g), scenarios.group_params(g)
            bar.set_postfix_str(f"group {g}, all horizons (batched)")
            res = engine.run_many(scenarios.stack([scenario] * G), scenarios.stack([params] * G),
                                  np.asarray(hs), batched_config, seed=seed)
            err = res.trajectory.error  # (G, N, K)
            dtype = dtype or _dtype_name(err)
            errors[g] = err
            bar.update(1)
            rmse = metrics.rmse_per_step(err)  # (G, K)
            rows = []
            diffs = []
            for i, h in enumerate(hs):
                bar.set_postfix_str(f"group {g}, timing H={h}")
                timed = engine.run(scenario, params,
                                   Config(objective=objective, max_horizon=h,
                                          trials=timing_trials, steps=steps), seed=seed)
                separate = None
                if timing_trials == trials:
                    diffs.append(float(np.max(np.abs(timed.trajectory.error - err[i]))))
                    separate = _ci(metrics.per_trial_error(timed.trajectory.error))
                rows.append({
                    "separate_run_avg_tracking_error_m": separate,
                    "horizon": h,
                    "avg_tracking_error_m": _ci(metrics.per_trial_error(err[i])),
                    "final_rmse_m": float(rmse[i, -1]),
                    "rmse_per_step_m": rmse[i].tolist(),
                    "decision_time_s": timed.decision_time_s,
                    "compile_time_s": timed.compile_time_s,
                    "run_time_s": timed.run_time_s,
                    "timing_trials": timing_trials,
                })
                bar.update(1)
            results[g] = {
                "group": g,
                "motion": scenarios.GROUPS[g].motion,
                "batched": {"max_horizon": h_max, "compile_time_s": res.compile_time_s,
                            "run_time_s": res.run_time_s, "decisions": res.decisions,
                            "decision_time_s": res.decision_time_s},
                "horizons": rows,
                "batched_vs_separate_max_abs_error_diff_m": max(diffs) if diffs else None,
            }

    notes = [
        "H = 1 is degenerate (SPEC section 2): the first predicted offset depends on "
        "no action, so a one-step plan has a constant objective; the planner keeps its "
        "warm start and the UAV flies straight at its initial speed and heading. "
        "An H-step plan steers H - 1 reward terms.",
        f"Accuracy: one compiled batched call per group over all horizons "
        f"(max_horizon = {h_max}, traced horizon with a mask). Decision time: a separate "
        f"run per horizon with max_horizon = H ({timing_trials} trials), compilation "
        "excluded and listed apart.",
    ]
    files = ["sweep.json", "sweep.md", "sweep_errors.npz"] + [f"sweep_{g}.png" for g in gs]
    result = {
        "study": "sweep",
        "version": _version(),
        "settings": {
            "horizons": hs, "trials": trials, "steps": steps, "seed": seed,
            "groups": gs, "objective": objective, "timing_trials": timing_trials,
            "dtype": dtype, "planner": _planner_dict(batched_config),
            "confidence": CONFIDENCE,
        },
        "machine": machine_info(),
        "notes": notes,
        "groups": results,
        "files": files,
    }

    dt = float(scenarios.group_params(gs[0]).dt)
    for g in gs:
        rows = results[g]["horizons"]
        fig = plots.sweep_figure(
            horizons=hs,
            rmse=np.asarray([r["rmse_per_step_m"] for r in rows]),
            avg_error=np.asarray([r["avg_tracking_error_m"]["mean"] for r in rows]),
            avg_error_low=np.asarray([r["avg_tracking_error_m"]["ci95_low"] for r in rows]),
            avg_error_high=np.asarray([r["avg_tracking_error_m"]["ci95_high"] for r in rows]),
            decision_time_s=np.asarray([r["decision_time_s"] for r in rows]),
            dt=dt,
            title=f"Group {g} ({results[g]['motion']} target), objective {objective.upper()}: "
                  "effect of the planning horizon",
        )
        write_figure(out / f"sweep_{g}.png", fig)
    write_npz(out / "sweep_errors.npz", horizons=np.asarray(hs),
              **{f"error_{g}": e for g, e in errors.items()})
    write_text(out / "sweep.md", _sweep_markdown(result))
    result["wall_time_s"] = time.perf_counter() - t_start
    write_json(out / "sweep.json", result)
    return result


def _sweep_markdown(result: dict[str, Any]) -> str:
    s = result["settings"]
    lines = _header(
        "Horizon study (paper Figs. 7-8)", result,
        extra=[f"- objective: {s['objective'].upper()}; horizons: "
               f"{', '.join(map(str, s['horizons']))}; timed runs: {s['timing_trials']} trials"],
    )
    lines += [f"Note: {n}" for n in result["notes"]]
    lines.append("")
    for g, r in result["groups"].items():
        b = r["batched"]
        diff = r["batched_vs_separate_max_abs_error_diff_m"]
        lines += [
            f"## Group {g} ({r['motion']} target)",
            "",
            f"Batched accuracy call (all horizons, max_horizon = {b['max_horizon']}): "
            f"compile {b['compile_time_s']:.1f} s, run {b['run_time_s']:.2f} s"
            + (f"; largest single |error| difference from the separate runs (same keys): "
               f"{diff:.2g} m (vectorisation rounding amplified by the closed loop; see the "
               "module docstring of `igtrack_jax.experiments`). The separate runs' average "
               "errors are listed beside the batched ones."
               if diff is not None else ".")
            + " Compile times are those of each executable; one compiled earlier in the "
            "process (same shapes and config) is reused, not recompiled.",
            "",
            f"| horizon H | avg error [m], mean [{int(100 * s['confidence'])}% CI] "
            "| separate run, avg error [m] | final-step RMSE [m] "
            "| decision time per step [ms] | compile [s] |",
            "|---|---|---|---|---|---|",
        ]
        for row in r["horizons"]:
            e = row["avg_tracking_error_m"]
            flag = " (degenerate: flies straight)" if row["horizon"] == 1 else ""
            lines.append(
                f"| {row['horizon']}{flag} | {_m(e['mean'])} [{_m(e['ci95_low'])}, "
                f"{_m(e['ci95_high'])}] | {_sep(row)} | {_m(row['final_rmse_m'])} "
                f"| {_ms(row['decision_time_s'])} | {row['compile_time_s']:.1f} |"
            )
        lines += ["", f"Figure: `sweep_{g}.png`.", ""]
    return "\n".join(lines)
