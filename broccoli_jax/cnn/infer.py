"""The CNN detector: probabilities -> instances (thesis §4.3.2), and its model file.

Probabilities are those of the unweighted classes: the network is trained with class
weights ``w`` (``train.class_weights``), so its softmax estimates ``p(c | x) w_c`` up to
normalisation; subtracting ``log w_c`` from the logits (the prior-shift correction)
gives back ``p(c | x)``, and the thesis's 0.5 threshold means what it says. Without the
correction, 0.5 on a network trained with broccoli weighted 10x would mean ~0.09.

Test-time augmentation (``tta``, not in the thesis; off by default): the probability is
the mean of the network's on the frame and on the frame turned 180 degrees about the
grid's centre (``turn_180``: the grid reversed along both axes, x and y of the points and
normals negated, as the training's rotation augmentation turns them), turned back. It
doubles the network's cost.

Instances: broccoli probability >= 0.5, connected components on the grid
(4-connected, the label-propagation engine), components under 200 points dropped;
a component's score is its mean probability. Each instance also gets the size
estimates and VFH features the feature-based detector gives its detections, so the
tracker and every command treat both detectors alike.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct, traverse_util

from broccoli_jax.classify.svm import ModelError, read_model_file, write_model_file
from broccoli_jax.cnn.model import CNNConfig, SegNet, apply_padded, cnn_input
from broccoli_jax.describe.vfh import vfh
from broccoli_jax.detect.pipeline import Detections, _xyz, filtered_surface, vfh_features
from broccoli_jax.detect.size import segment_sizes
from broccoli_jax.geometry.surface import SurfaceConfig
from broccoli_jax.segment.propagate import label_components
from broccoli_jax.segment.table import segment_table
from broccoli_jax.types import Meta, config_dataclass, static

__all__ = ["CNNDetectorConfig", "CNNModel", "probabilities", "cnn_detect", "instances", "turn_180",
           "save_cnn", "load_cnn", "CNN_FORMAT", "CNN_VERSION"]

CNN_FORMAT = "broccoli-jax/cnn"
CNN_VERSION = 1


@config_dataclass
class CNNDetectorConfig(SurfaceConfig):
    """How the CNN detector runs (lengths in metres): ``SurfaceConfig``'s settings (the
    filters, the normals of the input channels, the size estimate, VFH's viewpoint),
    with no sphere filter by default (the thesis feeds the whole cloud), and these.

    Static (a shape or a code path): ``SurfaceConfig``'s, the architecture,
    ``min_points``, ``capacity`` and ``tta``; every other value is traced, as in
    ``DetectorConfig``.

    Attributes:
      cnn: the network's architecture.
      probability_threshold: a pixel is broccoli at or above this probability (0.5).
      min_points: smaller components are dropped (200).
      capacity: instance rows K in Detections.
      score_threshold: mean probability at or above which an instance is a detection.
      tta: average the probabilities of the frame and of it turned 180 degrees (module
        docstring; not in the thesis).
    """

    filter_radius: float | None = None
    cnn: CNNConfig = static(CNNConfig())
    probability_threshold: float = 0.5
    min_points: int = static(200)
    capacity: int = static(96)
    score_threshold: float = 0.5
    tta: bool = static(False)

    method = "cnn"

    def __post_init__(self):
        super().__post_init__()
        if self.decimate != 1:
            raise ValueError("the CNN detector runs on the full grid (decimate=1); "
                             f"decimate={self.decimate} is the feature detector's")

    def replace(self, **changes) -> CNNDetectorConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["cnn"] = self.cnn.to_dict()
        d["viewpoint"] = list(self.viewpoint)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CNNDetectorConfig:
        d = dict(d)
        d["cnn"] = CNNConfig.from_dict(d["cnn"])
        d["viewpoint"] = tuple(d["viewpoint"])
        return cls(**d)


@struct.dataclass
class CNNModel:
    """Trained CNN weights.

    Attributes:
      params: flax's parameter tree.
      log_prior: f32[2] ``log w_c`` of the class weights the model was trained with (0
        if none), subtracted from the logits; filled from ``info`` when not given.
      info: JSON metadata (detector config, training record), read as ``meta``; it
        stays out of the jit cache key (``types.Meta``).
    """

    params: dict
    log_prior: jnp.ndarray | None = None
    info: Meta = struct.field(pytree_node=False, default=Meta())

    def __post_init__(self):
        object.__setattr__(self, "info", Meta(self.info))
        if self.log_prior is None:
            w = self.meta.get("class_weights")
            object.__setattr__(self, "log_prior", np.log(np.asarray(w, np.float32)) if w
                               else np.zeros(2, np.float32))

    @property
    def meta(self) -> dict:
        return json.loads(self.info.text)

    @property
    def config(self) -> CNNDetectorConfig:
        return CNNDetectorConfig.from_dict(self.meta["detector_config"])


def surface_input(xyz, *, config: CNNDetectorConfig):
    """(filtered xyz, normals, f32[H, W, 6] network input) of one frame."""
    xyz, surf = filtered_surface(xyz, config=config)
    return xyz, surf.normals, cnn_input(xyz, surf.normals)


def logits(params, x, *, cnn: CNNConfig):
    """Class logits f32[..., H, W, 2] of inputs ``x`` f32[..., H, W, 6] (any H, W: padded
    to a multiple of 16 and cropped back)."""
    batched = x.ndim == 4
    out = apply_padded(SegNet(cnn), params, x if batched else x[None])
    return out if batched else out[0]


_TURN_SIGN = (-1.0, -1.0, 1.0, -1.0, -1.0, 1.0)


def turn_180(x):
    """Network inputs f32[..., H, W, 6] turned 180 degrees about the grid's centre:
    pixel (i, j) moves to (H-1-i, W-1-j), and x, y of the points and normals change sign
    (the camera turned about its optical axis; ``augment.rotate`` by pi about
    ((H-1)/2, (W-1)/2)). Its own inverse."""
    return jnp.flip(x, (-3, -2)) * jnp.asarray(_TURN_SIGN, x.dtype)


def broccoli_probability(model: CNNModel, x, *, config: CNNDetectorConfig):
    """p(broccoli) f32[..., H, W] of inputs ``x`` f32[..., H, W, 6], corrected for the
    training class weights (module docstring); with ``config.tta`` the mean with the
    turned frame's."""
    def prob(x):
        z = logits(model.params, x, cnn=config.cnn) - jnp.asarray(model.log_prior, jnp.float32)
        return jax.nn.softmax(z, -1)[..., 1]

    if not config.tta:
        return prob(x)
    return 0.5 * (prob(x) + jnp.flip(prob(turn_180(x)), (-2, -1)))


