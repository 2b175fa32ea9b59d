"""The command line's persistent compilation cache: a second invocation in a fresh
process loads the compiled programs instead of compiling them again."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from igtrack_jax.app import cli

PROBLEM = {"objective": "kf", "horizon": 2, "uav_state": [0.0, 50.0, 30.0, 0.0],
           "target_mean": [20.0, 5.0, 15.0, 0.0],
           "target_cov": [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]}


def _plan(tmp_path, problem_file, *extra, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k != cli.NO_COMPILE_CACHE_ENV}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-m", "igtrack_jax", *extra, "plan", str(problem_file)],
                         env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _entries(path):
    return sorted(p.name for p in path.rglob("*") if p.is_file()) if path.exists() else []


def test_second_invocation_is_a_cache_hit(tmp_path):
    problem = tmp_path / "p.json"
    problem.write_text(json.dumps(PROBLEM))
    cache = tmp_path / "xdg" / "igtrack"
    first = _plan(tmp_path, problem)
    after_first = _entries(cache)
    assert after_first, "the first invocation wrote no cache entry"
    second = _plan(tmp_path, problem)
    assert _entries(cache) == after_first, "the second invocation compiled again"
    assert second["results"] == first["results"]


def test_cache_can_be_turned_off(tmp_path):
    problem = tmp_path / "p.json"
    problem.write_text(json.dumps(PROBLEM))
    cache = tmp_path / "xdg" / "igtrack"
    _plan(tmp_path, problem, "--no-compile-cache")
    assert _entries(cache) == []
    _plan(tmp_path, problem, env_extra={cli.NO_COMPILE_CACHE_ENV: "1"})
    assert _entries(cache) == []


def test_help_names_the_cache_directory(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cli.main(["--help"]) == 0
    out = "".join(capsys.readouterr().out.split())  # argparse wraps lines, at hyphens too
    assert str(tmp_path / "igtrack") in out and "--no-compile-cache" in out
