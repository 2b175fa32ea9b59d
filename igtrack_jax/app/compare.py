"""The comparison statistic of our Table 2 against the paper's (NumPy only).

The paper's Table 2 gives ten rows per (group, objective) cell. Their spread is
three to ten times that of a 20-trial mean of ours, so the rows behave like
single trials, or means of a few: we read each paper cell as a sample mean
with a standard error from its rows,

    paper_mean = mean(rows),   paper_se = std(rows, ddof=1) / sqrt(len(rows)),

an assumption about what the rows are (independent repetitions of the same
experiment), stated wherever the statistic is shown. Our cell is the mean of
the per-trial time-averaged errors with ``se = std(per_trial, ddof=1) / sqrt(N)``.
A cell *matches* when the two means differ by at most two combined standard
errors, ``|ours - paper| <= 2 sqrt(se_ours^2 + se_paper^2)`` (about a 95%
two-sided test of equal means under normal approximations). The old min-max
comparison (is our mean inside the paper's range?) overstates agreement: a
range of ten single-trial-like rows is wide.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

#: How many combined standard errors a matched cell may differ by.
MATCH_SE = 2.0


def mean_se(samples: Sequence[float]) -> dict[str, float]:
    """Mean, sample standard deviation (ddof 1), standard error and count.

    Args:
      samples: a 1-D sequence of at least one number.

    Returns:
      ``{"mean", "sd", "se", "n"}``; ``sd = se = 0`` for one sample.
    """
    x = np.asarray(samples, dtype=float).ravel()
    n = int(x.size)
    sd = float(np.std(x, ddof=1)) if n > 1 else 0.0
    return {"mean": float(np.mean(x)), "sd": sd, "se": sd / math.sqrt(n), "n": n}


def compare_cell(ours_per_trial: Sequence[float], paper_rows: Sequence[float]) -> dict[str, Any]:
    """Our cell against the paper's: means, standard errors, the two-SE flag.

    Args:
      ours_per_trial: our per-trial time-averaged errors (N,) [m].
      paper_rows: the paper's rows of the same cell (10,) [m].

    Returns:
      ``{"ours": mean_se, "paper": mean_se, "difference", "combined_se", "z",
      "matched"}``: ``difference = ours - paper`` [m], ``z = difference /
      combined_se``, ``matched = |difference| <= MATCH_SE * combined_se``.
    """
    ours, paper = mean_se(ours_per_trial), mean_se(paper_rows)
    diff = ours["mean"] - paper["mean"]
    comb = math.hypot(ours["se"], paper["se"])
    z = diff / comb if comb > 0 else (0.0 if diff == 0 else math.copysign(math.inf, diff))
    return {
        "ours": ours,
        "paper": paper,
        "difference": diff,
        "combined_se": comb,
        "z": z,
        "matched": bool(abs(diff) <= MATCH_SE * comb),
    }


def count_matched(comparisons) -> dict[str, int]:
    """``{"matched": k, "cells": n}`` over an iterable of :func:`compare_cell` results."""
    comps = list(comparisons)
    return {"matched": sum(c["matched"] for c in comps), "cells": len(comps)}
