"""The command line's persistent compilation cache: a second invocation in a fresh
process loads the compiled programs instead of compiling them again.

Oracles: the cache directory's files after a first invocation are the files after a
second one (nothing was compiled and saved again); the second invocation reports
no compile time (``compile_time_s`` counts only programs compiled in the process);
the results are equal. Unit tests of :func:`igtrack_jax.app.exe_cache.stable_key` and
:class:`igtrack_jax.app.exe_cache.ExecutableCache` check what the key covers (user code
too: tests/test_user_code_cache.py), and that a damaged file is never loaded."""

from __future__ import annotations

import dataclasses
import json
import os

import pytest

from helpers import TINY_RUN, run_igtrack
from igtrack_jax.app import cli, exe_cache, measure

PROBLEM = {
    "objective": "kf",
    "horizon": 2,
    "uav_state": [0.0, 50.0, 30.0, 0.0],
    "target_mean": [20.0, 5.0, 15.0, 0.0],
    "target_cov": [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]],
}


def _plan(tmp_path, problem_file, *extra, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k != cli.NO_COMPILE_CACHE_ENV}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    env.update(env_extra or {})
    out = run_igtrack(*extra, "plan", problem_file, env=env)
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
    assert _entries(cache / "programs"), "no exported program was kept"
    second = _plan(tmp_path, problem)
    assert _entries(cache) == after_first, "the second invocation compiled again"
    assert first["compile_time_s"] > 0 and second["compile_time_s"] == 0
    assert second["results"] == first["results"]


@pytest.mark.slow
def test_second_run_loads_its_closed_loop_and_gives_the_same_arrays(tmp_path):
    """The closed loop (with its LAPACK Cholesky factors) loaded in a fresh process runs
    and gives bit-identical arrays; nothing is exported or compiled again."""
    import numpy as np

    env = {k: v for k, v in os.environ.items() if k != cli.NO_COMPILE_CACHE_ENV}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    cache = tmp_path / "xdg" / "igtrack"
    summaries, entries = [], []
    for name in ("a", "b"):
        out = run_igtrack("run", *TINY_RUN, "--quiet", "--out", tmp_path / name, env=env)
        assert out.returncode == 0, out.stderr
        summaries.append(json.loads((tmp_path / name / "summary.json").read_text()))
        entries.append(_entries(cache))
    assert entries[0] and entries[1] == entries[0]
    assert summaries[0]["avg_tracking_error_m"] == summaries[1]["avg_tracking_error_m"]
    # the timing fields say what was paid: a compile, then a load
    assert summaries[0]["loaded_from_cache"] is False and summaries[0]["load_time_s"] == 0.0
    assert summaries[1]["loaded_from_cache"] is True and summaries[1]["compile_time_s"] == 0.0
    assert summaries[1]["load_time_s"] > 0.0
    with np.load(tmp_path / "a" / "results.npz") as a, np.load(tmp_path / "b" / "results.npz") as b:
        for k in a.files:
            assert a[k].tobytes() == b[k].tobytes(), k


@pytest.mark.slow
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


def _program(objective="kf", n=2):
    import jax
    import jax.numpy as jnp

    from igtrack_jax import planner
    from igtrack_jax.params import Config, Params

    config = Config(objective=objective, max_horizon=2)
    p = jax.tree.map(lambda x: jnp.full((n,), x, jnp.float64), Params())
    uav = jnp.tile(jnp.array([0.0, 50.0, 30.0, 0.0]), (n, 1))
    args = (
        jnp.tile(jnp.array([20.0, 5.0, 15.0, 0.0]), (n, 1)),
        jnp.tile(jnp.eye(4), (n, 1, 1)),
        uav,
        jnp.zeros((n, 2, 2)),
        jnp.asarray(2),
        p,
    )
    return planner.decide_many_jit, args, config


