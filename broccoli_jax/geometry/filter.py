"""Quadratic XYZ filter (thesis §3.1.2.1, eq. 3.1)."""

from __future__ import annotations

import jax.numpy as jnp

from broccoli_jax.geometry.fastmath import computed_once

__all__ = ["quadratic_filter", "sphere_filter"]


def quadratic_filter(xyz, a, v, c):
    """Keeps a point when ``p^T A p + 2 v^T p + c < 0``; the others become NaN.

    The grid keeps its shape (the thesis sets filtered points to NaN so the cloud
    stays organised). Pure ``jnp``: jit- and vmap-able.

    Args:
      xyz: f32[..., H, W, 3] points in metres (NaN = no return).
      a: f32[3, 3] the quadric's matrix (symmetrised here: only p^T A p is used).
      v: f32[3] the linear term.
      c: scalar constant.

    Returns:
      f32[..., H, W, 3]: ``xyz`` with the rejected points (and NaN points) set to NaN.
    """
    xyz = jnp.asarray(xyz, jnp.float32)
    a = jnp.asarray(a, jnp.float32)
    v = jnp.asarray(v, jnp.float32)
    # Written out rather than as an einsum: XLA's CPU backend sends the contraction
    # over the short axis to a library kernel several times slower (fastmath.dot3).
    p = [xyz[..., i] for i in range(3)]
    q = sum(a[i, j] * p[i] * p[j] for i in range(3) for j in range(3))
    q = q + 2.0 * (v[0] * p[0] + v[1] * p[1] + v[2] * p[2]) + jnp.float32(c)
    keep = q < 0  # NaN compares False, so no-return points stay out
    # Evaluated once: every later stage reads the filtered points, most at several
    # offsets, and XLA copied the quadratic form into each of those reads (the edges'
    # padded neighbour reads took 3.5 ms of the OES detector on a 512 x 424 frame,
    # recomputing it for each of the three coordinates).
    return computed_once(jnp.where(keep[..., None], xyz, jnp.nan))


def sphere_filter(xyz, radius: float):
    """The thesis's sphere: A = I, v = 0, c = -r^2 keeps points within ``radius`` metres."""
    return quadratic_filter(xyz, jnp.eye(3), jnp.zeros(3), -jnp.square(jnp.asarray(radius, jnp.float32)))
