"""Figures: the statistics behind the bands (:mod:`igtrack_jax.metrics`, re-exported
by :mod:`igtrack_jax.app.plots`), each figure function, and ``igtrack plot`` on a
small run.

The run directory is synthetic (a ``RunOutput`` of random, well-formed arrays
written by the run writer), so no closed loop is compiled here; the real
``igtrack run`` output is checked in ``test_results.py``. Oracles: the
closed-form chi-square quantiles of 2 dof, SciPy's quantiles when it is
installed, and a seeded Monte Carlo for the RMSE band's coverage.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import igtrack_jax as ig
from igtrack_jax import metrics
from igtrack_jax.app import cli, formats, plots
from igtrack_jax.engine import RunOutput

PNG = b"\x89PNG\r\n\x1a\n"
PDF = b"%PDF"
N, K = 6, 12


def _synthetic_run(out_dir, n=N, k=K, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(k) * 0.5
    truth = np.zeros((n, k, 4))
    truth[..., 0] = 15.0 * t
    truth[..., 2] = 15.0
    A = rng.normal(size=(n, k, 4, 4))
    cov = A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(4)
    est = truth + np.einsum("nkij,nkj->nki", np.linalg.cholesky(cov), rng.normal(size=(n, k, 4)))
    uav = np.zeros((n, k, 4))
    uav[..., 0], uav[..., 1], uav[..., 2] = 30.0 * t, 50.0, 30.0
    actions = np.stack([rng.uniform(-5, 5, (n, k)), rng.uniform(-0.7, 0.7, (n, k))], -1)
    meas = rng.uniform(50, 100, (n, k, 2))
    error = np.linalg.norm(est[..., :2] - truth[..., :2], axis=-1)
    traj = ig.Trajectory(truth, est, cov, uav, actions, meas, error, rng.uniform(1, 2, (n, k)))
    settings = dict(
        group="I",
        objective="ig",
        horizon=2,
        trials=n,
        steps=k,
        seed=0,
        params={k_: float(v) for k_, v in ig.group_params("I")._asdict().items()},
        planner=ig.PlannerConfig().to_dict(),
        filter="cmkf",
    )
    result = RunOutput(traj, 1.0, 0.1, n * k)
    out_dir.mkdir(parents=True, exist_ok=True)
    formats.write_files(formats.run_files(out_dir, result, settings, "test", wall_time_s=1.0))
    return traj


def _check(path, magic):
    data = path.read_bytes()
    assert data[: len(magic)] == magic, path
    return len(data)


def test_igtrack_plot_writes_png_and_pdf(tmp_path, capsys):
    _synthetic_run(tmp_path / "run")
    rc = cli.main(["plot", str(tmp_path / "run"), "--out", str(tmp_path / "fig"), "--trial", "2"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == "", err
    stems = ["rmse", "trajectory_trial2", "actions", "nees"]
    names = sorted(f"{s}.{e}" for s in stems for e in ("png", "pdf"))
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == names
    for s in stems:
        assert 5_000 < _check(tmp_path / "fig" / f"{s}.png", PNG) < 400_000
        _check(tmp_path / "fig" / f"{s}.pdf", PDF)
        assert f"{s}.png" in out


def test_igtrack_plot_defaults_to_the_run_dir_and_checks_its_input(tmp_path, capsys):
    _synthetic_run(tmp_path)
    assert cli.main(["plot", str(tmp_path), "--quiet"]) == 0
    assert (tmp_path / "nees.pdf").is_file() and (tmp_path / "trajectory_trial0.png").is_file()
    assert capsys.readouterr() == ("", "")
    for argv, field in (
        (["plot", str(tmp_path), "--trial", str(N)], "trial"),
        (["plot", str(tmp_path), "--trial", "x"], "trial"),
        (["plot", str(tmp_path / "missing")], "run_dir"),
    ):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"igtrack: error: {field}: "), err


def test_statistics_are_re_exported_by_plots():
    """The old names of the statistics in app/plots are the metrics module's objects."""
    for name in (
        "CONFIDENCE",
        "BOOTSTRAP_RESAMPLES",
        "BOOTSTRAP_SEED",
        "chi2_interval",
        "nees_band",
        "rmse_confidence_band",
    ):
        assert getattr(plots, name) is getattr(metrics, name), name


