"""Reliability: bad input, saved units and resume, interrupts, non-finite runs, determinism.

Oracles:
* bad input: exit status 2, exactly one stderr line ``igtrack: error: <field>: ...``
  naming the field, nothing on stdout, nothing created (the output directory
  does not exist afterwards, or holds what it held before).
* resume: the final files of an interrupted (SIGINT) and resumed ``table2`` and grid
  ``sweep`` equal those of an uninterrupted run: ``table2_errors.npz`` and
  ``sweep.npz`` bit for bit (but the latter's ``decision_time_s``), the JSON exactly
  once the timing fields (docs/reliability.md) are removed; a corrupt saved unit is
  recomputed (counted); a chunked ``run`` and the horizon ``sweep`` interrupted
  in-process (an exception raised after a save) resume to the same arrays, computing
  only the missing units.
* non-finite: a test-only objective that returns NaN once the UAV has left its
  start (x > 1 m, i.e. from closed-loop step 1 on) makes ``igtrack run`` exit 3
  naming trial 0 and step 1, and a grid sweep (full and metrics-only) exit 3 naming
  the point's coordinates, trial 0 and step 1, with nothing left in the output
  directory; :func:`igtrack_jax.finite.first_nonfinite` against hand-placed NaNs.
* determinism: two fresh processes, same inputs and seed, bit-identical arrays.

Sizes are tiny (2 trials x 3 steps, H = 2); subprocesses are used only where the
test is about a process (signals, exit codes, a fresh interpreter).
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import call
from helpers import one_error_line as _one_error_line
from igtrack_jax.app import checkpoint, inputs
from igtrack_jax.app.checkpoint import UnitStore, load_unit, save_unit, unit_key, unit_state
from igtrack_jax.finite import NonFiniteError, check_finite, first_nonfinite
from igtrack_jax.params import PlannerConfig, ValidationError

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
TINY = ["--trials", "2", "--steps", "3"]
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


def one_error_line(err: str, field: str) -> str:
    """The one error line, which names ``field`` first."""
    return _one_error_line(err, field, at_start=True)


def tree(path: Path) -> list[str]:
    """Every path under ``path`` (relative), hidden files included."""
    return sorted(str(p.relative_to(path)) for p in path.rglob("*")) if path.exists() else []


def igtrack(*args, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", "igtrack_jax", *map(str, args)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


# --------------------------------------------------------------------------- bad input

BAD_TOML = [
    ("unknown_key", 'colour = "red"\n', "colour"),
    ("unknown_planner_key", "[planner]\nrestarts = 2\n", "planner.restarts"),
    ("unknown_param", "[params]\nsigma_x = 1.0\n", "params.sigma_x"),
    ("string_for_int", 'horizon = "6"\n', "horizon"),
    ("float_for_int", "trials = 2.0\n", "trials"),
    ("bool_for_int", "steps = true\n", "steps"),
    ("string_for_number", '[params]\nsigma_r = "small"\n', "params.sigma_r"),
    ("table_for_value", "[horizon]\nvalue = 6\n", "horizon"),
    ("table_for_param", "[params.sigma_r]\nvalue = 1e-4\n", "params.sigma_r"),
    ("value_for_table", "params = 3\n", "params"),
    ("array_for_group", 'group = ["I"]\n', "group"),
    ("unknown_group", 'group = "V"\n', "group"),
    ("unknown_objective", 'objective = "mi"\n', "objective"),
    ("inf_param", "[params]\nsigma_r = inf\n", "params.sigma_r"),
    ("huge_float_param", "[params]\naltitude = 1e400\n", "params.altitude"),
    ("range", "horizon = 51\n", "horizon"),
    ("bad_planner", "[planner]\nlearning_rate = -1.0\n", "planner.learning_rate"),
    ("syntax", "trials = \n", "cfg.toml"),
    ("deep_nesting", "a = " + "[" * 3000 + "]" * 3000 + "\n", "cfg.toml"),
    ("huge_integer", "trials = " + "9" * 5000 + "\n", "cfg.toml"),
]


@pytest.mark.parametrize("name, text, field", BAD_TOML, ids=[b[0] for b in BAD_TOML])
def test_bad_toml_config(tmp_path, capsys, name, text, field):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(text)
    out_dir = tmp_path / "out"
    rc, out, err = call(["run", "--config", cfg, "--out", out_dir], capsys)
    assert rc == 2 and out == ""
    line = one_error_line(err, field if field != "cfg.toml" else str(cfg))
    assert "Traceback" not in line
    assert not out_dir.exists()


def test_bad_toml_files(tmp_path, capsys):
    latin = tmp_path / "latin.toml"
    latin.write_bytes('group = "I"  # caf\xe9\n'.encode("latin-1"))
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * (inputs.MAX_INPUT_BYTES + 1) + b"\n")
    cases = [
        (tmp_path / "missing.toml", "no such file"),
        (tmp_path, "is a directory"),
        (latin, "not UTF-8"),
        (big, "larger than the input limit"),
    ]
    for path, text in cases:
        out_dir = tmp_path / "out"
        rc, out, err = call(["run", "--config", path, "--out", out_dir], capsys)
        assert rc == 2 and out == ""
        assert text in one_error_line(err, str(path))
        assert not out_dir.exists()


BAD_FLAGS = [
    (["run", "--trials", "two"], "trials"),
    (["run", "--trials", ""], "trials"),
    (["run", "--steps", "0"], "steps"),
    (["run", "--steps", "1.5"], "steps"),
    (["run", "--horizon", "-1"], "horizon"),
    (["run", "--seed", str(2**63)], "seed"),
    (["run", "--group", ""], "group"),
    (["run", "--group", "v"], "group"),
    (["run", "--objective", "IG"], "objective"),
    (["run", "--trials"], "argument --trials"),
    (["table2", "--trials", "x"], "trials"),
    (["table2", "--horizon", "99"], "horizon"),
    (["table2", "--seed", "-5"], "seed"),
    (["table2", "--resume", "--overwrite"], "resume"),
    (["sweep", "--horizons", ""], "horizons"),
    (["sweep", "--horizons", ",,"], "horizons"),
    (["sweep", "--horizons", "1,2,1"], "horizons"),
    (["sweep", "--horizons", "1,two"], "horizons"),
    (["sweep", "--horizons", "1,51"], "horizons"),
    (["sweep", "--horizons", "1", "--groups", ""], "groups"),
    (["sweep", "--horizons", "1", "--groups", "I,I"], "groups"),
    (["sweep", "--horizons", "1", "--groups", "I,VI"], "groups"),
    (["sweep", "--horizons", "1", "--objective", "entropy"], "objective"),
    (["sweep", "--horizons", "1", "--steps", "zero"], "steps"),
    (["sweep", "--horizons", "1", "--resume", "--overwrite"], "resume"),
    (["bench", "--trials", "3"], "unrecognized arguments"),
    (["plan"], "the following arguments are required"),
]


@pytest.mark.parametrize("argv, field", BAD_FLAGS, ids=[" ".join(a) for a, _ in BAD_FLAGS])
def test_bad_flags(tmp_path, capsys, argv, field):
    out_dir = tmp_path / "out"
    extra = [] if argv[0] == "plan" else ["--out", out_dir]
    rc, out, err = call([*argv, *extra], capsys)
    assert rc == 2 and out == ""
    line = one_error_line(err, "")
    assert field in line, line
    assert not out_dir.exists()


@pytest.mark.parametrize(
    "command", [["run"], ["table2"], ["sweep", "--horizons", "1,2"], ["bench", "--quick"]]
)
def test_bad_output_paths(tmp_path, capsys, command):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out_dir, text in [
        (a_file, "exists and is not a directory"),
        (a_file / "sub", "cannot create directory"),
        ("", "an output directory is required"),
        ("   ", "an output directory is required"),
    ]:
        rc, out, err = call(
            [*command, *(TINY[:2] if command[0] != "bench" else []), "--out", out_dir], capsys
        )
        assert rc == 2 and out == ""
        assert text in one_error_line(err, "out")
    assert a_file.read_text() == "x"
    assert tree(tmp_path) == ["file"]


def test_read_only_output_directory(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        try:
            (ro / "probe").touch()
        except OSError:
            pass
        else:
            pytest.skip(
                "this user (root) can write into a mode-0500 directory; "
                "the write probe is covered by the path-under-a-file case"
            )
        rc, out, err = call(["run", *TINY, "--out", ro], capsys)
        assert rc == 2 and out == ""
        assert "cannot write in" in one_error_line(err, "out")
        rc, _, err = call(["run", *TINY, "--out", ro / "new"], capsys)
        assert rc == 2
        one_error_line(err, "out")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize(
    "argv, field, dims",
    [
        (["run", "--trials", "1000000000", "--steps", "1000000"], "trials", "N*K"),
        (["table2", "--trials", "100000000", "--steps", "100000"], "trials", "N*K"),
        (
            ["sweep", "--horizons", "1,2,3", "--trials", "100000000", "--steps", "100000"],
            "trials",
            "G*N*K",
        ),
        (
            ["sweep", "--grid", "sigma_r=1e-4,8e-4", "--trials", "100000000", "--steps", "100000"],
            "trials",
            "G*N*K",
        ),
        (
            [
                "sweep",
                "--grid",
                "sigma_r=1e-4,8e-4",
                "--metrics-only",
                "--trials",
                str(10**15),
                "--steps",
                "100",
            ],
            "trials",
            "G*N",
        ),
        (
            ["run", "--chunk-size", "1000", "--trials", "1000000000", "--steps", "1000000"],
            "trials",
            "N*K",
        ),
        (["run", "--metrics-only", "--trials", str(10**15)], "trials", "N"),
    ],
)
def test_sizes_that_cannot_fit_in_memory(tmp_path, capsys, argv, field, dims):
    out_dir = tmp_path / "out"
    rc, out, err = call([*argv, "--out", out_dir], capsys)
    assert rc == 2 and out == ""
    line = one_error_line(err, field)
    floats = 3 if dims in ("N", "G*N") else 34
    assert "GiB" in line and f" ({dims}*{floats}*8 bytes)" in line and "available" in line
    assert not out_dir.exists()


def test_memory_estimate():
    assert inputs.STEP_FLOATS == 34
    assert inputs.check_memory(200, 100, available=2**40) == 200 * 100 * 34 * 8
    with pytest.raises(ValidationError, match="^steps: 2 x 3 x 4 trial-steps"):
        inputs.check_memory(3, 4, grid=2, field="steps", available=100)
    avail = inputs.available_memory_bytes()
    assert avail is None or avail > 0


class _Stdin:
    """A text stdin with a binary ``buffer`` (as ``sys.stdin`` has)."""

    def __init__(self, data: bytes):
        self.buffer = io.BytesIO(data)


BAD_PLAN = [
    ("huge", b"{" + b" " * (inputs.MAX_INPUT_BYTES + 10) + b"}", "larger than the input limit"),
    ("deep", b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    ("non_utf8", b'{"objective": "\xff\xfe"}', "not UTF-8"),
    ("huge_int", b'{"horizon": ' + b"7" * 5000 + b"}", "invalid JSON"),
    ("duplicate_key", b'{"horizon": 2, "horizon": 3}', "appears twice"),
    ("empty", b"", "invalid JSON"),
    ("not_object", b"[1, 2]", "must hold a JSON object"),
]


@pytest.mark.parametrize("name, data, text", BAD_PLAN, ids=[b[0] for b in BAD_PLAN])
def test_bad_plan_input_stdin_and_file(tmp_path, capsys, monkeypatch, name, data, text):
    monkeypatch.setattr(sys, "stdin", _Stdin(data))
    rc, out, err = call(["plan", "-"], capsys)
    assert rc == 2 and out == ""
    assert text in one_error_line(err, "<stdin>")
    f = tmp_path / "p.json"
    f.write_bytes(data)
    rc, out, err = call(["plan", f], capsys)
    assert rc == 2 and out == ""
    assert text in one_error_line(err, str(f))


def test_bad_plan_values_name_the_field(tmp_path, capsys):
    base = dict(
        objective="ig",
        horizon=2,
        uav_state=[0.0, 50.0, 30.0, 0.0],
        target_mean=[0.0, 0.0, 15.0, 0.0],
        target_cov=np.eye(4).tolist(),
    )
    cases = [
        ({"params": {"sigma_r": 10**400}}, "params.sigma_r"),
        ({"horizon": 10**300}, "horizon"),
        ({"uav_state": [0.0, 0.0, 30.0]}, "uav_state"),
        ({"target_mean": [[[[[[0.0]]]]]] * 4}, "target_mean[0]"),
        ({"warm_start": [[0.0, 0.0]]}, "warm_start"),
        ({"params": {"v_min": 40.0}}, "params.v_min"),
    ]
    for changes, field in cases:
        f = tmp_path / "p.json"
        f.write_text(json.dumps({**base, **changes}))
        rc, out, err = call(["plan", f], capsys)
        assert rc == 2 and out == ""
        one_error_line(err, field)


# --------------------------------------------------------------------------- checkpoints


def test_unit_round_trip_and_corruption(tmp_path):
    units = tmp_path / ".units"
    settings = {"group": "I", "trials": 2, "params": {"sigma_r": 1e-4}}
    arrays = {"error": np.arange(6.0).reshape(2, 3), "uav": np.ones((3, 4))}
    meta = {"avg": 1.25, "rows": [1, 2]}
    key = save_unit(units, settings, "1.0", arrays, meta)
    assert key == unit_key(settings, "1.0") and len(key) == 32
    assert unit_key({**settings, "trials": 3}, "1.0") != key
    assert unit_key(settings, "1.1") != key  # the version is keyed
    unit = load_unit(units, settings, "1.0")
    assert unit.meta == meta
    for k, v in arrays.items():
        np.testing.assert_array_equal(unit.arrays[k], v)
    assert unit_state(units, key) == ("ok", "")
    assert load_unit(units, {**settings, "trials": 3}, "1.0") is None
    npz, rec = units / f"{key}.npz", units / f"{key}.json"
    good = npz.read_bytes()
    # truncated, bit-flipped, missing arrays; a broken or edited record: never trusted
    for damage in (
        lambda: npz.write_bytes(good[: len(good) // 2]),
        lambda: npz.write_bytes(good[:-1] + bytes([good[-1] ^ 1])),
        lambda: npz.unlink(),
        lambda: rec.write_text(rec.read_text()[:-10]),
        lambda: rec.write_text(rec.read_text().replace('"trials": 2', '"trials": 9')),
    ):
        save_unit(units, settings, "1.0", arrays, meta)
        damage()
        assert load_unit(units, settings, "1.0") is None
        assert unit_state(units, key)[0] == "corrupt"
    rec.unlink()
    assert unit_state(units, key)[0] == "missing"
    with pytest.raises(ValueError):  # non-finite meta is never saved
        save_unit(units, {"x": 1}, "1.0", arrays, {"v": float("nan")})


def test_unit_store_guards_the_directory(tmp_path):
    settings = {"trials": 2, "steps": 3, "planner": {"iterations": 20}}
    store = UnitStore(tmp_path, "table2", settings, "1.0")
    store.save({"cell": 1}, {"a": np.zeros(2)}, {})
    assert checkpoint.saved_units(tmp_path) == 1
    with pytest.raises(ValidationError, match="^out: .*--resume.*--overwrite"):
        UnitStore(tmp_path, "table2", settings, "1.0")
    with pytest.raises(ValidationError, match="^steps: .* has 3, requested 4"):
        UnitStore(tmp_path, "table2", {**settings, "steps": 4}, "1.0", resume=True)
    with pytest.raises(ValidationError, match="^planner.iterations: .* has 20, requested 5"):
        UnitStore(
            tmp_path, "table2", {**settings, "planner": {"iterations": 5}}, "1.0", resume=True
        )
    with pytest.raises(ValidationError, match="^version: "):
        UnitStore(tmp_path, "table2", settings, "2.0", resume=True)
    with pytest.raises(ValidationError, match="^study: "):
        UnitStore(tmp_path, "sweep", settings, "1.0", resume=True)
    with pytest.raises(ValidationError, match="^resume: "):
        UnitStore(tmp_path, "table2", settings, "1.0", resume=True, overwrite=True)
    again = UnitStore(tmp_path, "table2", settings, "1.0", resume=True)
    assert again.load({"cell": 1}) is not None
    fresh = UnitStore(tmp_path, "table2", settings, "1.0", overwrite=True)
    assert fresh.load({"cell": 1}) is None
    fresh.finish()
    assert tree(tmp_path) == []


# --------------------------------------------------------------------------- non-finite


def test_first_nonfinite_finds_the_earliest_step():
    traj = {
        "truth": np.zeros((3, 5, 4)),
        "estimate_cov": np.zeros((3, 5, 4, 4)),
        "error": np.zeros((3, 5)),
        "plan_value": np.zeros((3, 5)),
    }
    assert first_nonfinite(traj) is None
    traj["error"][0, 4] = np.nan  # late step, first trial
    traj["estimate_cov"][2, 1, 3, 2] = np.inf  # earlier step, last trial
    traj["plan_value"][1, 1] = -np.inf  # same step, lower trial, later field
    where = first_nonfinite(traj)
    assert (where.step, where.trial, where.field, where.grid) == (1, 1, "plan_value", None)
    assert where.value == -np.inf
    traj["truth"][1, 1, 0] = np.nan  # same step and trial, earlier field
    assert first_nonfinite(traj).field == "truth"
    grid = {k: np.stack([np.zeros_like(v), v]) for k, v in traj.items()}  # (G, N, K, ...)
    where = first_nonfinite(grid)
    assert (where.grid, where.trial, where.step, where.field) == (1, 1, 1, "truth")
    with pytest.raises(
        NonFiniteError,
        match="^cell X: non-finite value at grid point 1, trial 1, step 1, field truth",
    ):
        check_finite(grid, "cell X")


NAN_OBJECTIVE = """
import sys, jax, jax.numpy as jnp
import igtrack_jax as ig
from igtrack_jax.objectives import ig_objective

