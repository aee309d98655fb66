"""State types shared by every stage: fixed-shape pytrees.

Every array carries the organised grid's shape ``(H, W)``: row ``v`` is the image
row (0 at the top), column ``u`` the image column. Batches put extra leading axes
in front, so ``jax.vmap`` over a stack of clouds works unchanged.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["Cloud", "Intrinsics", "KINECT_V2", "Meta", "config_dataclass", "is_concrete", "shape_repr",
           "static"]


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

    def __repr__(self) -> str:
        return shape_repr(self)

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


# --- Configs and model metadata as pytrees -------------------------------------------
#
# A config is a frozen dataclass and a pytree: the fields marked ``static()`` set a
# shape or a code path and sit in the tree's structure (jit compiles once per value);
# every other field is a leaf, traced under ``jit``, so editing it with
# ``dataclasses.replace`` or sweeping it under ``jax.vmap`` compiles nothing new. A
# ``None`` leaf ("off") is an empty subtree: switching it on or off changes the
# structure, a code path, and compiles once per state.


def static(default=dataclasses.MISSING, **kwargs):
    """A config field that sets a shape or a code path: part of the jit cache key."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def is_concrete(x) -> bool:
    """True when ``x`` is a plain number (not a tracer or an array), so a config's
    ``__post_init__`` can check its range; a traced value is checked by no one."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def config_dataclass(cls):
    """Makes ``cls`` a frozen dataclass registered as a pytree (module notes above).

    Unflattening bypasses ``__init__``, so ``__post_init__`` checks run on the values a
    user writes, never on the tracers JAX puts in the leaves."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = tuple(f.name for f in fields if not f.metadata.get("static"))
    meta = tuple(f.name for f in fields if f.metadata.get("static"))

    def flatten_with_keys(obj):
        children = [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data]
        return children, tuple(getattr(obj, n) for n in meta)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for n, v in zip(meta, aux, strict=True):
            object.__setattr__(obj, n, v)
        for n, v in zip(data, children, strict=True):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(
        cls, flatten_with_keys, unflatten,
        flatten_func=lambda obj: ([getattr(obj, n) for n in data],
                                  tuple(getattr(obj, n) for n in meta)))
    cls.static_fields = meta
    cls.traced_fields = data
    return cls


class Meta:
    """Metadata riding on a model pytree (training figures, provenance, its config) that
    stays out of the jit cache key: every ``Meta`` compares equal and hashes alike, so
    two models whose arrays have the same shapes share one compiled program. Compiled
    code must not read it (a cached trace would see the first model's); read it outside
    ``jit``, as the detectors' wrappers do.
    """

    __slots__ = ("text",)

    def __init__(self, text: str = "{}"):
        object.__setattr__(self, "text", text if isinstance(text, str) else text.text)

    def __setattr__(self, name, value):
        raise AttributeError("Meta is immutable")

    def __eq__(self, other):
        return isinstance(other, Meta)

    def __hash__(self):
        return hash(Meta)

    def __repr__(self):
        return f"Meta({len(self.text)} characters)"


def shape_repr(obj) -> str:
    """``Name(field=f32[H, W, 3], ...)``: a state pytree's fields by dtype and shape,
    not their values (a frame's arrays print as many thousand numbers)."""
    parts = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if hasattr(v, "shape") and hasattr(v, "dtype"):
            parts.append(f"{f.name}={np.dtype(v.dtype).str[1:]}{list(v.shape)}")
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            parts.append(f"{f.name}={type(v).__name__}(...)")
        else:
            parts.append(f"{f.name}={v!r}")
    return f"{type(obj).__name__}({', '.join(parts)})"
