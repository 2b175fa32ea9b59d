"""Unit tests of the input validators (igtrack_jax.config); no compilation involved.

Oracles: the rules of docs/theory.md written out by hand (which values must
be accepted, which rejected, and which field each error must name), and the group
table of docs/theory.md for the packaged configs (exact float equality: the TOML
files must reproduce the presets bit for bit).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from igtrack_jax import params as P
from igtrack_jax.app import inputs as C
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.params import PARAM_FIELDS, Config, PlannerConfig, ValidationError
from igtrack_jax.scenarios import GROUPS, group_params

REPO = Path(__file__).resolve().parents[1]
P0 = [[100.0, 0, 0, 0], [0, 100.0, 0, 0], [0, 0, 25.0, 0], [0, 0, 0, 25.0]]


def problem(**changes):
    base = dict(
        objective="ig",
        horizon=3,
        uav_state=[0.0, 50.0, 30.0, 0.0],
        target_mean=[0.0, 0.0, 15.0, 0.0],
        target_cov=P0,
    )
    base.update(changes)
    return base


def field_of(fn, *args, **kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        fn(*args, **kwargs)
    err = info.value
    assert str(err) == f"{err.field}: {err.message}"
    assert "\n" not in str(err)
    return err.field


# --------------------------------------------------------------------------- error type


def test_config_error_is_value_error_with_field_prefix():
    err = ConfigError("params.sigma_r", "must be > 0, got -1")
    assert isinstance(err, ValueError)
    assert str(err) == "params.sigma_r: must be > 0, got -1"
    assert (err.field, err.message) == ("params.sigma_r", "must be > 0, got -1")


# --------------------------------------------------------------------------- params


@pytest.mark.parametrize("name", P.POSITIVE_PARAMS)
@pytest.mark.parametrize("value", [0, -1.0])
def test_positive_params_reject_zero_and_negative(name, value):
    assert field_of(C.check_params, {name: value}) == f"params.{name}"


@pytest.mark.parametrize("name", P.NONNEGATIVE_PARAMS)
def test_nonnegative_params(name):
    assert C.check_params({name: 0}) == {name: 0.0}
    assert field_of(C.check_params, {name: -1e-9}) == f"params.{name}"


@pytest.mark.parametrize(
    "bad", [None, True, False, "1e-4", [1e-4], {"v": 1}, math.nan, math.inf, -math.inf]
)
def test_param_values_must_be_finite_numbers(bad):
    with pytest.raises(ConfigError) as info:
        C.check_params({"sigma_r": bad})
    assert info.value.field == "params.sigma_r"
    if bad is None:
        assert "null" in info.value.message


def test_every_params_field_has_a_rule_and_valid_values_pass():
    assert set(P.POSITIVE_PARAMS) | set(P.NONNEGATIVE_PARAMS) == set(PARAM_FIELDS)
    good = dict(
        dt=0.25,
        altitude=80,
        g=9.8,
        sigma_r=2e-4,
        sigma_phi=0.01,
        v_min=20,
        v_max=40,
        accel_max=3,
        bank_max=1.2,
        q_filter=2,
        q_truth=0,
        eps=0.5,
    )
    out = C.check_params(good)
    assert out == {k: float(v) for k, v in good.items()}
    assert all(type(v) is float for v in out.values())


def test_unknown_param_rejected_by_name():
    assert field_of(C.check_params, {"sigma_x": 1.0}) == "params.sigma_x"
    assert (
        field_of(C.check_params, {"sigma_x": 1.0}, field="problems[3].params")
        == "problems[3].params.sigma_x"
    )


def test_params_must_be_a_mapping():
    assert field_of(C.check_params, [1, 2]) == "params"


def test_bank_max_below_right_angle():
    assert C.check_params({"bank_max": 1.5}) == {"bank_max": 1.5}
    assert field_of(C.check_params, {"bank_max": math.pi / 2}) == "params.bank_max"
    assert field_of(C.check_params, {"bank_max": 2.0}) == "params.bank_max"


def test_inverted_speed_bounds_name_the_field_that_was_set():
    # defaults v_min = 25, v_max = 35 (docs/theory.md)
    assert field_of(C.check_params, {"v_min": 40}) == "params.v_min"
    assert field_of(C.check_params, {"v_max": 20}) == "params.v_max"
    assert field_of(C.check_params, {"v_min": 30, "v_max": 28}) == "params.v_min"
    assert field_of(C.check_params, {"v_min": 30, "v_max": 30}) == "params.v_min"
    assert C.check_params({"v_min": 34.9}) == {"v_min": 34.9}
    with pytest.raises(ConfigError, match=r"v_max \(35\)"):
        C.check_params({"v_min": 40})


def test_resolve_params_applies_overrides_on_the_group():
    p = C.resolve_params({"sigma_r": 3e-4, "altitude": 120}, group="IV")
    ref = group_params("IV")
    assert float(p.sigma_r) == 3e-4 and float(p.altitude) == 120.0
    assert float(p.sigma_phi) == float(ref.sigma_phi) == 1e-2 * math.pi
    assert float(p.q_filter) == 5.0
    assert p.sigma_r.dtype == np.float64
    assert field_of(C.resolve_params, {}, group="V") == "group"


# --------------------------------------------------------------------------- scalars


@pytest.mark.parametrize("value", [1, 6, 50, np.int64(7)])
def test_horizon_accepts(value):
    assert C.check_horizon(value) == int(value)


@pytest.mark.parametrize("value", [0, -1, 51, 2.0, True, "3", None])
def test_horizon_rejects(value):
    assert field_of(C.check_horizon, value) == "horizon"


def test_seed_bounds():
    assert C.check_seed(0) == 0 and C.check_seed(2**63 - 1) == 2**63 - 1
    assert field_of(C.check_seed, -1) == "seed"
    assert field_of(C.check_seed, 2**63) == "seed"


@pytest.mark.parametrize("text", ["abc", "2.5", "", " ", "1e3", "0x10"])
def test_parse_int_text_rejects(text):
    assert field_of(C.parse_int_text, text, "trials", minimum=1) == "trials"


def test_parse_int_text_accepts_and_checks_range():
    assert C.parse_int_text(" 12 ", "steps", minimum=1) == 12
    assert field_of(C.parse_int_text, "0", "steps", minimum=1) == "steps"


def test_objective_and_group_names():
    assert C.check_objective("ig") == "ig" and C.check_objective("kf") == "kf"
    for bad in ["IG", "trace", "", None, 1]:
        assert field_of(C.check_objective, bad) == "objective"
    for g in GROUPS:
        assert C.check_group(g) == g
    for bad in ["V", "i", "1", None]:
        assert field_of(C.check_group, bad, "problems[0].group") == "problems[0].group"


def test_horizon_list():
    assert C.parse_horizon_list("1,2,10") == [1, 2, 10]
    assert C.parse_horizon_list(" 3 , 1 ") == [3, 1]
    assert C.parse_horizon_list(",".join(map(str, range(1, 11)))) == list(range(1, 11))
    for bad in ["", " ", "1,,2", "1,", "0", "-1", "1,x", "2.5", "1,1", "51"]:
        assert field_of(C.parse_horizon_list, bad) == "horizons", bad


def test_group_list():
    assert C.parse_group_list("I,III") == ["I", "III"]
    for bad in ["", "I,V", "I,,II", "I,I", "i"]:
        assert field_of(C.parse_group_list, bad) == "groups", bad


# --------------------------------------------------------------------------- covariance


def test_covariance_accepts_pd_and_symmetrises_roundoff():
    P = np.array(P0) + 0.3 * np.eye(4)
    P[0, 1], P[1, 0] = 5.0, 5.0 + 1e-10  # JSON round-off level asymmetry
    out = C.check_covariance(P.tolist())
    np.testing.assert_array_equal(out, out.T)
    assert out[0, 1] == pytest.approx(5.0, abs=1e-9)


@pytest.mark.parametrize(
    "make",
    [
        lambda: np.diag([100.0, 100.0, 25.0, -1.0]),  # indefinite
        lambda: np.diag([100.0, 100.0, 25.0, 0.0]),  # singular
        lambda: np.outer([1.0, 2, 3, 4], [1.0, 2, 3, 4]),  # rank one
        lambda: np.array(P0) + np.triu(np.ones((4, 4)), 1),  # asymmetric
    ],
)
def test_covariance_rejects(make):
    assert (
        field_of(C.check_covariance, make().tolist(), "problems[2].target_cov")
        == "problems[2].target_cov"
    )


def test_covariance_shape_and_entries():
    assert field_of(C.check_covariance, P0[:3]) == "target_cov"
    assert field_of(C.check_covariance, [row[:3] for row in P0]) == "target_cov[0]"
    bad = [list(r) for r in P0]
    bad[2][3] = None
    assert field_of(C.check_covariance, bad) == "target_cov[2][3]"
    assert field_of(C.check_covariance, "eye") == "target_cov"


# --------------------------------------------------------------------------- plan input


def test_single_problem():
    (p,) = C.parse_plan_input(json.dumps(problem()), "p.json")
    assert (p.objective, p.horizon, p.warm_start) == ("ig", 3, None)
    np.testing.assert_array_equal(p.uav_state, [0, 50, 30, 0])
    np.testing.assert_array_equal(p.target_cov, np.array(P0))
    assert float(p.params.sigma_r) == float(group_params("I").sigma_r)  # default group I


def test_problem_list_keeps_order_and_params():
    probs = [
        problem(),
        problem(objective="kf", horizon=2, params={"sigma_r": 8e-4}),
        problem(warm_start=[[1, 0.1], [2, 0.2], [3, 0.3]]),
    ]
    out = C.parse_plan_input(json.dumps({"problems": probs}))
    assert [(p.objective, p.horizon) for p in out] == [("ig", 3), ("kf", 2), ("ig", 3)]
    assert float(out[1].params.sigma_r) == 8e-4 and float(out[0].params.sigma_r) == 1e-4
    np.testing.assert_array_equal(out[2].warm_start, [[1, 0.1], [2, 0.2], [3, 0.3]])


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(objective="mi"), "objective"),
        (dict(horizon=0), "horizon"),
        (dict(horizon=3.5), "horizon"),
        (dict(uav_state=[0, 0, 30]), "uav_state"),
        (dict(uav_state=[0, 0, 0, 0]), "uav_state[2]"),
        (dict(uav_state=[0, 0, -30, 0]), "uav_state[2]"),
        (dict(uav_state=[0, None, 30, 0]), "uav_state[1]"),
        (dict(target_mean=[0, 0, 15]), "target_mean"),
        (dict(target_mean=[0, 0, "15", 0]), "target_mean[2]"),
        (dict(target_cov=np.diag([1.0, 1, 1, -1]).tolist()), "target_cov"),
        (dict(params={"sigma_r": -1e-4}), "params.sigma_r"),
        (dict(params={"sigma_r": None}), "params.sigma_r"),
        (dict(params={"v_min": 50}), "params.v_min"),
        (dict(params={"colour": 1}), "params.colour"),
        (dict(params=3), "params"),
        (dict(warm_start=[[0, 0]] * 2), "warm_start"),  # horizon is 3
        (dict(warm_start=[[0, 0, 0]] * 3), "warm_start[0]"),
        (dict(extra=1), "extra"),
    ],
)
def test_problem_errors_name_the_field(changes, field):
    single = json.dumps(problem(**changes))
    assert field_of(C.parse_plan_input, single) == field
    many = json.dumps({"problems": [problem(), problem(), problem(**changes)]})
    assert field_of(C.parse_plan_input, many) == f"problems[2].{field}"


@pytest.mark.parametrize("key", C.PROBLEM_REQUIRED)
def test_required_problem_keys(key):
    p = problem()
    del p[key]
    assert field_of(C.parse_plan_input, json.dumps(p)) == key


def test_plan_input_structure_errors():
    assert field_of(C.parse_plan_input, '{"objective": "ig",', "in.json") == "in.json"
    assert field_of(C.parse_plan_input, "", "-") == "<stdin>"
    assert field_of(C.parse_plan_input, "[1, 2]", "in.json") == "in.json"
    assert field_of(C.parse_plan_input, '{"problems": []}') == "problems"
    assert field_of(C.parse_plan_input, '{"problems": {}}') == "problems"
    assert field_of(C.parse_plan_input, '{"problems": [1]}') == "problems[0]"
    assert field_of(C.parse_plan_input, json.dumps({"problems": [problem()], "x": 1})) == "x"
    with pytest.raises(ConfigError, match=r"invalid JSON: .* line 1 column"):
        C.parse_plan_input("{bad", "in.json")


def test_nan_in_json_rejected():
    # Python's json accepts NaN; the validator must not.
    text = json.dumps(problem()).replace("[0.0, 0.0, 15.0, 0.0]", "[0.0, NaN, 15.0, 0.0]")
    assert field_of(C.parse_plan_input, text) == "target_mean[1]"


# --------------------------------------------------------------------------- TOML


GOOD_TOML = """
group = "III"
objective = "kf"
horizon = 4
trials = 10
steps = 20
seed = 7

