"""Figures of a grid sweep: ``sweep.png``/``sweep.pdf`` and ``igtrack plot`` on a sweep
directory (application layer).

A grid sweep's rows (``sweep.json``, or a :class:`~igtrack_jax.grid.SweepResult`) are
read into a :class:`SweepTable`; :func:`sweep_plot` draws one metric of it against one
coordinate on the x axis, one line (a *series*) per value of a second coordinate and
one panel per value of a third; every other coordinate that takes several values must
be fixed (``where``), or the call fails naming it. :func:`default_sweep_figure` is the
figure ``igtrack sweep --grid`` writes.

Conventions (those of :mod:`igtrack_jax.app.plots`, and):

* every axis names its quantity and its unit, the coordinates' from
  :data:`igtrack_jax.scenarios.FIELD_UNITS` (one table for every figure);
* a series has one colour and one marker in every panel (an objective's is
  :data:`igtrack_jax.app.plots.OBJECTIVE_COLORS`; a numeric series is coloured along
  viridis in the order of its values), and one legend below the panels names them;
* the series at one x value are offset sideways (dodged) by a small fraction of the
  spacing of the x values, so their error bars do not overlap; the x ticks sit at the
  grid's values, labelled in plain numbers (``0.5``, ``150``) or, when some value is
  below 1e-3 or from 1e5 up, all as ``m x 10^e``;
* an axis is logarithmic when asked (``logx``/``logy``) or, left to choose, when its
  values are positive and span more than a decade (the x axis also when its values
  are closer to a geometric than to an arithmetic progression); the paired
  difference, which has both signs, gets a symmetric logarithmic axis instead (linear
  near 0, the linear band shaded) when its largest magnitude is over ten times the
  median;
* a point whose filter diverged (mean position NEES above
  :data:`igtrack_jax.app.grid_sweep.DIVERGED_NEES`) is drawn hollow.

Metrics (:data:`SWEEP_METRICS`): ``error``, the mean over trials of the time-averaged
error with its 95% normal interval; ``final``, the RMSE at the last step with its 95%
percentile-bootstrap interval over trials (:func:`igtrack_jax.metrics.rmse_confidence_band`;
no interval without the per-trial errors of ``sweep.npz``); ``nees``, the mean position
NEES with the 95% percentile-bootstrap interval of that mean over trials (the same
resamples as the RMSE band, applied to ``sqrt`` of the per-trial NEES and squared
back; from ``sweep.npz``: a normal interval would reach below 0 on its heavy tail),
the consistent value 2 and the divergence threshold drawn; ``paired``, the paired difference ``a - b``
of the mean error between two runs of a grid point with its 95% interval
(``sweep_paired.csv``), one series per pair.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, NullLocator

from igtrack_jax import metrics
from igtrack_jax.app.grid_sweep import DIVERGED_NEES, diverged, paired_differences
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.app.plots import DPI, OBJECTIVE_COLORS, OBJECTIVE_LABELS, panel_title
from igtrack_jax.app.plots import plain_log_axis
from igtrack_jax.scenarios import FIELD_UNITS, GROUPS

__all__ = [
    "SWEEP_METRICS",
    "SweepTable",
    "load_sweep",
    "sweep_plot",
    "resolve_plot",
    "parse_where",
    "default_sweep_figure",
    "axis_label",
    "plot_stem",
]

#: The pseudo-coordinate naming a row's run, ``objective/filter`` (a series or panel).
RUN = "run"

#: The pseudo-coordinate naming a pair of runs in the paired metric (``a - b``).
PAIR = "pair"


@dataclasses.dataclass(frozen=True)
class _Metric:
    title: str
    ylabel: str


#: The metrics :func:`sweep_plot` draws: ``{name: (title, y-axis label)}``.
SWEEP_METRICS: dict[str, _Metric] = {
    "error": _Metric(
        "Average tracking error",
        f"average tracking error [m]\n(mean over trials, {100 * metrics.CONFIDENCE:g}% CI)",
    ),
    "final": _Metric(
        "Final-step RMSE",
        f"RMSE at the last step [m]\n({100 * metrics.CONFIDENCE:g}% bootstrap CI)",
    ),
    "nees": _Metric(
        "Filter consistency",
        f"position NEES (mean over trials\nand steps, {100 * metrics.CONFIDENCE:g}% bootstrap CI)",
    ),
    "paired": _Metric(
        "Paired difference of the average error",
        f"paired difference a - b [m]\n(< 0: a tracks better; {100 * metrics.CONFIDENCE:g}% CI)",
    ),
}

_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "*")
_ROW_METRICS = (
    "mean_error_m",
    "ci95_low_m",
    "ci95_high_m",
    "final_rmse_m",
    "mean_nees",
    "decision_time_s",
)
_TRIAL_ARRAYS = ("trial_mean_error_m", "trial_final_error_m", "trial_mean_nees")


# --------------------------------------------------------------------------- the data


@dataclasses.dataclass(frozen=True)
class SweepTable:
    """The rows of one grid sweep, as its figures read them.

    Attributes:
      names: coordinate names (``objective``, ``filter``, ``group``, the swept fields,
        ``horizon``).
      coords: one ``{name: value}`` per row (P rows).
      values: ``{metric: (P,) array}``: ``mean_error_m``, ``ci95_low_m``,
        ``ci95_high_m``, ``final_rmse_m`` [m], ``mean_nees``, ``decision_time_s`` [s].
      trials: ``{name: (P, N) array}`` of ``trial_mean_error_m``,
        ``trial_final_error_m`` [m] and ``trial_mean_nees``, or ``None`` (no
        ``sweep.npz``).
      paired: the rows of ``sweep_paired.csv``
        (:func:`igtrack_jax.app.grid_sweep.paired_differences`).
      settings: ``trials``, ``steps``, ``seed``, ``swept``, ... (``sweep.json``).
      diverged: (P,) bool, the rows whose filter diverged.
    """

    names: tuple[str, ...]
    coords: tuple[dict, ...]
    values: dict[str, np.ndarray]
    trials: dict[str, np.ndarray] | None
    paired: tuple[dict, ...]
    settings: dict
    diverged: np.ndarray

    @classmethod
    def from_result(
        cls, res, *, swept: Sequence[str] = (), paired: Sequence[Mapping] | None = None
    ) -> "SweepTable":
        """The table of a :class:`~igtrack_jax.grid.SweepResult`.

        Args:
          res: the sweep's result.
          swept: the swept fields in the order given (``Grid.swept``; the default x axis).
          paired: its paired rows (computed when omitted).
        """
        return cls(
            names=tuple(res.names),
            coords=tuple(dict(c) for c in res.coords),
            values={m: np.asarray(getattr(res, m), dtype=float) for m in _ROW_METRICS},
            trials={m: np.asarray(getattr(res, m), dtype=float) for m in _TRIAL_ARRAYS},
            paired=tuple(dict(p) for p in (paired_differences(res) if paired is None else paired)),
            settings={**res.settings, "swept": list(swept)},
            diverged=diverged(res.mean_nees),
        )


def load_sweep(directory: str | os.PathLike) -> SweepTable:
    """Read the directory of ``igtrack sweep --grid``: ``sweep.json`` (the rows, the
    paired rows, the settings) and, when present, ``sweep.npz`` (the per-trial
    summaries behind the intervals of ``final`` and ``nees``).

    Raises:
      ConfigError: (field ``run_dir``) when ``sweep.json`` is missing, unreadable or
        not a grid sweep's.
    """
    d = Path(directory)
    path = d / "sweep.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ConfigError("run_dir", f"cannot read {str(path)!r}: {err}") from None
    if not isinstance(doc, dict) or doc.get("study") != "grid_sweep":
        raise ConfigError(
            "run_dir",
            f"{str(d)!r} holds a horizon study (igtrack sweep --horizons writes its own "
            "figures), not a grid sweep (igtrack sweep --grid)",
        )
    rows = doc["rows"]
    names = tuple(doc["names"])
    values = {m: np.asarray([float(r[m]) for r in rows]) for m in _ROW_METRICS}
    trials = None
    npz = d / "sweep.npz"
    if npz.is_file():
        try:
            with np.load(npz, allow_pickle=False) as z:
                if all(k in z.files for k in _TRIAL_ARRAYS):
                    trials = {k: np.asarray(z[k], dtype=float) for k in _TRIAL_ARRAYS}
        except (OSError, ValueError) as err:
            raise ConfigError("run_dir", f"cannot read {str(npz)!r}: {err}") from None
        if trials is not None and trials["trial_mean_error_m"].shape[0] != len(rows):
            raise ConfigError(
                "run_dir", f"{str(npz)!r} does not hold the {len(rows)} rows of sweep.json"
            )
    diverged = np.asarray([bool(r.get("warning")) for r in rows])
    return SweepTable(
        names=names,
        coords=tuple({n: r[n] for n in names} for r in rows),
        values=values,
        trials=trials,
        paired=tuple(doc.get("paired", ())),
        settings=dict(doc.get("settings", {})),
        diverged=diverged,
    )


# --------------------------------------------------------------------------- labels


def _pretty_unit(unit: str) -> str:
    return unit.replace("^2", "²").replace("^3", "³")


def axis_label(name: str) -> str:
    """The axis label of a coordinate: ``"range noise coefficient sigma_r [1/m]"``
    (label, field name, unit from :data:`igtrack_jax.scenarios.FIELD_UNITS`); a
    dimensionless field says so, a named coordinate (group, objective) has no unit."""
    if name == RUN:
        return "objective/filter"
    if name == PAIR:
        return "compared runs a - b"
    label, unit = FIELD_UNITS.get(name, (name, ""))
    named = name in label.split() or name in ("horizon", "group", "motion", "objective", "filter")
    text = label if named else f"{label} {name}"  # the field's name, as --grid takes it
    if unit == "1":
        return f"{text} (dimensionless)"
    return f"{text} [{_pretty_unit(unit)}]" if unit else text


def _value_text(name: str, v) -> str:
    """A coordinate's value with its unit, for a legend entry or a panel title."""
    if name == RUN:
        return _run_label(v)
    if name == PAIR:
        return str(v)
    if name == "group":
        g = GROUPS.get(str(v))
        return f"Group {v}" + (f" ({g.motion} target)" if g is not None else "")
    _, unit = FIELD_UNITS.get(name, (name, ""))
    if isinstance(v, str):
        return f"{name} {v}"
    shown = _number(v)
    if name == "horizon":
        return f"H = {shown} steps"
    unit = "" if unit in ("", "1") else f" {_pretty_unit(unit)}"
    return f"{name} = {shown}{unit}"


