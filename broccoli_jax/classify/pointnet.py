"""A learned segment classifier over each segment's points (past the thesis): a
PointNet (Qi et al., 2017) on ``describe.segment_lattice``'s samples and the
``describe.segment_shape`` numbers, trained with optax under augmentation of what
changes between fields (the camera's roll and tilt, head size, sensor noise, missing
points).

Every sample's xyz offset, normal and curvature pass through a shared MLP; the
segment's code is the max and the mean of those over the samples inside it, with the
share of the lattice it fills and its shape numbers; a second MLP gives the logit.
Saved like every model of the library: plain arrays plus JSON, never a pickle.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from broccoli_jax.classify.mlp import flat_params, nested_params
from broccoli_jax.classify.svm import ModelError, read_model_file, write_model_file
from broccoli_jax.describe.lattice import LATTICE_CHANNELS, XYZ_SCALE
from broccoli_jax.describe.shape import SHAPE_FEATURES
from broccoli_jax.types import Meta

__all__ = ["PointNetModel", "Augment", "fit_pointnet", "init_pointnet", "save_pointnet", "load_pointnet",
           "POINTNET_FORMAT"]

POINTNET_FORMAT = "broccoli-jax/pointnet"


class _PointNet(nn.Module):
    widths: tuple[int, ...]
    head: tuple[int, ...]

    @nn.compact
    def __call__(self, pts, shape):
        inside = pts[..., -1:]
        x = pts[..., :-1]
        for w in self.widths:
            x = nn.relu(nn.Dense(w)(x))
        x = x * inside  # ReLU codes are >= 0: a masked max is the max of x * inside
        count = jnp.sum(inside, axis=-2)
        code = jnp.concatenate([jnp.max(x, axis=-2), jnp.sum(x, axis=-2) / jnp.maximum(count, 1.0),
                                count / pts.shape[-2], shape], -1)
        for h in self.head:
            code = nn.relu(nn.Dense(h)(code))
        return nn.Dense(1)(code)[..., 0]


def _split(x, samples: int):
    """f32[..., S * 8 + 6] -> (f32[..., S, 8] samples, f32[..., 6] shape numbers)."""
    x = jnp.asarray(x, jnp.float32)
    pts = x[..., :samples * LATTICE_CHANNELS].reshape(*x.shape[:-1], samples, LATTICE_CHANNELS)
    return pts, x[..., samples * LATTICE_CHANNELS:]


@struct.dataclass
class PointNetModel:
    """A fitted point classifier: ``params`` of the flax module, the shape numbers'
    standardisation (``mean``, ``scale`` f32[6]) and, static, the lattice size, the
    layer widths and JSON metadata. Takes ``DetectorConfig(features="points")``'s
    features."""

    params: dict
    mean: jnp.ndarray
    scale: jnp.ndarray
    samples: int = struct.field(pytree_node=False)
    widths: tuple[int, ...] = struct.field(pytree_node=False)
    head: tuple[int, ...] = struct.field(pytree_node=False)
    info: Meta = struct.field(pytree_node=False, default=Meta())

    def __post_init__(self):
        object.__setattr__(self, "info", Meta(self.info))  # outside the jit cache key

    @property
    def meta(self) -> dict:
        return json.loads(self.info.text)

    @property
    def n_features(self) -> int:
        return self.samples * LATTICE_CHANNELS + SHAPE_FEATURES

    # The segment classifier's protocol, as ``SVMModel``'s.
    def decision(self, x):
        """f32[..., S * 8 + 6] features -> f32[...] logits."""
        pts, shape = _split(x, self.samples)
        return _PointNet(self.widths, self.head).apply(
            {"params": self.params}, pts, (shape - self.mean) / self.scale)

    def calibrated(self, decision):
        """Logits -> probabilities of a head."""
        return jax.nn.sigmoid(decision)


@struct.dataclass
class Augment:
    """Training-time changes of a segment's samples (traced values; 0 turns one off).

    Attributes:
      roll: the camera's roll about its optical axis, uniform in +-``roll`` radians.
      tilt: rotations about the image axes, uniform in +-``tilt`` radians.
      scale: the head's size, log-uniform in [1 / (1 + scale), 1 + scale].
      noise: sensor noise on the offsets, metres (standard deviation).
      normal_noise: on the normals (standard deviation, before renormalising).
      dropout: the largest share of the samples removed (uniform in [0, dropout]).
    """

    roll: float = float(np.pi)
    tilt: float = 0.3
    scale: float = 0.5
    noise: float = 0.002
    normal_noise: float = 0.05
    dropout: float = 0.3


def _rotation(key, aug: Augment):
    a, b, c = jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0)
    a, b, c = a * aug.roll, b * aug.tilt, c * aug.tilt
    rz = jnp.array([[jnp.cos(a), -jnp.sin(a), 0.0], [jnp.sin(a), jnp.cos(a), 0.0], [0, 0, 1.0]])
    rx = jnp.array([[1.0, 0, 0], [0, jnp.cos(b), -jnp.sin(b)], [0, jnp.sin(b), jnp.cos(b)]])
    ry = jnp.array([[jnp.cos(c), 0, jnp.sin(c)], [0, 1.0, 0], [-jnp.sin(c), 0, jnp.cos(c)]])
    return rz @ rx @ ry


def augment(key, pts, shape, aug: Augment):
    """One segment's samples f32[S, 8] and raw shape numbers f32[6], changed as ``aug``."""
    kr, ks, kn, km, kd, kf = jax.random.split(key, 6)
    rot = _rotation(kr, aug)
    s = jnp.exp(jax.random.uniform(ks, (), minval=-1.0, maxval=1.0) * jnp.log1p(aug.scale))
    inside = pts[:, 7:8]
    off = pts[:, :3] @ rot.T * s + aug.noise / XYZ_SCALE * jax.random.normal(kn, (len(pts), 3))
    n = pts[:, 3:6] @ rot.T + aug.normal_noise * jax.random.normal(km, (len(pts), 3))
    n = n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-6)
    keep = jax.random.uniform(kd, (len(pts), 1)) >= jax.random.uniform(kf, ()) * aug.dropout
    inside = inside * keep
    out = jnp.concatenate([off, n, pts[:, 6:7], inside], -1) * inside
    # The shape numbers (``segment_shape``): spreads scale with the head; its points
    # with its area, at the same distance.
    shape = shape.at[1:4].multiply(s).at[0].add(2.0 * jnp.log(s) / 10.0)
    return out, shape


