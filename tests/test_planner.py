"""Planner quality against the SciPy SLSQP multi-start reference, and planner contracts.

Quality: 96 seeded random decision problems (16 per objective and horizon, all four
groups, near / far / overhead geometries, horizons 1, 3, 6). The JAX planner solves
each (objective, horizon) batch in one vmapped, jitted call of ``decide`` with the
default :class:`Config` (``max_horizon = 6``, the actual horizon traced, as in the
closed loop), so there is one compilation per objective. The reference is
:func:`igtrack_jax.app.reference.solve` (5 fixed + 4 random starts, SLSQP, central
finite differences). "Within 1%" means ``value >= 0.99 ref`` for ``ig`` (maximised)
and ``value <= 1.01 ref`` for ``kf`` (minimised); the bar is 95% of the problems
of each objective. Run with ``pytest -s`` to see the shares and ratios.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import within
from igtrack_jax import planner
from igtrack_jax.app import reference as ref
from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.planner import plan, decide
from igtrack_jax.scenarios import group_params, stack

OBJECTIVES = ("ig", "kf")
HORIZONS = (1, 3, 6)
N_PER = 16  # problems per (objective, horizon): 2 x 3 x 16 = 96 >= 50
H_MAX = 6
WITHIN = 0.01  # the 1% quality band
BAR = 0.95  # share of problems that must lie inside it
START_RTOL = 1e-12  # rounding slack of "never worse than its starts" (same function, same inputs)
BOX_RTOL = 1e-12  # rounding slack of the box check (x in [-1, 1] times the bound)


def _batch(probs):
    params = stack([group_params(p["group"]) for p in probs])
    mean, cov, uav = (jnp.asarray(np.stack([p[k] for p in probs])) for k in ("mean", "cov", "uav"))
    return mean, cov, uav, params


PRESETS = ("default", "v0.1")  # the planner settings under test (PlannerConfig.preset)
#: the same, as parameters: the v0.1 preset's runs are in the slow set (CI time)
PRESET_PARAMS = ("default", pytest.param("v0.1", marks=pytest.mark.slow))


@pytest.fixture(scope="module")
def references():
    """The SLSQP reference solutions, computed once for both presets."""
    out = {}
    for obj in OBJECTIVES:
        for h in HORIZONS:
            probs = ref.sample_problems(1000 + 10 * h + OBJECTIVES.index(obj), N_PER, horizon=h)
            out[obj, h] = (probs, ref.solve_many(probs, obj))
    return out


@pytest.fixture(scope="module", params=PRESET_PARAMS)
def quality(request, references):
    """All planner solutions of one preset, beside the reference's."""
    out = {}
    for obj in OBJECTIVES:
        config = Config(
            objective=obj, max_horizon=H_MAX, planner=PlannerConfig.preset(request.param)
        )
        solver = jax.jit(jax.vmap(lambda m, c, u, w, h, p: decide(m, c, u, w, h, p, config)))
        for h in HORIZONS:
            probs, many = references[obj, h]
            mean, cov, uav, params = _batch(probs)
            warm = jnp.zeros((N_PER, H_MAX, 2))
            t0 = time.perf_counter()
            res = jax.block_until_ready(solver(mean, cov, uav, warm, jnp.full((N_PER,), h), params))
            t_jax = time.perf_counter() - t0
            out[obj, h] = dict(
                probs=probs,
                value=np.asarray(res.value),
                actions=np.asarray(res.actions),
                start_values=np.asarray(res.start_values),
                ref=many.values,
                ref_actions=[r.actions for r in many.results],
                t_jax=t_jax,
                t_ref=many.time_s,
            )
    return out


@pytest.mark.parametrize("obj", OBJECTIVES)
def test_quality_against_slsqp(quality, obj):
    """At least 95% of the problems within 1% of the SLSQP multi-start reference."""
    ok, ratios, failures = [], [], []
    for h in HORIZONS:
        q = quality[obj, h]
        r = q["value"] / q["ref"]
        w = within(obj, q["value"], q["ref"], WITHIN)
        ok.append(w)
        ratios.append(r)
        for i in np.flatnonzero(~w):
            p = q["probs"][i]
            failures.append(
                f"  {obj} H={h} group {p['group']} {p['geometry']}: planner {q['value'][i]:.6g}"
                f" ref {q['ref'][i]:.6g} ratio {r[i]:.6f}; mean {p['mean'].tolist()}"
                f" uav {p['uav'].tolist()}"
            )
        print(
            f"\n[planner quality] {obj} H={h}: within 1% {w.mean():.3f}, median ratio "
            f"{np.median(r):.9f}, min {r.min():.6f}, max {r.max():.6f}; jax batch "
            f"{q['t_jax'] * 1e3:.1f} ms (incl. compile on first H), "
            f"scipy {q['t_ref'] / N_PER * 1e3:.1f} ms/problem"
        )
    ok, ratios = np.concatenate(ok), np.concatenate(ratios)
    share = ok.mean()
    print(
        f"[planner quality] {obj} ALL ({ok.size} problems): within 1% {share:.3f}, "
        f"median ratio value/ref {np.median(ratios):.9f}"
    )
    if failures:
        print("\n".join(failures))
    assert share >= BAR, "planner outside 1% of SLSQP on:\n" + "\n".join(failures)


