"""The grid API (igtrack_jax.grid) and ``igtrack sweep --grid``.

Oracles:
* a grid sweep equals separate :func:`igtrack_jax.run` calls at each grid point with
  the same trial keys (every array, 1e-9, float64);
* chunked, metrics-only summaries equal those of the unchunked full run, and those
  recomputed with NumPy from its arrays (1e-9);
* only the swept leaves carry the grid axis; the knobs do what their docstrings say;
* every bad grid spec exits 2 with one line naming the field and leaves no files.

Sizes are tiny (4 trials x 5 steps, H = 2) and shared, so that the closed loop
compiles three times in the file: the grid, the separate runs, the chunked grid (the
command-line sweep reuses the grid's executable).
"""

from __future__ import annotations

import csv
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import igtrack_jax as ig
from igtrack_jax import grid as grid_mod
from igtrack_jax.app import cli

TRIALS, STEPS, H = 4, 5, 2
FIELDS = {"sigma_r": [1e-4, 8e-4], "p0_scale": [1.0, 2.0]}
ARRAYS = (
    "truth",
    "estimate",
    "estimate_cov",
    "uav",
    "actions",
    "measurements",
    "error",
    "plan_value",
)


@pytest.fixture(scope="module")
def grid():
    return ig.make_grid(FIELDS, groups=["I"], horizons=[H])


@pytest.fixture(scope="module")
def swept(grid):
    return ig.run_sweep(grid, objectives=["ig"], trials=TRIALS, steps=STEPS, seed=0)


def test_grid_coordinates_product_order(grid):
    assert grid.names == ("group", "sigma_r", "p0_scale", "horizon")
    assert [(c["sigma_r"], c["p0_scale"]) for c in grid.coords] == [
        (1e-4, 1.0),
        (1e-4, 2.0),
        (8e-4, 1.0),
        (8e-4, 2.0),
    ]
    assert all(c["group"] == "I" and c["horizon"] == H for c in grid.coords)


def test_only_swept_leaves_are_batched(grid):
    sc_axes, p_axes = grid_mod._varying(grid.scenarios), grid_mod._varying(grid.params)
    assert [n for n, a in zip(ig.Scenario._fields, sc_axes) if a == 0] == ["P0"]
    assert [n for n, a in zip(ig.Params._fields, p_axes) if a == 0] == ["sigma_r"]


@pytest.mark.slow
def test_grid_equals_separate_runs(grid, swept):
    assert [c["objective"] for c in swept.coords] == ["ig"] * 4
    cfg = ig.Config(objective="ig", max_horizon=H, trials=TRIALS, steps=STEPS)
    for i, c in enumerate(grid.coords):
        sc = ig.apply_knobs(ig.group_scenario("I"), {"p0_scale": c["p0_scale"]})
        one = ig.run(sc, ig.group_params("I", sigma_r=c["sigma_r"]), cfg, seed=0)
        for name in ARRAYS:
            np.testing.assert_allclose(
                getattr(swept.trajectory, name)[i],
                getattr(one.trajectory, name),
                rtol=0,
                atol=1e-9,
                err_msg=f"point {i} {name}",
            )
        per_trial = ig.per_trial_error(one.trajectory.error)
        mean, lo, hi = ig.mean_confidence_interval(per_trial)
        assert math.isclose(swept.mean_error_m[i], mean, abs_tol=1e-9)
        assert math.isclose(swept.ci95_low_m[i], lo, abs_tol=1e-9)
        assert math.isclose(swept.ci95_high_m[i], hi, abs_tol=1e-9)
        assert math.isclose(
            swept.final_rmse_m[i], ig.rmse_per_step(one.trajectory.error)[-1], abs_tol=1e-9
        )
        t = one.trajectory
        nees = ig.position_nees(t.estimate, t.estimate_cov, t.truth)
        e = t.estimate[..., :2] - t.truth[..., :2]
        direct = np.einsum("nki,nkij,nkj->nk", e, np.linalg.inv(t.estimate_cov[..., :2, :2]), e)
        np.testing.assert_allclose(nees, direct, rtol=1e-9)
        assert math.isclose(swept.mean_nees[i], nees.mean(), rel_tol=1e-9)
    assert swept.decision_time_s.shape == (4,) and np.all(swept.decision_time_s > 0)


