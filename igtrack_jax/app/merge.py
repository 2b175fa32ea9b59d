"""``igtrack merge DIR [DIR ...]``: assemble a grid sweep from its saved chunks.

The shards of a sweep (``igtrack sweep --grid ... --shard I/N``,
:mod:`igtrack_jax.app.shards`) leave its chunks in ``DIR/.units/``, in one shared
directory or in several. The merge reads every directory's run manifest
(``.units/run.json``): all must describe the same sweep (the same settings, hence the
same settings hash; otherwise exit status 2 naming the first differing setting). It
rebuilds the grid from the manifest, lists the sweep's chunks
(:func:`igtrack_jax.grid.chunk_tags`) and finds each one, valid (record, checksum,
shapes: :func:`igtrack_jax.app.checkpoint.load_unit`), in one of the directories.

* If a chunk is missing from all of them, nothing is written: one line on standard
  error says how many are missing and which (their index in the sweep's chunk list,
  and the shard ``index mod N`` that holds each when the shards recorded one count
  ``N``), and the status is :data:`MISSING_STATUS`.
* Otherwise the files are assembled into ``--out`` (default: the first directory) by
  the code of a one-process run (:func:`igtrack_jax.app.grid_sweep.assemble`), so that
  ``sweep.json``, ``sweep.csv``, ``sweep.npz`` and the others equal those of one
  process bit for bit except the timing fields (``wall_time_s``, the calls'
  ``compile_time_s``, ``compiled_now``, ``run_time_s``, ``decision_time_s`` and the
  rows' ``decision_time_s``: the run times are the sums of the chunks' own). The
  output directory's ``.units/`` is then deleted; the other directories are left as
  they are.

Nothing is computed: a merge runs on a login node without the shards' devices.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Mapping

import jax

from igtrack_jax import grid as grid_mod
from igtrack_jax.app import inputs
from igtrack_jax.app.checkpoint import MANIFEST, UNITS_DIR, UnitStore, _differences, load_unit
from igtrack_jax.app.command import Command, h, out_for_writer, quiet_flag, report
from igtrack_jax.app.common import _version
from igtrack_jax.params import ValidationError

__all__ = ["MISSING_STATUS", "MissingChunks", "merge_sweep", "settings_hash", "COMMAND"]

#: Exit status of ``igtrack merge`` when some chunks are missing (nothing written).
MISSING_STATUS = 4

#: How many missing chunks the error line names (the count is always given).
_NAMED = 8


class MissingChunks(Exception):
    """Some chunks of the sweep are in none of the directories (nothing was written).

    Attributes:
      missing: ``(index, tag)`` of each, in the sweep's chunk order.
      total: the sweep's chunk count.
      counts: the shard counts the directories' shard records name.
    """

    def __init__(self, missing: list[tuple[int, dict]], total: int, counts: list[int]):
        self.missing, self.total, self.counts = missing, total, counts
        named = "; ".join(
            f"#{i} ({t['objective']}/{t['filter']}, points [{t['points'][0]}, "
            f"{t['points'][1]}), trials [{t['trials'][0]}, {t['trials'][1]})"
            + (f", shard {i % counts[0]}/{counts[0]}" if len(counts) == 1 else "")
            + ")"
            for i, t in missing[:_NAMED]
        )
        more = f"; and {len(missing) - _NAMED} more" if len(missing) > _NAMED else ""
        super().__init__(
            f"merge: {len(missing)} of {total} chunks are missing: {named}{more}; run "
            "the shards that hold them (or the sweep with --resume) and merge again"
        )


def settings_hash(manifest: Mapping[str, Any]) -> str:
    """The first 12 hex digits of the SHA-256 of a run manifest's canonical JSON."""
    from igtrack_jax.app.checkpoint import unit_key

    return unit_key(dict(manifest), "")[:12]


