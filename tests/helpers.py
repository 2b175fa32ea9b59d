"""Helpers shared by the test modules (one copy each): the command line in this
process and in a subprocess, its one-line errors, finiteness of pytrees, random
decision problems and the planner's quality band.

Imported as ``from helpers import ...`` (pytest puts ``tests/`` on ``sys.path``).
"""

from __future__ import annotations

import math
import subprocess
import sys

import jax
import numpy as np

#: The smallest ``igtrack run`` worth running: 2 trials, 3 steps, horizon 2.
TINY_RUN = ["--trials", "2", "--steps", "3", "--horizon", "2"]


# --------------------------------------------------------------------------- the command line


def call(argv, capsys):
    """``igtrack ARGV`` in this process: ``(exit code, stdout, stderr)`` (paths and
    numbers in ``argv`` are turned into strings)."""
    from igtrack_jax.app import cli

    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def igtrack_command(*argv) -> list[str]:
    """The command line of ``python -m igtrack_jax ARGV`` with this interpreter."""
    return [sys.executable, "-m", "igtrack_jax", *map(str, argv)]


def run_igtrack(*argv, timeout: float = 600, **kwargs) -> subprocess.CompletedProcess:
    """``python -m igtrack_jax ARGV`` in a subprocess, text output captured
    (``kwargs`` go to :func:`subprocess.run`: ``input``, ``env``, ``cwd``, ``check``)."""
    return subprocess.run(
        igtrack_command(*argv), capture_output=True, text=True, timeout=timeout, **kwargs
    )


def one_error_line(err: str, field: str, *, at_start: bool = False) -> str:
    """The single ``igtrack: error: ...`` line of ``err``, which names ``field``
    (right after the prefix when ``at_start``)."""
    lines = err.splitlines()
    assert len(lines) == 1, err
    if at_start:
        assert lines[0].startswith(f"igtrack: error: {field}"), (field, err)
    else:
        assert lines[0].startswith("igtrack: error: "), err
        assert field in lines[0], (field, err)
    return lines[0]


# --------------------------------------------------------------------------- numbers


def finite(*trees) -> bool:
    """Every leaf of every argument (arrays, scalars or pytrees of them) is finite."""
    return all(
        bool(np.all(np.isfinite(np.asarray(x)))) for tree in trees for x in jax.tree.leaves(tree)
    )


def random_problems(
    rng: np.random.Generator,
    n: int,
    horizon: int,
    *,
    h_max: int,
    d_min: float = 50.0,
    d_max: float = 3000.0,
    symmetric: bool = False,
):
    """``n`` random decision problems ``(actions (h_max, 2), mean, cov, uav, horizon)``:
    the UAV anywhere in ``[-500, 500]^2`` m at 25-35 m/s, the target at ``d_min`` to
    ``d_max`` (log-uniform) in a uniform direction with a ``N(0, 15)`` velocity, a
    random SPD covariance (eigenvalues 1 to 200; symmetrised exactly when
    ``symmetric``), the actions uniform in the paper's box (5 m/s^2, pi/4)."""
    out = []
    for _ in range(n):
        uav = np.array(
            [*rng.uniform(-500, 500, 2), rng.uniform(25, 35), rng.uniform(-math.pi, math.pi)]
        )
        dist = math.exp(rng.uniform(math.log(d_min), math.log(d_max)))
        ang = rng.uniform(-math.pi, math.pi)
        mean = np.concatenate(
            [uav[:2] + dist * np.array([math.cos(ang), math.sin(ang)]), rng.normal(0, 15, 2)]
        )
        Qm, _ = np.linalg.qr(rng.normal(size=(4, 4)))
        cov = Qm @ np.diag(np.exp(rng.uniform(0, math.log(200), 4))) @ Qm.T
        if symmetric:
            cov = 0.5 * (cov + cov.T)
        actions = np.stack(
            [rng.uniform(-5, 5, h_max), rng.uniform(-math.pi / 4, math.pi / 4, h_max)], 1
        )
        out.append((actions, mean, cov, uav, horizon))
    return out


def within(objective: str, value: float, reference: float, tol: float = 0.01) -> bool:
    """``value`` is within ``tol`` of ``reference`` or better, in the objective's
    registered sense: ``>= (1 - tol) reference`` maximised, ``<= (1 + tol) reference``
    minimised."""
    from igtrack_jax.objectives import get_objective

    if get_objective(objective).maximize:
        return value >= (1 - tol) * reference
    return value <= (1 + tol) * reference
