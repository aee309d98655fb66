"""The MLP / logistic detection head: learns a separable problem, agrees with
scikit-learn's logistic regression, saves without pickle, and is differentiable
through the soft VFH to the points."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sklearn.linear_model import LogisticRegression

from broccoli_jax.classify.mlp import fit_mlp, load_mlp, mlp_score, save_mlp
from broccoli_jax.classify.svm import ModelError


def _data(n=400, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 5)).astype(np.float32)
    y = ((x[:, 0] ** 2 + x[:, 1] ** 2) < 1.2).astype(int)   # not linearly separable
    return x, y


def test_mlp_learns_a_nonlinear_boundary_that_logistic_cannot():
    x, y = _data()
    xt, yt = _data(seed=1)
    mlp = fit_mlp(jax.random.key(0), x, y, hidden=(32,))
    lin = fit_mlp(jax.random.key(0), x, y, hidden=())
    acc = lambda m: float(np.mean((np.asarray(mlp_score(m, xt)) >= 0.5) == yt))  # noqa: E731
    assert acc(mlp) > 0.9 and acc(lin) < 0.75


def test_logistic_head_matches_scikit_learn():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(500, 4)).astype(np.float32)
    y = (x @ np.array([1.0, -2.0, 0.5, 0.0]) + 2.0 * rng.normal(size=500) > 0).astype(int)
    ours = np.asarray(mlp_score(fit_mlp(jax.random.key(0), x, y, hidden=(), steps=3000,
                                        learning_rate=0.02,
                                        weight_decay=0.0), x))
    ref = LogisticRegression(C=1e6, max_iter=5000).fit(x, y).predict_proba(x)[:, 1]
    assert np.abs(ours - ref).max() < 0.05


def test_save_load_roundtrip_and_errors(tmp_path):
    x, y = _data()
    m = fit_mlp(jax.random.key(0), x, y, hidden=(8, 4), steps=50, meta={"method": "oes"})
    path = save_mlp(tmp_path / "head.npz", m)
    back = load_mlp(path)
    np.testing.assert_allclose(np.asarray(mlp_score(back, x)), np.asarray(mlp_score(m, x)),
                               rtol=1e-6)
    assert back.hidden == (8, 4) and back.meta["method"] == "oes"
    (tmp_path / "junk.npz").write_bytes(b"nope")
    with pytest.raises(ModelError, match="junk.npz"):
        load_mlp(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="both classes"):
        fit_mlp(jax.random.key(0), x, np.zeros(len(x), int))


@pytest.mark.slow
def test_score_is_differentiable_through_soft_vfh_to_the_points():
    from broccoli_jax.describe.vfh import vfh_points
    from broccoli_jax.detect.pipeline import vfh_features

    rng = np.random.default_rng(0)
    feats, labels, sets = [], [], []
    for i in range(60):   # flat patches (0) against domes (1)
        u = rng.uniform(-1, 1, (80, 2)).astype(np.float32)
        dome = i % 2
        z = 0.8 - dome * 0.03 * (1 - (u ** 2).sum(-1).clip(0, 1))
        p = np.concatenate([0.04 * u, z[:, None]], -1).astype(np.float32)
        n = np.stack([-dome * 0.6 * u[:, 0], -dome * 0.6 * u[:, 1], -np.ones(80)], -1)
        n = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
        sets.append((p, n))
        feats.append(np.asarray(vfh_features(vfh_points(p, n, np.ones(80, bool),
                                                        temperature=0.5))))
        labels.append(dome)
    m = fit_mlp(jax.random.key(0), np.stack(feats), np.array(labels), hidden=(16,), steps=300)
    p, n = sets[1]

    def score(points):
        return mlp_score(m, vfh_features(vfh_points(points, n, np.ones(80, bool),
                                                    temperature=0.5)))

    assert float(score(jnp.asarray(p))) > 0.5
    g = np.asarray(jax.grad(score)(jnp.asarray(p)))
    assert np.isfinite(g).all() and np.abs(g).max() > 0
