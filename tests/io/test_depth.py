"""Depth image + intrinsics -> organised cloud, checked against PCL's own conversion."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from broccoli_jax import (
    Intrinsics,
    cloud_from_depth,
    read_depth_image,
    read_intrinsics_xml,
    read_pcd,
)
from broccoli_jax.io import DepthError

STEM = "frame_20121214T142255.814212"


@pytest.fixture(scope="module")
def pcl_frame(test_data):
    folder = test_data / "pcl_test"
    depth = read_depth_image(folder / f"{STEM}_depth.tiff")
    intr, scale = read_intrinsics_xml(folder / f"{STEM}.xml", width=depth.shape[1],
                                      height=depth.shape[0])
    return depth, intr, scale, read_pcd(folder / f"{STEM}.pcd")


def test_intrinsics_from_pcl_xml(pcl_frame):
    depth, intr, scale, _ = pcl_frame
    assert depth.dtype == np.uint16 and depth.shape == (480, 640)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (525.0, 525.0, 320.0, 240.0)
    assert scale == pytest.approx(0.001)


def test_matches_pcl_grabber_cloud(pcl_frame):
    depth, intr, scale, pcl = pcl_frame
    ours = cloud_from_depth(depth, intr, depth_scale=scale)
    a, b = np.asarray(ours.xyz), np.asarray(pcl.xyz)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))  # same holes (depth 0)
    assert np.isnan(a[..., 2]).sum() == (depth == 0).sum() > 0
    ok = np.isfinite(b)
    np.testing.assert_allclose(a[ok], b[ok], atol=1e-6, rtol=0)


def test_jit_and_vmap(pcl_frame):
    depth, intr, scale, _ = pcl_frame
    f = jax.jit(lambda d: cloud_from_depth(d, intr, depth_scale=scale).xyz)
    batch = np.stack([depth, depth // 2])
    out = jax.vmap(f)(batch)
    assert out.shape == (2, 480, 640, 3)
    np.testing.assert_allclose(np.asarray(out[1])[..., 2], np.where(
        depth // 2 > 0, (depth // 2) * 0.001, np.nan), rtol=1e-6)


def test_rgb_carried(pcl_frame):
    depth, intr, scale, pcl = pcl_frame
    ours = cloud_from_depth(depth, intr, depth_scale=scale, rgb=np.asarray(pcl.rgb))
    np.testing.assert_array_equal(np.asarray(ours.rgb), np.asarray(pcl.rgb))


def test_bad_inputs(tmp_path, pcl_frame):
    depth, intr, scale, _ = pcl_frame
    with pytest.raises(ValueError, match="depth image is 320x240 but the intrinsics are for 640x480"):
        cloud_from_depth(depth[::2, ::2], intr, depth_scale=scale)
    with pytest.raises(ValueError, match="depth_scale must be positive"):
        cloud_from_depth(depth, intr, depth_scale=0.0)
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        Intrinsics(fx=0, fy=1, cx=0, cy=0, width=1, height=1)
    (tmp_path / "bad.xml").write_text("<depth><focal_length_x>abc</focal_length_x></depth>")
    with pytest.raises(DepthError, match=r"bad\.xml: <focal_length_x> is not a number"):
        read_intrinsics_xml(tmp_path / "bad.xml", width=640, height=480)
    (tmp_path / "broken.xml").write_text("<depth><focal")
    with pytest.raises(DepthError, match=r"broken\.xml: not well-formed XML"):
        read_intrinsics_xml(tmp_path / "broken.xml", width=640, height=480)
    with pytest.raises(DepthError, match=r"none\.tiff: no such file"):
        read_depth_image(tmp_path / "none.tiff")
    (tmp_path / "junk.tiff").write_bytes(b"not a tiff at all")
    with pytest.raises(DepthError, match=r"junk\.tiff: cannot decode the image"):
        read_depth_image(tmp_path / "junk.tiff")
