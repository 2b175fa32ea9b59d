"""User-registered objectives in the program store: the key follows their code.

Oracles: the key of a program that runs a user objective is the same for the same code
and closed-over values and differs when a constant of the code, a closed-over number or
array, or a default changes; a closed-over object with no stable form makes the program
uncached, with the reason. In fresh processes (the store's ``loaded`` counter and
:class:`igtrack_jax.engine.Program`'s ``loaded_from_cache``): the same code registered
again loads its program, an edited constant compiles a new one, a truncated file is
compiled again and replaced, and a loaded program gives the compiled one's numbers."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from igtrack_jax.app import exe_cache


def _program(objective, n=2):
    import jax
    import jax.numpy as jnp

    from igtrack_jax import planner
    from igtrack_jax.params import Config, Params

    config = Config(objective=objective, max_horizon=2)
    p = jax.tree.map(lambda x: jnp.full((n,), x, jnp.float64), Params())
    args = (
        jnp.tile(jnp.array([20.0, 5.0, 15.0, 0.0]), (n, 1)),
        jnp.tile(jnp.eye(4), (n, 1, 1)),
        jnp.tile(jnp.array([0.0, 50.0, 30.0, 0.0]), (n, 1)),
        jnp.zeros((n, 2, 2)),
        jnp.asarray(2),
        p,
    )
    return planner.decide_many_jit, args, config


def _make(weight, offset=1.0, table=None):
    """A trace objective scaled by a closed-over weight (a closure per call)."""
    from igtrack_jax.objectives import kf_objective

    extra = np.zeros(2) if table is None else table

    def scaled_kf(actions, mean, cov, uav_state, horizon, params, bias=offset):
        return weight * kf_objective(actions, mean, cov, uav_state, horizon, params) + bias

    scaled_kf.extra = extra  # not read by the code: not in the key
    return scaled_kf


def _key_of(fn):
    from igtrack_jax.objectives import OBJECTIVES, register_objective

    name = "user-key-test"  # keys only, nothing compiled under it
    register_objective(name, fn, maximize=False)
    try:
        prog, args, config = _program("kf")
        config = dataclasses.replace(config, objective=name)
        key = exe_cache.stable_key(prog, args, config)
        reason = exe_cache.uncached_reason(prog, args, config)
        return key, reason, exe_cache._user_code_key(prog, config)[0]
    finally:
        OBJECTIVES.unregister(name)


def test_key_follows_code_closure_and_defaults():
    key, reason, same = _key_of(_make(2.0))
    assert key is not None and reason is None and same
    assert _key_of(_make(2.0))[2] == same  # the same code and values: the same key
    assert _key_of(_make(3.0))[2] != same  # a closed-over number
    assert _key_of(_make(2.0, offset=0.5))[2] != same  # a default

    source = (
        "from igtrack_jax.objectives import kf_objective\n"
        "def mixed(actions, mean, cov, uav_state, horizon, params):\n"
        "    return {c} * kf_objective(actions, mean, cov, uav_state, horizon, params)\n"
    )

    def define(c):  # the function as a user's module defines it, in a fresh namespace
        namespace = {"__name__": "user_module"}
        exec(source.format(c=c), namespace)
        return namespace["mixed"]

    fp = exe_cache.user_code_fingerprint
    assert fp(define(2.5)) == fp(define(2.5))  # the same code, defined again
    assert fp(define(2.5)) != fp(define(2.6))  # a constant of the code edited


def test_arrays_count_by_value_and_objects_without_a_stable_form_are_refused():
    import jax.numpy as jnp

    def closing(c):
        def f(x):
            return x * c

        return f

    fp = exe_cache.user_code_fingerprint
    assert fp(closing(np.arange(3.0))) == fp(closing(jnp.arange(3.0)))
    assert fp(closing(np.arange(3.0))) != fp(closing(np.arange(3.0) + 1e-12))
    assert fp(closing(np.arange(3.0))) != fp(closing(np.arange(3.0, dtype=np.float32)))

    class Opaque:
        pass

    with pytest.raises(exe_cache.Uncacheable, match="closure variable 'c'.*memory address"):
        fp(closing(Opaque()))
    from igtrack_jax.objectives import kf_objective

    box = Opaque()

    def holds_object(actions, mean, cov, uav_state, horizon, params):
        assert box is not None  # never called; reads ``box`` from the closure
        return kf_objective(actions, mean, cov, uav_state, horizon, params)

    key, reason, _ = _key_of(holds_object)
    assert key is None and "memory address" in reason and "box" in reason


SCRIPT = textwrap.dedent(
    """
    import json, os, sys
    sys.path[:0] = [os.path.dirname(sys.argv[3]), sys.argv[3]]  # this checkout first
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from igtrack_jax import engine, register_objective
    from igtrack_jax.app import enable_compile_cache, exe_cache
    from igtrack_jax.objectives import kf_objective
    from test_user_code_cache import _program

    WEIGHT = float(sys.argv[2])

    def user_trace(actions, mean, cov, uav_state, horizon, params):
        return WEIGHT * kf_objective(actions, mean, cov, uav_state, horizon, params)

    register_objective("user-trace", user_trace, maximize=False)
    enable_compile_cache(sys.argv[1])
    fn, args, config = _program("user-trace")
    import dataclasses
    config = dataclasses.replace(config, objective="user-trace")
    p = engine.program(fn, args, config)
    out = p.executable(*args)
    print(json.dumps({
        "loaded_from_cache": p.loaded_from_cache, "load_time_s": p.load_time_s,
        "compile_time_s": p.compile_time_s, "loaded": exe_cache._STORE.loaded,
        "saved": exe_cache._STORE.saved,
        "result": [np.asarray(x).tolist() for x in jax.tree.leaves(out)],
    }))
    """
)


def _fresh(tmp_path, weight):
    script = tmp_path / "user_program.py"
    script.write_text(SCRIPT)
    here = os.path.dirname(os.path.abspath(__file__))
    out = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "cache"), str(weight), here],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _files(tmp_path):
    d = tmp_path / "cache" / exe_cache.EXECUTABLES_DIR
    return sorted(d.iterdir()) if d.exists() else []


@pytest.mark.slow
def test_fresh_processes_reuse_the_same_code_and_recompile_an_edit(tmp_path):
    first = _fresh(tmp_path, 2.0)
    assert not first["loaded_from_cache"] and first["saved"] == 1
    assert first["compile_time_s"] > 0 and first["load_time_s"] == 0
    (saved,) = _files(tmp_path)
    again = _fresh(tmp_path, 2.0)  # identical code registered in a new process
    assert again["loaded_from_cache"] and again["loaded"] == 1 and again["saved"] == 0
    assert again["load_time_s"] > 0 and again["compile_time_s"] == 0
    assert again["result"] == first["result"]
    edited = _fresh(tmp_path, 3.0)  # a different closed-over constant
    assert not edited["loaded_from_cache"] and edited["loaded"] == 0 and edited["saved"] == 1
    assert len(_files(tmp_path)) == 2
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 3])  # a truncated (corrupt) entry
    damaged = _fresh(tmp_path, 2.0)
    assert not damaged["loaded_from_cache"] and damaged["loaded"] == 0
    assert damaged["saved"] == 1 and saved.read_bytes() == data  # compiled and replaced
    assert damaged["result"] == first["result"]


def test_enable_and_disable_compile_cache(tmp_path, monkeypatch):
    """The public call turns both caches on (also after other work in the process: a
    program compiled afterwards lands in the directory) and ``disable_compile_cache``
    restores JAX's settings; the default directory is the command line's."""
    import jax
    import jax.numpy as jnp

    from igtrack_jax import app
    from igtrack_jax.app import cli

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert exe_cache.default_cache_dir() == cli.compile_cache_dir() == tmp_path / "xdg" / "igtrack"
    jax.jit(lambda x: x + 1.0)(jnp.ones(2)).block_until_ready()  # work before the call
    before = {k: getattr(jax.config, k) for k in exe_cache._JAX_SETTINGS}
    old_store = exe_cache.set_executable_store(None)
    try:
        path = app.enable_compile_cache(tmp_path / "cache")
        assert path == tmp_path / "cache" and jax.config.jax_compilation_cache_dir == str(path)
        assert isinstance(exe_cache._STORE, exe_cache.ExecutableCache)
        assert exe_cache._STORE.path == path / exe_cache.EXECUTABLES_DIR
        jax.jit(lambda x: x * 3.0 - 0.25)(jnp.ones(3)).block_until_ready()
        assert any(path.iterdir()), "JAX's persistent cache wrote nothing"
        app.disable_compile_cache()
        assert exe_cache._STORE is None
        assert {k: getattr(jax.config, k) for k in exe_cache._JAX_SETTINGS} == before
    finally:
        app.disable_compile_cache()
        exe_cache.set_executable_store(old_store)


def test_a_user_filter_is_keyed_by_its_code():
    import dataclasses

    from igtrack_jax.kalman import FILTERS, cmkf_update, predict, register_filter

    def inflated(c):
        def predict_inflated(mean, cov, params):
            m, P = predict(mean, cov, params)
            return m, c * P

        return predict_inflated

    fn, args, config = _program("kf")
    keys = []
    for c in (1.0, 1.0, 1.5):
        register_filter("user-filter-key-test", inflated(c), cmkf_update)
        try:
            cfg = dataclasses.replace(config, filter="user-filter-key-test")
            keys.append(exe_cache.stable_key(fn, args, cfg))
        finally:
            FILTERS.unregister("user-filter-key-test")
    assert None not in keys and keys[0] == keys[1] != keys[2]
    assert keys[0] != exe_cache.stable_key(fn, args, config)


def test_a_damaged_or_foreign_entry_is_compiled_again_and_replaced(tmp_path):
    """A truncated file, and a file that deserialises but holds another program, are
    never used: the program is compiled, gives the right numbers, and replaces them."""
    import jax
    import jax.numpy as jnp

    from igtrack_jax import engine

    scale = 1.75

    @jax.jit
    def user_fn(x):
        return jnp.cumsum(x * scale)

    store = exe_cache.ExecutableCache(tmp_path / "programs")
    old = exe_cache.set_executable_store(store)
    x3, x5 = jnp.arange(3.0), jnp.arange(5.0)
    want5 = np.cumsum(np.arange(5.0) * scale)
    try:
        engine.clear_cache()
        assert engine.program(user_fn, (x3,)).compiled_now and store.saved == 1
        (f3,) = (tmp_path / "programs").iterdir()
        f5 = f3.with_name(exe_cache.stable_key(user_fn, (x5,)) + f3.suffix)
        f5.write_bytes(f3.read_bytes())  # the (3,) program under the (5,) key
        p = engine.program(user_fn, (x5,))
        assert p.compiled_now and not p.loaded_from_cache
        assert store.loaded == 0 and store.saved == 2 and f5.read_bytes() != f3.read_bytes()
        np.testing.assert_array_equal(np.asarray(p.executable(x5)), want5)
        engine.clear_cache()
        p = engine.program(user_fn, (x5,))  # the replaced file is good
        assert p.loaded_from_cache and store.loaded == 1
        np.testing.assert_array_equal(np.asarray(p.executable(x5)), want5)
        f5.write_bytes(f5.read_bytes()[:100])  # truncated
        engine.clear_cache()
        p = engine.program(user_fn, (x5,))
        assert p.compiled_now and store.loaded == 1 and store.saved == 3
        np.testing.assert_array_equal(np.asarray(p.executable(x5)), want5)
    finally:
        exe_cache.set_executable_store(old)
        engine.clear_cache()
