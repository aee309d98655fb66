"""A segment's size and shape as a few numbers, for every segment at once (past the
thesis, whose classifier reads VFH alone).

VFH is a histogram of normalised angles: it is blind to scale, so a curved leaf piece
and a head of the same curvature profile look alike (README, "Chapter 3 reproduced").
This block adds what VFH leaves out: how many points the segment has and how far they
spread along their principal axes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["SHAPE_FEATURES", "SHAPE_LAYOUT", "segment_shape"]

SHAPE_FEATURES = 6
SHAPE_LAYOUT = ("shape: ln(points) / 10, principal std devs s1 >= s2 >= s3 / 0.1 m, "
                "s2 / s1, s3 / s1 (6)")


def segment_shape(xyz, label, centroid, *, capacity: int):
    """Size and principal spreads of every segment.

    Args:
      xyz: f32[H, W, 3] points, metres (finite wherever label > 0).
      label: i32[H, W] segment map, 0 = none, k = table row k - 1 (``segment_table``).
      centroid: f32[K, 3] each row's mean point (``Segments.centroid``; NaN if empty).
      capacity: K, static.

    Returns:
      f32[K, 6]: ln(n) / 10; s1, s2, s3 / 0.1 m, the square roots of the eigenvalues
      of the points' covariance (population, metres^2), largest first; s2 / s1 and
      s3 / s1 (elongation and flatness). Rows of empty segments are 0.
    """
    label = jnp.asarray(label, jnp.int32)
    n = label.size
    flat = label.reshape(n)
    seg = jnp.where(flat > 0, flat - 1, capacity)  # row; `capacity` = discard
    inside = flat > 0
    c = jnp.where(jnp.isfinite(centroid), centroid, 0.0)
    # Centred on the segment's mean first: float32 sums of raw coordinates would lose
    # the millimetre spreads of a 10 cm head.
    d = jnp.where(inside[:, None], jnp.asarray(xyz, jnp.float32).reshape(n, 3)
                  - c[jnp.minimum(seg, capacity - 1)], 0.0)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    prods = jnp.stack([x * x, x * y, x * z, y * y, y * z, z * z, inside.astype(jnp.float32)], -1)
    sums = jax.ops.segment_sum(prods, seg, num_segments=capacity + 1)[:capacity]
    count = sums[:, 6]
    m = sums[:, :6] / jnp.maximum(count, 1.0)[:, None]
    cov = jnp.stack([jnp.stack([m[:, 0], m[:, 1], m[:, 2]], -1),
                     jnp.stack([m[:, 1], m[:, 3], m[:, 4]], -1),
                     jnp.stack([m[:, 2], m[:, 4], m[:, 5]], -1)], -2)
    lam = jnp.linalg.eigvalsh(cov)[:, ::-1]  # K 3x3 solves: cheap beside the grid
    s = jnp.sqrt(jnp.clip(lam, 0.0))
    s1 = jnp.maximum(s[:, 0], 1e-6)
    out = jnp.stack([jnp.log(jnp.maximum(count, 1.0)) / 10.0, s[:, 0] / 0.1, s[:, 1] / 0.1,
                     s[:, 2] / 0.1, s[:, 1] / s1, s[:, 2] / s1], -1)
    return jnp.where((count > 0)[:, None], out, 0.0)
