"""A grid sweep on a Dask cluster: ``igtrack sweep --grid ... --dask-scheduler ADDRESS``.

Each chunk of the sweep (:func:`igtrack_jax.grid.chunk_tags`) is one Dask task, run
by :func:`compute_chunk` on whichever worker the scheduler picks. The task gets the
grid (its stacked NumPy points), the sizes and the chunk's tag, computes that chunk
with :func:`igtrack_jax.grid.run_chunks` (the program and inputs of a one-process
run, so the same arrays bit for bit) and **returns the arrays to the client**. The
client saves each chunk in its unit store (``DIR/.units/``) as soon as it arrives and,
once all are there, assembles the files with the code of a one-process run
(:func:`igtrack_jax.app.grid_sweep.assemble`): ``sweep.json``, ``sweep.csv`` and
``sweep.npz`` equal a one-process run's bit for bit except the timing fields.

Why the client saves (and not the workers): the workers need no shared file system
and no write access to the output; a chunk is saved once, by one process, atomically;
and a worker that dies mid-task leaves nothing behind: the scheduler runs its task
again on another worker (Dask's ``distributed.scheduler.allowed-failures``, 3 by
default: a chunk whose workers die more often than that fails the sweep with
:class:`ClusterError`). The arrays of a full-trajectory chunk (up to the 256 MiB of
:data:`igtrack_jax.grid.CHUNK_BYTES`) then travel through the cluster's network; a
``--metrics-only`` chunk is a few numbers per trial.

**Interrupted client.** The chunks saved so far stay in ``DIR/.units/``; the same
command with ``--resume`` submits only the others (the cluster may be another one).

**The grid travels once.** The sweep's settings are one small task (:func:`_job`)
that every chunk task depends on; Dask copies its result to each worker once, and
recomputes it if the workers that held it die.

**Compiled programs.** A worker compiles a chunk's program the first time it needs it
and keeps it for its later tasks. With ``--worker-cache DIR`` (``worker_cache=``), a
directory every worker can read and write, each worker turns on the package's compile
cache (:func:`igtrack_jax.app.exe_cache.enable_compile_cache`) in
``DIR/<machine key>`` (:func:`machine_key`: the JAX version, the backend, its devices
and, on a CPU, the processor model and its instruction-set flags), so a program is
compiled once per kind of machine and loaded (milliseconds of deserialising plus a
read of XLA's cache) by every other worker of that kind. To that end, with a shared
cache the client submits the first chunk of each (objective, filter) program alone
and the others once it is back: one worker compiles while the others wait, instead
of every worker compiling the same program at once. :class:`ChunkInfo` says which
task compiled.

**Settings.** Every worker uses float64 and the thread rule of the command line
(:func:`igtrack_jax.app.xla_threads.limit_threads`); the resolved device count of the
client (one CPU device unless more are forced) must be available on each worker. A
worker must import the same ``igtrack_jax`` (and any objective, filter or motion
registered from outside the package) as the client.

**Connecting.** :func:`connect` waits at most :data:`CONNECT_TIMEOUT_S` seconds
(``--dask-timeout``) for the scheduler, then fails with one line (exit status 2).
``distributed`` is an optional dependency: ``pip install "igtrack_jax[cluster]"``.
"""

from __future__ import annotations

import hashlib
import os
import platform
import re
import time
import uuid
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from igtrack_jax import grid as grid_mod
from igtrack_jax.finite import NonFinite, NonFiniteError
from igtrack_jax.params import ValidationError

__all__ = [
    "CONNECT_TIMEOUT_S",
    "ClusterError",
    "ChunkInfo",
    "DaskExecutor",
    "compute_chunk",
    "connect",
    "dask_grid_sweep",
    "machine_key",
    "worker_overhead",
]

#: How long :func:`connect` waits for the scheduler to answer [s].
CONNECT_TIMEOUT_S = 10.0

_ADDRESS = re.compile(r"^(?:(tcp|tls|inproc|ucx|ws|wss)://)?\[?[A-Za-z0-9_.:-]+\]?:(\d{1,5})$")