def nan_after_start(actions, mean, cov, uav_state, horizon, params):
    J = ig_objective(actions, mean, cov, uav_state, horizon, params)
    return jnp.where(uav_state[0] > 1.0, jnp.nan, J)   # from step 1 on

ig.register_objective("nan_after_start", nan_after_start, maximize=True)
from igtrack_jax.app.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_nonfinite_run_exits_3_naming_trial_and_step(tmp_path):
    out_dir = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            NAN_OBJECTIVE,
            "run",
            "--objective",
            "nan_after_start",
            *TINY,
            "--horizon",
            "2",
            "--out",
            out_dir,
        ],
        cwd=ROOT,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout == ""
    line = one_error_line(proc.stderr, "run (group I, objective nan_after_start, H = 2, seed 0)")
    assert "non-finite value at trial 0, step 1, field" in line
    assert tree(out_dir) == []  # nothing written, not even a temporary file


# --------------------------------------------------------------------------- interrupts


def _wait_for(predicate, proc, timeout=400.0):
    t0 = time.monotonic()
    while not predicate():
        if proc.poll() is not None:
            pytest.fail(f"finished before the signal: {proc.communicate()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("timed out waiting")
        time.sleep(0.05)


def test_sigterm_during_run_exits_143_and_writes_nothing(tmp_path):
    out_dir = tmp_path / "out"
    proc = igtrack("run", *TINY, "--horizon", "2", "--out", out_dir)
    _wait_for(out_dir.exists, proc)  # validated, directory made, now compiling/running
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err
    assert out == ""
    assert err.strip().splitlines() == [err.strip()]
    assert err.startswith("igtrack: interrupted by SIGTERM: no output file was written")
    assert tree(out_dir) == []


#: table2.json fields that are timings (they differ from run to run).
TIMING_CELL_KEYS = ("decision_time_s", "single_decision_latency_s", "compile_time_s", "run_time_s")
TIMING_RATIO_KEYS = ("amortised", "single_decision")


def without_timings(doc: dict) -> dict:
    doc = json.loads(json.dumps(doc))
    doc.pop("wall_time_s")
    for row in doc["cells"].values():
        for cell in row.values():
            for k in TIMING_CELL_KEYS:
                cell.pop(k)
    for r in doc["ratios"].values():
        for k in TIMING_RATIO_KEYS:
            r.pop(k)
    return doc


def _interrupt_after_two_units(proc, out_dir: Path) -> int:
    """SIGINT ``proc`` once two units are saved in ``out_dir``; check the exit status
    130, the one resume line, and that only ``.units/`` is left; returns the units
    saved."""
    units = out_dir / ".units"
    _wait_for(lambda: checkpoint.saved_units(out_dir) >= 2, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("igtrack: interrupted by SIGINT"), err
    assert "--resume" in lines[0] and str(units) in lines[0]
    # no final file, no temporary file: only the saved units and the manifest
    assert all(p.startswith(".units") for p in tree(out_dir)), tree(out_dir)
    return checkpoint.saved_units(out_dir)


# slow (the longest test of the suite, about 75 s on CI); the checkpoint units it resumes are
# shared with the grid sweep and chunked run tests below, which stay in CI
@pytest.mark.slow
def test_interrupted_table2_resumes_to_the_same_outputs(tmp_path, capsys, monkeypatch):
    out_dir = tmp_path / "t2"
    argv = ["table2", *TINY, "--horizon", "2", "--quiet", "--out", out_dir]
    proc = igtrack(*argv)
    units = out_dir / ".units"
    saved = _interrupt_after_two_units(proc, out_dir)
    assert 2 <= saved < 8
    before = tree(out_dir)

    # refused without --resume, or with different settings: exit 2, nothing touched
    rc, _, err = call(argv, capsys)
    assert rc == 2 and "--resume" in one_error_line(err, "out")
    rc, _, err = call([*argv, "--resume", "--seed", "1"], capsys)
    assert rc == 2 and "has 0, requested 1" in one_error_line(err, "seed")
    rc, _, err = call([*argv, "--resume", "--planner", "v0.1"], capsys)  # another planner
    every = PlannerConfig().hessian_every  # the default's, saved; v0.1 asks for 1
    assert rc == 2 and f"has {every}, requested 1" in one_error_line(err, "planner.hessian_every")
    assert tree(out_dir) == before

    # corrupt one saved unit (truncate its arrays): it is recomputed, the rest loaded
    victim = sorted(units.glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    from igtrack_jax.app import table2 as table2_study

    computed = []
    real_cell = table2_study._table2_cell
    monkeypatch.setattr(
        table2_study, "_table2_cell", lambda *a, **k: computed.append(a[:2]) or real_cell(*a, **k)
    )
    rc, _, err = call([*argv, "--resume"], capsys)
    assert rc == 0, err
    assert len(computed) == 8 - saved + 1
    assert sorted(tree(out_dir)) == sorted(TABLE2_FILES)  # .units/ removed

    # an uninterrupted run gives the same outputs (timings aside)
    ref_dir = tmp_path / "ref"
    rc, _, err = call(["table2", *TINY, "--horizon", "2", "--quiet", "--out", ref_dir], capsys)
    assert rc == 0, err
    with np.load(out_dir / "table2_errors.npz") as a, np.load(ref_dir / "table2_errors.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            assert a[k].tobytes() == b[k].tobytes(), k
    resumed = json.loads((out_dir / "table2.json").read_text())
    reference = json.loads((ref_dir / "table2.json").read_text())
    assert without_timings(resumed) == without_timings(reference)
    for name in (
        "trajectories_rectilinear.png",
        "trajectories_circular.png",
        "rmse_per_step.png",
    ):  # no timing drawn in these
        assert (out_dir / name).read_bytes() == (ref_dir / name).read_bytes(), name


# --------------------------------------------------------------------------- determinism


@pytest.mark.slow
def test_same_inputs_same_arrays_across_processes(tmp_path):
    dirs = [tmp_path / "a", tmp_path / "b"]
    procs = [
        igtrack(
            "run",
            "--group",
            "III",
            "--objective",
            "kf",
            *TINY,
            "--horizon",
            "2",
            "--seed",
            "7",
            "--quiet",
            "--out",
            d,
        )
        for d in dirs
    ]
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    with np.load(dirs[0] / "results.npz") as a, np.load(dirs[1] / "results.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
            assert a[k].tobytes() == b[k].tobytes(), k
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in dirs)
    for s in (sa, sb):
        for k in ("decision_time_s", "compile_time_s", "wall_time_s"):
            s.pop(k)
    assert sa == sb


# --------------------------------------------------------------------------- resume: chunks

#: A CLI whose chunk saves take 0.4 s, so that a signal lands between two chunks of a
#: tiny run (the closed loop of a chunk takes milliseconds).
SLOW_SAVES = """
import sys, time
from igtrack_jax.app import checkpoint
_save = checkpoint.ChunkUnits.save
def slow(self, tag, arrays):
    _save(self, tag, arrays)
    time.sleep(0.4)
checkpoint.ChunkUnits.save = slow
from igtrack_jax.app.cli import main
sys.exit(main(sys.argv[1:]))
"""

GRID = [
    "sweep",
    "--grid",
    "sigma_r=1e-4,8e-4",
    "--trials",
    "4",
    "--steps",
    "3",
    "--horizons",
    "2",
    "--chunk-size",
    "2",
    "--quiet",
]
GRID_FILES = [
    "sweep.csv",
    "sweep.json",
    "sweep.md",
    "sweep.npz",
    "sweep.pdf",
    "sweep.png",
    "sweep_paired.csv",
]


def _count_saves(monkeypatch):
    saves = []
    real = checkpoint.ChunkUnits.save
    monkeypatch.setattr(
        checkpoint.ChunkUnits,
        "save",
        lambda self, tag, arrays: saves.append(dict(tag)) or real(self, tag, arrays),
    )
    return saves


def _sweep_without_timings(path: Path) -> dict:
    doc = json.loads(path.read_text())
    for k in ("wall_time_s", "machine"):
        doc.pop(k)
    for row in doc["rows"]:
        row.pop("decision_time_s")
    for c in doc["calls"]:
        for k in ("compile_time_s", "compiled_now", "run_time_s", "decision_time_s"):
            c.pop(k)
    return doc


@pytest.mark.slow
def test_interrupted_grid_sweep_resumes_to_the_same_outputs(tmp_path, capsys, monkeypatch):
    out_dir = tmp_path / "grid"
    argv = [*GRID, "--out", out_dir]
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW_SAVES, *map(str, argv)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    units = out_dir / ".units"
    saved = _interrupt_after_two_units(proc, out_dir)
    assert 2 <= saved < 4  # 2 points x 2 chunks of trials

    # refused without --resume and with other settings; nothing touched
    before = tree(out_dir)
    rc, _, err = call(argv, capsys)
    assert rc == 2 and "--resume" in one_error_line(err, "out")
    rc, _, err = call([*argv, "--resume", "--chunk-size", "1"], capsys)
    assert rc == 2 and "has 2, requested 1" in one_error_line(err, "chunk_size")
    assert tree(out_dir) == before

    # a truncated chunk is recomputed, the others loaded
    victim = sorted(units.glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[:-7])
    saves = _count_saves(monkeypatch)
    rc, _, err = call([*argv, "--resume"], capsys)
    assert rc == 0, err
    assert len(saves) == 4 - saved + 1
    assert tree(out_dir) == GRID_FILES  # .units/ removed

    ref_dir = tmp_path / "ref"
    rc, _, err = call([*GRID, "--out", ref_dir], capsys)
    assert rc == 0, err
    with np.load(out_dir / "sweep.npz") as a, np.load(ref_dir / "sweep.npz") as b:
        assert sorted(a.files) == sorted(b.files) and "estimate_cov" in a.files
        for k in set(a.files) - {"decision_time_s"}:  # a timing
            assert a[k].tobytes() == b[k].tobytes(), k
    assert _sweep_without_timings(out_dir / "sweep.json") == _sweep_without_timings(
        ref_dir / "sweep.json"
    )


CHUNKED_RUN = [
    "run",
    "--trials",
    "5",
    "--steps",
    "3",
    "--horizon",
    "2",
    "--chunk-size",
    "2",
    "--metrics-only",
    "--quiet",
]


def test_interrupted_chunked_run_resumes_to_the_same_outputs(tmp_path, capsys, monkeypatch):
    """An interrupt (raised in-process after the second saved chunk) leaves the saved
    chunks only; ``--resume`` computes the third and writes what an uninterrupted run
    writes."""
    out_dir = tmp_path / "run"
    argv = [*CHUNKED_RUN, "--out", out_dir]
    real = checkpoint.ChunkUnits.save

    def interrupt_after_two(self, tag, arrays):
        real(self, tag, arrays)
        if checkpoint.saved_units(out_dir) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint.ChunkUnits, "save", interrupt_after_two)
    rc, out, err = call(argv, capsys)
    assert rc == 130 and out == ""
    line = err.strip()
    assert line.startswith(
        "igtrack: interrupted by SIGINT: no partial file was left; 2 finished units saved in"
    ), err
    assert line.endswith("--resume") and "\n" not in line
    assert all(p.startswith(".units") for p in tree(out_dir))
    monkeypatch.setattr(checkpoint.ChunkUnits, "save", real)

    saves = _count_saves(monkeypatch)
    rc, _, err = call([*argv, "--resume"], capsys)
    assert rc == 0, err
    assert [s["trials"] for s in saves] == [[4, 5]]  # only the missing chunk
    assert tree(out_dir) == ["summaries.npz", "summary.json"]

    ref_dir = tmp_path / "ref"
    rc, _, err = call([*CHUNKED_RUN, "--out", ref_dir], capsys)
    assert rc == 0, err
    with np.load(out_dir / "summaries.npz") as a, np.load(ref_dir / "summaries.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            assert a[k].tobytes() == b[k].tobytes(), k
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (out_dir, ref_dir))
    for s in (sa, sb):
        for k in ("decision_time_s", "compile_time_s", "wall_time_s"):
            s.pop(k)
    assert sa == sb


@pytest.mark.slow  # like the table2 resume test: shares its checkpoint units with the ones above
def test_interrupted_horizon_sweep_resumes_to_the_same_outputs(tmp_path, capsys, monkeypatch):
    """The horizon study saves one unit per group: interrupted after group I, the
    resumed run computes group III only and writes the uninterrupted run's arrays."""
    from igtrack_jax.app import sweep as sweep_study

    argv = ["sweep", "--horizons", "1,2", *TINY, "--groups", "I,III", "--quiet"]
    out_dir = tmp_path / "sw"
    real = UnitStore.save

    def interrupt_after_one(self, settings, arrays, meta):
        key = real(self, settings, arrays, meta)
        raise KeyboardInterrupt
        return key

    monkeypatch.setattr(UnitStore, "save", interrupt_after_one)
    rc, _, err = call([*argv, "--out", out_dir], capsys)
    assert rc == 130 and "1 finished unit saved" in err, err
    monkeypatch.setattr(UnitStore, "save", real)
    groups = []
    real_group = sweep_study._sweep_group
    monkeypatch.setattr(
        sweep_study, "_sweep_group", lambda g, *a, **k: groups.append(g) or real_group(g, *a, **k)
    )
    rc, _, err = call([*argv, "--out", out_dir, "--resume"], capsys)
    assert rc == 0, err
    assert groups == ["III"]
    ref_dir = tmp_path / "ref"
    rc, _, err = call([*argv, "--out", ref_dir], capsys)
    assert rc == 0, err
    assert sorted(tree(out_dir)) == sorted(tree(ref_dir))
    with np.load(out_dir / "sweep_errors.npz") as a, np.load(ref_dir / "sweep_errors.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            assert a[k].tobytes() == b[k].tobytes(), k


NAN_GRID = NAN_OBJECTIVE


@pytest.mark.slow
@pytest.mark.parametrize("mode", [[], ["--metrics-only"]], ids=["full", "metrics_only"])
def test_nonfinite_grid_sweep_exits_3_naming_point_trial_and_step(tmp_path, mode):
    out_dir = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            NAN_GRID,
            "sweep",
            "--grid",
            "sigma_r=1e-4,8e-4",
            "--objectives",
            "kf,nan_after_start",
            *TINY,
            "--horizons",
            "2",
            "--chunk-size",
            "1",
            *mode,
            "--out",
            out_dir,
        ],
        cwd=ROOT,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 3, proc.stderr
    line = one_error_line(
        proc.stderr,
        "grid sweep (objective nan_after_start, filter cmkf; group=I, sigma_r=0.0001, horizon=2)",
    )
    assert "non-finite value at grid point 0, trial 0, step 1, field plan_value" in line
    assert tree(out_dir) == []  # the kf chunks saved before are removed too
