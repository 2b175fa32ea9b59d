"""The sensitivity study: what the settings the paper leaves open do to Table 2
(``igtrack sensitivity``).

For every group and both objectives, the average tracking error as a function of
each open setting, one at a time around the defaults (the other settings at their
defaults). Each setting is one grid sweep (:func:`igtrack_jax.grid.run_sweep`):
the four groups x the setting's values, x the trials, in one compiled program per
objective, metrics only (per-trial summaries; no per-step arrays are kept).

The settings (:data:`SETTINGS`) and their values:

* ``q_filter``: the filter's process-noise intensity, log-spaced 0.01 to 20;
* ``p0_pos`` and ``p0_vel``: the position and the velocity blocks of the initial
  belief covariance, separately;
* ``bank_max`` (pi/8 to 0.45 pi) and ``accel_max``: the action box;
* ``q_truth``: the truth's process noise (rectilinear groups only: the circular
  truth has none);
* ``uav_heading``: the UAV's initial heading;
* ``circle_direction``: counter-clockwise (+1, the default) or clockwise (-1)
  (circular groups only).

Per (group, objective, setting) the *swing* is the largest minus the smallest
average error over the setting's values; the tornado chart ranks the settings
by their swing. The values at which a cell would match the paper (within two
combined standard errors, :mod:`igtrack_jax.app.compare`) are recorded too.
No curve is fitted: the curves join measured points.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from igtrack_jax import grid as grid_mod
from igtrack_jax import scenarios
from igtrack_jax.app import inputs
from igtrack_jax.app.checkpoint import Unit
from igtrack_jax.app.command import (
    STUDY_DEFAULTS,
    Command,
    check_resume,
    count_flags,
    given,
    h,
    prepare_out_dir,
    report,
    study_flags,
)
from igtrack_jax.app.common import (
    PAPER_OBJECTIVES,
    machine_info,
    paper_table2,
)
from igtrack_jax.app.compare import compare_cell
from igtrack_jax.app.formats import json_dumps
from igtrack_jax.app.study import StudyRun
from igtrack_jax.metrics import CONFIDENCE
from igtrack_jax.params import PAPER_HORIZON, PlannerConfig, check_int, check_seed

GROUPS = ("I", "II", "III", "IV")
RECTILINEAR = ("I", "II")
CIRCULAR = ("III", "IV")


class Setting(NamedTuple):
    """One open setting: its grid field, values, unit, default, groups and label."""

    field: str
    values: tuple
    unit: str
    default: Any
    groups: tuple
    label: str
    log: bool = False


def _default_of(field: str, group: str) -> float:
    """The default value of a setting in a group (what the sweep varies around)."""
    p, sc = scenarios.group_params(group), scenarios.group_scenario(group)
    if field in p._fields:
        return float(getattr(p, field))
    return {
        "p0_pos": float(sc.P0[0, 0]),
        "p0_vel": float(sc.P0[2, 2]),
        "uav_heading": float(sc.uav0[3]),
        "circle_direction": float(np.sign(sc.omega)),
    }[field]


#: The open settings and their values (the defaults are among them).
SETTINGS = (
    Setting(
        "q_filter",
        (0.01, 0.03, 0.1, 0.3, 1.0, 2.0, 5.0, 10.0, 20.0),
        "m^2/s^3",
        "1 (I, II), 5 (III, IV)",
        GROUPS,
        "filter process noise q_filter",
        log=True,
    ),
    Setting(
        "p0_pos", (0.01, 0.1, 1.0, 10.0, 100.0), "m^2", 1.0, GROUPS, "P0 position block", log=True
    ),
    Setting(
        "p0_vel",
        (0.01, 0.1, 1.0, 4.0, 25.0, 100.0),
        "m^2/s^2",
        1.0,
        GROUPS,
        "P0 velocity block",
        log=True,
    ),
    Setting(
        "bank_max",
        tuple(round(f * math.pi, 12) for f in (1 / 8, 1 / 6, 1 / 4, 1 / 3, 0.4, 0.45)),
        "rad",
        round(math.pi / 4, 12),
        GROUPS,
        "bank bound bank_max",
    ),
    Setting(
        "accel_max",
        (1.0, 2.5, 5.0, 10.0, 20.0),
        "m/s^2",
        5.0,
        GROUPS,
        "acceleration bound accel_max",
        log=True,
    ),
    Setting(
        "q_truth",
        (0.0, 0.001, 0.01, 0.1, 1.0),
        "m^2/s^3",
        0.01,
        RECTILINEAR,
        "truth process noise q_truth",
    ),
    Setting(
        "uav_heading",
        tuple(round(f * math.pi, 12) for f in (-0.5, 0.0, 0.25, 0.5, 1.0)),
        "rad",
        0.0,
        GROUPS,
        "initial UAV heading",
    ),
    Setting(
        "circle_direction", (1.0, -1.0), "1", 1.0, CIRCULAR, "circle direction (+1 ccw, -1 cw)"
    ),
)


def _run_setting(
    s: Setting, groups, paper, planner, *, trials, steps, seed, horizon, objectives
) -> dict[str, Any]:
    """One setting's grid sweep (its groups x values, both objectives), as JSON-able
    curves ``{group: {objective: {"values", "mean_error_m", "ci95_low_m",
    "ci95_high_m", "mean_nees", "matched_paper"}}}`` and the sweep's call records."""
    grid = grid_mod.make_grid({s.field: list(s.values)}, groups=groups, horizons=[horizon])
    res = grid_mod.run_sweep(
        grid,
        objectives=objectives,
        trials=trials,
        steps=steps,
        seed=seed,
        planner=planner,
        metrics_only=True,
    )
    curves: dict[str, dict] = {}
    for i, c in enumerate(res.coords):
        g, o = c["group"], c["objective"]
        cur = curves.setdefault(g, {}).setdefault(
            o,
            {
                "values": [],
                "mean_error_m": [],
                "ci95_low_m": [],
                "ci95_high_m": [],
                "mean_nees": [],
                "matched_paper": [],
            },
        )
        cur["values"].append(float(c[s.field]))
        for k in ("mean_error_m", "ci95_low_m", "ci95_high_m", "mean_nees"):
            cur[k].append(float(getattr(res, k)[i]))
        cmp = compare_cell(res.trial_mean_error_m[i], paper[g]["avg_tracking_error_m"][o])
        cur["matched_paper"].append(bool(cmp["matched"]))
    return json.loads(json_dumps({"curves": curves, "calls": list(res.calls)}))


