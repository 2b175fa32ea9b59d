"""The ``igtrack`` command line (``docs/formats.md``).

Subcommands::

    igtrack plan FILE|-            JSON planning problems in, JSON plans out (stdout)
    igtrack run   [...] --out DIR  one closed-loop Monte Carlo batch -> summary.json, results.npz, trials.csv
    igtrack plot RUN_DIR [--out DIR] [--trial N]       a run's figures (PNG and PDF)
    igtrack configs                the packaged run configs
    igtrack table2 [...] --out DIR the paper's Table 2 (igtrack_jax.app.table2)
    igtrack sweep --horizons 1,2,... [...] --out DIR   the horizon study (Figs. 7-8)
    igtrack sweep --grid NAME=V1,V2 [--grid ...] [...] --out DIR   a grid sweep
    igtrack objectives [...] --out DIR                 every objective x group x filter
    igtrack sensitivity [...] --out DIR                the settings the paper leaves open
    igtrack timing [...] --out DIR                     the paper's IG/KF timing claim
    igtrack bench [--quick] --out DIR                  the performance comparison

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
import sys
import textwrap
import time
from pathlib import Path
from typing import Sequence

import jax
import numpy as np

from igtrack_jax.app import formats
from igtrack_jax.app import inputs
from igtrack_jax.app import signals
from igtrack_jax.app import xla_threads
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.finite import NonFiniteError
from igtrack_jax.params import (
    MAX_HORIZON,
    MAX_SEED,
    PAPER_HORIZON,
    PAPER_SEED,
    PAPER_STEPS,
    PAPER_TRIALS,
    PLANNER_PRESETS,
    PlannerConfig,
)
from igtrack_jax.engine import solve_problems

PROG = "igtrack"

#: Defaults of the study subcommands: the paper's sizes.
STUDY_DEFAULTS = dict(
    trials=PAPER_TRIALS, steps=PAPER_STEPS, seed=PAPER_SEED, horizon=PAPER_HORIZON
)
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
    however small or fast to compile, and keep whole compiled programs in
    ``path/executables`` (:mod:`igtrack_jax.app.exe_cache`): a second invocation
    loads them instead of tracing, lowering and compiling."""
    from igtrack_jax.app.exe_cache import EXECUTABLES_DIR, ExecutableCache, set_executable_store

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    set_executable_store(ExecutableCache(path / EXECUTABLES_DIR))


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


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilogs' line breaks (examples, files written)."""

    def __init__(self, prog):
        super().__init__(prog, max_help_position=32, width=100)


def _sub(
    sub, name: str, help: str, description: str, examples: list[str], files: list[str] | None = None
) -> argparse.ArgumentParser:
    """A subcommand parser with its examples and the files it writes in the epilog."""
    epilog = "examples:\n" + "\n".join(f"  {e}" for e in examples)
    if files:
        epilog += "\n\nwrites:\n" + "\n".join(f"  {x}" for x in files)
    return sub.add_parser(
        name,
        help=help,
        description=textwrap.fill(description, 96),
        epilog=epilog,
        formatter_class=_Formatter,
        allow_abbrev=False,
    )


