"""The composed detector: shapes and invariants, batching, compile-once, training labels."""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest

from broccoli_jax import Cloud
from broccoli_jax.classify import decision_function
from broccoli_jax.detect import (
    DetectorConfig,
    candidates,
    default_model,
    detect,
    detect_unchecked,
    segment_samples,
    training_set,
)


@pytest.mark.slow
def test_detections_describe_their_segments(uk1_frames, small_model, oes_config):
    cloud = uk1_frames[8]
    det = jax.device_get(detect(cloud, small_model, oes_config))
    k = oes_config.cluster.capacity
    assert det.score.shape == (k,) and det.centroid.shape == (k, 3)
    assert det.valid.sum() > 3 and not (det.positive & ~det.valid).any()
    s = det.score[det.valid]
    assert ((s >= 0) & (s <= 1)).all() and np.isnan(det.score[~det.valid]).all()
    np.testing.assert_array_equal(det.positive[det.valid], s >= oes_config.score_threshold)
    xyz = np.asarray(cloud.xyz)
    for i in np.flatnonzero(det.valid)[:10]:
        pts = xyz[det.segments == i + 1]
        assert len(pts) == det.size[i] >= oes_config.cluster.min_size
        np.testing.assert_allclose(det.centroid[i], pts.mean(0), atol=2e-4)
        assert det.diameter_bbox[i] == pytest.approx(np.ptp(pts[:, 0]), abs=1e-5)
        r, c = np.nonzero(det.segments == i + 1)
        assert list(det.bbox_px[i]) == [r.min(), c.min(), r.max(), c.max()]
    # The score is the calibrated SVM decision on the features the row carries.
    d = np.asarray(decision_function(small_model, det.features[det.valid]))
    np.testing.assert_allclose(det.decision[det.valid], d, rtol=1e-4, atol=1e-4)


@pytest.mark.slow
def test_finds_the_heads_of_a_frame(uk1_frames, small_model, oes_config):
    # A weak test of usefulness: on held-out frames, most detections are on heads.
    hits = total = 0
    for cloud in uk1_frames[6:]:
        det = jax.device_get(detect(cloud, small_model, oes_config))
        label = np.asarray(cloud.label)
        for i in np.flatnonzero(det.positive):
            total += 1
            hits += (label[det.segments == i + 1] > 0).mean() > 0.5
    assert total >= 4 and hits / total > 0.6


@pytest.mark.slow
def test_vmap_equals_frame_by_frame_and_compiles_once(uk1_frames, small_model, oes_config):
    batch = Cloud(xyz=np.stack([np.asarray(c.xyz) for c in uk1_frames[6:8]]),
                  rgb=np.stack([np.asarray(c.rgb) for c in uk1_frames[6:8]]),
                  label=np.stack([np.asarray(c.label) for c in uk1_frames[6:8]]))
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(xyz, model):
        return detect_unchecked(xyz, model, oes_config)

    one = [jax.device_get(run(uk1_frames[i].xyz, small_model)) for i in (6, 7)]
    one.append(jax.device_get(run(uk1_frames[8].xyz, small_model)))  # no retrace
    both = jax.device_get(jax.vmap(run, in_axes=(0, None))(batch.xyz, small_model))
    for i in range(2):
        np.testing.assert_array_equal(one[i].segments, both.segments[i])
        np.testing.assert_array_equal(one[i].positive, both.positive[i])
        # Inside a vmap XLA's CPU backend fuses the pair features differently and can
        # round one of them the other way, moving a point to the neighbouring bin: in one
        # segment of frame 7 (3,810 points) a point's share of f3 (3.7e-4 of the feature
        # row) moved between bins 103 and 104 and the score by 1.1e-5 (the normals were
        # equal bit for bit).
        np.testing.assert_allclose(one[i].score, both.score[i], atol=1e-4)


def test_model_and_config_must_agree(uk1_frames, small_model, oes_config):
    with pytest.raises(ValueError, match="trained on 'oes' segments"):
        detect(uk1_frames[0], small_model, oes_config.with_method("fec"))
    with pytest.raises(ValueError, match=r"organised cloud f32\[H, W, 3\]"):
        detect(np.zeros((10, 3)), small_model, oes_config)


