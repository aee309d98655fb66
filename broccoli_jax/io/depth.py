"""Depth images plus pinhole intrinsics -> organised clouds (as PCL's grabbers do)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from broccoli_jax.types import Cloud, Intrinsics

__all__ = ["cloud_from_depth", "read_depth_image", "read_intrinsics_xml", "DepthError"]


class DepthError(ValueError):
    """A depth image or intrinsics file that cannot be used; the message names the file."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        super().__init__(f"{self.path}: {problem}")


def cloud_from_depth(depth, intrinsics: Intrinsics, *, depth_scale: float, rgb=None,
                     label=None) -> Cloud:
    """Back-projects a depth image into an organised cloud.

    ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``, ``z = depth * depth_scale`` for
    pixel column ``u`` and row ``v``; a depth of 0 (or non-finite) is no return and
    becomes NaN. Pure ``jnp``, so it runs under ``jit``/``vmap`` with ``intrinsics``
    and ``depth_scale`` static.

    Args:
      depth: [..., H, W] raw depth (e.g. u16 millimetres).
      intrinsics: the depth camera's intrinsics; its size must be W x H.
      depth_scale: metres per depth unit (0.001 for millimetres).
      rgb: optional u8[..., H, W, 3] registered colour.
      label: optional i32[..., H, W] labels.

    Returns:
      Cloud with xyz f32[..., H, W, 3] in metres.
    """
    depth = jnp.asarray(depth)
    h, w = depth.shape[-2:]
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise ValueError(f"depth image is {w}x{h} but the intrinsics are for "
                         f"{intrinsics.width}x{intrinsics.height}")
    if not depth_scale > 0:
        raise ValueError(f"depth_scale must be positive, got {depth_scale}")
    z = depth.astype(jnp.float32) * jnp.float32(depth_scale)
    z = jnp.where(jnp.isfinite(z) & (z > 0), z, jnp.nan)
    u = jnp.arange(w, dtype=jnp.float32) - intrinsics.cx
    v = jnp.arange(h, dtype=jnp.float32)[:, None] - intrinsics.cy
    x = u * z / jnp.float32(intrinsics.fx)
    y = v * z / jnp.float32(intrinsics.fy)
    xyz = jnp.stack([x, y, z], axis=-1)
    grid = depth.shape
    rgb = jnp.zeros(grid + (3,), jnp.uint8) if rgb is None else jnp.asarray(rgb, jnp.uint8)
    label = jnp.zeros(grid, jnp.int32) if label is None else jnp.asarray(label, jnp.int32)
    if rgb.shape != grid + (3,):
        raise ValueError(f"rgb must have shape {grid + (3,)}, got {rgb.shape}")
    return Cloud(xyz=xyz, rgb=rgb, label=label)


def read_depth_image(path) -> np.ndarray:
    """Reads a single-channel depth image (16-bit TIFF or PNG) as [H, W]."""
    path = Path(path)
    if not path.is_file():
        raise DepthError(path, "no such file")
    try:
        if path.suffix.lower() in (".tif", ".tiff"):
            import tifffile

            img = tifffile.imread(path)
        else:
            from PIL import Image

            img = np.asarray(Image.open(path))
    except Exception as err:  # noqa: BLE001 - any decoder failure is a bad file
        raise DepthError(path, f"cannot decode the image: {err}") from None
    if img.ndim != 2:
        raise DepthError(path, f"a depth image has one channel, this one has shape {img.shape}")
    return img


def read_intrinsics_xml(path, *, width: int, height: int) -> tuple[Intrinsics, float]:
    """Reads PCL's grabber XML (``<depth><focal_length_x>…``) -> (intrinsics, depth scale)."""
    path = Path(path)
    if not path.is_file():
        raise DepthError(path, "no such file")
    # PCL writes two top-level elements (<rgb> and <depth>), so wrap them in one root.
    text = path.read_text(errors="replace")
    if text.lstrip().startswith("<?xml"):
        text = text.split("?>", 1)[1]
    try:
        root = ET.fromstring(f"<root>{text}</root>")
    except ET.ParseError as err:
        raise DepthError(path, f"not well-formed XML: {err}") from None
    node = root.find("depth")
    if node is None:
        raise DepthError(path, "no <depth> element")

    def value(tag, default=None):
        el = node.find(tag)
        if el is None or el.text is None:
            if default is None:
                raise DepthError(path, f"<depth> has no <{tag}>")
            return default
        try:
            return float(el.text)
        except ValueError:
            raise DepthError(path, f"<{tag}> is not a number: {el.text!r}") from None

    intr = Intrinsics(fx=value("focal_length_x"), fy=value("focal_length_y"),
                      cx=value("principal_point_x"), cy=value("principal_point_y"),
                      width=width, height=height)
    return intr, value("z_multiplication_factor", 0.001)
