"""The command line's XLA:CPU thread pool (igtrack_jax.app.xla_threads) and the
filter's fixed-order products that make results independent of it.

* The environment variable is parsed strictly (a bad value: exit 2, one line naming it).
* In a fresh interpreter the CPU backend is created with the requested pool (counted
  among the process's threads), and no thread is left pinned afterwards; only public
  mechanisms are used (no ``jax._src``, no private exit-handler call); a command that
  joins ``jax.distributed`` creates the backend after the join.
* The filter's products are ``@`` up to rounding, and the closed loop's trials are the
  same bit for bit whatever the batch size (slow).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import kalman, scenarios
from igtrack_jax.app import cli, xla_threads

ENV = xla_threads.ENV


@pytest.mark.parametrize(
    "value, want",
    [(None, None), ("", None), (" ", None), ("all", 0), ("ALL", 0), ("1", 1), ("3", 3)],
)
def test_requested_threads(value, want):
    env = {} if value is None else {ENV: value}
    assert xla_threads.requested_threads(env) == want


@pytest.mark.parametrize("value", ["0", "-1", "1.5", "two", "1e2"])
def test_requested_threads_rejects(value):
    with pytest.raises(ValueError, match=ENV):
        xla_threads.requested_threads({ENV: value})


def test_cpu_device_count_reads_xla_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--foo=1 --xla_force_host_platform_device_count=3")
    assert xla_threads.cpu_device_count() in (3, int(jax.config.jax_num_cpu_devices))
    monkeypatch.setenv("XLA_FLAGS", "")
    assert xla_threads.cpu_device_count() >= 1


def test_cli_bad_thread_count_is_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(ENV, "many")
    out = tmp_path / "run"
    status = cli.main(["run", "--group", "I", "--trials", "2", "--steps", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and err[0].startswith(f"igtrack: error: {ENV}:")
    assert not out.exists()


_CHILD = r"""
import json, os, sys
from igtrack_jax.app import xla_threads
allowed = sorted(os.sched_getaffinity(0))
threads = json.loads(sys.argv[1])
installed = xla_threads.limit_threads(threads)
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from igtrack_jax import kalman, scenarios
rng = np.random.default_rng(0)
R = rng.normal(size=(200, 4, 4))
cov = jnp.asarray(R @ np.swapaxes(R, 1, 2) + np.eye(4))
mean = jnp.asarray(rng.normal(size=(200, 4)) * 100)
z = jnp.asarray(rng.normal(size=(200, 2)) * 100)
Rm = jnp.asarray(np.tile(np.diag([4.0, 9.0]), (200, 1, 1)))
p = scenarios.group_params("I")
m1, c1 = jax.jit(jax.vmap(lambda m, c: kalman.predict(m, c, p)))(mean, cov)
m2, c2 = jax.jit(jax.vmap(kalman.linear_update))(m1, c1, z, Rm)
late = xla_threads.limit_threads(threads)
print(json.dumps({"installed": installed, "late": late, "applied": xla_threads.applied_threads(),
                  "pool": xla_threads.pool_threads(),
                  "allowed": allowed,
                  "affinities": sorted({tuple(sorted(os.sched_getaffinity(int(t))))
                                        for t in os.listdir("/proc/self/task")}),
                  "mean": np.asarray(m2).tolist(), "cov": np.asarray(c2).tolist()}))
"""


def _child(threads):
    env = {k: v for k, v in os.environ.items() if k not in (ENV, "XLA_FLAGS")}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(threads)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux affinity API")
def test_pool_size_applied_nothing_pinned_results_unchanged():
    """One thread and XLA's own pool, each in a fresh interpreter: the pool has the size
    asked for (its threads counted by name), every thread may run on every allowed CPU afterwards, a second call after
    the backend exists reports that it is too late, and a batched filter step (predict
    and update, 200 trials) gives the same bits."""
    one, own = _child(1), _child(0)
    assert one["installed"] and own["installed"]
    assert not one["late"] and not own["late"]
    assert one["applied"] == 1 and one["pool"] == 1
    assert own["applied"] == len(own["allowed"]) == own["pool"]
    for r in (one, own):
        assert r["affinities"] == [tuple(r["allowed"])] or r["affinities"] == [r["allowed"]]
    assert one["mean"] == own["mean"] and one["cov"] == own["cov"]


def test_only_public_mechanisms():
    """No module of the package reaches into JAX's private modules or runs Python's exit
    handlers by hand."""
    root = Path(__file__).resolve().parents[1] / "igtrack_jax"
    private = "jax." + "_src"
    for f in sorted(root.rglob("*.py")):
        text = f.read_text()
        assert private not in text and "_run_exitfuncs" not in text, f


def test_distributed_command_creates_the_backend_after_joining(tmp_path):
    """``run`` with the jax.distributed flags (one process) joins, then finds too few
    devices: exit 2 naming ``devices``. Had the backend been created before the join,
    jax.distributed.initialize would have refused to run."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k != ENV}
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "igtrack_jax",
            "run",
            "--coordinator",
            f"127.0.0.1:{port}",
            "--num-processes",
            "1",
            "--process-id",
            "0",
            "--devices",
            "99",
            "--out",
            str(tmp_path / "run"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1 and lines[0].startswith("igtrack: error: devices:"), out.stderr


def test_matmul_matches_operator():
    """``kalman.matmul`` against ``@`` (NumPy, float64) to 1e-14 relative, matrix and
    vector right-hand sides."""
    rng = np.random.default_rng(4)
    for m, n, p in [(4, 4, 4), (4, 2, 2), (2, 4, 4), (4, 4, 1)]:
        A, B, v = rng.normal(size=(m, n)), rng.normal(size=(n, p)), rng.normal(size=n)
        np.testing.assert_allclose(np.asarray(kalman.matmul(A, B)), A @ B, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(np.asarray(kalman.matmul(A, v)), A @ v, rtol=1e-14, atol=1e-14)


@pytest.mark.slow
def test_closed_loop_is_batch_size_invariant():
    """The closed loop's first 104 of 200 trials equal a run of those 104 alone, bit for
    bit (``kf``, ``H = 2``, 2 steps). With ``@`` in the filter, the batched matrix
    products of 200 trials rounded differently and the estimates differed at the first
    step (about 30 s: two compilations)."""
    from igtrack_jax.params import Config
    from igtrack_jax.simulate import simulate_batch_jit, trial_keys

    sc, pa = scenarios.group_scenario("I"), scenarios.group_params("I")
    keys = trial_keys(0, 200)

    def run(n):
        c = Config(objective="kf", max_horizon=2, trials=n, steps=2)
        return simulate_batch_jit(keys[:n], sc, pa, jnp.asarray(2), config=c)

    big, small = run(200), run(104)
    for name in big._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(big, name))[:104], np.asarray(getattr(small, name)), err_msg=name
        )
