"""Reading a run back: the arrays of ``igtrack run`` with their labels.

:func:`load_run` reads a run directory (``summary.json``, ``results.npz``,
``trials.csv``) into a :class:`RunData`: the arrays, the schema that names each
array's dimensions, components and units (:func:`igtrack_jax.app.formats.result_schema`),
and the summary. :meth:`RunData.to_xarray` turns it into a labelled
``xarray.Dataset`` when the optional ``xarray`` package is installed
(``pip install "igtrack_jax[xarray]"``); nothing else here needs it. ``igtrack plot``
(:data:`PLOT`) draws a run directory's figures, or one figure of a grid sweep's
directory (:mod:`igtrack_jax.app.sweep_plots`).

Examples:
  >>> run = load_run("out/run")                       # doctest: +SKIP
  >>> run.arrays["error"].shape                       # doctest: +SKIP
  (200, 100)
  >>> run.schema["uav"]["units"]                      # doctest: +SKIP
  ['m', 'm', 'm/s', 'rad']
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from igtrack_jax.app import formats
from igtrack_jax.app.command import Command, h, int_flag, prepare_out_dir
from igtrack_jax.app.inputs import ConfigError

__all__ = ["RunData", "load_run", "read_trials_csv", "compile_run"]


@dataclasses.dataclass(frozen=True)
class RunData:
    """One run read back from its directory.

    Attributes:
      directory: the run directory.
      arrays: ``{name: array}``, the arrays of ``results.npz`` (shapes
        ``(N, K, ...)``, float64 but for a multi-target run's masks and indices;
        see ``schema`` for their labels).
      schema: ``{name: {"dims", "components", "units", "description"}}``
        (:func:`igtrack_jax.app.formats.result_schema`).
      summary: the parsed ``summary.json``.
    """

    directory: Path
    arrays: dict[str, np.ndarray]
    schema: dict[str, dict[str, Any]]
    summary: dict[str, Any]

    @property
    def trials(self) -> int:
        """Number of trials ``N``."""
        return int(self.arrays["error"].shape[0])

    @property
    def steps(self) -> int:
        """Number of closed-loop steps ``K``."""
        return int(self.arrays["error"].shape[1])

    @property
    def dt(self) -> float:
        """Time step ``T`` [s] of the run (from ``summary.json``; 0.5 if absent)."""
        return float(self.summary.get("config", {}).get("params", {}).get("dt", 0.5))

    def dims(self, name: str) -> tuple[str, ...]:
        """The dimension names of array ``name``."""
        return tuple(self.schema[name]["dims"])

    def to_xarray(self):
        """The run as a labelled ``xarray.Dataset``.

        One data variable per array with its dimension names; coordinates
        ``trial``, ``step``, ``time`` [s] (along ``step``) and the component names
        of each labelled dimension (``state``, ``uav_state``, ``action``, ...).
        Each variable's ``attrs`` hold ``units`` (a string) and ``description``;
        per-component units are in ``attrs["component_units"]``. The dataset's
        ``attrs`` hold ``summary`` (the JSON text of ``summary.json``).

        Returns:
          An ``xarray.Dataset``.

        Raises:
          ImportError: if ``xarray`` is not installed.
        """
        try:
            import xarray as xr
        except ImportError as err:  # an optional extra
            raise ImportError(
                "RunData.to_xarray needs xarray: pip install 'igtrack_jax[xarray]'"
            ) from err
        coords: dict[str, Any] = {
            "trial": np.arange(self.trials),
            "step": np.arange(self.steps),
            "time": ("step", self.dt * np.arange(self.steps)),
        }
        data_vars = {}
        for name, array in self.arrays.items():
            entry = self.schema.get(name)
            if entry is None:
                continue
            for dim, labels in entry.get("components", {}).items():
                coords.setdefault(dim, list(labels))
            units = entry.get("units", "")
            attrs = {"description": entry.get("description", "")}
            if isinstance(units, str):
                attrs["units"] = units
            else:
                attrs["units"] = ", ".join(
                    json.dumps(u) if isinstance(u, list) else u for u in units
                )
                attrs["component_units"] = json.dumps(units)
            data_vars[name] = (tuple(entry["dims"]), array, attrs)
        return xr.Dataset(data_vars, coords=coords, attrs={"summary": json.dumps(self.summary)})


def read_trials_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read ``trials.csv`` into ``{column: (N,) array}`` (``trial`` as integers).

    Args:
      path: the file.

    Returns:
      The columns of :func:`igtrack_jax.app.formats.trials_table` (a multi-target
      run: :func:`~igtrack_jax.app.formats.multi_trials_table`; ``trial`` and
      ``lost_tracks`` as integers).
    """
    lines = Path(path).read_text(encoding="utf-8").strip().splitlines()
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    out = {}
    for j, name in enumerate(header):
        col = [r[j] for r in rows]
        out[name] = (
            np.asarray([int(c) for c in col])
            if name in formats.INT_COLUMNS
            else np.asarray([float(c) for c in col])
        )
    return out


