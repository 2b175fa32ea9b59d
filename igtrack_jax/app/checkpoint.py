"""Saved units of work, so that an interrupted study can be resumed.

A long command is split into *units* (a Table 2 cell, one group of the horizon
sweep, one setting of the sensitivity study, a chunk of (grid point, trial) pairs of a
grid sweep or of a chunked ``igtrack run``). Each finished unit is saved at
once in the output directory, and ``--resume`` loads the units that are there
and valid instead of computing them again.

The contract (for every command that uses it)
---------------------------------------------

* **Key.** :func:`unit_key` is the SHA-256 (first 32 hex digits) of the unit's
  *fully resolved* settings (every value that changes its result: group,
  objective, sizes, seed, horizon, all model parameters, the planner settings,
  the dtype) together with the package version, as canonical JSON (sorted
  keys). Two units share a key only if they would compute the same arrays.
* **Files.** A unit is two files in ``DIR/.units/``: ``<key>.npz`` (its arrays,
  an uncompressed NumPy archive) and ``<key>.json`` (``format``, ``key``,
  ``settings``, ``version``, ``npz_sha256``, ``npz_bytes`` and ``meta``: the
  unit's JSON-able results, timings included). Both are written atomically
  (:mod:`igtrack_jax.app.formats`: temporary file, ``fsync``, rename), the
  ``.npz`` first: the ``.json`` is the commit record, so a unit without it is
  not saved.
* **Validity.** :func:`load_unit` returns a unit only if its ``.json`` parses,
  names the same key, its settings and version hash to that key, and the
  ``.npz`` has exactly the recorded size and SHA-256 and loads. Anything else
  (missing, truncated, unreadable, edited) is *not* trusted: it returns
  ``None`` and the caller recomputes and overwrites the unit
  (:func:`unit_state` says why).
* **Run manifest.** :class:`UnitStore` guards the directory: ``.units/run.json``
  holds the command's settings. Without ``resume`` or ``overwrite`` an existing
  ``.units/`` (an unfinished run) is refused; with ``overwrite`` it is deleted;
  with ``resume`` its saved settings must equal the requested ones, else a
  :class:`~igtrack_jax.params.ValidationError` names the first differing
  setting (exit status 2). :meth:`UnitStore.finish` deletes ``.units/`` after
  the final outputs are written, so a finished directory holds the outputs only.
* **Non-finite numbers** are never saved: the engine raises before a unit can
  be built from them.

Usage::

    store = UnitStore(out, "table2", settings, version, resume=resume, overwrite=overwrite)
    for cell in cells:
        unit = store.load(cell_settings)
        if unit is None:
            arrays, meta = compute(cell)
            store.save(cell_settings, arrays, meta)
        else:
            arrays, meta = unit.arrays, unit.meta
    write_final_outputs(...)
    store.finish()
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from igtrack_jax.app.formats import json_dumps, npz_bytes, write_bytes, write_text
from igtrack_jax.params import ValidationError

__all__ = [
    "UNITS_DIR",
    "MANIFEST",
    "Unit",
    "unit_key",
    "save_unit",
    "load_unit",
    "unit_state",
    "saved_units",
    "UnitStore",
    "ChunkUnits",
]

#: Sub-directory of the output directory that holds the saved units.
UNITS_DIR = ".units"
#: The run manifest inside :data:`UNITS_DIR`.
MANIFEST = "run.json"
#: Version of the unit record layout.
FORMAT = 1


class Unit(NamedTuple):
    """A saved unit: ``arrays`` (name -> ndarray) and ``meta`` (its JSON results)."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]


def _canonical(obj: Any) -> str:
    return json.dumps(json.loads(json_dumps(obj)), sort_keys=True, separators=(",", ":"))


def unit_key(settings: Mapping[str, Any], version: str) -> str:
    """The key of a unit: SHA-256 of its canonical resolved settings and the version."""
    text = _canonical({"settings": dict(settings), "version": version})
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]


def _paths(units_dir: Path, key: str) -> tuple[Path, Path]:
    return units_dir / f"{key}.npz", units_dir / f"{key}.json"


