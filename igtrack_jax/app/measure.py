"""Timing helpers and machine information for the studies and the benchmark.

The engine times each compiled call it makes (:func:`igtrack_jax.engine.call_compiled`);
what the studies and the benchmark add on top -- repeated warm calls, the latency of
single decisions, where the numbers were measured -- lives here, in the application.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np

from igtrack_jax.engine import _as_arrays, compiled
from igtrack_jax.params import Config, Params
from igtrack_jax.planner import decide_jit
from igtrack_jax.validation import validate_config

__all__ = ["time_calls", "machine_info", "time_compiled", "decision_latency"]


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


def decision_latency(
    beliefs, params: Params, config: Config, *, calls: int, warmup: int, horizon: int | None = None
) -> dict:
    """Wall time of single warm decisions, the one latency measurement.

    Each call is one :func:`igtrack_jax.planner.decide_jit` on one belief (cycling
    through ``beliefs``), zero warm start, timed with ``block_until_ready``; the
    first call (compilation, through :func:`igtrack_jax.engine.compiled`, so a program
    store is asked first) is timed apart and ``warmup`` untimed calls follow it.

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
        "calls": int(calls),
        "distinct_beliefs": len(beliefs),
        "median_s": statistics.median(times),
        "p90_s": float(np.percentile(times, 90)),
        "mean_s": statistics.fmean(times),
        "min_s": min(times),
        "max_s": max(times),
        "first_call_s": first,
    }
