"""TABLE2_DOC"""


import time
from pathlib import Path
from typing import Any

import numpy as np

from igtrack_jax import engine, metrics, scenarios
from igtrack_jax.app import plots
from igtrack_jax.app.inputs import (
    check_horizon,
)
from igtrack_jax.app.formats import write_json, write_npz, write_text
from igtrack_jax.params import Config

from igtrack_jax.app.common import (
    _check_common,
    CONFIDENCE,
    FIGURE_TRIAL,
    LATENCY_CALLS,
    LATENCY_WARMUP,
    TABLE2_OBJECTIVES,
    _ci,
    _dtype_name,
    _header,
    _m,
    _make_dir,
    _ms,
    _out_dir,
    _planner_dict,
    _progress,
    _single_decision_latency,
    _summary,
    _version,
    machine_info,
    paper_table2,
)
# --------------------------------------------------------------------------- Table 2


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
    * ``trajectories_rectilinear``, ``trajectories_circular`` (Figs. 1, 4),
      ``rmse_per_step`` (Figs. 2a-6a, with 95% bands), ``decision_time`` (the b
      panels), each as ``.png`` (200 dpi) and ``.pdf``.

    Args:
      out_dir: output directory.
      trials: Monte Carlo trials ``N`` (>= 1).
      steps: closed-loop steps ``K`` (>= 1).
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

    files = ["table2.json", "table2.md", "table2_errors.npz"] + [
        f"{stem}.{ext}" for stem in FIGURES for ext in ("png", "pdf")]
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


#: The figures of the study (each written as ``.png`` and ``.pdf``).
FIGURES = ("trajectories_rectilinear", "trajectories_circular", "rmse_per_step",
           "decision_time")


def _paths(traj) -> dict[str, np.ndarray]:
    n = FIGURE_TRIAL
    return {"uav": traj.uav[n], "truth": traj.truth[n], "estimate": traj.estimate[n],
            "estimate_cov": traj.estimate_cov[n]}


def _write_table2_figures(out: Path, trajs, cells, dt: float) -> None:
    for name, g in (("rectilinear", "I"), ("circular", "III")):
        fig = plots.trajectory_figure(
            {o: _paths(trajs[(g, o)]) for o in TABLE2_OBJECTIVES},
            title=f"Group {g} ({name} target), trial {FIGURE_TRIAL}",
        )
        plots.save_figure(fig, out / f"trajectories_{name}")
    errors = {g: {o: np.asarray(trajs[(g, o)].error) for o in TABLE2_OBJECTIVES}
              for g in cells}
    titles = {g: f"Group {g} ({scenarios.GROUPS[g].motion})" for g in cells}
    plots.save_figure(plots.rmse_figure(errors, dt=dt, titles=titles, confidence=CONFIDENCE),
                      out / "rmse_per_step")
    times = {g: {o: {"amortised": c["decision_time_s"],
                     "latency": c["single_decision_latency_s"]["median_s"],
                     "paper": c["paper"]["decision_time_s"]["mean"]}
                 for o, c in cells[g].items()} for g in cells}
    plots.save_figure(plots.decision_time_figure(times), out / "decision_time")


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
        "Figures (each as PNG and PDF): `trajectories_rectilinear.png` (Fig. 1, group I), "
        "`trajectories_circular.png` (Fig. 4, group III), `rmse_per_step.png` "
        "(Figs. 2a, 3a, 5a, 6a, with 95% confidence bands), `decision_time.png` "
        "(the b panels).",
        "",
    ]
    return "\n".join(lines)