def _number(v) -> str:
    """Plain text of a grid value, as ``:g`` with a short exponent: ``2.5e-5``, ``150``."""
    text = f"{float(v):.6g}"
    if "e" in text:
        mant, exp = text.split("e")
        return f"{mant}e{int(exp)}"
    return text


def _plain_range(values) -> bool:
    """Whether every value reads well as a plain number (0, or 1e-3 <= |v| < 1e5)."""
    return all(v == 0 or 1e-3 <= abs(float(v)) < 1e5 for v in values)


def _tick_text(v: float, plain: bool = True) -> str:
    """A tick label: ``0.5``, ``150`` when ``plain``, else mathtext ``2.5 x 10^-5``."""
    v = float(v)
    if plain or v == 0:
        return f"{v:g}"
    mant, exp = f"{v:.2e}".split("e")
    mant = mant.rstrip("0").rstrip(".")
    power = rf"10^{{{int(exp)}}}"
    return rf"${power}$" if mant == "1" else rf"${mant}\times{power}$"


def _log_axis(axis, decades: float) -> None:
    """A logarithmic axis labelled in plain numbers when its data span few decades
    (:func:`igtrack_jax.app.plots.plain_log_axis`), else in powers of ten (plain
    from 0.1 to 100)."""
    if decades > 5:
        axis.set_major_formatter(
            FuncFormatter(lambda v, _p: _tick_text(v, 0.1 <= v < 1e3 or v <= 0))
        )
        axis.set_minor_formatter(NullFormatter())
    else:
        plain_log_axis(axis)


