"""ROS bags as a frame source: ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 ``.db3``
folders, ``.mcap``), read with ``rosbags`` (pure Python, no ROS installation).

A frame is an organised ``sensor_msgs/PointCloud2`` (height > 1), or a depth
``sensor_msgs/Image`` (``16UC1`` millimetres, ``32FC1`` metres) back-projected through
the bag's ``sensor_msgs/CameraInfo`` (``cloud_from_depth``), with a registered colour
``Image`` when the bag has one of the depth image's size. Frames are numbered in the
topic's message order and keep their header stamp (ns) and frame id. A message that
cannot be decoded is reported with its index and stamp and skipped; the rest go on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from broccoli_jax.types import Cloud, Intrinsics

__all__ = ["BagError", "BagFrame", "BagFrameError", "bag_topics", "cloud_from_pointcloud2",
           "depth_from_image", "colour_from_image", "frame_topic", "intrinsics_from_camera_info",
           "is_bag", "iter_bag", "read_bag", "suitable_topics"]

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DEPTH_ENCODINGS = {"16uc1": (np.uint16, 0.001), "mono16": (np.uint16, 0.001),
                   "32fc1": (np.float32, 1.0)}
COLOUR_ENCODINGS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)),
                    "bgra8": (4, (2, 1, 0))}
# sensor_msgs/PointField datatypes.
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


class BagError(ValueError):
    """A bag, or a topic in it, that cannot give frames; the message names the bag."""

    def __init__(self, path, problem: str):
        self.path, self.problem = Path(path), problem
        super().__init__(f"{path}: {problem}")


class BagFrameError(BagError):
    """One message that cannot be decoded: its topic index and stamp are in the message."""

    def __init__(self, path, index: int, stamp_ns: int, problem: str):
        self.index, self.stamp_ns = index, stamp_ns
        super().__init__(path, f"message {index} (stamp {stamp_ns} ns): {problem}")


@dataclasses.dataclass(frozen=True)
class BagFrame:
    """One frame of a bag: ``index`` in its topic's message order, the header's
    ``stamp_ns`` and ``frame_id``, and the organised ``cloud``."""

    index: int
    stamp_ns: int
    frame_id: str
    cloud: Cloud

    @property
    def name(self) -> str:
        return f"frame_{self.index:06d}"


def is_bag(path) -> bool:
    """A ROS 1 ``.bag`` file, an ``.mcap`` file, or a ROS 2 bag folder (its
    ``metadata.yaml``, or ``.db3`` / ``.mcap`` files)."""
    path = Path(path)
    if path.is_file():
        return path.suffix.lower() in (".bag", ".mcap", ".db3")
    if path.is_dir():
        return (path / "metadata.yaml").is_file() or any(
            p.suffix.lower() in (".db3", ".mcap") for p in path.iterdir())
    return False


def _reader(path):
    """An opened rosbags AnyReader of ``path``; any failure a BagError naming it."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise BagError(path, "no such bag")
    # A ROS 2 bag is its folder; an .mcap or .db3 file given alone is read as its folder
    # when that folder holds the bag's metadata.
    target = path.parent if path.suffix.lower() == ".db3" else path
    try:
        reader = AnyReader([target], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as err:  # rosbags raises its own errors, and OSError/KeyError inside
        raise BagError(path, f"not a readable ROS bag ({type(err).__name__}: {err})") from None
    return reader


def bag_topics(path) -> dict[str, str]:
    """{topic: message type} of a bag, e.g. ``{"/camera/points": "sensor_msgs/msg/PointCloud2"}``."""
    reader = _reader(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def suitable_topics(path) -> list[str]:
    """The topics a frame can come from: PointCloud2 topics, and Image topics whose first
    message is a depth encoding (16UC1, 32FC1)."""
    reader = _reader(path)
    try:
        return _suitable(reader)
    finally:
        reader.close()


def _suitable(reader) -> list[str]:
    out = []
    for c in reader.connections:
        if c.msgtype == POINTCLOUD2 and c.topic not in out:
            out.append(c.topic)
        elif c.msgtype == IMAGE and c.topic not in out:
            for _, _, raw in reader.messages(connections=[c]):
                try:
                    enc = reader.deserialize(raw, c.msgtype).encoding.lower()
                except Exception:
                    break
                if enc in DEPTH_ENCODINGS:
                    out.append(c.topic)
                break
    return out


def _stamp(msg) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _rows(data, height: int, row_step: int, used: int, what: str) -> np.ndarray:
    """u8[height, used] of a message's row-major ``data`` (``row_step`` bytes a row)."""
    data = np.asarray(data, np.uint8).reshape(-1)
    need = (height - 1) * row_step + used
    if data.size < need:
        raise ValueError(f"{what} holds {data.size} bytes; its header needs {need}")
    if data.size < height * row_step:  # the last row's padding may be left out
        data = np.concatenate([data, np.zeros(height * row_step - data.size, np.uint8)])
    return data[:height * row_step].reshape(height, row_step)[:, :used]


def cloud_from_pointcloud2(msg) -> Cloud:
    """An organised Cloud of a ``sensor_msgs/PointCloud2``: x, y, z (metres) in any
    field order, with the message's ``point_step``, ``row_step`` padding and byte order;
    a packed ``rgb``/``rgba`` field (float32 or uint32) as colour, a ``label`` field as
    labels (zeros for what is absent, as ``read_pcd``). NaN holes (``is_dense`` false)
    stay NaN.

    Raises ValueError for an unorganised cloud (height 1), a cloud without x, y and z,
    or data shorter than the header says."""
    h, w, step = int(msg.height), int(msg.width), int(msg.point_step)
    if h <= 1:
        raise ValueError(f"an unorganised cloud ({w} points, height {h}): the detector "
                         "works on the sensor's organised H x W grid")
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise ValueError(f"a cloud without {'/'.join(missing)} (its fields: "
                         f"{', '.join(fields) or 'none'})")
    order = ">" if msg.is_bigendian else "<"
    rows = _rows(msg.data, h, int(msg.row_step), w * step, "the cloud's data")
    pts = rows.reshape(h, w, step)

    def field(name, as_type=None):
        f = fields[name]
        kind = _FIELD_TYPES.get(int(f.datatype))
        if kind is None:
            raise ValueError(f"field {name!r} has an unknown datatype {f.datatype}")
        dt = np.dtype(order + (as_type or kind))
        off = int(f.offset)
        if off + dt.itemsize > step:
            raise ValueError(f"field {name!r} (offset {off}) runs past point_step {step}")
        return np.ascontiguousarray(pts[:, :, off:off + dt.itemsize]).view(dt)[..., 0]

    xyz = np.stack([field(n).astype(np.float32) for n in ("x", "y", "z")], axis=-1)
    rgb = None
    for name in ("rgb", "rgba"):
        if name in fields:
            v = field(name, "u4")  # the packed bytes, whatever type the field is declared
            rgb = np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], -1).astype(np.uint8)
            break
    label = field("label").astype(np.int32) if "label" in fields else None
    return Cloud.from_xyz(xyz, rgb, label)


