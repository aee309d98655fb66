"""ROS bags as a frame source: bags written by rosbags' own writers (ROS 1, ROS 2 sqlite3
and mcap) read back exactly; each bad bag gets its message."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from broccoli_jax.io.bag import BagError, BagFrameError, is_bag, iter_bag, read_bag
from broccoli_jax.types import Cloud, Intrinsics

from .bagmaker import _typestore, camera_info, cloud_bag, depth_bag, image, pointcloud2, write_bag

pytest.importorskip("rosbags")

KINDS = [(1, "sqlite3"), (2, "sqlite3"), (2, "mcap")]


def _clouds(n=3, h=6, w=8, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        xyz = rng.normal(size=(h, w, 3)).astype(np.float32)
        xyz[rng.random((h, w)) < 0.2] = np.nan  # holes, as a Kinect's
        out.append(Cloud(xyz=xyz, rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                         label=rng.integers(0, 4, (h, w)).astype(np.int32)))
    return out


def _bag_path(tmp_path, ros, storage, name="b"):
    return tmp_path / (f"{name}.bag" if ros == 1 else f"{name}_{storage}")


@pytest.mark.parametrize("ros, storage", KINDS)
@pytest.mark.parametrize("layout", ["pcl", "shuffled"])
@pytest.mark.parametrize("bigendian", [False, True])
def test_pointcloud2_bags_read_back_exactly(tmp_path, ros, storage, layout, bigendian):
    clouds = _clouds()
    path = cloud_bag(_bag_path(tmp_path, ros, storage), clouds, ros=ros, storage=storage,
                     layout=layout, bigendian=bigendian)
    assert is_bag(path)
    frames = list(iter_bag(path))
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.name for f in frames] == ["frame_000000", "frame_000001", "frame_000002"]
    assert [f.stamp_ns for f in frames] == [1_700_000_000_000_000_000 + i * 33_333_333
                                            for i in range(3)]
    assert {f.frame_id for f in frames} == {"kinect2_rgb_optical_frame"}
    for f, c in zip(frames, clouds, strict=True):
        np.testing.assert_array_equal(f.cloud.xyz, c.xyz)  # NaN holes where they were
        np.testing.assert_array_equal(f.cloud.rgb, c.rgb)
        if layout == "shuffled":
            np.testing.assert_array_equal(f.cloud.label, c.label)
        else:  # no label field: background, as read_pcd gives
            np.testing.assert_array_equal(f.cloud.label, np.zeros(c.label.shape, np.int32))
    assert [s for s, _ in read_bag(path)] == [f.stamp_ns for f in frames]


@pytest.mark.parametrize("ros, storage", KINDS)
@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_depth_images_with_camera_info_and_colour(tmp_path, ros, storage, encoding):
    from broccoli_jax.io.depth import cloud_from_depth

    rng = np.random.default_rng(1)
    intr = Intrinsics(fx=365.0, fy=366.0, cx=3.5, cy=2.5, width=8, height=6)
    depths = [rng.integers(500, 1500, (6, 8)).astype(np.uint16) for _ in range(2)]
    depths[0][0, :3] = 0  # no return
    rgb = [rng.integers(0, 256, (6, 8, 3), dtype=np.uint8) for _ in range(2)]
    path = depth_bag(_bag_path(tmp_path, ros, storage), depths, intr, ros=ros, storage=storage,
                     colours=[c[..., ::-1] for c in rgb], encoding=encoding)
    frames = list(iter_bag(path))  # the depth topic is the only one that gives frames
    assert len(frames) == 2
    for f, d, c in zip(frames, depths, rgb, strict=True):
        want = cloud_from_depth(d, intr, depth_scale=0.001)
        np.testing.assert_allclose(f.cloud.xyz, np.asarray(want.xyz), rtol=1e-6, atol=1e-7)
        assert np.isnan(f.cloud.xyz[0, :3]).all() if f.index == 0 else True
        np.testing.assert_array_equal(f.cloud.rgb, c)


def test_real_mosd_frames_through_a_bag_are_the_pcd_frames(tmp_path, test_data):
    from broccoli_jax.io import read_pcd

    paths = sorted((test_data / "mosd").glob("*.pcd"))
    assert paths, "tests/data/mosd holds the real frames"
    clouds = [read_pcd(p) for p in paths]
    path = cloud_bag(tmp_path / "mosd", clouds, ros=2, storage="mcap")
    for f, c in zip(iter_bag(path), clouds, strict=True):
        np.testing.assert_array_equal(f.cloud.xyz, c.xyz)
        np.testing.assert_array_equal(f.cloud.rgb, c.rgb)


def test_topics_chosen_named_or_refused(tmp_path):
    clouds = _clouds(2)
    ts = _typestore(2)
    other = [("/other/points", "sensor_msgs/msg/PointCloud2", 1_700_000_000_000_000_001,
              pointcloud2(ts, clouds[0], stamp_ns=1_700_000_000_000_000_001))]
    path = cloud_bag(tmp_path / "two", clouds, extra=other)
    with pytest.raises(BagError, match=r"2 topics could give frames: .*/kinect2/sd/points.*"
                       r"/other/points.*--topic"):
        list(iter_bag(path))
    assert len(list(iter_bag(path, "/other/points"))) == 1
    assert len(list(iter_bag(path, "/kinect2/sd/points"))) == 2
    with pytest.raises(BagError, match=r"two: no topic '/nope' \(its topics: /kinect2/sd/points"):
        list(iter_bag(path, "/nope"))
    info = [("/camera_info", "sensor_msgs/msg/CameraInfo", 1,
             camera_info(ts, Intrinsics(1.0, 1.0, 0.0, 0.0, 8, 6), stamp_ns=1))]
    path = cloud_bag(tmp_path / "info", clouds, extra=info)
    with pytest.raises(BagError, match="topic '/camera_info' carries sensor_msgs/msg/CameraInfo, "
                       "not frames"):
        list(iter_bag(path, "/camera_info"))


def test_bad_bags_are_named(tmp_path):
    with pytest.raises(BagError, match="nothing.bag: no such bag"):
        list(iter_bag(tmp_path / "nothing.bag"))
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 7)
    with pytest.raises(BagError, match="junk.bag: not a readable ROS bag"):
        list(iter_bag(junk))
    good = cloud_bag(tmp_path / "good.bag", _clouds(3), ros=1)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(BagError, match="cut.bag: (not a readable ROS bag|the bag is truncated)"):
        list(iter_bag(cut))


def test_frames_that_cannot_be_decoded_are_reported_and_skipped(tmp_path):
    ts = _typestore(2)
    clouds = _clouds(4)
    flat = pointcloud2(ts, Cloud(xyz=clouds[1].xyz.reshape(1, -1, 3),
                                 rgb=clouds[1].rgb.reshape(1, -1, 3), label=None), stamp_ns=5)
    T = ts.types
    no_z = pointcloud2(ts, clouds[2], stamp_ns=6)
    no_z = T["sensor_msgs/msg/PointCloud2"](**{**{k: getattr(no_z, k) for k in (
        "header", "height", "width", "is_bigendian", "point_step", "row_step", "data",
        "is_dense")}, "fields": [f for f in no_z.fields if f.name != "z"]})
    msgs = [("/pts", "sensor_msgs/msg/PointCloud2", t, m) for t, m in (
        (1, pointcloud2(ts, clouds[0], stamp_ns=1)), (5, flat), (6, no_z),
        (7, pointcloud2(ts, clouds[3], stamp_ns=7)))]
    path = write_bag(tmp_path / "mixed", msgs)
    errors = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames = list(iter_bag(path, errors=errors))
    assert [f.index for f in frames] == [0, 3]
    assert [(e.index, e.stamp_ns) for e in errors] == [(1, 5), (2, 6)]
    assert all(isinstance(e, BagFrameError) for e in errors)
    assert ("message 1 (stamp 5 ns): cannot be decoded (an unorganised cloud (48 points, "
            "height 1)") in str(errors[0])
    assert "a cloud without z (its fields: x, y, rgb)" in str(errors[1])
    assert len(caught) == 2 and "skipping" in str(caught[0].message)


def test_depth_without_camera_info_is_refused(tmp_path):
    intr = Intrinsics(fx=365.0, fy=366.0, cx=3.5, cy=2.5, width=8, height=6)
    path = depth_bag(tmp_path / "noinfo", [np.full((6, 8), 900, np.uint16)], intr, info=False)
    ts = _typestore(2)
    assert image(ts, np.zeros((6, 8), np.uint16), "16UC1", stamp_ns=0).encoding == "16UC1"
    with pytest.raises(BagError, match="noinfo: depth images on '/kinect2/sd/image_depth_rect' "
                       "but no sensor_msgs/CameraInfo topic"):
        list(iter_bag(path))


def test_list_and_iter_frames_take_a_bag(tmp_path):
    import broccoli_jax as bj

    clouds = _clouds(3)
    path = cloud_bag(tmp_path / "b.bag", clouds, ros=1)
    assert [p.name for p in bj.list_frames(path)] == ["frame_000000", "frame_000001",
                                                      "frame_000002"]
    got = list(bj.iter_frames(path))
    assert [p.stem for p, _ in got] == ["frame_000000", "frame_000001", "frame_000002"]
    for (_, c), want in zip(got, clouds, strict=True):
        np.testing.assert_array_equal(c.xyz, want.xyz)
    assert [s for s, _ in bj.read_bag(path, "/kinect2/sd/points")] == [
        1_700_000_000_000_000_000 + i * 33_333_333 for i in range(3)]


@pytest.mark.parametrize("ros, storage", KINDS)
def test_truncated_bags_are_named_and_lose_no_frame_silently(tmp_path, ros, storage):
    path = cloud_bag(_bag_path(tmp_path, ros, storage), _clouds(6), ros=ros, storage=storage)
    data = path if ros == 1 else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    raw = data.read_bytes()
    data.write_bytes(raw[: len(raw) * 2 // 3])
    frames = []
    with pytest.raises(BagError, match=rf"{path.name}: (not a readable ROS bag|the bag is "
                       r"truncated or corrupt after \d+ messages)"):
        for f in iter_bag(path):
            frames.append(f)
    assert len(frames) < 6  # what was read before the cut is all there was
