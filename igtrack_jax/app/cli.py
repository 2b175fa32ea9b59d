"""The ``igtrack`` command line (``docs/formats.md``).

Subcommands::

    igtrack plan FILE|-            JSON planning problems in, JSON plans out (stdout)
    igtrack run   [...] --out DIR  one closed-loop Monte Carlo batch -> summary.json, results.npz, trials.csv
    igtrack plot RUN_DIR [--out DIR] [--trial N]       a run's figures (PNG and PDF)
    igtrack configs                the packaged run configs
    igtrack table2 [...] --out DIR the paper's Table 2 (igtrack_jax.app.table2)
    igtrack sweep --horizons 1,2,... [...] --out DIR   the horizon study (Figs. 7-8)
    igtrack sweep --grid NAME=V1,V2 [--grid ...] [...] --out DIR   a grid sweep
    igtrack sweep --grid ... --shard I/N|auto --out DIR  one job-array shard of a grid sweep
    igtrack merge DIR [DIR ...]                        a grid sweep's files from its shards
    igtrack objectives [...] --out DIR                 every objective x group x filter
    igtrack multitarget [...] --out DIR                several targets: K x pd x clutter x ...
    igtrack sensitivity [...] --out DIR                the settings the paper leaves open
    igtrack timing [...] --out DIR                     the paper's IG/KF timing claim
    igtrack bench [--quick] --out DIR                  the performance comparison

Each subcommand is a :class:`~igtrack_jax.app.command.Command` declared in the module
that does its work; :data:`SUBCOMMANDS` is the table that lists them. This module only
builds the parser from that table, dispatches, and turns errors and signals into exit
statuses.

Every subcommand exits 0 on success and 2, with one line
``igtrack: error: <field>: <message>`` on standard error, on invalid input (bad
flags included); 3 when a non-finite number appeared in a run (the line names
the configuration, the trial, the step and the field); 130 / 143 after SIGINT /
SIGTERM (one line: what was saved, how to resume; ``docs/reliability.md``). All input is turned into values (:mod:`igtrack_jax.app.inputs`, which applies
the core's rules) before any computation or file write; files are written
atomically (:mod:`igtrack_jax.app.formats`).
The entry point enables float64 (``jax_enable_x64``) before computing anything;
library modules never change global JAX settings.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import textwrap
import time
from pathlib import Path
from typing import Sequence

import jax

from igtrack_jax.app import signals
from igtrack_jax.app import xla_threads
from igtrack_jax.app.command import PROG, Command, fail
from igtrack_jax.app.command import STUDY_DEFAULTS, prepare_out_dir  # noqa: F401  (old paths)
from igtrack_jax.app.sweep import SWEEP_DEFAULT_GROUPS  # noqa: F401  (old path)
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.finite import NonFiniteError

#: The subcommands, in the order ``igtrack --help`` lists them: each row names the
#: :class:`~igtrack_jax.app.command.Command` that declares it (``module:attribute``).
#: A row whose command has a ``mode_flag`` is a second mode of the subcommand above it
#: (``sweep --grid``). A new subcommand is one module and one row here.
SUBCOMMANDS: tuple[str, ...] = (
    "igtrack_jax.app.plan:COMMAND",
    "igtrack_jax.app.run:RUN",
    "igtrack_jax.app.runs:PLOT",
    "igtrack_jax.app.run:CONFIGS",
    "igtrack_jax.app.table2:COMMAND",
    "igtrack_jax.app.sweep:COMMAND",
    "igtrack_jax.app.grid_sweep:COMMAND",
    "igtrack_jax.app.merge:COMMAND",
    "igtrack_jax.app.sensitivity:COMMAND",
    "igtrack_jax.app.objectives_study:COMMAND",
    "igtrack_jax.app.multitarget_study:COMMAND",
    "igtrack_jax.app.design:COMMAND",
    "igtrack_jax.app.timing:COMMAND",
    "igtrack_jax.app.bench:COMMAND",
)


#: Setting this environment variable (to anything but ``""`` or ``"0"``) turns the
#: persistent compilation cache off, like ``--no-compile-cache``.
NO_COMPILE_CACHE_ENV = "IGTRACK_NO_COMPILE_CACHE"


def compile_cache_dir() -> Path:
    """Where compiled programs are kept between invocations:
    ``$XDG_CACHE_HOME/igtrack``, else ``~/.cache/igtrack``
    (:func:`igtrack_jax.app.exe_cache.default_cache_dir`)."""
    from igtrack_jax.app.exe_cache import default_cache_dir

    return default_cache_dir()


def enable_compile_cache(path: Path) -> None:
    """Turn on JAX's persistent compilation cache in ``path`` for every program,
    however small or fast to compile, and keep whole compiled programs in
    ``path/programs``: a second invocation loads them instead of tracing, lowering
    and compiling (:func:`igtrack_jax.app.exe_cache.enable_compile_cache`, the function
    a Python user calls as ``igtrack_jax.app.enable_compile_cache()``)."""
    from igtrack_jax.app.exe_cache import enable_compile_cache as enable

    enable(path)


def _compile_cache_wanted(args) -> bool:
    import os

    if getattr(args, "no_compile_cache", False):
        return False
    return os.environ.get(NO_COMPILE_CACHE_ENV, "") in ("", "0")


class _UsageError(Exception):
    """Raised by :meth:`_Parser.error` instead of printing usage and exiting."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors become one line and exit status 2 (via main).

    ``mode_hints`` (flag -> line) names, for a flag of a subcommand's other mode, the
    flag that selects that mode (``--chunk-size: needs --grid ...``) instead of
    argparse's "unrecognized arguments"."""

    mode_hints: dict[str, str] = {}

    def error(self, message: str):  # noqa: D401 - argparse API
        if message.startswith("unrecognized arguments:"):
            for token in message.split(":", 1)[1].split():
                flag = token.split("=", 1)[0]
                if flag in self.mode_hints:
                    raise ConfigError(flag, self.mode_hints[flag])
        raise _UsageError(" ".join(message.split()))


