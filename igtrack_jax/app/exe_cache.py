"""Exported programs kept on disk between invocations of the command line.

JAX's persistent compilation cache (which the command line also turns on) skips
only XLA's compilation: every process still traces and lowers its programs, and
for the planner that is most of the time (about 8 s of the 9 s a planning
program takes to compile on the development CPU). :class:`ExecutableCache` is
the program store of the command line (installed with :func:`set_executable_store`,
which hands the engine its one compile hook): it keeps
each program that :func:`igtrack_jax.engine.compiled` builds as a serialised
``jax.export.Exported`` (StableHLO and its calling convention), one file per
:func:`stable_key`. A later process deserialises it (about a
millisecond) instead of tracing and lowering, and compiles it through
``jax.jit(exported.call)``, which the persistent cache answers with the
executable the first process compiled from the same module. The outputs are
bit-identical to those of the traced program (tested). Such a program reports the time
it took to load as its load time (:class:`igtrack_jax.engine.Program`'s
``load_time_s``, ``loaded_from_cache``; in a run, the same fields of
:class:`igtrack_jax.engine.RunOutput`) and a compile time of 0: no tracing or lowering
was done, and XLA's step is normally a read from the persistent cache.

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

import hashlib
from pathlib import Path
from typing import Any

import jax
import jaxlib
import numpy as np
from jax import export

from igtrack_jax import engine, motions
from igtrack_jax.app.formats import write_bytes
from igtrack_jax.app.signals import defer_interrupts
from igtrack_jax.kalman import FILTERS
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.params import Config

__all__ = ["ExecutableCache", "EXECUTABLES_DIR", "set_executable_store", "stable_key"]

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
                cls, serialized_name=f"igtrack_jax.{cls.__name__}"
            )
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

    @defer_interrupts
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

    @defer_interrupts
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


# --------------------------------------------------------------------------- keys and the hook

_SOURCE_HASH: str | None = None
_STORE: "ExecutableCache | None" = None


def _source_hash() -> str:
    """SHA-256 of this package's Python sources (any change invalidates stored programs)."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parents[1]
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


def _runs_user_code(fn, config) -> bool:
    """Whether the program may run code from outside this package: a function, or a
    registered objective, filter or target motion (every registered motion is in
    every closed-loop program), defined elsewhere."""

    def outside(f) -> bool:
        f = getattr(f, "__wrapped__", f)
        return not str(getattr(f, "__module__", "") or "").startswith("igtrack_jax")

    if outside(fn) or any(outside(m.step) for m in motions.MOTIONS.values()):
        return True
    cfg = config if isinstance(config, Config) else getattr(config, "config", None)
    if not isinstance(cfg, Config):
        return config is not None and not isinstance(config, tuple)
    try:
        obj, filt = OBJECTIVES.get(cfg.objective), FILTERS.get(cfg.filter)
    except Exception:  # noqa: BLE001 - an unknown name fails later, with its own message
        return True
    return outside(obj.fn) or outside(filt.predict) or outside(filt.update)


def stable_key(fn, args, config=None) -> str | None:
    """A key for ``fn`` compiled for ``args`` (and ``config``) that is the same in every
    process that would compile the same program; ``None`` when the program runs user
    code (:func:`_runs_user_code`) or spans several processes."""
    if jax.process_count() > 1 or _runs_user_code(fn, config):
        return None
    leaves = jax.tree.leaves(args)
    if any(len(getattr(getattr(x, "sharding", None), "device_set", ())) > 1 for x in leaves):
        return None
    dev = jax.devices()
    parts = (
        f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', repr(fn))}",
        repr(config),
        tuple(m.name for m in motions.in_order()),
        tuple(
            (
                tuple(np.shape(x)),
                str(np.asarray(x).dtype) if not hasattr(x, "dtype") else str(x.dtype),
                str(getattr(x, "sharding", None)),
            )
            for x in leaves
        ),
        str(jax.tree.structure(args)),
        _source_hash(),
        jax.__version__,
        getattr(jaxlib, "__version__", ""),
        jax.default_backend(),
        tuple(f"{d.platform}:{d.id}:{getattr(d, 'device_kind', '')}" for d in dev),
        bool(jax.config.jax_enable_x64),
        str(jax.config.jax_default_matmul_precision),
    )
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:40]


def _compile_exported(store, fn, args, config, skey: str):
    """Compile through ``jax.export`` with the store: ``(executable, exported_now)``,
    or ``(None, True)`` if the program cannot be exported (then it is compiled as usual)."""
    exported = store.load(skey)
    now = exported is None
    try:
        if exported is None:
            kwargs = {} if config is None else {"config": config}
            exported = export.export(fn)(*args, **kwargs)
        exe = jax.jit(exported.call).lower(*args).compile()
    except Exception:  # noqa: BLE001 - e.g. a program jax.export cannot express
        return None, True
    if now:
        store.save(skey, exported)
    return exe, now


def _hook(fn, args, config):
    """The engine's compile hook (:func:`igtrack_jax.engine.set_compile_hook`) for the
    installed store: ``(executable, exported_now)``, or ``None`` (no stable key, or a
    program ``jax.export`` cannot express: the engine compiles it as usual)."""
    store = _STORE
    skey = stable_key(fn, args, config) if store is not None else None
    if skey is None:
        return None
    exe, now = _compile_exported(store, fn, args, config, skey)
    return None if exe is None else (exe, now)


def set_executable_store(store: "ExecutableCache | None") -> "ExecutableCache | None":
    """Install ``store`` (``None``: none) as the engine's program store; returns the
    previous one. The engine asks it (through its one compile hook) before tracing."""
    global _STORE
    old, _STORE = _STORE, store
    engine.set_compile_hook(_hook if store is not None else None)
    return old
