"""The SVM: sklearn fit, pure-JAX decision equal to sklearn's, files without pickle."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from sklearn.svm import SVC

from broccoli_jax.classify import (
    ModelError,
    decision_function,
    fit_svm,
    load_model,
    save_model,
    svm_score,
)


def _data(seed=0, n=300, f=20):
    rng = np.random.default_rng(seed)
    y = (rng.random(n) < 0.2).astype(int)
    x = rng.random((n, f)) * 0.3 + y[:, None] * rng.random((n, f)) * 0.4
    return x.astype(np.float32), y


def test_decision_matches_sklearn():
    x, y = _data()
    model = fit_svm(x, y)
    ref = SVC(kernel="rbf", C=0.57665, gamma=0.410847, class_weight="balanced").fit(x, y)
    # Padded with inert rows so models of similar size share a compiled program.
    assert model.support.shape[0] % 256 == 0 and model.meta["n_support"] == len(ref.support_)
    xt, _ = _data(seed=1)
    np.testing.assert_allclose(np.asarray(decision_function(model, xt)),
                               ref.decision_function(xt), atol=1e-4)
    # jit and a batch axis give the same numbers
    jd = jax.jit(decision_function)(model, xt.reshape(3, 100, -1))
    np.testing.assert_allclose(np.asarray(jd).ravel(), ref.decision_function(xt), atol=1e-4)


def test_class_weights_are_balanced_and_score_is_calibrated():
    x, y = _data(n=400)
    model = fit_svm(x, y)
    assert model.meta["class_weight"] == "balanced" and model.meta["n_positive"] == y.sum()
    s = np.asarray(svm_score(model, x))
    assert s.min() >= 0 and s.max() <= 1
    # Calibrated: the mean score tracks the positive rate, and scores order like decisions.
    assert abs(s.mean() - y.mean()) < 0.1
    d = np.asarray(decision_function(model, x))
    assert np.all(np.diff(s[np.argsort(d)]) >= -1e-6)
    assert s[y == 1].mean() > 0.5 > s[y == 0].mean()


def test_grid_search_picks_from_the_grid():
    x, y = _data(n=200)
    model = fit_svm(x, y, grid_search=True)
    from broccoli_jax.classify.svm import GRID_FACTORS

    grid_c = [0.57665 * f for f in GRID_FACTORS]
    assert any(abs(model.meta["C"] - c) < 1e-9 for c in grid_c)
    assert 0 < model.meta["grid_best_accuracy"] <= 1


def test_fit_rejects_one_class():
    x, _ = _data(n=50)
    with pytest.raises(ValueError, match="labels 0 and 1"):
        fit_svm(x, np.zeros(50, int))


def test_save_load_round_trip_without_pickle(tmp_path):
    x, y = _data()
    model = fit_svm(x, y, meta={"method": "oes"})
    path = save_model(tmp_path / "m.npz", model)
    back = load_model(path, method="oes")
    np.testing.assert_array_equal(np.asarray(back.support), np.asarray(model.support))
    np.testing.assert_allclose(np.asarray(decision_function(back, x)),
                               np.asarray(decision_function(model, x)))
    assert back.meta["method"] == "oes" and "format" not in back.meta
    with np.load(path, allow_pickle=False) as z:  # every entry is a plain array
        assert all(z[k].dtype != object for k in z.files)
    assert not list(tmp_path.glob(".*.tmp"))


def test_bad_model_files_are_refused_by_name(tmp_path):
    x, y = _data()
    path = save_model(tmp_path / "m.npz", fit_svm(x, y, meta={"method": "oes"}))
    with pytest.raises(ModelError, match="trained for clustering 'oes', not 'fec'"):
        load_model(path, method="fec")
    with pytest.raises(ModelError, match="no such model file"):
        load_model(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="junk.npz: not a broccoli-jax model file"):
        load_model(junk)
    # A pickle posing as a model is refused, never unpickled.
    evil = tmp_path / "evil.npz"
    np.savez(evil, meta_json=np.array([{"a": 1}], dtype=object), support=np.zeros((1, 2)),
             dual=np.zeros(1), intercept=np.zeros(()), gamma=np.zeros(()), platt=np.zeros(2))
    with pytest.raises(ModelError, match="evil.npz"):
        load_model(evil)
    # Another format version.
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(bytes(data["meta_json"]).decode())
    meta["version"] = 99
    data["meta_json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    old = tmp_path / "v99.npz"
    np.savez(old, **data)
    with pytest.raises(ModelError, match="version 99"):
        load_model(old)


def test_unusable_model_files_are_named_without_unpickling_advice(tmp_path):
    import numpy as np

    from broccoli_jax.classify.svm import ModelError, read_model_file, write_model_file

    good = write_model_file(tmp_path / "m.npz", {"a": np.zeros(3)}, {"format": "x"})
    cases = {"empty.npz": b"", "text.npz": b"C 0.5\ngamma 1\n",
             "cut.npz": good.read_bytes()[: len(good.read_bytes()) // 2]}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    expect = {"empty.npz": "an empty file", "text.npz": "not a broccoli-jax model file",
              "cut.npz": "truncated or damaged"}
    for name, text in expect.items():
        with pytest.raises(ModelError) as e:
            read_model_file(tmp_path / name)
        msg = str(e.value)
        assert name in msg and text in msg and "pickle" not in msg, msg
    with pytest.raises(ModelError, match="a folder, not a model file"):
        read_model_file(tmp_path)
    assert read_model_file(good)[1] == {"format": "x"}