class ClusterError(RuntimeError):
    """The cluster could not finish a chunk (its workers died too often, or a task
    failed for a reason other than bad input or a non-finite number)."""


class ChunkInfo(NamedTuple):
    """What a worker reports with a chunk: ``pid`` and ``host`` of its process,
    ``task_s`` (the task's wall time on the worker: the grid taken apart, the program
    looked up or compiled, the chunk run, its arrays copied), ``run_s`` (the
    compiled call alone), ``compiled`` (whether this task traced and compiled the
    program: not when the worker already held it or loaded it from the shared cache)
    and ``compile_s`` (the time that took)."""

    pid: int
    host: str
    task_s: float
    run_s: float
    compiled: bool = False
    compile_s: float = 0.0


def machine_key() -> str:
    """A short name for the kind of machine a compiled program is valid on: SHA-256
    (first 12 hex digits) of the JAX and jaxlib versions, the backend, its device kinds
    and count and, on a CPU, the processor's model name and flags
    (``/proc/cpuinfo``), prefixed with the backend's name."""
    import jax
    import jaxlib

    devices = jax.local_devices()
    parts = [
        jax.__version__,
        jaxlib.__version__,
        jax.default_backend(),
        ",".join(sorted({d.device_kind for d in devices})),
        str(len(devices)),
        platform.machine(),
    ]
    if jax.default_backend() == "cpu":
        try:
            info = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
        except OSError:
            info = platform.processor()
        for field in ("model name", "flags"):
            m = re.search(rf"^{field}\s*:\s*(.*)$", info, re.M)
            parts.append(m.group(1).strip() if m else "")
    digest = hashlib.sha256("\n".join(parts).encode("utf-8")).hexdigest()[:12]
    return f"{jax.default_backend()}-{digest}"


# --------------------------------------------------------------------------- the worker side

_WORKER: dict[str, Any] = {"threads": False, "cache": None}


class _Capture:
    """A one-chunk :class:`~igtrack_jax.grid.ChunkStore`: finds nothing, keeps what is
    saved."""

    def __init__(self):
        self.arrays = None

    def load(self, tag):
        return None

    def save(self, tag, arrays):
        self.arrays = dict(arrays)


def _job(job: dict) -> dict:
    """The sweep's settings as a task result (so that Dask copies them to each worker
    once and can recompute them)."""
    return job


def _prepare_worker(cache: str | None) -> None:
    import jax

    from igtrack_jax.app import xla_threads

    jax.config.update("jax_enable_x64", True)
    if not _WORKER["threads"]:
        _WORKER["threads"] = True
        try:
            xla_threads.limit_threads(xla_threads.requested_threads())
        except ValueError:
            pass  # a bad IGTRACK_XLA_THREADS on the worker: XLA's own pool
    if cache is not None and _WORKER["cache"] != cache:
        from igtrack_jax.app.exe_cache import enable_compile_cache

        enable_compile_cache(Path(cache) / machine_key())
        _WORKER["cache"] = cache


def compute_chunk(job: dict, tag: dict, cache: str | None = None):
    """A Dask task: compute the chunk ``tag`` of the sweep ``job`` (the keyword arguments
    of :func:`igtrack_jax.grid.run_chunks` with the :class:`~igtrack_jax.grid.Grid`
    under ``grid``).

    Args:
      job: the sweep (picklable: NumPy arrays, numbers, strings).
      tag: the chunk, one of :func:`igtrack_jax.grid.chunk_tags`.
      cache: the shared compile-cache directory, or ``None``.

    Returns:
      ``("ok", arrays, ChunkInfo)``, or ``("nonfinite", where, context)`` /
      ``("invalid", field, message)`` for the client to raise (the package's errors
      are sent as plain values).
    """
    t0 = time.perf_counter()
    _prepare_worker(cache)
    store = _Capture()
    kwargs = {k: v for k, v in job.items() if k != "grid"}
    kwargs.update(objectives=[tag["objective"]], filters=[tag["filter"]])
    try:
        r = grid_mod.run_chunks(job["grid"], lambda t: t == tag, store, **kwargs)
    except NonFiniteError as e:
        return ("nonfinite", tuple(e.where), e.context)
    except ValidationError as e:
        return ("invalid", e.field, e.message)
    if store.arrays is None or r.computed != 1:
        return ("invalid", "chunk", f"no chunk {tag} in this sweep")
    arrays = store.arrays
    info = ChunkInfo(
        os.getpid(),
        platform.node(),
        time.perf_counter() - t0,
        float(arrays["run_time_s"]),
        bool(r.compiled_now),
        float(r.compile_time_s),
    )
    return ("ok", arrays, tuple(info))