def probabilities(model: CNNModel, xyz, *, config: CNNDetectorConfig | None = None):
    """Broccoli probability f32[H, W] of one frame (0 where there is no point)."""
    return _probabilities(model, xyz, model.config if config is None else config)


@jax.jit
def _probabilities(model: CNNModel, xyz, config: CNNDetectorConfig):
    xyz, _, x = surface_input(_xyz(xyz), config=config)
    return jnp.where(jnp.isfinite(xyz).all(-1), broccoli_probability(model, x, config=config),
                     0.0)


def instances(prob, xyz, nrm, *, config: CNNDetectorConfig) -> Detections:
    """Connected components of ``prob >= threshold`` as Detections (capacity K)."""
    fin = jnp.isfinite(xyz).all(-1)
    mask = fin & (prob >= config.probability_threshold)
    ones = jnp.ones(mask.shape, bool)
    label, _ = label_components(mask, ones, ones)
    k = config.capacity
    seg = segment_table(label, xyz, capacity=k, min_size=config.min_points)
    rows = jnp.where(seg.label > 0, seg.label - 1, k).ravel()
    total = jax.ops.segment_sum(prob.ravel(), rows, num_segments=k + 1)[:k]
    score = jnp.where(seg.valid, total / jnp.maximum(seg.size, 1), jnp.nan)
    width, hull_d, _ = segment_sizes(xyz, seg.label, seg.centroid, capacity=k,
                                     directions=config.hull_directions)
    feats = vfh_features(vfh(xyz, nrm, seg.label, capacity=k, viewpoint=config.viewpoint))
    clipped = jnp.clip(score, 1e-6, 1 - 1e-6)
    return Detections(
        segments=seg.label, valid=seg.valid,
        positive=seg.valid & (score >= config.score_threshold), score=score,
        decision=jnp.where(seg.valid, jnp.log(clipped / (1 - clipped)), jnp.nan),
        centroid=seg.centroid, diameter_bbox=width, diameter_hull=hull_d, size=seg.size,
        bbox_px=seg.bbox_px, features=feats, dropped=seg.dropped)


