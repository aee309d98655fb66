"""Training the detector's SVM the thesis's way (§3.2.1): every candidate segment of
every training frame is a sample, labelled broccoli when it overlaps a ground-truth head
by IoU >= 0.5 (the same overlap that makes a detection a true positive)."""

from __future__ import annotations

import functools
from collections.abc import Iterable
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax._version import __version__
from broccoli_jax.classify.svm import THESIS_C, THESIS_GAMMA, SVMModel, fit_svm, load_model
from broccoli_jax.detect.config import DetectorConfig
from broccoli_jax.detect.pipeline import candidates, feature_layout, full_grid_labels
from broccoli_jax.segment.overlap import InstanceScheme, ground_truth_overlap
from broccoli_jax.types import Cloud

__all__ = ["segment_samples", "training_set", "train_detector", "default_model",
           "DEFAULT_MODELS", "REALTIME_MODELS"]


@functools.partial(jax.jit, static_argnames=("scheme",))
def segment_samples(cloud: Cloud, *, config: DetectorConfig = DetectorConfig(),
                    scheme: InstanceScheme = InstanceScheme()):
    """Features of one labelled frame's candidates and their best IoU with a head.

    Returns:
      (features f32[K, 263], valid bool[K], best_iou f32[K]).
    """
    cand = candidates(cloud, config=config)
    label = full_grid_labels(cand.segments.label, cloud, config=config)
    iou, _, _, _ = ground_truth_overlap(label, cand.segments.valid, cloud.label,
                                        capacity=config.cluster.capacity, scheme=scheme)
    return cand.features, cand.segments.valid, jnp.max(iou, axis=1)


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


def train_detector(frames: Iterable[Cloud], *, config: DetectorConfig = DetectorConfig(),
                   scheme: InstanceScheme = InstanceScheme(), C: float = THESIS_C,
                   gamma: float = THESIS_GAMMA, grid_search: bool = False,
                   positive_iou: float = 0.5, progress: bool = False,
                   source: str = "") -> SVMModel:
    """Fits the SVM on the candidates of labelled frames; the model remembers the
    detector config, the instance scheme and the feature layout it was trained with."""
    x, y, _ = training_set(frames, config=config, scheme=scheme, positive_iou=positive_iou,
                           progress=progress)
    meta = {"method": config.method, "detector_config": config.to_dict(),
            "feature_layout": feature_layout(config), "positive_iou": positive_iou,
            "instance_scheme": {"first": scheme.first, "divisor": scheme.divisor},
            "library_version": __version__, "trained_on": source}
    return fit_svm(x, y, C=C, gamma=gamma, grid_search=grid_search, meta=meta)


DEFAULT_MODELS = {m: f"{m}.npz" for m in ("fec", "eac", "orgs", "oes")}
# Trained with ``DetectorConfig.realtime()`` (``--realtime``): the model carries it.
REALTIME_MODELS = {"oes": "oes_realtime.npz"}


def default_model(method: str = "oes", *, realtime: bool = False
                  ) -> tuple[SVMModel, DetectorConfig]:
    """The shipped model for ``method`` (trained on the synthetic presets by
    ``scripts/train_default_models.py``) and the detector config it was trained with;
    ``realtime``: the one trained on the decimated grid (``DetectorConfig.realtime``)."""
    models = REALTIME_MODELS if realtime else DEFAULT_MODELS
    if method not in models:
        raise ValueError(f"method must be one of {tuple(models)}"
                         + (" with realtime" if realtime else "") + f", got {method!r}")
    path = resources.files("broccoli_jax.detect") / "models" / models[method]
    with resources.as_file(path) as p:
        model = load_model(p, method=method)
    return model, DetectorConfig.from_dict(model.meta["detector_config"])
