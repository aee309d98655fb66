"""Viewpoint Feature Histograms for every segment at once (thesis §3.1.2.3), and the
chi-square histogram distance (thesis eq. 5.11).

Layout (PCL's VFHSignature308): bins 0-44 f1 (the angle of the point normal in the
Darboux frame), 45-89 f2, 90-134 f3, 135-179 the distance f4 (empty unless
``size_component``, PCL's default and the thesis's 263 used bins), 180-307 the
viewpoint component. Each pair is (segment centroid with the mean of the segment's
normals, unnormalised as in PCL) and one point of the segment; f-blocks add
100 / (n - 1) per point, the viewpoint block 100 / n (PCL's bin normalisation).

f2 and f3 are cosines in [-1, 1] and are binned as ``floor(45 (f + 1) / 2)``, as in
PCL <= 1.10.0 (the version family the thesis used). PCL >= 1.10.1 bins them with the f1
formula, so only bins 15-29 of those blocks fill; ``pcl_regression=True`` reproduces
that, for cross-checks against new PCL builds.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax.geometry.fastmath import atan2, computed_once, stack_last

__all__ = ["vfh", "vfh_points", "soft_bins", "chi_square", "VFH_SIZE", "BLOCKS"]

VFH_SIZE = 308
BLOCKS = {"f1": slice(0, 45), "f2": slice(45, 90), "f3": slice(90, 135), "f4": slice(135, 180),
          "viewpoint": slice(180, 308)}


def _safe_norm(x, y, z):
    """sqrt(x^2 + y^2 + z^2) with a zero (not NaN) gradient at the origin."""
    r2 = x * x + y * y + z * z
    return jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)


def _pair_features(c, nc, p, n):
    """PCL's computePairFeatures between (c, nc) and (p, n), each given as its (x, y, z)
    component planes of one shape (or broadcasting to it).

    Returns (f1, f2, f3, f4, ok) where ok is False where PCL skips the pair. Written on
    the components separately: a trailing axis of 3 does not vectorise.
    """
    cx, cy, cz = c
    mx, my, mz = nc
    nx, ny, nz = n
    dx, dy, dz = p[0] - cx, p[1] - cy, p[2] - cz
    f4 = _safe_norm(dx, dy, dz)
    safe4 = jnp.where(f4 > 0, f4, 1.0)
    angle1 = (mx * dx + my * dy + mz * dz) / safe4
    angle2 = (nx * dx + ny * dy + nz * dz) / safe4
    # PCL: acos|angle1| > acos|angle2|; acos is decreasing on [0, 1], so compare the
    # clipped cosines instead (the same test, without two arccos per point).
    swap = jnp.minimum(jnp.abs(angle1), 1.0) < jnp.minimum(jnp.abs(angle2), 1.0)
    # Use as the frame's origin the one whose normal is more aligned with the line.
    ux, uy, uz = (jnp.where(swap, a, b) for a, b in ((nx, mx), (ny, my), (nz, mz)))
    ox, oy, oz = (jnp.where(swap, a, b) for a, b in ((mx, nx), (my, ny), (mz, nz)))
    sign = jnp.where(swap, -1.0, 1.0)
    dx, dy, dz = sign * dx, sign * dy, sign * dz
    f3 = jnp.where(swap, -angle2, angle1)
    vx, vy, vz = dy * uz - dz * uy, dz * ux - dx * uz, dx * uy - dy * ux
    v_norm = _safe_norm(vx, vy, vz)
    inv = 1.0 / jnp.where(v_norm > 0, v_norm, 1.0)
    vx, vy, vz = vx * inv, vy * inv, vz * inv
    wx, wy, wz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    f2 = vx * ox + vy * oy + vz * oz
    y, x = wx * ox + wy * oy + wz * oz, ux * ox + uy * oy + uz * oz
    nz = x * x + y * y > 0  # arctan2's gradient at (0, 0) is NaN (masked points)
    f1 = jnp.where(nz, atan2(jnp.where(nz, y, 0.0), jnp.where(nz, x, 1.0)), 0.0)
    return f1, f2, f3, f4, (f4 > 0) & (v_norm > 0)


def _bin(x, bins):
    return jnp.clip(jnp.floor(x * bins).astype(jnp.int32), 0, bins - 1)


def soft_bins(x, bins: int, temperature: float):
    """f32[..., bins] kernel-density bin weights of values x in [0, 1] (each row sums
    to 1): a Gaussian of width ``temperature`` (in bins) around x * bins, normalised
    over the bin centres. As the temperature goes to 0 it becomes the one-hot of
    ``floor(x * bins)`` clipped to the bins, the hard histogram's bin."""
    centres = jnp.arange(bins, dtype=jnp.float32) + 0.5
    z = (x[..., None] * bins - centres) / temperature
    return jax.nn.softmax(-0.5 * z * z, axis=-1)


