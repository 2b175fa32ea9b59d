"""End-to-end tests of the ``igtrack`` command line and the atomic writers (docs/formats.md).

Oracles:
* ``plan``: each batched result equals the single-problem jitted planner
  (:func:`igtrack_jax.planner.plan`, same Config) to 1e-9 relative, and the reported
  value equals the objective evaluated independently at the returned actions
  (:data:`igtrack_jax.objectives.OBJECTIVES`) to 1e-9 relative; actions lie in the
  problem's own action box (to 1e-12).
* ``run``: ``summary.json`` metrics are recomputed from ``results.npz`` with NumPy
  (docs/theory.md) to 1e-12, and ``error`` from ``estimate`` and ``truth``.
* errors: exit status 2, exactly one stderr line ``igtrack: error: <field>: ...``.

Sizes are tiny and shared between tests so that the closed loop compiles once
(trials 2, steps 3, horizon 2) and the planner a few times.
"""

from __future__ import annotations

import functools
import io as _stdio
import json
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import igtrack_jax
from helpers import TINY_RUN, call, one_error_line, run_igtrack
from igtrack_jax.app import cli, exe_cache
from igtrack_jax.app.common import PAPER_OBJECTIVES
from igtrack_jax.app import formats as io
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.planner import plan
from igtrack_jax import engine, metrics
from igtrack_jax.scenarios import group_params, group_scenario

P0 = [[100.0, 0, 0, 0], [0, 100.0, 0, 0], [0, 0, 25.0, 0], [0, 0, 0, 25.0]]
TINY = TINY_RUN
SUMMARY_KEYS = {
    "config",
    "avg_tracking_error_m",
    "avg_tracking_error_ci95_low_m",
    "avg_tracking_error_ci95_high_m",
    "confidence",
    "rmse_per_step_m",
    "decision_time_s",
    "compile_time_s",
    "load_time_s",
    "loaded_from_cache",
    "wall_time_s",
    "version",
    "jax_version",
    "machine",
    "planner",
    "files",
    "arrays",
}
RESULT_SHAPES = dict(
    truth=(2, 3, 4),
    estimate=(2, 3, 4),
    estimate_cov=(2, 3, 4, 4),
    uav=(2, 3, 4),
    actions=(2, 3, 2),
    measurements=(2, 3, 2),
    error=(2, 3),
    plan_value=(2, 3),
)


def problem(**changes):
    base = dict(
        objective="ig",
        horizon=2,
        uav_state=[0.0, 50.0, 30.0, 0.0],
        target_mean=[0.0, 0.0, 15.0, 0.0],
        target_cov=P0,
    )
    base.update(changes)
    return base


#: Both objectives, two horizons, per-problem params; batches (ig, 2) x2 and (kf, 3) x2.
MANY = [
    problem(),
    problem(objective="kf", horizon=3, target_mean=[30.0, -20.0, 10.0, 5.0]),
    problem(
        target_mean=[120.0, 40.0, -5.0, 12.0],
        uav_state=[10.0, -30.0, 28.0, 1.0],
        params={"sigma_r": 8e-4, "accel_max": 3.0},
    ),
    problem(
        objective="kf",
        horizon=3,
        uav_state=[-50.0, 0.0, 32.0, -0.5],
        params={"bank_max": 0.5, "q_filter": 5.0},
    ),
]


@functools.cache
def _objective(name):
    """The registered value function, jitted once per objective (eager scans are slow)."""
    return jax.jit(OBJECTIVES[name].fn)


