"""CNN instances and model files."""

from __future__ import annotations

import json
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.classify import ModelError
from broccoli_jax.cnn.augment import rotate
from broccoli_jax.cnn.infer import (
    CNNDetectorConfig,
    CNNModel,
    broccoli_probability,
    cnn_detect,
    instances,
    load_cnn,
    save_cnn,
    surface_input,
    turn_180,
)
from broccoli_jax.cnn.model import CNNConfig, SegNet, cnn_input

from .conftest import TINY


def _model(config=TINY, seed=0):
    params = SegNet(config.cnn).init(jax.random.key(seed), jnp.zeros((1, 16, 16, 6)))
    return CNNModel(params=params, info=json.dumps({"detector_config": config.to_dict(),
                                                    "method": "cnn"}))


@pytest.mark.slow
def test_instances_are_components_of_at_least_min_points_scored_by_mean_probability():
    h, w = 40, 50
    rows, cols = np.mgrid[:h, :w]
    xyz = np.stack([cols * 0.003, rows * 0.003, np.full((h, w), 0.7)], -1).astype(np.float32)
    prob = np.zeros((h, w), np.float32)
    prob[2:22, 2:17] = np.linspace(0.55, 0.95, 15)[None]  # 300 pixels
    prob[30:38, 30:40] = 0.9  # 80 pixels: under min_points
    prob[5:25, 30:45] = 0.45  # under the probability threshold
    nrm = np.broadcast_to(np.array([0, 0, -1], np.float32), (h, w, 3))
    cfg = CNNDetectorConfig(min_points=200, capacity=4)
    det = jax.device_get(instances(jnp.asarray(prob), jnp.asarray(xyz), jnp.asarray(nrm),
                                   config=cfg))
    assert det.valid.tolist() == [True, False, False, False]
    assert int(det.size[0]) == 300
    np.testing.assert_allclose(det.score[0], prob[2:22, 2:17].mean(), rtol=1e-6)
    assert det.bbox_px[0].tolist() == [2, 2, 21, 16]
    assert set(np.unique(det.segments)) == {0, 1}
    np.testing.assert_allclose(det.diameter_bbox[0], 14 * 0.003, rtol=1e-4)


def test_model_file_round_trip(tmp_path):
    model = _model()
    path = save_cnn(tmp_path / "m.npz", model)
    back = load_cnn(path)
    assert back.meta == model.meta and back.config == TINY
    # A model file written before test-time augmentation existed reads it as off.
    old = {k: v for k, v in TINY.replace(tta=True).to_dict().items() if k != "tta"}
    assert CNNDetectorConfig.from_dict(old) == TINY
    for a, b in zip(jax.tree.leaves(model.params), jax.tree.leaves(back.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_refuses_pickles_svm_files_and_mismatched_weights(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(pickle.dumps({"params": 1}))
    with pytest.raises(ModelError, match="bad.npz"):
        load_cnn(bad)
    from broccoli_jax.classify import save_model
    from broccoli_jax.detect import default_model

    svm = save_model(tmp_path / "svm.npz", default_model("oes", features="vfh")[0])
    with pytest.raises(ModelError, match="not a CNN"):
        load_cnn(svm)
    wide = _model(TINY.replace(cnn=CNNConfig(width=3, encoder_convs=(1, 1, 1),
                                             decoder_convs=1)))
    lie = CNNModel(params=wide.params, info=json.dumps({"detector_config": TINY.to_dict()}))
    path = save_cnn(tmp_path / "lie.npz", lie)
    with pytest.raises(ModelError, match="do not fit"):
        load_cnn(path)


@pytest.mark.slow
def test_detect_under_vmap_matches_frame_by_frame(tiny_frames):
    model = _model()
    xyz = jnp.stack([jnp.asarray(c.xyz) for c in tiny_frames[:3]])
    batch = jax.vmap(cnn_detect, in_axes=(0, None, None))(xyz, model, TINY)
    for i in range(3):
        one = cnn_detect(xyz[i], model, TINY)
        np.testing.assert_array_equal(np.asarray(batch.segments[i]), np.asarray(one.segments))
        np.testing.assert_allclose(np.asarray(batch.score[i]), np.asarray(one.score),
                                   rtol=1e-5)


def test_probabilities_undo_the_training_class_weights(tiny_frames):
    """A model trained with broccoli weighted w1 / w0 reports p with odds divided by that
    ratio: the same weights, the logits shifted by log w, give back the raw softmax."""
    base = _model()
    weighted = CNNModel(params=base.params, info=json.dumps(
        dict(base.meta, class_weights=[0.5, 8.0])))
    from broccoli_jax.cnn import probabilities

    xyz = tiny_frames[0].xyz
    p0 = np.asarray(probabilities(base, xyz))
    p1 = np.asarray(probabilities(weighted, xyz))
    fin = np.isfinite(np.asarray(xyz)).all(-1)
    odds0 = p0[fin] / (1 - p0[fin])
    odds1 = p1[fin] / (1 - p1[fin])
    np.testing.assert_allclose(odds1, odds0 / 16.0, rtol=1e-3)
    assert np.all(p1[~fin] == 0)


def test_turn_180_is_the_augmentations_turn_by_pi_and_its_own_inverse(tiny_frames):
    cloud = tiny_frames[0]
    xyz, nrm, x = surface_input(jnp.asarray(cloud.xyz), config=TINY)
    h, w = x.shape[:2]
    rx, rn, _ = rotate(xyz, nrm, jnp.asarray(cloud.label), jnp.float32(np.pi),
                       center=((h - 1) / 2, (w - 1) / 2))
    np.testing.assert_allclose(np.asarray(turn_180(x)), np.asarray(cnn_input(rx, rn)), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(turn_180(turn_180(x))), np.asarray(x))


def test_tta_probability_turns_with_the_frame(tiny_frames):
    """With ``tta`` the probability of the turned frame is the turned probability (the
    mean of both views is symmetric); the plain network's is not, so the check can fail."""
    model = _model(seed=3)
    x = surface_input(jnp.asarray(tiny_frames[1].xyz), config=TINY)[2]

    def gap(config):
        p = np.asarray(broccoli_probability(model, x, config=config))
        q = np.asarray(broccoli_probability(model, turn_180(x), config=config))
        return np.abs(q - p[::-1, ::-1]).max()

    assert gap(TINY.replace(tta=True)) < 1e-5
    assert gap(TINY) > 1e-3
