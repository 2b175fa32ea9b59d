"""The host side of the core: compile a configuration once (AOT), run it, time it.

The public entry points :func:`run` and :func:`run_grid` check their inputs
(:mod:`igtrack_jax.params`'s validators) before any work, and their outputs
after it: a non-finite number anywhere in the finished trajectory raises
:class:`~igtrack_jax.finite.NonFiniteError` naming the trial, the step and the
field where it first appeared (:func:`igtrack_jax.finite.first_nonfinite`).

Compile time is measured apart from run time by lowering and compiling the jitted
closed loop explicitly (``jax.jit(...).lower(...).compile()``); the compiled
executable is cached per (shapes, config), so repeated runs do not recompile.

The in-process cache is bounded (:data:`CACHE_SIZE` programs, least recently used
out) and :func:`clear_cache` empties it. Across processes, the application may install
one hook (:func:`set_compile_hook`) that is asked for a program before it is traced and
lowered: the command line's program store (:mod:`igtrack_jax.app.exe_cache`) answers
with a ``jax.export`` program another process saved. Files, keys and serialisation are
the application's; the core only asks.

The first call of :func:`run`, :func:`run_grid` or :func:`solve_problems` in a process
with float64 disabled warns once (:func:`warn_if_float32`): JAX then computes, and the
package returns, float32.

The batched planning service (:func:`solve_problems`: many decisions, one compiled call
per objective and horizon) lives here too, on top of the planner.
"""

from __future__ import annotations

import os
import time
import warnings
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax.finite import check_finite
from igtrack_jax import motions
from igtrack_jax.errors import check_horizon_within
from igtrack_jax.params import (
    Config,
    Params,
    PlannerConfig,
    Scenario,
    ValidationError,
    check_covariance_matrix,
    check_horizon,
    check_seed,
    check_target_state,
    check_uav_state,
    validate_params,
)
from igtrack_jax.planner import decide_many_jit
from igtrack_jax.validation import validate_config, validate_scenario
from igtrack_jax.simulate import Trajectory, simulate_batch_jit, simulate_grid_jit, trial_keys

#: Most executables kept by the in-process cache of :func:`compiled` (least recently
#: used first out); a grid sweep needs one per (objective, filter) pair.
CACHE_SIZE = 64

_COMPILED: OrderedDict = OrderedDict()


def clear_cache() -> None:
    """Forget every executable compiled in this process (:func:`compiled`'s cache);
    the next run compiles again (or loads from the program store, if one is set)."""
    _COMPILED.clear()


def cache_size() -> int:
    """How many executables the in-process cache holds now."""
    return len(_COMPILED)


#: The message of :func:`warn_if_float32`.
FLOAT32_WARNING = (
    "igtrack_jax is running with float64 disabled (jax_enable_x64 is False): results "
    "are computed and returned in float32, which the package's reference results and "
    "tolerances do not assume. Enable float64 before any JAX computation: "
    "jax.config.update('jax_enable_x64', True) at the top of the script, or the "
    "environment variable JAX_ENABLE_X64=1 (the igtrack command line does this itself)."
)

_FLOAT32_WARNED = False


def warn_if_float32(stacklevel: int = 3) -> bool:
    """Warn (a ``UserWarning``, :data:`FLOAT32_WARNING`) the first time it is called in a
    process where ``jax_enable_x64`` is off; silent afterwards and with float64 on.

    Returns whether it warned now. ``stacklevel`` points the warning at the caller of
    the public entry point that calls this.
    """
    global _FLOAT32_WARNED
    if _FLOAT32_WARNED or jax.config.jax_enable_x64:
        return False
    _FLOAT32_WARNED = True
    warnings.warn(FLOAT32_WARNING, UserWarning, stacklevel=stacklevel)
    return True


def _remember(key, value) -> None:
    _COMPILED[key] = value
    _COMPILED.move_to_end(key)
    while len(_COMPILED) > CACHE_SIZE:
        _COMPILED.popitem(last=False)


