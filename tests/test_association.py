"""Data association: the assignment against SciPy's ``linear_sum_assignment``, GNN's
joint assignment against SciPy on the same augmented costs, the exact JPDA marginals
against a NumPy brute force over joint events, the log weights (gate, masks, no
infinities), the mixture update (0/1 weights give the filter's update bit for bit) and
finite derivatives.

Tolerances: JPDA marginals, 1e-12 absolute (a sum of at most a few hundred events);
the assignment's total cost, 1e-12 relative; the 0/1 mixture, 0 (exact zeros).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from scipy.optimize import linear_sum_assignment

from igtrack_jax import kalman
from igtrack_jax.association import (
    ASSOCIATIONS,
    FORBIDDEN,
    NEG,
    Weights,
    chosen_measurement,
    gate_threshold,
    get_association,
    gnn_weights,
    jpda_weights,
    log_partition,
    log_weights,
    mixture_update,
)
from igtrack_jax.errors import ValidationError
from igtrack_jax.radar import measure
from igtrack_jax.scenarios import group_params

PARAMS = group_params("I")


@pytest.mark.parametrize("shape", [(3, 3), (3, 7), (5, 4), (1, 6), (4, 9)])
def test_hungarian_agrees_with_scipy(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(5):
        C = rng.normal(size=shape) * rng.choice([1.0, 100.0])
        i, j = optax.assignment.hungarian_algorithm(jnp.asarray(C))
        r, c = linear_sum_assignment(C)
        assert C[np.asarray(i), np.asarray(j)].sum() == pytest.approx(C[r, c].sum(), rel=1e-12)
        got = dict(zip(np.asarray(i).tolist(), np.asarray(j).tolist()))
        assert got == dict(zip(r.tolist(), c.tolist()))


def _random_weights(rng, K, M, gate_fraction=0.7):
    gated = rng.random((K, M)) < gate_fraction
    mask = rng.random(M) < 0.85
    gated &= mask[None, :]
    assign = np.where(gated, rng.normal(-4.0, 2.0, (K, M)), NEG)
    miss = rng.normal(-3.0, 1.0, K)
    clutter = np.where(mask, rng.normal(-6.0, 1.5, M), 0.0)
    return Weights(*(jnp.asarray(a) for a in (assign, miss, clutter, gated)))


def _gnn_reference(w: Weights):
    """SciPy on the same K x (M + K) costs: slot per track, -1 a miss."""
    a, m, c, g = (np.asarray(x) for x in w)
    K, M = a.shape
    cost = np.full((K, M + K), FORBIDDEN)
    cost[:, :M] = np.where(g, -(a - c[None, :]), FORBIDDEN)
    cost[np.arange(K), M + np.arange(K)] = -m
    r, cols = linear_sum_assignment(cost)
    out = np.full(K, -1)
    out[r] = np.where(cols < M, cols, -1)
    return out, cost[r, cols].sum()


@pytest.mark.parametrize("K,M", [(1, 3), (2, 4), (3, 5), (4, 8)])
def test_gnn_is_the_optimal_joint_assignment(K, M):
    rng = np.random.default_rng(10 * K + M)
    fn = jax.jit(gnn_weights)
    for _ in range(6):
        w = _random_weights(rng, K, M)
        beta = np.asarray(fn(w))
        assert beta.shape == (K, M + 1)
        assert np.all((beta == 0) | (beta == 1)) and np.all(beta.sum(1) == 1)
        taken = beta[:, 1:].sum(0)
        assert np.all(taken <= 1)  # a measurement to at most one track
        want, _ = _gnn_reference(w)
        np.testing.assert_array_equal(np.asarray(chosen_measurement(jnp.asarray(beta))), want)


def _jpda_reference(w: Weights):
    """Brute force: every joint event (each track a distinct measurement or a miss)."""
    a, m, c, _ = (np.asarray(x, float) for x in w)
    K, M = a.shape
    beta = np.zeros((K, M + 1))
    total = 0.0
    for event in itertools.product(range(-1, M), repeat=K):
        used = [j for j in event if j >= 0]
        if len(used) != len(set(used)):
            continue
        logw = sum(m[i] if j < 0 else a[i, j] for i, j in enumerate(event))
        logw += sum(c[j] for j in range(M) if j not in used)
        weight = np.exp(logw)
        total += weight
        for i, j in enumerate(event):
            beta[i, j + 1] += weight
    return beta / total, np.log(total)


@pytest.mark.parametrize("K,M", [(1, 3), (2, 3), (3, 4), (4, 4)])
def test_jpda_marginals_match_brute_force(K, M):
    rng = np.random.default_rng(100 + 10 * K + M)
    fn = jax.jit(jpda_weights)
    for _ in range(4):
        w = _random_weights(rng, K, M)
        beta = np.asarray(fn(w))
        want, logz = _jpda_reference(w)
        np.testing.assert_allclose(beta, want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(beta.sum(1), 1.0, atol=1e-12)
        assert float(log_partition(w.assign, w.miss, w.clutter)) == pytest.approx(logz, rel=1e-12)


def _tracks():
    means = jnp.array([[0.0, 0.0, 15.0, 0.0], [3.0, 1.0, 15.0, 0.0]])
    covs = jnp.stack([jnp.eye(4), 2.0 * jnp.eye(4)])
    return means, covs


def test_log_weights_gate_masks_and_finiteness():
    means, covs = _tracks()
    uav = jnp.array([0.0, 50.0])
    keys = jax.random.split(jax.random.key(0), 3)
    far = jnp.array([300.0, -200.0])
    meas = jnp.stack(
        [
            measure(keys[0], means[0, :2], uav, PARAMS),
            measure(keys[1], far, uav, PARAMS),
            measure(keys[2], means[1, :2], uav, PARAMS),
        ]
    )
    mask = jnp.array([True, True, False])
    w = log_weights(means, covs, meas, mask, uav, PARAMS, jnp.asarray(0.9), jnp.asarray(0.0), 0.99)
    g = np.asarray(w.gated)
    assert g[0, 0] and not g[:, 1].any() and not g[:, 2].any()  # far and empty slots
    assert np.all(np.asarray(w.assign)[~g] == NEG)
    assert np.all(np.isfinite(np.asarray(w.assign)))
    np.testing.assert_allclose(np.asarray(w.miss), np.log(1 - 0.9 * 0.99))
    assert np.asarray(w.clutter)[2] == 0.0 and np.all(np.isfinite(np.asarray(w.clutter)))
    # pd = 1 and P_G -> the miss weight stays finite
    w1 = log_weights(means, covs, meas, mask, uav, PARAMS, jnp.asarray(1.0), jnp.asarray(1e-6), 0.5)
    assert np.all(np.isfinite(np.asarray(w1.miss)))
    assert gate_threshold(0.99) == pytest.approx(-2 * np.log(0.01))


def test_mixture_with_zero_one_weights_is_the_filter_update():
    means, covs = _tracks()
    uav = jnp.array([0.0, 50.0])
    meas = jnp.stack(
        [measure(jax.random.key(t), means[t, :2], uav, PARAMS) for t in range(2)]
        + [jnp.array([120.0, 0.3])]
    )
    for name in ("cmkf", "ekf"):
        f = kalman.get_filter(name)
        beta = jnp.array([0.0, 0.0, 1.0, 0.0])
        m, P = mixture_update(f.update, means[1], covs[1], beta, meas, uav, PARAMS)
        wm, wP = f.update(means[1], covs[1], meas[1], uav, PARAMS)
        np.testing.assert_array_equal(np.asarray(m), np.asarray(wm))
        np.testing.assert_array_equal(np.asarray(P), np.asarray(wP))
        miss = jnp.array([1.0, 0.0, 0.0, 0.0])
        m0, P0 = mixture_update(f.update, means[1], covs[1], miss, meas, uav, PARAMS)
        np.testing.assert_array_equal(np.asarray(m0), np.asarray(means[1]))
        np.testing.assert_array_equal(np.asarray(P0), np.asarray(covs[1]))
    # a split weight: the mean between, the covariance with the spread of the hypotheses
    f = kalman.get_filter("cmkf")
    half = jnp.array([0.5, 0.0, 0.5, 0.0])
    m, P = mixture_update(f.update, means[1], covs[1], half, meas, uav, PARAMS)
    wm, wP = f.update(means[1], covs[1], meas[1], uav, PARAMS)
    np.testing.assert_allclose(np.asarray(m), 0.5 * np.asarray(means[1] + wm), atol=1e-12)
    dm = np.asarray(wm - means[1])
    spread = 0.25 * np.outer(dm, dm)
    np.testing.assert_allclose(
        np.asarray(P), 0.5 * np.asarray(covs[1] + wP) + spread, rtol=1e-12, atol=1e-12
    )


def test_jpda_derivatives_are_finite():
    means, covs = _tracks()
    uav = jnp.array([0.0, 50.0])
    meas = jnp.stack([measure(jax.random.key(t), means[t, :2], uav, PARAMS) for t in range(2)])
    mask = jnp.array([True, True])

    def posterior_sum(means):
        w = log_weights(means, covs, meas, mask, uav, PARAMS, jnp.asarray(1.0), 0.0, 0.9999)
        beta = jpda_weights(w)
        upd = jax.vmap(mixture_update, in_axes=(None, 0, 0, 0, None, None, None))
        m, _ = upd(kalman.get_filter("cmkf").update, means, covs, beta, meas, uav, PARAMS)
        return jnp.sum(m)

    g = jax.grad(posterior_sum)(means)
    assert np.all(np.isfinite(np.asarray(g)))


def test_registry():
    assert set(ASSOCIATIONS.names()) >= {"gnn", "jpda"}
    assert get_association("jpda").max_targets == 10
    with pytest.raises(ValidationError) as e:
        get_association("mht")
    assert e.value.field == "association"