def _run_label(run: tuple[str, str], several_filters: bool = True) -> str:
    objective, filt = run
    text = OBJECTIVE_LABELS.get(objective, objective)
    return f"{text}, {filt}" if several_filters else text


# --------------------------------------------------------------------------- selection


@dataclasses.dataclass
class _Points:
    """The plotted table: one entry per row of the chosen metric."""

    coords: list[dict]  # with RUN (and PAIR) pseudo-coordinates
    y: np.ndarray
    low: np.ndarray | None
    high: np.ndarray | None
    hollow: np.ndarray
    fields: list[str]  # what --x/--series/--panel/--where may name


def _points(table: SweepTable, metric: str) -> _Points:
    if metric not in SWEEP_METRICS:
        raise ConfigError(
            "metric", f"unknown metric {metric!r}; expected one of {', '.join(SWEEP_METRICS)}"
        )
    if metric == "paired":
        if not table.paired:
            raise ConfigError(
                "metric", "paired: this sweep has one objective and one filter, no pair"
            )
        point = [n for n in table.names if n not in ("objective", "filter")]
        bad = {tuple(c[n] for n in table.names) for c, d in zip(table.coords, table.diverged) if d}

        def key(p, side):
            return tuple(
                p[f"{n}_{side}"] if n in ("objective", "filter") else p[n] for n in table.names
            )

        several = (
            len({p["filter_a"] for p in table.paired} | {p["filter_b"] for p in table.paired}) > 1
        )
        coords = []
        for p in table.paired:
            a = _run_label((p["objective_a"], p["filter_a"]), several)
            b = _run_label((p["objective_b"], p["filter_b"]), several)
            coords.append({**{n: p[n] for n in point}, PAIR: f"{a} - {b}"})
        return _Points(
            coords=coords,
            y=np.asarray([float(p["mean_diff_m"]) for p in table.paired]),
            low=np.asarray([float(p["ci95_low_m"]) for p in table.paired]),
            high=np.asarray([float(p["ci95_high_m"]) for p in table.paired]),
            hollow=np.asarray(
                [key(p, "a") in bad or key(p, "b") in bad for p in table.paired], dtype=bool
            ),
            fields=point + [PAIR],
        )
    coords = [{**c, RUN: (c["objective"], c["filter"])} for c in table.coords]
    v = table.values
    low = high = None
    if metric == "error":
        y, low, high = v["mean_error_m"], v["ci95_low_m"], v["ci95_high_m"]
    elif metric == "final":
        y = v["final_rmse_m"]
        if table.trials is not None:
            bands = [
                metrics.rmse_confidence_band(e[:, None])
                for e in table.trials["trial_final_error_m"]
            ]
            low = np.asarray([float(b[1][0]) for b in bands])
            high = np.asarray([float(b[2][0]) for b in bands])
    else:  # nees
        y = v["mean_nees"]
        if table.trials is not None:
            # the percentile bootstrap of the mean: the RMSE band of sqrt(NEES), squared
            # (a monotone map keeps the percentiles); it stays positive and follows the
            # heavy right tail of a NEES, where a normal interval would reach below 0
            bands = [
                metrics.rmse_confidence_band(np.sqrt(np.maximum(t, 0.0))[:, None])
                for t in table.trials["trial_mean_nees"]
            ]
            low = np.asarray([float(b[1][0]) ** 2 for b in bands])
            high = np.asarray([float(b[2][0]) ** 2 for b in bands])
    return _Points(
        coords=coords,
        y=np.asarray(y, dtype=float),
        low=low,
        high=high,
        hollow=np.asarray(table.diverged, dtype=bool),
        fields=list(table.names) + [RUN],
    )


