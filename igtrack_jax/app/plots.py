"""Figures of the studies and of one run (application layer).

Every figure function takes plain NumPy data and returns a
:class:`matplotlib.figure.Figure` built with the object-oriented API (no ``pyplot``,
so no global figure state and no interactive backend: rendering goes through Agg).
matplotlib is imported only when this module is. :func:`save_figure` writes a
figure atomically twice: a PNG at :data:`PRINT_DPI` and a PDF (vector) beside it.

Conventions shared by every figure: panels are lettered (a), (b), ... in reading
order (:func:`panel_title`); step axes have integer ticks and give the step time
``T``; times are in engineering units (``EngFormatter(unit="s")``: 120 µs, 1.5 ms);
one colour per objective (:data:`OBJECTIVE_COLORS`).

Confidence bands are computed by :mod:`igtrack_jax.metrics` (NumPy only, no
matplotlib): the RMSE band (:func:`igtrack_jax.metrics.rmse_confidence_band`) is a
percentile bootstrap over the trials (2000 resamples of whole trials, a fixed
seed); the NEES band is the exact chi-square interval of an N-trial average of a
2-dof NEES (:func:`igtrack_jax.metrics.chi2_interval`,
:func:`igtrack_jax.metrics.nees_band`). Their old names here (``CONFIDENCE``,
``rmse_confidence_band``, ``chi2_interval``, ``nees_band``,
``BOOTSTRAP_RESAMPLES``, ``BOOTSTRAP_SEED``) are re-exports of
:mod:`igtrack_jax.metrics`, kept for one release.

Figures:

* :func:`trajectory_figure` -- one trial's UAV path, true target and estimate, one
  panel per objective, shared axes, start/end markers, direction arrows and optional
  covariance ellipses (paper Figs. 1 and 4).
* :func:`rmse_figure` -- RMSE per step with its confidence band, one panel per
  group, one line per objective (paper Figs. 2a, 3a, 5a, 6a).
* :func:`decision_time_figure` -- decision time per step, ours beside the paper's
  (the b panels).
* :func:`sweep_figure` -- the horizon study of one group (paper Figs. 7-8), with
  the degenerate ``H = 1`` drawn apart.
* :func:`actions_figure`, :func:`nees_figure` and :func:`run_figures` -- the
  figures of one run (``igtrack plot``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Patch
from matplotlib.ticker import EngFormatter, FuncFormatter, MaxNLocator

from igtrack_jax import metrics

# The statistics live in the core's metrics module; these names are re-exported
# from it for one release (new code imports them from igtrack_jax.metrics).
from igtrack_jax.metrics import (  # noqa: F401  (re-exports)
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CONFIDENCE,
    chi2_interval,
    ellipse_axes,
    nees_band,
    rmse_confidence_band,
)

#: Resolution of a figure on screen [dots per inch] (also the default of ``savefig``).
DPI = 90

#: Resolution of the PNG files written by :func:`save_figure` [dots per inch].
PRINT_DPI = 200

#: The PDF metadata of every figure file: no creation date (the PNG has none).
PDF_METADATA = {"CreationDate": None}

#: Line colour of each objective (the same in every figure).
OBJECTIVE_COLORS = {"ig": "tab:blue", "kf": "tab:orange"}

#: Display names of the objectives.
OBJECTIVE_LABELS = {"ig": "IG (sum det FIM)", "kf": "KF (sum tr P)"}

#: Colours of the true target and the estimate.
TRUTH_COLOR = "k"
ESTIMATE_COLOR = "tab:red"

_LETTERS = "abcdefghijklmnopqrstuvwxyz"


# --------------------------------------------------------------------------- helpers


def figure_files(
    fig: Figure, path: str | os.PathLike, *, dpi: int = PRINT_DPI
) -> dict[Path, bytes]:
    """``fig`` serialised as a PNG at ``dpi`` and a PDF, ``{path: bytes}`` (for a set
    of files written together with :func:`igtrack_jax.app.formats.write_files`). The
    PDF carries no creation date (:data:`PDF_METADATA`), so that the same figure gives
    the same bytes and a regenerated study changes only the files whose content did.

    Args:
      fig: the figure.
      path: the destination; its suffix (if any) is replaced by ``.png`` and ``.pdf``.
      dpi: resolution of the PNG [dots per inch].
    """
    from igtrack_jax.app.formats import figure_bytes

    path = Path(path)
    return {
        path.with_suffix(".png"): figure_bytes(fig, "png", dpi=dpi),
        path.with_suffix(".pdf"): figure_bytes(fig, "pdf", metadata=PDF_METADATA),
    }


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int = PRINT_DPI) -> list[Path]:
    """Write ``fig`` atomically as a PNG at ``dpi`` and a PDF beside it.

    Args:
      fig: the figure.
      path: the destination; its suffix (if any) is replaced by ``.png`` and ``.pdf``.
      dpi: resolution of the PNG [dots per inch].

    Returns:
      The two paths written, PNG first.
    """
    from igtrack_jax.app.formats import write_files

    files = figure_files(fig, path, dpi=dpi)
    write_files(files)
    return list(files)


def panel_title(ax, index: int, text: str = "") -> None:
    """Title a panel ``(a) text``, ``(b) text``, ... (left-aligned, letter in bold).

    Args:
      ax: the axes.
      index: the panel's position in reading order (0 gives ``(a)``).
      text: the rest of the title.
    """
    letter = f"({_LETTERS[index % len(_LETTERS)]})"
    ax.set_title(rf"$\bf{{{letter}}}$ {text}".rstrip(), loc="left", fontsize=10)


def plain_log_axis(axis) -> None:
    """Plain-number tick labels (``0.6``, ``2``, ``30``) on a logarithmic axis.

    Minor ticks are labelled (2, 3, 5 x 10^n) only when the axis spans few decades.

    Args:
      axis: a matplotlib ``Axis`` (``ax.yaxis``).
    """

    def minor(x, _pos):
        lo, hi = sorted(axis.get_view_interval())
        if x <= 0 or lo <= 0:
            return ""
        decades = np.log10(hi / lo)
        lead = int(round(x / 10.0 ** np.floor(np.log10(x))))
        keep = {2, 3, 5} if decades < 1.3 else ({3} if decades < 2.5 else set())
        return f"{x:g}" if lead in keep else ""

    axis.set_major_formatter(FuncFormatter(lambda x, _pos: f"{x:g}"))
    axis.set_minor_formatter(FuncFormatter(minor))


def seconds_axis(axis) -> None:
    """Engineering-unit labels in seconds (``100 µs``, ``2 ms``) on an axis.

    On a logarithmic axis spanning few decades the minor ticks 2 and 5 x 10^n are
    labelled too, so that at least two labels show.

    Args:
      axis: a matplotlib ``Axis``.
    """
    eng = EngFormatter(unit="s")

    def minor(x, pos):
        lo, hi = sorted(axis.get_view_interval())
        if x <= 0 or lo <= 0 or np.log10(hi / lo) >= 1.3:
            return ""
        lead = int(round(x / 10.0 ** np.floor(np.log10(x))))
        return eng(x, pos) if lead in (2, 5) else ""

    axis.set_major_formatter(eng)
    axis.set_minor_formatter(FuncFormatter(minor))


def step_axis(ax, dt: float) -> None:
    """An integer step axis labelled with the step time ``T``.

    Args:
      ax: the axes.
      dt: the step time ``T`` [s].
    """
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(f"step k (T = {dt:g} s)")


def _label(objective: str) -> str:
    return OBJECTIVE_LABELS.get(objective, objective)


def _color(objective: str, index: int = 0) -> str:
    return OBJECTIVE_COLORS.get(objective, f"C{index + 2}")


def _viridis(t: float):
    from matplotlib import colormaps

    return colormaps["viridis"](t)


# --------------------------------------------------------------------------- figures


def _arrows(ax, xy: np.ndarray, color: str, count: int = 3) -> None:
    """Direction arrows at ``count`` evenly spaced points along a path."""
    k = xy.shape[0]
    if k < 3:
        return
    for i in np.linspace(0, k - 2, count + 2)[1:-1].astype(int):
        ax.annotate(
            "",
            xy=xy[i + 1],
            xytext=xy[i],
            arrowprops=dict(
                arrowstyle="-|>", color=color, lw=1.0, mutation_scale=11, shrinkA=0, shrinkB=0
            ),
        )


def trajectory_figure(
    paths: Mapping[str, Mapping[str, np.ndarray]],
    *,
    title: str,
    ellipses_every: int | None = None,
    confidence: float = CONFIDENCE,
    ellipse_magnify: float | None = None,
) -> Figure:
    """One trial's trajectories, one panel per entry of ``paths`` (paper Figs. 1 and 4).

    The panels share their axes (equal aspect, metres). Each path has a start
    marker (circle), an end marker (square) and direction arrows. With
    ``ellipses_every``, the ``confidence`` ellipse of the estimate's position
    covariance is drawn every so many steps.

    Args:
      paths: ``{objective: {"uav": (K, >=2), "truth": (K, >=2), "estimate": (K, >=2)}}``
        with ground positions ``(x, y)`` [m] in the first two columns, and
        ``"estimate_cov"`` (K, 4, 4) when ellipses are drawn.
      title: the figure title (e.g. the group and motion).
      ellipses_every: draw an ellipse every this many steps (``None``: none).
      confidence: the level of the ellipses.
      ellipse_magnify: scale factor of the ellipses (``None``: to scale, or a
        power of ten that makes them visible when they would be smaller than
        1% of the plot; a factor other than 1 is named in the legend).

    Returns:
      A ``Figure`` with ``len(paths)`` panels.
    """
    n = max(len(paths), 1)
    fig = Figure(figsize=(3.6 * n + 0.4, 4.0), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, n, squeeze=False, sharex=True, sharey=True)[0]
    pts = (
        np.concatenate(
            [np.asarray(p[k])[:, :2] for p in paths.values() for k in ("uav", "truth", "estimate")]
        )
        if paths
        else np.zeros((1, 2))
    )
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = float(max(hi - lo)) or 1.0
    centre = 0.5 * (lo + hi)
    half = 0.5 * span * 1.08
    magnify = ellipse_magnify
    if ellipses_every and magnify is None:
        covs = [np.asarray(p["estimate_cov"])[::ellipses_every, :2, :2] for p in paths.values()]
        w, _, _ = ellipse_axes(np.concatenate(covs), confidence)
        median = float(np.median(w)) if w.size else 0.0
        magnify = 1.0
        while median > 0 and median * magnify < 0.01 * span:
            magnify *= 10.0
    for i, (ax, (objective, p)) in enumerate(zip(axes, paths.items())):
        uav, truth, est = (np.asarray(p[k])[:, :2] for k in ("uav", "truth", "estimate"))
        c = _color(objective, i)
        ax.plot(uav[:, 0], uav[:, 1], color=c, lw=1.3, label="UAV")
        ax.plot(truth[:, 0], truth[:, 1], color=TRUTH_COLOR, lw=1.3, label="true target")
        ax.plot(est[:, 0], est[:, 1], color=ESTIMATE_COLOR, lw=0.8, ls="--", label="estimate")
        for xy, col in ((uav, c), (truth, TRUTH_COLOR)):
            ax.plot(*xy[0], "o", color=col, ms=5, mec="k", mew=0.5)
            ax.plot(*xy[-1], "s", color=col, ms=5, mec="k", mew=0.5)
            _arrows(ax, xy, col)
        if ellipses_every:
            cov = np.asarray(p["estimate_cov"])[:, :2, :2]
            idx = np.arange(0, cov.shape[0], ellipses_every)
            ws, hs, angs = ellipse_axes(cov[idx], confidence)
            for j, (wj, hj, aj) in enumerate(zip(ws, hs, angs)):
                ax.add_patch(
                    Ellipse(
                        est[idx[j]],
                        wj * magnify,
                        hj * magnify,
                        angle=aj,
                        fill=False,
                        ec=ESTIMATE_COLOR,
                        lw=0.7,
                        alpha=0.8,
                        label=None
                        if j
                        else f"{int(round(100 * confidence))}% ellipse"
                        + (f" (x{magnify:g})" if magnify != 1 else ""),
                    )
                )
        ax.plot([], [], "o", color="w", mec="k", ms=5, label="start")
        ax.plot([], [], "s", color="w", mec="k", ms=5, label="end")
        panel_title(ax, i, _label(objective))
        ax.set_xlabel("x [m]")
        if i == 0:
            ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
    axes[0].set_xlim(centre[0] - half, centre[0] + half)
    axes[0].set_ylim(centre[1] - half, centre[1] + half)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncols=min(len(labels), 7 if n > 1 else 3),
        fontsize=8,
        frameon=False,
    )
    fig.suptitle(title, fontsize=11)
    return fig


def rmse_figure(
    errors: Mapping[str, Mapping[str, np.ndarray]],
    *,
    dt: float,
    titles: Mapping[str, str] | None = None,
    confidence: float = CONFIDENCE,
) -> Figure:
    """RMSE per step with its confidence band, a panel per group (paper Figs. 2a, 3a, 5a, 6a).

    Args:
      errors: ``{group: {objective: (N, K) tracking errors [m]}}`` (any number of
        groups; two columns when more than one).
      dt: the step time ``T`` [s].
      titles: optional panel title per group.
      confidence: the level of the band
        (:func:`igtrack_jax.metrics.rmse_confidence_band`, bootstrap).

    Returns:
      A ``Figure``; the RMSE axis is logarithmic (the first steps carry the
      prior's error, the steady state is metres or below).
    """
    groups = list(errors)
    ncols = 2 if len(groups) > 1 else 1
    nrows = int(np.ceil(len(groups) / ncols)) or 1
    fig = Figure(figsize=(3.6 * ncols + 0.2, 2.7 * nrows + 0.5), dpi=DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    pct = int(round(100 * confidence))
    for g_i, (ax, group) in enumerate(zip(axes, groups)):
        for i, (objective, err) in enumerate(errors[group].items()):
            rmse, low, high = rmse_confidence_band(err, confidence)
            k = np.arange(rmse.size)
            c = _color(objective, i)
            ax.fill_between(k, low, high, color=c, alpha=0.25, lw=0)
            ax.plot(k, rmse, color=c, lw=1.2, label=_label(objective))
        ax.set_yscale("log")
        plain_log_axis(ax.yaxis)
        panel_title(ax, g_i, (titles or {}).get(group, f"Group {group}"))
        step_axis(ax, dt)
        ax.set_ylabel("position RMSE [m]")
        ax.grid(True, which="both", alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Patch(color="0.5", alpha=0.3, lw=0))
        labels.append(f"{pct}% CI (bootstrap)")
        ax.legend(handles, labels, fontsize=7)
    for ax in axes[len(groups) :]:
        ax.set_visible(False)
    return fig


def decision_time_figure(
    times: Mapping[str, Mapping[str, Mapping[str, float]]],
) -> Figure:
    """Decision time per step, ours beside the paper's (the b panels), log scale.

    Args:
      times: ``{group: {objective: {"amortised": s, "latency": s, "paper": s}}}``:
        the batched run's time per decision, the median single warm decision
        and the paper's mean decision time, all in seconds per step.

    Returns:
      A ``Figure`` of grouped bars: per group, per objective, the three sources.
    """
    groups = list(times)
    objectives = list(dict.fromkeys(o for g in groups for o in times[g]))
    sources = (
        ("amortised", "ours, batched (amortised)", None, 1.0),
        ("latency", "ours, single decision", "//", 0.75),
        ("paper", "paper (MATLAB fmincon)", "xx", 0.45),
    )
    nbars = len(objectives) * len(sources)
    width = 0.8 / max(nbars, 1)
    fig = Figure(figsize=(7.0, 3.6), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(groups))
    j = 0
    for i, objective in enumerate(objectives):
        for key, name, hatch, alpha in sources:
            vals = [times[g].get(objective, {}).get(key, np.nan) for g in groups]
            ax.bar(
                x - 0.4 + (j + 0.5) * width,
                vals,
                width,
                color=_color(objective, i),
                alpha=alpha,
                hatch=hatch,
                edgecolor="k",
                lw=0.4,
                label=f"{objective.upper()}: {name}",
            )
            j += 1
    ax.set_yscale("log")
    seconds_axis(ax.yaxis)
    ax.set_xticks(x, [f"Group {g}" for g in groups])
    ax.set_ylabel("decision time per step (log scale)")
    panel_title(ax, 0, "Computation time per decision")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.legend(fontsize=7, ncols=3, loc="outside lower center", frameon=False)
    return fig


def sweep_figure(
    *,
    horizons: Sequence[int],
    rmse: np.ndarray,
    avg_error: np.ndarray,
    avg_error_low: np.ndarray,
    avg_error_high: np.ndarray,
    decision_time_s: np.ndarray | None,
    dt: float,
    title: str,
    rmse_low: np.ndarray | None = None,
    rmse_high: np.ndarray | None = None,
) -> Figure:
    """The horizon study of one group (paper Figs. 7-8).

    ``H = 1`` is degenerate (a constant objective: the UAV flies straight), so it
    is drawn apart: a grey dashed RMSE curve, and in the two trend panels a
    hollow marker not joined to the ``H >= 2`` line; the trend panels are scaled
    to ``H >= 2``; an ``H = 1`` value off that scale is a hollow arrowhead at the
    edge, with its value in the legend.

    Args:
      horizons: ``(G,)`` planning horizons.
      rmse: ``(G, K)`` RMSE per step [m] for each horizon.
      avg_error: ``(G,)`` average tracking error [m].
      avg_error_low: ``(G,)`` lower end of its 95% interval [m].
      avg_error_high: ``(G,)`` upper end of its 95% interval [m].
      decision_time_s: ``(G,)`` decision time per step [s], or ``None`` when the
        timing runs were skipped (the third panel then says so, with no data).
      dt: the step time ``T`` [s].
      title: the figure title.
      rmse_low: optional ``(G, K)`` lower end of the RMSE band [m].
      rmse_high: optional ``(G, K)`` upper end of the RMSE band [m].

    Returns:
      A ``Figure`` with three panels: (a) RMSE per step for each horizon (log
      scale), (b) average error against the horizon, (c) decision time against
      the horizon.
    """
    horizons = np.asarray(horizons)
    rmse = np.asarray(rmse)
    avg_error = np.asarray(avg_error, dtype=float)
    low, high = np.asarray(avg_error_low, dtype=float), np.asarray(avg_error_high, dtype=float)
    times = None if decision_time_s is None else np.asarray(decision_time_s, dtype=float)
    degenerate = horizons == 1
    trend = ~degenerate
    fig = Figure(figsize=(10.5, 3.5), dpi=DPI, layout="constrained")
    ax_r, ax_e, ax_t = fig.subplots(1, 3)
    colors = [_viridis(t) for t in np.linspace(0.0, 0.9, max(int(trend.sum()), 1))]
    ci = 0
    for g, (h, curve) in enumerate(zip(horizons, rmse)):
        k = np.arange(curve.size)
        if h == 1:
            c, style, label = "0.45", "--", "H = 1 (degenerate)"
        else:
            c, style, label = colors[ci], "-", f"_H = {h}"  # in the colour bar
            ci += 1
        if rmse_low is not None and rmse_high is not None:
            ax_r.fill_between(k, rmse_low[g], rmse_high[g], color=c, alpha=0.12, lw=0)
        ax_r.plot(k, curve, color=c, lw=1.1, ls=style, label=label)
    ax_r.set_yscale("log")
    plain_log_axis(ax_r.yaxis)
    step_axis(ax_r, dt)
    ax_r.set_ylabel("position RMSE [m]")
    panel_title(ax_r, 0, "RMSE of tracking")
    ax_r.grid(True, which="both", alpha=0.3)
    if degenerate.any():
        ax_r.legend(fontsize=7, loc="best")
    if trend.any():  # the horizons' colours as a discrete colour bar, not ten legend rows
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import BoundaryNorm, ListedColormap

        n_trend = int(trend.sum())
        mappable = ScalarMappable(
            norm=BoundaryNorm(np.arange(n_trend + 1) - 0.5, n_trend), cmap=ListedColormap(colors)
        )
        bar = fig.colorbar(
            mappable, ax=ax_r, ticks=np.arange(n_trend), pad=0.01, fraction=0.06, aspect=30
        )
        bar.set_ticklabels([str(h) for h in horizons[trend]])
        bar.ax.tick_params(labelsize=7)
        bar.set_label("horizon H", fontsize=8)

    def trend_panel(
        ax, y, yerr_lo, yerr_hi, marker, color, label, fmt_value, log, legend_loc="best"
    ):
        if trend.any():
            ax.errorbar(
                horizons[trend],
                y[trend],
                yerr=None
                if yerr_lo is None
                else np.vstack([y[trend] - yerr_lo[trend], yerr_hi[trend] - y[trend]]),
                fmt=f"{marker}-",
                color=color,
                ms=4,
                capsize=3,
                label=label,
            )
        if degenerate.any():
            lo_t = (yerr_lo if yerr_lo is not None else y)[trend]
            hi_t = (yerr_hi if yerr_hi is not None else y)[trend]
            if trend.any():
                pad = (hi_t.max() / lo_t.min()) ** 0.1 if log else 0.1 * (hi_t.max() - lo_t.min())
                ymin, ymax = (
                    (lo_t.min() / pad, hi_t.max() * pad)
                    if log
                    else (lo_t.min() - pad, hi_t.max() + pad)
                )
                if ymax == ymin:
                    ymin, ymax = ymin * 0.9, ymax * 1.1
                ax.set_ylim(ymin, ymax)
            else:
                ymin, ymax = -np.inf, np.inf
            v = float(y[degenerate][0])
            if ymin <= v <= ymax:
                ax.plot(
                    [1],
                    [v],
                    marker,
                    mfc="w",
                    mec="0.45",
                    ms=6,
                    ls="none",
                    label=f"H = 1 (degenerate): {fmt_value(v)}",
                )
            else:  # a hollow arrowhead at the edge, the value in the legend
                up = v > ymax
                ax.plot(
                    [1],
                    [ymax if up else ymin],
                    "^" if up else "v",
                    mfc="w",
                    mec="0.45",
                    ms=7,
                    ls="none",
                    clip_on=False,
                    label=f"H = 1 (degenerate): {fmt_value(v)}, off scale",
                )
        if log:  # headroom for the legend above a rising trend
            lo_y, hi_y = ax.get_ylim()
            ax.set_ylim(lo_y, hi_y * (hi_y / lo_y) ** 0.35)
        ax.set_xticks(horizons)
        ax.set_xlabel("planning horizon H [steps]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc=legend_loc)

    trend_panel(
        ax_e,
        avg_error,
        low,
        high,
        "o",
        "tab:blue",
        f"mean over trials, {100 * CONFIDENCE:g}% CI",
        lambda v: f"{v:.3g} m",
        False,
    )
    ax_e.set_ylabel("average tracking error [m]")
    panel_title(ax_e, 1, "average tracking error")

    panel_title(ax_t, 2, "computation time")
    fig.suptitle(title, fontsize=11)
    if times is None:  # the timing runs were skipped: an empty panel that says so
        ax_t.set_xticks(horizons)
        ax_t.set_xlim(horizons.min() - 0.5, horizons.max() + 0.5)
        ax_t.set_yticks([])
        ax_t.set_xlabel("planning horizon H [steps]")
        ax_t.text(
            0.5,
            0.5,
            "decision time not measured\n(timing runs skipped: --no-timing)",
            transform=ax_t.transAxes,
            ha="center",
            va="center",
            fontsize=9,
            color="0.35",
        )
        return fig
    eng = EngFormatter(unit="s", places=2)
    trend_panel(
        ax_t,
        times,
        None,
        None,
        "s",
        "tab:green",
        "batched, per decision",
        lambda v: eng(v),
        True,
        legend_loc="upper left",
    )
    ax_t.set_yscale("log")
    seconds_axis(ax_t.yaxis)
    ax_t.set_ylabel("decision time per step (log scale)")
    return fig


def actions_figure(
    actions: np.ndarray,
    *,
    dt: float,
    trial: int,
    accel_max: float | None = None,
    bank_max: float | None = None,
    title: str = "",
) -> Figure:
    """The actions over time: acceleration and bank angle.

    Each panel shows one trial's action, the mean over all trials and the band
    between their 5th and 95th percentiles; dotted lines mark the action box.

    Args:
      actions: applied actions, shape (N, K, 2): ``(a [m/s^2], phi [rad])``.
      dt: the step time ``T`` [s].
      trial: the trial drawn as a line.
      accel_max: the acceleration bound [m/s^2] (``None``: not drawn).
      bank_max: the bank-angle bound [rad] (``None``: not drawn).
      title: the figure title.

    Returns:
      A ``Figure`` with two panels, (a) acceleration and (b) bank angle.
    """
    actions = np.asarray(actions, dtype=float)
    k = np.arange(actions.shape[1])
    fig = Figure(figsize=(7.2, 2.9), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, 2, sharex=True)
    specs = (
        ("acceleration a [m/s^2]", accel_max, "acceleration"),
        ("bank angle phi [rad]", bank_max, "bank angle"),
    )
    for j, (ax, (ylabel, bound, name)) in enumerate(zip(axes, specs)):
        x = actions[..., j]
        p5, p95 = np.percentile(x, [5, 95], axis=0)
        ax.fill_between(k, p5, p95, color="tab:blue", alpha=0.2, lw=0, label="5-95% of trials")
        ax.plot(k, x.mean(axis=0), color="tab:blue", lw=1.0, label="mean of trials")
        ax.step(k, x[trial], where="post", color="k", lw=1.0, label=f"trial {trial}")
        if bound is not None:
            for b in (-bound, bound):
                ax.axhline(b, color="0.4", ls=":", lw=0.8)
        step_axis(ax, dt)
        ax.set_ylabel(ylabel)
        panel_title(ax, j, name)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def nees_band_patch(ax, lo: float, hi: float, n: int, confidence: float = CONFIDENCE) -> None:
    """The chi-square band ``[lo, hi]`` of an ``n``-trial NEES average and the expected
    value 2, drawn on ``ax`` (the NEES figures share them)."""
    ax.axhspan(
        lo,
        hi,
        color="tab:green",
        alpha=0.2,
        lw=0,
        label=f"{int(round(100 * confidence))}% band, chi-square 2 dof, N = {n}",
    )
    ax.axhline(2.0, color="tab:green", lw=0.8, ls="--", label="expected value 2")


def nees_axes(ax, dt: float, panel: str, *, legend_loc: str = "best") -> None:
    """A NEES panel's log axis, step axis, labels, grid and legend."""
    ax.set_yscale("log")
    plain_log_axis(ax.yaxis)
    step_axis(ax, dt)
    ax.set_ylabel("position NEES (mean over trials)")
    panel_title(ax, 0, panel)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc=legend_loc)


