"""table2's matched cells over further seeds (``match_seeds``) and the one line that
calls a comparison below the paper's size indicative only.

Tiny cells (2 trials x 3 steps, horizon 2): the further seeds' cells must be those of
a separate run with that seed, the main seed's outputs those of a run without further
seeds, and an interrupted run must resume to the same result.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import call, one_error_line

from igtrack_jax.app import table2 as table2_study
from igtrack_jax.app.inputs import ConfigError

SIZE = dict(trials=2, steps=3, horizon=2)
SEED = 3
TIMING_CELL_KEYS = ("decision_time_s", "single_decision_latency_s", "compile_time_s", "run_time_s")
TIMING_RATIO_KEYS = ("amortised", "single_decision")


def without_timings(doc: dict) -> dict:
    doc = json.loads(json.dumps(doc))
    doc.pop("wall_time_s")
    doc.pop("machine")
    for row in doc["cells"].values():
        for cell in row.values():
            for k in TIMING_CELL_KEYS:
                cell.pop(k)
    for r in doc["ratios"].values():
        for k in TIMING_RATIO_KEYS:
            r.pop(k)
    return doc


def npz(path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def seeded(tmp_path_factory):
    out = tmp_path_factory.mktemp("t2seeds")
    result = table2_study.table2(out, seed=SEED, match_seeds=2, quiet=True, **SIZE)
    return out, result


def test_json_has_the_matched_cells_per_seed_and_their_distribution(seeded):
    out, result = seeded
    assert json.loads((out / "table2.json").read_text())["paper_comparison"] == json.loads(
        json.dumps(result["paper_comparison"])
    )
    pc = result["paper_comparison"]
    assert pc["indicative_only"] is True
    per_seed, d = pc["seeds"]["per_seed"], pc["seeds"]["distribution"]
    assert [e["seed"] for e in per_seed] == [SEED, SEED + 1, SEED + 2]
    assert (per_seed[0]["matched"], per_seed[0]["cells"]) == (pc["matched"], pc["cells"])
    for e in per_seed:
        assert set(e) == {"seed", "matched", "cells", "by_cell"}
        assert e["cells"] == 8 and sorted(e["by_cell"]) == ["I", "II", "III", "IV"]
        flags = [
            c["paper_comparison"]["matched"] for r in e["by_cell"].values() for c in r.values()
        ]
        assert len(flags) == 8 and e["matched"] == sum(flags)
    # the main seed's entry repeats its cells
    for g, row in per_seed[0]["by_cell"].items():
        for o, c in row.items():
            assert c["avg_tracking_error_m"] == result["cells"][g][o]["avg_tracking_error_m"]
            assert c["paper_comparison"] == result["cells"][g][o]["paper_comparison"]
    counts = [e["matched"] for e in per_seed]
    assert set(d) == {"seeds", "counts", "min", "median", "max"}
    assert d["seeds"] == 3 and sum(d["counts"].values()) == 3
    assert d["counts"] == {str(k): counts.count(k) for k in sorted(set(counts))}
    assert (d["min"], d["median"], d["max"]) == (min(counts), float(np.median(counts)), max(counts))


def test_a_further_seeds_cells_are_a_run_with_that_seed(seeded, tmp_path):
    _, result = seeded
    alone = table2_study.table2(tmp_path, seed=SEED + 1, match_seeds=0, quiet=True, **SIZE)
    entry = result["paper_comparison"]["seeds"]["per_seed"][1]
    assert entry["seed"] == SEED + 1
    assert entry["matched"] == alone["paper_comparison"]["matched"]
    for g, row in alone["cells"].items():
        for o, c in row.items():
            mine = entry["by_cell"][g][o]
            assert mine["avg_tracking_error_m"] == c["avg_tracking_error_m"], (g, o)
            assert mine["paper_comparison"] == c["paper_comparison"], (g, o)
    # no further seeds: the distribution of the main seed alone, no seeds table
    seeds = alone["paper_comparison"]["seeds"]
    assert [e["seed"] for e in seeds["per_seed"]] == [SEED + 1]
    assert seeds["distribution"]["seeds"] == 1
    assert "Matched cells over" not in (tmp_path / "table2.md").read_text()


def test_the_further_seeds_leave_the_main_seeds_outputs_alone(seeded, tmp_path):
    out, result = seeded
    alone = table2_study.table2(tmp_path, seed=SEED, match_seeds=0, quiet=True, **SIZE)
    a, b = npz(out / "table2_errors.npz"), npz(tmp_path / "table2_errors.npz")
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k
    mine, theirs = without_timings(result), without_timings(alone)
    assert mine["cells"] == theirs["cells"]
    assert mine["paper_comparison"]["matched"] == theirs["paper_comparison"]["matched"]


def test_below_the_papers_size_one_line_says_indicative_only(seeded, tmp_path, capsys):
    out, _ = seeded
    line = table2_study.indicative_line(2, 3)
    assert "indicative only" in line and "200 x 100" in line and "\n" not in line
    assert table2_study.indicative_line(200, 100) is None
    assert table2_study.indicative_line(200, 99) is not None
    assert table2_study.indicative_line(199, 100) is not None
    md = (out / "table2.md").read_text()
    assert md.splitlines().count(line) == 1
    assert "Matched cells over 3 seeds" in md and "| 4 | " in md and "| 5 | " in md
    # the terminal: the command prints it once
    argv = ["table2", "--trials", "2", "--steps", "3", "--horizon", "2", "--seed", str(SEED)]
    rc, stdout, err = call([*argv, "--match-seeds", "0", "--out", tmp_path / "cli"], capsys)
    assert rc == 0, err
    assert stdout.splitlines().count(line) == 1
    rc, _, err = call([*argv, "--match-seeds", "-1", "--out", tmp_path / "bad"], capsys)
    assert rc == 2 and "match_seeds" in one_error_line(err, "match_seeds")
    with pytest.raises(ConfigError) as info:
        table2_study.table2(tmp_path / "never", match_seeds=-1, quiet=True, **SIZE)
    assert info.value.field == "match_seeds"


class Stop(Exception):
    pass


def test_an_interrupted_run_resumes_its_further_seeds(seeded, tmp_path, monkeypatch):
    out, result = seeded
    real_match, real_cell = table2_study._match_cell, table2_study._table2_cell
    calls = {"match": 0, "cell": 0}

    def stop_after_three(*a, **k):
        if calls["match"] == 3:
            raise Stop
        calls["match"] += 1
        return real_match(*a, **k)

    def cell(*a, **k):
        calls["cell"] += 1
        return real_cell(*a, **k)

    monkeypatch.setattr(table2_study, "_match_cell", stop_after_three)
    monkeypatch.setattr(table2_study, "_table2_cell", cell)
    with pytest.raises(Stop):
        table2_study.table2(tmp_path, seed=SEED, match_seeds=2, quiet=True, **SIZE)
    assert calls == {"match": 3, "cell": 8}
    assert not (tmp_path / "table2.json").exists()
    with pytest.raises(ConfigError) as info:  # other settings are refused
        table2_study.table2(tmp_path, seed=SEED, match_seeds=1, resume=True, quiet=True, **SIZE)
    assert info.value.field == "match_seeds"

    calls.update(match=0, cell=0)
    monkeypatch.setattr(
        table2_study,
        "_match_cell",
        lambda *a, **k: calls.update(match=calls["match"] + 1) or real_match(*a, **k),
    )
    resumed = table2_study.table2(
        tmp_path, seed=SEED, match_seeds=2, resume=True, quiet=True, **SIZE
    )
    assert calls == {"match": 16 - 3, "cell": 0}
    assert without_timings(resumed) == without_timings(result)
    assert not (tmp_path / ".units").exists()
