"""Stage 6, classification: the thesis's RBF SVM, fitted with scikit-learn, decided in
pure JAX, a differentiable MLP / logistic head on VFH, and a point classifier over
each segment's points (flax, optax); all stored as arrays plus JSON."""

from broccoli_jax.classify.mlp import MLPModel, fit_mlp, load_mlp, mlp_score, save_mlp
from broccoli_jax.classify.pointnet import (
    POINTNET_FORMAT,
    Augment,
    PointNetModel,
    fit_pointnet,
    load_pointnet,
    save_pointnet,
)
from broccoli_jax.classify.svm import (
    MODEL_FORMAT,
    MODEL_VERSION,
    THESIS_C,
    THESIS_GAMMA,
    ModelError,
    SVMModel,
    decision_function,
    fit_svm,
    load_model,
    read_model_file,
    save_model,
    svm_score,
    write_model_file,
)

__all__ = ["MLPModel", "fit_mlp", "load_mlp", "mlp_score", "save_mlp", "POINTNET_FORMAT",
           "Augment", "PointNetModel", "fit_pointnet", "load_pointnet", "save_pointnet",
           "MODEL_FORMAT", "MODEL_VERSION", "THESIS_C", "THESIS_GAMMA", "ModelError", "SVMModel",
           "decision_function", "fit_svm", "load_model", "read_model_file", "save_model",
           "svm_score", "write_model_file"]
