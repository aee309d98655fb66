"""broccoli_jax: find and follow broccoli heads in organised RGB-D point clouds.

A JAX reimplementation of Montes (2022), "Real-time 3D Detection and Tracking of
Broccoli Crops for Autonomous Selective Robotic Harvesting". Stages, in the order data
flows through them: ``io`` -> ``synth`` -> ``geometry`` -> ``segment`` -> ``describe``
-> ``classify`` -> ``detect`` -> ``cnn`` -> ``track`` -> ``evaluate`` -> ``plot`` -> ``cli``.
"""

from broccoli_jax._version import __version__
from broccoli_jax.classify import SVMModel, fit_svm, load_model, save_model
from broccoli_jax.cnn import (
    CNNConfig,
    CNNDetector,
    CNNDetectorConfig,
    CNNModel,
    TrainConfig,
    as_detector,
    cnn_detect,
    default_detector,
    load_cnn,
    load_detector,
    save_cnn,
    train_cnn,
)
from broccoli_jax.describe import chi_square, vfh
from broccoli_jax.detect import (
    Detections,
    Detector,
    DetectorConfig,
    default_model,
    detect,
    detector_config_for,
    train_detector,
)
from broccoli_jax.evaluate.compiles import count_compiles
from broccoli_jax.evaluate.detection import evaluate_frames, run_detector
from broccoli_jax.evaluate.metrics import summary
from broccoli_jax.geometry import normals, quadratic_filter
from broccoli_jax.io import (
    BagError,
    PCDError,
    cloud_from_depth,
    iter_bag,
    iter_frames,
    list_frames,
    read_bag,
    read_depth_image,
    read_intrinsics_xml,
    read_pcd,
    read_pcd_header,
    write_pcd,
)
from broccoli_jax.segment import ClusterConfig, cluster, organized_edges
from broccoli_jax.segment.overlap import MOSD, InstanceScheme
from broccoli_jax.synth import PRESETS, FieldPreset, get_preset, render_sequence, write_sequence
from broccoli_jax.track import (
    Measurements,
    Observation,
    OnlineTracker,
    TrackerConfig,
    TrackFrame,
    Tracks,
    detect_and_observe,
    run_sequence,
    track_frames,
    tracker_init,
    tracker_step,
)
from broccoli_jax.types import KINECT_V2, Cloud, Intrinsics

__all__ = [
    "Detector", "CNNDetector", "as_detector", "default_detector", "load_detector",
    "count_compiles", "DetectorConfig", "Detections", "InstanceScheme", "MOSD", "SVMModel", "default_model",
    "detect", "detector_config_for", "evaluate_frames", "fit_svm", "load_model", "save_model",
    "summary", "train_detector", "run_detector",
    "CNNConfig", "CNNDetectorConfig", "CNNModel", "TrainConfig", "cnn_detect", "load_cnn",
    "save_cnn", "train_cnn",
    "Measurements", "Observation", "TrackFrame", "TrackerConfig", "Tracks", "detect_and_observe",
    "run_sequence", "track_frames", "tracker_init", "tracker_step", "OnlineTracker",
    "__version__", "KINECT_V2", "PRESETS", "Cloud", "ClusterConfig", "FieldPreset", "Intrinsics", "PCDError",
    "chi_square", "cloud_from_depth", "cluster", "organized_edges", "vfh",
    "get_preset", "iter_frames", "list_frames", "normals", "quadratic_filter", "read_depth_image",
    "read_intrinsics_xml",
    "read_pcd", "read_pcd_header", "render_sequence", "write_pcd", "write_sequence",
    "BagError", "iter_bag", "read_bag",
]
