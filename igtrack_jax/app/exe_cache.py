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
atomically. A file that cannot be read or deserialised, or that does not compile
for the program's arguments, is ignored and replaced by the next export. The key covers the package's source, the JAX version, the
backend and its devices, so an upgrade or an edit never loads a stale program.
Programs that run user code (an objective, filter or target motion registered from
outside the package, or a user function compiled through the engine) are stored
under a key that also covers that code (:func:`user_code_fingerprint`): the
function's code object (its bytecode, constants and names, nested functions
included), its defaults, the values in its closure and the module-level names it
reads. Numbers, strings and arrays count by value, the package's and JAX's own
functions by name; an object with no stable form (a ``repr`` that names a memory
address) makes the program uncached, with a warning that says which value it was.
Editing the function (a different constant) changes the key; the same code
registered again in a later process finds its program.

:func:`enable_compile_cache` turns the store and JAX's persistent compilation cache on
(the command line calls it; a script or notebook calls it as
``igtrack_jax.app.enable_compile_cache()``) and :func:`disable_compile_cache` turns
both off.

Why not ``jax.experimental.serialize_executable`` (whole compiled executables)?
It was tried and rejected: on the CPU a deserialised closed loop crashed (its
LAPACK custom call reached an uninitialised function pointer) and, once that was
worked around, failed with ``Function compare_convert_fusion not found`` when a
second executable was loaded into the same process.
"""

from __future__ import annotations

import hashlib
import os
import sys
import types
import warnings
from pathlib import Path
from typing import Any

import jax
import jaxlib
import numpy as np
from jax import export

from igtrack_jax import association, engine, motions, mt_objectives
from igtrack_jax.app.formats import write_bytes
from igtrack_jax.app.signals import defer_interrupts
from igtrack_jax.kalman import FILTERS
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.params import Config

__all__ = [
    "ExecutableCache",
    "EXECUTABLES_DIR",
    "default_cache_dir",
    "disable_compile_cache",
    "enable_compile_cache",
    "set_executable_store",
    "stable_key",
    "user_code_fingerprint",
]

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


# --------------------------------------------------------------------------- user code

#: Modules whose functions and classes count by name: their code is fixed by the
#: package's source hash, the JAX, jaxlib, NumPy and Python versions in every key.
_NAMED_MODULES = (
    "igtrack_jax",
    "jax",
    "jaxlib",
    "numpy",
    "builtins",
    "math",
    "cmath",
    "functools",
    "operator",
    "itertools",
    "typing",
    "collections",
)

#: Bounds on what one fingerprint walks (objects visited, nesting depth).
_MAX_OBJECTS = 20_000
_MAX_DEPTH = 64


class Uncacheable(Exception):
    """Raised by :func:`user_code_fingerprint` for a value with no stable form."""


def _named_module(name) -> bool:
    name = str(name or "")
    return any(name == m or name.startswith(m + ".") for m in _NAMED_MODULES)


def _code_names(code: types.CodeType) -> set[str]:
    """The global and attribute names that ``code`` and its nested code objects read."""
    names = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            names |= _code_names(c)
    return names


class _Fingerprint:
    """A SHA-256 over a value's stable form (see :func:`user_code_fingerprint`)."""

    def __init__(self):
        self.h = hashlib.sha256()
        self.count = 0
        self.active: set[int] = set()  # functions being walked (recursion, cycles)

    def put(self, *parts) -> None:
        for p in parts:
            b = p if isinstance(p, bytes) else str(p).encode()
            self.h.update(len(b).to_bytes(8, "little"))
            self.h.update(b)

    def walk(self, x, where: str, depth: int = 0) -> None:
        self.count += 1
        if self.count > _MAX_OBJECTS or depth > _MAX_DEPTH:
            raise Uncacheable(f"{where}: too large or too deeply nested to fingerprint")
        if x is None or isinstance(x, (bool, int, float, complex, str, bytes)):
            self.put(type(x).__name__, repr(x))
        elif isinstance(x, (tuple, list)):
            self.put(type(x).__qualname__, len(x))
            for i, v in enumerate(x):
                self.walk(v, f"{where}[{i}]", depth + 1)
        elif isinstance(x, dict):
            self.put("dict", len(x))
            for k, v in sorted(x.items(), key=lambda kv: repr(kv[0])):
                self.walk(k, f"{where} key", depth + 1)
                self.walk(v, f"{where}[{k!r}]", depth + 1)
        elif isinstance(x, (set, frozenset)):
            self.put(type(x).__name__, len(x))
            for v in sorted(x, key=repr):
                self.walk(v, f"{where} item", depth + 1)
        elif isinstance(x, types.CodeType):
            self.code(x, where, depth)
        elif isinstance(x, types.FunctionType):
            self.function(x, where, depth)
        elif isinstance(x, types.MethodType):
            self.put("method")
            self.walk(x.__func__, where, depth + 1)
            self.walk(x.__self__, f"{where}.__self__", depth + 1)
        elif isinstance(x, types.ModuleType):
            self.put("module", x.__name__)
        elif _named_module(getattr(x, "__module__", None)) and hasattr(x, "__qualname__"):
            # the package's, JAX's, NumPy's or Python's own functions, jitted functions,
            # classes and dtypes: their code is in the key through the versions
            self.put("named", x.__module__, x.__qualname__)
        elif hasattr(x, "__wrapped__") and callable(x):  # jax.jit of a user function
            self.put("wrapped", type(x).__qualname__)
            self.walk(x.__wrapped__, where, depth + 1)
        elif hasattr(x, "func") and hasattr(x, "args") and hasattr(x, "keywords"):
            self.put("partial")  # functools.partial and the like
            self.walk(x.func, f"{where}.func", depth + 1)
            self.walk(tuple(x.args), f"{where}.args", depth + 1)
            self.walk(dict(x.keywords), f"{where}.keywords", depth + 1)
        elif isinstance(x, np.generic) or (hasattr(x, "dtype") and hasattr(x, "shape")):
            try:
                a = np.asarray(x)
            except Exception as e:  # noqa: BLE001 - e.g. a tracer
                raise Uncacheable(f"{where}: an array with no concrete value ({e})") from None
            if a.dtype == object:
                raise Uncacheable(f"{where}: an array of Python objects")
            self.put("array", a.dtype.str, a.shape, np.ascontiguousarray(a).tobytes())
        else:
            r = repr(x)
            if " at 0x" in r or "object at" in r:
                raise Uncacheable(
                    f"{where}: a {type(x).__qualname__} value ({r[:80]}) has no stable form "
                    "(its repr names a memory address); pass numbers or arrays instead"
                )
            self.put("repr", type(x).__module__, type(x).__qualname__, r)

    def code(self, c: types.CodeType, where: str, depth: int) -> None:
        self.put(
            "code",
            c.co_argcount,
            c.co_posonlyargcount,
            c.co_kwonlyargcount,
            c.co_flags,
            c.co_code,
            c.co_names,
            c.co_varnames,
            c.co_freevars,
            c.co_cellvars,
        )
        self.walk(tuple(c.co_consts), f"{where} (constants)", depth + 1)

    def function(self, f: types.FunctionType, where: str, depth: int) -> None:
        name = f"{f.__module__}.{f.__qualname__}"
        if id(f) in self.active:  # a recursive function, or two that call each other
            self.put("recursive", name)
            return
        self.active.add(id(f))
        try:
            own = _named_module(f.__module__)  # its code is in the key by name
            self.put("function", name if own else f.__qualname__)
            if not own:
                self.code(f.__code__, f"{where} ({name})", depth)
            self.walk(f.__defaults__, f"{where} ({name} defaults)", depth + 1)
            self.walk(f.__kwdefaults__, f"{where} ({name} keyword defaults)", depth + 1)
            for var, cell in zip(f.__code__.co_freevars, f.__closure__ or ()):
                try:
                    value = cell.cell_contents
                except ValueError:  # an empty cell
                    self.put("empty", var)
                    continue
                self.put("free", var)
                self.walk(value, f"{where} ({name}: closure variable {var!r})", depth + 1)
            g = {} if own else f.__globals__
            for var in sorted(_code_names(f.__code__)):
                if var in g and g[var] is not f:
                    self.put("global", var)
                    value = g[var]
                    self.walk(value, f"{where} ({name}: global {var!r})", depth + 1)
                    if isinstance(value, types.ModuleType) and not _named_module(value.__name__):
                        # a user module: the attributes the code may read from it
                        for attr in sorted(_code_names(f.__code__)):
                            if hasattr(value, attr):
                                self.put("attribute", attr)
                                self.walk(
                                    getattr(value, attr),
                                    f"{where} ({name}: {var}.{attr})",
                                    depth + 1,
                                )
        finally:
            self.active.discard(id(f))


