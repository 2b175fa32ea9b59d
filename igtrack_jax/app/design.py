"""Closed-loop design (``igtrack design``): learn parameters and objective weights.

A design optimises a :class:`~igtrack_jax.design.DesignSpace` (``Params`` fields with
bounds, and the ``mix`` objective family's weights) for a closed-loop metric on fixed
training trials (common random numbers), with the closed-loop gradient through the
planner and an optax optimiser (``--method gradient``) or an evolution strategy on the
same batched loop (``--method es``, evosax). Every iteration is a saved unit
(``--resume``); the held-out trials (another seed, never used for a step) are
evaluated at every iteration. Files: ``design.json`` (the parameters' path, the
metrics with 95% intervals, the settings and both seeds), ``design.md``,
``design_metric.png/.pdf`` (training and held-out metric against iteration) and
``design_path.png/.pdf`` (the learned values against iteration).
"""

from __future__ import annotations

import argparse
from typing import Any, Sequence

import numpy as np

from igtrack_jax.app import inputs
from igtrack_jax.app.checkpoint import Unit
from igtrack_jax.app.command import (
    Command,
    check_resume,
    given,
    h,
    int_flag,
    prepare_out_dir,
    report,
    study_flags,
)
from igtrack_jax.app.common import machine_info
from igtrack_jax.app.study import StudyRun
from igtrack_jax.errors import MAX_SEED, ValidationError
from igtrack_jax.metrics import CONFIDENCE, mean_confidence_interval

#: Methods of ``igtrack design``.
METHODS = ("gradient", "es")


def _check_settings(s: dict[str, Any]) -> None:
    """Every rule on a design's settings, before any work (ValidationError naming the field)."""
    from igtrack_jax import design as D
    from igtrack_jax.gradients import METRICS

    if not s["groups"]:
        raise ValidationError("groups", "must not be empty")
    for g in s["groups"]:
        inputs.check_group(g, "groups")
    inputs.check_objective(s["objective"], "objective")
    space = D.DesignSpace(
        params=tuple(tuple(p) for p in s["params"]), weights=bool(s["learn_weights"])
    )
    D.check_space(space, s["objective"])
    if s["metric"] not in METRICS:
        raise ValidationError("metric", f"must be one of {sorted(METRICS)}, got {s['metric']!r}")
    if s["method"] not in METHODS:
        raise ValidationError("method", f"must be one of {list(METHODS)}, got {s['method']!r}")
    if not (isinstance(s["learning_rate"], float) and s["learning_rate"] > 0):
        raise ValidationError("learning_rate", f"must be > 0, got {s['learning_rate']:g}")
    if s["heldout_trials"] < 1:
        raise ValidationError("heldout_trials", f"must be >= 1, got {s['heldout_trials']}")
    if s["iterations"] < 0:
        raise ValidationError("iterations", f"must be >= 0, got {s['iterations']}")
    D.disjoint_seeds([s["seed"]], [s["heldout_seed"]])
    if s["method"] == "es":
        import importlib.util

        if importlib.util.find_spec("evosax") is None:
            raise ValidationError("method", "'es' needs evosax: pip install 'igtrack_jax[es]'")
        if s["population"] < 2 or s["population"] % 2:
            raise ValidationError(
                "population", f"must be an even number >= 2, got {s['population']}"
            )
        if not s["sigma"] > 0:
            raise ValidationError("sigma", f"must be > 0, got {s['sigma']:g}")
    if s["truncate"] is not None and s["truncate"] < 1:
        raise ValidationError("truncate", f"must be >= 1, got {s['truncate']}")
    if s["init_weights"] is not None:
        from igtrack_jax.objective_family import MixWeights, validate_weights

        validate_weights(MixWeights(*s["init_weights"]), "init_weights")


