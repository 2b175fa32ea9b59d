"""Planning objectives on the nominal belief (docs/theory.md, eqs. 17-28, 32).

Oracle: a plain NumPy re-implementation written from the model as documented in docs/theory.md (UAV step of
section 2, A and Q of section 3, R of section 5, F and the two criteria of
section 7; the KF criterion in the information form with explicit inverses,
exactly as docs/theory.md writes it), compared on random problems for every group and
horizons 1, 3, 6, 10.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import random_problems
from igtrack_jax import objectives
from igtrack_jax.objectives import OBJECTIVES, get_objective, planning_loss, register_objective
from igtrack_jax.scenarios import GROUPS, group_params

H_MAX = 10
HORIZONS = (1, 3, 6, 10)
N_PER_HORIZON = 6  # random problems per (group, horizon)

# ---------------------------------------------------------------- NumPy oracle


def np_uav_step(s, u, T=0.5, g=9.81, v_min=25.0, v_max=35.0):
    """docs/theory.md (eq. 1): position and turn use the pre-update speed/heading."""
    x, y, v, th = s
    a, phi = u
    return np.array(
        [
            x + v * T * math.cos(th),
            y + v * T * math.sin(th),
            min(max(v + a * T, v_min), v_max),
            th + g * T * math.tan(phi) / v,
        ]
    )


def np_A(T=0.5):
    return np.block([[np.eye(2), T * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])


def np_Q(q, T=0.5):
    I2 = np.eye(2)
    return q * np.block([[T**3 / 3 * I2, T**2 / 2 * I2], [T**2 / 2 * I2, T * I2]])


def np_offsets(actions, mean, uav, H):
    """d_i = (A^i mu)[:2] - s_u_i[:2], s_u_i = f(s_u_{i-1}, u_{i-1}), i = 1..H."""
    A = np_A()
    s, mu, out = np.array(uav, float), np.array(mean, float), []
    for i in range(H):
        s = np_uav_step(s, actions[i])
        mu = A @ mu
        out.append(mu[:2] - s[:2])
    return out


def np_F(d, sr, sp, h=100.0, eps=1.0):
    """F(d) = (1/(r^6 sr^2) + 8/r^4) d d^T + w w^T / sp^2, w = (-d_y, d_x)/(|d|^2 + eps^2)."""
    n2 = float(d @ d)
    r2 = n2 + h**2
    w = np.array([-d[1], d[0]]) / (n2 + eps**2)
    return (1 / (r2**3 * sr**2) + 8 / r2**2) * np.outer(d, d) + np.outer(w, w) / sp**2


def np_R(d, sr, sp, h=100.0, eps=1.0):
    """R at the noise-free measurement of offset d (docs/theory.md)."""
    r = math.sqrt(float(d @ d) + h**2)
    b = math.atan2(d[1], d[0])
    rho = math.sqrt(max(r**2 - h**2, eps**2))
    c, s = math.cos(b), math.sin(b)
    J = np.array([[r / rho * c, -rho * s], [r / rho * s, rho * c]])
    return J @ np.diag([r**4 * sr**2, sp**2]) @ J.T


def np_ig(actions, mean, cov, uav, H, sr, sp):
    """J = sum_{i=1..H} det(G_i), G_0 = 0, G_i = G_{i-1} + F(d_i)."""
    G, J = np.zeros((2, 2)), 0.0
    for d in np_offsets(actions, mean, uav, H):
        G = G + np_F(d, sr, sp)
        J += np.linalg.det(G)
    return J


def np_kf(actions, mean, cov, uav, H, sr, sp, q):
    """J = sum tr(P_i), P_i = ((A P_{i-1} A^T + Q)^-1 + H^T R(d_i)^-1 H)^-1, P_0 = P_k."""
    A, Q = np_A(), np_Q(q)
    Hm = np.hstack([np.eye(2), np.zeros((2, 2))])
    P, J = np.array(cov, float), 0.0
    inv = np.linalg.inv
    for d in np_offsets(actions, mean, uav, H):
        P = inv(inv(A @ P @ A.T + Q) + Hm.T @ inv(np_R(d, sr, sp)) @ Hm)
        J += np.trace(P)
    return J


# ---------------------------------------------------------------- problems


#: Random problems: UAV anywhere, target at 50 m - 3 km, actions in the box.
_problems = functools.partial(random_problems, h_max=H_MAX)


def _batched(fn):
    return jax.jit(jax.vmap(fn, in_axes=(0, 0, 0, 0, 0, None)))


ig_batch = _batched(objectives.ig_objective)
kf_batch = _batched(objectives.kf_objective)


def _stack(problems):
    return [np.stack([p[k] for p in problems]) for k in range(5)]


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_objectives_match_numpy_oracle(group):
    """ig_objective and kf_objective (actions (10, 2), traced horizon h) equal the NumPy
    oracle for h = 1, 3, 6, 10, N_PER_HORIZON random problems each; rtol 1e-9.

    (Both sides evaluate the same formulas; the KF oracle's explicit inverses lose
    ~cond(R) * 1e-16 with cond(R) <= 1e6 here, far below 1e-9.)
    """
    g = GROUPS[group]
    params = group_params(group)
    rng = np.random.default_rng(40 + sorted(GROUPS).index(group))
    problems = [p for h in HORIZONS for p in _problems(rng, N_PER_HORIZON, h)]
    a, m, c, u, h = _stack(problems)
    h = h.astype(np.int64)  # the default integer under x64 (strict promotion)
    got_ig = np.asarray(ig_batch(a, m, c, u, h, params))
    got_kf = np.asarray(kf_batch(a, m, c, u, h, params))
    ref_ig = np.array([np_ig(*p, g.sigma_r, g.sigma_phi) for p in problems])
    ref_kf = np.array([np_kf(*p, g.sigma_r, g.sigma_phi, g.q_filter) for p in problems])
    np.testing.assert_allclose(got_ig, ref_ig, rtol=1e-9)
    np.testing.assert_allclose(got_kf, ref_kf, rtol=1e-9)
    assert np.all(ref_ig > 0) and np.all(ref_kf > 0)


@pytest.mark.parametrize("name", ["ig", "kf"])
def test_masked_horizon_equals_short_actions(name):
    """Actions of length H_max = 10 with horizon h equal the objective evaluated on
    actions[:h] with horizon h (rtol 1e-13: the same terms summed in the same order),
    every group, h = 1, 3, 6, 10. Actions past the horizon do not matter (exact)."""
    fn = get_objective(name).fn
    rng = np.random.default_rng(50)
    long = jax.jit(fn)
    for h in HORIZONS:
        short = jax.jit(fn)  # a separate trace per action length h
        for group in sorted(GROUPS):
            params = group_params(group)
            for a, m, c, u, _ in _problems(rng, 3, h):
                J_long = float(long(a, m, c, u, jnp.asarray(h), params))
                J_short = float(short(a[:h], m, c, u, jnp.asarray(h), params))
                assert J_long == pytest.approx(J_short, rel=1e-13)
                a2 = a.copy()
                a2[h:] = rng.uniform(-1, 1, a2[h:].shape) * [5.0, math.pi / 4]
                assert float(long(a2, m, c, u, jnp.asarray(h), params)) == J_long


@pytest.mark.parametrize("name", ["ig", "kf"])
def test_first_offset_free_and_last_action_inert(name):
    """docs/theory.md timing: u_{H-1} affects no term, and H = 1 gives a value
    independent of the actions (both exact, tolerance 0)."""
    fn = jax.jit(get_objective(name).fn)
    params = group_params("II")
    rng = np.random.default_rng(51)
    for h in (1, 3, 6):
        for a, m, c, u, _ in _problems(rng, 4, h):
            J = float(fn(a, m, c, u, jnp.asarray(h), params))
            a2 = a.copy()
            a2[h - 1] = [-a[h - 1, 0], -a[h - 1, 1]]
            assert float(fn(a2, m, c, u, jnp.asarray(h), params)) == J
            if h == 1:
                a3 = np.stack([rng.uniform(-5, 5, H_MAX), rng.uniform(-0.7, 0.7, H_MAX)], 1)
                assert float(fn(a3, m, c, u, jnp.asarray(1), params)) == J


def test_ig_is_independent_of_covariance():
    """The IG value depends on geometry only (eq. 26): cov changes nothing (exact)."""
    params = group_params("III")
    rng = np.random.default_rng(52)
    ((a, m, c, u, h),) = _problems(rng, 1, 6)
    fn = jax.jit(objectives.ig_objective)
    assert float(fn(a, m, c, u, 6, params)) == float(fn(a, m, 7.0 * c, u, 6, params))


@pytest.mark.parametrize("name", ["ig", "kf"])
def test_gradient_matches_finite_differences_of_oracle(name):
    """jax.grad of the objective w.r.t. the actions equals central differences of the
    NumPy oracle (step 1e-5 in normalised units); tolerance 1e-5 of max |grad| plus
    1e-6 relative (truncation ~step^2, rounding ~1e-16 J / step)."""
    g = GROUPS["I"]
    params = group_params("I")
    rng = np.random.default_rng(53)
    fn = get_objective(name).fn
    grad = jax.jit(jax.grad(fn))
    if name == "ig":
        oracle = lambda a, m, c, u, h: np_ig(a, m, c, u, h, g.sigma_r, g.sigma_phi)  # noqa: E731
    else:
        oracle = lambda a, m, c, u, h: np_kf(a, m, c, u, h, g.sigma_r, g.sigma_phi, g.q_filter)  # noqa: E731
    scale = np.array([5.0, math.pi / 4])
    for a, m, c, u, h in _problems(rng, 3, 6, d_min=100.0, d_max=600.0):
        ga = np.asarray(grad(a, m, c, u, jnp.asarray(h), params))
        fd = np.zeros_like(a)
        for i in range(h):
            for j in range(2):
                step = 1e-5 * scale[j]
                ap, am = a.copy(), a.copy()
                ap[i, j] += step
                am[i, j] -= step
                fd[i, j] = (oracle(ap, m, c, u, h) - oracle(am, m, c, u, h)) / (2 * step)
        tol = 1e-5 * np.abs(fd).max() + 1e-6 * np.abs(fd)
        assert np.all(np.abs(ga - fd) <= tol), (ga, fd)
        assert np.all(ga[h - 1 :] == 0.0)  # u_{H-1} and masked actions: zero gradient


def test_registry():
    """OBJECTIVES holds ig (maximised) and kf (minimised); unknown names raise a
    ValueError naming 'objective'; register adds an entry; planning_loss is
    -log J for ig and log J for kf (rtol 1e-15)."""
    assert get_objective("ig").fn is objectives.ig_objective and get_objective("ig").maximize
    assert get_objective("kf").fn is objectives.kf_objective and not get_objective("kf").maximize
    with pytest.raises(ValueError, match="objective"):
        get_objective("no-such-objective")
    with pytest.raises(ValueError, match="objective"):
        planning_loss("nope")

    def const(actions, mean, cov, uav_state, horizon, params):
        return jnp.sum(actions**2) + 1.0

    try:
        register_objective("_test_const", const, maximize=False, description="test")
        assert get_objective("_test_const").fn is const
        assert OBJECTIVES["_test_const"].description == "test"
    finally:
        OBJECTIVES.unregister("_test_const")
    assert "_test_const" not in OBJECTIVES

    params = group_params("I")
    ((a, m, c, u, h),) = _problems(np.random.default_rng(54), 1, 6)
    for name, sign in (("ig", -1.0), ("kf", 1.0)):
        loss, J = planning_loss(name)(a, m, c, u, jnp.asarray(6), params)
        J_ref = float(get_objective(name).fn(a, m, c, u, jnp.asarray(6), params))
        assert float(J) == J_ref
        assert float(loss) == pytest.approx(sign * math.log(J_ref), rel=1e-15)


@pytest.mark.parametrize("group", ["I", "IV"])
def test_scalar_forms_equal_matrix_forms(group):
    """The hot-loop objectives (scalar entries) equal their readable matrix forms
    (``*_objective_matrix``: 2x2 FIM with ``det2``, 4x4 covariance recursion), rtol 1e-12,
    on random problems including a near-overhead one (d_min = 0.5 m)."""
    params = group_params(group)
    problems = _problems(np.random.default_rng(77), 12, 4, d_min=0.5)
    args = [jnp.asarray(a) for a in _stack(problems)]
    for fast, slow in (
        (objectives.ig_objective, objectives.ig_objective_matrix),
        (objectives.kf_objective, objectives.kf_objective_matrix),
    ):
        got = np.asarray(_batched(fast)(*args, params))
        want = np.asarray(_batched(slow)(*args, params))
        np.testing.assert_allclose(got, want, rtol=1e-12)
