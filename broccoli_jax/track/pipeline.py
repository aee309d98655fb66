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

from broccoli_jax.cnn.detector import as_detector
from broccoli_jax.detect.pipeline import filtered_surface
from broccoli_jax.track.config import TrackerConfig
from broccoli_jax.track.state import Measurements, Observation, TrackFrame
from broccoli_jax.track.tracker import tracker_init, tracker_step

__all__ = ["observation", "detect_and_observe", "track_frames", "track_sequence"]


@jax.jit
def observation(cloud, config) -> Observation:
    """The filter's view of a frame: the detector config's sphere filter and normals
    (a DetectorConfig or CNNDetectorConfig)."""
    xyz, surf = filtered_surface(cloud, config=config)
    return Observation(xyz=xyz, normals=surf.normals)


def detect_and_observe(cloud, model, config=None, *, size: str = "bbox"
                       ) -> tuple[Observation, Measurements]:
    """Runs a detector (``Detector``, ``CNNDetector``, or a model and its config) on one
    frame and returns what the tracker reads: (Observation, Measurements). ``size``: the
    head diameter the measurements carry ("bbox" or "hull",
    ``Measurements.from_detections``)."""
    return _detect_and_observe(cloud, as_detector(model, config), size=size)


@functools.partial(jax.jit, static_argnames=("size",))
def _detect_and_observe(cloud, detector, *, size):
    det, xyz, nrm = detector.detect_and_observe(cloud)
    return Observation(xyz=xyz, normals=nrm), Measurements.from_detections(det, size=size)


@jax.jit
def _observe(cloud, detector):
    xyz, nrm = detector.observe(cloud)
    return Observation(xyz=xyz, normals=nrm)


_step = jax.jit(tracker_step)


def track_frames(key, frames: Iterable, model, *, detector_config=None,
                 config: TrackerConfig = TrackerConfig(), detect_every: int = 1,
                 size: str = "bbox") -> Iterator[tuple[TrackFrame, Measurements]]:
    """Tracks a stream of frames; yields (TrackFrame, Measurements) per frame as numpy.

    Args:
      key: PRNG key (folded with the frame number).
      frames: Clouds or f32[H, W, 3] arrays, in time order, all of one size.
      model: a detector (``Detector``, ``CNNDetector``), or a model with its
        ``detector_config`` (None: the one the model records).
      detect_every: run the detector on frames 0, k, 2k, ...; in between the filter
        only predicts (thesis §5.6.2.2).
      size: the head diameter carried onto the tracks, "bbox" (x extent) or "hull".
    """
    if detect_every < 1:
        raise ValueError(f"detect_every must be >= 1, got {detect_every}")
    detector = as_detector(model, detector_config)
    tracks = tracker_init(config)
    capacity = None
    for i, cloud in enumerate(frames):
        if i % detect_every == 0:
            obs, meas = _detect_and_observe(cloud, detector, size=size)
            capacity = meas.valid.shape[0]
        else:
            obs = _observe(cloud, detector)
            meas = Measurements.empty(capacity)
        tracks, out = _step(jax.random.fold_in(key, i), tracks, obs, meas, config=config)
        yield jax.tree.map(np.asarray, out), jax.tree.map(np.asarray, meas)


def track_sequence(key, clouds, model, config: TrackerConfig = TrackerConfig(), *,
                   detector_config=None, size: str = "bbox"):
    """Detects every frame of ``clouds`` (a list of Clouds or f32[H, W, 3], one size),
    then runs the particle filter over the stacked frames as one compiled scan
    (``run_sequence``): the compiled path of experiments and the demo.

    Args:
      key: PRNG key of the filter.
      model: a detector, or a model with its ``detector_config`` (``as_detector``).
      config: the tracker's settings.
    Returns:
      (TrackFrame [F, T, ...], Measurements [F, K, ...]), on the host.
    """
    from broccoli_jax.track.state import stack_frames
    from broccoli_jax.track.tracker import run_sequence

    detector = as_detector(model, detector_config)
    pairs = [jax.device_get(_detect_and_observe(getattr(c, "xyz", c), detector, size=size))
             for c in clouds]
    obs, meas = stack_frames([o for o, _ in pairs]), stack_frames([m for _, m in pairs])
    _, frames = run_sequence(key, tracker_init(config), obs, meas, config=config)
    return jax.device_get(frames), jax.device_get(meas)