# --------------------------------------------------------------------------- the client side


def _check_address(address: str) -> str:
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise ValidationError(
            "dask_scheduler", f"must read tcp://HOST:PORT (a Dask scheduler), got {address!r}"
        )
    port = int(_ADDRESS.match(address.strip()).group(2))
    if not 1 <= port <= 65535:
        raise ValidationError("dask_scheduler", f"the port must be in [1, 65535], got {port}")
    return address.strip()


def connect(address: str, timeout: float = CONNECT_TIMEOUT_S):
    """A ``distributed.Client`` of the scheduler at ``address`` (``tcp://HOST:PORT``).

    Raises:
      ValidationError: ``dask_scheduler``: a malformed address, ``distributed`` not
        installed, or no answer within ``timeout`` seconds.
    """
    address = _check_address(address)
    try:
        from distributed import Client
    except ImportError:
        raise ValidationError(
            "dask_scheduler",
            "needs the optional package distributed: pip install 'igtrack_jax[cluster]'",
        ) from None
    import logging

    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # the one error line below says it all
    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as e:
        raise ValidationError(
            "dask_scheduler",
            f"no Dask scheduler answered at {address} within {timeout:g} s "
            f"({' '.join(str(e).split()) or type(e).__name__})",
        ) from None
    finally:
        quiet.setLevel(level)


class DaskExecutor:
    """The ``executor`` of :func:`igtrack_jax.app.grid_sweep.grid_sweep` that runs the
    chunks on a Dask cluster (see the module docstring).

    Args:
      client: a ``distributed.Client``.
      worker_cache: the workers' shared compile-cache directory, or ``None``.
      progress: ``progress(done, total)`` after every chunk that is saved (``done``
        counts the chunks loaded from an earlier try too).
      quiet: no progress bar.

    Attributes:
      chunks: ``(tag, ChunkInfo)`` of each chunk the cluster computed, in arrival order.
      wall_time_s: the wall time from the first submission to the last chunk saved.
    """

    def __init__(self, client, *, worker_cache=None, progress=None, quiet: bool = True):
        self.client = client
        self.worker_cache = None if worker_cache is None else str(Path(worker_cache).resolve())
        self.progress = progress
        self.quiet = quiet
        self.chunks: list[tuple[dict, ChunkInfo]] = []
        self.wall_time_s = 0.0

    def __call__(self, store, tags: list[dict], job: dict) -> None:
        from distributed import as_completed

        from igtrack_jax.app.common import _progress

        todo = [(i, t) for i, t in enumerate(tags) if store.load(t) is None]
        total, done = len(tags), len(tags) - len(todo)
        t0 = time.perf_counter()
        with _progress(total, "chunks", self.quiet) as bar:
            bar.unit = "chunk"
            bar.n = done
            bar.refresh()
            if self.progress is not None:
                self.progress(done, total)
            if not todo:
                return
            # fresh task keys on every call: a key cancelled by an interrupted call may
            # still be known to the scheduler when the same process submits it again
            name = uuid.uuid4().hex[:12]
            job_f = self.client.submit(_job, job, key=f"igtrack-job-{name}", pure=False)
            # with a shared cache, the first chunk of each program runs alone, so that
            # one worker compiles it and the others load it from the cache
            first: dict[tuple, tuple[int, dict]] = {}
            if self.worker_cache is not None:
                for i, t in todo:
                    first.setdefault((t["objective"], t["filter"]), (i, t))
            phases = [list(first.values()), [x for x in todo if x not in first.values()]]
            pending: dict = {}
            try:
                for phase in phases:
                    for i, t in phase:
                        f = self.client.submit(
                            compute_chunk,
                            job_f,
                            t,
                            self.worker_cache,
                            key=f"igtrack-chunk-{name}-{i}",
                            pure=False,
                        )
                        pending[f] = t
                    if not pending:
                        continue
                    for f in as_completed(list(pending), loop=self.client.loop):
                        t = pending.pop(f)
                        self._save(f, t, store)
                        done += 1
                        bar.n = done
                        bar.refresh()
                        if self.progress is not None:
                            self.progress(done, total)
                        f.release()
            finally:
                for f in pending:
                    f.cancel()
                job_f.release()
                self.wall_time_s = time.perf_counter() - t0

    def _save(self, future, tag, store) -> None:
        """One finished task: raise what it reports, or save its chunk."""
        try:
            kind, *rest = future.result()
        except Exception as e:  # noqa: BLE001 - a worker died too often, ...
            raise ClusterError(
                f"chunk {tag} failed on the cluster: {type(e).__name__}: {e}"
            ) from None
        if kind == "nonfinite":
            where, context = rest
            raise NonFiniteError(NonFinite(*where), context)
        if kind == "invalid":
            raise ValidationError(*rest)
        arrays, info = rest
        store.save(tag, arrays)
        self.chunks.append((tag, ChunkInfo(*info)))


