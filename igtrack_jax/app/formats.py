"""File formats and atomic writers of the command line and the studies (``docs/formats.md``).

Every writer serialises its content in memory first, then writes it to a temporary
file in the destination's directory, ``fsync``\\ s it and renames it over the
destination with :func:`os.replace` (atomic on POSIX when source and destination
share a file system, hence the same directory). A reader therefore sees either the
old file or the complete new one, never a truncated one, and a failure at any point
(serialisation, a full disk, an interrupt) leaves no partial file behind: the
temporary file is removed.

:func:`write_files` extends this to a set of files (a run's ``summary.json`` and
``results.npz``): all contents are serialised and all temporary files written and
synced before the first rename, so a failure before the renames leaves none of the
set; a failure during the renames (practically only a vanishing directory) removes
the files of the set already renamed that did not exist before.

The output formats live here too: :func:`run_files` (``igtrack run``'s
``summary.json``, ``results.npz`` and ``trials.csv``, with the labels of every array
in :func:`result_schema`) and :func:`plan_output` (``igtrack plan``'s JSON). The
numerical core never writes files; the application does. A run is read back, with
its labels, by :func:`igtrack_jax.app.runs.load_run`.
"""

from __future__ import annotations

import io as _io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from igtrack_jax.metrics import position_nees  # noqa: F401  (re-exported: the old path)
from igtrack_jax.trajectory import STEP_FIELD_NAMES, STEP_FIELDS

__all__ = [
    "SUMMARY_FILE",
    "RESULTS_FILE",
    "TRIALS_FILE",
    "RESULT_ARRAYS",
    "SCHEMA_ENTRY",
    "result_schema",
    "position_nees",
    "trials_table",
    "trials_csv",
    "error_interval",
    "run_summary",
    "run_files",
    "multi_result_schema",
    "multi_trials_table",
    "multi_trials_csv",
    "multi_run_summary",
    "multi_run_files",
    "plan_output",
    "json_dumps",
    "npz_bytes",
    "figure_bytes",
    "write_bytes",
    "write_files",
    "write_json",
    "write_text",
    "write_npz",
    "write_figure",
]


