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