def test_metrics_load_neither_matplotlib_nor_scipy():
    """The statistics run without the figures' libraries (a fresh interpreter)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from igtrack_jax import metrics\n"
        "metrics.nees_band(200), metrics.chi2_interval(3)\n"
        "metrics.rmse_confidence_band([[1.0, 2.0], [3.0, 4.0]])\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('matplotlib', 'scipy') or m.startswith('igtrack_jax.app')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_chi2_interval_exact_for_2_dof_and_matches_scipy():
    lo, hi = metrics.chi2_interval(2, 0.95)
    assert lo == pytest.approx(-2 * math.log(0.975), rel=1e-12)
    assert hi == pytest.approx(-2 * math.log(0.025), rel=1e-12)
    stats = pytest.importorskip("scipy.stats")
    for dof in (4, 64, 400, 15, 101):  # even: exact; odd: Wilson-Hilferty
        ref = stats.chi2.ppf([0.025, 0.975], dof)
        np.testing.assert_allclose(
            metrics.chi2_interval(dof, 0.95), ref, rtol=1e-9 if dof % 2 == 0 else 1e-2
        )
    lo, hi = metrics.nees_band(200)
    np.testing.assert_allclose([lo, hi], stats.chi2.ppf([0.025, 0.975], 400) / 200, rtol=1e-9)


@pytest.mark.parametrize("method", ["bootstrap", "normal"])
def test_rmse_band_brackets_the_curve_and_covers(method):
    rng = np.random.default_rng(1)
    err = np.abs(rng.normal(size=(200, 5)))
    rmse, lo, hi = metrics.rmse_confidence_band(err, method=method)
    np.testing.assert_allclose(rmse, np.sqrt((err**2).mean(axis=0)))
    assert np.all(lo < rmse) and np.all(rmse < hi) and np.all(lo > 0)
    # coverage of the true RMSE (1 for |N(0, 1)|) over 300 experiments of 100 steps
    r, lo, hi = metrics.rmse_confidence_band(
        np.abs(rng.normal(size=(200, 300))), method=method, resamples=500
    )
    assert 0.90 < np.mean((lo <= 1) & (1 <= hi)) < 0.99
    again = metrics.rmse_confidence_band(err, method=method)
    np.testing.assert_array_equal(again[1], metrics.rmse_confidence_band(err, method=method)[1])
    r, lo1, hi1 = metrics.rmse_confidence_band(err[:1])
    np.testing.assert_array_equal(lo1, r)


def test_figures_have_lettered_panels_and_engineering_times(tmp_path):
    rng = np.random.default_rng(2)
    horizons = list(range(1, 6))
    avg = np.array([30.0, 2.1, 2.0, 1.9, 1.8])
    fig = plots.sweep_figure(
        horizons=horizons,
        rmse=rng.uniform(1, 3, (5, 8)),
        avg_error=avg,
        avg_error_low=avg - 0.1,
        avg_error_high=avg + 0.1,
        decision_time_s=np.array([4e-6, 5e-5, 7e-5, 6e-5, 1e-4]),
        dt=0.5,
        title="t",
    )
    ax_r, ax_e, ax_t = fig.axes[:3]
    assert [a.get_title(loc="left").split("}")[0][-3:] for a in (ax_r, ax_e, ax_t)] == [
        "(a)",
        "(b)",
        "(c)",
    ]
    assert ax_e.get_ylim()[1] < 5  # scaled to H >= 2, H = 1 written apart
    legend = [t.get_text() for t in ax_e.get_legend().get_texts()]
    assert "H = 1 (degenerate): 30 m, off scale" in legend, legend
    assert ax_r.get_lines()[0].get_linestyle() == "--"  # H = 1 dashed
    assert type(ax_t.yaxis.get_major_formatter()).__name__ == "EngFormatter"
    paths = plots.save_figure(fig, tmp_path / "sweep.png")
    assert [p.name for p in paths] == ["sweep.png", "sweep.pdf"]
    _check(paths[0], PNG), _check(paths[1], PDF)
    times = {
        g: {o: {"amortised": 1e-4, "latency": 1e-3, "paper": 0.1} for o in ("ig", "kf")}
        for g in ("I", "II")
    }
    ax = plots.decision_time_figure(times).axes[0]
    assert type(ax.yaxis.get_major_formatter()).__name__ == "EngFormatter"


def test_trajectory_figure_shares_axes_and_draws_ellipses(tmp_path):
    traj = _synthetic_run(tmp_path)
    path = {
        k: np.asarray(getattr(traj, k))[0] for k in ("uav", "truth", "estimate", "estimate_cov")
    }
    fig = plots.trajectory_figure({"ig": path, "kf": path}, title="t", ellipses_every=3)
    a, b = fig.axes[:2]
    assert a.get_shared_x_axes().joined(a, b) and a.get_shared_y_axes().joined(a, b)
    assert len(a.patches) == len(range(0, K, 3))  # one ellipse every 3 steps
    assert len(a.texts) >= 2  # direction arrows (annotations)
    empty = plots.trajectory_figure({"ig": path}, title="t")
    assert not empty.axes[0].patches
