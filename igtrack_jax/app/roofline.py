"""Operation counts of one planner decision, for the roofline of docs/performance.md.

Counts the primitives of the traced program (``jax.make_jaxpr`` of
:func:`igtrack_jax.planner.decide`), each by the number of elements it produces,
with ``scan`` bodies multiplied by their trip counts (XLA's ``cost_analysis()``
counts a loop body once, whatever its trip count, so it cannot be used here). The
count is taken before XLA's simplifications, so it is an upper bound of what runs.

Run ``python -m igtrack_jax.app.roofline`` to print the table (group I, ``H = 6``).
"""

from __future__ import annotations

import collections
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

#: Arithmetic primitives: one floating-point operation per output element
#: (``dot_general``: ``2 k`` per output element, reductions: one per input element).
FLOP_PRIMITIVES = frozenset(
    {
        "add",
        "sub",
        "mul",
        "div",
        "neg",
        "max",
        "min",
        "abs",
        "sign",
        "square",
        "add_any",
        "integer_pow",
        "rem",
        "floor",
        "ceil",
        "round",
        "clamp",
        "reduce_sum",
        "reduce_max",
        "reduce_min",
        "cumsum",
        "dot_general",
    }
)
#: Transcendental primitives (tens of instructions each, not FMAs).
TRANSCENDENTAL_PRIMITIVES = frozenset(
    {
        "sin",
        "cos",
        "tan",
        "log",
        "exp",
        "sqrt",
        "rsqrt",
        "pow",
        "atan2",
        "log1p",
        "expm1",
        "tanh",
        "logistic",
        "cbrt",
    }
)
#: Comparisons, selects and logic.
SELECT_PRIMITIVES = frozenset(
    {"lt", "gt", "le", "ge", "eq", "ne", "select_n", "and", "or", "not", "is_finite"}
)


def _size(var) -> int:
    return int(np.prod(getattr(var.aval, "shape", ()), dtype=np.int64))


def _count(jaxpr, mult: int, acc: collections.Counter) -> None:
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "scan":
            _count(eqn.params["jaxpr"].jaxpr, mult * int(eqn.params["length"]), acc)
            continue
        if name == "while":
            raise ValueError("a while loop of unknown trip count cannot be counted")
        if name == "cond":
            for branch in eqn.params["branches"]:  # an upper bound: every branch
                _count(branch.jaxpr, mult, acc)
            continue
        # "call": the body of a jax.custom_batching.custom_vmap function
        inner = [
            eqn.params[k] for k in ("jaxpr", "call_jaxpr", "fun_jaxpr", "call") if k in eqn.params
        ]
        if inner:
            for j in inner:
                _count(getattr(j, "jaxpr", j), mult, acc)
            continue
        out = _size(eqn.outvars[0])
        if name == "dot_general":
            (lhs_contract, _), _ = eqn.params["dimension_numbers"]
            k = int(np.prod([eqn.invars[0].aval.shape[i] for i in lhs_contract], dtype=np.int64))
            acc["flops"] += mult * 2 * out * k
        elif name in ("reduce_sum", "reduce_max", "reduce_min"):
            acc["flops"] += mult * _size(eqn.invars[0])
        elif name in FLOP_PRIMITIVES:
            acc["flops"] += mult * out
        elif name in TRANSCENDENTAL_PRIMITIVES:
            acc["transcendentals"] += mult * out
        elif name in SELECT_PRIMITIVES:
            acc["selects"] += mult * out


def count_operations(fn: Callable, *args) -> dict[str, int]:
    """``{"flops", "transcendentals", "selects"}`` of one call ``fn(*args)`` (traced).

    Raises:
      ValueError: if the program has a ``while`` loop (its trip count is unknown).
    """
    acc: collections.Counter = collections.Counter()
    _count(jax.make_jaxpr(fn)(*args).jaxpr, 1, acc)
    return {k: int(acc[k]) for k in ("flops", "transcendentals", "selects")}


def decision_operations(objective: str, planner_config, horizon: int = 6) -> dict[str, int]:
    """:func:`count_operations` of one :func:`igtrack_jax.planner.decide` (group I)."""
    from igtrack_jax import planner, scenarios
    from igtrack_jax.params import Config

    dtype = jnp.result_type(float)
    args = (
        jnp.array([100.0, 50.0, 15.0, 0.0], dtype),
        jnp.eye(4, dtype=dtype),
        jnp.array([0.0, 50.0, 30.0, 0.0], dtype),
        jnp.zeros((horizon, 2), dtype),
        jnp.asarray(horizon),
        scenarios.group_params("I"),
    )
    config = Config(objective=objective, max_horizon=horizon, planner=planner_config)
    return count_operations(lambda *a: planner.decide(*a, config=config), *args)


def main() -> None:  # pragma: no cover - a report for the docs
    jax.config.update("jax_enable_x64", True)
    from igtrack_jax.app.common import PAPER_OBJECTIVES
    from igtrack_jax.params import PlannerConfig

    print("| planner | objective | FLOPs | transcendentals | compares/selects |")
    print("|---|---|---|---|---|")
    for name in ("v0.1", "default"):
        for objective in PAPER_OBJECTIVES:
            c = decision_operations(objective, PlannerConfig.preset(name))
            print(
                f"| {name} | {objective} | {c['flops']:,} | {c['transcendentals']:,} "
                f"| {c['selects']:,} |"
            )


if __name__ == "__main__":  # pragma: no cover
    main()
