"""The learned detector of chapter 4: a SegNet/U-Net CNN on xyz + normals, its
augmentation, training (optax, resumable checkpoints) and instances."""

from broccoli_jax.cnn.augment import augment, rotate, translate
from broccoli_jax.cnn.detector import (
    CNNDetector,
    as_detector,
    default_detector,
    load_detector,
    run_detector,
)
from broccoli_jax.cnn.infer import (
    CNNDetectorConfig,
    CNNModel,
    cnn_detect,
    instances,
    load_cnn,
    probabilities,
    save_cnn,
    turn_180,
)
from broccoli_jax.cnn.model import (
    CNNConfig,
    SegNet,
    cnn_input,
    fold_batch_norm,
    max_pool_with_indices,
    max_unpool,
)
from broccoli_jax.cnn.train import (
    CheckpointError,
    TrainConfig,
    TrainingData,
    class_weights,
    prepare,
    split_indices,
    train_cnn,
)

__all__ = ["augment", "rotate", "translate", "CNNDetectorConfig", "CNNModel", "cnn_detect",
           "instances", "load_cnn", "probabilities", "save_cnn", "CNNConfig", "SegNet",
           "cnn_input", "fold_batch_norm", "max_pool_with_indices", "max_unpool", "CheckpointError",
           "TrainConfig", "TrainingData", "class_weights", "prepare", "split_indices",
           "train_cnn", "turn_180", "CNNDetector", "as_detector", "default_detector",
           "load_detector", "run_detector"]
