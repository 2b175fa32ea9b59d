"""A subcommand of ``igtrack``: its parser and its handler, declared next to its work.

Every subcommand is one :class:`Command` value in the module that does its work (a
study module declares its own ``COMMAND``); :data:`igtrack_jax.app.cli.SUBCOMMANDS`
is the one table that lists them. A command's ``arguments`` adds its flags to the
parser (values stay strings), and its ``main`` checks them through
:mod:`igtrack_jax.app.inputs` (so that every error names its field the same way),
runs, and returns the exit status. The flag helpers shared by several commands are
here, once.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from igtrack_jax.app import inputs
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.params import (
    MAX_HORIZON,
    MAX_SEED,
    PAPER_HORIZON,
    PAPER_SEED,
    PAPER_STEPS,
    PAPER_TRIALS,
    PLANNER_PRESETS,
)

PROG = "igtrack"

#: Defaults of the study subcommands: the paper's sizes.
STUDY_DEFAULTS = dict(
    trials=PAPER_TRIALS, steps=PAPER_STEPS, seed=PAPER_SEED, horizon=PAPER_HORIZON
)

GROUPS_METAVAR = "I|II|III|IV"


@dataclass(frozen=True)
class Command:
    """One subcommand.

    Attributes:
      name: the word after ``igtrack``.
      help: one line for ``igtrack --help``.
      description: a paragraph for ``igtrack NAME --help``.
      examples: command lines shown in its epilog.
      files: what it writes, one line each, shown in its epilog.
      arguments: adds the subcommand's flags to its parser.
      main: ``main(args, t_start) -> status`` with the parsed namespace and the
        process's start time (:func:`time.perf_counter`).
      mode_flag: set for a second mode of an existing subcommand, selected by this
        flag on the command line (``sweep --grid``): the mode parses its own flags,
        so neither mode carries checks for the other's.
    """

    name: str
    help: str
    description: str
    examples: Sequence[str]
    files: Sequence[str]
    arguments: Callable[[argparse.ArgumentParser], None]
    main: Callable[[argparse.Namespace, float], int]
    mode_flag: str | None = field(default=None)


# --------------------------------------------------------------------------- help text


def h(text: str, default=None, unit: str | None = None) -> str:
    """Help text with its unit and default: ``text [unit] (default: X)``."""
    out = text + (f" [{unit}]" if unit else "")
    return out + ("" if default is None else f" (default: {default})")


def motion_names() -> str:
    from igtrack_jax.motions import MOTIONS

    return ", ".join(MOTIONS.names())


def objective_names() -> str:
    from igtrack_jax.objectives import OBJECTIVES

    return ", ".join(OBJECTIVES.names())


def filter_names() -> str:
    from igtrack_jax.kalman import FILTERS

    return ", ".join(FILTERS.names())


# --------------------------------------------------------------------------- shared flags


def planner_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--planner",
        metavar="PRESET",
        help=h(
            f"planner settings by name ({', '.join(PLANNER_PRESETS)}; v0.1: the "
            "slower, earlier planner)",
            "default",
        ),
    )


def filter_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--filter", metavar="NAME", help=h(f"tracking filter ({filter_names()})", "cmkf")
    )


def out_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")


def quiet_flag(p: argparse.ArgumentParser, text: str = "print nothing on success") -> None:
    p.add_argument("--quiet", action="store_true", help=text)


def resume_flags(p: argparse.ArgumentParser, what: str = "units") -> None:
    p.add_argument(
        "--resume",
        action="store_true",
        help=f"reuse the finished {what} saved in DIR by an interrupted run",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help=f"discard the {what} saved in DIR by an unfinished run",
    )


def study_flags(p: argparse.ArgumentParser, *, horizon: bool) -> None:
    """The flags every study takes: sizes, seed, (horizon), quiet, out, resume."""
    p.add_argument("--trials", metavar="N", help=h("Monte Carlo trials per configuration", 200))
    p.add_argument("--steps", metavar="K", help=h("closed-loop steps", 100, "steps of T = 0.5 s"))
    p.add_argument("--seed", metavar="S", help=h("integer seed of the trial keys", 0))
    if horizon:
        p.add_argument("--horizon", metavar="H", help=h("planning horizon", 6, "steps"))
    quiet_flag(p, "print nothing on success, no progress bar")
    out_flag(p)
    resume_flags(p)


def scaling_flags(p: argparse.ArgumentParser) -> None:
    """Bounded memory, several devices, several processes (``run`` and ``sweep --grid``)."""
    p.add_argument(
        "--chunk-size",
        metavar="C",
        help=h("(point, trial) pairs per compiled call", "per-step arrays of a chunk under 256 MB"),
    )
    p.add_argument(
        "--metrics-only",
        action="store_true",
        help="keep per-trial and per-step summaries only, no per-step arrays",
    )
    p.add_argument("--devices", metavar="N", help=h("local devices per process", "all"))
    p.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help=h(
            "jax.distributed coordinator address (with --num-processes and --process-id)",
            "none: one process",
        ),
    )
    p.add_argument("--num-processes", metavar="N", help=h("jax.distributed: processes", 1))
    p.add_argument(
        "--process-id",
        metavar="I",
        help=h("jax.distributed: this process's index, 0 writes the files", 0),
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="join jax.distributed with settings detected from the cluster",
    )


# --------------------------------------------------------------------------- flag values


def given(value, default):
    """A flag's text, or ``default`` when the flag was not given (an empty text is
    given, and then refused by its parser)."""
    return default if value is None else value


def int_flag(text: str | None, field: str, default: int | None = None, **bounds) -> int | None:
    """An integer flag's value (``default`` when not given); ConfigError naming ``field``."""
    if text is None:
        return default
    return inputs.parse_int_text(text, field, **bounds)


