"""The two layers, the domain rules on the types, and the self-contained repository.

* The layers: the import-linter contract of ``pyproject.toml`` (application, host,
  closed loop, planner, models, base; no module imports a layer above its own, so the
  core never imports :mod:`igtrack_jax.app` and has no import cycle) holds; no core
  module imports a plotting, progress or parsing library (checked on the source with
  :mod:`ast`), nor has a function-local import the contract does not name; and
  ``import igtrack_jax`` in a fresh interpreter loads none of matplotlib, tqdm,
  argparse, tomllib, scipy or any application module.
* One test per domain rule through the Python API (``ValidationError``, a
  ``ValueError`` whose field names the rule's field, raised before any
  compilation), and the same rules through the command line (exit 2, the field
  named on one line, nothing written).
* The README's Python block and ``examples/problems.json`` run as written.
* No file of the repository refers to anything outside it.
"""

from __future__ import annotations

import ast
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import igtrack_jax as ig
from igtrack_jax.app import cli

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "igtrack_jax"
CORE_MODULES = sorted(p for p in PKG.glob("*.py"))
HEAVY = ("matplotlib", "tqdm", "argparse", "tomllib", "scipy")


# --------------------------------------------------------------------------- layers


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def test_import_linter_contract_holds():
    """``lint-imports`` (the layers contract in ``pyproject.toml``) passes."""
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from importlinter.cli import lint_imports_command;"
            " sys.exit(lint_imports_command())",
            "--no-cache",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 kept, 0 broken" in out.stdout, out.stdout


