"""A grid sweep on a local Dask cluster (``--dask-scheduler``, ``dask_grid_sweep``).

Every cluster here is a scheduler and two single-threaded worker processes
(``dask scheduler`` / ``dask worker --nthreads 1 --no-nanny``, on 127.0.0.1 only),
started and stopped by the test. Oracles:

* the cluster's sweep writes the files of one process: every array byte for byte, the
  JSON and CSV fields but the timings, the paired table and the Markdown byte for byte;
* an interrupted client keeps the chunks that arrived, and ``--resume`` submits only
  the others (counted), to the same files;
* a worker killed (SIGKILL) after its first chunk costs only its chunks: the sweep
  completes on the other worker, which computes the chunks the victim held, to the
  same files;
* the workers keep compiled programs under the shared cache directory, in a folder
  named by the machine key, and a program is compiled by one worker only (by none
  when the cache already holds it);
* a scheduler that does not answer: exit 2, one line, within the timeout, nothing
  written.

Sizes are tiny (6 points x 4 trials x 5 steps, metrics only, one point per chunk).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from helpers import call, one_error_line  # noqa: E402
from sweep_files import assert_same_sweep, tree  # noqa: E402

from igtrack_jax import grid as grid_mod  # noqa: E402
from igtrack_jax.app import checkpoint, dask_executor  # noqa: E402
from igtrack_jax.app.grid_sweep import grid_sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
VALUES = [1e-4, 2e-4, 3e-4, 4e-4, 6e-4, 8e-4]
GRID = [
    "sweep",
    "--grid",
    "sigma_r=" + ",".join(f"{v:g}" for v in VALUES),
    "--trials",
    "4",
    "--steps",
    "5",
    "--horizons",
    "2",
    "--chunk-size",
    "4",
    "--metrics-only",
    "--quiet",
]
SIZES = dict(
    objectives=["ig"], filters=["cmkf"], trials=4, steps=5, seed=0, chunk_size=4,
    metrics_only=True,
)  # fmt: skip
CHUNKS = len(VALUES)


def _grid():
    return grid_mod.make_grid({"sigma_r": VALUES}, horizons=[2])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LocalCluster:
    """A scheduler and ``workers`` single-threaded worker processes on 127.0.0.1."""

    def __init__(self, tmp: Path, workers: int = 2):
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "IGTRACK_NO_COMPILE_CACHE": "1"}
        self.logs = []

        def start(module, *args):
            log = open(tmp / f"{module.rsplit('.', 1)[-1]}-{len(self.logs)}.log", "w")
            self.logs.append(log)
            return subprocess.Popen(
                [sys.executable, "-m", module, *args],
                cwd=ROOT,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )

        port = self.address.rsplit(":", 1)[1]
        self.scheduler = start(
            "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", port,
            "--no-dashboard",
        )  # fmt: skip
        self.workers = [
            start(
                "distributed.cli.dask_worker",
                self.address,
                "--nthreads",
                "1",
                "--nworkers",
                "1",
                "--no-nanny",
                "--no-dashboard",
                "--host",
                "127.0.0.1",
            )  # fmt: skip
            for _ in range(workers)
        ]
        self.client = dask_executor.connect(self.address, timeout=60)
        self.client.wait_for_workers(workers, timeout=120)

    def close(self) -> None:
        """Stop the workers, then the scheduler (a worker told to stop while its
        scheduler goes away can hang in its shutdown: it is killed after 10 s)."""
        self.client.close()
        for group in (self.workers, [self.scheduler]):
            for p in group:
                if p.poll() is None:
                    p.terminate()
            for p in group:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for log in self.logs:
            log.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One process's sweep."""
    from igtrack_jax.app import cli

    out = tmp_path_factory.mktemp("ref") / "grid"
    assert cli.main([*GRID, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = LocalCluster(tmp_path_factory.mktemp("cluster"))
    yield c
    c.close()


@pytest.fixture(scope="module")
def worker_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("worker-cache")


def test_unanswered_scheduler_exits_2(tmp_path, capsys):
    t = time.perf_counter()
    rc, _, err = call(
        [*GRID, "--dask-scheduler", f"tcp://127.0.0.1:{_free_port()}", "--dask-timeout", "1",
         "--out", tmp_path / "g"],
        capsys,
    )  # fmt: skip
    assert rc == 2
    assert "within 1 s" in one_error_line(err, "dask_scheduler", at_start=True)
    assert time.perf_counter() - t < 30
    assert not (tmp_path / "g").exists()


@pytest.mark.slow
def test_cluster_sweep_equals_one_process(tmp_path, capsys, cluster, reference, worker_cache):
    out = tmp_path / "g"
    rc, _, err = call(
        [*GRID, "--dask-scheduler", cluster.address, "--worker-cache", worker_cache, "--out", out],
        capsys,
    )
    assert rc == 0, err
    assert tree(out) == sorted(p.name for p in reference.iterdir())
    assert_same_sweep(out, reference)
    # the workers kept the program under the cache, in a folder named by the machine
    programs = list(worker_cache.glob("*/programs/*.jaxexport"))
    assert programs and {p.parent.parent.name for p in programs} == {dask_executor.machine_key()}


@pytest.mark.slow
def test_interrupted_client_resumes_with_the_rest(tmp_path, cluster, reference, worker_cache):
    out = tmp_path / "g"
    out.mkdir()

    def stop_after_two(done, total):
        assert total == CHUNKS
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        dask_executor.dask_grid_sweep(
            cluster.client, out, _grid(), worker_cache=worker_cache, progress=stop_after_two,
            **SIZES,
        )  # fmt: skip
    saved = [p for p in (out / checkpoint.UNITS_DIR).glob("*.json") if p.name != "run.json"]
    assert len(saved) == 2 and not (out / "sweep.json").exists()

    seen = []
    res, ex = dask_executor.dask_grid_sweep(
        cluster.client, out, _grid(), resume=True, worker_cache=worker_cache,
        progress=lambda d, t: seen.append((d, t)), **SIZES,
    )  # fmt: skip
    assert len(ex.chunks) == CHUNKS - 2  # only the others were submitted
    assert seen[0] == (2, CHUNKS) and seen[-1] == (CHUNKS, CHUNKS)  # chunks done / total
    assert_same_sweep(out, reference)


@pytest.mark.slow
def test_killed_worker_costs_only_its_chunks(tmp_path, reference, worker_cache):
    c = LocalCluster(tmp_path)
    try:
        pids = {p.pid for p in c.workers}
        executor = dask_executor.DaskExecutor(c.client, worker_cache=worker_cache)
        killed = []

        held: list[int] = []  # the chunks the scheduler had given the victim

        had_programs = any(worker_cache.glob("*/programs/*.jaxexport"))

        def kill_after_first(done, total):
            # the worker of the latest chunk (its first finished), once the second
            # arrived: with the shared cache the first chunk runs alone (one worker
            # compiles or loads the program), then the others are all submitted
            if done == 2 and not killed:
                pid = executor.chunks[-1][1].pid
                assert pid in pids
                (addr,) = [a for a, p in c.client.run(os.getpid).items() if p == pid]
                keys = c.client.processing().get(addr, ())
                held.extend(int(str(k).rsplit("-", 1)[1]) for k in keys if "chunk" in str(k))
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        executor.progress = kill_after_first
        out = tmp_path / "g"
        out.mkdir()
        grid_sweep(out, _grid(), quiet=True, executor=executor, **SIZES)
        (victim,) = killed
        proc = next(p for p in c.workers if p.pid == victim)
        assert proc.wait(timeout=30) == -signal.SIGKILL
        assert len(executor.chunks) == CHUNKS  # every chunk once
        assert len({str(t) for t, _ in executor.chunks}) == CHUNKS
        (other,) = pids - {victim}
        assert executor.chunks[-1][1].pid == other  # the survivor finished the sweep
        tags = grid_mod.chunk_tags(_grid(), **{k: SIZES[k] for k in SIZES if k != "seed"})
        by_tag = {str(t): i.pid for t, i in executor.chunks}
        for index in held:  # what the victim held was computed by the survivor
            assert by_tag[str(tags[index])] == other
        # the program is compiled once for the machine: by one worker, or by none when
        # the shared cache already held it (an earlier test's cluster compiled it)
        compiled = sum(i.compiled for _, i in executor.chunks)
        assert compiled == (0 if had_programs else 1)
        assert_same_sweep(out, reference)
    finally:
        c.close()
