"""The objectives-and-filters study (``igtrack objectives``).

Every registered objective x the four groups, with the paper's filter
(``cmkf``) and with the radar-aware one (``ekf``), each a full Table 2 run
(:func:`igtrack_jax.app.table2.table2`, written to ``DIR/<filter>/``), and one
combined table: average tracking error with its 95% confidence interval, mean
and median position NEES with the chi-square 95% band of an N-trial average,
and the decision time. Two targets are checked and reported as they are:

* an objective at least as accurate as the better of ``ig`` and ``kf`` in every
  group (its mean error at most the smaller of theirs), at no more than ``ig``'s
  decision time (batched, amortised);
* a filter whose mean position NEES lies in the band in every group (the
  closed loop of the ``ig`` objective; every objective is listed).
"""

from __future__ import annotations

import argparse
from typing import Any, Sequence

from igtrack_jax.app import inputs
from igtrack_jax.app.command import (
    STUDY_DEFAULTS,
    Command,
    check_resume,
    count_flags,
    filter_names,
    given,
    h,
    objective_names,
    prepare_out_dir,
    report,
    study_flags,
)
from igtrack_jax.app.common import PAPER_OBJECTIVES, machine_info
from igtrack_jax.app.study import StudyRun
from igtrack_jax.app.table2 import table2
from igtrack_jax.metrics import CONFIDENCE
from igtrack_jax.params import ValidationError


