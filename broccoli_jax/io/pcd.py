"""Organised PCD files: read and write, keeping the W x H grid, NaNs and labels.

Open3D's tensor reader/writer does the decoding and encoding of the data section
(ascii, binary, binary_compressed; any field order; ``rgb``/``rgba`` packed as float
or uint; extra fields such as ``label``). What it lacks is written here: a strict
header parser (Open3D only warns and returns an empty cloud on a bad file), checks
that the data matches the header, and the organisation (Open3D writes every cloud
as ``WIDTH N HEIGHT 1``; the header is rewritten with the real grid).
"""

from __future__ import annotations

import contextlib
import dataclasses
import struct as _struct
from pathlib import Path

import numpy as np

from broccoli_jax.io.atomic import atomic_path
from broccoli_jax.types import Cloud

__all__ = ["PCDError", "PCDHeader", "parse_pcd_header", "read_pcd_header", "read_pcd", "write_pcd"]

DATA_KINDS = ("ascii", "binary", "binary_compressed")
_VALID_SIZES = {"F": (4, 8), "U": (1, 2, 4, 8), "I": (1, 2, 4, 8)}
_MAX_HEADER_BYTES = 64 * 1024
_MAX_POINTS = 1 << 28  # far past any depth camera; guards against absurd headers


class PCDError(ValueError):
    """A PCD file that cannot be read as asked; the message names the file."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclasses.dataclass(frozen=True)
class PCDHeader:
    """The parsed header of a PCD v0.7 file.

    ``data_offset`` is the byte offset of the data section; ``point_bytes`` the size of
    one point record in the binary layouts.
    """

    fields: tuple[str, ...]
    sizes: tuple[int, ...]
    types: tuple[str, ...]
    counts: tuple[int, ...]
    width: int
    height: int
    points: int
    viewpoint: tuple[float, ...]
    data: str
    data_offset: int
    version: str = "0.7"

    @property
    def organized(self) -> bool:
        return self.height > 1

    @property
    def point_bytes(self) -> int:
        return sum(s * c for s, c in zip(self.sizes, self.counts, strict=True))


def _ints(path, key, values, *, minimum):
    out = []
    for v in values:
        try:
            i = int(v)
        except ValueError:
            raise PCDError(path, f"{key} must hold integers, got {v!r}") from None
        if i < minimum:
            raise PCDError(path, f"{key} must be >= {minimum}, got {i}")
        out.append(i)
    return tuple(out)


def parse_pcd_header(raw: bytes, path="<bytes>") -> PCDHeader:
    """Parses the header at the start of ``raw`` (the file's first bytes).

    Raises PCDError, naming ``path``, for anything that is not a well-formed
    v0.7 header: missing or repeated keys, fields whose SIZE/TYPE/COUNT disagree,
    unknown DATA or TYPE, POINTS != WIDTH x HEIGHT, or no x/y/z fields.
    """
    end = raw.find(b"\nDATA")
    if raw.startswith(b"DATA"):
        end = -1
    elif end < 0:
        limit = "" if len(raw) < _MAX_HEADER_BYTES else f" in its first {_MAX_HEADER_BYTES} bytes"
        raise PCDError(path, f"not a PCD file: no DATA line{limit}")
    eol = raw.find(b"\n", end + 1)
    if eol < 0:
        eol = len(raw)
    head = raw[: eol]
    try:
        text = head.decode("ascii")
    except UnicodeDecodeError:
        raise PCDError(path, "not a PCD file: the header is not ASCII text") from None

    entries: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key not in ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT",
                       "VIEWPOINT", "POINTS", "DATA"):
            raise PCDError(path, f"unknown header line {line[:60]!r}")
        if key in entries:
            raise PCDError(path, f"header line {key} appears twice")
        entries[key] = values

    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "DATA"):
        if key not in entries:
            raise PCDError(path, f"header has no {key} line")
    fields = tuple(entries["FIELDS"])
    if not fields:
        raise PCDError(path, "FIELDS is empty")
    named = [f for f in fields if f != "_"]  # "_" marks padding and may repeat
    if len(set(named)) != len(named):
        raise PCDError(path, f"FIELDS names a field twice: {' '.join(fields)}")
    sizes = _ints(path, "SIZE", entries["SIZE"], minimum=1)
    types = tuple(entries["TYPE"])
    counts = _ints(path, "COUNT", entries.get("COUNT", ["1"] * len(fields)), minimum=1)
    for key, seq in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(seq) != len(fields):
            raise PCDError(path, f"{key} has {len(seq)} entries but FIELDS has {len(fields)}")
    for name, t, s in zip(fields, types, sizes, strict=True):
        if t not in _VALID_SIZES:
            raise PCDError(path, f"unknown TYPE {t!r} for field {name!r} (expected F, U or I)")
        if s not in _VALID_SIZES[t]:
            raise PCDError(path, f"field {name!r}: TYPE {t} cannot have SIZE {s}")
    for axis in "xyz":
        if axis not in fields:
            raise PCDError(path, f"no {axis!r} field (FIELDS {' '.join(fields)})")

    (width,) = _ints(path, "WIDTH", entries["WIDTH"][:1] or ["?"], minimum=1)
    (height,) = _ints(path, "HEIGHT", entries["HEIGHT"][:1] or ["?"], minimum=1)
    if len(entries["WIDTH"]) != 1 or len(entries["HEIGHT"]) != 1:
        raise PCDError(path, "WIDTH and HEIGHT take one integer each")
    if width * height > _MAX_POINTS:
        raise PCDError(path, f"WIDTH x HEIGHT = {width * height} points is implausibly large")
    if "POINTS" in entries:
        if len(entries["POINTS"]) != 1:
            raise PCDError(path, "POINTS takes one integer")
        (points,) = _ints(path, "POINTS", entries["POINTS"], minimum=0)
        if points != width * height:
            raise PCDError(path, f"POINTS {points} disagrees with WIDTH x HEIGHT = "
                                 f"{width} x {height} = {width * height}")
    else:
        points = width * height

    viewpoint = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    if "VIEWPOINT" in entries:
        try:
            viewpoint = tuple(float(v) for v in entries["VIEWPOINT"])
        except ValueError:
            raise PCDError(path, "VIEWPOINT must hold 7 numbers") from None
        if len(viewpoint) != 7 or not all(np.isfinite(viewpoint)):
            raise PCDError(path, "VIEWPOINT must hold 7 finite numbers")

    data = entries["DATA"]
    if len(data) != 1 or data[0] not in DATA_KINDS:
        raise PCDError(path, f"unknown DATA {' '.join(data)!r} (expected one of {DATA_KINDS})")
    version = entries.get("VERSION", ["0.7"])
    return PCDHeader(
        fields=fields, sizes=sizes, types=types, counts=counts, width=width, height=height,
        points=points, viewpoint=viewpoint, data=data[0], data_offset=min(eol + 1, len(raw)),
        version=" ".join(version),
    )


def read_pcd_header(path) -> PCDHeader:
    """Reads and checks the header of the PCD file at ``path``."""
    path = Path(path)
    if not path.exists():
        raise PCDError(path, "no such file")
    if path.is_dir():
        raise PCDError(path, "is a directory, not a PCD file")
    with open(path, "rb") as f:
        raw = f.read(_MAX_HEADER_BYTES)
    return parse_pcd_header(raw, path)


def _check_data_size(path: Path, header: PCDHeader) -> None:
    size = path.stat().st_size
    available = size - header.data_offset
    if header.data == "ascii":
        # Open3D pads a short ascii file with zeros instead of failing: count the rows.
        with open(path, "rb") as f:
            f.seek(header.data_offset)
            rows = [r for r in f.read().split(b"\n") if r.strip()]
        if len(rows) != header.points:
            raise PCDError(path, f"{'truncated: ' if len(rows) < header.points else ''}DATA ascii "
                                 f"holds {len(rows)} rows, the header promises {header.points} "
                                 "points")
        values = sum(header.counts)
        for i in {0, len(rows) - 1} if rows else ():
            if len(rows[i].split()) != values:
                raise PCDError(path, f"DATA ascii row {i + 1} has {len(rows[i].split())} values, "
                                     f"FIELDS/COUNT need {values}")
    elif header.data == "binary":
        need = header.points * header.point_bytes
        if available < need:
            raise PCDError(path, f"truncated: DATA binary needs {need} bytes for "
                                 f"{header.points} points, the file holds {available}")
    elif header.data == "binary_compressed":
        if available < 8:
            raise PCDError(path, "truncated: DATA binary_compressed has no size words")
        with open(path, "rb") as f:
            f.seek(header.data_offset)
            compressed, uncompressed = _struct.unpack("<II", f.read(8))
        need = header.points * header.point_bytes
        if uncompressed != need:
            raise PCDError(path, f"binary_compressed block decompresses to {uncompressed} bytes, "
                                 f"but {header.points} points of {header.point_bytes} bytes "
                                 f"need {need}")
        if available - 8 < compressed:
            raise PCDError(path, f"truncated: compressed block of {compressed} bytes, "
                                 f"the file holds {available - 8}")


@contextlib.contextmanager
def _quiet_open3d():
    import open3d as o3d

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        yield o3d


def read_pcd(path, *, require_organized: bool = True) -> Cloud:
    """Reads a PCD file into a Cloud with the file's ``HEIGHT x WIDTH`` grid.

    Args:
      path: a ``.pcd`` file (DATA ascii, binary or binary_compressed; fields in any
        order; colour as ``rgb`` or ``rgba``, packed float or uint; optional ``label``).
      require_organized: refuse files with HEIGHT 1 (an unorganised cloud). When False
        such a file becomes a ``1 x N`` grid.

    Returns:
      Cloud with ``xyz`` f32[H, W, 3] (NaN kept), ``rgb`` u8[H, W, 3] (zeros when the
      file has no colour) and ``label`` i32[H, W] (zeros when it has no label).
    """
    path = Path(path)
    header = read_pcd_header(path)
    if require_organized and not header.organized:
        raise PCDError(path, f"unorganised cloud (WIDTH {header.width}, HEIGHT 1): the "
                             "detectors and the tracker need the sensor's organised H x W "
                             "grid (record the organised cloud, or write it from the depth "
                             "image)")
    _check_data_size(path, header)
    with _quiet_open3d() as o3d:
        try:
            pc = o3d.t.io.read_point_cloud(str(path), remove_nan_points=False,
                                           remove_infinite_points=False)
        except RuntimeError as err:
            raise PCDError(path, f"Open3D could not decode the data: {err}") from None
    if "positions" not in pc.point:
        raise PCDError(path, f"the data section could not be decoded (truncated or corrupt "
                             f"{header.data} data)")
    xyz = pc.point["positions"].numpy()
    if xyz.shape[0] != header.points:
        raise PCDError(path, f"the data section holds {xyz.shape[0]} points, the header "
                             f"promises {header.points}")
    grid = (header.height, header.width)
    # Copies, not views of Open3D's buffers: a view kept alive past the interpreter's
    # exit outlives Open3D's allocator, which then reports a leak and the process
    # exits with status 1.
    xyz = np.array(xyz.reshape(grid + (3,)), dtype=np.float32, copy=True)
    rgb = None
    if "colors" in pc.point:
        rgb = np.array(pc.point["colors"].numpy().reshape(grid + (3,)), copy=True)
        if rgb.dtype != np.uint8:  # Open3D gives float colours for some layouts
            rgb = np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)
    label = None
    if "label" in pc.point:
        raw_label = pc.point["label"].numpy().reshape(grid)
        if raw_label.max(initial=0) > np.iinfo(np.int32).max:
            raise PCDError(path, "label values do not fit in int32")
        label = raw_label.astype(np.int32)
    del pc
    return Cloud.from_xyz(xyz, rgb, label)


def write_pcd(path, cloud: Cloud, *, data: str = "binary_compressed",
              viewpoint=(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)) -> Path:
    """Writes ``cloud`` as an organised PCD file (``FIELDS x y z rgb label``).

    The file appears whole or not at all: it is written beside ``path`` under a
    temporary name and renamed into place.

    Args:
      path: where to write.
      cloud: a single (unbatched) Cloud, xyz f32[H, W, 3].
      data: "ascii", "binary" or "binary_compressed".
      viewpoint: the VIEWPOINT header entry (translation then quaternion w x y z).
    """
    if data not in DATA_KINDS:
        raise ValueError(f"data must be one of {DATA_KINDS}, got {data!r}")
    xyz = np.asarray(cloud.xyz, np.float32)
    if xyz.ndim != 3:
        raise ValueError(f"write_pcd takes one cloud with xyz (H, W, 3), got {xyz.shape}")
    height, width = xyz.shape[:2]
    label = np.asarray(cloud.label)
    if label.min(initial=0) < 0:
        raise ValueError("labels must be >= 0 to be written as PCD uint32")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _quiet_open3d() as o3d:
        pc = o3d.t.geometry.PointCloud()
        pc.point["positions"] = o3d.core.Tensor(xyz.reshape(-1, 3))
        pc.point["colors"] = o3d.core.Tensor(np.asarray(cloud.rgb, np.uint8).reshape(-1, 3))
        pc.point["label"] = o3d.core.Tensor(label.astype(np.uint32).reshape(-1, 1))
        with atomic_path(path, suffix=".pcd") as tmp:  # Open3D picks the format by suffix
            ok = o3d.t.io.write_point_cloud(tmp, pc, write_ascii=data == "ascii",
                                            compressed=data == "binary_compressed")
            if not ok:
                raise OSError(f"{path}: Open3D failed to write the file")
            _organise_header(tmp, width, height, viewpoint)
    return path


def _organise_header(tmp: str, width: int, height: int, viewpoint) -> None:
    """Rewrites Open3D's ``WIDTH N / HEIGHT 1`` header lines with the organised grid."""
    with open(tmp, "rb") as f:
        raw = f.read()
    header = parse_pcd_header(raw[:_MAX_HEADER_BYTES], tmp)
    if header.points != width * height:
        raise OSError(f"{tmp}: Open3D wrote {header.points} points, expected {width * height}")
    lines = raw[: header.data_offset].decode("ascii").splitlines()
    vp = " ".join(f"{v:g}" for v in viewpoint)
    replace = {"WIDTH": f"WIDTH {width}", "HEIGHT": f"HEIGHT {height}", "VIEWPOINT": f"VIEWPOINT {vp}"}
    lines = [replace.get(line.split(" ", 1)[0], line) for line in lines]
    with open(tmp, "wb") as f:
        f.write(("\n".join(lines) + "\n").encode("ascii"))
        f.write(raw[header.data_offset:])
