"""The implicit derivative of a decision (``decide(..., differentiable="implicit")``)
and the closed-loop gradient built on it (``closed_loop_gradient(...,
through_planner=True)``, ``planner_gradient="implicit"``).

Checked against the derivative of the unrolled search, against central finite
differences of the decision and of the full re-planning closed loop, and on its
degenerate cases (active bounds, a start that wins, flat, singular and indefinite
Hessians). The forward values are those of the plain planner, bit for bit. Steps and
tolerances are stated per test, with the measured agreement.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import gradients as G
from igtrack_jax import planner as P
from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.scenarios import group_params, group_scenario
from igtrack_jax.simulate import simulate_batch_jit, trial_keys

# ----------------------------------------------------------------- linear algebra


def _spd(rng, n):
    R = rng.normal(size=(n, n))
    return R @ R.T / n + np.eye(n)


def test_ift_solve_free_block_matches_numpy():
    """On the free block ``w = B_FF^-1 b_F`` (numpy.linalg.solve, 1e-10 relative),
    exactly 0 on the other coordinates whatever ``B`` holds there."""
    rng = np.random.default_rng(0)
    n = 8
    B = _spd(rng, n)
    B[0, :] = B[:, 0] = 1e6  # coupling to a fixed coordinate must not matter
    b = rng.normal(size=n)
    free = np.array([False, True, True, False, True, True, True, False])
    w = np.asarray(P.ift_solve(jnp.asarray(B), jnp.asarray(b), jnp.asarray(free)))
    f = np.flatnonzero(free)
    np.testing.assert_allclose(w[f], np.linalg.solve(B[np.ix_(f, f)], b[f]), rtol=1e-10)
    assert np.all(w[~free] == 0.0)


def test_ift_solve_indefinite_and_singular_keep_positive_curvature():
    """An indefinite, singular free block: only the directions of positive curvature
    above the cutoff are inverted (the others give 0), so ``w`` is the positive part's
    pseudo-inverse applied to ``b`` (1e-10 relative), finite."""
    rng = np.random.default_rng(1)
    Q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    lam = np.array([-2.0, 0.0, 1e-14, 0.5, 3.0])  # negative, zero, below the cutoff, kept
    B = (Q * lam) @ Q.T
    b = rng.normal(size=5)
    w = np.asarray(P.ift_solve(jnp.asarray(B), jnp.asarray(b), jnp.ones(5, bool)))
    keep = lam > P.IFT_RCOND * np.max(np.abs(B))
    expected = (Q[:, keep] / lam[keep]) @ (Q[:, keep].T @ b)
    np.testing.assert_allclose(w, expected, rtol=1e-10, atol=1e-12)
    assert keep.tolist() == [False, False, False, True, True]


@pytest.mark.parametrize("bad", ["nan_hessian", "inf_rhs", "zero", "no_free"])
def test_ift_solve_never_returns_non_finite(bad):
    """A non-finite Hessian or right-hand side, an all-zero Hessian, no free
    coordinate: ``w`` is finite (zero)."""
    n = 4
    B, b, free = np.eye(n), np.ones(n), np.ones(n, bool)
    if bad == "nan_hessian":
        B[1, 2] = np.nan
    elif bad == "inf_rhs":
        b[0] = np.inf
    elif bad == "zero":
        B = np.zeros((n, n))
    else:
        free[:] = False
    w = np.asarray(P.ift_solve(jnp.asarray(B), jnp.asarray(b), jnp.asarray(free)))
    assert np.all(w == 0.0)


def test_decision_sets_partition():
    """Flat at the start value: unmoved; flat elsewhere: on a plateau; at a bound
    with the gradient pushing out (or zero): active; at a bound with the gradient
    pointing in, and inside: free."""
    x = jnp.array([0.3, 0.2, -1.0, 1.0, 1.0, -1.0, 0.1])
    x0 = jnp.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    g = jnp.array([0.0, 0.0, 2.0, -1.0, 0.0, -3.0, 1e-9])
    B = jnp.eye(7).at[0, 0].set(0.0).at[1, 1].set(0.0)
    sets = [np.asarray(s).astype(int).tolist() for s in P.decision_sets(x, g, B, x0)]
    assert sets == [
        [1, 0, 0, 0, 0, 0, 0],  # unmoved
        [0, 1, 0, 0, 0, 0, 0],  # flat (a plateau)
        [0, 0, 1, 1, 1, 0, 0],  # active
        [0, 0, 0, 0, 0, 1, 1],  # free
    ]


def test_planner_gradient_mode():
    """``differentiable``: False/None none, True the implicit one, the two names as
    given, anything else a ValueError; the closed-loop gradient checks its option."""
    assert P.planner_gradient_mode(False) is None
    assert P.planner_gradient_mode(True) == "implicit"
    assert [P.planner_gradient_mode(m) for m in P.PLANNER_GRADIENTS] == ["implicit", "unrolled"]
    with pytest.raises(ValueError, match="differentiable"):
        P.planner_gradient_mode("adjoint")
    with pytest.raises(ValueError, match="planner_gradient"):
        G.closed_loop_gradient(
            "mean_error",
            trial_keys(0, 1),
            group_scenario("I"),
            group_params("I"),
            2,
            Config(trials=1, steps=2),
            through_planner=True,
            planner_gradient="adjoint",
        )


# ------------------------------------------------------------------ one decision

MEAN = jnp.array([100.0, 20.0, 15.0, 0.0])
COV = jnp.diag(jnp.array([9.0, 16.0, 1.0, 1.0]))
UAV = jnp.array([0.0, 50.0, 30.0, 0.0])
DEC_CONFIG = Config(objective="ig", planner=PlannerConfig(dtype="float64"))
DEC_LEAVES = ("altitude", "sigma_r", "sigma_phi", "v_max", "bank_max", "q_filter")


def _actions(params, mode, config=DEC_CONFIG, horizon=6, warm=None):
    warm = jnp.zeros((6, 2)) if warm is None else warm
    return P.decide(
        MEAN, COV, UAV, warm, jnp.asarray(horizon), params, config, differentiable=mode
    ).actions


@pytest.fixture(scope="module")
def decision():
    """The plain decision (group I, ig, float64 search) and the Jacobians of its
    actions w.r.t. Params, implicit and unrolled."""
    p = group_params("I")
    plain = jax.jit(lambda pp: _actions(pp, False))
    jac = {m: jax.jit(jax.jacrev(lambda pp, m=m: _actions(pp, m)))(p) for m in P.PLANNER_GRADIENTS}
    return p, plain, jac


def test_implicit_decision_forward_is_the_plain_decision(decision):
    """The implicit decision's actions, value and start values equal the plain
    decide's bit for bit (the same forward computation), also under jax.vjp."""
    p, plain, _ = decision
    full = jax.jit(
        lambda pp, m: P.decide(
            MEAN, COV, UAV, jnp.zeros((6, 2)), jnp.asarray(6), pp, DEC_CONFIG, differentiable=m
        ),
        static_argnums=1,
    )
    ref, imp = full(p, False), full(p, "implicit")
    for a, b in zip(ref, imp):
        assert np.array_equal(a, b)
    prim = jax.jit(lambda pp: jax.vjp(lambda q: _actions(q, "implicit"), pp)[0])(p)
    assert np.array_equal(prim, plain(p))


