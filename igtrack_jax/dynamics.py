"""UAV kinematics (eq. 1) and the paper's target motions (eqs. 2-3; ``docs/theory.md``).

The motions are registered, and selected per scenario, in :mod:`igtrack_jax.motions`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from igtrack_jax import trig
from igtrack_jax.params import Params, Scenario

Array = jnp.ndarray


def uav_step_entries(x, y, v, theta, a, phi, params: Params):
    """Eq. (1) on scalar entries; the one place the UAV model is written.

    Args:
      x: position, first component [m].
      y: position, second component [m].
      v: speed [m/s].
      theta: heading [rad].
      a: forward acceleration [m/s^2].
      phi: bank angle [rad].
      params: model parameters (``dt``, ``g``, ``v_min``, ``v_max``).

    Returns:
      ``(x', y', v', theta')``. Position and turn use the speed and heading
      *before* the update (the paper's model), so an action moves the UAV only
      from the step after next; the speed is clipped to ``[v_min, v_max]``;
      the heading is not wrapped. The objectives call this form directly, so
      that under ``vmap`` their rollouts fuse into elementwise loops; in float32
      (the planner's default search) the sine, cosine and tangent are the
      vectorisable kernels of :mod:`igtrack_jax.trig`, in float64 ``jnp``'s.
    """
    T = params.dt
    s, c = trig.sincos(theta)
    return (
        x + v * T * c,
        y + v * T * s,
        jnp.clip(v + a * T, params.v_min, params.v_max),
        theta + params.g * T * trig.tan(phi) / v,
    )


def uav_step(s: Array, u: Array, params: Params) -> Array:
    """One step of the unicycle model, eq. (1) (:func:`uav_step_entries` on arrays).

    Args:
      s: UAV state ``(x, y, v, theta)`` [m, m, m/s, rad], shape (4,).
      u: action ``(a, phi)``: forward acceleration [m/s^2], bank angle [rad], shape (2,).
      params: model parameters (``dt``, ``g``, ``v_min``, ``v_max``).

    Returns:
      The next state, shape (4,).
    """
    return jnp.stack(uav_step_entries(s[0], s[1], s[2], s[3], u[0], u[1], params))


def transition_matrix(dt: Array) -> Array:
    """Constant-velocity ``A = [[I, T I], [0, I]]`` (eq. 3), shape (4, 4)."""
    I2 = jnp.eye(2, dtype=jnp.result_type(dt, float))
    Z2 = jnp.zeros_like(I2)
    return jnp.block([[I2, dt * I2], [Z2, I2]])


def process_noise(q: Array, dt: Array) -> Array:
    """White-noise-acceleration ``Q(q) = q [[T^3/3 I, T^2/2 I], [T^2/2 I, T I]]``, (4, 4)."""
    I2 = jnp.eye(2, dtype=jnp.result_type(q, dt, float))
    return q * jnp.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])


def process_noise_sqrt(q: Array, dt: Array) -> Array:
    """A square root ``L`` with ``L L^T = Q(q)``, finite also for ``q = 0``."""
    # Q(q) = q Q(1): factor the q-free part so q = 0 gives L = 0, not NaN.
    return jnp.sqrt(q) * jnp.linalg.cholesky(process_noise(1.0, dt))


def rectilinear_step(key: Array, x: Array, params: Params) -> Array:
    """Noisy constant-velocity truth: ``x' = A x + w``, ``w ~ N(0, Q(q_truth))`` (eq. 2)."""
    A = transition_matrix(params.dt)
    w = process_noise_sqrt(params.q_truth, params.dt) @ jax.random.normal(key, (4,), dtype=x.dtype)
    return A @ x + w


def circular_step(x: Array, scenario: Scenario, params: Params) -> Array:
    """Exact circular truth: rotate position offset and velocity by ``omega T``.

    The target moves on a circle about ``scenario.center`` at constant angular
    velocity ``scenario.omega`` (counter-clockwise for ``omega > 0``); the
    rotation is exact, so the radius and speed are preserved to rounding.
    """
    ang = scenario.omega * params.dt
    c, s = jnp.cos(ang), jnp.sin(ang)
    Rot = jnp.array([[c, -s], [s, c]])
    offset = Rot @ (x[:2] - scenario.center)
    return jnp.concatenate([scenario.center + offset, Rot @ x[2:]])
