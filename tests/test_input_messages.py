"""Error messages a user can act on: a ``--config`` that names nothing lists the
packaged configs, every unknown key of a run config is reported at once with its
nearest valid name, and a resume mismatch names every differing setting. Each bad
input exits 2 with one line naming the field (``igtrack run`` in this process,
before anything is compiled).

Oracles: the expected names written out by hand, ``difflib``'s nearest match as the
message quotes it, and the exit code and single stderr line of the command.
"""

from __future__ import annotations

import json

import pytest
from helpers import call, one_error_line

from igtrack_jax.app import checkpoint, inputs
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.params import ValidationError

PACKAGED = ["group_I", "group_II", "group_III", "group_IV"]


def error_of(fn, *args) -> ConfigError:
    with pytest.raises(ConfigError) as e:
        fn(*args)
    assert "\n" not in str(e.value)
    return e.value


def test_nearest_name():
    assert inputs.nearest_name("trails", inputs.RUN_KEYS) == "trials"
    assert inputs.nearest_name("sigma_rr", inputs.PARAM_FIELDS) == "sigma_r"
    assert inputs.nearest_name("colour", inputs.RUN_KEYS) is None


def test_every_unknown_key_at_once_with_its_nearest_name():
    text = (
        "trails = 5\ncolour = 'red'\ngroup = 'II'\n"
        "[params]\nsigma_rr = 1e-4\n[planner]\niteration = 3\n"
    )
    err = error_of(inputs.parse_run_toml, text, "run.toml")
    assert err.field == "trails, colour, params.sigma_rr, planner.iteration"
    msg = err.message
    assert msg.startswith("unknown 4 keys in run.toml: ")
    assert "'trails' (did you mean 'trials'?)" in msg
    assert "'colour' (no close match)" in msg
    assert "'params.sigma_rr' (did you mean 'params.sigma_r'?)" in msg
    assert "'planner.iteration' (did you mean 'planner.iterations'?)" in msg


def test_unknown_keys_come_before_bad_values():
    """A bad value beside an unknown key: the unknown key is what is reported."""
    err = error_of(inputs.parse_run_toml, "trials = 0\nseeds = 3\n", "run.toml")
    assert err.field == "seeds" and "did you mean 'seed'?" in err.message


def test_one_unknown_key_keeps_its_field():
    err = error_of(inputs.parse_run_toml, "horizn = 4\n", "run.toml")
    assert err.field == "horizn"
    assert err.message == "unknown key in run.toml: 'horizn' (did you mean 'horizon'?)"


def test_unknown_plan_parameter_names_the_nearest():
    problem = {
        "objective": "ig",
        "horizon": 3,
        "uav_state": [0, 50, 30, 0],
        "target_mean": [300, 0, 15, 0],
        "target_cov": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "params": {"altitud": 100},
    }
    err = error_of(inputs.parse_plan_input, json.dumps({"problems": [problem]}), "p.json")
    assert err.field == "problems[0].params.altitud"
    assert "did you mean 'problems[0].params.altitude'?" in err.message


def test_unknown_config_name_lists_the_packaged_ones():
    err = error_of(inputs.load_run_toml, "group_V")
    assert err.field == "group_V"
    assert "not a packaged config" in err.message
    for name in PACKAGED:
        assert name in err.message
    err = error_of(inputs.load_run_toml, "grup_III")
    assert "did you mean 'group_III'?" in err.message


def test_cli_unknown_config_name(tmp_path, capsys):
    out = tmp_path / "out"
    rc, stdout, stderr = call(["run", "--config", "group_V", "--out", out], capsys)
    assert rc == 2 and stdout == ""
    line = one_error_line(stderr, "group_V", at_start=True)
    assert ", ".join(PACKAGED) in line
    assert not out.exists()


def test_cli_every_unknown_toml_key(tmp_path, capsys):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("trails = 5\n[planner]\nlerning_rate = 0.1\n")
    out = tmp_path / "out"
    rc, stdout, stderr = call(["run", "--config", cfg, "--out", out], capsys)
    assert rc == 2 and stdout == ""
    line = one_error_line(stderr, "trails, planner.lerning_rate", at_start=True)
    assert "did you mean 'trials'?" in line
    assert "did you mean 'planner.learning_rate'?" in line
    assert not out.exists()


def test_resume_mismatch_names_every_differing_setting(tmp_path):
    settings = {"trials": 2, "steps": 3, "seed": 0, "planner": {"iterations": 20}}
    checkpoint.UnitStore(tmp_path, "table2", settings, "1.0")
    wanted = {"trials": 5, "steps": 3, "seed": 1, "planner": {"iterations": 14}}
    with pytest.raises(ValidationError) as e:
        checkpoint.UnitStore(tmp_path, "table2", wanted, "1.0", resume=True)
    err = e.value
    assert err.field == "planner.iterations"  # the first, in sorted order
    assert "(3 settings differ)" in err.message
    assert "has 20, requested 14" in err.message
    assert "seed has 0, requested 1" in err.message
    assert "trials has 2, requested 5" in err.message
    assert "steps" not in err.message
    assert "\n" not in str(err)


def test_resume_mismatch_of_one_setting_reads_as_before(tmp_path):
    settings = {"trials": 2, "steps": 3}
    checkpoint.UnitStore(tmp_path, "table2", settings, "1.0")
    with pytest.raises(ValidationError) as e:
        checkpoint.UnitStore(tmp_path, "table2", {"trials": 2, "steps": 4}, "1.0", resume=True)
    assert e.value.field == "steps"
    assert "differ" not in e.value.message and "has 3, requested 4;" in e.value.message
