"""The paper's timing claim, measured in a setting like the paper's (``igtrack timing``).

The paper reports that a decision under the IG criterion takes about half the
time of one under the KF criterion (MATLAB fmincon, one belief at a time:
0.10-0.20 s against 0.22-0.29 s). Is that ratio a property of the criterion or
of the implementation? This study measures both kinds of implementation on the
same closed-loop decision problems:

* **sequential** (like the paper): the SciPy SLSQP reference planner
  (:func:`igtrack_jax.app.reference.solve`) from a single start (the zero
  sequence: straight flight), its finite-difference gradient's objective
  values evaluated one sequence at a time in NumPy, one problem after the other;
* **vectorised JAX**: the package's planner, one warm single decision at a time
  (:func:`igtrack_jax.app.measure.decision_latency`), and the batched closed loop's
  amortised time per decision (from the run that produced the problems).

Each measurement is repeated ``repeats`` times, the two objectives interleaved
within each repeat so that they share the machine's load, and the IG/KF ratio
is reported per repeat with its mean, standard deviation and range. The cost of
one objective evaluation (NumPy, one sequence) and the number of evaluations
per decision are recorded too: the sequential ratio is the product of the two.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import numpy as np

from igtrack_jax import engine, scenarios
from igtrack_jax.app import measure, reference
from igtrack_jax.app.command import (
    Command,
    h,
    int_flag,
    prepare_out_dir,
    report,
)
from igtrack_jax.app.common import PAPER_OBJECTIVES, machine_info
from igtrack_jax.app.study import StudyRun
from igtrack_jax.params import MAX_SEED, PAPER_SEED, Config, check_int, check_seed

GROUP = "I"
HORIZON = 6
#: Closed loop that provides the decision problems (trials x steps, group I, ig).
SOURCE_TRIALS, SOURCE_STEPS = 8, 100


def _spread(xs) -> dict[str, float]:
    xs = [float(x) for x in xs]
    return {
        "mean": statistics.fmean(xs),
        "sd": statistics.stdev(xs) if len(xs) > 1 else 0.0,
        "min": min(xs),
        "max": max(xs),
        "values": xs,
    }


def _problems(n: int, seed: int):
    """``n`` beliefs from a short group-I closed loop (distinct trial/step pairs)."""
    config = Config(objective="ig", max_horizon=HORIZON, trials=SOURCE_TRIALS, steps=SOURCE_STEPS)
    run = engine.run(
        scenarios.group_scenario(GROUP), scenarios.group_params(GROUP), config, seed=seed
    )
    t = run.trajectory
    rng = np.random.default_rng(seed)
    flat = rng.choice(SOURCE_TRIALS * SOURCE_STEPS, size=n, replace=False)
    idx = [(int(i // SOURCE_STEPS), int(i % SOURCE_STEPS)) for i in flat]
    beliefs = [(t.estimate[i, k], t.estimate_cov[i, k], t.uav[i, k]) for i, k in idx]
    return beliefs, idx


def _evaluation_cost(objective: str, beliefs, params, repeats: int) -> float:
    """Median wall time of one NumPy objective evaluation on one sequence [s]."""
    p = reference.numpy_params(params)
    rng = np.random.default_rng(1)
    scale = np.array([p["accel_max"], p["bank_max"]])
    seqs = rng.uniform(-1.0, 1.0, size=(50, HORIZON, 2)) * scale
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for j, a in enumerate(seqs):
            m, P, s = beliefs[j % len(beliefs)]
            reference.value(objective, a[None], m, P, s, params)
        times.append((time.perf_counter() - t0) / len(seqs))
    return statistics.median(times)


def timing(
    out_dir, *, problems: int = 30, repeats: int = 5, seed: int = 0, quiet: bool = False
) -> dict[str, Any]:
    """Measure the IG/KF decision-time ratio sequentially and with JAX into ``out_dir``.

    Writes ``timing.json`` (the returned dict) and ``timing.md``.

    Args:
      out_dir: output directory (created if missing).
      problems: decision problems (beliefs of a group-I closed loop), >= 2.
      repeats: repetitions of every measurement, >= 2.
      seed: seed of the closed loop and of the problem choice.
      quiet: no progress bar.

    Raises:
      ValidationError: on invalid arguments, before any work.
    """
    problems = check_int(problems, "problems", 2, SOURCE_TRIALS * SOURCE_STEPS)
    repeats = check_int(repeats, "repeats", 2, 1000)
    seed = check_seed(seed)
    run = StudyRun(
        "timing", out_dir, {}, total=repeats * len(PAPER_OBJECTIVES), quiet=quiet, units=False
    )
    params = scenarios.group_params(GROUP)
    beliefs, idx = _problems(problems, seed)
    np_beliefs = [tuple(np.asarray(x) for x in b) for b in beliefs]
    zeros = np.zeros((HORIZON, 2))

    seq = {o: [] for o in PAPER_OBJECTIVES}
    nfev = {o: [] for o in PAPER_OBJECTIVES}
    jax_single = {o: [] for o in PAPER_OBJECTIVES}
    with run:
        for r in range(repeats):
            for o in PAPER_OBJECTIVES if r % 2 == 0 else PAPER_OBJECTIVES[::-1]:
                t0 = time.perf_counter()
                res = [
                    reference.solve(
                        m,
                        P,
                        s,
                        o,
                        HORIZON,
                        params,
                        warm=zeros,
                        single_start=True,
                        one_at_a_time=True,
                    )
                    for m, P, s in np_beliefs
                ]
                seq[o].append((time.perf_counter() - t0) / problems)
                nfev[o].append(statistics.fmean(x.nfev for x in res))
                lat = measure.decision_latency(
                    beliefs,
                    params,
                    Config(objective=o, max_horizon=HORIZON),
                    calls=problems,
                    warmup=2,
                )
                jax_single[o].append(lat["median_s"])
                run.advance()
    eval_cost = {o: _evaluation_cost(o, np_beliefs, params, repeats) for o in PAPER_OBJECTIVES}
    ratio_seq = [a / b for a, b in zip(seq["ig"], seq["kf"])]
    ratio_jax = [a / b for a, b in zip(jax_single["ig"], jax_single["kf"])]
    result = {
        "study": "timing",
        "version": run.version,
        "settings": {
            "problems": problems,
            "repeats": repeats,
            "seed": seed,
            "group": GROUP,
            "horizon": HORIZON,
            "source_run": {"trials": SOURCE_TRIALS, "steps": SOURCE_STEPS, "objective": "ig"},
            "sequential": "SciPy SLSQP, single start (zero sequence), objective "
            "values one sequence at a time (NumPy), finite-difference "
            "gradient, problems one after the other",
            "jax": "igtrack_jax planner (4 starts, projected Adam, Newton polish "
            "for ig), one warm single decision at a time",
        },
        "machine": machine_info(),
        "problems_used": [{"trial": i, "step": k} for i, k in idx],
        "sequential": {
            o: {
                "decision_time_s": _spread(seq[o]),
                "objective_evaluations_per_decision": _spread(nfev[o]),
                "evaluation_time_s": eval_cost[o],
            }
            for o in PAPER_OBJECTIVES
        },
        "jax_single_decision": {
            o: {"decision_time_s": _spread(jax_single[o])} for o in PAPER_OBJECTIVES
        },
        "ratio_ig_over_kf": {
            "sequential": _spread(ratio_seq),
            "jax_single_decision": _spread(ratio_jax),
            "evaluation_cost": eval_cost["ig"] / eval_cost["kf"],
            "evaluations_per_decision": (
                statistics.fmean(nfev["ig"]) / statistics.fmean(nfev["kf"])
            ),
            "paper": 0.5,
        },
    }
    return run.finish(result, {run.out / "timing.md": _markdown(result)}, "timing.json")


def _markdown(r: dict[str, Any]) -> str:
    s, q, j, ra = r["settings"], r["sequential"], r["jax_single_decision"], r["ratio_ig_over_kf"]
    m = r["machine"]

    def ms(x):
        return f"{1e3 * x:.3g}"

    lines = [
        "# The paper's timing claim: IG/KF decision-time ratio",
        "",
        f"- {s['problems']} decision problems (beliefs of a group-{s['group']} closed loop, "
        f"H = {s['horizon']}), every measurement repeated {s['repeats']} times, the two "
        "objectives interleaved",
        f"- sequential: {s['sequential']}",
        f"- JAX: {s['jax']}",
        f"- machine: {m['platform']}, {m['cpu_count']} CPUs; jax {m['jax_version']}",
        f"- igtrack_jax {r['version']}",
        "",
        "| | IG | KF | IG/KF ratio, mean +- sd [min, max] over repeats |",
        "|---|---|---|---|",
    ]
    sr, jr = ra["sequential"], ra["jax_single_decision"]
    lines += [
        f"| sequential SLSQP, per decision [ms] | {ms(q['ig']['decision_time_s']['mean'])} "
        f"+- {ms(q['ig']['decision_time_s']['sd'])} | {ms(q['kf']['decision_time_s']['mean'])} "
        f"+- {ms(q['kf']['decision_time_s']['sd'])} | {sr['mean']:.2f} +- {sr['sd']:.2f} "
        f"[{sr['min']:.2f}, {sr['max']:.2f}] |",
        f"| objective evaluations per decision | "
        f"{q['ig']['objective_evaluations_per_decision']['mean']:.0f} | "
        f"{q['kf']['objective_evaluations_per_decision']['mean']:.0f} | "
        f"{ra['evaluations_per_decision']:.2f} |",
        f"| one objective evaluation (NumPy) [us] | {1e6 * q['ig']['evaluation_time_s']:.3g} | "
        f"{1e6 * q['kf']['evaluation_time_s']:.3g} | {ra['evaluation_cost']:.2f} |",
        f"| JAX single decision [ms] | {ms(j['ig']['decision_time_s']['mean'])} +- "
        f"{ms(j['ig']['decision_time_s']['sd'])} | {ms(j['kf']['decision_time_s']['mean'])} "
        f"+- {ms(j['kf']['decision_time_s']['sd'])} | {jr['mean']:.2f} +- {jr['sd']:.2f} "
        f"[{jr['min']:.2f}, {jr['max']:.2f}] |",
        "| paper (MATLAB fmincon) | 100-200 | 220-290 | about 0.5 |",
        "",
        "The sequential ratio is the product of the ratio of evaluations per decision "
        "(how hard each landscape is for SLSQP) and the ratio of one evaluation's cost "
        "(the IG recursion is 2x2, the KF one 4x4).",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- igtrack timing


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--problems", metavar="N", help=h("decision problems", 30))
    p.add_argument("--repeats", metavar="R", help=h("repeats of every measurement", 5))
    p.add_argument("--seed", metavar="S", help=h("integer seed", 0))
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created)")


def cmd_timing(args, t_start: float) -> int:
    """``igtrack timing``: validate, then ``igtrack_jax.app.timing.timing``."""
    problems = int_flag(args.problems, "problems", 30, minimum=2)
    repeats = int_flag(args.repeats, "repeats", 5, minimum=2)
    seed = int_flag(args.seed, "seed", PAPER_SEED, minimum=0, maximum=MAX_SEED)
    out_dir = prepare_out_dir(args.out)
    timing(out_dir, problems=problems, repeats=repeats, seed=seed, quiet=args.quiet)
    report(out_dir, "timing.md", args.quiet, t_start)
    return 0


COMMAND = Command(
    name="timing",
    help="the paper's IG/KF timing claim, measured sequentially",
    description="Measure the IG/KF decision-time ratio with a sequential single-start SciPy "
    "SLSQP planner (objective values one at a time, like the paper's fmincon) "
    "beside the JAX planner, on the same closed-loop problems, with repeats.",
    examples=[
        "igtrack timing --out out/timing",
        "igtrack timing --problems 10 --repeats 3 --out out/t",
    ],
    files=["DIR/timing.md, DIR/timing.json"],
    arguments=_arguments,
    main=cmd_timing,
)
