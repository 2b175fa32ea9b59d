"""Coordinator-free shards of a grid sweep (``--shard I/N``) and ``igtrack merge``.

Oracles:
* the shards of a sweep partition its chunk list (every chunk in exactly one shard,
  chunk ``j`` in shard ``j mod N``), and that list is the order in which a one-process
  run saves its chunks;
* two shards (into one directory, or two) plus ``igtrack merge`` write the files of one
  process: every array byte for byte, the JSON and CSV fields but the timings, the
  paired table and the Markdown byte for byte; so does ``--resume`` without a shard
  after one shard (it computes exactly the other shard's chunks);
* a merge with a chunk missing writes nothing, names the chunk and its shard, exits 4;
* bad input exits 2 with one line naming the field, and writes nothing: a malformed
  ``--shard``, ``I >= N``, ``auto`` with no variable, a merge of two sweeps;
* (slow) three shard processes writing into one directory at once lose and tear no
  unit, and merge to the one-process files.

Sizes are tiny (3 points x 4 trials x 5 steps, H = 2, one point per chunk) so that the
closed loop compiles once in this process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import call, one_error_line
from sweep_files import assert_same_sweep, tree

from igtrack_jax import grid as grid_mod
from igtrack_jax.app import checkpoint, merge, shards
from igtrack_jax.app.grid_sweep import _store, sweep_settings

ROOT = Path(__file__).resolve().parents[1]
GRID = [
    "sweep",
    "--grid",
    "sigma_r=1e-4,4e-4,8e-4",
    "--trials",
    "4",
    "--steps",
    "5",
    "--horizons",
    "2",
    "--chunk-size",
    "4",
    "--quiet",
]


def _tags():
    grid = grid_mod.make_grid({"sigma_r": [1e-4, 4e-4, 8e-4]}, horizons=[2])
    return grid_mod.chunk_tags(grid, trials=4, steps=5, chunk_size=4)


@pytest.fixture
def saves(monkeypatch):
    """The chunk tags saved in this process, in order."""
    out: list[dict] = []
    original = checkpoint.ChunkUnits.save

    def save(self, tag, arrays):
        out.append(dict(tag))
        return original(self, tag, arrays)

    monkeypatch.setattr(checkpoint.ChunkUnits, "save", save)
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One process's sweep (and the order in which it saved its chunks)."""
    from igtrack_jax.app import cli

    out = tmp_path_factory.mktemp("ref") / "grid"
    seen: list[dict] = []
    original = checkpoint.ChunkUnits.save

    def save(self, tag, arrays):
        seen.append(dict(tag))
        return original(self, tag, arrays)

    checkpoint.ChunkUnits.save = save
    try:
        assert cli.main([*map(str, GRID), "--out", str(out)]) == 0
    finally:
        checkpoint.ChunkUnits.save = original
    return out, seen


# --------------------------------------------------------------------------- the partition


@pytest.mark.parametrize("count", [1, 2, 3, 5])
def test_shards_partition_the_chunk_list(count):
    grid = grid_mod.make_grid({"sigma_r": [1e-4, 2e-4, 4e-4, 8e-4]}, horizons=[2, 3])
    tags = grid_mod.chunk_tags(
        grid, objectives=["ig", "kf"], filters=["cmkf", "ekf"], trials=7, steps=5, chunk_size=3
    )
    assert len(tags) == 2 * 2 * 8 * 3  # runs x points x ceil(7 / 3) trial chunks
    parts = [shards.shard_chunks(tags, i, count) for i in range(count)]
    keys = [json.dumps(t, sort_keys=True) for p in parts for t in p]
    assert sorted(keys) == sorted(json.dumps(t, sort_keys=True) for t in tags)
    assert len(set(keys)) == len(tags)
    for i, part in enumerate(parts):
        assert part == tags[i::count]


def test_chunk_list_is_the_order_a_run_saves(reference):
    _, seen = reference
    assert seen == _tags() and len(seen) == 3


# --------------------------------------------------------------------------- shards + merge


