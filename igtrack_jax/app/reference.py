"""A NumPy/SciPy reference planner: the same decision, solved the way a user would without JAX.

The paper solves each decision with MATLAB's ``fmincon`` (SQP). This module is the
equivalent baseline in the Python ecosystem: the objectives written
again, independently, in vectorised NumPy (:func:`ig_value`, :func:`kf_value`), and
:func:`solve`, a multi-start ``scipy.optimize.minimize(method="SLSQP")`` on the
action box. It serves two purposes:

* an independent oracle for :mod:`igtrack_jax.objectives` and for the quality of
  :mod:`igtrack_jax.planner` (the tests compare both against it);
* the baseline of the performance benchmark (:func:`solve_many`, :func:`sample_problems`).

Well-scaled form. SLSQP minimises ``f(x) = -log J`` (``ig``, maximised) or ``log J``
(``kf``, minimised) over the normalised actions ``x = u / (accel_max, bank_max)`` in
``[-1, 1]^(2H)``. The log is a monotone transform (same optimum); it matters for
``ig``, whose value falls like ``r^-4`` to ``r^-6`` with distance and would otherwise
sit below SLSQP's absolute tolerances.

Gradients: central finite differences, ``df/dx_j ~ (f(x + h e_j) - f(x - h e_j)) / 2h``
with ``h = 1e-6`` in normalised units, all ``4H`` perturbed sequences evaluated in one
vectorised NumPy call (truncation error ``O(h^2)``, rounding ``O(1e-16 |f| / h)``, both
far below SLSQP's tolerance). Directional kinks (the speed clip of eq. 1) are handled
as SLSQP handles them: it is a local method, which is why several starts are used.

SciPy is an optional dependency (extras ``test`` / ``reference``); it is imported
inside the functions that need it, so ``import igtrack_jax.app.reference`` works without it.
Nothing here calls JAX numerics: :class:`~igtrack_jax.params.Params` leaves are
converted with ``float()`` and everything else is NumPy.
"""

from __future__ import annotations

import time
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from igtrack_jax.objectives import get_objective

#: Constant bank fractions of the fixed starts (zero acceleration): straight,
#: hard left, hard right, half left, half right.
BANK_STARTS = (0.0, 1.0, -1.0, 0.5, -0.5)

#: Central finite-difference step on the normalised actions (dimensionless).
FD_STEP = 1e-6

#: Geometries drawn by :func:`sample_problems`: ground distance UAV-target [m].
GEOMETRIES = {"near": (30.0, 300.0), "far": (1000.0, 3000.0), "overhead": (0.0, 10.0)}

GROUP_NAMES = ("I", "II", "III", "IV")

_PARAM_NAMES = (
    "dt",
    "altitude",
    "g",
    "sigma_r",
    "sigma_phi",
    "v_min",
    "v_max",
    "accel_max",
    "bank_max",
    "q_filter",
    "q_truth",
    "eps",
)


class ReferenceResult(NamedTuple):
    """One reference decision.

    Attributes:
      actions: best actions ``(H, 2)``, rows ``(a [m/s^2], phi [rad])``.
      value: value ``J`` of ``actions`` (positive; maximised for ``ig``,
        minimised for ``kf``).
      start_values: ``(S,)`` values ``J`` of the starts before optimisation.
      best_start: index of the start the best result came from (order of
        :func:`reference_starts`).
      nfev: objective evaluations, counting each sequence of a vectorised call.
      time_s: wall time of this solve [s].
    """

    actions: np.ndarray
    value: float
    start_values: np.ndarray
    best_start: int
    nfev: int
    time_s: float


class ManyResult(NamedTuple):
    """Many reference decisions (:func:`solve_many`).

    Attributes:
      results: one :class:`ReferenceResult` per problem.
      values: ``(n,)`` their values ``J``.
      time_s: total wall time [s]; ``time_s / n`` is the time per decision.
    """

    results: list
    values: np.ndarray
    time_s: float


# --------------------------------------------------------------------------- params