@pytest.mark.slow
def test_training_labels_are_iou_with_a_head(uk1_frames, oes_config):
    cloud = uk1_frames[3]
    feats, valid, best = jax.device_get(segment_samples(cloud, config=oes_config))
    seg = np.asarray(candidates(cloud, config=oes_config).segments.label)
    gt = np.asarray(cloud.label)
    for k in np.flatnonzero(valid):
        p = seg == k + 1
        ious = [(p & (gt == g)).sum() / (p | (gt == g)).sum() for g in np.unique(gt[gt > 0])]
        assert best[k] == pytest.approx(max(ious, default=0.0), abs=1e-6)
    x, y, frame = training_set(uk1_frames[3:5], config=oes_config)
    assert x.shape[1] == 263 and set(np.unique(frame)) == {0, 1}
    assert y[frame == 0].tolist() == (best[valid] >= 0.5).astype(int).tolist()
    # PCL's normalisation, divided by 100: the viewpoint block sums to 1, the angle
    # blocks to (n - 1 + 1) / (n - 1) for n points with normals.
    np.testing.assert_allclose(x[:, 135:].sum(1), 1.0, atol=1e-3)
    assert ((x[:, :45].sum(1) > 0.999) & (x[:, :45].sum(1) < 1.06)).all()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["oes", "fec", "eac", "orgs"])
def test_default_models_load_and_detect(method, uk1_frames):
    model, config = default_model(method, features="vfh")
    assert config.method == method and isinstance(config, DetectorConfig)
    assert model.meta["trained_on"].startswith("synthetic")
    det = detect(uk1_frames[9], model, config)
    assert int(det.valid.sum()) > 0


@pytest.mark.slow
def test_shape_features_extend_the_vfh_rows(uk1_frames, small_model, oes_config):
    from broccoli_jax.describe import segment_shape
    from broccoli_jax.detect import feature_count, train_detector

    config = oes_config.replace(features="vfh+shape")
    cloud = uk1_frames[8]
    plain = candidates(cloud, config=oes_config)
    both = candidates(cloud, config=config)
    assert both.features.shape == (oes_config.capacity, feature_count(config)) == (96, 269)
    np.testing.assert_array_equal(both.features[:, :263], plain.features)
    seg = plain.segments
    np.testing.assert_array_equal(
        both.features[:, 263:], segment_shape(plain.xyz, seg.label, seg.centroid,
                                              capacity=oes_config.capacity))
    model = train_detector(uk1_frames[:4], config=config)
    assert model.n_features == 269 and "shape" in model.meta["feature_layout"]
    det = jax.device_get(detect(cloud, model, config))
    d = np.asarray(decision_function(model, det.features[det.valid]))
    np.testing.assert_allclose(det.decision[det.valid], d, rtol=1e-4, atol=1e-4)
    # A model of one feature set is refused by a detector of the other, naming both.
    with pytest.raises(ValueError, match=r"takes 263 features.*269 \(features='vfh\+shape'\)"):
        detect(cloud, small_model, config)
    with pytest.raises(ValueError, match="features must be one of"):
        oes_config.replace(features="rgb")


@pytest.mark.slow
def test_unorganised_and_millimetre_clouds_are_refused_or_warned(uk1_frames, small_model,
                                                                 oes_config):
    xyz = np.asarray(uk1_frames[0].xyz)
    with pytest.raises(ValueError, match="unorganised cloud"):
        detect(xyz.reshape(1, -1, 3), small_model, oes_config)
    with pytest.warns(UserWarning, match="millimetres"):
        detect(xyz * 1000.0, small_model, oes_config)
    with pytest.warns(UserWarning, match="no valid point"):
        detect(np.full_like(xyz, np.nan), small_model, oes_config)


def test_detections_print_short_and_list_as_rows(uk1_frames, small_model, oes_config):
    det = detect(uk1_frames[8], small_model, oes_config)
    text = repr(det)
    assert len(text) < 120 and f"{int(det.positive.sum())} detections" in text
    rows = det.rows()
    assert len(rows) == int(det.positive.sum())
    assert [r["row"] for r in rows] == list(np.flatnonzero(np.asarray(det.positive)))
    assert all(0 <= r["score"] <= 1 and r["points"] >= 200 for r in rows)