@pytest.mark.slow
def test_chunked_metrics_only_equals_unchunked(grid, swept):
    chunked = ig.run_sweep(
        grid, objectives=["ig"], trials=TRIALS, steps=STEPS, seed=0, chunk_size=3, metrics_only=True
    )
    assert chunked.trajectory is None
    assert chunked.calls[0]["calls"] == 8 and chunked.calls[0]["trials_per_chunk"] == 2
    for name in (
        "trial_mean_error_m",
        "trial_final_error_m",
        "trial_mean_nees",
        "rmse_per_step_m",
        "nees_per_step",
        "mean_error_m",
        "final_rmse_m",
        "mean_nees",
        "ci95_low_m",
        "ci95_high_m",
    ):
        np.testing.assert_allclose(
            getattr(chunked, name), getattr(swept, name), rtol=0, atol=1e-9, err_msg=name
        )
    t = swept.trajectory
    np.testing.assert_allclose(swept.trial_final_error_m, t.error[..., -1], atol=1e-12)
    np.testing.assert_allclose(swept.rmse_per_step_m, ig.rmse_per_step(t.error), atol=1e-12)


def test_default_chunk_sizes():
    assert grid_mod.default_chunk_size(100) == 9868
    assert grid_mod.default_chunk_size(100, metrics_only=True) == grid_mod.METRICS_CHUNK_MAX
    assert grid_mod.default_chunk_size(10**9) == 1


def test_chunk_shapes_are_balanced():
    assert grid_mod._chunk_shape(1, 200_000, 98_689) == (66_667, 1)
    assert grid_mod._chunk_shape(12, 200, 1000) == (200, 4)
    assert grid_mod._chunk_shape(5, 4, 8) == (4, 2)
    assert grid_mod._chunk_shape(3, 10, 1) == (1, 1)


# --------------------------------------------------------------------------- knobs


def test_scenario_knobs():
    circ = ig.group_scenario("III")
    s = ig.apply_knobs(circ, {"target_speed": 10.0})
    R = float(jnp.linalg.norm(s.target0[:2] - s.center))
    assert math.isclose(abs(float(s.omega)) * R, 10.0, rel_tol=1e-12)
    assert math.isclose(float(jnp.linalg.norm(s.target0[2:])), 10.0, rel_tol=1e-12)
    cw = ig.apply_knobs(circ, {"circle_direction": -1.0})
    assert float(cw.omega) == -float(circ.omega)
    np.testing.assert_allclose(cw.target0[2:], -circ.target0[2:], atol=1e-12)
    lin = ig.apply_knobs(
        ig.group_scenario("I"),
        {"target_speed": 20.0, "circle_direction": -1.0, "uav_heading": 0.5, "uav_speed": 28.0},
    )
    np.testing.assert_allclose(lin.target0, [0.0, 0.0, 20.0, 0.0])
    np.testing.assert_allclose(lin.uav0[2:], [28.0, 0.5])
    P = ig.apply_knobs(ig.group_scenario("I"), {"p0_scale": 2.0, "p0_pos": 9.0, "p0_vel": 4.0}).P0
    base = 2.0 * np.asarray(ig.group_scenario("I").P0)
    np.testing.assert_allclose(np.diag(P), [9.0, 9.0, 4.0, 4.0])
    np.testing.assert_allclose(np.asarray(P)[:2, 2:], base[:2, 2:])


# --------------------------------------------------------------------------- bad specs


