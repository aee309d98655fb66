"""The chapter-4 segmentation CNN (thesis §4.3.2, Fig. 4.2): a VGG16 encoder whose
pooling indices the decoder reuses to unpool (SegNet), with U-Net skip connections.

Encoder: blocks of 3 x 3 convolutions + ReLU (VGG16: 2, 2, 3, 3, 3 of them), channels
``width * (1, 2, 4, 8, 8)`` (64 -> 512 for the thesis-sized model); each of the first
four blocks ends in a 2 x 2 max pooling whose argmax positions are kept. Decoder, from
the deepest level up: max-unpool with that level's indices, concatenate the encoder's
features of that level (the skip), two 3 x 3 convolutions + ReLU, the second narrowing
to the next level's width. A final 1 x 1 convolution gives 2 class logits (background, broccoli); softmax
gives probabilities. 13 + 8 + 1 = 22 convolutions (the thesis counts 23).

Convolutions are padded ("SAME"), so the grid needs no cropping; its sides are padded
to a multiple of 16 (four poolings) and the output cropped back.

Batch normalisation (``SegNet(config, batch_norm=True)``, SegNet's own, not in the
thesis's VGG16) is for training only: a BatchNorm after every 3 x 3 convolution, before
its ReLU. ``fold_batch_norm`` folds the running statistics into the convolutions'
weights, giving the plain network's parameters with the same outputs, so a model file
never holds a normalisation layer and inference costs what it did.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp

from broccoli_jax.types import config_dataclass, static

__all__ = ["CNNConfig", "SegNet", "max_pool_with_indices", "max_unpool", "cnn_input",
           "pad_to_multiple", "apply_padded", "fold_batch_norm", "init_segnet", "BN_EPSILON"]

CLASSES = 2
# He initialisation: with flax's default (LeCun) every ReLU layer halves the signal's
# variance, and 20 layers without normalisation barely train.
_HE = nn.initializers.he_normal()
BN_EPSILON = 1e-5
_BN_MOMENTUM = 0.9  # ~40 steps an epoch on a CPU budget: running statistics must keep up


@config_dataclass
class CNNConfig:
    """Architecture of the segmentation CNN (static; hashable).

    Attributes:
      width: channels of the first block; the thesis-sized model is 64 (VGG16), a
        narrow one (8) trains on a CPU.
      encoder_convs: 3 x 3 convolutions per encoder block; ``len - 1`` poolings.
      decoder_convs: 3 x 3 convolutions per decoder level.
    """

    width: int = static(64)
    encoder_convs: tuple[int, ...] = static((2, 2, 3, 3, 3))
    decoder_convs: int = static(2)

    def __post_init__(self):
        if self.width < 1:
            raise ValueError(f"width must be >= 1, got {self.width}")
        if len(self.encoder_convs) < 2 or min(self.encoder_convs) < 1:
            raise ValueError(f"encoder_convs needs >= 2 blocks of >= 1 conv, got "
                             f"{self.encoder_convs}")

    @property
    def levels(self) -> int:
        """Poolings (the grid is padded to a multiple of ``2 ** levels``)."""
        return len(self.encoder_convs) - 1

    def channels(self, block: int) -> int:
        """Channels of encoder block ``block``: doubling, capped at 8 x width (512)."""
        return self.width * min(2 ** block, 8)

    def to_dict(self) -> dict:
        return {"width": self.width, "encoder_convs": list(self.encoder_convs),
                "decoder_convs": self.decoder_convs}

    @classmethod
    def from_dict(cls, d: dict) -> CNNConfig:
        return cls(width=int(d["width"]), encoder_convs=tuple(int(c) for c in d["encoder_convs"]),
                   decoder_convs=int(d["decoder_convs"]))


def max_pool_with_indices(x):
    """2 x 2 max pooling, stride 2, that also returns where each maximum was.

    Args:
      x: f32[B, H, W, C] with H and W even.
    Returns:
      (pooled f32[B, H/2, W/2, C], index i32[B, H/2, W/2, C] in 0..3: position of the
      maximum in its window, row-major; the first on ties).
    """
    b, h, w, c = x.shape
    win = x.reshape(b, h // 2, 2, w // 2, 2, c).transpose(0, 1, 3, 5, 2, 4)
    win = win.reshape(b, h // 2, w // 2, c, 4)
    idx = jnp.argmax(win, axis=-1).astype(jnp.int32)
    return jnp.max(win, axis=-1), idx


def max_unpool(x, index):
    """SegNet's max-unpooling: each value goes back where ``max_pool_with_indices``
    found its maximum; the other three places of the window are 0.

    Args:
      x: f32[B, h, w, C]; index: i32[B, h, w, C] from the matching pooling.
    Returns:
      f32[B, 2h, 2w, C].
    """
    b, h, w, c = x.shape
    onehot = jax.nn.one_hot(index, 4, dtype=x.dtype)  # [B, h, w, C, 4]
    win = (x[..., None] * onehot).reshape(b, h, w, c, 2, 2).transpose(0, 1, 4, 2, 5, 3)
    return win.reshape(b, 2 * h, 2 * w, c)


def cnn_input(xyz, normals):
    """The network's 6 input channels: xyz (metres) and normals, NaN -> 0 (thesis §4.3.1).

    Args:
      xyz, normals: f32[..., H, W, 3].
    Returns:
      f32[..., H, W, 6].
    """
    x = jnp.concatenate([jnp.asarray(xyz, jnp.float32), jnp.asarray(normals, jnp.float32)], -1)
    return jnp.where(jnp.isfinite(x), x, 0.0)


def pad_to_multiple(x, multiple: int):
    """Zero-pads axes -3 and -2 (H, W) of ``x`` [..., H, W, C] up to ``multiple``."""
    h, w = x.shape[-3], x.shape[-2]
    ph, pw = -h % multiple, -w % multiple
    pad = [(0, 0)] * (x.ndim - 3) + [(0, ph), (0, pw), (0, 0)]
    return jnp.pad(x, pad)


def apply_padded(module: SegNet, variables, x, **kwargs):
    """``module.apply(variables, x, **kwargs)`` on ``x`` f32[B, H, W, 6] of any H, W:
    zero-padded to a multiple of ``2 ** levels``, the logits cropped back to
    f32[B, H, W, 2]. With ``mutable=...`` among ``kwargs``: (logits, updated
    collections), as flax returns them."""
    h, w = x.shape[1:3]
    out = module.apply(variables, pad_to_multiple(x, 2 ** module.config.levels), **kwargs)
    if "mutable" in kwargs:
        return out[0][:, :h, :w], out[1]
    return out[:, :h, :w]


class SegNet(nn.Module):
    """Encoder-decoder of the module docstring. ``__call__(x, train=False)`` maps
    f32[B, H, W, 6] (H, W multiples of ``2 ** config.levels``) to class logits
    f32[B, H, W, 2]. With ``batch_norm``, ``train=True`` normalises by the batch's
    statistics (apply with ``mutable=["batch_stats"]``), ``train=False`` by the running
    ones."""

    config: CNNConfig
    batch_norm: bool = False

    @nn.compact
    def __call__(self, x, train: bool = False):
        cfg = self.config

        def conv_relu(x, ch, name):
            x = nn.Conv(ch, (3, 3), kernel_init=_HE, name=name)(x)
            if self.batch_norm:
                x = nn.BatchNorm(use_running_average=not train, momentum=_BN_MOMENTUM,
                                 epsilon=BN_EPSILON, name=f"{name}_bn")(x)
            return nn.relu(x)

        skips, indices = [], []
        for block, n in enumerate(cfg.encoder_convs):
            ch = cfg.channels(block)
            for i in range(n):
                x = conv_relu(x, ch, f"enc{block}_{i}")
            if block < cfg.levels:
                skips.append(x)
                x, idx = max_pool_with_indices(x)
                indices.append(idx)
        if x.shape[-1] != cfg.channels(cfg.levels - 1):  # only in shallow configurations
            x = conv_relu(x, cfg.channels(cfg.levels - 1), "bridge")
        for level in reversed(range(cfg.levels)):
            x = max_unpool(x, indices[level])
            x = jnp.concatenate([x, skips[level]], -1)
            for i in range(cfg.decoder_convs):
                # The level's last convolution already narrows to the next level's width,
                # so the indices of that level fit (SegNet's decoder).
                last = i == cfg.decoder_convs - 1
                ch = cfg.channels(max(level - 1, 0) if last else level)
                x = conv_relu(x, ch, f"dec{level}_{i}")
        return nn.Conv(CLASSES, (1, 1), name="classify")(x)


@functools.partial(jax.jit, static_argnames=("cnn", "batch_norm"))
def init_segnet(key, *, cnn: CNNConfig, batch_norm: bool = False) -> dict:
    """Random variables of ``SegNet(cnn, batch_norm=...)`` ({"params"}, plus
    {"batch_stats"} with batch norm), as one program: eagerly each layer's
    initialiser compiles on its own, and a ``jax.jit`` of a new module's ``init`` is a
    new function to trace at every call."""
    return SegNet(cnn, batch_norm=batch_norm).init(key, jnp.zeros((1, 16, 16, 6)))


def fold_batch_norm(variables) -> dict:
    """The plain ``SegNet(config)``'s variables ``{"params": ...}`` equal to
    ``SegNet(config, batch_norm=True)`` in inference mode.

    Each BatchNorm after a convolution ``y = W * x + b`` computes ``s (y - mean) + beta``
    with ``s = gamma / sqrt(var + eps)``, i.e. the convolution with kernel ``W s`` (per
    output channel) and bias ``(b - mean) s + beta``.

    Args:
      variables: ``{"params", "batch_stats"}`` of a batch-normalised SegNet.
    """
    params, stats = variables["params"], variables["batch_stats"]
    out = {}
    for name, p in params.items():
        if name.endswith("_bn"):
            continue
        bn = params.get(f"{name}_bn")
        if bn is None:
            out[name] = p
            continue
        st = stats[f"{name}_bn"]
        s = bn["scale"] * jax.lax.rsqrt(st["var"] + BN_EPSILON)
        out[name] = {"kernel": p["kernel"] * s, "bias": (p["bias"] - st["mean"]) * s + bn["bias"]}
    return {"params": out}
