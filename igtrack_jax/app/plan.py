"""``igtrack plan``: planning problems as JSON in, the plans as JSON out.

The problems are parsed and checked by :func:`igtrack_jax.app.inputs.parse_plan_input`,
solved by :func:`igtrack_jax.engine.solve_problems` (all problems of one objective and
horizon in one batched compiled call) and written by
:func:`igtrack_jax.app.formats.plan_output` (``docs/formats.md``).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from igtrack_jax.app import formats, inputs
from igtrack_jax.app.command import Command, fail, given, planner_flag
from igtrack_jax.engine import solve_problems
from igtrack_jax.params import PlannerConfig


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE|-", help="JSON problem(s); '-' reads standard input")
    planner_flag(p)


def cmd_plan(args, t_start: float) -> int:
    """``igtrack plan FILE|-``: JSON problems in, JSON results on stdout."""
    name = "<stdin>" if args.file == "-" else args.file
    planner = PlannerConfig.preset(inputs.check_planner_preset(given(args.planner, "default")))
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
        fail(f"plan: non-finite result for problem(s) {bad}")
        return 3
    sys.stdout.write(text)
    sys.stdout.flush()
    return 0


COMMAND = Command(
    name="plan",
    help="solve planning problems (JSON in, JSON out)",
    description='Solve one planning problem or {"problems": [...]} (JSON), all problems of '
    "one objective and horizon in one batched compiled call; the plans go to "
    "standard output as JSON.",
    examples=[
        "igtrack plan examples/problems.json",
        "cat problem.json | igtrack plan -",
        "igtrack plan --planner v0.1 examples/problems.json",
    ],
    files=[
        'standard output: {"results": [{objective, horizon, actions, value}], '
        '"time_s", "compile_time_s"}'
    ],
    arguments=_arguments,
    main=cmd_plan,
)