def _values_text(values) -> str:
    return ", ".join(_number(v) if not isinstance(v, (str, tuple)) else _plain(v) for v in values)


def _plain(v) -> str:
    return "/".join(v) if isinstance(v, tuple) else str(v)


def _sorted_values(values):
    return sorted(set(values), key=lambda v: (isinstance(v, (str, tuple)), v))


def _match(name: str, text: str, values: list):
    """The value of ``values`` that ``text`` names (a number compared as a float)."""
    for v in values:
        if isinstance(v, (str, tuple)):
            if text in (_plain(v), str(v)):
                return v
        else:
            try:
                if math.isclose(float(text), float(v), rel_tol=1e-9, abs_tol=0.0):
                    return v
            except ValueError:
                break
    raise ConfigError(
        name, f"has no value {text!r} in this sweep; its values: {_values_text(values)}"
    )


def parse_where(items: Sequence[str] | None) -> dict[str, str]:
    """``["FIELD=VALUE", ...]`` -> ``{field: text}``; ConfigError (field ``where``) for
    an item without ``=`` or a field given twice."""
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, text = str(item).partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name or not text:
            raise ConfigError("where", f"expected FIELD=VALUE, got {item!r}")
        if name in out:
            raise ConfigError("where", f"{name} is given twice")
        out[name] = text
    return out


@dataclasses.dataclass
class _Layout:
    pts: _Points
    rows: np.ndarray  # indices of the selected rows
    x: str
    series: str | None
    panels: list[str]
    fixed: dict[str, Any]  # coordinates with one value in the selection


