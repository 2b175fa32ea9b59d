"""The multi-target study (``igtrack multitarget``).

A grid over the multi-target settings: groups x targets ``K`` x detection
probability ``pd`` x clutter rate x objective x association, each cell a full
multi-target run (:func:`igtrack_jax.multitarget.simulate_multitarget_batch`) of
``trials`` trials x ``steps`` steps with the same trial keys (common random numbers,
so that two cells that differ in the objective or the association are compared
trial by trial). ``K`` and the objective and association are static (one compiled
program per combination); ``pd`` and the clutter rate are traced, so the cells of one
program share its compilation.

Per cell: mean GOSPA and OSPA (each trial's mean over the steps, averaged over the
trials, with a 95% interval), the lost-track rate (the fraction of a trial's tracks
whose error at the last step exceeds the cut-off, averaged over trials, with its
interval), the mean per-target error and NEES, the scans whose clutter was capped,
and the decision time. Paired differences on the per-trial mean GOSPA: ``ig - kf``
at each (group, K, pd, clutter, association) and ``jpda - gnn`` at each (group, K,
pd, clutter, objective).

Files (docs/formats.md): ``multitarget.json``, ``multitarget.md``,
``multitarget.csv`` (one row per cell), ``multitarget_paired.csv``,
``multitarget.npz`` (per-trial mean GOSPA and per-step GOSPA of every cell, and
trial 0's trajectory), and the figures ``multitarget_gospa``,
``multitarget_lost``, ``multitarget_steps`` and ``multitarget_trajectory``
(PNG and PDF).
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import time
from typing import Any, Sequence

import numpy as np

from igtrack_jax.app import inputs
from igtrack_jax.app.checkpoint import Unit
from igtrack_jax.app.command import (
    Command,
    check_resume,
    count_flags,
    filter_names,
    given,
    h,
    prepare_out_dir,
    report,
    study_flags,
)
from igtrack_jax.app.common import machine_info
from igtrack_jax.app.study import StudyRun
from igtrack_jax.errors import ValidationError
from igtrack_jax.metrics import CONFIDENCE, mean_confidence_interval

#: The study's default grid (``igtrack multitarget`` with no grid flags).
DEFAULTS: dict[str, Any] = dict(
    groups=("I", "III"),
    targets=(1, 2, 3, 5),
    pd=(1.0, 0.9, 0.7),
    clutter_rate=(0.0, 1.0, 5.0),
    objectives=("ig", "kf"),
    associations=("gnn", "jpda"),
)

#: The cell whose trial 0 the trajectory figure shows, and whose GOSPA per step the
#: step figure shows (the bench's multi-target setting).
FEATURED = dict(targets=3, pd=0.9, clutter_rate=1.0)

_KEY = ("group", "targets", "pd", "clutter_rate", "objective", "association")


def cell_name(c: dict[str, Any]) -> str:
    """``"I/K3/pd0.9/c1/ig/jpda"``: a cell's name (the npz keys' prefix)."""
    return (
        f"{c['group']}/K{c['targets']}/pd{c['pd']:g}/c{c['clutter_rate']:g}/"
        f"{c['objective']}/{c['association']}"
    )


def _cells(groups, targets, pds, rates, objectives, associations) -> list[dict[str, Any]]:
    """The grid's cells, ordered so that one program's cells are consecutive."""
    out = []
    for g, K, o, a in itertools.product(groups, targets, objectives, associations):
        for pd, lam in itertools.product(pds, rates):
            out.append(
                dict(
                    group=g,
                    targets=int(K),
                    pd=float(pd),
                    clutter_rate=float(lam),
                    objective=o,
                    association=a,
                )
            )
    return out


class _Programs:
    """Compiled multi-target programs of this study by ``(MultiConfig, K)``."""

    def __init__(self):
        self.compiled: dict = {}

    def run(self, cell, trials, steps, seed, horizon, filt):
        """One cell: ``(arrays, meta)`` of its unit (module docstring)."""
        import jax
        import jax.numpy as jnp

        from igtrack_jax import multitarget as mt
        from igtrack_jax.clutter import Sensor, as_sensor, validate_sensor
        from igtrack_jax.finite import NonFiniteError, first_nonfinite
        from igtrack_jax.params import PlannerConfig, validate_params
        from igtrack_jax.scenarios import group_params
        from igtrack_jax.simulate import trial_keys
        from igtrack_jax.targets import MultiScenario, group_layout, validate_multi_scenario

        K = cell["targets"]
        scenario = group_layout(cell["group"], K)
        params = group_params(cell["group"])
        config = mt.MultiConfig(
            objective=cell["objective"],
            association=cell["association"],
            filter=filt,
            max_horizon=horizon,
            trials=trials,
            steps=steps,
            planner=PlannerConfig(),
        )
        validate_multi_scenario(scenario)
        mt.validate_multi_config(config, K)
        validate_params(params)
        sensor = validate_sensor(
            Sensor(
                *(
                    jnp.asarray(x, dtype=float)
                    for x in as_sensor(pd=cell["pd"], clutter_rate=cell["clutter_rate"])
                )
            )
        )
        keys = trial_keys(seed, trials)
        scenario = MultiScenario(
            *(jnp.asarray(x, jnp.int32 if i == 2 else float) for i, x in enumerate(scenario))
        )
        hz = jnp.asarray(horizon)
        t0 = time.perf_counter()
        compiled = self.compiled.get((config, K))
        if compiled is None:
            compiled = mt.simulate_multitarget_batch_jit.lower(
                keys, scenario, params, sensor, hz, config=config
            ).compile()
            self.compiled[(config, K)] = compiled
        t1 = time.perf_counter()
        out = jax.block_until_ready(compiled(keys, scenario, params, sensor, hz))
        t2 = time.perf_counter()
        traj = mt.MultiTrajectory(*(np.asarray(x) for x in jax.device_get(out)))
        where = first_nonfinite(traj)
        if where is not None:
            raise NonFiniteError(where, f"multi-target cell {cell_name(cell)}")
        return _reduce(traj, config.ospa_cutoff), dict(
            compile_time_s=t1 - t0,
            run_time_s=t2 - t1,
            decision_time_s=(t2 - t1) / (trials * steps),
            max_clutter=config.max_clutter,
            ospa_cutoff_m=float(config.ospa_cutoff),
            ospa_order=float(config.ospa_order),
        )


def _reduce(traj, cutoff: float) -> dict[str, np.ndarray]:
    """A cell's saved arrays: per-trial and per-step summaries, and trial 0."""
    error = np.asarray(traj.error)  # (N, steps, K)
    lost = error[:, -1, :] > cutoff  # (N, K)
    return dict(
        gospa_trial=np.asarray(traj.gospa).mean(axis=1),  # (N,)
        ospa_trial=np.asarray(traj.ospa).mean(axis=1),
        gospa_step_mean=np.asarray(traj.gospa).mean(axis=0),  # (steps,)
        gospa_step_std=np.asarray(traj.gospa).std(axis=0, ddof=1)
        if error.shape[0] > 1
        else np.zeros(error.shape[1]),
        lost_trial=lost.mean(axis=1),  # (N,) fraction of the trial's tracks lost
        error_target=error.mean(axis=(0, 1)),  # (K,)
        nees_target=np.asarray(traj.nees).mean(axis=(0, 1)),  # (K,)
        clutter_capped=np.asarray(np.asarray(traj.clutter_capped).sum(), dtype=np.int64),
        truth0=np.asarray(traj.truth)[0],  # (steps, K, 4)
        estimate0=np.asarray(traj.estimate)[0],
        uav0=np.asarray(traj.uav)[0],  # (steps, 4)
        measurements0=np.asarray(traj.measurements)[0],  # (steps, M, 2) range, bearing
        measurement_mask0=np.asarray(traj.measurement_mask)[0],
    )