def test_import_linter_contract_names_the_layers():
    """The contract lists every core module once (a new module must be placed)."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = cfg["contracts"]
    named = [m.strip() for layer in contract["layers"] for m in layer.split("|")]
    core = sorted(p.stem for p in CORE_MODULES if p.stem not in ("__init__", "__main__"))
    assert sorted(n for n in named if n != "app") == core
    assert named[0] == "app"


#: The function-local imports of the core the contract cannot express (the old import
#: paths kept by module-level ``__getattr__``), by module.
LOCAL_IMPORTS = {
    "params.py": {"igtrack_jax.validation"},
    "planner.py": {"igtrack_jax"},
    # an optional extra (igtrack_jax[es]), imported only when the evolution strategy runs
    "design.py": {"evosax.algorithms"},
}


@pytest.mark.parametrize("path", CORE_MODULES, ids=lambda p: p.name)
def test_core_module_imports(path):
    """A core module (a top-level module of the package, ``__main__`` aside) never
    imports ``igtrack_jax.app`` nor a plotting, progress or parsing library, and has no
    function-local import but those of :data:`LOCAL_IMPORTS`."""
    if path.name == "__main__.py":  # the console entry: the one bridge to the app
        return
    mods = _imported_modules(path)
    assert not [m for m in mods if m.startswith("igtrack_jax.app")], path.name
    assert not [m for m in mods if m.split(".")[0] in HEAVY], path.name
    tree = ast.parse(path.read_text())
    local = {
        n.module if isinstance(n, ast.ImportFrom) else a.name
        for f in ast.walk(tree)
        if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
        for n in ast.walk(f)
        if isinstance(n, (ast.Import, ast.ImportFrom))
        for a in n.names
    }
    assert local <= LOCAL_IMPORTS.get(path.name, set()), (path.name, local)


def test_import_igtrack_jax_loads_no_application_code():
    """In a fresh interpreter, ``import igtrack_jax`` (and its public names) leaves
    no matplotlib, tqdm, argparse, tomllib, scipy or ``igtrack_jax.app`` module loaded."""
    code = (
        "import sys, igtrack_jax as ig\n"
        "ig.run, ig.plan, ig.run_grid, ig.solve_problems, ig.group_params\n"
        f"heavy = {HEAVY!r}\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in heavy "
        "or m.startswith('igtrack_jax.app'))\n"
        "print(bad)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "[]", out.stdout


def test_public_api_names():
    """The names the README and the docs use exist at the top level."""
    for name in (
        "run",
        "run_grid",
        "RunOutput",
        "plan",
        "solve_problems",
        "PlanProblem",
        "Config",
        "PlannerConfig",
        "Params",
        "Scenario",
        "ValidationError",
        "group_params",
        "group_scenario",
        "GROUPS",
        "stack",
        "avg_tracking_error",
        "rmse_per_step",
        "register_objective",
        "get_objective",
        "register_filter",
        "get_filter",
        "__version__",
    ):
        assert hasattr(ig, name), name
    assert set(ig.__all__) <= set(dir(ig))


def test_registries_have_one_shape():
    """Objectives and filters: the same ``register``/``get`` verbs, the same errors."""
    assert type(ig.OBJECTIVES) is type(ig.FILTERS)
    with pytest.raises(ig.ValidationError) as e:
        ig.get_objective("nope")
    assert e.value.field == "objective"
    with pytest.raises(ig.ValidationError) as e:
        ig.get_filter("nope")
    assert e.value.field == "filter"
    with pytest.raises(ig.ValidationError, match="already registered"):
        ig.register_filter("cmkf", ig.get_filter("cmkf").predict, ig.get_filter("cmkf").update)


# --------------------------------------------------------------------------- domain rules

SMALL = ig.Config(trials=2, steps=3, max_horizon=2)


def _field_of(fn, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as info:
        fn(*args, **kwargs)
    assert isinstance(info.value, ig.ValidationError)
    assert str(info.value).startswith(info.value.field + ": ")
    return info.value.field


PARAM_CASES = [
    (dict(sigma_r=-1.0), "sigma_r"),
    (dict(sigma_phi=0.0), "sigma_phi"),
    (dict(altitude=-5.0), "altitude"),
    (dict(dt=0.0), "dt"),
    (dict(q_filter=-0.1), "q_filter"),
    (dict(q_truth=-1e-3), "q_truth"),
    (dict(bank_max=math.pi / 2), "bank_max"),
    (dict(accel_max=float("nan")), "accel_max"),
    (dict(v_min=40.0), "v_max"),
    (dict(eps=-1.0), "eps"),
]


@pytest.mark.parametrize("overrides,field", PARAM_CASES)
def test_params_rules_through_run(overrides, field):
    """``ig.run`` with a broken Params rule raises before compiling, naming the field."""
    params = ig.group_params("I", **overrides)
    assert _field_of(ig.run, ig.group_scenario("I"), params, SMALL) == field


@pytest.mark.parametrize("overrides,field", PARAM_CASES[:3])
def test_params_rules_through_plan(overrides, field):
    params = ig.group_params("I", **overrides)
    args = (jnp.array([0.0, 0.0, 15.0, 0.0]), jnp.eye(4), jnp.array([0.0, 50.0, 30.0, 0.0]))
    assert _field_of(ig.plan, *args, params) == field


def test_scenario_rules():
    sc = ig.group_scenario("I")
    p = ig.group_params("I")
    bad_P0 = sc._replace(P0=jnp.diag(jnp.array([1.0, 1.0, -1.0, 1.0])))
    assert _field_of(ig.run, bad_P0, p, SMALL) == "P0"
    asym = sc._replace(P0=jnp.eye(4).at[0, 1].set(0.5))
    assert _field_of(ig.run, asym, p, SMALL) == "P0"
    stopped = sc._replace(uav0=jnp.array([0.0, 50.0, 0.0, 0.0]))
    assert _field_of(ig.run, stopped, p, SMALL) == "uav0[2]"
    assert _field_of(ig.run, sc._replace(motion=jnp.asarray(0.5)), p, SMALL) == "motion"
    assert _field_of(ig.run, sc._replace(motion=jnp.asarray(99)), p, SMALL) == "motion"
    assert _field_of(ig.run, sc._replace(target0=jnp.full(4, jnp.inf)), p, SMALL) == "target0"


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(trials=0), "trials"),
        (dict(steps=-1), "steps"),
        (dict(max_horizon=0), "max_horizon"),
        (dict(max_horizon=51), "max_horizon"),
        (dict(trials=2.5), "trials"),
        (dict(planner="fast"), "planner"),
    ],
)
def test_config_rules(kwargs, field):
    assert _field_of(ig.Config, **kwargs) == field


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(iterations=-1), "planner.iterations"),
        (dict(learning_rate=0.0), "planner.learning_rate"),
        (dict(final_lr_fraction=2.0), "planner.final_lr_fraction"),
        (dict(polish=-1), "planner.polish"),
        (dict(newton_iterations=-2), "planner.newton_iterations"),
        (dict(dtype="float16"), "planner.dtype"),
        (dict(bank_starts=(0.0, 1.5)), "planner.bank_starts[1]"),
    ],
)
def test_planner_config_rules(kwargs, field):
    assert _field_of(ig.PlannerConfig, **kwargs) == field


def test_registered_names_and_horizon_rules():
    sc, p = ig.group_scenario("I"), ig.group_params("I")
    assert _field_of(ig.run, sc, p, SMALL.replace(objective="nope")) == "objective"
    assert _field_of(ig.run, sc, p, SMALL.replace(filter="nope")) == "filter"
    assert _field_of(ig.run, sc, p, SMALL, horizon=3) == "horizon"
    assert _field_of(ig.run, sc, p, SMALL, seed=-1) == "seed"
    grid = ig.stack([sc, sc])
    pg = ig.stack([p, p])
    assert _field_of(ig.run_grid, grid, pg, np.array([1, 2, 2]), SMALL) == "horizons"
    assert _field_of(ig.run_grid, grid, pg, np.array([1, 3]), SMALL) == "horizons"


def test_plan_input_rules():
    p = ig.group_params("I")
    mean, uav = jnp.array([0.0, 0.0, 15.0, 0.0]), jnp.array([0.0, 50.0, 30.0, 0.0])
    assert _field_of(ig.plan, mean, jnp.eye(4).at[3, 3].set(-1.0), uav, p) == "cov"
    assert _field_of(ig.plan, mean, jnp.eye(4), uav.at[2].set(-3.0), p) == "uav_state[2]"
    assert _field_of(ig.plan, mean.at[0].set(jnp.nan), jnp.eye(4), uav, p) == "mean"
    problem = ig.PlanProblem("ig", 3, np.array(uav), np.array(mean), -np.eye(4), p)
    assert _field_of(ig.solve_problems, [problem]) == "problems[0].target_cov"


# --------------------------------------------------------------------------- the same rules, CLI


def _cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize(
    "toml,field",
    [
        ("[params]\nsigma_r = -1\n", "params.sigma_r"),
        ("[params]\nbank_max = 1.6\n", "params.bank_max"),
        ("[params]\nv_min = 40\n", "params.v_min"),
        ("[params]\nq_filter = -1\n", "params.q_filter"),
        ("trials = 0\n", "trials"),
        ("horizon = 99\n", "horizon"),
        ("[planner]\nlearning_rate = -0.1\n", "planner.learning_rate"),
    ],
)
def test_domain_rules_through_cli(tmp_path, capsys, toml, field):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    out_dir = tmp_path / "out"
    rc, out, err = _cli(["run", "--config", cfg, "--out", out_dir], capsys)
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"igtrack: error: {field}: "), err
    assert not out_dir.exists()


# --------------------------------------------------------------------------- self-contained


def _python_blocks(markdown: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", markdown, flags=re.S)


@pytest.mark.slow
def test_readme_python_block_runs(capsys):
    """The README's Python example runs as written (it uses small sizes)."""
    blocks = _python_blocks((ROOT / "README.md").read_text())
    assert blocks, "the README has a python block"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out
    assert printed.strip()


@pytest.mark.slow
def test_example_problems_json_runs(capsys):
    """``igtrack plan examples/problems.json`` answers every problem of the example."""
    path = ROOT / "examples" / "problems.json"
    n = len(json.loads(path.read_text())["problems"])
    rc, out, err = _cli(["plan", path], capsys)
    assert rc == 0, err
    result = json.loads(out)
    assert len(result["results"]) == n
    for r, p in zip(result["results"], json.loads(path.read_text())["problems"]):
        assert r["objective"] == p["objective"] and len(r["actions"]) == p["horizon"]
        assert np.isfinite(r["value"]) and r["value"] > 0


def test_license_exists():
    assert "MIT" in (ROOT / "LICENSE").read_text()


def test_no_reference_outside_the_repository():
    """No tracked text file points at a contract or folder outside the repository."""
    files = subprocess.run(
        ["git", "ls-files"], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout.split()
    pattern = re.compile(r"\.\./shared|\bSPEC\b")
    hits = []
    for name in files:
        path = ROOT / name
        if path.suffix in (".png", ".npz", ".pdf") or not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        hits += [
            f"{name}:{i + 1}" for i, line in enumerate(text.splitlines()) if pattern.search(line)
        ]
    assert not hits, hits[:20]
