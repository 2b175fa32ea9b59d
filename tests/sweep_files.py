"""Comparing the files of two grid sweeps, timings aside (shared by tests/test_shards.py
and tests/test_dask_cluster.py; imported as ``from sweep_files import ...``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

#: The timing fields of ``sweep.json``'s calls (compile and run times, and whether the
#: program was compiled by this process).
CALL_TIMINGS = ("compile_time_s", "compiled_now", "run_time_s", "decision_time_s")
#: The timing column of the rows (``sweep.json``, ``sweep.csv``, ``sweep.npz``).
ROW_TIMING = "decision_time_s"


def tree(path: Path) -> list[str]:
    """Every path under ``path`` (relative), hidden files included."""
    return sorted(str(p.relative_to(path)) for p in path.rglob("*")) if path.exists() else []


def sweep_without_timings(path: Path) -> dict:
    """``sweep.json`` without ``wall_time_s``, the calls' timings and the rows'
    ``decision_time_s``."""
    doc = json.loads(Path(path).read_text())
    doc.pop("wall_time_s")
    for row in doc["rows"]:
        row.pop(ROW_TIMING)
    for c in doc["calls"]:
        for k in CALL_TIMINGS:
            c.pop(k)
    return doc


def csv_without_timings(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        r.pop(ROW_TIMING)
    return rows


def assert_same_sweep(a: Path, b: Path) -> None:
    """The files of sweeps ``a`` and ``b`` are equal bit for bit except the timings:
    every array of ``sweep.npz`` but ``decision_time_s`` byte for byte (dtype and shape
    too), ``sweep.json`` and ``sweep.csv`` field by field without the timing fields,
    ``sweep_paired.csv`` and ``sweep.md`` byte for byte."""
    with np.load(a / "sweep.npz") as x, np.load(b / "sweep.npz") as y:
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            if k == ROW_TIMING:
                continue
            assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape, k
            assert x[k].tobytes() == y[k].tobytes(), k
    assert sweep_without_timings(a / "sweep.json") == sweep_without_timings(b / "sweep.json")
    assert csv_without_timings(a / "sweep.csv") == csv_without_timings(b / "sweep.csv")
    for name in ("sweep_paired.csv", "sweep.md"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
