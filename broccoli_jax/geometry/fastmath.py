"""Polynomial arctangent, sine and cosine for float32 arrays, ``computed_once``, and
reduction-free forms of short-axis sums, minima and stacks (``dot3``, ``norm3``,
``min_of``, ``max_of``, ``stack_last``) that XLA's CPU backend runs several times faster,
and ``in_turn_on_cpu`` for stages that run faster frame by frame there than batched.

XLA's CPU backend evaluates ``atan2``, ``sin`` and ``cos`` one element at a time (on a
512 x 424 grid ``jnp.arctan2`` costs about ten times an ``exp``), while polynomials
of adds and multiplies vectorise. The kernels that need an angle per pixel or per point
(the normals' eigen-solver, VFH's f1) use these instead. Errors: ``atan2`` within 3e-7
rad of ``numpy.arctan2`` (the Cephes ``atanf`` polynomial), ``cos_sin`` within 2e-7 on
[-pi/2, pi/2]; the tests check both against numpy, signed zeros included (infinities,
NaN and subnormals are not supported inputs).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["atan2", "cos_sin", "computed_once", "dot3", "norm3", "min_of", "max_of", "stack_last",
           "in_turn_on_cpu"]

_TAN_PI_8 = 0.41421356237309503


def atan2(y, x):
    """Elementwise ``arctan2(y, x)`` in radians, in [-pi, pi], for finite f32 arrays.

    The ratio ``min(|x|, |y|) / max(|x|, |y|)`` in [0, 1] is reduced below tan(pi/8)
    by ``(a - 1) / (a + 1)`` (adding pi/4) and given to Cephes' degree-9 odd
    polynomial; the octant is then restored. ``atan2(+-0, x)`` follows numpy: 0 for x
    >= +0, +-pi for x <= -0 (the sign of y's zero kept).
    """
    y = jnp.asarray(y, jnp.float32)
    x = jnp.asarray(x, jnp.float32)
    ax, ay = jnp.abs(x), jnp.abs(y)
    hi, lo = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    a = lo / jnp.where(hi > 0, hi, 1.0)
    big = a > _TAN_PI_8
    t = jnp.where(big, (a - 1.0) / (a + 1.0), a)
    z = t * t
    p = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z
         - 3.33329491539e-1) * z * t + t
    r = jnp.where(big, p + jnp.float32(jnp.pi / 4), p)
    r = jnp.where(ay > ax, jnp.float32(jnp.pi / 2) - r, r)
    r = jnp.where(jnp.signbit(x), jnp.float32(jnp.pi) - r, r)
    return jnp.where(jnp.signbit(y), -r, r)


def cos_sin(theta):
    """(cos, sin) of f32 angles in [-pi/2, pi/2] by Taylor polynomials of degree 12
    and 13 (truncation error below 5e-9 there; float32 rounding dominates)."""
    t = jnp.asarray(theta, jnp.float32)
    z = t * t
    c = 1.0 + z * (-1 / 2 + z * (1 / 24 + z * (-1 / 720 + z * (1 / 40320 + z * (
        -1 / 3628800 + z * (1 / 479001600))))))
    s = t * (1.0 + z * (-1 / 6 + z * (1 / 120 + z * (-1 / 5040 + z * (1 / 362880 + z * (
        -1 / 39916800 + z * (1 / 6227020800)))))))
    return c, s


def computed_once(x):
    """``x`` unchanged, but evaluated once: bit for bit for floats (NaN, infinities and
    -0 included); booleans and integers of up to 16 bits go through float32 and back,
    exactly; 32-bit integers as their two 16-bit halves (every value, wrapped sums
    included).

    XLA's CPU fusion copies a chain of cheap elementwise operations into every consumer
    of its result (recomputing it there) but never duplicates an expensive operation,
    and ``lax.optimization_barrier`` is removed before fusion on CPU. Dividing by a
    runtime 1 (``x == x`` as a float: 1, or 0 for NaN, and NaN / 0 is NaN) makes the
    chain's last operation a division, so its result is materialised once. Use it
    where a cheap but long chain feeds several consumers (a stencil's shifted reads,
    the levels of a prefix scan, the corners of a summed-area table).
    """
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.floating):
        return x / (x == x).astype(x.dtype)
    if x.dtype.itemsize == 4:
        half = jnp.int16 if jnp.issubdtype(x.dtype, jnp.signedinteger) else jnp.uint16
        hi = computed_once(jnp.right_shift(x, 16).astype(half)).astype(x.dtype)
        lo = computed_once(jnp.bitwise_and(x, 0xFFFF).astype(jnp.uint16)).astype(x.dtype)
        return jnp.left_shift(hi, 16) | lo
    f = x.astype(jnp.float32)
    return (f / (f == f).astype(jnp.float32)).astype(x.dtype)


def dot3(a, b):
    """``sum(a * b, -1)`` over a last axis of length 3, as three multiply-adds.

    XLA's CPU backend hands a reduction over a short axis to a library kernel (the
    ``ynn_fusion`` of its profiles, ``scripts/profile_ops.py``), several times slower than
    the multiply-adds written out; the elementwise form also fuses with what surrounds
    it.
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm3(v):
    """Euclidean length over a last axis of length 3 (``jnp.linalg.norm(v, axis=-1)``)
    without a reduction, for ``dot3``'s reason."""
    return jnp.sqrt(dot3(v, v))


def min_of(arrays):
    """Elementwise minimum of a sequence of same-shape arrays (NaN propagates, as
    ``jnp.min`` over a stacked axis does), without the reduction ``dot3`` avoids."""
    out = arrays[0]
    for a in arrays[1:]:
        out = jnp.minimum(out, a)
    return out


def max_of(arrays):
    """Elementwise maximum of a sequence of same-shape arrays; see ``min_of``."""
    out = arrays[0]
    for a in arrays[1:]:
        out = jnp.maximum(out, a)
    return out


def stack_last(planes):
    """``jnp.stack(planes, -1)`` for same-shape arrays, as selects on a broadcast index.

    XLA's CPU backend evaluates a concatenation's fusion element by element, with
    everything fused into it (a single consumer takes even the divisions of
    ``computed_once``); selects over a broadcast index form an ordinary loop fusion,
    which it vectorises. Bit for bit ``jnp.stack``.
    """
    idx = jnp.arange(len(planes)).reshape((1,) * planes[0].ndim + (-1,))
    out = planes[-1][..., None]
    for i in range(len(planes) - 2, -1, -1):
        out = jnp.where(idx == i, planes[i][..., None], out)
    return out


def in_turn_on_cpu(fn):
    """``fn``, taking the frames of a ``jax.vmap`` batch in turn (a ``lax.map``,
    ``jax.custom_batching.sequential_vmap``) when JAX runs on a CPU, and ``fn`` itself
    elsewhere. For stages whose batched form is slower on XLA's CPU backend than a loop:
    there, batched gathers carry a batch index per element, every branch of a switch
    runs, and while loops run every frame until the slowest one ends."""
    return jax.custom_batching.sequential_vmap(fn) if jax.default_backend() == "cpu" else fn
