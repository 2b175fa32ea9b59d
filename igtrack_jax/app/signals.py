"""SIGINT and SIGTERM: at any moment, a clean exit with one line on standard error.

The command line goes through three phases, each with its own handler; none ever
prints a traceback, and every one ends the process with the conventional status
``128 + signal`` (130 for SIGINT, 143 for SIGTERM):

* **Start-up** (:func:`install_early`; also after the command has returned). Nothing
  has been written yet, so the handler prints the line and ends the process at once
  (:func:`os._exit`): an exception raised inside an import, a C extension's set-up
  included, would print a traceback or abort the interpreter. :func:`console_entry`
  installs it before it imports the command line, and so before JAX, provided the
  package itself can be imported without JAX; ``igtrack_jax.app.cli.console_main``
  installs it too (when it runs, JAX has been imported).

* **The command** (:func:`interrupts_raise`). The handler records the signal and
  raises :class:`Interrupted` (a ``BaseException``) where the interpreter is, so that
  long Python work such as tracing a program stops at once and the command's cleanup
  runs: the atomic writers (:mod:`igtrack_jax.app.formats`) remove their temporary
  files, no final file is ever partial, and the saved units of a study
  (:mod:`igtrack_jax.app.checkpoint`) stay for ``--resume``. It does *not* raise where
  an exception would be swallowed or would break a write, and checks again 10 ms
  later (a one-shot ``SIGALRM`` timer), until it can. Those places are: a garbage
  collector callback (JAX's ``_xla_gc_callback`` among them: there an exception is
  printed as "Exception ignored" and lost), a ``__del__`` method or a
  :class:`weakref.finalize` callback, the package's file writers and unit saves
  (:mod:`~igtrack_jax.app.formats`, :mod:`~igtrack_jax.app.checkpoint`, and the
  program store's entry reads and writes, marked with :func:`defer_interrupts`),
  :meth:`pathlib.Path.write_bytes` and
  :meth:`~pathlib.Path.write_text` (JAX's persistent compilation cache writes its
  entries with them, not atomically: a cut write would leave a damaged entry that
  every later run warns about), and this module. An :class:`Interrupted` that is
  swallowed anyway (an unraisable exception: :data:`sys.unraisablehook`) is not
  printed and is raised again by the same check; a command that returns although a
  signal arrived still exits with the signal's status. A blocking call in C (XLA
  compiling a program, a running computation) keeps the interpreter from running any
  handler until it returns: the interrupt takes effect then.

* **A second signal** (from the first on, in any phase) ends the process at once,
  whatever the main thread is doing, with the first signal's status and the line (if
  it was not printed yet): a watcher thread reads the signals from the interpreter's
  wake-up file descriptor (:func:`signal.set_wakeup_fd`), so it sees them even while
  the main thread is blocked in C. A write in progress at that moment may leave its
  temporary file (``.NAME.*.tmp``) behind; final files are still never partial.

After an interrupt the command line ends the process with :func:`os._exit`, without
the interpreter's exit handlers: JAX's would free the XLA client that a compilation
or computation still running in another thread uses (``docs/reliability.md``).
"""

from __future__ import annotations

import atexit
import contextlib
import gc
import os
import pathlib
import shlex
import signal
import sys
import threading
import weakref
from pathlib import Path
from typing import Callable, Iterator, Sequence

__all__ = [
    "defer_interrupts",
    "Interrupted",
    "interrupts_raise",
    "interrupt_line",
    "install_early",
    "set_line",
    "report",
    "console_entry",
]

SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: Seconds between two checks of a signal that could not be raised yet.
RECHECK_S = 0.01

#: Modules whose code an interrupt never cuts: the atomic writers and the unit saves
#: (short calls each; nothing long runs below them).
DEFER_MODULES = frozenset({"igtrack_jax.app.formats", "igtrack_jax.app.checkpoint", __name__})

#: Functions an interrupt never cuts (:func:`defer_interrupts`), by their code objects.
_DEFER_FUNCTIONS: set = set()


