"""The skeleton every study shares: output directory, saved units, progress, final files.

A study (Table 2, the horizon sweep, the sensitivity study, ...) validates its
settings, then opens a :class:`StudyRun`: it creates the output directory, guards it
with a :class:`~igtrack_jax.app.checkpoint.UnitStore` (``--resume`` / ``--overwrite``)
and shows one progress bar. Each unit of work goes through :meth:`StudyRun.unit`
(loaded when a valid saved copy exists, else computed and saved at once). At the end
:meth:`StudyRun.finish` stamps the wall time into the study's JSON, writes every final
file as one atomic set (:func:`igtrack_jax.app.formats.write_files`) and removes the
saved units. What is left to a study is its own work: its units, its result dict, its
Markdown and figures.

Usage::

    with StudyRun("table2", out_dir, settings, total=8, quiet=q, resume=r, overwrite=o) as run:
        for cell in cells:
            unit = run.unit(cell_settings, lambda bar: compute(cell), label=f"group {g}")
        result = {"study": "table2", "version": run.version, ...}
        run.finish(result, {run.out / "table2.md": markdown}, "table2.json")
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from igtrack_jax.app.checkpoint import Unit, UnitStore
from igtrack_jax.app.common import _out_dir, _progress, _version
from igtrack_jax.app.formats import json_dumps, write_files

__all__ = ["StudyRun"]


class StudyRun:
    """One run of a study (a context manager around its progress bar).

    Args:
      name: the study's name (the unit store's command name).
      out_dir: output directory, created if missing (ConfigError if impossible).
      settings: the run's settings, as saved in the unit store's manifest; a
        ``--resume`` must find the same.
      total: the progress bar's length, in units of progress.
      quiet: no progress bar.
      resume: reuse the valid saved units of an interrupted run with these settings.
      overwrite: discard the saved units of an earlier unfinished run.
      units: ``False`` for a study without saved units (no unit store).

    Attributes:
      out: the output directory (:class:`pathlib.Path`).
      version: the package version, as written into the study's files.
      bar: the progress bar (a :class:`tqdm.tqdm`), while the context is open.
      t_start: the study's start (:func:`time.perf_counter`), for its wall time.
    """

    def __init__(
        self,
        name: str,
        out_dir,
        settings: Mapping[str, Any],
        *,
        total: int,
        quiet: bool = False,
        resume: bool = False,
        overwrite: bool = False,
        units: bool = True,
    ):
        self.name = name
        self.out = _out_dir(out_dir)
        self.version = _version()
        self.t_start = time.perf_counter()
        self.store = (
            UnitStore(self.out, name, settings, self.version, resume=resume, overwrite=overwrite)
            if units
            else None
        )
        self._total, self._quiet = total, quiet
        self.bar = None

    def __enter__(self) -> StudyRun:
        self.bar = _progress(self._total, self.name, self._quiet).__enter__()
        return self

    def __exit__(self, *exc) -> None:
        bar, self.bar = self.bar, None
        bar.__exit__(*exc)

    def unit(
        self,
        settings: Mapping[str, Any],
        compute: Callable[[Any], Unit],
        *,
        label: str | None = None,
        advance: int = 1,
    ) -> Unit:
        """A unit of work: loaded from the store when a valid copy is saved, else
        ``compute(bar)`` (which may advance the bar itself) and saved at once.

        Args:
          settings: the unit's fully resolved settings (its key).
          compute: ``compute(bar) -> Unit``, the work.
          label: shown beside the progress bar.
          advance: the unit's length on the progress bar; whatever ``compute`` did
            not advance is added when the unit is done.
        """
        if label is not None:
            self.bar.set_postfix_str(label)
        start = self.bar.n
        unit = self.store.load(settings)
        if unit is None:
            unit = compute(self.bar)
            self.store.save(settings, unit.arrays, unit.meta)
        done = self.bar.n - start
        if advance > done:
            self.bar.update(advance - done)
        return unit

    def advance(self, n: int = 1) -> None:
        """Move the progress bar by ``n`` (work that is not a saved unit)."""
        self.bar.update(n)

    def stamp(self, result: dict[str, Any]) -> dict[str, Any]:
        """Set ``result["wall_time_s"]``: the study's time so far [s]. Returns ``result``."""
        result["wall_time_s"] = time.perf_counter() - self.t_start
        return result

    def finish(
        self, result: dict[str, Any], contents: dict[Path, Any], json_name: str
    ) -> dict[str, Any]:
        """Write the study's final files as one set and remove its saved units.

        ``result`` gets ``wall_time_s`` (the study's time so far) as its last key,
        unless :meth:`stamp` gave it one already (a Markdown that quotes the wall time
        is made after the stamp, so that it and the JSON agree), and is serialised to
        ``out / json_name`` beside ``contents`` (path -> bytes or text, every other
        final file). Returns ``result``.
        """
        if "wall_time_s" not in result:
            self.stamp(result)
        contents = {**contents, self.out / json_name: json_dumps(result)}
        write_files(contents)
        if self.store is not None:
            self.store.finish()
        return result
