"""A process with float64 disabled is told so, once, at its first run or planning call.

Oracles: in a fresh Python process without ``jax_enable_x64`` the first public entry
point (:func:`igtrack_jax.run`, :func:`igtrack_jax.run_grid`,
:func:`igtrack_jax.solve_problems`) emits exactly one ``UserWarning`` that names the
setting and how to turn it on, and later calls emit none; with float64 on (this
process, tests/conftest.py) none is emitted. The calls get invalid input, so they fail
in validation after the check and compile nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import igtrack_jax
from igtrack_jax import engine

SCRIPT = r"""
import json, warnings
import jax
import igtrack_jax as ig

assert not jax.config.jax_enable_x64
caught = []
for call in (
    lambda: ig.run(None, None, None),
    lambda: ig.run(None, None, None),
    lambda: ig.run_grid(None, None, [1], None),
    lambda: ig.solve_problems([]),
):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        try:
            call()
        except Exception:
            pass
    caught.append([(c.category.__name__, str(c.message), c.filename) for c in w])
print(json.dumps([ig.__file__, caught]))
"""


def test_float32_process_warns_once_at_the_first_entry_point():
    root = Path(igtrack_jax.__file__).resolve().parents[1]  # this copy of the package
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        capture_output=True,
        text=True,
        env=env,
        cwd=root,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    where, caught = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(where).resolve() == Path(igtrack_jax.__file__).resolve()
    first, *later = caught
    mine = [c for c in first if "jax_enable_x64" in c[1]]
    assert len(mine) == 1, first
    category, message, filename = mine[0]
    assert category == "UserWarning"
    assert "float32" in message and "jax.config.update('jax_enable_x64', True)" in message
    assert "JAX_ENABLE_X64=1" in message
    assert filename == "<string>"  # pointed at the caller, not at the package
    for calls in later:
        assert not [c for c in calls if "jax_enable_x64" in c[1]], calls


def test_no_warning_with_float64_on():
    import jax

    assert jax.config.jax_enable_x64
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert engine.warn_if_float32() is False
        try:
            engine.run(None, None, None)
        except Exception:  # noqa: BLE001 - invalid on purpose: nothing is compiled
            pass
    assert not [c for c in w if "jax_enable_x64" in str(c.message)]