def _short(value, width: int = 60) -> str:
    text = json.dumps(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _manifest(d: Path) -> dict:
    path = d / UNITS_DIR / MANIFEST
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValidationError(
            "dirs", f"{str(d)!r} holds no saved chunks of a sweep (no {UNITS_DIR}/{MANIFEST})"
        ) from None
    except (OSError, ValueError):
        raise ValidationError("dirs", f"{str(path)!r} is unreadable") from None
    if not isinstance(doc, dict) or doc.get("study") != "grid_sweep":
        raise ValidationError(
            "dirs", f"{str(d)!r} holds the saved units of another command, not a grid sweep"
        )
    return doc


def _grid(settings: dict) -> grid_mod.Grid:
    """The sweep's grid, rebuilt from its coordinates (``itertools.product`` order:
    each axis's values are the distinct values in order of first appearance)."""
    names, coords = settings["grid"]["names"], settings["grid"]["coords"]

    def axis(n):
        return list(dict.fromkeys(c[n] for c in coords))

    fields = [(n, axis(n)) for n in names if n not in ("group", "motion", "horizon")]
    grid = grid_mod.make_grid(
        fields or None,
        groups=axis("group"),
        horizons=axis("horizon"),
        motions=axis("motion") if "motion" in names else None,
    )
    if [dict(c) for c in grid.coords] != coords or list(grid.names) != names:
        raise ValidationError("dirs", "the saved grid is not a product of its axes")
    return grid


def merge_sweep(dirs, out=None, *, quiet: bool = True) -> grid_mod.SweepResult:
    """Assemble a grid sweep from the chunks saved in ``dirs`` (see the module docstring).

    Args:
      dirs: directories holding ``.units/`` of one sweep (its shards' ``--out``).
      out: where the files go (default ``dirs[0]``); its ``.units/`` is deleted after.
      quiet: no progress bar.

    Returns:
      The :class:`~igtrack_jax.grid.SweepResult` written.

    Raises:
      ValidationError: a directory without a saved sweep, of another sweep (the settings
        hash differs; the message names the first differing setting) or of another
        package version.
      MissingChunks: some chunk is in none of the directories (nothing written).
    """
    from igtrack_jax.app.grid_sweep import assemble
    from igtrack_jax.app.shards import shard_records

    t0 = time.perf_counter()
    dirs = [Path(d) for d in dirs]
    if not dirs:
        raise ValidationError("dirs", "give at least one directory")
    docs = [_manifest(d) for d in dirs]
    first = docs[0]
    for d, doc in zip(dirs[1:], docs[1:]):
        diffs = _differences(first, doc)
        if diffs:
            field, a, b = diffs[0]
            raise ValidationError(
                "dirs",
                f"{str(d)!r} holds another sweep than {str(dirs[0])!r} (settings hash "
                f"{settings_hash(doc)} != {settings_hash(first)}; "
                f"{field.removeprefix('settings.')} is {_short(b)} there, "
                f"{_short(a)} in the first)",
            )
    version = first.get("version")
    if version != _version():
        raise ValidationError(
            "dirs",
            f"the chunks were saved by igtrack_jax {version}, this is {_version()}; "
            "merge with that version",
        )
    full = first["settings"]
    grid = _grid(full)
    sizes = dict(
        objectives=full["objectives"],
        filters=full["filters"],
        trials=full["trials"],
        steps=full["steps"],
        chunk_size=full["chunk_size"],
        metrics_only=full["metrics_only"],
    )
    tags = grid_mod.chunk_tags(grid, **sizes)
    where: dict[int, Path] = {}
    missing = []
    for i, tag in enumerate(tags):
        unit = {**full, "chunk": tag}
        d = next((d for d in dirs if load_unit(d / UNITS_DIR, unit, version) is not None), None)
        if d is None:
            missing.append((i, tag))
        else:
            where[i] = d
    if missing:
        counts = sorted({int(r["count"]) for d in dirs for r in shard_records(d) if "count" in r})
        raise MissingChunks(missing, len(tags), counts)
    index = {json.dumps(t, sort_keys=True): i for i, t in enumerate(tags)}

    class _Found:
        """The chunks where they were found (read-only; a chunk that fails to load
        after all is computed by the assembly and saved in the output's store)."""

        def __init__(self, units: UnitStore):
            self.units = units

        def load(self, tag):
            i = index.get(json.dumps(dict(tag), sort_keys=True))
            got = (
                None
                if i is None
                else load_unit(where[i] / UNITS_DIR, {**full, "chunk": tag}, version)
            )
            return None if got is None else got.arrays

        def save(self, tag, arrays):
            self.units.save({**full, "chunk": dict(tag)}, arrays, {})

    out_dir = out_for_writer(str(dirs[0] if out is None else out))
    units = UnitStore(out_dir, "grid_sweep", full, version, resume=True)
    saved_devices = int(full.get("devices", 1))
    devices = saved_devices if saved_devices <= jax.local_device_count() else None
    return assemble(
        out_dir,
        grid,
        units,
        _Found(units),
        seed=full["seed"],
        devices=devices,
        quiet=quiet,
        t0=t0,
        **sizes,
    )


# --------------------------------------------------------------------------- igtrack merge


def _grid_sweep_files() -> list[str]:
    from igtrack_jax.app.grid_sweep import COMMAND as SWEEP

    return list(SWEEP.files)


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "dirs",
        metavar="DIR",
        nargs="+",
        help="directories holding the saved chunks of one grid sweep (its shards' --out)",
    )
    p.add_argument("--out", metavar="OUT", help=h("where the files go", "the first DIR"))
    quiet_flag(p, "print nothing on success, no progress bar")


def cmd_merge(args, t_start: float) -> int:
    """``igtrack merge``: :func:`merge_sweep`; :data:`MISSING_STATUS` with one line when
    chunks are missing."""
    from igtrack_jax.app.command import fail

    for d in args.dirs:
        inputs.check_out_dir(d, "dirs", create=False)
    try:
        res = merge_sweep(args.dirs, args.out, quiet=args.quiet)
    except MissingChunks as e:
        fail(str(e))
        return MISSING_STATUS
    if not args.quiet:
        out = Path(args.dirs[0] if args.out is None else args.out)
        print(
            f"merged {len(res.coords)} points from {len(args.dirs)} director"
            f"{'y' if len(args.dirs) == 1 else 'ies'}"
        )
        report(out, None, args.quiet, t_start)
    return 0


COMMAND = Command(
    name="merge",
    help="assemble a grid sweep from its shards' saved chunks",
    description="Assemble a grid sweep computed in shards (igtrack sweep --grid ... "
    "--shard I/N): reads the chunks saved in each DIR/.units/ (all of one sweep), "
    "writes the files a one-process run writes (the same bytes, timings aside) and "
    f"deletes the output's .units/. Exits {MISSING_STATUS}, writing nothing, when a "
    "chunk is missing, naming it.",
    examples=[
        "igtrack merge out/grid",
        "igtrack merge /scratch/node*/grid --out out/grid",
    ],
    files=[f.replace("DIR/", "OUT/", 1) for f in _grid_sweep_files()],
    arguments=_arguments,
    main=cmd_merge,
)
