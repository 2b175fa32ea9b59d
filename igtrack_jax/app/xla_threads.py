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
creating thread may run on (its affinity mask) when JAX creates the CPU backend. So
:func:`limit_threads` creates the backends itself, with public calls only: it narrows
the calling thread's affinity to ``threads`` CPUs (:func:`os.sched_setaffinity`),
calls :func:`jax.devices` (which creates every backend), then gives the calling
thread, and every thread started meanwhile, all the CPUs again (``/proc/self/task``).
Nothing is pinned to a CPU afterwards, so several processes side by side are scheduled
as usual.

The command line calls :func:`limit_threads` before the command runs, except when the
command joins ``jax.distributed`` (``--coordinator``, ``--num-processes``,
``--process-id`` or ``--distributed``): the backend must be created after the join,
and there XLA's own pool is kept. The environment variable :data:`ENV` overrides the
default: ``IGTRACK_XLA_THREADS=all`` keeps XLA's own pool (one thread per CPU),
``IGTRACK_XLA_THREADS=N`` asks for ``N``. With several CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=D`` or ``jax_num_cpu_devices``)
the default is ``D`` threads, so that the devices still run at the same time. A script
can call :func:`limit_threads` itself, before its first JAX computation (and after
:func:`jax.distributed.initialize`, if it uses it). Linux only: elsewhere nothing
changes.
"""

from __future__ import annotations

import os
import re

#: Environment variable: ``all`` (XLA's own pool) or a thread count ``N >= 1``.
ENV = "IGTRACK_XLA_THREADS"

#: The name XLA gives the threads of its CPU runtime pool (``/proc/self/task/*/comm``).
POOL_THREAD_NAME = "tf_XLAEigen"

_state = {"created": False, "applied": None}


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


def _tasks() -> set[int]:
    return {int(t) for t in os.listdir("/proc/self/task")}


def _name(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as fh:
            return fh.read().strip()
    except OSError:  # the thread has ended
        return ""


def pool_threads() -> int | None:
    """How many threads of XLA:CPU's runtime pool this process has now (threads named
    :data:`POOL_THREAD_NAME`): 0 before the CPU backend exists; ``None`` where threads
    cannot be listed (not Linux)."""
    if not os.path.isdir("/proc/self/task"):
        return None
    return sum(_name(t) == POOL_THREAD_NAME for t in _tasks())


def _widen(before: set[int], narrow: set[int], allowed: set[int]) -> None:
    """Give every thread started since ``before`` that runs on ``narrow`` all of
    ``allowed`` again (repeated: a new thread may itself have started one meanwhile)."""
    for _ in range(5):
        moved = 0
        for tid in _tasks() - before:
            try:
                if os.sched_getaffinity(tid) == narrow:
                    os.sched_setaffinity(tid, allowed)
                    moved += 1
            except OSError:  # the thread has already ended
                pass
        if not moved:
            return


def limit_threads(threads: int | None = None) -> bool:
    """Create JAX's backends now, XLA:CPU's runtime with ``threads`` threads.

    Args:
      threads: ``None`` for one per CPU device (:func:`cpu_device_count`), ``0`` for
        XLA's own choice (one per CPU), else the count (at most the CPUs the process
        may use).

    Returns:
      ``True`` if the backends were created here with that pool; ``False`` when the
      limit cannot apply: not Linux, or the CPU backend already exists (it was created
      by an earlier call or an earlier JAX computation; call this first, after
      :func:`jax.distributed.initialize` if the process joins it).
    """
    if (
        _state["created"]
        or not hasattr(os, "sched_setaffinity")
        or not os.path.isdir("/proc/self/task")
        or pool_threads()
    ):
        return False
    import jax

    allowed = os.sched_getaffinity(0)
    n = cpu_device_count() if threads is None else threads
    if n == 0 or n >= len(allowed):  # XLA's own pool (one thread per CPU)
        jax.devices()
        _state.update(created=True, applied=len(allowed))
        return True
    narrow = set(sorted(allowed)[:n])
    before = _tasks()
    os.sched_setaffinity(0, narrow)
    try:
        jax.devices()
    finally:
        os.sched_setaffinity(0, allowed)
        _widen(before, narrow, allowed)
    _state.update(created=True, applied=n)
    return True


def applied_threads() -> int | None:
    """The size of the thread pool :func:`limit_threads` created the CPU backend with
    (the CPU count where XLA's own pool was kept); ``None`` if the backend was not
    created that way."""
    return _state["applied"]