def _interval(x: np.ndarray, name: str, unit: str = "") -> dict[str, float]:
    m, lo, hi = mean_confidence_interval(x)
    return {f"{name}{unit}": m, f"{name}_ci95_low{unit}": lo, f"{name}_ci95_high{unit}": hi}


def _row(cell: dict[str, Any], unit: Unit) -> dict[str, Any]:
    a, m = unit.arrays, unit.meta
    return dict(
        **cell,
        **_interval(a["gospa_trial"], "mean_gospa", "_m"),
        **_interval(a["ospa_trial"], "mean_ospa", "_m"),
        **_interval(a["lost_trial"], "lost_track_rate"),
        mean_error_m=float(np.mean(a["error_target"])),
        mean_nees=float(np.mean(a["nees_target"])),
        clutter_capped_scans=int(a["clutter_capped"]),
        decision_time_s=float(m["decision_time_s"]),
        compile_time_s=float(m["compile_time_s"]),
    )


def _paired(cells, units, vary: str, a: str, b: str) -> list[dict[str, Any]]:
    """``a - b`` in ``vary`` (objective or association) of the per-trial mean GOSPA,
    at every combination of the other settings where both cells exist."""
    index = {tuple(c[k] for k in _KEY): u for c, u in zip(cells, units)}
    out = []
    seen = set()
    for c in cells:
        rest = tuple((k, c[k]) for k in _KEY if k != vary)
        if rest in seen:
            continue
        seen.add(rest)
        ka = tuple(a if k == vary else c[k] for k in _KEY)
        kb = tuple(b if k == vary else c[k] for k in _KEY)
        if ka not in index or kb not in index:
            continue
        d = index[ka].arrays["gospa_trial"] - index[kb].arrays["gospa_trial"]
        m, lo, hi = mean_confidence_interval(d)
        verdict = "tie" if lo <= 0.0 <= hi else (f"{a} better" if hi < 0 else f"{b} better")
        out.append(
            dict(
                **dict(rest),
                compared=vary,
                difference=f"{a} - {b}",
                mean_gospa_diff_m=m,
                ci95_low_m=lo,
                ci95_high_m=hi,
                verdict=verdict,
            )
        )
    return out