def numpy_params(params) -> dict:
    """Plain-float parameters from :class:`~igtrack_jax.params.Params` or a mapping.

    Missing names (a mapping may give only some) take the :class:`Params` defaults.
    """
    if hasattr(params, "_asdict"):
        values = params._asdict()
    elif isinstance(params, Mapping):
        from igtrack_jax.params import Params  # defaults for missing fields

        values = {**Params()._asdict(), **params}
    else:
        raise TypeError(f"params: expected Params or a mapping, got {type(params).__name__}")
    return {k: float(values[k]) for k in _PARAM_NAMES}


# ------------------------------------------------------------------- model (NumPy)


def uav_path(actions: np.ndarray, uav: np.ndarray, p: dict) -> np.ndarray:
    """UAV states ``s_1 .. s_H`` of eq. (1) for a batch of action sequences.

    Args:
      actions: ``(..., H, 2)`` actions ``(a, phi)``.
      uav: initial state ``(x, y, v, theta)``, shape (4,).
      p: plain-float parameters (:func:`numpy_params`).
    Returns:
      ``(..., H, 4)``; ``s_i`` uses the speed and heading of ``s_{i-1}``.
    """
    actions = np.asarray(actions, dtype=float)
    batch = actions.shape[:-2]
    T = p["dt"]
    x = np.full(batch, float(uav[0]))
    y = np.full(batch, float(uav[1]))
    v = np.full(batch, float(uav[2]))
    th = np.full(batch, float(uav[3]))
    out = []
    for i in range(actions.shape[-2]):
        a, phi = actions[..., i, 0], actions[..., i, 1]
        x, y, v, th = (
            x + v * T * np.cos(th),
            y + v * T * np.sin(th),
            np.clip(v + a * T, p["v_min"], p["v_max"]),
            th + p["g"] * T * np.tan(phi) / v,
        )
        out.append(np.stack([x, y, v, th], axis=-1))
    return np.stack(out, axis=-2)


def offsets(actions: np.ndarray, mean: np.ndarray, uav: np.ndarray, p: dict) -> np.ndarray:
    """Ground offsets ``d_i = (A^i mu)[:2] - s_u_i[:2]``, ``i = 1..H``, shape ``(..., H, 2)`` [m].

    ``A^i mu`` in closed form: position ``mu[:2] + i T mu[2:]`` (constant velocity).
    """
    mean = np.asarray(mean, dtype=float)
    H = np.shape(actions)[-2]
    i = np.arange(1, H + 1, dtype=float)[:, None]
    target = mean[:2] + i * p["dt"] * mean[2:]  # (H, 2)
    return target - uav_path(actions, uav, p)[..., :2]


def fisher(d: np.ndarray, p: dict) -> np.ndarray:
    """Regularised Fisher information ``F(d)`` (docs/theory.md, eq. 26), ``(..., 2, 2)``.

    ``F = (1/(r^6 sigma_r^2) + 8/r^4) d d^T + w w^T / sigma_phi^2``,
    ``w = (-d_y, d_x) / (|d|^2 + eps^2)``, ``r^2 = |d|^2 + h^2``.
    """
    n2 = np.sum(d * d, axis=-1)
    r2 = n2 + p["altitude"] ** 2
    alpha = 1.0 / (r2**3 * p["sigma_r"] ** 2) + 8.0 / r2**2
    w = np.stack([-d[..., 1], d[..., 0]], axis=-1) / (n2 + p["eps"] ** 2)[..., None]
    dd = d[..., :, None] * d[..., None, :]
    ww = w[..., :, None] * w[..., None, :]
    return alpha[..., None, None] * dd + ww / p["sigma_phi"] ** 2


def ig_value(actions, mean, cov, uav, p: dict) -> np.ndarray:
    """IG value ``J = sum_{i=1..H} det(G_i)``, ``G_i = sum_{j<=i} F(d_j)`` (eqs. 25-28).

    Args:
      actions: ``(..., H, 2)``; the horizon is ``H``. ``cov`` is unused (geometry only).
    Returns:
      ``(...)`` [1/m^4].
    """
    del cov
    F = fisher(offsets(actions, mean, uav, p), p)
    G = np.cumsum(F, axis=-3)
    return np.sum(np.linalg.det(G), axis=-1)


