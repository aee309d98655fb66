"""Where the detectors meet: ``CNNDetector`` (the chapter-4 network as a detector with
the protocol of ``detect.detector``), one loader for every model file, and the
adaptor from (model, config) pairs to detectors."""

from __future__ import annotations

from pathlib import Path

import jax
from flax import struct

from broccoli_jax.classify.mlp import MLP_FORMAT, MLPModel, load_mlp
from broccoli_jax.classify.pointnet import POINTNET_FORMAT, PointNetModel, load_pointnet
from broccoli_jax.classify.svm import MODEL_FORMAT, ModelError, SVMModel, load_model, read_model_file
from broccoli_jax.cnn.infer import (
    CNN_FORMAT,
    CNNDetectorConfig,
    CNNModel,
    cnn_detect_and_observe,
    cnn_detect_unchecked,
    load_cnn,
    surface_input,
)
from broccoli_jax.detect.config import DetectorConfig
from broccoli_jax.detect.detector import Detector, DetectorMixin
from broccoli_jax.detect.pipeline import Detections, check_cloud
from broccoli_jax.detect.training import default_model

__all__ = ["CNNDetector", "as_detector", "load_detector", "default_detector", "run_detector",
           "run_detector_unchecked"]


@jax.jit
def _cnn_observe(cloud, config):
    xyz, nrm, _ = surface_input(cloud, config=config)
    return xyz, nrm


@struct.dataclass
class CNNDetector(DetectorMixin):
    """The learned detector (thesis ch. 4): a ``CNNModel`` and its ``CNNDetectorConfig``,
    with ``detect.Detector``'s methods."""

    model: CNNModel
    config: CNNDetectorConfig = CNNDetectorConfig()

    @property
    def method(self) -> str:
        return "cnn"

    def check(self) -> CNNDetector:
        return self

    def detect(self, cloud) -> Detections:
        check_cloud(cloud)
        return cnn_detect_unchecked(cloud, self.model, self.config)

    def detect_and_observe(self, cloud):
        return cnn_detect_and_observe(cloud, self.model, self.config)

    def observe(self, cloud):
        return _cnn_observe(cloud, self.config)


_DETECTORS = {SVMModel: Detector, MLPModel: Detector, PointNetModel: Detector,
              CNNModel: CNNDetector}
_CONFIGS = {SVMModel: DetectorConfig, MLPModel: DetectorConfig, PointNetModel: DetectorConfig,
            CNNModel: CNNDetectorConfig}


def as_detector(model, config=None):
    """A detector from a detector (returned as it is, ``config`` must then be None) or a
    model and its config (None: the config the model records, else the defaults),
    checked."""
    if hasattr(model, "detect_and_observe"):
        if config is not None:
            raise ValueError("pass a detector alone, or a model and its config")
        return model.check()
    kind = _DETECTORS.get(type(model))
    if kind is None:
        raise TypeError(f"not a detector or a model: {type(model).__name__}")
    if config is None:
        config = _trained_config(model)
    return kind(model=model, config=config).check()


def _trained_config(model):
    d = model.meta.get("detector_config")
    return _CONFIGS[type(model)]() if d is None else _CONFIGS[type(model)].from_dict(d)


_LOADERS = {MODEL_FORMAT: load_model, MLP_FORMAT: load_mlp, POINTNET_FORMAT: load_pointnet,
            CNN_FORMAT: load_cnn}


def load_detector(path):
    """The detector a model file holds (SVM, MLP head, point classifier or CNN), with the config it was
    trained with. Raises ModelError naming the file when it is not a model of ours."""
    path = Path(path)
    _, meta = read_model_file(path)
    loader = _LOADERS.get(meta.get("format"))
    if loader is None:
        raise ModelError(f"{path}: not a broccoli-jax model (format {meta.get('format')!r})")
    return as_detector(loader(path))


def default_detector(method: str = "oes", *, realtime: bool = False,
                     features: str | None = None) -> Detector:
    """The shipped detector for ``method`` (``detect.default_model``) as one object;
    ``realtime``: the one on the decimated grid; ``features``: "points" (the point
    classifier; the default for OES) or "vfh" (the thesis's SVM)."""
    model, config = default_model(method, realtime=realtime, features=features)
    return Detector(model=model, config=config).check()


def run_detector(cloud, model, config=None):
    """Any detector on one frame (a detector, or a model and its config): Detections."""
    return as_detector(model, config).detect(cloud)


def run_detector_unchecked(cloud, model, config):
    """``run_detector`` inside a compiled program whose caller checked the model
    outside it (``as_detector``)."""
    return _DETECTORS[type(model)](model=model, config=config).detect(cloud)