def multitarget_study(
    out_dir,
    *,
    groups: Sequence[str] = DEFAULTS["groups"],
    targets: Sequence[int] = DEFAULTS["targets"],
    pd: Sequence[float] = DEFAULTS["pd"],
    clutter_rate: Sequence[float] = DEFAULTS["clutter_rate"],
    objectives: Sequence[str] = DEFAULTS["objectives"],
    associations: Sequence[str] = DEFAULTS["associations"],
    filter: str = "cmkf",
    trials: int = 200,
    steps: int = 100,
    seed: int = 0,
    horizon: int = 6,
    quiet: bool = False,
    resume: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Run the multi-target grid into ``out_dir`` (module docstring).

    Args:
      out_dir: output directory (created if missing).
      groups: groups whose scenario and parameters each cell takes.
      targets: numbers of targets ``K >= 1`` (each the group's default layout).
      pd: detection probabilities in ``(0, 1]``.
      clutter_rate: mean false alarms per scan, ``>= 0``.
      objectives: multi-target objectives (:data:`~igtrack_jax.mt_objectives.MULTI_OBJECTIVES`).
      associations: associations (:data:`~igtrack_jax.association.ASSOCIATIONS`).
      filter: the filter of every track.
      trials: Monte Carlo trials per cell (the same trial keys in every cell).
      steps: closed-loop steps.
      seed: seed of the trial keys.
      horizon: planning horizon.
      quiet: no progress bar.
      resume: reuse the finished cells of an interrupted run.
      overwrite: discard the saved cells of an unfinished run.

    Returns:
      The ``multitarget.json`` dict.

    Raises:
      ValidationError: naming the field, before any work.
    """
    from igtrack_jax.mt_objectives import MULTI_OBJECTIVES

    groups = [inputs.check_group(g, "groups") for g in groups]
    targets = [int(k) for k in targets]
    for k in targets:
        if k < 1:
            raise ValidationError("targets", f"must be >= 1, got {k}")
    pd = [inputs.check_pd(x, "pd") for x in pd]
    clutter_rate = [inputs.check_clutter_rate(x, "clutter_rate") for x in clutter_rate]
    objectives = [
        inputs._check_name(o, "objectives", MULTI_OBJECTIVES, "objective") for o in objectives
    ]
    associations = [inputs.check_association(a, "associations") for a in associations]
    multitarget_check(groups, targets, pd, clutter_rate, objectives, associations)
    cells = _cells(groups, targets, pd, clutter_rate, objectives, associations)
    settings = dict(
        groups=groups,
        targets=targets,
        pd=pd,
        clutter_rate=clutter_rate,
        objectives=objectives,
        associations=associations,
        filter=filter,
        trials=trials,
        steps=steps,
        seed=seed,
        horizon=horizon,
    )
    programs = _Programs()
    units = []
    with StudyRun(
        "multitarget",
        out_dir,
        settings,
        total=len(cells),
        quiet=quiet,
        resume=resume,
        overwrite=overwrite,
    ) as run:
        for cell in cells:

            def compute(bar, cell=cell):
                arrays, meta = programs.run(cell, trials, steps, seed, horizon, filter)
                return Unit(arrays, meta)

            units.append(
                run.unit(
                    dict(settings, cell=cell),
                    compute,
                    label=cell_name(cell),
                )
            )
        rows = [_row(c, u) for c, u in zip(cells, units)]
        paired = []
        if "ig" in objectives and "kf" in objectives:
            paired += _paired(cells, units, "objective", "ig", "kf")
        if "jpda" in associations and "gnn" in associations:
            paired += _paired(cells, units, "association", "jpda", "gnn")
        meta0 = units[0].meta
        result = {
            "study": "multitarget",
            "version": run.version,
            "settings": dict(
                settings,
                max_clutter=int(meta0["max_clutter"]),
                ospa_cutoff_m=float(meta0["ospa_cutoff_m"]),
                ospa_order=float(meta0["ospa_order"]),
                confidence=CONFIDENCE,
            ),
            "machine": machine_info(),
            "cells": rows,
            "paired": paired,
            "clutter_cap_hit": any(r["clutter_capped_scans"] > 0 for r in rows),
            "compile_time_s": float(sum(u.meta["compile_time_s"] for u in units)),
            "run_time_s": float(sum(u.meta["run_time_s"] for u in units)),
        }
        run.stamp(result)
        contents = {
            run.out / "multitarget.md": _markdown(result),
            run.out / "multitarget.csv": _csv(rows),
            run.out / "multitarget_paired.csv": _csv(paired),
            run.out / "multitarget.npz": _npz(cells, units),
        }
        contents.update(_figures(run.out, result, cells, units))
        return run.finish(result, contents, "multitarget.json")


def _csv(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    buf = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))
    w = csv.DictWriter(buf, fieldnames=fields, restval="", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _npz(cells, units) -> bytes:
    arrays = {}
    for c, u in zip(cells, units):
        n = cell_name(c)
        for k in ("gospa_trial", "gospa_step_mean", "gospa_step_std", "lost_trial"):
            arrays[f"{n}/{k}"] = u.arrays[k]
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _fmt_ci(r, name, unit="_m", f=".3g") -> str:
    return (
        f"{r[name + unit]:{f}} ({r[name + '_ci95_low' + unit]:{f}}, "
        f"{r[name + '_ci95_high' + unit]:{f}})"
    )


def _markdown(r: dict[str, Any]) -> str:
    s = r["settings"]
    lines = [
        "# Several targets: GOSPA and lost tracks against targets, detection and clutter",
        "",
        f"- trials N = {s['trials']}, steps = {s['steps']}, seed = {s['seed']}, H = "
        f"{s['horizon']}, filter {s['filter']}; GOSPA cut-off c = {s['ospa_cutoff_m']:g} m, "
        f"order p = {s['ospa_order']:g}; clutter slots per scan {s['max_clutter']}; "
        f"igtrack_jax {r['version']}",
        f"- {len(r['cells'])} cells: compiling {r['compile_time_s']:.0f} s and running "
        f"{r['run_time_s']:.0f} s in all (the cells' own times) on "
        f"{r['machine']['cpu_count']} CPUs",
        "- clutter cap: "
        + (
            "hit in "
            + ", ".join(
                f"{cell_name(c)} ({c['clutter_capped_scans']} scans)"
                for c in r["cells"]
                if c["clutter_capped_scans"]
            )
            if r["clutter_cap_hit"]
            else "never hit"
        ),
        "",
        "Mean GOSPA [m] is each trial's mean over the steps, averaged over the trials, with "
        f"its {100 * CONFIDENCE:g}% interval; lost = the fraction of tracks whose error at "
        "the last step exceeds c.",
        "",
        "| group | K | pd | clutter | objective | association | mean GOSPA [m] | lost "
        "| error [m] | NEES | decision [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in r["cells"]:
        lines.append(
            f"| {c['group']} | {c['targets']} | {c['pd']:g} | {c['clutter_rate']:g} "
            f"| {c['objective']} | {c['association']} | {_fmt_ci(c, 'mean_gospa')} "
            f"| {c['lost_track_rate']:.3f} | {c['mean_error_m']:.3g} | {c['mean_nees']:.3g} "
            f"| {1e3 * c['decision_time_s']:.3g} |"
        )
    for vary, title in (("objective", "ig - kf"), ("association", "jpda - gnn")):
        rows = [p for p in r["paired"] if p["compared"] == vary]
        if not rows:
            continue
        counts = {
            v: sum(p["verdict"] == v for p in rows) for v in sorted({p["verdict"] for p in rows})
        }
        lines += [
            "",
            f"## Paired differences: {title} (mean GOSPA, the same trials)",
            "",
            "Verdicts: " + ", ".join(f"{v} {n}" for v, n in counts.items()) + f" of {len(rows)}.",
            "",
        ]
        other = "association" if vary == "objective" else "objective"
        lines += [
            f"| group | K | pd | clutter | {other} | difference [m] ({100 * CONFIDENCE:g}% CI) | verdict |",
            "|---|---|---|---|---|---|---|",
        ]
        for p in rows:
            lines.append(
                f"| {p['group']} | {p['targets']} | {p['pd']:g} | {p['clutter_rate']:g} "
                f"| {p[other]} | {p['mean_gospa_diff_m']:+.3g} ({p['ci95_low_m']:+.3g}, "
                f"{p['ci95_high_m']:+.3g}) | {p['verdict']} |"
            )
    lines += [
        "",
        "Figures: `multitarget_gospa.png` (mean GOSPA per cell), `multitarget_lost.png` "
        "(lost-track rate), `multitarget_steps.png` (GOSPA per step with its 95% band), "
        "`multitarget_trajectory.png` (trial 0 of the featured cell); each also as PDF.",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- docs

#: The markers of the generated block in docs/multitarget.md.
DOC_BEGIN = "<!-- multitarget-study: generated by igtrack_jax.app.multitarget_study.doc_tables -->"
DOC_END = "<!-- multitarget-study: end -->"


def _find(cells, **kw):
    return next(c for c in cells if all(c[k] == v for k, v in kw.items()))


def doc_tables(r: dict[str, Any]) -> str:
    """The tables docs/multitarget.md shows, made from ``multitarget.json`` (a test
    compares the docs' block with this, so a regenerated study needs its docs).

    1. per group: mean GOSPA [m] and lost-track rate against ``K`` and ``pd`` for each
       objective with ``jpda`` at the featured clutter rate;
    2. the verdicts of the paired differences, per group;
    3. the mean GOSPA per clutter rate, averaged over the group's other cells, and the
       largest change of a cell's mean GOSPA between the smallest and largest rate.
    """
    s, cells = r["settings"], r["cells"]
    feat = _featured(s)
    lam = feat["clutter_rate"]
    a = "jpda" if "jpda" in s["associations"] else s["associations"][0]
    L = [DOC_BEGIN, ""]
    L += [
        f"**Mean GOSPA [m] (lost-track rate)**, association `{a}`, clutter {lam:g} per "
        f"scan, {s['trials']} trials x {s['steps']} steps:",
        "",
        "| group | objective | K | " + " | ".join(f"pd = {p:g}" for p in s["pd"]) + " |",
        "|---|---|---|" + "---|" * len(s["pd"]),
    ]
    for g in s["groups"]:
        for o in s["objectives"]:
            for K in s["targets"]:
                row = [
                    _find(
                        cells,
                        group=g,
                        objective=o,
                        association=a,
                        targets=K,
                        pd=p,
                        clutter_rate=lam,
                    )
                    for p in s["pd"]
                ]
                L.append(
                    f"| {g} | {o} | {K} | "
                    + " | ".join(
                        f"{c['mean_gospa_m']:.2f} ({c['lost_track_rate']:.3f})" for c in row
                    )
                    + " |"
                )
    L += [
        "",
        "**Paired differences of mean GOSPA** (the same trials; a tie when the 95% "
        "interval holds 0), cells per verdict:",
        "",
        "| group | difference | first better | tie | second better | largest gap [m] |",
        "|---|---|---|---|---|---|",
    ]
    for g in s["groups"]:
        for diff in dict.fromkeys(p["difference"] for p in r["paired"]):
            rows = [p for p in r["paired"] if p["group"] == g and p["difference"] == diff]
            first, second = diff.split(" - ")
            big = max(rows, key=lambda p: abs(p["mean_gospa_diff_m"]))
            L.append(
                f"| {g} | {diff} | {sum(p['verdict'] == first + ' better' for p in rows)} "
                f"| {sum(p['verdict'] == 'tie' for p in rows)} "
                f"| {sum(p['verdict'] == second + ' better' for p in rows)} "
                f"| {big['mean_gospa_diff_m']:+.2f} (K = {big['targets']}, pd = {big['pd']:g}, "
                f"clutter {big['clutter_rate']:g}) |"
            )
    lo, hi = min(s["clutter_rate"]), max(s["clutter_rate"])
    L += [
        "",
        "**Clutter**: mean GOSPA [m] averaged over the group's cells at each clutter rate, "
        f"and the largest change of one cell between clutter {lo:g} and {hi:g}:",
        "",
        "| group | "
        + " | ".join(f"clutter {x:g}" for x in s["clutter_rate"])
        + " | largest change [m] |",
        "|---|" + "---|" * len(s["clutter_rate"]) + "---|",
    ]
    for g in s["groups"]:
        means = [
            float(
                np.mean(
                    [c["mean_gospa_m"] for c in cells if c["group"] == g and c["clutter_rate"] == x]
                )
            )
            for x in s["clutter_rate"]
        ]
        changes = [
            _find(cells, **{**{k: c[k] for k in _KEY}, "clutter_rate": hi})["mean_gospa_m"]
            - c["mean_gospa_m"]
            for c in cells
            if c["group"] == g and c["clutter_rate"] == lo
        ]
        big = max(changes, key=abs)
        L.append(f"| {g} | " + " | ".join(f"{m:.3f}" for m in means) + f" | {big:+.3f} |")
    L += [
        "",
        "**Lost tracks**: the lost-track rate averaged over the group's cells, and its "
        "largest cell:",
        "",
        "| group | mean lost-track rate | largest (cell) |",
        "|---|---|---|",
    ]
    for g in s["groups"]:
        mine = [c for c in cells if c["group"] == g]
        big = max(mine, key=lambda c: c["lost_track_rate"])
        L.append(
            f"| {g} | {np.mean([c['lost_track_rate'] for c in mine]):.3f} "
            f"| {big['lost_track_rate']:.3f} (K = {big['targets']}, pd = {big['pd']:g}, "
            f"clutter {big['clutter_rate']:g}, {big['objective']} / {big['association']}) |"
        )
    L += ["", DOC_END]
    return "\n".join(L)


# --------------------------------------------------------------------------- figures

#: One colour and marker per (objective, association), the same in every figure.
_SERIES_STYLE = {
    ("ig", "gnn"): ("tab:blue", "o", "-"),
    ("ig", "jpda"): ("tab:cyan", "s", "--"),
    ("kf", "gnn"): ("tab:red", "^", "-"),
    ("kf", "jpda"): ("tab:orange", "D", "--"),
}


def _style(o, a, i):
    if (o, a) in _SERIES_STYLE:
        return _SERIES_STYLE[(o, a)]
    colours = ["tab:green", "tab:purple", "tab:brown", "tab:gray", "tab:olive", "tab:pink"]
    return colours[i % len(colours)], "v", ":"


def _save(fig, out, stem) -> dict:
    files = {}
    for ext in ("png", "pdf"):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, dpi=150, bbox_inches="tight")
        files[out / f"{stem}.{ext}"] = buf.getvalue()
    return files


def _ci_keys(metric: str) -> tuple[str, str]:
    """The interval's keys of a row's ``metric`` (``mean_gospa_m`` ->
    ``mean_gospa_ci95_low_m``, ``lost_track_rate`` -> ``lost_track_rate_ci95_low``)."""
    base, unit = (metric[:-2], "_m") if metric.endswith("_m") else (metric, "")
    return f"{base}_ci95_low{unit}", f"{base}_ci95_high{unit}"


def _grid_figure(out, r, metric: str, ylabel: str, stem: str, title: str) -> dict:
    """Panels pd (rows) x K (columns) per group; x = clutter rate; one line per series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = r["settings"]
    series = list(itertools.product(s["objectives"], s["associations"]))
    files = {}
    for g in s["groups"]:
        fig, axes = plt.subplots(
            len(s["pd"]),
            len(s["targets"]),
            figsize=(2.6 * len(s["targets"]) + 1, 2.2 * len(s["pd"]) + 0.8),
            sharex=True,
            sharey=True,
            squeeze=False,
        )
        xs = np.arange(len(s["clutter_rate"]))
        width = 0.12
        for i, pd in enumerate(s["pd"]):
            for j, K in enumerate(s["targets"]):
                ax = axes[i, j]
                for k, (o, a) in enumerate(series):
                    colour, marker, ls = _style(o, a, k)
                    cells = [
                        next(
                            c
                            for c in r["cells"]
                            if (
                                c["group"],
                                c["targets"],
                                c["pd"],
                                c["clutter_rate"],
                                c["objective"],
                                c["association"],
                            )
                            == (g, K, pd, lam, o, a)
                        )
                        for lam in s["clutter_rate"]
                    ]
                    y = np.array([c[metric] for c in cells])
                    k_lo, k_hi = _ci_keys(metric)
                    lo = np.array([c[k_lo] for c in cells])
                    hi = np.array([c[k_hi] for c in cells])
                    dx = (k - (len(series) - 1) / 2) * width
                    ax.errorbar(
                        xs + dx,
                        y,
                        yerr=[np.maximum(y - lo, 0), np.maximum(hi - y, 0)],
                        color=colour,
                        marker=marker,
                        ls=ls,
                        ms=4,
                        lw=1,
                        capsize=2,
                        label=f"{o} / {a}",
                    )
                ax.set_xticks(xs, [f"{lam:g}" for lam in s["clutter_rate"]])
                ax.grid(alpha=0.3)
                if i == 0:
                    ax.set_title(f"K = {K}", fontsize=10)
                if j == 0:
                    ax.set_ylabel(f"pd = {pd:g}\n{ylabel}", fontsize=9)
                if i == len(s["pd"]) - 1:
                    ax.set_xlabel("clutter rate [false alarms / scan]", fontsize=9)
        fig.suptitle(
            f"{title}, group {g} ({s['trials']} trials x {s['steps']} steps, 95% CI)", y=1.0
        )
        fig.tight_layout(rect=(0, 0, 1, 0.9))
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(
            handles,
            labels,
            loc="upper center",
            ncol=len(series),
            frameon=False,
            title="objective / association",
            bbox_to_anchor=(0.5, 0.965),
        )
        files.update(_save(fig, out, f"{stem}_{g}"))
        plt.close(fig)
    return files


def _steps_figure(out, r, cells, units) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from igtrack_jax.metrics import normal_quantile

    s = r["settings"]
    feat = _featured(s)
    z = normal_quantile()
    fig, axes = plt.subplots(
        1, len(s["groups"]), figsize=(5.2 * len(s["groups"]), 3.6), squeeze=False
    )
    series = list(itertools.product(s["objectives"], s["associations"]))
    T = 0.5
    for j, g in enumerate(s["groups"]):
        ax = axes[0, j]
        for k, (o, a) in enumerate(series):
            colour, _, ls = _style(o, a, k)
            u = next(
                u
                for c, u in zip(cells, units)
                if c["group"] == g
                and c["objective"] == o
                and c["association"] == a
                and all(c[f] == v for f, v in feat.items())
            )
            m, sd = u.arrays["gospa_step_mean"], u.arrays["gospa_step_std"]
            half = z * sd / np.sqrt(s["trials"])
            t = T * np.arange(m.size)
            ax.plot(t, m, color=colour, ls=ls, lw=1.2, label=f"{o} / {a}")
            ax.fill_between(t, m - half, m + half, color=colour, alpha=0.2, lw=0)
        ax.set_title(
            f"group {g}: K = {feat['targets']}, pd = {feat['pd']:g}, "
            f"clutter {feat['clutter_rate']:g} / scan",
            fontsize=10,
        )
        ax.set_xlabel("time [s]")
        ax.set_ylabel("GOSPA [m]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(title="objective / association", fontsize=8)
    fig.tight_layout()
    files = _save(fig, out, "multitarget_steps")
    plt.close(fig)
    return files


def _featured(s) -> dict:
    """The featured cell's settings, or the grid's nearest ones."""

    def near(values, v):
        return min(values, key=lambda x: abs(x - v))

    return dict(
        targets=near(s["targets"], FEATURED["targets"]),
        pd=near(s["pd"], FEATURED["pd"]),
        clutter_rate=near(s["clutter_rate"], FEATURED["clutter_rate"]),
    )


def _trajectory_figure(out, r, cells, units) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = r["settings"]
    feat = _featured(s)
    o = s["objectives"][0]
    a = "jpda" if "jpda" in s["associations"] else s["associations"][0]
    fig, axes = plt.subplots(
        1, len(s["groups"]), figsize=(5.4 * len(s["groups"]), 5), squeeze=False
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, g in enumerate(s["groups"]):
        ax = axes[0, j]
        u = next(
            u
            for c, u in zip(cells, units)
            if c["group"] == g
            and c["objective"] == o
            and c["association"] == a
            and all(c[f] == v for f, v in feat.items())
        )
        truth, est, uav = u.arrays["truth0"], u.arrays["estimate0"], u.arrays["uav0"]
        meas, mask = u.arrays["measurements0"], u.arrays["measurement_mask0"]
        # the scan's measurements on the ground (range, bearing from the UAV)
        K = truth.shape[1]
        r_, b_ = meas[..., 0], meas[..., 1]
        from igtrack_jax.scenarios import group_params

        hgt = float(group_params(g).altitude)
        ground = np.sqrt(np.maximum(r_**2 - hgt**2, 0.0))
        mx = uav[:, None, 0] + ground * np.cos(b_)
        my = uav[:, None, 1] + ground * np.sin(b_)
        clutter = mask.copy()
        clutter[:, :K] = False
        ax.scatter(mx[clutter], my[clutter], s=4, c="0.6", label="false alarms", zorder=1)
        for t in range(K):
            col = colours[t % len(colours)]
            ax.plot(
                truth[:, t, 0],
                truth[:, t, 1],
                color=col,
                lw=1.5,
                label=f"target {t}" if t < 6 else None,
            )
            ax.plot(est[:, t, 0], est[:, t, 1], color=col, lw=0.9, ls="--")
        ax.plot(uav[:, 0], uav[:, 1], color="k", lw=1, label="UAV")
        ax.plot(uav[0, 0], uav[0, 1], "k>", ms=6)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
        ax.set_title(
            f"group {g}, trial 0: K = {feat['targets']}, pd = {feat['pd']:g}, clutter "
            f"{feat['clutter_rate']:g}, {o} / {a}\n(solid truth, dashed track)",
            fontsize=9,
        )
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    files = _save(fig, out, "multitarget_trajectory")
    plt.close(fig)
    return files


def _figures(out, r, cells, units) -> dict:
    files = {}
    files.update(
        _grid_figure(out, r, "mean_gospa_m", "mean GOSPA [m]", "multitarget_gospa", "Mean GOSPA")
    )
    files.update(
        _grid_figure(
            out,
            r,
            "lost_track_rate",
            "lost-track rate",
            "multitarget_lost",
            "Lost tracks at the last step",
        )
    )
    files.update(_steps_figure(out, r, cells, units))
    files.update(_trajectory_figure(out, r, cells, units))
    return files


# --------------------------------------------------------------------------- igtrack multitarget


def _arguments(p: argparse.ArgumentParser) -> None:
    study_flags(p, horizon=True)
    d = DEFAULTS
    p.add_argument("--groups", metavar="G,...", help=h("groups", ",".join(d["groups"])))
    p.add_argument(
        "--targets", metavar="K,...", help=h("numbers of targets", ",".join(map(str, d["targets"])))
    )
    p.add_argument(
        "--pd",
        metavar="P,...",
        help=h("detection probabilities in (0, 1]", ",".join(f"{x:g}" for x in d["pd"])),
    )
    p.add_argument(
        "--clutter-rate",
        metavar="L,...",
        help=h("mean false alarms per scan", ",".join(f"{x:g}" for x in d["clutter_rate"])),
    )
    from igtrack_jax.association import ASSOCIATIONS
    from igtrack_jax.mt_objectives import MULTI_OBJECTIVES

    p.add_argument(
        "--objectives",
        metavar="NAME,...",
        help=h(f"multi-target objectives ({', '.join(MULTI_OBJECTIVES.names())})", "ig,kf"),
    )
    p.add_argument(
        "--associations",
        metavar="NAME,...",
        help=h(f"associations ({', '.join(ASSOCIATIONS.names())})", "gnn,jpda"),
    )
    p.add_argument(
        "--filter", metavar="NAME", help=h(f"filter of every track ({filter_names()})", "cmkf")
    )


def _float_list(text, field, check) -> list[float]:
    items = inputs._split_list(text, field)
    return [check(inputs.parse_float_text(x, field), field) for x in items]


def _int_list(text, field) -> list[int]:
    return [inputs.parse_int_text(x, field, minimum=1) for x in inputs._split_list(text, field)]


def cmd_multitarget(args, t_start: float) -> int:
    """``igtrack multitarget``: validate every flag, then the study."""
    from igtrack_jax.mt_objectives import MULTI_OBJECTIVES

    counts = count_flags(args, dict(trials=200, steps=100, seed=0, horizon=6))
    d = DEFAULTS
    groups = inputs.parse_group_list(given(args.groups, ",".join(d["groups"])))
    targets = _int_list(given(args.targets, ",".join(map(str, d["targets"]))), "targets")
    pd = _float_list(given(args.pd, ",".join(map(str, d["pd"]))), "pd", inputs.check_pd)
    rates = _float_list(
        given(args.clutter_rate, ",".join(map(str, d["clutter_rate"]))),
        "clutter_rate",
        inputs.check_clutter_rate,
    )
    objectives = inputs.parse_name_list(
        given(args.objectives, "ig,kf"),
        "objectives",
        lambda v, f: inputs._check_name(v, f, MULTI_OBJECTIVES, "objective"),
    )
    associations = inputs.parse_name_list(
        given(args.associations, "gnn,jpda"), "associations", inputs.check_association
    )
    filt = inputs.check_filter(given(args.filter, "cmkf"), "filter")
    check_resume(args)
    from igtrack_jax.clutter import DEFAULT_MAX_CLUTTER
    from igtrack_jax.multitarget import floats_per_step

    inputs.check_memory(
        counts["trials"], counts["steps"], floats=floats_per_step(max(targets), DEFAULT_MAX_CLUTTER)
    )
    # every rule of the grid before the directory is made
    multitarget_check(groups, targets, pd, rates, objectives, associations)
    out_dir = prepare_out_dir(args.out)
    multitarget_study(
        out_dir,
        groups=groups,
        targets=targets,
        pd=pd,
        clutter_rate=rates,
        objectives=objectives,
        associations=associations,
        filter=filt,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        horizon=counts["horizon"],
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
    )
    report(out_dir, "multitarget.md", args.quiet, t_start)
    return 0


def multitarget_check(groups, targets, pd, rates, objectives, associations) -> None:
    """The study's rules on its grid (ValidationError naming the field)."""
    from igtrack_jax.association import JPDA_MAX_TARGETS

    for name, values in (
        ("groups", groups),
        ("targets", targets),
        ("pd", pd),
        ("clutter_rate", rates),
        ("objectives", objectives),
        ("associations", associations),
    ):
        if not values:
            raise ValidationError(name, "must not be empty")
        if len(set(values)) != len(values):
            raise ValidationError(name, f"values must be distinct, got {list(values)}")
    if "jpda" in associations and max(targets) > JPDA_MAX_TARGETS:
        raise ValidationError(
            "targets",
            f"jpda sums exactly over joint events up to {JPDA_MAX_TARGETS} targets, got {max(targets)}",
        )


COMMAND = Command(
    name="multitarget",
    help="several targets: GOSPA and lost tracks over targets, pd, clutter, objective, association",
    description="Run the multi-target closed loop on a grid of groups x targets x detection "
    "probability x clutter rate x objective x association, each cell 200 trials x 100 steps "
    "with the same trial keys: mean GOSPA and OSPA with 95% CIs, lost-track rate, per-target "
    "error and NEES, paired differences ig - kf and jpda - gnn, and figures.",
    examples=[
        "igtrack multitarget --out out/multitarget",
        "igtrack multitarget --groups I --targets 1,3 --pd 0.9 --clutter-rate 0,1 "
        "--trials 20 --steps 30 --out out/mt",
    ],
    files=[
        "DIR/multitarget.md, DIR/multitarget.json, DIR/multitarget.csv, "
        "DIR/multitarget_paired.csv, DIR/multitarget.npz",
        "DIR/multitarget_{gospa,lost}_<group>.{png,pdf}, DIR/multitarget_steps.{png,pdf}, "
        "DIR/multitarget_trajectory.{png,pdf}",
    ],
    arguments=_arguments,
    main=cmd_multitarget,
)