def measurement_cov(d: np.ndarray, p: dict) -> np.ndarray:
    """``R(d) = J C J^T`` at the noise-free measurement of offset ``d`` (docs/theory.md).

    ``r = sqrt(|d|^2 + h^2)``, ``b = atan2(d_y, d_x)``, ``rho = sqrt(max(r^2 - h^2, eps^2))``,
    ``C = diag(r^4 sigma_r^2, sigma_phi^2)``,
    ``J = [[(r/rho) cos b, -rho sin b], [(r/rho) sin b, rho cos b]]``; shape ``(..., 2, 2)`` [m^2].
    """
    r = np.sqrt(np.sum(d * d, axis=-1) + p["altitude"] ** 2)
    b = np.arctan2(d[..., 1], d[..., 0])
    rho = np.sqrt(np.maximum(r**2 - p["altitude"] ** 2, p["eps"] ** 2))
    c, s = np.cos(b), np.sin(b)
    Jc = np.stack([np.stack([r / rho * c, -rho * s], -1), np.stack([r / rho * s, rho * c], -1)], -2)
    C = np.zeros(d.shape[:-1] + (2, 2))
    C[..., 0, 0] = r**4 * p["sigma_r"] ** 2
    C[..., 1, 1] = p["sigma_phi"] ** 2
    return Jc @ C @ np.swapaxes(Jc, -1, -2)


