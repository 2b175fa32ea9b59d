"""Shared pieces of the studies (Table 2, the horizon study): constants, summaries,
headers and the single-decision latency."""

import json
import sys
from importlib import resources
from pathlib import Path
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from igtrack_jax import metrics
from igtrack_jax.metrics import CONFIDENCE  # noqa: F401  (the level of the studies' intervals)
from igtrack_jax.app import measure
from igtrack_jax.app.inputs import (
    check_int,
    check_seed,
    check_out_dir,
)
from igtrack_jax.params import Config
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.planner import resolved_newton_iterations


#: The paper's two criteria, in its table order: ``ig`` (sum det FIM) and ``kf``
#: (sum tr P). The objectives of Table 2, the sensitivity and timing studies and the
#: benchmark, and the references of the objectives study. (Every registered
#: objective: :data:`igtrack_jax.objectives.OBJECTIVES` ``.names()``.)
PAPER_OBJECTIVES = ("ig", "kf")

#: Timed single-planner calls per cell (the median is reported).
LATENCY_CALLS = 50

#: Untimed single-planner calls before timing (the first one compiles).
LATENCY_WARMUP = 3

#: Trial whose trajectories are drawn, and whose belief times the single decision.
FIGURE_TRIAL = 0


# --------------------------------------------------------------------------- helpers


def _version() -> str:
    from igtrack_jax import __version__

    return __version__


def machine_info() -> dict[str, Any]:
    """Where the numbers were measured (:func:`igtrack_jax.app.measure.machine_info`)."""
    return measure.machine_info()


def paper_table2() -> dict[str, Any]:
    """The paper's Table 2 as packaged (``igtrack_jax/data/table2.json``)."""
    text = resources.files("igtrack_jax").joinpath("data", "table2.json").read_text("utf-8")
    return json.loads(text)


def _summary(rows: Sequence[float]) -> dict[str, Any]:
    rows = [float(r) for r in rows]
    return {"mean": float(np.mean(rows)), "min": min(rows), "max": max(rows), "rows": rows}


def _ci(samples: np.ndarray) -> dict[str, float]:
    mean, low, high = metrics.mean_confidence_interval(samples, CONFIDENCE)
    return {"mean": mean, "ci95_low": low, "ci95_high": high}


def _config_dict(config: Config) -> dict[str, Any]:
    return {
        "objective": config.objective,
        "filter": config.filter,
        "max_horizon": config.max_horizon,
        "trials": config.trials,
        "steps": config.steps,
        "iterations": config.planner.iterations,
        "learning_rate": config.planner.learning_rate,
        "final_lr_fraction": config.planner.final_lr_fraction,
        "starts": config.planner.starts,
        "newton_iterations": resolved_newton_iterations(config),
        "planner_dtype": config.planner.dtype,
    }


def _planner_dict(config: Config) -> dict[str, Any]:
    """The planner settings of a study (its files' ``settings.planner``, and part of the
    identity of its saved units): the preset's name (``None`` if changed), every
    :class:`PlannerConfig` field, the resolved Newton iterations and the filter."""
    d = _config_dict(config)
    fields = config.planner.to_dict()  # every field, so that none is left out of the identity
    del fields["dtype"], fields["newton_iterations"]  # as planner_dtype, and resolved
    return {
        **{
            k: d[k]
            for k in (
                "filter",
                "iterations",
                "learning_rate",
                "final_lr_fraction",
                "starts",
                "newton_iterations",
                "planner_dtype",
            )
        },
        "preset": config.planner.preset_name,
        **fields,
    }


def _progress(total: int, desc: str, quiet: bool):
    # tqdm writes to stderr: show the bar only when that is a terminal.
    return tqdm(
        total=total,
        desc=desc,
        unit="run",
        leave=False,
        disable=bool(quiet) or not sys.stderr.isatty(),
    )


