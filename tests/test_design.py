"""Closed-loop design (igtrack_jax.design, igtrack design).

* The design's gradient is the checked closed-loop gradient: for ``Params`` fields it
  equals ``gradients.closed_loop_gradient(..., through_planner=True)`` (rtol 1e-10:
  the same computation in another program) and central differences of the re-planning
  loop (rtol 1e-3, the tolerance of tests/test_implicit_gradient.py for the converged
  planner), and one projected step is ``theta - lr * grad`` clipped into the bounds.
* The ``mix`` weights' gradient equals central differences of the loop (rtol 1e-3, or
  both below 1e-9 in absolute value: the closed loop's decisions sit at the bank bound,
  where the implicit derivative is exactly 0; docs/design.md).
* Held-out trial keys share no key with the training keys; equal seeds are refused.
* Bad settings exit 2 with one line naming the field, and write nothing.
* ``--resume`` reuses the saved iterations and ends where an uninterrupted run ends.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import one_error_line
from igtrack_jax import design as D
from igtrack_jax import gradients as G
from igtrack_jax.app import cli
from igtrack_jax.app import design as app_design
from igtrack_jax.objective_family import MixWeights
from igtrack_jax.params import Config, PlannerConfig, ValidationError
from igtrack_jax.scenarios import group_params, group_scenario, stack
from igtrack_jax.simulate import trial_keys

CONVERGED = PlannerConfig(
    dtype="float64", newton_iterations=40, hessian_update="none", hessian_every=1
)


# --------------------------------------------------------------------------- bad settings


@pytest.mark.parametrize(
    "flags, field",
    [
        (["--params", "wingspan:1:2"], "params"),
        (["--params", "altitude:200:50"], "bounds.altitude"),
        (["--learning-rate", "0"], "learning_rate"),
        (["--learning-rate", "-0.1"], "learning_rate"),
        (["--heldout-trials", "0"], "heldout_trials"),
        (["--seed", "3", "--heldout-seed", "3"], "heldout_seed"),
        (["--method", "newton"], "method"),
        (["--objective", "ig"], "params"),  # nothing to learn: ig has no weights
        (["--init-weights", "1,1,2"], "init_weights.discount"),
    ],
)
def test_bad_settings_exit_2_and_write_nothing(tmp_path, capsys, flags, field):
    out = tmp_path / "out"
    assert cli.main(["design", *flags, "--out", str(out)]) == 2
    one_error_line(capsys.readouterr().err, field)
    assert not out.exists()


def test_check_space_rules():
    with pytest.raises(ValidationError) as e:
        D.check_space(D.DesignSpace(params=(("altitude", 50.0, 200.0),), weights=True), "kf")
    assert e.value.field == "objective"
    with pytest.raises(ValidationError) as e:
        D.check_space(D.DesignSpace(params=(("altitude", 1.0, 2.0), ("altitude", 1.0, 3.0))), "ig")
    assert e.value.field == "params"
    with pytest.raises(ValidationError) as e:
        D.make_optimizer(0.0)
    assert e.value.field == "learning_rate"


# --------------------------------------------------------------------------- seeds


def test_heldout_keys_are_disjoint_from_training_keys():
    train = np.asarray(jax.random.key_data(trial_keys(1, 64))).reshape(64, -1)
    held = np.asarray(jax.random.key_data(trial_keys(2, 200))).reshape(200, -1)
    common = {tuple(r) for r in train} & {tuple(r) for r in held}
    assert not common
    D.disjoint_seeds([1], [2])
    with pytest.raises(ValidationError) as e:
        D.disjoint_seeds([1, 2], [2, 1000])
    assert e.value.field == "heldout_seed"


# --------------------------------------------------------------------------- projection


def test_projection_keeps_bounds():
    space = D.DesignSpace(params=(("altitude", 50.0, 200.0),), weights=True)
    theta = {
        "params": {"altitude": jnp.asarray(500.0)},
        "weights": MixWeights(jnp.asarray(-1.0), jnp.asarray(0.5), jnp.asarray(2.0)),
    }
    p = D.project(space, theta)
    assert float(p["params"]["altitude"]) == 200.0
    assert (float(p["weights"].w_info), float(p["weights"].discount)) == (0.0, 1.0)
    assert D.flat_values(p) == {
        "params.altitude": 200.0,
        "weights.w_info": 0.0,
        "weights.w_trace": 0.5,
        "weights.discount": 1.0,
    }


# --------------------------------------------------------------------------- gradient


def _setup(group, objective, space, weights=None):
    sc, p = group_scenario(group), group_params(group)
    cfg = Config(objective=objective, trials=2, steps=5, planner=CONVERGED)
    theta = D.initial_theta(space, p, weights)
    return stack([sc]), stack([p]), sc, p, cfg, theta, trial_keys(0, 2)


def _fd(f, theta, path, step):
    def moved(d):
        t = jax.tree.map(lambda x: x, theta)
        if path[0] == "params":
            t["params"] = {**t["params"], path[1]: t["params"][path[1]] + d}
        else:
            w = t["weights"]
            t["weights"] = w._replace(**{path[1]: getattr(w, path[1]) + d})
        return float(f(t))

    return (moved(step) - moved(-step)) / (2 * step)


@pytest.mark.slow
def test_design_step_gradient_matches_closed_loop_gradient_and_differences():
    """Group IV, ig, 2 trials x 5 steps, the converged planner, theta = (altitude,
    sigma_phi): the design's gradient vs closed_loop_gradient (rtol 1e-10) and central
    differences of the loop (best of the steps 1e-5, 1e-6 |p|, rtol 1e-3); one sgd step
    equals theta - lr * grad (exactly, inside the bounds)."""
    space = D.DesignSpace(params=(("altitude", 50.0, 200.0), ("sigma_phi", 0.001, 0.1)))
    scs, ps, sc, p, cfg, theta, keys = _setup("IV", "ig", space)
    loss, grad = D.loss_and_grad(theta, keys, scs, ps, 6, cfg, "mean_error", jnp.ones(1))
    val, ref = G.closed_loop_gradient("mean_error", keys, sc, p, 6, cfg, through_planner=True)
    assert float(loss) == pytest.approx(float(val), rel=1e-12)
    f = lambda t: D.evaluate(t, keys, scs, ps, 6, cfg, "mean_error")[0]  # noqa: E731
    for leaf in ("altitude", "sigma_phi"):
        g = float(grad["params"][leaf])
        assert g == pytest.approx(float(getattr(ref, leaf)), rel=1e-10)
        v = float(theta["params"][leaf])
        fds = [_fd(f, theta, ("params", leaf), r * v) for r in (1e-5, 1e-6)]
        assert min(abs(g - fd) / abs(fd) for fd in fds) <= 1e-3, (leaf, g, fds)
    opt = D.make_optimizer(1e-3, "sgd")
    new, _ = D.gradient_step(space, theta, opt.init(theta), opt, grad)
    for leaf in ("altitude", "sigma_phi"):
        want = float(theta["params"][leaf]) - 1e-3 * float(grad["params"][leaf])
        assert float(new["params"][leaf]) == pytest.approx(want, rel=1e-15)


@pytest.mark.slow
def test_weights_gradient_matches_differences():
    """Group II, mix with weights (0.5, 0.5, 0.9), 2 trials x 5 steps, the converged
    planner: each weight's design gradient vs central differences of the loop (step
    1e-6): rtol 1e-3, or both below 1e-9 in absolute value."""
    space = D.DesignSpace(weights=True)
    scs, ps, sc, p, cfg, theta, keys = _setup("II", "mix", space, MixWeights(0.5, 0.5, 0.9))
    _, grad = D.loss_and_grad(theta, keys, scs, ps, 6, cfg, "mean_error", jnp.ones(1))
    f = lambda t: D.evaluate(t, keys, scs, ps, 6, cfg, "mean_error")[0]  # noqa: E731
    for leaf in MixWeights._fields:
        g = float(getattr(grad["weights"], leaf))
        fd = _fd(f, theta, ("weights", leaf), 1e-6)
        assert np.isfinite(g)
        assert (abs(g) < 1e-9 and abs(fd) < 1e-9) or abs(g - fd) <= 1e-3 * abs(fd), (leaf, g, fd)


# --------------------------------------------------------------------------- resume

TINY = dict(
    groups=["I"],
    method="es",
    iterations=3,
    trials=2,
    steps=3,
    heldout_trials=2,
    population=2,
    sigma=0.2,
    learning_rate=0.1,
    init_weights=[0.5, 0.5, 0.9],
)


@pytest.mark.slow
def test_resume_reuses_saved_iterations(tmp_path, monkeypatch):
    """An ES design interrupted in its third iteration resumes with one ES step (the two
    saved ones are loaded) and ends with the path of an uninterrupted run; design.json
    names both seeds, and they differ. Needs the optional ``es`` extra (evosax)."""
    pytest.importorskip("evosax", reason="the es extra: pip install 'igtrack_jax[es]'")
    full = app_design.run_design(tmp_path / "full", quiet=True, **TINY)
    real = D.es_step
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(D, "es_step", flaky)
    with pytest.raises(KeyboardInterrupt):
        app_design.run_design(tmp_path / "cut", quiet=True, **TINY)
    assert not (tmp_path / "cut" / "design.json").exists()
    calls.clear()
    monkeypatch.setattr(D, "es_step", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    resumed = app_design.run_design(tmp_path / "cut", quiet=True, resume=True, **TINY)
    assert len(calls) == 1
    assert [x["theta"] for x in resumed["path"]] == [x["theta"] for x in full["path"]]
    doc = json.loads((tmp_path / "cut" / "design.json").read_text())
    assert doc["seeds"]["training"]["seed"] != doc["seeds"]["heldout"]["seed"]
    assert {p.name for p in (tmp_path / "cut").iterdir()} >= {
        "design.json",
        "design.md",
        "design_metric.png",
        "design_path.pdf",
    }


# --------------------------------------------------------------------------- learned weights by name


def test_mix_weights_name_registers_the_family():
    """``mix:W_INFO,W_TRACE,DISCOUNT`` (how run, sweep and the objectives study take
    learned weights) registers the family with those weights: its value is
    ``exp(L)`` of those weights (rtol 1e-13)."""
    from igtrack_jax.app import inputs
    from igtrack_jax.objective_family import mix_loss
    from igtrack_jax.objectives import OBJECTIVES

    name = "mix:0.25,0.75,0.8"
    try:
        assert inputs.check_objective(name) == name
        assert inputs.check_objective(name) == name  # twice: the same registration
        A = jnp.zeros((6, 2))
        m, s, P = jnp.array([40.0, -10.0, 15.0, 0.0]), jnp.array([0.0, 50.0, 30.0, 0.3]), jnp.eye(4)
        p = group_params("I")
        J = OBJECTIVES[name].fn(A, m, P, s, jnp.asarray(6), p)
        L = mix_loss(A, m, P, s, jnp.asarray(6), p, MixWeights(0.25, 0.75, 0.8))
        assert float(J) == pytest.approx(float(jnp.exp(L)), rel=1e-13)
    finally:
        OBJECTIVES.unregister(name)


@pytest.mark.parametrize(
    "objective, field",
    [
        ("mix:0,0,1", "objective.weights.w_trace"),
        ("mix:1,1", "objective"),
        ("mix:1,x,1", "objective"),
    ],
)
def test_bad_mix_weights_name_exits_2(tmp_path, capsys, objective, field):
    out = tmp_path / "out"
    assert cli.main(["run", "--objective", objective, "--out", str(out)]) == 2
    one_error_line(capsys.readouterr().err, field)
    assert not out.exists()