def dask_grid_sweep(
    client,
    out_dir,
    grid: grid_mod.Grid,
    *,
    objectives,
    filters=("cmkf",),
    trials: int,
    steps: int,
    seed: int,
    chunk_size: int | None = None,
    metrics_only: bool = False,
    devices: int | None = None,
    quiet: bool = True,
    resume: bool = False,
    overwrite: bool = False,
    worker_cache=None,
    progress=None,
) -> tuple[grid_mod.SweepResult, DaskExecutor]:
    """:func:`igtrack_jax.app.grid_sweep.grid_sweep` with every chunk computed on the
    Dask cluster of ``client`` (a ``distributed.Client``); the arguments as there, plus
    ``worker_cache`` and ``progress`` (:class:`DaskExecutor`).

    Returns:
      The result written, and the executor (its per-chunk :class:`ChunkInfo`).

    Raises:
      ValidationError: as :func:`~igtrack_jax.app.grid_sweep.grid_sweep`.
      NonFiniteError: a non-finite number in a chunk (nothing is written).
      ClusterError: a chunk failed on the cluster (its workers died too often).
    """
    from igtrack_jax.app.grid_sweep import grid_sweep

    executor = DaskExecutor(client, worker_cache=worker_cache, progress=progress, quiet=quiet)
    res = grid_sweep(
        out_dir,
        grid,
        objectives=objectives,
        filters=filters,
        trials=trials,
        steps=steps,
        seed=seed,
        chunk_size=chunk_size,
        metrics_only=metrics_only,
        devices=devices,
        quiet=quiet,
        resume=resume,
        overwrite=overwrite,
        executor=executor,
    )
    return res, executor


def worker_overhead(executor: DaskExecutor) -> dict[str, float]:
    """The worker-side overhead per chunk of the Dask path, from an executor's records:
    ``task_s - run_s`` (everything but the compiled call) over each worker's chunks
    after its first (which compiles or loads the program): ``chunks`` (how many),
    ``mean_s``, ``max_s``."""
    seen: set[int] = set()
    x = []
    for _, info in executor.chunks:
        if info.pid in seen:
            x.append(info.task_s - info.run_s)
        seen.add(info.pid)
    a = np.asarray(x, dtype=float)
    nan = float("nan")
    return {
        "chunks": float(a.size),
        "mean_s": float(a.mean()) if a.size else nan,
        "max_s": float(a.max()) if a.size else nan,
    }