class RunOutput(NamedTuple):
    """A finished batch: NumPy arrays plus timings [s].

    ``decision_time_s`` is the closed loop's wall time divided by the number of
    decisions (it includes the filter and simulation, a few percent of the work).
    ``compile_time_s`` is the time spent tracing, lowering and compiling the
    executable that ran (0 when it was loaded from the program store instead);
    ``load_time_s`` is the time spent loading it from the program store
    (:func:`set_compile_hook`; 0 when it was compiled), and ``loaded_from_cache`` says
    which of the two happened. ``compiled_now`` is False when no program was built in
    this call: it came from the in-process cache (same shapes and config earlier in
    this process; the timings are then those of the first call) or from the store.
    """

    trajectory: Trajectory
    compile_time_s: float
    run_time_s: float
    decisions: int
    compiled_now: bool = True
    load_time_s: float = 0.0
    loaded_from_cache: bool = False

    @property
    def decision_time_s(self) -> float:
        return self.run_time_s / max(self.decisions, 1)


def _signature(fn, args, config):
    leaves = jax.tree.leaves(args)
    return (
        getattr(fn, "__name__", repr(fn)),
        id(fn),
        config,
        motions.version(),
        tuple((x.shape, str(x.dtype)) for x in leaves),
        jax.tree.structure(args),
    )


#: The program hook (:func:`set_compile_hook`): ``hook(fn, args, config)`` returns
#: ``(executable, compiled_now)`` or ``None`` (then the program is lowered and compiled
#: here). The command line installs the program store of
#: :mod:`igtrack_jax.app.exe_cache` through it.
_HOOK = None


def set_compile_hook(hook) -> object:
    """Install ``hook`` (``None``: none) for :func:`compiled`; returns the previous one.

    The one place the application reaches into compilation: ``hook(fn, args, config)``
    is asked first for every program not in the in-process cache and returns
    ``(executable, compiled_now)``, or ``None`` to let the engine lower and compile
    ``fn`` itself.
    """
    global _HOOK
    old, _HOOK = _HOOK, hook
    return old


class Program(NamedTuple):
    """An executable from :func:`program` and how it was obtained [s].

    Attributes:
      executable: the compiled program.
      compile_time_s: time spent tracing, lowering and compiling it (0 when it was
        loaded from the program store).
      load_time_s: time spent loading it from the program store (0 when it was
        compiled). The store's programs still pass through XLA's compiler, which
        JAX's persistent compilation cache (on wherever the store is) normally
        answers from disk.
      compiled_now: whether it was traced and compiled in this call.
      loaded_from_cache: whether it was loaded from the program store (in this call
        or, for an in-process cache hit, when it first entered the process).
    """

    executable: Any
    compile_time_s: float
    load_time_s: float
    compiled_now: bool
    loaded_from_cache: bool


def program(fn, args, config: Config | None = None) -> Program:
    """AOT-compile the jitted ``fn`` for ``args`` (and the static ``config=config``
    keyword, unless ``None``), or load it: a :class:`Program`.

    A second call with the same function, shapes and config returns the cached
    executable with its original timings and ``compiled_now = False``. With a hook
    installed (:func:`set_compile_hook`, e.g. the command line's program store), the
    hook is asked first; a program it loads reports its load time as ``load_time_s``,
    a compile time of 0 and ``loaded_from_cache = True``.
    """
    key = _signature(fn, args, config)
    if key in _COMPILED:
        _COMPILED.move_to_end(key)
        found = _COMPILED[key]
        return found._replace(compiled_now=False)
    t0 = time.perf_counter()
    exe, now = None, True
    found = _HOOK(fn, args, config) if _HOOK is not None else None
    if found is not None:
        exe, now = found
    if exe is None:
        lowered = fn.lower(*args) if config is None else fn.lower(*args, config=config)
        exe = lowered.compile()
    dt = time.perf_counter() - t0
    out = Program(exe, dt if now else 0.0, 0.0 if now else dt, now, not now)
    _remember(key, out)
    return out


