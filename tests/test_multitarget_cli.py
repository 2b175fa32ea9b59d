"""Several targets on the command line: ``run --targets K --pd P --clutter-rate L
--association NAME`` and the same keys in a run config; the multi-target run's files
(summary.json, trials.csv, the labelled results.npz) read back by ``load_run``; a
``--targets 1`` run without the other flags is today's single-target run; bad values
exit 2 with one line naming the field and write nothing. Sizes are tiny (2 trials x
3 steps, horizon 2)."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from igtrack_jax.app import cli, formats, inputs
from igtrack_jax.app.runs import load_run, read_trials_csv
from igtrack_jax.multitarget import MULTI_FIELD_NAMES, multitarget_step_fields

TINY = ["--trials", "2", "--steps", "3", "--horizon", "2"]
MULTI = ["--targets", "2", "--pd", "0.9", "--clutter-rate", "1"]
N, STEPS, K, MAX_CLUTTER = 2, 3, 2, 20


def call(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def multi_run(tmp_path_factory):
    """One tiny multi-target run from flags: (directory, stdout); capsys is per test,
    so the output is captured by hand."""
    out_dir = tmp_path_factory.mktemp("mt") / "run"
    buf_out, buf_err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf_out), contextlib.redirect_stderr(buf_err):
        rc = cli.main(["run", *TINY, *MULTI, "--out", str(out_dir)])
    assert rc == 0, buf_err.getvalue()
    return out_dir, buf_out.getvalue()


def test_multi_run_files_keys_and_shapes(multi_run):
    out_dir, stdout = multi_run
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(
        [formats.SUMMARY_FILE, formats.RESULTS_FILE, formats.TRIALS_FILE]
    )
    # the terminal summary: targets, pd, clutter, association, GOSPA [CI], lost tracks, speed
    lines = stdout.splitlines()
    assert len(lines) == 3
    assert "2 targets, pd 0.9, clutter 1 per scan, association gnn" in lines[0]
    assert "mean GOSPA" in lines[2] and "(95% CI)" in lines[2]
    assert "lost-track rate" in lines[2] and "decisions/s" in lines[2]

    summary = json.loads((out_dir / formats.SUMMARY_FILE).read_text())
    cfg = summary["config"]
    assert (cfg["targets"], cfg["pd"], cfg["clutter_rate"], cfg["association"]) == (
        2,
        0.9,
        1.0,
        "gnn",
    )
    assert cfg["max_clutter"] == MAX_CLUTTER and cfg["objective"] == "ig"
    for name in ("mean_gospa", "mean_ospa"):
        low, mean, high = (summary[f"{name}_ci95_low_m"], summary[f"{name}_m"],
                           summary[f"{name}_ci95_high_m"])  # fmt: skip
        assert low <= mean <= high
    assert summary["confidence"] == 0.95
    assert len(summary["mean_error_per_target_m"]) == K
    assert len(summary["mean_nees_per_target"]) == K
    assert 0.0 <= summary["lost_track_rate"] <= 1.0
    assert isinstance(summary["clutter_cap_hit"], bool)
    assert summary["clutter_capped_scans"] >= 0
    assert summary["decision_time_s"] > 0 and summary["files"] == [
        formats.SUMMARY_FILE,
        formats.RESULTS_FILE,
        formats.TRIALS_FILE,
    ]
    assert set(summary["arrays"]) == set(MULTI_FIELD_NAMES)

    run = load_run(out_dir)
    assert set(run.arrays) == set(MULTI_FIELD_NAMES) and set(run.schema) == set(run.arrays)
    assert run.trials == N and run.steps == STEPS
    fields = {f.name: f for f in multitarget_step_fields(K, MAX_CLUTTER)}
    for name, array in run.arrays.items():
        f = fields[name]
        assert array.shape == (N, STEPS, *f.shape), name
        assert array.dtype == np.dtype(f.dtype), name
        entry = run.schema[name]
        assert entry["dims"][:2] == ["trial", "step"] and len(entry["dims"]) == array.ndim
        for d, labels in entry["components"].items():
            assert len(labels) == array.shape[entry["dims"].index(d)], (name, d)
        assert entry["units"] and entry["description"]
    assert run.arrays["measurements"].shape == (N, STEPS, K + MAX_CLUTTER, 2)
    assert run.schema["error"]["units"] == "m"
    assert run.schema["plan_value"]["units"] == "1/m^4"

    # summary metrics agree with the arrays
    np.testing.assert_allclose(summary["mean_gospa_m"], run.arrays["gospa"].mean())
    np.testing.assert_allclose(summary["mean_error_per_target_m"], run.arrays["error"].mean((0, 1)))
    assert summary["clutter_capped_scans"] == int(run.arrays["clutter_capped"].sum())

    trials = read_trials_csv(out_dir / formats.TRIALS_FILE)
    assert list(trials) == [
        "trial",
        "mean_gospa_m",
        "mean_error_target_0_m",
        "mean_error_target_1_m",
        "lost_tracks",
    ]
    np.testing.assert_array_equal(trials["trial"], np.arange(N))
    np.testing.assert_array_equal(trials["mean_gospa_m"], run.arrays["gospa"].mean(axis=-1))
    np.testing.assert_array_equal(
        trials["mean_error_target_1_m"], run.arrays["error"][:, :, 1].mean(axis=-1)
    )
    assert trials["lost_tracks"].dtype.kind == "i"
    np.testing.assert_array_equal(
        trials["lost_tracks"], (run.arrays["error"][:, -1] > cfg["ospa_cutoff"]).sum(-1)
    )


def test_toml_keys_give_the_flags_run(multi_run, tmp_path, capsys):
    """The same settings from a run config give the same arrays; a flag wins over it."""
    out_dir, _ = multi_run
    cfg = tmp_path / "mt.toml"
    cfg.write_text('targets = 2\npd = 0.9\nclutter_rate = 1.0\nassociation = "jpda"\n')
    rc, _, err = call(
        ["run", "--config", cfg, *TINY, "--association", "gnn", "--quiet", "--out", tmp_path / "b"],
        capsys,
    )
    assert rc == 0, err
    a, b = load_run(out_dir), load_run(tmp_path / "b")
    assert b.summary["config"]["association"] == "gnn"
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)
    assert inputs.resolve_run(inputs.load_run_toml(cfg)).association == "jpda"


def test_targets_one_is_todays_run(tmp_path, capsys):
    """``--targets 1`` (and the other defaults spelt out) is the single-target run to
    the bit: the same arrays, the same single-target files."""
    base = ["run", *TINY, "--quiet", "--out"]
    assert call([*base, tmp_path / "plain"], capsys)[0] == 0
    assert (
        call(["run", "--targets", "1", *TINY, "--quiet", "--out", tmp_path / "one"], capsys)[0] == 0
    )
    spelt = ["--targets", "1", "--pd", "1", "--clutter-rate", "0", "--association", "jpda"]
    assert call(["run", *spelt, *TINY, "--quiet", "--out", tmp_path / "all"], capsys)[0] == 0
    plain = load_run(tmp_path / "plain")
    assert set(plain.arrays) == set(formats.RESULT_ARRAYS)
    for other in ("one", "all"):
        run = load_run(tmp_path / other)
        assert set(run.arrays) == set(plain.arrays)
        for k in plain.arrays:
            np.testing.assert_array_equal(plain.arrays[k], run.arrays[k], err_msg=k)
        assert "targets" not in run.summary["config"]
        assert run.summary["config"] == plain.summary["config"]
        assert (tmp_path / other / formats.TRIALS_FILE).read_text() == (
            tmp_path / "plain" / formats.TRIALS_FILE
        ).read_text()


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--pd", "1.5"], "pd"),
        (["--pd", "0"], "pd"),
        (["--pd", "nan"], "pd"),
        (["--pd", "x"], "pd"),
        (["--clutter-rate", "-1"], "clutter_rate"),
        (["--clutter-rate", "inf"], "clutter_rate"),
        (["--targets", "0"], "targets"),
        (["--targets", "2.5"], "targets"),
        (["--association", "foo"], "association"),
        (["--targets", "11", "--association", "jpda"], "targets"),
        (["--targets", "2", "--objective", "ig-logdet"], "objective"),
        (["--objective", "ig-worst"], "objective"),
        (["--targets", "2", "--chunk-size", "1"], "targets"),
    ],
)
def test_bad_values_exit_2_naming_the_field(argv, field, tmp_path, capsys):
    out_dir = tmp_path / "out"
    rc, out, err = call(["run", *TINY, *argv, "--out", out_dir], capsys)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"igtrack: error: {field}: "), err
    assert not out_dir.exists()


@pytest.mark.parametrize(
    "text, field",
    [
        ("pd = 1.5\n", "pd"),
        ("clutter_rate = -1.0\n", "clutter_rate"),
        ("targets = 0\n", "targets"),
        ('association = "foo"\n', "association"),
        ('pd = "high"\n', "pd"),
    ],
)
def test_bad_toml_values_exit_2(text, field, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    rc, out, err = call(["run", "--config", cfg, *TINY, "--out", tmp_path / "out"], capsys)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"igtrack: error: {field}: ")
    assert not (tmp_path / "out").exists()


def test_size_that_cannot_fit_exits_2(tmp_path, capsys, monkeypatch):
    """The memory check counts the multi-target record: a size that the single-target
    record fits is refused with several targets."""
    single = 2 * 3 * inputs.STEP_FLOATS * 8
    monkeypatch.setattr(inputs, "available_memory_bytes", lambda: 2 * single)
    out_dir = tmp_path / "out"
    rc, _, err = call(["run", *TINY, "--targets", "3", "--out", out_dir], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("igtrack: error: trials: ") and "memory" in err
    assert not out_dir.exists()


def test_plot_draws_a_multi_target_run(multi_run, tmp_path, capsys):
    """``igtrack plot`` on a multi-target run: its five figures, PNG and PDF, and the
    trajectory figure draws one truth line and one track line per target."""
    from igtrack_jax.app import mt_plots
    from igtrack_jax.app.runs import load_run

    out_dir, _ = multi_run
    rc, out, err = call(["plot", out_dir, "--out", tmp_path / "fig", "--quiet"], capsys)
    assert rc == 0, err
    for stem in ("gospa", "trajectory_trial0", "errors", "actions", "nees"):
        assert (tmp_path / "fig" / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (tmp_path / "fig" / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
    run = load_run(out_dir)
    a = run.arrays
    fig = mt_plots.multi_trajectory_figure(
        a["truth"][0], a["estimate"][0], a["uav"][0], a["measurements"][0], a["measurement_mask"][0]
    )
    lines = fig.axes[0].get_lines()
    solid = [
        ln for ln in lines if ln.get_linestyle() == "-" and ln.get_label().startswith("target")
    ]
    dashed = [ln for ln in lines if ln.get_linestyle() == "--"]
    assert len(solid) == K and len(dashed) == K
    np.testing.assert_array_equal(solid[1].get_xdata(), a["truth"][0, :, 1, 0])
