"""Detect-and-track over frames (thesis Fig. 5.2): either detector, the observation
the filter reads, and a streaming loop for folders too long to stack in memory.

``run_sequence`` is the compiled path for stacked sequences (experiments, sweeps);
``track_frames`` runs the same compiled step frame by frame, detecting every k-th.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Iterator

import jax
import numpy as np

from broccoli_jax.cnn.infer import CNNModel, cnn_detect
from broccoli_jax.detect.pipeline import candidates, filtered_surface, score_candidates
from broccoli_jax.track.config import TrackerConfig
from broccoli_jax.track.state import Measurements, Observation, TrackFrame
from broccoli_jax.track.tracker import tracker_init, tracker_step

__all__ = ["observation", "detect_and_observe", "track_frames"]


@functools.partial(jax.jit, static_argnames=("config",))
def observation(cloud, config) -> Observation:
    """The filter's view of a frame: the detector config's sphere filter and normals
    (a DetectorConfig or CNNDetectorConfig)."""
    xyz, surf = filtered_surface(cloud, config=config)
    return Observation(xyz=xyz, normals=surf.normals)


@functools.partial(jax.jit, static_argnames=("config", "size"))
def detect_and_observe(cloud, model, config, *, size: str = "bbox"
                       ) -> tuple[Observation, Measurements]:
    """Runs the detector (SVM pipeline or CNN, by the model's type) on one frame and
    returns what the tracker reads: (Observation, Measurements). ``size``: the head
    diameter the measurements carry ("bbox" or "hull", ``Measurements.from_detections``)."""
    if isinstance(model, CNNModel):
        det = cnn_detect(cloud, model, config)
        return observation(cloud, config), Measurements.from_detections(det, size=size)
    cand = candidates(cloud, config=config)
    det = score_candidates(cand, model, config=config)
    return (Observation(xyz=cand.xyz, normals=cand.normals),
            Measurements.from_detections(det, size=size))


_step = jax.jit(tracker_step, static_argnames=("config",))


def track_frames(key, frames: Iterable, model, *, detector_config,
                 config: TrackerConfig = TrackerConfig(), detect_every: int = 1,
                 size: str = "bbox") -> Iterator[tuple[TrackFrame, Measurements]]:
    """Tracks a stream of frames; yields (TrackFrame, Measurements) per frame as numpy.

    Args:
      key: PRNG key (folded with the frame number).
      frames: Clouds or f32[H, W, 3] arrays, in time order, all of one size.
      model: SVMModel or CNNModel; detector_config its (static) config.
      detect_every: run the detector on frames 0, k, 2k, ...; in between the filter
        only predicts (thesis §5.6.2.2).
      size: the head diameter carried onto the tracks, "bbox" (x extent) or "hull".
    """
    if detect_every < 1:
        raise ValueError(f"detect_every must be >= 1, got {detect_every}")
    tracks = tracker_init(config)
    capacity = None
    for i, cloud in enumerate(frames):
        if i % detect_every == 0:
            obs, meas = detect_and_observe(cloud, model, detector_config, size=size)
            capacity = meas.valid.shape[0]
        else:
            obs = observation(cloud, detector_config)
            meas = Measurements.empty(capacity)
        tracks, out = _step(jax.random.fold_in(key, i), tracks, obs, meas, config=config)
        yield jax.tree.map(np.asarray, out), jax.tree.map(np.asarray, meas)
