"""``igtrack run`` (one closed-loop Monte Carlo batch) and ``igtrack configs``.

``run`` resolves its configuration (defaults < ``--config`` file < flags,
:func:`igtrack_jax.app.inputs.resolve_run`), runs the batch in one compiled call
(:func:`igtrack_jax.engine.run`), or in chunks, over several devices or processes
(:func:`igtrack_jax.app.grid_sweep.chunked_run`, resumable), and writes
``summary.json``, ``results.npz`` and ``trials.csv`` as one atomic set
(``docs/formats.md``). With several targets (``--targets K``), missed detections
(``--pd P < 1``) or clutter (``--clutter-rate L > 0``) the batch is the multi-target
loop's (:func:`igtrack_jax.multitarget.run_multitarget`, ``docs/multitarget.md``),
in one compiled call, with its own files (:func:`igtrack_jax.app.formats.multi_run_files`).
``configs`` lists the packaged run configs.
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
    int_flag,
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
    p.add_argument(
        "--targets",
        metavar="K",
        help=h("targets in the group's default layout (docs/multitarget.md); 1 is the paper's", 1),
    )
    p.add_argument(
        "--pd", metavar="P", help=h("detection probability per target and scan, in (0, 1]", 1)
    )
    p.add_argument(
        "--clutter-rate",
        metavar="L",
        help=h("mean false alarms per scan (Poisson), >= 0", 0),
    )
    p.add_argument(
        "--association",
        metavar="NAME",
        help=h(f"data association of a multi-target run ({_association_names()})", "gnn"),
    )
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


def _association_names() -> str:
    from igtrack_jax.association import ASSOCIATIONS

    return ", ".join(ASSOCIATIONS.names())


def _run_flags(args) -> dict:
    """The flags of ``igtrack run`` that set configuration values (``None``: not given)."""
    return dict(
        group=args.group,
        motion=args.motion,
        objective=args.objective,
        filter=args.filter,
        planner=args.planner,
        targets=int_flag(args.targets, "targets", minimum=1),
        pd=None if args.pd is None else inputs.parse_float_text(args.pd, "pd"),
        clutter_rate=(
            None
            if args.clutter_rate is None
            else inputs.parse_float_text(args.clutter_rate, "clutter_rate")
        ),
        association=args.association,
        **count_flags(args),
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
        settings = inputs.resolve_run(file_values, _run_flags(args))
        inputs.check_memory(settings.trials, settings.steps, floats=settings.step_floats())
        out_dir = prepare_out_dir(args.out)
        if settings.multitarget:
            return _cmd_run_multi(args, settings, out_dir, status, t_start)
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


#: Compiled multi-target programs of this process by ``(MultiConfig, K)`` (the
#: shapes and the static settings; everything else is traced).
_MULTI_COMPILED: dict = {}


def _run_multi_timed(settings: inputs.RunSettings, status=None):
    """The multi-target batch of ``settings`` in one compiled call, timed:
    ``(trajectory, compile_time_s, run_time_s)``. The same program and inputs as
    :func:`igtrack_jax.multitarget.run_multitarget`, compiled ahead of the run so
    that the two times are apart."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from igtrack_jax import multitarget as mt
    from igtrack_jax.clutter import Sensor, validate_sensor
    from igtrack_jax.finite import first_nonfinite
    from igtrack_jax.params import validate_params
    from igtrack_jax.simulate import trial_keys
    from igtrack_jax.targets import MultiScenario, validate_multi_scenario

    scenario, params = settings.multi_scenario(), settings.model_params()
    config = settings.multi_config()
    validate_multi_scenario(scenario)
    mt.validate_multi_config(config, scenario.targets)
    validate_params(params)
    sensor = validate_sensor(Sensor(*(jnp.asarray(x, dtype=float) for x in settings.sensor())))
    keys = trial_keys(settings.seed, config.trials)
    scenario = MultiScenario(
        *(jnp.asarray(x, jnp.int32 if i == 2 else float) for i, x in enumerate(scenario))
    )
    h = jnp.asarray(config.max_horizon)
    t0 = time.perf_counter()
    compiled = _MULTI_COMPILED.get((config, scenario.targets))
    if compiled is None:
        compiled = mt.simulate_multitarget_batch_jit.lower(
            keys, scenario, params, sensor, h, config=config
        ).compile()
        _MULTI_COMPILED[(config, scenario.targets)] = compiled
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(keys, scenario, params, sensor, h))
    t2 = time.perf_counter()
    traj = mt.MultiTrajectory(*(np.asarray(x) for x in jax.device_get(out)))
    where = first_nonfinite(traj)
    if where is not None:
        raise NonFiniteError(where)
    return traj, t1 - t0, t2 - t1