def nees_figure(
    nees: np.ndarray, *, dt: float, confidence: float = CONFIDENCE, title: str = ""
) -> Figure:
    """The position NEES averaged over trials, with its chi-square band.

    For a consistent filter the average of N independent 2-dof NEES values
    lies, at each step, in ``chi2_interval(2 N) / N`` with probability
    ``confidence`` (:func:`igtrack_jax.metrics.nees_band`); its expectation is 2.

    Args:
      nees: position NEES per trial and step, shape (N, K)
        (:func:`igtrack_jax.metrics.position_nees`).
      dt: the step time ``T`` [s].
      confidence: the level of the band.
      title: the figure title.

    Returns:
      A ``Figure`` with one panel (log scale).
    """
    nees = np.asarray(nees, dtype=float)
    n = nees.shape[0]
    k = np.arange(nees.shape[1])
    lo, hi = nees_band(n, 2, confidence)
    inside = float(np.mean((nees.mean(axis=0) >= lo) & (nees.mean(axis=0) <= hi)))
    fig = Figure(figsize=(4.8, 3.2), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    nees_band_patch(ax, lo, hi, n, confidence)
    ax.plot(
        k,
        nees.mean(axis=0),
        color="k",
        lw=1.1,
        label=f"mean over trials ({100 * inside:.0f}% of steps in band)",
    )
    nees_axes(ax, dt, "filter consistency", legend_loc="upper right")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


#: The figures of one run, as written by ``igtrack plot`` (name -> description).
RUN_FIGURES = {
    "rmse": f"RMSE per step with its {100 * CONFIDENCE:g}% confidence band",
    "trajectory_trial{trial}": f"one trial's trajectory with {100 * CONFIDENCE:g}% "
    "covariance ellipses",
    "actions": "actions over time: one trial, the mean and the 5-95% band of the trials",
    "nees": f"position NEES averaged over the trials, with its chi-square "
    f"{100 * CONFIDENCE:g}% band",
}


def run_figures(
    arrays: Mapping[str, np.ndarray],
    *,
    dt: float,
    trial: int = 0,
    objective: str = "",
    group: str = "",
    accel_max: float | None = None,
    bank_max: float | None = None,
    ellipses_every: int | None = None,
) -> dict[str, Figure]:
    """The figures of one run (``igtrack plot``), by file stem (:data:`RUN_FIGURES`).

    Args:
      arrays: the run's arrays (``results.npz``): ``error``, ``uav``, ``truth``,
        ``estimate``, ``estimate_cov``, ``actions``.
      dt: the step time ``T`` [s].
      trial: the trial whose trajectory and actions are drawn.
      objective: the run's objective (colour and label).
      group: the run's group (titles).
      accel_max: the acceleration bound [m/s^2] (drawn if given).
      bank_max: the bank-angle bound [rad] (drawn if given).
      ellipses_every: steps between covariance ellipses (default ``K // 10``, at least 1).

    Returns:
      ``{stem: Figure}``.
    """
    error = np.asarray(arrays["error"])
    n, k = error.shape
    name = f"group {group}, " if group else ""
    what = f"{name}objective {objective.upper() or '?'}, {n} trials x {k} steps"
    every = ellipses_every or max(k // 10, 1)
    path = {
        key: np.asarray(arrays[key])[trial] for key in ("uav", "truth", "estimate", "estimate_cov")
    }
    nees = np.asarray(
        metrics.position_nees(
            np.asarray(arrays["estimate"]),
            np.asarray(arrays["estimate_cov"]),
            np.asarray(arrays["truth"]),
        )
    )
    return {
        "rmse": rmse_figure({"run": {objective or "run": error}}, dt=dt, titles={"run": what}),
        f"trajectory_trial{trial}": trajectory_figure(
            {objective or "run": path}, title=f"{what}: trial {trial}", ellipses_every=every
        ),
        "actions": actions_figure(
            arrays["actions"],
            dt=dt,
            trial=trial,
            accel_max=accel_max,
            bank_max=bank_max,
            title=what,
        ),
        "nees": nees_figure(nees, dt=dt, title=what),
    }


def sensitivity_figure(
    group: str,
    curves: Mapping,
    tornado: Mapping,
    settings: Mapping,
    *,
    paper: Mapping[str, float] | None = None,
) -> Figure:
    """The sensitivity study of one group: a tornado chart and one curve per setting.

    Args:
      group: the group's name (for the title).
      curves: ``{setting: {objective: {"values", "mean_error_m", "ci95_low_m",
        "ci95_high_m"}}}`` (measured points; no curve is fitted).
      tornado: ``{objective: [{"setting", "swing_m", "min_m", "max_m"}, ...]}``,
        largest swing first.
      settings: ``{setting: object with .label, .unit, .log}``.
      paper: the paper's mean error per objective [m], drawn as dashed lines.

    Returns:
      The figure: panel (a) the tornado chart (the range of the average error each
      setting causes, both objectives), then one panel per setting.
    """
    objectives = list(tornado)  # the study's objectives, in its order
    names = [r["setting"] for r in tornado[objectives[0]]]
    n = 1 + len(names)
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(4.0 * ncols, 3.0 * nrows + 0.4), dpi=DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    ax = axes[0]
    y = np.arange(len(names))[::-1]
    for j, o in enumerate(objectives):
        rows = {r["setting"]: r for r in tornado[o]}
        lo = np.array([rows[s]["min_m"] for s in names])
        hi = np.array([rows[s]["max_m"] for s in names])
        ax.barh(
            y + (0.2 if j == 0 else -0.2),
            hi - lo,
            left=lo,
            height=0.38,
            color=_color(o),
            alpha=0.8,
            label=_label(o),
        )
    if paper:
        for o, v in paper.items():
            ax.axvline(v, color=_color(o), ls="--", lw=1)
    ax.set_yticks(y, names)
    ax.set_xlabel("average tracking error [m] (range over the setting's values)")
    ax.legend(fontsize=7, loc="lower right")
    panel_title(ax, 0, "swing per setting (dashed: paper)")
    for k, name in enumerate(names, start=1):
        ax = axes[k]
        s = settings[name]
        for o in objectives:
            c = curves[name][o]
            v = np.asarray(c["values"], dtype=float)
            order = np.argsort(v)
            v = v[order]
            m = np.asarray(c["mean_error_m"])[order]
            lo = np.asarray(c["ci95_low_m"])[order]
            hi = np.asarray(c["ci95_high_m"])[order]
            ax.plot(v, m, "o-", color=_color(o), ms=3, label=_label(o))
            ax.fill_between(v, lo, hi, color=_color(o), alpha=0.2, lw=0)
            if paper:
                ax.axhline(paper[o], color=_color(o), ls="--", lw=1)
        if s.log and np.all(np.asarray(curves[name][objectives[0]]["values"]) > 0):
            ax.set_xscale("log")
            plain_log_axis(ax.xaxis)
        ax.set_xlabel(f"{s.label} [{s.unit}]")
        ax.set_ylabel("average error [m]")
        panel_title(ax, k, name)
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(
        f"Group {group}: sensitivity to the settings the paper leaves open "
        f"({100 * CONFIDENCE:g}% CI bands; dashed: the paper's mean)",
        fontsize=9,
    )
    return fig
