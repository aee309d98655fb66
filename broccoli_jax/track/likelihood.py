"""The observation model (thesis eqs. 5.10-5.11): a particle's weight is
1 / (1 + chi^2(VFH of the points in its box, the track's reference VFH)).

Every box is read on the same fixed grid of samples x samples pixels, whatever its
size, so the VFH of every particle of every track is one fixed-shape computation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from broccoli_jax.describe.vfh import chi_square, vfh_points
from broccoli_jax.detect.pipeline import vfh_features

__all__ = ["window_pixels", "window_features", "particle_weights", "window_centroid"]


def window_pixels(box, shape, samples: int):
    """Pixel grid of boxes: (rows i32[..., S*S], cols i32[..., S*S], inside bool[..., S*S]).

    Sample (a, b) of box (r0, c0, r1, c1) is the pixel nearest to
    (r0 + (a + 1/2) (r1 - r0 + 1) / S - 1/2, likewise for columns); samples off the
    frame are clipped onto it and marked outside.
    """
    h, w = shape
    box = jnp.asarray(box, jnp.float32)
    t = (jnp.arange(samples, dtype=jnp.float32) + 0.5) / samples
    r = box[..., 0:1] + t * (box[..., 2:3] - box[..., 0:1] + 1.0) - 0.5
    c = box[..., 1:2] + t * (box[..., 3:4] - box[..., 1:2] + 1.0) - 0.5
    r, c = jnp.round(r).astype(jnp.int32), jnp.round(c).astype(jnp.int32)
    rr = jnp.broadcast_to(r[..., :, None], r.shape + (samples,))
    cc = jnp.broadcast_to(c[..., None, :], c.shape[:-1] + (samples, samples))
    rr, cc = rr.reshape(rr.shape[:-2] + (-1,)), cc.reshape(cc.shape[:-2] + (-1,))
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    return jnp.clip(rr, 0, h - 1), jnp.clip(cc, 0, w - 1), inside


def _read(grids, box, samples):
    """The samples of boxes read from f32[H, W, 3] grids: f32[..., S*S, 3] each, NaN
    for samples off the frame.

    The grids are read side by side, as rows of 3 x len(grids) values, by one gather:
    a gather each for xyz and normals costs a tenth more of a tracker step (the bench's
    ``track_step_8x100``). Off-frame samples
    read a NaN row appended to the flattened grids, so whether a sample counts is
    decided by the gather alone. A mask computed from the boxes instead is cheap
    arithmetic that XLA's fusion copies into every consumer of the window; on the
    tracker's 115,200 samples a step that doubled the cost of their VFH. The gather's
    own NaN fill (``mode="fill"``) is such a mask too, and made a step half as fast
    again.
    """
    return _read_side(_side(grids), grids[0].shape[:2], box, samples)


def _side(grids):
    """f32[H * W + 1, 3 * len(grids)]: the grids side by side, one row per pixel, and a
    NaN row that off-frame samples read (``_read``)."""
    side = jnp.concatenate([jnp.asarray(g, jnp.float32).reshape(-1, 3) for g in grids], -1)
    return jnp.concatenate([side, jnp.full((1, side.shape[1]), jnp.nan, jnp.float32)])


def _read_side(side, shape, box, samples):
    """``_read`` from the ``_side`` rows of grids of ``shape`` (H, W)."""
    h, w = shape
    rr, cc, inside = window_pixels(box, (h, w), samples)
    idx = jnp.where(inside, rr * w + cc, h * w)
    rows = side.at[idx].get(mode="promise_in_bounds")
    return [rows[..., 3 * i:3 * i + 3] for i in range(side.shape[1] // 3)]


def _window(xyz, normals, box, samples):
    return _window_side(_side((xyz, normals)), xyz.shape[:2], box, samples)


def _window_side(side, shape, box, samples):
    p, n = _read_side(side, shape, box, samples)
    return p, n, jnp.isfinite(p).all(-1) & jnp.isfinite(n).all(-1)


def _features_side(side, shape, box, samples, viewpoint):
    p, n, ok = _window_side(side, shape, box, samples)
    sig = vfh_points(p, n, ok, viewpoint=viewpoint)
    return vfh_features(sig), ok.sum(-1)


def window_features(xyz, normals, box, *, samples: int, viewpoint=(0.0, 0.0, 0.0)):
    """VFH features (the detector's 263) of the points sampled in boxes f32[..., 4].

    Returns (f32[..., 263], i32[...] number of valid points read)."""
    return _features_side(_side((xyz, normals)), xyz.shape[:2], box, samples, viewpoint)


def window_centroid(xyz, box, *, samples: int):
    """f32[..., 3] mean of the valid points sampled in boxes (NaN if none), metres."""
    (p,) = _read((xyz,), box, samples)
    ok = jnp.isfinite(p).all(-1)
    s = jnp.where(ok[..., None], p, 0.0).sum(-2)
    n = ok.sum(-1)[..., None]
    return jnp.where(n > 0, s / jnp.maximum(n, 1), jnp.nan)


def particle_weights(xyz, normals, boxes, reference, *, samples: int, min_points: int,
                     power: float = 1.0, viewpoint=(0.0, 0.0, 0.0),
                     window_batch: int | None = None):
    """Eq. 5.10 for every particle: f32[T, P] = 1 / (1 + chi^2(H_particle, H_ref)).

    Args:
      xyz, normals: f32[H, W, 3] the frame (metres; unit normals).
      boxes: f32[T, P, 4] particle boxes. reference: f32[T, 263] each track's H_r.
      window_batch: None reads all T x P windows at once; an int reads about that many
        at a time in a ``lax.map`` (whole tracks when P is smaller, else pieces of one
        track's particles), meant to keep each batch's intermediates in the CPU's cache.

    Particles whose window holds fewer than ``min_points`` valid points weigh 0;
    ``power`` raises every weight to that power (1 = eq. 5.10).
    """
    side = _side((xyz, normals))  # built once, outside the batches' loop

    def one(args):  # boxes f32[G, Q, 4], references f32[G, 1, 263]
        b, ref = args
        feat, count = _features_side(side, xyz.shape[:2], b, samples, viewpoint)
        w = (1.0 + chi_square(feat, ref)) ** -power
        return jnp.where(count >= min_points, w, 0.0)

    t, p = boxes.shape[:2]
    if window_batch is None or t * p <= window_batch:
        # All T x P windows as one batch of rows, not a vmap over tracks: under vmap each
        # histogram scatter gains a batch index, and XLA's CPU backend builds the
        # [N, 2] index pairs in a concatenation fusion evaluated element by element,
        # with the pair features fused into it: 2 ms of operations in a 12 ms step, 6-8%
        # of its wall time (same outputs bit for bit). For the same reason the batches
        # below are cut by reshaping, not by ``lax.map``'s ``batch_size`` (a vmap).
        return one((boxes, reference[:, None]))
    if p >= window_batch:  # pieces of `size` particles of one track
        pieces = -(-p // window_batch)
        size = -(-p // pieces)
        b = jnp.pad(boxes, ((0, 0), (0, pieces * size - p), (0, 0)), mode="edge")
        b = b.reshape(t * pieces, 1, size, 4)
        r = jnp.repeat(reference, pieces, 0)[:, None, None]
        return jax.lax.map(one, (b, r)).reshape(t, pieces * size)[:, :p]
    # Whole tracks, in as few batches as window_batch allows, balanced (16 tracks of 100
    # particles go as 2 x 8, not 10 + 6 padded to 10); the last padded with copies.
    n = -(-t // (window_batch // p))
    per = -(-t // n)
    b = jnp.pad(boxes, ((0, n * per - t), (0, 0), (0, 0)), mode="edge").reshape(n, per, p, 4)
    r = jnp.pad(reference, ((0, n * per - t), (0, 0)), mode="edge").reshape(n, per, 1, -1)
    return jax.lax.map(one, (b, r)).reshape(n * per, p)[:t]