def _layout(
    table: SweepTable,
    metric: str,
    x: str | None,
    series: str | None,
    panel: str | Sequence[str] | None,
    where: Mapping[str, str] | None,
) -> _Layout:
    pts = _points(table, metric)
    fields = pts.fields
    valid = ", ".join(fields)
    alias = {"objective/filter": RUN}  # the run's other name
    x = alias.get(x, x)
    series = alias.get(series, series)
    if isinstance(panel, str):
        panel = ",".join(alias.get(q.strip(), q.strip()) for q in panel.split(","))
    elif panel is not None:
        panel = [alias.get(q, q) for q in panel]

    def known(name: str, flag: str) -> str:
        if name not in fields:
            raise ConfigError(flag, f"unknown field {name!r}; this sweep's fields: {valid}")
        return name

    where = dict(where or {})
    for name in where:
        known(name, "where")
    values = {n: _sorted_values(c[n] for c in pts.coords) for n in fields}
    chosen = {n: _match(n, t, values[n]) for n, t in where.items()}
    rows = np.flatnonzero([all(c[n] == v for n, v in chosen.items()) for c in pts.coords])
    live = {n: _sorted_values(pts.coords[i][n] for i in rows) for n in fields}
    varying = [n for n in fields if len(live[n]) > 1 and n not in (RUN, PAIR)]
    if x is None:
        swept = [n for n in table.settings.get("swept", ()) if n in varying]
        pool = swept or [n for n in varying if n != "group"] or varying
        if not pool:
            raise ConfigError(
                "x", f"no field takes several values here; this sweep's fields: {valid}"
            )
        x = pool[0]
    else:
        known(x, "x")
    if panel is None:
        panels = ["group"] if "group" in fields and x != "group" else []
    elif isinstance(panel, str):
        panels = [] if panel == "none" else [known(q.strip(), "panel") for q in panel.split(",")]
    else:
        panels = [known(q, "panel") for q in panel]
    runs = {RUN, "objective", "filter"}
    if series is None:
        if metric == "paired":
            series = PAIR if PAIR not in [x, *panels] else None
        else:
            series = RUN if not runs & {x, *panels} else None
    elif series == "none":
        series = None
    else:
        known(series, "series")
    used = [x] + ([series] if series else []) + panels
    for n in used:
        if n in where:
            raise ConfigError("where", f"{n} is plotted (--x, --series or --panel); do not fix it")
    dup = [n for n in used if used.count(n) > 1]
    if dup:
        raise ConfigError(dup[0], "is given to more than one of --x, --series and --panel")
    spanned = set(used) | ({"objective", "filter"} if RUN in used else set())
    for n in fields:  # RUN varies through objective and filter, checked themselves
        if n == RUN or n in spanned or len(live[n]) <= 1:
            continue
        raise ConfigError(
            n,
            f"takes {len(live[n])} values here ({_values_text(live[n])}); fix one with "
            f"--where {n}=VALUE or plot it with --x, --series or --panel",
        )
    fixed = {n: live[n][0] for n in fields if len(live[n]) == 1 and n not in (RUN, PAIR)}
    return _Layout(pts, rows, x, series, panels, fixed)


# --------------------------------------------------------------------------- drawing


def _spread(sorted_x: np.ndarray, log: bool) -> float:
    """The smallest spacing of the x values (in log10 when ``log``); for one value, a
    fifth of a decade (log) or a fifth of the value (at least 1)."""
    t = np.log10(sorted_x) if log else sorted_x
    d = np.diff(np.unique(t))
    if d.size:
        return float(d.min())
    return 0.2 if log else max(abs(float(t[0])) * 0.2, 1.0)


def _auto_logx(xs: np.ndarray) -> bool:
    xs = np.unique(xs)
    if xs.size < 2 or np.any(xs <= 0):
        return False
    if xs.max() / xs.min() > 10:
        return True
    if xs.size < 3:
        return False

    def cv(d):
        return float(np.std(d) / abs(np.mean(d))) if np.mean(d) else np.inf

    return cv(np.diff(np.log(xs))) < cv(np.diff(xs))


def _series_style(lay: _Layout, keys: list) -> dict:
    """``{series value: (colour, marker, label)}``, the same in every panel."""
    from matplotlib import colormaps

    name = lay.series
    out = {}
    if name is None:
        return {None: ("k", "o", None)}
    numeric = all(not isinstance(k, (str, tuple)) for k in keys)
    several_filters = len({k[1] for k in keys}) > 1 if name == RUN else True
    for i, k in enumerate(keys):
        if name == RUN:
            color = (
                OBJECTIVE_COLORS.get(k[0], f"C{i + 2}")
                if len({kk[0] for kk in keys}) == len(keys)
                else f"C{i}"
            )
            label = _run_label(k, several_filters)
        elif numeric:
            color = colormaps["viridis"](0.9 * i / max(len(keys) - 1, 1))
            label = _value_text(name, k)
        elif name == "objective":
            color, label = OBJECTIVE_COLORS.get(k, f"C{i + 2}"), OBJECTIVE_LABELS.get(k, k)
        else:
            color, label = f"C{i}", _value_text(name, k)
        out[k] = (color, _MARKERS[i % len(_MARKERS)], label)
    return out


