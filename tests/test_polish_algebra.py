"""The Newton polish's small linear algebra (igtrack_jax.planner): the Gauss-Jordan
solve and the SR1 update against NumPy, their batch-minor ``vmap`` rule against the
plain one (bit for bit), and padding with inert variables (bit for bit)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import planner


def _system(rng, n, batch=(), dtype=np.float64):
    R = rng.normal(size=batch + (n, n))
    A = R @ np.swapaxes(R, -1, -2) / n + np.eye(n)  # symmetric, well conditioned
    b = rng.normal(size=batch + (n,))
    return A.astype(dtype), b.astype(dtype)


def _sr1_numpy(B, s, y):
    r = y - B @ s
    d = r @ s
    if abs(d) < 1e-8 * np.linalg.norm(r) * np.linalg.norm(s) or d == 0:
        return B
    return B + np.outer(r, r) / d


@pytest.mark.parametrize("n", [2, 10, 18, 24])
def test_solve_matches_numpy(n):
    """Against ``numpy.linalg.solve`` to 1e-9 relative (float64, well conditioned)."""
    rng = np.random.default_rng(n)
    for _ in range(5):
        A, b = _system(rng, n)
        x = np.asarray(planner._solve_in_order(jnp.asarray(A), jnp.asarray(b)))
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-10)


def test_solve_zero_pivot_is_not_finite():
    """No pivoting: a zero leading pivot gives a non-finite step (the caller rejects it)."""
    A = jnp.asarray([[0.0, 1.0], [1.0, 0.0]])
    x = planner._solve_in_order(A, jnp.asarray([1.0, 2.0]))
    assert not np.all(np.isfinite(np.asarray(x)))


def test_sr1_update_matches_numpy_and_skips():
    rng = np.random.default_rng(1)
    n = 10
    for _ in range(5):
        A, _ = _system(rng, n)
        s, y = rng.normal(size=n), rng.normal(size=n)
        got = np.asarray(planner._sr1_update(jnp.asarray(A), jnp.asarray(s), jnp.asarray(y)))
        np.testing.assert_allclose(got, _sr1_numpy(A, s, y), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(got, got.T)
    # r = y - B s orthogonal to s: |r^T s| < 1e-8 |r| |s|, the update is skipped
    A, _ = _system(rng, n)
    s, r = rng.normal(size=n), rng.normal(size=n)
    r -= (r @ s) / (s @ s) * s
    got = planner._sr1_update(jnp.asarray(A), jnp.asarray(s), jnp.asarray(A @ s + r))
    np.testing.assert_array_equal(np.asarray(got), A)
    # a non-finite pair is skipped too
    got = planner._sr1_update(jnp.asarray(A), jnp.asarray(s), jnp.full(n, np.nan))
    np.testing.assert_array_equal(np.asarray(got), A)


def _step_inputs(rng, n, shape, dtype):
    B, g = _system(rng, n, shape, dtype)
    x = np.clip(rng.uniform(-1.3, 1.3, shape + (n,)), -1, 1)  # some at the bounds
    lam = rng.uniform(0.01, 2.0, shape)
    s, y = rng.normal(size=shape + (n,)), rng.normal(size=shape + (n,))
    return [jnp.asarray(v.astype(dtype)) for v in (x, lam, B, g, s, y)]


def test_trial_point_matches_numpy():
    """Held variables (at a bound, the gradient pushing out) stay; the others take the
    damped Newton step, clipped to the box (NumPy reference, 1e-10)."""
    rng = np.random.default_rng(5)
    n = 10
    for _ in range(5):
        x, lam, B, g, _, _ = (np.asarray(v) for v in _step_inputs(rng, n, (), np.float64))
        held = ((x <= -1) & (g > 0)) | ((x >= 1) & (g < 0))
        f = ~held
        p = np.zeros(n)
        p[f] = np.linalg.solve(B[np.ix_(f, f)] + lam * np.eye(f.sum()), -g[f])
        want = np.clip(x + p, -1, 1)
        got = np.asarray(planner._trial_point(*map(jnp.asarray, (x, lam, B, g))))
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
        np.testing.assert_array_equal(got[held], x[held])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n, shape", [(10, (3, 4)), (18, (3, 4)), (10, (5, 1)), (10, (1, 6))])
def test_batch_minor_vmap_is_bit_identical(dtype, n, shape):
    """The trial point and the SR1 update: ``vmap`` with the batch-minor rule == plain
    ``vmap`` == one problem at a time (compiled), bit for bit; nested ``vmap`` (the
    larger axis goes last, either order) and unbatched arguments."""
    x, lam, B, g, s, y = _step_inputs(np.random.default_rng(2), n, shape, dtype)
    fast = (planner._trial_point_batch_minor, planner._sr1_update_batch_minor)
    plain = (planner._trial_point, planner._sr1_update)

    def run(point, update):
        return (
            jax.jit(jax.vmap(jax.vmap(point)))(x, lam, B, g),
            jax.jit(jax.vmap(jax.vmap(update)))(B, s, y),
            jax.jit(jax.vmap(point, in_axes=(0, None, None, 0)))(x[0], lam[0, 0], B[0, 0], g[0]),
            jax.jit(jax.vmap(update, in_axes=(0, None, 0)))(B[0], s[0, 0], y[0]),
        )

    got, want = run(*fast), run(*plain)
    for f, p in zip(got, want):
        assert f.dtype == p.dtype == dtype
        np.testing.assert_array_equal(np.asarray(f), np.asarray(p))
    single = jax.jit(planner._trial_point)  # compiled: eager code rounds differently
    one = np.stack(
        [
            [np.asarray(single(x[i, j], lam[i, j], B[i, j], g[i, j])) for j in range(shape[1])]
            for i in range(shape[0])
        ]
    )
    np.testing.assert_array_equal(np.asarray(got[0]), one)


@pytest.mark.parametrize("n, pad", [(10, 6), (16, 6), (18, 4)])
def test_inert_padding_is_bit_identical(n, pad):
    """Trailing inert variables (zero rows and columns of ``B``, zero point, gradient
    and secant pair), as in a masked horizon, leave the others bit-identical in the
    solve, the trial point and the SR1 update, batched as the planner batches them."""
    x, lam, B, g, s, y = (
        np.asarray(v) for v in _step_inputs(np.random.default_rng(3), n, (5,), np.float64)
    )
    m = n + pad
    Bp = np.zeros((5, m, m))
    Bp[:, :n, :n] = B
    Ap = Bp.copy()
    Ap[:, range(n, m), range(n, m)] = 0.7
    xp, gp, sp, yp = (np.concatenate([v, np.zeros((5, pad))], axis=1) for v in (x, g, s, y))
    solve = jax.jit(jax.vmap(planner._solve_in_order))
    point = jax.jit(jax.vmap(planner._trial_point_batch_minor))
    update = jax.jit(jax.vmap(planner._sr1_update_batch_minor))
    np.testing.assert_array_equal(np.asarray(solve(Ap, gp))[:, :n], np.asarray(solve(B, g)))
    np.testing.assert_array_equal(
        np.asarray(point(xp, lam, Bp, gp))[:, :n], np.asarray(point(x, lam, B, g))
    )
    np.testing.assert_array_equal(
        np.asarray(update(Bp, sp, yp))[:, :n, :n], np.asarray(update(B, s, y))
    )
