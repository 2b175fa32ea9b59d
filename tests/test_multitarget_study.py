"""The multi-target study (``igtrack multitarget``): its files, its numbers recomputed
from its own per-trial arrays and from a direct :func:`run_multitarget` call, bad
flags that exit 2 writing nothing, and a resume that computes only the missing cells.
Sizes are tiny (4 trials x 4 steps, horizon 2)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from igtrack_jax.app import cli
from igtrack_jax.app import multitarget_study as mts
from igtrack_jax.clutter import as_sensor
from igtrack_jax.metrics import normal_quantile
from igtrack_jax.multitarget import MultiConfig, run_multitarget
from igtrack_jax.scenarios import group_params
from igtrack_jax.targets import group_layout

TINY = ["--trials", "4", "--steps", "4", "--horizon", "2"]
GRID = [
    "--groups",
    "I",
    "--targets",
    "2",
    "--pd",
    "0.8",
    "--clutter-rate",
    "0,2",
    "--objectives",
    "ig,kf",
    "--associations",
    "gnn,jpda",
]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("mts") / "out"
    assert cli.main(["multitarget", *TINY, *GRID, "--quiet", "--out", str(out)]) == 0
    return out, json.loads((out / "multitarget.json").read_text())


def test_files(study):
    out, r = study
    for name in ("multitarget.md", "multitarget.csv", "multitarget_paired.csv", "multitarget.npz"):
        assert (out / name).stat().st_size > 0, name
    for stem in (
        "multitarget_gospa_I",
        "multitarget_lost_I",
        "multitarget_steps",
        "multitarget_trajectory",
    ):
        assert (out / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
    assert not (out / ".units").exists()
    assert len(r["cells"]) == 1 * 1 * 1 * 2 * 2 * 2
    rows = list(csv.DictReader((out / "multitarget.csv").open()))
    assert len(rows) == len(r["cells"])
    assert r["settings"]["trials"] == 4 and r["settings"]["ospa_cutoff_m"] == 20.0


def test_cells_and_pairs_from_the_per_trial_arrays(study):
    """Every cell's mean and interval, and every paired difference, recomputed with
    NumPy from the saved per-trial GOSPA (z = 1.96 normal interval, ddof = 1)."""
    out, r = study
    npz = np.load(out / "multitarget.npz")
    z = normal_quantile()
    for c in r["cells"]:
        g = npz[f"{mts.cell_name(c)}/gospa_trial"]
        half = z * g.std(ddof=1) / np.sqrt(g.size)
        assert c["mean_gospa_m"] == pytest.approx(g.mean(), rel=1e-12)
        assert c["mean_gospa_ci95_low_m"] == pytest.approx(g.mean() - half, rel=1e-12)
        assert 0.0 <= c["lost_track_rate"] <= 1.0
    kinds = {p["compared"] for p in r["paired"]}
    assert kinds == {"objective", "association"}
    assert len(r["paired"]) == 2 * 2 + 2 * 2  # (clutter x association) + (clutter x objective)
    for p in r["paired"]:
        a, b = p["difference"].split(" - ")
        cell = {k: p[k] for k in ("group", "targets", "pd", "clutter_rate") if k in p}
        other = "association" if p["compared"] == "objective" else "objective"
        ca = dict(cell, **{p["compared"]: a, other: p[other]})
        cb = dict(cell, **{p["compared"]: b, other: p[other]})
        d = npz[f"{mts.cell_name(ca)}/gospa_trial"] - npz[f"{mts.cell_name(cb)}/gospa_trial"]
        half = z * d.std(ddof=1) / np.sqrt(d.size)
        assert p["mean_gospa_diff_m"] == pytest.approx(d.mean(), abs=1e-12)
        assert p["ci95_high_m"] == pytest.approx(d.mean() + half, abs=1e-12)
        lo, hi = d.mean() - half, d.mean() + half
        assert p["verdict"] == (
            "tie" if lo <= 0 <= hi else (f"{a} better" if hi < 0 else f"{b} better")
        )


def test_a_cell_is_the_multi_target_run(study):
    """A cell's numbers are those of :func:`run_multitarget` with its settings."""
    _, r = study
    c = next(
        c
        for c in r["cells"]
        if c["clutter_rate"] == 2.0 and c["objective"] == "kf" and c["association"] == "jpda"
    )
    traj = run_multitarget(
        group_layout("I", 2),
        group_params("I"),
        as_sensor(pd=0.8, clutter_rate=2.0),
        config=MultiConfig(objective="kf", association="jpda", max_horizon=2, trials=4, steps=4),
        seed=0,
    )
    assert c["mean_gospa_m"] == pytest.approx(float(traj.gospa.mean(axis=1).mean()), abs=1e-12)
    assert c["mean_error_m"] == pytest.approx(float(traj.error.mean()), abs=1e-12)


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--pd", "1.5"], "pd"),
        (["--pd", "0.9,0.9"], "pd"),
        (["--clutter-rate", "-1"], "clutter_rate"),
        (["--targets", "0"], "targets"),
        (["--targets", "11"], "targets"),
        (["--objectives", "ig-logdet"], "objectives"),
        (["--associations", "foo"], "associations"),
        (["--groups", "V"], "groups"),
        (["--trials", "0"], "trials"),
    ],
)
def test_bad_flags_exit_2_writing_nothing(argv, field, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main(["multitarget", *TINY, *argv, "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"igtrack: error: {field}: "), err
    assert not out.exists()


def test_resume_computes_only_the_missing_cells(study, tmp_path, monkeypatch):
    """A study interrupted after its first cell, resumed: one more cell computed, and
    the result equal to an uninterrupted run's."""
    small = ["--groups", "I", "--targets", "2", "--pd", "0.8", "--clutter-rate", "0,2"]
    small += ["--objectives", "ig", "--associations", "gnn"]
    out = tmp_path / "out"
    calls = []
    real = mts._Programs.run

    def interrupted(self, cell, *a):
        if calls:
            raise KeyboardInterrupt
        calls.append(cell)
        return real(self, cell, *a)

    monkeypatch.setattr(mts._Programs, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        mts.multitarget_study(
            out,
            groups=["I"],
            targets=[2],
            pd=[0.8],
            clutter_rate=[0.0, 2.0],
            objectives=["ig"],
            associations=["gnn"],
            trials=4,
            steps=4,
            horizon=2,
            quiet=True,
        )
    assert (out / ".units").exists() and not (out / "multitarget.json").exists()
    done = []

    def counted(self, cell, *a):
        done.append(cell)
        return real(self, cell, *a)

    monkeypatch.setattr(mts._Programs, "run", counted)
    assert cli.main(["multitarget", *TINY, *small, "--quiet", "--resume", "--out", str(out)]) == 0
    assert [c["clutter_rate"] for c in done] == [2.0]
    resumed = json.loads((out / "multitarget.json").read_text())
    full = {mts.cell_name(c): c["mean_gospa_m"] for c in study[1]["cells"]}
    for c in resumed["cells"]:
        assert c["mean_gospa_m"] == full[mts.cell_name(c)]


@pytest.mark.parametrize("field", ["targets", "pd", "clutter_rate", "association"])
def test_grid_sweep_points_multi_target_fields_to_the_study(field, tmp_path, capsys):
    """``sweep --grid targets=...`` is refused with one line naming the study's flag."""
    out = tmp_path / "out"
    rc = cli.main(["sweep", "--grid", f"{field}=1,2", "--trials", "2", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith(f"igtrack: error: {field}: is a multi-target setting")
    assert "igtrack multitarget" in err and not out.exists()