def resolve_plot(
    table: SweepTable,
    *,
    metric: str = "error",
    x: str | None = None,
    series: str | None = None,
    panel: str | Sequence[str] | None = None,
    where: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """What :func:`sweep_plot` would draw with these arguments, without drawing:
    ``{"x", "series", "panels", "fixed", "rows"}`` (the chosen coordinates, the
    coordinates with one value and the number of rows drawn).

    Raises:
      ConfigError: as :func:`sweep_plot`.
    """
    lay = _layout(table, metric, x, series, panel, where)
    return dict(
        x=lay.x,
        series=lay.series,
        panels=list(lay.panels),
        fixed=dict(lay.fixed),
        rows=int(lay.rows.size),
    )


def sweep_plot(
    table: SweepTable,
    *,
    metric: str = "error",
    x: str | None = None,
    series: str | None = None,
    panel: str | Sequence[str] | None = None,
    where: Mapping[str, str] | None = None,
    logx: bool | None = None,
    logy: bool | None = None,
) -> Figure:
    """One metric of a grid sweep against one coordinate.

    Args:
      table: the sweep (:func:`load_sweep`, :meth:`SweepTable.from_result`).
      metric: a name of :data:`SWEEP_METRICS`.
      x: the coordinate on the x axis (default: the first swept field that takes
        several values).
      series: the coordinate with one line per value (default ``"run"``, the
        objective/filter; ``"pair"`` for ``paired``; ``"none"``: one line).
      panel: the coordinate(s) with one panel per value (default ``"group"``;
        ``"none"``: one panel; a comma-separated text or a sequence: one panel per
        combination).
      where: ``{field: value text}`` fixing the other coordinates that take several
        values.
      logx: a logarithmic x axis (``None``: chosen from the values, see the module's
        docstring).
      logy: a logarithmic y axis (``None``: chosen from the values; for ``paired``, a
        symmetric logarithmic axis, linear within +-10^floor(log10 of the median
        absolute difference), chosen when the largest absolute difference is over ten
        times the median).

    Returns:
      The figure: one panel per value of ``panel``, sharing both axes, lettered (a),
      (b), ...; one legend for all.

    Raises:
      ConfigError: naming the flag (``metric``, ``x``, ``series``, ``panel``,
        ``where``, ``logx``, ``logy``) or the coordinate that is unknown, has no such
        value, is used twice, or takes several values without being fixed or plotted.
    """
    lay = _layout(table, metric, x, series, panel, where)
    pts, rows = lay.pts, lay.rows
    xs_raw = [pts.coords[i][lay.x] for i in rows]
    categorical = any(isinstance(v, (str, tuple)) for v in xs_raw)
    cats = _sorted_values(xs_raw) if categorical else None
    xv = (
        np.asarray([cats.index(v) for v in xs_raw], dtype=float)
        if categorical
        else np.asarray(xs_raw, dtype=float)
    )
    if logx and (categorical or np.any(xv <= 0)):
        raise ConfigError(
            "logx", f"{lay.x} takes values <= 0 or names; a log axis needs positive numbers"
        )
    lx = (not categorical and _auto_logx(xv)) if logx is None else bool(logx)
    y = pts.y[rows]
    hi = None if pts.high is None else pts.high[rows]
    span_hi = y if hi is None else np.maximum(y, hi)
    # a signed metric (paired) gets a symmetric log axis: linear within +-linthresh
    symlog = None
    if metric == "paired":
        mag = np.abs(y[y != 0])
        wide = mag.size > 0 and float(mag.max() / np.median(mag)) > 10.0
        if (logy is None and wide) or (logy and mag.size):
            symlog = 10.0 ** np.floor(np.log10(float(np.median(mag))))
        ly = False
    else:
        if logy and np.any(y <= 0):
            raise ConfigError(
                "logy",
                f"the {metric} metric takes values <= 0 here; a log axis needs positive values",
            )
        ly = (
            (bool(np.all(y > 0)) and float(y.max() / y.min()) > 10.0)
            if logy is None
            else bool(logy)
        )

    series_keys = (
        [None] if lay.series is None else _sorted_values(pts.coords[i][lay.series] for i in rows)
    )
    if lay.series == RUN:  # the sweep's order of objectives, then filters
        order = list(dict.fromkeys(pts.coords[i][RUN] for i in rows))
        series_keys = order
    styles = _series_style(lay, series_keys)
    panel_keys = list(dict.fromkeys(tuple(pts.coords[i][p] for p in lay.panels) for i in rows)) or [
        ()
    ]
    n = len(panel_keys)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(3.7 * ncols + 0.5, 2.9 * nrows + 1.1), dpi=DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True).ravel()
    S = len(series_keys)
    step = _spread(np.unique(xv), lx) if xv.size else 1.0
    width = 0.35 * step  # all the series of one x value lie within this
    for p_i, (ax, pkey) in enumerate(zip(axes, panel_keys)):
        in_panel = [i for i in rows if tuple(pts.coords[i][p] for p in lay.panels) == pkey]
        for s_i, skey in enumerate(series_keys):
            idx = [i for i in in_panel if lay.series is None or pts.coords[i][lay.series] == skey]
            if not idx:
                continue
            pos = np.asarray(
                [
                    cats.index(pts.coords[i][lay.x]) if categorical else float(pts.coords[i][lay.x])
                    for i in idx
                ]
            )
            order = np.argsort(pos)
            idx = [idx[j] for j in order]
            pos = pos[order]
            off = 0.0 if S == 1 else (s_i - (S - 1) / 2) * width / (S - 1)
            px = pos * 10.0**off if lx else pos + off
            yy = pts.y[idx]
            color, marker, label = styles[skey]
            err = None
            if pts.low is not None and pts.high is not None:
                err = np.vstack([yy - pts.low[idx], pts.high[idx] - yy])
                err = np.clip(err, 0.0, None)
            ax.errorbar(
                px,
                yy,
                yerr=err,
                color=color,
                lw=0 if categorical else 1.2,
                elinewidth=1.0,
                capsize=2.5,
                label=label,
                zorder=2,
            )
            hollow = pts.hollow[idx]
            for mask, face in ((~hollow, color), (hollow, "w")):
                if mask.any():
                    ax.plot(
                        px[mask],
                        yy[mask],
                        ls="none",
                        marker=marker,
                        ms=5,
                        mfc=face,
                        mec=color,
                        mew=1.1,
                        zorder=3,
                    )
        if metric == "paired":
            ax.axhline(0.0, color="k", lw=0.8, ls="--")
        if metric == "nees":
            ax.axhline(2.0, color="tab:green", lw=0.9, ls="--")
        if lay.panels:
            text = ", ".join(_value_text(p, v) for p, v in zip(lay.panels, pkey))
            panel_title(ax, p_i, text)
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    if ly:
        if metric == "nees" and float(np.max(span_hi)) > DIVERGED_NEES:
            for ax in axes[:n]:
                ax.axhline(DIVERGED_NEES, color="tab:red", lw=0.9, ls=":")
        for ax in axes[:n]:
            ax.set_yscale("log", nonpositive="clip")
            _log_axis(ax.yaxis, float(np.log10(np.max(span_hi) / np.min(y))))
            ax.grid(True, which="minor", axis="y", alpha=0.12)
    if symlog is not None:
        for ax in axes[:n]:
            ax.set_yscale("symlog", linthresh=symlog, linscale=0.6)
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _p: f"{v:g}"))
            ax.yaxis.set_minor_formatter(NullFormatter())
            ax.axhspan(-symlog, symlog, color="0.5", alpha=0.08, lw=0)
    # x axis: ticks at the grid's values
    ticks = np.unique(xv)
    plain = _plain_range(ticks)
    for ax in axes[:n]:
        if lx:
            ax.set_xscale("log")
        if categorical:
            ax.xaxis.set_major_locator(FixedLocator(ticks))
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _p: _plain(cats[int(round(v))])))
            ax.set_xlim(ticks.min() - 0.5, ticks.max() + 0.5)
        elif ticks.size <= 12:
            ax.xaxis.set_major_locator(FixedLocator(ticks))
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _p: _tick_text(v, plain)))
            ax.xaxis.set_minor_locator(NullLocator())
            ax.xaxis.set_minor_formatter(NullFormatter())
            pad = width * 0.9
            a, b = float(ticks.min()), float(ticks.max())
            ax.set_xlim(a / 10.0**pad, b * 10.0**pad) if lx else ax.set_xlim(a - pad, b + pad)
        elif lx:
            plain_log_axis(ax.xaxis)
        if ticks.size > 5:
            ax.tick_params(axis="x", labelrotation=40, labelsize=8)
    for j in range(0, n, ncols):
        axes[j].set_ylabel(
            SWEEP_METRICS[metric].ylabel
            + ("" if symlog is None else f"\nsymmetric log scale, linear within ±{symlog:g} m"),
            fontsize=9,
        )
    for j in range(n):  # x labels on the lowest panel of each column
        if j + ncols >= n:
            axes[j].set_xlabel(axis_label(lay.x))
            axes[j].xaxis.set_tick_params(labelbottom=True)
    # one legend for every panel
    handles = [
        Line2D([], [], color=c, marker=m, ms=4.5, lw=0 if categorical else 1.2, label=lab)
        for k, (c, m, lab) in styles.items()
        if lab is not None
    ]
    if pts.hollow[rows].any():
        handles.append(
            Line2D(
                [],
                [],
                ls="none",
                marker="o",
                ms=6.5,
                mfc="w",
                mec="0.3",
                label=f"hollow: filter diverged (mean NEES > {DIVERGED_NEES:g})",
            )
        )
    if metric == "paired":
        handles.append(Line2D([], [], color="k", lw=0.8, ls="--", label="no difference"))
    if metric == "nees":
        handles.append(
            Line2D([], [], color="tab:green", lw=0.9, ls="--", label="consistent filter: 2")
        )
        if ly and float(np.max(span_hi)) > DIVERGED_NEES:
            handles.append(
                Line2D(
                    [],
                    [],
                    color="tab:red",
                    lw=0.9,
                    ls=":",
                    label=f"diverged above {DIVERGED_NEES:g}",
                )
            )
    if handles:
        fig.legend(
            handles=handles,
            loc="outside lower center",
            ncols=min(len(handles), 4),
            fontsize=8,
            frameon=False,
        )
    fig.suptitle(_title(table, lay, metric, int(fig.get_figwidth() * 12)), fontsize=10)
    return fig