def design_settings(**kw) -> dict[str, Any]:
    """A design's settings with the defaults filled in (plain JSON values)."""
    s = dict(
        groups=["I"],
        objective="mix",
        params=[],
        learn_weights=True,
        init_weights=None,
        metric="mean_error",
        method="gradient",
        iterations=20,
        learning_rate=0.05,
        optimizer="adam",
        trials=8,
        steps=20,
        seed=1,
        heldout_trials=32,
        heldout_seed=2,
        horizon=6,
        truncate=None,
        population=8,
        sigma=0.1,
        chaos_steps=[],
    )
    unknown = set(kw) - set(s)
    if unknown:
        raise ValidationError(sorted(unknown)[0], "unknown design setting")
    s.update(kw)
    s["params"] = [[str(n), float(lo), float(hi)] for n, lo, hi in s["params"]]
    s["groups"] = list(s["groups"])
    s["learning_rate"] = float(s["learning_rate"])
    s["sigma"] = float(s["sigma"])
    if s["init_weights"] is not None:
        s["init_weights"] = [float(x) for x in s["init_weights"]]
    s["chaos_steps"] = [int(k) for k in s["chaos_steps"]]
    return s


def _ci_dict(samples) -> dict[str, float]:
    m, lo, hi = mean_confidence_interval(np.asarray(samples))
    return {"mean": m, "ci95_low": lo, "ci95_high": hi}


