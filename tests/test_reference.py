"""The NumPy reference objectives against igtrack_jax.objectives, and the reference solver.

The two implementations of docs/theory.md were written independently (JAX: scan,
closed-form 2x2 determinant, Joseph-form update; NumPy: closed-form ``A^i``,
``cumsum`` + ``numpy.linalg.det``, the information form with explicit inverses), so
agreement to ``rtol = 1e-9`` checks both. The 1e-9 bound: the information form
inverts 4x4 matrices with condition numbers up to ~1e6 near overhead, so its
relative rounding error is up to ~1e-10; we measured at most 2e-10.
"""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax.app import reference as ref
from igtrack_jax.objectives import get_objective, ig_objective, kf_objective
from igtrack_jax.scenarios import group_params, stack

H_MAX = 6
RTOL = 1e-9  # see the module docstring


def _batched_jax(fn):
    """One compiled call for a whole batch of problems (params batched too)."""
    return jax.jit(jax.vmap(fn, in_axes=(0, 0, 0, 0, 0, 0)))


JAX_FNS = {"ig": _batched_jax(ig_objective), "kf": _batched_jax(kf_objective)}


def _problems_with_actions(seed: int, n: int):
    """Random problems (all groups and geometries), random in-box actions
    ``(n, H_MAX, 2)`` (half of the rows at the box corners, which drive the speed
    into its clip), and random horizons ``1..H_MAX``."""
    rng = np.random.default_rng(seed)
    probs = ref.sample_problems(seed, n, horizon=H_MAX)
    scale = np.array([5.0, np.pi / 4])  # default accel_max, bank_max
    x = rng.uniform(-1.0, 1.0, (n, H_MAX, 2))
    corners = rng.random((n, H_MAX, 2)) < 0.5
    x = np.where(corners, np.sign(x), x)
    horizons = rng.integers(1, H_MAX + 1, n)
    return probs, x * scale, horizons


def _jax_values(objective, probs, actions, horizons):
    params = stack([group_params(p["group"]) for p in probs])
    args = [jnp.asarray(np.stack([p[k] for p in probs])) for k in ("mean", "cov", "uav")]
    return np.asarray(
        JAX_FNS[objective](jnp.asarray(actions), *args, jnp.asarray(horizons), params)
    )


def _ref_values(objective, probs, actions, horizons):
    return np.array(
        [
            float(
                ref.value(objective, a[:h], p["mean"], p["cov"], p["uav"], group_params(p["group"]))
            )
            for p, a, h in zip(probs, actions, horizons)
        ]
    )


@pytest.mark.parametrize("objective", ["ig", "kf"])
def test_reference_objectives_match_jax(objective):
    """48 random problems, every group, near / far / overhead: NumPy == JAX, rtol 1e-9."""
    probs, actions, horizons = _problems_with_actions(7, 48)
    got = _jax_values(objective, probs, actions, horizons)
    want = _ref_values(objective, probs, actions, horizons)
    assert np.all(np.isfinite(want)) and np.all(want > 0)
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=0.0)


@pytest.mark.parametrize("objective", ["ig", "kf"])
def test_exactly_overhead_first_offset(objective):
    """``d_1 = 0`` exactly (UAV (0,0,30,0) moves to (15,0), target stays at (15,0)):
    both implementations finite and equal (rtol 1e-9); both take bearing 0 there
    (``atan2(0, 0) = 0`` in NumPy, the fixed direction (1, 0) in JAX)."""
    uav = np.array([0.0, 0.0, 30.0, 0.0])
    mean = np.array([15.0, 0.0, 0.0, 0.0])
    p = group_params("II")
    actions = np.tile([2.0, 0.3], (4, 1))
    d = ref.offsets(actions, mean, uav, ref.numpy_params(p))
    assert np.array_equal(d[0], [0.0, 0.0])
    probs = [dict(group="II", mean=mean, cov=np.diag([100.0, 100.0, 25.0, 25.0]), uav=uav)]
    padded = np.zeros((1, H_MAX, 2))
    padded[0, :4] = actions
    got = _jax_values(objective, probs, padded, np.array([4]))
    want = _ref_values(objective, probs, padded, np.array([4]))
    assert np.all(np.isfinite(want))
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=0.0)