def test_stable_key_covers_config_shapes_and_user_code():
    import jax.numpy as jnp

    from igtrack_jax.objectives import OBJECTIVES, kf_objective, register_objective

    fn, args, config = _program()
    key = exe_cache.stable_key(fn, args, config)
    assert key is not None and key == exe_cache.stable_key(fn, args, config)
    assert exe_cache.stable_key(fn, args, dataclasses.replace(config, objective="ig")) != key
    assert exe_cache.stable_key(*_program(n=3)) != key
    f64 = exe_cache.stable_key(fn, args, config)
    args32 = tuple(
        a.astype(jnp.float32) if hasattr(a, "dtype") and a.dtype == jnp.float64 else a for a in args
    )
    assert exe_cache.stable_key(fn, args32, config) != f64

    def user_kf(*a):
        return kf_objective(*a)

    register_objective("user_kf_for_key_test", user_kf, maximize=False)
    try:
        user = exe_cache.stable_key(
            fn, args, dataclasses.replace(config, objective="user_kf_for_key_test")
        )
        assert user is not None and user != key  # keyed by its code (test_user_code_cache)
    finally:
        OBJECTIVES.unregister("user_kf_for_key_test")
    here = exe_cache.stable_key(lambda *a: a, args, None)  # a function from here
    assert here is not None and here != exe_cache.stable_key(lambda *a: a[:1], args, None)


def test_executable_cache_round_trip_and_damaged_file(tmp_path):
    import numpy as np

    from igtrack_jax import engine
    from igtrack_jax.app.exe_cache import ExecutableCache

    fn, args, config = _program()
    store = ExecutableCache(tmp_path / "exe")
    old = exe_cache.set_executable_store(store)
    try:
        engine.clear_cache()
        exe, _, now = engine.compiled(fn, args, config)
        assert now and store.saved == 1
        engine.clear_cache()
        loaded, _, now = engine.compiled(fn, args, config)
        assert not now and store.loaded == 1
        a, b = exe(*args), loaded(*args)
        for x, y in zip(a, b):
            assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
        (f,) = (tmp_path / "exe").iterdir()
        f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])  # truncated
        engine.clear_cache()
        _, _, now = engine.compiled(fn, args, config)
        assert now and store.loaded == 1 and store.saved == 2  # compiled again
    finally:
        exe_cache.set_executable_store(old)
        engine.clear_cache()


def test_compile_concurrently_fills_the_cache_with_the_same_programs():
    """Programs compiled in threads at once are those a plain ``jit`` call runs (bit for
    bit), later ``call_compiled`` calls find them, duplicates compile once, and a second
    call compiles nothing (returns 0)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from igtrack_jax import engine

    @jax.jit
    def f(x, y):
        return jnp.sin(x) @ y + jnp.cumsum(x, axis=0)

    @jax.jit
    def g(x):
        return jnp.linalg.norm(x, axis=-1) * jnp.exp(-x[..., 0])

    x = np.linspace(-1.0, 2.0, 12).reshape(4, 3)
    y = np.arange(9.0).reshape(3, 3) / 7.0
    jobs = [(f, (x, y), None), (g, (x,), None), (f, (x, y), None), (g, (x[:2],), None)]
    engine.clear_cache()
    try:
        assert engine.compile_concurrently(jobs) > 0
        assert engine.cache_size() == 3  # the duplicate compiled once
        assert engine.compile_concurrently(jobs) == 0.0  # all cached now
        for fn, args, config in jobs:
            out, timing = engine.call_compiled(fn, args, config)
            assert not timing.compiled_now
            assert np.asarray(out).tobytes() == np.asarray(fn(*args)).tobytes()
    finally:
        engine.clear_cache()


def test_decision_latency_goes_through_the_program_store(tmp_path):
    """The single-decision program of the studies' latency figure is exported to the
    store like every other program, so a later process loads it instead of tracing it."""
    import jax.numpy as jnp

    from igtrack_jax import engine
    from igtrack_jax.app.exe_cache import ExecutableCache
    from igtrack_jax.params import Config, Params

    store = ExecutableCache(tmp_path / "exe")
    old = exe_cache.set_executable_store(store)
    belief = (jnp.array([20.0, 5.0, 15.0, 0.0]), jnp.eye(4), jnp.array([0.0, 50.0, 30.0, 0.0]))
    config = Config(objective="kf", max_horizon=2)
    try:
        engine.clear_cache()
        lat = measure.decision_latency([belief], Params(), config, calls=3, warmup=1)
        assert store.saved == 1 and store.loaded == 0
        assert lat["calls"] == 3 and 0 < lat["min_s"] <= lat["median_s"] <= lat["max_s"]
        # (loading a saved program back: test_executable_cache_round_trip_and_damaged_file)
    finally:
        exe_cache.set_executable_store(old)
        engine.clear_cache()
