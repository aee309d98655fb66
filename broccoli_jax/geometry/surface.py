"""Integral-image normals and curvature, as PCL's IntegralImageNormalEstimation.

Thesis §3.1.2.1 (normal estimation on organised clouds, Holzer et al. 2012). For each
pixel the window is square, ``k = int(min(d, smoothing_size))`` pixels wide, where
``d`` is the chamfer distance to the nearest depth change; it starts at ``u - k // 2``
(so it is asymmetric for even ``k``, as in PCL). Pixels with ``k <= 2``, without a
point, or within ``int(smoothing_size)`` pixels of the image border get NaN (PCL's
BORDER_POLICY_IGNORE). Normals point toward the sensor at the origin.

Precision: PCL sums in double. float32 summed-area tables lose the covariance to
cancellation, so the covariance method sums fixed-point coordinates in wrapping int32
arithmetic, which is exact (see ``_window_covariance``); the tests bound the remaining
difference to PCL on real frames.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from flax import struct

from broccoli_jax.geometry.fastmath import atan2, computed_once, cos_sin, stack_last
from broccoli_jax.types import config_dataclass, is_concrete, shape_repr, static

__all__ = ["Surface", "SurfaceConfig", "normals", "depth_change_distance", "smallest_eigenpair", "shift"]

COVARIANCE = "covariance"
GRADIENT = "average_3d_gradient"


@config_dataclass
class SurfaceConfig:
    """The surface settings both detectors share (lengths in metres): the filters
    before the normals, the integral-image normals, and what the segments are measured
    with. ``DetectorConfig`` and ``cnn.CNNDetectorConfig`` extend it.

    Static: ``decimate``, ``normals_method``, ``smoothing_size`` (it sets the shape of
    the normals' derivative reads), ``hull_directions``, and whether ``filter_radius``,
    ``soil_margin`` and ``support_plane`` are ``None``; the other values are traced.

    Attributes:
      filter_radius: the thesis's sphere filter (eq. 3.1, A = I, v = 0, c = -r^2):
        points farther than this from the sensor become NaN. Set it just short of the
        soil (the synthetic presets: soil depth - 2 cm); ``None`` keeps every point.
      soil_margin: past the thesis: a margin in metres; the frame's soil is found
        (``geometry.soil_filter``: a plane through its farthest points with nothing
        beyond it) and the points within the margin above it, and all beyond it,
        become NaN: a filter that follows the camera's height and tilt, with no radius
        to set per field. Applied after the sphere filter when both are set. ``None``
        (the thesis) fits no soil.
      support_plane: past the thesis: a margin in metres; the frame's dominant plane
        is fitted (``fit_plane``, inliers within the margin) and the points within the
        margin above it, and all beyond it, become NaN. For scenes whose objects stand
        on a plane no depth edge cuts them from (a table); not for crop rows, where the
        plane with the most points is the canopy at the heads' height. ``None`` (the
        thesis) fits no plane.
      normals_method, max_depth_change_factor, smoothing_size: as ``normals``'.
      hull_directions: support directions for the convex-hull size estimate.
      viewpoint: sensor position for VFH (metres).
      decimate: past the thesis: work on every ``decimate``-th row and column
        (``geometry.grid``; PCL's organised decimation), a quarter of the work at 2.
        Pixel-sized settings (``smoothing_size``, the clusterings' sizes) are then
        counted on that grid; ``DetectorConfig.realtime`` scales them. Label maps come
        back on the full grid. 1 (the thesis): the full grid.
    """

    filter_radius: float | None = 0.84
    soil_margin: float | None = None
    support_plane: float | None = None
    normals_method: str = static("covariance")
    max_depth_change_factor: float = 0.02
    smoothing_size: float = static(10.0)
    hull_directions: int = static(64)
    viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0)
    decimate: int = static(1)

    def __post_init__(self):
        if not (isinstance(self.decimate, int) and self.decimate >= 1):
            raise ValueError(f"decimate must be an integer >= 1, got {self.decimate!r}")
        for name in ("filter_radius", "soil_margin", "support_plane", "max_depth_change_factor"):
            v = getattr(self, name)
            if is_concrete(v) and not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")
        if self.normals_method not in (COVARIANCE, GRADIENT):
            raise ValueError(f"normals_method must be {COVARIANCE!r} or {GRADIENT!r}, got "
                             f"{self.normals_method!r}")
        if self.smoothing_size < 3:
            raise ValueError(f"smoothing_size must be >= 3 pixels, got {self.smoothing_size}")
        if isinstance(self.viewpoint, list):
            object.__setattr__(self, "viewpoint", tuple(self.viewpoint))

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


@struct.dataclass
class Surface:
    """Per-pixel surface properties.

    Attributes:
      normals: f32[..., H, W, 3] unit normals toward the sensor (NaN where undefined).
      curvature: f32[..., H, W] surface variation ``l0 / (l0 + l1 + l2)`` of the window
        covariance (COVARIANCE method); NaN for the gradient method, as in PCL.
    """

    def __repr__(self) -> str:
        return shape_repr(self)

    normals: jnp.ndarray
    curvature: jnp.ndarray


def shift(a, dy, dx, fill):
    """``a`` [H, W, ...] shifted by at most one pixel: out[y, x] = a[y + dy, x + dx],
    ``fill`` off the grid. The organised-grid neighbour access every stage uses."""
    h, w = a.shape[:2]
    rest = a.shape[2:]
    p = jnp.pad(a, ((1, 1), (1, 1)) + ((0, 0),) * len(rest), constant_values=fill)
    return jax.lax.dynamic_slice(p, (1 + dy, 1 + dx) + (0,) * len(rest), (h, w) + rest)


def depth_change_distance(z, *, max_depth_change_factor: float = 0.02, steps: int = 11):
    """Chamfer distance (pixels; 1 across, 1.4 diagonally) to the nearest depth change.

    A pixel is a depth change when it or its right/lower neighbour is NaN, or their
    depths differ by more than ``max_depth_change_factor * (|z| + 1) * 2`` (PCL's
    rule). PCL runs a sequential two-pass chamfer transform; ``steps`` rounds of
    parallel 3 x 3 relaxation give the same distances up to ``steps`` pixels, which is
    all the window size (capped at the smoothing size) uses.

    Args:
      z: f32[H, W] depth in metres (NaN = no return).
    Returns:
      f32[H, W] distances, at most ``W + H``.
    """
    h, w = z.shape
    thresh = max_depth_change_factor * (jnp.abs(z) + 1.0) * 2.0
    fin = jnp.isfinite(z)
    zr, zd = shift(z, 0, 1, jnp.nan), shift(z, 1, 0, jnp.nan)
    cut_r = ~(jnp.abs(z - zr) <= thresh) | ~fin | ~jnp.isfinite(zr)  # NaN compares False
    cut_d = ~(jnp.abs(z - zd) <= thresh) | ~fin | ~jnp.isfinite(zd)
    cut_r = cut_r.at[:, -1].set(False)  # PCL scans ci < W - 1 and ri < H - 1 only
    cut_d = cut_d.at[-1].set(False)
    cut_r = cut_r.at[-1].set(False)
    cut_d = cut_d.at[:, -1].set(False)
    change = cut_r | cut_d | shift(cut_r, 0, -1, False) | shift(cut_d, -1, 0, False)
    big = jnp.float32(w + h)
    d = jnp.where(change, jnp.float32(0.0), big)
    one, diag = jnp.float32(1.0), jnp.float32(1.4)

    def relax(_, d):
        p = jnp.pad(d, 1, constant_values=big)
        best = d
        for dy, dx, step in ((-1, 0, one), (1, 0, one), (0, -1, one), (0, 1, one),
                             (-1, -1, diag), (-1, 1, diag), (1, -1, diag), (1, 1, diag)):
            best = jnp.minimum(best, p[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] + step)
        return best

    return jax.lax.fori_loop(0, steps, relax, d)


def smallest_eigenpair(c):
    """Smallest eigenvalue and its unit eigenvector of symmetric 3 x 3 matrices.

    Closed form, as PCL's ``eigen33``: the matrix is scaled by its largest entry,
    the characteristic cubic is solved with the trigonometric method (polynomial
    arctangent, sine and cosine: ``fastmath``), and the
    eigenvector is the longest cross product of two rows of ``A - l0 I``.

    Args:
      c: f32[..., 6] upper triangle ``(xx, xy, xz, yy, yz, zz)``.
    Returns:
      (eigenvalue f32[...], eigenvector f32[..., 3]).
    """
    lam, vec = _eigenpair(*(c[..., i] for i in range(6)))
    return lam, jnp.stack(vec, -1)


def _eigenpair(c00, c01, c02, c11, c12, c22):
    """``smallest_eigenpair`` of the matrices given as six planes f32[...]; the
    eigenvector comes back as three planes. The normals keep the covariance in planes
    because XLA's CPU fusion evaluates a concatenation along the last axis (a
    ``jnp.stack(..., -1)``) element by element, without vectorising: assembling and
    splitting a [..., 6] array cost the covariance method several times its arithmetic
    (``scripts/profile_ops.py --program normals`` shows the fusions)."""
    scale = jnp.maximum(jnp.maximum(jnp.maximum(jnp.abs(c00), jnp.abs(c01)),
                                    jnp.maximum(jnp.abs(c02), jnp.abs(c11))),
                        jnp.maximum(jnp.abs(c12), jnp.abs(c22)))
    # One division, not six: XLA materialises each division's result, six planes in
    # all, where these products are recomputed in the two fusions that read them. (A
    # division is evaluated once already: no ``computed_once`` needed.)
    inv = 1.0 / jnp.where(scale > 0, scale, 1.0)
    a00, a01, a02, a11, a12, a22 = (c * inv for c in (c00, c01, c02, c11, c12, c22))
    c0 = a00 * a11 * a22 + 2 * a01 * a02 * a12 - a00 * a12 * a12 - a11 * a02 * a02 \
        - a22 * a01 * a01
    c1 = a00 * a11 - a01 * a01 + a00 * a22 - a02 * a02 + a11 * a22 - a12 * a12
    c2 = a00 + a11 + a22
    c2_3 = c2 / 3.0
    alpha_3 = jnp.minimum((c1 - c2 * c2_3) / 3.0, 0.0)
    half_b = 0.5 * (c0 + c2_3 * (2.0 * c2_3 * c2_3 - c1))
    q = jnp.minimum(half_b * half_b + alpha_3 * alpha_3 * alpha_3, 0.0)
    # sqrt has an infinite slope at 0 (repeated roots, empty windows): the floor keeps
    # gradients finite and moves no value by more than 1e-15 of the scaled matrix.
    rho = jnp.sqrt(jnp.maximum(-alpha_3, 1e-30))
    theta = atan2(jnp.sqrt(jnp.maximum(-q, 1e-30)), half_b) / 3.0  # in [0, pi/3]
    cos_t, sin_t = cos_sin(theta)
    sqrt3 = jnp.sqrt(jnp.float32(3.0))
    r0 = c2_3 + 2.0 * rho * cos_t
    r1 = c2_3 - rho * (cos_t + sqrt3 * sin_t)
    r2 = c2_3 - rho * (cos_t - sqrt3 * sin_t)
    # The minimum by selects, not jnp.min: min's derivative divides by the count of
    # entries equal to the result, which is 0 (NaN) when XLA recomputes the roots in
    # another fusion with different rounding.
    lam = jnp.where((r0 <= r1) & (r0 <= r2), r0, jnp.where(r1 <= r2, r1, r2))
    # Evaluated once: otherwise XLA re-runs the cubic's solution inside each of the
    # eigenvalue's consumers below (three on this CPU).
    lam = computed_once(lam)
    b00, b11, b22 = a00 - lam, a11 - lam, a22 - lam
    # Cross products of the rows of A - lam I: r0 x r1, r0 x r2, r1 x r2.
    c01 = (a01 * a12 - a02 * b11, a02 * a01 - b00 * a12, b00 * b11 - a01 * a01)
    c02 = (a01 * b22 - a02 * a12, a02 * a02 - b00 * b22, b00 * a12 - a01 * a02)
    c12 = (b11 * b22 - a12 * a12, a12 * a02 - a01 * b22, a01 * a12 - b11 * a02)
    l01, l02, l12 = (sum(t * t for t in c) for c in (c01, c02, c12))
    pick01 = (l01 >= l02) & (l01 >= l12)
    pick02 = ~pick01 & (l02 >= l12)
    length = jnp.where(pick01, l01, jnp.where(pick02, l02, l12))
    inv = jax.lax.rsqrt(jnp.where(length > 0, length, 1.0))
    vec = tuple(jnp.where(pick01, c01[i], jnp.where(pick02, c02[i], c12[i])) * inv
                for i in range(3))
    return lam * scale, vec


QUANTUM = 2.0 ** -13  # metres per fixed-point unit (0.12 mm) in the covariance sums
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the covariance's six entries


def _direct_covariance(xyz, finite, y0, x0, y1, x1, *, max_width: int):
    """The same window covariance as ``_window_covariance`` (QUANTUM^2 units), in
    float32 from each window's own points, centred on the window's mean: [H, W, 6].

    Reads up to max_width x max_width neighbours per pixel, so it costs far more than
    the summed-area tables; it is only the derivative of the covariance (the exact
    forward value comes from the integer sums)."""
    h, w, _ = xyz.shape
    x = jnp.where(finite[..., None], xyz, 0.0) / QUANTUM
    offs = jnp.arange(max_width)
    rr = jnp.clip(y0[..., None] + offs, 0, h - 1)  # [H, W, K]
    cc = jnp.clip(x0[..., None] + offs, 0, w - 1)
    in_r = (y0[..., None] + offs) < y1[..., None]
    in_c = (x0[..., None] + offs) < x1[..., None]
    pts = x[rr[..., :, None], cc[..., None, :]]  # [H, W, K, K, 3]
    m = (in_r[..., :, None] & in_c[..., None, :]
         & finite[rr[..., :, None], cc[..., None, :]])[..., None]
    n = m.sum((2, 3, 4)).astype(jnp.float32)
    mean = jnp.where(m, pts, 0.0).sum((2, 3)) / jnp.maximum(n, 1.0)[..., None]
    d = jnp.where(m, pts - mean[..., None, None, :], 0.0)
    return jnp.stack([n * jnp.sum(d[..., i] * d[..., j], (2, 3)) for i, j in _PAIRS], -1)


@functools.partial(jax.custom_jvp, nondiff_argnums=(6,))
def _covariance(xyz, finite, y0, x0, y1, x1, max_width):
    """The exact integer-sum covariance, differentiable: its derivative with respect to
    the points is that of ``_direct_covariance`` (the same function, computed without
    fixed point; the rounding to QUANTUM is not differentiated)."""
    return _window_covariance(xyz, finite, y0, x0, y1, x1)


@_covariance.defjvp
def _covariance_jvp(max_width, primals, tangents):
    xyz, finite, y0, x0, y1, x1 = primals
    out = _window_covariance(xyz, finite, y0, x0, y1, x1)
    dxyz = jnp.where(finite[..., None], tangents[0], 0.0)
    _, dm = jax.jvp(lambda p: _direct_covariance(p, finite, y0, x0, y1, x1, max_width=max_width),
                    (jnp.where(finite[..., None], xyz, 0.0),), (dxyz,))
    return out, (tuple(dm[..., k] for k in range(6)), jnp.zeros_like(out[1]))


def _fixed_point(xyz, finite):
    """The points in QUANTUM units about the frame's mean, i32[H, W, 3]; 0 where a point
    is not finite."""
    mean = jnp.sum(jnp.where(finite[..., None], xyz, 0.0), (0, 1)) / jnp.maximum(
        jnp.sum(finite), 1)
    # Rounded once: every channel must see the same integers. Left to XLA, the rounding
    # was copied into each product, and inside a loop body (``lax.map`` over frames)
    # some copies rounded a tie the other way: 1332 * -70 in one channel, 1332 * -69 in
    # another, so the window covariance lost its exactness and 0.02-0.1% of the normals
    # were 10-110 degrees off (``test_normals.py::test_same_normals_inside_a_loop_body``).
    return computed_once(jnp.where(finite[..., None], jnp.round((xyz - mean) / QUANTUM), 0.0)
                         ).astype(jnp.int32)


def _covariance_channels(xyz, finite):
    """The integer channels the window covariance sums: i32[H, 10, W], channels on axis 1
    for ``_sat``: the point count, q = the points in QUANTUM units about the frame's
    mean (3), and q_i q_j for ``_PAIRS`` (6); zero where a point is not finite."""
    q = _fixed_point(xyz, finite)
    return jnp.stack([finite.astype(jnp.int32), q[..., 0], q[..., 1], q[..., 2]]
                     + [q[..., i] * q[..., j] for i, j in _PAIRS], 1)


def _window_covariance(xyz, finite, y0, x0, y1, x1):
    """``n * sum (q - mean)(q - mean)^T`` over each pixel's window, and the point count.

    Summed-area tables in float32 lose the covariance to cancellation (the sums reach
    10^5 while a window's covariance is ~10^-4 m^2). So points are taken to fixed point
    (QUANTUM metres, relative to the frame's mean) and summed in int32: integer
    addition and multiplication wrap modulo 2^32, so every window sum, and
    ``n * S2 - S1 S1^T``, is exact modulo 2^32, and the result itself is small enough
    to be exact. Returns (six f32[H, W] planes ``xx, xy, xz, yy, yz, zz`` in QUANTUM^2
    units, f32[H, W] counts); planes, not one [H, W, 6] array, for the reason
    ``_eigenpair`` gives.
    """
    chans = _covariance_channels(xyz, finite)
    # The barriers keep other backends from fusing the gathers into every consumer. On
    # CPU XLA drops them before fusion; there ``fastmath.computed_once`` materialises
    # the values.
    sums = jax.lax.optimization_barrier(_box(_sat(chans), y0, x0, y1, x1))
    n = sums[0]
    # Each plane evaluated once, from the corner gathers: XLA would otherwise redo the
    # corner sums in every consumer (the scale, and the six scaled entries).
    m = tuple(computed_once((n * sums[4 + k] - sums[1 + i] * sums[1 + j]).astype(jnp.float32))
              for k, (i, j) in enumerate(_PAIRS))
    return jax.lax.optimization_barrier((m, n.astype(jnp.float32)))


def _cumsum0(x, block: int = 4):
    """Cumulative sum along axis 0: ``block`` rows at a time in a scan (XLA's CPU cumsum
    is several times slower at this size, and a row-by-row scan pays per step)."""
    h = x.shape[0]
    nb = -(-h // block)
    xb = jnp.pad(x, ((0, nb * block - h),) + ((0, 0),) * (x.ndim - 1))
    xb = xb.reshape((nb, block) + x.shape[1:])
    inner = jnp.cumsum(xb, axis=1)

    def step(carry, total):
        return carry + total, carry

    _, offset = jax.lax.scan(step, jnp.zeros_like(inner[0, 0]), inner[:, -1])
    return (inner + offset[:, None]).reshape((nb * block,) + x.shape[1:])[:h]


def _sat(x):
    """Summed-area table of channels ``x`` [H, C, W]: [H + 1, W + 1, C], zero first row
    and column. Channels sit on axis 1 so the running sum along the image rows is an
    associative scan over the contiguous axis (several times faster on CPU than over a
    strided one); the corner gathers then want [..., C] last."""
    s = jax.lax.associative_scan(jnp.add, _cumsum0(x), axis=2)
    return jnp.pad(jnp.transpose(s, (0, 2, 1)), ((1, 0), (1, 0), (0, 0)))


def _box(sat, y0, x0, y1, x1):
    """Sums over [y0, y1) x [x0, x1) per pixel from a summed-area table, channels
    first: [C, H, W]. The corner gathers read C channels at once; the consumers read
    one channel at a time, which is contiguous in this layout."""
    w1 = sat.shape[1]
    flat = sat.reshape(-1, sat.shape[-1])

    def at(y, x):
        return flat[(y * w1 + x).ravel()].reshape(y.shape + (sat.shape[-1],))

    return jnp.moveaxis(at(y1, x1) - at(y0, x1) - at(y1, x0) + at(y0, x0), -1, 0)


def _windows(z, *, max_depth_change_factor: float, smoothing_size: float):
    """PCL's depth-edge-aware smoothing windows of ``normals``, from the depth f32[H, W].

    Returns ``(ok, width, y0, x0, y1, x1)``: ok bool[H, W], where a normal can be
    defined (finite, at least ``smoothing_size`` pixels from the rim, depth-change
    distance over 2 pixels); width i32[H, W], the window's side in pixels (2 up to
    ``smoothing_size``; 3 where not ok); and the bounds
    i32[H, W] of the window [y0, y1) x [x0, x1) in summed-area-table coordinates."""
    h, w = z.shape
    dist = depth_change_distance(z, max_depth_change_factor=max_depth_change_factor)
    smooth = jnp.minimum(dist, jnp.float32(smoothing_size))
    border = int(smoothing_size)
    rows = jnp.arange(h)[:, None]
    cols = jnp.arange(w)[None, :]
    inside = (rows >= border) & (rows < h - border) & (cols >= border) & (cols < w - border)
    ok = inside & jnp.isfinite(z) & (smooth > 2.0)
    kk = jnp.where(ok, smooth.astype(jnp.int32), 3)
    x0 = jnp.clip(cols - kk // 2, 0, w)
    y0 = jnp.clip(rows - kk // 2, 0, h)
    x1, y1 = jnp.clip(x0 + kk, 0, w), jnp.clip(y0 + kk, 0, h)
    # Evaluated once: each of the four corner gathers would otherwise recompute the
    # windows from the depth-change distances. One plane at a time, not stacked (XLA's
    # CPU backend evaluates the stack's concatenation element by element, the bounds'
    # arithmetic fused into it), and as int16, which ``computed_once`` passes with one
    # division where an int32 takes two (bounds are at most H, W < 2^15).
    small = jnp.int16 if max(h, w) < 2 ** 15 else jnp.int32
    y0, x0, y1, x1 = (computed_once(b.astype(small)).astype(jnp.int32) for b in (y0, x0, y1, x1))
    return ok, kk, y0, x0, y1, x1


@functools.partial(jax.jit, static_argnames=("method", "smoothing_size"))
def normals(xyz, *, method: str = COVARIANCE, max_depth_change_factor: float = 0.02,
            smoothing_size: float = 10.0) -> Surface:
    """Normals and curvature of an organised cloud from summed-area tables.

    Args:
      xyz: f32[H, W, 3] points in the sensor frame, metres (NaN = no return). Batch
        with ``jax.vmap``.
      method: ``"covariance"`` (PCL's COVARIANCE_MATRIX: smallest eigenvector of the
        window's covariance; also gives curvature) or ``"average_3d_gradient"``
        (PCL's AVERAGE_3D_GRADIENT: cross product of the window-summed central
        differences along y and x; curvature NaN).
      max_depth_change_factor: depth-change threshold factor (PCL default 0.02); traced.
      smoothing_size: largest window width in pixels (PCL default 10); also the width
        of the NaN border. Static: it sets the shape of the derivative's window reads.

    Returns:
      Surface with normals f32[H, W, 3] and curvature f32[H, W].
    """
    if method not in (COVARIANCE, GRADIENT):
        raise ValueError(f"method must be {COVARIANCE!r} or {GRADIENT!r}, got {method!r}")
    xyz = jnp.asarray(xyz, jnp.float32)
    h, w, _ = xyz.shape
    ok, _, y0, x0, y1, x1 = _windows(xyz[..., 2], max_depth_change_factor=max_depth_change_factor,
                                     smoothing_size=smoothing_size)
    finite = jnp.isfinite(xyz).all(-1)

    if method == COVARIANCE:
        cov, count = _covariance(xyz, finite, y0, x0, y1, x1, max(int(smoothing_size), 3))
        lam, vec = jax.lax.optimization_barrier(_eigenpair(*cov))
        trace = cov[0] + cov[3] + cov[5]
        # Guarded divisor: a 0/0 in the branch not taken would still poison gradients.
        curv = jnp.where(lam > 0, jnp.abs(lam / jnp.where(trace > 0, trace, 1.0)), 0.0)
        # A negative diagonal means the fixed-point sums overflowed (a window whose
        # points spread over more than ~5 cm standard deviation): no normal there.
        ok = ok & (count > 0) & (cov[0] >= 0) & (cov[3] >= 0) & (cov[5] >= 0)
    else:
        left, right = shift(xyz, 0, -1, jnp.nan), shift(xyz, 0, 1, jnp.nan)
        up, down = shift(xyz, -1, 0, jnp.nan), shift(xyz, 1, 0, jnp.nan)
        rows, cols = jnp.arange(h)[:, None], jnp.arange(w)[None, :]
        interior = (rows >= 1) & (rows < h - 1) & (cols >= 1) & (cols < w - 1)
        dx = jnp.where(interior[..., None], right - left, 0.0)  # PCL leaves the rim at 0
        dy = jnp.where(interior[..., None], down - up, 0.0)
        fdx, fdy = jnp.isfinite(dx).all(-1), jnp.isfinite(dy).all(-1)
        dx0, dy0 = jnp.where(fdx[..., None], dx, 0.0), jnp.where(fdy[..., None], dy, 0.0)
        chans = jnp.stack([fdx.astype(jnp.float32), dx0[..., 0], dx0[..., 1], dx0[..., 2],
                           fdy.astype(jnp.float32), dy0[..., 0], dy0[..., 1], dy0[..., 2]], 1)
        sums = _box(_sat(chans), y0, x0, y1, x1)
        gx = [sums[1 + i] for i in range(3)]
        gy = [sums[5 + i] for i in range(3)]
        # gradient_y x gradient_x, in planes (``_eigenpair`` says why)
        vec = (gy[1] * gx[2] - gy[2] * gx[1], gy[2] * gx[0] - gy[0] * gx[2],
               gy[0] * gx[1] - gy[1] * gx[0])
        length = vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2]
        ok = ok & (sums[0] > 0) & (sums[4] > 0) & (length > 0)
        norm = jnp.sqrt(jnp.where(length > 0, length, 1.0))
        vec = tuple(v / norm for v in vec)
        curv = jnp.full((h, w), jnp.nan, jnp.float32)

    # Turn toward the sensor at the origin: (0 - p) . n must be >= 0.
    flip = xyz[..., 0] * vec[0] + xyz[..., 1] * vec[1] + xyz[..., 2] * vec[2] > 0
    ok = computed_once(ok)  # read by the three planes and the curvature
    # Planes evaluated once, then interleaved by selects (``stack_last``): a
    # ``jnp.stack`` would take the eigenvector's arithmetic into a concatenation's
    # fusion, which XLA's CPU backend does not vectorise.
    vec = stack_last([computed_once(jnp.where(ok, jnp.where(flip, -v, v), jnp.nan)) for v in vec])
    curv = jnp.where(ok, curv, jnp.nan)
    # Evaluated once here: every later stage reads the normals at several offsets, and
    # XLA would copy this last chain (the flip, the masks) into each of those reads.
    return Surface(normals=computed_once(vec), curvature=computed_once(curv))
