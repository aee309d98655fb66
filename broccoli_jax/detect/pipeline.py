"""The chapter-3 detector composed (thesis Fig. 3.4): sphere filter -> integral-image
normals -> clustering -> VFH -> SVM -> broccoli heads, one compiled function.

Every segment the clustering keeps (up to the config's capacity K) is a candidate
row of ``Detections`` with its score; rows scoring at least ``score_threshold`` are the
detections (``positive``). Keeping the candidates is what precision-recall curves need,
and what the tracker's appearance model reads (``features``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from broccoli_jax.classify.svm import ModelError, SVMModel
from broccoli_jax.describe.lattice import LATTICE_LAYOUT, lattice_size, segment_lattice
from broccoli_jax.describe.shape import SHAPE_FEATURES, SHAPE_LAYOUT, segment_shape
from broccoli_jax.describe.vfh import BLOCKS, vfh
from broccoli_jax.detect.config import DetectorConfig
from broccoli_jax.detect.size import segment_sizes
from broccoli_jax.geometry.fastmath import in_turn_on_cpu
from broccoli_jax.geometry.filter import sphere_filter
from broccoli_jax.geometry.grid import decimate, to_full_grid
from broccoli_jax.geometry.plane import remove_support_plane, soil_filter
from broccoli_jax.geometry.surface import normals
from broccoli_jax.segment.clusterings import absorb_unlabelled, cluster_labels
from broccoli_jax.segment.edges import organized_edges
from broccoli_jax.segment.table import Segments, segment_table
from broccoli_jax.types import Cloud, shape_repr

__all__ = ["Detections", "Candidates", "filtered_surface", "observed_surface",
           "full_grid_labels", "full_grid_detections", "label_boxes", "filter_check", "FEATURES",
           "FEATURE_LAYOUT", "vfh_features", "feature_count", "feature_layout", "candidates",
           "check_model", "detect", "detect_unchecked", "score_candidates", "frame_candidates",
           "scored"]

# The thesis's 263 used VFH bins (f1, f2, f3, viewpoint; the distance block is off),
# each block divided by 100 so it sums to 1 (PCL fills each block to 100).
_USED = ("f1", "f2", "f3", "viewpoint")
FEATURES = sum(BLOCKS[b].stop - BLOCKS[b].start for b in _USED)
FEATURE_LAYOUT = "vfh308 blocks f1,f2,f3,viewpoint / 100 (263)"


def feature_count(config) -> int:
    """Features per segment that ``config.features`` gives the classifier."""
    if config.features == "points":
        return lattice_size() + SHAPE_FEATURES
    return FEATURES + (SHAPE_FEATURES if config.features == "vfh+shape" else 0)


def feature_layout(config) -> str:
    """The feature layout a model trained with ``config`` records."""
    if config.features == "points":
        return LATTICE_LAYOUT + " + " + SHAPE_LAYOUT
    return FEATURE_LAYOUT + (" + " + SHAPE_LAYOUT if config.features == "vfh+shape" else "")


def vfh_features(signatures):
    """f32[..., 308] VFH signatures -> f32[..., 263] SVM features."""
    s = jnp.asarray(signatures, jnp.float32)
    return jnp.concatenate([s[..., BLOCKS[b]] for b in _USED], -1) / 100.0


@struct.dataclass
class Candidates:
    """What the detector computes before the classifier: per-frame stages on the
    working grid (h, w: the frame's H, W, or decimated, ``SurfaceConfig.decimate``) and,
    per candidate segment (capacity K), its VFH features."""

    def __repr__(self) -> str:
        return shape_repr(self)

    xyz: jnp.ndarray  # f32[h, w, 3] after the sphere filter
    normals: jnp.ndarray  # f32[h, w, 3]
    curvature: jnp.ndarray  # f32[h, w]
    segments: Segments
    features: jnp.ndarray  # f32[K, 263], f32[K, 269] with the shape block, or the lattice


@struct.dataclass
class Detections:
    """Candidate segments of one frame and which are broccoli heads (capacity K).

    Attributes:
      segments: i32[H, W] candidate label map, 0 = none, k = row k - 1.
      valid: bool[K] the row holds a segment.
      positive: bool[K] valid and score >= the config's threshold: a detection.
      score: f32[K] calibrated broccoli probability in [0, 1] (Platt; NaN if not valid).
      decision: f32[K] raw SVM decision value.
      centroid: f32[K, 3] mean of the segment's points, sensor frame, metres.
      diameter_bbox: f32[K] extent along the sensor's x axis, metres.
      diameter_hull: f32[K] twice the mean distance of the points to the convex
        hull's centroid, metres.
      size: i32[K] points.
      bbox_px: i32[K, 4] (row0, col0, row1, col1) inclusive image box.
      features: f32[K, F] the features the SVM scored (``feature_count(config)``:
        263 VFH bins, then the 6 shape numbers with ``features="vfh+shape"``).
      dropped: i32 segments beyond capacity K (not scored).
    """

    segments: jnp.ndarray
    valid: jnp.ndarray
    positive: jnp.ndarray
    score: jnp.ndarray
    decision: jnp.ndarray
    centroid: jnp.ndarray
    diameter_bbox: jnp.ndarray
    diameter_hull: jnp.ndarray
    size: jnp.ndarray
    bbox_px: jnp.ndarray
    features: jnp.ndarray
    dropped: jnp.ndarray

    def __repr__(self) -> str:
        shape = tuple(getattr(self.valid, "shape", ()))
        try:
            n = f"{int(self.positive.sum())} detections of {int(self.valid.sum())} candidates"
        except Exception:  # traced: no values to count
            n = "traced"
        return f"Detections({n}; capacity {shape[-1] if shape else '?'}, batch {shape[:-1]})"

    def rows(self) -> list[dict]:
        """The detections of one frame as rows (numpy, units as the fields')."""
        import numpy as np

        d = jax.device_get(self)
        return [{"row": int(k), "score": float(d.score[k]),
                 "centroid_m": [float(v) for v in d.centroid[k]],
                 "diameter_m": float(d.diameter_bbox[k]),
                 "diameter_hull_m": float(d.diameter_hull[k]), "points": int(d.size[k]),
                 "bbox_px": [int(v) for v in d.bbox_px[k]]}
                for k in np.flatnonzero(np.asarray(d.positive))]


def _xyz(cloud):
    xyz = cloud.xyz if isinstance(cloud, Cloud) else cloud
    xyz = jnp.asarray(xyz, jnp.float32)
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"expected an organised cloud f32[H, W, 3], got shape {xyz.shape}")
    if min(xyz.shape[:2]) < 2:
        raise ValueError(f"an unorganised cloud ({xyz.shape[0]} x {xyz.shape[1]}): the "
                         "detector works on the sensor's organised H x W grid")
    return xyz


def check_cloud(cloud) -> None:
    """Warns, outside any compiled program, about a frame the detector cannot use as it
    is: no valid point, or depths that look like millimetres (median above 20 m)."""
    import warnings

    import numpy as np

    xyz = cloud.xyz if isinstance(cloud, Cloud) else cloud
    if isinstance(xyz, jax.core.Tracer):
        return
    z = np.asarray(xyz)[..., 2]
    if z.ndim != 2:
        return
    finite = np.isfinite(z)
    if not finite.any():
        warnings.warn("the frame has no valid point (every depth is NaN)", stacklevel=3)
    elif np.median(np.abs(z[finite])) > 20.0:
        warnings.warn(f"the frame's median depth is {np.median(np.abs(z[finite])):.0f}: "
                      "millimetres? the detector takes metres (divide by 1000)", stacklevel=3)


def filter_check(cloud, det, config, *, margin: float = 0.01) -> tuple:
    """What the distance filters did to a frame, outside any compiled program: (the
    share of the frame's valid points they kept, bool[K] the detections whose points
    reach within ``margin`` metres of the sphere's radius or of the soil filter's cut,
    so that part of the head may lie beyond it). Without a filter: (1.0, all False). A
    frame whose crop sits beyond a filter loses it silently; this is how a caller finds
    out."""
    import numpy as np

    xyz = np.asarray(cloud.xyz if isinstance(cloud, Cloud) else cloud, np.float64)
    k = np.asarray(det.valid).shape[-1]
    valid = np.isfinite(xyz).all(-1)
    keep = valid.copy()
    # For each pixel: how far inside each filter it lies (metres); a detection touches
    # a filter when one of its points lies within ``margin`` of the cut.
    inside = np.full(valid.shape, np.inf)
    if config.filter_radius is not None:
        depth = np.float64(config.filter_radius) - np.linalg.norm(xyz, axis=-1)
        keep &= depth >= 0
        inside = np.minimum(inside, depth)
    if config.soil_margin is not None:
        from broccoli_jax.geometry.plane import soil_plane

        plane = jax.device_get(soil_plane(jnp.asarray(xyz, jnp.float32)))
        if plane.valid:
            height = xyz @ np.asarray(plane.normal, np.float64) + float(plane.offset)
            above = height - float(config.soil_margin)
            keep &= above > 0
            inside = np.minimum(inside, above)
    if not np.isfinite(inside[valid]).any():
        return 1.0, np.zeros(k, bool)
    kept = float(keep[valid].mean()) if valid.any() else 0.0
    seg = np.asarray(det.segments).reshape(-1)
    seg = np.where((seg >= 0) & (seg <= k), seg, 0)
    least = np.full(k + 1, np.inf)
    np.minimum.at(least, seg, np.where(valid, inside, np.inf).reshape(-1))
    touching = (least[1:] <= margin) & np.asarray(det.valid)
    return kept, touching


def filtered_surface(cloud, *, config):
    """(xyz after the config's sphere filter, soil filter and support-plane removal, its
    Surface) on the working grid (``config.decimate``; the full grid at 1): the first two
    stages, as every detector reads them. ``config``: a ``SurfaceConfig`` (either
    detector's)."""
    xyz = _xyz(cloud)
    if config.filter_radius is not None:
        xyz = sphere_filter(xyz, config.filter_radius)
    xyz = decimate(xyz, config.decimate)
    if config.soil_margin is not None:
        xyz, _ = soil_filter(xyz, margin=config.soil_margin)
    if config.support_plane is not None:
        xyz, _ = remove_support_plane(xyz, margin=config.support_plane)
    return xyz, normals(xyz, method=config.normals_method,
                        max_depth_change_factor=config.max_depth_change_factor,
                        smoothing_size=config.smoothing_size)


def observed_surface(cloud, *, config):
    """(xyz f32[H, W, 3], normals f32[H, W, 3]) of ``filtered_surface`` on the frame's
    full grid, as the tracker's observation model reads them (a decimated grid's
    points repeated over the pixels they stand for)."""
    xyz, surf = filtered_surface(cloud, config=config)
    return _on_full_grid(xyz, cloud, config), _on_full_grid(surf.normals, cloud, config)


def _on_full_grid(x, cloud, config):
    return to_full_grid(x, _xyz(cloud).shape[:2], config.decimate)


# Passes of ``absorb_unlabelled`` on the full grid after the labels come back.
FULL_GRID_PASSES = 2


def full_grid_labels(label, cloud, *, config):
    """A working-grid label map i32[h, w] on the frame's full grid i32[H, W]: each
    pixel takes its working pixel's label where the frame has a point the filter
    keeps (0 elsewhere); then unlabelled points join a 4-neighbour's segment within the
    clustering's full-grid neighbour distance (``FULL_GRID_PASSES`` passes): a block
    whose kept pixel fell on an edge or a hole leaves its other pixels unlabelled, the
    rim of every segment and a large share of a small head's pixels. The identity at
    ``decimate=1``."""
    if config.decimate == 1:
        return label
    xyz = _xyz(cloud)
    if config.filter_radius is not None:
        xyz = sphere_filter(xyz, config.filter_radius)
    up = jnp.where(jnp.isfinite(xyz).all(-1), _on_full_grid(label, cloud, config), 0)
    cc = config.cluster
    step = (cc.oes_distance if cc.method == "oes" else cc.fec_distance) / config.decimate
    return absorb_unlabelled(up, xyz, threshold=step, passes=FULL_GRID_PASSES)


def label_boxes(label, capacity: int):
    """(size i32[K], bbox_px i32[K, 4]) of segments 1..K of a label map i32[H, W]:
    points, and the inclusive image box (row0, col0, row1, col1); -1 boxes where empty."""
    k = capacity
    h, w = label.shape
    lab = label.ravel()
    rows = jnp.where(lab > 0, lab - 1, k)
    size = jnp.zeros(k + 1, jnp.int32).at[rows].add(1)[:k]
    r, c = jnp.divmod(jnp.arange(h * w, dtype=jnp.int32), w)
    big = jnp.int32(2**30)
    lo = [jax.ops.segment_min(jnp.where(lab > 0, v, big), rows, num_segments=k + 1)[:k]
          for v in (r, c)]
    hi = [jax.ops.segment_max(jnp.where(lab > 0, v, -1), rows, num_segments=k + 1)[:k]
          for v in (r, c)]
    return size, jnp.where((size > 0)[:, None], jnp.stack(lo + hi, -1), -1)


def full_grid_detections(det: Detections, cloud, *, config) -> Detections:
    """Detections found on a decimated working grid, on the frame's full grid: the
    label map carried back (``full_grid_labels``), and ``size`` and ``bbox_px`` those of
    the full-grid map (``label_boxes``). Centroids, diameters and features stay the
    working grid's (metric). The identity at ``decimate=1``."""
    if config.decimate == 1:
        return det
    label = full_grid_labels(det.segments, cloud, config=config)
    size, box = label_boxes(label, det.valid.shape[-1])
    return det.replace(segments=label, size=size, bbox_px=box)


def candidates(cloud, *, config: DetectorConfig = DetectorConfig()) -> Candidates:
    """Filter, normals, clustering, segment table and the features of one frame."""
    xyz, surf = filtered_surface(cloud, config=config)
    cc = config.cluster
    edges = organized_edges(xyz, surf.normals) if cc.method == "oes" else None
    label = cluster_labels(xyz, surf.normals, surf.curvature, edges, config=cc)
    seg = segment_table(label, xyz, capacity=cc.capacity, min_size=cc.min_size,
                        max_size=cc.max_size)
    if config.features == "points":
        # Read from the frame's full grid: a decimated detector's segments then read as
        # the full grid's (``describe.lattice``).
        feats = segment_lattice(_xyz(cloud), seg.label, seg.bbox_px, seg.centroid,
                                capacity=cc.capacity, decimate=config.decimate
                                ).reshape(cc.capacity, -1)
    else:
        feats = vfh_features(vfh(xyz, surf.normals, seg.label, capacity=cc.capacity,
                                 viewpoint=config.viewpoint,
                                 temperature=config.vfh_temperature))
    if config.features in ("points", "vfh+shape"):
        feats = jnp.concatenate(
            [feats, segment_shape(xyz, seg.label, seg.centroid, capacity=cc.capacity)], -1)
    return Candidates(xyz=xyz, normals=surf.normals, curvature=surf.curvature, segments=seg,
                      features=feats)


def score_candidates(cand: Candidates, model: SVMModel, *,
                     config: DetectorConfig = DetectorConfig()) -> Detections:
    """Scores the candidates with a segment classifier (an SVMModel, MLPModel or
    PointNetModel: anything with ``decision`` and ``calibrated``) and measures their size."""
    seg = cand.segments
    dec = model.decision(cand.features)
    score = model.calibrated(dec)
    valid = seg.valid
    width, hull_d, _ = segment_sizes(cand.xyz, seg.label, seg.centroid,
                                     capacity=config.cluster.capacity,
                                     directions=config.hull_directions)
    nan = jnp.float32(jnp.nan)
    return Detections(
        segments=seg.label, valid=valid, positive=valid & (score >= config.score_threshold),
        score=jnp.where(valid, score, nan), decision=jnp.where(valid, dec, nan),
        centroid=seg.centroid, diameter_bbox=width, diameter_hull=hull_d, size=seg.size,
        bbox_px=seg.bbox_px, features=cand.features, dropped=seg.dropped)


def check_model(model: SVMModel, config: DetectorConfig) -> None:
    """Raises ModelError when ``model`` cannot score ``config``'s candidates (another
    clustering, another feature set). Reads the metadata, so it runs outside ``jit``."""
    meta_method = model.meta.get("method")
    if meta_method is not None and meta_method != config.method:
        raise ModelError(f"the model was trained on {meta_method!r} segments; the config "
                         f"clusters with {config.method!r}")
    trained = (model.meta.get("detector_config") or {}).get("decimate", 1)
    if trained != config.decimate:
        raise ModelError(f"the model was trained on segments of a grid decimated by "
                         f"{trained} (DetectorConfig.decimate); the config decimates by "
                         f"{config.decimate}")
    if model.n_features != feature_count(config):
        raise ModelError(f"the model takes {model.n_features} features, the detector makes "
                         f"{feature_count(config)} (features={config.features!r})")


@jax.jit
def _candidates(xyz, config: DetectorConfig) -> Candidates:
    return candidates(xyz, config=config)


def frame_candidates(cloud, config: DetectorConfig) -> Candidates:
    """``candidates`` of one frame as one compiled program per frame shape and static
    setting, whatever the model: detection, training and the candidate caches run the
    same program, and a new model or a classifier of another kind compiles only its
    scoring (``scored``). Under ``jax.vmap`` on CPU the frames go in turn (faster
    there than batched), as ``evaluate.frames_program`` takes them."""
    xyz = _xyz(cloud)
    if isinstance(xyz, jax.core.Tracer):
        return in_turn_on_cpu(_candidates)(xyz, config)
    return _candidates(xyz, config)


@jax.jit
def scored(cand: Candidates, cloud, model: SVMModel, config: DetectorConfig) -> Detections:
    """The detector's last stages on ``frame_candidates``: the classifier's scores and
    the segments' sizes, on the frame's full grid."""
    return full_grid_detections(score_candidates(cand, model, config=config), _xyz(cloud),
                                config=config)


def detect_unchecked(cloud, model: SVMModel, config: DetectorConfig) -> Detections:
    """``detect`` without ``check_model``: for compiled programs (batch evaluation,
    tracking) whose caller checked the model outside them, since a compiled program
    does not see a model's metadata. Two programs (``frame_candidates``, ``scored``);
    inside a ``jit`` or ``vmap`` they are one."""
    xyz = _xyz(cloud)
    return scored(frame_candidates(xyz, config), xyz, model, config)


def detect(cloud, model: SVMModel, config: DetectorConfig = DetectorConfig()) -> Detections:
    """Finds broccoli heads in one organised frame.

    Args:
      cloud: a Cloud or f32[H, W, 3] xyz in the sensor frame, metres (NaN = no
        return). Batch frames with ``jax.vmap(detect, in_axes=(0, None, None))``; on
        CPU the frames are then taken in turn (faster there than batched), on an
        accelerator batched.
      model: a fitted SVMModel (``load_model`` / ``default_model``); its metadata
        stays out of the compiled program, so a newly fitted model of the same shapes
        compiles nothing.
      config: DetectorConfig; its clustering must be the model's. Its values are
        traced: edit one with ``dataclasses.replace`` and the compiled detector runs
        again; sweep one with ``jax.vmap(lambda t: detect(cloud, model,
        config.replace(score_threshold=t)))(thresholds)``, one program.

    Returns:
      Detections with capacity ``config.cluster.capacity``.
    """
    check_model(model, config)
    check_cloud(cloud)
    return detect_unchecked(cloud, model, config)
