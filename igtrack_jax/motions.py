"""Target motions: a registry of truth models, selected per scenario by a traced index.

A *motion* advances the true target state ``x = (x, y, vx, vy)`` by one step of
``params.dt``. Three are built in (``docs/theory.md``, section *Target motions*):

* ``"rectilinear"`` -- the paper's noisy constant velocity, ``x' = A x + w``,
  ``w ~ N(0, Q(q_truth))`` (eqs. 2-3);
* ``"circular"`` -- the paper's constant turn rate: an exact rotation about
  ``scenario.center`` at ``scenario.omega``;
* ``"random-turn"`` -- a manoeuvring target: a coordinated turn whose rate is
  piecewise constant, switching at the events of a Poisson process (mean interval
  ``params.turn_interval``) to a rate drawn uniformly from
  ``[-params.turn_rate_max, params.turn_rate_max]``.

Add one with :func:`register_motion`; select it for a scenario with
:func:`igtrack_jax.scenarios.with_motion` (or ``Scenario.motion = motion_index(name)``).

**Why a traced index.** ``Scenario.motion`` is an integer leaf (the motion's
position in registration order), not a static name, so that scenarios of different
motions stack into one grid and share one compiled program (the paper's groups I and
III in one sweep). :func:`truth_step` evaluates every registered motion and selects
the scenario's by ``jnp.where``: under ``vmap`` this is what a batched ``lax.switch``
does anyway, and a truth step costs a few dozen floating-point operations against the
planner's tens of thousands. An index that names no motion gives NaN (which every
host entry point reports), never another motion's result.

A program traced before a registration does not contain the new motion;
:func:`register_motion` therefore clears JAX's compilation caches
(``jax.clear_caches``) and the registry's :func:`version` enters the compile cache
keys of :mod:`igtrack_jax.runner`, so that no program runs with a stale motion list.
Register motions at the start of a session.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from igtrack_jax.dynamics import circular_step, rectilinear_step
from igtrack_jax.errors import ValidationError
from igtrack_jax.params import Params, Scenario
from igtrack_jax.registry import Registry

Array = jnp.ndarray

#: Length of a motion's latent state (hidden variables carried between steps, e.g. the
#: current turn rate of ``"random-turn"``); motions without one ignore it.
LATENT_SIZE = 2

#: A motion step: ``(key, x (4,), latent (LATENT_SIZE,), scenario, params) -> (x', latent')``.
MotionStep = Callable[[Array, Array, Array, Scenario, Params], tuple[Array, Array]]


class Motion(NamedTuple):
    """A registered target motion.

    Attributes:
      name: the registry name.
      step: ``(key, x, latent, scenario, params) -> (x', latent')`` (pure JAX).
      description: one line for listings and docs.
      index: its position in registration order (the value of ``Scenario.motion``).
    """

    name: str
    step: MotionStep
    description: str
    index: int


#: The registered target motions, by name.
MOTIONS: Registry[Motion] = Registry("motion")

_version = [0]


def version() -> int:
    """How many registrations happened (part of the runner's compile cache keys)."""
    return _version[0]


def register_motion(
    name: str, step: Callable, *, description: str = "", stateful: bool = False
) -> Motion:
    """Register a target motion under ``name``.

    Args:
      name: a new, non-empty name (names are never re-bound).
      step: with ``stateful=False``, ``step(key, x, scenario, params) -> x'`` on the
        target state ``x = (x, y, vx, vy)`` (4,) [m, m, m/s, m/s]; with
        ``stateful=True``, ``step(key, x, latent, scenario, params) -> (x', latent')``
        with a latent state of shape ``(LATENT_SIZE,)`` that starts at zeros. ``key`` is
        the step's motion key (independent of the radar's); pure JAX, so that the
        closed loop stays one compiled program (and differentiable where ``step`` is).
      description: one line shown in listings.
      stateful: whether ``step`` takes and returns the latent state.

    Returns:
      The registered :class:`Motion`; its ``index`` is what ``Scenario.motion`` holds.

    Raises:
      ValidationError: naming ``motion`` for a bad or taken name, or a non-callable step.
    """
    if not callable(step):
        raise ValidationError(
            "motion", f"the step of {name!r} must be callable, got {type(step).__name__}"
        )
    if stateful:
        fn = step
    else:

        def fn(key, x, latent, scenario, params, _step=step):
            return _step(key, x, scenario, params), latent

        fn.__wrapped__ = step  # the user's code, for the program store's user-code check
    motion = Motion(name, fn, description, len(MOTIONS))
    MOTIONS.register(name, motion)
    _version[0] += 1
    jax.clear_caches()  # programs traced before now lack this motion
    return motion


def get_motion(name: str) -> Motion:
    """The :class:`Motion` registered as ``name``.

    Raises:
      ValidationError: naming ``motion``, with the registered names.
    """
    return MOTIONS.get(name)


def motion_index(name: str) -> int:
    """The ``Scenario.motion`` value of a registered motion."""
    return get_motion(name).index


def motion_name(index) -> str:
    """The name of the motion with registration index ``index``.

    Raises:
      ValidationError: naming ``motion`` if no motion has that index.
    """
    for m in MOTIONS.values():
        if m.index == int(index):
            return m.name
    raise ValidationError(
        "motion", f"no registered motion has index {index!r}; the motions are {_listing()}"
    )


def _listing() -> str:
    return ", ".join(f"{m.index}: {m.name}" for m in MOTIONS.values())


def in_order() -> list[Motion]:
    """The registered motions in registration (index) order."""
    return sorted(MOTIONS.values(), key=lambda m: m.index)


def truth_step(
    key: Array, x: Array, latent: Array, scenario: Scenario, params: Params
) -> tuple[Array, Array]:
    """Advance the true target one step with the scenario's motion.

    Args:
      key: the step's motion key.
      x: true target state (4,).
      latent: the motion's latent state (``LATENT_SIZE``,).
      scenario: holds ``motion`` (traced integer index, see :func:`motion_index`).
      params: model parameters.

    Returns:
      ``(x', latent')``; NaN if ``scenario.motion`` names no registered motion.
    """
    nan = jnp.asarray(jnp.nan, x.dtype)
    out_x, out_l = jnp.full_like(x, nan), jnp.full_like(latent, nan)
    for m in in_order():
        nx, nl = m.step(key, x, latent, scenario, params)
        hit = scenario.motion == m.index
        out_x = jnp.where(hit, nx, out_x)
        out_l = jnp.where(hit, nl, out_l)
    return out_x, out_l


# --------------------------------------------------------------------------- built-ins


def _rectilinear(key, x, latent, scenario, params):
    return rectilinear_step(key, x, params), latent


def _circular(key, x, latent, scenario, params):
    return circular_step(x, scenario, params), latent


def coordinated_turn(x: Array, rate: Array, dt: Array) -> Array:
    """Exact constant-turn step of ``x = (x, y, vx, vy)`` at turn rate ``rate`` [rad/s].

    ``p' = p + [[S, -C], [C, S]] v`` with ``S = sin(w T) / w``, ``C = (1 - cos(w T)) / w
    = 2 sin^2(w T / 2) / w``, and ``v' = R(w T) v``. For ``|w T| < 1e-3`` the Taylor
    series ``S = T (1 - a^2/6 + a^4/120)``, ``C = T (a/2 - a^3/24 + a^5/720)`` (``a = w
    T``, truncation below 1e-21 relative) replace the quotients, so the straight line
    ``w = 0`` has the right value and the right derivative in ``w`` (``dC/dw = T^2/2``)
    and nothing is divided by zero.
    """
    a = rate * dt
    small = jnp.abs(a) < 1e-3
    w = jnp.where(small, 1.0, rate)
    a2 = a * a
    S = jnp.where(small, dt * (1.0 - a2 / 6.0 + a2 * a2 / 120.0), jnp.sin(a) / w)
    C = jnp.where(
        small, dt * a * (0.5 - a2 / 24.0 + a2 * a2 / 720.0), 2.0 * jnp.sin(0.5 * a) ** 2 / w
    )
    c, s = jnp.cos(a), jnp.sin(a)
    vx, vy = x[2], x[3]
    return jnp.stack(
        [x[0] + S * vx - C * vy, x[1] + C * vx + S * vy, c * vx - s * vy, s * vx + c * vy]
    )


def random_turn_step(
    key: Array, x: Array, latent: Array, scenario: Scenario, params: Params
) -> tuple[Array, Array]:
    """The manoeuvring target: piecewise-constant turn rate (``docs/theory.md``).

    ``latent[0]`` is the current turn rate ``w`` [rad/s]. At each step a manoeuvre
    starts with probability ``1 - exp(-T / turn_interval)`` (a Poisson process of mean
    interval ``turn_interval`` [s], seen at the steps); it draws a new rate
    ``w ~ U(-turn_rate_max, turn_rate_max)``. The target then makes an exact
    coordinated turn at ``w`` for one step (:func:`coordinated_turn`): speed constant,
    heading changing at ``w``. The first rate is 0 (the scenario's initial velocity).
    """
    k_switch, k_rate = jax.random.split(key)
    p_switch = -jnp.expm1(-params.dt / params.turn_interval)
    switch = jax.random.uniform(k_switch, (), x.dtype) < p_switch
    new = jax.random.uniform(k_rate, (), x.dtype, -1.0, 1.0) * params.turn_rate_max
    rate = jnp.where(switch, new, latent[0])
    return coordinated_turn(x, rate, params.dt), latent.at[0].set(rate)


RECTILINEAR = register_motion(
    "rectilinear",
    _rectilinear,
    stateful=True,
    description="noisy constant velocity, x' = A x + w, w ~ N(0, Q(q_truth)) (eqs. 2-3)",
).index
CIRCULAR = register_motion(
    "circular",
    _circular,
    stateful=True,
    description="constant turn rate omega about center, exact rotation",
).index
RANDOM_TURN = register_motion(
    "random-turn",
    random_turn_step,
    stateful=True,
    description="manoeuvring: piecewise-constant turn rate, Poisson switches (mean "
    "turn_interval) to U(-turn_rate_max, turn_rate_max)",
).index
