"""The tracker's state and what it reads and writes each frame: fixed-shape pytrees.

Boxes are f32 ``(row0, col0, row1, col1)``, inclusive image-pixel coordinates (the
thesis's pair of point indices, eq. 5.6-5.9, written as rows and columns).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from broccoli_jax.types import shape_repr

__all__ = ["Tracks", "LostTracks", "Observation", "Measurements", "TrackFrame", "TrackerParams",
           "STATE", "stack_frames"]

# A particle: its box (4) and its velocity (rows, cols) in px/frame (2).
STATE = 6


@struct.dataclass
class LostTracks:
    """Tracks deleted for missing detections, kept for re-identification (capacity L;
    ``TrackerConfig.reid_frames``).

    Attributes:
      box: f32[L, 4] the box predicted for the current frame: moved at the field's
        velocity every frame since the track was lost (every head moves with the
        field; a lone track's velocity drifts while nothing corrects it).
      reference: f32[L, 263] the appearance model.
      id: i32[L]; hits: i32[L] confirmations before it was lost.
      score: f32[L] the track's ``Tracks.score`` when it was lost.
      age: i32[L] frames since it was lost. valid: bool[L] the slot holds one.
    """

    def __repr__(self) -> str:
        return shape_repr(self)

    box: jnp.ndarray
    reference: jnp.ndarray
    id: jnp.ndarray
    hits: jnp.ndarray
    score: jnp.ndarray
    age: jnp.ndarray
    valid: jnp.ndarray


@struct.dataclass
class Tracks:
    """The table of tracks (capacity T, P particles each).

    Attributes:
      particles: f32[T, P, 6] box (row0, col0, row1, col1) and velocity (drow, dcol).
      weights: f32[T, P] the particles' weights after the last resampling: 1/P each in
        value (they multiply the next frame's likelihoods), carrying gradients through
        the resampling (``particles.resampled_weights``).
      estimate: f32[T, 4] the track's box: the confirming detection's, else the most
        likely particle's (k*_j).
      reference: f32[T, 263] the appearance model H_r: VFH features of the window of
        the last confirming detection's box.
      misses: i32[T] O_j, detection frames since the last confirmation.
      hits: i32[T] confirmations so far (the birth counts as one).
      score: f32[T] the highest score of the detections that confirmed the track (its
        birth included; 1 for detections that carry none): what
        ``TrackerConfig.report_score`` compares.
      age: i32[T] frames since birth.
      id: i32[T] stable identity, -1 in free slots.
      alive: bool[T] the slot holds a track.
      next_id: i32[] the id the next new track gets.
      field_velocity: f32[2] px/frame given to new tracks, learned from associations.
      lost: LostTracks, the tracks that re-identification may revive.
      depth: f32[T] metres, the mean depth of the track's box's points (NaN unknown);
        depth_rate: f32[T] metres/frame. Used by ``motion="3d"``.
    """

    def __repr__(self) -> str:
        return shape_repr(self)

    particles: jnp.ndarray
    weights: jnp.ndarray
    estimate: jnp.ndarray
    reference: jnp.ndarray
    misses: jnp.ndarray
    hits: jnp.ndarray
    score: jnp.ndarray
    age: jnp.ndarray
    id: jnp.ndarray
    alive: jnp.ndarray
    next_id: jnp.ndarray
    field_velocity: jnp.ndarray
    lost: LostTracks
    depth: jnp.ndarray
    depth_rate: jnp.ndarray

    @property
    def velocity(self):
        """f32[T, 2] the weighted mean velocity of each track's particles, px/frame."""
        return jnp.sum(self.weights[..., None] * self.particles[..., 4:], -2)


@struct.dataclass
class Observation:
    """What the observation model reads from a frame: f32[H, W, 3] points (metres, NaN
    = no return, after the detector's filter) and unit normals (NaN = undefined)."""

    def __repr__(self) -> str:
        return shape_repr(self)

    xyz: jnp.ndarray
    normals: jnp.ndarray


SIZES = ("bbox", "hull")  # head-size estimates a Measurements row can carry


@struct.dataclass
class Measurements:
    """A frame's detections as the tracker sees them (capacity K; any detector).

    Attributes:
      box: f32[K, 4] detection boxes (row0, col0, row1, col1), inclusive px.
      centroid: f32[K, 3] metres.
      valid: bool[K] rows that are detections.
      detected: bool[] the detector ran on this frame; False between detections (the
        filter only predicts, and misses are not counted).
      diameter: f32[K] head diameters, metres (NaN unknown), or None: carried onto the
        tracks they confirm, for grading over a whole track (``track.harvest``).
        ``from_detections`` takes the extent along the sensor's x axis
        (``Detections.diameter_bbox``) unless told ``size="hull"``; on the synthetic
        fields it is biased less than the hull diameter (``experiments/harvest.py
        --diameter hull`` measures the pair).
      score: f32[K] the detector's calibrated score in [0, 1] (``Detections.score``),
        or None: every detection counts as certain (score 1).
    """

    def __repr__(self) -> str:
        return shape_repr(self)

    box: jnp.ndarray
    centroid: jnp.ndarray
    valid: jnp.ndarray
    detected: jnp.ndarray
    diameter: jnp.ndarray | None = None
    score: jnp.ndarray | None = None

    @classmethod
    def from_detections(cls, det, *, detected=True, size: str = "bbox") -> Measurements:
        """From a ``Detections`` (SVM or CNN): its positive rows. ``size``: "bbox"
        (x extent) or "hull" (Kusumam's convex-hull diameter) as the diameter."""
        if size not in SIZES:
            raise ValueError(f"size must be one of {SIZES}, got {size!r}")
        return cls(box=jnp.asarray(det.bbox_px, jnp.float32),
                   centroid=jnp.asarray(det.centroid, jnp.float32),
                   valid=jnp.asarray(det.positive, bool) & jnp.asarray(detected, bool),
                   detected=jnp.asarray(detected, bool),
                   diameter=jnp.asarray(det.diameter_bbox if size == "bbox"
                                        else det.diameter_hull, jnp.float32),
                   score=jnp.asarray(det.score, jnp.float32))

    @classmethod
    def empty(cls, capacity: int) -> Measurements:
        """No detector output (a frame between detections)."""
        return cls(box=jnp.zeros((capacity, 4), jnp.float32),
                   centroid=jnp.zeros((capacity, 3), jnp.float32),
                   valid=jnp.zeros(capacity, bool), detected=jnp.asarray(False),
                   diameter=jnp.full(capacity, jnp.nan, jnp.float32),
                   score=jnp.zeros(capacity, jnp.float32))


@struct.dataclass
class TrackFrame:
    """What the tracker reports for one frame, per slot (capacity T).

    Attributes:
      box: f32[T, 4] the estimate, clipped to the frame.
      centroid: f32[T, 3] metres: the detection's, else the mean of the window's points.
      velocity: f32[T, 2] px/frame.
      id: i32[T]; alive: bool[T].
      confirmed: bool[T] a detection confirmed the track this frame (or started it).
      reported: bool[T] the track is an output of the filter this frame: confirmed, or
        alive with at least ``min_hits`` confirmations; and its ``score`` has reached
        ``TrackerConfig.report_score``.
      predicted: f32[T, 4] the filter's box before this frame's detections (motion and
        observation model only): what a tracking loss scores.
      predicted_valid: bool[T] the slot held a track before this frame, so
        ``predicted`` is a prediction.
      diameter: f32[T] metres: the confirming detection's diameter (NaN when no
        detection confirmed the track, or the detector gives none).
      score: f32[T] the track's ``Tracks.score`` after this frame (0 in free slots).
    """

    def __repr__(self) -> str:
        return shape_repr(self)

    box: jnp.ndarray
    centroid: jnp.ndarray
    velocity: jnp.ndarray
    id: jnp.ndarray
    alive: jnp.ndarray
    confirmed: jnp.ndarray
    reported: jnp.ndarray
    predicted: jnp.ndarray
    predicted_valid: jnp.ndarray
    diameter: jnp.ndarray
    score: jnp.ndarray

    def rows(self, frame: str) -> list[dict]:
        """The reported tracks of one frame as the rows of ``tracks.jsonl``: ``frame``
        names it; boxes in pixels (0.1), centroids in metres (NaN: None), velocity in
        px/frame, ``diameter_m`` in metres or None."""
        f = jax.device_get(self)
        rows = []
        for k in np.flatnonzero(f.reported):
            c = [None if not np.isfinite(v) else round(float(v), 4) for v in f.centroid[k]]
            rows.append({"frame": frame, "track_id": int(f.id[k]),
                         "bbox": [round(float(v), 1) for v in f.box[k]], "centroid": c,
                         "confirmed": bool(f.confirmed[k]), "score": round(float(f.score[k]), 4),
                         "velocity": [round(float(v), 2) for v in f.velocity[k]],
                         "diameter_m": (round(float(f.diameter[k]), 4)
                                        if np.isfinite(f.diameter[k]) else None)})
        return rows


@struct.dataclass
class TrackerParams:
    """The three parameters ``track.learn`` fits, as arrays f32[]: a small pytree for
    ``jax.grad`` and the optimiser, beside ``TrackerConfig`` (whose values are traced
    too, but which holds every other setting).

    Attributes:
      position_noise: px, std of epsilon (eqs. 5.6/5.8).
      velocity_noise: px/frame, std of xi (eqs. 5.7/5.9).
      likelihood_power: beta, the likelihood's inverse temperature.
    """

    position_noise: jnp.ndarray
    velocity_noise: jnp.ndarray
    likelihood_power: jnp.ndarray

    @classmethod
    def from_config(cls, config) -> TrackerParams:
        """The values a ``TrackerConfig`` sets."""
        return cls(position_noise=jnp.asarray(config.position_noise, jnp.float32),
                   velocity_noise=jnp.asarray(config.velocity_noise, jnp.float32),
                   likelihood_power=jnp.asarray(config.likelihood_power, jnp.float32))

    def to_dict(self) -> dict:
        return {k: float(getattr(self, k)) for k in
                ("position_noise", "velocity_noise", "likelihood_power")}


def stack_frames(frames, *, device: bool = True):
    """Per-frame pytrees (``Observation``, ``Measurements``, ``TrackFrame``, ...) stacked
    on a new leading frame axis: every leaf [F, ...], as ``run_sequence`` takes them and
    returns them. Stacked on the host (numpy), one copy per leaf; ``device=False``
    leaves them as numpy arrays.

    Raises:
      ValueError: for an empty sequence.
    """
    frames = list(frames)
    if not frames:
        raise ValueError("stack_frames needs at least one frame")
    stack = (lambda *x: jnp.asarray(np.stack(x))) if device else (lambda *x: np.stack(x))
    return jax.tree.map(stack, *frames)
