"""Head size, by both of Kusumam et al.'s (2017) methods (thesis §2), for every segment.

1. Bounding box: the extent of the segment's points along the sensor's x axis.
2. Convex hull: the centroid of the segment's 3D convex hull, then the mean distance
   of the segment's points to it is the radius; the diameter is twice that.

The hull's vertices are found as support points: for each of D fixed directions d
(a Fibonacci sphere), the segment point maximising p . d is a hull vertex. Every hull
vertex whose normal cone holds one of the directions is found; the centroid is the
mean of the distinct vertices found. On head-sized domes the diameter is within 3% of
the one from Qhull's vertices with D = 64 (1.2% with D = 256) and the centroid within
9 mm (4 mm); tests/detect/test_size.py measures it. It runs for all segments at once
with segment reductions.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax.geometry.fastmath import norm3
from broccoli_jax.segment.propagate import compact_positions

__all__ = ["fibonacci_directions", "segment_sizes"]


def fibonacci_directions(n: int) -> np.ndarray:
    """f32[n, 3] near-uniform unit vectors."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1).astype(np.float32)


def segment_sizes(xyz, label, centroid, *, capacity: int, directions: int = 64):
    """Diameters (metres) of segments 1..capacity of ``label``.

    Args:
      xyz: f32[H, W, 3]; label: i32[H, W] (0 = none); centroid: f32[K, 3] segment
        means (used to centre the data for float32).
    Returns:
      (bbox_width f32[K], hull_diameter f32[K], hull_centroid f32[K, 3]); NaN for
      empty rows.
    """
    k1 = capacity + 1
    h, w = label.shape
    pts = jnp.asarray(xyz, jnp.float32).reshape(-1, 3)
    lab = jnp.asarray(label, jnp.int32).ravel()
    use = (lab > 0) & (lab <= capacity) & jnp.isfinite(pts).all(-1)
    seg = jnp.where(use, lab - 1, capacity)
    ref = jnp.concatenate([jnp.nan_to_num(jnp.asarray(centroid, jnp.float32)),
                           jnp.zeros((1, 3), jnp.float32)])

    # Every reduction below is over the segments' points only, so when they are at
    # most half the grid (a sphere-filtered field frame: a quarter to a half) they are
    # first gathered into a list of half its length, in raster order, which halves
    # the work of the projections and the scatters (about 16 ms of the OES detector
    # on a 512 x 424 frame, ``scripts/profile_ops.py``). The maxima are the same, and
    # the sums add the same points in the same order, so the sizes are the same.
    cap = max(h * w // 2, 1)
    count = jnp.sum(use)

    def on_list(_):
        idx = compact_positions(use.reshape(h, w), cap)
        live = jnp.arange(cap) < count
        return _sizes(pts[idx], jnp.where(live, seg[idx], capacity), live, ref, k1,
                      directions)

    def on_grid(_):
        return _sizes(pts, seg, use, ref, k1, directions)

    width, radius, hull_c, n = jax.lax.cond(count <= cap, on_list, on_grid, None)
    ok = n[:capacity] > 0
    nan = jnp.float32(jnp.nan)
    return (jnp.where(ok, width[:capacity], nan), jnp.where(ok, 2.0 * radius[:capacity], nan),
            jnp.where(ok[:, None], hull_c[:capacity] + ref[:capacity], nan))


def _sizes(pts, seg, use, ref, k1, directions):
    """(x extent, mean distance to the hull's centroid, the hull's centroid relative to
    ``ref``, point count), each per segment [k1, ...], of points ``pts`` f32[N, 3] in
    segments ``seg`` i32[N] (k1 - 1 = none) where ``use`` bool[N]."""
    local = jnp.where(use[:, None], pts - ref[seg], 0.0)

    x = local[:, 0]
    hi = jax.ops.segment_max(jnp.where(use, x, -jnp.inf), seg, num_segments=k1)
    lo = jax.ops.segment_min(jnp.where(use, x, jnp.inf), seg, num_segments=k1)
    width = hi - lo

    chunk = min(directions, 32)  # [N, 32] projections at a time bound the memory
    d = fibonacci_directions(-(-directions // chunk) * chunk)[:directions]
    d = np.concatenate([d, np.repeat(d[-1:], -len(d) % chunk, 0)]).reshape(-1, chunk, 3)

    def support(dirs):
        # The projection written out (fastmath.dot3's reason: XLA's CPU backend sends
        # a matrix product with a 3-long contraction to a library kernel, about 4 ms a
        # chunk on a 512 x 424 frame: scripts/profile_ops.py).
        proj = (local[:, 0:1] * dirs[None, :, 0] + local[:, 1:2] * dirs[None, :, 1]
                + local[:, 2:3] * dirs[None, :, 2])
        proj = jnp.where(use[:, None], proj, -jnp.inf)
        best = jax.ops.segment_max(proj, seg, num_segments=k1)
        return jnp.any(proj >= best[seg], -1)

    # A Python loop over the (one or two) chunks: a lax.map would stack its results.
    vertex = use & functools.reduce(jnp.logical_or, [support(dirs) for dirs in d])
    nv = jax.ops.segment_sum(vertex.astype(jnp.float32), seg, num_segments=k1)
    hull_c = jax.ops.segment_sum(jnp.where(vertex[:, None], local, 0.0), seg,
                                 num_segments=k1) / jnp.maximum(nv, 1.0)[:, None]
    dist = jnp.where(use, norm3(local - hull_c[seg]), 0.0)
    n = jax.ops.segment_sum(use.astype(jnp.float32), seg, num_segments=k1)
    radius = jax.ops.segment_sum(dist, seg, num_segments=k1) / jnp.maximum(n, 1.0)
    return width, radius, hull_c, n
