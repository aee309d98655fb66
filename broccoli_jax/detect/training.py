"""Training the detector's SVM the thesis's way (§3.2.1): every candidate segment of
every training frame is a sample, labelled broccoli when it overlaps a ground-truth head
by IoU >= 0.5 (the same overlap that makes a detection a true positive)."""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Iterable
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax._version import __version__
from broccoli_jax.classify.pointnet import (
    PointNetModel,
    fit_pointnet,
    load_pointnet,
    save_pointnet,
)
from broccoli_jax.classify.svm import (
    THESIS_C,
    THESIS_GAMMA,
    SVMModel,
    fit_svm,
    load_model,
    save_model,
)
from broccoli_jax.detect.config import DetectorConfig
from broccoli_jax.detect.pipeline import feature_layout, frame_candidates, full_grid_labels
from broccoli_jax.segment.overlap import InstanceScheme, ground_truth_overlap
from broccoli_jax.types import Cloud

__all__ = ["segment_samples", "training_set", "train_detector", "fit_classifier",
           "save_classifier", "default_model", "shipped_model_name", "POINTS_MODELS",
           "POINTS_REALTIME_MODELS",
           "DEFAULT_MODELS", "REALTIME_MODELS"]


def segment_samples(cloud: Cloud, *, config: DetectorConfig = DetectorConfig(),
                    scheme: InstanceScheme = InstanceScheme()):
    """Features of one labelled frame's candidates and their best IoU with a head: the
    detector's own candidates program (``frame_candidates``), then the overlap.

    Returns:
      (features f32[K, 263], valid bool[K], best_iou f32[K]).
    """
    cand = frame_candidates(cloud.xyz, config)
    return cand.features, cand.segments.valid, _best_iou(cand.segments, cloud, config, scheme)


@functools.partial(jax.jit, static_argnums=(3,))
def _best_iou(segments, cloud, config, scheme):
    label = full_grid_labels(segments.label, cloud, config=config)
    iou, _, _, _ = ground_truth_overlap(label, segments.valid, cloud.label,
                                        capacity=config.cluster.capacity, scheme=scheme)
    return jnp.max(iou, axis=1)


def training_set(frames: Iterable[Cloud], *, config: DetectorConfig = DetectorConfig(),
                 scheme: InstanceScheme = InstanceScheme(), positive_iou: float = 0.5,
                 progress: bool = False):
    """Samples of every candidate segment of ``frames``.

    Returns:
      (x f32[N, 263], y i32[N] 1 = broccoli, frame i32[N] index of the source frame).
    """
    xs, ys, fr = [], [], []
    it = frames
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(frames, desc=f"features ({config.method})", unit="frame")
    for i, cloud in enumerate(it):
        f, v, iou = jax.device_get(segment_samples(cloud, config=config, scheme=scheme))
        xs.append(f[v])
        ys.append((iou[v] >= positive_iou).astype(np.int32))
        fr.append(np.full(int(v.sum()), i, np.int32))
    if not xs:
        raise ValueError("no training frames")
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(fr)


def fit_classifier(x, y, *, features: str = "vfh", C: float = THESIS_C,
                   gamma: float = THESIS_GAMMA, grid_search: bool = False, seed: int = 0,
                   steps: int = 2000, meta: dict | None = None):
    """The segment classifier of a feature set, fitted on samples x f[N, F], y {0, 1}[N]:
    the RBF SVM (``C``, ``gamma``, ``grid_search``) on VFH features, the point
    classifier (``classify.fit_pointnet`` for ``steps``, its other defaults; ``seed``
    its key) on ``features="points"``."""
    if features == "points":
        return fit_pointnet(jax.random.key(seed), x, y, steps=steps, meta=meta)
    return fit_svm(x, y, C=C, gamma=gamma, grid_search=grid_search, seed=seed, meta=meta)


def save_classifier(path, model):
    """Writes a segment classifier (``fit_classifier``'s) to its model file."""
    return save_pointnet(path, model) if isinstance(model, PointNetModel) \
        else save_model(path, model)