def defer_interrupts(fn):
    """Decorator: a signal that arrives while ``fn`` runs is raised once it returns.
    For short calls only (a cache entry's read or write): the program store's
    :meth:`~igtrack_jax.app.exe_cache.ExecutableCache.load` and ``save``, which must
    neither leave half an entry nor swallow the interrupt in their ``except``; never
    for a call that traces or compiles, which would hold the interrupt for its whole
    duration."""
    _DEFER_FUNCTIONS.add(fn.__code__)
    return fn


class Interrupted(BaseException):
    """A SIGINT or SIGTERM arrived; ``status`` is ``128 + signum``. ``finished``: it
    arrived as the command ended, after its files were written."""

    def __init__(self, signum: int, finished: bool = False):
        super().__init__(signum)
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        self.status = 128 + self.signum
        self.finished = bool(finished)


class _State:
    """What this process's handlers know (one command at a time, main thread)."""

    def __init__(self):
        self.reset()
        self.prog = "igtrack"
        self.argv: list[str] = []
        self.teardown_registered = False

    def reset(self) -> None:
        self.signum: int | None = None  # the first signal
        self.delivered = False  # Interrupted raised into the command
        self.printed = False  # the one line is on standard error
        self.line: Callable[[Interrupted], str] | None = None
        self.finished_status: int | None = None
        self.exit_requested = False


_S = _State()
_PRINT_LOCK = threading.Lock()


def _line(err: Interrupted) -> str:
    if _S.finished_status is not None and _S.finished_status not in (130, 143):
        return (
            f"{_S.prog}: interrupted by {err.name} while exiting (the command had "
            f"ended with status {_S.finished_status})"
        )
    maker = _S.line
    if maker is not None:
        try:
            return maker(err)
        except Exception:  # noqa: BLE001 - never fail to exit
            pass
    return interrupt_line(_S.prog, _S.argv, err)


def _exit_now(signum: int) -> None:
    """End the process at once: the line (unless it was printed) and the status of the
    first signal. In the main thread inside :func:`report` (the line is being printed)
    the exit waits for the print to end."""
    first = _S.signum or signum
    if threading.current_thread() is threading.main_thread():
        if not _PRINT_LOCK.acquire(blocking=False):
            _S.exit_requested = True  # report() is printing the line: it exits after
            return
    else:
        _PRINT_LOCK.acquire(timeout=5.0)
    if not _S.printed:
        data = (_line(Interrupted(first)) + "\n").encode("utf-8", "replace")
        _S.printed = True
        try:
            os.write(2, data)
        except OSError:
            pass
    os._exit(128 + first)


def _early_handler(signum, frame):
    if _S.signum is None:
        _S.signum = signum
    _exit_now(signum)


def install_early(prog: str = "igtrack", argv: Sequence[str] | None = None) -> None:
    """Install the start-up handler (main thread only): a SIGINT or SIGTERM prints the
    line and ends the process at once. The console entry point calls this first.

    It also registers, once, the exit handler :func:`_ignore_during_teardown`, which
    runs after every exit handler registered later (JAX's among them)."""
    if threading.current_thread() is not threading.main_thread():
        return
    _S.prog = prog
    _S.argv = list(sys.argv[1:] if argv is None else argv)
    for s in SIGNALS:
        signal.signal(s, _early_handler)
    if not _S.teardown_registered:
        atexit.register(_ignore_during_teardown)
        _S.teardown_registered = True


def _ignore_during_teardown() -> None:
    """The last exit handler: from here on the interpreter frees its modules and objects
    (JAX's compiled programs among them, most of a second) and then puts back the
    default action of every signal that has a Python handler, so a signal in that
    window would kill the process with no line and a status of -2. The command has
    finished and its files are complete, so SIGINT and SIGTERM are ignored until the
    process has exited (with the command's status); Python keeps an ignored signal
    ignored. A signal before this point still ends the process with its status and
    the line."""
    if threading.current_thread() is not threading.main_thread():
        return
    for s in SIGNALS:
        try:
            signal.signal(s, signal.SIG_IGN)
        except (OSError, ValueError):
            pass