[params]
sigma_r = 2e-4
altitude = 120

[planner]
iterations = 15
learning_rate = 0.1
"""


def test_parse_run_toml_and_resolve():
    values = C.parse_run_toml(GOOD_TOML, "cfg.toml")
    s = C.resolve_run(values)
    assert (s.group, s.objective, s.horizon, s.trials, s.steps, s.seed) == (
        "III",
        "kf",
        4,
        10,
        20,
        7,
    )
    assert dict(s.params) == {"sigma_r": 2e-4, "altitude": 120.0}
    assert s.config() == Config(
        objective="kf",
        max_horizon=4,
        trials=10,
        steps=20,
        planner=PlannerConfig(iterations=15, learning_rate=0.1),
    )
    d = s.to_dict()
    assert d["params"]["sigma_r"] == 2e-4 and d["params"]["q_filter"] == 5.0  # group III
    assert d["planner"]["iterations"] == 15 and d["planner"]["learning_rate"] == 0.1
    assert set(d["params"]) == set(PARAM_FIELDS)
    json.dumps(d, allow_nan=False)  # plain JSON types only


def test_resolve_precedence_defaults_file_flags():
    s = C.resolve_run()
    assert (s.group, s.objective, s.horizon, s.trials, s.steps, s.seed) == (
        "I",
        "ig",
        6,
        200,
        100,
        0,
    )  # docs/theory.md defaults
    assert s.config().planner.iterations == PlannerConfig().iterations
    file_values = C.parse_run_toml('group = "II"\nseed = 3\ntrials = 5\n')
    s = C.resolve_run(file_values, dict(seed=9, horizon=None, group=None))
    assert (s.group, s.trials, s.seed, s.horizon) == ("II", 5, 9, 6)
    assert field_of(C.resolve_run, {}, dict(trials=0)) == "trials"
    assert field_of(C.resolve_run, {}, dict(group="V")) == "group"


def test_resolve_checks_merged_speed_bounds():
    values = C.parse_run_toml("[params]\nv_min = 40\n")  # fine alone, inverted vs default
    assert field_of(C.resolve_run, values) == "params.v_min"


@pytest.mark.parametrize(
    "text, field",
    [
        ("colour = 1\n", "colour"),
        ("[params]\nsigma_x = 1\n", "params.sigma_x"),
        ("[params]\nsigma_r = -1e-4\n", "params.sigma_r"),
        ("[params]\nsigma_r = nan\n", "params.sigma_r"),
        ("[params]\nsigma_r = '1e-4'\n", "params.sigma_r"),
        ("[params]\nv_min = 30\nv_max = 20\n", "params.v_min"),
        ("params = 3\n", "params"),
        ("[planner]\nsteps = 3\n", "planner.steps"),
        ("[planner]\niterations = -1\n", "planner.iterations"),
        ("[planner]\nlearning_rate = -0.1\n", "planner.learning_rate"),
        ("planner = 1\n", "planner"),
        ("horizon = '6'\n", "horizon"),
        ("horizon = 0\n", "horizon"),
        ("trials = 0\n", "trials"),
        ("steps = 1.5\n", "steps"),
        ("seed = -1\n", "seed"),
        ("objective = 'mi'\n", "objective"),
        ("group = 'V'\n", "group"),
        ("group = \n", "run.toml"),
        ("[params\n", "run.toml"),
    ],
)
def test_toml_errors(text, field):
    assert field_of(C.parse_run_toml, text, "run.toml") == field


def test_toml_unknown_key_message_names_file():
    with pytest.raises(ConfigError, match=r"unknown key in run\.toml"):
        C.parse_run_toml("colour = 1\n", "run.toml")


def test_load_run_toml_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    assert field_of(C.load_run_toml, missing) == str(missing)
    assert field_of(C.load_run_toml, tmp_path) == str(tmp_path)


# --------------------------------------------------------------------------- packaged configs


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_packaged_configs_reproduce_the_groups(group):
    path = C.packaged_config_path(group)
    assert path.name == f"group_{group}.toml" and path.is_file()
    s = C.resolve_run(C.load_run_toml(path))
    # docs/theory.md: the paper's sizes and the group's table row, exactly.
    assert (s.group, s.objective, s.horizon, s.trials, s.steps, s.seed) == (
        group,
        "ig",
        6,
        200,
        100,
        0,
    )
    expected = {k: float(v) for k, v in group_params(group)._asdict().items()}
    assert s.to_dict()["params"] == expected
    g = GROUPS[group]
    assert expected["sigma_r"] == g.sigma_r and expected["q_filter"] == g.q_filter
    # the browsable copy in the repository is the same file
    copy = REPO / "studies" / "configs" / f"group_{group}.toml"
    assert copy.read_bytes() == path.read_bytes()


def test_planner_presets_are_named_and_checked():
    """``PlannerConfig.preset`` returns the registered settings, ``preset_name`` finds
    them back (``None`` once a field changes), and an unknown name is a
    ValidationError naming the caller's field."""
    assert PlannerConfig.preset("default") == PlannerConfig()
    v01 = PlannerConfig.preset("v0.1")
    assert (v01.iterations, v01.dtype, v01.keep, v01.hessian_every, v01.hessian_update) == (
        20,
        "float64",
        None,
        1,
        "none",
    )
    assert PlannerConfig().preset_name == "default" and v01.preset_name == "v0.1"
    assert v01.replace(iterations=7).preset_name is None
    assert PlannerConfig(iterations=20).preset_name is None
    for bad in ("v0.2", "", None, 1):
        with pytest.raises(ValidationError) as e:
            PlannerConfig.preset(bad, "planner.preset")
        assert e.value.field == "planner.preset"
