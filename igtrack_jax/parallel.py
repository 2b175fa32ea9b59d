"""Several devices and several processes: JAX's own sharding and distributed runtime.

The chunked runner (:mod:`igtrack_jax.grid`) shards the trial axis of every chunk over
a one-dimensional :class:`jax.sharding.Mesh` named ``"trials"``:

* one process, several devices (GPUs, or CPU devices forced with
  ``XLA_FLAGS=--xla_force_host_platform_device_count=N``): the mesh holds the first
  ``devices`` local devices;
* several processes (one machine or a cluster): call :func:`initialize` first (it wraps
  :func:`jax.distributed.initialize`); the mesh then holds the first ``devices`` local
  devices of *every* process, in process order, and each process computes the trials
  of its own devices. :func:`gather` collects the results on every process
  (:func:`jax.experimental.multihost_utils.process_allgather`); by convention process 0
  alone writes files (:func:`is_writer`).

Inputs enter the mesh with :func:`put` (:func:`jax.make_array_from_callback`: each
process supplies the slices of its own devices from the same host array, which every
process builds identically from the seed).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

#: Name of the mesh axis the trials are sharded over.
AXIS = "trials"


def initialize(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    cpu_collectives: str = "gloo",
) -> None:
    """Join JAX's distributed runtime (before any JAX computation in this process).

    With ``coordinator`` (``"HOST:PORT"`` of process 0), ``num_processes`` and
    ``process_id`` given, they are passed to :func:`jax.distributed.initialize`;
    with all three ``None`` JAX detects them from the cluster's environment (SLURM,
    Open MPI, Kubernetes, ...). ``cpu_collectives`` selects the CPU backend's
    collectives (``"gloo"``: what several CPU processes need to all-reduce and
    gather; GPUs use NCCL regardless).
    """
    if cpu_collectives:
        jax.config.update("jax_cpu_collectives_implementation", cpu_collectives)
    if coordinator is None and num_processes is None and process_id is None:
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(
            coordinator_address=coordinator, num_processes=num_processes, process_id=process_id
        )


def mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh (axis :data:`AXIS`) of the first ``devices`` local devices of every
    process (default: all of them).

    Raises:
      ValueError: if ``devices`` is not in ``[1, local device count]``.
    """
    local = jax.local_device_count()
    n = local if devices is None else int(devices)
    if not 1 <= n <= local:
        raise ValueError(
            f"devices: must be in [1, {local}] (local devices of this process), got {devices}"
        )
    chosen = []
    for p in range(jax.process_count()):
        mine = [d for d in jax.devices() if d.process_index == p]
        chosen += sorted(mine, key=lambda d: d.id)[:n]
    return Mesh(np.array(chosen), (AXIS,))


def sharded(m: Mesh) -> NamedSharding:
    """Leading axis split over the mesh."""
    return NamedSharding(m, PartitionSpec(AXIS))


def replicated(m: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(m, PartitionSpec())


def put(x: Any, sharding: NamedSharding) -> jax.Array:
    """A global array with ``sharding`` from a host array that every process holds whole."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def gather(tree: Any) -> Any:
    """NumPy copies of the global arrays of ``tree`` on every process."""
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, tree)
    return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def is_writer() -> bool:
    """True on process 0, the one that writes files."""
    return jax.process_index() == 0


def info(m: Mesh) -> dict:
    """Where a run ran: processes, devices per process, total devices, platform."""
    return {
        "processes": jax.process_count(),
        "process_index": jax.process_index(),
        "devices": int(m.devices.size),
        "devices_per_process": int(m.devices.size) // jax.process_count(),
        "platform": m.devices.flat[0].platform,
    }