@pytest.mark.parametrize("obj", OBJECTIVES)
def test_never_worse_than_own_starts(quality, obj):
    """The reported value is at least as good as every start (rounding slack 1e-12)."""
    for h in HORIZONS:
        q = quality[obj, h]
        if obj == "ig":
            best = q["start_values"].max(axis=1)
            assert np.all(q["value"] >= best * (1 - START_RTOL))
        else:
            best = q["start_values"].min(axis=1)
            assert np.all(q["value"] <= best * (1 + START_RTOL))


@pytest.mark.parametrize("obj", OBJECTIVES)
def test_actions_inside_box_and_value_consistent(quality, obj):
    """Actions inside the box (slack 1e-12 relative); the reported value is the
    independent NumPy objective of the reported actions (rtol 1e-9, see
    test_reference), so it is the J and not a loss."""
    for h in HORIZONS:
        q = quality[obj, h]
        for p, a, v in zip(q["probs"], q["actions"], q["value"]):
            pp = group_params(p["group"])
            assert a.shape == (H_MAX, 2)
            assert np.all(np.abs(a[:, 0]) <= float(pp.accel_max) * (1 + BOX_RTOL))
            assert np.all(np.abs(a[:, 1]) <= float(pp.bank_max) * (1 + BOX_RTOL))
            want = ref.value(obj, a[:h], p["mean"], p["cov"], p["uav"], pp)
            np.testing.assert_allclose(v, want, rtol=1e-9)


def test_horizon_one_is_constant(quality):
    """docs/theory.md: with H = 1 the objective is constant, so planner and
    reference agree to rounding (rtol 1e-9) and the planner returns its first
    start, the (zero) warm start, exactly."""
    for obj in OBJECTIVES:
        q = quality[obj, 1]
        np.testing.assert_allclose(q["value"], q["ref"], rtol=1e-9)
        assert np.all(q["actions"] == 0.0)


# ---------------------------------------------------------------- contracts

SMALL = {
    (obj, preset): Config(
        objective=obj, max_horizon=3, planner=PlannerConfig.preset(preset).replace(iterations=10)
    )
    for obj in OBJECTIVES
    for preset in PRESETS
}
#: batched vs one-at-a-time: (atol on actions [m/s^2, rad], rtol on values). The v0.1
#: preset searches in float64 (rounding only); the default searches in float32, whose
#: vectorised and scalar code paths round differently (about 1e-7 relative), and the
#: difference can move a search step, so its bound is looser.
VMAP_TOL = {"v0.1": (1e-12, 1e-12), "default": (1e-4, 1e-6)}


def _small_problems(seed, n):
    probs = ref.sample_problems(seed, n, horizon=(1, 2, 3), groups=("II",))
    rng = np.random.default_rng(seed)
    scale = np.array([5.0, np.pi / 4])
    warm = rng.uniform(-1.2, 1.2, (n, 3, 2)) * scale  # partly outside: plan clips it
    return probs, jnp.asarray(warm)


@pytest.mark.parametrize("preset", PRESET_PARAMS)
@pytest.mark.parametrize("obj", OBJECTIVES)
def test_vmap_equals_loop(obj, preset):
    """``vmap(plan)`` over problems (traced horizons 1..3, random warm starts)
    equals ``plan`` called one at a time (:data:`VMAP_TOL`: 1e-12 for v0.1; 1e-4 on
    actions, 1e-6 relative on values for the float32-search default). H = 1
    returns the clipped warm start exactly."""
    config = SMALL[obj, preset]
    atol, rtol = VMAP_TOL[preset]
    params = group_params("II")
    probs, warm = _small_problems(21, 6)
    mean, cov, uav, _ = _batch(probs)
    hs = jnp.asarray([p["horizon"] for p in probs])

    batched = jax.vmap(
        lambda m, c, u, w, h: plan(m, c, u, params, config=config, warm=w, horizon=h)
    )(mean, cov, uav, warm, hs)
    for i in range(len(probs)):
        one = plan(mean[i], cov[i], uav[i], params, config=config, warm=warm[i], horizon=hs[i])
        np.testing.assert_allclose(batched.actions[i], one.actions, rtol=0, atol=atol)
        np.testing.assert_allclose(batched.value[i], one.value, rtol=rtol)
        np.testing.assert_allclose(batched.start_values[i], one.start_values, rtol=1e-12)
        if int(hs[i]) == 1:
            clipped = np.clip(
                np.asarray(warm[i]), -np.array([5.0, np.pi / 4]), np.array([5.0, np.pi / 4])
            )
            np.testing.assert_allclose(one.actions, clipped, rtol=0, atol=1e-12)


def test_no_retrace_on_second_call():
    """A second ``plan`` call with new values and a different horizon but the same
    shapes reuses the compiled function (jit cache size unchanged)."""
    config = SMALL["kf", "default"]
    params = group_params("I")
    probs, warm = _small_problems(31, 2)
    mean, cov, uav, _ = _batch(probs)
    jax.block_until_ready(
        plan(mean[0], cov[0], uav[0], params, config=config, warm=warm[0], horizon=3)
    )
    size = planner.decide_jit._cache_size()
    jax.block_until_ready(
        plan(mean[1], cov[1], uav[1], group_params("IV"), config=config, warm=warm[1], horizon=2)
    )
    jax.block_until_ready(plan(mean[1], cov[1], uav[1], params, config=config))
    assert planner.decide_jit._cache_size() == size
