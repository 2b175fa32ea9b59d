"""The host side of the core: compile a configuration once (AOT), run it, time it.

The public entry points :func:`run` and :func:`run_grid` check their inputs
(:mod:`igtrack_jax.params`'s validators) before any work, and their outputs
after it: a non-finite number anywhere in the finished trajectory raises
:class:`~igtrack_jax.finite.NonFiniteError` naming the trial, the step and the
field where it first appeared (:func:`igtrack_jax.finite.first_nonfinite`).

Compile time is measured apart from run time by lowering and compiling the jitted
closed loop explicitly (``jax.jit(...).lower(...).compile()``); the compiled
executable is cached per (shapes, config), so repeated runs do not recompile.

Across processes, a *program store* (:func:`set_executable_store`; the command line
installs one on disk) is asked for a program before it is traced and lowered, under a
:func:`stable_key` that names everything the program depends on (the function, the
static config, argument shapes, dtypes and shardings, the source of this package, the
JAX version, the backend and its devices). Programs go through ``jax.export``: a new
one is exported (traced and lowered once) and handed to the store, a stored one is
deserialised, and either is compiled through ``jax.jit(exported.call)``, so that JAX's
persistent compilation cache, keyed by the same module, turns a second process's
compilation into a load. A program that runs user code (an objective or a filter
registered from outside this package) or spans several devices has no stable key and
is compiled as usual. JAX's persistent cache alone would skip only XLA's compilation;
tracing and lowering the planner take most of a compilation on the CPU.
"""

from __future__ import annotations

import hashlib
import os
import platform
import statistics
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
from jax import export

from igtrack_jax.finite import check_finite
from igtrack_jax import motions
from igtrack_jax.errors import check_horizon_within
from igtrack_jax.kalman import FILTERS
from igtrack_jax.objectives import OBJECTIVES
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
from igtrack_jax.planner import decide_jit, decide_many_jit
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


def _remember(key, value) -> None:
    _COMPILED[key] = value
    _COMPILED.move_to_end(key)
    while len(_COMPILED) > CACHE_SIZE:
        _COMPILED.popitem(last=False)


class RunOutput(NamedTuple):
    """A finished batch: NumPy arrays plus timings [s].

    ``decision_time_s`` is the closed loop's wall time divided by the number of
    decisions (it includes the filter and simulation, a few percent of the work).
    ``compile_time_s`` is the compile time of the executable that ran;
    ``compiled_now`` is False when it came from the cache (same shapes and
    config earlier in this process), so no compilation happened in this call.
    """

    trajectory: Trajectory
    compile_time_s: float
    run_time_s: float
    decisions: int
    compiled_now: bool = True

    @property
    def decision_time_s(self) -> float:
        return self.run_time_s / max(self.decisions, 1)


def _signature(fn, args, config):
    leaves = jax.tree.leaves(args)
    return (getattr(fn, "__name__", repr(fn)), id(fn), config, motions.version(),
            tuple((x.shape, str(x.dtype)) for x in leaves), jax.tree.structure(args))


class ExecutableStore(Protocol):
    """Keeps exported programs (``jax.export.Exported``) between processes (see the
    module docstring)."""

    def load(self, key: str) -> Any | None:
        """The ``jax.export.Exported`` saved under ``key``, or ``None``."""

    def save(self, key: str, exported: Any) -> None:
        """Keep ``exported`` under ``key``."""


_STORE: ExecutableStore | None = None
_SOURCE_HASH: str | None = None


def set_executable_store(store: ExecutableStore | None) -> ExecutableStore | None:
    """Install ``store`` (``None``: none) for :func:`compiled`; returns the previous one."""
    global _STORE
    old, _STORE = _STORE, store
    return old


