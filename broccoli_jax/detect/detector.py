"""The detector protocol, and the chapter-3 detector as one pytree.

A detector is a pytree holding its model's arrays and its config (``types.Meta`` keeps
the model's metadata out of the jit cache key, ``types.config_dataclass`` the config's
values traced), with:

- ``detect(cloud) -> Detections``, compiled once per shape and static setting;
- ``detect_and_observe(cloud) -> (Detections, xyz, normals)``: the detections and the
  filtered points and normals the tracker's observation model reads;
- ``observe(cloud) -> (xyz, normals)``: those two alone (frames between detections);
- ``check()``: raises ``ModelError`` when the model cannot run with the config;
- ``with_config(**changes)``: the same model with its config edited;
- ``method``, ``capacity`` (rows K of Detections) and ``meta``.

``Detector`` (an SVM or MLP head on VFH features, or a point classifier) is here; ``cnn.CNNDetector`` has the
same methods. Tracking, evaluation and the command line take either.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
from flax import struct

from broccoli_jax.classify.svm import SVMModel
from broccoli_jax.detect.config import DetectorConfig
from broccoli_jax.detect.pipeline import (
    Detections,
    _xyz,
    check_cloud,
    check_model,
    detect_unchecked,
    frame_candidates,
    observed_surface,
    scored,
)
from broccoli_jax.geometry.grid import to_full_grid

__all__ = ["Detector", "DetectorMixin"]


def _detect_and_observe(cloud, model, config):
    # The detector's own two programs, and the filtered points and normals it computed
    # on the way, so tracking compiles no detector of its own.
    xyz = _xyz(cloud)
    cand = frame_candidates(xyz, config)
    det = scored(cand, xyz, model, config)
    if config.decimate == 1:
        return det, cand.xyz, cand.normals
    return det, *_on_full_grid(cand.xyz, cand.normals, det.segments.shape, config.decimate)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _on_full_grid(xyz, nrm, shape, factor):
    return to_full_grid(xyz, shape, factor), to_full_grid(nrm, shape, factor)


@jax.jit
def _observe(cloud, config):
    return observed_surface(cloud, config=config)


class DetectorMixin:
    """What every detector shares: a ``model`` and a ``config`` field, and these."""

    @property
    def capacity(self) -> int:
        """Rows K of its Detections."""
        return self.config.capacity

    @property
    def meta(self) -> dict:
        return self.model.meta

    def with_config(self, **changes):
        """The same model with ``config.replace(**changes)`` (``replace`` is flax's:
        it sets the model or the config whole)."""
        return dataclasses.replace(self, config=self.config.replace(**changes))


@struct.dataclass
class Detector(DetectorMixin):
    """The chapter-3 detector (thesis Fig. 3.4): a segment classifier (``SVMModel``,
    ``classify.MLPModel`` or ``classify.PointNetModel``) and the ``DetectorConfig`` it
    was trained with.

    ``Detector(model, config).detect(cloud)`` equals ``detect(cloud, model, config)``.
    """

    model: SVMModel
    config: DetectorConfig = DetectorConfig()

    @property
    def method(self) -> str:
        return self.config.method

    def check(self) -> Detector:
        """Raises ModelError when the model cannot score this config's candidates."""
        check_model(self.model, self.config)
        return self

    def detect(self, cloud) -> Detections:
        """Detections of one organised frame (a Cloud or f32[H, W, 3], metres); warns
        about a frame with no valid point or in millimetres (``check_cloud``)."""
        check_cloud(cloud)
        return detect_unchecked(cloud, self.model, self.config)

    def detect_and_observe(self, cloud):
        """(Detections, filtered xyz f32[H, W, 3], normals f32[H, W, 3]), on the frame's
        full grid whatever ``config.decimate``."""
        return _detect_and_observe(cloud, self.model, self.config)

    def observe(self, cloud):
        """(filtered xyz f32[H, W, 3], normals f32[H, W, 3]) without detecting."""
        return _observe(cloud, self.config)
