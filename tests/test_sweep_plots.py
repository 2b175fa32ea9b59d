"""The figures of a grid sweep (:mod:`igtrack_jax.app.sweep_plots`): the unit table,
the figure's series, offsets and axes (read from the matplotlib objects, not from
pixels), and ``igtrack plot`` on a sweep directory.

Oracles:
* the unit of every Params field is the one its docstring declares (the first
  ``[unit]`` of its entry in ``Params``'s Attributes), and every knob's is its
  ``Knob.unit``: the table is checked against the declarations, not against itself;
* synthetic sweeps (:class:`SweepTable` built by hand, no closed loop) with known
  values: the drawn points are the table's values, a series missing from one panel
  does not shift the colours of the others;
* the bootstrap interval of the mean NEES is compared with the normal interval on a
  large, mildly skewed sample, where both must agree (to 15% of its width);
* one real sweep (``igtrack sweep --grid``: 2 sigma_r values x groups I, III x ig, kf
  x 4 trials x 5 steps, H = 2, metrics only) for the command line.
"""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
from matplotlib.container import ErrorbarContainer

from igtrack_jax import metrics
from igtrack_jax.app import cli, sweep_plots
from igtrack_jax.app.sweep_plots import SweepTable, axis_label, sweep_plot
from igtrack_jax.grid import GRID_FIELDS
from igtrack_jax.params import PARAM_FIELDS, PARAM_UNITS, Params
from igtrack_jax.scenarios import FIELD_UNITS, SCENARIO_KNOBS

PNG, PDF = b"\x89PNG\r\n\x1a\n", b"%PDF"
SIGMAS = (1e-4, 8e-4)


# --------------------------------------------------------------------------- units


def _docstring_units() -> dict[str, str]:
    """``{field: unit}`` from the Attributes of ``Params``'s docstring."""
    out = {}
    text = Params.__doc__.split("Attributes:")[1]
    for entry in re.split(r"\n\s{6}(?=\w[\w, ]*:)", text):
        head, _, body = entry.strip().partition(":")
        unit = re.search(r"\[([^\]]+)\]", body)
        for name in head.split(","):
            if unit:
                out[name.strip()] = unit.group(1)
    return out


def test_every_grid_field_has_a_label_and_a_unit():
    """A new Params field or knob without an entry fails here."""
    coordinates = ("group", "motion", "horizon", "objective", "filter")
    assert set(PARAM_UNITS) == set(PARAM_FIELDS)
    assert set(GRID_FIELDS) | set(coordinates) == set(FIELD_UNITS)
    for name in GRID_FIELDS + ("horizon",):
        label, unit = FIELD_UNITS[name]
        assert label.strip() and unit.strip(), name
    for name in coordinates[:2] + coordinates[3:]:
        assert FIELD_UNITS[name][0] and FIELD_UNITS[name][1] == "", name


def test_units_are_the_declared_ones():
    declared = _docstring_units()
    assert set(declared) == set(PARAM_FIELDS), set(PARAM_FIELDS) ^ set(declared)
    for name in PARAM_FIELDS:
        assert PARAM_UNITS[name][1] == declared[name], name
    for name, knob in SCENARIO_KNOBS.items():
        assert FIELD_UNITS[name] == (knob.label, knob.unit), name


def test_axis_labels_name_the_field_and_its_unit():
    assert axis_label("sigma_r") == "range noise coefficient sigma_r [1/m]"
    assert axis_label("q_filter") == "filter process-noise intensity q_filter [m²/s³]"
    assert axis_label("p0_scale") == "scale of P0 p0_scale (dimensionless)"
    assert axis_label("horizon") == "planning horizon H [steps]"
    assert axis_label("altitude") == "UAV altitude [m]"  # the name once
    assert axis_label("dt") == "time step dt [s]"
    assert axis_label("group") == "group"


# --------------------------------------------------------------------------- synthetic sweeps