@functools.partial(jax.jit, static_argnames=("widths", "head", "steps", "batch"))
def _train(key, x, y, n, mean, scale, aug, *, widths, head, steps, batch, learning_rate,
           weight_decay):
    # x, y: the n samples, then padding to a bucket size the minibatches never draw.
    samples = (x.shape[-1] - SHAPE_FEATURES) // LATTICE_CHANNELS
    module = _PointNet(widths, head)
    k_init, k_steps = jax.random.split(key)
    pts0, shape0 = _split(x[:1], samples)
    params = module.init(k_init, pts0, shape0)["params"]
    opt = optax.adamw(optax.cosine_decay_schedule(learning_rate, steps), weight_decay=weight_decay)

    def loss_fn(p, pts, shape, yb):
        logit = module.apply({"params": p}, pts, (shape - mean) / scale)
        return jnp.mean(optax.sigmoid_binary_cross_entropy(logit, yb))

    def step(carry, k):
        p, s = carry
        ki, ka = jax.random.split(k)
        idx = jax.random.randint(ki, (batch,), 0, n)
        pts, shape = _split(x[idx], samples)
        pts, shape = jax.vmap(augment, in_axes=(0, 0, 0, None))(
            jax.random.split(ka, batch), pts, shape, aug)
        loss, g = jax.value_and_grad(loss_fn)(p, pts, shape, y[idx])
        u, s = opt.update(g, s, p)
        return (optax.apply_updates(p, u), s), loss

    (params, _), losses = jax.lax.scan(step, (params, opt.init(params)),
                                       jax.random.split(k_steps, steps))
    return params, losses


@functools.partial(jax.jit, static_argnames=("widths", "head"))
def _init(key, pts, shape, *, widths, head):
    # One program: eagerly each layer's initialiser compiles on its own.
    return _PointNet(widths, head).init(key, pts, shape)


def init_pointnet(key, *, samples: int, widths: tuple[int, ...] = (32, 64, 128),
                  head: tuple[int, ...] = (64,)) -> PointNetModel:
    """A point classifier with random weights for ``samples`` lattice samples (e.g. to
    time it), its shape numbers unscaled."""
    pts = jnp.zeros((1, samples, LATTICE_CHANNELS), jnp.float32)
    params = _init(key, pts, jnp.zeros((1, SHAPE_FEATURES), jnp.float32),
                   widths=tuple(widths), head=tuple(head))["params"]
    return PointNetModel(params=params, mean=jnp.zeros(SHAPE_FEATURES),
                         scale=jnp.ones(SHAPE_FEATURES), samples=samples, widths=tuple(widths),
                         head=tuple(head), info="{}")


