"""The documentation site builds offline, without a warning, from mkdocs.yml.

``mkdocs build --strict`` renders the Markdown pages of ``docs/`` and the API
reference generated from the docstrings (``docs/api.md``, ``docs/api_app.md``,
mkdocstrings with Google-style docstrings). Strict mode fails on any warning:
a docstring parameter missing from its signature, a broken link inside the site,
a missing anchor. Links from the pages to repository files outside ``docs/``
(README, studies, examples) are reported at the info level; here each must name
an existing file. Skipped when the ``docs`` extra is not installed
(``pip install -e ".[docs]"``).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOT_FOUND = re.compile(
    r"Doc file '([^']+)' contains a link '([^']+)', but the target "
    r"(?:'[^']+' )?is not found among documentation files"
)


def test_api_reference_builds_without_warnings(tmp_path):
    pytest.importorskip(
        "mkdocs", reason="the docs extra is not installed: pip install -e '.[docs]'"
    )
    pytest.importorskip(
        "mkdocstrings", reason="the docs extra is not installed: pip install -e '.[docs]'"
    )
    pytest.importorskip(
        "mkdocstrings_handlers.python",
        reason="mkdocstrings-python is not installed: pip install -e '.[docs]'",
    )
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "WARNING" not in log, log[-4000:]
    for page, link in NOT_FOUND.findall(log):
        assert link.startswith("../"), (page, link)  # outside docs/ only
        target = (ROOT / "docs" / page).parent / link.split("#")[0]
        assert target.resolve().is_file(), (page, link)
    api = (site / "api" / "index.html").read_text()
    for name in (
        "igtrack_jax.engine",
        "run_grid",
        "simulate_trial",
        "register_objective",
        "validate_params",
        "rmse_per_step",
        "rmse_confidence_band",
        "nees_band",
    ):
        assert name in api, name
    app = (site / "api_app" / "index.html").read_text()
    for name in (
        "load_run",
        "RunData",
        "to_xarray",
        "result_schema",
        "save_figure",
        "rmse_figure",
        "Status",
    ):
        assert name in app, name
    assert ":func:" not in api and ":class:" not in app  # roles shown as code
    assert (site / "tutorial" / "index.html").is_file()
