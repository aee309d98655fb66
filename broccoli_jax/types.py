"""State types shared by every stage: fixed-shape pytrees.

Every array carries the organised grid's shape ``(H, W)``: row ``v`` is the image
row (0 at the top), column ``u`` the image column. Batches put extra leading axes
in front, so ``jax.vmap`` over a stack of clouds works unchanged.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["Cloud", "Intrinsics", "KINECT_V2"]


@struct.dataclass
class Cloud:
    """An organised RGB-D point cloud.

    Attributes:
      xyz: f32[..., H, W, 3], metres in the sensor frame (x right, y down, z forward);
        NaN in all three where the sensor gave no return.
      rgb: u8[..., H, W, 3]; (0, 0, 0) where no colour was registered.
      label: i32[..., H, W] ground truth; 0 is background and k > 0 is instance k
        (stable along a sequence). Files without a label field give all zeros.
    """

    xyz: jnp.ndarray
    rgb: jnp.ndarray
    label: jnp.ndarray

    @classmethod
    def from_xyz(cls, xyz, rgb=None, label=None) -> Cloud:
        """Builds a cloud, filling colour with zeros and labels with background."""
        xyz = np.asarray(xyz, dtype=np.float32)
        if xyz.ndim < 3 or xyz.shape[-1] != 3:
            raise ValueError(f"xyz must have shape (..., H, W, 3), got {xyz.shape}")
        grid = xyz.shape[:-1]
        rgb = np.zeros(grid + (3,), np.uint8) if rgb is None else np.asarray(rgb, np.uint8)
        label = np.zeros(grid, np.int32) if label is None else np.asarray(label, np.int32)
        if rgb.shape != grid + (3,):
            raise ValueError(f"rgb must have shape {grid + (3,)}, got {rgb.shape}")
        if label.shape != grid:
            raise ValueError(f"label must have shape {grid}, got {label.shape}")
        return cls(xyz=xyz, rgb=rgb, label=label)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the organised grid."""
        return tuple(self.xyz.shape[-3:-1])

    @property
    def valid(self):
        """bool[..., H, W]: the sensor returned a point here."""
        return jnp.isfinite(self.xyz).all(axis=-1)

    @property
    def depth(self):
        """f32[..., H, W]: z in metres, NaN where there is no return."""
        return self.xyz[..., 2]


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera intrinsics of a depth image.

    ``fx, fy`` are focal lengths in pixels, ``(cx, cy)`` the principal point in pixels
    (column, row), and ``width x height`` the image size in pixels. A pixel ``(u, v)``
    with depth ``z`` maps to ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self):
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# Kinect v2 depth camera (general published figures, not from the thesis): 512 x 424,
# about 70.6 x 60 degrees field of view.
KINECT_V2 = Intrinsics(fx=365.0, fy=365.0, cx=256.0, cy=212.0, width=512, height=424)
