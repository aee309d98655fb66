"""The real-time detector (``DetectorConfig.realtime``): the decimated grid's segments
carried back to the full grid, and the settings scaled to that grid."""
import dataclasses

import jax
import numpy as np
import pytest

from broccoli_jax.cnn import CNNDetectorConfig
from broccoli_jax.cnn.detector import default_detector
from broccoli_jax.detect import (
    REALTIME_MODELS,
    DetectorConfig,
    candidates,
    default_model,
    full_grid_labels,
)
from broccoli_jax.detect.config import REALTIME_DISTANCE, REALTIME_SIZE
from broccoli_jax.synth import iter_sequence


def test_realtime_scales_the_pixel_settings_and_keeps_the_metric_ones():
    base = DetectorConfig()
    rt = base.realtime(2)
    assert rt.decimate == 2 and base.decimate == 1
    assert rt.smoothing_size == base.smoothing_size / 2
    assert rt.cluster.min_size == round(REALTIME_SIZE * base.cluster.min_size / 4)
    assert rt.cluster.oes_distance == pytest.approx(base.cluster.oes_distance * REALTIME_DISTANCE)
    assert rt.cluster.absorb_passes == base.cluster.absorb_passes
    assert (rt.filter_radius, rt.score_threshold, rt.features) == \
        (base.filter_radius, base.score_threshold, base.features)
    assert base.realtime(1) == base
    assert DetectorConfig.from_dict(rt.to_dict()) == rt  # a model's record carries it
    with pytest.raises(ValueError, match="already decimated"):
        rt.realtime(2)
    with pytest.raises(ValueError, match="decimate must be an integer >= 1"):
        DetectorConfig(decimate=0)
    with pytest.raises(ValueError, match="CNN detector runs on the full grid"):
        CNNDetectorConfig(decimate=2)


@pytest.fixture(scope="module")
def frame():
    cloud = next(iter_sequence(jax.random.key(3), "uk1", frames=1))
    # A crop around the frame's middle: small enough to compile fast, with heads.
    return dataclasses.replace(cloud, xyz=cloud.xyz[100:324, 96:416],
                               label=cloud.label[100:324, 96:416],
                               rgb=None if cloud.rgb is None else cloud.rgb[100:324, 96:416])


def test_the_shipped_realtime_model_detects_on_the_full_grid(frame):
    assert "oes" in REALTIME_MODELS
    det = default_detector("oes", realtime=True, features="vfh")
    assert det.config.decimate == 2 and default_model("oes", realtime=True, features="vfh")[1] == det.config
    d = jax.device_get(det.detect(frame))
    h, w = frame.xyz.shape[:2]
    assert d.segments.shape == (h, w)
    kept = np.isfinite(np.asarray(frame.xyz)).all(-1) & (
        np.linalg.norm(np.asarray(frame.xyz), axis=-1) <= det.config.filter_radius)
    assert not (d.segments[~kept] > 0).any()  # labels only on the points the filter keeps
    assert d.valid.sum() > 0 and d.positive.sum() > 0
    for k in np.flatnonzero(d.valid):
        rr, cc = np.nonzero(d.segments == k + 1)
        assert d.size[k] == rr.size
        np.testing.assert_array_equal(d.bbox_px[k], [rr.min(), cc.min(), rr.max(), cc.max()])
    xyz, nrm = det.observe(frame)
    assert xyz.shape == nrm.shape == (h, w, 3)


def test_candidates_are_on_the_working_grid_and_their_labels_come_back(frame):
    cfg = default_model("oes", realtime=True, features="vfh")[1]
    cand = candidates(frame, config=cfg)
    h, w = frame.xyz.shape[:2]
    assert cand.xyz.shape[:2] == cand.segments.label.shape == (-(-h // 2), -(-w // 2))
    small = np.asarray(cand.segments.label)
    full = np.asarray(full_grid_labels(cand.segments.label, frame, config=cfg))
    # Every pixel kept on the working grid keeps its label at its own full-grid place,
    # and no segment appears that the working grid does not have.
    np.testing.assert_array_equal(full[::2, ::2][small > 0], small[small > 0])
    assert set(np.unique(full)) <= set(np.unique(small))


def test_a_full_grid_model_is_not_a_realtime_one():
    from broccoli_jax.classify import ModelError
    from broccoli_jax.cnn.detector import Detector

    model, _ = default_model("oes", features="vfh")
    rt_model, _ = default_model("oes", realtime=True, features="vfh")
    assert rt_model.meta["detector_config"]["decimate"] == 2
    assert model.meta["detector_config"].get("decimate", 1) == 1
    with pytest.raises(ValueError, match="realtime"):
        default_model("fec", realtime=True)
    assert Detector(model=rt_model, config=DetectorConfig().realtime()).check()
    with pytest.raises(ModelError, match="decimated by 2.*decimates by 1"):
        Detector(model=rt_model, config=DetectorConfig()).check()
    with pytest.raises(ModelError, match="decimated by 1.*decimates by 2"):
        Detector(model=model, config=DetectorConfig().realtime()).check()