@functools.partial(jax.jit, static_argnames=("capacity", "pcl_regression", "pcl_viewpoint"))
def vfh(xyz, normals, label, *, capacity: int, viewpoint=(0.0, 0.0, 0.0),
        pcl_regression: bool = False, pcl_viewpoint: bool = True,
        temperature: float | None = None):
    """VFH signatures of segments 1..capacity of ``label``, all at once (segment sums).

    Only points with a finite normal count (as PCL is given them). Rows of segments
    with fewer than two such points are zero.

    Args:
      xyz: f32[H, W, 3] points (metres).
      normals: f32[H, W, 3] unit normals (NaN where undefined).
      label: i32[H, W], 0 = none, k = segment k (as in a Segments table).
      capacity: static number of segments K.
      viewpoint: sensor position (metres).
      pcl_regression: bin f2/f3 as PCL >= 1.10.1 does (see the module docstring).
      pcl_viewpoint: as every PCL version, normalise the centroid-to-viewpoint direction
        as the homogeneous 4-vector (v - c, -1), which shortens it by |v - c| /
        sqrt(|v - c|^2 + 1) and squeezes the viewpoint block toward its middle. On by
        default: the thesis's SVM was trained on such features. False uses the unit
        direction.
      temperature: None for PCL's hard histogram (piecewise constant in the points: its
        gradient is zero); a width in bins for the soft histogram of ``soft_bins``,
        which is differentiable in the points and tends to the hard one as the
        temperature goes to 0.

    Returns:
      f32[K, 308].
    """
    xyz = jnp.asarray(xyz, jnp.float32).reshape(-1, 3)
    nrm = jnp.asarray(normals, jnp.float32).reshape(-1, 3)
    lab = jnp.asarray(label, jnp.int32).ravel()
    use = (lab > 0) & (lab <= capacity) & jnp.isfinite(nrm).all(-1) & jnp.isfinite(xyz).all(-1)
    seg = jnp.where(use, lab - 1, capacity)  # row `capacity` collects the unused points
    k1 = capacity + 1
    n = jax.ops.segment_sum(use.astype(jnp.float32), seg, num_segments=k1)
    p0 = jnp.where(use[:, None], xyz, 0.0)
    n0 = jnp.where(use[:, None], nrm, 0.0)
    centroid = jax.ops.segment_sum(p0, seg, num_segments=k1) / jnp.maximum(n, 1)[:, None]
    mean_normal = jax.ops.segment_sum(n0, seg, num_segments=k1) / jnp.maximum(n, 1)[:, None]

    incr_f = jnp.where(n > 1, 100.0 / jnp.maximum(n - 1, 1), 0.0)
    incr_v = jnp.where(n > 1, 100.0 / jnp.maximum(n, 1), 0.0)
    return _histogram(_planes(centroid), _planes(mean_normal), incr_f, incr_v, _planes(p0),
                      _planes(n0), use, seg, k1, lambda row: row[seg], viewpoint=viewpoint,
                      pcl_regression=pcl_regression, pcl_viewpoint=pcl_viewpoint,
                      temperature=temperature)[:capacity]


def _planes(v):
    """The (x, y, z) component planes of f32[..., 3]."""
    return v[..., 0], v[..., 1], v[..., 2]


def _histogram(centroid, mean_normal, incr_f, incr_v, p0, n0, use, seg, rows, at_point, *,
               viewpoint, pcl_regression, pcl_viewpoint, temperature=None):
    """f32[rows, 308]: point i (component planes p0, n0 of some shape S, counted where
    use[i]) adds to row seg[i] (i32 broadcasting to S), paired with that row's centroid
    and mean normal (component planes f32[rows] each), by that row's increments
    (f32[rows]); into one bin per block, or spread by ``soft_bins`` when a temperature
    is given. ``at_point`` maps a per-row f32[rows] to its value at every point: a
    gather by ``seg`` for segments of a grid, a broadcast for equal-sized sets."""
    c = tuple(at_point(x) for x in centroid)
    nc = tuple(at_point(x) for x in mean_normal)
    f1, f2, f3, _, ok = _pair_features(c, nc, p0, n0)
    ok = ok & use
    u1 = (f1 + jnp.pi) / (2 * jnp.pi)
    if pcl_regression:
        u2, u3 = (f2 + jnp.pi) / (2 * jnp.pi), (f3 + jnp.pi) / (2 * jnp.pi)
    else:
        u2, u3 = (f2 + 1.0) * 0.5, (f3 + 1.0) * 0.5
    # The viewpoint direction is per row (few values): computed on f32[rows, 3] with
    # ``jnp.sum`` as before the planes, so ``vfh``'s segment histograms stay the same
    # bit for bit (written out on planes, its 3-term sum rounded differently), and
    # materialised once so that the stack is not fused into every point's use of it.
    vp = jnp.asarray(viewpoint, jnp.float32) - stack_last(centroid)
    norm2 = jnp.sum(vp * vp, -1, keepdims=True) + (1.0 if pcl_viewpoint else 0.0)
    vp = computed_once(vp / jnp.sqrt(jnp.maximum(norm2, 1e-24)))
    vs = tuple(at_point(x) for x in _planes(vp))
    alpha = (n0[0] * vs[0] + n0[1] * vs[1] + n0[2] * vs[2] + 1.0) * 0.5
    inc_f = jnp.where(ok, at_point(incr_f), 0.0)
    inc_v = jnp.where(use, at_point(incr_v), 0.0)
    seg = jnp.broadcast_to(seg, use.shape).ravel()
    if temperature is not None:
        f = [soft_bins(u, 45, temperature) * inc_f[..., None] for u in (u1, u2, u3)]
        dense = jnp.concatenate(f + [jnp.zeros_like(f[0]),
                                     soft_bins(alpha, 128, temperature) * inc_v[..., None]], -1)
        return jax.ops.segment_sum(dense.reshape(-1, VFH_SIZE), seg, num_segments=rows)
    # One scatter per block into its own table, not one into the flattened 308 with
    # the four bin indices stacked: XLA's CPU backend evaluates a stack of four chains
    # element by element (a select among them), which cost as much as the pair
    # features themselves on the tracker's windows. Each bin still receives its points
    # in the same order (the outputs were equal bit for bit on a tracker step's 800
    # windows, and the PCL and float64-loop tests pass unchanged).
    blocks = [jnp.zeros(rows * bins, jnp.float32).at[seg * bins + _bin(u, bins).ravel()]
              .add(inc.ravel()).reshape(rows, bins)
              for u, bins, inc in ((u1, 45, inc_f), (u2, 45, inc_f), (u3, 45, inc_f),
                                   (alpha, 128, inc_v))]
    return jnp.concatenate(blocks[:3] + [jnp.zeros((rows, 45), jnp.float32), blocks[3]], -1)


