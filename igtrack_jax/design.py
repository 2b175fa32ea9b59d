"""Closed-loop design: learn continuous parameters from closed-loop tracking performance.

The design variable ``theta`` is a pytree ``{"params": {field: value}, "weights":
MixWeights | None}``: any :class:`~igtrack_jax.params.Params` fields (each kept in its
bounds by projection) and, for the ``mix`` objective family
(:mod:`igtrack_jax.objective_family`), its weights. The training loss is a closed-loop
metric (``gradients.METRICS`` or a callable ``errors (N, K) -> scalar``) of the
receding-horizon loop at ``theta`` on *fixed* training keys (common random numbers:
the same trials at every iteration, so that the loss is a deterministic function of
``theta``), averaged over one or several groups.

Gradients (:func:`loss_and_grad`): the closed-loop gradient through the planner of
:mod:`igtrack_jax.gradients` (``through_planner=True``): every decision's actions are
differentiated by the implicit function theorem at the optimum the planner found
(``planner._implicit_choice``); the forward loop is the default closed loop bit for
bit. With ``truncate=W`` the derivative through the planner's *inputs* (belief, UAV
state, warm start) is cut at every ``W``-th step (``stop_gradient``), which removes the
feedback path state -> decision -> state that makes the long-loop gradient chaotic
(a biased, lower-variance gradient; ``W = None``: the exact one).

Gradient-free (:func:`es_step`): an OpenAI evolution strategy (``evosax.Open_ES``,
antithetic sampling, centred ranks) on the same batched loop and the same training
keys, for losses whose gradient is useless (long loops).

Everything here is pure JAX and imports only core modules; the training loop with its
files, progress bar and resume is ``igtrack_jax.app.design``.
"""

from __future__ import annotations

import contextlib
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax

from igtrack_jax.errors import ValidationError, check_number

from igtrack_jax.gradients import METRICS
from igtrack_jax.objective_family import (
    WEIGHT_BOUNDS,
    MixWeights,
    WeightedParams,
    project_weights,
)
from igtrack_jax.params import PARAM_FIELDS, Config, Params, Scenario
from igtrack_jax.planner import decide
from igtrack_jax.simulate import Decision, PolicyInput, simulate_trial

Array = jnp.ndarray

#: Theta's key for the ``mix`` weights (the other key is ``"params"``).
WEIGHTS = "weights"


class DesignSpace(NamedTuple):
    """What is learned, and within which bounds (static, hashable).

    Attributes:
      params: ``((field, low, high), ...)``: the ``Params`` fields learned, each
        projected into ``[low, high]`` after every step.
      weights: whether the ``mix`` weights are learned (the objective must be ``mix``).
      weight_bounds: ``((leaf, low, high), ...)`` for the weights.
    """

    params: tuple = ()
    weights: bool = False
    weight_bounds: tuple = tuple((n, *b) for n, b in WEIGHT_BOUNDS.items())


def check_space(space: DesignSpace, objective: str) -> DesignSpace:
    """The rules of a design space: known fields, each once, finite bounds in order
    (``low < high``), something to learn, weights only with ``mix``.

    Raises:
      ValidationError: naming the field (``params.<name>``, ``bounds.<name>``, ``weights``).
    """
    seen = set()
    for entry in space.params:
        name, lo, hi = entry
        if name not in PARAM_FIELDS:
            raise ValidationError(
                "params", f"unknown parameter {name!r}; expected some of {list(PARAM_FIELDS)}"
            )
        if name in seen:
            raise ValidationError("params", f"{name!r} is given twice")
        seen.add(name)
        lo = check_number(lo, f"bounds.{name}")
        hi = check_number(hi, f"bounds.{name}")
        if not lo < hi:
            raise ValidationError(
                f"bounds.{name}", f"must be in increasing order (low < high), got [{lo:g}, {hi:g}]"
            )
    for name, lo, hi in space.weight_bounds:
        if name not in MixWeights._fields:
            raise ValidationError("weight_bounds", f"unknown weight {name!r}")
        if not check_number(lo, f"bounds.{name}") < check_number(hi, f"bounds.{name}"):
            raise ValidationError(
                f"bounds.{name}", f"must be in increasing order, got [{lo}, {hi}]"
            )
    if space.weights and objective != "mix":
        raise ValidationError(
            "objective", f"learning weights needs objective 'mix', got {objective!r}"
        )
    if not space.params and not space.weights:
        raise ValidationError("params", "nothing to learn: give parameters or weights")
    return space