@pytest.mark.parametrize("objective", ["ig", "kf"])
def test_last_action_and_timing(objective):
    """docs/theory.md: the last action affects no term (values bit-identical), and
    ``H = 1`` gives the same value for any action."""
    probs, actions, _ = _problems_with_actions(3, 6)
    for p, a in zip(probs, actions):
        pp = group_params(p["group"])
        v = ref.value(objective, a[:3], p["mean"], p["cov"], p["uav"], pp)
        b = a[:3].copy()
        b[-1] = -b[-1] + 0.1
        assert ref.value(objective, b, p["mean"], p["cov"], p["uav"], pp) == v
        assert ref.value(objective, a[:1], p["mean"], p["cov"], p["uav"], pp) == ref.value(
            objective, b[1:2], p["mean"], p["cov"], p["uav"], pp
        )


def test_fisher_det_closed_form():
    """``det F`` of the reference FIM equals eq. (32) times ``(|d|^2/(|d|^2+eps^2))^2``
    (docs/theory.md), for |d| from 0.1 m to 5 km and both noise levels.

    Tolerance: relative error <= 1e-9 + 16 eps cond(F). A 2x2 determinant of a
    near-rank-one matrix loses ``cond(F)`` in relative accuracy (the two rank-one
    terms differ by up to 1e8 at |d| = 0.1 m), the standard backward-error bound."""
    rng = np.random.default_rng(0)
    n = np.geomspace(0.1, 5000.0, 64)
    ang = rng.uniform(-np.pi, np.pi, 64)
    d = n[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    for group in ("I", "II"):
        p = ref.numpy_params(group_params(group))
        r2 = n**2 + p["altitude"] ** 2
        s2r, s2p = p["sigma_r"] ** 2, p["sigma_phi"] ** 2
        eq32 = (8 * r2 * s2r + 1) / (r2**3 * s2r * s2p)
        want = eq32 * (n**2 / (n**2 + p["eps"] ** 2)) ** 2
        F = ref.fisher(d, p)
        tol = 1e-9 + 16 * np.finfo(float).eps * np.linalg.cond(F)
        assert np.all(np.abs(np.linalg.det(F) - want) <= tol * want)


def test_measurement_cov_matches_numerical_jacobian():
    """``R(d) = J C J^T`` with J from central differences of the conversion
    ``z(r, b) = sqrt(r^2 - h^2) (cos b, sin b)`` (|d| >= 5 m, outside the floor);
    FD step 1e-4 (relative error ~1e-8), tolerance rtol 1e-6 on the entries
    relative to the largest one."""
    p = ref.numpy_params(group_params("II"))
    h = p["altitude"]
    rng = np.random.default_rng(1)
    for _ in range(20):
        n = rng.uniform(5.0, 3000.0)
        b = rng.uniform(-np.pi, np.pi)
        d = n * np.array([np.cos(b), np.sin(b)])
        r = np.hypot(n, h)

        def z(rr, bb):
            return np.sqrt(rr**2 - h**2) * np.array([np.cos(bb), np.sin(bb)])

        e = 1e-4
        Jn = np.stack(
            [(z(r + e, b) - z(r - e, b)) / (2 * e), (z(r, b + e) - z(r, b - e)) / (2 * e)], axis=1
        )
        C = np.diag([r**4 * p["sigma_r"] ** 2, p["sigma_phi"] ** 2])
        want = Jn @ C @ Jn.T
        got = ref.measurement_cov(d, p)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * np.abs(want).max())


