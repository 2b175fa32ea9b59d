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