def initial_theta(
    space: DesignSpace, params: Params, weights: MixWeights | None = None
) -> dict[str, Any]:
    """``theta`` at the start: the learned fields' values in ``params`` (clipped into
    their bounds) and ``weights`` (default :data:`objective_family.DEFAULT_WEIGHTS`)."""
    from_params = {
        name: jnp.clip(jnp.asarray(getattr(params, name), float), lo, hi)
        for name, lo, hi in space.params
    }
    theta = {"params": from_params}
    if space.weights:
        w = MixWeights() if weights is None else weights
        theta[WEIGHTS] = project(
            space, {"params": {}, WEIGHTS: MixWeights(*(jnp.asarray(x, float) for x in w))}
        )[WEIGHTS]
    return theta


def project(space: DesignSpace, theta: dict[str, Any]) -> dict[str, Any]:
    """Clip every learned value into its bounds (traceable): the projection of a
    projected-gradient step."""
    bounds = {n: (lo, hi) for n, lo, hi in space.params}
    out = {"params": {n: jnp.clip(v, *bounds[n]) for n, v in theta["params"].items()}}
    if WEIGHTS in theta:
        wb = {n: (lo, hi) for n, lo, hi in space.weight_bounds}
        out[WEIGHTS] = project_weights(theta[WEIGHTS], {**WEIGHT_BOUNDS, **wb})
    return out


def apply_theta(theta: dict[str, Any], params: Params) -> tuple[Params, MixWeights | None]:
    """``params`` with the learned fields of ``theta`` replaced, and the weights (or ``None``)."""
    learned = {
        n: jnp.asarray(v, jnp.result_type(getattr(params, n), float))
        for n, v in theta["params"].items()
    }
    return params._replace(**learned), theta.get(WEIGHTS)


def design_policy(config: Config, weights: MixWeights | None, *, differentiable, truncate=None):
    """The receding-horizon planner of ``config`` as a policy, with the ``mix`` weights
    handed to the planner in its ``params`` (:class:`WeightedParams`) when given.

    ``truncate=W``: the derivative through the policy's inputs (mean, cov, UAV state,
    warm start) is stopped at the steps ``k`` with ``k % W == 0`` (forward values
    unchanged).
    """

    def policy(inp: PolicyInput) -> Decision:
        if truncate is not None:
            cut = (inp.step % truncate) == 0

            def sg(x):
                return jnp.where(cut, jax.lax.stop_gradient(x), x)

            inp = inp._replace(
                mean=sg(inp.mean), cov=sg(inp.cov), uav=sg(inp.uav), warm=sg(inp.warm)
            )
        p = inp.params if weights is None else WeightedParams(inp.params, weights)
        res = decide(
            inp.mean,
            inp.cov,
            inp.uav,
            inp.warm,
            inp.horizon,
            p,
            config,
            differentiable=differentiable,
        )
        return Decision(res.actions, res.value)

    return policy


def _metric_fn(metric) -> Callable:
    if callable(metric):
        return metric
    try:
        return METRICS[metric]
    except KeyError:
        raise ValidationError(
            "metric", f"unknown metric {metric!r}; expected one of {sorted(METRICS)}"
        ) from None


def closed_loop_errors(
    theta,
    keys,
    scenario: Scenario,
    params: Params,
    horizon,
    config: Config,
    *,
    differentiable=False,
    truncate=None,
) -> Array:
    """The tracking errors (N, K) [m] of the closed loop at ``theta`` on ``keys`` (N,)."""
    p, w = apply_theta(theta, params)
    policy = design_policy(config, w, differentiable=differentiable, truncate=truncate)
    return jax.vmap(
        lambda k: simulate_trial(
            k, scenario, p, horizon, config, record=lambda r: r.error, policy=policy
        )
    )(keys)


def group_losses(
    theta,
    keys,
    scenarios: Scenario,
    params: Params,
    horizon,
    config: Config,
    metric,
    *,
    differentiable=False,
    truncate=None,
) -> Array:
    """The metric of each group (G,): ``scenarios`` and ``params`` carry a leading
    group axis ``G`` (:func:`igtrack_jax.scenarios.stack`), ``keys`` (N,) are shared."""
    metric = _metric_fn(metric)

    def one(sc, p):
        return metric(
            closed_loop_errors(
                theta,
                keys,
                sc,
                p,
                horizon,
                config,
                differentiable=differentiable,
                truncate=truncate,
            )
        )

    return jax.lax.map(lambda sp: one(*sp), (scenarios, params))