def _table(
    objectives=("ig", "kf"),
    groups=("I", "III"),
    sigmas=(1e-5, 1e-4, 1e-3),
    drop=(),
    scale=None,
    trials=None,
    diverged=(),
):
    """A hand-made sweep: error = 10 + index (so every point is known), one filter;
    ``drop``: (objective, group) runs left out."""
    coords, mean = [], []
    for o in objectives:
        for g in groups:
            if (o, g) in drop:
                continue
            for s in sigmas:
                coords.append(
                    {"objective": o, "filter": "cmkf", "group": g, "sigma_r": s, "horizon": 6}
                )
                mean.append(scale(o, g, s) if scale else 10.0 + len(mean))
    mean = np.asarray(mean, dtype=float)
    p = len(coords)
    values = {
        "mean_error_m": mean,
        "ci95_low_m": mean * 0.9,
        "ci95_high_m": mean * 1.1,
        "final_rmse_m": mean,
        "mean_nees": np.full(p, 2.0),
        "decision_time_s": np.full(p, 1e-4),
    }
    flags = np.asarray([i in diverged for i in range(p)])
    return SweepTable(
        names=("objective", "filter", "group", "sigma_r", "horizon"),
        coords=tuple(coords),
        values=values,
        trials=trials,
        paired=(),
        settings={"trials": 4, "steps": 5, "seed": 0, "swept": ["sigma_r"]},
        diverged=flags,
    )


def _series(ax) -> dict[str, ErrorbarContainer]:
    return {c.get_label(): c for c in ax.containers if isinstance(c, ErrorbarContainer)}


def _marker_lines(ax):
    """The lines that draw the points' markers (not the error bars' caps)."""
    caps = {id(cap) for c in ax.containers for cap in c.lines[1]}
    return [
        line for line in ax.get_lines() if line.get_linestyle() == "None" and id(line) not in caps
    ]


def test_a_series_has_one_colour_and_marker_in_every_panel():
    """kf is missing from group III: its colour must not pass to pcrlb there."""
    table = _table(objectives=("ig", "kf", "pcrlb"), drop={("kf", "III")})
    fig = sweep_plot(table)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 2
    colours: dict[str, set] = {}
    markers: dict[str, set] = {}
    for ax in axes:
        for label, cont in _series(ax).items():
            colours.setdefault(label, set()).add(cont.lines[0].get_color())
        for line in _marker_lines(ax):
            markers.setdefault(line.get_markeredgecolor(), set()).add(line.get_marker())
    assert set(_series(axes[0])) == set(colours) and len(colours) == 3
    assert len(_series(axes[1])) == 2
    assert all(len(c) == 1 for c in colours.values()), colours
    assert len({next(iter(c)) for c in colours.values()}) == 3  # three different colours
    assert all(len(m) == 1 for m in markers.values()), markers
    # the objectives' colours are those of the package's other figures
    from igtrack_jax.app.plots import OBJECTIVE_COLORS, OBJECTIVE_LABELS

    for o in ("ig", "kf"):
        assert colours[OBJECTIVE_LABELS[o]] == {OBJECTIVE_COLORS[o]}
    # one legend for the figure, none per panel, with every series once
    assert all(ax.get_legend() is None for ax in axes)
    (legend,) = fig.legends
    texts = [t.get_text() for t in legend.get_texts()]
    assert sorted(texts) == sorted(colours)


