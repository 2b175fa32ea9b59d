"""The research outputs of a grid sweep (``sweep_paired.csv``, ``sweep.md``, the
divergence warning) and the error interval of ``igtrack run``'s ``summary.json``.

Oracles:
* the paired differences of ``sweep_paired.csv`` are recomputed with NumPy from the
  per-trial errors of ``sweep.npz`` (mean and normal 95% interval of ``e_a - e_b``,
  z = 1.959963984540054), 1e-12;
* synthetic sweeps with known per-trial errors and NEES: the sign of a clear
  difference, a tie, the divergence threshold (strictly above 1e3, or not finite);
* ``summary.json``'s interval is :func:`igtrack_jax.metrics.mean_confidence_interval`
  of the per-trial time averages.

One sweep: 2 grid points x 2 objectives x 2 filters x 3 trials x 3 steps, H = 2. Over
3 steps both objectives fly the same saturated actions (their pair is an exact tie,
difference 0); the two filters' estimates differ from the first step.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from igtrack_jax import metrics
from igtrack_jax.app import cli, formats, grid_sweep
from igtrack_jax.grid import ChunkedRun, SweepResult, make_grid

TRIALS, STEPS, H = 3, 3, 2
SIGMAS = (1e-4, 8e-4)
OBJECTIVES, FILTERS = ("ig", "kf"), ("cmkf", "ekf")
RUNS = [(o, f) for o in OBJECTIVES for f in FILTERS]  # the sweep's order
Z95 = 1.959963984540054  # Phi^-1(0.975)


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    """The sweep's files (metrics only: the per-trial arrays are what the pairs need)."""
    out_dir = tmp_path_factory.mktemp("sweep")
    grid = make_grid({"sigma_r": list(SIGMAS)}, groups=["I"], horizons=[H])
    grid_sweep.grid_sweep(
        out_dir,
        grid,
        objectives=OBJECTIVES,
        filters=FILTERS,
        trials=TRIALS,
        steps=STEPS,
        seed=0,
        metrics_only=True,
        quiet=True,
    )
    return out_dir


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_writes_the_new_files(sweep_dir):
    doc = json.loads((sweep_dir / "sweep.json").read_text())
    assert sorted(p.name for p in sweep_dir.iterdir()) == sorted(doc["files"])
    assert {"sweep_paired.csv", "sweep.md"} <= set(doc["files"])
    assert doc["diverged_nees"] == grid_sweep.DIVERGED_NEES == 1e3
    table = read_csv(sweep_dir / "sweep.csv")
    assert len(table) == len(RUNS) * len(SIGMAS) and "warning" in table[0]
    assert [r["warning"] for r in doc["rows"]] == [t["warning"] for t in table]


def better_label(a, b, mean, low, high):
    """The rule of the ``better`` column, written out."""
    if low <= 0 <= high:
        return "tie"
    win = a if mean < 0 else b
    if a[1] == b[1]:
        return win[0]
    if a[0] == b[0]:
        return win[1]
    return f"{win[0]}/{win[1]}"


def test_paired_difference_equals_numpy(sweep_dir):
    paired = read_csv(sweep_dir / "sweep_paired.csv")
    pairs = list(itertools.combinations(RUNS, 2))
    assert len(paired) == len(SIGMAS) * len(pairs)  # every pair of runs at every point
    with np.load(sweep_dir / "sweep.npz") as z:
        obj, fil, sig = z["coord_objective"], z["coord_filter"], z["coord_sigma_r"]
        e = z["trial_mean_error_m"]
    assert e.shape == (len(RUNS) * len(SIGMAS), TRIALS)
    expected_rows = [(s, a, b) for s in SIGMAS for a, b in pairs]
    nonzero = 0
    for row, (s, a, b) in zip(paired, expected_rows, strict=True):
        assert float(row["sigma_r"]) == s and row["group"] == "I" and int(row["horizon"]) == H
        assert (row["objective_a"], row["filter_a"]) == a
        assert (row["objective_b"], row["filter_b"]) == b
        ea = e[(obj == a[0]) & (fil == a[1]) & (sig == s)]
        eb = e[(obj == b[0]) & (fil == b[1]) & (sig == s)]
        assert ea.shape == eb.shape == (1, TRIALS)
        d = ea[0] - eb[0]
        half = Z95 * d.std(ddof=1) / math.sqrt(d.size)
        got = [float(row[k]) for k in ("mean_diff_m", "ci95_low_m", "ci95_high_m")]
        np.testing.assert_allclose(
            got, [d.mean(), d.mean() - half, d.mean() + half], rtol=1e-12, atol=1e-15
        )
        assert int(row["trials"]) == TRIALS
        assert row["better"] == better_label(a, b, *got)
        nonzero += bool(np.any(d != 0))
    assert nonzero >= len(SIGMAS) * 4  # the cross-filter pairs differ
    doc = json.loads((sweep_dir / "sweep.json").read_text())
    assert [p["mean_diff_m"] for p in doc["paired"]] == [float(r["mean_diff_m"]) for r in paired]