def user_code_fingerprint(x, where: str = "value") -> str:
    """A hex SHA-256 of ``x``'s stable form, the same in every process for the same code
    and values: for a function its code object (bytecode, constants recursively, names),
    defaults, closure values and the module-level names it reads (recursively for user
    functions); numbers, strings and arrays by value; the package's, JAX's, NumPy's and
    Python's own functions and classes by name; other objects by their ``repr``.

    Raises:
      Uncacheable: for a value with no stable form (a ``repr`` that names a memory
        address, an array with no concrete value), naming where it was found.
    """
    fp = _Fingerprint()
    fp.walk(x, where)
    return fp.h.hexdigest()


def _outside(f) -> bool:
    f = getattr(f, "__wrapped__", f)
    return not str(getattr(f, "__module__", "") or "").startswith("igtrack_jax")


def _user_entry(entry) -> bool:
    """Whether a registry entry (a NamedTuple of functions and settings) holds user code."""
    return any(callable(v) and _outside(v) for v in entry)


def _user_code(fn, config):
    """``(description, value)`` pairs of the user code that the program may run: ``fn``
    itself if it is defined outside the package, and every registered objective, filter
    and target motion it may use that is (every registered motion is in every
    closed-loop program; a multi-target objective or association registered from
    outside the package counts for every program). ``None`` for a program whose
    configuration is of a kind this store does not know."""
    used = []
    if _outside(fn):
        used.append(("the compiled function", fn))
    for m in motions.in_order():
        if _user_entry(m):
            used.append((f"motion {m.name!r}", m))
    for reg in (mt_objectives.MULTI_OBJECTIVES, association.ASSOCIATIONS):
        for name in sorted(reg):
            if _user_entry(reg[name]):
                used.append((f"{reg.kind} {name!r}", reg[name]))
    cfg = config if isinstance(config, Config) else getattr(config, "config", None)
    if not isinstance(cfg, Config):
        return used if config is None or isinstance(config, tuple) else None
    try:
        obj, filt = OBJECTIVES.get(cfg.objective), FILTERS.get(cfg.filter)
    except Exception:  # noqa: BLE001 - an unknown name fails later, with its own message
        return None
    if _user_entry(obj):
        used.append((f"objective {cfg.objective!r}", obj))
    if _user_entry(filt):
        used.append((f"filter {cfg.filter!r}", filt))
    return used


