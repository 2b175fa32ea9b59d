"""The ``igtrack`` command line (``docs/formats.md``).

Subcommands::

    igtrack plan FILE|-            JSON planning problems in, JSON plans out (stdout)
    igtrack run   [...] --out DIR  one closed-loop Monte Carlo batch -> summary.json, results.npz
    igtrack table2 [...] --out DIR the paper's Table 2 (igtrack_jax.app.table2)
    igtrack sweep --horizons 1,2,... [...] --out DIR   the horizon study (Figs. 7-8)
    igtrack bench [--quick] --out DIR                  the performance comparison

Every subcommand exits 0 on success and 2, with one line
``igtrack: error: <field>: <message>`` on standard error, on invalid input (bad
flags included). All input is turned into values (:mod:`igtrack_jax.app.inputs`, which applies
the core's rules) before any computation or file write; files are written
atomically (:mod:`igtrack_jax.app.formats`).
The entry point enables float64 (``jax_enable_x64``) before computing anything;
library modules never change global JAX settings.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

import jax
import numpy as np

from igtrack_jax.app import formats
from igtrack_jax.app import inputs
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.params import MAX_HORIZON, MAX_SEED, PAPER_HORIZON, PAPER_SEED, PAPER_STEPS, PAPER_TRIALS
from igtrack_jax.planner import solve_problems

PROG = "igtrack"

#: Defaults of the study subcommands: the paper's sizes.
STUDY_DEFAULTS = dict(trials=PAPER_TRIALS, steps=PAPER_STEPS, seed=PAPER_SEED, horizon=PAPER_HORIZON)
SWEEP_DEFAULT_GROUPS = "I,III"  # the paper's horizon study: linear and circular target


#: Setting this environment variable (to anything but ``""`` or ``"0"``) turns the
#: persistent compilation cache off, like ``--no-compile-cache``.
NO_COMPILE_CACHE_ENV = "IGTRACK_NO_COMPILE_CACHE"


def compile_cache_dir() -> Path:
    """Where compiled programs are kept between invocations:
    ``$XDG_CACHE_HOME/igtrack``, else ``~/.cache/igtrack``."""
    import os

    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / PROG


def enable_compile_cache(path: Path) -> None:
    """Turn on JAX's persistent compilation cache in ``path`` for every program,
    however small or fast to compile (a second invocation loads instead of compiling)."""
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def _compile_cache_wanted(args) -> bool:
    import os

    if getattr(args, "no_compile_cache", False):
        return False
    return os.environ.get(NO_COMPILE_CACHE_ENV, "") in ("", "0")


class _UsageError(Exception):
    """Raised by :meth:`_Parser.error` instead of printing usage and exiting."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors become one line and exit status 2 (via main)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise _UsageError(" ".join(message.split()))


