"""The multi-target scenario: the default layout (K = 1 is the paper's scenario; the
rectilinear targets meet target 0 at the documented times; the circular ones share the
circle and alternate their direction), per-target keys and the one-line rules.

Tolerances: the meeting points of the layout, 1e-12 m (straight-line arithmetic).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax.errors import ValidationError
from igtrack_jax.motions import CIRCULAR, RECTILINEAR
from igtrack_jax.scenarios import group_scenario
from igtrack_jax.targets import (
    CROSSING_INTERVAL,
    MultiScenario,
    default_layout,
    from_single,
    group_layout,
    per_target_keys,
    target_view,
    validate_multi_scenario,
)


@pytest.mark.parametrize("group", ["I", "III"])
def test_one_target_is_the_single_target_scenario(group):
    single = group_scenario(group)
    ms = default_layout(single, 1)
    assert ms.targets == 1
    for name in ("uav0", "target0", "motion", "center", "omega", "P0"):
        got = np.asarray(getattr(target_view(ms, 0), name))
        np.testing.assert_array_equal(got, np.asarray(getattr(single, name)), err_msg=name)
    for a, b in zip(jax.tree.leaves(from_single(single)), jax.tree.leaves(ms)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_rectilinear_layout_crosses_target_zero_at_the_documented_times():
    ms = group_layout("I", 5)
    x = np.asarray(ms.target0)
    assert x.shape == (5, 4) and np.all(np.asarray(ms.motion) == RECTILINEAR)
    ys = x[1:, 1] - x[0, 1]
    assert sorted(np.sign(ys)) == [-1, -1, 1, 1]  # both sides of target 0
    for t in range(1, 5):
        tau = t * CROSSING_INTERVAL
        p0 = x[0, :2] + tau * x[0, 2:]
        pt = x[t, :2] + tau * x[t, 2:]
        np.testing.assert_allclose(pt, p0, atol=1e-12)
        # before the meeting they are apart
        assert np.hypot(*(x[t, :2] - x[0, :2])) >= 40.0 - 1e-12


def test_circular_layout_shares_the_circle_and_alternates_direction():
    ms = group_layout("III", 3)
    x, c, w = np.asarray(ms.target0), np.asarray(ms.center), np.asarray(ms.omega)
    assert np.all(np.asarray(ms.motion) == CIRCULAR)
    radius = np.hypot(*(x[:, :2] - c).T)
    np.testing.assert_allclose(radius, 200.0, rtol=1e-12)
    np.testing.assert_allclose(w, [0.1, -0.1, 0.1])
    rel = x[:, :2] - c
    np.testing.assert_allclose(x[:, 2:], w[:, None] * np.stack([-rel[:, 1], rel[:, 0]], 1))


def test_per_target_keys_keep_the_first_key():
    key = jax.random.key(3)
    keys = per_target_keys(key, 3)
    assert keys.shape == (3,)
    np.testing.assert_array_equal(jax.random.key_data(keys[0]), jax.random.key_data(key))
    draws = [np.asarray(jax.random.normal(k, (4,))) for k in keys]
    assert not np.allclose(draws[0], draws[1]) and not np.allclose(draws[1], draws[2])


def test_rules_name_the_field():
    with pytest.raises(ValidationError) as e:
        group_layout("I", 0)
    assert e.value.field == "targets"
    with pytest.raises(ValidationError) as e:
        group_layout("I", 2.0)
    assert e.value.field == "targets"
    ms = group_layout("I", 2)
    with pytest.raises(ValidationError) as e:
        validate_multi_scenario(ms._replace(P0=ms.P0.at[1, 0, 0].set(-1.0)))
    assert e.value.field == "P0[1]"
    with pytest.raises(ValidationError) as e:
        validate_multi_scenario(ms._replace(motion=jnp.array([0, 99], jnp.int32)))
    assert e.value.field == "motion[1]"
    with pytest.raises(ValidationError) as e:
        validate_multi_scenario(ms._replace(omega=jnp.zeros(3)))
    assert e.value.field == "omega"
    with pytest.raises(ValidationError) as e:
        validate_multi_scenario(ms._replace(target0=jnp.zeros((0, 4))))
    assert e.value.field == "targets"
    assert "\n" not in str(e.value)
    assert isinstance(validate_multi_scenario(ms), MultiScenario)