def train_detector(frames: Iterable[Cloud], *, config: DetectorConfig = DetectorConfig(),
                   scheme: InstanceScheme = InstanceScheme(), C: float = THESIS_C,
                   gamma: float = THESIS_GAMMA, grid_search: bool = False,
                   positive_iou: float = 0.5, seed: int = 0, steps: int = 2000,
                   progress: bool = False, source: str = "") -> SVMModel | PointNetModel:
    """Fits the segment classifier of ``config.features`` (``fit_classifier``) on the
    candidates of labelled frames; the model remembers the detector config, the
    instance scheme and the feature layout it was trained with."""
    x, y, _ = training_set(frames, config=config, scheme=scheme, positive_iou=positive_iou,
                           progress=progress)
    meta = {"method": config.method, "detector_config": config.to_dict(),
            "feature_layout": feature_layout(config), "positive_iou": positive_iou,
            "instance_scheme": {"first": scheme.first, "divisor": scheme.divisor},
            "library_version": __version__, "trained_on": source}
    model = fit_classifier(x, y, features=config.features, C=C, gamma=gamma,
                           grid_search=grid_search, seed=seed, steps=steps, meta=meta)
    return dataclasses.replace(model, info=json.dumps(
        {**model.meta, **training_fit(model, x, y, config.score_threshold)}, sort_keys=True))


def training_fit(model, x, y, threshold: float) -> dict:
    """How a classifier scores its own training segments x f[N, F], y {0, 1}[N] at the
    detector's ``threshold``: ``train_recall`` (share of the broccoli segments found)
    and ``train_precision``; a recall of 0 is a model that finds nothing."""
    x = np.asarray(x, np.float32)
    score = np.concatenate([np.asarray(model.calibrated(model.decision(jnp.asarray(x[i:i + 1024]))))
                            for i in range(0, len(x), 1024)] or [np.zeros(0)])
    found, y = score >= threshold, np.asarray(y) > 0
    hits = int((found & y).sum())
    return {"train_recall": hits / max(1, int(y.sum())),
            "train_precision": hits / max(1, int(found.sum()))}


DEFAULT_MODELS = {m: f"{m}.npz" for m in ("fec", "eac", "orgs", "oes")}
# Trained with ``DetectorConfig.realtime()`` (``--realtime``): the model carries it.
REALTIME_MODELS = {"oes": "oes_realtime.npz"}
# Point classifiers (``features="points"``), on the full and the decimated grid.
POINTS_MODELS = {"oes": "oes_points.npz"}
POINTS_REALTIME_MODELS = {"oes": "oes_points_realtime.npz"}


def shipped_features(method: str, features: str | None = None) -> str:
    """``features``, or where it is None the best shipped classifier for ``method``:
    the point classifier where one is shipped (OES), else the SVM on VFH."""
    if features is not None:
        return features
    return "points" if method in POINTS_MODELS else "vfh"


def shipped_model_name(method: str, *, realtime: bool = False,
                       features: str | None = None) -> str:
    """The file name under ``detect/models`` of a shipped model
    (``scripts/train_default_models.py`` writes them); ``features`` as
    ``shipped_features``."""
    features = shipped_features(method, features)
    points = features == "points"
    models = {(False, False): DEFAULT_MODELS, (True, False): REALTIME_MODELS,
              (False, True): POINTS_MODELS, (True, True): POINTS_REALTIME_MODELS}[realtime, points]
    if features not in ("vfh", "points") or method not in models:
        raise ValueError(f"no shipped model for {method!r} with features={features!r}"
                         + (" and realtime" if realtime else "") + "; shipped: "
                         f"{sorted(models)} (features {'points' if points else 'vfh'})")
    return models[method]


def default_model(method: str = "oes", *, realtime: bool = False, features: str | None = None
                  ) -> tuple[SVMModel | PointNetModel, DetectorConfig]:
    """The shipped model for ``method`` (trained on the synthetic presets by
    ``scripts/train_default_models.py``) and the detector config it was trained with;
    ``realtime``: the one trained on the decimated grid (``DetectorConfig.realtime``).
    ``features``: "points", the point classifier with the soil filter (the default for
    OES, the only clustering it is shipped for), or "vfh", the thesis's SVM on VFH with
    its sphere filter (the default for the others)."""
    features = shipped_features(method, features)
    name = shipped_model_name(method, realtime=realtime, features=features)
    path = resources.files("broccoli_jax.detect") / "models" / name
    with resources.as_file(path) as p:
        model = load_pointnet(p) if features == "points" else load_model(p, method=method)
    return model, DetectorConfig.from_dict(model.meta["detector_config"])