def training_loss(
    theta, keys, scenarios, params, horizon, config: Config, metric, scale, *, truncate=None
) -> Array:
    """``mean_g metric_g(theta) / scale_g``: the loss a design minimises (``scale`` (G,),
    e.g. each group's metric at the initial ``theta``, so that groups of very
    different errors weigh alike)."""
    losses = group_losses(
        theta,
        keys,
        scenarios,
        params,
        horizon,
        config,
        metric,
        differentiable="implicit",
        truncate=truncate,
    )
    return jnp.mean(losses / scale)


_loss_and_grad_jit = jax.jit(
    jax.value_and_grad(training_loss), static_argnames=("config", "metric", "truncate")
)


def closed_loop_actions(
    theta, keys, scenario: Scenario, params: Params, horizon, config: Config
) -> Array:
    """The applied actions (N, K, 2) of the closed loop at ``theta`` (forward only)."""
    p, w = apply_theta(theta, params)
    policy = design_policy(config, w, differentiable=False)
    return jax.vmap(
        lambda k: simulate_trial(
            k, scenario, p, horizon, config, record=lambda r: r.actions, policy=policy
        )
    )(keys)


closed_loop_actions_jit = jax.jit(closed_loop_actions, static_argnames=("config",))

closed_loop_errors_jit = jax.jit(
    closed_loop_errors, static_argnames=("config", "differentiable", "truncate")
)
_group_losses_jit = jax.jit(
    group_losses, static_argnames=("config", "metric", "differentiable", "truncate")
)


def loss_and_grad(theta, keys, scenarios, params, horizon, config, metric, scale, *, truncate=None):
    """``(training loss, d loss / d theta)``, jitted (:func:`training_loss`)."""
    return _loss_and_grad_jit(
        theta,
        keys,
        scenarios,
        params,
        jnp.asarray(horizon),
        config,
        _metric_fn(metric),
        jnp.asarray(scale),
        truncate=truncate,
    )


def evaluate(theta, keys, scenarios, params, horizon, config, metric) -> Array:
    """The metric of each group (G,) at ``theta`` (forward only, jitted; no derivative)."""
    return _group_losses_jit(
        theta, keys, scenarios, params, jnp.asarray(horizon), config, _metric_fn(metric)
    )


def make_optimizer(learning_rate: float, name: str = "adam") -> optax.GradientTransformation:
    """The design's optimiser: ``optax.adam`` or ``optax.sgd`` at ``learning_rate`` (> 0)."""
    if check_number(learning_rate, "learning_rate") <= 0:
        raise ValidationError("learning_rate", f"must be > 0, got {learning_rate:g}")
    if name == "adam":
        return optax.adam(learning_rate)
    if name == "sgd":
        return optax.sgd(learning_rate)
    raise ValidationError("optimizer", f"must be 'adam' or 'sgd', got {name!r}")


def gradient_step(space, theta, opt_state, optimizer, grad):
    """One projected step: ``theta <- project(theta + update(grad))``. Non-finite
    gradient entries are replaced by 0 (a skipped coordinate, never a NaN theta)."""
    grad = jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grad)
    updates, opt_state = optimizer.update(grad, opt_state, theta)
    return project(space, optax.apply_updates(theta, updates)), opt_state


# ----------------------------------------------------------------- evolution strategy


def es_strategy(theta, population: int, sigma: float, learning_rate: float):
    """An ``evosax.Open_ES`` on the flattened ``theta`` (antithetic, centred ranks,
    Adam on the mean). Returns ``(strategy, es_params, unravel)``.

    Raises:
      ValidationError: ``method`` if evosax is not installed (the ``es`` extra).
    """
    try:  # the gradient-free method's library, an optional extra (igtrack_jax[es]),
        # imported only when asked for (it brings flax and its dependencies)
        from evosax.algorithms import Open_ES
    except ImportError:  # pragma: no cover - depends on the environment
        raise ValidationError(
            "method", "'es' needs evosax: pip install 'igtrack_jax[es]'"
        ) from None
    flat, unravel = jax.flatten_util.ravel_pytree(theta)
    if population < 2 or population % 2:
        raise ValidationError("population", f"must be an even number >= 2, got {population}")
    strategy = Open_ES(
        population_size=population,
        solution=flat,
        optimizer=optax.adam(learning_rate),
        std_schedule=optax.constant_schedule(sigma),
    )
    return strategy, strategy.default_params, unravel