def _title(table: SweepTable, lay: _Layout, metric: str, width: int) -> str:
    """The metric and the x axis, then the sizes and the fixed coordinates, in lines of
    at most ``width`` characters broken between items."""
    s = table.settings
    x_label = FIELD_UNITS.get(lay.x, (lay.x, ""))[0]
    head = textwrap.fill(f"{SWEEP_METRICS[metric].title} against the {x_label}", width)
    items = [
        f"{s.get('trials', '?')} trials x {s.get('steps', '?')} steps, seed {s.get('seed', '?')}"
    ] + [
        _value_text(n, v) if n != "objective" else OBJECTIVE_LABELS.get(v, v)
        for n, v in lay.fixed.items()
        if n not in (RUN, PAIR)
    ]
    lines = [items[0]]
    for item in items[1:]:
        if len(lines[-1]) + 2 + len(item) <= width:
            lines[-1] += "; " + item
        else:
            lines[-1] += ";"
            lines.append(item)
    return "\n".join([head] + lines)


def default_sweep_figure(table: SweepTable) -> Figure:
    """The figure ``igtrack sweep --grid`` writes (``sweep.png``, ``sweep.pdf``): the
    average error against the first swept field (else the horizon, the motion or the
    group), one series per objective/filter run, one panel per combination of the
    other coordinates that vary (the group first)."""
    names = [n for n in table.names if n not in ("objective", "filter")]
    live = {n: {c[n] for c in table.coords} for n in names}
    varying = [n for n in names if len(live[n]) > 1]
    swept = [n for n in table.settings.get("swept", ()) if n in varying]
    x = (swept or [n for n in varying if n != "group"] or varying or ["group"])[0]
    panels = [n for n in varying if n != x]
    return sweep_plot(table, metric="error", x=x, panel=panels or "none")


def plot_stem(metric: str, x: str, where: Mapping[str, str] | None = None) -> str:
    """The file stem of ``igtrack plot``'s sweep figure: ``sweep_<metric>_<x>``, then
    ``_<field>-<value>`` per fixed coordinate."""
    tail = "".join(f"_{k}-{v}" for k, v in sorted((where or {}).items()))
    safe = "".join(ch if ch.isalnum() or ch in "-_.+" else "-" for ch in tail)
    return f"sweep_{metric}_{x}{safe}"