def set_line(maker: Callable[[Interrupted], str] | None) -> None:
    """The function that makes the line printed after an interrupt of the running
    command (what was saved, how to resume); a forced exit prints it too."""
    _S.line = maker


def report(line: str, stream=None) -> None:
    """Print the interrupt's line once (a second signal then exits without another)."""
    with _PRINT_LOCK:
        if not _S.printed:
            print(line, file=sys.stderr if stream is None else stream, flush=True)
            _S.printed = True
    if _S.exit_requested:  # a second signal arrived while the line was printed
        os._exit(128 + (_S.signum or signal.SIGINT))


def finished(status: int) -> None:
    """The command returned ``status``: a signal from now on ends the process at once
    with its status (and says so), or silently after an interrupt's line."""
    _S.finished_status = int(status)


def interrupted() -> bool:
    """Whether a SIGINT or SIGTERM arrived during this process's command."""
    return _S.signum is not None


# --------------------------------------------------------------------------- the command

_DEFER_CODES = frozenset(
    {
        weakref.finalize.__call__.__code__,
        pathlib.Path.write_bytes.__code__,
        pathlib.Path.write_text.__code__,
    }
)


def _jax_codes() -> frozenset:
    """:meth:`jax.stages.Lowered.compile`'s code, once JAX is imported: an exception
    raised just as XLA's compilation returns leaves JAX's caches in a state that
    :func:`jax.clear_caches` crashes on (a segmentation fault), so a signal that arrives
    during a compilation is raised when the compiled executable has been returned."""
    jax = sys.modules.get("jax")
    compile_fn = getattr(getattr(getattr(jax, "stages", None), "Lowered", None), "compile", None)
    code = getattr(compile_fn, "__code__", None)
    return frozenset() if code is None else frozenset({code})


def _deferred(frame) -> bool:
    """Whether an exception raised in ``frame`` would be swallowed, would cut a write or
    would leave JAX's caches broken."""
    codes = (
        _DEFER_CODES
        | _DEFER_FUNCTIONS
        | _jax_codes()
        | {getattr(cb, "__code__", None) for cb in gc.callbacks}
    )
    while frame is not None:
        code = frame.f_code
        if code is not _ENTRY_CODE and (
            code in codes
            or code.co_name == "__del__"
            or frame.f_globals.get("__name__") in DEFER_MODULES
        ):
            return True
        frame = frame.f_back
    return False


def _recheck_soon() -> None:
    """Check again 10 ms from now (a one-shot ``SIGALRM`` timer), and as soon as the main
    thread runs code outside the regions that defer a signal (a profile hook, while no
    profiler is installed): a loop that spends most of its time in such regions (a busy
    garbage collector, many unit loads) would otherwise rarely be caught outside."""
    if hasattr(signal, "setitimer"):  # elsewhere the hook, or the end of the block
        signal.setitimer(signal.ITIMER_REAL, RECHECK_S)
    if sys.getprofile() is None:
        sys.setprofile(_leave_hook)


def _leave_hook(frame, event, arg):
    """Profile hook while a signal waits: at the first call, or call into C, made
    outside the deferring regions, raise it there (an exception raised by a profile
    hook propagates from that point of the frame). Returns are skipped: raising as a
    deferring frame returns would raise inside it."""
    if event == "return" or _deferred(frame):
        return
    sys.setprofile(None)
    if _S.signum is not None and not _S.delivered:
        _S.delivered = True
        raise Interrupted(_S.signum)


def _deliver(frame) -> None:
    if _deferred(frame):
        _recheck_soon()
        return
    _S.delivered = True
    raise Interrupted(_S.signum)


def _command_handler(signum, frame):
    if _S.signum is not None:  # a second signal
        _exit_now(signum)
    _S.signum = signum
    _deliver(frame)


def _recheck_handler(signum, frame):
    if _S.signum is not None and not _S.delivered:
        _deliver(frame)


def _unraisable_hook(previous):
    def hook(unraisable):
        if isinstance(unraisable.exc_value, (Interrupted, KeyboardInterrupt)):
            if _S.signum is None:
                _S.signum = getattr(unraisable.exc_value, "signum", signal.SIGINT)
            _S.delivered = False  # swallowed: raise it again where it can propagate
            _recheck_soon()
            return
        previous(unraisable)

    return hook