@functools.partial(jax.jit, static_argnames=("pcl_regression", "pcl_viewpoint"))
def vfh_points(xyz, normals, mask, *, viewpoint=(0.0, 0.0, 0.0), pcl_regression: bool = False,
               pcl_viewpoint: bool = True, temperature: float | None = None):
    """VFH signatures of many small point sets of equal size at once (e.g. the windows of
    a tracker's particles): the same histogram as ``vfh`` gives a segment of those points.

    Args:
      xyz, normals: f32[..., N, 3] points (metres) and unit normals of each set.
      mask: bool[..., N] which of the N points belong to the set (points or normals that
        are not finite are left out as well).
      viewpoint, pcl_regression, pcl_viewpoint, temperature: as for ``vfh``.

    Returns:
      f32[..., 308]; zero for sets with fewer than two points.
    """
    xyz = jnp.asarray(xyz, jnp.float32)
    nrm = jnp.asarray(normals, jnp.float32)
    batch, n_pts = xyz.shape[:-2], xyz.shape[-2]
    rows = max(int(np.prod(batch)), 1)
    # Component planes f32[rows, N] from here on, so that the sums over a set's points
    # run along a row. Summed over the middle axis of f32[rows, N, 3], they went to
    # XLA's CPU library reduction (``ynn_fusion``), and a tracker step (8 tracks x 100
    # particles) took 7.4-14.4 ms against 4.9-9.2 after, with the tracker's single
    # gather (``broccoli-jax bench``, README "Particles ... and running times"). The sums
    # are the same up to their order of addition, so a window's histogram can differ by
    # a point moved to the next bin, from the old sums and from ``vfh``'s sequential
    # segment sums.
    p, nr = _planes(xyz.reshape(rows, n_pts, 3)), _planes(nrm.reshape(rows, n_pts, 3))
    use = jnp.asarray(mask, bool).reshape(rows, n_pts)
    for plane in p + nr:
        use = use & jnp.isfinite(plane)
    p0 = tuple(jnp.where(use, x, 0.0) for x in p)
    n0 = tuple(jnp.where(use, x, 0.0) for x in nr)
    n = use.sum(-1).astype(jnp.float32)
    den = jnp.maximum(n, 1)
    centroid = tuple(x.sum(-1) / den for x in p0)
    mean_normal = tuple(x.sum(-1) / den for x in n0)
    incr_f = jnp.where(n > 1, 100.0 / jnp.maximum(n - 1, 1), 0.0)
    incr_v = jnp.where(n > 1, 100.0 / jnp.maximum(n, 1), 0.0)
    hist = _histogram(centroid, mean_normal, incr_f, incr_v, p0, n0, use,
                      jnp.arange(rows, dtype=jnp.int32)[:, None], rows, lambda row: row[:, None],
                      viewpoint=viewpoint, pcl_regression=pcl_regression,
                      pcl_viewpoint=pcl_viewpoint, temperature=temperature)
    return hist.reshape(batch + (VFH_SIZE,))


def chi_square(a, b):
    """Chi-square distance between histograms (thesis eq. 5.11): sum (a - b)^2 / (a + b),
    over bins where a + b > 0. Broadcasts over leading axes; f32[..., B] -> f32[...]."""
    a, b = jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)
    s = a + b
    return jnp.sum(jnp.where(s > 0, (a - b) ** 2 / jnp.where(s > 0, s, 1.0), 0.0), -1)
