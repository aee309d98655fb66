"""Detector configuration: a frozen dataclass and a pytree (``types.config_dataclass``):
its values are traced, only what sets a shape or a code path is static."""

from __future__ import annotations

import dataclasses

from broccoli_jax.geometry.surface import SurfaceConfig
from broccoli_jax.segment.clusterings import METHODS, ClusterConfig
from broccoli_jax.types import config_dataclass, is_concrete, static

__all__ = ["DetectorConfig", "FEATURE_SETS", "METHOD_DEFAULTS", "REALTIME_DISTANCE",
           "REALTIME_SIZE", "SOIL_MARGIN", "THESIS_RADIUS", "detector_config_for"]

# Per-clustering parameters tuned on the synthetic fields (the thesis prints none but
# FEC's). FEC and OES use 7 mm between neighbours rather than PCL's 1 cm / 5 cm: at
# 0.75 m neighbours lie 2-4 mm apart, and mixed pixels at a head's rim bridge 1 cm.
# OES gives its edge rings back to the cluster they bound (``absorb_passes``), so a head
# is not eaten by its own 2-3 pixel edge ring.
METHOD_DEFAULTS = {
    "fec": ClusterConfig(method="fec", fec_distance=0.007, capacity=96),
    "eac": ClusterConfig(method="eac", fec_distance=0.007, angle_deg=50.0, capacity=96),
    "orgs": ClusterConfig(method="orgs", angle_deg=45.0, curvature=0.3, capacity=96),
    "oes": ClusterConfig(method="oes", oes_distance=0.007, absorb_passes=2, capacity=96),
}


FEATURE_SETS = ("vfh", "vfh+shape", "points")

# ``DetectorConfig.realtime(2)``'s scaling, chosen by how many synthetic heads some
# segment matches at IoU 0.5: a segment may bridge neighbours 1.5 times as far apart as
# on the full grid (2 times merged small heads into leaves), and its size limits are
# 0.7 of a quarter (a decimated segment loses more of its rim; at a quarter, small
# heads fell below the limit). docs/performance.md measures the detector it gives.
REALTIME_DISTANCE = 1.5
REALTIME_SIZE = 0.7

# The soil filter's default cut above each frame's soil (metres), as
# docs/results/soil_filter.md and the shipped point classifiers measured it; the
# thesis's sphere radius for the fields it was set for.
SOIL_MARGIN = 0.03
THESIS_RADIUS = 0.84


