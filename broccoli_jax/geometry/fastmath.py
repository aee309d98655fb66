"""Polynomial arctangent, sine and cosine for float32 arrays, and ``computed_once``.

XLA's CPU backend evaluates ``atan2``, ``sin`` and ``cos`` one element at a time (on a
512 x 424 grid ``jnp.arctan2`` costs about ten times an ``exp``), while polynomials
of adds and multiplies vectorise. The kernels that need an angle per pixel or per point
(the normals' eigen-solver, VFH's f1) use these instead. Errors: ``atan2`` within 3e-7
rad of ``numpy.arctan2`` (the Cephes ``atanf`` polynomial), ``cos_sin`` within 2e-7 on
[-pi/2, pi/2]; the tests check both against numpy, signed zeros included (infinities,
NaN and subnormals are not supported inputs).
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["atan2", "cos_sin", "computed_once"]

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
    -0 included); booleans, and integers of magnitude up to 2^24, go through float32
    and back, exactly.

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
    f = x.astype(jnp.float32)
    return (f / (f == f).astype(jnp.float32)).astype(x.dtype)
