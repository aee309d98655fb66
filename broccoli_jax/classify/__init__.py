"""Stage 6, classification: the thesis's RBF SVM, fitted with scikit-learn, decided in
pure JAX, stored as arrays plus JSON."""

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

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "THESIS_C", "THESIS_GAMMA", "ModelError", "SVMModel",
           "decision_function", "fit_svm", "load_model", "read_model_file", "save_model",
           "svm_score", "write_model_file"]
