"""Exported programs kept on disk between invocations of the command line.

JAX's persistent compilation cache (which the command line also turns on) skips
only XLA's compilation: every process still traces and lowers its programs, and
for the planner that is most of the time (about 8 s of the 9 s a planning
program takes to compile on the development CPU). :class:`ExecutableCache` is
the :class:`igtrack_jax.engine.ExecutableStore` of the command line: it keeps
each program that :func:`igtrack_jax.engine.compiled` builds as a serialised
``jax.export.Exported`` (StableHLO and its calling convention), one file per
:func:`igtrack_jax.engine.stable_key`. A later process deserialises it (about a
millisecond) instead of tracing and lowering, and compiles it through
``jax.jit(exported.call)``, which the persistent cache answers with the
executable the first process compiled from the same module. The outputs are
bit-identical to those of the traced program (tested).

Files: ``DIR/<key>.jaxexport`` (``Exported.serialize()``'s bytes), written
atomically. A file that cannot be read or deserialised is ignored and replaced
by the next export. The key covers the package's source, the JAX version, the
backend and its devices, so an upgrade or an edit never loads a stale program;
programs that run user code (an objective or filter registered from outside the
package) are never stored.

Why not ``jax.experimental.serialize_executable`` (whole compiled executables)?
It was tried and rejected: on the CPU a deserialised closed loop crashed (its
LAPACK custom call reached an uninitialised function pointer) and, once that was
worked around, failed with ``Function compare_convert_fusion not found`` when a
second executable was loaded into the same process.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from igtrack_jax.app.formats import write_bytes

__all__ = ["ExecutableCache", "EXECUTABLES_DIR"]

#: Sub-directory of the command line's cache directory that holds the programs.
EXECUTABLES_DIR = "programs"

_REGISTERED = False


def _register_types() -> None:
    """Name the package's NamedTuples for ``jax.export``'s pytree serialisation (once)."""
    global _REGISTERED
    if _REGISTERED:
        return
    from jax import export

    from igtrack_jax.grid import TrialSummaries
    from igtrack_jax.params import Params, Scenario
    from igtrack_jax.planner import PlanResult
    from igtrack_jax.simulate import LoopState, Trajectory

    for cls in (Params, Scenario, Trajectory, LoopState, PlanResult, TrialSummaries):
        try:
            export.register_namedtuple_serialization(
                cls, serialized_name=f"igtrack_jax.{cls.__name__}")
        except ValueError:  # already registered (another import path)
            pass
    _REGISTERED = True


class ExecutableCache:
    """Serialised exported programs in ``path`` (created when the first is saved).

    Attributes:
      loaded, saved: how many programs this process loaded and saved.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.loaded = 0
        self.saved = 0

    def _file(self, key: str) -> Path:
        return self.path / f"{key}.jaxexport"

    def load(self, key: str) -> Any | None:
        """The program saved under ``key``, or ``None`` (missing or unreadable)."""
        f = self._file(key)
        if not f.exists():
            return None
        try:
            from jax import export

            _register_types()
            exported = export.deserialize(bytearray(f.read_bytes()))
        except Exception:  # noqa: BLE001 - a damaged or foreign file is never trusted
            return None
        self.loaded += 1
        return exported

    def save(self, key: str, exported: Any) -> None:
        """Keep ``exported`` under ``key``; a program that cannot be serialised (or a
        cache directory that cannot be written) is skipped silently: a cache only."""
        try:
            _register_types()
            data = bytes(exported.serialize())
            self.path.mkdir(parents=True, exist_ok=True)
            write_bytes(self._file(key), data)
        except Exception:  # noqa: BLE001 - a cache write never fails a command
            return
        self.saved += 1