def _image_array(msg, dtype, channels: int) -> np.ndarray:
    h, w = int(msg.height), int(msg.width)
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    rows = _rows(msg.data, h, int(msg.step), w * channels * dt.itemsize, "the image's data")
    return np.ascontiguousarray(rows).view(dt).reshape(h, w, channels)


def depth_from_image(msg) -> np.ndarray:
    """f32[H, W] metres of a depth ``sensor_msgs/Image`` (16UC1 millimetres or 32FC1
    metres); 0 and non-finite are no return (NaN)."""
    enc = msg.encoding.lower()
    if enc not in DEPTH_ENCODINGS:
        raise ValueError(f"a {msg.encoding!r} image is not depth (16UC1 or 32FC1)")
    dtype, scale = DEPTH_ENCODINGS[enc]
    z = _image_array(msg, dtype, 1)[..., 0].astype(np.float32) * np.float32(scale)
    z[~(z > 0) | ~np.isfinite(z)] = np.nan
    return z


def colour_from_image(msg) -> np.ndarray:
    """u8[H, W, 3] RGB of a colour ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8)."""
    enc = msg.encoding.lower()
    if enc not in COLOUR_ENCODINGS:
        raise ValueError(f"a {msg.encoding!r} image is not colour (rgb8, bgr8, rgba8, bgra8)")
    channels, pick = COLOUR_ENCODINGS[enc]
    return _image_array(msg, np.uint8, channels)[..., list(pick)]


def intrinsics_from_camera_info(msg) -> Intrinsics:
    """The pinhole intrinsics of a ``sensor_msgs/CameraInfo`` (its K matrix)."""
    k = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, np.float64)
    return Intrinsics(fx=float(k[0]), fy=float(k[4]), cx=float(k[2]), cy=float(k[5]),
                      width=int(msg.width), height=int(msg.height))


def _pick_topic(path, reader, topic):
    topics = {c.topic: c.msgtype for c in reader.connections}
    if topic is not None:
        if topic not in topics:
            raise BagError(path, f"no topic {topic!r} (its topics: "
                           f"{', '.join(f'{t} ({m})' for t, m in topics.items()) or 'none'})")
        if topics[topic] not in (POINTCLOUD2, IMAGE):
            raise BagError(path, f"topic {topic!r} carries {topics[topic]}, not frames "
                           "(sensor_msgs/PointCloud2, or a depth sensor_msgs/Image)")
        return topic
    found = _suitable(reader)
    if not found:
        raise BagError(path, "no topic of organised clouds or depth images (its topics: "
                       f"{', '.join(f'{t} ({m})' for t, m in topics.items()) or 'none'})")
    if len(found) > 1:
        raise BagError(path, f"{len(found)} topics could give frames: {', '.join(found)}; "
                       "name one with --topic (topic= in Python)")
    return found[0]


def frame_topic(path, topic: str | None = None) -> tuple[str, int]:
    """(the topic frames come from, its message count): ``topic``, or the bag's only
    suitable one; raises BagError as ``iter_bag`` does, before any frame is read."""
    reader = _reader(path)
    try:
        topic = _pick_topic(Path(path), reader, topic)
        return topic, sum(c.msgcount for c in reader.connections if c.topic == topic)
    finally:
        reader.close()