def _user_code_key(fn, config) -> tuple[str | None, str | None]:
    """``(fingerprint, None)`` of the user code the program runs (``""`` if none), or
    ``(None, reason)`` when it cannot be fingerprinted (``reason`` is ``None`` for a
    configuration this store does not know: such programs are never stored)."""
    used = _user_code(fn, config)
    if used is None:
        return None, None
    if not used:
        return "", None
    h = hashlib.sha256()
    for what, value in used:
        try:
            h.update(what.encode() + user_code_fingerprint(value, what).encode())
        except Uncacheable as e:
            return None, str(e)
    return h.hexdigest(), None


def uncached_reason(fn, args, config=None) -> str | None:
    """Why the program of ``fn`` for ``args`` and ``config`` gets no stable key
    (:func:`stable_key`), or ``None`` if it gets one."""
    if jax.process_count() > 1:
        return "it spans several processes"
    leaves = jax.tree.leaves(args)
    if any(len(getattr(getattr(x, "sharding", None), "device_set", ())) > 1 for x in leaves):
        return "its arguments are sharded over several devices"
    user, reason = _user_code_key(fn, config)
    if user is None:
        return reason or "its configuration is of a kind the store does not know"
    return None


def stable_key(fn, args, config=None) -> str | None:
    """A key for ``fn`` compiled for ``args`` (and ``config``) that is the same in every
    process that would compile the same program; ``None`` when the program spans
    several processes or runs user code with no stable form (:func:`uncached_reason`).
    User code (a user function, or a registered objective, filter or motion defined
    outside the package) is in the key through :func:`user_code_fingerprint`."""
    if jax.process_count() > 1:
        return None
    user, _ = _user_code_key(fn, config)
    if user is None:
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
    if user:  # keys of programs without user code are those of earlier versions
        parts += (user, np.__version__, sys.version)
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:40]


def _compile_exported(store, fn, args, config, skey: str):
    """Compile through ``jax.export`` with the store: ``(executable, exported_now)``,
    or ``(None, True)`` if the program cannot be exported (then it is compiled as usual).
    A stored program that does not compile for ``args`` (a stale or foreign file that
    still deserialises) is never used: the program is exported again and replaces it."""
    exported = store.load(skey)
    if exported is not None:
        try:
            return jax.jit(exported.call).lower(*args).compile(), False
        except Exception:  # noqa: BLE001 - not this program: export it afresh
            store.loaded -= 1
    try:
        kwargs = {} if config is None else {"config": config}
        exported = export.export(fn)(*args, **kwargs)
        exe = jax.jit(exported.call).lower(*args).compile()
    except Exception:  # noqa: BLE001 - e.g. a program jax.export cannot express
        return None, True
    store.save(skey, exported)
    return exe, True