def test_implicit_decision_matches_unrolled_and_differences(decision):
    """d actions / d p, implicit vs unrolled: per leaf, max |imp - unr| <= 1e-4 max |unr|
    (measured <= 1.4e-6: the polish's stopping error); vs central differences of the
    plain decision, best of the steps 1e-4..1e-7 |p|: <= 1e-3 max |FD| + 1e-9 (measured
    <= 1e-5; the differences resolve the search's convergence only to ~1e-6)."""
    p, plain, jac = decision
    for leaf in DEC_LEAVES:
        imp, unr = (np.asarray(getattr(jac[m], leaf)) for m in P.PLANNER_GRADIENTS)
        assert np.all(np.isfinite(imp))
        scale = np.max(np.abs(unr))
        assert np.max(np.abs(imp - unr)) <= 1e-4 * scale + 1e-12, (leaf, imp, unr)
        v = float(getattr(p, leaf))
        errs = []
        for r in (1e-4, 1e-5, 1e-6, 1e-7):
            h = r * abs(v)
            up = plain(p._replace(**{leaf: jnp.asarray(v + h)}))
            down = plain(p._replace(**{leaf: jnp.asarray(v - h)}))
            fd = np.asarray((up - down) / (2 * h))
            errs.append(np.max(np.abs(imp - fd)) - 1e-3 * np.max(np.abs(fd)))
        assert min(errs) <= 1e-9, (leaf, errs)