def save_unit(
    units_dir,
    settings: Mapping[str, Any],
    version: str,
    arrays: Mapping[str, Any],
    meta: Mapping[str, Any],
) -> str:
    """Save one finished unit atomically (``.npz``, then its ``.json`` record).

    Args:
      units_dir: the ``.units`` directory (created if missing).
      settings: the unit's fully resolved settings (JSON-able).
      version: the package version.
      arrays: its arrays; meta: its JSON-able results (strict JSON: no NaN).

    Returns:
      The unit's key.
    """
    units_dir = Path(units_dir)
    units_dir.mkdir(parents=True, exist_ok=True)
    key = unit_key(settings, version)
    data = npz_bytes(**arrays)
    record = dict(
        format=FORMAT,
        key=key,
        settings=dict(settings),
        version=version,
        npz_sha256=hashlib.sha256(data).hexdigest(),
        npz_bytes=len(data),
        meta=dict(meta),
    )
    text = json_dumps(record)  # serialised before anything is written
    npz_path, json_path = _paths(units_dir, key)
    write_bytes(npz_path, data)
    write_text(json_path, text)
    return key


def unit_state(units_dir, key: str) -> tuple[str, str]:
    """``("ok" | "missing" | "corrupt", reason)`` of the unit ``key``."""
    return _read(Path(units_dir), key)[1:]


def _read(units_dir: Path, key: str) -> tuple[Unit | None, str, str]:
    npz_path, json_path = _paths(units_dir, key)
    if not json_path.exists():
        return None, "missing", "no record"
    try:
        record = json.loads(json_path.read_text(encoding="utf-8"))
        ok = (
            isinstance(record, dict)
            and record.get("format") == FORMAT
            and record.get("key") == key
            and unit_key(record["settings"], record["version"]) == key
        )
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return None, "corrupt", "unreadable record"
    if not ok:
        return None, "corrupt", "record does not match its key"
    try:
        data = npz_path.read_bytes()
    except OSError:
        return None, "corrupt", "arrays missing"
    if len(data) != record.get("npz_bytes") or hashlib.sha256(data).hexdigest() != record.get(
        "npz_sha256"
    ):
        return None, "corrupt", "arrays fail their checksum"
    try:
        import io

        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except Exception:  # noqa: BLE001 - any unreadable archive is corrupt
        return None, "corrupt", "arrays unreadable"
    return Unit(arrays, dict(record.get("meta") or {})), "ok", ""


def load_unit(units_dir, settings: Mapping[str, Any], version: str) -> Unit | None:
    """The saved unit of ``settings`` if it is there and valid, else ``None``
    (missing or corrupt: the caller recomputes it)."""
    return _read(Path(units_dir), unit_key(settings, version))[0]


def saved_units(out_dir) -> int:
    """How many valid-looking unit records ``out_dir/.units`` holds (for messages)."""
    units = Path(out_dir) / UNITS_DIR
    if not units.is_dir():
        return 0
    return sum(1 for p in units.glob("*.json") if p.name != MANIFEST)


def _differences(saved: Any, wanted: Any, path: str = "") -> list[tuple[str, Any, Any]]:
    """Every leaf where two manifests differ: ``(dotted field, saved, wanted)``, keys in
    sorted order, depth first (a key on one side only differs as ``"<absent>"``)."""
    if isinstance(saved, dict) and isinstance(wanted, dict):
        out: list[tuple[str, Any, Any]] = []
        for k in sorted(set(saved) | set(wanted), key=str):
            sub = f"{path}.{k}" if path else str(k)
            if k not in saved or k not in wanted:
                out.append((sub, saved.get(k, "<absent>"), wanted.get(k, "<absent>")))
            else:
                out += _differences(saved[k], wanted[k], sub)
        return out
    return [] if saved == wanted else [(path or "settings", saved, wanted)]