def test_intervals_contain_the_mean(sweep_dir):
    strict = 0
    for r in read_csv(sweep_dir / "sweep_paired.csv"):
        low, mean, high = (float(r[k]) for k in ("ci95_low_m", "mean_diff_m", "ci95_high_m"))
        assert low <= mean <= high
        strict += low < mean < high
    assert strict > 0
    for r in read_csv(sweep_dir / "sweep.csv"):
        assert float(r["ci95_low_m"]) < float(r["mean_error_m"]) < float(r["ci95_high_m"])


def test_sweep_md_ranks_the_points(sweep_dir):
    md = (sweep_dir / "sweep.md").read_text()
    doc = json.loads((sweep_dir / "sweep.json").read_text())
    rank_rows = [ln for ln in md.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert [int(ln.split("|")[1]) for ln in rank_rows] == list(range(1, 9))
    errors = [float(ln.split("|")[7].split()[0]) for ln in rank_rows]
    assert errors == sorted(errors)
    best = min(doc["rows"], key=lambda r: r["mean_error_m"])
    assert [c.strip() for c in rank_rows[0].split("|")[2:4]] == [best["objective"], best["filter"]]
    assert "## Paired differences" in md
    assert md.count("| ig/cmkf | kf/cmkf |") == len(SIGMAS)
    assert md.count("| ig/cmkf | ig/ekf |") == len(SIGMAS)


def test_run_summary_interval_matches_metrics():
    error = np.random.default_rng(1).gamma(2.0, 1.5, size=(7, 5))
    result = SimpleNamespace(
        trajectory=SimpleNamespace(error=error), decision_time_s=1e-4, compile_time_s=1.0
    )
    summary = formats.run_summary(result, {"objective": "kf"}, "0", wall_time_s=2.0)
    mean, low, high = metrics.mean_confidence_interval(metrics.per_trial_error(error))
    assert summary["avg_tracking_error_m"] == float(error.mean())  # the existing key, unchanged
    assert summary["avg_tracking_error_ci95_low_m"] == low
    assert summary["avg_tracking_error_ci95_high_m"] == high
    assert summary["confidence"] == metrics.CONFIDENCE == 0.95
    assert low < summary["avg_tracking_error_m"] < high
    half = Z95 * error.mean(axis=1).std(ddof=1) / math.sqrt(7)
    assert high - low == pytest.approx(2 * half, rel=1e-12)
    json.loads(formats.json_dumps(summary))  # strict JSON


def test_metrics_only_summary_interval(tmp_path):
    tme = np.array([1.0, 2.0, 4.0, 3.0])
    res = ChunkedRun(
        trajectory=None,
        trial_mean_error_m=tme,
        trial_final_error_m=tme,
        trial_mean_nees=np.full(4, 2.0),
        rmse_per_step_m=np.ones(3),
        nees_per_step=np.full(3, 2.0),
        compile_time_s=1.0,
        run_time_s=1.0,
        decisions=12,
        compiled_now=True,
        chunk={},
    )
    files = grid_sweep.metrics_run_files(tmp_path, res, {}, "0", wall_time_s=1.0)
    summary = json.loads(files[tmp_path / "summary.json"])
    _, low, high = metrics.mean_confidence_interval(tme)
    assert (
        summary["avg_tracking_error_ci95_low_m"],
        summary["avg_tracking_error_ci95_high_m"],
    ) == (
        low,
        high,
    )
    assert summary["avg_tracking_error_m"] == 2.5


# --------------------------------------------------------------------------- synthetic sweeps


def synthetic(trial_error, nees):
    """A sweep of 2 grid points (sigma_r) x objectives ig, kf, from per-trial errors
    (4, N) and mean NEES (4,), points ordered as run_sweep orders them."""
    trial_error = np.asarray(trial_error, dtype=float)
    coords = tuple(
        {"objective": o, "filter": "cmkf", "group": "I", "sigma_r": s, "horizon": H}
        for o in ("ig", "kf")
        for s in SIGMAS
    )
    ci = np.array([metrics.mean_confidence_interval(x) for x in trial_error])
    p, n = trial_error.shape
    return SweepResult(
        names=("objective", "filter", "group", "sigma_r", "horizon"),
        coords=coords,
        mean_error_m=ci[:, 0],
        ci95_low_m=ci[:, 1],
        ci95_high_m=ci[:, 2],
        final_rmse_m=trial_error.mean(axis=1),
        mean_nees=np.asarray(nees, dtype=float),
        decision_time_s=np.full(p, 1e-4),
        rmse_per_step_m=np.ones((p, 2)),
        nees_per_step=np.ones((p, 2)),
        trial_mean_error_m=trial_error,
        trial_final_error_m=trial_error,
        trial_mean_nees=np.ones((p, n)),
        trajectory=None,
        calls=(),
        settings=dict(trials=n, steps=2, seed=0, confidence=0.95),
    )


ERRORS = [
    [1.0, 2.0, 3.0],  # ig, sigma_r 1e-4: 1 m below kf in every trial
    [5.0, 1.0, 3.0],  # ig, sigma_r 8e-4
    [2.0, 3.0, 4.0],  # kf, sigma_r 1e-4
    [4.0, 2.0, 3.5],  # kf, sigma_r 8e-4: differences +1, -1, -0.5 (a tie)
]


def test_paired_better_and_tie_synthetic():
    paired = grid_sweep.paired_differences(synthetic(ERRORS, [2.0] * 4))
    assert [p["sigma_r"] for p in paired] == list(SIGMAS)
    first, second = paired
    assert first["mean_diff_m"] == pytest.approx(-1.0, abs=1e-12)
    assert first["ci95_low_m"] == first["ci95_high_m"] == pytest.approx(-1.0, abs=1e-12)
    assert first["better"] == "ig"
    assert second["mean_diff_m"] == pytest.approx(-1.0 / 6.0, abs=1e-12)
    assert second["better"] == "tie"
    swapped = grid_sweep.paired_differences(
        synthetic([ERRORS[2], ERRORS[1], ERRORS[0], ERRORS[3]], [2.0] * 4)
    )
    assert swapped[0]["better"] == "kf" and swapped[0]["mean_diff_m"] == pytest.approx(1.0)


def test_diverged_flag_fires_synthetic():
    nees = [2.0, 9.9e10, 1e3, np.inf]  # 1e3 itself is not above the threshold
    res = synthetic(ERRORS, nees)
    assert grid_sweep.diverged(nees).tolist() == [False, True, False, True]
    rows = grid_sweep.sweep_rows(res)
    assert [bool(r["warning"]) for r in rows] == [False, True, False, True]
    assert rows[1]["warning"] == "filter diverged (mean NEES 9.9e+10 > 1000)"
    line = grid_sweep.divergence_line(rows, res.names)
    assert line.startswith("warning: the filter diverged") and "at 2 of 4 points" in line
    assert "objective=ig, filter=cmkf, group=I, sigma_r=0.0008, horizon=2" in line
    assert "\n" not in line
    md = grid_sweep.sweep_markdown(res, rows, grid_sweep.paired_differences(res))
    assert md.count("filter diverged") == 2
    text = grid_sweep._csv_text(rows)
    assert text.splitlines()[0].endswith(",warning")
    healthy = grid_sweep.sweep_rows(synthetic(ERRORS, [2.0, 150.0, 3.0, 999.0]))
    assert grid_sweep.divergence_line(healthy, res.names) is None


def test_command_prints_one_warning_line(tmp_path, capsys, monkeypatch):
    """``igtrack sweep --grid``: the rows, then one line naming the diverged points (the
    sweep itself replaced by a synthetic result)."""
    res = synthetic(ERRORS, [2.0, 9.9e10, 3.0, 4.0])
    monkeypatch.setattr(grid_sweep, "grid_sweep", lambda *a, **k: res)
    rc = cli.main(["sweep", "--grid", "sigma_r=1e-4,8e-4", "--out", str(tmp_path / "g")])
    out = capsys.readouterr().out
    assert rc == 0
    warnings = [ln for ln in out.splitlines() if ln.startswith("warning:")]
    assert warnings == [grid_sweep.divergence_line(grid_sweep.sweep_rows(res), res.names)]
    assert "at 1 of 4 points: objective=ig, filter=cmkf, group=I, sigma_r=0.0008" in warnings[0]
    monkeypatch.setattr(grid_sweep, "grid_sweep", lambda *a, **k: synthetic(ERRORS, [2.0] * 4))
    rc = cli.main(["sweep", "--grid", "sigma_r=1e-4,8e-4", "--out", str(tmp_path / "h")])
    assert rc == 0 and "warning" not in capsys.readouterr().out