def run_design(out_dir, *, quiet=False, resume=False, overwrite=False, **kw) -> dict[str, Any]:
    """Run a design into ``out_dir`` (the Python twin of ``igtrack design``).

    Args:
      out_dir: output directory (created if missing).
      quiet: no progress bar.
      resume: reuse the saved iterations of an interrupted run with these settings.
      overwrite: discard the saved iterations of an unfinished run.
      **kw: the settings of :func:`design_settings` (groups, objective, params as
        ``[(field, low, high), ...]``, learn_weights, init_weights ``(w_info,
        w_trace, discount)``, metric, method, iterations, learning_rate, optimizer,
        trials, steps, seed, heldout_trials, heldout_seed, horizon, truncate,
        population, sigma, chaos_steps).

    Returns:
      The ``design.json`` dict.

    Raises:
      ValidationError: naming the field, before anything is written.
    """
    s = design_settings(**kw)
    _check_settings(s)

    import jax
    import jax.numpy as jnp

    from igtrack_jax import design as D
    from igtrack_jax.objective_family import MixWeights
    from igtrack_jax.params import Config
    from igtrack_jax.scenarios import group_params, group_scenario, stack
    from igtrack_jax.simulate import trial_keys

    space = D.DesignSpace(params=tuple(tuple(p) for p in s["params"]), weights=s["learn_weights"])
    base = group_params(s["groups"][0])
    init_w = None if s["init_weights"] is None else MixWeights(*s["init_weights"])
    theta0 = D.initial_theta(space, base, init_w)
    scen = stack([group_scenario(g) for g in s["groups"]])
    prms = stack([group_params(g) for g in s["groups"]])
    cfg = Config(
        objective=s["objective"], trials=s["trials"], steps=s["steps"], max_horizon=s["horizon"]
    )
    keys = trial_keys(s["seed"], s["trials"])
    hkeys = trial_keys(s["heldout_seed"], s["heldout_trials"])
    H = s["horizon"]
    metric = s["metric"]

    run = StudyRun(
        "design",
        out_dir,
        s,
        total=s["iterations"] + 2,
        quiet=quiet,
        resume=resume,
        overwrite=overwrite,
    )
    with run:
        scale = np.asarray(D.evaluate(theta0, keys, scen, prms, H, cfg, metric))
        run.advance()
        if s["method"] == "gradient":
            opt = D.make_optimizer(s["learning_rate"], s["optimizer"])
            state0 = (theta0, opt.init(theta0))
        else:
            strategy, es_params, unravel = D.es_strategy(
                theta0, s["population"], s["sigma"], s["learning_rate"]
            )
            state0 = D.es_init(strategy, es_params, theta0, jax.random.key(s["seed"]))
            eval_pop = jax.jit(
                jax.vmap(
                    lambda th: jnp.mean(
                        D.group_losses(th, keys, scen, prms, H, cfg, D._metric_fn(metric)) / scale
                    )
                )
            )
        leaves0, treedef = jax.tree.flatten(state0)

        def theta_of(state):
            if s["method"] == "gradient":
                return state[0]
            return D.project(space, unravel(strategy.get_mean(state)))

        def record(theta, train_loss):
            held = np.asarray(D.evaluate(theta, hkeys, scen, prms, H, cfg, metric))
            train = np.asarray(D.evaluate(theta, keys, scen, prms, H, cfg, metric))
            return {
                "theta": D.flat_values(theta),
                "train_loss": float(train_loss),
                "train_metric": [float(x) for x in train],
                "heldout_metric": [float(x) for x in held],
            }

        path = [record(theta0, float(np.mean(scale / scale)))]
        state = state0
        for i in range(s["iterations"]):

            def compute(bar, state=state, i=i):
                if s["method"] == "gradient":
                    theta, opt_state = state
                    loss, grad = D.loss_and_grad(
                        theta, keys, scen, prms, H, cfg, metric, scale, truncate=s["truncate"]
                    )
                    theta, opt_state = D.gradient_step(space, theta, opt_state, opt, grad)
                    new = (theta, opt_state)
                    extra = {"grad": D.flat_values(grad), "step_loss": float(loss)}
                else:
                    key = jax.random.fold_in(jax.random.key(s["seed"]), i + 1)
                    new, fit = D.es_step(space, strategy, es_params, unravel, state, key, eval_pop)
                    extra = {
                        "population_loss_mean": float(np.mean(fit)),
                        "population_loss_min": float(np.min(fit)),
                    }
                th = theta_of(new)
                tl = float(
                    np.mean(np.asarray(D.evaluate(th, keys, scen, prms, H, cfg, metric)) / scale)
                )
                meta = {**record(th, tl), **extra}
                arrays = {f"s{j}": np.asarray(x) for j, x in enumerate(jax.tree.leaves(new))}
                return Unit(arrays, meta)

            unit = run.unit({**s, "iteration": i}, compute)
            state = jax.tree.unflatten(
                treedef, [jnp.asarray(unit.arrays[f"s{j}"]) for j in range(len(leaves0))]
            )
            path.append(unit.meta)
            run.bar.set_postfix_str(
                f"train {path[-1]['train_loss']:.4g}, held-out "
                + "/".join(f"{x:.3g}" for x in path[-1]["heldout_metric"])
            )
        best = int(np.argmin([p["train_loss"] for p in path]))
        chosen = path[best]["theta"]
        theta_best = _theta_from_flat(theta0, chosen)
        final = {}
        for name, th in (("initial", theta0), ("selected", theta_best)):
            per_group = {}
            for gi, g in enumerate(s["groups"]):
                sc = jax.tree.map(lambda a: a[gi], scen)
                pr = jax.tree.map(lambda a: a[gi], prms)
                err = np.asarray(D.closed_loop_errors_jit(th, hkeys, sc, pr, jnp.asarray(H), cfg))
                per_group[g] = {
                    "mean_error_m": _ci_dict(err.mean(axis=1)),
                    "final_rmse_m": float(np.sqrt(np.mean(err[:, -1] ** 2))),
                }
            final[name] = per_group
        run.advance()
        chaos = _chaos(theta0, s, scen, prms, cfg) if s["chaos_steps"] else []
    result = {
        "study": "design",
        "version": run.version,
        "settings": s,
        "seeds": {
            "training": {"seed": s["seed"], "trials": s["trials"]},
            "heldout": {"seed": s["heldout_seed"], "trials": s["heldout_trials"]},
        },
        "gradient": "closed-loop gradient through the planner, implicit function theorem at each "
        "decision" + (f"; planner inputs cut every {s['truncate']} steps" if s["truncate"] else "")
        if s["method"] == "gradient"
        else "none (evolution strategy, evosax Open_ES)",
        "path": path,
        "selected_iteration": best,
        "selected": chosen,
        "heldout": final,
        "chaos": chaos,
        "confidence": CONFIDENCE,
        "machine": machine_info(),
    }
    run.stamp(result)
    files = {run.out / "design.md": _markdown(result)}
    files.update(_figures(result, run.out))
    return run.finish(result, files, "design.json")


