"""A radar scan with missed detections and clutter (docs/multitarget.md).

Each of ``K`` targets is detected with probability ``pd`` (independently, whatever
its range); a detection is the paper's noisy range-bearing measurement (eqs. 4-6,
:func:`igtrack_jax.radar.measure`). The false alarms of a scan are a Poisson number,
mean ``clutter_rate``, of points uniform over the *surveillance region*: the ground
disc of radius ``clutter_radius`` centred below the UAV (the region moves with the
sensor); each is reported as the noise-free range and bearing of its ground point.

The scan has a fixed size: ``M = K + max_clutter`` slots, ``K`` for the targets (slot
``t`` holds target ``t``'s detection) and ``max_clutter`` for false alarms, with a
mask of the slots that hold a measurement. A scan whose Poisson draw exceeds
``max_clutter`` keeps the first ``max_clutter`` and says so (``capped``). The trackers
never read a slot's position in the scan, only its contents and the mask.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from igtrack_jax.errors import ValidationError, _concrete, _show
from igtrack_jax.params import Params
from igtrack_jax.radar import measure, measure_clean

Array = jnp.ndarray

#: Default ``max_clutter``: false-alarm slots per scan (P(Poisson(5) > 20) = 8.1e-8,
#: ``clutter_cap(5.0)``).
DEFAULT_MAX_CLUTTER = 20


#: Default tail probability of :func:`clutter_cap`: a capped scan in 10^7.
CAP_TAIL = 1e-7


def poisson_tail(rate: float, cap: int) -> float:
    """``P(N > cap)`` for ``N ~ Poisson(rate)``: the chance that a scan needs more
    than ``cap`` false-alarm slots (a host-side float: the terms from ``cap + 1`` up,
    each from the last, so a tiny tail keeps its digits)."""
    if rate <= 0:
        return 0.0
    k = int(cap) + 1
    term = math.exp(k * math.log(rate) - rate - math.lgamma(k + 1))
    total = 0.0
    while k < cap + 100_000:
        total += term
        k += 1
        term *= rate / k
        if k > rate and term <= total * 1e-17:
            break
    return min(total, 1.0)


def clutter_cap(rate: float, tail: float = CAP_TAIL) -> int:
    """The fewest false-alarm slots ``C`` with ``P(Poisson(rate) > C) <= tail``: a scan
    size for a known clutter rate (``max_clutter`` is static, so a run picks it on the
    host). ``clutter_cap(1.0) == 10``, ``clutter_cap(5.0) == 20`` (the default).

    Raises:
      ValidationError: ``clutter_rate`` negative or not finite, ``tail`` outside (0, 1).
    """
    if not (math.isfinite(rate) and rate >= 0):
        raise ValidationError("clutter_rate", f"must be >= 0 and finite, got {_show(rate)}")
    if not 0.0 < tail < 1.0:
        raise ValidationError("tail", f"must be in (0, 1), got {_show(tail)}")
    cap = 0
    while poisson_tail(rate, cap) > tail:
        cap += 1
    return cap


class Sensor(NamedTuple):
    """Detection and clutter parameters (traced scalars, swept like :class:`Params`).

    Attributes:
      pd: detection probability of each target per scan, ``0 < pd <= 1``.
      clutter_rate: mean number of false alarms per scan, ``>= 0``.
      clutter_radius: radius of the surveillance region, a ground disc centred below
        the UAV [m], ``> 0``.
    """

    pd: Array = 1.0
    clutter_rate: Array = 0.0
    clutter_radius: Array = 500.0


def as_sensor(**values) -> Sensor:
    """:class:`Sensor` with float leaves; unknown names raise ``TypeError``."""
    base = Sensor()._asdict()
    unknown = set(values) - set(base)
    if unknown:
        raise TypeError(f"unknown sensor parameter(s): {sorted(unknown)}")
    base.update(values)
    return Sensor(**{k: jnp.asarray(v, dtype=float) for k, v in base.items()})


def validate_sensor(sensor: Sensor) -> Sensor:
    """The rules of :class:`Sensor` (every element of a swept leaf; traced leaves pass).

    Raises:
      ValidationError: naming ``pd`` (outside ``(0, 1]``), ``clutter_rate`` (negative
        or not finite) or ``clutter_radius`` (not ``> 0``).
    """
    if not isinstance(sensor, Sensor):
        raise ValidationError("sensor", f"must be a Sensor, got {type(sensor).__name__}")
    pd = _concrete(sensor.pd)
    if pd is not None and not np.all((pd > 0) & (pd <= 1)):
        bad = pd[~((pd > 0) & (pd <= 1))].ravel()[0]
        raise ValidationError("pd", f"must be in (0, 1], got {_show(bad)}")
    rate = _concrete(sensor.clutter_rate)
    if rate is not None and not np.all(np.isfinite(rate) & (rate >= 0)):
        bad = rate[~(np.isfinite(rate) & (rate >= 0))].ravel()[0]
        raise ValidationError("clutter_rate", f"must be >= 0 and finite, got {_show(bad)}")
    radius = _concrete(sensor.clutter_radius)
    if radius is not None and not np.all(np.isfinite(radius) & (radius > 0)):
        bad = radius[~(np.isfinite(radius) & (radius > 0))].ravel()[0]
        raise ValidationError("clutter_radius", f"must be > 0 and finite, got {_show(bad)}")
    return sensor


def clutter_density(sensor: Sensor) -> Array:
    """Spatial density of false alarms in the ground plane, ``clutter_rate / (pi R^2)``
    [1/m^2]."""
    return sensor.clutter_rate / (math.pi * sensor.clutter_radius**2)


class Scan(NamedTuple):
    """One scan of fixed size ``M = K + max_clutter``.

    Attributes:
      measurements: ``(r_m, b_m)`` per slot [m, rad], (M, 2); empty slots hold a
        finite placeholder (the noise-free measurement of the point 1 m east of the
        UAV).
      mask: whether the slot holds a measurement, (M,) bool.
      origin: the true origin of each slot: target index ``t``, or ``-1`` for a false
        alarm or an empty slot, (M,) int32 (for the metrics; the trackers never read it).
      clutter_count: the Poisson draw of false alarms (before the cap), () int32.
      capped: whether the draw exceeded ``max_clutter`` (false alarms were dropped), () bool.
    """

    measurements: Array
    mask: Array
    origin: Array
    clutter_count: Array
    capped: Array


def scan(
    noise_keys: Array,
    sensor_key: Array,
    truths: Array,
    uav_pos: Array,
    params: Params,
    sensor: Sensor,
    max_clutter: int,
) -> Scan:
    """One radar scan of ``K`` targets with detection probability and clutter.

    Args:
      noise_keys: per-target keys of the detections' range-bearing noise, (K,)
        (:func:`igtrack_jax.targets.per_target_keys`).
      sensor_key: key of the detection draws and the false alarms.
      truths: true target states, (K, 4) [m, m, m/s, m/s].
      uav_pos: UAV ground position, (2,) [m].
      params: model parameters (noise ``sigma_r``, ``sigma_phi``; ``altitude``).
      sensor: ``pd``, ``clutter_rate``, ``clutter_radius``.
      max_clutter: false-alarm slots (static, ``>= 0``).

    Returns:
      The :class:`Scan`.
    """
    K = truths.shape[0]
    dtype = truths.dtype
    det = jnp.stack([measure(noise_keys[t], truths[t, :2], uav_pos, params) for t in range(K)])
    k_detect, k_count, k_radius, k_angle = jax.random.split(sensor_key, 4)
    detected = jax.random.uniform(k_detect, (K,), dtype) < sensor.pd
    count = jax.random.poisson(k_count, sensor.clutter_rate, (), dtype=jnp.int32)
    placeholder = measure_clean(uav_pos + jnp.array([1.0, 0.0], dtype), uav_pos, params)
    if max_clutter > 0:
        u = jax.random.uniform(k_radius, (max_clutter,), dtype)
        a = jax.random.uniform(k_angle, (max_clutter,), dtype, -math.pi, math.pi)
        rho = sensor.clutter_radius * jnp.sqrt(u)
        points = uav_pos[None, :] + rho[:, None] * jnp.stack([jnp.cos(a), jnp.sin(a)], axis=1)
        fa = jax.vmap(measure_clean, in_axes=(0, None, None))(points, uav_pos, params)
        fa_mask = jnp.arange(max_clutter, dtype=jnp.int32) < count
        fa = jnp.where(fa_mask[:, None], fa, placeholder[None, :])
    else:
        fa = jnp.zeros((0, 2), dtype)
        fa_mask = jnp.zeros((0,), bool)
    det = jnp.where(detected[:, None], det, placeholder[None, :])
    origin = jnp.concatenate(
        [
            jnp.where(detected, jnp.arange(K, dtype=jnp.int32), -1),
            jnp.full((max_clutter,), -1, jnp.int32),
        ]
    )
    return Scan(
        measurements=jnp.concatenate([det, fa], axis=0),
        mask=jnp.concatenate([detected, fa_mask]),
        origin=origin,
        clutter_count=count,
        capped=count > max_clutter,
    )