def check_plan_output(doc, problems):
    assert set(doc) == {"results", "time_s", "compile_time_s"}
    assert isinstance(doc["time_s"], float) and doc["time_s"] >= 0
    assert isinstance(doc["compile_time_s"], float) and doc["compile_time_s"] >= 0
    assert len(doc["results"]) == len(problems)
    for res, prob in zip(doc["results"], problems):
        assert set(res) == {"objective", "horizon", "actions", "value"}
        assert (res["objective"], res["horizon"]) == (prob["objective"], prob["horizon"])
        a = np.asarray(res["actions"])
        assert a.shape == (prob["horizon"], 2)
        params = group_params("I", **prob.get("params", {}))
        assert np.all(np.abs(a[:, 0]) <= float(params.accel_max) + 1e-12)
        assert np.all(np.abs(a[:, 1]) <= float(params.bank_max) + 1e-12)
        assert isinstance(res["value"], float) and res["value"] > 0
        # the value is the J of the returned actions (independent evaluation)
        J = _objective(prob["objective"])(
            jnp.asarray(a),
            jnp.asarray(prob["target_mean"]),
            jnp.asarray(prob.get("target_cov", P0)),
            jnp.asarray(prob["uav_state"]),
            jnp.asarray(prob["horizon"]),
            params,
        )
        assert res["value"] == pytest.approx(float(J), rel=1e-9)


# --------------------------------------------------------------------------- plan


def test_plan_single_problem_from_file(tmp_path, capsys):
    f = tmp_path / "one.json"
    f.write_text(json.dumps(problem()))
    rc, out, err = call(["plan", f], capsys)
    assert rc == 0 and err == ""
    doc = json.loads(out)
    check_plan_output(doc, [problem()])


@pytest.mark.slow
def test_plan_many_batched_matches_single_planner(tmp_path, capsys):
    f = tmp_path / "many.json"
    f.write_text(json.dumps({"problems": MANY}))
    rc, out, err = call(["plan", f], capsys)
    assert rc == 0 and err == ""
    doc = json.loads(out)
    check_plan_output(doc, MANY)
    # vmap over problems == one jitted plan per problem, in input order (the default
    # planner's float32 search rounds differently batched and alone: 1e-4 on the
    # actions, 1e-6 relative on the values, as tests/test_planner.py::VMAP_TOL)
    for res, prob in zip(doc["results"], MANY):
        H = prob["horizon"]
        ref = plan(
            jnp.asarray(prob["target_mean"]),
            jnp.asarray(P0),
            jnp.asarray(prob["uav_state"]),
            group_params("I", **prob.get("params", {})),
            config=Config(objective=prob["objective"], max_horizon=H),
        )
        np.testing.assert_allclose(res["actions"], np.asarray(ref.actions), rtol=1e-4, atol=1e-4)
        assert res["value"] == pytest.approx(float(ref.value), rel=1e-6)
    # the per-problem params reach their problem: different problems, different plans
    assert doc["results"][0]["value"] != doc["results"][2]["value"]


def test_plan_from_stdin_in_process(monkeypatch, capsys):
    docs = []
    for _ in range(2):
        monkeypatch.setattr(sys, "stdin", _stdio.StringIO(json.dumps({"problems": [problem()]})))
        rc, out, err = call(["plan", "-"], capsys)
        assert rc == 0 and err == ""
        docs.append(json.loads(out))
        check_plan_output(docs[-1], [problem()])
    assert docs[1]["compile_time_s"] == 0.0  # the same shapes again: compiled once
    assert docs[1]["results"] == docs[0]["results"]


def test_plan_warm_start_is_accepted(tmp_path, capsys):
    # H = 1 has a constant objective: the planner returns its first start, the warm
    # start (docs/theory.md), clipped into the box.
    f = tmp_path / "warm.json"
    f.write_text(json.dumps(problem(horizon=1, warm_start=[[9.0, -0.3]])))
    rc, out, _ = call(["plan", f], capsys)
    assert rc == 0
    (res,) = json.loads(out)["results"]
    np.testing.assert_allclose(res["actions"], [[5.0, -0.3]], rtol=0, atol=1e-12)


