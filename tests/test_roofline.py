"""The roofline's operation counter (igtrack_jax/app/roofline.py, docs/performance.md):
closed-form counts of small programs, and the default planner against the v0.1 preset."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from igtrack_jax.params import PlannerConfig


def test_count_operations_closed_forms():
    """The roofline's counter on programs whose counts are known by hand: elementwise
    ops count their output elements, a scan body its trip count times, a matrix
    product ``2 k`` per output element."""
    from igtrack_jax.app.roofline import count_operations

    x = jnp.ones(3)
    c = count_operations(lambda a, b: jnp.sin(a) + a * b, x, x)
    assert c == {"flops": 6, "transcendentals": 3, "selects": 0}

    def looped(a):
        return jax.lax.scan(lambda s, _: (jnp.where(s > 0, s + 1.0, s), None), a, None, length=5)[0]

    assert count_operations(looped, jnp.ones(2)) == {
        "flops": 10,
        "transcendentals": 0,
        "selects": 20,
    }
    assert (
        count_operations(lambda a, b: a @ b, jnp.ones((2, 3)), jnp.ones((3, 4)))["flops"]
        == 2 * 2 * 4 * 3
    )

    @jax.custom_batching.custom_vmap
    def product(a, b):
        return a * b

    product.def_vmap(lambda size, batched, a, b: (a * b, True))
    assert count_operations(product, x, x)["flops"] == 3  # the body of a custom_vmap
    with pytest.raises(ValueError, match="while"):
        count_operations(
            lambda a: jax.lax.while_loop(lambda s: s < 3, lambda s: s + 1, a), jnp.zeros(())
        )


def test_default_decision_costs_fewer_operations_than_v01():
    """docs/performance.md's roofline: the default planner's IG decision counts fewer
    floating-point operations and transcendentals than the v0.1 preset's."""
    from igtrack_jax.app.roofline import decision_operations

    new = decision_operations("ig", PlannerConfig())
    old = decision_operations("ig", PlannerConfig.preset("v0.1"))
    assert 0 < new["flops"] < old["flops"] and 0 < new["transcendentals"] < old["transcendentals"]