def _out_dir(out_dir) -> Path:
    """A study's output directory, checked and created (the one rule,
    :func:`igtrack_jax.app.inputs.check_out_dir`)."""
    return check_out_dir(out_dir, "out")


def _dtype_name(x: np.ndarray) -> str:
    return str(np.asarray(x).dtype)


def _single_decision_latency(traj, step: int, params, config: Config, horizon: int):
    """Median wall time [s] of one warm decision on the belief of trial
    :data:`FIGURE_TRIAL` at ``step``, and the first call's time (compile)
    (:func:`igtrack_jax.app.measure.decision_latency`)."""
    n = FIGURE_TRIAL
    belief = (traj.estimate[n, step], traj.estimate_cov[n, step], traj.uav[n, step])
    lat = measure.decision_latency(
        [belief], params, config, calls=LATENCY_CALLS, warmup=LATENCY_WARMUP - 1, horizon=horizon
    )
    return {
        "median_s": lat["median_s"],
        "min_s": lat["min_s"],
        "max_s": lat["max_s"],
        "calls": LATENCY_CALLS,
        "first_call_s": lat["first_call_s"],
        "belief": {"trial": n, "step": int(step)},
    }


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.3g}"


def _m(x: float) -> str:
    return f"{x:.3g}"


def _header(title: str, result: dict[str, Any], extra: Iterable[str] = ()) -> list[str]:
    s, m = result["settings"], result["machine"]
    p = s["planner"]
    lines = [
        f"# {title}",
        "",
        f"- trials N = {s['trials']}, steps K = {s['steps']}, seed = {s['seed']}"
        + (f", horizon H = {s['horizon']}" if "horizon" in s else ""),
        *extra,
        f"- machine: {m['platform']} ({m['processor']}), {m['cpu_count']} CPUs; "
        f"Python {m['python']}, jax {m['jax_version']}, device {m['device']}",
        f"- dtype: {s['dtype']}",
        f"- planner: {_preset_text(p)}filter {p['filter']}, {p['starts']} starts x "
        f"{p['iterations']} projected-Adam iterations (learning rate "
        f"{p['learning_rate']:g}{_screen_text(p)}), then a projected-Newton polish of "
        f"the best start ("
        + ", ".join(
            f"{name}: {o.polish_iterations(p.get('hessian_update', 'none'))} iterations"
            for name, o in OBJECTIVES.items()
            if name in PAPER_OBJECTIVES
        )
        + f"{_hessian_text(p)}); search dtype {p.get('planner_dtype', 'float64')}",
        f"- igtrack_jax {result['version']}",
        "",
    ]
    return lines


def _preset_text(p: dict[str, Any]) -> str:
    if "preset" not in p:  # files of earlier versions
        return ""
    return f"preset {p['preset']}, " if p["preset"] is not None else "changed settings, "


def _screen_text(p: dict[str, Any]) -> str:
    keep = p.get("keep")
    if keep is None:
        return ""
    if keep == 1:
        return f"; only the best start after a {p['screen_iterations']}-iteration screen goes on"
    return f"; the {keep} best starts after a {p['screen_iterations']}-iteration screen go on"


def _hessian_text(p: dict[str, Any]) -> str:
    every, update = p.get("hessian_every"), p.get("hessian_update")
    if every is None:
        return ""
    if every == 1:
        return "; exact Hessian every iteration"
    between = "SR1 updates" if update == "sr1" else "reused"
    return f"; exact Hessian every {_ordinal(every)} iteration, {between} in between"


def _ordinal(n: int) -> str:
    """``2`` -> ``"2nd"``, ``6`` -> ``"6th"``, ``11`` -> ``"11th"``."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def _sep(row: dict[str, Any]) -> str:
    e = row.get("separate_run_avg_tracking_error_m")
    return "-" if e is None else _m(e["mean"])


def _check_common(trials, steps, seed) -> tuple[int, int, int]:
    return (
        check_int(trials, "trials", minimum=1),
        check_int(steps, "steps", minimum=1),
        check_seed(seed),
    )
