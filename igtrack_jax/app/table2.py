"""The Table 2 study (paper Table 2, Figs. 1-6): :func:`table2`.

Application layer: it runs the engine, writes JSON, Markdown, NumPy and PNG files
(atomically, through :mod:`igtrack_jax.app.formats`) and shows a ``tqdm`` progress
bar on a terminal; it prints nothing else. ``igtrack table2`` calls it.

**Table 2** (paper Table 2, Figs. 1-6): the four groups (docs/theory.md) x the
two objectives ``ig`` and ``kf`` (docs/theory.md). Each of the eight cells is
one compiled, batched call of :func:`igtrack_jax.engine.run` (all trials at
once), so every cell has its own measured decision time; compilation is timed
apart. Per cell we record

* the average tracking error (docs/theory.md) with a 95% confidence interval
  over the trials (the per-trial time averages are the samples),
* the RMSE per step,
* the decision time per step *amortised over the batch* (the batched run's
  wall time divided by its ``N*K`` decisions; ``RunOutput.decision_time_s``),
* the latency of a *single warm decision*: :func:`igtrack_jax.app.measure.decision_latency`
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

**Matched cells over seeds.** One seed's count of matched cells (the
two-standard-error rule of :mod:`igtrack_jax.app.compare`) moves by a cell or two
from seed to seed, so the study also runs the same cells for ``match_seeds`` further
seeds (``seed + 1``, ..., ``seed + match_seeds``; the average tracking error only, no
latency, no figures) and reports the matched count per seed and its distribution
beside the main seed's table. Below the paper's 200 trials x 100 steps the comparison is indicative only,
and the Markdown (printed by ``igtrack table2``) says so in one line
(:func:`indicative_line`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from igtrack_jax import engine, metrics, scenarios
from igtrack_jax.app import inputs
from igtrack_jax.app.checkpoint import Unit
from igtrack_jax.app.command import (
    STUDY_DEFAULTS,
    Command,
    check_resume,
    count_flags,
    filter_flag,
    given,
    h,
    int_flag,
    objective_names,
    planner_flag,
    prepare_out_dir,
    report,
    study_flags,
)
from igtrack_jax.app.common import (
    FIGURE_TRIAL,
    LATENCY_CALLS,
    LATENCY_WARMUP,
    PAPER_OBJECTIVES,
    _check_common,
    _ci,
    _dtype_name,
    _header,
    _m,
    _ms,
    _planner_dict,
    _single_decision_latency,
    _summary,
    machine_info,
    paper_table2,
)
from igtrack_jax.app.compare import MATCH_SE, compare_cell, count_matched
from igtrack_jax.app.formats import json_dumps, npz_bytes
from igtrack_jax.app.inputs import (
    MAX_SEED,
    check_horizon,
    check_int,
    params_dict,
)
from igtrack_jax.app.study import StudyRun
from igtrack_jax.finite import NonFiniteError
from igtrack_jax.metrics import CONFIDENCE
from igtrack_jax.params import (
    PAPER_STEPS,
    PAPER_TRIALS,
    Config,
    PlannerConfig,
    validate_config,
)
from igtrack_jax.params import ValidationError as ConfigError

# --------------------------------------------------------------------------- Table 2


#: Further seeds whose matched cells ``table2`` counts by default at the paper's size.
DEFAULT_MATCH_SEEDS = 5


def table2(
    out_dir,
    *,
    trials: int = 200,
    steps: int = 100,
    seed: int = 0,
    horizon: int = 6,
    quiet: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    objectives: Sequence[str] = PAPER_OBJECTIVES,
    filter: str = "cmkf",
    planner: str = "default",
    match_seeds: int | None = None,
) -> dict[str, Any]:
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
      decision time, ours and the paper's), ``paper_comparison`` (``matched``,
      ``cells``, ``rule``, ``assumption``, ``indicative_only``, and ``seeds``:
      ``per_seed`` (one entry per seed, the main seed first: ``seed``, ``matched``,
      ``cells``, ``by_cell[group][objective]`` with ``avg_tracking_error_m`` and
      ``paper_comparison``) and ``distribution`` (``seeds``, ``counts`` {matched
      count: seeds}, ``min``, ``median``, ``max``)), ``files``;
    * ``table2.md`` -- the table beside the paper's, with a header (settings,
      machine, dtype), the matched cells per seed and the IG/KF decision-time ratios;
    * ``table2_errors.npz`` -- ``error_<group>_<objective>`` (N, K) [m];
    * ``trajectories_rectilinear``, ``trajectories_circular`` (Figs. 1, 4),
      ``rmse_per_step`` (Figs. 2a-6a, with 95% bands), ``decision_time`` (the b
      panels), each as ``.png`` (200 dpi) and ``.pdf``.

    Each finished cell is saved in ``out_dir/.units/`` as it completes
    (:mod:`igtrack_jax.app.checkpoint`); the final files are written together
    at the end (one atomic set) and ``.units/`` is then removed.

    Args:
      out_dir: output directory.
      trials: Monte Carlo trials ``N`` (>= 1).
      steps: closed-loop steps ``K`` (>= 1).
      seed: integer seed of the trial keys.
      horizon: planning horizon ``H`` (>= 1).
      quiet: hide the progress bar (it is hidden anyway when stderr is no terminal).
      resume: reuse the valid saved cells of an interrupted run with the same
        settings (recompute missing or corrupt ones).
      overwrite: discard the saved cells of an earlier unfinished run.
      objectives: registered objective names (distinct).
      filter: a registered filter name.
      planner: the planner's settings by preset name (``PlannerConfig.preset``).
      match_seeds: further seeds (>= 0) whose matched cells are counted beside the
        main seed's: ``seed + 1`` ... ``seed + match_seeds``, the cells that have a
        paper figure, each a saved unit (0: the main seed only). ``None``
        (default): 5 at the paper's size (``trials >= 200`` and ``steps >= 100``),
        else 0, since a smaller run's comparison is indicative only.

    Returns:
      The dict written to ``table2.json``.

    Raises:
      ConfigError: on invalid input (naming the field), before any work; also
        when ``out_dir`` holds an unfinished run and neither ``resume`` nor
        ``overwrite`` is set, or when ``resume`` finds different saved settings.
      NonFiniteError: a cell produced a NaN or an infinity (nothing is saved).
    """
    trials, steps, seed = _check_common(trials, steps, seed)
    horizon = check_horizon(horizon)
    if match_seeds is None:
        match_seeds = DEFAULT_MATCH_SEEDS if trials >= 200 and steps >= 100 else 0
    match_seeds = check_int(match_seeds, "match_seeds", minimum=0, maximum=MAX_SEED - seed)
    objectives = list(objectives)
    if not objectives or len(set(objectives)) != len(objectives):
        raise ConfigError("objectives", f"must be distinct names, got {objectives}")
    for o in objectives:
        validate_config(Config(objective=o, filter=filter))
    planner_config = PlannerConfig.preset(planner, "planner")
    groups = list(scenarios.GROUPS)
    paper = paper_table2()["groups"]

    cells: dict[str, dict[str, Any]] = {g: {} for g in groups}
    trajs: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    dtype = None
    base = Config(
        max_horizon=horizon, trials=trials, steps=steps, filter=filter, planner=planner_config
    )
    common = {
        "trials": trials,
        "steps": steps,
        "horizon": horizon,
        "seed": seed,
        "filter": filter,
        "planner": _planner_dict(base),
        "x64": bool(jax.config.jax_enable_x64),
    }
    paper_cells = [
        (g, o) for g in groups for o in objectives if o in paper[g]["avg_tracking_error_m"]
    ]
    run = StudyRun(
        "table2",
        out_dir,
        {**common, "groups": groups, "objectives": objectives, "match_seeds": match_seeds},
        total=len(groups) * len(objectives) + match_seeds * len(paper_cells),
        quiet=quiet,
        resume=resume,
        overwrite=overwrite,
    )
    out = run.out
    with run:
        for g in groups:
            scenario, params = scenarios.group_scenario(g), scenarios.group_params(g)
            for obj in objectives:
                unit = run.unit(
                    {**common, "group": g, "objective": obj, "params": params_dict(params)},
                    lambda bar: _table2_cell(
                        g, obj, scenario, params, base, seed, horizon, paper[g]
                    ),
                    label=f"group {g} {obj}",
                )
                cells[g][obj] = unit.meta
                trajs[(g, obj)] = unit.arrays
                dtype = dtype or _dtype_name(unit.arrays["error"])
        per_seed = [_seed_entry(seed, {(g, o): cells[g][o] for g, o in paper_cells})]
        for s in range(seed + 1, seed + 1 + match_seeds):
            by_cell = {}
            for g, obj in paper_cells:
                scenario, params = scenarios.group_scenario(g), scenarios.group_params(g)
                unit = run.unit(
                    {
                        **common,
                        "seed": s,
                        "group": g,
                        "objective": obj,
                        "params": params_dict(params),
                        "unit": "matched cells of a further seed",
                    },
                    lambda bar: _match_cell(g, obj, scenario, params, base, s, horizon, paper[g]),
                    label=f"seed {s} group {g} {obj}",
                )
                by_cell[(g, obj)] = unit.meta
            per_seed.append(_seed_entry(s, by_cell))

    ratios = {}
    for g in groups if set(PAPER_OBJECTIVES) <= set(objectives) else ():
        ig, kf = cells[g]["ig"], cells[g]["kf"]
        ratios[g] = {
            "amortised": ig["decision_time_s"] / kf["decision_time_s"],
            "single_decision": (
                ig["single_decision_latency_s"]["median_s"]
                / kf["single_decision_latency_s"]["median_s"]
            ),
            "paper": (
                ig["paper"]["decision_time_s"]["mean"] / kf["paper"]["decision_time_s"]["mean"]
            ),
        }

    files = ["table2.json", "table2.md", "table2_errors.npz"] + [
        f"{stem}.{ext}" for stem in FIGURES for ext in ("png", "pdf")
    ]
    result = {
        "study": "table2",
        "version": run.version,
        "settings": {
            "trials": trials,
            "steps": steps,
            "horizon": horizon,
            "seed": seed,
            "match_seeds": match_seeds,
            "dtype": dtype,
            "groups": groups,
            "objectives": objectives,
            "filter": filter,
            "planner": _planner_dict(base),
            "latency": {
                "calls": LATENCY_CALLS,
                "warmup": LATENCY_WARMUP,
                "belief": {"trial": FIGURE_TRIAL, "step": steps // 2},
            },
            "confidence": CONFIDENCE,
        },
        "machine": machine_info(),
        "cells": cells,
        "ratios": ratios,
        "paper_comparison": {
            **count_matched(
                c["paper_comparison"]
                for row in cells.values()
                for c in row.values()
                if c["paper_comparison"] is not None
            ),
            "rule": f"|ours - paper| <= {MATCH_SE:g} sqrt(se_ours^2 + se_paper^2)",
            "assumption": "the paper's ten rows of a cell are independent repetitions of "
            "the same experiment: its mean has the standard error "
            "std(rows, ddof=1) / sqrt(10)",
            "indicative_only": trials < PAPER_TRIALS or steps < PAPER_STEPS,
            "seeds": {"per_seed": per_seed, "distribution": _distribution(per_seed)},
        },
        "paper_source": paper_table2()["source"],
        "files": files,
    }

    dt = float(scenarios.group_params("I").dt)
    # Every final file is serialised first and renamed into place as one set.
    contents = _table2_figures(out, trajs, cells, dt, objectives)
    contents[out / "table2_errors.npz"] = npz_bytes(
        **{f"error_{g}_{o}": t["error"] for (g, o), t in trajs.items()}
    )
    contents[out / "table2.md"] = _table2_markdown(result)
    return run.finish(result, contents, "table2.json")


def indicative_line(trials: int, steps: int) -> str | None:
    """The one line saying that cells smaller than the paper's compare only
    indicatively (``None`` at the paper's size or above)."""
    if trials >= PAPER_TRIALS and steps >= PAPER_STEPS:
        return None
    return (
        f"Indicative only: these cells are N = {trials} trials x K = {steps} steps, below "
        f"the paper's {PAPER_TRIALS} x {PAPER_STEPS}, so the comparison with the paper is "
        "indicative only."
    )


def _seed_entry(seed: int, by_cell: dict[tuple[str, str], dict[str, Any]]) -> dict[str, Any]:
    """One seed's matched count and its cells' errors and comparisons."""
    nested: dict[str, dict[str, Any]] = {}
    for (g, o), c in by_cell.items():
        nested.setdefault(g, {})[o] = {
            "avg_tracking_error_m": c["avg_tracking_error_m"],
            "paper_comparison": c["paper_comparison"],
        }
    return {
        "seed": seed,
        **count_matched(c["paper_comparison"] for c in by_cell.values()),
        "by_cell": nested,
    }


def _distribution(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    """The matched counts over the seeds: how many seeds gave each count, min,
    median, max."""
    counts = [e["matched"] for e in per_seed]
    return {
        "seeds": len(counts),
        "counts": {str(k): counts.count(k) for k in sorted(set(counts))},
        "min": min(counts),
        "median": float(np.median(counts)),
        "max": max(counts),
    }


def _match_cell(g, obj, scenario, params, base: Config, seed: int, horizon: int, pg) -> Unit:
    """One cell of a further seed: the batched run's average tracking error and its
    comparison with the paper, as a saved unit (arrays: ``per_trial_error`` (N,))."""
    config = base.replace(objective=obj)
    try:
        res = engine.run(scenario, params, config, seed=seed)
    except NonFiniteError as err:
        raise NonFiniteError(
            err.where, f"table2 cell group {g}, objective {obj}, H = {horizon}, seed {seed}"
        ) from None
    per_trial = metrics.per_trial_error(res.trajectory.error)
    meta = {
        "seed": seed,
        "group": g,
        "objective": obj,
        "avg_tracking_error_m": _ci(per_trial),
        "paper_comparison": compare_cell(per_trial, pg["avg_tracking_error_m"][obj]),
    }
    return Unit({"per_trial_error": np.asarray(per_trial)}, json.loads(json_dumps(meta)))


def _nees(traj) -> dict[str, Any]:
    """Position NEES ``e^T P_pos^-1 e`` over all trials and steps: mean, median, and the
    95% band of an N-trial average of a consistent 2-dof NEES (chi-square 2N / N)."""
    nees = np.asarray(metrics.position_nees(traj.estimate, traj.estimate_cov, traj.truth))
    lo, hi = metrics.nees_band(int(nees.shape[0]), dof=2)
    per_step = nees.mean(axis=0)
    return {
        "mean": float(nees.mean()),
        "median": float(np.median(nees)),
        "band95_of_trial_average": [lo, hi],
        "steps_with_average_in_band": float(np.mean((per_step >= lo) & (per_step <= hi))),
        "mean_in_band": bool(lo <= float(nees.mean()) <= hi),
    }


def _table2_cell(g, obj, scenario, params, base: Config, seed: int, horizon: int, pg) -> Unit:
    """One cell: the batched run and the single-decision latency, as a saved unit
    (arrays: ``error`` (N, K) and trial :data:`FIGURE_TRIAL`'s ``uav``, ``truth``,
    ``estimate`` (K, 4); meta: the cell's JSON)."""
    config = base.replace(objective=obj)
    try:
        res = engine.run(scenario, params, config, seed=seed)
    except NonFiniteError as err:
        raise NonFiniteError(
            err.where, f"table2 cell group {g}, objective {obj}, H = {horizon}"
        ) from None
    traj = res.trajectory
    latency = _single_decision_latency(traj, base.steps // 2, params, config, horizon)
    meta = {
        "group": g,
        "motion": scenarios.GROUPS[g].motion,
        "objective": obj,
        "avg_tracking_error_m": _ci(metrics.per_trial_error(traj.error)),
        "paper_comparison": (
            compare_cell(metrics.per_trial_error(traj.error), pg["avg_tracking_error_m"][obj])
            if obj in pg["avg_tracking_error_m"]
            else None
        ),
        "position_nees": _nees(traj),
        "rmse_per_step_m": metrics.rmse_per_step(traj.error).tolist(),
        "final_rmse_m": float(metrics.rmse_per_step(traj.error)[-1]),
        "decision_time_s": res.decision_time_s,
        "single_decision_latency_s": latency,
        "compile_time_s": res.compile_time_s,
        "run_time_s": res.run_time_s,
        "decisions": res.decisions,
        "paper": (
            {
                "avg_tracking_error_m": _summary(pg["avg_tracking_error_m"][obj]),
                "decision_time_s": _summary(pg["decision_time_s"][obj]),
            }
            if obj in pg["avg_tracking_error_m"]
            else None
        ),
    }
    # the meta goes through JSON now, so a fresh cell and a loaded one are equal
    meta = json.loads(json_dumps(meta))
    n = FIGURE_TRIAL
    arrays = {
        "error": traj.error,
        "uav": traj.uav[n],
        "truth": traj.truth[n],
        "estimate": traj.estimate[n],
        "estimate_cov": traj.estimate_cov[n],
    }
    return Unit(arrays, meta)


#: The figures of the study (each written as ``.png`` and ``.pdf``).
FIGURES = ("trajectories_rectilinear", "trajectories_circular", "rmse_per_step", "decision_time")


def _table2_figures(
    out: Path, trajs, cells, dt: float, objectives: Sequence[str] = PAPER_OBJECTIVES
) -> dict[Path, bytes]:
    from igtrack_jax.app import plots  # matplotlib, only for the figures

    contents = {}
    for name, g in (("rectilinear", "I"), ("circular", "III")):
        fig = plots.trajectory_figure(
            {
                o: {k: trajs[(g, o)][k] for k in ("uav", "truth", "estimate", "estimate_cov")}
                for o in objectives
            },
            title=f"Group {g} ({name} target), trial {FIGURE_TRIAL}",
        )
        contents.update(plots.figure_files(fig, out / f"trajectories_{name}"))
    errors = {g: {o: np.asarray(trajs[(g, o)]["error"]) for o in objectives} for g in cells}
    titles = {g: f"Group {g} ({scenarios.GROUPS[g].motion})" for g in cells}
    contents.update(
        plots.figure_files(
            plots.rmse_figure(errors, dt=dt, titles=titles, confidence=CONFIDENCE),
            out / "rmse_per_step",
        )
    )
    times = {
        g: {
            o: {
                "amortised": c["decision_time_s"],
                "latency": c["single_decision_latency_s"]["median_s"],
                "paper": (c["paper"]["decision_time_s"]["mean"] if c["paper"] else np.nan),
            }
            for o, c in cells[g].items()
        }
        for g in cells
    }
    contents.update(plots.figure_files(plots.decision_time_figure(times), out / "decision_time"))
    return contents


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
        f"{s['latency']['belief']['step']}). Compile: the compile time of the closed "
        "loop's executable; the group parameters are traced, so the four groups share "
        "one executable per objective (compiled once, for the first group, and reused).",
        "",
        "Comparison with the paper: each paper cell is the mean of its ten rows with the "
        "standard error of those rows (`std(rows, ddof=1) / sqrt(10)`), which assumes "
        "the rows are independent repetitions of the same experiment; ours is the mean "
        "of the per-trial errors with its standard error. A cell *matches* "
        f"(yes) when `|ours - paper| <= {MATCH_SE:g} sqrt(se_ours^2 + se_paper^2)`; `z` is "
        "the difference in combined standard errors. *sd* columns: the spread of our "
        "single trials and of the paper's rows. The paper's decision times (MATLAB "
        "R2016b, fmincon) are the mean of its rows.",
        "",
        "| group | objective | error [m]: ours, mean +- se | paper, mean +- se | z "
        "| matched | sd: our trials | sd: paper rows | position NEES: mean, median "
        "| decision time [ms]: ours, batched | ours, single | paper | compile [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g, row in result["cells"].items():
        for o, c in row.items():
            cmp = c["paper_comparison"]
            ours = (
                cmp["ours"]
                if cmp
                else {
                    "mean": c["avg_tracking_error_m"]["mean"],
                    "se": float("nan"),
                    "sd": float("nan"),
                }
            )
            lat = c["single_decision_latency_s"]["median_s"]
            nees = c["position_nees"]
            if cmp:
                paper = cmp["paper"]
                paper_cols = (
                    f"| {_m(paper['mean'])} +- {_m(paper['se'])} | {cmp['z']:+.1f} "
                    f"| {'yes' if cmp['matched'] else 'no'} | {_m(ours['sd'])} "
                    f"| {_m(paper['sd'])} "
                )
                pt = _ms(c["paper"]["decision_time_s"]["mean"])
            else:
                paper_cols, pt = "| - | - | - | - | - ", "-"
            lines.append(
                f"| {g} ({c['motion']}) | {o.upper()} "
                f"| {_m(ours['mean'])} +- {_m(ours['se']) if cmp else '-'} "
                + paper_cols
                + f"| {nees['mean']:.3g}, {nees['median']:.3g} "
                f"| {_ms(c['decision_time_s'])} | {_ms(lat)} | {pt} "
                f"| {c['compile_time_s']:.1f} |"
            )
    nb = next(iter(next(iter(result["cells"].values())).values()))["position_nees"]
    lines += [
        "",
        "Position NEES `e^T P_pos^-1 e` over all trials and steps (2 for a "
        f"consistent filter; the {100 * CONFIDENCE:g}% band of an N-trial average is "
        f"[{nb['band95_of_trial_average'][0]:.3g}, {nb['band95_of_trial_average'][1]:.3g}]"
        f"; the median of a single consistent 2-dof NEES is 2 ln 2 = 1.39).",
    ]
    pc = result["paper_comparison"]
    lines += ["", f"Matched cells: **{pc['matched']} of {pc['cells']}**."]
    indicative = indicative_line(s["trials"], s["steps"])
    if indicative is not None:
        lines += ["", indicative]
    lines += _seeds_markdown(pc["seeds"])
    lines += [
        "",
        "IG/KF ratio of the decision time (the paper reports about 0.5):",
        "",
        "| group | ours, batched | ours, single decision | paper (ratio of means) |",
        "|---|---|---|---|",
    ]
    for g, r in result["ratios"].items():  # empty unless both ig and kf ran
        lines.append(
            f"| {g} | {r['amortised']:.2f} | {r['single_decision']:.2f} | {r['paper']:.2f} |"
        )
    lines += [
        "",
        "Figures (each as PNG and PDF): `trajectories_rectilinear.png` (Fig. 1, group I), "
        "`trajectories_circular.png` (Fig. 4, group III), `rmse_per_step.png` "
        "(Figs. 2a, 3a, 5a, 6a, with 95% confidence bands), `decision_time.png` "
        "(the b panels).",
        "",
    ]
    return "\n".join(lines)


def _seeds_markdown(seeds: dict[str, Any]) -> list[str]:
    """The matched cells per seed (``z`` and yes/no per cell) and their distribution;
    nothing when only the main seed ran or no cell has a paper figure."""
    per_seed, d = seeds["per_seed"], seeds["distribution"]
    keys = [(g, o) for g, row in per_seed[0]["by_cell"].items() for o in row]
    if len(per_seed) < 2 or not keys:
        return []
    lines = [
        "",
        f"Matched cells over {d['seeds']} seeds (the same cells and settings; seed "
        f"{per_seed[0]['seed']} is the table above, the others run the average tracking "
        "error only). Each cell: `z` and whether it matches.",
        "",
        "| seed | matched | " + " | ".join(f"{g} {o.upper()}" for g, o in keys) + " |",
        "|---|---|" + "---|" * len(keys),
    ]
    for i, e in enumerate(per_seed):
        cmps = [e["by_cell"][g][o]["paper_comparison"] for g, o in keys]
        lines.append(
            f"| {e['seed']}{' (above)' if i == 0 else ''} | {e['matched']} of {e['cells']} | "
            + " | ".join(f"{c['z']:+.1f} {'yes' if c['matched'] else 'no'}" for c in cmps)
            + " |"
        )
    counts = ", ".join(
        f"{k} matched: {n} {'seed' if n == 1 else 'seeds'}" for k, n in d["counts"].items()
    )
    lines += [
        "",
        f"Distribution over the {d['seeds']} seeds: {counts}; min {d['min']}, median "
        f"{d['median']:g}, max {d['max']}.",
    ]
    return lines


# --------------------------------------------------------------------------- igtrack table2


def _arguments(p: argparse.ArgumentParser) -> None:
    study_flags(p, horizon=True)
    p.add_argument(
        "--objectives",
        metavar="NAME,...",
        help=h(f"objectives to compare ({objective_names()})", "ig,kf"),
    )
    filter_flag(p)
    planner_flag(p)
    p.add_argument(
        "--match-seeds",
        metavar="N",
        help=h(
            "further seeds (seed+1 ... seed+N) whose matched cells are counted beside "
            "the main seed's; 0 skips them",
            "5 at the paper's size (200 x 100), else 0",
        ),
    )


def cmd_table2(args, t_start: float) -> int:
    """``igtrack table2``: validate, then ``igtrack_jax.app.table2.table2``."""
    counts = count_flags(args, STUDY_DEFAULTS)
    objectives = inputs.parse_name_list(
        given(args.objectives, "ig,kf"), "objectives", inputs.check_objective
    )
    filt = inputs.check_filter(given(args.filter, "cmkf"), "filter")
    preset = inputs.check_planner_preset(given(args.planner, "default"))
    match_seeds = int_flag(
        args.match_seeds, "match_seeds", None, minimum=0, maximum=MAX_SEED - counts["seed"]
    )
    check_resume(args)
    inputs.check_memory(counts["trials"], counts["steps"])
    out_dir = prepare_out_dir(args.out)
    table2(
        out_dir,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        horizon=counts["horizon"],
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
        objectives=objectives,
        filter=filt,
        planner=preset,
        match_seeds=match_seeds,
    )
    report(out_dir, "table2.md", args.quiet, t_start)
    return 0


COMMAND = Command(
    name="table2",
    help="the paper's Table 2: four groups, both objectives",
    description="Reproduce the paper's Table 2 and Figs. 1-6: the four groups x the objectives "
    "(default ig and kf), each a batched run, beside the paper's figures (mean +- "
    "standard error of its ten rows, matched cells counted).",
    examples=[
        "igtrack table2 --out out/table2",
        "igtrack table2 --trials 50 --objectives ig,kf,pcrlb --out out/t2",
        "igtrack table2 --out out/table2 --resume   # after an interruption",
        "igtrack table2 --trials 50 --steps 50 --match-seeds 0 --out out/t2   # one seed",
    ],
    files=[
        "DIR/table2.md, DIR/table2.json, DIR/table2_errors.npz",
        "DIR/trajectories_rectilinear, trajectories_circular, rmse_per_step, "
        "decision_time (.png and .pdf)",
    ],
    arguments=_arguments,
    main=cmd_table2,
)
