"""The radar scan with detection probability and clutter: the detections are the
paper's measurements, the masks and origins, the detection and false-alarm rates, the
surveillance disc, the cap on false alarms and its flag, and the sensor's rules.

Tolerances: the detection rate and the mean false-alarm count over 4000 scans, 5
standard errors; the false alarms' ground points, 1e-6 m (conversion round trip).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax.clutter import Sensor, as_sensor, clutter_density, scan, validate_sensor
from igtrack_jax.errors import ValidationError
from igtrack_jax.kalman import convert
from igtrack_jax.radar import measure
from igtrack_jax.scenarios import group_params
from igtrack_jax.targets import per_target_keys

PARAMS = group_params("I")
TRUTHS = jnp.array([[0.0, 0.0, 15.0, 0.0], [10.0, 40.0, 15.0, -4.0], [5.0, -40.0, 15.0, 2.0]])
UAV = jnp.array([0.0, 50.0])


def _scans(sensor, max_clutter, n):
    keys = jax.random.split(jax.random.key(0), 2 * n).reshape(n, 2)
    fn = jax.jit(
        jax.vmap(
            lambda k: scan(per_target_keys(k[0], 3), k[1], TRUTHS, UAV, PARAMS, sensor, max_clutter)
        )
    )
    return jax.device_get(fn(keys))


def test_full_detection_no_clutter_is_the_paper_radar():
    k_noise, k_sensor = jax.random.split(jax.random.key(1))
    sc = scan(per_target_keys(k_noise, 3), k_sensor, TRUTHS, UAV, PARAMS, as_sensor(), 4)
    assert sc.measurements.shape == (7, 2)
    np.testing.assert_array_equal(np.asarray(sc.mask), [True] * 3 + [False] * 4)
    np.testing.assert_array_equal(np.asarray(sc.origin), [0, 1, 2, -1, -1, -1, -1])
    keys = per_target_keys(k_noise, 3)
    for t in range(3):
        want = measure(keys[t], TRUTHS[t, :2], UAV, PARAMS)
        np.testing.assert_array_equal(np.asarray(sc.measurements[t]), np.asarray(want))
    assert int(sc.clutter_count) == 0 and not bool(sc.capped)
    assert np.all(np.isfinite(np.asarray(sc.measurements)))


def test_detection_rate_clutter_count_and_region():
    n, pd, rate, radius = 4000, 0.7, 2.5, 300.0
    sc = _scans(as_sensor(pd=pd, clutter_rate=rate, clutter_radius=radius), 12, n)
    det = sc.mask[:, :3]
    se = np.sqrt(pd * (1 - pd) / det.size)
    assert abs(det.mean() - pd) < 5 * se
    np.testing.assert_array_equal(sc.origin[:, :3], np.where(det, np.arange(3), -1))
    counts = sc.clutter_count
    assert abs(counts.mean() - rate) < 5 * np.sqrt(rate / n)
    np.testing.assert_array_equal(sc.mask[:, 3:].sum(1), np.minimum(counts, 12))
    assert np.all(sc.origin[:, 3:] == -1)
    # the false alarms lie in the disc below the UAV, uniformly (mean squared radius R^2 / 2)
    fa = sc.measurements[:, 3:][sc.mask[:, 3:]]
    z, _ = jax.vmap(convert, in_axes=(0, None, None))(jnp.asarray(fa), UAV, PARAMS)
    rho = np.hypot(*(np.asarray(z) - np.asarray(UAV)).T)
    assert rho.max() <= radius + 1e-6
    assert abs(np.mean(rho**2) / radius**2 - 0.5) < 0.03
    assert np.all(np.isfinite(sc.measurements))
    assert float(clutter_density(as_sensor(clutter_rate=rate, clutter_radius=radius))) == (
        pytest.approx(rate / (np.pi * radius**2))
    )


def test_the_cap_on_false_alarms_is_flagged():
    sc = _scans(as_sensor(clutter_rate=30.0), 3, 50)
    assert np.all(sc.capped == (sc.clutter_count > 3))
    assert sc.capped.mean() > 0.9
    assert np.all(sc.mask[:, 3:].sum(1) == np.minimum(sc.clutter_count, 3))
    none = _scans(as_sensor(clutter_rate=2.0), 0, 20)
    assert none.measurements.shape == (20, 3, 2)
    assert np.all(none.capped == (none.clutter_count > 0))


@pytest.mark.parametrize(
    "values,field",
    [
        (dict(pd=0.0), "pd"),
        (dict(pd=1.5), "pd"),
        (dict(pd=float("nan")), "pd"),
        (dict(clutter_rate=-1.0), "clutter_rate"),
        (dict(clutter_rate=float("inf")), "clutter_rate"),
        (dict(clutter_radius=0.0), "clutter_radius"),
    ],
)
def test_sensor_rules_name_the_field(values, field):
    with pytest.raises(ValidationError) as e:
        validate_sensor(as_sensor(**values))
    assert e.value.field == field and "\n" not in str(e.value)


def test_sensor_accepts_its_domain():
    validate_sensor(as_sensor(pd=1.0, clutter_rate=0.0))
    validate_sensor(as_sensor(pd=jnp.array([0.5, 1.0]), clutter_rate=jnp.array([0.0, 5.0])))
    with pytest.raises(TypeError):
        as_sensor(pfa=0.1)
    with pytest.raises(ValidationError):
        validate_sensor((1.0, 0.0, 500.0))
    assert isinstance(as_sensor(), Sensor)


@pytest.mark.parametrize(
    "rate,cap", [(1.0, 10), (5.0, 20), (50.0, 30), (50.0, 80), (0.1, 0), (3.0, 0)]
)
def test_poisson_tail_is_scipys(rate, cap):
    """``P(N > cap)`` against SciPy's survival function (relative 1e-10)."""
    from scipy.stats import poisson

    from igtrack_jax.clutter import poisson_tail

    assert poisson_tail(rate, cap) == pytest.approx(poisson.sf(cap, rate), rel=1e-10)


def test_clutter_cap_is_the_fewest_slots_within_the_tail():
    from scipy.stats import poisson

    from igtrack_jax.clutter import DEFAULT_MAX_CLUTTER, clutter_cap

    assert clutter_cap(0.0) == 0 and clutter_cap(1.0) == 10
    assert clutter_cap(5.0) == DEFAULT_MAX_CLUTTER
    for rate in (0.3, 1.0, 2.5, 5.0, 12.0):
        c = clutter_cap(rate, tail=1e-6)
        assert poisson.sf(c, rate) <= 1e-6 < poisson.sf(c - 1, rate) if c else True
    with pytest.raises(ValidationError) as err:
        clutter_cap(-1.0)
    assert err.value.field == "clutter_rate"
    with pytest.raises(ValidationError) as err:
        clutter_cap(1.0, tail=0.0)
    assert err.value.field == "tail"
