"""The dominant plane of an organised cloud (a table) and the filter that
drops it: the support-plane removal that tabletop and bench scenes need before the
clusterings, since objects touch the plane and no depth edge cuts them from it.

Past the thesis, whose sphere filter (eq. 3.1) drops the soil by its distance. The
filter itself is eq. 3.1's quadric with A = 0: keep p when
``2 v^T p + c < 0`` with ``v = -n / 2`` and ``c = margin - d``, i.e. when the point lies
more than ``margin`` above the plane ``n . p + d = 0`` on the sensor's side.

The fit is RANSAC without randomness: a fixed set of pixel triples (small triangles
around Halton-sequence centres, so that most hypotheses fall on one surface) is the
same for every frame of a shape, so ``detect`` stays a pure function of its frame;
each triple's plane is scored by its inliers on a strided subgrid, and the best one
is refined by least squares (smallest eigenvector of its inliers' covariance) over
the full grid.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from broccoli_jax.geometry.fastmath import dot3, norm3
from broccoli_jax.geometry.filter import quadratic_filter
from broccoli_jax.geometry.surface import smallest_eigenpair

__all__ = ["Plane", "fit_plane", "plane_filter", "remove_support_plane", "soil_plane",
           "soil_filter"]


@struct.dataclass
class Plane:
    """A plane ``n . p + d = 0`` (metres), oriented so the sensor (the origin) is on its
    positive side: ``d >= 0``.

    Attributes:
      normal: f32[..., 3] unit normal.
      offset: f32[...] d, the sensor's distance to the plane.
      inliers: f32[...] share of the frame's points within the threshold of it.
      valid: bool[...] False when no hypothesis had three points (then the plane
        filter keeps every point).
    """

    normal: jnp.ndarray
    offset: jnp.ndarray
    inliers: jnp.ndarray
    valid: jnp.ndarray


def _halton(n: int, base: int) -> np.ndarray:
    out = np.zeros(n)
    for i in range(n):
        f, k, x = 1.0, i + 1, 0.0
        while k:
            f /= base
            x += f * (k % base)
            k //= base
        out[i] = x
    return out


def _triples(h: int, w: int, hypotheses: int, radius: float) -> np.ndarray:
    """i32[M, 3, 2] (row, col) pixel triples: equilateral triangles of circumradius
    ``radius`` px (or less, for small grids), turned by a Halton angle, around Halton
    centres."""
    rad = min(radius, max(min(h, w) / 4.0, 1.0))
    cy = _halton(hypotheses, 2) * (h - 1)
    cx = _halton(hypotheses, 3) * (w - 1)
    turn = _halton(hypotheses, 5) * 2 * np.pi
    ang = turn[:, None] + np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])[None]
    rows = np.clip(np.round(cy[:, None] + rad * np.sin(ang)), 0, h - 1)
    cols = np.clip(np.round(cx[:, None] + rad * np.cos(ang)), 0, w - 1)
    return np.stack([rows, cols], -1).astype(np.int32)


def _triple_planes(p):
    """The planes through point triples p f32[M, 3, 3]: (unit normal f32[M, 3], offset
    f32[M], bool[M] defined: finite and not collinear); 0 where undefined."""
    nrm = jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = norm3(nrm)
    ok = jnp.isfinite(length) & (length > 1e-12)
    nrm = jnp.where(ok[:, None], nrm / jnp.where(ok, length, 1.0)[:, None], 0.0)
    return nrm, jnp.where(ok, -dot3(nrm, p[:, 0]), 0.0), ok


def _inliers(xyz, finite, normal, offset, threshold):
    """bool[...]: the finite points within ``threshold`` metres of (normal, offset)."""
    return finite & (jnp.abs(dot3(xyz, normal) + offset) < threshold)


def _refit(xyz, finite, normal, offset, threshold):
    """Least-squares plane of the points within ``threshold`` of (normal, offset)."""
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    inl = _inliers(xyz, finite, normal, offset, threshold)
    n = jnp.maximum(jnp.sum(inl), 1).astype(jnp.float32)
    wx, wy, wz = (jnp.where(inl, c, 0.0) for c in (x, y, z))
    mean = jnp.stack([wx.sum(), wy.sum(), wz.sum()]) / n
    # Centred before the products: float32 sums of raw coordinates lose the
    # millimetre-scale spread across the plane.
    dx, dy, dz = (jnp.where(inl, c - m, 0.0) for c, m in zip((x, y, z), mean, strict=True))
    cov = jnp.stack([(dx * dx).sum(), (dx * dy).sum(), (dx * dz).sum(),
                     (dy * dy).sum(), (dy * dz).sum(), (dz * dz).sum()]) / n
    _, nrm = smallest_eigenpair(cov)
    return nrm, -jnp.dot(nrm, mean)


@functools.partial(jax.jit, static_argnames=("hypotheses", "radius", "stride", "refinements"))
def fit_plane(xyz, *, threshold: float = 0.01, hypotheses: int = 256, radius: float = 24.0,
              stride: int = 4, refinements: int = 2) -> Plane:
    """The plane with the most points within ``threshold`` metres of it.

    Args:
      xyz: f32[H, W, 3] points in the sensor frame, metres (NaN = no return). Batch
        with ``jax.vmap``.
      threshold: inlier distance, metres (Kinect noise at 1 m is a few mm); traced.
      hypotheses: number of pixel triples tried (fixed, not random: module docstring).
      radius: the triples' size in pixels; larger gives better-conditioned hypotheses,
        smaller ones fall on one surface more often.
      stride: hypotheses are scored on every ``stride``-th row and column.
      refinements: least-squares refits of the best hypothesis on its full-grid inliers.

    Returns:
      Plane, ``d >= 0``.
    """
    xyz = jnp.asarray(xyz, jnp.float32)
    h, w, _ = xyz.shape
    finite = jnp.isfinite(xyz).all(-1)
    tri = _triples(h, w, hypotheses, radius)
    p = xyz[tri[..., 0], tri[..., 1]]  # [M, 3, 3]
    nrm, off, ok = _triple_planes(p)

    sub = xyz[::stride, ::stride].reshape(-1, 3)
    sub_ok = finite[::stride, ::stride].ravel()
    # [M, N]: every hypothesis against every subgrid point.
    inl = _inliers(sub[None], sub_ok[None], nrm[:, None], off[:, None], threshold)
    score = jnp.where(ok, jnp.sum(inl, -1), -1)
    best = jnp.argmax(score)
    normal, offset = nrm[best], off[best]
    for _ in range(refinements):
        normal, offset = _refit(xyz, finite, normal, offset, threshold)
    count = jnp.sum(_inliers(xyz, finite, normal, offset, threshold))
    flip = offset < 0
    normal = jnp.where(flip, -normal, normal)
    offset = jnp.where(flip, -offset, offset)
    valid = ok.any()
    share = count / jnp.maximum(jnp.sum(finite), 1).astype(jnp.float32)
    return Plane(normal=normal, offset=offset, inliers=jnp.where(valid, share, 0.0), valid=valid)


def plane_filter(xyz, plane: Plane, *, margin: float):
    """Keeps the points more than ``margin`` metres above ``plane`` on the sensor's side;
    the others (the plane, everything beyond it) become NaN. An invalid plane keeps
    every point. The module docstring gives the quadric.

    Args:
      xyz: f32[H, W, 3]; plane: from ``fit_plane``; margin: metres.
    Returns:
      f32[H, W, 3].
    """
    v = jnp.where(plane.valid, -0.5 * plane.normal, 0.0)
    c = jnp.where(plane.valid, margin - plane.offset, -1.0)
    return quadratic_filter(xyz, jnp.zeros((3, 3)), v, c)


def remove_support_plane(xyz, *, margin: float = 0.01, hypotheses: int = 256):
    """``plane_filter(xyz, fit_plane(xyz, threshold=margin), margin=margin)``: the
    dominant plane and what lies beyond it dropped. Returns (xyz f32[H, W, 3], Plane)."""
    plane = fit_plane(xyz, threshold=margin, hypotheses=hypotheses)
    return plane_filter(xyz, plane, margin=margin), plane


# The soil's fit (``soil_plane``): hypotheses from the farthest share of the points
# (the soil, where any is visible), each scored by its inliers less BEYOND_WEIGHT times
# the points beyond it: a leaf's plane has the soil and the lower leaves beyond it, the
# soil's has nothing but noise.
SOIL_FAR_SHARE = 0.3
SOIL_THRESHOLD = 0.02  # m: furrows and clods
BEYOND_WEIGHT = 4.0
SOIL_RADIUS = 12.0  # px: the hypotheses' triangles


@functools.partial(jax.jit, static_argnames=("hypotheses", "stride"))
def soil_plane(xyz, *, far_share: float = SOIL_FAR_SHARE, threshold: float = SOIL_THRESHOLD,
               hypotheses: int = 512, stride: int = 4) -> Plane:
    """The soil under a crop seen from above, frame by frame (so it follows the camera's
    height and tilt): pixel-triple planes (``fit_plane``'s) through the ``far_share`` of
    the points farthest from the sensor (a range quantile), scored on every
    ``stride``-th row and column by their inliers within ``threshold`` metres less
    ``BEYOND_WEIGHT`` x the points farther than ``threshold`` beyond them; the best
    refitted by least squares on its far inliers. ``far_share`` and ``threshold`` are
    traced.

    Args:
      xyz: f32[H, W, 3] points in the sensor frame, metres (NaN = no return).
    Returns:
      Plane (``d >= 0``: the sensor's height above the soil along its normal).
    """
    xyz = jnp.asarray(xyz, jnp.float32)
    h, w, _ = xyz.shape
    finite = jnp.isfinite(xyz).all(-1)
    rng = norm3(xyz)
    cut = jnp.nanquantile(rng[::stride, ::stride], 1.0 - far_share)
    far = finite & (rng >= cut)
    # Triangles centred on far points (Halton positions in their raster list), so that
    # a frame whose soil shows in a few patches still gets hypotheses on it.
    far_px = jnp.nonzero(far.ravel(), size=h * w, fill_value=0)[0]
    n_far = jnp.maximum(jnp.sum(far), 1)
    pick = far_px[jnp.floor(jnp.asarray(_halton(hypotheses, 7), jnp.float32) * n_far)
                  .astype(jnp.int32)]
    cy, cx = jnp.divmod(pick, w)
    ang = jnp.asarray(_halton(hypotheses, 5) * 2 * np.pi)[:, None] + jnp.asarray(
        [0.0, 2 * np.pi / 3, 4 * np.pi / 3])[None]
    rows = jnp.clip(jnp.round(cy[:, None] + SOIL_RADIUS * jnp.sin(ang)), 0, h - 1).astype(jnp.int32)
    cols = jnp.clip(jnp.round(cx[:, None] + SOIL_RADIUS * jnp.cos(ang)), 0, w - 1).astype(jnp.int32)
    p = xyz[rows, cols]
    ok = far[rows, cols].all(-1)
    nrm, off, defined = _triple_planes(p)
    ok = ok & defined
    # Orient each toward the sensor (d >= 0): a point beyond has n . p + d < 0.
    sign = jnp.where(off < 0, -1.0, 1.0)
    nrm, off = nrm * sign[:, None], off * sign
    sub = xyz[::stride, ::stride].reshape(-1, 3)
    sub_ok = finite[::stride, ::stride].ravel()
    dist = dot3(sub[None], nrm[:, None]) + off[:, None]  # [M, N] signed, + toward the sensor
    inl = jnp.sum(sub_ok & (jnp.abs(dist) < threshold), -1)
    beyond = jnp.sum(sub_ok & (dist < -threshold), -1)
    score = jnp.where(ok, inl - BEYOND_WEIGHT * beyond, -jnp.inf)
    best = jnp.argmax(score)
    normal, offset = _refit(xyz, far, nrm[best], off[best], threshold)
    flip = offset < 0
    normal, offset = jnp.where(flip, -normal, normal), jnp.where(flip, -offset, offset)
    valid = ok.any()
    count = jnp.sum(_inliers(xyz, finite, normal, offset, threshold))
    share = count / jnp.maximum(jnp.sum(finite), 1).astype(jnp.float32)
    return Plane(normal=normal, offset=offset, inliers=jnp.where(valid, share, 0.0), valid=valid)


def soil_filter(xyz, *, margin: float = 0.03, far_share: float = SOIL_FAR_SHARE,
                threshold: float = SOIL_THRESHOLD, hypotheses: int = 512):
    """Past the thesis's fixed sphere (eq. 3.1): drops the soil found in this frame
    (``soil_plane``) and everything within ``margin`` metres above it or beyond it, so
    a camera carried higher or tilted keeps the crop. Returns (xyz f32[H, W, 3], the
    soil Plane)."""
    plane = soil_plane(xyz, far_share=far_share, threshold=threshold, hypotheses=hypotheses)
    return plane_filter(xyz, plane, margin=margin), plane