class UnitStore:
    """The saved units of one command in ``out_dir/.units`` (see the module docstring).

    Args:
      out_dir: the command's output directory (must exist).
      study: the command's name (``"table2"``, ``"sweep"``); part of the manifest.
      settings: the command's resolved settings (JSON-able); compared on resume.
      version: the package version.
      resume: load valid saved units (else an existing ``.units/`` is refused).
      overwrite: delete an existing ``.units/`` and start again.

    Raises:
      ValidationError: ``out`` when ``.units/`` exists and neither flag is given,
        ``resume`` when both are, or the first differing setting on resume (the
        message lists every differing setting).
    """

    def __init__(
        self,
        out_dir,
        study: str,
        settings: Mapping[str, Any],
        version: str,
        *,
        resume: bool = False,
        overwrite: bool = False,
    ):
        if resume and overwrite:
            raise ValidationError("resume", "--resume and --overwrite exclude each other")
        self.out_dir = Path(out_dir)
        self.dir = self.out_dir / UNITS_DIR
        self.study = study
        self.version = version
        self.loaded = 0
        self.computed = 0
        manifest = {
            "study": study,
            "version": version,
            "settings": json.loads(json_dumps(settings)),
        }
        #: Whether this store started an empty ``.units/`` (see :meth:`abandon`).
        self.created = not self.dir.exists() or overwrite
        if self.dir.exists():
            if overwrite:
                shutil.rmtree(self.dir)
            elif not resume:
                raise ValidationError(
                    "out",
                    f"{str(self.out_dir)!r} holds the saved units of an "
                    f"unfinished run ({UNITS_DIR}/); add --resume to "
                    "continue it or --overwrite to discard it",
                )
            else:
                self._check_manifest(manifest)
        self.dir.mkdir(parents=True, exist_ok=True)
        write_text(self.dir / MANIFEST, json_dumps(manifest))

    def _check_manifest(self, manifest: dict[str, Any]) -> None:
        try:
            saved = json.loads((self.dir / MANIFEST).read_text(encoding="utf-8"))
            if not isinstance(saved, dict):
                raise ValueError
        except (OSError, ValueError, RecursionError):
            return  # unreadable: nothing to compare; units are checked by key anyway
        diffs = _differences(saved, manifest)
        if diffs:
            # the first differing field names the error; the message lists every one
            (field, old, new), rest = diffs[0], diffs[1:]
            field = field.removeprefix("settings.")
            also = "".join(
                f"; {f.removeprefix('settings.')} has {json.dumps(o)}, requested {json.dumps(n)}"
                for f, o, n in rest
            )
            count = f" ({len(diffs)} settings differ)" if rest else ""
            raise ValidationError(
                field,
                f"the saved run in {str(self.dir)!r}{count} has "
                f"{json.dumps(old)}, requested {json.dumps(new)}{also}; "
                "resume with the saved settings or use --overwrite",
            )

    def load(self, settings: Mapping[str, Any]) -> Unit | None:
        """The saved unit of ``settings`` (valid) or ``None``."""
        unit = load_unit(self.dir, settings, self.version)
        self.loaded += unit is not None
        return unit

    def save(
        self, settings: Mapping[str, Any], arrays: Mapping[str, Any], meta: Mapping[str, Any]
    ) -> str:
        """Save a finished unit; returns its key."""
        self.computed += 1
        return save_unit(self.dir, settings, self.version, arrays, meta)

    def finish(self) -> None:
        """Delete ``.units/``: the final outputs are written."""
        shutil.rmtree(self.dir, ignore_errors=True)

    def abandon(self) -> None:
        """After a refused input or a non-finite result: delete ``.units/`` if this
        store started it, so that the directory is left as it was (a run that met a
        non-finite number is not worth resuming); the saved units of an earlier run
        (``resume``) are kept."""
        if self.created:
            shutil.rmtree(self.dir, ignore_errors=True)


class ChunkUnits:
    """A :class:`UnitStore` as the :class:`igtrack_jax.grid.ChunkStore` of a grid sweep
    or a chunked run: each chunk is a unit whose settings are the run's resolved
    ``settings`` plus the chunk's tag (objective, filter, point and trial ranges).

    Args:
      store: the command's :class:`UnitStore`.
      settings: the run's resolved settings (JSON-able), part of every chunk's key.
    """

    def __init__(self, store: UnitStore, settings: Mapping[str, Any]):
        self.store = store
        self.settings = json.loads(json_dumps(dict(settings)))

    def _unit(self, tag: Mapping[str, Any]) -> dict[str, Any]:
        return {**self.settings, "chunk": dict(tag)}

    def load(self, tag: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
        """The saved arrays of chunk ``tag`` if valid, else ``None``."""
        unit = self.store.load(self._unit(tag))
        return None if unit is None else unit.arrays

    def save(self, tag: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
        """Save the finished chunk ``tag`` (atomically)."""
        self.store.save(self._unit(tag), arrays, {})
