"""The code style a contributor expects: ``ruff check`` (pyflakes and pycodestyle) and
``ruff format --check`` pass on the package, the tests, the studies and the docs' code,
with the settings of ``pyproject.toml``."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("ruff")
    cmd = [exe] if exe else [sys.executable, "-m", "ruff"]
    return subprocess.run([*cmd, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "args", [("check", "."), ("format", "--check", ".")], ids=["lint", "format"]
)
def test_ruff(args):
    out = _ruff(*args)
    assert out.returncode == 0, (out.stdout + out.stderr)[-4000:]