def _json_default(obj: Any) -> Any:
    """JSON encoding of NumPy/JAX scalars and arrays (``tolist``) and paths."""
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy / jax arrays, scalars
        return np.asarray(obj).tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def json_dumps(obj: Any, *, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (NaN/inf rejected: they are not JSON), newline-terminated.

    NumPy and JAX arrays and scalars are converted with ``tolist``.

    Raises:
      ValueError: if ``obj`` holds a non-finite float.
      TypeError: if ``obj`` holds an object JSON cannot represent.
    """
    return json.dumps(obj, indent=indent, allow_nan=False, default=_json_default) + "\n"


def npz_bytes(**arrays: Any) -> bytes:
    """The bytes of an uncompressed ``.npz`` archive of ``arrays`` (``np.savez`` format)."""
    buf = _io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def figure_bytes(fig: Any, fmt: str, **savefig_kwargs: Any) -> bytes:
    """The bytes of a matplotlib figure saved in format ``fmt`` (``"png"``, ``"pdf"``, ...)."""
    buf = _io.BytesIO()
    fig.savefig(buf, format=fmt, **savefig_kwargs)
    return buf.getvalue()


def _file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give (``0o666`` less the umask);
    ``mkstemp`` creates its files ``0o600``."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _fsync_dir(directory: Path) -> None:
    """Make a rename durable (best effort: not every platform can open a directory)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_temp(path: Path, data: bytes) -> Path:
    """Write ``data`` to a synced temporary file beside ``path``; returns its path."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    tmp_path = Path(tmp)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp_path, _file_mode())
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return tmp_path


def write_files(contents: Mapping[str | os.PathLike, bytes | str]) -> list[Path]:
    """Write several files atomically as a set (see the module docstring).

    Args:
      contents: destination path -> bytes (``str`` is UTF-8 encoded). Parent
        directories must exist.

    Returns:
      The destination paths, in the order given.
    """
    items = [
        (Path(p), c.encode("utf-8") if isinstance(c, str) else bytes(c))
        for p, c in contents.items()
    ]
    temps: list[tuple[Path, Path, bool]] = []
    try:
        for path, data in items:
            temps.append((_write_temp(path, data), path, path.exists()))
    except BaseException:
        for tmp, _, _ in temps:
            tmp.unlink(missing_ok=True)
        raise
    done: list[tuple[Path, bool]] = []
    try:
        for tmp, path, existed in temps:
            os.replace(tmp, path)
            done.append((path, existed))
    except BaseException:
        for tmp, _, _ in temps:
            tmp.unlink(missing_ok=True)
        for path, existed in done:
            if not existed:
                path.unlink(missing_ok=True)
        raise
    for directory in {path.parent for path, _ in items}:
        _fsync_dir(directory)
    return [path for path, _ in items]


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Atomically write ``data`` to ``path`` (temporary file, ``fsync``, ``os.replace``)."""
    return write_files({path: data})[0]


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomically write ``text`` (UTF-8) to ``path``."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 2) -> Path:
    """Atomically write ``obj`` as strict JSON (see :func:`json_dumps`) to ``path``.

    The text is built before anything touches the disk, so an object that cannot be
    encoded leaves no file.
    """
    return write_text(path, json_dumps(obj, indent=indent))


def write_npz(path: str | os.PathLike, **arrays: Any) -> Path:
    """Atomically write ``arrays`` as an ``.npz`` archive to exactly ``path``
    (no ``.npz`` suffix is appended, unlike ``np.savez`` on a file name)."""
    return write_bytes(path, npz_bytes(**arrays))


def write_figure(path: str | os.PathLike, fig: Any, **savefig_kwargs: Any) -> Path:
    """Atomically save a matplotlib figure to ``path``; the format comes from the suffix
    (``.png``, ``.pdf``, ``.svg``), unless ``format=`` is given in ``savefig_kwargs``."""
    path = Path(path)
    fmt = savefig_kwargs.pop("format", None) or (path.suffix.lstrip(".").lower() or "png")
    return write_bytes(path, figure_bytes(fig, fmt, **savefig_kwargs))


# --------------------------------------------------------------------------- formats

#: ``igtrack run``'s files.
SUMMARY_FILE = "summary.json"
RESULTS_FILE = "results.npz"
TRIALS_FILE = "trials.csv"

#: The arrays of ``results.npz``: every :class:`~igtrack_jax.simulate.Trajectory` field
#: (the step record's declaration, :data:`igtrack_jax.trajectory.STEP_FIELDS`).
RESULT_ARRAYS = STEP_FIELD_NAMES

#: The ``results.npz`` entry holding :func:`result_schema` as JSON text (a 0-d string array).
SCHEMA_ENTRY = "schema"

#: Unit of ``plan_value`` per built-in objective.
PLAN_VALUE_UNITS = {"ig": "1/m^4", "kf": "m^2 + m^2/s^2"}

#: Unit of ``plan_value`` per built-in multi-target objective.
MULTI_PLAN_VALUE_UNITS = {
    "ig": "1/m^4",
    "ig-worst": "1/m^4",
    "kf": "m^2 + m^2/s^2",
    "kf-worst": "m^2 + m^2/s^2",
}


def result_schema(objective: str | None = None) -> dict[str, dict[str, Any]]:
    """The labels of the ``results.npz`` arrays: ``{array: entry}``, read from the step
    record's declaration (:data:`igtrack_jax.trajectory.STEP_FIELDS`).

    Each entry has ``dims`` (the dimension names, leading ``trial, step``),
    ``components`` (``{dim: [names]}`` for each labelled dimension), ``units``
    (a string for a scalar per step; a list beside the components; for
    ``estimate_cov`` a 4x4 nested list) and ``description``.

    Args:
      objective: the run's objective, for the unit of ``plan_value``
        (:data:`PLAN_VALUE_UNITS`; ``"objective-defined"`` for a registered one).

    Returns:
      A JSON-able dict, stored as ``summary.json``'s ``arrays`` and as the
      ``schema`` entry of ``results.npz``.
    """
    value_unit = PLAN_VALUE_UNITS.get(objective, "objective-defined")
    return {
        f.name: dict(
            dims=["trial", "step", *(d for d, _ in f.axes)],
            components={d: list(c) for d, c in f.axes},
            units=value_unit if f.units is None else f.units,
            description=f.description,
        )
        for f in STEP_FIELDS
    }


def trials_table(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-trial summary of a run's arrays (the columns of ``trials.csv``).

    Args:
      arrays: at least ``error`` (N, K), ``estimate``, ``estimate_cov`` and ``truth``.

    Returns:
      ``{"trial", "mean_error_m", "final_error_m", "mean_position_nees"}``, each (N,).
    """
    error = np.asarray(arrays["error"])
    nees = position_nees(arrays["estimate"], arrays["estimate_cov"], arrays["truth"])
    return {
        "trial": np.arange(error.shape[0]),
        "mean_error_m": error.mean(axis=-1),
        "final_error_m": error[:, -1],
        "mean_position_nees": nees.mean(axis=-1),
    }


def trials_csv(arrays: Mapping[str, np.ndarray]) -> str:
    """``trials.csv``: a header line, then one line per trial of :func:`trials_table`
    (numbers in ``repr`` precision, so they read back exactly)."""
    table = trials_table(arrays)
    lines = [",".join(table)]
    for i in range(table["trial"].size):
        lines.append(
            ",".join(
                [str(int(table["trial"][i]))] + [repr(float(table[c][i])) for c in list(table)[1:]]
            )
        )
    return "\n".join(lines) + "\n"


def _planner_settings(settings: Mapping[str, Any], *, multi: bool = False) -> dict[str, Any]:
    """The full planner settings of a run: the configured values, the resolved
    Newton iterations, the number of starts and the filter (``multi``: the objective
    is a multi-target one)."""
    if multi:
        from igtrack_jax.mt_objectives import get_multi_objective as get_objective
    else:
        from igtrack_jax.objectives import get_objective

    planner = dict(settings.get("planner") or {})
    configured = planner.get("newton_iterations")
    objective = settings.get("objective")
    if configured is None and objective is not None:
        resolved = get_objective(objective).polish_iterations(planner.get("hessian_update", "none"))
    else:
        resolved = configured
    planner.update(
        newton_iterations_setting=configured,
        newton_iterations=resolved,
        starts=1 + len(planner.get("bank_starts", ())),
        warm_start="the previous plan shifted by one step",
        filter=settings.get("filter"),
    )
    return planner


def error_interval(trial_mean_error: np.ndarray) -> dict[str, float]:
    """The confidence interval of the average tracking error over trials: the keys
    ``avg_tracking_error_ci95_low_m`` and ``avg_tracking_error_ci95_high_m`` [m]
    (:func:`igtrack_jax.metrics.mean_confidence_interval` of the per-trial
    time-averaged errors, at :data:`igtrack_jax.metrics.CONFIDENCE`) and
    ``confidence`` (that level).

    Args:
      trial_mean_error: ``mean_k error[n, k]`` per trial, (N,) [m]
        (:func:`igtrack_jax.metrics.per_trial_error`).
    """
    from igtrack_jax import metrics

    _, low, high = metrics.mean_confidence_interval(trial_mean_error, metrics.CONFIDENCE)
    return dict(
        avg_tracking_error_ci95_low_m=float(low),
        avg_tracking_error_ci95_high_m=float(high),
        confidence=metrics.CONFIDENCE,
    )


def run_summary(
    result, settings: Mapping[str, Any], version: str, *, wall_time_s: float
) -> dict[str, Any]:
    """``summary.json`` of a run.

    Keys: ``config`` (the resolved settings), ``avg_tracking_error_m``, its interval
    over trials (:func:`error_interval`: ``avg_tracking_error_ci95_low_m``,
    ``avg_tracking_error_ci95_high_m``, ``confidence``), ``rmse_per_step_m`` (K,), ``decision_time_s``, ``compile_time_s``,
    ``load_time_s`` and ``loaded_from_cache`` (a program loaded from the program store
    reports its load time, and a compile time of 0), ``wall_time_s``, ``version``, ``jax_version``, ``machine``
    (:func:`igtrack_jax.app.measure.machine_info`), ``planner`` (the full planner
    settings, resolved), ``files`` and ``arrays`` (:func:`result_schema`).

    Args:
      result: an :class:`igtrack_jax.RunOutput`.
      settings: the resolved configuration (a JSON-able mapping).
      version: the package version.
      wall_time_s: the command's wall time so far [s].

    Returns:
      The JSON-able summary.
    """
    import jax

    from igtrack_jax import metrics
    from igtrack_jax.app import measure

    error = np.asarray(result.trajectory.error)
    return dict(
        config=dict(settings),
        avg_tracking_error_m=float(metrics.avg_tracking_error(error)),
        **error_interval(metrics.per_trial_error(error)),
        rmse_per_step_m=[float(x) for x in metrics.rmse_per_step(error)],
        decision_time_s=float(result.decision_time_s),
        compile_time_s=float(result.compile_time_s),
        load_time_s=float(getattr(result, "load_time_s", 0.0)),
        loaded_from_cache=bool(getattr(result, "loaded_from_cache", False)),
        wall_time_s=float(wall_time_s),
        version=version,
        jax_version=jax.__version__,
        machine=measure.machine_info(),
        planner=_planner_settings(settings),
        files=[SUMMARY_FILE, RESULTS_FILE, TRIALS_FILE],
        arrays=result_schema(settings.get("objective")),
    )


def run_files(
    out_dir: str | os.PathLike,
    result,
    settings: Mapping[str, Any],
    version: str,
    *,
    wall_time_s: float,
) -> dict[Path, bytes | str]:
    """The serialised files of a run, ``{path: content}`` for :func:`write_files`.

    Args:
      out_dir: the run directory.
      result: an :class:`igtrack_jax.RunOutput`.
      settings: the resolved configuration (a JSON-able mapping).
      version: the package version.
      wall_time_s: the command's wall time so far [s].

    Returns:
      ``summary.json`` (:func:`run_summary`), ``results.npz`` (the arrays
      :data:`RESULT_ARRAYS`, ``(N, K, ...)``, and the ``schema`` entry) and
      ``trials.csv`` (:func:`trials_csv`).
    """
    out = Path(out_dir)
    traj = result.trajectory
    arrays = {name: np.asarray(getattr(traj, name)) for name in RESULT_ARRAYS}
    summary = run_summary(result, settings, version, wall_time_s=wall_time_s)
    schema = np.asarray(json_dumps(summary["arrays"], indent=None))
    return {
        out / SUMMARY_FILE: json_dumps(summary),
        out / RESULTS_FILE: npz_bytes(**arrays, **{SCHEMA_ENTRY: schema}),
        out / TRIALS_FILE: trials_csv(arrays),
    }


# --------------------------------------------------------------------------- multi-target


def multi_result_schema(
    targets: int, max_clutter: int, objective: str | None = None
) -> dict[str, dict[str, Any]]:
    """The labels of a multi-target run's ``results.npz`` arrays, as
    :func:`result_schema` (``dims``, ``components``, ``units``, ``description``) from
    the record's declaration
    (:func:`igtrack_jax.multitarget.multitarget_step_fields`), with ``dtype`` for the
    arrays that are not float64 (``bool``, ``int32``).

    Args:
      targets: ``K``.
      max_clutter: false-alarm slots per scan (``M = K + max_clutter`` slots).
      objective: the multi-target objective, for the unit of ``plan_value``.
    """
    from igtrack_jax.multitarget import multitarget_step_fields

    value_unit = MULTI_PLAN_VALUE_UNITS.get(objective, "objective-defined")
    out = {}
    for f in multitarget_step_fields(targets, max_clutter):
        entry = dict(
            dims=["trial", "step", *(d for d, _ in f.axes)],
            components={d: list(c) for d, c in f.axes},
            units=value_unit if f.units is None else f.units,
            description=f.description,
        )
        if f.dtype != "float64":
            entry["dtype"] = f.dtype
        out[f.name] = entry
    return out


def _lost(error: np.ndarray, cutoff: float) -> np.ndarray:
    """Lost tracks at the last step per trial (error above ``cutoff``), (N,) int."""
    return (np.asarray(error)[:, -1, :] > cutoff).sum(axis=-1)


def multi_trials_table(arrays: Mapping[str, np.ndarray], cutoff: float) -> dict[str, np.ndarray]:
    """Per-trial summary of a multi-target run (the columns of ``trials.csv``).

    Args:
      arrays: at least ``gospa`` (N, steps) and ``error`` (N, steps, K).
      cutoff: the lost-track threshold ``c`` [m] (``MultiConfig.ospa_cutoff``).

    Returns:
      ``{"trial", "mean_gospa_m", "mean_error_target_0_m", ..., "lost_tracks"}``, each
      (N,): the mean GOSPA over the steps, each track's mean position error, and the
      number of tracks lost at the last step.
    """
    error = np.asarray(arrays["error"])
    table = {
        "trial": np.arange(error.shape[0]),
        "mean_gospa_m": np.asarray(arrays["gospa"]).mean(axis=-1),
    }
    for t in range(error.shape[-1]):
        table[f"mean_error_target_{t}_m"] = error[:, :, t].mean(axis=-1)
    table["lost_tracks"] = _lost(error, cutoff)
    return table


#: Integer columns of ``trials.csv``.
INT_COLUMNS = ("trial", "lost_tracks")


def multi_trials_csv(arrays: Mapping[str, np.ndarray], cutoff: float) -> str:
    """``trials.csv`` of a multi-target run: a header, then one line per trial of
    :func:`multi_trials_table` (numbers in ``repr`` precision)."""
    table = multi_trials_table(arrays, cutoff)
    lines = [",".join(table)]
    for i in range(table["trial"].size):
        lines.append(
            ",".join(
                str(int(v[i])) if c in INT_COLUMNS else repr(float(v[i])) for c, v in table.items()
            )
        )
    return "\n".join(lines) + "\n"


def _interval(values: np.ndarray, name: str) -> dict[str, float]:
    """``{name}_m``, ``{name}_ci95_low_m``, ``{name}_ci95_high_m`` of per-trial values
    (:func:`igtrack_jax.metrics.mean_confidence_interval`)."""
    from igtrack_jax import metrics

    mean, low, high = metrics.mean_confidence_interval(values, metrics.CONFIDENCE)
    return {
        f"{name}_m": float(mean),
        f"{name}_ci95_low_m": float(low),
        f"{name}_ci95_high_m": float(high),
    }


def multi_metrics(arrays: Mapping[str, np.ndarray], cutoff: float) -> dict[str, Any]:
    """The metrics of a multi-target run's ``summary.json`` (see :func:`multi_run_summary`)."""
    from igtrack_jax import metrics

    error = np.asarray(arrays["error"])
    capped = np.asarray(arrays["clutter_capped"], dtype=bool)
    lost = _lost(error, cutoff)
    return dict(
        **_interval(np.asarray(arrays["gospa"]).mean(axis=-1), "mean_gospa"),
        **_interval(np.asarray(arrays["ospa"]).mean(axis=-1), "mean_ospa"),
        confidence=metrics.CONFIDENCE,
        mean_error_per_target_m=[float(x) for x in error.mean(axis=(0, 1))],
        lost_track_rate=float(lost.sum() / lost.size / error.shape[-1]),
        lost_tracks=int(lost.sum()),
        lost_track_threshold_m=float(cutoff),
        mean_nees_per_target=[float(x) for x in np.asarray(arrays["nees"]).mean(axis=(0, 1))],
        clutter_cap_hit=bool(capped.any()),
        clutter_capped_scans=int(capped.sum()),
        clutter_capped_fraction=float(capped.mean()),
    )


def multi_run_summary(
    arrays: Mapping[str, np.ndarray],
    settings: Mapping[str, Any],
    version: str,
    *,
    decision_time_s: float,
    compile_time_s: float,
    wall_time_s: float,
) -> dict[str, Any]:
    """``summary.json`` of a multi-target run.

    Keys: ``config`` (the resolved settings, with ``targets``, ``pd``,
    ``clutter_rate``, ``association``, ...), ``mean_gospa_m`` and ``mean_ospa_m``
    (the mean over trials of each trial's mean over the steps) with their intervals
    over trials (``*_ci95_low_m``, ``*_ci95_high_m``, ``confidence``),
    ``mean_error_per_target_m`` (K,), ``lost_track_rate`` (the fraction of (trial,
    target) pairs whose error at the last step exceeds ``lost_track_threshold_m``),
    ``lost_tracks``, ``mean_nees_per_target`` (K,), ``clutter_cap_hit``,
    ``clutter_capped_scans`` and ``clutter_capped_fraction`` (the scans whose
    Poisson draw exceeded ``max_clutter``), then the timings, versions, machine,
    planner, ``files`` and ``arrays`` (:func:`multi_result_schema`) as for a
    single-target run.
    """
    import jax

    from igtrack_jax.app import measure

    cutoff = float(settings["ospa_cutoff"])
    return dict(
        config=dict(settings),
        **multi_metrics(arrays, cutoff),
        decision_time_s=float(decision_time_s),
        compile_time_s=float(compile_time_s),
        wall_time_s=float(wall_time_s),
        version=version,
        jax_version=jax.__version__,
        machine=measure.machine_info(),
        planner=_planner_settings(settings, multi=True),
        files=[SUMMARY_FILE, RESULTS_FILE, TRIALS_FILE],
        arrays=multi_result_schema(
            int(settings["targets"]), int(settings["max_clutter"]), settings.get("objective")
        ),
    )


def multi_run_files(
    out_dir: str | os.PathLike,
    trajectory,
    settings: Mapping[str, Any],
    version: str,
    *,
    decision_time_s: float,
    compile_time_s: float,
    wall_time_s: float,
) -> dict[Path, bytes | str]:
    """The serialised files of a multi-target run, ``{path: content}`` for
    :func:`write_files`: ``summary.json`` (:func:`multi_run_summary`), ``results.npz``
    (every record array of the :class:`~igtrack_jax.multitarget.MultiTrajectory`,
    ``(N, steps, ...)``, and the ``schema`` entry) and ``trials.csv``
    (:func:`multi_trials_csv`)."""
    out = Path(out_dir)
    arrays = {name: np.asarray(x) for name, x in trajectory._asdict().items()}
    summary = multi_run_summary(
        arrays,
        settings,
        version,
        decision_time_s=decision_time_s,
        compile_time_s=compile_time_s,
        wall_time_s=wall_time_s,
    )
    schema = np.asarray(json_dumps(summary["arrays"], indent=None))
    return {
        out / SUMMARY_FILE: json_dumps(summary),
        out / RESULTS_FILE: npz_bytes(**arrays, **{SCHEMA_ENTRY: schema}),
        out / TRIALS_FILE: multi_trials_csv(arrays, float(settings["ospa_cutoff"])),
    }


def plan_output(problems, solution) -> dict[str, Any]:
    """``igtrack plan``'s JSON object: ``results`` in input order, each
    ``{"objective", "horizon", "actions": [[a, phi] x H], "value"}``, then
    ``time_s`` (the solves) and ``compile_time_s`` [s].

    Args:
      problems: the :class:`~igtrack_jax.engine.PlanProblem` sequence.
      solution: its :class:`~igtrack_jax.engine.PlanSolution`.
    """
    results = [
        dict(
            objective=p.objective,
            horizon=int(p.horizon),
            actions=np.asarray(a).tolist(),
            value=float(v),
        )
        for p, a, v in zip(problems, solution.actions, solution.values)
    ]
    return dict(
        results=results,
        time_s=float(solution.time_s),
        compile_time_s=float(solution.compile_time_s),
    )
