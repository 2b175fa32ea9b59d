"""End-to-end tests of the paper-reproduction studies on tiny sizes.

``table2`` costs eight closed-loop compilations, so it runs once (a module
fixture) and every check reads its outputs; the CLI runs reuse the cached
executables. Oracles: the packaged Table 2 read independently of the module
(plain file path), NumPy recomputation of the metrics from the saved error
arrays, and separate ``engine.run`` calls for the batched horizon sweep.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import igtrack_jax
from igtrack_jax import engine, scenarios
from igtrack_jax.app import common as study_common
from igtrack_jax.app import sweep as sweep_study
from igtrack_jax.app import table2 as table2_study
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.params import Config

TRIALS, STEPS, SEED = 4, 10, 0
SWEEP_HORIZONS = [1, 3]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
Z95 = 1.959963984540054  # standard normal 97.5% quantile

TABLE2_FILES = ["table2.json", "table2.md", "table2_errors.npz"] + [
    f"{stem}.{ext}"
    for stem in (
        "trajectories_rectilinear",
        "trajectories_circular",
        "rmse_per_step",
        "decision_time",
    )
    for ext in ("png", "pdf")
]


def _paper_rows():
    path = Path(igtrack_jax.__file__).parent / "data" / "table2.json"
    return json.loads(path.read_text())["groups"]


def _check_png(path: Path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path
    assert 5_000 < len(data) < 400_000, (path, len(data))
    assert path.with_suffix(".pdf").read_bytes()[:4] == b"%PDF", path


def _ci_oracle(error: np.ndarray):
    per_trial = error.mean(axis=-1)
    m = per_trial.mean()
    half = Z95 * per_trial.std(ddof=1) / np.sqrt(per_trial.size)
    return m, m - half, m + half


@pytest.fixture(scope="module")
def table2_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table2") / "nested" / "out"  # created by table2
    result = table2_study.table2(out, trials=TRIALS, steps=STEPS, seed=SEED, quiet=True)
    return out, result


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    result = sweep_study.sweep(
        out, horizons=SWEEP_HORIZONS, trials=TRIALS, steps=STEPS, seed=SEED, quiet=True
    )
    return out, result


# --------------------------------------------------------------------------- table2


@pytest.mark.slow
def test_table2_files_and_json(table2_run):
    out, result = table2_run
    for name in TABLE2_FILES:
        assert (out / name).is_file(), name
    on_disk = json.loads((out / "table2.json").read_text())
    # the returned dict is the one written (up to JSON's float round trip: exact)
    assert on_disk == json.loads(json.dumps(result))
    assert set(on_disk) >= {"settings", "machine", "cells", "ratios", "files", "version"}
    s = on_disk["settings"]
    assert (s["trials"], s["steps"], s["seed"], s["horizon"]) == (TRIALS, STEPS, SEED, 6)
    assert s["dtype"] == "float64"
    assert set(on_disk["machine"]) >= {"platform", "cpu_count", "jax_version", "device"}
    assert sorted(on_disk["cells"]) == ["I", "II", "III", "IV"]
    for g, row in on_disk["cells"].items():
        assert sorted(row) == sorted(study_common.PAPER_OBJECTIVES)
        for o, c in row.items():
            assert len(c["rmse_per_step_m"]) == STEPS
            assert c["decisions"] == TRIALS * STEPS
            assert c["decision_time_s"] > 0
            lat = c["single_decision_latency_s"]
            assert lat["calls"] == study_common.LATENCY_CALLS
            assert 0 < lat["min_s"] <= lat["median_s"] <= lat["max_s"]
            assert c["compile_time_s"] >= 0
            e = c["avg_tracking_error_m"]
            assert e["ci95_low"] <= e["mean"] <= e["ci95_high"]
    # the first cell of each objective compiles; later groups reuse its executable
    assert on_disk["cells"]["I"]["ig"]["compile_time_s"] >= 0


@pytest.mark.slow
def test_table2_paper_figures_match_packaged_rows(table2_run):
    _, result = table2_run
    paper = _paper_rows()
    for g, row in result["cells"].items():
        for o, c in row.items():
            for key in ("avg_tracking_error_m", "decision_time_s"):
                rows = np.asarray(paper[g][key][o], dtype=float)
                assert rows.size == 10
                got = c["paper"][key]
                np.testing.assert_allclose(got["mean"], rows.mean(), rtol=1e-12)
                assert got["min"] == rows.min() and got["max"] == rows.max()
            # the comparison statistic: the paper's mean +- se of its rows
            cmp = c["paper_comparison"]
            rows = np.asarray(paper[g]["avg_tracking_error_m"][o], dtype=float)
            np.testing.assert_allclose(
                cmp["paper"]["se"], rows.std(ddof=1) / np.sqrt(10), rtol=1e-12
            )
            np.testing.assert_allclose(
                cmp["ours"]["mean"], c["avg_tracking_error_m"]["mean"], rtol=1e-12
            )
            assert cmp["matched"] == (abs(cmp["difference"]) <= 2 * cmp["combined_se"])
        r = result["ratios"][g]
        assert result["paper_comparison"]["cells"] == 2 * len(result["cells"])
        np.testing.assert_allclose(
            r["paper"],
            np.mean(paper[g]["decision_time_s"]["ig"]) / np.mean(paper[g]["decision_time_s"]["kf"]),
            rtol=1e-12,
        )
        np.testing.assert_allclose(
            r["amortised"], row["ig"]["decision_time_s"] / row["kf"]["decision_time_s"], rtol=1e-12
        )


@pytest.mark.slow
def test_table2_metrics_recomputed_from_saved_errors(table2_run):
    out, result = table2_run
    with np.load(out / "table2_errors.npz") as z:
        errors = {k: z[k] for k in z.files}
    assert len(errors) == 8
    for g, row in result["cells"].items():
        for o, c in row.items():
            err = errors[f"error_{g}_{o}"]
            assert err.shape == (TRIALS, STEPS) and err.dtype == np.float64
            m, lo, hi = _ci_oracle(err)
            e = c["avg_tracking_error_m"]
            np.testing.assert_allclose(
                [e["mean"], e["ci95_low"], e["ci95_high"]], [m, lo, hi], rtol=1e-12
            )
            np.testing.assert_allclose(
                c["rmse_per_step_m"], np.sqrt((err**2).mean(axis=0)), rtol=1e-12
            )


@pytest.mark.slow
def test_table2_markdown_and_figures(table2_run):
    out, result = table2_run
    md = (out / "table2.md").read_text()
    assert f"trials N = {TRIALS}" in md and f"steps K = {STEPS}" in md
    assert "horizon H = 6" in md and f"seed = {SEED}" in md
    assert "float64" in md and "jax" in md and "CPUs" in md
    assert "about 0.5" in md
    for g in ("I", "II", "III", "IV"):
        for o in ("IG", "KF"):
            assert any(
                line.startswith(f"| {g} (") and f"| {o} |" in line for line in md.splitlines()
            ), (g, o)
    for name in TABLE2_FILES:
        if name.endswith(".png"):
            _check_png(out / name)
    # no temporary files left behind by the atomic writers
    assert sorted(p.name for p in out.iterdir()) == sorted(TABLE2_FILES)


@pytest.mark.slow
def test_table2_cli_same_results(table2_run, tmp_path):
    cli = pytest.importorskip("igtrack_jax.app.cli")
    out, _ = table2_run
    cli_out = tmp_path / "cli"
    rc = cli.main(
        ["table2", "--trials", str(TRIALS), "--steps", str(STEPS), "--out", str(cli_out), "--quiet"]
    )
    assert rc == 0
    for name in TABLE2_FILES:
        assert (cli_out / name).is_file(), name
    # same seed, same executables: bit-identical errors
    with np.load(out / "table2_errors.npz") as a, np.load(cli_out / "table2_errors.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])


# --------------------------------------------------------------------------- sweep


@pytest.mark.slow
def test_sweep_outputs(sweep_run):
    out, result = sweep_run
    names = [
        "sweep.json",
        "sweep.md",
        "sweep_errors.npz",
        "sweep_I.png",
        "sweep_III.png",
        "sweep_I.pdf",
        "sweep_III.pdf",
    ]
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    on_disk = json.loads((out / "sweep.json").read_text())
    assert on_disk == json.loads(json.dumps(result))
    s = on_disk["settings"]
    assert s["horizons"] == SWEEP_HORIZONS and s["groups"] == ["I", "III"]
    assert s["objective"] == "ig" and s["timing_trials"] == TRIALS and s["dtype"] == "float64"
    for g in ("I", "III"):
        r = on_disk["groups"][g]
        assert r["batched"]["max_horizon"] == max(SWEEP_HORIZONS)
        assert [row["horizon"] for row in r["horizons"]] == SWEEP_HORIZONS
        for row in r["horizons"]:
            assert len(row["rmse_per_step_m"]) == STEPS
            assert row["final_rmse_m"] == row["rmse_per_step_m"][-1]
            assert row["decision_time_s"] > 0 and row["compile_time_s"] >= 0
        assert r["batched_vs_separate_max_abs_error_diff_m"] <= 1e-9
        _check_png(out / f"sweep_{g}.png")
    md = (out / "sweep.md").read_text()
    assert "H = 1 is degenerate" in md and "flies straight" in md
    assert "## Group I " in md and "## Group III " in md


@pytest.mark.slow
def test_sweep_batched_equals_separate_runs(sweep_run):
    """The one batched call per group (traced, masked horizon) gives the same errors
    as separate runs compiled with ``max_horizon = h``, same seed, to 1e-9 m."""
    out, result = sweep_run
    with np.load(out / "sweep_errors.npz") as z:
        horizons = z["horizons"].tolist()
        batched = {g: z[f"error_{g}"] for g in ("I", "III")}
    assert horizons == SWEEP_HORIZONS
    for g, err in batched.items():
        assert err.shape == (len(SWEEP_HORIZONS), TRIALS, STEPS)
        for i, h in enumerate(SWEEP_HORIZONS):
            sep = engine.run(
                scenarios.group_scenario(g),
                scenarios.group_params(g),
                Config(objective="ig", max_horizon=h, trials=TRIALS, steps=STEPS),
                seed=SEED,
            ).trajectory.error
            np.testing.assert_allclose(err[i], sep, rtol=0, atol=1e-9)
            m, lo, hi = _ci_oracle(err[i])
            e = result["groups"][g]["horizons"][i]["avg_tracking_error_m"]
            np.testing.assert_allclose(
                [e["mean"], e["ci95_low"], e["ci95_high"]], [m, lo, hi], rtol=1e-12
            )


@pytest.mark.slow
def test_sweep_cli(sweep_run, tmp_path):
    cli = pytest.importorskip("igtrack_jax.app.cli")
    out, _ = sweep_run
    rc = cli.main(
        [
            "sweep",
            "--horizons",
            ",".join(map(str, SWEEP_HORIZONS)),
            "--trials",
            str(TRIALS),
            "--steps",
            str(STEPS),
            "--out",
            str(tmp_path / "cli"),
            "--quiet",
        ]
    )
    assert rc == 0
    with (
        np.load(out / "sweep_errors.npz") as a,
        np.load(tmp_path / "cli" / "sweep_errors.npz") as b,
    ):
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(horizons=[]), "horizons"),
        (dict(horizons=[0]), "horizons"),
        (dict(horizons=[2, -1]), "horizons"),
        (dict(horizons=[2, 2]), "horizons"),
        (dict(horizons=[1.5]), "horizons"),
        (dict(groups=["V"]), "groups"),
        (dict(groups=[]), "groups"),
        (dict(objective="nope"), "objective"),
        (dict(trials=0), "trials"),
        (dict(steps=0), "steps"),
        (dict(timing_trials=0), "timing_trials"),
    ],
)
def test_sweep_bad_input(tmp_path, kwargs, field):
    out = tmp_path / "never"
    args = dict(horizons=[1, 2], trials=TRIALS, steps=STEPS, quiet=True)
    args.update(kwargs)
    with pytest.raises(ConfigError) as info:
        sweep_study.sweep(out, **args)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: ")
    assert isinstance(info.value, ValueError)
    assert not out.exists()  # validated before any work


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(horizon=0), "horizon"),
        (dict(trials=0), "trials"),
        (dict(steps=-3), "steps"),
        (dict(trials=2.5), "trials"),
    ],
)
def test_table2_bad_input(tmp_path, kwargs, field):
    out = tmp_path / "never"
    with pytest.raises(ConfigError) as info:
        table2_study.table2(out, quiet=True, **kwargs)
    assert info.value.field == field
    assert not out.exists()


def test_out_dir_that_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ConfigError) as info:
        sweep_study.sweep(f, horizons=[1], trials=1, steps=1, quiet=True)
    assert info.value.field == "out"


def test_header_names_the_hessian_scheme_with_ordinals():
    text = study_common._hessian_text
    assert text({"hessian_every": 1, "hessian_update": "sr1"}) == "; exact Hessian every iteration"
    assert text({"hessian_every": 2, "hessian_update": "sr1"}) == (
        "; exact Hessian every 2nd iteration, SR1 updates in between"
    )
    assert text({"hessian_every": 3, "hessian_update": "none"}) == (
        "; exact Hessian every 3rd iteration, reused in between"
    )
    assert text({"hessian_every": 6, "hessian_update": "sr1"}) == (
        "; exact Hessian every 6th iteration, SR1 updates in between"
    )
    assert [study_common._ordinal(n) for n in (11, 12, 13, 21, 112)] == [
        "11th",
        "12th",
        "13th",
        "21st",
        "112th",
    ]
    assert text({}) == ""  # files of earlier versions