def test_two_shards_and_merge_equal_one_process(tmp_path, capsys, saves, reference):
    ref, _ = reference
    tags = _tags()
    shared = tmp_path / "shared"
    rc, _, err = call([*GRID, "--shard", "1/2", "--out", shared], capsys)
    assert rc == 0, err
    assert saves == [tags[1]]

    # shard 0 has not run: the merge names its chunks, writes nothing, exits 4
    before = tree(shared)
    rc, _, err = call(["merge", shared], capsys)
    line = one_error_line(err, "merge")
    assert rc == merge.MISSING_STATUS == 4
    assert "2 of 3 chunks are missing" in line and "#0 " in line and "#2 " in line
    assert "shard 0/2" in line and "#1 " not in line
    assert tree(shared) == before

    saves.clear()
    rc, _, err = call([*GRID, "--shard", "0/2", "--out", shared], capsys)
    assert rc == 0, err
    assert saves == [tags[0], tags[2]]
    saves.clear()
    rc, _, err = call(["merge", shared, "--quiet"], capsys)
    assert rc == 0, err
    assert saves == []  # nothing computed
    assert tree(shared) == tree(ref)  # the same files; .units/ removed
    assert_same_sweep(shared, ref)


def test_shards_in_two_directories_merge_elsewhere(tmp_path, capsys, saves, reference):
    ref, _ = reference
    a, b, out = tmp_path / "a", tmp_path / "b", tmp_path / "out"
    for i, d in ((0, a), (1, b)):
        rc, _, err = call([*GRID, "--shard", f"{i}/2", "--out", d], capsys)
        assert rc == 0, err
    # a shard run again finds its chunks saved and computes nothing
    saves.clear()
    rc, out_text, err = call([*GRID[:-1], "--shard", "1/2", "--out", b], capsys)
    assert rc == 0, err
    assert saves == [] and "(0 computed, 1 already saved)" in out_text
    rc, _, err = call(["merge", a, b, "--out", out, "--quiet"], capsys)
    assert rc == 0, err
    assert_same_sweep(out, ref)
    assert (a / ".units").is_dir() and (b / ".units").is_dir()  # inputs left as they were


def test_resume_without_shard_computes_the_rest(tmp_path, capsys, saves, reference):
    ref, _ = reference
    tags = _tags()
    d = tmp_path / "g"
    rc, _, err = call([*GRID, "--shard", "0/2", "--out", d], capsys)
    assert rc == 0, err
    saves.clear()
    rc, _, err = call([*GRID, "--resume", "--out", d], capsys)
    assert rc == 0, err
    assert saves == [tags[1]]
    assert tree(d) == tree(ref)
    assert_same_sweep(d, ref)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "text, says",
    [
        ("1-2", "must read I/N"),
        ("a/b", "must read I/N"),
        ("-1/2", "must read I/N"),
        ("", "must read I/N"),
        ("2/2", "must be < the count"),
        ("5/3", "must be < the count"),
        ("0/0", "must be >= 1"),
    ],
)
def test_bad_shard_exits_2(tmp_path, capsys, text, says):
    rc, _, err = call([*GRID, f"--shard={text}", "--out", tmp_path / "g"], capsys)
    assert rc == 2 and says in one_error_line(err, "shard", at_start=True)
    assert not (tmp_path / "g").exists()


def test_shard_auto_without_variables_exits_2(tmp_path, capsys, monkeypatch):
    for _, i, c in shards.AUTO_VARIABLES:
        monkeypatch.delenv(i, raising=False)
        monkeypatch.delenv(c, raising=False)
    rc, _, err = call([*GRID, "--shard", "auto", "--out", tmp_path / "g"], capsys)
    line = one_error_line(err, "shard", at_start=True)
    assert rc == 2 and "SLURM_ARRAY_TASK_ID" in line and "JOB_COMPLETION_INDEX" in line
    assert not (tmp_path / "g").exists()


@pytest.mark.parametrize(
    "env, want",
    [
        ({"SLURM_ARRAY_TASK_ID": "2", "SLURM_ARRAY_TASK_COUNT": "4"}, (2, 4)),
        (
            {
                "SLURM_ARRAY_TASK_ID": "5",
                "SLURM_ARRAY_TASK_MIN": "4",
                "SLURM_ARRAY_TASK_COUNT": "3",
            },
            (1, 3),
        ),
        ({"JOB_COMPLETION_INDEX": "3", "IGTRACK_SHARD_COUNT": "8"}, (3, 8)),
        ({"IGTRACK_SHARD_INDEX": "0", "IGTRACK_SHARD_COUNT": "1"}, (0, 1)),
        ({"JOB_COMPLETION_INDEX": "3"}, "IGTRACK_SHARD_COUNT"),
        ({"JOB_COMPLETION_INDEX": "8", "IGTRACK_SHARD_COUNT": "8"}, "must be < the count"),
        (
            {
                "SLURM_ARRAY_TASK_ID": "2",
                "SLURM_ARRAY_TASK_COUNT": "4",
                "SLURM_ARRAY_TASK_STEP": "2",
            },
            "step is 2",
        ),
        ({"SLURM_ARRAY_TASK_ID": "x", "SLURM_ARRAY_TASK_COUNT": "4"}, "whole number"),
        ({}, "none of the shard variables"),
    ],
)
def test_shard_auto_reads_the_schedulers_variables(env, want):
    if isinstance(want, tuple):
        assert shards.parse_shard("auto", env) == want
    else:
        with pytest.raises(shards.ValidationError) as e:
            shards.parse_shard("auto", env)
        assert e.value.field == "shard" and want in str(e.value)


