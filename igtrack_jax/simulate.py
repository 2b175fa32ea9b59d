"""The closed loop of Algorithm 1 (docs/theory.md) as one ``lax.scan``, batched by ``vmap``.

Write one trial (:func:`simulate_trial`); ``vmap`` adds trials
(:func:`simulate_batch`), and ``vmap`` again over swept leaves (horizons,
params, scenarios) gives a whole study in one compiled call (:func:`simulate_grid`).
Pure functions have plain names; their jitted variants end in ``_jit``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from igtrack_jax.dynamics import uav_step
from igtrack_jax.kalman import get_filter
from igtrack_jax.motions import LATENT_SIZE, truth_step
from igtrack_jax.params import Config, Params, Scenario
from igtrack_jax.planner import decide, shift_plan
from igtrack_jax.radar import measure
from igtrack_jax.trajectory import STEP_FIELDS, Trajectory  # noqa: F401  (re-exported)

Array = jnp.ndarray


class LoopState(NamedTuple):
    """The scan carry: UAV state (4,), truth (4,), the truth motion's latent state
    (``LATENT_SIZE``,), prior mean (4,), prior cov (4, 4), warm start (H_max, 2)."""

    uav: Array
    truth: Array
    motion: Array
    mean: Array
    cov: Array
    warm: Array


class PolicyInput(NamedTuple):
    """What a policy sees at step ``k``: the step index, the posterior belief after
    the update (mean (4,), cov (4, 4)), the UAV state (4,), the warm start
    (H_max, 2; the previous plan shifted), the active horizon and the parameters."""

    step: Array
    mean: Array
    cov: Array
    uav: Array
    warm: Array
    horizon: Array
    params: Params


class Decision(NamedTuple):
    """A policy's output: the plan ``actions`` (H_max, 2) whose row 0 is applied, and
    the decision's objective ``value`` (recorded as ``plan_value``)."""

    actions: Array
    value: Array


#: A policy maps a :class:`PolicyInput` to a :class:`Decision` (pure JAX).
Policy = Callable[[PolicyInput], Decision]


def planner_policy(config: Config, *, differentiable: bool | str = False) -> Policy:
    """The receding-horizon planner of ``config`` as a policy (the default).

    Args:
      config: static settings (objective, planner).
      differentiable: make the decision differentiable (passed to
        :func:`~igtrack_jax.planner.decide`: ``True`` or ``"implicit"`` for the
        implicit derivative at the optimum found, ``"unrolled"`` for the derivative of
        the unrolled search; :mod:`igtrack_jax.gradients`); the default computes the
        same decisions without a derivative.
    """

    def policy(inp: PolicyInput) -> Decision:
        res = decide(
            inp.mean,
            inp.cov,
            inp.uav,
            inp.warm,
            inp.horizon,
            inp.params,
            config,
            differentiable=differentiable,
        )
        return Decision(res.actions, res.value)

    return policy


def fixed_actions(actions: Array) -> Policy:
    """A policy that applies a given action sequence ``actions`` (K, 2) (no planning).

    Row ``k`` is applied at step ``k``; the recorded ``plan_value`` is 0. With the
    actions a closed loop chose, the loop reproduces that loop's every record but
    ``plan_value``, bit for bit (the same random numbers): the *fixed-flight* closed
    loop of :mod:`igtrack_jax.gradients`.
    """

    def policy(inp: PolicyInput) -> Decision:
        plan = jnp.zeros_like(inp.warm).at[0].set(actions[inp.step])
        return Decision(plan, jnp.zeros((), inp.mean.dtype))

    return policy


def initial_state(key: Array, scenario: Scenario, config: Config) -> LoopState:
    """Initial carry; the prior mean is drawn from ``N(target0, P0)`` (docs/theory.md)."""
    dtype = scenario.target0.dtype
    L = jnp.linalg.cholesky(scenario.P0)
    mean0 = scenario.target0 + L @ jax.random.normal(key, (4,), dtype)
    return LoopState(
        uav=scenario.uav0,
        truth=scenario.target0,
        motion=jnp.zeros((LATENT_SIZE,), dtype),
        mean=mean0,
        cov=scenario.P0,
        warm=jnp.zeros((config.max_horizon, 2), dtype),
    )


def simulate_trial(
    key: Array,
    scenario: Scenario,
    params: Params,
    horizon: Array,
    config: Config,
    record=None,
    differentiable: bool | str = False,
    policy: Policy | None = None,
) -> Trajectory:
    """One Monte Carlo trial of ``config.steps`` steps (docs/theory.md): the one closed
    loop of the package.

    Args:
      key: PRNG key of the trial.
      scenario: the group's initial conditions and truth motion (traced).
      params: the group's model parameters (traced).
      horizon: active planning horizon, integer ``1..config.max_horizon`` (traced).
      config: static settings (``steps``, ``filter``, ``max_horizon``; the objective
        and planner for the default policy).
      record: optional ``Trajectory -> pytree`` applied to each step's record before
        the scan stacks it (default: the whole :class:`Trajectory`). Keeping a few
        numbers per step (``igtrack_jax.grid``'s metrics-only mode) leaves the other
        per-step arrays unstacked, so the memory of a long batch is that of the kept
        numbers.
      differentiable: for the default policy, the decision's derivative
        (:func:`planner_policy`: ``False``, ``True``/``"implicit"``, ``"unrolled"``).
      policy: what decides the action (:data:`Policy`): by default the planner of
        ``config`` (:func:`planner_policy`); :func:`fixed_actions` for a given
        sequence; or any pure function of a :class:`PolicyInput`.

    Returns:
      The stacked :class:`Trajectory` (or what ``record`` keeps), leading axis K.
    """
    if policy is None:
        policy = planner_policy(config, differentiable=differentiable)
    filt = get_filter(config.filter)
    init_key, steps_key = jax.random.split(key)
    step_keys = jax.random.split(steps_key, config.steps)

    def step(state: LoopState, inp):
        k, k_key = inp
        meas_key, motion_key = jax.random.split(k_key)
        # 1. the radar measures truth k from UAV state k
        z = measure(meas_key, state.truth[:2], state.uav[:2], params)
        # 2. update (the prediction to k was done at the end of step k-1)
        mean, cov = filt.update(state.mean, state.cov, z, state.uav[:2], params)
        # 3. tracking error
        err = jnp.linalg.norm(mean[:2] - state.truth[:2])
        # 4. decide from the posterior and apply u_0
        dec = policy(PolicyInput(k, mean, cov, state.uav, state.warm, horizon, params))
        u0 = dec.actions[0]
        # 5. advance UAV and truth; predict the belief to k+1
        uav_next = uav_step(state.uav, u0, params)
        truth_next, motion_next = truth_step(
            motion_key, state.truth, state.motion, scenario, params
        )
        mean_p, cov_p = filt.predict(mean, cov, params)
        nxt = LoopState(
            uav_next, truth_next, motion_next, mean_p, cov_p, shift_plan(dec.actions, horizon)
        )
        rec = Trajectory(
            truth=state.truth,
            estimate=mean,
            estimate_cov=cov,
            uav=state.uav,
            actions=u0,
            measurements=z,
            error=err,
            plan_value=dec.value,
        )
        return nxt, (rec if record is None else record(rec))

    steps = jnp.arange(config.steps)
    _, traj = jax.lax.scan(step, initial_state(init_key, scenario, config), (steps, step_keys))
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
