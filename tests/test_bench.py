"""The benchmark (``igtrack bench``): one tiny run, its files and the shape of its results.

Timings are noisy (shared machines), so nothing here asserts on their magnitudes:
only that every number is finite and positive where a time or rate must be.
"""

import json
import math

import pytest

from igtrack_jax.app import bench
from igtrack_jax.app.common import PAPER_OBJECTIVES
from igtrack_jax.app.inputs import ConfigError

#: The whole module runs one quick benchmark (over a minute on 2 cores).
pytestmark = pytest.mark.slow

#: Smaller than quick mode: the batched runs double as the N = 4, H = 6 scaling point,
#: so the scaling adds two compilations (N = 2; H = 1).
TINY = bench.Sizes(
    trials=4,
    steps=3,
    latency_calls=5,
    reference_problems=3,
    jax_repeats=1,
    scaling_steps=3,
    scaling_trials=(2, 4),
    scaling_horizons=(1, 6),
    scaling_fixed_trials=4,
    fit_min_trials=2,
    objective_batch=8,
    objective_repeats=2,
    preset_repeats=1,
)

SECTIONS = (
    "version",
    "mode",
    "machine",
    "planner",
    "sizes",
    "versus_baseline",
    "engine",
    "latency",
    "reference",
    "scaling",
    "objective_evaluation",
    "cost_ratio",
    "targets",
    "files",
    "wall_time_s",
)


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    result = bench.run_bench(out, quick=True, quiet=True, _sizes=TINY)
    return out, result


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_files_exist(bench_run):
    out, r = bench_run
    for name in ("bench.json", "bench.md", "bench_scaling.png", "bench_scaling.pdf"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    assert (out / "bench_scaling.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "bench_scaling.pdf").read_bytes()[:5] == b"%PDF-"
    assert sorted(p.name for p in out.iterdir()) == sorted(r["files"])
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_json_matches_return_value(bench_run):
    out, result = bench_run
    data = json.loads((out / "bench.json").read_text())
    assert set(SECTIONS) <= set(data)
    assert data["engine"]["ig"]["decisions_per_s"] == result["engine"]["ig"]["decisions_per_s"]
    assert data["mode"] == "custom"


def test_engine_and_latency_numbers(bench_run):
    _, r = bench_run
    for o in PAPER_OBJECTIVES:
        e = r["engine"][o]
        assert e["decisions"] == TINY.trials * TINY.steps
        for key in (
            "decisions_per_s",
            "decision_time_s",
            "run_time_s",
            "first_run_time_s",
            "avg_tracking_error_m",
        ):
            assert _positive(e[key]), (o, key, e[key])
        assert math.isfinite(e["compile_time_s"]) and e["compile_time_s"] >= 0.0
        t = r["latency"][o]
        for key in ("median_s", "p90_s", "min_s", "mean_s", "first_call_s"):
            assert _positive(t[key]), (o, key)
        assert t["min_s"] <= t["median_s"] <= t["p90_s"] <= t["max_s"]
        assert t["calls"] == TINY.latency_calls


def test_reference_comparison(bench_run):
    _, r = bench_run
    for o in PAPER_OBJECTIVES:
        x = r["reference"][o]
        assert x["problems"] == TINY.reference_problems
        for key in ("speed_ratio", "median_value_ratio", "geometric_mean_value_ratio"):
            assert _positive(x[key]), (o, key)
        for side in ("jax", "scipy"):
            assert _positive(x[side]["decisions_per_s"]) and _positive(x[side]["mean_value"])
        assert 0.0 <= x["share_within_1pct"] <= 1.0
        # Both planners' values come from independent implementations of J.
        assert x["jax_value_check_max_rel_err"] < 1e-9


def test_scaling_fits(bench_run):
    _, r = bench_run
    sc = r["scaling"]
    assert [p["trials"] for p in sc["trials"]["points"]] == list(TINY.scaling_trials)
    assert [p["horizon"] for p in sc["horizon"]["points"]] == list(TINY.scaling_horizons)
    assert sc["trials"]["fit_over"] == [n for n in TINY.scaling_trials if n >= TINY.fit_min_trials]
    for axis in ("trials", "horizon"):
        assert math.isfinite(sc[axis]["exponent"])
        assert all(_positive(p["run_time_s"]) for p in sc[axis]["points"])


def test_cost_ratios(bench_run):
    _, r = bench_run
    cr = r["cost_ratio"]
    for key in (
        "per_decision_batched",
        "per_decision_single",
        "per_evaluation_value_and_grad",
        "per_evaluation_value",
    ):
        assert _positive(cr[key]), key
    ops = cr["paper"]["table1_operations_H6"]
    assert ops["ig"]["additions"] == 178 and ops["ig"]["multiplications"] == 354
    assert (
        ops["kf"]["additions"],
        ops["kf"]["multiplications"],
        ops["kf"]["sin"],
        ops["kf"]["cos"],
    ) == (1637, 3810, 6, 6)
    assert cr["paper"]["claim_time_ratio"] == 0.5


def test_versus_baseline(bench_run):
    """Section 0: the default planner and the v0.1 preset timed side by side, with
    their quality on the section-3 problems."""
    out, r = bench_run
    vs = r["versus_baseline"]
    assert vs["baseline_preset"] == "v0.1"
    for o in PAPER_OBJECTIVES:
        x = vs[o]
        for k in ("default", "v0.1"):
            assert _positive(x[k]["decisions_per_s"]) and _positive(x[k]["decisions_per_cpu_s"])
            assert len(x[k]["wall_s"]) == TINY.preset_repeats
            assert 0.0 <= x[k]["share_within_1pct"] <= 1.0
        assert _positive(x["speedup_wall"]) and _positive(x["speedup_cpu"])
        assert r["reference"][o]["baseline"]["preset"] == "v0.1"
    assert "## 0. Default planner vs the `v0.1` preset" in (out / "bench.md").read_text()
    assert "default vs v0.1" in bench.format_summary(r)


def test_machine_and_planner(bench_run):
    _, r = bench_run
    m = r["machine"]
    assert m["cpu_count"] >= 1 and m["devices"] and m["jax_version"] and m["dtype"] == "float64"
    assert r["planner"]["iterations"] >= 1 and r["planner"]["starts"] >= 1


def test_markdown_and_summary(bench_run):
    out, r = bench_run
    md = (out / "bench.md").read_text()
    assert "## Targets" in md and "Custom mode" in md
    for t in r["targets"]:
        assert t["target"] in md
        assert isinstance(t["met"], bool)
    assert {t["key"] for t in r["targets"]} == set(bench.TARGETS)
    assert "10,000 decisions/s" in md and "100x SciPy" in md and "2 ms" in md
    assert "15 s" in md and "exponent" in md
    summary = bench.format_summary(r)
    assert "targets met" in summary and "IG/KF" in summary


def test_out_must_not_be_a_file(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(ConfigError) as err:
        bench.run_bench(f, quick=True, quiet=True, _sizes=TINY)
    assert err.value.field == "out"


def test_operation_counts():
    ops = bench.paper_operation_counts(1)
    assert ops["ig"] == {"additions": 28, "multiplications": 59, "sin": 0, "cos": 0, "total": 87}
    assert ops["kf"]["total"] == 272 + 635 + 1 + 1


def test_multitarget_section(bench_run):
    """Section 7: the multi-target loop timed beside the single-target one; the share
    is the ratio of the two measured rates, and the target reads it."""
    out, r = bench_run
    mt = r["multitarget"]
    assert (mt["targets"], mt["pd"], mt["clutter_rate"]) == (3, 0.9, 1.0)
    assert set(mt["associations"]) == {"gnn", "jpda"}
    for x in mt["associations"].values():
        assert _positive(x["decisions_per_s"]) and _positive(x["single_target_decisions_per_s"])
        assert x["share_of_single"] == pytest.approx(
            x["decisions_per_s"] / x["single_target_decisions_per_s"], rel=1e-12
        )
        assert math.isfinite(x["mean_gospa_m"]) and x["mean_gospa_m"] > 0
    t = next(t for t in r["targets"] if t["key"] == "multitarget_share")
    assert t["met"] == all(
        x["share_of_single"] >= bench.TARGET_MULTI_SHARE for x in mt["associations"].values()
    )
    assert "## 7. Several targets beside one" in (out / "bench.md").read_text()