def fit_pointnet(key, x, y, *, widths: tuple[int, ...] = (32, 64, 128),
                 head: tuple[int, ...] = (64,), steps: int = 2000, batch: int = 256,
                 learning_rate: float = 2e-3, weight_decay: float = 1e-4,
                 aug: Augment = Augment(), meta: dict | None = None) -> PointNetModel:
    """Fits the point classifier by AdamW on minibatches (drawn with replacement, each
    segment augmented afresh) of the mean binary cross-entropy.

    Args:
      key: PRNG key (weights, minibatches, augmentation).
      x: f[N, S * 8 + 6] ``features="points"`` features; y: {0, 1}[N] (1 = head).
      widths: the shared per-sample MLP; head: the MLP on the segment's code.
      aug: the augmentation (``Augment(0, 0, 0, 0, 0, 0)``: none).
    Returns:
      PointNetModel; ``meta`` records the settings, the sample counts and the mean loss
      of the last 100 steps.
    """
    x = np.asarray(x, np.float32)
    y = np.asarray(y)
    if x.ndim != 2 or len(x) != len(y):
        raise ValueError(f"x must be [N, D] with one label per row, got {x.shape} and {y.shape}")
    samples, rest = divmod(x.shape[1] - SHAPE_FEATURES, LATTICE_CHANNELS)
    if rest or samples < 1:
        raise ValueError(f"{x.shape[1]} features per row are not a lattice of "
                         f"{LATTICE_CHANNELS}-channel samples and {SHAPE_FEATURES} shape "
                         "numbers (DetectorConfig(features='points'))")
    if set(np.unique(y)) != {0, 1}:
        raise ValueError("fit_pointnet needs both classes (0 and 1) in y")
    shape = x[:, samples * LATTICE_CHANNELS:]
    mean = shape.mean(0)
    scale = shape.std(0) + 1e-3
    # Rows padded to a power of two: a training set of another size runs the same
    # compiled training program.
    pad = (1 << max(8, (len(x) - 1).bit_length())) - len(x)
    params, losses = _train(key, jnp.asarray(np.pad(x, ((0, pad), (0, 0)))),
                            jnp.asarray(np.pad(y, (0, pad)), jnp.float32), jnp.int32(len(x)),
                            jnp.asarray(mean), jnp.asarray(scale), aug, widths=tuple(widths),
                            head=tuple(head), steps=steps, batch=batch,
                            learning_rate=learning_rate, weight_decay=weight_decay)
    info = {"widths": list(widths), "head": list(head), "steps": steps, "batch": batch,
            "learning_rate": learning_rate, "weight_decay": weight_decay,
            "augment": {k: float(v) for k, v in aug.__dict__.items()},
            "n_train": int(len(y)), "n_positive": int(y.sum()),
            "final_loss": float(np.mean(np.asarray(losses)[-100:])), **(meta or {})}
    return PointNetModel(params=params, mean=jnp.asarray(mean), scale=jnp.asarray(scale),
                         samples=samples, widths=tuple(widths), head=tuple(head),
                         info=json.dumps(info, sort_keys=True))


def save_pointnet(path, model: PointNetModel) -> Path:
    """Writes the classifier as one ``.npz`` of arrays (flattened parameter names) + JSON."""
    meta = {"format": POINTNET_FORMAT, "version": 1, "samples": model.samples,
            "widths": list(model.widths), "head": list(model.head), **model.meta}
    return write_model_file(path, {"mean": np.asarray(model.mean),
                                   "scale": np.asarray(model.scale), **flat_params(model.params)},
                            meta)


def load_pointnet(path) -> PointNetModel:
    """Reads ``save_pointnet``'s file; never unpickles. Raises ModelError naming the file."""
    data, meta = read_model_file(path)
    if meta.get("format") != POINTNET_FORMAT:
        raise ModelError(f"{path}: format {meta.get('format')!r}, expected {POINTNET_FORMAT!r}")
    if meta.get("version") != 1:
        raise ModelError(f"{path}: point classifier version {meta.get('version')!r}; this "
                         "broccoli-jax reads version 1: retrain it")
    try:
        samples, widths, head = meta.pop("samples"), tuple(meta.pop("widths")), tuple(meta.pop("head"))
        mean, scale = data["mean"], data["scale"]
    except KeyError as e:
        raise ModelError(f"{path}: not a point classifier file (missing {e})") from None
    for k in ("format", "version"):
        meta.pop(k)
    return PointNetModel(params=nested_params(data), mean=jnp.asarray(mean),
                         scale=jnp.asarray(scale), samples=int(samples), widths=widths,
                         head=head, info=json.dumps(meta, sort_keys=True))
