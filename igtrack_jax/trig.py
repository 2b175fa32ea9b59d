"""Sine, cosine and tangent for the UAV model, vectorisable in float32.

XLA:CPU evaluates ``jnp.sin``, ``jnp.cos`` and ``jnp.tan`` by calling the C
library once per element, which cannot be vectorised: about 5-9 ns an element
against 0.2-0.5 ns for ``exp``, ``log``, a product or a quotient
(docs/performance.md). In the planner's float32 search they were most of the
cost of an objective's value and gradient. For float32 arguments this module
evaluates them instead with the classic Cephes ``sinf``/``cosf`` scheme
(Moshier, *Methods and Programs for Mathematical Functions*, 1989):

1. reduction ``r = x - k pi/2``, ``k = round(2 x / pi)``, with ``pi/2`` split in
   three parts (Cody and Waite) so that ``r`` keeps float32 accuracy for
   ``|x| <= 8192`` (:data:`FLOAT32_ACCURATE_RANGE`);
2. minimax polynomials for ``sin r`` and ``cos r`` on ``[-pi/4, pi/4]``;
3. the quadrant ``k mod 4`` picks and signs them.

Every step is an elementwise arithmetic operation, so under ``vmap`` the whole
rollout stays one vectorised loop. Accuracy (``tests/test_trig.py``, against
NumPy in float64): absolute error at most ``1.2e-7`` for ``sin`` and ``cos`` on
``|x| <= 8192`` (measured 9.2e-8; ``jnp``'s own float32 values: 3.3e-8), and
relative error at most ``3e-7`` for ``tan`` on ``|x| <= 1.5`` (measured 2.1e-7). The derivatives are the exact rules (``sin' = cos``,
``cos' = -sin``, ``tan' = 1 / cos^2``) on these same values, to any order.

Float64 (and every other dtype) goes to ``jnp.sin``/``jnp.cos``/``jnp.tan``
unchanged: the float64 paths (the filter, the simulation, the decisions
among candidates, the ``v0.1`` planner's search) are bit-for-bit what they were.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jnp.ndarray

#: Up to this ``|x|`` the float32 reduction is accurate (beyond it the error
#: grows like ``|x| * 2^-24``; a float32 heading is itself only that accurate there).
FLOAT32_ACCURATE_RANGE = 8192.0

_TWO_OVER_PI = 0.636619772367581343
# pi/2 = _P1 + _P2 + _P3 (Cephes DP1..DP3 doubled); _P1 and _P2 have few bits,
# so k * _P1 and k * _P2 are exact in float32 for |k| < 2^13.
_P1 = 1.5703125
_P2 = 4.837512969970703125e-4
_P3 = 7.54978995489188216e-8
# Cephes sinf / cosf minimax coefficients on [-pi/4, pi/4]
_S = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_C = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)


def _is_float32(x) -> bool:
    return jnp.result_type(x) == jnp.float32


def _sincos_f32(x: Array) -> tuple[Array, Array]:
    """``(sin x, cos x)`` for float32 ``x`` (steps 1-3 of the module docstring)."""
    k = jnp.round(x * jnp.float32(_TWO_OVER_PI))
    r = ((x - k * jnp.float32(_P1)) - k * jnp.float32(_P2)) - k * jnp.float32(_P3)
    z = r * r
    s = r + r * z * (jnp.float32(_S[0]) + z * (jnp.float32(_S[1]) + z * jnp.float32(_S[2])))
    c = (
        jnp.float32(1.0)
        - jnp.float32(0.5) * z
        + z * z * (jnp.float32(_C[0]) + z * (jnp.float32(_C[1]) + z * jnp.float32(_C[2])))
    )
    q = k.astype(jnp.int32) & 3  # quadrant; two's complement makes -1 & 3 == 3
    swap = (q & 1) == 1
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(q >= 2, -sin, sin)
    cos = jnp.where((q == 1) | (q == 2), -cos, cos)
    return sin, cos


@jax.custom_jvp
def _sincos_kernel(x: Array) -> tuple[Array, Array]:
    return _sincos_f32(x)


@_sincos_kernel.defjvp
def _sincos_kernel_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = _sincos_kernel(x)
    return (s, c), (c * t, -s * t)


def sincos(x: Array) -> tuple[Array, Array]:
    """``(sin x, cos x)``, elementwise (float32: the vectorisable kernel).

    Args:
      x: angle [rad], any shape.

    Returns:
      Two arrays of ``x``'s shape and dtype.
    """
    x = jnp.asarray(x)
    if _is_float32(x):
        return _sincos_kernel(x)
    return jnp.sin(x), jnp.cos(x)


def sin(x: Array) -> Array:
    """``sin x``, elementwise (float32: the vectorisable kernel)."""
    return sincos(x)[0]


def cos(x: Array) -> Array:
    """``cos x``, elementwise (float32: the vectorisable kernel)."""
    return sincos(x)[1]


def tan(x: Array) -> Array:
    """``tan x = sin x / cos x``, elementwise (float32: the vectorisable kernel).

    Meant for ``|x| < pi/2`` (bank angles); its derivative is ``1 / cos^2 x``.
    """
    x = jnp.asarray(x)
    if _is_float32(x):
        s, c = _sincos_kernel(x)
        return s / c
    return jnp.tan(x)
