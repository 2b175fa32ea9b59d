"""Figures of the paper-reproduction studies (study layer; see :mod:`igtrack_jax.experiments`).

Every function takes plain NumPy data and returns a :class:`matplotlib.figure.Figure`
built with the object-oriented API (no ``pyplot``, so no global figure state and
no interactive backend: PNG rendering goes through Agg). The caller saves it
(``io.write_figure``). Sizes and the dpi :data:`DPI` keep each PNG well below 200 kB.

Figures:

* :func:`trajectory_figure` -- one trial's UAV path, true target and estimate,
  one panel per objective (paper Figs. 1 and 4).
* :func:`rmse_figure` -- RMSE per step, one panel per group, one line per
  objective (paper Figs. 2a, 3a, 5a, 6a).
* :func:`decision_time_figure` -- decision time per step, ours (batched amortised
  and single warm decision) beside the paper's means, log scale (the b panels).
* :func:`sweep_figure` -- the horizon study of one group (paper Figs. 7-8).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

#: Resolution of the PNG files [dots per inch].
DPI = 90

#: Line colour of each objective (the same in every figure).
OBJECTIVE_COLORS = {"ig": "tab:blue", "kf": "tab:orange"}

#: Display names of the objectives.
OBJECTIVE_LABELS = {"ig": "IG (sum det FIM)", "kf": "KF (sum tr P)"}


def plain_log_axis(axis) -> None:
    """Plain-number tick labels (``0.6``, ``2``, ``30``) on a logarithmic axis;
    minor ticks are labelled (2, 3, 5 x 10^n) only when the axis spans few decades."""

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


def _label(objective: str) -> str:
    return OBJECTIVE_LABELS.get(objective, objective)


def _color(objective: str, index: int = 0) -> str:
    return OBJECTIVE_COLORS.get(objective, f"C{index + 2}")


def trajectory_figure(
    paths: Mapping[str, Mapping[str, np.ndarray]], *, title: str
) -> Figure:
    """One trial's trajectories, one panel per objective (paper Figs. 1 and 4).

    Args:
      paths: ``{objective: {"uav": (K, >=2), "truth": (K, >=2), "estimate": (K, >=2)}}``
        ground positions ``(x, y)`` [m] in the first two columns.
      title: figure title (e.g. the group and motion).

    Returns:
      A ``Figure`` with ``len(paths)`` equal-aspect panels, axes in metres.
    """
    n = max(len(paths), 1)
    fig = Figure(figsize=(5.2 * n, 4.8), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, (objective, p) in zip(axes, paths.items()):
        uav, truth, est = (np.asarray(p[k])[:, :2] for k in ("uav", "truth", "estimate"))
        ax.plot(uav[:, 0], uav[:, 1], color=_color(objective), lw=1.4, label="UAV")
        ax.plot(truth[:, 0], truth[:, 1], color="k", lw=1.4, label="true target")
        ax.plot(est[:, 0], est[:, 1], color="tab:red", lw=0.9, ls="--",
                marker=".", ms=2.5, label="estimate")
        ax.plot(uav[0, 0], uav[0, 1], "o", color=_color(objective), ms=6, label="UAV start")
        ax.plot(truth[0, 0], truth[0, 1], "s", color="k", ms=6, label="target start")
        ax.set_title(_label(objective))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(title)
    return fig


def rmse_figure(
    rmse: Mapping[str, Mapping[str, np.ndarray]], *, dt: float, titles: Mapping[str, str] | None = None
) -> Figure:
    """RMSE per step, a 2x2 panel per group (paper Figs. 2a, 3a, 5a, 6a).

    Args:
      rmse: ``{group: {objective: (K,) RMSE [m]}}`` (up to four groups).
      dt: time step ``T`` [s] (for the axis label).
      titles: optional panel title per group.

    Returns:
      A ``Figure``; the RMSE axis is logarithmic (the first steps carry the
      prior's ~10 m error, the steady state is metres or below).
    """
    groups = list(rmse)
    ncols = 2 if len(groups) > 1 else 1
    nrows = int(np.ceil(len(groups) / ncols)) or 1
    fig = Figure(figsize=(5.0 * ncols, 3.6 * nrows), dpi=DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, group in zip(axes, groups):
        for i, (objective, curve) in enumerate(rmse[group].items()):
            curve = np.asarray(curve)
            ax.plot(np.arange(curve.size), curve, color=_color(objective, i), lw=1.4,
                    label=_label(objective))
        ax.set_yscale("log")
        plain_log_axis(ax.yaxis)
        ax.set_title((titles or {}).get(group, f"Group {group}"))
        ax.set_xlabel(f"step k (T = {dt:g} s)")
        ax.set_ylabel("position RMSE [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[len(groups):]:
        ax.set_visible(False)
    fig.suptitle("RMSE of tracking per step")
    return fig


def decision_time_figure(
    times: Mapping[str, Mapping[str, Mapping[str, float]]],
) -> Figure:
    """Decision time per step, ours beside the paper's (the b panels), log scale.

    Args:
      times: ``{group: {objective: {"amortised": s, "latency": s, "paper": s}}}``
        -- the batched run's time per decision, the median single warm decision
        and the paper's mean decision time, all in seconds per step.

    Returns:
      A ``Figure`` of grouped bars: per group, per objective, the three sources.
    """
    groups = list(times)
    objectives = list(dict.fromkeys(o for g in groups for o in times[g]))
    sources = (("amortised", "ours, batched (amortised)", None, 1.0),
               ("latency", "ours, single decision", "//", 0.75),
               ("paper", "paper (MATLAB fmincon)", "xx", 0.45))
    nbars = len(objectives) * len(sources)
    width = 0.8 / max(nbars, 1)
    fig = Figure(figsize=(8.0, 4.2), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(groups))
    j = 0
    for i, objective in enumerate(objectives):
        for key, name, hatch, alpha in sources:
            vals = [times[g].get(objective, {}).get(key, np.nan) for g in groups]
            ax.bar(x - 0.4 + (j + 0.5) * width, vals, width, color=_color(objective, i),
                   alpha=alpha, hatch=hatch, edgecolor="k", lw=0.4,
                   label=f"{objective.upper()}: {name}")
            j += 1
    ax.set_yscale("log")
    plain_log_axis(ax.yaxis)
    ax.set_xticks(x, [f"Group {g}" for g in groups])
    ax.set_ylabel("decision time per step [s] (log scale)")
    ax.set_title("Computation time per decision")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=7, ncols=2, loc="upper left", bbox_to_anchor=(0.0, -0.08))
    return fig


def sweep_figure(
    *,
    horizons: Sequence[int],
    rmse: np.ndarray,
    avg_error: np.ndarray,
    avg_error_low: np.ndarray,
    avg_error_high: np.ndarray,
    decision_time_s: np.ndarray,
    dt: float,
    title: str,
) -> Figure:
    """The horizon study of one group (paper Figs. 7-8).

    Args:
      horizons: ``(G,)`` planning horizons.
      rmse: ``(G, K)`` RMSE per step [m] for each horizon.
      avg_error, avg_error_low, avg_error_high: ``(G,)`` average tracking error
        [m] and its 95% interval.
      decision_time_s: ``(G,)`` decision time per step [s].
      dt: time step ``T`` [s].
      title: figure title.

    Returns:
      A ``Figure`` with three panels: RMSE per step for each horizon (log
      scale), average error vs horizon, decision time vs horizon.
    """
    horizons = np.asarray(horizons)
    rmse = np.asarray(rmse)
    fig = Figure(figsize=(14.0, 4.2), dpi=DPI, layout="constrained")
    ax_r, ax_e, ax_t = fig.subplots(1, 3)
    colors = [_viridis(t) for t in np.linspace(0.0, 0.9, len(horizons))]
    for h, curve, c in zip(horizons, rmse, colors):
        ax_r.plot(np.arange(curve.size), curve, color=c, lw=1.2, label=f"H = {h}")
    ax_r.set_yscale("log")
    plain_log_axis(ax_r.yaxis)
    ax_r.set_xlabel(f"step k (T = {dt:g} s)")
    ax_r.set_ylabel("position RMSE [m]")
    ax_r.set_title("(a) RMSE of tracking")
    ax_r.grid(True, which="both", alpha=0.3)
    ax_r.legend(fontsize=7, ncols=2)

    avg_error = np.asarray(avg_error)
    yerr = np.vstack([avg_error - np.asarray(avg_error_low),
                      np.asarray(avg_error_high) - avg_error])
    ax_e.errorbar(horizons, avg_error, yerr=yerr, fmt="o-", color="tab:blue", capsize=3,
                  label="mean over trials, 95% CI")
    ax_e.set_xlabel("planning horizon H [steps]")
    ax_e.set_ylabel("average tracking error [m]")
    ax_e.set_title("average tracking error vs horizon")
    ax_e.set_xticks(horizons)
    ax_e.grid(True, alpha=0.3)
    ax_e.legend(fontsize=8)

    ax_t.plot(horizons, np.asarray(decision_time_s), "s-", color="tab:green",
              label="batched, amortised per decision")
    ax_t.set_yscale("log")
    plain_log_axis(ax_t.yaxis)
    ax_t.set_xlabel("planning horizon H [steps]")
    ax_t.set_ylabel("decision time per step [s] (log scale)")
    ax_t.set_title("(b) computation time")
    ax_t.set_xticks(horizons)
    ax_t.grid(True, which="both", alpha=0.3)
    ax_t.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def _viridis(t: float):
    from matplotlib import colormaps

    return colormaps["viridis"](t)
