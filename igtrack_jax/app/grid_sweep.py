"""The grid study behind ``igtrack sweep --grid ...`` and the files of a scaled
``igtrack run`` (``--metrics-only``, ``--chunk-size``, ``--devices``, several processes).

``igtrack sweep --grid NAME=V1,V2 [--grid ...] [--groups I,III] [--objectives ig,kf]
[--horizons 4,6] --trials N --steps K --out DIR`` runs
:func:`igtrack_jax.grid.run_sweep` and writes, as one atomic set
(:func:`igtrack_jax.app.formats.write_files`):

* ``sweep.json``: ``study``, ``version``, ``settings``, ``machine``, ``calls`` (per
  objective and filter: compile and run time, decisions, chunking, devices,
  processes), ``names`` (the coordinate columns) and ``rows``: one per grid point and
  objective, its coordinates then ``mean_error_m``, ``ci95_low_m``, ``ci95_high_m``
  (95% normal interval over trials of the per-trial time-averaged error),
  ``final_rmse_m``, ``mean_nees`` (position NEES), ``decision_time_s``, ``warning``
  (``""``, or a note that the point's filter diverged: mean NEES above
  :data:`DIVERGED_NEES`); ``paired`` (the rows of ``sweep_paired.csv``) and
  ``diverged_nees`` (the threshold);
* ``sweep.csv``: the same rows (header line, one line per row);
* ``sweep.npz``: ``coord_<name>`` (P,) per coordinate, the scalar metrics (P,),
  ``rmse_per_step_m`` and ``nees_per_step`` (P, K), ``trial_mean_error_m``,
  ``trial_final_error_m``, ``trial_mean_nees`` (P, N) and, unless ``--metrics-only``,
  the trajectory arrays of ``results.npz`` with a leading grid axis (P, N, K, ...);
* ``sweep.png``, ``sweep.pdf``: mean error with its 95% interval against the first
  swept field, a panel per group (:func:`sweep_figure_bytes`);
* ``sweep_paired.csv``: at each grid point, the paired difference of the mean error
  between every two of its objective and filter runs (they share the trial keys), with
  its 95% interval and the better run or ``tie`` (:func:`paired_differences`);
* ``sweep.md``: the points ranked by mean error, diverged filters flagged, and the
  paired table (:func:`sweep_markdown`).

The command prints one line per point, and one warning line when some point's filter
diverged (:func:`divergence_line`).

In several processes only process 0 writes.

**Resume.** In one process, every finished chunk is saved at once in ``DIR/.units/``
(:class:`igtrack_jax.app.checkpoint.ChunkUnits`: keyed by the hash of the run's fully
resolved settings, the chunk's objective, filter, point and trial ranges, and the
package version); ``--resume`` loads the valid ones and computes the rest, and the
final files are those of an uninterrupted run (timings aside). ``.units/`` is deleted
once the final files are written. Several processes (``jax.distributed``) do not save
chunks: every process must compute the same chunks, and a shared view of one
directory cannot be assumed.

**Many jobs.** ``--shard I/N`` computes one share of the chunks into ``DIR/.units/``
(:mod:`igtrack_jax.app.shards`) for ``igtrack merge`` (:mod:`igtrack_jax.app.merge`);
``--dask-scheduler ADDRESS`` runs every chunk as a task on a Dask cluster
(:mod:`igtrack_jax.app.dask_executor`). Both save the same units as a one-process run
and the files are assembled by the same code (:func:`assemble`), so they are the same
bytes, timings aside.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from igtrack_jax import grid as grid_mod
from igtrack_jax import parallel
from igtrack_jax.app import formats, inputs
from igtrack_jax.app.checkpoint import ChunkUnits, UnitStore
from igtrack_jax.app.command import (
    STUDY_DEFAULTS,
    Command,
    check_resume,
    count_flags,
    filter_flag,
    given,
    h,
    motion_names,
    objective_names,
    out_for_writer,
    report,
    scaling_args,
    scaling_flags,
    study_flags,
)
from igtrack_jax.app.common import _progress, _version, machine_info
from igtrack_jax.finite import NonFiniteError
from igtrack_jax.params import PAPER_HORIZON, PlannerConfig, ValidationError

SWEEP_JSON, SWEEP_CSV, SWEEP_NPZ, SWEEP_PNG = "sweep.json", "sweep.csv", "sweep.npz", "sweep.png"
SWEEP_PAIRED, SWEEP_MD = "sweep_paired.csv", "sweep.md"
SWEEP_PDF = "sweep.pdf"

#: A point's filter is flagged as diverged when its mean position NEES (over trials
#: and steps) exceeds this, or is not finite (docs/formats.md). A consistent filter
#: gives 2; a mean above 1000 is dominated by trials whose filter has lost the target.
DIVERGED_NEES = 1e3

#: The coordinates that tell the compared runs of one grid point apart.
_COMPARED = ("objective", "filter")

#: ``igtrack run --metrics-only``'s archive (instead of ``results.npz``).
SUMMARIES_FILE = "summaries.npz"


def _store(
    out_dir, study: str, settings: dict, *, resume: bool, overwrite: bool, devices: int | None
):
    """The chunk store of a one-process run (``None`` in several processes, where
    ``resume`` is refused). ``settings`` gain what else changes a chunk's arrays: the
    resolved device count, the planner, x64."""
    if jax.process_count() > 1:
        if resume:
            raise ValidationError(
                "resume",
                "needs a single process (chunks are not saved "
                "when the run spans several processes)",
            )
        return None, None
    full = {
        **settings,
        "devices": int(devices or jax.local_device_count()),
        "planner": PlannerConfig().to_dict(),
        "x64": bool(jax.config.jax_enable_x64),
    }
    units = UnitStore(out_dir, study, full, _version(), resume=resume, overwrite=overwrite)
    return units, ChunkUnits(units, full)


@contextlib.contextmanager
def _abandon_on_failure(units: UnitStore | None):
    """A refused input or a non-finite number leaves no ``.units/`` this run started
    (:meth:`UnitStore.abandon`); an interrupt or a crash keeps what was saved."""
    try:
        yield
    except (ValidationError, NonFiniteError):
        if units is not None and parallel.is_writer():
            units.abandon()
        raise


def _grid_settings(grid: grid_mod.Grid) -> dict:
    return {"names": list(grid.names), "coords": [dict(c) for c in grid.coords]}


def sweep_settings(
    grid: grid_mod.Grid,
    *,
    objectives,
    filters,
    trials: int,
    steps: int,
    seed: int,
    chunk_size: int | None,
    metrics_only: bool,
) -> dict:
    """The settings a grid sweep's unit store is keyed by (before the resolved device
    count, planner and x64 are added): the same for a one-process run, every shard
    of it, a Dask run and a merge, so that they all read and write the same units."""
    return {
        "grid": _grid_settings(grid),
        "objectives": list(objectives),
        "filters": list(filters),
        "trials": trials,
        "steps": steps,
        "seed": seed,
        "chunk_size": chunk_size,
        "metrics_only": bool(metrics_only),
    }


def grid_sweep(
    out_dir,
    grid: grid_mod.Grid,
    *,
    objectives,
    filters=("cmkf",),
    trials: int,
    steps: int,
    seed: int,
    chunk_size: int | None = None,
    metrics_only: bool = False,
    devices: int | None = None,
    quiet: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    executor=None,
) -> grid_mod.SweepResult:
    """Run ``grid`` and write the four files into ``out_dir`` (process 0 only).

    Args:
      out_dir: the output directory (exists).
      grid: from :func:`igtrack_jax.grid.make_grid`.
      objectives: registered objective names.
      filters: registered filter names.
      trials: Monte Carlo trials per grid point.
      steps: closed-loop steps per trial.
      seed: seed of the shared trial keys.
      chunk_size: (point, trial) pairs per compiled call (as
        :func:`igtrack_jax.grid.run_sweep`).
      metrics_only: keep the summaries only.
      devices: local devices per process (default all).
      quiet: no progress bar.
      resume: load the valid chunks saved in ``out_dir/.units`` by an interrupted run
        with the same settings.
      overwrite: discard the chunks of an earlier unfinished run.
      executor: ``executor(store, tags, job)``, called before the sweep is assembled,
        computes the chunks elsewhere and saves each into ``store`` (the run's
        :class:`~igtrack_jax.app.checkpoint.ChunkUnits`) as it arrives;
        ``tags`` are :func:`igtrack_jax.grid.chunk_tags`, ``job`` the keyword
        arguments of :func:`igtrack_jax.grid.run_chunks` (the grid and sizes, the
        resolved device count). The assembly then loads every chunk (none is computed
        here unless the executor left it out). ``None``: compute here
        (:mod:`igtrack_jax.app.dask_executor` is the other one).

    Raises:
      ValidationError: an unfinished run in ``out_dir`` without ``resume`` or
        ``overwrite``; different saved settings on ``resume``; ``resume`` in several
        processes.
      NonFiniteError: a non-finite number (nothing is written).
    """
    t0 = time.perf_counter()
    settings = sweep_settings(
        grid,
        objectives=objectives,
        filters=filters,
        trials=trials,
        steps=steps,
        seed=seed,
        chunk_size=chunk_size,
        metrics_only=metrics_only,
    )
    units, store = _store(
        out_dir, "grid_sweep", settings, resume=resume, overwrite=overwrite, devices=devices
    )
    if executor is not None:
        if store is None:
            raise ValidationError("dask_scheduler", "needs a single process (no jax.distributed)")
        with _abandon_on_failure(units):
            tags = grid_mod.chunk_tags(
                grid,
                objectives=objectives,
                filters=filters,
                trials=trials,
                steps=steps,
                chunk_size=chunk_size,
                metrics_only=metrics_only,
            )
            job = dict(
                grid=grid,
                objectives=list(objectives),
                filters=list(filters),
                trials=trials,
                steps=steps,
                seed=seed,
                chunk_size=chunk_size,
                metrics_only=bool(metrics_only),
                devices=store.settings["devices"],
            )
            executor(store, tags, job)
    return assemble(
        out_dir,
        grid,
        units,
        store,
        objectives=objectives,
        filters=filters,
        trials=trials,
        steps=steps,
        seed=seed,
        chunk_size=chunk_size,
        metrics_only=metrics_only,
        devices=devices,
        quiet=quiet,
        t0=t0,
    )


def assemble(
    out_dir,
    grid: grid_mod.Grid,
    units: UnitStore | None,
    store,
    *,
    objectives,
    filters,
    trials: int,
    steps: int,
    seed: int,
    chunk_size: int | None,
    metrics_only: bool,
    devices: int | None,
    quiet: bool,
    t0: float,
) -> grid_mod.SweepResult:
    """:func:`igtrack_jax.grid.run_sweep` with ``store`` (chunks it holds are loaded,
    the others computed), then the files (process 0) and ``.units/`` removed: the one
    assembly of a one-process run, a Dask run and ``igtrack merge``, so that their files
    are the same bit for bit (timings aside)."""
    pairs = [(o, f) for o in objectives for f in filters]
    with _progress(len(pairs), "sweep", quiet) as bar:

        def progress(o, f, done, total):
            bar.total = total * len(pairs)
            bar.n = pairs.index((o, f)) * total + done
            bar.set_postfix_str(f"{o} {f}")
            bar.refresh()

        with _abandon_on_failure(units):
            res = grid_mod.run_sweep(
                grid,
                objectives=objectives,
                filters=filters,
                trials=trials,
                steps=steps,
                seed=seed,
                chunk_size=chunk_size,
                metrics_only=metrics_only,
                devices=devices,
                store=store,
                progress=progress,
            )
    if parallel.is_writer():
        formats.write_files(
            sweep_files(Path(out_dir), res, grid, wall_time_s=time.perf_counter() - t0)
        )
    if units is not None:
        units.finish()
    return res


def chunked_run(
    out_dir,
    scenario,
    params,
    config,
    run_settings: dict,
    *,
    seed: int,
    chunk_size: int | None,
    metrics_only: bool,
    devices: int | None,
    quiet: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    t_start: float | None = None,
) -> tuple[grid_mod.ChunkedRun, list[Path]]:
    """``igtrack run`` in chunks (:func:`igtrack_jax.grid.run_chunked`), each finished
    chunk saved in ``out_dir/.units`` (one process), then the final files (process 0).

    Args:
      out_dir: the output directory (exists).
      scenario: the group's scenario.
      params: the model parameters.
      config: the static configuration (sizes, objective, filter, planner).
      run_settings: the resolved run configuration (``summary.json``'s ``config``).
      seed: seed of the trial keys.
      chunk_size: trials per compiled call (default: the per-step arrays of a chunk
        under 256 MB).
      metrics_only: keep the summaries only.
      devices: local devices per process (default all).
      quiet: no progress bar.
      resume: load the valid chunks saved in ``out_dir/.units``.
      overwrite: discard the chunks of an earlier unfinished run.
      t_start: the command's start (for ``wall_time_s``).

    Returns:
      The run and the paths written (empty on processes other than 0).

    Raises:
      As :func:`grid_sweep`.
    """
    t0 = time.perf_counter() if t_start is None else t_start
    units, store = _store(
        out_dir,
        "run",
        {"run": dict(run_settings), "chunk_size": chunk_size, "metrics_only": bool(metrics_only)},
        resume=resume,
        overwrite=overwrite,
        devices=devices,
    )
    with _progress(1, "run", quiet) as bar:

        def progress(done, total):
            bar.total, bar.n = total, done
            bar.refresh()

        with _abandon_on_failure(units):
            res = grid_mod.run_chunked(
                scenario,
                params,
                config,
                seed=seed,
                chunk_size=chunk_size,
                metrics_only=metrics_only,
                devices=devices,
                store=store,
                progress=progress,
            )
    files: dict = {}
    if parallel.is_writer():
        out, wall = Path(out_dir), time.perf_counter() - t0
        if metrics_only:
            files = metrics_run_files(out, res, run_settings, _version(), wall_time_s=wall)
        else:
            files = formats.run_files(
                out, res.as_run_output(), run_settings, _version(), wall_time_s=wall
            )
        formats.write_files(files)
    if units is not None:
        units.finish()
    return res, list(files)


def _csv_text(rows: list[dict], fieldnames: list[str] | None = None) -> str:
    buf = io.StringIO()
    fields = list(rows[0]) if fieldnames is None else fieldnames
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _show(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def diverged(mean_nees) -> np.ndarray:
    """Whether each mean position NEES marks a diverged filter: above
    :data:`DIVERGED_NEES`, or not finite; (P,) -> (P,) bool."""
    x = np.asarray(mean_nees, dtype=float)
    return ~np.isfinite(x) | (x > DIVERGED_NEES)


def sweep_rows(res: grid_mod.SweepResult) -> list[dict]:
    """The rows of ``sweep.json`` and ``sweep.csv``: :meth:`SweepResult.rows`, then
    ``warning``: ``""``, or ``"filter diverged (mean NEES ... > 1e+03)"`` for a point
    whose filter :func:`diverged`."""
    flags = diverged(res.mean_nees)
    return [
        {
            **r,
            "warning": (
                f"filter diverged (mean NEES {r['mean_nees']:.3g} > {DIVERGED_NEES:g})"
                if flag
                else ""
            ),
        }
        for r, flag in zip(res.rows(), flags)
    ]


def _point_names(res: grid_mod.SweepResult) -> list[str]:
    """The coordinates of a grid point (the names but the objective and the filter)."""
    return [n for n in res.names if n not in _COMPARED]


def paired_differences(res: grid_mod.SweepResult) -> list[dict]:
    """Paired differences of the mean error between the objectives and filters at each
    grid point (the rows of ``sweep_paired.csv``).

    Every (objective, filter) run of a grid point uses the same trial keys, so trial
    ``n`` of one run and trial ``n`` of another share the target's path and the noise:
    the per-trial difference ``d_n = e_a[n] - e_b[n]`` of the time-averaged errors is
    paired. Its mean and interval are :func:`igtrack_jax.metrics.mean_confidence_interval`
    of ``d`` at :data:`igtrack_jax.metrics.CONFIDENCE`, the rule of every interval of the
    package.

    Returns:
      One dict per grid point (in the sweep's order) and unordered pair ``a``, ``b`` of
      its runs (``a`` before ``b`` in the sweep's order of objectives, then filters): the
      point's coordinates, ``objective_a``, ``filter_a``, ``objective_b``, ``filter_b``,
      ``mean_diff_m`` (``mean_n d_n``: negative when ``a`` tracks better) [m],
      ``ci95_low_m``, ``ci95_high_m`` [m], ``better`` (the better run when the interval
      excludes 0: its objective when both share the filter, its filter when both share
      the objective, ``objective/filter`` otherwise; ``"tie"`` when the interval holds 0)
      and ``trials``.
    """
    from igtrack_jax import metrics

    names = _point_names(res)
    points: dict[tuple, list[int]] = {}
    for i, c in enumerate(res.coords):
        points.setdefault(tuple(c[n] for n in names), []).append(i)
    out = []
    for key, idx in points.items():
        for j, a in enumerate(idx):
            for b in idx[j + 1 :]:
                ca, cb = res.coords[a], res.coords[b]
                d = np.asarray(res.trial_mean_error_m[a]) - np.asarray(res.trial_mean_error_m[b])
                mean, low, high = metrics.mean_confidence_interval(d, metrics.CONFIDENCE)
                if low <= 0.0 <= high:
                    better = "tie"
                else:
                    win = ca if mean < 0 else cb
                    if ca["filter"] == cb["filter"]:
                        better = win["objective"]
                    elif ca["objective"] == cb["objective"]:
                        better = win["filter"]
                    else:
                        better = f"{win['objective']}/{win['filter']}"
                out.append(
                    {
                        **dict(zip(names, key)),
                        "objective_a": ca["objective"],
                        "filter_a": ca["filter"],
                        "objective_b": cb["objective"],
                        "filter_b": cb["filter"],
                        "mean_diff_m": float(mean),
                        "ci95_low_m": float(low),
                        "ci95_high_m": float(high),
                        "better": better,
                        "trials": int(d.size),
                    }
                )
    return out


def divergence_line(rows: list[dict], names) -> str | None:
    """The terminal's one line on the points whose filter diverged (``None`` if none)."""
    bad = [r for r in rows if r["warning"]]
    if not bad:
        return None
    where = "; ".join(", ".join(f"{n}={_show(r[n])}" for n in names) for r in bad)
    return (
        f"warning: the filter diverged (mean position NEES > {DIVERGED_NEES:g}) at "
        f"{len(bad)} of {len(rows)} points: {where}"
    )


def _cell(v, fmt: str = ".4g") -> str:
    return format(v, fmt) if isinstance(v, float) else str(v)


def sweep_markdown(res: grid_mod.SweepResult, rows: list[dict], paired: list[dict]) -> str:
    """``sweep.md``: the settings, the points ranked by mean error (best first, diverged
    filters flagged) and the paired differences at each grid point."""
    s = res.settings
    names = list(res.names)
    point = _point_names(res)
    level = f"{100 * s.get('confidence', 0.95):g}%"
    runs = sorted({(c["objective"], c["filter"]) for c in res.coords}, key=str)
    lines = [
        "# Grid sweep",
        "",
        f"{len(rows)} points ({len({tuple(c[n] for n in point) for c in res.coords})} grid "
        f"points x {len(runs)} objective/filter runs) x {s['trials']} trials x "
        f"{s['steps']} steps, seed {s['seed']}; every run of a grid point uses the same "
        "trial keys.",
        "",
        "## Points ranked by mean error",
        "",
        f"Error: mean over trials of the time-averaged tracking error with its {level} "
        f"normal interval [m]. NEES: mean position NEES (2 for a consistent filter); "
        f"above {DIVERGED_NEES:g} the filter is flagged as diverged.",
        "",
        "| rank | " + " | ".join(names) + " | error [m] (CI) | final RMSE [m] | NEES | warning |",
        "|---" * (len(names) + 5) + "|",
    ]
    order = sorted(range(len(rows)), key=lambda i: (rows[i]["mean_error_m"], i))
    for rank, i in enumerate(order, 1):
        r = rows[i]
        lines.append(
            f"| {rank} | "
            + " | ".join(_cell(r[n], "g") for n in names)
            + f" | {r['mean_error_m']:.4g} ({r['ci95_low_m']:.4g}, {r['ci95_high_m']:.4g})"
            f" | {r['final_rmse_m']:.4g} | {r['mean_nees']:.3g} | {r['warning'] or '-'} |"
        )
    lines += ["", "## Paired differences", ""]
    if not paired:
        lines.append("One objective and one filter: nothing to compare.")
    else:
        lines += [
            "a - b: mean over trials of the per-trial difference of the time-averaged "
            f"errors (same trial keys), with its {level} normal interval [m]; negative: "
            "a tracks better. *better*: the better run when the interval excludes 0, "
            "otherwise *tie*.",
            "",
            "| " + " | ".join(point) + " | a | b | a - b [m] (CI) | better |",
            "|---" * (len(point) + 4) + "|",
        ]
        for p in paired:
            lines.append(
                "| "
                + " | ".join(_cell(p[n], "g") for n in point)
                + f" | {p['objective_a']}/{p['filter_a']} | {p['objective_b']}/{p['filter_b']}"
                f" | {p['mean_diff_m']:+.3g} ({p['ci95_low_m']:+.3g}, {p['ci95_high_m']:+.3g})"
                f" | {p['better']} |"
            )
    return "\n".join(lines) + "\n"


def sweep_files(
    out: Path, res: grid_mod.SweepResult, grid: grid_mod.Grid, *, wall_time_s: float
) -> dict[Path, bytes | str]:
    """The serialised ``sweep.json``, ``sweep.csv``, ``sweep.npz``, ``sweep.png``,
    ``sweep.pdf`` (:func:`sweep_figure_bytes`), ``sweep_paired.csv``
    (:func:`paired_differences`) and ``sweep.md`` (:func:`sweep_markdown`)."""
    rows = sweep_rows(res)
    paired = paired_differences(res)
    doc = {
        "study": "grid_sweep",
        "version": _version(),
        "settings": {
            **res.settings,
            "swept": list(grid.swept),
            "groups": sorted({c["group"] for c in grid.coords}),
            "horizons": sorted({int(h) for h in grid.horizons}),
            "points": len(rows),
        },
        "machine": machine_info(),
        "calls": list(res.calls),
        "names": list(res.names),
        "rows": rows,
        "paired": paired,
        "diverged_nees": DIVERGED_NEES,
        "wall_time_s": wall_time_s,
        "files": [SWEEP_JSON, SWEEP_CSV, SWEEP_NPZ, SWEEP_PNG, SWEEP_PDF, SWEEP_PAIRED, SWEEP_MD],
    }
    arrays: dict[str, Any] = {
        f"coord_{n}": np.asarray([c[n] for c in res.coords]) for n in res.names
    }
    for name in res.METRICS + (
        "rmse_per_step_m",
        "nees_per_step",
        "trial_mean_error_m",
        "trial_final_error_m",
        "trial_mean_nees",
    ):
        arrays[name] = getattr(res, name)
    if res.trajectory is not None:
        for name in formats.RESULT_ARRAYS:
            arrays[name] = getattr(res.trajectory, name)
    return {
        out / SWEEP_JSON: formats.json_dumps(doc),
        out / SWEEP_CSV: _csv_text(rows),
        out / SWEEP_NPZ: formats.npz_bytes(**arrays),
        **{out / f"sweep.{ext}": data for ext, data in sweep_figure_bytes(res, grid).items()},
        out / SWEEP_PAIRED: _csv_text(paired, fieldnames=_paired_columns(res)),
        out / SWEEP_MD: sweep_markdown(res, rows, paired),
    }


def _paired_columns(res: grid_mod.SweepResult) -> list[str]:
    """The header of ``sweep_paired.csv`` (written even when there is no pair)."""
    return _point_names(res) + [
        "objective_a",
        "filter_a",
        "objective_b",
        "filter_b",
        "mean_diff_m",
        "ci95_low_m",
        "ci95_high_m",
        "better",
        "trials",
    ]


def sweep_figure_bytes(res: grid_mod.SweepResult, grid: grid_mod.Grid) -> dict[str, bytes]:
    """``sweep.png`` (200 dpi) and ``sweep.pdf``, ``{"png": bytes, "pdf": bytes}``: the
    average error with its 95% interval against the first swept field, one series per
    objective/filter (the same colour in every panel, one legend), one panel per group
    and per value of the other swept fields
    (:func:`igtrack_jax.app.sweep_plots.default_sweep_figure`); ``grid`` names the
    swept fields in the order given."""
    from igtrack_jax.app import plots, sweep_plots  # lazily: only the figure needs matplotlib

    table = sweep_plots.SweepTable.from_result(res, swept=grid.swept)
    fig = sweep_plots.default_sweep_figure(table)
    return {
        "png": formats.figure_bytes(fig, "png", dpi=plots.PRINT_DPI),
        "pdf": formats.figure_bytes(fig, "pdf", metadata=plots.PDF_METADATA),
    }


# --------------------------------------------------------------------------- scaled runs


def metrics_run_files(
    out: Path, res: grid_mod.ChunkedRun, settings: dict, version: str, *, wall_time_s: float
) -> dict[Path, bytes | str]:
    """``igtrack run --metrics-only``: ``summary.json`` (the keys of a normal run, from
    the summaries, the error's interval included, plus ``final_rmse_m``, ``mean_nees``,
    ``nees_per_step``, ``chunk``)
    and ``summaries.npz``: ``trial_mean_error_m``, ``trial_final_error_m``,
    ``trial_mean_nees`` (N,), ``rmse_per_step_m``, ``nees_per_step`` (K,)."""
    summary = dict(
        config=dict(settings),
        avg_tracking_error_m=res.avg_tracking_error_m,
        **formats.error_interval(res.trial_mean_error_m),
        rmse_per_step_m=[float(x) for x in res.rmse_per_step_m],
        decision_time_s=float(res.decision_time_s),
        compile_time_s=float(res.compile_time_s),
        wall_time_s=float(wall_time_s),
        version=version,
        final_rmse_m=float(res.rmse_per_step_m[-1]),
        mean_nees=float(np.mean(res.trial_mean_nees)),
        nees_per_step=[float(x) for x in res.nees_per_step],
        metrics_only=True,
        chunk=dict(res.chunk),
        files=[formats.SUMMARY_FILE, SUMMARIES_FILE],
    )
    arrays = {
        name: getattr(res, name)
        for name in (
            "trial_mean_error_m",
            "trial_final_error_m",
            "trial_mean_nees",
            "rmse_per_step_m",
            "nees_per_step",
        )
    }
    return {
        out / formats.SUMMARY_FILE: formats.json_dumps(summary),
        out / SUMMARIES_FILE: formats.npz_bytes(**arrays),
    }


# --------------------------------------------------------------------------- igtrack sweep --grid


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--grid",
        metavar="NAME=V1,V2,...",
        action="append",
        required=True,
        help="a swept Params field or scenario knob (repeat the flag for a product; "
        "see docs/scaling.md)",
    )
    p.add_argument(
        "--horizons", metavar="1,2,...", help=h("planning horizons (an axis)", 6, "steps")
    )
    study_flags(p, horizon=False)
    p.add_argument("--groups", metavar="I,III", help=h("groups (an axis)", "I"))
    p.add_argument(
        "--motion",
        metavar="NAME[,...]",
        help=h(
            f"target motion replacing each group's ({motion_names()}); a list is an axis",
            "the group's",
        ),
    )
    p.add_argument(
        "--objectives",
        metavar="NAME,...",
        help=h(f"objectives (an axis; {objective_names()})", "ig"),
    )
    p.add_argument(
        "--objective", metavar="NAME", help=h("one objective (as --objectives NAME)", "ig")
    )
    filter_flag(p)
    scaling_flags(p)
    p.add_argument(
        "--shard",
        metavar="I/N|auto",
        help=h(
            "compute only shard I of N (the chunks whose index is I mod N) into DIR/.units "
            "for 'igtrack merge'; auto: from a SLURM array or a Kubernetes Indexed Job "
            "(docs/scaling.md)",
            "the whole sweep",
        ),
    )
    p.add_argument(
        "--dask-scheduler",
        metavar="tcp://HOST:PORT",
        help=h(
            "run every chunk as a task on this Dask cluster (needs igtrack_jax[cluster])", "here"
        ),
    )
    p.add_argument(
        "--dask-timeout",
        metavar="S",
        help=h("how long to wait for the Dask scheduler", "10", "s"),
    )
    p.add_argument(
        "--worker-cache",
        metavar="DIR",
        help=h(
            "a directory all Dask workers share: compiled programs kept there per kind of machine",
            "each worker's own settings",
        ),
    )


def _cluster_mode(args) -> tuple[tuple[int, int] | None, str | None, float]:
    """``--shard`` and ``--dask-scheduler``, checked before any work: ``(shard,
    address, timeout)``."""
    from igtrack_jax.app import dask_executor, shards

    shard = None if args.shard is None else shards.parse_shard(args.shard)
    address = args.dask_scheduler
    if address is not None:
        address = dask_executor._check_address(address)
    timeout = dask_executor.CONNECT_TIMEOUT_S
    if args.dask_timeout is not None:
        timeout = inputs.parse_float_text(args.dask_timeout, "dask_timeout")
        if not timeout > 0:
            raise ValidationError("dask_timeout", f"must be > 0, got {args.dask_timeout}")
    if args.worker_cache is not None and address is None:
        raise ValidationError("worker_cache", "needs --dask-scheduler")
    if args.dask_timeout is not None and address is None:
        raise ValidationError("dask_timeout", "needs --dask-scheduler")
    mode = "shard" if shard is not None else "dask_scheduler" if address is not None else None
    if shard is not None and address is not None:
        raise ValidationError("shard", "--shard and --dask-scheduler exclude each other")
    if mode is not None:
        if args.distributed or any(
            getattr(args, k) is not None for k in ("coordinator", "num_processes", "process_id")
        ):
            raise ValidationError(mode, "runs one process; it excludes the jax.distributed flags")
        if shard is not None and args.overwrite:
            raise ValidationError(
                "shard",
                "--overwrite would delete the other shards' chunks; delete DIR/.units yourself",
            )
    return shard, address, timeout


def cmd_grid_sweep(args, t_start: float) -> int:
    """``igtrack sweep --grid ...``: parse, validate the grid, then :func:`grid_sweep`
    (process 0 writes the files and prints one line per point)."""
    from igtrack_jax import parallel
    from igtrack_jax.grid import make_grid

    check_resume(args)
    shard, address, timeout = _cluster_mode(args)
    specs = inputs.parse_grid_specs(args.grid)
    counts = count_flags(args, STUDY_DEFAULTS)
    groups = inputs.parse_group_list(given(args.groups, "I"), "groups")
    horizons = inputs.parse_horizon_list(given(args.horizons, str(PAPER_HORIZON)), "horizons")
    objectives = inputs.parse_name_list(
        given(args.objectives, given(args.objective, "ig")), "objectives", inputs.check_objective
    )
    scaling = scaling_args(args) or dict(chunk_size=None, devices=None, metrics_only=False)
    motions = (
        None
        if args.motion is None
        else inputs.parse_name_list(args.motion, "motion", inputs.check_motion)
    )
    grid = make_grid(specs, groups=groups, horizons=horizons, motions=motions)
    filters = [inputs.check_filter(given(args.filter, "cmkf"), "filter")]
    inputs.check_memory(
        counts["trials"],
        counts["steps"],
        grid=len(objectives) * len(filters) * grid.size,
        metrics_only=scaling["metrics_only"],
    )
    sizes = dict(
        objectives=objectives,
        filters=filters,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        chunk_size=scaling["chunk_size"],
        devices=scaling["devices"],
        metrics_only=scaling["metrics_only"],
    )
    if shard is not None:
        return _cmd_shard(args, grid, shard, sizes, t_start)
    client = None
    if address is not None:
        from igtrack_jax.app import dask_executor

        client = dask_executor.connect(address, timeout)  # before anything is written
    try:
        out_dir = out_for_writer(args.out)
        if client is None:
            res = grid_sweep(
                out_dir,
                grid,
                quiet=args.quiet,
                resume=args.resume,
                overwrite=args.overwrite,
                **sizes,
            )
        else:
            try:
                res, _ = dask_executor.dask_grid_sweep(
                    client,
                    out_dir,
                    grid,
                    quiet=args.quiet,
                    resume=args.resume,
                    overwrite=args.overwrite,
                    worker_cache=args.worker_cache,
                    **sizes,
                )
            except dask_executor.ClusterError as e:
                from igtrack_jax.app.command import fail

                fail(f"dask_scheduler: {e}")
                return 1
    finally:
        if client is not None:
            client.close()
    if parallel.is_writer() and not args.quiet:
        rows = sweep_rows(res)
        for row in rows:
            coords = ", ".join(
                f"{n}={row[n]:g}" if isinstance(row[n], float) else f"{n}={row[n]}"
                for n in res.names
            )
            print(
                f"{coords}: error {row['mean_error_m']:.3f} m "
                f"[{row['ci95_low_m']:.3f}, {row['ci95_high_m']:.3f}], final RMSE "
                f"{row['final_rmse_m']:.3f} m, NEES {row['mean_nees']:.2f}"
            )
        line = divergence_line(rows, res.names)
        if line is not None:
            print(line)
        report(out_dir, None, args.quiet, t_start)
    return 0


def _cmd_shard(args, grid, shard, sizes, t_start: float) -> int:
    """``--shard I/N``: :func:`igtrack_jax.app.shards.shard_sweep`, one line unless quiet."""
    from igtrack_jax.app import shards

    out_dir = out_for_writer(args.out)
    with _progress(1, f"shard {shard[0]}/{shard[1]}", args.quiet) as bar:

        def progress(done, total):
            bar.unit = "chunk"
            bar.total, bar.n = total, done
            bar.refresh()

        run = shards.shard_sweep(out_dir, grid, *shard, progress=progress, **sizes)
    if not args.quiet:
        print(
            f"shard {run.index}/{run.count}: {run.chunks} of the sweep's {run.total} chunks "
            f"({run.computed} computed, {run.saved} already saved) in "
            f"{Path(out_dir) / '.units'} in {time.perf_counter() - t_start:.1f} s; when every "
            f"shard is done: igtrack merge {out_dir}"
        )
    return 0


COMMAND = Command(
    name="sweep",
    mode_flag="--grid",
    help="a grid sweep",
    description="A grid sweep: the Cartesian product of any numeric Params fields and "
    "scenario knobs (--grid, repeated) x groups x motions x objectives x horizons, in "
    "chunks of (point, trial) pairs, sharded over the local devices and over "
    "jax.distributed processes; every finished chunk is saved for --resume. --shard "
    "computes one share of the chunks (merge them with igtrack merge); "
    "--dask-scheduler runs each chunk as a task on a Dask cluster.",
    examples=[
        "igtrack sweep --grid sigma_r=1e-4,8e-4 --grid altitude=100,150,200 "
        "--objectives ig,kf --out out/grid",
        "igtrack sweep --grid q_filter=0.3,1,5 --groups III,IV --metrics-only "
        "--devices 2 --out out/q",
        "igtrack sweep --grid sigma_r=1e-4,8e-4 --shard auto --out /shared/grid  "
        "(then: igtrack merge /shared/grid)",
        "igtrack sweep --grid sigma_r=1e-4,8e-4 --dask-scheduler tcp://10.0.0.5:8786 "
        "--out out/grid",
    ],
    files=[
        "DIR/sweep.json, sweep.csv, sweep.npz, sweep.png, sweep.pdf, sweep_paired.csv, sweep.md"
    ],
    arguments=_arguments,
    main=cmd_grid_sweep,
)