def _cmd_run_multi(args, settings, out_dir, status, t_start: float) -> int:
    """``igtrack run`` of a multi-target configuration: run, write the three files,
    print the summary line."""
    from igtrack_jax import __version__

    size = (
        f"{plural(settings.trials, 'trial')} x {plural(settings.steps, 'step')} "
        f"(group {settings.group}, {plural(settings.targets, 'target')}, "
        f"{settings.objective}, {settings.association}, H = {settings.horizon})"
    )
    try:
        with status.phase(f"compiling and running {size}"):
            traj, compile_s, run_s = _run_multi_timed(settings)
    except NonFiniteError as e:
        raise NonFiniteError(
            e.where,
            f"run (group {settings.group}, {plural(settings.targets, 'target')}, objective "
            f"{settings.objective}, H = {settings.horizon}, seed {settings.seed})",
        ) from None
    decision_s = run_s / max(settings.trials * settings.steps, 1)
    with status.phase(f"writing {out_dir}"):
        files = formats.multi_run_files(
            out_dir,
            traj,
            settings.to_dict(),
            __version__,
            decision_time_s=decision_s,
            compile_time_s=compile_s,
            wall_time_s=time.perf_counter() - t_start,
        )
        formats.write_files(files)
    if not args.quiet:
        m = formats.multi_metrics(traj._asdict(), float(settings.to_dict()["ospa_cutoff"]))
        dps = 1.0 / decision_s if decision_s > 0 else float("inf")
        print(
            f"igtrack run: group {settings.group} ({settings.motion_name}), "
            f"{plural(settings.targets, 'target')}, pd {settings.pd:g}, "
            f"clutter {settings.clutter_rate:g} per scan, association {settings.association}, "
            f"objective {settings.objective}, H = {settings.horizon}, "
            f"{plural(settings.trials, 'trial')} x {plural(settings.steps, 'step')}, "
            f"seed {settings.seed}"
        )
        print(
            f"  wrote {out_dir / formats.SUMMARY_FILE}, {out_dir / formats.RESULTS_FILE} "
            f"and {out_dir / formats.TRIALS_FILE}"
        )
        capped = (
            f"; the clutter cap was hit in {m['clutter_capped_scans']} scan(s)"
            if m["clutter_cap_hit"]
            else ""
        )
        print(
            f"  mean GOSPA {m['mean_gospa_m']:.3f} m [{m['mean_gospa_ci95_low_m']:.3f}, "
            f"{m['mean_gospa_ci95_high_m']:.3f}] ({100 * m['confidence']:g}% CI); "
            f"lost-track rate {m['lost_track_rate']:.3f}; {dps:,.0f} decisions/s "
            f"({1e3 * decision_s:.3f} ms each); compile {compile_s:.1f} s; "
            f"wall {time.perf_counter() - t_start:.1f} s{capped}"
        )
    return 0


def _cmd_run_scaled(args, scaling: dict, t_start: float) -> int:
    """``igtrack run`` chunked, sharded, metrics-only or in several processes; each
    finished chunk saved in ``DIR/.units`` (``--resume``)."""
    from igtrack_jax import parallel
    from igtrack_jax.app import grid_sweep

    file_values = inputs.load_run_toml(args.config) if args.config is not None else {}
    settings = inputs.resolve_run(file_values, _run_flags(args))
    if settings.multitarget:
        raise inputs.ConfigError(
            "targets",
            "a multi-target run (targets > 1, pd < 1 or clutter_rate > 0) runs in one call; "
            "--chunk-size, --devices, --metrics-only, --distributed, --resume and "
            "--overwrite are single-target only",
        )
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
        "igtrack run --targets 3 --pd 0.9 --clutter-rate 1 --association jpda --out out/mt",
    ],
    files=[
        "DIR/summary.json  the resolved configuration, metrics, timings, machine",
        "DIR/results.npz   every per-step array with its labels (not with "
        "--metrics-only: summaries.npz)",
        "DIR/trials.csv    per trial: mean error, final error, mean position NEES "
        "(several targets: mean GOSPA, mean error per target, lost tracks)",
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
