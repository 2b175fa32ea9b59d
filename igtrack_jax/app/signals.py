"""SIGINT and SIGTERM as exceptions, so that an interrupted command cleans up.

By default SIGTERM kills Python at once (no ``finally`` runs, so a temporary
file of an atomic write could stay behind) and SIGINT raises
``KeyboardInterrupt`` wherever the interpreter is. Inside
:func:`interrupts_raise` both raise :class:`Interrupted`, a ``BaseException``:
the atomic writers (:mod:`igtrack_jax.app.formats`) remove their temporary
files, no final file is ever partial (each is renamed into place whole), the
saved units of a study (:mod:`igtrack_jax.app.checkpoint`) stay, and the command
line prints one line and exits with the conventional status ``128 + signal``
(130 for SIGINT, 143 for SIGTERM). After the first signal both are ignored
until the cleanup is over, so a second Ctrl-C cannot cut it short.
"""

from __future__ import annotations

import contextlib
import shlex
import signal
import threading
from pathlib import Path
from typing import Iterator, Sequence

__all__ = ["Interrupted", "interrupts_raise", "interrupt_line"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """A SIGINT or SIGTERM arrived; ``status`` is ``128 + signum``."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        self.status = 128 + self.signum


@contextlib.contextmanager
def interrupts_raise() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` (main thread only;
    elsewhere the block runs unchanged). The previous handlers are restored on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        for s in SIGNALS:  # let the cleanup finish undisturbed
            signal.signal(s, signal.SIG_IGN)
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def interrupt_line(prog: str, argv: Sequence[str], err: BaseException, out_dir=None,
                   saved: int = 0, resumable: bool = False) -> str:
    """The one line printed after an interrupt: what was saved and how to go on."""
    name = err.name if isinstance(err, Interrupted) else "SIGINT"
    head = f"{prog}: interrupted by {name}"
    if resumable and out_dir is not None:
        args = [a for a in argv if a not in ("--resume", "--overwrite")] + ["--resume"]
        units = Path(out_dir) / ".units"
        what = (f"{saved} finished unit{'s' if saved != 1 else ''} saved in {units}"
                if saved else f"no unit finished yet ({units} is ready)")
        return (f"{head}: no partial file was left; {what}; resume with: "
                f"{prog} {' '.join(shlex.quote(a) for a in args)}")
    return f"{head}: no output file was written (nothing partial); run the command again"