def _swing(values: list[float]) -> float:
    return float(max(values) - min(values))


def sensitivity(
    out_dir,
    *,
    trials: int = 200,
    steps: int = 100,
    seed: int = 0,
    horizon: int = PAPER_HORIZON,
    settings: tuple[str, ...] | None = None,
    groups: tuple[str, ...] = GROUPS,
    planner: PlannerConfig | None = None,
    quiet: bool = False,
    resume: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Run the sensitivity study into ``out_dir``.

    Writes ``sensitivity.json`` (the returned dict), ``sensitivity.md`` (per group:
    the tornado ranking and each setting's curve as a table) and, per group,
    ``sensitivity_<group>.png``/``.pdf`` (a tornado chart and the curves).

    Args:
      out_dir: output directory (created if missing).
      trials: Monte Carlo trials per point; steps: closed-loop steps.
      seed: seed of the trial keys (common to every point).
      horizon: planning horizon.
      settings: names of :data:`SETTINGS` to run (default all).
      groups: groups to run (a setting runs on its own groups among these).
      planner: planner settings (default :class:`PlannerConfig`).
      quiet: no progress bar.
      resume: reuse the settings already finished by an interrupted run in
        ``out_dir`` (one saved unit per setting, :mod:`igtrack_jax.app.checkpoint`).
      overwrite: discard such saved units and start again.

    Raises:
      ValidationError: naming the field, before any work.
    """
    trials, steps = check_int(trials, "trials", 1), check_int(steps, "steps", 1)
    seed = check_seed(seed)
    by_name = {s.field: s for s in SETTINGS}
    names = list(by_name) if settings is None else list(settings)
    for n in names:
        if n not in by_name:
            from igtrack_jax.params import ValidationError

            raise ValidationError(
                "settings", f"unknown setting {n!r}; expected some of {list(by_name)}"
            )
    paper = paper_table2()["groups"]
    planner = planner or PlannerConfig()
    common = {
        "trials": trials,
        "steps": steps,
        "seed": seed,
        "horizon": horizon,
        "planner": planner.to_dict(),
        "objectives": list(PAPER_OBJECTIVES),
    }
    run = StudyRun(
        "sensitivity",
        out_dir,
        {**common, "settings": names, "groups": list(groups)},
        total=len(names),
        quiet=quiet,
        resume=resume,
        overwrite=overwrite,
    )
    out = run.out
    curves: dict[str, dict] = {g: {} for g in groups}
    calls = []
    with run:
        for name in names:
            s = by_name[name]
            gs = [g for g in s.groups if g in groups]
            if not gs:
                run.advance()
                continue
            meta = run.unit(
                {**common, "setting": name, "values": list(s.values), "groups": gs},
                lambda bar: Unit(
                    {},
                    _run_setting(
                        s,
                        gs,
                        paper,
                        planner,
                        trials=trials,
                        steps=steps,
                        seed=seed,
                        horizon=horizon,
                        objectives=PAPER_OBJECTIVES,
                    ),
                ),
                label=name,
            ).meta
            calls.append({"setting": name, "calls": meta["calls"]})
            for g, per_obj in meta["curves"].items():
                curves[g][name] = per_obj

    summary: dict[str, dict] = {}
    for g in groups:
        summary[g] = {}
        for o in PAPER_OBJECTIVES:
            rows = []
            for name, per_obj in curves[g].items():
                cur = per_obj[o]
                rows.append(
                    {
                        "setting": name,
                        "swing_m": _swing(cur["mean_error_m"]),
                        "min_m": min(cur["mean_error_m"]),
                        "max_m": max(cur["mean_error_m"]),
                        "argmin": cur["values"][int(np.argmin(cur["mean_error_m"]))],
                        "argmax": cur["values"][int(np.argmax(cur["mean_error_m"]))],
                        "matching_values": [
                            v for v, m in zip(cur["values"], cur["matched_paper"]) if m
                        ],
                    }
                )
            rows.sort(key=lambda r: -r["swing_m"])
            summary[g][o] = rows
    result = {
        "study": "sensitivity",
        "version": run.version,
        "settings": {
            "trials": trials,
            "steps": steps,
            "seed": seed,
            "horizon": horizon,
            "groups": list(groups),
            "objectives": list(PAPER_OBJECTIVES),
            "planner": planner.to_dict(),
            "swept": [
                {
                    "field": s.field,
                    "values": list(s.values),
                    "unit": s.unit,
                    "default": s.default,
                    "groups": list(s.groups),
                    "label": s.label,
                }
                for s in SETTINGS
                if s.field in names
            ],
            "defaults": {g: {n: _default_of(n, g) for n in names} for g in groups},
            "paper_match_rule": "|ours - paper| <= 2 sqrt(se_ours^2 + se_paper^2), "
            "the paper's se from its ten rows",
        },
        "machine": machine_info(),
        "curves": curves,
        "tornado": summary,
        "calls": calls,
    }
    run.stamp(result)  # the Markdown quotes the wall time
    contents: dict[Path, Any] = {out / "sensitivity.md": _markdown(result)}
    from igtrack_jax.app import plots  # matplotlib, only for the figures

    labels = {s.field: s for s in SETTINGS}
    for g in groups:
        if curves[g]:
            fig = plots.sensitivity_figure(
                g,
                curves[g],
                summary[g],
                labels,
                paper={
                    o: float(np.mean(paper[g]["avg_tracking_error_m"][o])) for o in PAPER_OBJECTIVES
                },
            )
            contents.update(plots.figure_files(fig, out / f"sensitivity_{g}"))
    return run.finish(result, contents, "sensitivity.json")


def _g(x: float) -> str:
    return f"{x:.3g}"


def _markdown(r: dict[str, Any]) -> str:
    s = r["settings"]
    pct = f"{100 * CONFIDENCE:g}"
    lines = [
        "# Sensitivity of Table 2 to the settings the paper leaves open",
        "",
        f"- trials N = {s['trials']}, steps K = {s['steps']}, seed = {s['seed']}, "
        f"horizon H = {s['horizon']}; one setting varied at a time, the others at "
        "their defaults",
        f"- a value *matches* the paper when {s['paper_match_rule']}",
        f"- igtrack_jax {r['version']}; wall time {r['wall_time_s']:.0f} s",
        "",
    ]
    for g, per_obj in r["tornado"].items():
        lines += [
            f"## Group {g}",
            "",
            "Tornado ranking (swing = largest minus smallest average error over the "
            "setting's values):",
            "",
            "| rank | IG: setting | swing [m] | min..max [m] | matches paper at "
            "| KF: setting | swing [m] | min..max [m] | matches paper at |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        ig_rows, kf_rows = per_obj["ig"], per_obj["kf"]
        for k in range(max(len(ig_rows), len(kf_rows))):
            cells = []
            for rows in (ig_rows, kf_rows):
                if k < len(rows):
                    x = rows[k]
                    match = ", ".join(_g(v) for v in x["matching_values"]) or "none"
                    cells += [
                        x["setting"],
                        _g(x["swing_m"]),
                        f"{_g(x['min_m'])}..{_g(x['max_m'])}",
                        match,
                    ]
                else:
                    cells += ["", "", "", ""]
            lines.append(f"| {k + 1} | " + " | ".join(cells) + " |")
        lines += [""]
        for name, cur in r["curves"][g].items():
            lines += [
                f"{name}:",
                "",
                f"| value | IG error [m] ({pct}% CI) | IG NEES "
                f"| KF error [m] ({pct}% CI) | KF NEES |",
                "|---|---|---|---|---|",
            ]
            ig_c, kf_c = cur["ig"], cur["kf"]
            for j, v in enumerate(ig_c["values"]):
                lines.append(
                    f"| {_g(v)} | {_g(ig_c['mean_error_m'][j])} ({_g(ig_c['ci95_low_m'][j])}, "
                    f"{_g(ig_c['ci95_high_m'][j])}){' *' if ig_c['matched_paper'][j] else ''} "
                    f"| {_g(ig_c['mean_nees'][j])} "
                    f"| {_g(kf_c['mean_error_m'][j])} ({_g(kf_c['ci95_low_m'][j])}, "
                    f"{_g(kf_c['ci95_high_m'][j])}){' *' if kf_c['matched_paper'][j] else ''} "
                    f"| {_g(kf_c['mean_nees'][j])} |"
                )
            lines += ["", "(* matches the paper's cell)", ""]
        lines += [f"Figure: `sensitivity_{g}.png` (and `.pdf`).", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- igtrack sensitivity


def _arguments(p: argparse.ArgumentParser) -> None:
    study_flags(p, horizon=True)
    p.add_argument(
        "--settings",
        metavar="NAME,...",
        help=h(
            "settings to vary",
            "all: q_filter, p0_pos, p0_vel, bank_max, "
            "accel_max, q_truth, uav_heading, circle_direction",
        ),
    )
    p.add_argument("--groups", metavar="I,II,III,IV", help=h("groups", "I,II,III,IV"))


def cmd_sensitivity(args, t_start: float) -> int:
    """``igtrack sensitivity``: validate, then ``igtrack_jax.app.sensitivity.sensitivity``."""
    counts = count_flags(args, STUDY_DEFAULTS)
    groups = inputs.parse_group_list(given(args.groups, "I,II,III,IV"), "groups")
    known = [s.field for s in SETTINGS]
    settings = None
    if args.settings is not None:
        settings = inputs.parse_name_list(
            args.settings, "settings", lambda v, f: inputs._check_name(v, f, known, "setting")
        )
    check_resume(args)
    out_dir = prepare_out_dir(args.out)
    sensitivity(
        out_dir,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        horizon=counts["horizon"],
        settings=settings,
        groups=tuple(groups),
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
    )
    report(out_dir, None, args.quiet, t_start)
    return 0


COMMAND = Command(
    name="sensitivity",
    help="the settings the paper leaves open, one at a time",
    description="Vary each setting the paper leaves open around the defaults (q_filter, the "
    "P0 blocks, the action box, q_truth, the UAV's heading, the circle's "
    "direction), for every group and both objectives; tornado ranking and curves.",
    examples=[
        "igtrack sensitivity --out out/sensitivity",
        "igtrack sensitivity --settings q_filter,p0_vel --groups III --trials 50 --out out/s",
    ],
    files=["DIR/sensitivity.md, DIR/sensitivity.json, DIR/sensitivity_<group>.{png,pdf}"],
    arguments=_arguments,
    main=cmd_sensitivity,
)