def _cv_matrices(p: dict) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (eq. 3) and ``Q(q_filter)`` (eq. 2), both (4, 4)."""
    T, q = p["dt"], p["q_filter"]
    I2 = np.eye(2)
    A = np.block([[I2, T * I2], [np.zeros((2, 2)), I2]])
    Q = q * np.block([[T**3 / 3 * I2, T**2 / 2 * I2], [T**2 / 2 * I2, T * I2]])
    return A, Q


def kf_value(actions, mean, cov, uav, p: dict) -> np.ndarray:
    """KF value ``J = sum_{i=1..H} tr(P_i)`` (eq. 19), information form as written:

    ``P_i = ((A P_{i-1} A^T + Q)^{-1} + H^T R(d_i)^{-1} H)^{-1}``, ``P_0 = cov``.

    Args:
      actions: ``(..., H, 2)``; cov: (4, 4).
    Returns:
      ``(...)`` [m^2 + m^2/s^2 summed, as in the paper's full trace].
    """
    d = offsets(actions, mean, uav, p)
    A, Q = _cv_matrices(p)
    Rinv = np.linalg.inv(measurement_cov(d, p))  # (..., H, 2, 2)
    P = np.broadcast_to(np.asarray(cov, dtype=float), d.shape[:-2] + (4, 4))
    total = np.zeros(d.shape[:-2])
    for i in range(d.shape[-2]):
        info = np.linalg.inv(A @ P @ A.T + Q)
        info[..., :2, :2] += Rinv[..., i, :, :]  # H^T R^-1 H with H = [I 0]
        P = np.linalg.inv(info)
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        total = total + np.trace(P, axis1=-2, axis2=-1)
    return total


VALUE_FNS = {"ig": ig_value, "kf": kf_value}


def value(objective: str, actions, mean, cov, uav, params) -> np.ndarray:
    """value ``J`` of ``actions (..., H, 2)`` for ``objective`` (``"ig"`` | ``"kf"``)."""
    return _value_fn(objective)(
        np.asarray(actions, dtype=float),
        np.asarray(mean, dtype=float),
        np.asarray(cov, dtype=float),
        np.asarray(uav, dtype=float),
        numpy_params(params),
    )


def _value_fn(objective: str):
    try:
        return VALUE_FNS[objective]
    except KeyError:
        raise ValueError(
            f"objective: unknown objective {objective!r}; expected one of {sorted(VALUE_FNS)}"
        ) from None


# ------------------------------------------------------------------------- solver


def reference_starts(
    horizon: int, *, n_random: int = 4, seed: int = 0, warm: np.ndarray | None = None
) -> np.ndarray:
    """Normalised starting sequences ``(S, H, 2)`` in ``[-1, 1]``.

    Order: the warm start (clipped; if given, already normalised), the constant
    bank fractions :data:`BANK_STARTS` at zero acceleration (zero sequence, hard
    left, hard right, half left, half right), then ``n_random`` uniform random
    sequences from ``numpy.random.default_rng(seed)``.
    """
    fixed = [np.tile([0.0, b], (horizon, 1)) for b in BANK_STARTS]
    rng = np.random.default_rng(seed)
    rand = list(rng.uniform(-1.0, 1.0, size=(n_random, horizon, 2)))
    first = [] if warm is None else [np.clip(np.asarray(warm, dtype=float), -1.0, 1.0)]
    return np.stack(first + fixed + rand)


def solve(
    mean,
    cov,
    uav,
    objective: str,
    horizon: int,
    params,
    *,
    warm: np.ndarray | None = None,
    n_random: int = 4,
    seed: int = 0,
    maxiter: int = 200,
    ftol: float = 1e-10,
    single_start: bool = False,
    one_at_a_time: bool = False,
) -> ReferenceResult:
    """Best action sequence by multi-start SLSQP on the action box (the fmincon analogue).

    Args:
      mean: target mean ``(x, y, vx, vy)`` (4,); cov: (4, 4); uav: ``(x, y, v, theta)`` (4,).
        Plain NumPy arrays (JAX arrays are converted).
      objective: ``"ig"`` (maximised) or ``"kf"`` (minimised).
      horizon: number of actions ``H >= 1`` (an ``int``).
      params: :class:`~igtrack_jax.params.Params` or a mapping of its fields.
      warm: optional warm start ``(H, 2)`` in physical units (clipped into the box).
      n_random: seeded uniform random starts added to the fixed ones.
      seed: seed of the random starts.
      maxiter, ftol: SLSQP settings (``ftol`` is absolute on ``log J``).
      single_start: solve from the first start only (the warm start if given,
        else the zero sequence), as a single-start sequential solver would.
      one_at_a_time: evaluate the objective on one action sequence per call
        (the finite-difference gradient's ``2 * 2H`` points in a Python loop),
        as a sequential implementation would; the default evaluates them in
        one vectorised NumPy call. Same values either way.

    Returns:
      :class:`ReferenceResult` of the best start (the first one on ties). A
      start's SLSQP result replaces the start only if it is strictly better, so
      the answer is never worse than any start, and a constant objective
      (``H = 1``) returns the first start: the warm start if given.
    """
    from scipy.optimize import minimize  # optional dependency

    t0 = time.perf_counter()
    horizon = int(horizon)
    if horizon < 1:
        raise ValueError(f"horizon: must be >= 1, got {horizon}")
    fn = _value_fn(objective)
    sign = -1.0 if get_objective(objective).maximize else 1.0  # the registry's sense
    p = numpy_params(params)
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    uav = np.asarray(uav, dtype=float)
    scale = np.array([p["accel_max"], p["bank_max"]])
    tiny = np.finfo(float).tiny
    n_dim = 2 * horizon
    nfev = 0

    def J_of(x_flat: np.ndarray) -> np.ndarray:
        nonlocal nfev
        x = np.reshape(x_flat, x_flat.shape[:-1] + (horizon, 2))
        nfev += int(np.prod(x.shape[:-2], dtype=int))
        return fn(x * scale, mean, cov, uav, p)

    def loss(J):
        return sign * np.log(np.maximum(J, tiny))

    def fun_and_grad(x_flat):
        # x, then x +/- h e_j for every coordinate j (one vectorised call, or a loop)
        E = FD_STEP * np.eye(n_dim)
        X = np.concatenate([x_flat[None], x_flat + E, x_flat - E])
        L = loss(np.array([J_of(x[None])[0] for x in X]) if one_at_a_time else J_of(X))
        grad = (L[1 : n_dim + 1] - L[n_dim + 1 :]) / (2.0 * FD_STEP)
        return float(L[0]), grad

    warm_n = None if warm is None else np.asarray(warm, dtype=float) / scale
    x0s = reference_starts(horizon, n_random=n_random, seed=seed, warm=warm_n)
    if single_start:
        x0s = x0s[:1]
    J0 = J_of(x0s.reshape(len(x0s), n_dim))
    bounds = [(-1.0, 1.0)] * n_dim

    best_x, best_J, best_k = None, None, 0
    for k, (x0, j0) in enumerate(zip(x0s.reshape(len(x0s), n_dim), J0)):
        res = minimize(
            fun_and_grad,
            x0,
            jac=True,
            method="SLSQP",
            bounds=bounds,
            options={"maxiter": maxiter, "ftol": ftol},
        )
        x = np.clip(res.x, -1.0, 1.0)  # SLSQP may step a rounding error outside
        j = float(J_of(x[None])[0])
        if not sign * j < sign * j0:  # keep the start unless SLSQP improved on it (or NaN)
            x, j = x0, float(j0)
        if best_J is None or sign * j < sign * best_J:
            best_x, best_J, best_k = x, j, k
    actions = best_x.reshape(horizon, 2) * scale
    return ReferenceResult(actions, best_J, np.asarray(J0), best_k, nfev, time.perf_counter() - t0)


def problem_params(problem: Mapping):
    """Params of a problem dict: ``problem["params"]`` if given, else its group's."""
    if "params" in problem and problem["params"] is not None:
        return problem["params"]
    from igtrack_jax.scenarios import group_params

    return group_params(problem.get("group", "I"))


def solve_many(problems: Sequence[Mapping], objective: str, **solve_kwargs) -> ManyResult:
    """Solve many problems one after the other (a plain loop) and time it.

    Args:
      problems: dicts with ``mean``, ``cov``, ``uav``, ``horizon`` and ``group`` or
        ``params`` (as from :func:`sample_problems`).
      objective: ``"ig"`` or ``"kf"``.
      solve_kwargs: passed to :func:`solve`.
    Returns:
      :class:`ManyResult`; ``time_s`` covers the solves only (parameter lookup is
      done before the clock starts).
    """
    plist = [numpy_params(problem_params(pr)) for pr in problems]
    t0 = time.perf_counter()
    results = [
        solve(pr["mean"], pr["cov"], pr["uav"], objective, pr["horizon"], p, **solve_kwargs)
        for pr, p in zip(problems, plist)
    ]
    elapsed = time.perf_counter() - t0
    return ManyResult(results, np.array([r.value for r in results]), elapsed)


# ------------------------------------------------------------------------ problems


def _random_cov(rng: np.random.Generator) -> np.ndarray:
    """A realistic random belief covariance (4, 4): position std 2-15 m, velocity
    std 0.5-5 m/s, random correlations (a normalised ``B B^T``, ``B = I + 0.4 N``)."""
    B = np.eye(4) + 0.4 * rng.standard_normal((4, 4))
    S = B @ B.T
    d = np.sqrt(np.diag(S))
    C = S / np.outer(d, d)
    std = np.concatenate([rng.uniform(2.0, 15.0, 2), rng.uniform(0.5, 5.0, 2)])
    P = C * np.outer(std, std)
    return 0.5 * (P + P.T)


def sample_problems(
    seed: int,
    n: int,
    *,
    horizon: int | Sequence[int] = 6,
    geometries: Sequence[str] = ("near", "far", "overhead"),
    groups: Sequence[str] = GROUP_NAMES,
) -> list[dict]:
    """Random decision problems for tests and benchmarks.

    Groups and geometries are cycled (problem ``i`` has group ``groups[i % G]`` and
    geometry ``geometries[(i // G) % len(geometries)]``) so that every combination
    appears about equally often; everything else is drawn from
    ``numpy.random.default_rng(seed)``:

    * target mean: position uniform in ``[-500, 500]^2`` m, velocity of uniform
      direction and speed ``U(0, 25)`` m/s;
    * belief covariance: :func:`_random_cov`;
    * UAV: ground distance to the target from :data:`GEOMETRIES` (near 30-300 m,
      far 1-3 km, overhead 0-10 m), uniform bearing, speed ``U(25, 35)`` m/s,
      heading ``U(-pi, pi)``;
    * horizon: ``horizon`` if an int, else drawn uniformly from the sequence.

    Returns:
      ``n`` dicts ``{group, geometry, mean (4,), cov (4, 4), uav (4,), horizon}``.
    """
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        group = groups[i % len(groups)]
        geometry = geometries[(i // len(groups)) % len(geometries)]
        lo, hi = GEOMETRIES[geometry]
        pos = rng.uniform(-500.0, 500.0, 2)
        ang, spd = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, 25.0)
        mean = np.concatenate([pos, spd * np.array([np.cos(ang), np.sin(ang)])])
        cov = _random_cov(rng)
        dist, bearing = rng.uniform(lo, hi), rng.uniform(-np.pi, np.pi)
        uav_pos = pos - dist * np.array([np.cos(bearing), np.sin(bearing)])
        uav = np.array(
            [uav_pos[0], uav_pos[1], rng.uniform(25.0, 35.0), rng.uniform(-np.pi, np.pi)]
        )
        h = int(horizon) if np.ndim(horizon) == 0 else int(rng.choice(np.asarray(horizon)))
        out.append(dict(group=group, geometry=geometry, mean=mean, cov=cov, uav=uav, horizon=h))
    return out


# ------------------------------------------------------- further objectives (NumPy)
#
# Oracles of the research objectives registered after ``ig`` and ``kf`` in
# :mod:`igtrack_jax.objectives`, written from their formulas as stated there (the
# direct forms, not the JAX code's rearrangements), vectorised over leading axes.


def ig_logdet_value(actions, mean, cov, uav, p: dict) -> np.ndarray:
    """``J = sum_{i=1..H} log det(I + P G_i)``, ``P = cov[:2, :2]``, ``G_i = sum_{j<=i} F(d_j)``.

    Equal to ``sum_i log det(P^-1 + G_i) - H log det P^-1``; here via ``slogdet``
    of the 2x2 matrix ``I + P G_i``. Returns ``(...)``.
    """
    F = fisher(offsets(actions, mean, uav, p), p)
    G = np.cumsum(F, axis=-3)
    P = np.asarray(cov, dtype=float)[:2, :2]
    _, logdet = np.linalg.slogdet(np.eye(2) + P @ G)
    return np.sum(logdet, axis=-1)


def pcrlb_value(actions, mean, cov, uav, p: dict) -> np.ndarray:
    """PCRLB ``J = sum_{i=1..H} tr([J_i^-1]_pos)`` in the information form as written:

    ``J_i = (A J_{i-1}^-1 A^T + Q)^-1 + H^T F(d_i) H``, ``J_0 = cov^-1`` (explicit inverses).
    """
    d = offsets(actions, mean, uav, p)
    F = fisher(d, p)  # (..., H, 2, 2)
    A, Q = _cv_matrices(p)
    info = np.broadcast_to(np.linalg.inv(np.asarray(cov, dtype=float)), d.shape[:-2] + (4, 4))
    total = np.zeros(d.shape[:-2])
    for i in range(d.shape[-2]):
        info = np.array(np.linalg.inv(A @ np.linalg.inv(info) @ A.T + Q))
        info[..., :2, :2] += F[..., i, :, :]
        P = np.linalg.inv(info)
        total = total + P[..., 0, 0] + P[..., 1, 1]
    return total


def ig4_value(actions, mean, cov, uav, p: dict) -> np.ndarray:
    """``J = sum_{i=1..H} det(G4_i)``, ``G4_i = sum_{j<=i} (H A^j)^T F(d_j) (H A^j)``,
    ``H A^j = [I, jT I]``, with generic 4x4 ``det`` (the ``i = 1`` term is 0 up to
    rounding: ``G4_1`` has rank 2)."""
    del cov
    F = fisher(offsets(actions, mean, uav, p), p)
    H = F.shape[-3]
    G4 = np.zeros(F.shape[:-3] + (4, 4))
    total = np.zeros(F.shape[:-3])
    for i in range(H):
        HA = np.hstack([np.eye(2), (i + 1) * p["dt"] * np.eye(2)])  # (2, 4)
        G4 = G4 + HA.T @ F[..., i, :, :] @ HA
        total = total + np.linalg.det(G4)
    return total


VALUE_FNS.update({"ig-logdet": ig_logdet_value, "pcrlb": pcrlb_value, "ig-4x4": ig4_value})