def test_active_bounds_move_with_the_box(decision):
    """At an active bound the normalised action is held: the physical action's
    derivative is 0 for every leaf but the box's own (``bank_max``: +-1 on a bank row at
    +-1), exactly; the plan here has such bounds (the first action is (1, -1))."""
    p, plain, jac = decision
    x = np.asarray(plain(p)) / np.array([float(p.accel_max), float(p.bank_max)])
    jb = np.asarray(jac["implicit"].bank_max)
    at_bank_bound = np.abs(x[:, 1]) == 1.0
    assert at_bank_bound[0] and x[0, 0] == 1.0
    np.testing.assert_array_equal(jb[at_bank_bound, 1], x[at_bank_bound, 1])
    for leaf in ("altitude", "sigma_r", "v_max"):
        assert np.all(np.asarray(getattr(jac["implicit"], leaf))[0] == 0.0), leaf


def test_a_start_that_wins_gets_the_start_derivative():
    """H = 1: the objective is constant and the warm start wins unrefined; its
    derivative is the start's: d actions / d warm is the identity inside the box (a
    warm action beyond the box is clipped: 0), and the loop stays finite."""
    p = group_params("I")
    warm = jnp.tile(jnp.array([[0.5, 0.2]]), (6, 1)).at[0, 1].set(5.0)  # bank 5 rad: clipped
    jw = jax.jit(jax.jacrev(lambda w: _actions(p, "implicit", horizon=1, warm=w)))(warm)
    jw = np.asarray(jw).reshape(12, 12)
    expected = np.eye(12)
    expected[1, 1] = 0.0
    np.testing.assert_array_equal(jw, expected)


# ------------------------------------------------------------------- closed loop

#: A planner converged to its optimum (40 exact-Hessian Newton steps, float64 search):
#: the implicit derivative is then the derivative of what the loop computes.
CONVERGED = PlannerConfig(
    dtype="float64", newton_iterations=40, hessian_update="none", hessian_every=1
)
CL_LEAVES = ("altitude", "sigma_r", "sigma_phi", "q_filter", "bank_max")


