"""Figures of a multi-target run (``igtrack plot`` on a directory written by
``igtrack run --targets K ...``; docs/multitarget.md).

* ``gospa``: GOSPA and OSPA per step, the mean over the trials with its 95% band;
* ``trajectory_trial<N>``: one trial's targets (truth solid, track dashed), the UAV's
  path and the scan's false alarms on the ground;
* ``errors``: each target's error per step (mean over trials) against the cut-off
  that counts a track as lost;
* ``actions``: the applied actions (:func:`igtrack_jax.app.plots.actions_figure`);
* ``nees``: each target's position NEES (mean over trials) with the chi-square 95%
  band of an N-trial average.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from igtrack_jax.app.plots import (
    DPI,
    actions_figure,
    nees_axes,
    nees_band_patch,
    panel_title,
    plain_log_axis,
    step_axis,
)
from igtrack_jax.metrics import CONFIDENCE, nees_band, normal_quantile

__all__ = ["MULTI_RUN_FIGURES", "gospa_figure", "multi_run_figures", "multi_trajectory_figure"]

#: The figures of a multi-target run (name -> description).
MULTI_RUN_FIGURES = {
    "gospa": f"GOSPA and OSPA per step with their {100 * CONFIDENCE:g}% bands",
    "trajectory_trial{trial}": "one trial: targets, tracks, the UAV and the false alarms",
    "errors": "each target's error per step against the lost-track cut-off",
    "actions": "actions over time: one trial, the mean and the 5-95% band of the trials",
    "nees": f"each target's position NEES with the chi-square {100 * CONFIDENCE:g}% band",
}


def _band(x: np.ndarray, confidence: float = CONFIDENCE):
    """Mean over trials (axis 0) and the half-width of its normal interval."""
    n = x.shape[0]
    sd = x.std(axis=0, ddof=1) if n > 1 else np.zeros(x.shape[1:])
    return x.mean(axis=0), normal_quantile(confidence) * sd / np.sqrt(n)


def gospa_figure(
    gospa: np.ndarray, ospa: np.ndarray, *, dt: float, cutoff: float, title: str = ""
) -> Figure:
    """GOSPA and OSPA per step (mean over trials, 95% band).

    Args:
      gospa: GOSPA per trial and step [m], shape (N, steps).
      ospa: OSPA per trial and step [m], shape (N, steps).
      dt: the step time ``T`` [s].
      cutoff: the cut-off ``c`` [m] (drawn).
      title: the figure title.
    """
    fig = Figure(figsize=(5.6, 3.4), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    k = np.arange(gospa.shape[1])
    for x, name, colour in ((gospa, "GOSPA", "tab:blue"), (ospa, "OSPA", "tab:orange")):
        m, half = _band(np.asarray(x, dtype=float))
        ax.plot(k, m, color=colour, lw=1.2, label=f"{name}, mean over {x.shape[0]} trials")
        ax.fill_between(
            k,
            m - half,
            m + half,
            color=colour,
            alpha=0.25,
            lw=0,
            label=f"{100 * CONFIDENCE:g}% band",
        )
    ax.axhline(cutoff, color="0.4", ls=":", lw=0.8, label=f"cut-off c = {cutoff:g} m")
    step_axis(ax, dt)
    ax.set_ylabel("distance [m]")
    panel_title(ax, 0, "multi-target error")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _ground_points(measurements, uav, altitude):
    """Range-bearing measurements (steps, M, 2) seen from the UAV (steps, 4) as ground
    points (steps, M, 2) [m] (the ground range of a slant range at ``altitude``)."""
    r, b = measurements[..., 0], measurements[..., 1]
    ground = np.sqrt(np.maximum(r**2 - altitude**2, 0.0))
    return np.stack(
        [uav[:, None, 0] + ground * np.cos(b), uav[:, None, 1] + ground * np.sin(b)], -1
    )


def multi_trajectory_figure(
    truth, estimate, uav, measurements=None, mask=None, *, altitude: float = 0.0, title: str = ""
) -> Figure:
    """One trial: each target's truth (solid) and track (dashed), the UAV, the false alarms.

    Args:
      truth: the targets' states (steps, K, 4) [m, m/s].
      estimate: the tracks' means (steps, K, 4) [m, m/s].
      uav: the UAV's states (steps, 4).
      measurements: (steps, M, 2) range [m], bearing [rad]; slots ``t < K`` are the
        targets' detections, the rest false alarms (``None``: not drawn).
      mask: (steps, M) the slots that hold a measurement.
      altitude: the UAV's altitude [m] (for the ground range of a slant range).
      title: the figure title.
    """
    fig = Figure(figsize=(5.6, 5.0), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    K = truth.shape[1]
    if measurements is not None and mask is not None:
        pts = _ground_points(np.asarray(measurements), np.asarray(uav), altitude)
        fa = np.asarray(mask, dtype=bool).copy()
        fa[:, :K] = False
        if fa.any():
            ax.scatter(pts[fa][:, 0], pts[fa][:, 1], s=4, c="0.6", label="false alarms", zorder=1)
    colours = [
        "tab:blue",
        "tab:orange",
        "tab:green",
        "tab:red",
        "tab:purple",
        "tab:brown",
        "tab:pink",
        "tab:olive",
        "tab:cyan",
        "tab:gray",
    ]
    for t in range(K):
        c = colours[t % len(colours)]
        ax.plot(truth[:, t, 0], truth[:, t, 1], color=c, lw=1.5, label=f"target {t}")
        ax.plot(estimate[:, t, 0], estimate[:, t, 1], color=c, lw=0.9, ls="--")
        ax.plot(truth[0, t, 0], truth[0, t, 1], "o", color=c, ms=4)
    ax.plot(uav[:, 0], uav[:, 1], color="k", lw=1.0, label="UAV")
    ax.plot(uav[0, 0], uav[0, 1], "k>", ms=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best", title="solid truth, dashed track", title_fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def errors_figure(error: np.ndarray, *, dt: float, cutoff: float, title: str = "") -> Figure:
    """Each target's error per step, mean over trials with its 95% band, log scale.

    Args:
      error: per-target error (N, steps, K) [m].
      dt: the step time [s].
      cutoff: the lost-track cut-off [m].
      title: the figure title.
    """
    fig = Figure(figsize=(5.6, 3.4), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    k = np.arange(error.shape[1])
    for t in range(error.shape[2]):
        m, half = _band(np.asarray(error[..., t], dtype=float))
        (line,) = ax.plot(k, m, lw=1.1, label=f"target {t}")
        ax.fill_between(
            k, np.maximum(m - half, 1e-3), m + half, color=line.get_color(), alpha=0.2, lw=0
        )
    ax.axhline(cutoff, color="0.4", ls=":", lw=0.8, label=f"lost above c = {cutoff:g} m")
    ax.set_yscale("log")
    plain_log_axis(ax.yaxis)
    step_axis(ax, dt)
    ax.set_ylabel("error [m] (mean over trials)")
    panel_title(ax, 0, "per-target error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def target_nees_figure(nees: np.ndarray, *, dt: float, title: str = "") -> Figure:
    """Each target's position NEES (mean over trials) with the chi-square band.

    Args:
      nees: per-target position NEES (N, steps, K).
      dt: the step time [s].
      title: the figure title.
    """
    n = nees.shape[0]
    lo, hi = nees_band(n, 2, CONFIDENCE)
    fig = Figure(figsize=(5.6, 3.4), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    nees_band_patch(ax, lo, hi, n)
    k = np.arange(nees.shape[1])
    for t in range(nees.shape[2]):
        ax.plot(k, np.asarray(nees[..., t], dtype=float).mean(axis=0), lw=1.0, label=f"target {t}")
    nees_axes(ax, dt, "filter consistency per target")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def multi_run_figures(
    arrays: Mapping[str, np.ndarray],
    *,
    dt: float,
    trial: int = 0,
    cutoff: float = 20.0,
    altitude: float = 0.0,
    title: str = "",
    accel_max: float | None = None,
    bank_max: float | None = None,
) -> dict[str, Figure]:
    """The figures of one multi-target run, by file stem (:data:`MULTI_RUN_FIGURES`).

    Args:
      arrays: the run's ``results.npz`` arrays (:class:`~igtrack_jax.multitarget.MultiTrajectory`).
      dt: the step time [s].
      trial: the trial drawn.
      cutoff: the OSPA/GOSPA cut-off [m].
      altitude: the UAV's altitude [m].
      title: a prefix of every title.
      accel_max: the acceleration bound [m/s^2] (drawn if given).
      bank_max: the bank-angle bound [rad] (drawn if given).
    """
    a = {k: np.asarray(v) for k, v in arrays.items()}
    n, steps, K = a["error"].shape
    what = f"{title}, " if title else ""
    what += f"{K} targets, {n} trials x {steps} steps"
    return {
        "gospa": gospa_figure(a["gospa"], a["ospa"], dt=dt, cutoff=cutoff, title=what),
        f"trajectory_trial{trial}": multi_trajectory_figure(
            a["truth"][trial],
            a["estimate"][trial],
            a["uav"][trial],
            a["measurements"][trial],
            a["measurement_mask"][trial],
            altitude=altitude,
            title=f"{what}: trial {trial}",
        ),
        "errors": errors_figure(a["error"], dt=dt, cutoff=cutoff, title=what),
        "actions": actions_figure(
            a["actions"], dt=dt, trial=trial, accel_max=accel_max, bank_max=bank_max, title=what
        ),
        "nees": target_nees_figure(a["nees"], dt=dt, title=what),
    }
