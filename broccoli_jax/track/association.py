"""Confirmation by data association (Algorithm 5.1, step 6b): gated nearest-centre
matching of tracks to detections, and box overlaps."""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["box_centre", "box_iou", "greedy_assign"]


def box_centre(box):
    """f32[..., 4] -> f32[..., 2] (row, col) centres."""
    return 0.5 * (box[..., :2] + box[..., 2:])


def box_iou(a, b, *, xp=jnp):
    """IoU of inclusive pixel boxes f[..., 4] (broadcasting), as pixel areas; ``xp``
    the array module (``jnp``, differentiable, or ``numpy`` for exact float64 matching
    in evaluation: the one box IoU of the library)."""
    r0 = xp.maximum(a[..., 0], b[..., 0])
    c0 = xp.maximum(a[..., 1], b[..., 1])
    r1 = xp.minimum(a[..., 2], b[..., 2])
    c1 = xp.minimum(a[..., 3], b[..., 3])
    inter = xp.clip(r1 - r0 + 1, 0, None) * xp.clip(c1 - c0 + 1, 0, None)

    def area(x):
        return (xp.clip(x[..., 2] - x[..., 0] + 1, 0, None)
                * xp.clip(x[..., 3] - x[..., 1] + 1, 0, None))

    union = area(a) + area(b) - inter
    return xp.where(union > 0, inter / xp.where(union > 0, union, 1.0), 0.0)


def greedy_assign(cost, allowed):
    """Repeatedly pairs the cheapest allowed (row, col) and removes both.

    Args:
      cost: f32[T, K]; allowed: bool[T, K] pairs that may be matched (the gate).

    Returns:
      i32[T] the column given to each row, -1 for none; each column at most once.
    """
    t, k = cost.shape
    big = jnp.float32(jnp.inf)
    c0 = jnp.where(allowed, cost, big)

    def body(_, carry):
        c, out = carry
        flat = jnp.argmin(c)
        i, j = flat // k, flat % k
        ok = jnp.isfinite(c[i, j])
        out = out.at[i].set(jnp.where(ok, j, out[i]))
        c = jnp.where(ok, c.at[i, :].set(big).at[:, j].set(big), c)
        return c, out

    _, out = jax.lax.fori_loop(0, min(t, k), body, (c0, jnp.full(t, -1, jnp.int32)))
    return out