def _hook(fn, args, config):
    """The engine's compile hook (:func:`igtrack_jax.engine.set_compile_hook`) for the
    installed store: ``(executable, exported_now)``, or ``None`` (no stable key, or a
    program ``jax.export`` cannot express: the engine compiles it as usual)."""
    store = _STORE
    skey = stable_key(fn, args, config) if store is not None else None
    if skey is None:
        if store is not None:
            _warn_uncached(fn, args, config)
        return None
    exe, now = _compile_exported(store, fn, args, config, skey)
    return None if exe is None else (exe, now)


_WARNED: set[str] = set()


def _warn_uncached(fn, args, config) -> None:
    """Say once per reason why a program that runs user code is not stored (programs
    kept out for other reasons, several devices or processes, are not worth a warning)."""
    reason = _user_code_key(fn, config)[1]
    if reason and reason not in _WARNED:
        _WARNED.add(reason)
        warnings.warn(
            f"igtrack_jax: a program is compiled but not kept in the program store: {reason}",
            stacklevel=2,
        )


def set_executable_store(store: "ExecutableCache | None") -> "ExecutableCache | None":
    """Install ``store`` (``None``: none) as the engine's program store; returns the
    previous one. The engine asks it (through its one compile hook) before tracing."""
    global _STORE
    old, _STORE = _STORE, store
    engine.set_compile_hook(_hook if store is not None else None)
    return old


# --------------------------------------------------------------------------- turning it on

#: The name of the cache directory under ``$XDG_CACHE_HOME`` (or ``~/.cache``).
CACHE_DIR_NAME = "igtrack"

#: The JAX settings :func:`enable_compile_cache` changes, with the values they had
#: before its first call (restored by :func:`disable_compile_cache`).
_JAX_SETTINGS = (
    "jax_enable_compilation_cache",
    "jax_compilation_cache_dir",
    "jax_persistent_cache_min_compile_time_secs",
    "jax_persistent_cache_min_entry_size_bytes",
)
_SAVED_SETTINGS: dict | None = None
_APPLIED_SETTINGS: dict | None = None


def default_cache_dir() -> Path:
    """Where compiled programs are kept between processes: ``$XDG_CACHE_HOME/igtrack``,
    else ``~/.cache/igtrack`` (the command line's directory)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / CACHE_DIR_NAME


def enable_compile_cache(path=None) -> Path:
    """Keep compiled programs on disk, so that a later process loads them instead of
    tracing, lowering and compiling them again; returns the directory.

    Turns on JAX's persistent compilation cache in ``path`` for every program, however
    small or fast to compile, and installs the program store (:class:`ExecutableCache`)
    in ``path/programs``. Programs that run user-registered objectives, filters or
    motions are stored too, under a key that covers their code
    (:func:`user_code_fingerprint`). Call it once, before or after other work in the
    process; the command line calls it unless ``--no-compile-cache`` is given. Results
    are unchanged: a loaded program gives the arrays of the compiled one, bit for bit.

    Args:
      path: the cache directory (``None``: :func:`default_cache_dir`, the command
        line's).
    """
    from jax.experimental.compilation_cache import compilation_cache

    global _SAVED_SETTINGS, _APPLIED_SETTINGS
    path = Path(path).expanduser() if path is not None else default_cache_dir()
    current = {k: getattr(jax.config, k) for k in _JAX_SETTINGS}
    # what disable_compile_cache puts back: the settings before the first enable, unless
    # they were changed since (then the changed ones)
    if _SAVED_SETTINGS is None or current != _APPLIED_SETTINGS:
        _SAVED_SETTINGS = current
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    _APPLIED_SETTINGS = {k: getattr(jax.config, k) for k in _JAX_SETTINGS}
    # JAX decides once per process whether its cache is used: ask it again
    compilation_cache.reset_cache()
    set_executable_store(ExecutableCache(path / EXECUTABLES_DIR))
    return path


def disable_compile_cache() -> None:
    """Undo :func:`enable_compile_cache`: no program store, and JAX's persistent cache
    settings back to what they were before it (programs already compiled in this
    process stay in its in-memory cache)."""
    from jax.experimental.compilation_cache import compilation_cache

    global _SAVED_SETTINGS
    set_executable_store(None)
    if _SAVED_SETTINGS is not None:
        for k, v in _SAVED_SETTINGS.items():
            jax.config.update(k, v)
        _SAVED_SETTINGS = None
        compilation_cache.reset_cache()
