"""Derivatives w.r.t. Params (igtrack_jax.gradients and the planner's envelope value).

Every derivative is checked against central finite differences of the *same*
function: the objective at the planner's normalised actions held fixed (value
gradient), :func:`gradients.replay` along the recorded action sequence
(fixed-flight closed-loop gradient), and the re-planning closed loop itself
(through-planner gradient). Steps and tolerances are stated per test. The
worked examples of docs/objectives.md are run and their shown numbers checked.
"""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import gradients as G
from igtrack_jax.objectives import get_objective
from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.planner import action_scale, plan, decide
from igtrack_jax.scenarios import group_params, group_scenario
from igtrack_jax.simulate import simulate_batch_jit, simulate_batch, trial_keys

LEAVES = (
    "dt",
    "altitude",
    "g",
    "sigma_r",
    "sigma_phi",
    "v_max",
    "accel_max",
    "bank_max",
    "q_filter",
    "eps",
)
GEOMETRIES = [  # (mean, cov diag, uav): near, crossing, 1.5 km
    (
        jnp.array([100.0, 20.0, 15.0, 0.0]),
        jnp.array([9.0, 16.0, 1.0, 1.0]),
        jnp.array([0.0, 50.0, 30.0, 0.0]),
    ),
    (
        jnp.array([-40.0, 60.0, -5.0, 10.0]),
        jnp.array([4.0, 4.0, 2.0, 2.0]),
        jnp.array([0.0, 0.0, 28.0, 2.0]),
    ),
    (
        jnp.array([1500.0, -300.0, 10.0, 0.0]),
        jnp.array([30.0, 30.0, 4.0, 4.0]),
        jnp.array([0.0, 0.0, 30.0, -0.5]),
    ),
]


#: Relative finite-difference steps: AD must agree with the best of them. Small
#: steps lose to rounding (worst for ig-4x4, whose 4x4 determinant cancels to
#: ~1e-13, and for derivatives far below the value's scale), large ones to
#: truncation (the IG ridges), so no single step suits every leaf and geometry.
STEPS = (1e-3, 1e-4, 1e-5, 1e-6)


def _check_value_gradient(objective, group="II"):
    """jax.jacrev of plan's (value, actions) w.r.t. Params: the value's gradient is
    finite, equals value_gradient (rtol 1e-10) and equals central differences of
    J(x* scale(p), p) at the planner's normalised actions x* held fixed: at the
    best of the steps h = STEPS x |p|, |AD - FD| <= 1e-6 |FD| + 1e-13 |J| / h (the
    second term: the quotient's rounding level); the actions' Jacobian is exactly zero
    (stop_gradient), and the forward result under differentiation equals the
    plain jitted plan exactly."""
    params = group_params(group)
    config = Config(objective=objective)
    jac_plan = jax.jit(
        jax.jacrev(
            lambda p, m, c, u: decide(m, c, u, jnp.zeros((6, 2)), jnp.asarray(6), p, config)[:2]
        )
    )
    fn = get_objective(objective).fn
    J_fixed = jax.jit(
        lambda p, x, m, c, u: fn(x * action_scale(p)[None, :], m, c, u, jnp.asarray(6), p)
    )
    worst = 0.0
    for mean, cdiag, uav in GEOMETRIES:
        cov = jnp.diag(cdiag)
        g_actions, g = jac_plan(params, mean, cov, uav)  # PlanResult[:2] = (actions, value)
        assert all(bool(jnp.isfinite(x)) for x in g)
        assert all(bool(jnp.all(x == 0.0)) for x in g_actions)
        V, g2 = G.value_and_gradient(mean, cov, uav, params, config=config)
        res = plan(mean, cov, uav, params, config=config)
        assert float(V) == float(res.value)
        x = res.actions / action_scale(params)[None, :]
        for leaf in params._fields:
            # the same derivative from two compiled programs (and x* recovered as
            # actions / scale): rounding only, ~1e-15, ~4e-12 for ig-4x4
            np.testing.assert_allclose(
                float(getattr(g2, leaf)), float(getattr(g, leaf)), rtol=1e-10, atol=1e-300
            )
        for leaf in LEAVES:
            v = float(getattr(params, leaf))
            ad = float(getattr(g, leaf))
            errs, fds = [], []
            for r in STEPS:
                h = r * abs(v)
                fp = J_fixed(params._replace(**{leaf: jnp.asarray(v + h)}), x, mean, cov, uav)
                fm = J_fixed(params._replace(**{leaf: jnp.asarray(v - h)}), x, mean, cov, uav)
                fds.append(float((fp - fm) / (2 * h)))
                # excess over the rounding level of the quotient, 1e-13 |J| / h
                # (about 500 ulp of J: the value's own rounding is a few ulp, and the
                # default planner's float32 search moves the actions at ulp level)
                errs.append(abs(ad - fds[-1]) - 1e-13 * abs(float(V)) / h)
            i = int(np.argmin(errs))
            assert errs[i] <= 1e-6 * abs(fds[i]), (objective, leaf, ad, fds)
            if fds[i] != 0.0:
                worst = max(worst, abs(ad - fds[i]) / abs(fds[i]))
        assert float(g.q_truth) == 0.0  # no objective uses the truth noise
    print(f"\n[value gradient] {objective}: worst relative |AD - FD| (best step) {worst:.1e}")


