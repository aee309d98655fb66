"""Fixed-capacity segment tables: per-segment size, centroid and boxes, with a valid mask."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from broccoli_jax.types import shape_repr

__all__ = ["Segments", "segment_table"]


@struct.dataclass
class Segments:
    """Segments of one frame, capacity K (static).

    Attributes:
      label: i32[H, W]; 0 = no segment, k in 1..K = row k - 1 of the table.
      size: i32[K] points per segment (0 in unused rows).
      centroid: f32[K, 3] mean xyz in metres (NaN in unused rows).
      bbox: f32[K, 2, 3] min and max corner of the axis-aligned 3D box, metres.
      bbox_px: i32[K, 4] image box (row0, col0, row1, col1), inclusive.
      valid: bool[K] the row holds a segment.
      dropped: i32 segments that passed the size filter but did not fit in K rows.
    """

    def __repr__(self) -> str:
        return shape_repr(self)

    label: jnp.ndarray
    size: jnp.ndarray
    centroid: jnp.ndarray
    bbox: jnp.ndarray
    bbox_px: jnp.ndarray
    valid: jnp.ndarray
    dropped: jnp.ndarray


def segment_table(label, xyz, *, capacity: int, min_size: int = 1,
                  max_size: int | None = None) -> Segments:
    """Builds the table of the segments in ``label``, keeping sizes in [min_size, max_size].

    Segments are renumbered 1..K' in the order of their old labels; those filtered out
    by size, or beyond ``capacity``, leave the label map (label 0).

    Args:
      label: i32[H, W], 0 = none, 1..N segments (as ``label_components`` returns).
      xyz: f32[H, W, 3] points (finite wherever label > 0).
      capacity: static number of table rows K.
      min_size, max_size: static size filter in points (inclusive).
    """
    label = jnp.asarray(label, jnp.int32)
    h, w = label.shape
    n = h * w
    flat = label.ravel()
    size_all = jnp.zeros(n + 1, jnp.int32).at[flat].add(1)
    ok = (size_all >= min_size) & (jnp.arange(n + 1) > 0)
    if max_size is not None:
        ok &= size_all <= max_size
    new_id = jnp.where(ok, jnp.cumsum(ok.astype(jnp.int32)), 0)
    kept = new_id[flat]
    dropped = jnp.maximum(jnp.sum(ok) - capacity, 0)
    kept = jnp.where(kept <= capacity, kept, 0)
    seg = jnp.where(kept > 0, kept - 1, capacity)  # row in the table; `capacity` = discard

    ones = (kept > 0).astype(jnp.int32)
    size = jax.ops.segment_sum(ones, seg, num_segments=capacity + 1)[:capacity]
    pts = jnp.asarray(xyz, jnp.float32).reshape(n, 3)
    pts0 = jnp.where((kept > 0)[:, None], pts, 0.0)
    # Centre before summing: float32 sums of ~100k points lose millimetres otherwise.
    first = jax.ops.segment_min(jnp.where((kept > 0)[:, None], pts, jnp.inf), seg,
                                num_segments=capacity + 1)[:capacity]
    ref = jnp.where(jnp.isfinite(first), first, 0.0)
    local = jnp.where((kept > 0)[:, None], pts0 - ref[jnp.minimum(seg, capacity - 1)], 0.0)
    sums = jax.ops.segment_sum(local, seg, num_segments=capacity + 1)[:capacity]
    valid = size > 0
    centroid = jnp.where(valid[:, None], ref + sums / jnp.maximum(size, 1)[:, None], jnp.nan)
    hi = jax.ops.segment_max(jnp.where((kept > 0)[:, None], pts, -jnp.inf), seg,
                             num_segments=capacity + 1)[:capacity]
    bbox = jnp.where(valid[:, None, None], jnp.stack([first, hi], 1), jnp.nan)
    rows, cols = jnp.divmod(jnp.arange(n, dtype=jnp.int32), w)
    rc = jnp.stack([rows, cols], -1)
    big = jnp.int32(2**30)
    lo_px = jax.ops.segment_min(jnp.where((kept > 0)[:, None], rc, big), seg,
                                num_segments=capacity + 1)[:capacity]
    hi_px = jax.ops.segment_max(jnp.where((kept > 0)[:, None], rc, -1), seg,
                                num_segments=capacity + 1)[:capacity]
    bbox_px = jnp.where(valid[:, None], jnp.concatenate([lo_px, hi_px], -1), -1)
    return Segments(label=kept.reshape(h, w), size=size, centroid=centroid, bbox=bbox,
                    bbox_px=bbox_px, valid=valid, dropped=dropped)