def compiled(fn, args, config: Config | None = None):
    """:func:`program` as ``(executable, compile_s, compiled_now)``.

    ``compile_s`` is the time spent tracing, lowering and compiling (its original
    value for an in-process cache hit, 0 for a program loaded from the store:
    :func:`program` gives the load time).
    """
    p = program(fn, args, config)
    return p.executable, p.compile_time_s, p.compiled_now


def compile_concurrently(jobs) -> float:
    """Compile several programs at the same time, one thread each (at most one per CPU).

    XLA compiles, and loads a program from JAX's persistent cache, with Python's
    global interpreter lock released, so on a multi-core host the programs overlap
    (a second ``igtrack plan`` of an ``ig`` and a ``kf`` problem loads its two
    planners in about 1.6 s instead of 2.1-2.5 s; docs/performance.md). The
    executables land in the cache of :func:`compiled`, so later :func:`call_compiled`
    calls with the same arguments find them; the programs are the same as if compiled
    one by one.

    Args:
      jobs: ``(fn, args, config)`` triples, as :func:`call_compiled` takes them.

    Returns:
      The wall time of the concurrent compilation [s] if any program was traced and
      compiled now (``compiled_now``); 0 if every one was already cached in this
      process or came from the program store.
    """
    todo, seen = [], set()
    for fn, args, config in jobs:
        args = _as_arrays(args)
        key = _signature(fn, args, config)
        if key not in _COMPILED and key not in seen:
            seen.add(key)
            todo.append((fn, args, config))
    if not todo:
        return 0.0
    t0 = time.perf_counter()
    pool = ThreadPoolExecutor(min(len(todo), os.cpu_count() or 1))
    futures = [pool.submit(compiled, *job) for job in todo]
    try:
        results = [f.result() for f in futures]
    except Exception:  # a failed compilation: the others end first, then it is raised
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    except BaseException:
        # An interrupt returns at once: the programs not started are dropped; those in
        # progress cannot be stopped and finish in their threads (the command line ends
        # the process without tearing down the XLA client they use: docs/reliability.md).
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    wall = time.perf_counter() - t0
    return wall if any(now for _, _, now in results) else 0.0


def _as_arrays(tree):
    """Leaves as JAX arrays (``Params()`` defaults are Python floats)."""
    return jax.tree.map(jnp.asarray, tree)


class Timing(NamedTuple):
    """Timings of one :func:`call_compiled` [s] (the first and the last two fields as
    in :class:`Program`)."""

    compile_time_s: float
    run_time_s: float
    compiled_now: bool
    load_time_s: float = 0.0
    loaded_from_cache: bool = False


def call_compiled(fn, args, config: Config | None = None):
    """Compile ``fn`` for ``args`` once (:func:`compiled`), call it, time it.

    The one compile-and-time path of the package: the runners, the batched
    planning service, the studies and the benchmark all go through it.

    Returns:
      ``(out, Timing)``; ``out`` is the (blocked-on) output of the executable.
    """
    args = _as_arrays(args)
    p = program(fn, args, config)
    t0 = time.perf_counter()
    out = jax.block_until_ready(p.executable(*args))
    run_s = time.perf_counter() - t0
    return out, Timing(p.compile_time_s, run_s, p.compiled_now, p.load_time_s, p.loaded_from_cache)


def _run(fn, args, config, decisions, context: str) -> RunOutput:
    out, t = call_compiled(fn, args, config)
    traj = jax.tree.map(np.asarray, out)
    check_finite(traj, context)  # loud: a NaN or inf never leaves the engine
    return RunOutput(
        traj,
        t.compile_time_s,
        t.run_time_s,
        decisions,
        t.compiled_now,
        t.load_time_s,
        t.loaded_from_cache,
    )


