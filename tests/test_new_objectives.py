"""The research objectives ``ig-logdet``, ``pcrlb`` and ``ig-4x4`` (objectives.py, after
``ig`` and ``kf``).

Oracles: the NumPy re-implementations in :mod:`igtrack_jax.app.reference`
(``VALUE_FNS``), written from the formulas in their direct forms (``slogdet`` of
``I + P G_i``; the PCRLB information recursion with explicit 4x4 inverses; the 4x4
FIM built as ``(H A^i)^T F H A^i`` with a generic ``det``), on random problems of
every group and horizons 1, 3, 6, 10; central finite differences of the same
oracles for the action gradients; and, for planner quality, the SciPy SLSQP
multi-start reference ``reference.solve``.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from helpers import finite, random_problems, within
from igtrack_jax.app import reference as ref
from igtrack_jax.objectives import OBJECTIVES, get_objective, planning_loss
from igtrack_jax.params import Config, default_P0
from igtrack_jax.planner import decide
from igtrack_jax.scenarios import GROUPS, group_params, stack

NEW = ("ig-logdet", "pcrlb", "ig-4x4")
H_MAX = 10
HORIZONS = (1, 3, 6, 10)
PARAMS = {g: group_params(g) for g in sorted(GROUPS)}


#: Random problems: UAV anywhere, target at d_min..d_max (log-uniform), random
#: SPD covariance (eigenvalues 1..200, symmetrised), actions uniform in the box.
_problems = functools.partial(random_problems, h_max=H_MAX, symmetric=True)


_JIT = {name: jax.jit(get_objective(name).fn) for name in NEW}
_BATCH = {
    name: jax.jit(jax.vmap(get_objective(name).fn, in_axes=(0, 0, 0, 0, 0, None))) for name in NEW
}


def test_registered_with_sense():
    """The three names are registered next to ig and kf with their senses."""
    assert {"ig", "kf", *NEW} <= set(OBJECTIVES)
    assert get_objective("ig-logdet").maximize and get_objective("ig-4x4").maximize
    assert not get_objective("pcrlb").maximize
    assert set(ref.VALUE_FNS) <= set(OBJECTIVES)  # every oracle's sense is the registry's


@pytest.mark.parametrize("name", NEW)
@pytest.mark.parametrize("group", sorted(GROUPS))
def test_match_numpy_oracle(name, group):
    """Each objective equals its NumPy oracle (rtol 1e-9) on 5 random problems per
    horizon h = 1, 3, 6, 10 (actions (10, 2) with a traced horizon h against the
    oracle on actions[:h]). Measured agreement: ~1e-15 for ig-logdet and pcrlb,
    ~1e-13 for ig-4x4 (cancellation in the 4x4 determinant)."""
    params = PARAMS[group]
    rng = np.random.default_rng(300 + sorted(GROUPS).index(group) + 10 * NEW.index(name))
    probs = [p for h in HORIZONS for p in _problems(rng, 5, h)]
    a, m, c, u, h = (np.stack([p[k] for p in probs]) for k in range(5))
    got = np.asarray(_BATCH[name](a, m, c, u, h.astype(np.int64), params))
    want = np.array([ref.value(name, p[0][: p[4]], p[1], p[2], p[3], params) for p in probs])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=0.0)
    if name == "ig-4x4":
        assert np.all(got[h == 1] == 0.0)  # G4_1 is singular: the i = 1 term is exactly 0
        assert np.all(got[h > 1] > 0.0)
    else:
        assert np.all(got > 0.0)


@pytest.mark.parametrize("name", NEW)
def test_masked_horizon_equals_short(name):
    """Actions (10, 2) with horizon h equal actions[:h] with horizon h (rtol 1e-13;
    the same terms added in the same order) and actions past h change nothing
    (exact), every group, h = 1, 3, 6, 10. For h = 1 the value does not depend on
    the actions at all (exact: d_1 depends on no action)."""
    fn = get_objective(name).fn
    long = jax.jit(fn)
    rng = np.random.default_rng(61)
    for h in HORIZONS:
        short = jax.jit(fn)
        for group in sorted(GROUPS):
            params = PARAMS[group]
            for a, m, c, u, _ in _problems(rng, 2, h):
                J_long = float(long(a, m, c, u, jnp.asarray(h), params))
                assert J_long == pytest.approx(
                    float(short(a[:h], m, c, u, jnp.asarray(h), params)), rel=1e-13, abs=0.0
                )
                a2 = a.copy()
                a2[h - 1 :] = rng.uniform(-1, 1, a2[h - 1 :].shape) * [5.0, math.pi / 4]
                assert float(long(a2, m, c, u, jnp.asarray(h), params)) == J_long


@pytest.mark.parametrize("name", NEW)
def test_action_gradient_matches_central_differences_of_oracle(name):
    """jax.grad w.r.t. the actions equals central differences of the NumPy oracle,
    step 1e-5 of the bound (5 m/s^2, pi/4 rad); tolerance 1e-5 max|fd| + 1e-5 |fd|
    (truncation ~step^2 ~ 1e-10 relative, rounding ~1e-16 J / step). The last
    active row and the masked rows have an exactly zero gradient."""
    params = PARAMS["II"]
    grad = jax.jit(jax.grad(get_objective(name).fn))
    scale = np.array([5.0, math.pi / 4])
    for a, m, c, u, h in _problems(np.random.default_rng(62), 3, 6, d_min=100.0, d_max=600.0):
        ga = np.asarray(grad(a, m, c, u, jnp.asarray(h), params))
        fd = np.zeros_like(a)
        for i in range(h):
            for j in range(2):
                step = 1e-5 * scale[j]
                ap, am = a[:h].copy(), a[:h].copy()
                ap[i, j] += step
                am[i, j] -= step
                fd[i, j] = (
                    ref.value(name, ap, m, c, u, params) - ref.value(name, am, m, c, u, params)
                ) / (2 * step)
        tol = 1e-5 * np.abs(fd).max() + 1e-5 * np.abs(fd)
        assert np.all(np.abs(ga - fd) <= tol), (name, ga, fd)
        assert np.all(ga[h - 1 :] == 0.0)


@pytest.mark.parametrize("name", NEW)
def test_params_gradient_matches_central_differences(name):
    """jax.grad w.r.t. altitude, sigma_r, sigma_phi and q_filter at fixed actions
    equals central differences of the JAX objective (relative steps 1e-6;
    tolerance 1e-6 relative + 1e-9 of the largest |FD|)."""
    params = PARAMS["I"]
    fn = jax.jit(get_objective(name).fn)
    gp = jax.jit(jax.grad(get_objective(name).fn, argnums=5))
    for a, m, c, u, h in _problems(np.random.default_rng(63), 2, 6, d_min=80.0, d_max=800.0):
        g = gp(a, m, c, u, jnp.asarray(h), params)
        for leaf in ("altitude", "sigma_r", "sigma_phi", "q_filter"):
            v = float(getattr(params, leaf))
            st_ = 1e-6 * v
            fp = float(
                fn(a, m, c, u, jnp.asarray(h), params._replace(**{leaf: jnp.asarray(v + st_)}))
            )
            fm = float(
                fn(a, m, c, u, jnp.asarray(h), params._replace(**{leaf: jnp.asarray(v - st_)}))
            )
            fd = (fp - fm) / (2 * st_)
            ad = float(getattr(g, leaf))
            assert abs(ad - fd) <= 1e-6 * abs(fd) + 1e-12 * abs(fp), (name, leaf, ad, fd)


def test_ig_logdet_is_shifted_sum_of_logdets():
    """ig-logdet = sum_i log det(P^-1 + G_i) - H log det(P^-1) (the literal form, NumPy,
    rtol 1e-10 on the difference of two O(10) sums)."""
    params = PARAMS["III"]
    for a, m, c, u, h in _problems(np.random.default_rng(64), 3, 6):
        J = float(_JIT["ig-logdet"](a, m, c, u, jnp.asarray(h), params))
        p = ref.numpy_params(params)
        G = np.cumsum(ref.fisher(ref.offsets(a[:h], m, u, p), p), axis=0)
        J0 = np.linalg.inv(c[:2, :2])
        lit = sum(np.linalg.slogdet(J0 + Gi)[1] for Gi in G) - h * np.linalg.slogdet(J0)[1]
        assert J == pytest.approx(lit, rel=1e-10, abs=1e-10)


# ------------------------------------------------------------------- finiteness

FIN_H = 6
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)
_fin = {
    name: jax.jit(
        lambda a, m, c, u, h, p, f=get_objective(name).fn: (
            f(a, m, c, u, h, p),
            jax.grad(f)(a, m, c, u, h, p),
            jax.grad(f, argnums=5)(a, m, c, u, h, p),
            jax.grad(lambda *x: planning_loss(name)(*x)[0])(a, m, c, u, h, p),
        )
    )
    for name in NEW
}

groups = st.sampled_from(sorted(GROUPS))
distances = st.floats(min_value=0.0, max_value=2e4, allow_nan=False)
angles = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)
accel = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
bank = st.floats(min_value=-math.pi / 4, max_value=math.pi / 4, allow_nan=False)
action_seqs = st.lists(st.tuples(accel, bank), min_size=FIN_H, max_size=FIN_H)
horizons = st.integers(min_value=1, max_value=FIN_H)
ZERO = [(0.0, 0.0)] * FIN_H
CORNER = [(5.0, math.pi / 4), (-5.0, -math.pi / 4)] * (FIN_H // 2)


@SETTINGS
@given(
    name=st.sampled_from(NEW),
    group=groups,
    dist=distances,
    ang=angles,
    actions=action_seqs,
    horizon=horizons,
)
@example(name="ig-logdet", group="I", dist=0.0, ang=0.0, actions=ZERO, horizon=FIN_H)
@example(name="pcrlb", group="II", dist=0.0, ang=1.0, actions=ZERO, horizon=3)
@example(name="ig-4x4", group="III", dist=0.0, ang=0.0, actions=ZERO, horizon=FIN_H)
@example(name="ig-4x4", group="IV", dist=0.0, ang=0.0, actions=CORNER, horizon=2)
@example(name="pcrlb", group="IV", dist=2e4, ang=-math.pi, actions=CORNER, horizon=FIN_H)
@example(name="ig-logdet", group="II", dist=2e4, ang=1.0, actions=CORNER, horizon=FIN_H)
def test_values_and_gradients_finite(name, group, dist, ang, actions, horizon):
    """From directly overhead (0 m) to 20 km, every action in the box, all groups:
    the value, its gradients w.r.t. the actions and every Params leaf, and the
    gradient of the planning loss are finite; J >= 0 (ig-4x4: >= -1e-12 H times
    the Hadamard bound prod(diag G4_H) of each determinant, since a
    rank-deficient 4x4 FIM, e.g. F(d_1) = 0 overhead and H = 2, has det 0 only
    up to rounding)."""
    params = PARAMS[group]
    uav = np.array([0.0, 0.0, 30.0, 0.0])
    # the target moves with the UAV: with zero actions every offset equals d (0 overhead)
    mean = np.array([dist * math.cos(ang), dist * math.sin(ang), 30.0, 0.0])
    J, ga, gp, gl = _fin[name](
        np.asarray(actions, float), mean, default_P0(), uav, jnp.asarray(horizon), params
    )
    assert finite((J, ga, gp, gl)), (J, ga, gp, gl)
    if name == "ig-4x4":
        p = ref.numpy_params(params)
        F = ref.fisher(ref.offsets(np.asarray(actions, float)[:horizon], mean, uav, p), p)
        t = np.arange(1, horizon + 1) * p["dt"]
        diag = [
            F[:, 0, 0].sum(),
            F[:, 1, 1].sum(),
            (t**2 * F[:, 0, 0]).sum(),
            (t**2 * F[:, 1, 1]).sum(),
        ]
        assert float(J) >= -1e-12 * horizon * float(np.prod(diag))
    elif name == "pcrlb":
        assert float(J) > 0.0
    else:
        assert float(J) >= 0.0


# ------------------------------------------------------------- planner quality

QUALITY_N = 8  # problems per horizon (3 and 6): 16 per objective
QUALITY_BAR = 0.9


@pytest.mark.slow
@pytest.mark.parametrize("name", NEW)
def test_planner_within_one_percent_of_slsqp(name):
    """The default planner (registered newton_iterations) against multi-start SLSQP
    (``reference.solve``: 5 fixed + 4 random starts) on 16 problems (horizons 3 and
    6, all groups, near / far / overhead geometries): at least 90% within 1%
    (``value >= 0.99 ref`` maximised, ``<= 1.01 ref`` minimised). Measured with
    these seeds: 16/16 for each of the three (see docs/objectives.md)."""
    config = Config(objective=name, max_horizon=6)
    solver = jax.jit(jax.vmap(lambda m, c, u, w, h, p: decide(m, c, u, w, h, p, config)))
    ok = []
    for h in (3, 6):
        probs = ref.sample_problems(2000 + 10 * h, QUALITY_N, horizon=h)
        params = stack([group_params(p["group"]) for p in probs])
        mean, cov, uav = (
            jnp.asarray(np.stack([p[k] for p in probs])) for k in ("mean", "cov", "uav")
        )
        res = solver(
            mean, cov, uav, jnp.zeros((QUALITY_N, 6, 2)), jnp.full((QUALITY_N,), h), params
        )
        reference = ref.solve_many(probs, name).values
        value = np.asarray(res.value)
        ok.append(within(name, value, reference))
        print(f"\n[quality] {name} H={h}: ratio value/ref {np.round(value / reference, 6)}")
    share = np.concatenate(ok).mean()
    print(f"[quality] {name}: within 1% {share:.3f}")
    assert share >= QUALITY_BAR