@pytest.mark.parametrize("objective", ["ig", "kf"])
def test_solve_beats_random_search(objective):
    """Multi-start SLSQP is at least as good as the best of 4000 uniform random
    sequences (an optimiser-free oracle), to rtol 1e-9; its actions lie in the box
    and its value is the reference objective of its actions (exact)."""
    probs = ref.sample_problems(11, 4, horizon=3)
    rng = np.random.default_rng(5)
    sign = -1.0 if get_objective(objective).maximize else 1.0
    for pr in probs:
        p = group_params(pr["group"])
        res = ref.solve(pr["mean"], pr["cov"], pr["uav"], objective, 3, p, n_random=2)
        assert res.actions.shape == (3, 2)
        assert np.all(np.abs(res.actions[:, 0]) <= 5.0)
        assert np.all(np.abs(res.actions[:, 1]) <= np.pi / 4)
        assert res.value == float(
            ref.value(objective, res.actions, pr["mean"], pr["cov"], pr["uav"], p)
        )
        # never worse than its own starts (exact: a start is kept if SLSQP lost ground)
        assert sign * res.value <= np.min(sign * res.start_values)
        samples = rng.uniform(-1, 1, (4000, 3, 2)) * np.array([5.0, np.pi / 4])
        rand = ref.value(objective, samples, pr["mean"], pr["cov"], pr["uav"], p)
        best_rand = np.max(rand) if sign < 0 else np.min(rand)
        assert sign * res.value <= sign * best_rand * (1 + sign * 1e-9)


def test_solve_warm_start_and_horizon_one():
    """H = 1 is constant (docs/theory.md): the value equals the warm start's, and
    the warm start (first start) is returned unchanged."""
    pr = ref.sample_problems(2, 1, horizon=1)[0]
    p = group_params(pr["group"])
    warm = np.array([[1.5, -0.2]])
    res = ref.solve(pr["mean"], pr["cov"], pr["uav"], "ig", 1, p, warm=warm)
    # up to the rounding of the normalisation round trip u / scale * scale (1 ulp)
    np.testing.assert_allclose(res.actions, warm, rtol=4 * np.finfo(float).eps, atol=0)
    assert res.best_start == 0
    assert res.value == float(ref.value("ig", warm, pr["mean"], pr["cov"], pr["uav"], p))


def test_sample_problems_contract():
    """Deterministic per seed; groups and geometries cycled; distances inside their
    ranges; covariances symmetric positive definite; speeds in [25, 35]."""
    a = ref.sample_problems(4, 24, horizon=(1, 3, 6))
    b = ref.sample_problems(4, 24, horizon=(1, 3, 6))
    c = ref.sample_problems(5, 24, horizon=(1, 3, 6))
    for x, y in zip(a, b):
        for k in ("mean", "cov", "uav"):
            np.testing.assert_array_equal(x[k], y[k])
    assert not np.array_equal(a[0]["mean"], c[0]["mean"])
    assert {p["group"] for p in a} == {"I", "II", "III", "IV"}
    assert {(p["group"], p["geometry"]) for p in a} == {
        (g, geo) for g in ("I", "II", "III", "IV") for geo in ref.GEOMETRIES
    }
    for p in a:
        lo, hi = ref.GEOMETRIES[p["geometry"]]
        dist = np.linalg.norm(p["mean"][:2] - p["uav"][:2])
        assert lo - 1e-9 <= dist <= hi + 1e-9
        np.testing.assert_array_equal(p["cov"], p["cov"].T)
        assert np.all(np.linalg.eigvalsh(p["cov"]) > 0)
        assert 25.0 <= p["uav"][2] <= 35.0
        assert p["horizon"] in (1, 3, 6)


def test_solve_many_reports_time():
    probs = ref.sample_problems(8, 3, horizon=2)
    out = ref.solve_many(probs, "kf", n_random=0)
    assert len(out.results) == 3 and out.values.shape == (3,)
    assert out.time_s > 0 and out.time_s >= sum(r.time_s for r in out.results) * 0.99


def test_imports_without_scipy():
    """The module imports and evaluates objectives with SciPy blocked; ``solve`` then
    fails with ImportError (SciPy is an optional extra)."""
    code = (
        "import sys; sys.modules['scipy'] = None\n"
        "import numpy as np\n"
        "from igtrack_jax.app import reference as ref\n"
        "from igtrack_jax.params import Params\n"
        "pr = ref.sample_problems(0, 1, horizon=2)[0]\n"
        "v = ref.value('ig', np.zeros((2, 2)), pr['mean'], pr['cov'], pr['uav'], Params())\n"
        "assert np.isfinite(v)\n"
        "try:\n"
        "    ref.solve(pr['mean'], pr['cov'], pr['uav'], 'ig', 2, Params())\n"
        "except ImportError:\n"
        "    print('OK')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "OK"