def _fail(message: str) -> None:
    fail(message)


# --------------------------------------------------------------------------- parser


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilogs' line breaks (examples, files written)."""

    def __init__(self, prog):
        super().__init__(prog, max_help_position=32, width=100)


def commands() -> list[Command]:
    """The commands of :data:`SUBCOMMANDS`, in order."""
    out = []
    for row in SUBCOMMANDS:
        module, _, attr = row.partition(":")
        out.append(getattr(importlib.import_module(module), attr))
    return out


def _mode(argv: Sequence[str], table: list[Command]) -> Command | None:
    """The mode that ``argv`` selects for its subcommand (its ``mode_flag`` given after
    the subcommand's name), or ``None`` for the subcommand's main mode."""
    name = next((a for a in argv if not a.startswith("-")), None)
    for c in table:
        if c.name == name and c.mode_flag is not None:
            rest = list(argv)[list(argv).index(name) + 1 :]
            if any(a == c.mode_flag or a.startswith(c.mode_flag + "=") for a in rest):
                return c
    return None


class _FlagRecorder:
    """Stands in for a parser to learn which option strings a command declares."""

    def __init__(self):
        self.flags: set[str] = set()

    def add_argument(self, *names, **kwargs) -> None:
        self.flags.update(n for n in names if n.startswith("-"))


def _flags(command: Command) -> set[str]:
    recorder = _FlagRecorder()
    command.arguments(recorder)
    return recorder.flags


