"""What the horizon study and the engine say about time.

Oracles: a horizon study without its timing runs (``timing=False``, ``igtrack sweep
--no-timing``) writes the same accuracy as the batched call it makes (bit for bit),
null decision times, a note and a figure that says the times were not measured; its
unit store records the choice, so a resume with the other choice is refused. A program
loaded from the program store reports its load time and no compile time; one compiled
reports its compile time and no load time; the outputs are the same bits."""

from __future__ import annotations

import json

import numpy as np
import pytest

from igtrack_jax import engine, scenarios
from igtrack_jax.app import cli, exe_cache
from igtrack_jax.app import plots
from igtrack_jax.app import sweep as sweep_study
from igtrack_jax.app.inputs import ConfigError
from igtrack_jax.params import Config

HORIZONS = [1, 2]
TRIALS, STEPS, SEED = 2, 3, 0
SMALL = dict(horizons=HORIZONS, trials=TRIALS, steps=STEPS, seed=SEED, objective="kf")


class _Stop(Exception):
    """Ends a study after its first group, leaving the group saved."""


@pytest.fixture(scope="module")
def untimed(tmp_path_factory):
    out = tmp_path_factory.mktemp("untimed")
    return out, sweep_study.sweep(out, groups=["I"], timing=False, quiet=True, **SMALL)


def test_without_timing_the_times_are_null_and_said_to_be(untimed):
    out, result = untimed
    on_disk = json.loads((out / "sweep.json").read_text())
    assert on_disk == json.loads(json.dumps(result))
    s = on_disk["settings"]
    assert s["timing"] is False and s["timing_trials"] is None
    assert any("not measured" in n and "--no-timing" in n for n in on_disk["notes"])
    g = on_disk["groups"]["I"]
    assert g["batched_vs_separate_max_abs_error_diff_m"] is None
    assert g["batched"]["run_time_s"] > 0 and g["batched"]["loaded_from_cache"] is False
    for row in g["horizons"]:
        for k in ("decision_time_s", "compile_time_s", "load_time_s", "run_time_s"):
            assert row[k] is None, k
        assert row["separate_run_avg_tracking_error_m"] is None
        assert row["avg_tracking_error_m"]["mean"] > 0
    md = (out / "sweep.md").read_text()
    assert "timed runs: none (skipped, --no-timing)" in md and "not measured" in md
    for h in HORIZONS:
        assert any(
            line.startswith(f"| {h}") and line.endswith("| - | - |") for line in md.splitlines()
        )
    assert (out / "sweep_I.png").stat().st_size > 0 and (out / "sweep_I.pdf").is_file()


def test_without_timing_the_accuracy_is_the_batched_call(untimed):
    out, _ = untimed
    sc, p = scenarios.group_scenario("I"), scenarios.group_params("I")
    config = Config(objective="kf", max_horizon=max(HORIZONS), trials=TRIALS, steps=STEPS)
    G = len(HORIZONS)
    res = engine.run_grid(
        scenarios.stack([sc] * G), scenarios.stack([p] * G), np.asarray(HORIZONS), config, seed=SEED
    )
    with np.load(out / "sweep_errors.npz") as z:
        assert z["error_I"].tobytes() == np.asarray(res.trajectory.error).tobytes()


def test_the_timing_choice_is_part_of_the_saved_settings(tmp_path, monkeypatch):
    real = sweep_study._sweep_group
    calls = []

    def first_group_only(g, *args, **kwargs):
        if calls:
            raise _Stop
        calls.append(g)
        return real(g, *args, **kwargs)

    monkeypatch.setattr(sweep_study, "_sweep_group", first_group_only)
    with pytest.raises(_Stop):
        sweep_study.sweep(tmp_path, groups=["I", "III"], timing=False, quiet=True, **SMALL)
    assert (tmp_path / ".units").is_dir()
    with pytest.raises(ConfigError) as info:  # a resume that would time the horizons
        sweep_study.sweep(tmp_path, groups=["I", "III"], timing=True, resume=True, **SMALL)
    assert info.value.field == "resume" or "resume" in str(info.value)
    monkeypatch.setattr(sweep_study, "_sweep_group", real)
    result = sweep_study.sweep(
        tmp_path, groups=["I", "III"], timing=False, resume=True, quiet=True, **SMALL
    )
    assert sorted(result["groups"]) == ["I", "III"] and not (tmp_path / ".units").exists()