def test_filter_check_reports_what_the_sphere_filter_cut():
    import types

    from broccoli_jax.detect.pipeline import filter_check

    # A 4 x 5 frame at 0.5-0.9 m: segment 1 well inside a 0.84 m filter, segment 2
    # reaching it, a NaN hole.
    z = np.array([[0.5, 0.5, 0.6, 0.835, 0.9]] * 4, np.float32)
    z[0, 0] = np.nan
    xyz = np.stack([np.zeros_like(z), np.zeros_like(z), z], -1)
    seg = np.array([[1, 1, 0, 2, 0]] * 4, np.int32)
    det = types.SimpleNamespace(segments=seg, valid=np.array([True, True, False]))
    kept, touching = filter_check(xyz, det, DetectorConfig.thesis(0.84))
    assert kept == pytest.approx(15 / 19)  # the 0.9 m column is beyond it
    assert touching.tolist() == [False, True, False]
    kept, touching = filter_check(xyz, det, DetectorConfig.thesis(None))
    assert kept == 1.0 and not touching.any()


def test_filter_check_reports_what_the_soil_filter_cut():
    import types

    from broccoli_jax.detect.pipeline import filter_check
    from tests.geometry.test_plane import crop_field

    xyz, n, d, soil = crop_field(5)
    height = xyz.astype(np.float64) @ n + d  # metres above the soil
    seg = np.zeros(xyz.shape[:2], np.int32)
    seg[(height > 0.12) & (height < 0.2)] = 1  # the canopy, far above the cut
    low = np.zeros_like(seg, bool)
    low[soil] = True
    low[40:60] = False
    seg[low & (np.arange(seg.shape[1]) > 130)] = 2  # a patch of soil itself
    det = types.SimpleNamespace(segments=seg, valid=np.array([True, True, False]))
    config = DetectorConfig(filter_radius=None, soil_margin=0.03)
    kept, touching = filter_check(xyz, det, config)
    fin = np.isfinite(xyz).all(-1)
    assert kept == pytest.approx((height[fin] > 0.03).mean(), abs=0.01)
    assert touching.tolist() == [False, True, False]
    # With a sphere too, a segment reaching either cut touches.
    kept2, touching = filter_check(xyz, det, config.replace(filter_radius=0.5))
    assert kept2 < kept and touching[0]


@pytest.mark.slow
def test_a_point_classifier_scores_the_lattice_its_config_makes(uk1_frames, oes_config):
    from broccoli_jax.classify import ModelError, fit_pointnet
    from broccoli_jax.detect import Detector, feature_count

    config = oes_config.replace(features="points")
    x, y, _ = training_set(uk1_frames[:4], config=config)
    assert x.shape[1] == feature_count(config) == 12 * 12 * 8 + 6
    model = fit_pointnet(jax.random.key(0), x, y, steps=100,
                         meta={"method": "oes", "detector_config": config.to_dict()})
    cloud = uk1_frames[8]
    det = jax.device_get(Detector(model, config).check().detect(cloud))
    cand = candidates(cloud, config=config)
    want = np.asarray(model.calibrated(model.decision(cand.features)))
    v = det.valid
    assert v.sum() > 3
    np.testing.assert_allclose(det.score[v], want[v], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(det.positive, v & (det.score >= config.score_threshold))
    with pytest.raises(ModelError, match="1158 features"):
        Detector(model, oes_config).check()


def test_training_fit_counts_the_training_segments_a_model_finds():
    from broccoli_jax.classify import fit_svm
    from broccoli_jax.detect.training import training_fit

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(-1, 0.3, (40, 3)), rng.normal(1, 0.3, (40, 3))])
    y = np.repeat([0, 1], 40)
    model = fit_svm(x, y, C=1.0, gamma=0.5)
    score = np.asarray(model.calibrated(model.decision(x)))
    for threshold in (0.3, 0.5, 0.9):
        found = score >= threshold
        want = (found & (y == 1)).sum()
        fit = training_fit(model, x, y, threshold)
        assert fit["train_recall"] == pytest.approx(want / 40)
        assert fit["train_precision"] == pytest.approx(want / max(1, found.sum()))
    assert training_fit(model, x, y, 0.5)["train_recall"] > 0.9
    assert training_fit(model, x, y, 1.0)["train_recall"] == 0.0
