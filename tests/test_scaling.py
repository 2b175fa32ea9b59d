"""Several devices and several processes (igtrack_jax.parallel, docs/scaling.md).

Oracles, all against one plain single-process, single-device :func:`igtrack_jax.run`
with the same trial keys (3 trials, so that a chunk is padded to a multiple of 2):
* 2 CPU devices forced with ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` in
  a subprocess, ``igtrack run --devices 2 --metrics-only --chunk-size 2``: the
  summaries (``summaries.npz``) equal those recomputed with NumPy from the plain
  run's arrays (1e-9);
* 2 processes on 127.0.0.1 joined by ``jax.distributed`` (gloo CPU collectives, one
  CPU device each), ``igtrack run --coordinator ... --num-processes 2 --process-id
  I``: the arrays gathered to process 0 (``results.npz``) equal the plain run's
  (1e-9), and process 1 writes nothing;
* bad scaling flags exit 2 naming the flag.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest

import igtrack_jax as ig
from helpers import igtrack_command as _cmd
from igtrack_jax.app import cli

ROOT = Path(__file__).resolve().parents[1]
TRIALS, STEPS, H = 3, 5, 2
RUN = [
    "run",
    "--group",
    "I",
    "--objective",
    "ig",
    "--trials",
    str(TRIALS),
    "--steps",
    str(STEPS),
    "--horizon",
    str(H),
    "--quiet",
]
ARRAYS = ("truth", "estimate", "estimate_cov", "uav", "actions", "measurements", "error")


@pytest.fixture(scope="module")
def reference():
    cfg = ig.Config(objective="ig", max_horizon=H, trials=TRIALS, steps=STEPS)
    return ig.run(ig.group_scenario("I"), ig.group_params("I"), cfg, seed=0).trajectory


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", **extra)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_forced_devices_equal_one(tmp_path, reference):
    out = tmp_path / "d2"
    proc = subprocess.run(
        _cmd(*RUN, "--devices", 2, "--metrics-only", "--chunk-size", 2, "--out", out),
        env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["chunk"]["devices"] == 2 and summary["chunk"]["calls"] == 2
    assert summary["chunk"]["padded_trials_per_chunk"] == 2
    assert sorted(p.name for p in out.iterdir()) == ["summaries.npz", "summary.json"]
    t = reference
    nees = ig.position_nees(t.estimate, t.estimate_cov, t.truth)
    with np.load(out / "summaries.npz") as z:
        np.testing.assert_allclose(z["trial_mean_error_m"], t.error.mean(-1), rtol=0, atol=1e-9)
        np.testing.assert_allclose(z["trial_final_error_m"], t.error[:, -1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(z["trial_mean_nees"], nees.mean(-1), rtol=1e-9)
        np.testing.assert_allclose(z["rmse_per_step_m"], ig.rmse_per_step(t.error), atol=1e-9)
        np.testing.assert_allclose(z["nees_per_step"], nees.mean(0), rtol=1e-9)
    assert summary["avg_tracking_error_m"] == pytest.approx(float(t.error.mean()), abs=1e-9)


@pytest.mark.slow
def test_two_processes_equal_one(tmp_path, reference):
    port = _free_port()
    outs = [tmp_path / f"p{i}" for i in range(2)]
    procs = [
        subprocess.Popen(
            _cmd(
                *RUN,
                "--coordinator",
                f"127.0.0.1:{port}",
                "--num-processes",
                2,
                "--process-id",
                i,
                "--out",
                outs[i],
            ),
            env=_env(),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    try:
        results = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_, err) in zip(procs, results):
        assert p.returncode == 0, err[-3000:]
    assert not outs[1].exists(), "only process 0 writes"
    summary = json.loads((outs[0] / "summary.json").read_text())
    assert summary["avg_tracking_error_m"] == pytest.approx(float(reference.error.mean()), abs=1e-9)
    with np.load(outs[0] / "results.npz") as z:
        for name in ARRAYS:
            np.testing.assert_allclose(
                z[name], getattr(reference, name), rtol=0, atol=1e-9, err_msg=name
            )


def test_chunk_padding_to_devices():
    """A chunk's trials are padded to a multiple of the device count (3 -> 4 on 2)."""
    from igtrack_jax import grid

    nt, _ = grid._chunk_shape(1, 3, 100)
    assert nt == 3 and -(-nt // 2) * 2 == 4


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--devices", "0"], "devices"),
        (["--devices", "64"], "devices"),
        (["--chunk-size", "-1"], "chunk_size"),
        (["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"], "coordinator"),
        (["--num-processes", "2"], "--coordinator"),
        (
            ["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"],
            "process_id",
        ),
        (
            ["--coordinator", "127.0.0.1:1", "--num-processes", "0", "--process-id", "0"],
            "num_processes",
        ),
    ],
)
def test_bad_scaling_flags(tmp_path, capsys, argv, field):
    out_dir = tmp_path / "out"
    rc = cli.main([*RUN, *argv, "--out", str(out_dir)])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"igtrack: error: {field}: "), err
    assert not out_dir.exists()


@pytest.mark.parametrize("flag", [["--metrics-only"], ["--devices", "1"], ["--chunk-size", "5"]])
def test_horizon_study_rejects_scaling_flags(tmp_path, capsys, flag):
    rc = cli.main(["sweep", "--horizons", "1,2", *flag, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "needs --grid" in err
    assert not (tmp_path / "o").exists()
