"""Tracking metrics (docs/theory.md). Plain NumPy: they run once, after the loop."""

from __future__ import annotations

import numpy as np


def rmse_per_step(error: np.ndarray) -> np.ndarray:
    """``sqrt(mean_n error[n, k]^2)`` [m]; ``error`` (..., N, K) -> (..., K)."""
    error = np.asarray(error)
    return np.sqrt(np.mean(error**2, axis=-2))


def avg_tracking_error(error: np.ndarray) -> np.ndarray:
    """``mean_n mean_k error[n, k]`` [m] (Table 2's "tracking error"); (..., N, K) -> (...)."""
    return np.mean(np.asarray(error), axis=(-2, -1))


def per_trial_error(error: np.ndarray) -> np.ndarray:
    """Time-averaged error of each trial, ``mean_k error[n, k]``; (..., N, K) -> (..., N)."""
    return np.mean(np.asarray(error), axis=-1)


def mean_confidence_interval(samples: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and a normal-approximation two-sided ``level`` interval over the last axis.

    Returns ``(mean, low, high)``; with N = 200 trials the normal quantile is a
    fine stand-in for Student's t (they differ by under 1%).
    """
    from statistics import NormalDist

    x = np.asarray(samples, dtype=float).ravel()
    m = float(np.mean(x))
    if x.size < 2:
        return m, m, m
    z = NormalDist().inv_cdf(0.5 + level / 2)
    half = z * float(np.std(x, ddof=1)) / np.sqrt(x.size)
    return m, m - half, m + half


def position_nees(estimate, estimate_cov, truth):
    """Position NEES ``e^T P_pos^-1 e`` with ``e = estimate[:2] - truth[:2]`` and
    ``P_pos = estimate_cov[:2, :2]``; ``(..., 4), (..., 4, 4), (..., 4) -> (...)``.

    Written with arithmetic only (the closed-form 2x2 inverse of the symmetrised
    block), so the same function serves NumPy arrays after a run and JAX arrays
    inside a jitted reduction. A consistent filter gives a mean of about 2.
    """
    e0 = estimate[..., 0] - truth[..., 0]
    e1 = estimate[..., 1] - truth[..., 1]
    a = estimate_cov[..., 0, 0]
    d = estimate_cov[..., 1, 1]
    b = 0.5 * (estimate_cov[..., 0, 1] + estimate_cov[..., 1, 0])
    return (d * e0 * e0 - 2.0 * b * e0 * e1 + a * e1 * e1) / (a * d - b * b)
