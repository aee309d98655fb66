"""Stage 7, detection: the chapter-3 pipeline composed, its training and its shipped
default models."""

from broccoli_jax.detect.config import (
    FEATURE_SETS,
    METHOD_DEFAULTS,
    DetectorConfig,
    detector_config_for,
)
from broccoli_jax.detect.detector import Detector
from broccoli_jax.detect.pipeline import (
    FEATURE_LAYOUT,
    FEATURES,
    Candidates,
    Detections,
    candidates,
    detect,
    detect_unchecked,
    feature_count,
    feature_layout,
    frame_candidates,
    full_grid_detections,
    full_grid_labels,
    observed_surface,
    score_candidates,
    vfh_features,
)
from broccoli_jax.detect.size import fibonacci_directions, segment_sizes
from broccoli_jax.detect.training import (
    DEFAULT_MODELS,
    POINTS_MODELS,
    POINTS_REALTIME_MODELS,
    REALTIME_MODELS,
    default_model,
    fit_classifier,
    save_classifier,
    segment_samples,
    shipped_model_name,
    train_detector,
    training_set,
)

__all__ = [
    "DEFAULT_MODELS", "REALTIME_MODELS", "FEATURES", "FEATURE_LAYOUT", "FEATURE_SETS", "METHOD_DEFAULTS",
    "Candidates", "Detector", "DetectorConfig", "Detections", "candidates", "default_model", "detect",
    "detect_unchecked", "full_grid_detections", "full_grid_labels", "observed_surface",
    "detector_config_for", "feature_count", "feature_layout", "fibonacci_directions",
    "fit_classifier", "frame_candidates", "save_classifier", "shipped_model_name", "POINTS_MODELS",
    "POINTS_REALTIME_MODELS",
    "score_candidates", "segment_samples", "segment_sizes", "train_detector", "training_set",
    "vfh_features",
]