@pytest.mark.parametrize(
    "extra, field",
    [
        (["--shard", "0/2", "--overwrite"], "shard"),
        (["--shard", "0/2", "--dask-scheduler", "tcp://127.0.0.1:1"], "shard"),
        (["--shard", "0/2", "--coordinator", "127.0.0.1:1"], "shard"),
        (["--worker-cache", "x"], "worker_cache"),
        (["--dask-scheduler", "no port"], "dask_scheduler"),
        (["--dask-scheduler", "tcp://127.0.0.1:1", "--dask-timeout", "0"], "dask_timeout"),
    ],
)
def test_conflicting_cluster_flags_exit_2(tmp_path, capsys, extra, field):
    rc, _, err = call([*GRID, *extra, "--out", tmp_path / "g"], capsys)
    assert rc == 2, err
    one_error_line(err, field, at_start=True)
    assert not (tmp_path / "g").exists()


def _saved_sweep(d: Path, trials: int) -> None:
    """A directory holding the run manifest of a sweep (no chunk computed)."""
    grid = grid_mod.make_grid({"sigma_r": [1e-4, 4e-4, 8e-4]}, horizons=[2])
    d.mkdir(parents=True)
    settings = sweep_settings(
        grid,
        objectives=["ig"],
        filters=["cmkf"],
        trials=trials,
        steps=5,
        seed=0,
        chunk_size=4,
        metrics_only=False,
    )
    _store(d, "grid_sweep", settings, resume=True, overwrite=False, devices=None)


def test_merge_of_two_sweeps_exits_2(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    _saved_sweep(a, trials=4)
    _saved_sweep(b, trials=8)
    before = tree(tmp_path)
    rc, _, err = call(["merge", a, b], capsys)
    line = one_error_line(err, "dirs", at_start=True)
    assert rc == 2 and "settings hash" in line and "trials is 8 there, 4 in the first" in line
    assert tree(tmp_path) == before


def test_merge_of_a_directory_without_chunks_exits_2(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    rc, _, err = call(["merge", tmp_path / "empty"], capsys)
    assert rc == 2 and "no .units/run.json" in one_error_line(err, "dirs", at_start=True)
    rc, _, err = call(["merge", tmp_path / "absent"], capsys)
    assert rc == 2
    one_error_line(err, "dirs", at_start=True)


def test_shard_into_another_sweeps_directory_exits_2(tmp_path, capsys):
    d = tmp_path / "g"
    _saved_sweep(d, trials=8)
    before = tree(d)
    rc, _, err = call([*GRID, "--shard", "0/2", "--out", d], capsys)
    assert rc == 2 and "has 8, requested 4" in one_error_line(err, "trials", at_start=True)
    assert tree(d) == before


# --------------------------------------------------------------------------- concurrency


@pytest.mark.slow
def test_concurrent_shard_processes_into_one_directory(tmp_path, capsys, reference):
    """Three shard processes start at once on one directory: every chunk is saved once,
    valid, no temporary file is left, and the merge equals one process."""
    ref, _ = reference
    d = tmp_path / "shared"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "IGTRACK_NO_COMPILE_CACHE": "1"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "igtrack_jax", *GRID, "--shard", f"{i}/3", "--out", str(d)],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(3)
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    units = d / checkpoint.UNITS_DIR
    assert not [p.name for p in units.iterdir() if p.name.endswith(".tmp")]
    grid = grid_mod.make_grid({"sigma_r": [1e-4, 4e-4, 8e-4]}, horizons=[2])
    full = json.loads((units / checkpoint.MANIFEST).read_text())["settings"]
    for tag in grid_mod.chunk_tags(grid, trials=4, steps=5, chunk_size=4):
        key = checkpoint.unit_key(
            {**full, "chunk": tag}, json.loads((units / checkpoint.MANIFEST).read_text())["version"]
        )
        assert checkpoint.unit_state(units, key) == ("ok", "")
    assert sorted(r["index"] for r in shards.shard_records(d)) == [0, 1, 2]
    assert all(r["finished"] for r in shards.shard_records(d))
    rc, _, err = call(["merge", d, "--quiet"], capsys)
    assert rc == 0, err
    assert_same_sweep(d, ref)