def _check_closed_loop(group, config, modes, rtol_fd):
    """The implicit closed-loop gradient (2 trials, ``config.steps`` steps, H = 6) vs
    central differences of the re-planning loop (``simulate_batch_jit``), best of the
    steps 1e-5, 1e-6 |p| (<= ``rtol_fd`` relative); its forward equals
    simulate_batch_jit bit for bit, and its value is the loop's mean error (1e-14).
    Returns the worst relative deviations from the differences (implicit and, if in
    ``modes``, unrolled) and from the fixed-flight gradient (the planner's term, over
    the leaves but ``bank_max``), and the gradients."""
    keys = trial_keys(0, 2)
    sc, p = group_scenario(group), group_params(group)
    h = jnp.asarray(6)
    ref = simulate_batch_jit(keys, sc, p, h, config)
    loop = jax.jit(
        jax.vmap(
            lambda k, pp: G.closed_loop(k, sc, pp, h, config, differentiable="implicit")[0],
            in_axes=(0, None),
        )
    )
    assert np.array_equal(loop(keys, p), ref.error)
    f = jax.jit(lambda pp: jnp.mean(simulate_batch_jit(keys, sc, pp, h, config).error))
    grads = {}
    for m in modes:
        val, grads[m] = G.closed_loop_gradient(
            "mean_error", keys, sc, p, h, config, through_planner=True, planner_gradient=m
        )
        # the same errors (above), summed in another program: rounding only
        assert float(val) == pytest.approx(float(jnp.mean(ref.error)), rel=1e-14)
    _, fixed = G.closed_loop_gradient("mean_error", keys, sc, p, h, config)
    worst = {m: 0.0 for m in modes} | {"planner_term": 0.0}
    for leaf in CL_LEAVES:
        v = float(getattr(p, leaf))
        fds = [float(G.central_difference(f, p, leaf, r * abs(v))) for r in (1e-5, 1e-6)]
        for m in modes:
            ad = float(getattr(grads[m], leaf))
            assert np.isfinite(ad)
            worst[m] = max(worst[m], min(abs(ad - fd) / abs(fd) for fd in fds))
        ad = float(getattr(grads["implicit"], leaf))
        err = min(abs(ad - fd) / abs(fd) for fd in fds)
        assert err <= rtol_fd, (group, leaf, ad, fds)
        if leaf != "bank_max":  # the box's own leaf: 0 at a fixed flight
            worst["planner_term"] = max(
                worst["planner_term"], abs(ad - float(getattr(fixed, leaf))) / abs(ad)
            )
    print(f"\n[implicit closed loop] group {group}: worst relative deviation {worst}")
    return worst, grads


def test_closed_loop_implicit_matches_differences():
    """Group IV, ig, 2 trials x 5 steps, the converged planner: the implicit
    closed-loop gradient of the mean error w.r.t. altitude, sigma_r, sigma_phi,
    q_filter and bank_max equals central differences of the re-planning loop to 1e-3
    relative (measured <= 1.1e-4, bank_max; <= 1.4e-5 for the others). The planner's
    reaction matters here: the fixed-flight gradient differs by up to 72% (sigma_phi;
    bank_max has none at a fixed flight),
    so dropping the planner's term fails this test."""
    config = Config(objective="ig", trials=2, steps=5, planner=CONVERGED)
    worst, _ = _check_closed_loop("IV", config, ("implicit",), 1e-3)
    assert worst["planner_term"] > 0.1


@pytest.mark.slow
@pytest.mark.parametrize("group", ["I", "II", "III", "IV"])
def test_closed_loop_implicit_four_groups(group):
    """Every group, ig, 2 trials x 5 steps, the converged planner: implicit vs central
    differences of the re-planning loop, rtol 1e-3 (measured <= 1.1e-4), and vs the
    unrolled derivative. In groups I-III the two agree to 1e-6 relative (measured:
    equal; the decisions' first actions sit at bounds or on plateaus, so only the box
    moves them). In group IV the unrolled derivative is off the differences by up to
    144% (measured: bank_max -0.0162 unrolled, -0.0066 implicit and differences;
    sigma_phi 2.51 against 1.94) and the
    implicit one is the closer (worst over the leaves)."""
    config = Config(objective="ig", trials=2, steps=5, planner=CONVERGED)
    worst, grads = _check_closed_loop(group, config, ("implicit", "unrolled"), 1e-3)
    if group == "IV":
        assert worst["implicit"] < worst["unrolled"]
    else:
        for leaf in CL_LEAVES:
            imp, unr = (float(getattr(grads[m], leaf)) for m in ("implicit", "unrolled"))
            assert imp == pytest.approx(unr, rel=1e-6), (group, leaf)


def test_closed_loop_implicit_default_planner_is_finite():
    """The default planner (float32 search, 16-step SR1 polish), group I, 2 trials x 4
    steps: the implicit gradient is finite for every leaf (the through-planner gradient
    of the default planner has no NaN)."""
    config = Config(objective="ig", trials=2, steps=4)
    _, g = G.closed_loop_gradient(
        "mean_error",
        trial_keys(0, 2),
        group_scenario("I"),
        group_params("I"),
        6,
        config,
        through_planner=True,
    )
    assert all(bool(jnp.isfinite(x)) for x in g)
