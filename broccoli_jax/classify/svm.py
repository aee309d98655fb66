"""RBF support vector machine (thesis §3.1.2.4, §3.2.1): fitted with scikit-learn,
evaluated in pure JAX, saved as arrays plus JSON (never a pickle).

The score a detection carries is the SVM decision value passed through a Platt
sigmoid, ``1 / (1 + exp(A f + B))``, whose A and B are fitted by logistic regression on
5-fold cross-validated decision values of the training set (so they are not fitted on
the same decisions the SVM was trained to separate). 0.5 is then the operating point.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from broccoli_jax.io.atomic import atomic_write
from broccoli_jax.types import Meta

__all__ = ["SVMModel", "ModelError", "fit_svm", "decision_function", "platt_score", "svm_score",
           "save_model", "load_model", "read_model_file", "write_model_file", "MODEL_FORMAT",
           "MODEL_VERSION", "THESIS_C", "THESIS_GAMMA"]

THESIS_C = 0.57665  # thesis §3.2.1
THESIS_GAMMA = 0.410847
GRID_FACTORS = (0.3, 1.0, 3.0, 10.0, 30.0)  # x the thesis's C and gamma: our features'
# scale differs from the thesis's, so its optimum need not be where the thesis's was
MODEL_FORMAT = "broccoli-jax/svm"
MODEL_VERSION = 1


class ModelError(ValueError):
    """A model file that cannot be used: not ours, another version, or another method."""


@struct.dataclass
class SVMModel:
    """A fitted binary RBF SVM with its Platt calibration.

    Attributes:
      support: f32[S, F] support vectors, padded with zero rows to a multiple of
        SUPPORT_BLOCK (``meta["n_support"]`` counts the real ones).
      dual: f32[S] dual coefficients (y_i alpha_i; positive class = broccoli; 0 for
        padding).
      intercept: f32[] bias.
      gamma: f32[] RBF scale: K(x, x') = exp(-gamma |x - x'|^2).
      platt: f32[2] (A, B) of the score sigmoid.
      info: static metadata as a JSON string (method, detector config, feature
        layout, ...); hashable, so a model can be a jit argument. Read it as ``meta``.
    """

    support: jnp.ndarray
    dual: jnp.ndarray
    intercept: jnp.ndarray
    gamma: jnp.ndarray
    platt: jnp.ndarray
    info: Meta = struct.field(pytree_node=False, default=Meta())

    def __post_init__(self):
        # Metadata as a Meta, outside the jit cache key (``types.Meta``).
        object.__setattr__(self, "info", Meta(self.info))

    @property
    def meta(self) -> dict:
        return json.loads(self.info.text)

    @property
    def n_features(self) -> int:
        return int(self.support.shape[1])

    # The segment classifier's protocol (``MLPModel`` has the same): the detector
    # scores candidates through these, whichever head it holds.
    def decision(self, x):
        """f32[..., F] features -> f32[...] raw decision values (> 0: broccoli)."""
        return decision_function(self, x)

    def calibrated(self, decision):
        """Decision values -> calibrated probabilities in [0, 1] (Platt)."""
        return platt_score(self, decision)


SUPPORT_BLOCK = 256  # support vectors are padded (dual 0) to a multiple of this


def _padded(sv, dual):
    """Pads to a multiple of SUPPORT_BLOCK rows with zero dual coefficients: they add
    nothing to the decision, and models of similar size share one compiled program."""
    sv, dual = np.asarray(sv, np.float32), np.asarray(dual, np.float32)
    n = max(SUPPORT_BLOCK, -(-len(sv) // SUPPORT_BLOCK) * SUPPORT_BLOCK)
    return (np.concatenate([sv, np.zeros((n - len(sv), sv.shape[1]), np.float32)]),
            np.concatenate([dual, np.zeros(n - len(dual), np.float32)]))


def decision_function(model: SVMModel, x):
    """sum_i dual_i exp(-gamma |x - sv_i|^2) + b, as sklearn's ``decision_function``.

    Args:
      x: f32[..., F] features.
    Returns:
      f32[...]; > 0 means broccoli.
    """
    x = jnp.asarray(x, jnp.float32)
    sv = model.support
    # |x - s|^2 = |x|^2 + |s|^2 - 2 x.s: one matmul instead of an [N, S, F] difference.
    d2 = (jnp.sum(x * x, -1)[..., None] + jnp.sum(sv * sv, -1)
          - 2.0 * jnp.einsum("...f,sf->...s", x, sv))
    k = jnp.exp(-model.gamma * jnp.maximum(d2, 0.0))
    return k @ model.dual + model.intercept


def platt_score(model: SVMModel, decision):
    """The Platt sigmoid 1 / (1 + exp(A f + B)) of decision values f: scores in [0, 1]."""
    return jax.nn.sigmoid(-(model.platt[0] * decision + model.platt[1]))


def svm_score(model: SVMModel, x):
    """Calibrated broccoli probability in [0, 1] (Platt sigmoid of the decision)."""
    return platt_score(model, decision_function(model, x))


def fit_svm(x, y, *, C: float = THESIS_C, gamma: float = THESIS_GAMMA,
            grid_search: bool = False, cv: int = 5, seed: int = 0,
            meta: dict | None = None) -> SVMModel:
    """Fits the thesis's SVM: RBF kernel, class weights n / (c n_j) ("balanced").

    Args:
      x: f[N, F] features; y: [N] labels (1 = broccoli, 0 = background).
      C, gamma: the thesis's values by default.
      grid_search: pick C and gamma by ``cv``-fold cross-validated grid search
        (accuracy, as the thesis) over GRID_FACTORS x the given values instead.
      seed: seeds the cross-validation folds.
      meta: extra metadata stored with the model.
    """
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import GridSearchCV, StratifiedKFold, cross_val_predict
    from sklearn.svm import SVC

    x = np.asarray(x, np.float64)
    y = np.asarray(y).astype(int)
    if x.ndim != 2 or len(x) != len(y):
        raise ValueError(f"x must be [N, F] and y [N]; got {x.shape} and {y.shape}")
    counts = np.bincount(y, minlength=2)
    if set(np.unique(y)) - {0, 1} or counts.min() < 2:
        raise ValueError(f"need labels 0 and 1 with >= 2 examples each; got counts {counts.tolist()}")
    folds = min(cv, int(counts.min()))
    kfold = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
    svc = SVC(kernel="rbf", C=C, gamma=gamma, class_weight="balanced")
    search = None
    if grid_search:
        grid = {"C": [C * f for f in GRID_FACTORS], "gamma": [gamma * f for f in GRID_FACTORS]}
        search = GridSearchCV(svc, grid, cv=kfold, scoring="accuracy").fit(x, y)
        svc = search.best_estimator_
        C, gamma = float(svc.C), float(svc.gamma)
    else:
        svc.fit(x, y)
    cv_dec = cross_val_predict(SVC(kernel="rbf", C=C, gamma=gamma, class_weight="balanced"),
                               x, y, cv=kfold, method="decision_function")
    lr = LogisticRegression(C=1e6).fit(cv_dec[:, None], y)
    # sigmoid(w f + c) = 1 / (1 + exp(A f + B)) with A = -w, B = -c.
    platt = np.array([-lr.coef_[0, 0], -lr.intercept_[0]], np.float32)
    info = dict(meta or {})
    info.update({"C": C, "gamma": gamma, "class_weight": "balanced", "n_train": int(len(y)),
                 "n_positive": int(counts[1]), "n_support": int(len(svc.support_)),
                 "cv_folds": folds, "grid_search": bool(grid_search),
                 "calibration": "platt on cross-validated decision values"})
    if search is not None:
        info["grid_best_accuracy"] = float(search.best_score_)
    # sklearn's binary decision is positive for classes_[1] == 1.
    sv, dual = _padded(svc.support_vectors_, svc.dual_coef_[0])
    return SVMModel(support=jnp.asarray(sv), dual=jnp.asarray(dual),
                    intercept=jnp.asarray(svc.intercept_[0], jnp.float32),
                    gamma=jnp.asarray(gamma, jnp.float32), platt=jnp.asarray(platt),
                    info=_dumps(info))


def _dumps(meta: dict) -> str:
    return json.dumps(meta, sort_keys=True)


_ARRAYS = ("support", "dual", "intercept", "gamma", "platt")


def save_model(path, model: SVMModel) -> Path:
    """Writes ``model`` as one ``.npz`` of plain arrays plus a JSON metadata entry.

    The write is atomic: a crash leaves either the old file or none.
    """
    meta = {"format": MODEL_FORMAT, "version": MODEL_VERSION, **model.meta}
    return write_model_file(path, {k: np.asarray(getattr(model, k)) for k in _ARRAYS}, meta)


def write_model_file(path, arrays: dict, meta: dict) -> Path:
    """One ``.npz`` of plain arrays plus the JSON ``meta`` (the format every model file
    of the library uses), written atomically."""
    path = Path(path)
    blob = np.frombuffer(_dumps(meta).encode(), np.uint8)
    with atomic_write(path) as f:
        np.savez(f, meta_json=blob, **arrays)
    return path


def read_model_file(path) -> tuple[dict, dict]:
    """(arrays, metadata) of a file ``write_model_file`` wrote; never unpickles.

    Raises:
      ModelError: naming the file, when it is missing, not an ``.npz`` or has no
        readable metadata.
    """
    import zipfile

    path = Path(path)
    if path.is_dir():
        raise ModelError(f"{path}: a folder, not a model file")
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except FileNotFoundError:
        raise ModelError(f"{path}: no such model file") from None
    except OSError as e:
        raise ModelError(f"{path}: cannot be read ({e.strerror})") from None
    if not head:
        raise ModelError(f"{path}: an empty file, not a model")
    if head != b"PK\x03\x04":  # a model is an .npz, a zip archive
        raise ModelError(f"{path}: not a broccoli-jax model file (models are .npz files "
                         f"written by `broccoli-jax train` or save_model)")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError) as e:
        raise ModelError(f"{path}: a truncated or damaged model file "
                         f"({type(e).__name__}); train or copy it again") from None
    if "meta_json" not in data:
        raise ModelError(f"{path}: not a broccoli-jax model file (no metadata)")
    try:
        meta = json.loads(bytes(data.pop("meta_json")).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelError(f"{path}: unreadable metadata ({e})") from None
    return data, meta


def load_model(path, *, method: str | None = None) -> SVMModel:
    """Reads a model written by ``save_model``; never unpickles anything.

    Raises:
      ModelError: naming the file, when it is not such a model, comes from another
        format version, or (given ``method``) was trained for another clustering.
    """
    path = Path(path)
    data, meta = read_model_file(path)
    if meta.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path}: format {meta.get('format')!r}, expected {MODEL_FORMAT!r}")
    if meta.get("version") != MODEL_VERSION:
        raise ModelError(f"{path}: model format version {meta.get('version')!r}; this "
                         f"broccoli-jax reads version {MODEL_VERSION}: retrain it")
    if method is not None and meta.get("method") != method:
        raise ModelError(f"{path}: trained for clustering {meta.get('method')!r}, "
                         f"not {method!r}")
    missing = [k for k in _ARRAYS if k not in data]
    if missing:
        raise ModelError(f"{path}: not a broccoli-jax model file (missing {missing})")
    sv, dual = data["support"], data["dual"]
    if sv.ndim != 2 or dual.shape != (sv.shape[0],) or data["platt"].shape != (2,):
        raise ModelError(f"{path}: inconsistent array shapes {sv.shape}, {dual.shape}")
    meta = {k: v for k, v in meta.items() if k not in ("format", "version")}
    sv, dual = _padded(sv, dual)
    return SVMModel(support=jnp.asarray(sv), dual=jnp.asarray(dual),
                    intercept=jnp.asarray(data["intercept"], jnp.float32).reshape(()),
                    gamma=jnp.asarray(data["gamma"], jnp.float32).reshape(()),
                    platt=jnp.asarray(data["platt"], jnp.float32), info=_dumps(meta))
