"""A differentiable detection head: a small MLP (or, with no hidden layer, logistic
regression) on VFH features, trained with optax; an alternative to the RBF SVM (past
the thesis). With the soft VFH (``DetectorConfig.vfh_temperature``) the score is
differentiable all the way back to the points.

Saved like every model of the library: plain arrays plus JSON, never a pickle.
"""

from __future__ import annotations

import functools
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from broccoli_jax.classify.svm import ModelError, read_model_file, write_model_file
from broccoli_jax.types import Meta

__all__ = ["MLPModel", "fit_mlp", "mlp_logit", "mlp_score", "save_mlp", "load_mlp",
           "MLP_FORMAT"]

MLP_FORMAT = "broccoli-jax/mlp"


class _MLP(nn.Module):
    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(1)(x)[..., 0]


@struct.dataclass
class MLPModel:
    """A fitted head: ``params`` of the flax module, the feature standardisation
    (``mean``, ``scale`` f32[D]) and, static, the hidden widths and JSON metadata."""

    params: dict
    mean: jnp.ndarray
    scale: jnp.ndarray
    hidden: tuple[int, ...] = struct.field(pytree_node=False)
    info: Meta = struct.field(pytree_node=False, default=Meta())

    def __post_init__(self):
        # Metadata as a Meta, outside the jit cache key (``types.Meta``).
        object.__setattr__(self, "info", Meta(self.info))

    @property
    def meta(self) -> dict:
        import json

        return json.loads(self.info.text)

    @property
    def n_features(self) -> int:
        return int(self.mean.shape[-1])

    # The segment classifier's protocol, as ``SVMModel``'s.
    def decision(self, x):
        """f32[..., D] features -> f32[...] logits."""
        return mlp_logit(self, x)

    def calibrated(self, decision):
        """Logits -> probabilities of a head."""
        return jax.nn.sigmoid(decision)


def mlp_logit(model: MLPModel, x):
    """f32[..., D] features -> f32[...] logits."""
    z = (jnp.asarray(x, jnp.float32) - model.mean) / model.scale
    return _MLP(model.hidden).apply({"params": model.params}, z)


def mlp_score(model: MLPModel, x):
    """f32[..., D] -> f32[...] probability of a head (0.5 is the operating point)."""
    return jax.nn.sigmoid(mlp_logit(model, x))


@functools.partial(jax.jit, static_argnames=("hidden", "steps"))
def _train(key, x, y, w, *, hidden, steps, learning_rate, weight_decay):
    module = _MLP(hidden)
    params = module.init(key, x[:1])["params"]
    opt = optax.adamw(optax.cosine_decay_schedule(learning_rate, steps), weight_decay=weight_decay)

    def loss_fn(p):
        logit = module.apply({"params": p}, x)
        return jnp.sum(w * optax.sigmoid_binary_cross_entropy(logit, y)) / jnp.sum(w)

    def step(carry, _):
        p, s = carry
        loss, g = jax.value_and_grad(loss_fn)(p)
        u, s = opt.update(g, s, p)
        return (optax.apply_updates(p, u), s), loss

    (params, _), losses = jax.lax.scan(step, (params, opt.init(params)), None, length=steps)
    return params, losses


def fit_mlp(key, x, y, *, hidden: tuple[int, ...] = (64,), steps: int = 1500,
            learning_rate: float = 3e-3, weight_decay: float = 1e-4,
            meta: dict | None = None) -> MLPModel:
    """Fits the head by full-batch AdamW on the mean binary cross-entropy.

    Args:
      key: PRNG key (the initial weights).
      x: f[N, D] features; y: {0, 1}[N] labels (1 = head).
      hidden: hidden layer widths; () is logistic regression.
    Returns:
      MLPModel; ``meta`` records the settings, the sample counts and the final loss.
    """
    import json

    x = np.asarray(x, np.float32)
    y = np.asarray(y)
    if x.ndim != 2 or len(x) != len(y):
        raise ValueError(f"x must be [N, D] with one label per row, got {x.shape} and {y.shape}")
    if set(np.unique(y)) != {0, 1}:
        raise ValueError("fit_mlp needs both classes (0 and 1) in y")
    mean = x.mean(0)
    scale = x.std(0) + 1e-3
    z = (x - mean) / scale
    params, losses = _train(key, jnp.asarray(z), jnp.asarray(y, jnp.float32),
                            jnp.ones(len(y), jnp.float32), hidden=tuple(hidden), steps=steps,
                            learning_rate=learning_rate, weight_decay=weight_decay)
    info = {"hidden": list(hidden), "steps": steps, "learning_rate": learning_rate,
            "weight_decay": weight_decay, "n_train": int(len(y)), "n_pos": int(y.sum()),
            "final_loss": float(losses[-1]), **(meta or {})}
    return MLPModel(params=params, mean=jnp.asarray(mean), scale=jnp.asarray(scale),
                    hidden=tuple(hidden), info=json.dumps(info, sort_keys=True))


def flat_params(params: dict) -> dict:
    """A flax parameter tree as flat arrays named ``param/<module>/<leaf>``."""
    return {"param/" + "/".join(str(getattr(k, "key", k)) for k in kp): np.asarray(v)
            for kp, v in jax.tree_util.tree_flatten_with_path(params)[0]}


def nested_params(data: dict) -> dict:
    """``flat_params``' arrays (among others in ``data``) back as a parameter tree."""
    params: dict = {}
    for k, v in data.items():
        if k.startswith("param/"):
            node = params
            *parents, leaf = k.split("/")[1:]
            for name in parents:
                node = node.setdefault(name, {})
            node[leaf] = jnp.asarray(v)
    return params


def save_mlp(path, model: MLPModel) -> Path:
    """Writes the head as one ``.npz`` of arrays (flattened parameter names) + JSON."""
    flat = flat_params(model.params)
    meta = {"format": MLP_FORMAT, "version": 1, "hidden": list(model.hidden), **model.meta}
    return write_model_file(path, {"mean": np.asarray(model.mean),
                                   "scale": np.asarray(model.scale), **flat}, meta)


def load_mlp(path) -> MLPModel:
    """Reads ``save_mlp``'s file; never unpickles. Raises ModelError naming the file."""
    import json

    data, meta = read_model_file(path)
    if meta.get("format") != MLP_FORMAT:
        raise ModelError(f"{path}: format {meta.get('format')!r}, expected {MLP_FORMAT!r}")
    params = nested_params(data)
    hidden = tuple(meta.pop("hidden"))
    for k in ("format", "version"):
        meta.pop(k)
    return MLPModel(params=params, mean=jnp.asarray(data["mean"]), scale=jnp.asarray(data["scale"]),
                    hidden=hidden, info=json.dumps(meta, sort_keys=True))