def test_plan_value_gradient_ig():
    _check_value_gradient("ig")


@pytest.mark.slow
@pytest.mark.parametrize("objective", ["kf", "ig-logdet", "pcrlb", "ig-4x4"])
def test_plan_value_gradient_other_objectives(objective):
    _check_value_gradient(objective)


# ------------------------------------------------------------------ closed loop

CL_CONFIG = Config(objective="kf", trials=2, steps=10, max_horizon=4)
CL_KEYS = trial_keys(0, 2)


@pytest.fixture(scope="module")
def recorded():
    """Closed-loop actions of groups I and II (CL_CONFIG), params traced."""
    out = {}
    for group in ("I", "II"):
        p = group_params(group)
        traj = simulate_batch_jit(CL_KEYS, group_scenario(group), p, jnp.asarray(4), CL_CONFIG)
        out[group] = (p, traj)
    return out


def test_replay_reproduces_closed_loop_exactly(recorded):
    """Replaying the recorded actions at the same Params gives the closed loop's
    truth, estimates, covariances and errors bit for bit."""
    for group, (p, traj) in recorded.items():
        rep = G.replay_batch(CL_KEYS, group_scenario(group), p, traj.actions, CL_CONFIG)
        for name in ("truth", "estimate", "estimate_cov", "uav", "measurements", "error"):
            assert np.array_equal(getattr(rep, name), getattr(traj, name)), name


@pytest.mark.parametrize(
    "metric", ["mean_error", pytest.param("final_rmse", marks=pytest.mark.slow)]
)
def test_fixed_flight_gradient_matches_replay_differences(recorded, metric):
    """closed_loop_gradient (fixed flight, K = 10, 2 trials, groups I and II) equals
    central differences of the replayed metric along the same actions: step
    1e-4 |p|, tolerance 1e-5 relative (measured ~1e-8 in group I, <= 3e-6 in
    group II; smaller steps are worse there: the floored conversion's rounding)."""
    for group, (p, traj) in recorded.items():
        sc = group_scenario(group)
        val, g = G.closed_loop_gradient(metric, CL_KEYS, sc, p, 4, CL_CONFIG, actions=traj.actions)
        f = lambda pp: G.replay_metric(metric, CL_KEYS, sc, pp, traj.actions, CL_CONFIG)  # noqa: E731
        # the same function compiled with and without its gradient: rounding only
        # (amplified by group II's ill-conditioned steps; measured 7e-13)
        assert float(val) == pytest.approx(float(f(p)), rel=1e-10)
        for leaf in ("altitude", "sigma_r", "sigma_phi", "q_filter"):
            fd = float(G.central_difference(f, p, leaf, 1e-4 * float(getattr(p, leaf))))
            ad = float(getattr(g, leaf))
            assert ad == pytest.approx(fd, rel=1e-5), (group, metric, leaf, ad, fd)