def count_flags(args, defaults: dict[str, Any] | None = None) -> dict[str, int | None]:
    """trials/steps/seed(/horizon) flags as validated ints (``defaults`` fill the gaps)."""
    d = defaults or {}
    out = dict(
        trials=int_flag(args.trials, "trials", d.get("trials"), minimum=1),
        steps=int_flag(args.steps, "steps", d.get("steps"), minimum=1),
        seed=int_flag(args.seed, "seed", d.get("seed"), minimum=0, maximum=MAX_SEED),
    )
    if hasattr(args, "horizon"):
        out["horizon"] = int_flag(
            args.horizon, "horizon", d.get("horizon"), minimum=1, maximum=MAX_HORIZON
        )
    return out


def check_resume(args) -> None:
    """``--resume`` and ``--overwrite`` exclude each other."""
    if getattr(args, "resume", False) and getattr(args, "overwrite", False):
        raise ConfigError("resume", "--resume and --overwrite exclude each other")


def prepare_out_dir(path: str, field: str = "out") -> Path:
    """Create the output directory (and parents) if missing; ConfigError if impossible."""
    return inputs.check_out_dir(path, field)


def scaling_args(args) -> dict | None:
    """Join ``jax.distributed`` if asked (first: before any JAX computation), then the
    scaling settings; ``None`` when a plain run does (one process, one local device,
    no chunking or metrics-only flag)."""
    import jax

    from igtrack_jax import parallel

    dist = inputs.resolve_distributed(
        args.coordinator, args.num_processes, args.process_id, args.distributed
    )
    chunk = int_flag(args.chunk_size, "chunk_size", minimum=1)
    devices = int_flag(args.devices, "devices", minimum=1)
    if dist is not None:
        parallel.initialize(dist["coordinator"], dist["num_processes"], dist["process_id"])
    if devices is not None and devices > jax.local_device_count():
        raise ConfigError(
            "devices",
            f"must be <= {jax.local_device_count()} (the local "
            f"devices of this process), got {devices}",
        )
    if (
        dist is None
        and chunk is None
        and devices is None
        and not args.metrics_only
        and jax.local_device_count() == 1
    ):
        return None
    return dict(
        chunk_size=chunk,
        devices=devices,
        metrics_only=bool(args.metrics_only),
        distributed=dist is not None,
    )


def out_for_writer(path: str):
    """The output directory: created on process 0, only checked on the others."""
    from igtrack_jax import parallel

    if parallel.is_writer():
        return prepare_out_dir(path)
    return inputs.check_out_dir(path, "out", create=False)


def fail(message: str) -> None:
    """Print one error line ``igtrack: error: <message>`` (the message on one line)."""
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)


def plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def report(out_dir, markdown: str | None, quiet: bool, t_start: float) -> None:
    """Print a study's Markdown table (if any) and the files it wrote, unless quiet."""
    if quiet:
        return
    out_dir = Path(out_dir)
    md = out_dir / markdown if markdown else None
    if md is not None and md.is_file():
        print(md.read_text())
    files = sorted(p.name for p in out_dir.iterdir() if p.is_file()) if out_dir.is_dir() else []
    if files:
        print(f"wrote {', '.join(files)} to {out_dir} in {time.perf_counter() - t_start:.1f} s")