@config_dataclass
class DetectorConfig(SurfaceConfig):
    """Parameters of the chapter-3 detector (lengths in metres): ``SurfaceConfig``'s
    (the filters, the normals, the size estimate, VFH's viewpoint) and these.

    Static (a shape or a code path; each value compiles once): ``SurfaceConfig``'s,
    ``features``, the clustering's method and sizes, and whether ``vfh_temperature``
    is ``None``. Every other value is traced: ``dataclasses.replace(config,
    score_threshold=0.6)`` runs the compiled detector again, and ``jax.vmap`` over a
    value is one program.

    The defaults are the best recipe measured on the synthetic fields: the soil filter
    (``soil_margin``, no sphere: docs/results/soil_filter.md) rather than the thesis's
    fixed radius, which drops the crop when the camera sits higher than it was set for.
    ``DetectorConfig.thesis()`` is the thesis's detector (sphere filter, no soil
    filter), as the tables that reproduce it use.

    Attributes:
      filter_radius, soil_margin: ``SurfaceConfig``'s; by default no sphere and a
        0.03 m cut above each frame's soil.
      cluster: the clustering and its size limits; its ``capacity`` is the number of
        candidate rows K in Detections.
      score_threshold: calibrated score at or above which a segment is a detection.
      vfh_temperature: None for PCL's hard VFH; a kernel width in bins for the soft,
        differentiable histogram (``describe.vfh``), e.g. for ``classify.mlp``.
      features: what the classifier reads per segment: "vfh", the thesis's 263 VFH
        bins, or "vfh+shape", those and ``describe.segment_shape``'s 6 numbers (size
        and principal spreads; past the thesis: VFH is blind to scale), or "points",
        ``describe.segment_lattice``'s samples of the segment's points and the 6 shape
        numbers, for ``classify.PointNetModel``.
    """

    filter_radius: float | None = None
    soil_margin: float | None = SOIL_MARGIN
    cluster: ClusterConfig = METHOD_DEFAULTS["oes"]
    score_threshold: float = 0.5
    vfh_temperature: float | None = None
    features: str = static("vfh")

    def __post_init__(self):
        super().__post_init__()
        if self.features not in FEATURE_SETS:
            raise ValueError(f"features must be one of {FEATURE_SETS}, got {self.features!r}")
        if is_concrete(self.vfh_temperature) and not self.vfh_temperature > 0:
            raise ValueError(f"vfh_temperature must be > 0, got {self.vfh_temperature}")
        if is_concrete(self.score_threshold) and not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold is a score in [0, 1], got {self.score_threshold}")

    @property
    def method(self) -> str:
        return self.cluster.method

    @property
    def capacity(self) -> int:
        """Candidate rows K of Detections."""
        return self.cluster.capacity

    @classmethod
    def thesis(cls, filter_radius: float = THESIS_RADIUS, **changes) -> DetectorConfig:
        """The thesis's detector: its sphere filter (``filter_radius``, no soil filter),
        VFH features, OES at ``METHOD_DEFAULTS``; ``changes`` as the constructor's."""
        return cls(**{"filter_radius": filter_radius, "soil_margin": None, **changes})

    def with_method(self, method: str) -> DetectorConfig:
        """The same detector with another clustering, at that clustering's defaults."""
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        return dataclasses.replace(self, cluster=METHOD_DEFAULTS[method])

    def replace(self, **changes) -> DetectorConfig:
        return dataclasses.replace(self, **changes)

    def realtime(self, factor: int = 2) -> DetectorConfig:
        """The same detector on every ``factor``-th row and column (``decimate``), its
        pixel-sized settings scaled to that grid: the normals' window
        (``smoothing_size / factor``, at least 3), the clusterings' size limits
        (``REALTIME_SIZE`` x points / factor^2) and the distance between neighbours (x
        ``REALTIME_DISTANCE`` x factor / 2: neighbours on the grid lie ``factor`` times
        farther apart). OES's absorbing passes stay: its edge rings are as many pixels
        wide on either grid. Metric settings stay. A model must be trained with the
        config it detects with (its segments differ)."""
        if self.decimate != 1:
            raise ValueError(f"already decimated (decimate={self.decimate})")
        if factor == 1:
            return self
        c = self.cluster
        scale = REALTIME_DISTANCE * factor / 2

        def size(n):
            return None if n is None else max(1, round(REALTIME_SIZE * n / factor**2))

        cluster = c.replace(min_size=size(c.min_size), max_size=size(c.max_size),
                            fec_distance=c.fec_distance * scale,
                            oes_distance=c.oes_distance * scale)
        return self.replace(decimate=factor, cluster=cluster,
                            smoothing_size=max(3.0, self.smoothing_size / factor))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DetectorConfig:
        # A file written before the soil filter existed had none: it keeps its sphere.
        d = {"soil_margin": None, **d}
        d["cluster"] = ClusterConfig(**d["cluster"])
        d["viewpoint"] = tuple(d.get("viewpoint", (0.0, 0.0, 0.0)))
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown detector settings {sorted(unknown)}")
        return cls(**d)


def detector_config_for(preset, *, method: str = "oes") -> DetectorConfig:
    """The thesis's detector for a synthetic preset (or its name): its sphere filter
    set 2 cm short of the preset's soil, as the thesis sets its filter per dataset, and
    no soil filter."""
    from broccoli_jax.synth.presets import get_preset

    if isinstance(preset, str):
        preset = get_preset(preset)
    return DetectorConfig.thesis(round(preset.soil_depth - 0.02, 3)).with_method(method)
