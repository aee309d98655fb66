"""Organised edges against PCL's OrganizedEdgeFromNormals and on simple scenes."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from broccoli_jax import read_pcd
from broccoli_jax.geometry import normals
from broccoli_jax.segment import (
    HIGH_CURVATURE,
    NAN_BOUNDARY,
    OCCLUDED,
    OCCLUDING,
    organized_edges,
)
from broccoli_jax.segment.edges import canny_sectors

FRAMES = [("test30", "mosd/test/test30.pcd"),
          ("milk_cartoon_all_small_clorox", "pcl_test/milk_cartoon_all_small_clorox.pcd")]
BITS = {"nan boundary": NAN_BOUNDARY, "occluding": OCCLUDING, "occluded": OCCLUDED,
        "high curvature": HIGH_CURVATURE}


@pytest.mark.parametrize("name, frame", FRAMES)
def test_matches_pcl(shared_data, name, frame):
    xyz = np.asarray(read_pcd(shared_data / frame).xyz)
    shape = xyz.shape[:2]
    ref = np.fromfile(shared_data / "pcl_ref" / f"{name}.edges.u32", "<u4").reshape(shape)
    pcl_normals = np.fromfile(shared_data / "pcl_ref" / f"{name}.normals.f32",
                              "<f4").reshape(shape + (4,))[..., :3]
    # Given PCL's normals, every edge type is PCL's, point for point (measured: identical).
    given = np.asarray(organized_edges(xyz, pcl_normals))
    for bit in BITS.values():
        a, b = (given & bit) > 0, (ref & bit) > 0
        assert b.sum() > 100
        assert (a == b).mean() > 0.9999, bit
    # With our own normals: depth edges are unchanged; curvature edges follow the normals.
    ours = np.asarray(organized_edges(xyz, normals(xyz).normals))
    for bit in (OCCLUDING, OCCLUDED):
        a, b = (ours & bit) > 0, (ref & bit) > 0
        assert (a & b).sum() >= 0.95 * b.sum() and (a & ~b).sum() <= 0.05 * b.sum()
    a, b = (ours & HIGH_CURVATURE) > 0, (ref & HIGH_CURVATURE) > 0
    assert (a & b).sum() >= 0.85 * b.sum(), ((a & b).sum(), b.sum())


@pytest.mark.slow
def test_step_scene():
    """A box in front of a wall: occluding on the box's rim, occluded on the wall beside it,
    NaN boundary around a hole with nothing behind it."""
    h, w = 40, 60
    z = np.full((h, w), 1.0, np.float32)
    z[10:30, 20:40] = 0.8
    z[0:8, 50:] = np.nan  # a hole reaching the image border: nothing to find across it
    v, u = np.mgrid[0:h, 0:w]
    xyz = np.stack([(u - w / 2) / 100 * z, (v - h / 2) / 100 * z, z], -1).astype(np.float32)
    e = np.asarray(organized_edges(xyz))
    occluding = (e & OCCLUDING) > 0
    occluded = (e & OCCLUDED) > 0
    box = np.zeros((h, w), bool)
    box[10:30, 20:40] = True
    eight = np.ones((3, 3), bool)
    rim = box & ~ndimage.binary_erosion(box, eight)  # the box's outermost ring
    wall_ring = ndimage.binary_dilation(box, eight) & ~box
    np.testing.assert_array_equal(occluding, rim)
    np.testing.assert_array_equal(occluded, wall_ring)
    nan_b = (e & NAN_BOUNDARY) > 0
    assert nan_b[8, 50:59].all() and not nan_b[20:, :].any()
    assert (e[0] == 0).all() and (e[:, 0] == 0).all()  # PCL never labels the outer ring


@pytest.mark.slow
def test_compiles_once_and_vmaps(test_data):
    xyz = np.asarray(read_pcd(test_data / "mosd" / "test30.pcd").xyz)
    n = np.asarray(normals(xyz).normals)
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(x, nn):
        return organized_edges(x, nn)

    batch = np.stack([xyz, xyz[:, ::-1]]), np.stack([n, n[:, ::-1]])
    one = [np.asarray(run(batch[0][i], batch[1][i])) for i in range(2)]
    both = np.asarray(jax.vmap(run)(*batch))
    for a, b in zip(one, both, strict=True):
        np.testing.assert_array_equal(a, b)


def test_canny_sectors_are_the_arctangent_sectors():
    rng = np.random.default_rng(0)
    n = 200_000
    mx = (rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3, n)).astype(np.float32)
    my = (rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3, n)).astype(np.float32)
    mx[:50], my[25:75] = 0.0, 0.0  # the axes and the origin (sector 0)
    mx[-1] = np.nan
    ang = np.degrees(np.arctan2(my.astype(np.float64), mx.astype(np.float64)))
    want = [(np.abs(ang) <= 22.5) | (np.abs(ang) >= 157.5),
            ((ang > 22.5) & (ang < 67.5)) | ((ang < -112.5) & (ang > -157.5)),
            (np.abs(ang) >= 67.5) & (np.abs(ang) <= 112.5),
            ((ang > 112.5) & (ang < 157.5)) | ((ang < -22.5) & (ang > -67.5))]
    got = [np.asarray(s) for s in canny_sectors(jnp.asarray(mx), jnp.asarray(my))]
    assert (np.sum(got, 0) == np.where(np.isnan(mx), 0, 1)).all()  # one sector each, NaN none
    for g, w in zip(got, want, strict=True):
        assert (g != w).sum() <= 10  # float32 rounding at the four boundaries only


def _depth_labels_numpy(z, *, threshold=0.02, max_search=50):
    """PCL's depth-edge rules (module docstring) walked for every point at once, in numpy:
    the reference for the compacted walks. Returns (labels, points walking before the
    first and the fifth step)."""
    h, w = z.shape
    dirs = ((-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1))
    pad = np.pad(z, 1, constant_values=np.nan)
    nbs = [pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dx, dy in dirs]
    absz = np.abs(z)
    bad = [~np.isfinite(n) for n in nbs]
    count = sum(b.astype(np.int32) for b in bad)
    diff = np.stack([absz - np.abs(n) for n in nbs])
    with np.errstate(invalid="ignore"):
        dmin, dmax = diff.min(0), diff.max(0)
        dominant = np.where(np.abs(dmin) > np.abs(dmax), dmin, dmax)
    fdx = (sum(np.where(b, d[0], 0) for b, d in zip(bad, dirs, strict=True))
           / np.maximum(count, 1)).astype(np.float32)
    fdy = (sum(np.where(b, d[1], 0) for b, d in zip(bad, dirs, strict=True))
           / np.maximum(count, 1)).astype(np.float32)
    rows, cols = np.mgrid[0:h, 0:w]
    inner = (rows >= 1) & (rows < h - 1) & (cols >= 1) & (cols < w - 1) & np.isfinite(z)
    active = inner & (count > 0)
    walking = [active.sum()]
    corr = np.full((h, w), np.nan, np.float32)
    for s in range(1, max_search):
        if s == 5:
            walking.append(active.sum())
        r = rows + np.floor(fdy * np.float32(s)).astype(int)
        c = cols + np.floor(fdx * np.float32(s)).astype(int)
        out = (r < 0) | (r >= h) | (c < 0) | (c >= w)
        zz = z[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)]
        hit = active & ~out & np.isfinite(zz)
        corr = np.where(hit, np.abs(zz), corr)
        active &= ~out & ~hit
    found = np.isfinite(corr)
    dist = np.where(count > 0, absz - corr, dominant)
    with np.errstate(invalid="ignore"):
        jump = inner & ((count == 0) | found) & (np.abs(dist) > threshold * absz)
    labels = (np.where(jump & (dist > 0), OCCLUDED, 0) | np.where(jump & (dist <= 0), OCCLUDING, 0)
              | np.where(inner & (count > 0) & ~found, NAN_BOUNDARY, 0))
    return labels, walking  # walking: points still walking before steps 1 and 5


@pytest.mark.slow
def test_depth_walk_matches_numpy_at_every_list_size():
    """The walk past NaN neighbours runs on the shortest list that holds the walking
    points (1/256, 1/64 or 1/16 of the grid) or on the grid, for its first 4 steps and
    again for the rest: these scenes reach every size in both, and the labels are the
    numpy walk's, point for point."""
    rng = np.random.default_rng(0)
    h, w = 64, 80
    caps = np.array([h * w // 256, h * w // 64, h * w // 16])
    reached = set()
    for holes, void in [(0.0, False), (0.0, True), (0.003, True), (0.01, False),
                        (0.05, True), (0.15, True), (0.3, False), (0.7, True), (0.0, "lattice")]:
        z = (1.0 + 0.5 * (rng.random((h, w)) < 0.1)
             + 0.005 * rng.random((h, w))).astype(np.float32)
        z[30:33, 40:43] = np.nan
        z[ndimage.binary_dilation(rng.random((h, w)) < holes / 4, np.ones((2, 2), bool))
          | (rng.random((h, w)) < holes / 2)] = np.nan
        if void == "lattice":  # 6 x 6 holes between lines 2 pixels wide: 6 steps across
            z[(np.arange(h)[:, None] % 8 < 6) & (np.arange(w) % 8 < 6)] = np.nan
        elif void:
            z[:, 60:] = np.nan  # walks into it find nothing in 49 steps
        xyz = np.stack([np.zeros_like(z), np.zeros_like(z), z], -1)
        want, walking = _depth_labels_numpy(z)
        reached |= {(phase, int((n > caps).sum())) for phase, n in enumerate(walking)}
        got = np.asarray(organized_edges(xyz)) & (NAN_BOUNDARY | OCCLUDING | OCCLUDED)
        np.testing.assert_array_equal(got, want)
        short = np.asarray(organized_edges(xyz, max_search_neighbors=3)) & 7
        np.testing.assert_array_equal(short, _depth_labels_numpy(z, max_search=3)[0])
    assert reached >= {(phase, size) for phase in (0, 1) for size in range(4)}, sorted(reached)