def test_series_are_dodged_and_points_are_the_table_values():
    table = _table()
    fig = sweep_plot(table, where={"group": "I"}, panel="none")
    (ax,) = [a for a in fig.axes if a.get_visible()]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"  # 10..18: under a decade
    conts = _series(ax)
    xs = np.asarray([c.lines[0].get_xdata() for c in conts.values()])  # (series, values)
    ys = {k: np.asarray(c.lines[0].get_ydata()) for k, c in conts.items()}
    # the offsets: different for each series at one grid value, within a fraction of
    # the (log) spacing, centred on the grid value
    logs = np.log10(xs) - np.log10(np.asarray([1e-5, 1e-4, 1e-3]))[None, :]
    assert np.all(np.diff(logs, axis=0) > 0.05)
    assert np.all(np.abs(logs) < 0.25) and np.allclose(logs.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(ys["IG (sum det FIM)"], [10, 11, 12])
    np.testing.assert_allclose(ys["KF (sum tr P)"], [16, 17, 18])
    # the ticks sit at the grid values
    np.testing.assert_allclose(ax.get_xticks(), [1e-5, 1e-4, 1e-3])
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == [r"$10^{-5}$", r"$10^{-4}$", "0.001"] or all(labels), labels


def test_objective_filter_names_the_run():
    table = _table()
    a = sweep_plots.resolve_plot(table, series="objective/filter")
    b = sweep_plots.resolve_plot(table)
    assert a == b and a["series"] == "run" and a["panels"] == ["group"] and a["x"] == "sigma_r"
    assert a["fixed"] == {"filter": "cmkf", "horizon": 6} and a["rows"] == 12
    c = sweep_plots.resolve_plot(table, panel="objective/filter", series="group")
    assert c["panels"] == ["run"] and c["series"] == "group"


def test_log_y_is_chosen_when_values_span_more_than_a_decade():
    wide = _table(scale=lambda o, g, s: 1e4 * s)  # 0.1 .. 10 m
    fig = sweep_plot(wide)
    assert fig.axes[0].get_yscale() == "log"
    narrow = _table()
    assert sweep_plot(narrow).axes[0].get_yscale() == "linear"
    assert sweep_plot(narrow, logy=True).axes[0].get_yscale() == "log"
    assert sweep_plot(wide, logy=False).axes[0].get_yscale() == "linear"
    assert sweep_plot(narrow, logx=False).axes[0].get_xscale() == "linear"


def test_diverged_points_are_hollow():
    table = _table(objectives=("ig",), groups=("I",), diverged={2})
    fig = sweep_plot(table)
    ax = fig.axes[0]
    faces = [(line.get_markerfacecolor(), len(line.get_xdata())) for line in _marker_lines(ax)]
    assert ("w", 1) in faces and sum(n for _, n in faces) == 3
    assert any("diverged" in t.get_text() for t in fig.legends[0].get_texts())


def test_the_nees_interval_is_the_bootstrap_of_the_mean():
    rng = np.random.default_rng(1)
    n = 400
    trials = {
        "trial_mean_error_m": np.ones((3, n)),
        "trial_final_error_m": np.ones((3, n)),
        "trial_mean_nees": rng.gamma(8.0, 0.25, size=(3, n)),  # mean 2, mild skew
    }
    table = _table(objectives=("ig",), groups=("I",), trials=trials)
    means = trials["trial_mean_nees"].mean(axis=1)
    table = dataclasses.replace(table, values={**table.values, "mean_nees": means})
    fig = sweep_plot(table, metric="nees")
    (cont,) = _series(fig.axes[0]).values()
    y = np.asarray(cont.lines[0].get_ydata())
    np.testing.assert_allclose(y, means)  # the table's mean_nees
    (bars,) = cont.lines[2]
    segs = np.asarray(bars.get_segments())  # (points, 2, 2): bottom and top
    for j, t in enumerate(trials["trial_mean_nees"]):
        mean, low, high = metrics.mean_confidence_interval(t)
        width = high - low
        lo_b, hi_b = segs[j, 0, 1], segs[j, 1, 1]
        assert lo_b < mean < hi_b
        assert abs(lo_b - low) < 0.15 * width and abs(hi_b - high) < 0.15 * width


def _paired_table(diffs):
    """One pair (ig - kf) at each sigma_r of group I, with the given differences."""
    table = _table(sigmas=tuple(10.0 ** -np.arange(5, 5 - len(diffs), -1)), groups=("I",))
    sig = sorted({c["sigma_r"] for c in table.coords})
    rows = [
        {
            "group": "I",
            "sigma_r": s,
            "horizon": 6,
            "objective_a": "ig",
            "filter_a": "cmkf",
            "objective_b": "kf",
            "filter_b": "cmkf",
            "mean_diff_m": d,
            "ci95_low_m": d - 0.05,
            "ci95_high_m": d + 0.05,
            "better": "tie",
            "trials": 4,
        }
        for s, d in zip(sig, diffs)
    ]
    return dataclasses.replace(table, paired=tuple(rows))


def test_the_paired_metric_draws_the_pairs_on_a_symmetric_log_axis_when_wide():
    wide = _paired_table([0.2, -0.3, 0.5, -50.0])
    fig = sweep_plot(wide, metric="paired")
    ax = fig.axes[0]
    (cont,) = _series(ax).values()
    assert cont.get_label() == "IG (sum det FIM) - KF (sum tr P)"
    np.testing.assert_allclose(cont.lines[0].get_ydata(), [0.2, -0.3, 0.5, -50.0])
    assert ax.get_yscale() == "symlog"
    assert ax.yaxis.get_transform().linthresh == pytest.approx(0.1)  # 10^floor(log10 0.4)
    assert any(line.get_ydata()[0] == 0 for line in ax.get_lines())  # the zero line
    narrow = _paired_table([0.2, -0.3, 0.5, 0.4])
    assert sweep_plot(narrow, metric="paired").axes[0].get_yscale() == "linear"
    assert sweep_plot(narrow, metric="paired", logy=True).axes[0].get_yscale() == "symlog"
    assert sweep_plot(wide, metric="paired", logy=False).axes[0].get_yscale() == "linear"


def test_ambiguity_and_bad_fields_name_the_field():
    table = _table()
    cases = [
        (dict(x="altitude"), "x", "objective, filter, group, sigma_r, horizon, run"),
        (dict(series="foo"), "series", "sigma_r"),
        (dict(panel="none"), "group", "--where group=VALUE"),
        (dict(series="group", panel="none"), "objective", "fix one with --where objective"),
        (dict(where={"sigma_r": "2"}), "sigma_r", "1e-5, 0.0001, 0.001"),
        (dict(where={"group": "I"}, x="group"), "where", "plotted"),
        (dict(metric="rmse"), "metric", "error, final, nees, paired"),
        (dict(metric="paired"), "metric", "no pair"),
        (dict(x="sigma_r", series="sigma_r"), "sigma_r", "more than one"),
    ]
    for kwargs, field, text in cases:
        with pytest.raises(sweep_plots.ConfigError) as err:
            sweep_plot(table, **kwargs)
        assert err.value.field == field, (kwargs, str(err.value))
        assert text in err.value.message, (kwargs, str(err.value))


# --------------------------------------------------------------------------- a real sweep


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    argv = ["sweep", "--grid", "sigma_r=" + ",".join(f"{s:g}" for s in SIGMAS)]
    argv += ["--groups", "I,III", "--objectives", "ig,kf", "--horizons", "2"]
    argv += ["--trials", "4", "--steps", "5", "--metrics-only", "--quiet", "--out", str(out)]
    assert cli.main(argv) == 0
    return out


def test_the_sweep_writes_its_figure_as_png_and_pdf(sweep_dir):
    assert (sweep_dir / "sweep.png").read_bytes()[:8] == PNG
    assert (sweep_dir / "sweep.pdf").read_bytes()[:4] == PDF
    doc = json.loads((sweep_dir / "sweep.json").read_text())
    assert "sweep.pdf" in doc["files"]
    table = sweep_plots.load_sweep(sweep_dir)
    fig = sweep_plots.default_sweep_figure(table)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title(loc="left") for ax in axes] == [
        r"$\bf{(a)}$ Group I (rectilinear target)",
        r"$\bf{(b)}$ Group III (circular target)",
    ]
    assert axes[0].get_xlabel() == "range noise coefficient sigma_r [1/m]"
    assert "[m]" in axes[0].get_ylabel()
    # the rows drawn are sweep.json's
    rows = {(r["objective"], r["group"], r["sigma_r"]): r["mean_error_m"] for r in doc["rows"]}
    for ax, g in zip(axes, ("I", "III")):
        for label, cont in _series(ax).items():
            o = "ig" if label.startswith("IG") else "kf"
            np.testing.assert_allclose(
                cont.lines[0].get_ydata(), [rows[(o, g, s)] for s in SIGMAS], rtol=1e-12
            )