def _h(text: str, default=None, unit: str | None = None) -> str:
    """Help text with its unit and default: ``text [unit] (default: X)``."""
    out = text + (f" [{unit}]" if unit else "")
    return out + ("" if default is None else f" (default: {default})")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (values stay strings; :mod:`igtrack_jax.app.inputs` checks them,
    so that every error names its field the same way). Prefix abbreviations of
    options are refused (``allow_abbrev=False``)."""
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

    for add in (
        _add_plan,
        _add_run,
        _add_plot,
        _add_configs,
        _add_table2,
        _add_sweep,
        _add_sensitivity,
        _add_objectives,
        _add_timing,
        _add_bench,
    ):
        add(sub)
    return parser


# One function per subcommand's arguments (each next to nothing but itself).

_GROUPS = "I|II|III|IV"


def _motion_names() -> str:
    from igtrack_jax.motions import MOTIONS

    return ", ".join(MOTIONS.names())


def _objective_names() -> str:
    from igtrack_jax.objectives import OBJECTIVES

    return ", ".join(OBJECTIVES.names())


def _filter_names() -> str:
    from igtrack_jax.kalman import FILTERS

    return ", ".join(FILTERS.names())


def _add_plan(sub) -> None:
    p = _sub(
        sub,
        "plan",
        "solve planning problems (JSON in, JSON out)",
        'Solve one planning problem or {"problems": [...]} (JSON), all problems of '
        "one objective and horizon in one batched compiled call; the plans go to "
        "standard output as JSON.",
        [
            "igtrack plan examples/problems.json",
            "cat problem.json | igtrack plan -",
            "igtrack plan --planner v0.1 examples/problems.json",
        ],
        [
            'standard output: {"results": [{objective, horizon, actions, value}], '
            '"time_s", "compile_time_s"}'
        ],
    )
    p.add_argument("file", metavar="FILE|-", help="JSON problem(s); '-' reads standard input")
    _planner_flag(p)
    p.set_defaults(handler=cmd_plan)


def _planner_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--planner",
        metavar="PRESET",
        help=_h(
            f"planner settings by name ({', '.join(PLANNER_PRESETS)}; v0.1: the "
            "slower, earlier planner)",
            "default",
        ),
    )


def _add_run(sub) -> None:
    p = _sub(
        sub,
        "run",
        "one Monte Carlo batch of the closed loop",
        "Run all trials of one configuration of the closed loop (measure, update, "
        "plan, move) in one compiled batched call. Precedence: defaults < --config "
        "file < flags.",
        [
            "igtrack run --group II --objective kf --out out/run",
            "igtrack run --config group_III --horizon 4 --out out/run3",
            "igtrack run --trials 20000 --metrics-only --chunk-size 2000 --out out/big",
        ],
        [
            "DIR/summary.json  the resolved configuration, metrics, timings, machine",
            "DIR/results.npz   every per-step array with its labels (not with "
            "--metrics-only: summaries.npz)",
            "DIR/trials.csv    per trial: mean error, final error, mean position NEES",
        ],
    )
    p.add_argument(
        "--config",
        metavar="FILE.toml|NAME",
        help=_h(
            "run config: a TOML file, or a packaged one by name "
            "(group_I .. group_IV; see 'igtrack configs')",
            "none",
        ),
    )
    p.add_argument(
        "--group", metavar=_GROUPS, help=_h("paper group (sensor noise, target motion)", "I")
    )
    p.add_argument(
        "--motion",
        metavar="NAME",
        help=_h(f"target motion replacing the group's ({_motion_names()})", "the group's"),
    )
    p.add_argument(
        "--objective", metavar="NAME", help=_h(f"planning objective ({_objective_names()})", "ig")
    )
    p.add_argument(
        "--filter", metavar="NAME", help=_h(f"tracking filter ({_filter_names()})", "cmkf")
    )
    p.add_argument("--horizon", metavar="H", help=_h("planning horizon", 6, "steps"))
    p.add_argument("--trials", metavar="N", help=_h("Monte Carlo trials", 200))
    p.add_argument("--steps", metavar="K", help=_h("closed-loop steps", 100, "steps of T = 0.5 s"))
    p.add_argument("--seed", metavar="S", help=_h("integer seed of the trial keys", 0))
    _planner_flag(p)
    p.add_argument(
        "--quiet", action="store_true", help="print nothing on success (no status lines either)"
    )
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")
    _scaling_flags(p)
    p.add_argument(
        "--resume",
        action="store_true",
        help="run in chunks, reusing the chunks saved in DIR by an interrupted chunked run",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="discard the chunks saved in DIR by an unfinished chunked run",
    )
    p.set_defaults(handler=cmd_run)


def _add_plot(sub) -> None:
    p = _sub(
        sub,
        "plot",
        "draw a run's figures (PNG and PDF)",
        "Draw the figures of a run written by 'igtrack run': RMSE per step with its "
        "95% band, one trial's trajectory with covariance ellipses, the actions over "
        "time, and the position NEES with its chi-square 95% band; each as PNG and PDF.",
        [
            "igtrack run --trials 50 --out out/run && igtrack plot out/run",
            "igtrack plot out/run --trial 3 --out figures/",
        ],
        [
            "OUT/rmse.{png,pdf}, OUT/trajectory_trial<N>.{png,pdf}, OUT/actions.{png,pdf}, "
            "OUT/nees.{png,pdf}"
        ],
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a directory written by igtrack run")
    p.add_argument("--out", metavar="DIR", help=_h("where to write the figures", "RUN_DIR"))
    p.add_argument("--trial", metavar="N", help=_h("the trial drawn", 0))
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(handler=cmd_plot)


def _add_configs(sub) -> None:
    p = _sub(
        sub,
        "configs",
        "list the packaged run configs",
        "List the run configs shipped with the package (the paper's four groups); "
        "'igtrack run --config NAME' runs one, flags override its values.",
        ["igtrack configs", "igtrack run --config group_II --out out/II"],
        ["standard output: one line per config (name, path, first comment line)"],
    )
    p.set_defaults(handler=cmd_configs)


def _add_table2(sub) -> None:
    p = _sub(
        sub,
        "table2",
        "the paper's Table 2: four groups, both objectives",
        "Reproduce the paper's Table 2 and Figs. 1-6: the four groups x the objectives "
        "(default ig and kf), each a batched run, beside the paper's figures (mean +- "
        "standard error of its ten rows, matched cells counted).",
        [
            "igtrack table2 --out out/table2",
            "igtrack table2 --trials 50 --objectives ig,kf,pcrlb --out out/t2",
            "igtrack table2 --out out/table2 --resume   # after an interruption",
        ],
        [
            "DIR/table2.md, DIR/table2.json, DIR/table2_errors.npz",
            "DIR/trajectories_rectilinear, trajectories_circular, rmse_per_step, "
            "decision_time (.png and .pdf)",
        ],
    )
    _study_flags(p, horizon=True)
    p.add_argument(
        "--objectives",
        metavar="NAME,...",
        help=_h(f"objectives to compare ({_objective_names()})", "ig,kf"),
    )
    p.add_argument(
        "--filter", metavar="NAME", help=_h(f"tracking filter ({_filter_names()})", "cmkf")
    )
    _planner_flag(p)
    p.set_defaults(handler=cmd_table2)


def _add_sweep(sub) -> None:
    p = _sub(
        sub,
        "sweep",
        "the horizon study (paper Figs. 7-8), or a grid sweep with --grid",
        "Without --grid: the horizon study (accuracy of every horizon in one batched "
        "call per group, decision time from separate runs). With --grid: the Cartesian "
        "product of any numeric Params fields and scenario knobs x groups x objectives "
        "x horizons, chunked, sharded over devices and processes.",
        [
            "igtrack sweep --horizons 1,2,3,4,5,6,7,8,9,10 --out out/sweep",
            "igtrack sweep --grid sigma_r=1e-4,8e-4 --grid altitude=100,150,200 "
            "--objectives ig,kf --out out/grid",
            "igtrack sweep --grid q_filter=0.3,1,5 --groups III,IV --metrics-only "
            "--devices 2 --out out/q",
        ],
        [
            "horizon study: DIR/sweep.md, sweep.json, sweep_errors.npz, sweep_<group>.{png,pdf}",
            "grid sweep: DIR/sweep.json, sweep.csv, sweep.npz, sweep.png",
        ],
    )
    p.add_argument(
        "--horizons",
        metavar="1,2,...",
        help=_h("planning horizons (required without --grid)", "6 with --grid", "steps"),
    )
    _study_flags(p, horizon=False)
    p.add_argument("--groups", metavar="I,III", help=_h("groups", "I,III; I with --grid"))
    p.add_argument(
        "--motion",
        metavar="NAME[,...]",
        help=_h(
            f"target motion replacing each group's ({_motion_names()}); "
            "with --grid a list is a grid axis",
            "the group's",
        ),
    )
    p.add_argument(
        "--objective",
        metavar="NAME",
        help=_h(f"horizon study: objective ({_objective_names()})", "ig"),
    )
    p.add_argument(
        "--grid",
        metavar="NAME=V1,V2,...",
        action="append",
        help=_h(
            "a swept Params field or scenario knob (repeat the flag for a "
            "product; see docs/scaling.md)",
            "none: the horizon study",
        ),
    )
    p.add_argument("--objectives", metavar="NAME,...", help=_h("grid sweep: objectives", "ig"))
    p.add_argument(
        "--filter", metavar="NAME", help=_h(f"tracking filter ({_filter_names()})", "cmkf")
    )
    _scaling_flags(p)
    p.set_defaults(handler=cmd_sweep)


def _scaling_flags(p: argparse.ArgumentParser) -> None:
    """Bounded memory, several devices, several processes (``run`` and ``sweep --grid``)."""
    p.add_argument(
        "--chunk-size",
        metavar="C",
        help=_h(
            "(point, trial) pairs per compiled call", "per-step arrays of a chunk under 256 MB"
        ),
    )
    p.add_argument(
        "--metrics-only",
        action="store_true",
        help="keep per-trial and per-step summaries only, no per-step arrays",
    )
    p.add_argument("--devices", metavar="N", help=_h("local devices per process", "all"))
    p.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help=_h(
            "jax.distributed coordinator address (with --num-processes and --process-id)",
            "none: one process",
        ),
    )
    p.add_argument("--num-processes", metavar="N", help=_h("jax.distributed: processes", 1))
    p.add_argument(
        "--process-id",
        metavar="I",
        help=_h("jax.distributed: this process's index, 0 writes the files", 0),
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="join jax.distributed with settings detected from the cluster",
    )


def _add_bench(sub) -> None:
    p = _sub(
        sub,
        "bench",
        "the performance comparison",
        "Benchmark the engine: batched decisions/s, single-decision latency, JAX vs "
        "SciPy SLSQP on the same problems, scaling in N and H, the IG/KF cost ratio. "
        "Every program is compiled afresh (the compile cache is not used).",
        ["igtrack bench --out out/bench", "igtrack bench --quick --out out/bench-quick"],
        ["DIR/bench.md, DIR/bench.json, DIR/bench_scaling.{png,pdf}"],
    )
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke run, ~1 min)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")
    p.set_defaults(handler=cmd_bench)


def _add_timing(sub) -> None:
    p = _sub(
        sub,
        "timing",
        "the paper's IG/KF timing claim, measured sequentially",
        "Measure the IG/KF decision-time ratio with a sequential single-start SciPy "
        "SLSQP planner (objective values one at a time, like the paper's fmincon) "
        "beside the JAX planner, on the same closed-loop problems, with repeats.",
        ["igtrack timing --out out/timing", "igtrack timing --problems 10 --repeats 3 --out out/t"],
        ["DIR/timing.md, DIR/timing.json"],
    )
    p.add_argument("--problems", metavar="N", help=_h("decision problems", 30))
    p.add_argument("--repeats", metavar="R", help=_h("repeats of every measurement", 5))
    p.add_argument("--seed", metavar="S", help=_h("integer seed", 0))
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")
    p.set_defaults(handler=cmd_timing)


def _add_objectives(sub) -> None:
    p = _sub(
        sub,
        "objectives",
        "every objective x the four groups, with each filter",
        "Run every registered objective (or --objectives) on the four groups with the "
        "paper's filter and the radar-aware EKF (or --filters): accuracy with 95% CIs, "
        "position NEES with its chi-square band, decision time, and the targets.",
        [
            "igtrack objectives --out out/objectives",
            "igtrack objectives --objectives ig,kf,pcrlb --filters cmkf --trials 50 --out out/o",
        ],
        ["DIR/objectives.md, DIR/objectives.json, DIR/<filter>/ (a Table 2 run each)"],
    )
    _study_flags(p, horizon=True)
    p.add_argument(
        "--objectives",
        metavar="NAME,...",
        help=_h(f"objectives ({_objective_names()}; must include ig and kf)", "all registered"),
    )
    p.add_argument(
        "--filters", metavar="NAME,...", help=_h(f"filters ({_filter_names()})", "cmkf,ekf")
    )
    p.set_defaults(handler=cmd_objectives)


def _add_sensitivity(sub) -> None:
    p = _sub(
        sub,
        "sensitivity",
        "the settings the paper leaves open, one at a time",
        "Vary each setting the paper leaves open around the defaults (q_filter, the "
        "P0 blocks, the action box, q_truth, the UAV's heading, the circle's "
        "direction), for every group and both objectives; tornado ranking and curves.",
        [
            "igtrack sensitivity --out out/sensitivity",
            "igtrack sensitivity --settings q_filter,p0_vel --groups III --trials 50 --out out/s",
        ],
        ["DIR/sensitivity.md, DIR/sensitivity.json, DIR/sensitivity_<group>.{png,pdf}"],
    )
    _study_flags(p, horizon=True)
    p.add_argument(
        "--settings",
        metavar="NAME,...",
        help=_h(
            "settings to vary",
            "all: q_filter, p0_pos, p0_vel, bank_max, "
            "accel_max, q_truth, uav_heading, circle_direction",
        ),
    )
    p.add_argument("--groups", metavar="I,II,III,IV", help=_h("groups", "I,II,III,IV"))
    p.set_defaults(handler=cmd_sensitivity)


def _study_flags(p: argparse.ArgumentParser, *, horizon: bool) -> None:
    p.add_argument("--trials", metavar="N", help=_h("Monte Carlo trials per configuration", 200))
    p.add_argument("--steps", metavar="K", help=_h("closed-loop steps", 100, "steps of T = 0.5 s"))
    p.add_argument("--seed", metavar="S", help=_h("integer seed of the trial keys", 0))
    if horizon:
        p.add_argument("--horizon", metavar="H", help=_h("planning horizon", 6, "steps"))
    p.add_argument("--quiet", action="store_true", help="print nothing on success, no progress bar")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="reuse the finished units saved in DIR by an interrupted run",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="discard the units saved in DIR by an unfinished run",
    )


def _given(value, default):
    """A flag's text, or ``default`` when the flag was not given (an empty text is
    given, and then refused by its parser)."""
    return default if value is None else value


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
        out["horizon"] = _int_flag(
            args.horizon, "horizon", d.get("horizon"), minimum=1, maximum=MAX_HORIZON
        )
    return out


def prepare_out_dir(path: str, field: str = "out") -> Path:
    """Create the output directory (and parents) if missing; ConfigError if impossible."""
    return inputs.check_out_dir(path, field)


# --------------------------------------------------------------------------- plan


def cmd_plan(args, t_start: float) -> int:
    """``igtrack plan FILE|-``: JSON problems in, JSON results on stdout."""
    name = "<stdin>" if args.file == "-" else args.file
    planner = PlannerConfig.preset(inputs.check_planner_preset(_given(args.planner, "default")))
    problems = inputs.parse_plan_input(inputs.read_text(args.file, name), args.file)
    output = formats.plan_output(problems, solve_problems(problems, planner=planner))
    try:
        text = formats.json_dumps(output, indent=None)
    except ValueError:
        bad = [
            i
            for i, r in enumerate(output["results"])
            if not np.isfinite(r["value"]) or not np.all(np.isfinite(r["actions"]))
        ]
        _fail(f"plan: non-finite result for problem(s) {bad}")
        return 3
    sys.stdout.write(text)
    sys.stdout.flush()
    return 0


# --------------------------------------------------------------------------- run


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def cmd_run(args, t_start: float) -> int:
    """``igtrack run``: resolve the config, run the batch, write summary.json,
    results.npz and trials.csv. On a terminal (and without ``--quiet``) it says
    on standard error what it is doing, with the elapsed time."""
    from igtrack_jax import __version__, engine, metrics
    from igtrack_jax.app.runs import compile_run
    from igtrack_jax.app.status import Status

    _resume_flags(args)
    scaling = _scaling_args(args)
    if scaling is None and (args.resume or args.overwrite):
        scaling = dict(chunk_size=None, devices=None, metrics_only=False, distributed=False)
    if scaling is not None:
        return _cmd_run_scaled(args, scaling, t_start)

    status = Status.for_terminal(args.quiet, prefix="igtrack run")
    with status.phase("resolving the configuration"):
        file_values = inputs.load_run_toml(args.config) if args.config is not None else {}
        flags = dict(
            group=args.group,
            motion=args.motion,
            objective=args.objective,
            filter=args.filter,
            planner=args.planner,
            **_count_flags(args),
        )
        settings = inputs.resolve_run(file_values, flags)
        inputs.check_memory(settings.trials, settings.steps)
        out_dir = prepare_out_dir(args.out)
        scenario, params, config = (settings.scenario(), settings.model_params(), settings.config())
    size = (
        f"{_plural(settings.trials, 'trial')} x {_plural(settings.steps, 'step')} "
        f"(group {settings.group}, {settings.motion_name}, {settings.objective}, "
        f"H = {settings.horizon})"
    )
    try:
        if status.enabled:  # compile apart, so that the two phases show separately
            with status.phase(f"compiling {size}"):
                compile_run(scenario, params, config, seed=settings.seed)
        with status.phase(f"running {size}"):
            result = engine.run(scenario, params, config, seed=settings.seed)
    except NonFiniteError as e:
        raise NonFiniteError(
            e.where,
            f"run (group {settings.group}, objective "
            f"{settings.objective}, H = {settings.horizon}, "
            f"seed {settings.seed})",
        ) from None
    with status.phase(f"writing {out_dir}"):
        # Serialise everything in memory before the first byte hits the disk.
        files = formats.run_files(
            out_dir,
            result,
            settings.to_dict(),
            __version__,
            wall_time_s=time.perf_counter() - t_start,
        )
        formats.write_files(files)
    summary_path, npz_path = out_dir / formats.SUMMARY_FILE, out_dir / formats.RESULTS_FILE
    avg = float(metrics.avg_tracking_error(result.trajectory.error))
    if not args.quiet:
        dps = 1.0 / result.decision_time_s if result.decision_time_s > 0 else float("inf")
        print(
            f"igtrack run: group {settings.group} ({settings.motion_name}), "
            f"objective {settings.objective}, "
            f"H = {settings.horizon}, {_plural(settings.trials, 'trial')} x "
            f"{_plural(settings.steps, 'step')}, "
            f"seed {settings.seed}"
        )
        print(f"  wrote {summary_path}, {npz_path} and {out_dir / formats.TRIALS_FILE}")
        print(
            f"  average tracking error {avg:.3f} m; {dps:,.0f} decisions/s "
            f"({1e3 * result.decision_time_s:.3f} ms each); compile {result.compile_time_s:.1f} s; "
            f"wall {time.perf_counter() - t_start:.1f} s"
        )
    return 0


# --------------------------------------------------------------------------- plot


def cmd_plot(args, t_start: float) -> int:
    """``igtrack plot RUN_DIR``: read a run (:func:`igtrack_jax.app.runs.load_run`) and
    write its figures (:func:`igtrack_jax.app.plots.run_figures`) as PNG and PDF."""
    from igtrack_jax.app.runs import load_run

    run = load_run(args.run_dir)
    trial = _int_flag(args.trial, "trial", 0, minimum=0, maximum=run.trials - 1)
    out_dir = prepare_out_dir(args.out if args.out is not None else args.run_dir)
    from igtrack_jax.app import plots  # matplotlib, only now

    cfg = run.summary.get("config", {})
    params = cfg.get("params", {})
    figures = plots.run_figures(
        run.arrays,
        dt=run.dt,
        trial=trial,
        objective=str(cfg.get("objective", "")),
        group=str(cfg.get("group", "")),
        accel_max=params.get("accel_max"),
        bank_max=params.get("bank_max"),
    )
    written = []
    for stem, fig in figures.items():
        written += plots.save_figure(fig, out_dir / stem)
    if not args.quiet:
        print(
            f"igtrack plot: wrote {', '.join(p.name for p in written)} to {out_dir} "
            f"in {time.perf_counter() - t_start:.1f} s"
        )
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


def cmd_configs(args, t_start: float) -> int:
    """``igtrack configs``: the packaged run configs, one line each."""
    for name, path in inputs.packaged_configs().items():
        first = next(
            (ln.lstrip("# ").strip() for ln in path.read_text().splitlines() if ln.startswith("#")),
            "",
        )
        print(f"{name}  {path}  {first}")
    return 0


def cmd_table2(args, t_start: float) -> int:
    """``igtrack table2``: validate, then ``igtrack_jax.app.table2.table2``."""
    counts = _count_flags(args, STUDY_DEFAULTS)
    objectives = inputs.parse_name_list(
        _given(args.objectives, "ig,kf"), "objectives", inputs.check_objective
    )
    filt = inputs.check_filter(_given(args.filter, "cmkf"), "filter")
    preset = inputs.check_planner_preset(_given(args.planner, "default"))
    _resume_flags(args)
    inputs.check_memory(counts["trials"], counts["steps"])
    study = _lazy("table2", "table2")
    if study is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    study.table2(
        out_dir,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        horizon=counts["horizon"],
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
        objectives=objectives,
        filter=filt,
        planner=preset,
    )
    _report(out_dir, "table2.md", args.quiet, t_start)
    return 0


def cmd_sweep(args, t_start: float) -> int:
    """``igtrack sweep``: validate, then ``igtrack_jax.app.sweep.sweep`` (or, with
    ``--grid``, the grid study)."""
    if args.grid:
        return _cmd_grid_sweep(args, t_start)
    if args.horizons is None:
        raise ConfigError(
            "--horizons",
            "is required (the horizon study), or give --grid NAME=V1,V2,... (a grid sweep)",
        )
    for flag in (
        "objectives",
        "chunk_size",
        "devices",
        "coordinator",
        "num_processes",
        "process_id",
    ):
        if getattr(args, flag) is not None:
            raise ConfigError(
                "--" + flag.replace("_", "-"), "needs --grid (the horizon study does not take it)"
            )
    if args.metrics_only or args.distributed:
        raise ConfigError(
            "--metrics-only" if args.metrics_only else "--distributed",
            "needs --grid (the horizon study does not take it)",
        )
    horizons = inputs.parse_horizon_list(args.horizons, "horizons")
    counts = _count_flags(args, STUDY_DEFAULTS)
    groups = inputs.parse_group_list(_given(args.groups, SWEEP_DEFAULT_GROUPS), "groups")
    motion = None
    if args.motion is not None:
        names = inputs.parse_name_list(args.motion, "motion", inputs.check_motion)
        if len(names) != 1:
            raise ConfigError(
                "--motion",
                "the horizon study takes one motion; give several with --grid (a motion axis)",
            )
        motion = names[0]
    objective = inputs.check_objective(_given(args.objective, "ig"), "objective")
    _resume_flags(args)
    inputs.check_memory(counts["trials"], counts["steps"], grid=len(horizons))
    study = _lazy("sweep", "sweep")
    if study is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    study.sweep(
        out_dir,
        horizons=horizons,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        groups=groups,
        objective=objective,
        quiet=args.quiet,
        filter=inputs.check_filter(_given(args.filter, "cmkf"), "filter"),
        resume=args.resume,
        overwrite=args.overwrite,
        motion=motion,
    )
    _report(out_dir, "sweep.md", args.quiet, t_start)
    return 0


# --------------------------------------------------------------------------- scaling, grid sweep


def _scaling_args(args) -> dict | None:
    """Join ``jax.distributed`` if asked (first: before any JAX computation), then the
    scaling settings; ``None`` when a plain run does (one process, one local device,
    no chunking or metrics-only flag)."""
    from igtrack_jax import parallel

    dist = inputs.resolve_distributed(
        args.coordinator, args.num_processes, args.process_id, args.distributed
    )
    chunk = _int_flag(args.chunk_size, "chunk_size", minimum=1)
    devices = _int_flag(args.devices, "devices", minimum=1)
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


def _out_for_writer(path: str):
    """The output directory: created on process 0, only checked on the others."""
    from igtrack_jax import parallel

    if parallel.is_writer():
        return prepare_out_dir(path)
    return inputs.check_out_dir(path, "out", create=False)


def _cmd_run_scaled(args, scaling: dict, t_start: float) -> int:
    """``igtrack run`` chunked, sharded, metrics-only or in several processes; each
    finished chunk saved in ``DIR/.units`` (``--resume``)."""
    from igtrack_jax import parallel
    from igtrack_jax.app import grid_sweep

    file_values = inputs.load_run_toml(args.config) if args.config is not None else {}
    flags = dict(
        group=args.group,
        motion=args.motion,
        objective=args.objective,
        filter=args.filter,
        planner=args.planner,
        **_count_flags(args),
    )
    settings = inputs.resolve_run(file_values, flags)
    inputs.check_memory(settings.trials, settings.steps, metrics_only=scaling["metrics_only"])
    out_dir = _out_for_writer(args.out)
    try:
        res, files = grid_sweep.chunked_run(
            out_dir,
            settings.scenario(),
            settings.model_params(),
            settings.config(),
            settings.to_dict(),
            seed=settings.seed,
            quiet=args.quiet,
            resume=args.resume,
            overwrite=args.overwrite,
            t_start=t_start,
            **{k: scaling[k] for k in ("chunk_size", "devices", "metrics_only")},
        )
    except NonFiniteError as e:
        raise NonFiniteError(
            e.where,
            f"run (group {settings.group}, objective "
            f"{settings.objective}, H = {settings.horizon}, "
            f"seed {settings.seed})",
        ) from None
    if not parallel.is_writer():
        return 0
    if not args.quiet:
        c = res.chunk
        print(
            f"igtrack run: group {settings.group} ({settings.motion_name}), "
            f"objective {settings.objective}, "
            f"H = {settings.horizon}, {_plural(settings.trials, 'trial')} x "
            f"{_plural(settings.steps, 'step')}, seed {settings.seed}; {c['calls']} chunk(s) "
            f"of {c['trials_per_chunk']} trials on {c['devices']} device(s) in "
            f"{c['processes']} process(es)"
        )
        print(f"  wrote {', '.join(str(p) for p in files)}")
        print(
            f"  average tracking error {res.avg_tracking_error_m:.3f} m; "
            f"{1e3 * res.decision_time_s:.3f} ms per decision; compile "
            f"{res.compile_time_s:.1f} s; wall {time.perf_counter() - t_start:.1f} s"
        )
    return 0


def _cmd_grid_sweep(args, t_start: float) -> int:
    """``igtrack sweep --grid ...``: parse, validate the grid, run, write (process 0)."""
    from igtrack_jax import parallel
    from igtrack_jax.grid import make_grid

    _resume_flags(args)
    specs = inputs.parse_grid_specs(args.grid)
    counts = _count_flags(args, STUDY_DEFAULTS)
    groups = inputs.parse_group_list(_given(args.groups, "I"), "groups")
    horizons = inputs.parse_horizon_list(_given(args.horizons, str(PAPER_HORIZON)), "horizons")
    objectives = inputs.parse_name_list(
        _given(args.objectives, _given(args.objective, "ig")), "objectives", inputs.check_objective
    )
    scaling = _scaling_args(args) or dict(chunk_size=None, devices=None, metrics_only=False)
    motions = (
        None
        if args.motion is None
        else inputs.parse_name_list(args.motion, "motion", inputs.check_motion)
    )
    grid = make_grid(specs, groups=groups, horizons=horizons, motions=motions)
    filters = [inputs.check_filter(_given(args.filter, "cmkf"), "filter")]
    inputs.check_memory(
        counts["trials"],
        counts["steps"],
        grid=len(objectives) * len(filters) * grid.size,
        metrics_only=scaling["metrics_only"],
    )
    study = _lazy("grid_sweep", "sweep")
    if study is None:
        return 1
    out_dir = _out_for_writer(args.out)
    res = study.grid_sweep(
        out_dir,
        grid,
        objectives=objectives,
        filters=filters,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        chunk_size=scaling["chunk_size"],
        devices=scaling["devices"],
        metrics_only=scaling["metrics_only"],
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
    )
    if parallel.is_writer() and not args.quiet:
        for row in res.rows():
            coords = ", ".join(
                f"{n}={row[n]:g}" if isinstance(row[n], float) else f"{n}={row[n]}"
                for n in res.names
            )
            print(
                f"{coords}: error {row['mean_error_m']:.3f} m "
                f"[{row['ci95_low_m']:.3f}, {row['ci95_high_m']:.3f}], final RMSE "
                f"{row['final_rmse_m']:.3f} m, NEES {row['mean_nees']:.2f}"
            )
        _report(out_dir, None, args.quiet, t_start)
    return 0


def _resume_flags(args) -> None:
    if args.resume and args.overwrite:
        raise ConfigError("resume", "--resume and --overwrite exclude each other")


def cmd_bench(args, t_start: float) -> int:
    """``igtrack bench``: validate, then ``igtrack_jax.app.bench.run_bench``."""
    from igtrack_jax.app.exe_cache import set_executable_store

    bench = _lazy("bench", "bench")
    if bench is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    # the bench measures compilation: neither the program store nor JAX's
    # persistent cache may answer it
    set_executable_store(None)
    jax.config.update("jax_enable_compilation_cache", False)
    result = bench.run_bench(out_dir, quick=args.quick, quiet=args.quiet)
    fmt = getattr(bench, "format_summary", None)
    if not args.quiet and callable(fmt) and isinstance(result, dict):
        print(fmt(result))
    _report(out_dir, None, args.quiet, t_start)
    return 0


def cmd_timing(args, t_start: float) -> int:
    """``igtrack timing``: validate, then ``igtrack_jax.app.timing.timing``."""
    problems = _int_flag(args.problems, "problems", 30, minimum=2)
    repeats = _int_flag(args.repeats, "repeats", 5, minimum=2)
    seed = _int_flag(args.seed, "seed", PAPER_SEED, minimum=0, maximum=MAX_SEED)
    study = _lazy("timing", "timing")
    if study is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    study.timing(out_dir, problems=problems, repeats=repeats, seed=seed, quiet=args.quiet)
    _report(out_dir, "timing.md", args.quiet, t_start)
    return 0


def cmd_objectives(args, t_start: float) -> int:
    """``igtrack objectives``: validate, then the objectives-and-filters study."""
    from igtrack_jax.objectives import OBJECTIVES

    counts = _count_flags(args, STUDY_DEFAULTS)
    objectives = inputs.parse_name_list(
        _given(args.objectives, ",".join(OBJECTIVES.names())), "objectives", inputs.check_objective
    )
    filters = inputs.parse_name_list(
        _given(args.filters, "cmkf,ekf"), "filters", inputs.check_filter
    )
    _resume_flags(args)
    inputs.check_memory(counts["trials"], counts["steps"])
    study = _lazy("objectives_study", "objectives")
    if study is None:
        return 1
    out_dir = prepare_out_dir(args.out)
    study.objectives_study(
        out_dir,
        objectives=objectives,
        filters=filters,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        horizon=counts["horizon"],
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
    )
    _report(out_dir, "objectives.md", args.quiet, t_start)
    return 0


def cmd_sensitivity(args, t_start: float) -> int:
    """``igtrack sensitivity``: validate, then ``igtrack_jax.app.sensitivity.sensitivity``."""
    counts = _count_flags(args, STUDY_DEFAULTS)
    groups = inputs.parse_group_list(_given(args.groups, "I,II,III,IV"), "groups")
    study = _lazy("sensitivity", "sensitivity")
    if study is None:
        return 1
    known = [s.field for s in study.SETTINGS]
    settings = None
    if args.settings is not None:
        settings = inputs.parse_name_list(
            args.settings, "settings", lambda v, f: inputs._check_name(v, f, known, "setting")
        )
    _resume_flags(args)
    out_dir = prepare_out_dir(args.out)
    study.sensitivity(
        out_dir,
        trials=counts["trials"],
        steps=counts["steps"],
        seed=counts["seed"],
        horizon=counts["horizon"],
        settings=settings,
        groups=tuple(groups),
        quiet=args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
    )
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
    invalid input (argument errors included); 3 when a run or a plan produced a
    non-finite number; 130 / 143 after SIGINT / SIGTERM (one line:
    :mod:`igtrack_jax.app.signals`); 1 when a delegated module is missing.
    """
    from igtrack_jax.app.checkpoint import saved_units

    t_start = time.perf_counter()
    jax.config.update("jax_enable_x64", True)
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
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
