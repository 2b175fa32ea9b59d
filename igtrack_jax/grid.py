"""Grid sweeps: the Cartesian product of Params fields, scenario knobs, groups and
horizons, x the trials, in bounded-memory chunks sharded over devices and processes.

One call, :func:`sweep_grid` (or :func:`make_grid` then :func:`run_sweep`), runs

    objectives x filters x groups x field_1 values x ... x field_m values x horizons

grid points, each with the same ``trials`` trial keys (common random numbers), and
returns a labelled :class:`SweepResult`: the coordinates of every point, per-point
metrics and arrays with a leading grid axis.

**What is swept, what broadcasts.** A grid field is either a numeric
:class:`~igtrack_jax.params.Params` field (``sigma_r``, ``altitude``, ...; it overrides
the group's value) or a scenario knob of :data:`~igtrack_jax.scenarios.SCENARIO_KNOBS`
(``p0_pos``, ``p0_vel``, ``p0_scale``, ``uav_heading``, ``uav_speed``,
``target_speed``, ``circle_direction``). The points are stacked on the host; a leaf of
``Scenario``/``Params`` that differs between points gets the grid axis, every other
leaf is passed once, unbatched, and ``vmap``'s ``in_axes`` pytrees (``0`` for the swept
leaves, ``None`` for the rest) broadcast it. The horizon is batched only when several
are swept (with ``Config.max_horizon = max(horizons)`` and a traced, masked horizon;
docs/architecture.md).

**Objectives and filters: separate compiled calls.** ``Config`` is static, and an
objective or a filter is *code*, not data: ``ig`` and ``kf`` build different graphs
(and different Newton polish lengths, also static). Each (objective, filter) pair is
therefore one compiled, vmapped program over all its grid points. The alternative,
``lax.switch`` on a traced objective index, would put every objective in one program,
but under ``vmap`` a batched switch index lowers to a ``select`` that *evaluates every
branch* for every point: the cost of all objectives at each point, plus the larger of
their static sizes, for no gain in compile time (both branches are compiled anyway).
Separate calls cost one compilation each and nothing at run time.

**Chunks (bounded memory).** The (point, trial) pairs run in chunks of at most
``chunk_size`` pairs (default :func:`default_chunk_size`: per-step arrays of a chunk
under :data:`CHUNK_BYTES`), balanced so that every chunk has the same shape and one
compiled executable serves them all. A chunk's trial keys are slices of
``trial_keys(seed, trials)``, so results do not depend on the chunk size (to
rounding: docs/architecture.md explains why different batch shapes agree to about
1e-13 m and a chaotic closed loop can amplify that). Each chunk is reduced on the
device to per-trial summaries (time-averaged error, final error, mean position NEES)
and per-step sums (squared error, NEES); with ``metrics_only=True`` only these leave
the device, so host memory grows with ``trials`` (a few floats each), not with
``trials x steps``.

**Devices and processes.** The trial axis of every chunk is sharded over a
:mod:`igtrack_jax.parallel` mesh: the local devices, or, after
:func:`igtrack_jax.parallel.initialize`, every process's devices. A chunk's trial
count is padded to a multiple of the device count with repeats of key 0 whose
results are dropped (masked out of the sums).

**Non-finite numbers are loud.** Every chunk also returns, per trial, the first step
at which any field of the closed loop (state, belief, action, measurement, error,
plan value) held a NaN or an infinity, and which fields did (a bit mask computed on
the device, so a metrics-only chunk needs no trajectory for it). The host checks it
as soon as the chunk finishes and raises :class:`~igtrack_jax.finite.NonFiniteError`
naming the grid point, the trial and the step; nothing non-finite is returned.

**Saved chunks (resume).** ``store`` (a :class:`ChunkStore`: ``load(tag)`` and
``save(tag, arrays)``) receives every finished chunk's host arrays under a tag naming
its objective, filter, point range and trial range, and is asked for each chunk before
it is computed; a chunk it returns is not computed again. The results are the same
arrays either way (the saved ones are the computed ones, reduced in the same order).
The store is the caller's: the command line keeps one on disk
(:mod:`igtrack_jax.app.checkpoint`).

**Some chunks elsewhere (shards, task schedulers).** :func:`chunk_tags` lists a
sweep's chunks in the order :func:`run_sweep` runs them; it depends on the sizes and
the chunk size only (not on devices, processes or timing), so a chunk's index in it
names the chunk on every machine. :func:`run_chunks` computes the chunks a
``select(tag)`` predicate accepts into a store and assembles nothing; each is computed
by the same code, program and inputs as in :func:`run_sweep`, so a later
:func:`run_sweep` with that store loads them and returns the arrays of one process,
bit for bit (this is the one hook the application's shards and Dask executor use).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax import engine, parallel
from igtrack_jax.errors import check_distinct, check_horizon_within
from igtrack_jax.finite import NonFinite, NonFiniteError
from igtrack_jax.kalman import FILTERS
from igtrack_jax.objectives import OBJECTIVES
from igtrack_jax.metrics import CONFIDENCE, mean_confidence_interval, position_nees
from igtrack_jax.params import (
    PAPER_HORIZON,
    PAPER_SEED,
    PAPER_STEPS,
    PAPER_TRIALS,
    PARAM_FIELDS,
    Config,
    Params,
    PlannerConfig,
    Scenario,
    ValidationError,
    _show,
    check_horizon,
    check_int,
    check_number,
    check_seed,
    validate_config,
    validate_params,
    validate_scenario,
)
from igtrack_jax.scenarios import (
    GROUPS,
    SCENARIO_KNOBS,
    apply_knobs,
    group_params,
    group_scenario,
    stack,
    with_motion,
)
from igtrack_jax.motions import MOTIONS
from igtrack_jax.simulate import Trajectory, simulate_batch, simulate_trial, trial_keys
from igtrack_jax.trajectory import floats_per_step

__all__ = [
    "CHUNK_BYTES",
    "GRID_FIELDS",
    "Grid",
    "SweepResult",
    "ChunkedRun",
    "TrialSummaries",
    "ChunkStore",
    "make_grid",
    "run_sweep",
    "sweep_grid",
    "chunk_tags",
    "run_chunks",
    "ChunksRun",
    "run_chunked",
    "default_chunk_size",
]

#: Names a grid may sweep: the Params fields, then the scenario knobs.
GRID_FIELDS = tuple(PARAM_FIELDS) + tuple(SCENARIO_KNOBS)

#: Target size of a chunk's per-step arrays [bytes] (the default chunk size).
CHUNK_BYTES = 256 * 2**20

#: Float64 numbers per trial and step in a Trajectory (the step record's declaration).
_FLOATS_PER_STEP = floats_per_step()


#: Most (point, trial) pairs of a default metrics-only chunk: beyond this the
#: planner's per-trial working set, not the per-step arrays, sets the memory.
METRICS_CHUNK_MAX = 2048


def default_chunk_size(steps: int, metrics_only: bool = False, itemsize: int = 8) -> int:
    """(Point, trial) pairs per chunk.

    Full mode: the chunk's per-step arrays (34 numbers per trial and step) stay under
    :data:`CHUNK_BYTES` (9,868 pairs at 100 steps in float64). Metrics-only mode
    stacks 2 numbers per trial and step, so the planner's working set per trial
    dominates: the same bound with 2 numbers, at most :data:`METRICS_CHUNK_MAX`.
    """
    if metrics_only:
        return max(1, min(METRICS_CHUNK_MAX, CHUNK_BYTES // (int(steps) * 2 * itemsize)))
    return max(1, CHUNK_BYTES // (int(steps) * _FLOATS_PER_STEP * itemsize))


# --------------------------------------------------------------------------- the grid


class Grid(NamedTuple):
    """A validated grid of points (without objectives, filters and trials).

    Attributes:
      names: coordinate names in order: ``"group"``, the swept fields as given,
        ``"horizon"``.
      coords: one ``{name: value}`` per point (group a string, horizon an int,
        fields floats), in :func:`itertools.product` order (the last name fastest).
      swept: the swept Params fields and knobs, as given.
      scenarios: the points' :class:`Scenario`, NumPy leaves with leading axis P.
      params: the points' :class:`Params`, leading axis P.
      horizons: (P,) integer horizons.
    """

    names: tuple
    coords: tuple
    swept: tuple
    scenarios: Scenario
    params: Params
    horizons: np.ndarray

    @property
    def size(self) -> int:
        return len(self.coords)


def _pairs(fields) -> list[tuple[str, list]]:
    if fields is None:
        return []
    if isinstance(fields, Mapping):
        return [(k, v) for k, v in fields.items()]
    if isinstance(fields, (str, bytes)) or not isinstance(fields, Iterable):
        raise ValidationError("grid", f"must map field names to value lists, got {_show(fields)}")
    out = []
    for item in fields:
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise ValidationError(
                "grid", f"each entry must be a (name, values) pair, got {_show(item)}"
            )
        out.append((item[0], item[1]))
    return out


def _check_values(name: str, values) -> list[float]:
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        values = [values]
    vals = check_distinct(values, name, lambda v: check_number(v, name))
    knob = SCENARIO_KNOBS.get(name)
    if knob is not None:
        arr = np.asarray(vals)
        bad = ~np.asarray(knob.valid(arr), dtype=bool)
        if np.any(bad):
            raise ValidationError(name, f"must be {knob.rule}, got {float(arr[bad][0]):g}")
    return vals


def _check_list(values, field: str, check) -> list:
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        values = [values]
    return check_distinct(values, field, check)


def _check_motion(m) -> str:
    if m not in MOTIONS:
        raise ValidationError(
            "motions", f"unknown motion {m!r}; expected names from {MOTIONS.names()}"
        )
    return m


def _check_group(g) -> str:
    if g not in GROUPS:
        raise ValidationError(
            "groups", f"unknown group {g!r}; expected names from {sorted(GROUPS)}"
        )
    return g


_SCENARIO_FIELD_KNOBS = {
    "P0": ("p0_scale", "p0_pos", "p0_vel"),
    "uav0": ("uav_heading", "uav_speed"),
    "target0": ("target_speed", "circle_direction"),
    "omega": ("target_speed", "circle_direction"),
}


def make_grid(
    fields=None,
    *,
    groups: Sequence[str] = ("I",),
    horizons: Sequence[int] = (PAPER_HORIZON,),
    motions: Sequence[str] | None = None,
) -> Grid:
    """Validate a grid spec and stack its points.

    Args:
      fields: ``{name: values}`` or a sequence of ``(name, values)`` pairs; each name a
        numeric Params field or a scenario knob (:data:`GRID_FIELDS`), at most once,
        with a non-empty list of distinct finite numbers. ``None``: no field swept.
      groups: group names (their Params and Scenario are the base of each point; a
        swept Params field overrides the group's value).
      horizons: planning horizons in ``[1, MAX_HORIZON]``.
      motions: registered target motions (:mod:`igtrack_jax.motions`) that replace
        each group's own (its initial conditions kept), as a grid axis named
        ``"motion"`` after ``"group"``; ``None``: each group's own motion, no axis.

    Returns:
      The :class:`Grid`, P = groups x motions x values... x horizons points.

    Raises:
      ValidationError: naming the field: an unknown or repeated name, an empty or
        non-numeric list, a value outside the field's valid range
        (:func:`~igtrack_jax.params.validate_params` and
        :func:`~igtrack_jax.params.validate_scenario` on the stacked grid, and each
        knob's own rule).
    """
    spec: list[tuple[str, list[float]]] = []
    for name, values in _pairs(fields):
        if not isinstance(name, str) or name not in GRID_FIELDS:
            raise ValidationError(
                str(name),
                f"unknown grid field; expected a Params field "
                f"{list(PARAM_FIELDS)} or a scenario knob "
                f"{list(SCENARIO_KNOBS)}",
            )
        if name in [n for n, _ in spec]:
            raise ValidationError(name, "is given twice; give each grid field once")
        spec.append((name, _check_values(name, values)))
    gs = _check_list(groups, "groups", _check_group)
    hs = _check_list(horizons, "horizons", lambda h: check_horizon(h, "horizons"))
    ms = None if motions is None else _check_list(motions, "motions", _check_motion)
    lead = ("group",) + (() if ms is None else ("motion",))
    names = lead + tuple(n for n, _ in spec) + ("horizon",)
    coords, scs, ps, hz = [], [], [], []
    base = {g: (group_scenario(g), group_params(g)) for g in gs}
    for combo in itertools.product(gs, *([] if ms is None else [ms]), *[v for _, v in spec], hs):
        head, combo = combo[: len(lead)], combo[len(lead) - 1 :]
        g, values, h = head[0], dict(zip([n for n, _ in spec], combo[1:-1])), combo[-1]
        coords.append({**dict(zip(lead, head)), **values, "horizon": int(h)})
        sc, p = base[g]
        if ms is not None:
            sc = with_motion(sc, head[1])
        knobs = {k: v for k, v in values.items() if k in SCENARIO_KNOBS}
        overrides = {k: v for k, v in values.items() if k in PARAM_FIELDS}
        scs.append(apply_knobs(sc, knobs) if knobs else sc)
        ps.append(p._replace(**{k: jnp.asarray(v, dtype=p.dt.dtype) for k, v in overrides.items()}))
        hz.append(int(h))
    scenarios = jax.tree.map(np.asarray, stack(scs))
    params = jax.tree.map(np.asarray, stack(ps))
    swept = tuple(n for n, _ in spec)
    try:
        validate_params(params)
    except ValidationError as err:
        if err.field == "v_max" and "v_min" in swept and "v_max" not in swept:
            raise ValidationError(
                "v_min",
                f"must be < v_max ({float(np.min(params.v_max)):g}), "
                f"got {float(np.max(params.v_min)):g}",
            ) from None
        raise
    try:
        validate_scenario(scenarios)
    except ValidationError as err:
        base_field = err.field.split("[")[0]
        knobs = [k for k in _SCENARIO_FIELD_KNOBS.get(base_field, ()) if k in swept]
        raise ValidationError(",".join(knobs) or err.field, str(err)) from None
    return Grid(names, tuple(coords), swept, scenarios, params, np.asarray(hz))


# --------------------------------------------------------------------------- one compiled chunk


class TrialSummaries(NamedTuple):
    """Per-chunk reductions (leading axis: the chunk's points).

    ``trial_mean_error`` (G, N): ``mean_k error``; ``trial_final_error`` (G, N);
    ``trial_mean_nees`` (G, N): ``mean_k NEES_k``; ``sq_error_sum`` (G, K):
    ``sum_n mask_n error^2``; ``nees_sum`` (G, K): ``sum_n mask_n NEES``;
    ``first_bad_step`` (G, N) int32: the first step with a non-finite number in any
    :class:`~igtrack_jax.simulate.Trajectory` field (-1: none); ``bad_fields``
    (G, N) int32: at that step, bit ``i`` set when field ``i`` held one.
    """

    trial_mean_error: Any
    trial_final_error: Any
    trial_mean_nees: Any
    sq_error_sum: Any
    nees_sum: Any
    first_bad_step: Any
    bad_fields: Any


class ChunkStore(Protocol):
    """Where finished chunks are kept and found again (resume; see the module docstring).

    ``tag`` is a JSON-able dict (``objective``, ``filter``, ``points``, ``trials``:
    ``[start, stop)`` ranges) that, with the run's settings, identifies a chunk.
    """

    def load(self, tag: Mapping[str, Any]) -> Mapping[str, np.ndarray] | None:
        """The saved arrays of the chunk ``tag``, or ``None`` (compute it)."""

    def save(self, tag: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
        """Keep the finished chunk ``tag``."""


class _Spec(NamedTuple):
    """The static part of a chunk call (hashable: part of the executable's cache key)."""

    config: Config
    sc_axes: Scenario
    p_axes: Params
    h_axis: int | None
    keep: bool
    devices: tuple


def _bad_bits(rec: Trajectory, lead: int):
    """int32 bit mask over the leading ``lead`` axes: bit ``i`` set where field ``i`` of
    ``rec`` holds a NaN or an infinity (its trailing axes reduced)."""
    bits = None
    for i, x in enumerate(rec):
        bad = ~jnp.isfinite(x)
        if bad.ndim > lead:
            bad = jnp.any(bad.reshape(bad.shape[:lead] + (-1,)), axis=-1)
        b = bad.astype(jnp.int32) << i
        bits = b if bits is None else bits | b
    return bits


def _step_metrics(rec: Trajectory):
    """What a metrics-only step keeps: its error [m], position NEES and non-finite bits."""
    return (rec.error, position_nees(rec.estimate, rec.estimate_cov, rec.truth), _bad_bits(rec, 0))


def _summaries(error, nees, bits, mask) -> TrialSummaries:
    """Reductions of (G, N, K) errors, NEES and non-finite bits; ``mask`` (N,) drops
    padded trials."""
    w = mask[None, :, None]
    any_bad = bits != 0
    first = jnp.argmax(any_bad, axis=-1)
    found = jnp.any(any_bad, axis=-1)
    return TrialSummaries(
        trial_mean_error=jnp.mean(error, axis=-1),
        trial_final_error=error[..., -1],
        trial_mean_nees=jnp.mean(nees, axis=-1),
        sq_error_sum=jnp.sum(w * error**2, axis=1),
        nees_sum=jnp.sum(w * nees, axis=1),
        first_bad_step=jnp.where(found, first, -1).astype(jnp.int32),
        bad_fields=jnp.take_along_axis(bits, first[..., None], axis=-1)[..., 0],
    )


def _chunk(key_data, mask, scenarios, params, horizons, config: _Spec):
    """One chunk: ``vmap`` over the chunk's points (swept leaves only) of the trials
    (:func:`~igtrack_jax.simulate.simulate_trial` under ``vmap`` over the chunk's
    keys), then the reductions. ``config`` is the static :class:`_Spec`. Metrics-only
    chunks stack only each step's error, NEES and non-finite bits (``record=``), not
    the trajectory."""
    spec = config
    keys = jax.random.wrap_key_data(key_data)

    def point(sc, p, h):
        if spec.keep:
            return simulate_batch(keys, sc, p, h, spec.config)
        return jax.vmap(lambda k: simulate_trial(k, sc, p, h, spec.config, record=_step_metrics))(
            keys
        )

    out = jax.vmap(point, in_axes=(spec.sc_axes, spec.p_axes, spec.h_axis))(
        scenarios, params, horizons
    )
    if spec.keep:
        nees = position_nees(out.estimate, out.estimate_cov, out.truth)
        return out, _summaries(out.error, nees, _bad_bits(out, 3), mask)
    return None, _summaries(out[0], out[1], out[2], mask)


def _chunk_nonfinite(piece: Mapping[str, np.ndarray], p0: int, t0: int) -> NonFinite | None:
    """The first non-finite number of a finished chunk (host arrays of
    :data:`_PIECE` names): earliest step, then lowest point, then lowest trial."""
    first = piece["first_bad_step"]
    if not np.any(first >= 0):
        return None
    steps = np.where(first >= 0, first, np.iinfo(np.int32).max)
    k = int(steps.min())
    g, n = (int(i) for i in np.argwhere(steps == k)[0])
    bits = int(piece["bad_fields"][g, n])
    field = next(i for i in range(len(Trajectory._fields)) if bits >> i & 1)
    name = Trajectory._fields[field]
    value = None
    if "traj_" + name in piece:
        cell = np.asarray(piece["traj_" + name][g, n, k]).reshape(-1)
        value = float(cell[~np.isfinite(cell)][0])
    return NonFinite(name, t0 + n, k, p0 + g, value)


_chunk_jit = jax.jit(_chunk, static_argnames=("config",))


def _varying(tree) -> tuple:
    """Per leaf: 0 when it differs between points (leading axis), else None."""
    return type(tree)(
        *[0 if not np.all(np.asarray(x) == np.asarray(x)[:1]) else None for x in tree]
    )


def _chunk_shape(P: int, N: int, chunk_size: int) -> tuple[int, int]:
    """(trials per chunk, points per chunk), balanced, with product <= chunk_size
    (or one trial x one point when chunk_size < 1 pair)."""
    if chunk_size >= N:
        gp = min(P, chunk_size // N)
        gp = -(-P // -(-P // gp))
        return N, gp
    n_chunks = -(-N // chunk_size)
    return -(-N // n_chunks), 1


#: Per-chunk host arrays (what a :class:`ChunkStore` keeps; ``traj_<field>`` too in
#: full mode).
_PIECE = (
    "trial_mean_error",
    "trial_final_error",
    "trial_mean_nees",
    "sq_error_sum",
    "nees_sum",
    "first_bad_step",
    "bad_fields",
)


def _valid_piece(piece, real_p: int, real_t: int, K: int, keep: bool) -> bool:
    """Whether a stored chunk has every array with the chunk's shapes (else recompute)."""
    try:
        shapes = {
            name: (real_p, K) if name in ("sq_error_sum", "nees_sum") else (real_p, real_t)
            for name in _PIECE
        }
        ok = all(np.shape(piece[n]) == shp for n, shp in shapes.items())
        ok = ok and np.shape(piece["run_time_s"]) == ()
        if keep:
            ok = ok and all(
                np.shape(piece["traj_" + f])[:3] == (real_p, real_t, K) for f in Trajectory._fields
            )
        return bool(ok)
    except (KeyError, TypeError):
        return False


def _chunk_ranges(P: int, N: int, gp: int, nt: int):
    """The chunks of P points x N trials in the order they are run: ``(p0, t0,
    real_p, real_t)``, points outer, trials inner."""
    for p0 in range(0, P, gp):
        for t0 in range(0, N, nt):
            yield p0, t0, min(gp, P - p0), min(nt, N - t0)


def _chunk_tag(tag, p0: int, t0: int, real_p: int, real_t: int) -> dict:
    """A chunk's tag: the run's ``tag`` with its ``[start, stop)`` point and trial ranges."""
    return {**(tag or {}), "points": [p0, p0 + real_p], "trials": [t0, t0 + real_t]}


def _evaluate(
    scenarios: Scenario,
    params: Params,
    horizons: np.ndarray,
    config: Config,
    *,
    seed: int,
    chunk_size: int | None,
    metrics_only: bool,
    devices: int | None,
    store: ChunkStore | None = None,
    tag: Mapping[str, Any] | None = None,
    progress=None,
    select=None,
) -> dict:
    """All points x trials of one config, chunk by chunk; host NumPy results.

    ``store`` keeps and returns finished chunks (tagged ``{**tag, points, trials}``);
    ``progress(done, total)`` is called after each chunk. ``select(tag) -> bool``
    (:func:`run_chunks`): only the chunks it accepts are loaded or computed (and
    stored), the others are skipped, and nothing is assembled (the returned dict
    holds ``computed_chunks``, ``selected_chunks``, ``compile_time_s`` and
    ``compiled_now`` only).

    Raises:
      NonFiniteError: naming the grid point, trial and step of the first non-finite
        number of the first chunk that has one (before that chunk is stored).
    """
    P, N, K = len(horizons), config.trials, config.steps
    chunk = (
        default_chunk_size(K, metrics_only)
        if chunk_size is None
        else check_int(chunk_size, "chunk_size", 1)
    )
    try:
        m = parallel.mesh(devices)
    except ValueError as e:
        raise ValidationError("devices", str(e).split(": ", 1)[-1]) from None
    D = int(m.devices.size)
    nt, gp = _chunk_shape(P, N, chunk)
    nt_pad = -(-nt // D) * D
    keys = np.asarray(jax.random.key_data(trial_keys(seed, N)))
    sc_axes, p_axes = _varying(scenarios), _varying(params)
    many_h = not np.all(horizons == horizons[0])
    h_axis = 0 if many_h or all(a is None for a in (*sc_axes, *p_axes)) else None
    spec = _Spec(
        config, sc_axes, p_axes, h_axis, not metrics_only, tuple(int(d.id) for d in m.devices.flat)
    )
    rep, shd = parallel.replicated(m), parallel.sharded(m)
    dtype = np.asarray(scenarios.target0).dtype

    def pick(tree, axes, idx):
        return type(tree)(
            *[
                parallel.put(np.asarray(x)[idx] if a == 0 else np.asarray(x)[0], rep)
                for x, a in zip(tree, axes)
            ]
        )

    out = dict(
        trial_mean_error=np.zeros((P, N), dtype),
        trial_final_error=np.zeros((P, N), dtype),
        trial_mean_nees=np.zeros((P, N), dtype),
        sq_error_sum=np.zeros((P, K), dtype),
        nees_sum=np.zeros((P, K), dtype),
    )
    traj_host = None
    run_s, compile_s, compiled_now, calls, computed = 0.0, 0.0, False, 0, 0
    total = -(-P // gp) * -(-N // nt)
    if select is not None:
        ranges = [r for r in _chunk_ranges(P, N, gp, nt) if select(_chunk_tag(tag, *r))]
        total = len(ranges)
    else:
        ranges = list(_chunk_ranges(P, N, gp, nt))

    def compute(p0, t0, real_p, real_t):
        nonlocal compile_s, compiled_now, computed
        idx = np.minimum(np.arange(p0, p0 + gp), P - 1)
        sc_c, p_c = pick(scenarios, sc_axes, idx), pick(params, p_axes, idx)
        h_c = parallel.put(horizons[idx] if h_axis == 0 else horizons[0], rep)
        sel = np.arange(t0, t0 + nt_pad)
        sel[real_t:] = 0
        mask = (np.arange(nt_pad) < real_t).astype(dtype)
        args = (parallel.put(keys[sel], shd), parallel.put(mask, shd), sc_c, p_c, h_c)
        exe, c_s, now = engine.compiled(_chunk_jit, args, spec)
        if computed == 0:
            compile_s, compiled_now = c_s, now
        t = time.perf_counter()
        res = jax.block_until_ready(exe(*args))
        dt = time.perf_counter() - t
        computed += 1
        traj, st = parallel.gather(res)
        piece = {
            name: np.asarray(getattr(st, name))[:real_p, :real_t]
            for name in (
                "trial_mean_error",
                "trial_final_error",
                "trial_mean_nees",
                "first_bad_step",
                "bad_fields",
            )
        }
        piece["sq_error_sum"] = np.asarray(st.sq_error_sum)[:real_p]
        piece["nees_sum"] = np.asarray(st.nees_sum)[:real_p]
        if traj is not None:
            for name, x in zip(Trajectory._fields, traj):
                piece["traj_" + name] = np.asarray(x)[:real_p, :real_t]
        piece["run_time_s"] = np.asarray(dt, np.float64)
        return piece

    for p0, t0, real_p, real_t in ranges:
        ctag = _chunk_tag(tag, p0, t0, real_p, real_t)
        piece = store.load(ctag) if store is not None else None
        if piece is not None and not _valid_piece(piece, real_p, real_t, K, spec.keep):
            piece = None
        loaded = piece is not None
        if not loaded:
            piece = compute(p0, t0, real_p, real_t)
        where = _chunk_nonfinite(piece, p0, t0)  # a stored chunk never has one; be sure
        if where is not None:
            raise NonFiniteError(where, "saved chunk" if loaded else "")
        if not loaded and store is not None:
            store.save(ctag, piece)
        calls += 1
        if select is not None:
            del piece
            if progress is not None:
                progress(calls, total)
            continue
        run_s += float(piece["run_time_s"])
        ps, ts = slice(p0, p0 + real_p), slice(t0, t0 + real_t)
        for name in ("trial_mean_error", "trial_final_error", "trial_mean_nees"):
            out[name][ps, ts] = piece[name]
        out["sq_error_sum"][ps] += piece["sq_error_sum"]
        out["nees_sum"][ps] += piece["nees_sum"]
        if spec.keep:
            if traj_host is None:
                traj_host = Trajectory(
                    *[
                        np.zeros((P, N) + piece["traj_" + f].shape[2:], piece["traj_" + f].dtype)
                        for f in Trajectory._fields
                    ]
                )
            for f, dst in zip(Trajectory._fields, traj_host):
                dst[ps, ts] = piece["traj_" + f]
        del piece
        if progress is not None:
            progress(calls, total)
    if select is not None:
        return dict(
            computed_chunks=computed,
            selected_chunks=total,
            compile_time_s=compile_s,
            compiled_now=compiled_now,
        )
    out.update(
        trajectory=traj_host,
        compile_time_s=compile_s,
        compiled_now=compiled_now,
        run_time_s=run_s,
        decisions=P * N * K,
        computed_chunks=computed,
        chunk=dict(
            chunk_size=chunk,
            trials_per_chunk=nt,
            padded_trials_per_chunk=nt_pad,
            points_per_chunk=gp,
            calls=calls,
            **parallel.info(m),
        ),
    )
    return out


# --------------------------------------------------------------------------- sweeps


class SweepResult(NamedTuple):
    """A finished grid sweep: coordinates, per-point metrics, arrays (leading axis P).

    P = objectives x filters x grid points; ``coords[i]`` labels point ``i``.

    Attributes:
      names: coordinate names (``objective``, ``filter``, ``group``, the swept fields,
        ``horizon``).
      coords: one dict per point.
      mean_error_m, ci95_low_m, ci95_high_m: (P,) mean over trials of the per-trial
        time-averaged error, and its normal 95% interval [m].
      final_rmse_m: (P,) RMSE over trials at the last step [m].
      mean_nees: (P,) mean over trials and steps of the position NEES
        ``e^T P_pos^-1 e`` (2 for a consistent filter).
      decision_time_s: (P,) wall time of the point's compiled call(s) divided by their
        decisions (equal for every point of one objective and filter) [s].
      rmse_per_step_m, nees_per_step: (P, K).
      trial_mean_error_m, trial_final_error_m, trial_mean_nees: (P, N).
      trajectory: :class:`~igtrack_jax.simulate.Trajectory` with arrays (P, N, K, ...),
        or ``None`` in metrics-only mode.
      calls: per (objective, filter): compile and run times, decisions, chunking,
        devices and processes.
      settings: trials, steps, seed, max_horizon, metrics_only.
    """

    names: tuple
    coords: tuple
    mean_error_m: np.ndarray
    ci95_low_m: np.ndarray
    ci95_high_m: np.ndarray
    final_rmse_m: np.ndarray
    mean_nees: np.ndarray
    decision_time_s: np.ndarray
    rmse_per_step_m: np.ndarray
    nees_per_step: np.ndarray
    trial_mean_error_m: np.ndarray
    trial_final_error_m: np.ndarray
    trial_mean_nees: np.ndarray
    trajectory: Trajectory | None
    calls: tuple
    settings: dict

    METRICS = (
        "mean_error_m",
        "ci95_low_m",
        "ci95_high_m",
        "final_rmse_m",
        "mean_nees",
        "decision_time_s",
    )

    def rows(self) -> list[dict]:
        """One dict per point: its coordinates, then the scalar metrics."""
        return [
            {**c, **{m: float(getattr(self, m)[i]) for m in self.METRICS}}
            for i, c in enumerate(self.coords)
        ]

    def columns(self) -> dict[str, list]:
        """The rows as columns ``{name: [value per point]}``."""
        rows = self.rows()
        return {k: [r[k] for r in rows] for k in (rows[0] if rows else {})}


def _check_names(values, field: str, registry) -> list[str]:
    def one(v):
        if v not in registry:
            raise ValidationError(field, f"unknown name {v!r}; expected one of {registry.names()}")
        return v

    return _check_list(values, field, one)


def _sweep_configs(grid: Grid, objectives, filters, trials, steps, seed, planner, chunk_size):
    """A sweep's checked settings: ``(trials, steps, seed, planner, max horizon,
    [(objective, filter, Config), ...])``."""
    objs = _check_names(objectives, "objectives", OBJECTIVES)
    fils = _check_names(filters, "filters", FILTERS)
    trials, steps = check_int(trials, "trials", 1), check_int(steps, "steps", 1)
    seed = check_seed(seed)
    if chunk_size is not None:
        check_int(chunk_size, "chunk_size", 1)
    planner = PlannerConfig() if planner is None else planner
    h_max = int(np.max(grid.horizons))
    configs = [
        (
            o,
            f,
            validate_config(
                Config(
                    objective=o,
                    filter=f,
                    max_horizon=h_max,
                    trials=trials,
                    steps=steps,
                    planner=planner,
                )
            ),
        )
        for o in objs
        for f in fils
    ]
    return trials, steps, seed, planner, h_max, configs


class _named_point:
    """Context: a :class:`NonFiniteError` of one (objective, filter) run names the grid
    point by its coordinates."""

    def __init__(self, grid: Grid, objective: str, filter: str):
        self.grid, self.o, self.f = grid, objective, filter

    def __enter__(self):
        return self

    def __exit__(self, kind, e, tb):
        if kind is None or not issubclass(kind, NonFiniteError):
            return False
        point = ", ".join(
            f"{k}={v if isinstance(v, str) else _show(v)}"
            for k, v in self.grid.coords[e.where.grid].items()
        )
        raise NonFiniteError(
            e.where, f"grid sweep (objective {self.o}, filter {self.f}; {point})"
        ) from None


def chunk_tags(
    grid: Grid,
    *,
    objectives: Sequence[str] = ("ig",),
    filters: Sequence[str] = ("cmkf",),
    trials: int = PAPER_TRIALS,
    steps: int = PAPER_STEPS,
    chunk_size: int | None = None,
    metrics_only: bool = False,
) -> list[dict]:
    """The chunks of a sweep, in the order :func:`run_sweep` runs them (objectives,
    then filters, then points, then trials): one tag each, the
    :class:`ChunkStore` tag ``{"objective", "filter", "points": [p0, p1], "trials":
    [t0, t1]}``.

    The list depends only on the arguments (not on devices, processes or timing), so
    its index is a stable name for a chunk: :func:`run_chunks` computes a subset of
    it (a shard: the chunks whose index is ``i mod n``), and a task scheduler can run
    each chunk as a task.

    Raises:
      ValidationError: as :func:`run_sweep`.
    """
    trials, steps, *_, configs = _sweep_configs(
        grid, objectives, filters, trials, steps, 0, None, chunk_size
    )
    chunk = default_chunk_size(steps, metrics_only) if chunk_size is None else int(chunk_size)
    nt, gp = _chunk_shape(grid.size, trials, chunk)
    return [
        _chunk_tag({"objective": o, "filter": f}, *r)
        for o, f, _ in configs
        for r in _chunk_ranges(grid.size, trials, gp, nt)
    ]


class ChunksRun(NamedTuple):
    """What :func:`run_chunks` did: ``computed`` (chunks computed, the others were in
    the store), ``compiled_now`` (whether a program was traced and compiled for them,
    rather than found in this process or loaded from the program store) and
    ``compile_time_s`` (the time that took [s])."""

    computed: int
    compiled_now: bool
    compile_time_s: float


def _evaluate_pair(
    grid, o, f, cfg, seed, chunk_size, metrics_only, devices, store, progress, select=None
):
    """:func:`_evaluate` of one (objective, filter) program over the whole grid, its
    chunks tagged and its errors named by the pair (``select``: as :func:`run_chunks`)."""
    with _named_point(grid, o, f):
        return _evaluate(
            grid.scenarios,
            grid.params,
            grid.horizons,
            cfg,
            seed=seed,
            chunk_size=chunk_size,
            metrics_only=metrics_only,
            devices=devices,
            store=store,
            tag={"objective": o, "filter": f},
            progress=None if progress is None else (lambda d, t: progress(o, f, d, t)),
            select=select,
        )


def run_chunks(
    grid: Grid,
    select,
    store: ChunkStore,
    *,
    objectives: Sequence[str] = ("ig",),
    filters: Sequence[str] = ("cmkf",),
    trials: int = PAPER_TRIALS,
    steps: int = PAPER_STEPS,
    seed: int = PAPER_SEED,
    planner: PlannerConfig | None = None,
    chunk_size: int | None = None,
    metrics_only: bool = False,
    devices: int | None = None,
    progress=None,
) -> ChunksRun:
    """Compute some chunks of a sweep into ``store`` and assemble nothing (a shard of
    a sweep, or one task of a task scheduler; :func:`run_sweep` assembles them later
    from the same store).

    The chunks are those of :func:`chunk_tags` for which ``select(tag)`` is true, each
    computed exactly as :func:`run_sweep` computes it (the same program and inputs, so
    the same arrays bit for bit), in the same order; one the store already holds is
    not computed again. Arguments as :func:`run_sweep`.

    Args:
      select: ``select(tag) -> bool`` for each chunk tag.
      store: where the chunks go (:class:`ChunkStore`).
      progress: ``progress(objective, filter, done, total)`` after every selected
        chunk (``total``: the selected chunks of that objective and filter).

    Returns:
      A :class:`ChunksRun`: how many chunks were computed (the others were in
      ``store``) and whether their programs were compiled now.

    Raises:
      ValidationError: naming the field, before any work.
      NonFiniteError: as :func:`run_sweep` (that chunk is not stored).
    """
    *_, configs = _sweep_configs(
        grid, objectives, filters, trials, steps, seed, planner, chunk_size
    )
    computed, compiled_now, compile_s = 0, False, 0.0
    for o, f, cfg in configs:
        r = _evaluate_pair(
            grid, o, f, cfg, seed, chunk_size, metrics_only, devices, store, progress, select
        )
        computed += r["computed_chunks"]
        compiled_now = compiled_now or bool(r["compiled_now"])
        compile_s += float(r["compile_time_s"]) if r["computed_chunks"] else 0.0
    return ChunksRun(computed, compiled_now, compile_s)


def run_sweep(
    grid: Grid,
    *,
    objectives: Sequence[str] = ("ig",),
    filters: Sequence[str] = ("cmkf",),
    trials: int = PAPER_TRIALS,
    steps: int = PAPER_STEPS,
    seed: int = PAPER_SEED,
    planner: PlannerConfig | None = None,
    chunk_size: int | None = None,
    metrics_only: bool = False,
    devices: int | None = None,
    store: ChunkStore | None = None,
    progress=None,
) -> SweepResult:
    """Run a :class:`Grid` for every objective and filter (one compiled program each,
    see the module docstring), chunked and sharded.

    Args:
      grid: from :func:`make_grid`.
      objectives: registered objective names.
      filters: registered filter names.
      trials: Monte Carlo trials per grid point.
      steps: closed-loop steps per trial.
      seed: seed of the shared trial keys.
      planner: planner settings (default :class:`PlannerConfig`).
      chunk_size: (point, trial) pairs per compiled call (default
        :func:`default_chunk_size`).
      metrics_only: keep only the summaries (``trajectory = None``).
      devices: local devices per process to shard the trials over (default all).
      store: a :class:`ChunkStore` that keeps finished chunks and returns them on a
        later call (resume); its tags carry ``objective`` and ``filter``.
      progress: ``progress(objective, filter, done, total)`` after every chunk.

    Raises:
      ValidationError: naming the field, before any work.
      NonFiniteError: naming the objective, filter, grid point (its coordinates),
        trial and step of the first non-finite number.
    """

    trials, steps, seed, planner, h_max, configs = _sweep_configs(
        grid, objectives, filters, trials, steps, seed, planner, chunk_size
    )
    parts, coords, calls = [], [], []
    for o, f, cfg in configs:
        r = _evaluate_pair(
            grid, o, f, cfg, seed, chunk_size, metrics_only, devices, store, progress
        )
        parts.append(r)
        coords += [{"objective": o, "filter": f, **c} for c in grid.coords]
        calls.append(
            {
                "objective": o,
                "filter": f,
                "compile_time_s": r["compile_time_s"],
                "compiled_now": r["compiled_now"],
                "run_time_s": r["run_time_s"],
                "decisions": r["decisions"],
                "decision_time_s": r["run_time_s"] / max(r["decisions"], 1),
                **r["chunk"],
            }
        )

    def cat(name):
        return np.concatenate([r[name] for r in parts])

    tme = cat("trial_mean_error")
    ci = np.array([mean_confidence_interval(x, CONFIDENCE) for x in tme]).reshape(-1, 3)
    rmse = np.sqrt(cat("sq_error_sum") / trials)
    nees_step = cat("nees_sum") / trials
    dts = np.concatenate([np.full(grid.size, c["decision_time_s"]) for c in calls])
    traj = None
    if not metrics_only:
        traj = Trajectory(*[np.concatenate(xs) for xs in zip(*[r["trajectory"] for r in parts])])
    return SweepResult(
        names=("objective", "filter") + tuple(grid.names),
        coords=tuple(coords),
        mean_error_m=ci[:, 0],
        ci95_low_m=ci[:, 1],
        ci95_high_m=ci[:, 2],
        final_rmse_m=rmse[:, -1],
        mean_nees=cat("trial_mean_nees").mean(axis=1),
        decision_time_s=dts,
        rmse_per_step_m=rmse,
        nees_per_step=nees_step,
        trial_mean_error_m=tme,
        trial_final_error_m=cat("trial_final_error"),
        trial_mean_nees=cat("trial_mean_nees"),
        trajectory=traj,
        calls=tuple(calls),
        settings=dict(
            trials=trials,
            steps=steps,
            seed=seed,
            max_horizon=h_max,
            metrics_only=bool(metrics_only),
            chunk_size=chunk_size,
            confidence=CONFIDENCE,
            planner=planner.to_dict(),
        ),
    )


def sweep_grid(
    fields=None,
    *,
    groups: Sequence[str] = ("I",),
    horizons: Sequence[int] = (PAPER_HORIZON,),
    motions: Sequence[str] | None = None,
    **kwargs,
) -> SweepResult:
    """:func:`make_grid` then :func:`run_sweep` (``kwargs``: its keyword arguments).

    Example::

        res = ig.sweep_grid({"sigma_r": [1e-4, 8e-4], "altitude": [100, 150, 200]},
                            groups=["I"], objectives=["ig", "kf"], trials=200, steps=100)
        for row in res.rows(): print(row)
    """
    return run_sweep(make_grid(fields, groups=groups, horizons=horizons, motions=motions), **kwargs)


# --------------------------------------------------------------------------- one configuration


class ChunkedRun(NamedTuple):
    """One configuration run in chunks (:func:`run_chunked`).

    ``trajectory`` (N, K, ...) or ``None`` (metrics-only); per trial (N,):
    ``trial_mean_error_m``, ``trial_final_error_m``, ``trial_mean_nees``; per step
    (K,): ``rmse_per_step_m``, ``nees_per_step``; timings as
    :class:`~igtrack_jax.engine.RunOutput`; ``chunk``: chunking, devices, processes.
    """

    trajectory: Trajectory | None
    trial_mean_error_m: np.ndarray
    trial_final_error_m: np.ndarray
    trial_mean_nees: np.ndarray
    rmse_per_step_m: np.ndarray
    nees_per_step: np.ndarray
    compile_time_s: float
    run_time_s: float
    decisions: int
    compiled_now: bool
    chunk: dict

    @property
    def decision_time_s(self) -> float:
        return self.run_time_s / max(self.decisions, 1)

    @property
    def avg_tracking_error_m(self) -> float:
        return float(np.mean(self.trial_mean_error_m))

    def as_run_output(self) -> engine.RunOutput:
        """The :class:`~igtrack_jax.engine.RunOutput` (needs the trajectory)."""
        if self.trajectory is None:
            raise ValueError("a metrics-only run has no trajectory")
        return engine.RunOutput(
            self.trajectory, self.compile_time_s, self.run_time_s, self.decisions, self.compiled_now
        )


def run_chunked(
    scenario: Scenario,
    params: Params,
    config: Config,
    *,
    seed: int = 0,
    horizon: int | None = None,
    chunk_size: int | None = None,
    metrics_only: bool = False,
    devices: int | None = None,
    store: ChunkStore | None = None,
    progress=None,
) -> ChunkedRun:
    """:func:`igtrack_jax.run` in bounded memory: the same trials (same keys), in
    chunks of at most ``chunk_size`` trials, sharded over ``devices`` local devices
    per process (and every process after :func:`igtrack_jax.parallel.initialize`).

    ``store`` (a :class:`ChunkStore`) keeps finished chunks and returns them on a
    later call (resume); ``progress(done, total)`` is called after every chunk.

    Raises:
      ValidationError: naming the bad field, before any work.
      NonFiniteError: naming the trial and step of the first non-finite number
        (``grid`` is ``None``).
    """
    validate_config(config)
    validate_scenario(scenario)
    validate_params(params)
    check_seed(seed)
    if chunk_size is not None:
        check_int(chunk_size, "chunk_size", 1)
    h = config.max_horizon if horizon is None else check_horizon_within(horizon, config.max_horizon)
    sc = jax.tree.map(lambda x: np.asarray(x)[None], scenario)
    p = jax.tree.map(
        lambda x: np.asarray(x, dtype=np.asarray(scenario.target0).dtype)[None], params
    )
    try:
        r = _evaluate(
            sc,
            p,
            np.asarray([h]),
            config,
            seed=seed,
            chunk_size=chunk_size,
            metrics_only=metrics_only,
            devices=devices,
            store=store,
            tag={"objective": config.objective, "filter": config.filter},
            progress=progress,
        )
    except NonFiniteError as e:
        raise NonFiniteError(e.where._replace(grid=None), "") from None
    N = config.trials
    traj = None if r["trajectory"] is None else Trajectory(*[x[0] for x in r["trajectory"]])
    return ChunkedRun(
        trajectory=traj,
        trial_mean_error_m=r["trial_mean_error"][0],
        trial_final_error_m=r["trial_final_error"][0],
        trial_mean_nees=r["trial_mean_nees"][0],
        rmse_per_step_m=np.sqrt(r["sq_error_sum"][0] / N),
        nees_per_step=r["nees_sum"][0] / N,
        compile_time_s=r["compile_time_s"],
        run_time_s=r["run_time_s"],
        decisions=r["decisions"],
        compiled_now=r["compiled_now"],
        chunk=r["chunk"],
    )