def _leading(tree) -> int:
    sizes = {int(np.shape(x)[0]) if np.ndim(x) else None for x in jax.tree.leaves(tree)}
    if None in sizes or len(sizes) != 1:
        raise ValidationError(
            "grid",
            "every leaf of the stacked scenarios and params must "
            f"have the same leading grid axis; got sizes {sorted(map(str, sizes))}",
        )
    return sizes.pop()


def run(
    scenario: Scenario, params: Params, config: Config, *, seed: int = 0, horizon: int | None = None
) -> RunOutput:
    """All ``config.trials`` trials of one configuration in one compiled call.

    Args:
      scenario: initial conditions and truth motion (:func:`~igtrack_jax.group_scenario`).
      params: model parameters (:func:`~igtrack_jax.group_params`).
      config: static settings (objective, filter, sizes, planner).
      seed: integer seed of the trial keys.
      horizon: active horizon ``<= config.max_horizon``; default the maximum.

    Returns:
      :class:`RunOutput` with NumPy arrays of shape ``(N, K, ...)``.

    Raises:
      ValidationError: (a ``ValueError``) naming the bad field, before any work.
      NonFiniteError: (a ``FloatingPointError``) if the trajectory holds a NaN
        or an infinity, naming the first trial, step and field.
    """
    warn_if_float32()
    validate_config(config)
    validate_scenario(scenario)
    validate_params(params)
    check_seed(seed)
    h = config.max_horizon if horizon is None else check_horizon_within(horizon, config.max_horizon)
    keys = trial_keys(seed, config.trials)
    args = (keys, scenario, params, jnp.asarray(h))
    return _run(
        simulate_batch_jit,
        args,
        config,
        config.trials * config.steps,
        f"objective {config.objective}, H = {h}, seed {seed}",
    )


def run_grid(
    scenarios: Scenario, params: Params, horizons, config: Config, *, seed: int = 0
) -> RunOutput:
    """A grid of configurations in one compiled call (leading axis ``G`` on every
    leaf of ``scenarios`` and ``params``, and on ``horizons``; build them with
    :func:`igtrack_jax.scenarios.stack`), arrays ``(G, N, K, ...)``.
    Every configuration uses the same trial keys (common random numbers).

    Raises:
      ValidationError: naming the bad field, before any work.
      NonFiniteError: if the trajectory holds a NaN or an infinity (the grid
        point, trial, step and field of the first one).
    """
    warn_if_float32()
    validate_config(config)
    validate_scenario(scenarios)
    validate_params(params)
    check_seed(seed)
    horizons = np.asarray(horizons)
    if horizons.ndim != 1 or not np.issubdtype(horizons.dtype, np.integer):
        raise ValidationError("horizons", f"must be a 1-D integer array, got {horizons!r}")
    if horizons.size and not (1 <= horizons.min() and horizons.max() <= config.max_horizon):
        raise ValidationError(
            "horizons",
            f"must lie in [1, max_horizon = {config.max_horizon}], got {horizons.tolist()}",
        )
    G = _leading((scenarios, params))
    if horizons.shape[0] != G:
        raise ValidationError(
            "horizons", f"must have the grid's length {G}, got {horizons.shape[0]}"
        )
    keys = trial_keys(seed, config.trials)
    args = (keys, scenarios, params, jnp.asarray(horizons))
    return _run(
        simulate_grid_jit,
        args,
        config,
        G * config.trials * config.steps,
        f"objective {config.objective}, horizons {horizons.tolist()}, seed {seed}",
    )


# --------------------------------------------------------------------------- batched service


class PlanProblem(NamedTuple):
    """One planning problem for :func:`solve_problems` (``igtrack plan``).

    Attributes:
      objective: objective name.
      horizon: planning horizon ``H`` [steps].
      uav_state: ``(x, y, v, theta)`` [m, m, m/s, rad], (4,).
      target_mean: ``(x, y, vx, vy)`` [m, m/s], (4,).
      target_cov: (4, 4) symmetric positive definite.
      params: the model parameters.
      warm_start: ``(H, 2)`` actions ``(a, phi)`` to start from, or ``None`` (zeros).
    """

    objective: str
    horizon: int
    uav_state: Any
    target_mean: Any
    target_cov: Any
    params: Params
    warm_start: Any = None


