"""Multi-target planning objectives: one target with ``pd = 1`` is the single-target
criterion bit for bit; sums, worst cases and the detection scaling against independent
evaluations (the IG's ``pd^2`` factor, the KF criterion with ``R / pd`` written with 4x4
matrices); finite gradients; the registry.

Tolerances: ``K = 1``, 0 (the same arithmetic); the rest 1e-12 relative.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax.clutter import as_sensor
from igtrack_jax.dynamics import process_noise, transition_matrix
from igtrack_jax.errors import ValidationError
from igtrack_jax.kalman import covariance_update, predicted_cov, symmetrize
from igtrack_jax.mt_objectives import (
    MULTI_OBJECTIVES,
    get_multi_objective,
    multi_planning_loss,
)
from igtrack_jax.objectives import ig_objective, kf_objective, nominal_offsets
from igtrack_jax.scenarios import group_params

PARAMS = group_params("I")
UAV = jnp.array([0.0, 50.0, 30.0, 0.0])
MEANS = jnp.array([[0.0, 0.0, 15.0, 0.0], [20.0, 40.0, 15.0, -4.0], [-10.0, -40.0, 12.0, 4.0]])
COVS = jnp.stack([jnp.eye(4), 2.0 * jnp.eye(4), jnp.diag(jnp.array([3.0, 1.0, 0.5, 0.5]))])
ACTIONS = jnp.stack([jnp.linspace(-2.0, 3.0, 6), jnp.linspace(0.3, -0.5, 6)], axis=1)
H = jnp.asarray(6)


def _value(name, means, covs, sensor, actions=ACTIONS):
    return get_multi_objective(name).fn(actions, means, covs, UAV, H, PARAMS, sensor)


@pytest.mark.parametrize("name,single", [("ig", ig_objective), ("kf", kf_objective)])
def test_one_target_full_detection_is_the_single_target_criterion(name, single):
    one = as_sensor(pd=1.0)
    # traced inputs, as in the closed loop (constants would be folded in another order)
    got = jax.jit(lambda a, m, P, s: _value(name, m, P, s, a))(ACTIONS, MEANS[:1], COVS[:1], one)
    want = jax.jit(lambda a, m, P: single(a, m, P, UAV, H, PARAMS))(ACTIONS, MEANS[0], COVS[0])
    assert float(got) == float(want)
    for worst in ("ig-worst", "kf-worst"):
        if worst.startswith(name):
            assert float(_value(worst, MEANS[:1], COVS[:1], one)) == float(want)


def _kf_matrix(mean, cov, params, pd):
    """tr-sum criterion with the update of expected information (noise R / pd), 4x4 form."""
    d = nominal_offsets(ACTIONS, mean, UAV, params)
    A, Q = transition_matrix(params.dt), process_noise(params.q_filter, params.dt)
    P, total = cov, 0.0
    for i in range(d.shape[0]):
        P = covariance_update(symmetrize(A @ P @ A.T + Q), predicted_cov(d[i], params) / pd)
        total += float(jnp.trace(P))
    return total


def test_sums_worst_cases_and_detection_scaling():
    pd = 0.7
    sensor = as_sensor(pd=pd, clutter_rate=3.0)
    ig_t = [float(ig_objective(ACTIONS, MEANS[t], COVS[t], UAV, H, PARAMS)) for t in range(3)]
    kf_t = [_kf_matrix(MEANS[t], COVS[t], PARAMS, pd) for t in range(3)]
    assert float(_value("ig", MEANS, COVS, sensor)) == pytest.approx(pd**2 * sum(ig_t), rel=1e-12)
    assert float(_value("ig-worst", MEANS, COVS, sensor)) == pytest.approx(
        pd**2 * min(ig_t), rel=1e-12
    )
    assert float(_value("kf", MEANS, COVS, sensor)) == pytest.approx(sum(kf_t), rel=1e-12)
    assert float(_value("kf-worst", MEANS, COVS, sensor)) == pytest.approx(max(kf_t), rel=1e-12)
    # fewer detections: less expected information, larger predicted covariances
    full = as_sensor(pd=1.0)
    assert float(_value("kf", MEANS, COVS, sensor)) > float(_value("kf", MEANS, COVS, full))


@pytest.mark.parametrize("name", ["ig", "kf", "kf-worst", "ig-worst"])
def test_losses_and_gradients_are_finite(name):
    loss = multi_planning_loss(name)
    sensor = as_sensor(pd=0.9, clutter_rate=1.0)
    # the UAV straight above target 0: the bearing term's regularisation keeps it finite
    above = MEANS.at[0, :2].set(UAV[:2])
    for means in (MEANS, above):
        data = (means, COVS, UAV, sensor)
        (value, J), g = jax.value_and_grad(loss, has_aux=True)(ACTIONS, data, H, PARAMS)
        assert np.isfinite(float(value)) and float(J) > 0
        assert np.all(np.isfinite(np.asarray(g)))


def test_registry():
    assert set(MULTI_OBJECTIVES.names()) >= {"ig", "kf", "kf-worst", "ig-worst"}
    assert get_multi_objective("ig").maximize and not get_multi_objective("kf").maximize
    with pytest.raises(ValidationError) as e:
        get_multi_objective("pcrlb")
    assert e.value.field == "objective"