def _companion(reader, msgtype, topic, *, exclude=()):
    """The connection of ``msgtype`` that goes with ``topic``: the one sharing the
    longest namespace with it (``/camera/depth/image`` -> ``/camera/depth/camera_info``)."""
    cands = [c for c in reader.connections if c.msgtype == msgtype and c.topic not in exclude]
    if not cands:
        return None

    def shared(c):
        a, b = topic.strip("/").split("/"), c.topic.strip("/").split("/")
        n = 0
        while n < min(len(a), len(b)) and a[n] == b[n]:
            n += 1
        return n

    return max(cands, key=shared)


def _companions_first(stream, topic: str):
    """The messages of ``stream`` with those recorded at the same time as a frame
    (CameraInfo, colour) before it, so a frame pairs with its own colour image."""
    import itertools

    for _, group in itertools.groupby(stream, key=lambda m: m[1]):
        group = list(group)
        yield from sorted(group, key=lambda m: m[0].topic == topic)


def iter_bag(path, topic: str | None = None, *, errors: list | None = None,
             on_error=None) -> Iterator[BagFrame]:
    """Yields each frame of ``topic`` (default: the bag's only suitable topic) as a
    BagFrame, one message at a time (memory stays bounded on a bag of any length).

    A message that cannot be decoded is reported (a FrameWarning, or ``on_error(err)``),
    appended to ``errors`` as a BagFrameError, and skipped. Raises BagError for a bag
    that cannot be read, a missing topic or one of another message type, several
    suitable topics and none named, and a depth topic without CameraInfo."""
    from broccoli_jax.io.depth import cloud_from_depth
    from broccoli_jax.io.folder import report_skipped

    path = Path(path)
    reader = _reader(path)
    try:
        topic = _pick_topic(path, reader, topic)
        (conn,) = [c for c in reader.connections if c.topic == topic][:1]
        conns = [conn]
        info = colour = None
        if conn.msgtype == IMAGE:
            info = _companion(reader, CAMERA_INFO, topic)
            if info is None:
                raise BagError(path, f"depth images on {topic!r} but no "
                               "sensor_msgs/CameraInfo topic to back-project them with")
            colour = _companion(reader, IMAGE, topic, exclude=(topic,))
            conns += [c for c in (info, colour) if c is not None]
        intr = rgb = None
        if info is not None:  # the intrinsics rarely change: the first CameraInfo serves
            for _, _, raw in reader.messages(connections=[info]):  # depth images before it
                try:
                    intr = intrinsics_from_camera_info(reader.deserialize(raw, CAMERA_INFO))
                except Exception:
                    pass
                break
        index = 0
        try:
            for c, t_ns, raw in _companions_first(reader.messages(connections=conns), topic):
                if c.topic != topic:  # CameraInfo or colour: kept for the next depth image
                    try:
                        msg = reader.deserialize(raw, c.msgtype)
                        if c.msgtype == CAMERA_INFO:
                            intr = intrinsics_from_camera_info(msg)
                        else:
                            rgb = colour_from_image(msg)
                    except Exception:
                        pass  # a colour topic of another encoding, or a bad message: unused
                    continue
                i, index = index, index + 1
                stamp = t_ns
                try:
                    msg = reader.deserialize(raw, c.msgtype)
                    stamp = _stamp(msg)
                    if c.msgtype == POINTCLOUD2:
                        cloud = cloud_from_pointcloud2(msg)
                    else:
                        if intr is None:
                            raise ValueError("no CameraInfo before this depth image")
                        z = depth_from_image(msg)
                        if (intr.width, intr.height) != (z.shape[1], z.shape[0]):
                            raise ValueError(f"a {z.shape[1]} x {z.shape[0]} image; the "
                                             f"CameraInfo is {intr.width} x {intr.height}")
                        col = rgb if rgb is not None and rgb.shape[:2] == z.shape else None
                        cloud = Cloud.from_xyz(
                            np.asarray(cloud_from_depth(z, intr, depth_scale=1.0).xyz), col)
                except Exception as err:
                    report_skipped(BagFrameError(path, i, stamp, f"cannot be decoded ({err})"),
                                   errors, on_error)
                    continue
                yield BagFrame(index=i, stamp_ns=stamp, frame_id=str(msg.header.frame_id),
                               cloud=cloud)
        except BagError:
            raise
        except Exception as err:  # the bag's storage itself failed mid-way
            raise BagError(path, f"the bag is truncated or corrupt after {index} messages "
                           f"of {topic!r} ({type(err).__name__}: {err})") from None
    finally:
        reader.close()


def read_bag(path, topic: str | None = None, **kw) -> Iterator[tuple[int, Cloud]]:
    """Yields ``(stamp_ns, cloud)`` for each frame of a bag's ``topic`` (see ``iter_bag``)."""
    for frame in iter_bag(path, topic, **kw):
        yield frame.stamp_ns, frame.cloud
