"""The batched closed loop (docs/theory.md): batch == loop, determinism, no retracing,
acceptance runs of group I with both objectives, and the horizon grid.

Sizes are tiny (2-3 trials, 4-5 steps, 8 optimiser iterations) except the acceptance
runs: 16 trials x 60 steps of group I with the default planner settings.

Equality tolerance (batch vs loop, grid vs separate runs): per field,
``|got - want| <= 1e-9 |want| + 1e-9 max|want|`` (float64; the compiled programs
differ only in batching, so the differences are rounding, measured up to 8e-13).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.scenarios import group_params, group_scenario, stack
from igtrack_jax.simulate import (
    Trajectory,
    simulate_batch_jit,
    simulate_grid_jit,
    simulate_trial,
    trial_keys,
)

TOL = 1e-9  # see the module docstring
TINY = Config(objective="ig", max_horizon=3, trials=3, steps=5, planner=PlannerConfig(iterations=8))

trial_jit = jax.jit(simulate_trial, static_argnames=("config",))


def assert_traj_close(got: Trajectory, want: Trajectory, tol: float = TOL):
    for name in Trajectory._fields:
        g, w = np.asarray(getattr(got, name)), np.asarray(getattr(want, name))
        assert g.shape == w.shape, name
        scale = np.max(np.abs(w)) if w.size else 0.0
        np.testing.assert_allclose(g, w, rtol=tol, atol=tol * scale, err_msg=name)


@pytest.fixture(scope="module")
def tiny_run():
    """Group II (noisy radar: the planner matters), seed 0, TINY config."""
    scenario, params = group_scenario("II"), group_params("II")
    keys = trial_keys(0, TINY.trials)
    traj = simulate_batch_jit(keys, scenario, params, jnp.asarray(3), config=TINY)
    return scenario, params, keys, jax.block_until_ready(traj)


def test_batch_equals_loop(tiny_run):
    """simulate_batch_jit == a Python loop of jitted simulate_trial over the same keys (all fields)."""
    scenario, params, keys, traj = tiny_run
    assert traj.truth.shape == (TINY.trials, TINY.steps, 4)
    assert traj.estimate_cov.shape == (TINY.trials, TINY.steps, 4, 4)
    assert traj.error.shape == (TINY.trials, TINY.steps)
    loop = [
        trial_jit(keys[n], scenario, params, jnp.asarray(3), config=TINY)
        for n in range(TINY.trials)
    ]
    assert_traj_close(traj, stack(loop))


def test_seed_determinism_and_no_retrace(tiny_run):
    """Same seed: bit-identical arrays; another seed: different truth, measurements,
    estimates and errors; neither call retraces simulate_batch_jit (cache size unchanged)."""
    scenario, params, keys, traj = tiny_run
    size = simulate_batch_jit._cache_size()
    again = simulate_batch_jit(
        trial_keys(0, TINY.trials), scenario, params, jnp.asarray(3), config=TINY
    )
    other = simulate_batch_jit(
        trial_keys(1, TINY.trials), scenario, params, jnp.asarray(3), config=TINY
    )
    assert simulate_batch_jit._cache_size() == size
    for name in Trajectory._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(again, name)), np.asarray(getattr(traj, name)), err_msg=name
        )
    for name in ("truth", "measurements", "estimate", "error"):
        a, b = np.asarray(getattr(other, name)), np.asarray(getattr(traj, name))
        assert not np.allclose(a, b), name
    # the trials of one batch differ from each other too (independent keys)
    assert not np.allclose(traj.measurements[0], traj.measurements[1])


@pytest.mark.slow
def test_grid_over_horizons_equals_separate_runs():
    """simulate_grid_jit over horizons 1, 2, 3 with max_horizon 3 == simulate_batch_jit with
    max_horizon = each horizon and the same keys (the mask hides the extra rows)."""
    config = TINY.replace(trials=2, steps=4)
    scenario, params = group_scenario("III"), group_params("III")
    keys = trial_keys(3, config.trials)
    hs = [1, 2, 3]
    grid = simulate_grid_jit(
        keys, stack([scenario] * 3), stack([params] * 3), jnp.asarray(hs), config=config
    )
    assert grid.actions.shape == (3, config.trials, config.steps, 2)
    for g, h in enumerate(hs):
        sep = simulate_batch_jit(
            keys, scenario, params, jnp.asarray(h), config=config.replace(max_horizon=h)
        )
        assert_traj_close(jax.tree.map(lambda x: x[g], grid), sep)
    # the horizons do differ (H = 1 returns the warm start: a straight, unaccelerated path)
    assert np.all(np.asarray(grid.actions[0]) == 0.0)
    assert not np.allclose(grid.actions[2], 0.0)


# ------------------------------------------------------------ acceptance runs

ACCEPT = Config(trials=16, steps=60)  # default planner settings, max_horizon 6


@pytest.fixture(scope="module", params=["ig", "kf"])
def group_one(request):
    config = ACCEPT.replace(objective=request.param)
    params = group_params("I")
    traj = simulate_batch_jit(
        trial_keys(0, config.trials),
        group_scenario("I"),
        params,
        jnp.asarray(config.max_horizon),
        config=config,
    )
    return request.param, params, jax.tree.map(np.asarray, traj)


def test_group_one_tracks_within_10m(group_one):
    """Group I, 16 trials x 60 steps: mean tracking error below 10 m, every applied
    action inside the box (slack 1e-12 relative), speeds inside [v_min, v_max]."""
    obj, params, traj = group_one
    err = float(np.mean(traj.error))
    print(
        f"\n[closed loop] group I {obj}: mean tracking error {err:.3f} m, "
        f"final-step RMSE {np.sqrt(np.mean(traj.error[:, -1] ** 2)):.3f} m"
    )
    assert np.all(np.isfinite(traj.error))
    assert err < 10.0
    a, phi = traj.actions[..., 0], traj.actions[..., 1]
    assert np.all(np.abs(a) <= float(params.accel_max) * (1 + 1e-12))
    assert np.all(np.abs(phi) <= float(params.bank_max) * (1 + 1e-12))
    v = traj.uav[..., 2]
    assert np.all((v >= float(params.v_min)) & (v <= float(params.v_max)))
    assert np.all(np.isfinite(traj.plan_value)) and np.all(traj.plan_value > 0)


@pytest.mark.slow
def test_masked_horizon_is_bit_identical_over_a_long_run(group_one):
    """The acceptance run (max_horizon 6, 16 x 60) repeated inside a grid compiled with
    max_horizon 9 and a traced horizon of 6: bit-identical (tolerance 0). Sixty closed-loop
    steps amplify any rounding difference (e.g. a size-dependent linear solve in the
    Newton polish) into visibly different paths, so this guards the one-compile sweep."""
    obj, params, _ = group_one
    # bit-identity holds for a float64 search; the default float32 search rounds
    # differently at another static size (docs/architecture.md)
    config = ACCEPT.replace(objective=obj, planner=PlannerConfig(dtype="float64"))
    traj = jax.tree.map(
        np.asarray,
        simulate_batch_jit(
            trial_keys(0, config.trials), group_scenario("I"), params, jnp.asarray(6), config=config
        ),
    )
    config = config.replace(max_horizon=9)
    grid = simulate_grid_jit(
        trial_keys(0, config.trials),
        stack([group_scenario("I")]),
        stack([params]),
        jnp.asarray([6]),
        config=config,
    )
    for name in ("truth", "estimate", "uav", "actions", "error", "plan_value"):
        np.testing.assert_array_equal(
            np.asarray(getattr(grid, name))[0], getattr(traj, name), err_msg=name
        )