def _add(sub, command: Command, other: Command | None) -> dict[str, str]:
    """Add ``command``'s parser; returns, for each flag of its ``other`` mode that it
    lacks, the line that says which flag selects that mode."""
    epilog = "examples:\n" + "\n".join(f"  {e}" for e in command.examples)
    if command.files:
        epilog += "\n\nwrites:\n" + "\n".join(f"  {x}" for x in command.files)
    p = sub.add_parser(
        command.name,
        help=command.help,
        description=textwrap.fill(command.description, 96),
        epilog=epilog,
        formatter_class=_Formatter,
        allow_abbrev=False,
    )
    if other is not None:
        mine = _flags(command)
        selector = other.mode_flag or command.mode_flag
        why = (
            f"needs {selector} (a flag of 'igtrack {command.name} {selector}')"
            if other.mode_flag
            else f"is not a flag of 'igtrack {command.name} {selector}'"
        )
        hints = {f: why for f in _flags(other) - mine}
    else:
        hints = {}
    command.arguments(p)
    p.set_defaults(handler=command.main)
    return hints


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The argument parser, built from :data:`SUBCOMMANDS` (values stay strings;
    :mod:`igtrack_jax.app.inputs` checks them, so that every error names its field the
    same way). ``argv`` selects a subcommand's mode (``sweep --grid``). Prefix
    abbreviations of options are refused (``allow_abbrev=False``)."""
    from igtrack_jax import __version__

    parser = _Parser(
        prog=PROG,
        allow_abbrev=False,
        formatter_class=_Formatter,
        description="Information-geometry UAV target tracking (JAX Monte Carlo "
        "engine): plan, run, reproduce the paper's Table 2 and horizon study, "
        "sweep parameter grids, benchmark.",
        epilog="run 'igtrack COMMAND --help' for a command's options, examples "
        "and the files it writes; docs/formats.md describes every file.\n\n"
        f"Compiled programs are cached in {compile_cache_dir()} "
        f"($XDG_CACHE_HOME/{PROG}, else ~/.cache/{PROG}); --no-compile-cache "
        f"or {NO_COMPILE_CACHE_ENV}=1 turns the cache off.\n\n"
        f"XLA:CPU's runtime runs one thread per CPU device (faster for this "
        f"engine's small kernels; the same results); {xla_threads.ENV}=all "
        f"keeps XLA's own pool, {xla_threads.ENV}=N asks for N threads.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument(
        "--no-compile-cache",
        action="store_true",
        help=f"do not use the persistent compilation cache ({compile_cache_dir()})",
    )
    sub = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=_Parser
    )
    table = commands()
    chosen = _mode(argv, table)
    name = next((a for a in argv if not a.startswith("-")), None)
    for c in table:
        if c.mode_flag is not None:
            continue
        modes = [m for m in table if m.name == c.name and m.mode_flag is not None]
        if chosen is not None and chosen.name == c.name:
            hints = _add(sub, chosen, c)
        else:
            hints = _add(sub, c, modes[0] if modes else None)
        if c.name == name:
            parser.mode_hints = hints
    return parser


# --------------------------------------------------------------------------- entry


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``igtrack`` console script; returns the exit status.

    0 on success; 2 with one line ``igtrack: error: <field>: <message>`` on
    invalid input (argument errors included); 3 when a run or a plan produced a
    non-finite number; 130 / 143 after SIGINT / SIGTERM (one line:
    :mod:`igtrack_jax.app.signals`); 1 when a delegated module is missing.
    """
    from igtrack_jax.app.checkpoint import saved_units

    t_start = time.perf_counter()
    jax.config.update("jax_enable_x64", True)
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
    except (_UsageError, ConfigError) as e:
        _fail(str(e))
        return 2
    except SystemExit as e:  # --help, --version
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    if _compile_cache_wanted(args):
        enable_compile_cache(compile_cache_dir())
    try:
        threads = xla_threads.requested_threads()
    except ValueError as e:
        _fail(str(e))
        return 2
    # A command that joins jax.distributed creates the backends after the join itself
    # (with XLA's own pool); every other one gets its runtime threads here.
    if not (
        getattr(args, "distributed", False)
        or any(
            getattr(args, k, None) is not None
            for k in ("coordinator", "num_processes", "process_id")
        )
    ):
        xla_threads.limit_threads(threads)

    def line(err: BaseException) -> str:
        out = getattr(args, "out", None)
        resumable = out is not None and (Path(out) / ".units").is_dir()
        return signals.interrupt_line(
            PROG, argv, err, out, saved_units(out) if out else 0, resumable
        )

    try:
        with signals.interrupts_raise(line):
            return args.handler(args, t_start)
    except ConfigError as e:
        _fail(str(e))
        return 2
    except NonFiniteError as e:
        _fail(str(e))
        return 3
    except (signals.Interrupted, KeyboardInterrupt) as e:
        signals.report(line(e))
        return e.status if isinstance(e, signals.Interrupted) else 130


def console_main() -> None:
    """The ``igtrack`` executable (and ``python -m igtrack_jax``): :func:`main`, then exit
    with its status.

    The start-up signal handler goes in first (:func:`igtrack_jax.app.signals.install_early`).
    The standard streams are flushed; a closed pipe on stdout is not an error. After an
    interrupt the process ends with :func:`os._exit`, without the exit handlers: JAX's
    would free the XLA client while a compilation or a computation of another thread may
    still use it (``docs/reliability.md``). Otherwise the interpreter exits as usual: its
    exit handlers leave ``jax.distributed`` cleanly and its teardown frees the compiled
    programs, about 0.65 s on the 2-core machine of ``docs/performance.md``.
    ``IGTRACK_FAST_EXIT=1`` skips that teardown: the process then waits for JAX's
    pending effects (:func:`jax.effects_barrier`), leaves ``jax.distributed`` if it
    joined it, shuts :mod:`logging` down and ends with :func:`os._exit` (Python's other
    exit handlers do not run); not under a profiler or a tracer, so that they can write
    their results.
    """
    import os

    signals.install_early(PROG)
    status = main()
    signals.finished(status)

    def flush() -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # e.g. `igtrack plan ... | head` closed the pipe
                try:  # so that the interpreter's own flush at exit does not complain
                    os.dup2(os.open(os.devnull, os.O_WRONLY), stream.fileno())
                except (OSError, ValueError):
                    pass

    flush()
    if signals.interrupted() or status in (130, 143):
        os._exit(status)
    if (
        os.environ.get("IGTRACK_FAST_EXIT", "") not in ("", "0")
        and sys.getprofile() is None
        and sys.gettrace() is None
    ):
        import logging

        jax.effects_barrier()
        if jax.distributed.is_initialized():
            jax.distributed.shutdown()
        logging.shutdown()
        flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    console_main()