@pytest.mark.parametrize(
    "fields, field",
    [
        ({"nope": [1.0]}, "nope"),
        ({"sigma_r": []}, "sigma_r"),
        ({"sigma_r": [1e-4, -1e-4]}, "sigma_r"),
        ({"bank_max": [2.0]}, "bank_max"),
        ({"altitude": ["high"]}, "altitude"),
        ({"p0_pos": [0.0]}, "p0_pos"),
        ({"circle_direction": [0.5]}, "circle_direction"),
        ([("sigma_r", [1e-4]), ("sigma_r", [2e-4])], "sigma_r"),
    ],
)
def test_bad_grid_spec_api(fields, field):
    with pytest.raises(ig.ValidationError) as e:
        ig.make_grid(fields)
    assert e.value.field == field


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--grid", "nope=1,2"], "nope"),
        (["--grid", "sigma_r="], "sigma_r"),
        (["--grid", "sigma_r=1e-4,-1"], "sigma_r"),
        (["--grid", "altitude=0"], "altitude"),
        (["--grid", "sigma_r=1e-4", "--grid", "sigma_r=2e-4"], "sigma_r"),
        (["--grid", "altitude=100,abc"], "altitude"),
        (["--grid", "sigma_r=1e-4,1e-4"], "sigma_r"),
        (["--grid", "v_min=30,40"], "v_min"),
        (["--grid", "uav_speed=-3"], "uav_speed"),
        (["--grid", "=1"], "grid"),
        (["--grid", "altitude=100", "--objectives", "ig,mi"], "objectives"),
        (["--grid", "altitude=100", "--horizons", "0"], "horizons"),
        (["--grid", "altitude=100", "--chunk-size", "0"], "chunk_size"),
        (["--grid", "altitude=100", "--devices", "9"], "devices"),
    ],
)
def test_bad_grid_spec_cli(tmp_path, capsys, argv, field):
    out_dir = tmp_path / "out"
    rc = cli.main(["sweep", *argv, "--trials", "2", "--steps", "2", "--out", str(out_dir)])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"igtrack: error: {field}: "), err
    assert not out_dir.exists()


# --------------------------------------------------------------------------- the command


@pytest.mark.slow
def test_cli_grid_sweep_files(tmp_path, capsys, swept):
    out_dir = tmp_path / "g"
    rc = cli.main(
        [
            "sweep",
            "--grid",
            "sigma_r=1e-4,8e-4",
            "--grid",
            "p0_scale=1,2",
            "--groups",
            "I",
            "--objectives",
            "ig",
            "--horizons",
            str(H),
            "--trials",
            str(TRIALS),
            "--steps",
            str(STEPS),
            "--out",
            str(out_dir),
        ]
    )
    capsys.readouterr()
    assert rc == 0
    assert sorted(p.name for p in out_dir.iterdir()) == [
        "sweep.csv",
        "sweep.json",
        "sweep.md",
        "sweep.npz",
        "sweep.pdf",
        "sweep.png",
        "sweep_paired.csv",
    ]
    doc = json.loads((out_dir / "sweep.json").read_text())
    assert doc["names"] == ["objective", "filter", "group", "sigma_r", "p0_scale", "horizon"]
    rows = doc["rows"]
    assert len(rows) == 4
    for r, expected in zip(rows, swept.rows()):
        for k, v in expected.items():
            if k == "decision_time_s":
                continue
            assert r[k] == pytest.approx(v, abs=1e-9) if isinstance(v, float) else r[k] == v
    with open(out_dir / "sweep.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [float(t["mean_error_m"]) for t in table] == pytest.approx(
        [r["mean_error_m"] for r in rows], abs=1e-12
    )
    assert [t["group"] for t in table] == ["I"] * 4
    with np.load(out_dir / "sweep.npz") as z:
        np.testing.assert_allclose(z["coord_sigma_r"], [1e-4, 1e-4, 8e-4, 8e-4])
        assert z["error"].shape == (4, TRIALS, STEPS)
        np.testing.assert_allclose(z["error"], swept.trajectory.error, atol=1e-9)
    assert (out_dir / "sweep.png").read_bytes()[:4] == b"\x89PNG"
