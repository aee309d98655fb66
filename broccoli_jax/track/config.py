"""The tracker's parameters (thesis §5.5-5.6): a frozen dataclass and a pytree whose
values are traced (``types.config_dataclass``)."""

from __future__ import annotations

import dataclasses

from broccoli_jax.types import config_dataclass, is_concrete, static

__all__ = ["TrackerConfig", "field_velocity_px"]


def _number(v):
    """A plain float where ``v`` is one (a JSON list entry, a numpy scalar); a traced
    value as it is."""
    return float(v) if is_concrete(v) else v


@config_dataclass
class TrackerConfig:
    """Configuration of the detect-and-track filter (Algorithm 5.1).

    Static (a shape or a code path): ``capacity``, ``particles``, ``samples``,
    ``window_batch``, ``estimate``, ``motion``, the counts ``max_misses``, ``min_hits``,
    ``min_window_points`` and ``reid_frames``. Every other value is traced: editing it
    or sweeping it with ``jax.vmap`` compiles nothing new.

    Units are image pixels (rows, columns) and frames: the thesis moves particles in
    the organised cloud's index space (eqs. 5.6-5.9).

    Attributes:
      capacity: T, the most tracks alive at once (slots of the track table).
      particles: P, particles per track (thesis: 100).
      velocity: (rows, cols) px/frame given to the first tracks, before any association
        has measured the field's motion; ``field_velocity_px`` gives a synthetic
        preset's. Later tracks start at the velocity learned from associations.
      position_noise: std of epsilon in eqs. 5.6/5.8, px, added to each box corner.
      velocity_noise: std of xi in eqs. 5.7/5.9, px/frame, added to each particle's
        velocity every frame.
      velocity_gain: on association, the fraction of the innovation (detection centre
        minus predicted centre) added to the particles' velocity.
      field_gain: how fast the field velocity (given to new tracks) follows the mean
        velocity of the associated tracks.
      gate: a detection may confirm a track when their box centres are at most
        ``gate x sqrt(h w)`` of the detection's box apart.
      max_misses: O_top, the track survival threshold: a track missed by the detector
        on more than this many consecutive detection frames is deleted.
      min_hits: a track is reported between detections once it has been confirmed this
        many times; a newer (tentative) track is deleted at its first miss. 1 reports
        every track (the thesis's plain rule).
      report_score: a track is reported (confirmed or predicted) only once a detection
        scoring at least this much has confirmed it (``Tracks.score``, the detector's
        calibrated score; past the thesis). Its later detections need only the
        detector's own threshold: a head found once with confidence is followed through
        the frames where its score dips, while a run of doubtful detections (a leaf
        piece scoring just above 0.5) is tracked but not reported. 0 reports every
        track, the thesis's rule; measurements without scores count as 1. The default,
        0.65, gave the largest mean F1 gain over the detector alone of the values
        0.5-0.8 tried on the development fields (seed 1000).
      birth_iou: a detection no track took starts a new track only if its box overlaps
        every alive track's estimate by less than this IoU (no double tracks of a head).
      likelihood_power: beta in w = (1 / (1 + chi^2))^beta; 1 is the thesis's eq. 5.10.
        Larger values sharpen a weak appearance model (the ratio of the weights of a
        well-placed and a displaced window is often only about 2 at beta = 1).
      estimate: "best", the most likely particle k*_j (the thesis), or "mean", the
        weighted mean of the particles (the posterior mean: less jitter).
      samples: the observation model reads each particle's box on a samples x samples
        grid of pixels (fixed shape, whatever the box size).
      min_window_points: a particle whose window holds fewer valid points weighs 0.
      min_visible: "near or beyond the border" (§5.6.1.1): a track whose estimated box
        keeps less than this fraction of its area inside the frame's data (the bounding
        box of the pixels with a return, which excludes a sensor's dead bands) is
        deleted, and so is a track the detector did not confirm this frame once its box
        crosses that border. Reported boxes are clipped to that region.
      min_box: smallest box side a particle may shrink to, px.
      window_batch: how many particle windows the observation model reads at a time
        (``lax.map`` over batches of about this many; None reads every track's
        particles at once, and so does a step of at most this many windows). Batches
        whose intermediates stay in the CPU's cache make large steps faster
        (``experiments/tracker_speed.py``, docs/performance.md) and bound memory for
        large T x P; 1,600 leaves 16 x 100 (Table 5's and the demo's slots) in one
        batch. XLA can compile the batched windows' VFH a little differently (a point
        moved to the next bin), so over long sequences tracks can part from those of
        None.
      viewpoint: sensor position for the VFH viewpoint component, metres.
      motion: "2d", the thesis's model in index space (eqs. 5.6-5.9), or "3d", which
        adds each track's depth (past the thesis, which dropped z): a track keeps its
        depth and depth rate (metres, per frame), measured from its box's points;
        before the 2D step every particle's box is scaled about the image centre, and
        its velocity, by depth / predicted depth, as a pinhole camera's image of a
        head moving toward or away from it scales.
      reid_frames: re-identification (past the thesis; its chapter 6): a confirmed
        track deleted for missing more than O_top detections is kept this many frames
        as lost, its box moving at the field's velocity; a detection that would start a new
        track instead revives it, with its old id, when it lies within ``reid_gate``
        of the lost box's predicted position and its appearance is within
        ``reid_max_chi2``. 0 turns it off (the thesis's rule: a new id).
      reid_gate: as ``gate``, for revivals (the prediction has drifted for longer).
      reid_max_chi2: the largest chi-square distance (eq. 5.11) between the detection's
        window features and the lost track's reference that revives it. The default is
        above the 95th percentile of the distances between windows of the same head 4-8
        frames apart on the development fields (uk1 2.2, spain 2.8; seed 1000). VFH
        tells a head from soil and leaves, hardly one head from another (different
        heads: median 1.6 against 1.25 for the same head, uk1), so the predicted
        position does most of the work and this only rejects windows unlike a head.
    """

    capacity: int = static(32)
    particles: int = static(100)
    velocity: tuple[float, float] = (0.0, 0.0)
    position_noise: float = 3.0
    velocity_noise: float = 1.0
    velocity_gain: float = 0.5
    field_gain: float = 0.5
    gate: float = 1.0
    max_misses: int = static(2)
    min_hits: int = static(2)
    report_score: float = 0.65
    birth_iou: float = 0.3
    likelihood_power: float = 5.0
    estimate: str = static("mean")
    samples: int = static(12)
    min_window_points: int = static(20)
    min_visible: float = 0.5
    min_box: float = 8.0
    window_batch: int | None = static(1600)
    viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0)
    motion: str = static("2d")
    reid_frames: int = static(0)
    reid_gate: float = 1.5
    reid_max_chi2: float = 3.0

    def __post_init__(self):
        if self.capacity < 1 or self.particles < 1:
            raise ValueError(f"capacity and particles must be >= 1, got {self.capacity}, "
                             f"{self.particles}")
        if self.window_batch is not None and self.window_batch < 1:
            raise ValueError(f"window_batch must be >= 1 or None, got {self.window_batch}")
        if self.samples < 2:
            raise ValueError(f"samples must be >= 2, got {self.samples}")
        if self.max_misses < 0 or self.min_hits < 1:
            raise ValueError("max_misses must be >= 0 and min_hits >= 1")
        if is_concrete(self.report_score) and not 0.0 <= self.report_score <= 1.0:
            raise ValueError(f"report_score is a score in [0, 1], got {self.report_score}")
        if self.motion not in ("2d", "3d"):
            raise ValueError(f"motion must be '2d' or '3d', got {self.motion!r}")
        if self.reid_frames < 0:
            raise ValueError(f"reid_frames must be >= 0, got {self.reid_frames}")
        if self.estimate not in ("best", "mean"):
            raise ValueError(f"estimate must be 'best' or 'mean', got {self.estimate!r}")
        if len(self.velocity) != 2:
            raise ValueError(f"velocity is (rows, cols) px/frame, got {self.velocity}")
        for name in ("position_noise", "velocity_noise"):
            v = getattr(self, name)
            if is_concrete(v) and not v >= 0:
                raise ValueError(f"{name} is a standard deviation (>= 0), got {v}")
        object.__setattr__(self, "velocity", tuple(_number(v) for v in self.velocity))
        object.__setattr__(self, "viewpoint", tuple(_number(v) for v in self.viewpoint))

    def replace(self, **changes) -> TrackerConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrackerConfig:
        d = dict(d)
        for k in ("velocity", "viewpoint"):
            if k in d:
                d[k] = tuple(d[k])
        if "chunk" in d:  # older configs counted a batch in tracks
            chunk = d.pop("chunk")
            d.setdefault("window_batch", None if chunk is None
                         else chunk * d.get("particles", cls.particles))
        return cls(**d)


def field_velocity_px(preset, *, rows: int = 424) -> tuple[float, float]:
    """(rows, cols) px/frame at which a synthetic preset's heads cross the image: the
    travel per frame, (1 - overlap) of the view's height (thesis Table 3.1), in rows."""
    return ((1.0 - preset.overlap) * rows, 0.0)
