"""The multi-target closed loop: one target with full detection and no clutter is the
single-target run (the same decisions, the same errors) for two of the paper's groups,
one with each association; a three-target run with missed detections and clutter is
finite and its records agree with each other; the rules name the field before any
compilation.

Tolerances: the K = 1 equivalence, actions identical and errors within 1e-12 m (the
arithmetic is the same; the errors differ by at most a few units in the last place,
computed in another fusion). At the paper's size it needs a gate that rejects no true
detection (the slow test).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from igtrack_jax import engine
from igtrack_jax.clutter import as_sensor
from igtrack_jax.errors import ValidationError
from igtrack_jax.multitarget import (
    MULTI_FIELD_NAMES,
    MultiConfig,
    floats_per_step,
    lost_track_rate,
    multitarget_step_fields,
    run_multitarget,
    simulate_multitarget_trial,
)
from igtrack_jax.params import Config, PlannerConfig
from igtrack_jax.scenarios import group_params, group_scenario
from igtrack_jax.targets import default_layout, group_layout


#: A gate that rejects no true detection in 200 x 100 scans (the default 0.9999 rejects
#: about one in 10^4: a track then coasts where the single-target filter updates).
WIDE_GATE = 1.0 - 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("group,objective,association", [("I", "ig", "gnn"), ("III", "kf", "jpda")])
def test_one_target_reproduces_the_single_target_run_at_the_papers_size(
    group, objective, association
):
    """200 trials x 100 steps: with a gate wide enough for every true detection the same
    actions in every trial and errors within 1e-12 m; with the default gate the trials
    that differ are those where a detection fell outside it (the track missed a scan)."""
    scenario, params = group_scenario(group), group_params(group)
    single = engine.run(scenario, params, Config(objective=objective), seed=0).trajectory
    runs = {}
    for gate in (WIDE_GATE, 0.9999):
        runs[gate] = run_multitarget(
            default_layout(scenario, 1),
            params,
            as_sensor(pd=1.0, clutter_rate=0.0),
            config=MultiConfig(objective=objective, association=association, gate_probability=gate),
            seed=0,
        )
    wide = runs[WIDE_GATE]
    np.testing.assert_array_equal(wide.actions, np.asarray(single.actions))
    np.testing.assert_allclose(wide.error[..., 0], np.asarray(single.error), rtol=0, atol=1e-12)
    assert np.all(wide.miss_probability < 1e-12)
    narrow = runs[0.9999]
    missed = (narrow.miss_probability[..., 0] > 0.5).any(axis=1)  # a detection outside the gate
    differs = np.abs(narrow.error[..., 0] - np.asarray(single.error)).max(axis=1) > 1e-12
    assert missed.any() and np.array_equal(differs, missed)


@pytest.mark.parametrize("group,objective,association", [("I", "ig", "gnn"), ("III", "kf", "jpda")])
def test_one_target_reproduces_the_single_target_run(group, objective, association):
    scenario, params = group_scenario(group), group_params(group)
    single = engine.run(scenario, params, Config(objective=objective, trials=3, steps=5), seed=4)
    multi = run_multitarget(
        default_layout(scenario, 1),
        params,
        as_sensor(pd=1.0, clutter_rate=0.0),
        config=MultiConfig(objective=objective, association=association, trials=3, steps=5),
        seed=4,
    )
    tr = single.trajectory
    np.testing.assert_array_equal(multi.actions, np.asarray(tr.actions))
    np.testing.assert_allclose(multi.error[..., 0], np.asarray(tr.error), rtol=0, atol=1e-12)
    np.testing.assert_allclose(multi.estimate[:, :, 0], np.asarray(tr.estimate), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(multi.truth[:, :, 0], np.asarray(tr.truth))
    np.testing.assert_array_equal(multi.uav, np.asarray(tr.uav))
    np.testing.assert_array_equal(multi.association, 0)  # the one track took its target
    # one track, one target: OSPA and GOSPA are the error (below the cut-off)
    np.testing.assert_allclose(multi.ospa, np.minimum(multi.error[..., 0], 20.0), rtol=1e-12)


def test_three_targets_with_missed_detections_and_clutter():
    config = MultiConfig(
        objective="kf-worst",
        association="jpda",
        max_horizon=3,
        trials=2,
        steps=4,
        planner=PlannerConfig(iterations=4, screen_iterations=2),
        max_clutter=1,
    )
    out = run_multitarget(
        group_layout("I", 3), group_params("I"), as_sensor(pd=0.8, clutter_rate=1.5), config=config
    )
    fields = {f.name: f for f in multitarget_step_fields(3, 1)}
    assert tuple(fields) == MULTI_FIELD_NAMES
    for name in MULTI_FIELD_NAMES:
        x = getattr(out, name)
        assert x.shape == (2, 4, *fields[name].shape), name
        assert x.dtype == np.dtype(fields[name].dtype), name
    assert out.measurements.shape == (2, 4, 4, 2)
    origin, mask = out.measurement_origin, out.measurement_mask
    np.testing.assert_array_equal(origin[..., :3], np.where(mask[..., :3], np.arange(3), -1))
    np.testing.assert_array_equal(mask[..., 3], out.clutter_count > 0)
    np.testing.assert_array_equal(out.clutter_capped, out.clutter_count > 1)
    assert out.clutter_capped.any()  # 1.5 false alarms a scan against one slot
    assert np.all((out.association >= -1) & (out.association < 4))
    assert np.all((out.miss_probability >= 0) & (out.miss_probability <= 1 + 1e-12))
    assert np.all((out.ospa >= 0) & (out.ospa <= 20.0 + 1e-9))
    assert np.all(out.gospa >= 0) and np.all(out.nees >= 0)
    assert 0.0 <= lost_track_rate(out.error) <= 1.0
    assert floats_per_step(3, 1) == sum(f.size for f in fields.values())


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(sensor=dict(pd=0.0)), "pd"),
        (dict(sensor=dict(pd=1.01)), "pd"),
        (dict(sensor=dict(clutter_rate=-0.5)), "clutter_rate"),
        (dict(config=dict(objective="pcrlb")), "objective"),
        (dict(config=dict(association="mht")), "association"),
        (dict(config=dict(filter="ukf")), "filter"),
        (dict(config=dict(association="jpda"), targets=11), "targets"),
        (dict(horizon=9), "horizon"),
        (dict(seed=-1), "seed"),
    ],
)
def test_rules_name_the_field_before_compiling(kwargs, field):
    targets = kwargs.get("targets", 2)
    config = MultiConfig(trials=1, steps=1, **kwargs.get("config", {}))
    with pytest.raises(ValidationError) as e:
        run_multitarget(
            group_layout("I", targets),
            group_params("I"),
            as_sensor(**kwargs.get("sensor", {})),
            config=config,
            **{k: v for k, v in kwargs.items() if k in ("horizon", "seed")},
        )
    assert e.value.field == field and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(max_clutter=-1), "max_clutter"),
        (dict(gate_probability=1.0), "gate_probability"),
        (dict(ospa_cutoff=0.0), "ospa_cutoff"),
        (dict(ospa_order=0.5), "ospa_order"),
        (dict(trials=0), "trials"),
    ],
)
def test_config_rules(kwargs, field):
    with pytest.raises(ValidationError) as e:
        MultiConfig(**kwargs)
    assert e.value.field == field


@pytest.mark.parametrize("association", ["gnn", "jpda"])
def test_closed_loop_derivatives_are_finite(association):
    """The derivative of a tiny loop's GOSPA and errors by the radar noise, with missed
    detections and clutter (the planner's decisions held fixed, as in the single loop)."""
    config = MultiConfig(
        association=association,
        max_horizon=2,
        trials=1,
        steps=3,
        planner=PlannerConfig(iterations=2, screen_iterations=1),
        max_clutter=2,
    )
    scenario, params = group_layout("I", 2), group_params("I")
    sensor = as_sensor(pd=0.8, clutter_rate=2.0, clutter_radius=60.0)

    def total(sigma_phi):
        traj = simulate_multitarget_trial(
            jax.random.key(2),
            scenario,
            params._replace(sigma_phi=sigma_phi),
            sensor,
            jnp.asarray(2),
            config,
        )
        return jnp.sum(traj.gospa) + jnp.sum(traj.error)

    value, g = jax.value_and_grad(total)(params.sigma_phi)
    assert np.isfinite(float(value)) and np.isfinite(float(g))


def test_lost_track_rate_counts_the_last_step():
    error = np.zeros((2, 3, 2))
    error[0, -1, 1] = 25.0  # lost at the end
    error[1, 1, 0] = 90.0  # lost on the way, recovered
    assert lost_track_rate(error) == 0.25
    assert lost_track_rate(error, threshold=30.0) == 0.0
