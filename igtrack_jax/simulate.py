"""The closed loop of Algorithm 1 (docs/theory.md) as one ``lax.scan``, batched by ``vmap``.

Write one trial (:func:`simulate_trial`); ``vmap`` adds trials
(:func:`simulate_batch`), and ``vmap`` again over swept leaves (horizons,
params, scenarios) gives a whole study in one compiled call (:func:`simulate_grid`).
Pure functions have plain names; their jitted variants end in ``_jit``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from igtrack_jax.dynamics import truth_step, uav_step
from igtrack_jax.kalman import get_filter
from igtrack_jax.params import Config, Params, Scenario
from igtrack_jax.planner import decide, shift_plan
from igtrack_jax.radar import measure

Array = jnp.ndarray


class LoopState(NamedTuple):
    """The scan carry: UAV state (4,), truth (4,), prior mean (4,), prior cov (4, 4),
    warm start (H_max, 2)."""

    uav: Array
    truth: Array
    mean: Array
    cov: Array
    warm: Array


class Trajectory(NamedTuple):
    """Per-step records of one trial (leading axis K; more under ``vmap``).

    Index ``k`` holds step ``k`` of docs/theory.md: ``uav[k]`` is the state
    the radar measured from, ``actions[k]`` the action applied there.

    Attributes:
      truth: (K, 4); estimate: posterior mean (K, 4); estimate_cov: (K, 4, 4);
      uav: (K, 4); actions: (K, 2); measurements: ``(r_m, b_m)`` (K, 2);
      error: ``|mu_k[:2] - truth_k[:2]|`` [m] (K,); plan_value: ``J`` (K,).
    """

    truth: Array
    estimate: Array
    estimate_cov: Array
    uav: Array
    actions: Array
    measurements: Array
    error: Array
    plan_value: Array


def initial_state(key: Array, scenario: Scenario, config: Config) -> LoopState:
    """Initial carry; the prior mean is drawn from ``N(target0, P0)`` (docs/theory.md)."""
    dtype = scenario.target0.dtype
    L = jnp.linalg.cholesky(scenario.P0)
    mean0 = scenario.target0 + L @ jax.random.normal(key, (4,), dtype)
    return LoopState(
        uav=scenario.uav0,
        truth=scenario.target0,
        mean=mean0,
        cov=scenario.P0,
        warm=jnp.zeros((config.max_horizon, 2), dtype),
    )


def simulate_trial(
    key: Array, scenario: Scenario, params: Params, horizon: Array, config: Config,
    record=None, differentiable: bool = False,
) -> Trajectory:
    """One Monte Carlo trial of ``config.steps`` steps (docs/theory.md).

    Args:
      key: PRNG key of the trial.
      scenario: the group's initial conditions and truth motion (traced).
      params: the group's model parameters (traced).
      horizon: active planning horizon, integer ``1..config.max_horizon`` (traced).
      config: static settings.
      record: optional ``Trajectory -> pytree`` applied to each step's record before
        the scan stacks it (default: the whole :class:`Trajectory`). Keeping a few
        numbers per step (``igtrack_jax.grid``'s metrics-only mode) leaves the other
        per-step arrays unstacked, so the memory of a long batch is that of the kept
        numbers.
      differentiable: differentiate through the planner's search
        (``decide(..., differentiable=True)``, :mod:`igtrack_jax.gradients`); the
        default computes the same decisions without that.
    """
    filt = get_filter(config.filter)
    init_key, steps_key = jax.random.split(key)
    step_keys = jax.random.split(steps_key, config.steps)

    def step(state: LoopState, k_key):
        meas_key, motion_key = jax.random.split(k_key)
        # 1. the radar measures truth k from UAV state k
        z = measure(meas_key, state.truth[:2], state.uav[:2], params)
        # 2. update (the prediction to k was done at the end of step k-1)
        mean, cov = filt.update(state.mean, state.cov, z, state.uav[:2], params)
        # 3. tracking error
        err = jnp.linalg.norm(mean[:2] - state.truth[:2])
        # 4. plan from the posterior and apply u_0
        res = decide(mean, cov, state.uav, state.warm, horizon, params, config,
                     differentiable=differentiable)
        u0 = res.actions[0]
        # 5. advance UAV and truth; predict the belief to k+1
        uav_next = uav_step(state.uav, u0, params)
        truth_next = truth_step(motion_key, state.truth, scenario, params)
        mean_p, cov_p = filt.predict(mean, cov, params)
        nxt = LoopState(uav_next, truth_next, mean_p, cov_p, shift_plan(res.actions, horizon))
        rec = Trajectory(state.truth, mean, cov, state.uav, u0, z, err, res.value)
        return nxt, (rec if record is None else record(rec))

    _, traj = jax.lax.scan(step, initial_state(init_key, scenario, config), step_keys)
    return traj


def simulate_batch(keys, scenario, params, horizon, config: Config) -> Trajectory:
    """``vmap`` of :func:`simulate_trial` over trial keys ``(N, ...)`` (not jitted)."""
    return jax.vmap(simulate_trial, in_axes=(0, None, None, None, None))(
        keys, scenario, params, horizon, config
    )


#: Jitted :func:`simulate_batch`: all trials of one configuration.
simulate_batch_jit = jax.jit(simulate_batch, static_argnames=("config",))


def simulate_grid(keys, scenarios, params, horizons, config: Config) -> Trajectory:
    """A batch of configurations: leading axis ``G`` on ``scenarios``, ``params`` and
    ``horizons``; the same trial keys ``(N, ...)`` for each. Output ``(G, N, K, ...)``."""
    return jax.vmap(simulate_batch, in_axes=(None, 0, 0, 0, None))(
        keys, scenarios, params, horizons, config
    )


#: Jitted :func:`simulate_grid`: a whole parameter grid in one call.
simulate_grid_jit = jax.jit(simulate_grid, static_argnames=("config",))


def trial_keys(seed: int, trials: int) -> Array:
    """``trials`` independent trial keys from an integer seed (CLI/studies only)."""
    return jax.random.split(jax.random.key(seed), trials)
