"""Target motions (the registry, the built-ins, a user's motion in the closed loop), the
closed loop's policy argument and the declared step record.

Tolerances: the coordinated turn against a 20,000-substep integration of the rotating
velocity, 1e-6 m (the integration's own error is about 1e-7 m); its rate derivative
against central differences (step 1e-6 rad/s), 1e-6 relative; the selection of a
built-in by ``truth_step`` and the replay of recorded actions, 0 (the same arithmetic).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import igtrack_jax as ig
from igtrack_jax import dynamics, motions
from igtrack_jax.app import exe_cache
from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.simulate import PolicyInput, Decision, simulate_trial, trial_keys
from igtrack_jax.trajectory import STEP_FIELDS, Trajectory, floats_per_step

SMALL = Config(max_horizon=3, trials=3, steps=6, planner=PlannerConfig(iterations=6))


def _integrated_turn(x, rate, dt, substeps=20_000):
    """Reference: integrate p' = v, v' = rate * J v with the exact velocity rotation
    per substep and the midpoint velocity for the position (second order)."""
    p, v = np.array(x[:2], float), np.array(x[2:], float)
    h = dt / substeps
    c, s = np.cos(rate * h), np.sin(rate * h)
    R = np.array([[c, -s], [s, c]])
    for _ in range(substeps):
        v_next = R @ v
        p = p + 0.5 * h * (v + v_next)
        v = v_next
    return np.concatenate([p, v])


@pytest.mark.parametrize("rate", [0.3, -0.12, 1e-3])
def test_coordinated_turn_matches_integration(rate):
    x = np.array([10.0, -4.0, 15.0, 3.0])
    got = np.asarray(motions.coordinated_turn(jnp.asarray(x), jnp.asarray(rate), 0.5))
    np.testing.assert_allclose(got, _integrated_turn(x, rate, 0.5), rtol=0, atol=1e-6)
    assert np.hypot(*got[2:]) == pytest.approx(np.hypot(*x[2:]), rel=1e-14)


def test_coordinated_turn_straight_limit_and_gradient():
    """At rate 0 the step is the straight line, and d x'/d rate is finite there and
    agrees with central differences (and with the small-rate branch's limit)."""
    x = jnp.array([1.0, 2.0, 15.0, -5.0])
    np.testing.assert_array_equal(
        np.asarray(motions.coordinated_turn(x, jnp.asarray(0.0), 0.5)),
        np.asarray(dynamics.transition_matrix(0.5) @ x),
    )
    jac = np.asarray(jax.jacfwd(lambda w: motions.coordinated_turn(x, w, 0.5))(0.0))
    assert np.all(np.isfinite(jac))
    h = 1e-6
    fd = (
        np.asarray(motions.coordinated_turn(x, jnp.asarray(h), 0.5))
        - np.asarray(motions.coordinated_turn(x, jnp.asarray(-h), 0.5))
    ) / (2 * h)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-9)
    # the analytic derivative at 0: dp/dw = T^2/2 J v, dv/dw = T J v
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    v = np.asarray(x[2:])
    np.testing.assert_allclose(jac, np.concatenate([0.125 * J @ v, 0.5 * J @ v]), atol=1e-12)


def test_random_turn_switch_rate_and_bounds():
    """Over 20,000 independent steps the share of manoeuvres is 1 - exp(-T/tau) within
    five binomial standard errors; the rates lie in [-w_max, w_max]; the speed stays."""
    params = ig.group_params("I", turn_rate_max=0.25, turn_interval=4.0)
    sc = ig.group_scenario("I", motion="random-turn")
    keys = jax.random.split(jax.random.key(3), 20_000)
    x = sc.target0
    latent = jnp.zeros(motions.LATENT_SIZE).at[0].set(0.05)
    nx, nl = jax.vmap(lambda k: motions.random_turn_step(k, x, latent, sc, params))(keys)
    switched = np.asarray(nl[:, 0]) != 0.05
    p = 1 - np.exp(-0.5 / 4.0)
    se = np.sqrt(p * (1 - p) / switched.size)
    assert abs(switched.mean() - p) < 5 * se
    assert np.all(np.abs(np.asarray(nl[:, 0])) <= 0.25)
    np.testing.assert_allclose(np.hypot(nx[:, 2], nx[:, 3]), 15.0, rtol=1e-13)