def load_run(directory: str | os.PathLike) -> RunData:
    """Read a run directory written by ``igtrack run``.

    The labels come from the ``schema`` entry of ``results.npz``, else from
    ``summary.json``'s ``arrays``, else (a run written before labels were
    recorded) from :func:`igtrack_jax.app.formats.result_schema` (a multi-target
    run's, with ``targets`` in its config:
    :func:`~igtrack_jax.app.formats.multi_result_schema`). A multi-target run's
    arrays are those of :class:`~igtrack_jax.multitarget.MultiTrajectory`
    (``error`` is ``(N, steps, K)``; ``measurement_mask`` and ``clutter_capped`` are
    bool, ``association``, ``measurement_origin`` and ``clutter_count`` int32).

    Args:
      directory: the run's ``--out`` directory.

    Returns:
      A :class:`RunData`.

    Raises:
      ConfigError: (field ``run_dir``) if the directory or its ``results.npz``
        cannot be read.
    """
    d = Path(directory)
    npz = d / formats.RESULTS_FILE
    if not npz.is_file():
        raise ConfigError(
            "run_dir",
            f"{str(d)!r} holds no {formats.RESULTS_FILE} (the output directory of igtrack run)",
        )
    try:
        with np.load(npz, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise ConfigError("run_dir", f"cannot read {str(npz)!r}: {err}") from None
    summary_path = d / formats.SUMMARY_FILE
    summary: dict[str, Any] = {}
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise ConfigError("run_dir", f"cannot read {str(summary_path)!r}: {err}") from None
    text = raw.pop(formats.SCHEMA_ENTRY, None)
    if text is not None:
        schema = json.loads(str(text))
    elif "arrays" in summary:
        schema = summary["arrays"]
    elif "targets" in summary.get("config", {}):
        cfg = summary["config"]
        schema = formats.multi_result_schema(
            int(cfg["targets"]), int(cfg["max_clutter"]), cfg.get("objective")
        )
    else:
        schema = formats.result_schema(summary.get("config", {}).get("objective"))
    arrays = {k: v for k, v in raw.items()}
    schema = {k: v for k, v in schema.items() if k in arrays}
    return RunData(directory=d, arrays=arrays, schema=schema, summary=summary)


def compile_run(scenario, params, config, *, seed: int = 0, horizon: int | None = None):
    """Compile the program that :func:`igtrack_jax.run` will run, without running it.

    It builds the same arguments as :func:`igtrack_jax.engine.run` and compiles
    them through :func:`igtrack_jax.engine.compiled`, whose cache the following
    ``run`` call then hits (``RunOutput.compiled_now`` is False), so a status
    line can show compiling and running apart.

    Args:
      scenario: the run's :class:`~igtrack_jax.params.Scenario`.
      params: its :class:`~igtrack_jax.params.Params`.
      config: its :class:`~igtrack_jax.params.Config`.
      seed: the seed of the trial keys.
      horizon: the active horizon (default ``config.max_horizon``).

    Returns:
      ``(compile_time_s, compiled_now)``.
    """
    import jax
    import jax.numpy as jnp

    from igtrack_jax import engine
    from igtrack_jax.simulate import simulate_batch_jit, trial_keys

    h = config.max_horizon if horizon is None else int(horizon)
    args = (trial_keys(seed, config.trials), scenario, params, jnp.asarray(h))
    args = jax.tree.map(jnp.asarray, args)
    _, compile_s, now = engine.compiled(simulate_batch_jit, args, config)
    return compile_s, now


# --------------------------------------------------------------------------- igtrack plot


#: ``igtrack plot``'s flags that apply to a grid sweep's directory only.
SWEEP_PLOT_FLAGS = ("metric", "x", "series", "panel", "where", "logx", "logy")


def _arguments_plot(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "run_dir",
        metavar="DIR",
        help="a directory written by igtrack run, or by igtrack sweep --grid",
    )
    p.add_argument("--out", metavar="DIR", help=h("where to write the figures", "DIR"))
    p.add_argument("--trial", metavar="N", help=h("a run: the trial drawn", 0))
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    sweep = p.add_argument_group("a grid sweep's directory (igtrack sweep --grid)")
    sweep.add_argument(
        "--metric",
        metavar="NAME",
        help=h(
            "what the y axis shows: error (average error), final (RMSE at the last "
            "step), nees (mean position NEES), paired (the paired difference of the "
            "average error between two runs of a point), each with its 95%% interval",
            "error",
        ),
    )
    sweep.add_argument(
        "--x", metavar="FIELD", help=h("the coordinate on the x axis", "the first swept field")
    )
    sweep.add_argument(
        "--series",
        metavar="FIELD",
        help=h(
            "one line per value of this coordinate ('run' or 'objective/filter': a row's run; "
            "'pair' for --metric paired; 'none': one line)",
            "run, or pair",
        ),
    )
    sweep.add_argument(
        "--panel",
        metavar="FIELD[,FIELD]",
        help=h("one panel per value of this coordinate (or combination; 'none': one)", "group"),
    )
    sweep.add_argument(
        "--where",
        metavar="FIELD=VALUE",
        action="append",
        help=h(
            "fix a coordinate that takes several values and is not plotted (repeat the flag)",
            "none",
        ),
    )
    for axis in ("x", "y"):
        sweep.add_argument(
            f"--log{axis}",
            dest=f"log{axis}",
            action="store_const",
            const=True,
            help=h(
                f"a logarithmic {axis} axis", "chosen from the values: log when they span a decade"
            ),
        )
        sweep.add_argument(
            f"--no-log{axis}",
            dest=f"log{axis}",
            action="store_const",
            const=False,
            help=h(f"a linear {axis} axis", "chosen from the values"),
        )


def _plot_sweep(args, t_start: float) -> int:
    """``igtrack plot DIR`` on a grid sweep's directory: one figure of
    :func:`igtrack_jax.app.sweep_plots.sweep_plot`, checked in full before anything is
    written, then written as PNG and PDF at once."""
    from igtrack_jax.app import plots, sweep_plots  # matplotlib, only now

    if args.trial is not None:
        raise ConfigError("trial", "applies to a run's directory; DIR holds a grid sweep")
    table = sweep_plots.load_sweep(args.run_dir)
    where = sweep_plots.parse_where(args.where)
    metric = args.metric if args.metric is not None else "error"
    choice = dict(metric=metric, x=args.x, series=args.series, panel=args.panel, where=where)
    resolved = sweep_plots.resolve_plot(table, **choice)
    fig = sweep_plots.sweep_plot(table, **choice, logx=args.logx, logy=args.logy)
    out_dir = prepare_out_dir(args.out if args.out is not None else args.run_dir)
    stem = sweep_plots.plot_stem(metric, resolved["x"], where)
    files = plots.figure_files(fig, out_dir / f"{stem}.png")  # a value may hold a dot
    formats.write_files(files)
    if not args.quiet:
        print(
            f"igtrack plot: wrote {', '.join(p.name for p in files)} to {out_dir} "
            f"in {time.perf_counter() - t_start:.1f} s"
        )
    return 0


def cmd_plot(args, t_start: float) -> int:
    """``igtrack plot DIR``: a run's figures (:func:`igtrack_jax.app.runs.load_run`,
    :func:`igtrack_jax.app.plots.run_figures`), or, when ``DIR`` holds a grid sweep
    (``sweep.json``), one figure of it (:func:`_plot_sweep`); each as PNG and PDF."""
    d = Path(args.run_dir)
    if (d / "sweep.json").is_file() and not (d / formats.RESULTS_FILE).is_file():
        return _plot_sweep(args, t_start)
    if not (d / formats.RESULTS_FILE).is_file():
        raise ConfigError(
            "run_dir",
            f"{str(d)!r} holds neither {formats.RESULTS_FILE} (igtrack run) nor "
            "sweep.json (igtrack sweep --grid)",
        )
    given = [f for f in SWEEP_PLOT_FLAGS if getattr(args, f) is not None]
    if given:
        raise ConfigError(
            given[0], "applies to a grid sweep's directory (igtrack sweep --grid); DIR holds a run"
        )
    run = load_run(args.run_dir)
    trial = int_flag(args.trial, "trial", 0, minimum=0, maximum=run.trials - 1)
    out_dir = prepare_out_dir(args.out if args.out is not None else args.run_dir)
    from igtrack_jax.app import plots  # matplotlib, only now

    cfg = run.summary.get("config", {})
    params = cfg.get("params", {})
    if "measurement_mask" in run.arrays:  # a multi-target run
        from igtrack_jax.app import mt_plots

        figures = mt_plots.multi_run_figures(
            run.arrays,
            dt=run.dt,
            trial=trial,
            cutoff=float(cfg.get("ospa_cutoff", 20.0)),
            altitude=float(params.get("altitude", 0.0)),
            title=f"group {cfg.get('group', '?')}, {cfg.get('objective', '?')} / "
            f"{cfg.get('association', '?')}, pd {cfg.get('pd', 1):g}, "
            f"clutter {cfg.get('clutter_rate', 0):g}",
            accel_max=params.get("accel_max"),
            bank_max=params.get("bank_max"),
        )
    else:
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


PLOT = Command(
    name="plot",
    help="draw a run's figures, or a grid sweep's (PNG and PDF)",
    description="Draw the figures of a run written by 'igtrack run': RMSE per step with its "
    "95% band, one trial's trajectory with covariance ellipses, the actions over "
    "time, and the position NEES with its chi-square 95% band; each as PNG and PDF. "
    "Given the directory of 'igtrack sweep --grid', draw one metric against one "
    "coordinate (--x), a line per value of another (--series), a panel per value of a "
    "third (--panel), every other coordinate that varies fixed with --where.",
    examples=[
        "igtrack run --trials 50 --out out/run && igtrack plot out/run",
        "igtrack plot out/run --trial 3 --out figures/",
        "igtrack plot out/grid --metric paired --x sigma_r --panel group",
        "igtrack plot out/grid --metric nees --x altitude --where sigma_r=0.0008 --logy",
    ],
    files=[
        "a run: OUT/rmse.{png,pdf}, OUT/trajectory_trial<N>.{png,pdf}, "
        "OUT/actions.{png,pdf}, OUT/nees.{png,pdf}",
        "a grid sweep: OUT/sweep_<metric>_<x>[_<field>-<value>...].{png,pdf}",
    ],
    arguments=_arguments_plot,
    main=cmd_plot,
)