def _source_hash() -> str:
    """SHA-256 of this package's Python sources (any change invalidates stored programs)."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


def _runs_user_code(fn, config) -> bool:
    """Whether the program may run code from outside this package: a function, or a
    registered objective, filter or target motion (every registered motion is in
    every closed-loop program), defined elsewhere."""
    def outside(f) -> bool:
        f = getattr(f, "__wrapped__", f)
        return not str(getattr(f, "__module__", "") or "").startswith("igtrack_jax")

    if outside(fn) or any(outside(m.step) for m in motions.MOTIONS.values()):
        return True
    cfg = config if isinstance(config, Config) else getattr(config, "config", None)
    if not isinstance(cfg, Config):
        return config is not None and not isinstance(config, tuple)
    try:
        obj, filt = OBJECTIVES.get(cfg.objective), FILTERS.get(cfg.filter)
    except Exception:  # noqa: BLE001 - an unknown name fails later, with its own message
        return True
    return outside(obj.fn) or outside(filt.predict) or outside(filt.update)


def stable_key(fn, args, config=None) -> str | None:
    """A key for ``fn`` compiled for ``args`` (and ``config``) that is the same in every
    process that would compile the same program; ``None`` when the program runs user
    code (:func:`_runs_user_code`) or spans several processes."""
    if jax.process_count() > 1 or _runs_user_code(fn, config):
        return None
    leaves = jax.tree.leaves(args)
    if any(len(getattr(getattr(x, "sharding", None), "device_set", ())) > 1 for x in leaves):
        return None
    dev = jax.devices()
    parts = (
        f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', repr(fn))}",
        repr(config), tuple(m.name for m in motions.in_order()),
        tuple((tuple(np.shape(x)), str(np.asarray(x).dtype) if not hasattr(x, "dtype")
               else str(x.dtype), str(getattr(x, "sharding", None))) for x in leaves),
        str(jax.tree.structure(args)),
        _source_hash(), jax.__version__, getattr(jaxlib, "__version__", ""),
        jax.default_backend(), tuple(f"{d.platform}:{d.id}:{getattr(d, 'device_kind', '')}"
                                     for d in dev),
        bool(jax.config.jax_enable_x64), str(jax.config.jax_default_matmul_precision),
    )
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:40]


def compiled(fn, args, config: Config | None = None):
    """AOT-compile the jitted ``fn`` for ``args`` (and the static ``config=config``
    keyword, unless ``None``).

    Returns ``(executable, compile_s, compiled_now)``; a second call with the
    same function, shapes and config returns the cached executable, its
    original compile time and ``compiled_now = False``. With a program store
    installed (:func:`set_executable_store`), a program another process exported is
    loaded from it instead of being traced and lowered (``compile_s`` is then the
    load and compile-cache time, ``compiled_now = False``), and a new one is exported
    and saved to it.
    """
    key = _signature(fn, args, config)
    if key in _COMPILED:
        _COMPILED.move_to_end(key)
        exe, dt = _COMPILED[key]
        return exe, dt, False
    t0 = time.perf_counter()
    skey = stable_key(fn, args, config) if _STORE is not None else None
    exe, now = None, True
    if skey is not None:
        exe, now = _compile_exported(fn, args, config, skey)
    if exe is None:
        lowered = fn.lower(*args) if config is None else fn.lower(*args, config=config)
        exe = lowered.compile()
    dt = time.perf_counter() - t0
    _remember(key, (exe, dt))
    return exe, dt, now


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


def _compile_exported(fn, args, config, skey: str):
    """Compile through ``jax.export`` with the store: ``(executable, exported_now)``,
    or ``(None, True)`` if the program cannot be exported (then it is compiled as usual)."""
    exported = _STORE.load(skey)
    now = exported is None
    try:
        if exported is None:
            kwargs = {} if config is None else {"config": config}
            exported = export.export(fn)(*args, **kwargs)
        exe = jax.jit(exported.call).lower(*args).compile()
    except Exception:  # noqa: BLE001 - e.g. a program jax.export cannot express
        return None, True
    if now:
        _STORE.save(skey, exported)
    return exe, now


def time_calls(call, calls: int, warmup: int) -> tuple[float, list[float]]:
    """Time ``call(i)`` (which must block until its result is ready).

    Returns the first call's wall time (compilation included) and the wall times
    of ``calls`` further calls made after ``warmup`` untimed ones [s].
    """
    t0 = time.perf_counter()
    call(0)
    first = time.perf_counter() - t0
    for i in range(warmup):
        call(i)
    times = []
    for i in range(calls):
        t0 = time.perf_counter()
        call(i)
        times.append(time.perf_counter() - t0)
    return first, times


def machine_info() -> dict:
    """Where numbers were measured: platform, CPUs, library versions, JAX devices, dtype."""
    dev = jax.devices()[0]
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax_version": jax.__version__,
        "jaxlib_version": getattr(jaxlib, "__version__", "unknown"),
        "numpy_version": np.__version__,
        "backend": jax.default_backend(),
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', str(dev))}",
        "devices": [str(d) for d in jax.devices()],
        "device_count": jax.device_count(),
        "dtype": str(jnp.zeros(()).dtype),
        "x64": bool(jax.config.jax_enable_x64),
    }


def _as_arrays(tree):
    """Leaves as JAX arrays (``Params()`` defaults are Python floats)."""
    return jax.tree.map(jnp.asarray, tree)


class Timing(NamedTuple):
    """Timings of one :func:`call_compiled` [s]."""

    compile_time_s: float
    run_time_s: float
    compiled_now: bool


def call_compiled(fn, args, config: Config | None = None):
    """Compile ``fn`` for ``args`` once (:func:`compiled`), call it, time it.

    The one compile-and-time path of the package: the runners, the batched
    planning service, the studies and the benchmark all go through it.

    Returns:
      ``(out, Timing)``; ``out`` is the (blocked-on) output of the executable.
    """
    args = _as_arrays(args)
    exe, compile_s, now = compiled(fn, args, config)
    t0 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    return out, Timing(compile_s, time.perf_counter() - t0, now)


def _run(fn, args, config, decisions, context: str) -> RunOutput:
    out, t = call_compiled(fn, args, config)
    traj = jax.tree.map(np.asarray, out)
    check_finite(traj, context)  # loud: a NaN or inf never leaves the engine
    return RunOutput(traj, t.compile_time_s, t.run_time_s, decisions, t.compiled_now)


def _leading(tree) -> int:
    sizes = {int(np.shape(x)[0]) if np.ndim(x) else None for x in jax.tree.leaves(tree)}
    if None in sizes or len(sizes) != 1:
        raise ValidationError("grid", "every leaf of the stacked scenarios and params must "
                                      f"have the same leading grid axis; got sizes {sorted(map(str, sizes))}")
    return sizes.pop()


def run(scenario: Scenario, params: Params, config: Config, *, seed: int = 0,
        horizon: int | None = None) -> RunOutput:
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
    validate_config(config)
    validate_scenario(scenario)
    validate_params(params)
    check_seed(seed)
    h = config.max_horizon if horizon is None else check_horizon_within(horizon, config.max_horizon)
    keys = trial_keys(seed, config.trials)
    args = (keys, scenario, params, jnp.asarray(h))
    return _run(simulate_batch_jit, args, config, config.trials * config.steps,
                f"objective {config.objective}, H = {h}, seed {seed}")


def run_grid(scenarios: Scenario, params: Params, horizons, config: Config, *,
             seed: int = 0) -> RunOutput:
    """A grid of configurations in one compiled call (leading axis ``G`` on every
    leaf of ``scenarios`` and ``params``, and on ``horizons``; build them with
    :func:`igtrack_jax.scenarios.stack`), arrays ``(G, N, K, ...)``.
    Every configuration uses the same trial keys (common random numbers).

    Raises:
      ValidationError: naming the bad field, before any work.
      NonFiniteError: if the trajectory holds a NaN or an infinity (the grid
        point, trial, step and field of the first one).
    """
    validate_config(config)
    validate_scenario(scenarios)
    validate_params(params)
    check_seed(seed)
    horizons = np.asarray(horizons)
    if horizons.ndim != 1 or not np.issubdtype(horizons.dtype, np.integer):
        raise ValidationError("horizons", f"must be a 1-D integer array, got {horizons!r}")
    if horizons.size and not (1 <= horizons.min() and horizons.max() <= config.max_horizon):
        raise ValidationError("horizons", f"must lie in [1, max_horizon = {config.max_horizon}], "
                                          f"got {horizons.tolist()}")
    G = _leading((scenarios, params))
    if horizons.shape[0] != G:
        raise ValidationError("horizons", f"must have the grid's length {G}, got {horizons.shape[0]}")
    keys = trial_keys(seed, config.trials)
    args = (keys, scenarios, params, jnp.asarray(horizons))
    return _run(simulate_grid_jit, args, config, G * config.trials * config.steps,
                f"objective {config.objective}, horizons {horizons.tolist()}, seed {seed}")


def time_compiled(fn, args, repeats: int, config: Config | None = None):
    """Compile ``fn`` once (:func:`compiled`), then time ``repeats`` warm calls.

    Returns:
      ``(compile_s, median_call_s, out)``.
    """
    args = _as_arrays(args)
    exe, compile_s, _ = compiled(fn, args, config)
    last = []

    def call(_i):
        last[:] = [jax.block_until_ready(exe(*args))]

    _, times = time_calls(call, repeats, 0)
    return compile_s, statistics.median(times), last[0]


def decision_latency(beliefs, params: Params, config: Config, *, calls: int,
                     warmup: int, horizon: int | None = None) -> dict:
    """Wall time of single warm decisions, the one latency measurement.

    Each call is one :func:`igtrack_jax.planner.decide_jit` on one belief (cycling
    through ``beliefs``), zero warm start, timed with ``block_until_ready``; the
    first call (compilation, through :func:`compiled`, so a program store is asked
    first) is timed apart and ``warmup`` untimed calls follow it.

    Args:
      beliefs: a sequence of ``(mean (4,), cov (4, 4), uav_state (4,))``.
      params: the problem's parameters.
      config: the problem's static settings.
      calls: timed calls.
      warmup: untimed calls after the first.
      horizon: active horizon; default ``config.max_horizon``.

    Returns:
      ``{"calls", "distinct_beliefs", "median_s", "p90_s", "mean_s", "min_s",
      "max_s", "first_call_s"}`` [s].
    """
    validate_config(config)
    beliefs = [tuple(jnp.asarray(x) for x in b) for b in beliefs]
    warm = jnp.zeros((config.max_horizon, 2), beliefs[0][0].dtype)
    h = jnp.asarray(config.max_horizon if horizon is None else horizon)
    params = _as_arrays(params)
    exe = None

    def call(i):
        nonlocal exe
        m, P, s = beliefs[i % len(beliefs)]
        args = (m, P, s, warm, h, params)
        if exe is None:
            exe = compiled(decide_jit, args, config)[0]
        return jax.block_until_ready(exe(*args))

    first, times = time_calls(call, calls, warmup)
    return {
        "calls": int(calls), "distinct_beliefs": len(beliefs),
        "median_s": statistics.median(times), "p90_s": float(np.percentile(times, 90)),
        "mean_s": statistics.fmean(times), "min_s": min(times), "max_s": max(times),
        "first_call_s": first,
    }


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
                raise ValidationError("warm_start", f"must have shape ({p.horizon}, 2), "
                                                    f"got {np.shape(p.warm_start)}")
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
        warm = np.stack([np.zeros((H, 2)) if p.warm_start is None else np.asarray(p.warm_start)
                         for p in batch])
        args = (
            np.stack([np.asarray(p.target_mean) for p in batch]).astype(f64),
            np.stack([np.asarray(p.target_cov) for p in batch]).astype(f64),
            np.stack([np.asarray(p.uav_state) for p in batch]).astype(f64),
            warm.astype(f64),
            np.asarray(H),
            jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]),
                         *[p.params for p in batch]),
        )
        jobs.append((idx, H, (decide_many_jit, args,
                           Config(objective=objective, max_horizon=H, planner=planner))))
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
