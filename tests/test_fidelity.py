"""Fidelity to the paper: the initial belief the paper implies, and the comparison
statistic of our Table 2 against the paper's rows."""

from __future__ import annotations

import numpy as np
import pytest

import igtrack_jax as ig


@pytest.mark.parametrize("group", sorted(ig.GROUPS))
def test_group_presets_carry_identity_P0(group):
    """Every group's initial belief covariance is the 4x4 identity (exactly)."""
    np.testing.assert_array_equal(np.asarray(ig.group_scenario(group).P0), np.eye(4))


def test_comparison_statistic_by_hand():
    """mean, standard error (ddof 1) and the two-SE flag against a hand computation
    on the packaged paper table (group I, both objectives), rtol 1e-12."""
    import math
    import statistics

    from igtrack_jax.app.common import paper_table2
    from igtrack_jax.app.compare import compare_cell, mean_se

    paper = paper_table2()["groups"]["I"]["avg_tracking_error_m"]
    for obj, published in (("ig", 1.75), ("kf", 1.29)):
        rows = paper[obj]
        m = sum(rows) / len(rows)
        sd = math.sqrt(sum((r - m) ** 2 for r in rows) / (len(rows) - 1))
        got = mean_se(rows)
        assert got["n"] == 10
        assert got["mean"] == pytest.approx(m, rel=1e-12)
        assert got["sd"] == pytest.approx(statistics.stdev(rows), rel=1e-12)
        assert got["se"] == pytest.approx(sd / math.sqrt(10), rel=1e-12)
        assert round(got["mean"], 2) == published  # the paper's printed averages
    # Hand-made "ours": 4 trials with a known mean and se.
    ours = [1.0, 2.0, 3.0, 4.0]  # mean 2.5, sd sqrt(5/3), se sqrt(5/3)/2
    rows = paper["kf"]
    c = compare_cell(ours, rows)
    se_o = math.sqrt(5 / 3) / 2
    se_p = statistics.stdev(rows) / math.sqrt(10)
    comb = math.sqrt(se_o**2 + se_p**2)
    assert c["combined_se"] == pytest.approx(comb, rel=1e-12)
    assert c["z"] == pytest.approx((2.5 - statistics.fmean(rows)) / comb, rel=1e-12)
    assert c["matched"] == (abs(2.5 - statistics.fmean(rows)) <= 2 * comb)
    # a cell exactly at the paper's mean matches; one far away does not
    m = statistics.fmean(rows)
    assert compare_cell([m - 0.1, m + 0.1], rows)["matched"]
    assert not compare_cell([m + 10.0, m + 10.2], rows)["matched"]


@pytest.mark.slow
def test_timing_study_small(tmp_path):
    """``igtrack timing`` at a tiny size writes its table; the sequential solver's
    one-at-a-time evaluation gives the same decision as the vectorised one."""
    from igtrack_jax.app import cli, reference
    from igtrack_jax.app.common import PAPER_OBJECTIVES

    out = tmp_path / "timing"
    assert (
        cli.main(["timing", "--problems", "2", "--repeats", "2", "--quiet", "--out", str(out)]) == 0
    )
    import json

    r = json.loads((out / "timing.json").read_text())
    assert set(r["sequential"]) == set(PAPER_OBJECTIVES)
    assert len(r["ratio_ig_over_kf"]["sequential"]["values"]) == 2
    assert r["ratio_ig_over_kf"]["sequential"]["mean"] > 0
    assert "IG/KF" in (out / "timing.md").read_text()
    # the sequential mode changes the evaluation order only, not the decision
    p = ig.group_params("I")
    m, P, s = np.array([40.0, 10.0, 15.0, 0.0]), np.eye(4), np.array([0.0, 50.0, 30.0, 0.0])
    a = reference.solve(m, P, s, "kf", 3, p, single_start=True)
    b = reference.solve(m, P, s, "kf", 3, p, single_start=True, one_at_a_time=True)
    np.testing.assert_allclose(a.actions, b.actions, rtol=1e-9, atol=1e-12)
    assert a.nfev == b.nfev


@pytest.mark.slow
def test_sensitivity_grid_equals_separate_runs(tmp_path):
    """The sensitivity study at a tiny size: its grid points equal separate
    ``ig.run`` calls with the same settings and keys (two points: a Params field
    and a scenario knob), to 1e-9 relative; it writes its table and figures."""
    import json

    from igtrack_jax.app import sensitivity

    out = tmp_path / "sens"
    r = sensitivity.sensitivity(
        out,
        trials=3,
        steps=4,
        seed=0,
        horizon=2,
        settings=("q_filter", "p0_vel"),
        groups=("I", "III"),
        quiet=True,
    )
    assert json.loads((out / "sensitivity.json").read_text())["study"] == "sensitivity"
    assert (out / "sensitivity_I.png").is_file() and (out / "sensitivity_III.pdf").is_file()
    assert "Tornado" in (out / "sensitivity.md").read_text()
    assert not (out / ".units").exists()
    cfg = ig.Config(trials=3, steps=4, max_horizon=2)
    q = r["curves"]["I"]["q_filter"]["kf"]
    j = q["values"].index(0.3)
    sep = ig.run(
        ig.group_scenario("I"),
        ig.group_params("I", q_filter=0.3),
        cfg.replace(objective="kf"),
        seed=0,
    )
    np.testing.assert_allclose(q["mean_error_m"][j], sep.trajectory.error.mean(), rtol=1e-9)
    v = r["curves"]["III"]["p0_vel"]["ig"]
    j = v["values"].index(25.0)
    sc = ig.group_scenario("III")
    sc = sc._replace(P0=sc.P0.at[2:, 2:].set(25.0 * np.eye(2)))
    sep = ig.run(sc, ig.group_params("III"), cfg, seed=0)
    np.testing.assert_allclose(v["mean_error_m"][j], sep.trajectory.error.mean(), rtol=1e-9)
    # the tornado ranks by swing, largest first
    swings = [x["swing_m"] for x in r["tornado"]["I"]["ig"]]
    assert swings == sorted(swings, reverse=True)


@pytest.mark.slow
def test_objectives_study_small(tmp_path):
    """``igtrack objectives`` at a tiny size: a Table 2 run per filter, one combined
    table, the targets evaluated from the rows."""
    import json

    from igtrack_jax.app import cli

    out = tmp_path / "obj"
    assert (
        cli.main(
            [
                "objectives",
                "--objectives",
                "ig,kf,pcrlb",
                "--filters",
                "cmkf",
                "--trials",
                "2",
                "--steps",
                "3",
                "--horizon",
                "2",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    r = json.loads((out / "objectives.json").read_text())
    assert len(r["rows"]) == 3 * 4
    assert (out / "cmkf" / "table2.json").is_file()
    t = r["targets"]["objective"]["per_objective"]["pcrlb / cmkf"]
    for g in ("I", "II", "III", "IV"):
        cell = {x["objective"]: x for x in r["rows"] if x["group"] == g}
        assert t["at_least_as_accurate"][g] == (
            cell["pcrlb"]["mean_error_m"]
            <= min(cell["ig"]["mean_error_m"], cell["kf"]["mean_error_m"])
        )
    assert "Targets" in (out / "objectives.md").read_text()
