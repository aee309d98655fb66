"""Organised edges, as PCL's OrganizedEdgeFromNormals: the boundaries OES grows within.

They live in segment/ because their hysteresis is a connected-components pass.

Label bits per pixel: 1 NaN boundary, 2 occluding, 4 occluded, 8 high curvature.

Depth edges (PCL's OrganizedEdgeBase): for a point whose 8 neighbours all have depth,
the neighbour difference ``|z| - |z_k|`` of largest magnitude is a discontinuity when
it exceeds ``depth_discontinuity * |z|``: positive means the point lies behind its
neighbour (occluded), negative in front (occluding). When some neighbours are NaN, PCL
walks from the point along the mean direction of its NaN neighbours, across the hole,
up to ``max_search_neighbors - 1`` steps, for the first point with depth: found, the same
test applies against it; not found (or the walk leaves the image), the point is a NaN
boundary. The outermost rows and columns are never labelled.

High-curvature edges (PCL's ``Edge::canny`` on the normals' x and y images): 3 x 3
Gaussian (sigma 1), Sobel x on n_x and Sobel y on n_y, non-maximum suppression along
the gradient direction quantised to 0/45/90/135 degrees, and hysteresis between
``canny_low`` and ``canny_high`` with 8-connected tracing.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax.geometry.fastmath import computed_once, in_turn_on_cpu, max_of, min_of
from broccoli_jax.geometry.surface import shift
from broccoli_jax.segment.propagate import compact_positions, connected_to_seeds

__all__ = ["organized_edges", "NAN_BOUNDARY", "OCCLUDING", "OCCLUDED", "HIGH_CURVATURE"]

NAN_BOUNDARY, OCCLUDING, OCCLUDED, HIGH_CURVATURE = 1, 2, 4, 8
# PCL's neighbour order: (dx, dy) = W, NW, N, NE, E, SE, S, SW.
_DIRS = ((-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1))


def _depth_edges(z, depth_discontinuity, max_search_neighbors):
    h, w = z.shape
    fin = jnp.isfinite(z)
    absz = jnp.abs(z)
    nbs = [shift(z, dy, dx, jnp.nan) for dx, dy in _DIRS]
    rows = jnp.arange(h)[:, None]
    cols = jnp.arange(w)[None, :]
    inner = (rows >= 1) & (rows < h - 1) & (cols >= 1) & (cols < w - 1) & fin

    # All neighbours valid: the dominant depth difference.
    diff = [absz - jnp.abs(n) for n in nbs]
    dmin, dmax = min_of(diff), max_of(diff)
    dominant = jnp.where(jnp.abs(dmin) > jnp.abs(dmax), dmin, dmax)

    # Some neighbours NaN: walk toward them, across the hole, for a corresponding point.
    # Sums over the eight neighbour planes written out, not over a stack of them: XLA's
    # CPU backend evaluates the stack's concatenation element by element, the eight
    # shifted reads fused in (3 ms of the detector on a 512 x 424 frame).
    invalid = [~jnp.isfinite(n) for n in nbs]
    count = functools.reduce(jnp.add, [v.astype(jnp.int32) for v in invalid])
    steps = list(zip(invalid, _DIRS, strict=True))
    sum_dx = functools.reduce(jnp.add, [jnp.where(v, d[0], 0) for v, d in steps])
    sum_dy = functools.reduce(jnp.add, [jnp.where(v, d[1], 0) for v, d in steps])
    fdx = sum_dx / jnp.maximum(count, 1).astype(jnp.float32)
    fdy = sum_dy / jnp.maximum(count, 1).astype(jnp.float32)
    need = inner & (count > 0)

    # The walk only concerns points next to a NaN (a few percent of a frame), and most
    # of them find a point within a few steps: walk a compacted list of them (the whole
    # grid when there are too many) for the first steps, then a shorter list of the
    # points still walking. Walking all of them the full max_search_neighbors - 1 steps
    # cost the edges twice their time, for the few hundred points that never find one.
    # (Under vmap a switch runs every branch: the lists add little beside the grid's
    # walk.)
    def walk(r0, c0, dx, dy, active, corr, first, last):
        def step(state):
            s, corr, active = state
            sf = s.astype(jnp.float32)
            r = r0 + jnp.floor(dy * sf).astype(jnp.int32)
            c = c0 + jnp.floor(dx * sf).astype(jnp.int32)
            out = (r < 0) | (r >= h) | (c < 0) | (c >= w)
            zz = z[jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)]
            hit = active & ~out & jnp.isfinite(zz)
            corr = jnp.where(hit, jnp.abs(zz), corr)
            return s + 1, corr, active & ~out & ~hit

        def cond(state):
            return (state[0] < last) & jnp.any(state[2])

        return jax.lax.while_loop(cond, step, (jnp.int32(first), corr, active))[1:]

    def phase(corr, active, first, last):
        """Steps first..last-1 of the points still ``active`` (bool[H, W]), walked as the
        shortest list that holds them (or as the grid)."""
        def compact(cap):
            def run(_):
                flat = compact_positions(active, cap)
                ok = jnp.arange(cap) < walking
                got, still = walk(flat // w, flat % w, fdx.ravel()[flat], fdy.ravel()[flat],
                                  ok, jnp.full((cap,), jnp.nan, jnp.float32), first, last)
                at = jnp.where(ok, flat, h * w)
                return (corr.ravel().at[at].set(got, mode="drop").reshape(h, w),
                        jnp.zeros(h * w, bool).at[at].set(still, mode="drop").reshape(h, w))
            return run

        def full(_):
            return walk(rows + 0 * cols, cols + 0 * rows, fdx, fdy, active, corr, first, last)

        walking = jnp.sum(active)
        caps = sorted({max(h * w // d, 1) for d in (256, 64, 16)})
        branch = sum((walking > c).astype(jnp.int32) for c in caps)
        return jax.lax.switch(branch, [compact(c) for c in caps] + [full], None)

    first_steps = min(4, max_search_neighbors - 1)
    corr = jnp.full((h, w), jnp.nan, jnp.float32)
    corr, active = phase(corr, need, 1, first_steps + 1)
    if first_steps + 1 < max_search_neighbors:
        corr, _ = phase(corr, active, first_steps + 1, max_search_neighbors)
    found = jnp.isfinite(corr)
    dist = jnp.where(count > 0, absz - corr, dominant)
    usable = inner & ((count == 0) | found)
    jump = usable & (jnp.abs(dist) > depth_discontinuity * absz)
    label = jnp.where(jump & (dist > 0), OCCLUDED, 0) | jnp.where(jump & (dist <= 0), OCCLUDING, 0)
    label = label | jnp.where(inner & (count > 0) & ~found, NAN_BOUNDARY, 0)
    return label.astype(jnp.int32)


def _conv3(a, k):
    """3 x 3 correlation, edge-clamped borders (NaN propagates, as in PCL)."""
    p = jnp.pad(a, 1, mode="edge")
    h, w = a.shape
    out = jnp.zeros_like(a)
    for i in range(3):
        for j in range(3):
            if k[i][j] != 0:
                out = out + jnp.float32(k[i][j]) * p[i:i + h, j:j + w]
    return out


_G = np.exp(-(np.arange(-1, 2)[:, None] ** 2 + np.arange(-1, 2)[None] ** 2) / 2.0)
_GAUSS = (_G / _G.sum()).tolist()
_SOBEL_X = [[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]]
_SOBEL_Y = [[-1, -2, -1], [0, 0, 0], [1, 2, 1]]


def canny_sectors(mx, my):
    """PCL's Canny direction sectors of gradients (mx, my): four bool arrays, for the
    angle ``atan2(my, mx)`` in degrees: 0 where |angle| <= 22.5 or >= 157.5, 90 where
    67.5 <= |angle| <= 112.5, 45 and 135 the diagonals between (by the signs).

    Decided by comparing |my| with tan(22.5) |mx| and tan(67.5) |mx|: the same sectors
    without an arctangent per pixel (XLA's CPU atan2 is scalar). NaN gradients fall in
    none."""
    ax, ay = jnp.abs(mx), jnp.abs(my)
    d0 = ay <= np.float32(np.tan(np.pi / 8)) * ax
    d90 = ~d0 & (ay >= np.float32(np.tan(3 * np.pi / 8)) * ax)  # ~d0: the origin is 0
    between = ~d0 & ~d90
    d45 = between & (((mx > 0) & (my > 0)) | ((mx < 0) & (my < 0)))
    d135 = between & (((mx > 0) & (my < 0)) | ((mx < 0) & (my > 0)))
    return d0, d45, d90, d135


def _curvature_edges(normals, low, high):
    nx, ny = normals[..., 0], normals[..., 1]
    h, w = nx.shape
    mx = _conv3(_conv3(nx, _GAUSS), _SOBEL_X)
    my = _conv3(_conv3(ny, _GAUSS), _SOBEL_Y)
    mag = jnp.sqrt(mx * mx + my * my)
    d0, d45, d90, d135 = canny_sectors(mx, my)

    def nbr(dy, dx):
        return shift(mag, dy, dx, jnp.nan)

    keep = (d0 & (mag >= nbr(0, -1)) & (mag >= nbr(0, 1))) \
        | (d45 & (mag >= nbr(-1, -1)) & (mag >= nbr(1, 1))) \
        | (d90 & (mag >= nbr(-1, 0)) & (mag >= nbr(1, 0))) \
        | (d135 & (mag >= nbr(-1, 1)) & (mag >= nbr(1, -1)))
    rows = jnp.arange(h)[:, None]
    cols = jnp.arange(w)[None, :]
    inner = (rows >= 1) & (rows < h - 1) & (cols >= 1) & (cols < w - 1)
    # Evaluated once: XLA would recompute the sectors and neighbour tests in each of the
    # maxima's four consumers.
    maxima = computed_once(jnp.where(inner & keep & (mag >= low), mag, 0.0))
    cand = maxima > 0
    return jnp.where(connected_to_seeds(cand, maxima >= high), HIGH_CURVATURE,
                     0).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("depth_discontinuity", "max_search_neighbors",
                                             "canny_low", "canny_high"))
def organized_edges(xyz, normals=None, *, depth_discontinuity: float = 0.02,
                    max_search_neighbors: int = 50, canny_low: float = 0.4,
                    canny_high: float = 1.1):
    """Edge labels of an organised cloud (bits: 1 NaN boundary, 2 occluding, 4 occluded,
    8 high curvature; PCL's defaults).

    Args:
      xyz: f32[H, W, 3] (NaN = no return).
      normals: optional f32[H, W, 3]; with it, high-curvature edges are found too.
    Returns:
      i32[H, W] label bits. Batch with ``jax.vmap``; on CPU the batch's frames run in
      turn (a loop), which is faster there than batching this stage.
    """
    def labels(xyz, *normal):
        label = _depth_edges(xyz[..., 2], depth_discontinuity, max_search_neighbors)
        if normal:
            label = label | _curvature_edges(normal[0], canny_low, canny_high)
        return label

    args = (jnp.asarray(xyz, jnp.float32),)
    if normals is not None:
        args += (jnp.asarray(normals, jnp.float32),)
    # Under vmap on CPU, frames in turn, as ``evaluate.frames_program`` takes them:
    # batched, the walk's and the hysteresis's switches run every branch and their
    # loops until the slowest frame ends, many times one frame's time.
    labels = in_turn_on_cpu(labels)
    # Evaluated once: the clusterings read the labels at several offsets and in every
    # level of their prefix scans, and XLA would recompute them in each.
    return computed_once(labels(*args))
