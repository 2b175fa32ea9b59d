"""Coordinator-free shards of a grid sweep: ``igtrack sweep --grid ... --shard I/N``.

A grid sweep is a list of independent chunks (:func:`igtrack_jax.grid.chunk_tags`:
objectives, then filters, then points, then trials, the order
:func:`igtrack_jax.grid.run_sweep` runs them). Shard ``I`` of ``N`` computes the chunks
whose index in that list is ``I`` modulo ``N`` (a round robin: neighbouring chunks, often
of similar cost, go to different shards) and saves each, as soon as it is finished,
in the output directory's unit store (``DIR/.units/``,
:class:`igtrack_jax.app.checkpoint.ChunkUnits`: the same keys as a one-process run).
The partition depends only on the sweep's settings and ``N``, never on timing, so the
shards need no coordinator, may start in any order and at any time, and a shard run
again computes only what it has not saved yet.

Shards may write into one shared directory at the same time: every unit is two files
written atomically (a temporary file, ``fsync``, a rename; the ``.json`` record last),
each shard writes only its own chunks' files, and the run manifest ``.units/run.json``
that they all write holds the same text. They may also write into separate
directories (a node's local disk) that ``igtrack merge`` reads together.

A shard writes no final file and never deletes ``.units/``. Once every shard is done,
``igtrack merge DIR [DIR ...]`` (:mod:`igtrack_jax.app.merge`), or the same sweep again
with ``--resume`` and no ``--shard`` (which also computes what is missing), assembles
``sweep.json``, ``sweep.csv``, ``sweep.npz`` and the other files with the code of a
one-process run: the same bytes, timings aside.

``--shard auto`` reads the index and the count from the environment, the first pair
found of :data:`AUTO_VARIABLES`: a SLURM job array (``SLURM_ARRAY_TASK_ID`` minus
``SLURM_ARRAY_TASK_MIN``, of ``SLURM_ARRAY_TASK_COUNT``; the array's step must be 1), a
Kubernetes Indexed Job (``JOB_COMPLETION_INDEX``, of ``IGTRACK_SHARD_COUNT``, which the
manifest sets to the Job's ``completions``: Kubernetes does not export it), or
``IGTRACK_SHARD_INDEX`` of ``IGTRACK_SHARD_COUNT`` (any other launcher).
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

from igtrack_jax import grid as grid_mod
from igtrack_jax.app import formats
from igtrack_jax.app.checkpoint import UNITS_DIR
from igtrack_jax.params import ValidationError

__all__ = [
    "AUTO_VARIABLES",
    "ShardRun",
    "parse_shard",
    "shard_from_environment",
    "shard_chunks",
    "shard_sweep",
    "shard_records",
]

#: The environment variables ``--shard auto`` reads, in order: (scheduler, index
#: variable, count variable).
AUTO_VARIABLES = (
    ("SLURM job array", "SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT"),
    ("Kubernetes Indexed Job", "JOB_COMPLETION_INDEX", "IGTRACK_SHARD_COUNT"),
    ("igtrack", "IGTRACK_SHARD_INDEX", "IGTRACK_SHARD_COUNT"),
)

_SHARD = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


def _env_int(environ: Mapping[str, str], name: str, what: str) -> int:
    text = environ.get(name, "").strip()
    if not re.fullmatch(r"\d+", text):
        raise ValidationError(
            "shard", f"auto: {name} must be a whole number ({what}), got {text!r}"
        )
    return int(text)


def _check(index: int, count: int, where: str) -> tuple[int, int]:
    if count < 1:
        raise ValidationError("shard", f"{where}: the shard count must be >= 1, got {count}")
    if index >= count:
        raise ValidationError(
            "shard", f"{where}: the index must be < the count (0-based), got {index}/{count}"
        )
    return index, count


def shard_from_environment(environ: Mapping[str, str] | None = None) -> tuple[int, int]:
    """``(index, count)`` of ``--shard auto`` (see the module docstring).

    Raises:
      ValidationError: ``shard``, when none of :data:`AUTO_VARIABLES` is set, or a
        value is not a whole number, or the index is not below the count.
    """
    env = os.environ if environ is None else environ
    for name, index_var, count_var in AUTO_VARIABLES:
        if env.get(index_var, "").strip() == "":
            continue
        index = _env_int(env, index_var, f"the {name}'s index")
        if env.get(count_var, "").strip() == "":
            raise ValidationError(
                "shard", f"auto: {index_var} is set but {count_var} (the shard count) is not"
            )
        count = _env_int(env, count_var, f"the {name}'s count")
        if index_var == "SLURM_ARRAY_TASK_ID":
            step = env.get("SLURM_ARRAY_TASK_STEP", "1").strip() or "1"
            if step != "1":
                raise ValidationError(
                    "shard",
                    f"auto: the SLURM array's step is {step}; use consecutive indices "
                    "(--array=0-N) or --shard I/N",
                )
            if env.get("SLURM_ARRAY_TASK_MIN", "").strip():
                index -= _env_int(env, "SLURM_ARRAY_TASK_MIN", "the array's first index")
        return _check(index, count, f"auto ({index_var}={env[index_var]}, {count_var})")
    names = ", ".join(f"{i}/{c}" for _, i, c in AUTO_VARIABLES)
    raise ValidationError(
        "shard", f"auto: none of the shard variables is set ({names}); give --shard I/N"
    )


def parse_shard(text: str, environ: Mapping[str, str] | None = None) -> tuple[int, int]:
    """``"I/N"`` (0-based index ``I`` below count ``N >= 1``) or ``"auto"`` ->
    ``(I, N)``.

    Raises:
      ValidationError: ``shard``, naming what is wrong.
    """
    if not isinstance(text, str):
        raise ValidationError("shard", f"must read I/N or auto, got {text!r}")
    if text.strip().lower() == "auto":
        return shard_from_environment(environ)
    m = _SHARD.match(text)
    if m is None:
        raise ValidationError("shard", f"must read I/N (0 <= I < N) or auto, got {text!r}")
    return _check(int(m.group(1)), int(m.group(2)), repr(text))


def _key(tag: Mapping) -> tuple:
    return (tag["objective"], tag["filter"], *tag["points"], *tag["trials"])


def shard_chunks(tags: list[dict], index: int, count: int) -> list[dict]:
    """The chunks of shard ``index`` of ``count``: ``tags[j]`` for ``j % count == index``."""
    return [t for j, t in enumerate(tags) if j % count == index]


class ShardRun(NamedTuple):
    """What a shard did: ``chunks`` (its share), ``computed`` (now), ``saved`` (found in
    the store from an earlier try), ``total`` (the sweep's chunks), ``wall_time_s``."""

    index: int
    count: int
    chunks: int
    computed: int
    saved: int
    total: int
    wall_time_s: float


def _record_path(out_dir, index: int, count: int) -> Path:
    return Path(out_dir) / UNITS_DIR / f"shard-{index}-of-{count}.json"


def shard_records(out_dir) -> list[dict]:
    """The shard records of ``out_dir/.units`` (``index``, ``count``, ``chunks``,
    ``finished``), for :mod:`igtrack_jax.app.merge`'s report; unreadable ones are
    skipped."""
    import json

    out = []
    for p in sorted((Path(out_dir) / UNITS_DIR).glob("shard-*-of-*.json")):
        try:
            rec = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def shard_sweep(
    out_dir,
    grid: grid_mod.Grid,
    index: int,
    count: int,
    *,
    objectives,
    filters=("cmkf",),
    trials: int,
    steps: int,
    seed: int,
    chunk_size: int | None = None,
    metrics_only: bool = False,
    devices: int | None = None,
    progress=None,
) -> ShardRun:
    """Compute shard ``index`` of ``count`` of a grid sweep into ``out_dir/.units``.

    Arguments as :func:`igtrack_jax.app.grid_sweep.grid_sweep`; ``progress(done,
    total)`` after each of the shard's chunks. An existing ``.units/`` of the same sweep
    (another shard's, or this one's earlier try) is joined, its saved chunks kept; one
    of another sweep is refused. Nothing is deleted, nothing assembled.

    Raises:
      ValidationError: ``shard`` for an index not below the count; the first differing
        setting when ``out_dir/.units`` holds another sweep (exit status 2).
      NonFiniteError: a non-finite number (that chunk is not saved; the others are).
    """
    from igtrack_jax.app.grid_sweep import _store, sweep_settings

    _check(int(index), int(count), f"{index}/{count}")
    t0 = time.perf_counter()
    settings = sweep_settings(
        grid,
        objectives=objectives,
        filters=filters,
        trials=trials,
        steps=steps,
        seed=seed,
        chunk_size=chunk_size,
        metrics_only=metrics_only,
    )
    tags = grid_mod.chunk_tags(
        grid,
        objectives=objectives,
        filters=filters,
        trials=trials,
        steps=steps,
        chunk_size=chunk_size,
        metrics_only=metrics_only,
    )
    mine = {_key(t) for t in shard_chunks(tags, index, count)}
    _, store = _store(
        out_dir, "grid_sweep", settings, resume=True, overwrite=False, devices=devices
    )
    if store is None:
        raise ValidationError("shard", "needs a single process per shard (no jax.distributed)")
    record = _record_path(out_dir, index, count)
    info = dict(index=index, count=count, chunks=len(mine), total=len(tags))
    formats.write_text(record, formats.json_dumps({**info, "finished": False}))
    done = [0]

    def step(o, f, d, t):
        done[0] += 1
        if progress is not None:
            progress(done[0], len(mine))

    computed = grid_mod.run_chunks(
        grid,
        lambda tag: _key(tag) in mine,
        store,
        objectives=objectives,
        filters=filters,
        trials=trials,
        steps=steps,
        seed=seed,
        chunk_size=chunk_size,
        metrics_only=metrics_only,
        devices=devices,
        progress=step,
    ).computed
    formats.write_text(record, formats.json_dumps({**info, "finished": True}))
    return ShardRun(
        index,
        count,
        len(mine),
        computed,
        len(mine) - computed,
        len(tags),
        time.perf_counter() - t0,
    )
