"""A small status printer for long commands (``igtrack run``).

On a terminal, :class:`Status` writes what the command is doing, with the
elapsed time, to standard error: each phase is one line that is rewritten in
place while it runs (a ticking clock) and closed with its duration. It prints
nothing when disabled: with ``--quiet``, or when standard error is not a
terminal (a pipe, a file, a test's captured stream), so logs and scripts see
no progress output.

Examples:
  >>> status = Status.for_terminal(quiet=False)     # doctest: +SKIP
  >>> with status.phase("compiling"):               # doctest: +SKIP
  ...     compile_it()
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from typing import IO, Iterator

__all__ = ["Status"]


class Status:
    """Phase lines with elapsed time on a stream (standard error by default).

    Args:
      enabled: print anything at all.
      stream: where to write (default ``sys.stderr``).
      prefix: the start of every line (the command's name).
      tick_s: how often the running phase's clock is redrawn [s]; 0 draws it
        only at the start and end of a phase.
    """

    def __init__(
        self,
        enabled: bool,
        stream: IO[str] | None = None,
        *,
        prefix: str = "igtrack",
        tick_s: float = 0.5,
    ):
        self.enabled = bool(enabled)
        self.stream = sys.stderr if stream is None else stream
        self.prefix = prefix
        self.tick_s = float(tick_s)
        self.t0 = time.perf_counter()

    @classmethod
    def for_terminal(cls, quiet: bool, stream: IO[str] | None = None, **kwargs) -> "Status":
        """A printer enabled only when not ``quiet`` and ``stream`` (default
        standard error) is a terminal.

        Args:
          quiet: the command's ``--quiet`` flag.
          stream: the stream to write to.
          **kwargs: passed to :class:`Status`.

        Returns:
          The printer.
        """
        stream = sys.stderr if stream is None else stream
        isatty = getattr(stream, "isatty", None)
        on_tty = bool(isatty()) if callable(isatty) else False
        return cls(not quiet and on_tty, stream, **kwargs)

    def elapsed(self) -> float:
        """Seconds since the printer was made."""
        return time.perf_counter() - self.t0

    def _line(self, text: str, end: str) -> None:
        if not self.enabled:
            return
        self.stream.write(f"\r\033[K{self.prefix} [{self.elapsed():7.1f} s] {text}{end}")
        self.stream.flush()

    def note(self, text: str) -> None:
        """One finished line: ``text`` with the elapsed time."""
        self._line(text, "\n")

    @contextlib.contextmanager
    def phase(self, text: str) -> Iterator[None]:
        """A phase: ``text ...`` with a ticking clock, then ``text: done in X s``.

        Args:
          text: what the command is doing (``"compiling"``, ``"running 200 x 100"``).
        """
        if not self.enabled:
            yield
            return
        start = time.perf_counter()
        stop = threading.Event()
        lock = threading.Lock()

        def draw() -> None:
            with lock:
                self._line(f"{text} ... {time.perf_counter() - start:.1f} s", "")

        def tick() -> None:
            while not stop.wait(self.tick_s):
                draw()

        draw()
        thread = threading.Thread(target=tick, daemon=True) if self.tick_s > 0 else None
        if thread is not None:
            thread.start()
        outcome = "done in"
        try:
            yield
        except BaseException:
            outcome = "stopped after"
            raise
        finally:
            stop.set()
            if thread is not None:
                thread.join()
            with lock:
                self._line(f"{text}: {outcome} {time.perf_counter() - start:.1f} s", "\n")