def test_igtrack_plot_draws_a_sweep(sweep_dir, tmp_path, capsys):
    out = tmp_path / "fig"
    rc = cli.main(["plot", str(sweep_dir), "--metric", "paired", "--out", str(out)])
    stdout, err = capsys.readouterr()
    assert rc == 0 and err == "", err
    names = ["sweep_paired_sigma_r.pdf", "sweep_paired_sigma_r.png"]
    assert sorted(p.name for p in out.iterdir()) == names
    assert (out / names[1]).read_bytes()[:8] == PNG and (out / names[0]).read_bytes()[:4] == PDF
    assert "sweep_paired_sigma_r.png" in stdout
    rc = cli.main(
        [
            "plot",
            str(sweep_dir),
            "--x",
            "group",
            "--where",
            "sigma_r=0.0008",
            "--panel",
            "none",
            "--metric",
            "nees",
            "--logy",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0 and capsys.readouterr() == ("", "")
    assert (out / "sweep_nees_group_sigma_r-0.0008.pdf").is_file()


@pytest.mark.parametrize(
    "flags, field",
    [
        (["--x", "altitude"], "x"),
        (["--series", "nope"], "series"),
        (["--panel", "sigma"], "panel"),
        (["--metric", "rmse"], "metric"),
        (["--where", "sigma_r=5"], "sigma_r"),
        (["--where", "sigma_r"], "where"),
        (["--where", "speed=1"], "where"),
        (["--series", "group", "--panel", "none"], "objective"),
        (["--trial", "1"], "trial"),
        (["--x", "group", "--where", "sigma_r=0.0001", "--panel", "none", "--logx"], "logx"),
        (["--metric", "nees", "--x", "nope"], "x"),
    ],
)
def test_bad_flags_exit_2_and_write_nothing(sweep_dir, tmp_path, capsys, flags, field):
    before = sorted(p.name for p in sweep_dir.iterdir())
    out = tmp_path / "fig"
    assert cli.main(["plot", str(sweep_dir), *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"igtrack: error: {field}: "), err
    assert not out.exists()
    assert sorted(p.name for p in sweep_dir.iterdir()) == before


def test_sweep_flags_on_a_run_and_a_horizon_study_are_refused(tmp_path, capsys):
    from test_plots import _synthetic_run

    _synthetic_run(tmp_path / "run")
    assert cli.main(["plot", str(tmp_path / "run"), "--metric", "nees"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("igtrack: error: metric: applies to a grid sweep")
    (tmp_path / "h").mkdir()
    (tmp_path / "h" / "sweep.json").write_text(json.dumps({"study": "sweep"}))
    assert cli.main(["plot", str(tmp_path / "h")]) == 2
    assert capsys.readouterr().err.startswith("igtrack: error: run_dir: ")
    assert sorted(p.name for p in (tmp_path / "h").iterdir()) == ["sweep.json"]


def test_plot_help_names_the_sweep_flags(capsys):
    assert cli.main(["plot", "--help"]) == 0
    out = capsys.readouterr().out
    for flag in ("--metric", "--x", "--series", "--panel", "--where", "--logx", "--no-logy"):
        assert flag in out, flag
    assert "95% interval" in out and "sweep_<metric>_<x>" in out


def test_a_figure_file_is_the_same_bytes_each_time(tmp_path):
    """No creation date in the PDF: a regenerated figure changes only with its content."""
    from igtrack_jax.app import plots

    first = plots.figure_files(sweep_plot(_table()), tmp_path / "a.png")
    again = plots.figure_files(sweep_plot(_table()), tmp_path / "a.png")
    assert first == again
    assert b"/CreationDate" not in first[tmp_path / "a.pdf"]
    other = plots.figure_files(sweep_plot(_table(scale=lambda o, g, s: 2.0)), tmp_path / "a.png")
    assert all(other[k] != first[k] for k in first)
