"""A segment's points as a fixed lattice over its image box, for every segment at once:
the input of a learned point classifier (``classify.pointnet``; past the thesis, whose
classifier reads VFH).

Each segment is read at ``side x side`` pixels spread evenly over its image box, on the
frame's full grid whatever grid the segments were found on (``SurfaceConfig.decimate``),
with normals from central differences at those pixels alone: a segment found on every
2nd row and column reads as it does on the full grid, and the full grid's relief (a
head's florets) is kept at the cost of K x side^2 normals, not H x W. The points keep
their metric offsets from the segment's centroid, so size is not lost as in VFH.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["LATTICE_CHANNELS", "LATTICE_SIDE", "LATTICE_STEP", "LATTICE_LAYOUT", "XYZ_SCALE",
           "BUMP_SCALE", "lattice_size", "segment_lattice"]

LATTICE_SIDE = 12
LATTICE_CHANNELS = 8
XYZ_SCALE = 0.05  # metres: a head's points lie within about +-1 of the centroid
LATTICE_STEP = 3  # full-grid pixels: about 6 mm either side at 0.75 m on a Kinect v2
BUMP_SCALE = 0.005  # metres: a floret's relief to about [-1, 1]
LATTICE_LAYOUT = ("lattice: 12 x 12 full-grid samples of (dx, dy, dz from the centroid / "
                  "0.05 m, nx, ny, nz from central differences 3 px either side, relief "
                  "above the 4 neighbours / 5 mm, inside)")


def lattice_size(side: int = LATTICE_SIDE) -> int:
    """Numbers per segment: side^2 samples of LATTICE_CHANNELS."""
    return side * side * LATTICE_CHANNELS


def segment_lattice(xyz, label, bbox_px, centroid, *, capacity: int, decimate: int = 1,
                    side: int = LATTICE_SIDE, step: int = LATTICE_STEP):
    """Every segment's points sampled on a ``side x side`` lattice over its image box,
    read from the frame's full grid.

    Args:
      xyz: f32[H, W, 3] the frame's points, metres (the full grid, NaN = no return).
      label: i32[h, w] the working grid's segment map (0 = none, k = row k - 1);
        bbox_px: i32[K, 4] its inclusive boxes (row0, col0, row1, col1).
      centroid: f32[K, 3] metres (NaN in empty rows).
      capacity: K; decimate: the working grid's factor (h = ceil(H / decimate));
        side: samples per box side; step: the normals' half-baseline in full-grid
        pixels. All static.

    Returns:
      f32[K, side * side, 8]: at sample (i, j) of row k, the full-grid pixel at box
      fraction ((i + 0.5) / side, (j + 0.5) / side) of the box scaled to the full grid:
      its offset from the centroid / XYZ_SCALE; its unit normal toward the sensor, n =
      (p[c + step] - p[c - step]) x (p[r + step] - p[r - step]); its height along n
      above the mean of those 4 neighbours / BUMP_SCALE (a floret's relief); and 1
      where the pixel's working pixel belongs to segment k and all of these are
      defined (else the sample is all 0).
    """
    h, w = xyz.shape[:2]
    d = decimate
    box = jnp.asarray(bbox_px, jnp.int32)
    box = jnp.stack([box[:, 0] * d, box[:, 1] * d, box[:, 2] * d + d - 1,
                     box[:, 3] * d + d - 1], -1)
    frac = (jnp.arange(side, dtype=jnp.float32) + 0.5) / side

    def axis(lo, hi, n):
        extent = (hi - lo + 1).astype(jnp.float32)
        idx = lo[:, None] + jnp.floor(frac[None, :] * extent[:, None]).astype(jnp.int32)
        return jnp.clip(idx, 0, n - 1)

    r = axis(box[:, 0], box[:, 2], h)
    c = axis(box[:, 1], box[:, 3], w)
    rr = jnp.broadcast_to(r[:, :, None], (capacity, side, side)).reshape(capacity, -1)
    cc = jnp.broadcast_to(c[:, None, :], (capacity, side, side)).reshape(capacity, -1)
    pts = jnp.asarray(xyz, jnp.float32)

    def at(dr, dc):
        return pts[jnp.clip(rr + dr, 0, h - 1), jnp.clip(cc + dc, 0, w - 1)]

    p = at(0, 0)
    right, left, down, up = at(0, step), at(0, -step), at(step, 0), at(-step, 0)
    n = jnp.cross(right - left, down - up)
    n = n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n = jnp.where(jnp.sum(n * p, -1, keepdims=True) > 0, -n, n)  # toward the sensor
    bump = jnp.sum((p - (right + left + down + up) / 4.0) * n, -1) / BUMP_SCALE
    lab = jnp.asarray(label, jnp.int32)[rr // d, cc // d]
    rows = jnp.arange(1, capacity + 1, dtype=jnp.int32)[:, None]
    ctr = jnp.asarray(centroid, jnp.float32)[:, None, :]  # NaN in empty rows: all left out
    feats = jnp.concatenate([(p - ctr) / XYZ_SCALE, n, bump[..., None],
                             jnp.ones_like(bump)[..., None]], -1)
    inside = (lab == rows) & jnp.isfinite(feats).all(-1)
    return jnp.where(inside[..., None], feats, 0.0)