def _theta_from_flat(theta0, flat: dict[str, float]):
    import jax
    import jax.numpy as jnp

    from igtrack_jax.design import leaf_names

    names = leaf_names(theta0)
    leaves, treedef = jax.tree.flatten(theta0)
    return jax.tree.unflatten(treedef, [jnp.asarray(flat[n], float) for n in names])


def _chaos(theta0, s, scen, prms, cfg) -> list[dict[str, Any]]:
    """Per-trial gradients at the initial theta for each loop length (first group)."""
    import jax
    import jax.numpy as jnp

    from igtrack_jax import design as D
    from igtrack_jax.simulate import trial_keys

    sc = jax.tree.map(lambda a: a[0], scen)
    pr = jax.tree.map(lambda a: a[0], prms)
    keys = trial_keys(s["seed"], s["trials"])
    rows = []
    for K in s["chaos_steps"]:
        c = cfg.replace(steps=K)
        g = D.per_trial_gradients(
            theta0, keys, sc, pr, jnp.asarray(s["horizon"]), c, s["metric"], truncate=s["truncate"]
        )
        acts = np.asarray(
            D.closed_loop_actions_jit(theta0, keys, sc, pr, jnp.asarray(s["horizon"]), c)
        )
        p0, _ = D.apply_theta(theta0, pr)
        bank = float(np.asarray(p0.bank_max))
        accel = float(np.asarray(p0.accel_max))
        rows.append(
            {
                "steps": K,
                "group": s["groups"][0],
                "spread": D.gradient_spread(g),
                "bank_at_bound": float(np.mean(np.abs(acts[..., 1]) >= bank * (1 - 1e-9))),
                "accel_at_bound": float(np.mean(np.abs(acts[..., 0]) >= accel * (1 - 1e-9))),
            }
        )
    return rows


