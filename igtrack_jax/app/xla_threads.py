"""How many threads XLA:CPU's runtime gets: by default one per CPU device.

XLA:CPU runs a compiled program as a graph of small kernels ("thunks") and hands
independent ones to a thread pool with one thread per schedulable CPU. The engine's
closed loop is about 37,000 kernels per step, each on a few hundred lanes, so on a
small machine the second thread mostly waits and steals work: on the 2-core machine
of docs/performance.md (tenth round) the default planner made 23,800-24,900 IG
decisions per second with one thread against 14,300-17,000 with two, in 40-42 instead of
75-85 us of CPU time per decision. The results are the same bit for bit: the threads
change only who runs a kernel, not what it computes, now that the filter's products no
longer go through a library that splits them by thread (:func:`igtrack_jax.kalman.matmul`).

JAX offers no setting for the size of that pool: XLA sizes it from the CPUs the
process may run on (its affinity mask) when JAX creates the CPU backend. So
:func:`limit_threads` wraps JAX's CPU backend factory: while the backend is being
created, the calling thread may run on ``threads`` CPUs only; right after, that thread
and every thread the backend started may run on all of them again. Nothing is pinned
to a CPU afterwards, so several processes side by side are scheduled as usual.

The command line calls :func:`limit_threads` before any JAX computation. The
environment variable :data:`ENV` overrides it: ``IGTRACK_XLA_THREADS=all`` keeps
XLA's own pool (one thread per CPU), ``IGTRACK_XLA_THREADS=N`` asks for ``N``. With
several CPU devices (``XLA_FLAGS=--xla_force_host_platform_device_count=D`` or
``jax_num_cpu_devices``) the default is ``D`` threads, so that the devices still run
at the same time. A script can call :func:`limit_threads` itself, before its first JAX
computation. Linux only (elsewhere nothing changes); this uses JAX's backend registry,
which is not public API: if it is missing, nothing changes either.
"""

from __future__ import annotations

import dataclasses
import os
import re

#: Environment variable: ``all`` (XLA's own pool) or a thread count ``N >= 1``.
ENV = "IGTRACK_XLA_THREADS"

_state = {"installed": False, "threads": None, "applied": None}


def requested_threads(environ=None) -> int | None:
    """The thread count :data:`ENV` asks for: ``None`` when unset or empty (the
    default, one per CPU device), ``0`` for ``all`` (XLA's own pool), else ``N``.

    Raises:
      ValueError: naming :data:`ENV`, for any other value.
    """
    value = (os.environ if environ is None else environ).get(ENV, "").strip()
    if value == "":
        return None
    if value.lower() == "all":
        return 0
    if value.isdigit() and int(value) >= 1:
        return int(value)
    raise ValueError(f"{ENV}: must be 'all' or a whole number >= 1, got {value!r}")


def cpu_device_count() -> int:
    """The number of CPU devices JAX will create: ``jax_num_cpu_devices`` if set, else
    ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``, else 1."""
    import jax

    n = int(getattr(jax.config, "jax_num_cpu_devices", -1) or -1)
    if n >= 1:
        return n
    m = re.search(r"--xla_force_host_platform_device_count=(\d+)", os.environ.get("XLA_FLAGS", ""))
    return max(1, int(m.group(1))) if m else 1


def _threads() -> set[int]:
    return {int(t) for t in os.listdir("/proc/self/task")}


def _create_with(factory, threads: int | None):
    """Call JAX's CPU backend ``factory`` with the affinity narrowed to ``threads`` CPUs
    (``None``: one per CPU device), then widen it again for every thread it started."""
    allowed = os.sched_getaffinity(0)
    n = cpu_device_count() if threads is None else threads
    if n == 0 or n >= len(allowed):  # XLA's own pool (one thread per CPU)
        _state["applied"] = len(allowed)
        return factory()
    before = _threads()
    os.sched_setaffinity(0, set(sorted(allowed)[:n]))
    try:
        return factory()
    finally:
        os.sched_setaffinity(0, allowed)
        for tid in _threads() - before:
            try:
                os.sched_setaffinity(tid, allowed)
            except OSError:  # the thread has already ended
                pass
        _state["applied"] = n


def limit_threads(threads: int | None = None) -> bool:
    """Give XLA:CPU's runtime ``threads`` threads when JAX creates its CPU backend.

    Args:
      threads: ``None`` for one per CPU device (:func:`cpu_device_count`), ``0`` for
        XLA's own choice (one per CPU), else the count (at most the CPUs the process
        may use).

    Returns:
      ``True`` if the limit will apply; ``False`` when it cannot: not Linux, JAX's
      backend registry has no CPU factory, or the CPU backend already exists (call
      this before the first JAX computation).
    """
    if not hasattr(os, "sched_setaffinity") or not os.path.isdir("/proc/self/task"):
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:
        return False
    registry = getattr(xla_bridge, "_backend_factories", None)
    if not isinstance(registry, dict) or "cpu" not in registry or getattr(xla_bridge, "_backends", None):
        return False
    _state["threads"] = threads
    if not _state["installed"]:
        reg = registry["cpu"]
        original = reg.factory

        def factory(*args, **kwargs):
            return _create_with(lambda: original(*args, **kwargs), _state["threads"])

        registry["cpu"] = dataclasses.replace(reg, factory=factory)
        _state["installed"] = True
    return True


def applied_threads() -> int | None:
    """The size of the thread pool the CPU backend was created with through
    :func:`limit_threads` (the CPU count where XLA's own pool was kept); ``None`` if
    the backend was not created that way, or not yet."""
    return _state["applied"]