@pytest.mark.parametrize("name", ["rectilinear", "circular", "random-turn"])
def test_truth_step_selects_the_scenario_motion(name):
    """``truth_step`` returns exactly the named motion's step (tolerance 0)."""
    sc = ig.group_scenario("III", motion=name)
    params = ig.group_params("III")
    key = jax.random.key(5)
    x, latent = sc.target0, jnp.array([0.1, 0.0])
    want = ig.get_motion(name).step(key, x, latent, sc, params)
    got = motions.truth_step(key, x, latent, sc, params)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_unknown_motion_index_is_nan_and_rejected():
    sc = ig.group_scenario("I")._replace(motion=jnp.asarray(999, jnp.int32))
    x, _ = motions.truth_step(jax.random.key(0), sc.target0, jnp.zeros(2), sc, ig.group_params("I"))
    assert np.all(np.isnan(np.asarray(x)))
    with pytest.raises(ig.ValidationError, match="^motion: no registered motion has index 999"):
        ig.validate_scenario(sc)
    with pytest.raises(ig.ValidationError, match="^motion: unknown motion 'nope'"):
        ig.group_scenario("I", motion="nope")
    with pytest.raises(ig.ValidationError, match="^motion: must be a motion index"):
        ig.validate_scenario(ig.group_scenario("I")._replace(motion=jnp.asarray(0.5)))


def test_user_motion_runs_in_the_closed_loop():
    """A motion registered from Python runs through ``ig.run`` with no other edit; its
    truth follows the registered step; programs with it are stored across processes under
    a key that covers its code."""
    from igtrack_jax import engine

    def drift(key, x, scenario, params):
        return x + params.dt * jnp.array([x[2], x[3], 0.0, 0.5])  # +0.5 m/s^2 along y

    name = "test-drift"
    try:
        ig.register_motion(name, drift, description="constant acceleration along y")
        sc = ig.group_scenario("I", motion=name)
        out = ig.run(sc, ig.group_params("I"), SMALL, seed=2)
        vy = out.trajectory.truth[:, :, 3]
        np.testing.assert_allclose(
            vy, np.broadcast_to(0.25 * np.arange(SMALL.steps), vy.shape), atol=1e-12
        )
        args = (trial_keys(0, 2), sc, ig.group_params("I"), jnp.asarray(3))
        key = exe_cache.stable_key(engine.simulate_batch_jit, args, SMALL)
        assert key is not None  # stored, keyed by the motion's code
        with pytest.raises(ig.ValidationError, match="already registered"):
            ig.register_motion(name, drift)
    finally:
        motions.MOTIONS.unregister(name)


def test_policy_argument_user_and_fixed():
    """A user policy (constant hard-left bank) and the fixed-actions policy run through the
    one closed loop; replaying the planner's actions reproduces its record bit for bit."""
    sc, params = ig.group_scenario("II"), ig.group_params("II")
    key = trial_keys(0, 1)[0]
    run = jax.jit(simulate_trial, static_argnames=("config", "policy"))

    def left(inp: PolicyInput) -> Decision:
        return Decision(
            jnp.zeros_like(inp.warm).at[:, 1].set(inp.params.bank_max),
            jnp.zeros((), inp.mean.dtype),
        )

    traj = run(key, sc, params, 3, config=SMALL, policy=left)
    np.testing.assert_array_equal(np.asarray(traj.actions[:, 1]), float(params.bank_max))
    planned = run(key, sc, params, 3, config=SMALL)
    replayed = simulate_trial(key, sc, params, 3, SMALL, policy=ig.fixed_actions(planned.actions))
    for name in Trajectory._fields:
        if name != "plan_value":
            np.testing.assert_array_equal(
                np.asarray(getattr(replayed, name)),
                np.asarray(getattr(planned, name)),
                err_msg=name,
            )


def test_step_record_is_declared_once():
    from igtrack_jax.app import formats

    assert Trajectory._fields == tuple(f.name for f in STEP_FIELDS)
    assert floats_per_step() == 34
    assert formats.RESULT_ARRAYS == Trajectory._fields
    schema = formats.result_schema("ig")
    assert schema["estimate_cov"]["units"][0] == ["m^2", "m^2", "m^2/s", "m^2/s"]
    assert schema["estimate_cov"]["units"][3] == ["m^2/s", "m^2/s", "m^2/s^2", "m^2/s^2"]
    assert schema["plan_value"]["units"] == "1/m^4"


def test_grid_motion_axis():
    grid = ig.make_grid(
        {"sigma_r": [1e-4, 2e-4]}, groups=["I"], motions=["rectilinear", "random-turn"]
    )
    assert grid.names == ("group", "motion", "sigma_r", "horizon")
    assert [c["motion"] for c in grid.coords] == ["rectilinear"] * 2 + ["random-turn"] * 2
    np.testing.assert_array_equal(grid.scenarios.motion, [0, 0, 2, 2])
    with pytest.raises(ig.ValidationError, match="^motions: unknown motion 'x'"):
        ig.make_grid(groups=["I"], motions=["x"])
