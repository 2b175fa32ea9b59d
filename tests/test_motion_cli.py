"""The target motion on the command line: ``run --motion``, ``motion`` in a run config,
``sweep --grid ... --motion A,B`` (a motion axis), and the one-line errors (exit 2,
nothing written). Sizes are tiny (2 trials x 3 steps, horizon 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from igtrack_jax.app import cli
from igtrack_jax.app.runs import load_run

TINY = ["--trials", "2", "--steps", "3", "--horizon", "2"]


def call(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_run_motion_flag_and_config(tmp_path, capsys):
    """``--motion random-turn`` runs the manoeuvring truth (recorded in summary.json);
    the same from a config file gives the same arrays; the flag wins over the file."""
    rc, out, err = call(
        ["run", *TINY, "--motion", "random-turn", "--quiet", "--out", tmp_path / "a"], capsys
    )
    assert rc == 0 and out == "" and err == ""
    a = load_run(tmp_path / "a")
    assert a.summary["config"]["motion"] == "random-turn"
    (tmp_path / "m.toml").write_text('motion = "random-turn"\n')
    rc, _, _ = call(
        ["run", "--config", tmp_path / "m.toml", *TINY, "--quiet", "--out", tmp_path / "b"], capsys
    )
    assert rc == 0
    b = load_run(tmp_path / "b")
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)
    rc, _, _ = call(
        [
            "run",
            "--config",
            tmp_path / "m.toml",
            "--motion",
            "rectilinear",
            *TINY,
            "--quiet",
            "--out",
            tmp_path / "c",
        ],
        capsys,
    )
    assert rc == 0
    assert load_run(tmp_path / "c").summary["config"]["motion"] == "rectilinear"


@pytest.mark.parametrize(
    "argv, field",
    [
        (["run", "--motion", "zigzag"], "motion"),
        (["run", "--config", "{tmp}/bad.toml"], "motion"),
        (["sweep", "--horizons", "1,2", "--motion", "rectilinear,circular"], "--motion"),
        (["sweep", "--grid", "sigma_r=1e-4", "--motion", "rectilinear,nope"], "motion"),
    ],
)
def test_bad_motion_exits_2_writing_nothing(tmp_path, capsys, argv, field):
    (tmp_path / "bad.toml").write_text('motion = "nope"\n')
    out_dir = tmp_path / "out"
    rc, out, err = call([a.format(tmp=tmp_path) for a in argv] + ["--out", out_dir], capsys)
    assert rc == 2 and out == ""
    (line,) = err.splitlines()
    assert line.startswith(f"igtrack: error: {field}: "), err
    assert not out_dir.exists()


def test_grid_sweep_motion_axis(tmp_path, capsys):
    """``--motion rectilinear,random-turn`` adds a motion coordinate to every point."""
    rc, out, err = call(
        [
            "sweep",
            "--grid",
            "sigma_r=1e-4",
            "--motion",
            "rectilinear,random-turn",
            "--trials",
            "2",
            "--steps",
            "3",
            "--horizons",
            "2",
            "--quiet",
            "--out",
            tmp_path,
        ],
        capsys,
    )
    assert rc == 0, err
    sweep = json.loads((tmp_path / "sweep.json").read_text())
    text = json.dumps(sweep)
    assert "random-turn" in text and "rectilinear" in text