class _Watcher:
    """A thread that reads the signal numbers the interpreter writes to its wake-up
    file descriptor, and ends the process at a second SIGINT or SIGTERM even while
    the main thread is blocked in C."""

    def __init__(self):
        self.read_fd, self.write_fd = os.pipe()
        os.set_blocking(self.write_fd, False)
        self.previous = signal.set_wakeup_fd(self.write_fd, warn_on_full_buffer=False)
        self.thread = threading.Thread(target=self._run, name="igtrack-signals", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        seen = 0
        while True:
            try:
                data = os.read(self.read_fd, 64)
            except OSError:
                return
            if not data or 0 in data:  # closed, or asked to stop
                return
            for b in data:
                if b in SIGNALS:
                    seen += 1
                    if seen >= 2:
                        _exit_now(b)

    def close(self) -> None:
        signal.set_wakeup_fd(self.previous)
        try:
            os.write(self.write_fd, b"\0")
        except OSError:
            pass
        self.thread.join(1.0)
        for fd in (self.read_fd, self.write_fd):
            with contextlib.suppress(OSError):
                os.close(fd)


@contextlib.contextmanager
def interrupts_raise(line: Callable[[Interrupted], str] | None = None) -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` where that is safe
    (see the module docstring), and a second signal ends the process at once (main
    thread only; elsewhere the block runs unchanged). ``line`` makes the line of a
    forced exit (:func:`set_line`). A signal that could not be raised before the block
    ends raises :class:`Interrupted` with ``finished=True`` as it ends. The previous
    handlers are restored on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _S.reset()
    _S.line = line
    old = {s: signal.signal(s, _command_handler) for s in SIGNALS}
    timer = hasattr(signal, "setitimer")
    old_alarm = signal.signal(signal.SIGALRM, _recheck_handler) if timer else None
    old_hook = sys.unraisablehook
    sys.unraisablehook = _unraisable_hook(old_hook)
    watcher = None
    try:
        watcher = _Watcher()
    except (OSError, ValueError):  # no pipe, or not the main interpreter
        pass
    body_ok = False
    try:
        yield
        body_ok = True
    finally:
        if sys.getprofile() is _leave_hook:
            sys.setprofile(None)
        if timer:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old_alarm)
        for s, h in old.items():
            signal.signal(s, h)
        sys.unraisablehook = old_hook
        if watcher is not None:
            watcher.close()
    if body_ok and _S.signum is not None:  # arrived where it could not be raised
        raise Interrupted(_S.signum, finished=True)


def interrupt_line(
    prog: str,
    argv: Sequence[str],
    err: BaseException,
    out_dir=None,
    saved: int = 0,
    resumable: bool = False,
) -> str:
    """The one line printed after an interrupt: what was saved and how to go on."""
    name = err.name if isinstance(err, Interrupted) else "SIGINT"
    head = f"{prog}: interrupted by {name}"
    if getattr(err, "finished", False):
        return f"{head} as the command finished: its output files are complete"
    if resumable and out_dir is not None:
        args = [a for a in argv if a not in ("--resume", "--overwrite")] + ["--resume"]
        units = Path(out_dir) / ".units"
        what = (
            f"{saved} finished unit{'s' if saved != 1 else ''} saved in {units}"
            if saved
            else f"no unit finished yet ({units} is ready)"
        )
        return (
            f"{head}: no partial file was left; {what}; resume with: "
            f"{prog} {' '.join(shlex.quote(a) for a in args)}"
        )
    return f"{head}: no output file was written (nothing partial); run the command again"


def console_entry() -> None:
    """The ``igtrack`` executable: the start-up handler first, then the command line
    (:func:`igtrack_jax.app.cli.console_main`), whose import brings in JAX."""
    install_early()
    from igtrack_jax.app.cli import console_main

    console_main()


#: The entry point's frame is below every command's: it never defers a signal (this
#: module's other code does).
_ENTRY_CODE = console_entry.__code__
