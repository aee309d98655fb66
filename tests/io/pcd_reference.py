"""An independent PCD decoder (numpy + python-lzf) to check what Open3D gives us."""

from __future__ import annotations

import lzf
import numpy as np

_KIND = {"F": "f", "U": "u", "I": "i"}


def decode(path):
    """Returns (header dict, structured array of the points) for binary / compressed files."""
    raw = open(path, "rb").read()
    head_end = raw.index(b"\nDATA") + 1
    head_end = raw.index(b"\n", head_end) + 1
    header = {}
    for line in raw[:head_end].decode().splitlines():
        if line and not line.startswith("#"):
            k, *v = line.split()
            header[k] = v
    fields, sizes, types = header["FIELDS"], header["SIZE"], header["TYPE"]
    counts = header.get("COUNT", ["1"] * len(fields))
    n = int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
    dtype = np.dtype([(f, f"<{_KIND[t]}{s}", (int(c),)) for f, s, t, c in
                      zip(fields, sizes, types, counts, strict=True)])
    body = raw[head_end:]
    if header["DATA"][0] == "binary":
        return header, np.frombuffer(body[: n * dtype.itemsize], dtype)
    assert header["DATA"][0] == "binary_compressed"
    csize, usize = np.frombuffer(body[:8], "<u4")
    data = lzf.decompress(body[8: 8 + int(csize)], int(usize))
    out = np.zeros(n, dtype)
    offset = 0
    for name in fields:  # binary_compressed stores each field for all points in turn
        sub = dtype[name]
        nbytes = n * sub.itemsize
        out[name] = np.frombuffer(data[offset: offset + nbytes], sub.base).reshape(
            (n,) + sub.shape)
        offset += nbytes
    return header, out


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """0x00RRGGBB (or float-packed) -> u8[..., 3]."""
    u = packed.view(np.uint32) if packed.dtype != np.uint32 else packed
    return np.stack([(u >> 16) & 255, (u >> 8) & 255, u & 255], -1).astype(np.uint8)