def _g(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def _markdown(r: dict[str, Any]) -> str:
    s = r["settings"]
    lines = [
        "# Closed-loop design",
        "",
        f"- groups {', '.join(s['groups'])}; objective {s['objective']}; metric {s['metric']}; "
        f"method {s['method']}; {s['iterations']} iterations",
        f"- training: {s['trials']} trials x {s['steps']} steps, seed {s['seed']}; held-out: "
        f"{s['heldout_trials']} trials, seed {s['heldout_seed']}",
        f"- gradient: {r['gradient']}",
        f"- wall time {r['wall_time_s']:.0f} s",
        "",
        f"Selected (lowest training loss, iteration {r['selected_iteration']}): "
        + ", ".join(f"{k} = {v:.4g}" for k, v in r["selected"].items()),
        "",
        f"| group | held-out {s['metric']} [m], initial ({100 * r['confidence']:g}% CI) | selected |",
        "|---|---|---|",
    ]
    for g in s["groups"]:
        a, b = (
            r["heldout"]["initial"][g]["mean_error_m"],
            r["heldout"]["selected"][g]["mean_error_m"],
        )
        lines.append(
            f"| {g} | {a['mean']:.4g} ({a['ci95_low']:.4g}, {a['ci95_high']:.4g}) "
            f"| {b['mean']:.4g} ({b['ci95_low']:.4g}, {b['ci95_high']:.4g}) |"
        )
    if r["chaos"]:
        lines += [
            "",
            "| steps | leaf | mean gradient | std across trials | std / |mean| |",
            "|---|---|---|---|---|",
        ]
        for row in r["chaos"]:
            for leaf, v in row["spread"].items():
                lines.append(
                    f"| {row['steps']} | {leaf} | {v['mean']:.3g} | {v['std']:.3g} | {_g(v['rel_std'])} |"
                )
    return "\n".join(lines) + "\n"


def _figures(r: dict[str, Any], out) -> dict:
    from matplotlib.figure import Figure

    from igtrack_jax.app.plots import figure_files

    path = r["path"]
    it = np.arange(len(path))
    fig = Figure(figsize=(6.0, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for gi, g in enumerate(r["settings"]["groups"]):
        ax.plot(
            it, [p["train_metric"][gi] for p in path], "-", color=f"C{gi}", label=f"{g} training"
        )
        ax.plot(
            it, [p["heldout_metric"][gi] for p in path], "--", color=f"C{gi}", label=f"{g} held-out"
        )
    ax.set_xlabel("iteration")
    ax.set_ylabel(f"{r['settings']['metric']} [m]")
    ax.legend(fontsize="small")
    files = figure_files(fig, out / "design_metric")
    fig = Figure(figsize=(6.0, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for k, name in enumerate(path[0]["theta"]):
        ax.plot(it, [p["theta"][name] for p in path], color=f"C{k}", label=name)
    ax.set_xlabel("iteration")
    ax.set_ylabel("value")
    ax.legend(fontsize="small")
    files.update(figure_files(fig, out / "design_path"))
    return files


# --------------------------------------------------------------------------- igtrack design


def _arguments(p: argparse.ArgumentParser) -> None:
    study_flags(p, horizon=True)
    p.add_argument(
        "--groups",
        metavar="G,...",
        help=h("groups (one: a per-group design; several: one shared set)", "I"),
    )
    p.add_argument("--objective", metavar="NAME", help=h("planning objective", "mix"))
    p.add_argument(
        "--params",
        metavar="NAME:LOW:HIGH,...",
        help=h("Params fields to learn, with their bounds", "none"),
    )
    p.add_argument("--no-weights", action="store_true", help="do not learn the mix weights")
    p.add_argument(
        "--init-weights",
        metavar="WI,WT,G",
        help=h("initial mix weights w_info,w_trace,discount", "1,1,1"),
    )
    p.add_argument(
        "--metric",
        metavar="NAME",
        help=h("closed-loop metric (mean_error, final_rmse)", "mean_error"),
    )
    p.add_argument("--method", metavar="NAME", help=h("gradient or es (evosax)", "gradient"))
    p.add_argument("--iterations", metavar="N", help=h("design iterations", 20))
    p.add_argument("--learning-rate", metavar="X", help=h("optimiser step", 0.05))
    p.add_argument("--heldout-trials", metavar="N", help=h("held-out trials", 32))
    p.add_argument(
        "--heldout-seed", metavar="S", help=h("seed of the held-out trials (not --seed)", 2)
    )
    p.add_argument(
        "--truncate",
        metavar="W",
        help=h("cut the derivative through the planner's inputs every W steps", "off"),
    )
    p.add_argument("--population", metavar="P", help=h("evolution strategy population (even)", 8))
    p.add_argument("--sigma", metavar="X", help=h("evolution strategy search width", 0.1))
    p.add_argument(
        "--study",
        action="store_true",
        help="the study: a design per group and one shared by --groups (default all four), then "
        "the learned objectives against ig and kf on --eval-trials x --eval-steps",
    )
    p.add_argument("--eval-trials", metavar="N", help=h("study: evaluation trials", 200))
    p.add_argument("--eval-steps", metavar="K", help=h("study: evaluation steps", 100))
    p.add_argument("--eval-seed", metavar="S", help=h("study: evaluation seed", 1000))
    p.add_argument(
        "--chaos-steps",
        metavar="K,...",
        help=h("loop lengths of the gradient-spread diagnostic", "none"),
    )


def _float(text, field, default):
    return default if text is None else inputs.parse_float_text(text, field)


def _params_flag(text: str | None) -> list:
    if text is None:
        return []
    out = []
    for item in text.split(","):
        parts = item.split(":")
        if len(parts) != 3:
            raise ValidationError("params", f"expected NAME:LOW:HIGH, got {item!r}")
        name = parts[0].strip()
        out.append(
            [
                name,
                inputs.parse_float_text(parts[1], f"bounds.{name}"),
                inputs.parse_float_text(parts[2], f"bounds.{name}"),
            ]
        )
    return out


def cmd_design(args, t_start: float) -> int:
    """``igtrack design``: validate every flag, then the design."""
    check_resume(args)
    groups = inputs.parse_group_list(
        given(args.groups, "I,II,III,IV" if args.study else "I"), "groups"
    )
    init = None
    if args.init_weights is not None:
        init = [inputs.parse_float_text(x, "init_weights") for x in args.init_weights.split(",")]
        if len(init) != 3:
            raise ValidationError(
                "init_weights", f"expected 3 numbers w_info,w_trace,discount, got {len(init)}"
            )
    chaos = []
    if args.chaos_steps is not None:
        chaos = [
            inputs.parse_int_text(x, "chaos_steps", minimum=1) for x in args.chaos_steps.split(",")
        ]
    kw = dict(
        groups=groups,
        objective=given(args.objective, "mix"),
        params=_params_flag(args.params),
        learn_weights=not args.no_weights and given(args.objective, "mix") == "mix",
        init_weights=init,
        metric=given(args.metric, "mean_error"),
        method=given(args.method, "gradient"),
        iterations=int_flag(args.iterations, "iterations", 20, minimum=0),
        learning_rate=_float(args.learning_rate, "learning_rate", 0.05),
        trials=int_flag(args.trials, "trials", 8, minimum=1),
        steps=int_flag(args.steps, "steps", 20, minimum=1),
        seed=int_flag(args.seed, "seed", 1, minimum=0, maximum=MAX_SEED),
        heldout_trials=int_flag(args.heldout_trials, "heldout_trials", 32),
        heldout_seed=int_flag(args.heldout_seed, "heldout_seed", 2, minimum=0, maximum=MAX_SEED),
        horizon=int_flag(args.horizon, "horizon", 6, minimum=1, maximum=30),
        truncate=int_flag(args.truncate, "truncate", None),
        population=int_flag(args.population, "population", 8),
        sigma=_float(args.sigma, "sigma", 0.1),
        chaos_steps=chaos,
    )
    _check_settings(design_settings(**kw))
    if args.study:
        study = dict(
            eval_trials=int_flag(args.eval_trials, "eval_trials", 200, minimum=1),
            eval_steps=int_flag(args.eval_steps, "eval_steps", 100, minimum=1),
            eval_seed=int_flag(args.eval_seed, "eval_seed", 1000, minimum=0, maximum=MAX_SEED),
        )
        from igtrack_jax import design as D

        D.disjoint_seeds([kw["seed"], kw["heldout_seed"]], [study["eval_seed"]])
        out_dir = prepare_out_dir(args.out)
        kw.pop("groups")
        design_study(
            out_dir,
            groups=groups,
            quiet=args.quiet,
            resume=args.resume,
            overwrite=args.overwrite,
            **study,
            **kw,
        )
        report(out_dir, "study.md", args.quiet, t_start)
        return 0
    out_dir = prepare_out_dir(args.out)
    run_design(out_dir, quiet=args.quiet, resume=args.resume, overwrite=args.overwrite, **kw)
    report(out_dir, "design.md", args.quiet, t_start)
    return 0


COMMAND = Command(
    name="design",
    help="learn parameters or objective weights from closed-loop tracking error",
    description="Optimise Params fields (--params NAME:LOW:HIGH) and the weights of the mix "
    "objective family for a closed-loop metric on fixed training trials, with the closed-loop "
    "gradient through the planner (optax) or an evolution strategy (--method es); held-out trials "
    "of another seed are evaluated at every iteration and never used for a step.",
    examples=[
        "igtrack design --groups II --method es --iterations 20 --out out/design",
        "igtrack design --objective ig --params altitude:50:200 --chaos-steps 5,10,20 --out out/d",
    ],
    files=["DIR/design.json, DIR/design.md, DIR/design_metric.png/.pdf, DIR/design_path.png/.pdf"],
    arguments=_arguments,
    main=cmd_design,
)


def learned_objective(path, name: str | None = None) -> str:
    """Register the selected weights of a ``design.json`` as a named objective
    (:func:`igtrack_jax.objective_family.register_mix`); returns its name
    (default ``mix-<groups>``, e.g. ``mix-II``)."""
    import json
    from pathlib import Path

    from igtrack_jax.objective_family import MixWeights, register_mix

    doc = json.loads(Path(path).read_text())
    sel = doc["selected"]
    w = MixWeights(sel["weights.w_info"], sel["weights.w_trace"], sel["weights.discount"])
    return register_mix(name or "mix-" + "-".join(doc["settings"]["groups"]), w)


# --------------------------------------------------------------------------- the study


def _paired(a, b) -> dict[str, float]:
    """Mean of the paired differences ``a - b`` (per trial) with its 95% interval."""
    return _ci_dict(np.asarray(a) - np.asarray(b))


def design_study(
    out_dir,
    *,
    groups: Sequence[str] = ("I", "II", "III", "IV"),
    eval_trials: int = 200,
    eval_steps: int = 100,
    eval_seed: int = 1000,
    quiet: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    **kw,
) -> dict[str, Any]:
    """Learn the mix weights per group and one set shared by ``groups``, then compare the
    learned objectives with ``ig`` and ``kf`` on ``eval_trials`` x ``eval_steps`` trials of
    the seed ``eval_seed`` (the same trial keys for every objective; disjoint from the
    training and held-out seeds). Writes ``DIR/<group>/`` and ``DIR/shared/`` (a design
    each), ``DIR/study.json`` and ``DIR/study.md``.

    Args:
      out_dir: output directory.
      groups: the groups.
      eval_trials: the final evaluation's trials.
      eval_steps: its steps.
      eval_seed: its seed (neither the training nor the held-out seed).
      quiet: no progress bars.
      resume: reuse the saved iterations of interrupted designs.
      overwrite: discard the saved iterations of unfinished designs.
      **kw: the designs' settings (:func:`design_settings`; not ``groups``).

    Raises:
      ValidationError: naming the field, before any work.
    """
    import time

    import jax.numpy as jnp

    from igtrack_jax.engine import run as engine_run
    from igtrack_jax.objective_family import MixWeights, register_mix
    from igtrack_jax.params import Config
    from igtrack_jax.scenarios import group_params, group_scenario

    t0 = time.perf_counter()
    groups = list(groups)
    s = design_settings(groups=groups, **kw)
    _check_settings(s)
    from igtrack_jax import design as D

    D.disjoint_seeds([s["seed"], s["heldout_seed"]], [eval_seed])
    if eval_trials < 1:
        raise ValidationError("eval_trials", f"must be >= 1, got {eval_trials}")
    out = prepare_out_dir(str(out_dir))
    designs = {}
    for label in [*groups, "shared"]:
        gs = groups if label == "shared" else [label]
        designs[label] = run_design(
            out / label, quiet=quiet, resume=resume, overwrite=overwrite, **{**kw, "groups": gs}
        )
    names = {}
    for label, d in designs.items():
        sel = d["selected"]
        w = MixWeights(sel["weights.w_info"], sel["weights.w_trace"], sel["weights.discount"])
        names[label] = register_mix(f"mix-learned-{label}", w)
    rows = []
    H = s["horizon"]
    for g in groups:
        errs = {}
        for obj in ("ig", "kf", names[g], names["shared"]):
            cfg = Config(objective=obj, trials=eval_trials, steps=eval_steps, max_horizon=H)
            res = engine_run(group_scenario(g), group_params(g), cfg, seed=eval_seed, horizon=H)
            errs[obj] = np.asarray(res.trajectory.error).mean(axis=1)
        row = {"group": g}
        for key, obj in (
            ("ig", "ig"),
            ("kf", "kf"),
            ("learned", names[g]),
            ("shared", names["shared"]),
        ):
            row[key] = _ci_dict(errs[obj])
        for key, obj in (("learned", names[g]), ("shared", names["shared"])):
            for ref in ("ig", "kf"):
                row[f"{key}_minus_{ref}"] = _paired(errs[obj], errs[ref])
            best = "ig" if row["ig"]["mean"] <= row["kf"]["mean"] else "kf"
            d = row[f"{key}_minus_{best}"]
            row[f"{key}_vs_best"] = {
                "best": best,
                "outcome": "win"
                if d["ci95_high"] < 0
                else ("loss" if d["ci95_low"] > 0 else "tie"),
            }
        rows.append(row)
    result = {
        "study": "design",
        "version": designs["shared"]["version"],
        "settings": {
            "design": {k: v for k, v in s.items() if k != "groups"},
            "groups": groups,
            "evaluation": {
                "trials": eval_trials,
                "steps": eval_steps,
                "seed": eval_seed,
                "horizon": H,
            },
        },
        "seeds": {
            "training": s["seed"],
            "heldout_during_design": s["heldout_seed"],
            "evaluation": eval_seed,
        },
        "weights": {label: d["selected"] for label, d in designs.items()},
        "rows": rows,
        "machine": machine_info(),
    }
    result["wall_time_s"] = time.perf_counter() - t0
    from igtrack_jax.app.formats import json_dumps, write_files

    write_files({out / "study.md": _study_markdown(result), out / "study.json": json_dumps(result)})
    del jnp
    return result


def _fmt(c: dict[str, float]) -> str:
    return f"{c['mean']:.3g} ({c['ci95_low']:.3g}, {c['ci95_high']:.3g})"


def _study_markdown(r: dict[str, Any]) -> str:
    e = r["settings"]["evaluation"]
    lines = [
        "# Learned objectives against ig and kf",
        "",
        f"- evaluation: {e['trials']} trials x {e['steps']} steps, seed {e['seed']}, H = {e['horizon']}; "
        f"training seed {r['seeds']['training']}, held-out seed during the designs "
        f"{r['seeds']['heldout_during_design']}",
        f"- wall time {r['wall_time_s']:.0f} s on {r['machine']['cpu_count']} CPUs",
        "",
        "| weights | w_info | w_trace | discount |",
        "|---|---|---|---|",
    ]
    for label, w in r["weights"].items():
        lines.append(
            f"| {label} | {w['weights.w_info']:.3g} | {w['weights.w_trace']:.3g} | {w['weights.discount']:.3g} |"
        )
    lines += [
        "",
        "Mean tracking error [m] (95% CI) and paired differences (learned - reference, same trials):",
        "",
        "| group | ig | kf | learned | learned - ig | learned - kf | vs better | shared | shared - ig | shared - kf | vs better |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for x in r["rows"]:
        lines.append(
            f"| {x['group']} | {_fmt(x['ig'])} | {_fmt(x['kf'])} | {_fmt(x['learned'])} "
            f"| {_fmt(x['learned_minus_ig'])} | {_fmt(x['learned_minus_kf'])} "
            f"| {x['learned_vs_best']['outcome']} ({x['learned_vs_best']['best']}) "
            f"| {_fmt(x['shared'])} | {_fmt(x['shared_minus_ig'])} | {_fmt(x['shared_minus_kf'])} "
            f"| {x['shared_vs_best']['outcome']} ({x['shared_vs_best']['best']}) |"
        )
    return "\n".join(lines) + "\n"
