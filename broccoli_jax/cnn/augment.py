"""Data augmentation of chapter 4 (thesis §4.3.3), jit-compatible, driven by a key.

Rotation: the grid is turned by one random angle in [-180, 180] degrees about the
principal point, and the points and normals with it about the optical axis, so that
every point still projects onto the pixel that now holds it (exact for a pinhole camera
with ``fx == fy`` whose principal point is the rotation centre, as the Kinect v2 model
here; grid positions are taken by nearest neighbour, so within a pixel). Pixels whose
source falls off the grid become no-return (NaN, label 0).

Translation: the points (not the grid) are shifted by one random offset per axis, drawn
uniformly in ``[-range / 2, range / 2]`` of that axis's extent in the frame. The thesis
says "a random value between its minimum and maximum on every axis"; centring the
interval keeps the mean position where it was.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["rotate", "translate", "augment"]


def rotate(xyz, normals, label, angle, *, center=None):
    """Turns the grid and, consistently, its points and normals by ``angle``.

    Args:
      xyz, normals: f32[H, W, 3] (NaN = none); label: i32[H, W].
      angle: f32[] radians, counter-clockwise in (column, row) = (x, y) coordinates.
      center: (row, col) of the rotation; default (H / 2, W / 2), the principal point of
        ``types.KINECT_V2``.
    Returns:
      (xyz, normals, label) of the same shapes.
    """
    h, w = label.shape
    cy, cx = (h / 2.0, w / 2.0) if center is None else center
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    rows = jnp.arange(h, dtype=jnp.float32)[:, None] - cy
    cols = jnp.arange(w, dtype=jnp.float32)[None, :] - cx
    # Inverse mapping: the pixel a destination pixel reads from is R(-angle) of it.
    src_c = jnp.round(cos * cols + sin * rows + cx).astype(jnp.int32)
    src_r = jnp.round(-sin * cols + cos * rows + cy).astype(jnp.int32)
    inside = (src_r >= 0) & (src_r < h) & (src_c >= 0) & (src_c < w)
    src_r, src_c = jnp.clip(src_r, 0, h - 1), jnp.clip(src_c, 0, w - 1)

    def turn(v):
        v = v[src_r, src_c]
        x, y = v[..., 0], v[..., 1]
        v = jnp.stack([cos * x - sin * y, sin * x + cos * y, v[..., 2]], -1)
        return jnp.where(inside[..., None], v, jnp.nan)

    return turn(xyz), turn(normals), jnp.where(inside, label[src_r, src_c], 0)


def translate(xyz, offset_fraction):
    """Shifts the points by ``offset_fraction * range`` per axis.

    Args:
      xyz: f32[H, W, 3] (NaN = none); offset_fraction: f32[3] in [-1/2, 1/2].
    """
    fin = jnp.isfinite(xyz).all(-1, keepdims=True)
    lo = jnp.min(jnp.where(fin, xyz, jnp.inf), (0, 1))
    hi = jnp.max(jnp.where(fin, xyz, -jnp.inf), (0, 1))
    span = jnp.where(jnp.isfinite(hi - lo), hi - lo, 0.0)
    return jnp.where(fin, xyz + offset_fraction * span, xyz)


def augment(key, xyz, normals, label, *, rotation: bool = True, translation: bool = True):
    """One random rotation and translation of a frame (thesis §4.3.3).

    Args:
      key: PRNG key.
      xyz, normals: f32[H, W, 3]; label: i32[H, W]. vmap over a batch with a split key.
    Returns:
      (xyz, normals, label).
    """
    k_rot, k_move = jax.random.split(key)
    if rotation:
        angle = jax.random.uniform(k_rot, (), minval=-jnp.pi, maxval=jnp.pi)
        xyz, normals, label = rotate(xyz, normals, label, angle)
    if translation:
        xyz = translate(xyz, jax.random.uniform(k_move, (3,), minval=-0.5, maxval=0.5))
    return xyz, normals, label