def test_plain_closed_loop_gradient_is_the_fixed_flight_gradient(recorded):
    """Because plan's actions carry no gradient, jax.grad of a metric of the plain
    closed loop (simulate_batch) is finite and equals the fixed-flight gradient
    (rtol 1e-10)."""
    p, traj = recorded["I"]
    sc = group_scenario("I")
    g_plain = jax.jit(
        jax.grad(
            lambda pp: jnp.mean(simulate_batch(CL_KEYS, sc, pp, jnp.asarray(4), CL_CONFIG).error)
        )
    )(p)
    _, g_fixed = G.closed_loop_gradient(
        "mean_error", CL_KEYS, sc, p, 4, CL_CONFIG, actions=traj.actions
    )
    for leaf in p._fields:
        a, b = float(getattr(g_plain, leaf)), float(getattr(g_fixed, leaf))
        assert np.isfinite(a)
        assert a == pytest.approx(b, rel=1e-10, abs=1e-12 * max(abs(b), 1.0))


@pytest.mark.slow
def test_through_planner_gradient_matches_closed_loop_differences():
    """through_planner=True, planner_gradient="unrolled" on a 5-step loop (group I, kf
    planner, 2 trials): the differentiable loop's forward equals simulate_batch_jit
    exactly, and its gradient w.r.t.
    altitude and sigma_r equals central differences of the re-planning closed loop
    (simulate_batch_jit), step 1e-6 |p|, rtol 1e-6 (measured ~1e-8; over 50 steps the loop
    is chaotic and the derivative is local to steps below ~1e-8 |p|, see
    docs/objectives.md). The kf planner's 14 Adam steps stop short of the optimum, so
    this is the unrolled derivative's check; the implicit one's is
    tests/test_implicit_gradient.py."""
    # a float64 search: differentiating through the default float32 search gives
    # derivatives of float32 accuracy (docs/objectives.md)
    config = Config(objective="kf", trials=2, steps=5, planner=PlannerConfig(dtype="float64"))
    keys = trial_keys(0, 2)
    sc, p = group_scenario("I"), group_params("I")
    loop = jax.jit(
        jax.vmap(
            lambda k, pp: G.closed_loop(
                k, sc, pp, jnp.asarray(6), config, differentiable="unrolled"
            )[0],
            in_axes=(0, None),
        )
    )
    ref = simulate_batch_jit(keys, sc, p, jnp.asarray(6), config)
    assert np.array_equal(loop(keys, p), ref.error)
    val, g = G.closed_loop_gradient(
        "mean_error", keys, sc, p, 6, config, through_planner=True, planner_gradient="unrolled"
    )
    f = jax.jit(lambda pp: jnp.mean(simulate_batch_jit(keys, sc, pp, jnp.asarray(6), config).error))
    assert float(val) == pytest.approx(float(f(p)), rel=1e-10)
    for leaf in ("altitude", "sigma_r"):
        fd = float(G.central_difference(f, p, leaf, 1e-6 * float(getattr(p, leaf))))
        assert float(getattr(g, leaf)) == pytest.approx(fd, rel=1e-6), leaf


# --------------------------------------------------------------- docs examples

DOC = Path(__file__).resolve().parents[1] / "docs" / "objectives.md"


def _doc_example(tag):
    """The python block after the marker ``<!-- example: tag -->`` and the output
    block after it, from docs/objectives.md."""
    text = DOC.read_text()
    part = text.split(f"<!-- example: {tag} -->", 1)[1]
    code = re.search(r"```python\n(.*?)```", part, re.S).group(1)
    shown = re.search(r"```text\n(.*?)```", part, re.S).group(1)
    return code, shown


def _numbers(text):
    return [float(x) for x in re.findall(r"-?\d+\.\d+(?:e-?\d+)?", text)]


@pytest.mark.slow
@pytest.mark.parametrize("tag", ["altitude", "sensitivity"])
def test_docs_examples_reproduce_shown_output(tag, capsys):
    """The worked examples run as shown and print the shown numbers (rtol 1e-3:
    different BLAS or CPUs may change the last digits of the closed loop)."""
    code, shown = _doc_example(tag)
    exec(compile(code, str(DOC), "exec"), {"__name__": "__doc_example__"})
    out = capsys.readouterr().out
    got, want = _numbers(out), _numbers(shown)
    assert len(got) == len(want), (out, shown)
    np.testing.assert_allclose(got, want, rtol=1e-3)
