"""Tracking metrics and the statistics behind every interval and band (docs/theory.md).

Plain NumPy and the standard library: they run once, after the loop, and load
neither matplotlib nor SciPy (the chi-square quantiles are computed in closed
form), so a study gets its numbers without the figures' libraries.

* Metrics: :func:`rmse_per_step`, :func:`avg_tracking_error`,
  :func:`per_trial_error`, :func:`position_nees`.
* Intervals and bands, all at the level :data:`CONFIDENCE` unless told otherwise:
  :func:`mean_confidence_interval` (normal approximation of a mean),
  :func:`rmse_confidence_band` (percentile bootstrap over trials),
  :func:`chi2_interval` and :func:`nees_band` (the chi-square interval of an
  N-trial NEES average), :func:`ellipse_axes` (the confidence ellipse of a 2x2
  covariance).
"""

from __future__ import annotations

import functools
import math
from statistics import NormalDist

import numpy as np

#: Level of every confidence interval and band of the package (two-sided).
CONFIDENCE = 0.95

#: Bootstrap resamples of :func:`rmse_confidence_band` and their seed (fixed, so a
#: band is the same every time it is computed from the same data).
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


def normal_quantile(confidence: float = CONFIDENCE) -> float:
    """The two-sided normal quantile ``z`` of ``confidence``: ``Phi^-1(1/2 + confidence/2)``
    (1.96 for 95%)."""
    return NormalDist().inv_cdf(0.5 + confidence / 2)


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


def mean_confidence_interval(
    samples: np.ndarray, level: float = CONFIDENCE
) -> tuple[float, float, float]:
    """Mean and a normal-approximation two-sided ``level`` interval over the last axis.

    Returns ``(mean, low, high)``; with N = 200 trials the normal quantile is a
    fine stand-in for Student's t (they differ by under 1%).
    """
    x = np.asarray(samples, dtype=float).ravel()
    m = float(np.mean(x))
    if x.size < 2:
        return m, m, m
    z = normal_quantile(level)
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


# --------------------------------------------------------------------------- bands


def rmse_confidence_band(
    error: np.ndarray,
    confidence: float = CONFIDENCE,
    *,
    method: str = "bootstrap",
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
):
    """RMSE per step and its confidence band.

    ``method="bootstrap"`` (the default, used by every figure): the percentile
    bootstrap over trials. Each of ``resamples`` resamples draws N trials with
    replacement (whole trials, so one resample is one multinomial count vector
    applied to every step) and computes the RMSE of each step; the band is the
    ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles of those
    RMSEs. It stays positive and follows the skew of heavy-tailed errors.

    ``method="normal"``: the normal approximation of the mean squared error,
    ``MSE +- z std(e^2) / sqrt(N)`` (the lower end clipped at 0), mapped through
    the square root.

    With one trial the band is the curve itself.

    Args:
      error: tracking errors, shape (N, K) [m].
      confidence: the level of the band.
      method: ``"bootstrap"`` or ``"normal"``.
      resamples: bootstrap resamples.
      seed: seed of the bootstrap's generator.

    Returns:
      ``(rmse, low, high)``, each (K,) [m].

    Raises:
      ValueError: for an unknown ``method``.
    """
    sq = np.asarray(error, dtype=float) ** 2
    mse = sq.mean(axis=0)
    n = sq.shape[0]
    rmse = np.sqrt(mse)
    if n < 2:
        return rmse, rmse.copy(), rmse.copy()
    if method == "normal":
        half = normal_quantile(confidence) * sq.std(axis=0, ddof=1) / math.sqrt(n)
        return rmse, np.sqrt(np.maximum(mse - half, 0.0)), np.sqrt(mse + half)
    if method != "bootstrap":
        raise ValueError(f"method must be 'bootstrap' or 'normal', got {method!r}")
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=int(resamples))  # (B, N)
    boot = np.sqrt(counts @ sq / n)  # (B, K)
    low, high = np.quantile(boot, [(1 - confidence) / 2, (1 + confidence) / 2], axis=0)
    return rmse, low, high


def _chi2_cdf_even(x: float, dof: int) -> float:
    """CDF of the chi-square distribution with an even number of degrees of
    freedom: ``1 - exp(-x/2) sum_{j < dof/2} (x/2)^j / j!`` (in log space)."""
    if x <= 0:
        return 0.0
    y = x / 2.0
    logs = [j * math.log(y) - y - math.lgamma(j + 1) for j in range(dof // 2)]
    top = max(logs)
    upper = math.exp(top) * sum(math.exp(v - top) for v in logs)
    return 1.0 - min(upper, 1.0)


@functools.lru_cache(maxsize=None)  # pure; a study asks for the same band per cell
def chi2_interval(dof: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The central ``confidence`` interval of a chi-square variable.

    Exact for an even ``dof`` (the closed-form CDF, inverted by bisection); the
    Wilson-Hilferty approximation for an odd one. No SciPy.

    Args:
      dof: degrees of freedom (>= 1).
      confidence: the level of the interval.

    Returns:
      ``(low, high)``.
    """
    lo_p, hi_p = (1 - confidence) / 2, (1 + confidence) / 2
    if dof % 2:

        def wh(p):
            z = NormalDist().inv_cdf(p)
            return dof * (1 - 2 / (9 * dof) + z * math.sqrt(2 / (9 * dof))) ** 3

        return max(wh(lo_p), 0.0), wh(hi_p)

    def quantile(p):
        a, b = 0.0, max(10.0, 4.0 * dof)
        while _chi2_cdf_even(b, dof) < p:
            b *= 2
        for _ in range(200):
            m = 0.5 * (a + b)
            if _chi2_cdf_even(m, dof) < p:
                a = m
            else:
                b = m
        return 0.5 * (a + b)

    return quantile(lo_p), quantile(hi_p)


def nees_band(trials: int, dof: int = 2, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The band of an average over ``trials`` independent NEES values of ``dof``
    degrees of freedom: ``chi2_interval(trials * dof) / trials``.

    Args:
      trials: number of trials averaged.
      dof: degrees of freedom of one NEES (2 for a position NEES).
      confidence: the level of the band.

    Returns:
      ``(low, high)``.
    """
    lo, hi = chi2_interval(trials * dof, confidence)
    return lo / trials, hi / trials


def ellipse_axes(cov2: np.ndarray, confidence: float = CONFIDENCE):
    """Full widths, heights and angles [deg] of the ``confidence`` ellipses of
    2x2 covariances (..., 2, 2) (the chi-square 2-dof quantile
    ``-2 ln(1 - confidence)`` in closed form).

    Args:
      cov2: covariances, shape (..., 2, 2).
      confidence: the probability inside the ellipse.

    Returns:
      ``(widths, heights, angles)``, each (...): the axes along the larger and the
      smaller eigenvector, and the larger one's angle from the x axis [deg].
    """
    scale = math.sqrt(-2.0 * math.log(1.0 - confidence))  # chi-square, 2 dof
    w, v = np.linalg.eigh(np.asarray(cov2))
    w = np.maximum(w, 0.0)
    widths = 2 * scale * np.sqrt(w[..., 1])
    heights = 2 * scale * np.sqrt(w[..., 0])
    angles = np.degrees(np.arctan2(v[..., 1, 1], v[..., 0, 1]))
    return widths, heights, angles
