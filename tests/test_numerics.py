"""Property tests: the planning kernels are finite everywhere they are used.

For ground offsets from exactly 0 m (directly overhead, where the bearing is
undefined) up to 20 km, every action in the box (a in [-5, 5] m/s^2,
phi in [-pi/4, pi/4] rad) and all four groups:
ig_objective, kf_objective, their gradients w.r.t. the actions, fisher_information,
predicted_cov and cmkf_update return finite values (the criterion is
``np.isfinite``: no tolerance involved). All functions are jitted once at module
level, with the group's Params as a traced argument, so the examples share one
compilation per function.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from helpers import finite
from igtrack_jax import information, kalman, objectives, radar
from igtrack_jax.params import default_P0
from igtrack_jax.scenarios import GROUPS, group_params

H_MAX = 6
SETTINGS = settings(max_examples=50, deadline=None, derandomize=True)
PARAMS = {g: group_params(g) for g in sorted(GROUPS)}

# --------------------------------------------------------------- jitted kernels
ig = jax.jit(objectives.ig_objective)
kf = jax.jit(objectives.kf_objective)
ig_grad = jax.jit(jax.grad(objectives.ig_objective))
kf_grad = jax.jit(jax.grad(objectives.kf_objective))
fim = jax.jit(information.fisher_information)
fim_jac = jax.jit(jax.jacfwd(information.fisher_information))
pred_cov = jax.jit(kalman.predicted_cov)
pred_cov_jac = jax.jit(jax.jacfwd(kalman.predicted_cov))
cmkf = jax.jit(kalman.cmkf_update)

# --------------------------------------------------------------- strategies
groups = st.sampled_from(sorted(GROUPS))
distances = st.floats(min_value=0.0, max_value=2e4, allow_nan=False)
angles = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
accel = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
bank = st.floats(min_value=-math.pi / 4, max_value=math.pi / 4, allow_nan=False)
action_seqs = st.lists(st.tuples(accel, bank), min_size=H_MAX, max_size=H_MAX)
horizons = st.integers(min_value=1, max_value=H_MAX)

ZERO_ACTIONS = [(0.0, 0.0)] * H_MAX
CORNER_ACTIONS = [(5.0, math.pi / 4), (-5.0, -math.pi / 4)] * (H_MAX // 2)


def _offset(dist, ang):
    """Ground offset [m] of length ``dist`` at angle ``ang``; exactly 0 for dist = 0."""
    return np.array([dist * math.cos(ang), dist * math.sin(ang)])


def _problem(dist, ang, actions):
    """A planning problem whose first predicted offset d_1 is the drawn offset.

    UAV at the origin heading east at 30 m/s; the target mean moves with the UAV's
    velocity (30, 0), so with zero actions every d_i equals d (exactly 0 overhead:
    both positions advance by the same 15 m per step).
    """
    uav = np.array([0.0, 0.0, 30.0, 0.0])
    mean = np.concatenate([_offset(dist, ang), [30.0, 0.0]])
    return np.asarray(actions, dtype=float), mean, default_P0(), uav


@SETTINGS
@given(group=groups, dist=distances, ang=angles, actions=action_seqs, horizon=horizons)
@example(group="I", dist=0.0, ang=0.0, actions=ZERO_ACTIONS, horizon=H_MAX)
@example(group="II", dist=0.0, ang=1.0, actions=ZERO_ACTIONS, horizon=3)
@example(group="III", dist=0.0, ang=0.0, actions=CORNER_ACTIONS, horizon=H_MAX)
@example(group="IV", dist=0.0, ang=0.0, actions=ZERO_ACTIONS, horizon=1)
@example(group="IV", dist=2e4, ang=-math.pi, actions=CORNER_ACTIONS, horizon=H_MAX)
def test_objectives_and_gradients_finite(group, dist, ang, actions, horizon):
    """ig/kf values and their action gradients are finite (and the values positive
    for the IG sum of determinants >= 0, the KF sum of traces > 0)."""
    params = PARAMS[group]
    a, m, c, u = _problem(dist, ang, actions)
    h = jnp.asarray(horizon)
    J_ig, J_kf = ig(a, m, c, u, h, params), kf(a, m, c, u, h, params)
    g_ig, g_kf = ig_grad(a, m, c, u, h, params), kf_grad(a, m, c, u, h, params)
    assert finite(J_ig, J_kf, g_ig, g_kf), (J_ig, J_kf, g_ig, g_kf)
    assert float(J_ig) >= 0.0 and float(J_kf) > 0.0


@SETTINGS
@given(group=groups, dist=distances, ang=angles)
@example(group="I", dist=0.0, ang=0.0)
@example(group="II", dist=0.0, ang=2.0)
@example(group="IV", dist=1e-7, ang=0.5)  # inside kalman.DIRECTION_GUARD_M
@example(group="III", dist=2e4, ang=math.pi)
def test_fisher_information_and_predicted_cov_finite(group, dist, ang):
    """F(d), its Jacobian, R(d) and its Jacobian are finite; F is symmetric PSD and
    R symmetric positive definite (eigenvalues > 0; eigvalsh of a 2x2 is exact to
    rounding, R's smallest eigenvalue is >= ~sigma_phi^2 eps^2 ~ 2.5e-4 m^2)."""
    params = PARAMS[group]
    d = jnp.asarray(_offset(dist, ang))
    F, dF, R, dR = fim(d, params), fim_jac(d, params), pred_cov(d, params), pred_cov_jac(d, params)
    assert finite(F, dF, R, dR)
    F, R = np.asarray(F), np.asarray(R)
    assert np.array_equal(F, F.T) and np.array_equal(R, R.T)
    assert np.linalg.eigvalsh(F).min() >= -1e-12 * max(np.abs(F).max(), 1e-300)
    assert np.linalg.eigvalsh(R).min() > 0.0


@SETTINGS
@given(
    group=groups,
    dist=distances,
    ang=angles,
    range_factor=st.floats(min_value=0.5, max_value=1.5, allow_nan=False),
    bearing_noise=st.floats(min_value=-0.1, max_value=0.1, allow_nan=False),
)
@example(group="I", dist=0.0, ang=0.0, range_factor=1.0, bearing_noise=0.0)
@example(group="II", dist=0.0, ang=0.0, range_factor=0.5, bearing_noise=0.0)
@example(group="IV", dist=0.5, ang=0.3, range_factor=0.9, bearing_noise=0.05)
@example(group="III", dist=2e4, ang=-1.0, range_factor=1.5, bearing_noise=-0.1)
def test_cmkf_update_finite(group, dist, ang, range_factor, bearing_noise):
    """cmkf_update on a measurement of the offset (range scaled by 0.5-1.5, so the
    floored region r_m < h is covered; bearing perturbed) returns a finite mean and a
    finite symmetric covariance with positive eigenvalues."""
    params = PARAMS[group]
    uav = jnp.array([3.0, -4.0])
    tgt = uav + jnp.asarray(_offset(dist, ang))
    r, b = radar.measure_clean(tgt, uav, params)
    meas = jnp.stack([r * range_factor, radar.wrap_angle(b + bearing_noise)])
    prior = jnp.concatenate([tgt + jnp.array([5.0, -5.0]), jnp.array([15.0, 0.0])])
    mean, cov = cmkf(prior, default_P0(), meas, uav, params)
    assert finite(mean, cov)
    cov = np.asarray(cov)
    assert np.array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0.0