def cnn_detect(cloud, model: CNNModel, config: CNNDetectorConfig | None = None) -> Detections:
    """Finds broccoli heads in one organised frame with the CNN.

    Args:
      cloud: a Cloud or f32[H, W, 3] xyz in metres (NaN = no return). Batch with
        ``jax.vmap(cnn_detect, in_axes=(0, None, None))``.
      model: a trained CNNModel (``load_cnn``).
      config: default the model's own (read from its metadata here, outside the
        compiled program); its values are traced, as ``DetectorConfig``'s.
    Returns:
      Detections with capacity ``config.capacity``; ``score`` is the mean probability.
    """
    return cnn_detect_unchecked(cloud, model, model.config if config is None else config)


def cnn_detect_unchecked(cloud, model: CNNModel, config: CNNDetectorConfig) -> Detections:
    """``cnn_detect`` with the config given (compiled programs do not read a model's
    metadata)."""
    return cnn_detect_and_observe(cloud, model, config)[0]


@jax.jit
def cnn_detect_and_observe(cloud, model: CNNModel, config: CNNDetectorConfig):
    """(Detections, filtered xyz f32[H, W, 3], normals f32[H, W, 3]) of one frame: one
    program for detecting and for tracking (which reads the points and normals)."""
    xyz, nrm, x = surface_input(_xyz(cloud), config=config)
    prob = jnp.where(jnp.isfinite(xyz).all(-1), broccoli_probability(model, x, config=config),
                     0.0)
    return instances(prob, xyz, nrm, config=config), xyz, nrm


def save_cnn(path, model: CNNModel) -> Path:
    """Writes the weights as one ``.npz`` of plain arrays (keys are parameter paths) plus
    a JSON metadata entry; atomic, never a pickle."""
    meta = {"format": CNN_FORMAT, "version": CNN_VERSION, **model.meta}
    flat = traverse_util.flatten_dict(jax.device_get(model.params), sep="/")
    return write_model_file(path, {f"p/{k}": np.asarray(v) for k, v in flat.items()}, meta)


def load_cnn(path) -> CNNModel:
    """Reads a model written by ``save_cnn`` (``allow_pickle=False``).

    Raises:
      ModelError: naming the file, when it is not a CNN model of this format version,
        or its weights do not fit the architecture its metadata names.
    """
    path = Path(path)
    data, meta = read_model_file(path)
    if meta.get("format") != CNN_FORMAT:
        raise ModelError(f"{path}: a {meta.get('format')!r} model, not a CNN "
                         f"({CNN_FORMAT!r}); use it with --method {meta.get('method')}")
    if meta.get("version") != CNN_VERSION:
        raise ModelError(f"{path}: CNN model format version {meta.get('version')!r}; this "
                         f"broccoli-jax reads version {CNN_VERSION}: retrain it")
    meta = {k: v for k, v in meta.items() if k not in ("format", "version")}
    try:
        config = CNNDetectorConfig.from_dict(meta["detector_config"])
    except (KeyError, TypeError, ValueError) as e:
        raise ModelError(f"{path}: bad detector config in the metadata ({e})") from None
    params = traverse_util.unflatten_dict(
        {k[2:]: jnp.asarray(v) for k, v in data.items() if k.startswith("p/")}, sep="/")
    expect = jax.eval_shape(lambda: SegNet(config.cnn).init(
        jax.random.key(0), jnp.zeros((1, 16, 16, 6))))
    got = jax.tree.map(lambda a: (a.shape, a.dtype), params)
    want = jax.tree.map(lambda a: (a.shape, a.dtype), expect)
    if got != want:
        raise ModelError(f"{path}: its weights do not fit a width-{config.cnn.width} CNN")
    return CNNModel(params=params, info=json.dumps(meta, sort_keys=True))
