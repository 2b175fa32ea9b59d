"""Thin convenience layer: compile a configuration once (AOT), run it, time it.

Compile time is measured apart from run time by lowering and compiling the jitted
closed loop explicitly (``jax.jit(...).lower(...).compile()``); the compiled
executable is cached per (shapes, config), so repeated runs do not recompile.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax.params import Config, Params, Scenario
from igtrack_jax.simulate import Trajectory, run_batch, run_grid, trial_keys

_COMPILED: dict = {}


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
    return (fn.__name__, config, tuple((x.shape, str(x.dtype)) for x in leaves),
            jax.tree.structure(args))


def compiled(fn, args, config: Config):
    """AOT-compile ``fn(*args, config=config)``.

    Returns ``(executable, compile_s, compiled_now)``; a second call with the
    same shapes and config returns the cached executable, its original compile
    time and ``compiled_now = False``.
    """
    key = _signature(fn, args, config)
    if key in _COMPILED:
        exe, dt = _COMPILED[key]
        return exe, dt, False
    t0 = time.perf_counter()
    exe = fn.lower(*args, config=config).compile()
    dt = time.perf_counter() - t0
    _COMPILED[key] = (exe, dt)
    return exe, dt, True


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
    import os
    import platform

    import jaxlib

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


def _run(fn, args, config, decisions) -> RunOutput:
    args = _as_arrays(args)
    exe, compile_s, now = compiled(fn, args, config)
    t0 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    run_s = time.perf_counter() - t0
    return RunOutput(jax.tree.map(np.asarray, out), compile_s, run_s, decisions, now)


def run(scenario: Scenario, params: Params, config: Config, *, seed: int = 0,
        horizon: int | None = None) -> RunOutput:
    """All ``config.trials`` trials of one configuration, arrays ``(N, K, ...)``."""
    h = config.max_horizon if horizon is None else horizon
    keys = trial_keys(seed, config.trials)
    args = (keys, scenario, params, jnp.asarray(h))
    return _run(run_batch, args, config, config.trials * config.steps)


def run_many(scenarios: Scenario, params: Params, horizons, config: Config, *,
             seed: int = 0) -> RunOutput:
    """A grid of configurations in one compiled call (leading axis ``G`` on
    ``scenarios``, ``params`` and ``horizons``), arrays ``(G, N, K, ...)``.
    Every configuration uses the same trial keys (common random numbers)."""
    keys = trial_keys(seed, config.trials)
    horizons = jnp.asarray(horizons)
    args = (keys, scenarios, params, horizons)
    return _run(run_grid, args, config, int(horizons.shape[0]) * config.trials * config.steps)