def objectives_study(
    out_dir,
    *,
    objectives: Sequence[str] | None = None,
    filters: Sequence[str] = ("cmkf", "ekf"),
    trials: int = 200,
    steps: int = 100,
    seed: int = 0,
    horizon: int = 6,
    quiet: bool = False,
    resume: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Run every objective x group with each filter into ``out_dir``.

    Writes ``DIR/<filter>/`` (a Table 2 run each), ``DIR/objectives.json`` (the
    returned dict) and ``DIR/objectives.md``.

    Args:
      out_dir: output directory (created if missing).
      objectives: objective names (default: every registered one).
      filters: filter names; the first is the reference for the objective target.
      trials: Monte Carlo trials per cell.
      steps: closed-loop steps.
      seed: seed of the trial keys (common to every cell).
      horizon: planning horizon.
      quiet: no progress bars.
      resume: reuse the finished cells of an interrupted run.
      overwrite: discard the saved cells of an unfinished run.

    Raises:
      ValidationError: naming the field, before any work.
    """
    from igtrack_jax.objectives import OBJECTIVES

    objectives = list(OBJECTIVES.names() if objectives is None else objectives)
    if not set(PAPER_OBJECTIVES) <= set(objectives):
        raise ValidationError(
            "objectives", f"must include {' and '.join(PAPER_OBJECTIVES)} (the references)"
        )
    filters = list(filters)
    if not filters:
        raise ValidationError("filters", "must not be empty")
    # each filter's Table 2 is a study of its own, with its units, in out/<filter>
    run = StudyRun("objectives", out_dir, {}, total=0, quiet=True, units=False)
    out = run.out
    runs = {}
    for f in filters:
        runs[f] = table2(
            out / f,
            trials=trials,
            steps=steps,
            seed=seed,
            horizon=horizon,
            quiet=quiet,
            resume=resume,
            overwrite=overwrite,
            objectives=objectives,
            filter=f,
        )
    rows = []
    for f, r in runs.items():
        for g, row in r["cells"].items():
            for o, c in row.items():
                e, n = c["avg_tracking_error_m"], c["position_nees"]
                rows.append(
                    {
                        "filter": f,
                        "group": g,
                        "objective": o,
                        "mean_error_m": e["mean"],
                        "ci95_low_m": e["ci95_low"],
                        "ci95_high_m": e["ci95_high"],
                        "final_rmse_m": c["final_rmse_m"],
                        "mean_nees": n["mean"],
                        "median_nees": n["median"],
                        "nees_band95": n["band95_of_trial_average"],
                        "nees_mean_in_band": n["mean_in_band"],
                        "decision_time_s": c["decision_time_s"],
                        "single_decision_s": c["single_decision_latency_s"]["median_s"],
                    }
                )
    result = {
        "study": "objectives",
        "version": run.version,
        "settings": {
            "objectives": objectives,
            "filters": filters,
            "trials": trials,
            "steps": steps,
            "seed": seed,
            "horizon": horizon,
            "planner": next(iter(runs.values()))["settings"]["planner"],
        },
        "machine": machine_info(),
        "rows": rows,
        "targets": _targets(rows, objectives, filters),
    }
    run.stamp(result)  # the Markdown quotes the wall time
    return run.finish(result, {out / "objectives.md": _markdown(result)}, "objectives.json")


def _cell(rows, f, g, o):
    return next(r for r in rows if (r["filter"], r["group"], r["objective"]) == (f, g, o))


def _targets(rows, objectives, filters) -> dict[str, Any]:
    groups = sorted({r["group"] for r in rows}, key=["I", "II", "III", "IV"].index)
    obj_target = {}
    for f in filters:
        for o in objectives:
            if o in PAPER_OBJECTIVES:
                continue
            acc = {
                g: _cell(rows, f, g, o)["mean_error_m"]
                <= min(
                    _cell(rows, f, g, "ig")["mean_error_m"], _cell(rows, f, g, "kf")["mean_error_m"]
                )
                for g in groups
            }
            fast = {
                g: _cell(rows, f, g, o)["decision_time_s"]
                <= _cell(rows, f, g, "ig")["decision_time_s"]
                for g in groups
            }
            obj_target[f"{o} / {f}"] = {
                "at_least_as_accurate": acc,
                "no_slower_than_ig": fast,
                "met": all(acc.values()) and all(fast.values()),
            }
    filt_target = {
        f: {g: _cell(rows, f, g, "ig")["nees_mean_in_band"] for g in groups} for f in filters
    }
    return {
        "objective": {
            "rule": "mean error <= min(ig, kf) mean error in every group, and "
            "batched decision time <= ig's",
            "per_objective": obj_target,
            "met_by": [k for k, v in obj_target.items() if v["met"]],
        },
        "filter": {
            "rule": "mean position NEES of the ig closed loop inside the "
            f"{100 * CONFIDENCE:g}% band of "
            "an N-trial average, in every group",
            "per_filter": {
                f: {"groups": v, "met": all(v.values())} for f, v in filt_target.items()
            },
            "met_by": [f for f, v in filt_target.items() if all(v.values())],
        },
    }


def _markdown(r: dict[str, Any]) -> str:
    s, t = r["settings"], r["targets"]
    lines = [
        "# Objectives and filters: every objective x the four groups",
        "",
        f"- trials N = {s['trials']}, steps K = {s['steps']}, seed = {s['seed']}, "
        f"H = {s['horizon']}; filters {', '.join(s['filters'])}; igtrack_jax {r['version']}",
        f"- wall time {r['wall_time_s']:.0f} s on {r['machine']['cpu_count']} CPUs",
        "",
        f"| filter | group | objective | error [m] ({100 * CONFIDENCE:g}% CI) "
        "| final RMSE [m] | NEES mean "
        "| NEES median | mean in band | decision time [ms], batched | single [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for x in r["rows"]:
        lo, hi = x["nees_band95"]
        lines.append(
            f"| {x['filter']} | {x['group']} | {x['objective']} | {x['mean_error_m']:.3g} "
            f"({x['ci95_low_m']:.3g}, {x['ci95_high_m']:.3g}) | {x['final_rmse_m']:.3g} "
            f"| {x['mean_nees']:.3g} | {x['median_nees']:.3g} "
            f"| {'yes' if x['nees_mean_in_band'] else 'no'} [{lo:.2f}, {hi:.2f}] "
            f"| {1e3 * x['decision_time_s']:.3g} | {1e3 * x['single_decision_s']:.3g} |"
        )
    lines += ["", "## Targets", "", f"Objective: {t['objective']['rule']}.", ""]
    for k, v in t["objective"]["per_objective"].items():
        worse = [g for g, ok in v["at_least_as_accurate"].items() if not ok]
        slower = [g for g, ok in v["no_slower_than_ig"].items() if not ok]
        lines.append(
            f"- {k}: {'met' if v['met'] else 'not met'}"
            + (f"; less accurate than the better of ig/kf in {', '.join(worse)}" if worse else "")
            + (f"; slower than ig in {', '.join(slower)}" if slower else "")
        )
    lines += ["", f"Filter: {t['filter']['rule']}.", ""]
    for f, v in t["filter"]["per_filter"].items():
        out_of = [g for g, ok in v["groups"].items() if not ok]
        lines.append(
            f"- {f}: {'met' if v['met'] else 'not met'}"
            + (f" (outside the band in {', '.join(out_of)})" if out_of else "")
        )
    lines += [
        "",
        "Per-filter Table 2 runs (figures, per-cell JSON): "
        + ", ".join(f"`{f}/`" for f in s["filters"])
        + ".",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- igtrack objectives


def _arguments(p: argparse.ArgumentParser) -> None:
    study_flags(p, horizon=True)
    p.add_argument(
        "--objectives",
        metavar="NAME,...",
        help=h(f"objectives ({objective_names()}; must include ig and kf)", "all registered"),
    )
    p.add_argument(
        "--filters", metavar="NAME,...", help=h(f"filters ({filter_names()})", "cmkf,ekf")
    )


def cmd_objectives(args, t_start: float) -> int:
    """``igtrack objectives``: validate, then the objectives-and-filters study."""
    from igtrack_jax.objectives import OBJECTIVES

    counts = count_flags(args, STUDY_DEFAULTS)
    objectives = inputs.parse_name_list(
        given(args.objectives, ",".join(OBJECTIVES.names())), "objectives", inputs.check_objective
    )
    filters = inputs.parse_name_list(
        given(args.filters, "cmkf,ekf"), "filters", inputs.check_filter
    )
    check_resume(args)
    inputs.check_memory(counts["trials"], counts["steps"])
    out_dir = prepare_out_dir(args.out)
    objectives_study(
        out_dir,
        objectives=objectives,
        filters=filters,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        horizon=counts["horizon"],
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
    )
    report(out_dir, "objectives.md", args.quiet, t_start)
    return 0


COMMAND = Command(
    name="objectives",
    help="every objective x the four groups, with each filter",
    description="Run every registered objective (or --objectives) on the four groups with the "
    "paper's filter and the radar-aware EKF (or --filters): accuracy with 95% CIs, "
    "position NEES with its chi-square band, decision time, and the targets.",
    examples=[
        "igtrack objectives --out out/objectives",
        "igtrack objectives --objectives ig,kf,pcrlb --filters cmkf --trials 50 --out out/o",
    ],
    files=["DIR/objectives.md, DIR/objectives.json, DIR/<filter>/ (a Table 2 run each)"],
    arguments=_arguments,
    main=cmd_objectives,
)
