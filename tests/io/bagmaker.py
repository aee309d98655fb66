"""Writes ROS bags with rosbags' own writers (ROS 1, ROS 2 sqlite3 and mcap) from
Clouds, for the bag tests: PointCloud2 in two field layouts and either byte order,
depth Image + CameraInfo (+ a colour Image)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from broccoli_jax.types import Intrinsics

# Two PointCloud2 layouts: PCL's (x y z pad rgb, 32 bytes a point, as the Kinect
# drivers publish) and another field order with a float64 z and a label.
LAYOUTS = {
    "pcl": {"step": 32, "fields": [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 7)]},
    "shuffled": {"step": 24, "fields": [("rgb", 0, 6), ("z", 4, 8), ("label", 12, 5),
                                        ("y", 16, 7), ("x", 20, 7)]},
}
_NP = {5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def _typestore(ros: int):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)


def _header(ts, stamp_ns: int, frame_id: str, seq: int, ros: int):
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                             nanosec=stamp_ns % 1_000_000_000)
    if ros == 1:
        return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def pointcloud2(ts, cloud, *, stamp_ns: int, layout: str = "pcl", bigendian: bool = False,
                ros: int = 2, seq: int = 0, row_pad: int = 0):
    """A PointCloud2 message of ``cloud`` (NaN holes kept, ``is_dense`` false)."""
    T = ts.types
    lay = LAYOUTS[layout]
    xyz = np.asarray(cloud.xyz, np.float32)
    h, w = xyz.shape[:2]
    order = ">" if bigendian else "<"
    rgb = (np.zeros((h, w, 3), np.uint8) if cloud.rgb is None else np.asarray(cloud.rgb, np.uint8))
    packed = (rgb[..., 0].astype(np.uint32) << 16) | (rgb[..., 1].astype(np.uint32) << 8) | rgb[..., 2]
    label = np.zeros((h, w), np.int32) if cloud.label is None else np.asarray(cloud.label, np.int32)
    values = {"x": xyz[..., 0], "y": xyz[..., 1], "z": xyz[..., 2], "label": label}
    rows = np.zeros((h, w * lay["step"] + row_pad), np.uint8)
    pts = rows[:, :w * lay["step"]].reshape(h, w, lay["step"])
    for name, off, dt in lay["fields"]:
        kind = np.dtype(order + _NP[dt])
        if name == "rgb":
            v = packed.astype(order + "u4")
            v = v.view(order + "f4") if dt == 7 else v
        else:
            v = values[name].astype(kind)
        pts[:, :, off:off + kind.itemsize] = v[..., None].view(np.uint8).reshape(h, w, kind.itemsize)
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=1)
              for n, o, d in lay["fields"]]
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(ts, stamp_ns, "kinect2_rgb_optical_frame", seq, ros), height=h, width=w,
        fields=fields, is_bigendian=bigendian, point_step=lay["step"],
        row_step=w * lay["step"] + row_pad, data=rows.reshape(-1), is_dense=False)


def image(ts, array, encoding: str, *, stamp_ns: int, ros: int = 2, seq: int = 0,
          bigendian: bool = False):
    T = ts.types
    a = np.ascontiguousarray(array)
    if a.dtype.itemsize > 1:
        a = a.astype(a.dtype.newbyteorder(">" if bigendian else "<"))
    h, w = a.shape[:2]
    return T["sensor_msgs/msg/Image"](
        header=_header(ts, stamp_ns, "kinect2_ir_optical_frame", seq, ros), height=h, width=w,
        encoding=encoding, is_bigendian=int(bigendian), step=a.nbytes // h,
        data=a.view(np.uint8).reshape(-1))


def camera_info(ts, intr: Intrinsics, *, stamp_ns: int, ros: int = 2, seq: int = 0):
    T = ts.types
    k = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], np.float64)
    p = np.array([intr.fx, 0, intr.cx, 0, 0, intr.fy, intr.cy, 0, 0, 0, 1, 0], np.float64)
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                do_rectify=False)
    common = dict(header=_header(ts, stamp_ns, "kinect2_ir_optical_frame", seq, ros),
                  height=intr.height, width=intr.width, distortion_model="plumb_bob",
                  binning_x=0, binning_y=0, roi=roi)
    if ros == 1:
        return T["sensor_msgs/msg/CameraInfo"](D=np.zeros(5), K=k, R=np.eye(3).ravel(), P=p,
                                               **common)
    return T["sensor_msgs/msg/CameraInfo"](d=np.zeros(5), k=k, r=np.eye(3).ravel(), p=p,
                                           **common)


def write_bag(path: Path, messages, *, ros: int = 2, storage: str = "sqlite3") -> Path:
    """Writes ``messages`` [(topic, msgtype, stamp_ns, message)] in order; ``ros`` 1 writes
    a ``.bag`` file, 2 a bag folder with ``storage`` sqlite3 or mcap."""
    ts = _typestore(ros)
    if ros == 1:
        from rosbags.rosbag1 import Writer

        w, serialize = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        w = Writer(path, version=9, storage_plugin=StoragePlugin[storage.upper()])
        serialize = ts.serialize_cdr
    conns = {}
    w.open()
    try:
        for topic, msgtype, stamp, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], stamp, serialize(msg, msgtype))
    finally:
        w.close()
    return path


def cloud_bag(path: Path, clouds, *, ros: int = 2, storage: str = "sqlite3",
              layout: str = "pcl", bigendian: bool = False, topic: str = "/kinect2/sd/points",
              t0: int = 1_700_000_000_000_000_000, dt: int = 33_333_333, extra=()):
    ts = _typestore(ros)
    msgs = [(topic, "sensor_msgs/msg/PointCloud2", t0 + i * dt,
             pointcloud2(ts, c, stamp_ns=t0 + i * dt, layout=layout, bigendian=bigendian,
                         ros=ros, seq=i, row_pad=8 if layout == "shuffled" else 0))
            for i, c in enumerate(clouds)]
    return write_bag(path, sorted([*msgs, *extra], key=lambda m: m[2]), ros=ros, storage=storage)


def depth_bag(path: Path, depths_mm, intr: Intrinsics, *, colours=None, ros: int = 2,
              storage: str = "sqlite3", encoding: str = "16UC1", info: bool = True,
              t0: int = 1_700_000_000_000_000_000, dt: int = 33_333_333):
    ts = _typestore(ros)
    msgs = []
    for i, d in enumerate(depths_mm):
        t = t0 + i * dt
        if info:
            msgs.append(("/kinect2/sd/camera_info", "sensor_msgs/msg/CameraInfo", t,
                         camera_info(ts, intr, stamp_ns=t, ros=ros, seq=i)))
        if colours is not None:
            msgs.append(("/kinect2/sd/image_color_rect", "sensor_msgs/msg/Image", t,
                         image(ts, colours[i], "bgr8", stamp_ns=t, ros=ros, seq=i)))
        arr = d if encoding == "16UC1" else (np.asarray(d, np.float32) / 1000.0)
        msgs.append(("/kinect2/sd/image_depth_rect", "sensor_msgs/msg/Image", t,
                     image(ts, arr, encoding, stamp_ns=t, ros=ros, seq=i)))
    return write_bag(path, msgs, ros=ros, storage=storage)
