"""The ``mix`` objective family (igtrack_jax.objective_family).

* Its per-step terms against the objectives' matrix twins (independent forms, 4x4 and
  2x2 matrices): ``det G_h`` and ``tr P_h`` as differences of the masked sums of
  ``ig_objective_matrix`` / ``kf_objective_matrix`` at horizons ``h`` and ``h - 1``
  (rtol 1e-10).
* The special weights give ``ig``'s and ``kf``'s planning losses (rtol 1e-13: only the
  rounding of ``log(exp(L))``), and the closed loop of ``mix`` with them applies ``ig``'s
  and ``kf``'s actions: with a float64 search, to 1e-9 rad or m/s^2 over 6 steps of 4
  trials per group (measured <= 1.4e-13). With the default float32 search the two
  losses, equal in exact arithmetic, round differently in float32, and the decisions
  agree only to float32 rounding until a near-tie or a chaotic divergence separates the
  loops: the test uses the float64 search for that reason.
* The loss's derivative in the weights equals central differences (rtol 1e-6).
* The weights' rules and the named registrations.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import objective_family as of
from igtrack_jax.objectives import (
    OBJECTIVES,
    ig_objective_matrix,
    kf_objective_matrix,
    planning_loss,
)
from igtrack_jax.params import Config, PlannerConfig, ValidationError
from igtrack_jax.scenarios import group_params, group_scenario
from igtrack_jax.simulate import simulate_batch_jit, trial_keys

MEAN = jnp.array([40.0, -10.0, 15.0, 0.0])
UAV = jnp.array([0.0, 50.0, 30.0, 0.3])
COV = jnp.diag(jnp.array([4.0, 2.0, 1.0, 0.5]))


def _actions(seed, h=6):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-1, 1, (h, 2)) * [5.0, np.pi / 4])


@pytest.mark.parametrize("group", ["I", "II", "III", "IV"])
def test_rollout_terms_against_matrix_twins(group):
    p = group_params(group)
    A = _actions(1)
    dets, traces = of.rollout_terms(A, MEAN, COV, UAV, p)
    ig_sum = [float(ig_objective_matrix(A, MEAN, COV, UAV, jnp.asarray(h), p)) for h in range(7)]
    kf_sum = [float(kf_objective_matrix(A, MEAN, COV, UAV, jnp.asarray(h), p)) for h in range(7)]
    np.testing.assert_allclose(np.asarray(dets), np.diff(ig_sum), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(traces), np.diff(kf_sum), rtol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("horizon", [2, 4, 6])
def test_special_weights_give_ig_and_kf_losses(seed, horizon):
    p = group_params("II")
    A = _actions(seed)
    h = jnp.asarray(horizon)
    ig = planning_loss("ig")(A, MEAN, COV, UAV, h, p)[0]
    kf = planning_loss("kf")(A, MEAN, COV, UAV, h, p)[0]
    assert float(of.mix_loss(A, MEAN, COV, UAV, h, p, of.IG_WEIGHTS)) == pytest.approx(
        float(ig), rel=1e-13
    )
    assert float(of.mix_loss(A, MEAN, COV, UAV, h, p, of.KF_WEIGHTS)) == pytest.approx(
        float(kf), rel=1e-13
    )
    # through the registry, the weights carried by the planner's params
    mix = planning_loss("mix")
    wp = of.WeightedParams(p, of.IG_WEIGHTS)
    assert float(mix(A, MEAN, COV, UAV, h, wp)[0]) == pytest.approx(float(ig), rel=1e-13)


def test_discount_weighs_the_steps():
    """``L`` with discount g equals the hand-weighted sums of the per-step terms."""
    p = group_params("I")
    A = _actions(3)
    dets, traces = (np.asarray(x) for x in of.rollout_terms(A, MEAN, COV, UAV, p))
    w = of.MixWeights(0.3, 0.7, 0.6)
    c = 0.6 ** np.arange(5)  # horizon 5: the sixth term masked
    want = 0.7 * np.log(c @ traces[:5]) - 0.3 * np.log(c @ dets[:5])
    got = of.mix_loss(A, MEAN, COV, UAV, jnp.asarray(5), p, w)
    assert float(got) == pytest.approx(want, rel=1e-12)


def test_weights_gradient_matches_central_differences():
    p = group_params("III")
    A = _actions(4)
    w = of.MixWeights(jnp.asarray(0.4), jnp.asarray(0.8), jnp.asarray(0.7))
    f = lambda ww: of.mix_loss(A, MEAN, COV, UAV, jnp.asarray(6), p, ww)  # noqa: E731
    g = jax.grad(f)(w)
    for name in of.MixWeights._fields:
        e = 1e-6
        up = f(w._replace(**{name: getattr(w, name) + e}))
        dn = f(w._replace(**{name: getattr(w, name) - e}))
        assert float(getattr(g, name)) == pytest.approx(float((up - dn) / (2 * e)), rel=1e-6)


def test_weighted_params_reads_through():
    p = group_params("II")
    wp = of.WeightedParams(p, of.DEFAULT_WEIGHTS)
    assert wp.sigma_r is p.sigma_r and wp.weights is of.DEFAULT_WEIGHTS
    leaves = jax.tree.leaves(wp)
    assert len(leaves) == len(p) + 3
    with pytest.raises(AttributeError):
        wp.not_a_field


@pytest.mark.parametrize(
    "weights, field",
    [
        (of.MixWeights(-0.1, 1.0, 1.0), "weights.w_info"),
        (of.MixWeights(0.0, 0.0, 1.0), "weights.w_trace"),
        (of.MixWeights(1.0, 1.0, 0.0), "weights.discount"),
        (of.MixWeights(1.0, 1.0, 1.5), "weights.discount"),
        (of.MixWeights(float("nan"), 1.0, 1.0), "weights.w_info"),
    ],
)
def test_bad_weights_name_the_field(weights, field):
    with pytest.raises(ValidationError) as e:
        of.validate_weights(weights)
    assert e.value.field == field


def test_register_mix_once_per_weights():
    name = "_test_mix_named"
    try:
        assert of.register_mix(name, of.MixWeights(0.2, 0.8, 0.9)) == name
        assert of.register_mix(name, of.MixWeights(0.2, 0.8, 0.9)) == name  # same: no-op
        with pytest.raises(ValidationError):
            of.register_mix(name, of.MixWeights(0.3, 0.8, 0.9))
        assert OBJECTIVES[name].maximize is False
    finally:
        OBJECTIVES.unregister(name)


@pytest.mark.slow
@pytest.mark.parametrize("group", ["I", "II", "III", "IV"])
def test_special_weights_reproduce_ig_and_kf_decisions(group):
    """Closed loop, 4 trials x 6 steps, float64 search: ``mix`` with (1, 0, 1) applies
    ``ig``'s actions and with (0, 1, 1) (no Newton polish, as ``kf``) ``kf``'s, to 1e-9."""
    for name, w in (("_mix_ig", of.IG_WEIGHTS), ("_mix_kf", of.KF_WEIGHTS)):
        of.register_mix(name, w)
    try:
        sc, p = group_scenario(group), group_params(group)
        keys = trial_keys(0, 4)
        pc = PlannerConfig(dtype="float64")
        pc0 = PlannerConfig(dtype="float64", newton_iterations=0)

        def actions(obj, planner):
            cfg = Config(objective=obj, trials=4, steps=6, planner=planner)
            return np.asarray(simulate_batch_jit(keys, sc, p, jnp.asarray(6), cfg).actions)

        np.testing.assert_allclose(actions("_mix_ig", pc), actions("ig", pc), rtol=0, atol=1e-9)
        np.testing.assert_allclose(actions("_mix_kf", pc0), actions("kf", pc0), rtol=0, atol=1e-9)
    finally:
        OBJECTIVES.unregister("_mix_ig")
        OBJECTIVES.unregister("_mix_kf")
