"""Detect-and-track over frames (thesis Fig. 5.2): either detector, the observation
the filter reads, and a streaming loop for folders too long to stack in memory.

``run_sequence`` is the compiled path for stacked sequences (experiments, sweeps);
``track_frames`` runs the same compiled step frame by frame, detecting every k-th.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import jax
import numpy as np

from broccoli_jax.cnn.detector import as_detector
from broccoli_jax.detect.pipeline import observed_surface
from broccoli_jax.track.config import TrackerConfig
from broccoli_jax.track.state import Measurements, Observation, TrackFrame
from broccoli_jax.track.tracker import tracker_init, tracker_step

__all__ = ["observation", "detect_and_observe", "OnlineTracker", "track_frames", "track_sequence"]


@jax.jit
def observation(cloud, config) -> Observation:
    """The filter's view of a frame: the detector config's sphere filter and normals
    (a DetectorConfig or CNNDetectorConfig), on the frame's full grid."""
    xyz, nrm = observed_surface(cloud, config=config)
    return Observation(xyz=xyz, normals=nrm)


def detect_and_observe(cloud, model, config=None, *, size: str = "bbox"
                       ) -> tuple[Observation, Measurements]:
    """Runs a detector (``Detector``, ``CNNDetector``, or a model and its config) on one
    frame and returns what the tracker reads: (Observation, Measurements). ``size``: the
    head diameter the measurements carry ("bbox" or "hull",
    ``Measurements.from_detections``)."""
    return _detect_and_observe(cloud, as_detector(model, config), size=size)


def _detect_and_observe(cloud, detector, *, size):
    # The detector's own programs (``detect_and_observe``), then the measurements: a
    # tracker compiles no detector of its own.
    det, xyz, nrm = detector.detect_and_observe(cloud)
    return Observation(xyz=xyz, normals=nrm), _measurements(det, size=size)


_measurements = jax.jit(Measurements.from_detections, static_argnames=("size",))


def _observe(cloud, detector):
    xyz, nrm = detector.observe(cloud)
    return Observation(xyz=xyz, normals=nrm)


_step = jax.jit(tracker_step)


class OnlineTracker:
    """Detect-and-track one frame at a time, for a robot's loop: ``step(cloud)`` detects
    on frames 0, k, 2k, ... (``detect_every``), otherwise only predicts (thesis
    §5.6.2.2), and returns that frame's TrackFrame (numpy). The state is the tracker's
    pytree (``tracks``), so memory stays flat over a sequence of any length; every
    frame runs the same compiled programs (one for detecting frames, one for the rest).

    Args:
      key: PRNG key (folded with the frame number).
      model: a detector (``Detector``, ``CNNDetector``), or a model with its
        ``detector_config`` (None: the one the model records).
      config: the tracker's settings.
      detect_every: run the detector every this many frames.
      size: the head diameter carried onto the tracks, "bbox" (x extent) or "hull".
    """

    def __init__(self, key, model, *, detector_config=None,
                 config: TrackerConfig = TrackerConfig(), detect_every: int = 1,
                 size: str = "bbox"):
        if detect_every < 1:
            raise ValueError(f"detect_every must be >= 1, got {detect_every}")
        self.key, self.config, self.detect_every, self.size = key, config, detect_every, size
        self.detector = as_detector(model, detector_config)
        self.tracks = tracker_init(config)
        self.frame = 0  # frames stepped so far
        self.measurements: Measurements | None = None  # the last frame's
        self._capacity = None

    def step(self, cloud) -> TrackFrame:
        """Tracks one frame (a Cloud or f32[H, W, 3], the size of the first)."""
        if self.frame % self.detect_every == 0:
            obs, meas = _detect_and_observe(cloud, self.detector, size=self.size)
            self._capacity = meas.valid.shape[0]
        else:
            obs = _observe(cloud, self.detector)
            meas = Measurements.empty(self._capacity)
        self.tracks, out = _step(jax.random.fold_in(self.key, self.frame), self.tracks, obs,
                                 meas, config=self.config)
        self.frame += 1
        self.measurements = jax.tree.map(np.asarray, meas)
        return jax.tree.map(np.asarray, out)


def track_frames(key, frames: Iterable, model, *, detector_config=None,
                 config: TrackerConfig = TrackerConfig(), detect_every: int = 1,
                 size: str = "bbox") -> Iterator[tuple[TrackFrame, Measurements]]:
    """Tracks a stream of frames through ``OnlineTracker``; yields (TrackFrame,
    Measurements) per frame as numpy.

    Args:
      key: PRNG key (folded with the frame number).
      frames: Clouds or f32[H, W, 3] arrays, in time order, all of one size.
      model: a detector (``Detector``, ``CNNDetector``), or a model with its
        ``detector_config`` (None: the one the model records).
      detect_every: run the detector on frames 0, k, 2k, ...; in between the filter
        only predicts (thesis §5.6.2.2).
      size: the head diameter carried onto the tracks, "bbox" (x extent) or "hull".
    """
    online = OnlineTracker(key, model, detector_config=detector_config, config=config,
                           detect_every=detect_every, size=size)
    for cloud in frames:
        out = online.step(cloud)
        yield out, online.measurements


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
