"""The shipped point classifiers (``features="points"``), on the full and on the
decimated grid: they load with the config they were trained with, find the heads of a
field none of them was trained on, and the two grids agree."""

import jax
import pytest

from broccoli_jax.classify import PointNetModel
from broccoli_jax.cnn.detector import default_detector
from broccoli_jax.detect import default_model, shipped_model_name
from broccoli_jax.evaluate import evaluate_frames, summary
from broccoli_jax.synth import iter_sequence


def test_shipped_names_and_refusals():
    assert shipped_model_name("oes", features="points") == "oes_points.npz"
    assert shipped_model_name("oes", features="points", realtime=True) == \
        "oes_points_realtime.npz"
    with pytest.raises(ValueError, match="no shipped model for 'fec' with features='points'"):
        shipped_model_name("fec", features="points")
    with pytest.raises(ValueError, match="vfh\\+shape"):
        default_model("oes", features="vfh+shape")


def test_the_defaults_are_the_point_classifier_and_the_soil_filter():
    from broccoli_jax.detect import DetectorConfig, detector_config_for
    from broccoli_jax.detect.config import SOIL_MARGIN, THESIS_RADIUS

    # OES, the only clustering a point classifier is shipped for, gets it by default;
    # the others keep the thesis's SVM.
    assert shipped_model_name("oes") == "oes_points.npz"
    assert shipped_model_name("oes", features="vfh") == "oes.npz"
    assert shipped_model_name("fec") == "fec.npz"
    model, config = default_model()
    assert isinstance(model, PointNetModel) and config == default_model(features="points")[1]
    assert default_detector().config == config
    assert (config.filter_radius, config.soil_margin) == (None, SOIL_MARGIN)
    base = DetectorConfig()
    assert (base.filter_radius, base.soil_margin) == (None, SOIL_MARGIN)
    thesis = DetectorConfig.thesis()
    assert (thesis.filter_radius, thesis.soil_margin, thesis.features) == (THESIS_RADIUS, None, "vfh")
    assert detector_config_for("spain") == DetectorConfig.thesis(0.89)
    # The thesis's SVM keeps its sphere: its file predates the soil filter.
    _, svm = default_model("oes", features="vfh")
    assert (svm.filter_radius, svm.soil_margin, svm.features) == (THESIS_RADIUS, None, "vfh")


@pytest.mark.parametrize("realtime", [False, True])
def test_the_shipped_point_classifier_loads_with_its_config(realtime):
    model, config = default_model("oes", features="points", realtime=realtime)
    assert isinstance(model, PointNetModel) and config.features == "points"
    assert config.decimate == (2 if realtime else 1)
    assert model.n_features == 12 * 12 * 8 + 6
    assert "seed 1000" in model.meta["trained_on"]


@pytest.mark.slow
def test_both_grids_find_the_heads_of_a_new_field():
    # Seed 11: not a training field (seed 1000) nor an experiment's (0-2, 500+).
    frames = list(iter_sequence(jax.random.key(11), "uk2", frames=6))
    f1 = {}
    for realtime in (False, True):
        det = default_detector("oes", features="points", realtime=realtime)
        f1[realtime] = summary(evaluate_frames(frames, det, min_gt_points=200))["f1"]
    assert f1[False] > 0.85 and f1[True] > 0.85, f1
    assert abs(f1[False] - f1[True]) < 0.1, f1