def test_plan_subprocess_stdin():
    proc = run_igtrack("plan", "-", input=json.dumps(problem()), timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    check_plan_output(doc, [problem()])
    assert doc["compile_time_s"] > 0  # a fresh process compiles


def test_subprocess_bad_input_exits_2():
    bad = problem(params={"sigma_r": -1.0})
    proc = run_igtrack("plan", "-", input=json.dumps(bad), timeout=300)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert (
        one_error_line(proc.stderr, "params.sigma_r")
        == "igtrack: error: params.sigma_r: must be > 0, got -1.0"
    )


# --------------------------------------------------------------------------- run


def load_run(out_dir: Path):
    assert sorted(p.name for p in out_dir.iterdir()) == [
        "results.npz",
        "summary.json",
        "trials.csv",
    ]
    summary = json.loads((out_dir / "summary.json").read_text())
    with np.load(out_dir / "results.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "schema"}  # schema: the labels (JSON)
    return summary, arrays


def test_run_end_to_end(tmp_path, capsys):
    out_dir = tmp_path / "new" / "run"  # created, parents too
    rc, out, err = call(["run", *TINY, "--out", out_dir], capsys)
    assert rc == 0 and err == ""
    assert str(out_dir / "summary.json") in out and "m" in out
    summary, arrays = load_run(out_dir)
    assert set(summary) == SUMMARY_KEYS
    assert {k: v.shape for k, v in arrays.items()} == RESULT_SHAPES
    assert all(v.dtype == np.float64 for v in arrays.values())
    cfg = summary["config"]
    assert {
        k: cfg[k] for k in ("group", "objective", "horizon", "trials", "steps", "seed")
    } == dict(group="I", objective="ig", horizon=2, trials=2, steps=3, seed=0)
    assert cfg["params"] == {k: float(v) for k, v in group_params("I")._asdict().items()}
    assert cfg["planner"]["iterations"] == PlannerConfig().iterations
    assert summary["version"] == igtrack_jax.__version__
    # docs/theory.md metrics, recomputed from the arrays
    e = arrays["error"]
    np.testing.assert_allclose(
        e,
        np.linalg.norm(arrays["estimate"][..., :2] - arrays["truth"][..., :2], axis=-1),
        rtol=1e-12,
        atol=1e-12,
    )
    assert summary["avg_tracking_error_m"] == pytest.approx(float(e.mean()), rel=1e-12)
    _, low, high = metrics.mean_confidence_interval(e.mean(axis=1))
    assert summary["avg_tracking_error_ci95_low_m"] == pytest.approx(low, rel=1e-12)
    assert summary["avg_tracking_error_ci95_high_m"] == pytest.approx(high, rel=1e-12)
    assert f"[{low:.3f}, {high:.3f}] (95% CI)" in out
    np.testing.assert_allclose(summary["rmse_per_step_m"], np.sqrt((e**2).mean(axis=0)), rtol=1e-12)
    assert summary["decision_time_s"] > 0 and summary["compile_time_s"] >= 0
    assert summary["wall_time_s"] >= summary["compile_time_s"]
    p = group_params("I")
    assert np.all(np.abs(arrays["actions"][..., 0]) <= float(p.accel_max) + 1e-12)
    assert np.all(np.abs(arrays["actions"][..., 1]) <= float(p.bank_max) + 1e-12)
    # the UAV starts where docs/theory.md puts it
    np.testing.assert_array_equal(arrays["uav"][:, 0], [[0.0, 50.0, 30.0, 0.0]] * 2)


def test_run_config_file_with_flag_override(tmp_path, capsys):
    toml = tmp_path / "cfg.toml"
    toml.write_text(
        'group = "I"\nobjective = "ig"\nhorizon = 2\ntrials = 2\nsteps = 3\n'
        "seed = 3\n\n[params]\nsigma_r = 2e-4\n"
    )
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    rc, out, err = call(["run", "--config", toml, "--seed", "5", "--quiet", "--out", out_a], capsys)
    assert rc == 0 and out == "" and err == ""
    summary, arrays = load_run(out_a)
    cfg = summary["config"]
    assert cfg["seed"] == 5  # the flag wins over the file
    assert (cfg["trials"], cfg["steps"], cfg["horizon"]) == (2, 3, 2)  # from the file
    assert cfg["params"]["sigma_r"] == 2e-4  # the file's params table
    assert {k: v.shape for k, v in arrays.items()} == RESULT_SHAPES
    # the same configuration given by flags alone gives the same trajectories
    toml_b = tmp_path / "b.toml"
    toml_b.write_text("[params]\nsigma_r = 2e-4\n")
    rc, _, _ = call(
        ["run", "--config", toml_b, *TINY, "--seed", "5", "--quiet", "--out", out_b], capsys
    )
    assert rc == 0
    _, arrays_b = load_run(out_b)
    for k in arrays:
        np.testing.assert_array_equal(arrays[k], arrays_b[k])


@pytest.mark.slow
def test_planner_preset_by_flag_and_by_file(tmp_path, capsys):
    """``--planner v0.1`` and ``[planner] preset = "v0.1"`` run the preset's settings
    (recorded in full in summary.json); a file's ``iterations`` applies on top of the
    preset, and a flag chooses the preset over the file's."""
    v01 = PlannerConfig.preset("v0.1")
    rc, _, _ = call(["run", *TINY, "--planner", "v0.1", "--quiet", "--out", tmp_path / "a"], capsys)
    assert rc == 0
    summary_a, arrays_a = load_run(tmp_path / "a")
    assert summary_a["config"]["planner"] == {"preset": "v0.1", **v01.to_dict()}
    toml = _write(tmp_path, "v01.toml", '[planner]\npreset = "v0.1"\n')
    rc, _, _ = call(["run", "--config", toml, *TINY, "--quiet", "--out", tmp_path / "b"], capsys)
    assert rc == 0
    summary_b, arrays_b = load_run(tmp_path / "b")
    assert summary_b["config"]["planner"] == summary_a["config"]["planner"]
    for k in arrays_a:
        np.testing.assert_array_equal(arrays_a[k], arrays_b[k])
    # the run is the engine's run with the preset's settings
    ref = engine.run(
        group_scenario("I"),
        group_params("I"),
        Config(max_horizon=2, trials=2, steps=3, planner=v01),
        seed=0,
    ).trajectory
    np.testing.assert_array_equal(arrays_a["actions"], np.asarray(ref.actions))
    np.testing.assert_array_equal(arrays_a["error"], np.asarray(ref.error))
    rc, _, _ = call(["run", *TINY, "--quiet", "--out", tmp_path / "c"], capsys)
    summary_c = load_run(tmp_path / "c")[0]
    assert summary_c["config"]["planner"] == {"preset": "default", **PlannerConfig().to_dict()}
    toml = _write(tmp_path, "v01_it.toml", '[planner]\npreset = "v0.1"\niterations = 7\n')
    rc, _, _ = call(
        [
            "run",
            "--config",
            toml,
            *TINY,
            "--planner",
            "default",
            "--quiet",
            "--out",
            tmp_path / "d",
        ],
        capsys,
    )
    assert rc == 0
    planner_d = load_run(tmp_path / "d")[0]["config"]["planner"]
    assert planner_d == {"preset": None, **PlannerConfig(iterations=7).to_dict()}


def test_plan_with_preset_matches_the_preset_planner(tmp_path, capsys):
    f = tmp_path / "one.json"
    f.write_text(json.dumps(problem()))
    rc, out, err = call(["plan", "--planner", "v0.1", f], capsys)
    assert rc == 0 and err == ""
    res = json.loads(out)["results"][0]
    ref = plan(
        jnp.asarray(problem()["target_mean"]),
        jnp.asarray(P0),
        jnp.asarray(problem()["uav_state"]),
        group_params("I"),
        config=Config(objective="ig", max_horizon=2, planner=PlannerConfig.preset("v0.1")),
    )
    np.testing.assert_allclose(res["actions"], np.asarray(ref.actions), rtol=1e-9, atol=1e-12)
    assert res["value"] == pytest.approx(float(ref.value), rel=1e-9)


def test_failed_run_leaves_no_files(tmp_path, capsys, monkeypatch):
    import igtrack_jax.engine as engine

    def boom(*args, **kwargs):
        raise RuntimeError("simulated failure inside the closed loop")

    monkeypatch.setattr(engine, "run", boom)
    out_dir = tmp_path / "out"
    with pytest.raises(RuntimeError, match="simulated failure"):
        cli.main(["run", *TINY, "--out", str(out_dir)])
    assert list(out_dir.iterdir()) == []


def test_failed_write_leaves_no_files(tmp_path, capsys, monkeypatch):
    # The second rename fails: the first file of the set is removed again, no temp remains.
    real_replace = os.replace
    calls = []

    def flaky_replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", flaky_replace)
    out_dir = tmp_path / "out"
    with pytest.raises(OSError, match="No space"):
        cli.main(["run", *TINY, "--quiet", "--out", str(out_dir)])
    assert len(calls) == 2
    assert list(out_dir.iterdir()) == []


# --------------------------------------------------------------------------- bad input


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD_PLAN = [
    ("neg_sigma_r", problem(params={"sigma_r": -1e-4}), "params.sigma_r"),
    ("null_sigma_r", problem(params={"sigma_r": None}), "params.sigma_r"),
    ("inverted_bounds", problem(params={"v_min": 36.0}), "params.v_min"),
    ("inverted_vmax", problem(params={"v_max": 20.0}), "params.v_max"),
    ("unknown_objective", problem(objective="entropy"), "objective"),
    (
        "non_pd_cov_list",
        {
            "problems": [
                problem(),
                problem(
                    target_cov=[[1.0, 2, 0, 0], [2, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
                ),
            ]
        },
        "problems[1].target_cov",
    ),
    ("zero_speed", problem(uav_state=[0.0, 0.0, 0.0, 0.0]), "uav_state[2]"),
]


@pytest.mark.parametrize("name, doc, field", BAD_PLAN, ids=[b[0] for b in BAD_PLAN])
def test_plan_bad_input(tmp_path, capsys, name, doc, field):
    f = _write(tmp_path, "p.json", json.dumps(doc))
    rc, out, err = call(["plan", f], capsys)
    assert rc == 2 and out == ""
    line = one_error_line(err, field)
    assert line.startswith(f"igtrack: error: {field}: ")


def test_plan_malformed_json_names_file(tmp_path, capsys):
    f = _write(tmp_path, "broken.json", '{"objective": "ig", "horizon": ')
    rc, out, err = call(["plan", f], capsys)
    assert rc == 2 and out == ""
    assert one_error_line(err, str(f)).startswith(f"igtrack: error: {f}: invalid JSON")
    rc, _, err = call(["plan", tmp_path / "missing.json"], capsys)
    assert rc == 2
    one_error_line(err, "missing.json")


BAD_RUN = [
    ("unknown_group", ["--group", "V"], "group"),
    ("unknown_objective", ["--objective", "mi"], "objective"),
    ("zero_trials", ["--trials", "0"], "trials"),
    ("text_horizon", ["--horizon", "six"], "horizon"),
    ("big_horizon", ["--horizon", "51"], "horizon"),
    ("neg_seed", ["--seed", "-1"], "seed"),
    ("unknown_flag", ["--colour", "red"], "--colour"),
    ("malformed_toml", ["--config", "{tmp}/bad.toml"], "bad.toml"),
    ("unknown_toml_key", ["--config", "{tmp}/unknown.toml"], "planner.restarts"),
    ("toml_neg_sigma_r", ["--config", "{tmp}/neg.toml"], "params.sigma_r"),
    ("toml_inverted", ["--config", "{tmp}/inverted.toml"], "params.v_min"),
    ("missing_toml", ["--config", "{tmp}/nope.toml"], "nope.toml"),
    ("unknown_planner", ["--planner", "v0.2"], "planner"),
    ("empty_planner", ["--planner", ""], "planner"),
    ("toml_unknown_preset", ["--config", "{tmp}/preset.toml"], "planner.preset"),
    ("toml_text_iterations", ["--config", "{tmp}/iters.toml"], "planner.iterations"),
]


@pytest.mark.parametrize("name, flags, field", BAD_RUN, ids=[b[0] for b in BAD_RUN])
def test_run_bad_input_writes_nothing(tmp_path, capsys, name, flags, field):
    _write(tmp_path, "bad.toml", 'group = "I"\ntrials = \n')
    _write(tmp_path, "unknown.toml", "[planner]\nrestarts = 3\n")
    _write(tmp_path, "neg.toml", "[params]\nsigma_r = -2e-4\n")
    _write(tmp_path, "inverted.toml", "[params]\nv_min = 40\n")
    _write(tmp_path, "preset.toml", "[planner]\npreset = 1\n")
    _write(tmp_path, "iters.toml", '[planner]\npreset = "v0.1"\niterations = "many"\n')
    out_dir = tmp_path / "out"
    argv = ["run", *[f.format(tmp=tmp_path) for f in flags], "--out", out_dir]
    rc, out, err = call(argv, capsys)
    assert rc == 2 and out == ""
    one_error_line(err, field)
    assert not out_dir.exists()  # validated before anything was written


def test_run_out_is_a_file(tmp_path, capsys):
    f = _write(tmp_path, "file", "x")
    rc, _, err = call(["run", *TINY, "--out", f], capsys)
    assert rc == 2
    one_error_line(err, "out")
    assert f.read_text() == "x"


def _studies_refuse_work(monkeypatch):
    """Replace the studies' work functions by ones that fail the test if called."""
    from igtrack_jax.app import bench, sweep, table2

    def refuse(*a, **k):
        raise AssertionError("a study ran before its input was validated")

    monkeypatch.setattr(table2, "table2", refuse)
    monkeypatch.setattr(sweep, "sweep", refuse)
    monkeypatch.setattr(bench, "run_bench", refuse)


@pytest.mark.parametrize(
    "argv, field",
    [
        (["sweep", "--horizons", "1,x,3"], "horizons"),
        (["sweep", "--horizons", ""], "horizons"),
        (["sweep", "--horizons", "0,1"], "horizons"),
        (["sweep", "--horizons", "1,2", "--groups", "I,V"], "groups"),
        (["sweep", "--horizons", "1,2", "--objective", "mi"], "objective"),
        (["sweep", "--horizons", "1,2", "--trials", "-3"], "trials"),
        (["sweep"], "--horizons"),
        (["table2", "--steps", "0"], "steps"),
        (["table2", "--horizon", "0"], "horizon"),
        (["table2", "--seed", "x"], "seed"),
        (["table2", "--planner", "fast"], "planner"),
        (["bench", "--quick", "--fast"], "--fast"),
        ([], "COMMAND"),
        (["frobnicate"], "frobnicate"),
    ],
)
def test_study_commands_validate_before_delegating(tmp_path, capsys, monkeypatch, argv, field):
    # No study's work may start for a validation error.
    _studies_refuse_work(monkeypatch)
    out_dir = tmp_path / "out"
    extra = ["--out", out_dir] if argv and argv[0] in ("sweep", "table2", "bench") else []
    rc, out, err = call([*argv, *extra], capsys)
    assert rc == 2 and out == ""
    one_error_line(err, field)
    assert not out_dir.exists()


def test_study_commands_delegate_with_parsed_arguments(tmp_path, capsys, monkeypatch):
    from igtrack_jax.app import bench, sweep, table2

    calls = {}
    monkeypatch.setattr(
        table2, "table2", lambda out_dir, **kw: calls.setdefault("table2", (out_dir, kw))
    )
    monkeypatch.setattr(
        sweep, "sweep", lambda out_dir, **kw: calls.setdefault("sweep", (out_dir, kw))
    )
    monkeypatch.setattr(
        bench, "run_bench", lambda out_dir, **kw: calls.setdefault("bench", (out_dir, kw)) or {}
    )
    monkeypatch.setattr(bench, "format_summary", lambda result: "")

    assert call(["table2", "--trials", "3", "--quiet", "--out", tmp_path / "t"], capsys)[0] == 0
    assert (
        call(
            [
                "sweep",
                "--horizons",
                "1, 4,2",
                "--groups",
                "III",
                "--steps",
                "7",
                "--out",
                tmp_path / "s",
            ],
            capsys,
        )[0]
        == 0
    )
    assert call(["bench", "--quick", "--out", tmp_path / "b"], capsys)[0] == 0
    assert calls["table2"] == (
        tmp_path / "t",
        dict(
            trials=3,
            steps=100,
            seed=0,
            horizon=6,
            quiet=True,
            resume=False,
            overwrite=False,
            objectives=list(PAPER_OBJECTIVES),
            filter="cmkf",
            planner="default",
            match_seeds=None,
        ),
    )
    assert calls["sweep"] == (
        tmp_path / "s",
        dict(
            horizons=[1, 4, 2],
            trials=200,
            steps=7,
            seed=0,
            groups=["III"],
            objective="ig",
            quiet=False,
            resume=False,
            overwrite=False,
            filter="cmkf",
            motion=None,
            timing=True,
        ),
    )
    assert calls["bench"] == (tmp_path / "b", dict(quick=True, quiet=False))


def test_bench_measures_compilation_with_both_caches_off(tmp_path, capsys, monkeypatch):
    # A user's warm cache must not turn the bench's compile times into cache loads.
    from igtrack_jax.app import bench

    seen = {}

    def run_bench(out_dir, **kw):
        seen["xla_cache"] = bool(jax.config.jax_enable_compilation_cache)
        seen["store"] = exe_cache.set_executable_store(None)
        return {}

    monkeypatch.setattr(bench, "run_bench", run_bench)
    monkeypatch.setattr(bench, "format_summary", lambda result: "")
    monkeypatch.delenv("IGTRACK_NO_COMPILE_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    old_store = exe_cache.set_executable_store(None)
    try:
        jax.config.update("jax_enable_compilation_cache", True)
        assert call(["bench", "--quick", "--out", tmp_path / "b"], capsys)[0] == 0
    finally:
        jax.config.update("jax_enable_compilation_cache", False)
        jax.config.update("jax_compilation_cache_dir", None)
        exe_cache.set_executable_store(old_store)
    assert seen == {"xla_cache": False, "store": None}


def test_help_exits_zero(capsys):
    assert cli.main(["--help"]) == 0
    assert "plan" in capsys.readouterr().out
    assert cli.main(["run", "--help"]) == 0
    assert "--out" in capsys.readouterr().out


# --------------------------------------------------------------------------- io


def test_atomic_writers_round_trip(tmp_path):
    io.write_json(tmp_path / "a.json", {"x": np.float64(1.5), "y": np.arange(3), "p": tmp_path})
    assert json.loads((tmp_path / "a.json").read_text()) == {
        "x": 1.5,
        "y": [0, 1, 2],
        "p": str(tmp_path),
    }
    io.write_text(tmp_path / "b.md", "| a |\n")
    assert (tmp_path / "b.md").read_text() == "| a |\n"
    io.write_npz(tmp_path / "c.data", a=np.eye(2), b=np.zeros((2, 3), np.int32))
    with np.load(tmp_path / "c.data") as z:  # exactly the given name, no ".npz" added
        np.testing.assert_array_equal(z["a"], np.eye(2))
        assert z["b"].dtype == np.int32
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    io.write_figure(tmp_path / "d.png", fig)
    plt.close(fig)
    assert (tmp_path / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["a.json", "b.md", "c.data", "d.png"]  # no temporary files left
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o666 & ~umask


def test_atomic_write_failure_keeps_old_file(tmp_path):
    target = tmp_path / "s.json"
    io.write_json(target, {"old": 1})
    with pytest.raises(ValueError):
        io.write_json(target, {"bad": float("nan")})  # strict JSON: NaN rejected
    assert json.loads(target.read_text()) == {"old": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]

    class Exploding:
        def savefig(self, buf, **kw):
            buf.write(b"partial")
            raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError):
        io.write_figure(tmp_path / "f.png", Exploding())
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]
