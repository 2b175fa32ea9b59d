"""``igtrack run`` (one closed-loop Monte Carlo batch) and ``igtrack configs``.

``run`` resolves its configuration (defaults < ``--config`` file < flags,
:func:`igtrack_jax.app.inputs.resolve_run`), runs the batch in one compiled call
(:func:`igtrack_jax.engine.run`), or in chunks, over several devices or processes
(:func:`igtrack_jax.app.grid_sweep.chunked_run`, resumable), and writes
``summary.json``, ``results.npz`` and ``trials.csv`` as one atomic set
(``docs/formats.md``). ``configs`` lists the packaged run configs.
"""

from __future__ import annotations

import argparse
import time

from igtrack_jax.app import formats, inputs
from igtrack_jax.app.command import (
    GROUPS_METAVAR,
    Command,
    check_resume,
    count_flags,
    filter_flag,
    h,
    motion_names,
    objective_names,
    out_for_writer,
    planner_flag,
    plural,
    prepare_out_dir,
    scaling_args,
    scaling_flags,
)
from igtrack_jax.finite import NonFiniteError


def _arguments_run(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="FILE.toml|NAME",
        help=h(
            "run config: a TOML file, or a packaged one by name "
            "(group_I .. group_IV; see 'igtrack configs')",
            "none",
        ),
    )
    p.add_argument(
        "--group", metavar=GROUPS_METAVAR, help=h("paper group (sensor noise, target motion)", "I")
    )
    p.add_argument(
        "--motion",
        metavar="NAME",
        help=h(f"target motion replacing the group's ({motion_names()})", "the group's"),
    )
    p.add_argument(
        "--objective", metavar="NAME", help=h(f"planning objective ({objective_names()})", "ig")
    )
    filter_flag(p)
    p.add_argument("--horizon", metavar="H", help=h("planning horizon", 6, "steps"))
    p.add_argument("--trials", metavar="N", help=h("Monte Carlo trials", 200))
    p.add_argument("--steps", metavar="K", help=h("closed-loop steps", 100, "steps of T = 0.5 s"))
    p.add_argument("--seed", metavar="S", help=h("integer seed of the trial keys", 0))
    planner_flag(p)
    p.add_argument(
        "--quiet", action="store_true", help="print nothing on success (no status lines either)"
    )
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")
    scaling_flags(p)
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


def _interval_text(ci: dict) -> str:
    """``[low, high] (95% CI)`` of :func:`igtrack_jax.app.formats.error_interval`."""
    return (
        f"[{ci['avg_tracking_error_ci95_low_m']:.3f}, {ci['avg_tracking_error_ci95_high_m']:.3f}]"
        f" ({100 * ci['confidence']:g}% CI)"
    )


def cmd_run(args, t_start: float) -> int:
    """``igtrack run``: resolve the config, run the batch, write summary.json,
    results.npz and trials.csv. On a terminal (and without ``--quiet``) it says
    on standard error what it is doing, with the elapsed time."""
    from igtrack_jax import __version__, engine, metrics
    from igtrack_jax.app.runs import compile_run
    from igtrack_jax.app.status import Status

    check_resume(args)
    scaling = scaling_args(args)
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
            **count_flags(args),
        )
        settings = inputs.resolve_run(file_values, flags)
        inputs.check_memory(settings.trials, settings.steps)
        out_dir = prepare_out_dir(args.out)
        scenario, params, config = (settings.scenario(), settings.model_params(), settings.config())
    size = (
        f"{plural(settings.trials, 'trial')} x {plural(settings.steps, 'step')} "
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
    ci = formats.error_interval(metrics.per_trial_error(result.trajectory.error))
    if not args.quiet:
        dps = 1.0 / result.decision_time_s if result.decision_time_s > 0 else float("inf")
        print(
            f"igtrack run: group {settings.group} ({settings.motion_name}), "
            f"objective {settings.objective}, "
            f"H = {settings.horizon}, {plural(settings.trials, 'trial')} x "
            f"{plural(settings.steps, 'step')}, "
            f"seed {settings.seed}"
        )
        print(f"  wrote {summary_path}, {npz_path} and {out_dir / formats.TRIALS_FILE}")
        print(
            f"  average tracking error {avg:.3f} m {_interval_text(ci)}; {dps:,.0f} decisions/s "
            f"({1e3 * result.decision_time_s:.3f} ms each); compile {result.compile_time_s:.1f} s; "
            f"wall {time.perf_counter() - t_start:.1f} s"
        )
    return 0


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
        **count_flags(args),
    )
    settings = inputs.resolve_run(file_values, flags)
    inputs.check_memory(settings.trials, settings.steps, metrics_only=scaling["metrics_only"])
    out_dir = out_for_writer(args.out)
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
            f"H = {settings.horizon}, {plural(settings.trials, 'trial')} x "
            f"{plural(settings.steps, 'step')}, seed {settings.seed}; {c['calls']} chunk(s) "
            f"of {c['trials_per_chunk']} trials on {c['devices']} device(s) in "
            f"{c['processes']} process(es)"
        )
        print(f"  wrote {', '.join(str(p) for p in files)}")
        print(
            f"  average tracking error {res.avg_tracking_error_m:.3f} m "
            f"{_interval_text(formats.error_interval(res.trial_mean_error_m))}; "
            f"{1e3 * res.decision_time_s:.3f} ms per decision; compile "
            f"{res.compile_time_s:.1f} s; wall {time.perf_counter() - t_start:.1f} s"
        )
    return 0


RUN = Command(
    name="run",
    help="one Monte Carlo batch of the closed loop",
    description="Run all trials of one configuration of the closed loop (measure, update, "
    "plan, move) in one compiled batched call. Precedence: defaults < --config "
    "file < flags.",
    examples=[
        "igtrack run --group II --objective kf --out out/run",
        "igtrack run --config group_III --horizon 4 --out out/run3",
        "igtrack run --trials 20000 --metrics-only --chunk-size 2000 --out out/big",
    ],
    files=[
        "DIR/summary.json  the resolved configuration, metrics, timings, machine",
        "DIR/results.npz   every per-step array with its labels (not with "
        "--metrics-only: summaries.npz)",
        "DIR/trials.csv    per trial: mean error, final error, mean position NEES",
    ],
    arguments=_arguments_run,
    main=cmd_run,
)


def _arguments_configs(p: argparse.ArgumentParser) -> None:
    pass


def cmd_configs(args, t_start: float) -> int:
    """``igtrack configs``: the packaged run configs, one line each."""
    for name, path in inputs.packaged_configs().items():
        first = next(
            (ln.lstrip("# ").strip() for ln in path.read_text().splitlines() if ln.startswith("#")),
            "",
        )
        print(f"{name}  {path}  {first}")
    return 0


CONFIGS = Command(
    name="configs",
    help="list the packaged run configs",
    description="List the run configs shipped with the package (the paper's four groups); "
    "'igtrack run --config NAME' runs one, flags override its values.",
    examples=["igtrack configs", "igtrack run --config group_II --out out/II"],
    files=["standard output: one line per config (name, path, first comment line)"],
    arguments=_arguments_configs,
    main=cmd_configs,
)