def es_step(space, strategy, es_params, unravel, state, key, fitness_fn):
    """One generation: ask a population around the mean, evaluate every member with
    ``fitness_fn(thetas)`` (a batched theta, leading axis = population; each member
    projected into the bounds first), tell. Returns ``(state, fitness (P,))``."""
    k_ask, k_tell = jax.random.split(key)
    with _evosax_settings():
        pop, state = strategy.ask(k_ask, state, es_params)
    thetas = jax.vmap(lambda z: project(space, unravel(z)))(pop)
    fitness = fitness_fn(thetas)
    with _evosax_settings():
        state, _ = strategy.tell(k_tell, pop, fitness, state, es_params)
    return state, fitness


def es_init(strategy, es_params, theta, key):
    """The strategy's initial state, its mean at the flattened ``theta``."""
    flat, _ = jax.flatten_util.ravel_pytree(theta)
    with _evosax_settings():
        return strategy.init(key, flat, es_params)


@contextlib.contextmanager
def _evosax_settings():
    """evosax broadcasts implicitly (``mean + std * z``) and mixes weak types: its calls
    run under JAX's standard rank and dtype promotion, whatever the caller set."""
    with jax.numpy_rank_promotion("allow"), jax.numpy_dtype_promotion("standard"):
        yield


# ----------------------------------------------------------------- chaos diagnostic


def _one_trial_loss(theta, key, scenario, params, horizon, config, metric, truncate):
    err = closed_loop_errors(
        theta,
        key[None],
        scenario,
        params,
        horizon,
        config,
        differentiable="implicit",
        truncate=truncate,
    )
    return metric(err)


_per_trial_grad_jit = jax.jit(
    jax.vmap(jax.grad(_one_trial_loss), in_axes=(None, 0, None, None, None, None, None, None)),
    static_argnames=("config", "metric", "truncate"),
)


def per_trial_gradients(theta, keys, scenario, params, horizon, config, metric, *, truncate=None):
    """The gradient of each trial's metric (a theta pytree with a leading axis N): the
    spread of these across trials is the chaos diagnostic (docs/design.md)."""
    return _per_trial_grad_jit(
        theta, keys, scenario, params, jnp.asarray(horizon), config, _metric_fn(metric), truncate
    )


def gradient_spread(grads) -> dict[str, dict[str, float]]:
    """Per learned leaf: mean, standard deviation and ``std / |mean|`` of per-trial
    gradients (leading axis N; ``None`` for a zero mean), and the standard error of the
    mean ``std / sqrt(N)``."""
    out = {}
    for path, g in jax.tree_util.tree_flatten_with_path(grads)[0]:
        name = ".".join(str(getattr(p, "key", getattr(p, "name", p))) for p in path)
        g = np.asarray(g, dtype=float)
        m, s = float(np.mean(g)), float(np.std(g, ddof=1)) if g.size > 1 else 0.0
        out[name] = {
            "mean": m,
            "std": s,
            "se": s / np.sqrt(g.size),
            "rel_std": s / abs(m) if m != 0 else None,
        }
    return out


def leaf_names(theta) -> list[str]:
    """Dotted names of theta's leaves, in ``ravel_pytree`` order (``params.altitude``,
    ``weights.w_info``, ...)."""
    return list(gradient_spread(jax.tree.map(lambda x: jnp.zeros((2,)), theta)))


def flat_values(theta) -> dict[str, float]:
    """``{dotted leaf name: float}`` of theta."""
    leaves = jax.tree.leaves(theta)
    return {n: float(np.asarray(v)) for n, v in zip(leaf_names(theta), leaves)}


def disjoint_seeds(train: Sequence[int], heldout: Sequence[int]) -> None:
    """Training and held-out seeds must not overlap (``ValidationError`` ``heldout_seed``)."""
    common = sorted(set(train) & set(heldout))
    if common:
        raise ValidationError(
            "heldout_seed", f"must differ from the training seeds; shared {common}"
        )