def test_the_flag_says_what_the_timing_runs_cost():
    parser = cli.build_parser(["sweep"])
    sub = next(
        a.choices["sweep"]
        for a in parser._actions
        if getattr(a, "choices", None) and "sweep" in a.choices
    )
    help_text = " ".join(sub.format_help().split())
    assert "--no-timing" in help_text and "program per horizon" in help_text
    assert sub.parse_args(["--horizons", "1,2", "--no-timing", "--out", "x"]).no_timing
    assert not sub.parse_args(["--horizons", "1,2", "--out", "x"]).no_timing
    with pytest.raises(ConfigError) as info:
        sweep_study.sweep("never", timing="no", **SMALL)
    assert info.value.field == "timing"


def test_the_figure_without_times_says_so():
    fig = plots.sweep_figure(
        horizons=HORIZONS,
        rmse=np.ones((2, 4)),
        avg_error=np.array([3.0, 2.0]),
        avg_error_low=np.array([2.5, 1.5]),
        avg_error_high=np.array([3.5, 2.5]),
        decision_time_s=None,
        dt=0.5,
        title="t",
    )
    ax_t = fig.axes[2]
    assert not ax_t.get_lines() and not ax_t.collections  # no data drawn
    assert any("not measured" in t.get_text() for t in ax_t.texts)


def _program():
    import jax
    import jax.numpy as jnp

    from igtrack_jax import planner
    from igtrack_jax.params import Params

    n = 2
    args = (
        jnp.tile(jnp.array([20.0, 5.0, 15.0, 0.0]), (n, 1)),
        jnp.tile(jnp.eye(4), (n, 1, 1)),
        jnp.tile(jnp.array([0.0, 50.0, 30.0, 0.0]), (n, 1)),
        jnp.zeros((n, 2, 2)),
        jnp.asarray(2),
        jax.tree.map(lambda x: jnp.full((n,), x, jnp.float64), Params()),
    )
    return planner.decide_many_jit, args, Config(objective="kf", max_horizon=2)


def test_a_program_from_the_store_reports_its_load_time_not_a_compile_time(tmp_path):
    fn, args, config = _program()
    store = exe_cache.ExecutableCache(tmp_path / "programs")
    old = exe_cache.set_executable_store(store)
    try:
        engine.clear_cache()
        out1, built = engine.call_compiled(fn, args, config)
        assert built.compiled_now and not built.loaded_from_cache
        assert built.compile_time_s > 0 and built.load_time_s == 0.0
        engine.clear_cache()  # as a new process: only the store holds the program
        out2, loaded = engine.call_compiled(fn, args, config)
        assert store.loaded == 1
        assert not loaded.compiled_now and loaded.loaded_from_cache
        assert loaded.compile_time_s == 0.0 and loaded.load_time_s > 0
        exe, compile_s, now = engine.compiled(fn, args, config)  # in-process hit
        assert (compile_s, now) == (0.0, False)
        again = engine.program(fn, args, config)
        assert again.loaded_from_cache and again.load_time_s == loaded.load_time_s
        for a, b in zip(out1, out2):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    finally:
        exe_cache.set_executable_store(old)
        engine.clear_cache()


def test_run_output_carries_the_load_fields():
    out = engine.RunOutput(None, 1.0, 2.0, 4)
    assert (out.load_time_s, out.loaded_from_cache, out.compiled_now) == (0.0, False, True)
    assert out.decision_time_s == 0.5
