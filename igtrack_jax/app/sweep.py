"""The horizon study (paper Figs. 7-8): :func:`sweep`.

Application layer: it runs the engine, writes JSON, Markdown, NumPy and PNG files
(atomically, through :mod:`igtrack_jax.app.formats`) and shows a ``tqdm`` progress
bar on a terminal; it prints nothing else. ``igtrack sweep --horizons`` calls it.

**Horizon study** (paper Figs. 7-8): for each group (default: rectilinear I and
circular III), the accuracy at *all* horizons and trials comes from ONE
compiled, batched call: ``Config(max_horizon=max(horizons))``, the group's
scenario and params stacked ``len(horizons)`` times
(:func:`igtrack_jax.scenarios.stack`) and :func:`igtrack_jax.engine.run_grid`
with the horizons as the grid axis. The plan arrays have the static length
``max(horizons)`` and the actual horizon is a traced integer with a mask
(a masked traced horizon), so the whole sweep compiles once per group. A batched run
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

The timing runs compile one program per horizon (``Config(max_horizon=h)`` is static),
most of the study's compile time at small sizes. ``timing=False`` (``igtrack sweep
--no-timing``) skips them: the accuracy is the same batched call, bit for bit, and the
decision times, their compile and run times and the self-check are ``null``, with a
note saying so.

Note (docs/theory.md, planning objectives): ``H = 1`` is degenerate. The first predicted offset
depends on no action, so a one-step plan has a constant objective and the
planner returns its warm start: the UAV keeps its initial heading and speed
(flies straight). An ``H``-step plan steers ``H - 1`` reward terms.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Sequence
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
    motion_names,
    objective_names,
    prepare_out_dir,
    report,
    study_flags,
)
from igtrack_jax.app.command import h as help_text
from igtrack_jax.app.common import (
    _check_common,
    _ci,
    _dtype_name,
    _header,
    _m,
    _ms,
    _planner_dict,
    _sep,
    machine_info,
)
from igtrack_jax.app.formats import json_dumps, npz_bytes
from igtrack_jax.app.inputs import (
    ConfigError,
    check_group,
    check_horizon,
    check_int,
    check_objective,
    params_dict,
)
from igtrack_jax.app.study import StudyRun
from igtrack_jax.errors import check_distinct
from igtrack_jax.finite import NonFiniteError
from igtrack_jax.metrics import CONFIDENCE
from igtrack_jax.motions import motion_name
from igtrack_jax.params import Config

#: The horizon study's default groups: the paper's linear and circular target.
SWEEP_DEFAULT_GROUPS = "I,III"

# --------------------------------------------------------------------------- sweep


def _check_horizons(horizons) -> list[int]:
    if isinstance(horizons, (str, bytes)) or not isinstance(horizons, Iterable):
        raise ConfigError("horizons", f"must be a sequence of integers, got {horizons!r}")
    return check_distinct(horizons, "horizons", lambda h: check_horizon(h, "horizons"))


def _check_groups(groups) -> list[str]:
    if isinstance(groups, str):
        groups = [groups]
    if not isinstance(groups, Iterable):
        raise ConfigError("groups", f"must be a sequence of group names, got {groups!r}")
    return check_distinct(groups, "groups", lambda g: check_group(g, "groups"))


def sweep(
    out_dir,
    *,
    horizons: Sequence[int] = tuple(range(1, 11)),
    trials: int = 200,
    steps: int = 100,
    seed: int = 0,
    groups: Sequence[str] = ("I", "III"),
    objective: str = "ig",
    quiet: bool = False,
    timing_trials: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    filter: str = "cmkf",
    motion: str | None = None,
    timing: bool = True,
) -> dict[str, Any]:
    """The horizon study (paper Figs. 7-8) into ``out_dir``.

    ``motion`` (a registered target motion) replaces each group's own truth motion
    (``None``: the group's).

    Per group: one compiled batched call of all horizons and trials for the
    accuracy (see the module docstring), then one timed run per horizon with
    ``Config(max_horizon=h)`` for the decision time (unless ``timing`` is False).
    Writes atomically into
    ``out_dir`` (created if missing):

    * ``sweep.json`` -- the returned dict: ``settings``, ``machine``, ``notes``,
      ``groups[group]`` with ``batched`` (compile/run time of the one call),
      ``horizons``: a list of {``horizon``, ``avg_tracking_error_m`` {mean,
      ci95_low, ci95_high}, ``final_rmse_m``, ``rmse_per_step_m`` (K,),
      ``decision_time_s``, ``compile_time_s``, ``load_time_s``,
      ``loaded_from_cache``, ``run_time_s``, ``timing_trials``} (the timing fields
      null when ``timing`` is False), and ``batched_vs_separate_max_abs_error_diff_m``
      (or null), ``files``;
    * ``sweep.md`` -- a table per group;
    * ``sweep_errors.npz`` -- ``horizons`` (G,), ``error_<group>`` (G, N, K) [m]
      from the batched call;
    * ``sweep_<group>.png`` and ``.pdf`` per group: RMSE per step for each
      horizon, average error and decision time vs horizon, with the
      degenerate ``H = 1`` drawn apart (no decision times without ``timing``: the
      panel says so).

    Args:
      out_dir: output directory.
      horizons: distinct planning horizons (each >= 1), the grid axis.
      trials: Monte Carlo trials of the accuracy runs (>= 1).
      steps: closed-loop steps of the accuracy runs (>= 1).
      seed: integer seed (the same trial keys at every horizon).
      groups: group names (default ``("I", "III")``: rectilinear and circular).
      objective: planning objective (``"ig"`` or ``"kf"``).
      quiet: hide the progress bar.
      timing_trials: trials of each timed run (default ``trials``).
      resume: reuse the valid saved groups of an interrupted run with the same
        settings (recompute missing or corrupt ones).
      overwrite: discard the saved groups of an earlier unfinished run.
      timing: run the timed runs (one program compiled per horizon, most of the
        compile time of a small study); False skips them, and ``timing_trials``
        is then unused (recorded as null).

    Each finished group (its batched call and its timed runs) is saved in
    ``out_dir/.units/`` as it completes (:mod:`igtrack_jax.app.checkpoint`); the
    final files are written together at the end and ``.units/`` is then removed.

    Returns:
      The dict written to ``sweep.json``.

    Raises:
      ConfigError: on invalid input (naming the field), before any work; also
        when ``out_dir`` holds an unfinished run and neither ``resume`` nor
        ``overwrite`` is set, or when ``resume`` finds different saved settings.
      NonFiniteError: a run produced a NaN or an infinity (nothing is saved).
    """
    hs = _check_horizons(horizons)
    gs = _check_groups(groups)
    objective = check_objective(objective)
    trials, steps, seed = _check_common(trials, steps, seed)
    timing_trials = (
        trials if timing_trials is None else check_int(timing_trials, "timing_trials", minimum=1)
    )
    if not isinstance(timing, bool):
        raise ConfigError("timing", f"must be True or False, got {timing!r}")
    if not timing:
        timing_trials = None

    G = len(hs)
    h_max = max(hs)
    batched_config = Config(
        objective=objective, filter=filter, max_horizon=h_max, trials=trials, steps=steps
    )
    results: dict[str, Any] = {}
    errors: dict[str, np.ndarray] = {}
    dtype = None
    common = {
        "horizons": hs,
        "trials": trials,
        "steps": steps,
        "seed": seed,
        "objective": objective,
        "filter": filter,
        "timing": timing,
        "timing_trials": timing_trials,
        "planner": _planner_dict(batched_config),
        "x64": bool(jax.config.jax_enable_x64),
    }
    if motion is not None:
        common["motion"] = motion
    run = StudyRun(
        "sweep",
        out_dir,
        {**common, "groups": gs},
        total=len(gs) * (1 + G if timing else 1),
        quiet=quiet,
        resume=resume,
        overwrite=overwrite,
    )
    out = run.out
    with run:
        for g in gs:
            scenario, params = scenarios.group_scenario(g, motion), scenarios.group_params(g)
            unit = run.unit(
                {**common, "group": g, "params": params_dict(params)},
                lambda bar: _sweep_group(
                    g,
                    scenario,
                    params,
                    hs,
                    batched_config,
                    objective,
                    timing_trials,
                    trials,
                    steps,
                    seed,
                    bar,
                    timing,
                ),
                advance=1 + G if timing else 1,
            )
            err = unit.arrays["error"]  # (G, N, K)
            dtype = dtype or _dtype_name(err)
            errors[g] = err
            results[g] = unit.meta

    notes = [
        "H = 1 is degenerate (docs/theory.md): the first predicted offset depends on "
        "no action, so a one-step plan has a constant objective; the planner keeps its "
        "warm start and the UAV flies straight at its initial speed and heading. "
        "An H-step plan steers H - 1 reward terms.",
        f"Accuracy: one compiled batched call per group over all horizons "
        f"(max_horizon = {h_max}, traced horizon with a mask). "
        + (
            f"Decision time: a separate run per horizon with max_horizon = H "
            f"({timing_trials} trials), compilation excluded and listed apart."
            if timing
            else "Decision time: not measured. The timing runs (one program compiled per "
            "horizon) were skipped (timing=False, igtrack sweep --no-timing): the "
            "decision, compile and run times per horizon are null; the batched call's "
            "own times are listed."
        ),
    ]
    files = ["sweep.json", "sweep.md", "sweep_errors.npz"] + [
        f"sweep_{g}.{ext}" for g in gs for ext in ("png", "pdf")
    ]
    result = {
        "study": "sweep",
        "version": run.version,
        "settings": {
            "horizons": hs,
            "trials": trials,
            "steps": steps,
            "seed": seed,
            "groups": gs,
            "objective": objective,
            "timing": timing,
            "timing_trials": timing_trials,
            "dtype": dtype,
            "planner": _planner_dict(batched_config),
            "confidence": CONFIDENCE,
        },
        "machine": machine_info(),
        "notes": notes,
        "groups": results,
        "files": files,
    }

    from igtrack_jax.app import plots  # matplotlib, only for the figures

    dt = float(scenarios.group_params(gs[0]).dt)
    contents = {}  # every final file serialised first, renamed into place as one set
    for g in gs:
        rows = results[g]["horizons"]
        fig = plots.sweep_figure(
            horizons=hs,
            rmse=np.asarray([r["rmse_per_step_m"] for r in rows]),
            avg_error=np.asarray([r["avg_tracking_error_m"]["mean"] for r in rows]),
            avg_error_low=np.asarray([r["avg_tracking_error_m"]["ci95_low"] for r in rows]),
            avg_error_high=np.asarray([r["avg_tracking_error_m"]["ci95_high"] for r in rows]),
            decision_time_s=np.asarray([r["decision_time_s"] for r in rows]) if timing else None,
            dt=dt,
            title=f"Group {g} ({results[g]['motion']} target), objective {objective.upper()}: "
            "effect of the planning horizon",
        )
        contents.update(plots.figure_files(fig, out / f"sweep_{g}"))
    contents[out / "sweep_errors.npz"] = npz_bytes(
        horizons=np.asarray(hs), **{f"error_{g}": e for g, e in errors.items()}
    )
    contents[out / "sweep.md"] = _sweep_markdown(result)
    return run.finish(result, contents, "sweep.json")


def _sweep_group(
    g,
    scenario,
    params,
    hs,
    batched_config: Config,
    objective: str,
    timing_trials: int,
    trials: int,
    steps: int,
    seed: int,
    bar,
    timing: bool = True,
) -> Unit:
    """One group of the sweep as a saved unit: the batched call over all horizons
    (arrays: ``error`` (G, N, K)) and, with ``timing``, one timed run per horizon
    (meta: the group's JSON)."""
    G = len(hs)
    bar.set_postfix_str(f"group {g}, all horizons (batched)")
    try:
        res = engine.run_grid(
            scenarios.stack([scenario] * G),
            scenarios.stack([params] * G),
            np.asarray(hs),
            batched_config,
            seed=seed,
        )
    except NonFiniteError as e:
        raise NonFiniteError(
            e.where,
            f"sweep group {g}, objective {objective}, horizon {hs[e.where.grid]} (batched call)",
        ) from None
    err = res.trajectory.error  # (G, N, K)
    bar.update(1)
    rmse = metrics.rmse_per_step(err)  # (G, K)
    rows = []
    diffs = []
    for i, h in enumerate(hs):
        row = {
            "separate_run_avg_tracking_error_m": None,
            "horizon": h,
            "avg_tracking_error_m": _ci(metrics.per_trial_error(err[i])),
            "final_rmse_m": float(rmse[i, -1]),
            "rmse_per_step_m": rmse[i].tolist(),
            "decision_time_s": None,
            "compile_time_s": None,
            "load_time_s": None,
            "loaded_from_cache": None,
            "run_time_s": None,
            "timing_trials": None,
        }
        rows.append(row)
        if not timing:
            continue
        bar.set_postfix_str(f"group {g}, timing H={h}")
        try:
            timed = engine.run(
                scenario,
                params,
                Config(
                    objective=objective,
                    filter=batched_config.filter,
                    max_horizon=h,
                    trials=timing_trials,
                    steps=steps,
                ),
                seed=seed,
            )
        except NonFiniteError as e:
            raise NonFiniteError(
                e.where, f"sweep group {g}, objective {objective}, H = {h} (timed run)"
            ) from None
        if timing_trials == trials:
            diffs.append(float(np.max(np.abs(timed.trajectory.error - err[i]))))
            row["separate_run_avg_tracking_error_m"] = _ci(
                metrics.per_trial_error(timed.trajectory.error)
            )
        row.update(
            decision_time_s=timed.decision_time_s,
            compile_time_s=timed.compile_time_s,
            load_time_s=timed.load_time_s,
            loaded_from_cache=timed.loaded_from_cache,
            run_time_s=timed.run_time_s,
            timing_trials=timing_trials,
        )
        bar.update(1)
    meta = {
        "group": g,
        "motion": motion_name(int(scenario.motion)),
        "batched": {
            "max_horizon": max(hs),
            "compile_time_s": res.compile_time_s,
            "load_time_s": res.load_time_s,
            "loaded_from_cache": res.loaded_from_cache,
            "run_time_s": res.run_time_s,
            "decisions": res.decisions,
            "decision_time_s": res.decision_time_s,
        },
        "horizons": rows,
        "batched_vs_separate_max_abs_error_diff_m": max(diffs) if diffs else None,
    }
    # through JSON now, so a fresh group and a loaded one are equal
    return Unit({"error": err}, json.loads(json_dumps(meta)))


def _compile_text(entry: dict[str, Any]) -> str:
    """``compile X s``, or the load time of a program loaded from the program store."""
    if entry.get("loaded_from_cache"):
        return f"no compile (loaded from the program store in {entry['load_time_s']:.1f} s)"
    return f"compile {entry['compile_time_s']:.1f} s"


def _dash(value, fmt) -> str:
    return "-" if value is None else fmt(value)


def _compile_cell(row: dict[str, Any]) -> str:
    if row["compile_time_s"] is None:
        return "-"
    if row.get("loaded_from_cache"):
        return f"0 (loaded, {row['load_time_s']:.1f})"
    return f"{row['compile_time_s']:.1f}"


def _sweep_markdown(result: dict[str, Any]) -> str:
    s = result["settings"]
    timed = (
        f"timed runs: {s['timing_trials']} trials"
        if s.get("timing", True)
        else "timed runs: none (skipped, --no-timing)"
    )
    lines = _header(
        "Horizon study (paper Figs. 7-8)",
        result,
        extra=[
            f"- objective: {s['objective'].upper()}; horizons: "
            f"{', '.join(map(str, s['horizons']))}; {timed}"
        ],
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
            f"{_compile_text(b)}, run {b['run_time_s']:.2f} s"
            + (
                f"; largest single |error| difference from the separate runs (same keys): "
                f"{diff:.2g} m (vectorisation rounding amplified by the closed loop; see the "
                "module docstring of `igtrack_jax.experiments`). The separate runs' average "
                "errors are listed beside the batched ones."
                if diff is not None
                else "."
            )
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
                f"| {_dash(row['decision_time_s'], _ms)} | {_compile_cell(row)} |"
            )
        lines += ["", f"Figure: `sweep_{g}.png` (and `.pdf`).", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- igtrack sweep --horizons


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--horizons",
        metavar="1,2,...",
        help=help_text("planning horizons (required)", "none", "steps"),
    )
    study_flags(p, horizon=False)
    p.add_argument("--groups", metavar="I,III", help=help_text("groups", SWEEP_DEFAULT_GROUPS))
    p.add_argument(
        "--motion",
        metavar="NAME",
        help=help_text(f"target motion replacing each group's ({motion_names()})", "the group's"),
    )
    p.add_argument(
        "--objective", metavar="NAME", help=help_text(f"objective ({objective_names()})", "ig")
    )
    filter_flag(p)
    p.add_argument(
        "--no-timing",
        action="store_true",
        help="skip the timing runs (the decision time per horizon): they compile one "
        "closed-loop program per horizon, most of the study's compile time; the accuracy "
        "is unchanged, the decision times are left empty (null)",
    )


def cmd_sweep(args, t_start: float) -> int:
    """``igtrack sweep --horizons ...``: validate, then :func:`sweep`."""
    if args.horizons is None:
        raise ConfigError(
            "--horizons",
            "is required (the horizon study), or give --grid NAME=V1,V2,... (a grid sweep)",
        )
    horizons = inputs.parse_horizon_list(args.horizons, "horizons")
    counts = count_flags(args, STUDY_DEFAULTS)
    groups = inputs.parse_group_list(given(args.groups, SWEEP_DEFAULT_GROUPS), "groups")
    if args.motion is not None and "," in args.motion:
        raise ConfigError(
            "--motion",
            "the horizon study takes one motion; give several with --grid (a motion axis)",
        )
    motion = None if args.motion is None else inputs.check_motion(args.motion, "motion")
    objective = inputs.check_objective(given(args.objective, "ig"), "objective")
    check_resume(args)
    inputs.check_memory(counts["trials"], counts["steps"], grid=len(horizons))
    out_dir = prepare_out_dir(args.out)
    sweep(
        out_dir,
        horizons=horizons,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        groups=groups,
        objective=objective,
        quiet=args.quiet,
        filter=inputs.check_filter(given(args.filter, "cmkf"), "filter"),
        resume=args.resume,
        overwrite=args.overwrite,
        motion=motion,
        timing=not args.no_timing,
    )
    report(out_dir, "sweep.md", args.quiet, t_start)
    return 0


COMMAND = Command(
    name="sweep",
    help="the horizon study (paper Figs. 7-8), or a grid sweep with --grid",
    description="The horizon study: the accuracy of every horizon in one batched call per "
    "group, the decision time from separate runs per horizon (one program compiled per "
    "horizon; --no-timing skips them). With --grid NAME=V1,V2,... "
    "the command is a grid sweep instead ('igtrack sweep --grid NAME=V1 --help').",
    examples=[
        "igtrack sweep --horizons 1,2,3,4,5,6,7,8,9,10 --out out/sweep",
        "igtrack sweep --horizons 2,4,6 --groups II,IV --objective kf --out out/sweep-kf",
        "igtrack sweep --horizons 1,2,3,4,5,6 --no-timing --out out/sweep-accuracy",
    ],
    files=["DIR/sweep.md, sweep.json, sweep_errors.npz, sweep_<group>.{png,pdf}"],
    arguments=_arguments,
    main=cmd_sweep,
)
