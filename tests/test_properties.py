"""Property tests (hypothesis) of the planner and the closed loop over random valid inputs.

Random valid ``Params`` (every rule of ``params.validate_params`` holds; sigmas,
altitude, bounds and noise drawn log-uniformly over wide ranges) and random
geometries: the target directly overhead (ground offset exactly 0) up to 20 km
away, moving up to three times faster than the fastest UAV, the UAV at either
speed bound or between, any heading; belief covariances from 1e-4 to 1e6 times
``diag(1, 1, 0.25, 0.25)``.

Properties (criteria exact unless a tolerance is stated):
* planner (``decide_jit``, both objectives, H_max = 3): value and actions finite,
  actions inside the box ``|a| <= accel_max``, ``|phi| <= bank_max`` (to 1e-12
  relative: the projection is a clip), and the gradient of the planning loss with
  respect to the actions finite;
* (the sigma_r range is capped at ``0.1 / altitude``: with a range noise as large as
  the altitude, the converted covariance R loses its rank to rounding and the
  posterior turns indefinite, a known failure kept as a strict xfail below)
* closed loop (``simulate_batch_jit``, 2 trials x 3 steps, H_max = 3): no
  non-finite number in any Trajectory field (``finite.first_nonfinite``), actions
  inside the box, UAV speed inside ``[v_min, v_max]`` (to 1e-9 relative), every
  posterior covariance symmetric (to 1e-12 of its largest entry) and positive
  semi-definite to rounding (its smallest eigenvalue at least -1e-9 of its largest
  entry; near-singular posteriors occur when the target starts below the UAV).

Each compiled function is compiled once per objective: the varying values are
traced arrays of fixed shape (``Config`` fixed, ``Params`` and ``Scenario`` as
arguments). ``max_examples`` is small (20) and the examples are derandomised so
that the suite costs the same every time.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from helpers import finite
from igtrack_jax import objectives
from igtrack_jax.finite import first_nonfinite
from igtrack_jax.params import Config, Params, Scenario, validate_params, validate_scenario
from igtrack_jax.planner import decide_jit
from igtrack_jax.simulate import simulate_batch_jit, trial_keys

H = 3
SETTINGS = settings(max_examples=20, deadline=None, derandomize=True)
PLAN_CONFIGS = {o: Config(objective=o, max_horizon=H) for o in ("ig", "kf")}
LOOP_CONFIGS = {o: Config(objective=o, max_horizon=H, trials=2, steps=3) for o in ("ig", "kf")}
LOSS_GRADS = {o: jax.jit(jax.grad(objectives.planning_loss(o), has_aux=True)) for o in ("ig", "kf")}


def log_uniform(lo, hi):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


@st.composite
def valid_params(draw):
    v_min = draw(st.floats(5.0, 40.0))
    altitude = draw(log_uniform(1.0, 5000.0))
    p = Params(
        dt=draw(log_uniform(0.05, 2.0)),
        altitude=altitude,
        g=9.81,
        # range std overhead sigma_r h^2 at most 20% of h: beyond, see the xfail below
        sigma_r=draw(log_uniform(1e-8, min(1e-2, 0.1 / altitude))),
        sigma_phi=draw(log_uniform(1e-5, 0.5)),
        v_min=v_min,
        v_max=v_min + draw(log_uniform(0.5, 40.0)),
        accel_max=draw(log_uniform(0.1, 20.0)),
        bank_max=draw(st.floats(0.02, 1.5)),
        q_filter=draw(st.one_of(st.just(0.0), log_uniform(1e-4, 100.0))),
        q_truth=draw(st.one_of(st.just(0.0), log_uniform(1e-4, 10.0))),
        eps=draw(log_uniform(1e-2, 10.0)),
    )
    p = Params(*(jnp.asarray(x, dtype=jnp.float64) for x in p))
    validate_params(p)
    return p


@st.composite
def geometries(draw, params):
    """(uav (4,), target (4,), cov (4, 4)) as float64 arrays."""
    dist = draw(st.one_of(st.just(0.0), st.floats(0.0, 2e4), st.just(2e4)))
    ang = draw(st.floats(-math.pi, math.pi))
    where = draw(st.sampled_from(["min", "max", "between"]))
    v_min, v_max = float(params.v_min), float(params.v_max)
    v = {"min": v_min, "max": v_max, "between": 0.5 * (v_min + v_max)}[where]
    heading = draw(st.floats(-math.pi, math.pi))
    uav = np.array([draw(st.floats(-1e3, 1e3)), draw(st.floats(-1e3, 1e3)), v, heading])
    speed = draw(st.floats(0.0, 3.0 * v_max))  # up to 3x faster than the UAV
    course = draw(st.floats(-math.pi, math.pi))
    target = np.array(
        [
            uav[0] + dist * math.cos(ang),
            uav[1] + dist * math.sin(ang),
            speed * math.cos(course),
            speed * math.sin(course),
        ]
    )
    scale = draw(log_uniform(1e-4, 1e6))
    cov = scale * np.diag([1.0, 1.0, 0.25, 0.25])
    return jnp.asarray(uav), jnp.asarray(target), jnp.asarray(cov)


@st.composite
def problems(draw):
    params = draw(valid_params())
    return (draw(st.sampled_from(["ig", "kf"])), params) + draw(geometries(params))


def _in_box(actions, params) -> bool:
    a = np.asarray(actions)
    am, bm = float(params.accel_max), float(params.bank_max)
    return bool(
        np.all(np.abs(a[..., 0]) <= am * (1 + 1e-12))
        and np.all(np.abs(a[..., 1]) <= bm * (1 + 1e-12))
    )


_P = Params(*(jnp.asarray(float(x)) for x in Params()))
#: hand-picked corners: directly overhead at the lower speed bound; 20 km away, a target
#: three times faster than the UAV at its upper bound; the tightest and loosest sigmas.
CORNERS = [
    (
        "ig",
        _P._replace(sigma_r=jnp.asarray(1e-8), altitude=jnp.asarray(1.0)),
        jnp.array([0.0, 0.0, 25.0, 0.0]),
        jnp.array([0.0, 0.0, 0.0, 0.0]),
        1e-4 * jnp.eye(4),
    ),
    (
        "kf",
        _P._replace(
            sigma_r=jnp.asarray(1e-2), sigma_phi=jnp.asarray(0.5), altitude=jnp.asarray(5000.0)
        ),
        jnp.array([0.0, 0.0, 35.0, 1.0]),
        jnp.array([2e4, 0.0, -105.0, 0.0]),
        1e6 * jnp.eye(4),
    ),
    ("ig", _P, jnp.array([0.0, 0.0, 35.0, 0.0]), jnp.array([2e4, 0.0, 105.0, 0.0]), jnp.eye(4)),
]


@SETTINGS
@given(problem=problems(), horizon=st.integers(1, H))
@example(problem=CORNERS[0], horizon=H)
@example(problem=CORNERS[1], horizon=H)
@example(problem=CORNERS[2], horizon=2)
def test_planner_finite_and_inside_the_box(problem, horizon):
    objective, params, uav, mean, cov = problem
    config = PLAN_CONFIGS[objective]
    warm = jnp.zeros((H, 2))
    h = jnp.asarray(horizon)
    res = decide_jit(mean, cov, uav, warm, h, params, config)
    assert finite(res.actions, res.value), (res.actions, res.value)
    assert _in_box(res.actions, params), res.actions
    assert float(res.value) >= 0.0
    grad, _ = LOSS_GRADS[objective](res.actions, mean, cov, uav, h, params)
    assert finite(grad), grad
    grad0, _ = LOSS_GRADS[objective](warm, mean, cov, uav, h, params)  # at the box centre
    assert finite(grad0), grad0


@st.composite
def loops(draw):
    params = draw(valid_params())
    uav, target, cov = draw(geometries(params))
    motion = draw(st.sampled_from([0, 1, 2]))  # rectilinear, circular, random-turn
    radius = draw(log_uniform(10.0, 2e4))
    speed = float(np.hypot(target[2], target[3]))
    scenario = Scenario(
        uav0=uav,
        target0=target,
        motion=jnp.asarray(motion, jnp.int32),
        center=target[:2] + jnp.array([radius, 0.0]),
        omega=jnp.asarray(speed / radius * draw(st.sampled_from([1.0, -1.0]))),
        P0=cov,
    )
    validate_scenario(scenario)
    return draw(st.sampled_from(["ig", "kf"])), params, scenario, draw(st.integers(0, 2**31))


@SETTINGS
@given(loop=loops())
@example(
    loop=(
        CORNERS[0][0],
        CORNERS[0][1],
        Scenario(
            CORNERS[0][2],
            CORNERS[0][3],
            jnp.asarray(0.0),
            jnp.zeros(2),
            jnp.asarray(0.0),
            CORNERS[0][4],
        ),
        0,
    )
)
@example(
    loop=(
        CORNERS[1][0],
        CORNERS[1][1],
        Scenario(
            CORNERS[1][2],
            CORNERS[1][3],
            jnp.asarray(1.0),
            jnp.array([2e4, 100.0]),
            jnp.asarray(1.05),
            CORNERS[1][4],
        ),
        1,
    )
)
def test_closed_loop_finite_and_consistent(loop):
    objective, params, scenario, seed = loop
    config = LOOP_CONFIGS[objective]
    traj = simulate_batch_jit(
        trial_keys(seed, config.trials), scenario, params, jnp.asarray(H), config=config
    )
    traj = jax.tree.map(np.asarray, traj)
    assert first_nonfinite(traj) is None, first_nonfinite(traj)
    assert _in_box(traj.actions, params)
    v = traj.uav[..., 2]
    assert np.all(v >= float(params.v_min) * (1 - 1e-9)) and np.all(
        v <= float(params.v_max) * (1 + 1e-9)
    )
    P = traj.estimate_cov
    scale = np.max(np.abs(P), axis=(-1, -2), keepdims=True)
    assert np.all(np.abs(P - np.swapaxes(P, -1, -2)) <= 1e-12 * scale)
    # positive semi-definite to rounding: no eigenvalue below -1e-9 of the largest entry
    # (a near-singular posterior, eigenvalues ~1e-11 of ~1 when the target starts below
    # the UAV with no process noise, passes or fails a Cholesky factorisation by rounding)
    assert np.all(np.linalg.eigvalsh(P).min(axis=-1) >= -1e-9 * scale[..., 0, 0])


@pytest.mark.xfail(
    strict=True,
    raises=np.linalg.LinAlgError,
    reason=(
        "known bug found by the property test: with a range noise std as large as the "
        "altitude (sigma_r h = 1) and the target below the UAV, measured slant ranges fall "
        "below h, the ground range is floored to eps and R = J C J^T, built entry by entry, "
        "has a cross-range variance (~1e-6 m^2) below the rounding of its range term "
        "(~7e12 m^2): R's smallest eigenvalue is 0 and the Joseph-form posterior turns "
        "indefinite (smallest eigenvalue -1.5e-5 at seed 1; whether a given seed shows it "
        "depends on rounding: with the fixed-order filter products seed 0 stays positive "
        "definite, before them it did not)"
    ),
)
def test_known_bug_posterior_indefinite_when_range_noise_equals_altitude():
    params = Params(
        *(
            jnp.asarray(float(x))
            for x in Params(
                dt=1.0,
                altitude=3000.0,
                sigma_r=3.4e-4,
                sigma_phi=9e-4,
                v_min=5.0,
                v_max=6.0,
                accel_max=1.0,
                bank_max=1.0,
                q_filter=0.0,
                q_truth=0.0,
                eps=1.0,
            )
        )
    )
    scenario = Scenario(
        jnp.array([0.0, 0.0, 5.0, 0.0]),
        jnp.zeros(4),
        jnp.asarray(0.0),
        jnp.array([20.0, 0.0]),
        jnp.asarray(0.0),
        jnp.diag(jnp.array([1.0, 1.0, 0.25, 0.25])),
    )
    config = LOOP_CONFIGS["ig"]
    traj = simulate_batch_jit(
        trial_keys(1, config.trials), scenario, params, jnp.asarray(H), config=config
    )
    assert first_nonfinite(jax.tree.map(np.asarray, traj)) is None  # finite, but:
    np.linalg.cholesky(np.asarray(traj.estimate_cov))