class PlanSolution(NamedTuple):
    """What :func:`solve_problems` returns.

    Attributes:
      actions: per problem, an ``(H, 2)`` NumPy array of actions ``(a, phi)``.
      values: per problem, the objective value ``J`` of its actions.
      time_s: summed wall time of the solves [s], compilation excluded.
      compile_time_s: wall time spent compiling in this call [s] (the groups' programs
        compile at the same time; 0 when every one was cached in this process or
        loaded from the program store).
    """

    actions: list
    values: list
    time_s: float
    compile_time_s: float


def solve_problems(problems, *, planner: PlannerConfig = PlannerConfig()) -> PlanSolution:
    """Solve many problems: one compiled, batched call per (objective, horizon).

    Problems are grouped by objective and horizon, stacked (parameters
    included, so each problem keeps its own) and solved by
    :func:`~igtrack_jax.planner.decide_many_jit` compiled once per group (cached in-process by
    :func:`compiled`). Results come back in input order.

    Args:
      problems: a sequence of :class:`PlanProblem`.
      planner: the planner settings shared by all problems.

    Raises:
      ValidationError: naming ``problems[i].<field>``.
    """
    warn_if_float32()
    problems = list(problems)
    if not problems:
        raise ValidationError("problems", "must not be empty")
    batches: dict[tuple[str, int], list[int]] = {}
    for i, p in enumerate(problems):
        try:
            validate_config(Config(objective=p.objective, max_horizon=check_horizon(p.horizon)))
            validate_params(p.params)
            check_uav_state(p.uav_state)
            check_target_state(p.target_mean)
            check_covariance_matrix(p.target_cov, "target_cov")
            if p.warm_start is not None and np.shape(p.warm_start) != (p.horizon, 2):
                raise ValidationError(
                    "warm_start", f"must have shape ({p.horizon}, 2), got {np.shape(p.warm_start)}"
                )
        except ValidationError as err:
            raise err.within(f"problems[{i}]") from None
        batches.setdefault((p.objective, int(p.horizon)), []).append(i)
    actions: list = [None] * len(problems)
    values: list = [None] * len(problems)
    solve_s = 0.0
    f64 = np.float64
    jobs = []
    for (objective, H), idx in batches.items():
        # stacked on the host with NumPy: no small eager JAX programs to trace and compile
        batch = [problems[i] for i in idx]
        warm = np.stack(
            [np.zeros((H, 2)) if p.warm_start is None else np.asarray(p.warm_start) for p in batch]
        )
        args = (
            np.stack([np.asarray(p.target_mean) for p in batch]).astype(f64),
            np.stack([np.asarray(p.target_cov) for p in batch]).astype(f64),
            np.stack([np.asarray(p.uav_state) for p in batch]).astype(f64),
            warm.astype(f64),
            np.asarray(H),
            jax.tree.map(
                lambda *xs: np.stack([np.asarray(x) for x in xs]), *[p.params for p in batch]
            ),
        )
        jobs.append(
            (
                idx,
                H,
                (
                    decide_many_jit,
                    args,
                    Config(objective=objective, max_horizon=H, planner=planner),
                ),
            )
        )
    # every group's planner compiled (or loaded) at once, then the groups solved in turn
    compile_s = compile_concurrently([job for _, _, job in jobs])
    for idx, H, job in jobs:
        out, timing = call_compiled(*job)
        solve_s += timing.run_time_s
        acts, vals = np.asarray(out.actions), np.asarray(out.value)
        for j, i in enumerate(idx):
            actions[i] = acts[j, :H]
            values[i] = float(vals[j])
    return PlanSolution(actions, values, solve_s, compile_s)