def _fail(message: str) -> None:
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (values stay strings; :mod:`igtrack_jax.app.inputs` checks them,
    so that every error names its field the same way)."""
    parser = _Parser(prog=PROG, description="Information-geometry UAV target tracking "
                     "(JAX Monte Carlo engine).",
                     epilog=f"Compiled programs are cached in {compile_cache_dir()} "
                     f"($XDG_CACHE_HOME/{PROG}, else ~/.cache/{PROG}); --no-compile-cache "
                     f"or {NO_COMPILE_CACHE_ENV}=1 turns the cache off.")
    from igtrack_jax import __version__

    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help=f"do not use the persistent compilation cache ({compile_cache_dir()})")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=_Parser)

    for add in (_add_plan, _add_run, _add_table2, _add_sweep, _add_bench):
        add(sub)
    return parser


# One function per subcommand's arguments (each next to nothing but itself).


def _add_plan(sub) -> None:
    p = sub.add_parser("plan", help="solve planning problems (JSON in, JSON out)")
    p.add_argument("file", metavar="FILE|-", help="JSON problem(s); '-' reads stdin")
    p.set_defaults(handler=cmd_plan)


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="one Monte Carlo batch of the closed loop")
    p.add_argument("--config", metavar="FILE.toml", help="run config (TOML)")
    p.add_argument("--group", metavar="I|II|III|IV")
    p.add_argument("--objective", metavar="ig|kf")
    p.add_argument("--horizon", metavar="H")
    p.add_argument("--trials", metavar="N")
    p.add_argument("--steps", metavar="K")
    p.add_argument("--seed", metavar="S")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--out", metavar="DIR", required=True)
    p.set_defaults(handler=cmd_run)


def _add_table2(sub) -> None:
    p = sub.add_parser("table2", help="the paper's Table 2: four groups, both objectives")
    _study_flags(p, horizon=True)
    p.set_defaults(handler=cmd_table2)


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="the horizon study (paper Figs. 7-8)")
    p.add_argument("--horizons", metavar="1,2,...", required=True)
    _study_flags(p, horizon=False)
    p.add_argument("--groups", metavar="I,III", default=SWEEP_DEFAULT_GROUPS)
    p.add_argument("--objective", metavar="ig|kf", default="ig")
    p.set_defaults(handler=cmd_sweep)


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="the performance comparison")
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--out", metavar="DIR", required=True)
    p.set_defaults(handler=cmd_bench)


def _study_flags(p: argparse.ArgumentParser, *, horizon: bool) -> None:
    p.add_argument("--trials", metavar="N")
    p.add_argument("--steps", metavar="K")
    p.add_argument("--seed", metavar="S")
    if horizon:
        p.add_argument("--horizon", metavar="H")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--out", metavar="DIR", required=True)


def _int_flag(text: str | None, field: str, default: int | None = None, **bounds) -> int | None:
    if text is None:
        return default
    return inputs.parse_int_text(text, field, **bounds)


def _count_flags(args, defaults=None) -> dict[str, int | None]:
    """trials/steps/seed(/horizon) flags as validated ints (``defaults`` fill the gaps)."""
    d = defaults or {}
    out = dict(
        trials=_int_flag(args.trials, "trials", d.get("trials"), minimum=1),
        steps=_int_flag(args.steps, "steps", d.get("steps"), minimum=1),
        seed=_int_flag(args.seed, "seed", d.get("seed"), minimum=0, maximum=MAX_SEED),
    )
    if hasattr(args, "horizon"):
        out["horizon"] = _int_flag(args.horizon, "horizon", d.get("horizon"),
                                   minimum=1, maximum=MAX_HORIZON)
    return out


def prepare_out_dir(path: str, field: str = "out") -> Path:
    """Create the output directory (and parents) if missing; ConfigError if impossible."""
    return inputs.check_out_dir(path, field)


# --------------------------------------------------------------------------- plan

def cmd_plan(args, t_start: float) -> int:
    """``igtrack plan FILE|-``: JSON problems in, JSON results on stdout."""
    name = "<stdin>" if args.file == "-" else args.file
    problems = inputs.parse_plan_input(inputs.read_text(args.file, name), args.file)
    output = formats.plan_output(problems, solve_problems(problems))
    try:
        text = formats.json_dumps(output, indent=None)
    except ValueError:
        bad = [i for i, r in enumerate(output["results"]) if not np.isfinite(r["value"])
               or not np.all(np.isfinite(r["actions"]))]
        _fail(f"plan: non-finite result for problem(s) {bad}")
        return 1
    sys.stdout.write(text)
    sys.stdout.flush()
    return 0


# --------------------------------------------------------------------------- run


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"



def cmd_run(args, t_start: float) -> int:
    """``igtrack run``: resolve the config, run the batch, write summary.json and results.npz."""
    from igtrack_jax import __version__, engine, metrics
    from igtrack_jax.scenarios import group_scenario

    file_values = inputs.load_run_toml(args.config) if args.config is not None else {}
    flags = dict(group=args.group, objective=args.objective, **_count_flags(args))
    settings = inputs.resolve_run(file_values, flags)
    out_dir = prepare_out_dir(args.out)

    result = engine.run(group_scenario(settings.group), settings.model_params(),
                        settings.config(), seed=settings.seed)
    # Serialise everything in memory before the first byte hits the disk.
    files = formats.run_files(out_dir, result, settings.to_dict(), __version__,
                              wall_time_s=time.perf_counter() - t_start)
    formats.write_files(files)
    summary_path, npz_path = out_dir / formats.SUMMARY_FILE, out_dir / formats.RESULTS_FILE
    avg = float(metrics.avg_tracking_error(result.trajectory.error))
    if not args.quiet:
        dps = 1.0 / result.decision_time_s if result.decision_time_s > 0 else float("inf")
        print(f"igtrack run: group {settings.group}, objective {settings.objective}, "
              f"H = {settings.horizon}, {_plural(settings.trials, 'trial')} x "
              f"{_plural(settings.steps, 'step')}, "
              f"seed {settings.seed}")
        print(f"  wrote {summary_path} and {npz_path}")
        print(f"  average tracking error {avg:.3f} m; {dps:,.0f} decisions/s "
              f"({1e3 * result.decision_time_s:.3f} ms each); compile {result.compile_time_s:.1f} s; "
              f"wall {time.perf_counter() - t_start:.1f} s")
    return 0


# --------------------------------------------------------------------------- delegating


def _lazy(module: str, command: str):
    """Import ``igtrack_jax.app.<module>`` for a subcommand; ``None`` (after one error line)
    when that module is not part of this installation."""
    import importlib

    name = f"igtrack_jax.app.{module}"
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name != name:
            raise
        _fail(f"{command}: {name} is not available in this installation")
        return None


def cmd_table2(args, t_start: float) -> int:
    """``igtrack table2``: validate, then ``igtrack_jax.app.table2.table2``."""
    counts = _count_flags(args, STUDY_DEFAULTS)
    study = _lazy("table2", "table2")
    if study is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    study.table2(out_dir, trials=counts["trials"], steps=counts["steps"],
                       seed=counts["seed"], horizon=counts["horizon"], quiet=args.quiet)
    _report(out_dir, "table2.md", args.quiet, t_start)
    return 0


def cmd_sweep(args, t_start: float) -> int:
    """``igtrack sweep``: validate, then ``igtrack_jax.app.sweep.sweep``."""
    horizons = inputs.parse_horizon_list(args.horizons, "horizons")
    counts = _count_flags(args, STUDY_DEFAULTS)
    groups = inputs.parse_group_list(args.groups, "groups")
    objective = inputs.check_objective(args.objective, "objective")
    study = _lazy("sweep", "sweep")
    if study is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    study.sweep(out_dir, horizons=horizons, trials=counts["trials"],
                      steps=counts["steps"], seed=counts["seed"], groups=groups,
                      objective=objective, quiet=args.quiet)
    _report(out_dir, "sweep.md", args.quiet, t_start)
    return 0


def cmd_bench(args, t_start: float) -> int:
    """``igtrack bench``: validate, then ``igtrack_jax.app.bench.run_bench``."""
    bench = _lazy("bench", "bench")
    if bench is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    result = bench.run_bench(out_dir, quick=args.quick, quiet=args.quiet)
    fmt = getattr(bench, "format_summary", None)
    if not args.quiet and callable(fmt) and isinstance(result, dict):
        print(fmt(result))
    _report(out_dir, None, args.quiet, t_start)
    return 0


def _report(out_dir, markdown: str | None, quiet: bool, t_start: float) -> None:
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


# --------------------------------------------------------------------------- entry


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``igtrack`` console script; returns the exit status.

    0 on success; 2 with one line ``igtrack: error: <field>: <message>`` on
    invalid input (argument errors included); 1 when a delegated module is missing
    or a plan has a non-finite result.
    """
    t_start = time.perf_counter()
    jax.config.update("jax_enable_x64", True)
    parser = build_parser()
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except _UsageError as e:
        _fail(str(e))
        return 2
    except SystemExit as e:  # --help, --version
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    if _compile_cache_wanted(args):
        enable_compile_cache(compile_cache_dir())
    try:
        return args.handler(args, t_start)
    except ConfigError as e:
        _fail(str(e))
        return 2


if __name__ == "__main__":
    sys.exit(main())
