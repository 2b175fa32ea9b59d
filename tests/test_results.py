"""Labelled, self-describing run results: ``results.npz`` with its schema,
``summary.json``, ``trials.csv``, ``load_run`` and the status printer.

One tiny run (3 trials x 4 steps, H = 2) is compiled once: first through
``runs.compile_run`` (the status printer's separate compile phase), then run by
``igtrack run``, which must reuse that executable. Oracles: the run's arrays
themselves, NumPy recomputation of the per-trial table (``np.linalg.inv``
rather than ``solve``), and the documented schema.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

import igtrack_jax as ig
from igtrack_jax.app import cli, formats, load_run, runs
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.app.status import Status

TRIALS, STEPS, HORIZON = 3, 4, 2
CONFIG = ig.Config(objective="ig", max_horizon=HORIZON, trials=TRIALS, steps=STEPS)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    scenario, params = ig.group_scenario("I"), ig.group_params("I")
    runs.compile_run(scenario, params, CONFIG, seed=0)
    out = ig.run(scenario, params, CONFIG, seed=0)
    assert out.compiled_now is False  # compile_run filled the engine's cache
    d = tmp_path_factory.mktemp("run") / "out"
    rc = cli.main(
        [
            "run",
            "--trials",
            str(TRIALS),
            "--steps",
            str(STEPS),
            "--horizon",
            str(HORIZON),
            "--quiet",
            "--out",
            str(d),
        ]
    )
    assert rc == 0
    return d, out


def test_run_writes_three_files(run_dir):
    d, _ = run_dir
    assert sorted(p.name for p in d.iterdir()) == ["results.npz", "summary.json", "trials.csv"]


def test_results_npz_keeps_every_trajectory_field(run_dir):
    d, out = run_dir
    with np.load(d / "results.npz", allow_pickle=False) as z:
        names = set(z.files)
        assert names == set(ig.Trajectory._fields) | {"schema"}
        for name in ig.Trajectory._fields:
            np.testing.assert_array_equal(z[name], getattr(out.trajectory, name))
        schema = json.loads(str(z["schema"]))
    assert set(schema) == set(ig.Trajectory._fields)
    assert np.all(out.trajectory.plan_value > 0)


def test_load_run_round_trip_with_labels(run_dir):
    d, out = run_dir
    run = load_run(d)
    assert isinstance(run, runs.RunData) and (run.trials, run.steps) == (TRIALS, STEPS)
    assert set(run.arrays) == set(formats.RESULT_ARRAYS) == set(ig.Trajectory._fields)
    for name, array in run.arrays.items():
        np.testing.assert_array_equal(array, getattr(out.trajectory, name))
        entry = run.schema[name]
        assert len(entry["dims"]) == array.ndim, name
        assert entry["dims"][:2] == ["trial", "step"]
        for dim, labels in entry["components"].items():
            assert len(labels) == array.shape[entry["dims"].index(dim)], (name, dim)
        assert entry["units"] and entry["description"]
    assert run.schema["uav"]["components"]["uav_state"] == ["x", "y", "v", "theta"]
    assert run.schema["uav"]["units"] == ["m", "m", "m/s", "rad"]
    assert run.schema["actions"]["units"] == ["m/s^2", "rad"]
    assert run.schema["plan_value"]["units"] == "1/m^4"  # the ig objective
    assert run.schema["estimate_cov"]["units"][0][2] == "m^2/s"
    assert run.schema == run.summary["arrays"] == formats.result_schema("ig")
    assert run.dims("estimate_cov") == ("trial", "step", "state_row", "state_col")


def test_summary_records_machine_jax_and_planner(run_dir):
    d, _ = run_dir
    summary = json.loads((d / "summary.json").read_text())
    assert summary["jax_version"] == __import__("jax").__version__
    assert summary["machine"]["jax_version"] == summary["jax_version"]
    assert {"platform", "cpu_count", "device", "x64"} <= set(summary["machine"])
    p = summary["planner"]
    default = ig.PlannerConfig()
    assert p["iterations"] == default.iterations and p["learning_rate"] == default.learning_rate
    assert p["newton_iterations_setting"] is None
    # the default SR1 polish: the objective's SR1 count (16 for ig, 6 with exact Hessians)
    assert p["newton_iterations"] == ig.get_objective("ig").polish_iterations("sr1") == 16
    assert ig.get_objective("ig").polish_iterations("none") == 6
    assert p["starts"] == default.starts and p["filter"] == "cmkf"
    assert p["bank_starts"] == list(default.bank_starts) and p["dtype"] == default.dtype
    assert summary["files"] == ["summary.json", "results.npz", "trials.csv"]


def test_trials_csv_agrees_with_results_npz(run_dir):
    d, _ = run_dir
    header = (d / "trials.csv").read_text().splitlines()[0]
    assert header == "trial,mean_error_m,final_error_m,mean_position_nees"
    table = runs.read_trials_csv(d / "trials.csv")
    with np.load(d / "results.npz") as z:
        err, est, cov, truth = z["error"], z["estimate"], z["estimate_cov"], z["truth"]
    np.testing.assert_array_equal(table["trial"], np.arange(TRIALS))
    np.testing.assert_allclose(table["mean_error_m"], err.mean(axis=1), rtol=1e-15)
    np.testing.assert_array_equal(table["final_error_m"], err[:, -1])
    e = est[..., :2] - truth[..., :2]
    nees = np.einsum("nki,nkij,nkj->nk", e, np.linalg.inv(cov[..., :2, :2]), e)
    np.testing.assert_allclose(table["mean_position_nees"], nees.mean(axis=1), rtol=1e-10)
    assert np.all(table["mean_position_nees"] > 0)


def test_to_xarray(run_dir):
    pytest.importorskip("xarray", reason="xarray is an optional extra")
    d, out = run_dir
    ds = load_run(d).to_xarray()
    assert ds["uav"].dims == ("trial", "step", "uav_state")
    np.testing.assert_array_equal(
        ds["uav"].sel(uav_state="theta").values, out.trajectory.uav[..., 3]
    )
    np.testing.assert_array_equal(
        ds["estimate_cov"].sel(state_row="x", state_col="vy").values,
        out.trajectory.estimate_cov[..., 0, 3],
    )
    np.testing.assert_allclose(ds["time"].values, 0.5 * np.arange(STEPS))
    assert ds["error"].attrs["units"] == "m"
    assert json.loads(ds["actions"].attrs["component_units"]) == ["m/s^2", "rad"]
    assert json.loads(ds.attrs["summary"])["config"]["trials"] == TRIALS


def test_load_run_of_an_older_run_without_schema(run_dir, tmp_path):
    d, _ = run_dir
    with np.load(d / "results.npz") as z:
        formats.write_npz(
            tmp_path / "results.npz",
            **{k: z[k] for k in formats.RESULT_ARRAYS if k != "plan_value"},
        )
    run = load_run(tmp_path)
    assert set(run.arrays) == set(run.schema) == set(formats.RESULT_ARRAYS) - {"plan_value"}


def test_load_run_rejects_a_directory_without_results(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_run(tmp_path)
    assert info.value.field == "run_dir"


class _FakeTTY(io.StringIO):
    def isatty(self):
        return True


def test_status_prints_phases_only_on_a_terminal():
    tty = _FakeTTY()
    status = Status.for_terminal(False, tty, prefix="igtrack run", tick_s=0)
    assert status.enabled
    with status.phase("compiling 3 trials x 4 steps"):
        pass
    status.note("finished")
    text = tty.getvalue()
    assert "igtrack run [" in text and "compiling 3 trials x 4 steps: done in" in text
    assert text.endswith("finished\n")
    for stream, quiet in ((_FakeTTY(), True), (io.StringIO(), False)):
        status = Status.for_terminal(quiet, stream)
        with status.phase("x"):
            pass
        assert not status.enabled and stream.getvalue() == ""


def test_status_phase_reports_a_failure():
    tty = _FakeTTY()
    with pytest.raises(RuntimeError):
        with Status(True, tty, tick_s=0).phase("running"):
            raise RuntimeError("boom")
    assert "running: stopped after" in tty.getvalue()


def test_run_prints_nothing_on_stderr_when_not_a_terminal(run_dir, tmp_path, capsys):
    rc = cli.main(
        [
            "run",
            "--trials",
            str(TRIALS),
            "--steps",
            str(STEPS),
            "--horizon",
            str(HORIZON),
            "--out",
            str(tmp_path / "r"),
        ]
    )
    out, err = capsys.readouterr()
    assert rc == 0 and err == "" and "trials.csv" in out
