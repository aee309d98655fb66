"""Compile once, whatever the values: after a first call, editing any continuous setting
of a config, fitting a new model of the same shapes or training a second CNN traces
nothing new (JAX's own monitoring events count the traces), and a sweep over a value is
one vmapped program that gives what the values one by one give."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.classify.svm import fit_svm
from broccoli_jax.cnn.infer import CNNDetectorConfig, CNNModel, cnn_detect
from broccoli_jax.cnn.model import CNNConfig, SegNet
from broccoli_jax.detect import DetectorConfig, detect, feature_count
from broccoli_jax.evaluate.compiles import count_compiles
from broccoli_jax.evaluate.detection import evaluate_frames
from broccoli_jax.synth import iter_sequence
from broccoli_jax.track import TrackerConfig, track_frames
from broccoli_jax.types import Cloud

ROWS, COLS = slice(150, 246), slice(180, 308)  # a 96 x 128 window of a uk1 frame


@pytest.fixture(scope="module")
def frames():
    out = []
    for c in iter_sequence(jax.random.key(3), "uk1", frames=3):
        out.append(Cloud(xyz=np.asarray(c.xyz)[ROWS, COLS], rgb=np.asarray(c.rgb)[ROWS, COLS],
                         label=np.asarray(c.label)[ROWS, COLS]))
    return out


def _svm(config, seed):
    rng = np.random.default_rng(seed)
    n = feature_count(config)
    x = np.concatenate([rng.random((40, n)), rng.random((40, n)) + 0.3]).astype(np.float32)
    y = np.repeat([0, 1], 40)
    return fit_svm(x / x.sum(1, keepdims=True) * 4, y, meta={"method": config.method,
                                                             "seed": seed})


CONFIG = DetectorConfig.thesis(0.84, support_plane=0.01, vfh_temperature=0.5)
CNN = CNNDetectorConfig(cnn=CNNConfig(width=2, encoder_convs=(1, 1, 1), decoder_convs=1),
                        min_points=20, smoothing_size=4.0, filter_radius=0.84,
                        support_plane=0.01)


def _edits(config):
    """One config per traced float field (nested configs included), each value moved."""
    out = {}
    for name in type(config).traced_fields:
        v = getattr(config, name)
        if dataclasses.is_dataclass(v):
            for sub, c in _edits(v).items():
                out[f"{name}.{sub}"] = dataclasses.replace(config, **{name: c})
        elif isinstance(v, tuple):
            out[name] = dataclasses.replace(config, **{name: tuple(x + 0.25 for x in v)})
        elif isinstance(v, float):
            out[name] = dataclasses.replace(config, **{name: v * (0.9 if v > 1 else 1.1)})
    return out


def test_every_float_field_is_traced():
    # The edits cover every float of the configs: a float left static fails here.
    for cfg in (CONFIG, CNN, TrackerConfig()):
        floats = [f.name for f in dataclasses.fields(cfg)
                  if isinstance(getattr(cfg, f.name), float) and f.name != "smoothing_size"]
        assert set(floats) <= set(type(cfg).traced_fields), type(cfg).__name__
    assert {"cluster.fec_distance", "cluster.oes_distance", "cluster.angle_deg",
            "cluster.curvature", "score_threshold", "filter_radius", "support_plane",
            "max_depth_change_factor", "viewpoint", "vfh_temperature"} <= set(_edits(CONFIG))


def test_edited_values_and_new_models_compile_nothing_in_detect(frames):
    cloud = frames[0]
    model = _svm(CONFIG, 0)
    jax.block_until_ready(detect(cloud, model, CONFIG))
    edits = _edits(CONFIG)
    with count_compiles() as c:
        outs = {k: jax.block_until_ready(detect(cloud, model, cfg)) for k, cfg in edits.items()}
        other = jax.block_until_ready(detect(cloud, _svm(CONFIG, 1), CONFIG))
    assert c.traces == 0 and c.compiles == 0, (c, sorted(edits))
    # The edits reach the program: a tighter filter keeps fewer points.
    base = detect(cloud, model, CONFIG)
    assert np.isfinite(np.asarray(outs["filter_radius"].segments)).all()
    assert not np.array_equal(np.asarray(other.score), np.asarray(base.score), equal_nan=True)
    tight = detect(cloud, model, dataclasses.replace(CONFIG, filter_radius=0.5))
    assert (np.asarray(tight.segments) > 0).sum() < (np.asarray(base.segments) > 0).sum()


@pytest.mark.slow
def test_a_static_field_compiles_anew(frames):
    model = _svm(CONFIG, 0)
    jax.block_until_ready(detect(frames[0], model, CONFIG))
    with count_compiles() as c:
        jax.block_until_ready(detect(frames[0], model, dataclasses.replace(CONFIG,
                                                                          hull_directions=32)))
    assert c.traces > 0  # the counter sees traces: the zero counts above can fail


def _cnn_model(seed=0):
    params = SegNet(CNN.cnn).init(jax.random.key(seed), jnp.zeros((1, 16, 16, 6)))
    return CNNModel(params=params, info=json.dumps({"detector_config": CNN.to_dict(),
                                                    "method": "cnn", "seed": seed}))


@pytest.mark.slow
def test_edited_values_and_new_models_compile_nothing_in_cnn_detect(frames):
    model = _cnn_model()
    jax.block_until_ready(cnn_detect(frames[0], model, CNN))
    with count_compiles() as c:
        for cfg in _edits(CNN).values():
            jax.block_until_ready(cnn_detect(frames[0], model, cfg))
        jax.block_until_ready(cnn_detect(frames[0], _cnn_model(1), CNN))
    assert c.traces == 0 and c.compiles == 0, c
    assert {"probability_threshold", "score_threshold", "filter_radius"} <= set(_edits(CNN))


@pytest.mark.slow
def test_edited_values_compile_nothing_in_batch_evaluation(frames):
    model = _svm(CONFIG, 0)
    evaluate_frames(frames, model, config=CONFIG, batch=3)
    with count_compiles() as c:
        for cfg in _edits(CONFIG).values():
            evaluate_frames(frames, model, config=cfg, batch=3)
        evaluate_frames(frames, _svm(CONFIG, 2), config=CONFIG, batch=3)
    assert c.traces == 0 and c.compiles == 0, c


@pytest.mark.slow
def test_edited_tracker_values_compile_nothing(frames):
    model = _svm(CONFIG, 0)
    tc = TrackerConfig(capacity=4, particles=8, samples=4, reid_frames=2)

    def run(tc, det=CONFIG):
        return list(track_frames(jax.random.key(0), frames, model, detector_config=det,
                                 config=tc, detect_every=2))

    run(tc)
    with count_compiles() as c:
        for cfg in _edits(tc).values():
            run(cfg)
        run(tc, dataclasses.replace(CONFIG, score_threshold=0.3))
    assert c.traces == 0 and c.compiles == 0, c
    assert {"position_noise", "likelihood_power", "gate", "report_score",
            "reid_max_chi2"} <= set(_edits(tc))


@pytest.mark.slow
def test_score_threshold_sweep_is_one_program_and_equals_the_values_one_by_one(frames):
    cloud, model = frames[0], _svm(CONFIG, 0)
    thresholds, others = np.linspace(0.0, 1.0, 16), np.linspace(0.2, 0.8, 16)
    sweep = jax.jit(jax.vmap(
        lambda t: detect(cloud, model, CONFIG.replace(score_threshold=t)).positive))
    with count_compiles() as c:
        swept = np.asarray(sweep(thresholds))
    assert c.traces >= 1
    with count_compiles() as again:
        np.asarray(sweep(others))
    assert again.traces == 0 and again.compiles == 0
    for t, row in zip(thresholds, swept, strict=True):
        one = detect(cloud, model, CONFIG.replace(score_threshold=float(t))).positive
        np.testing.assert_array_equal(row, np.asarray(one))
    counts = swept.sum(1)
    assert (np.diff(counts) <= 0).all()  # a higher threshold keeps no more detections


@pytest.mark.slow
def test_filter_radius_sweep_is_one_program_and_equals_the_values_one_by_one(frames):
    cloud, model = frames[0], _svm(CONFIG, 0)
    radii, others = np.linspace(0.6, 0.95, 16), np.linspace(0.65, 0.9, 16)
    sweep = jax.jit(jax.vmap(lambda r: detect(cloud, model, CONFIG.replace(filter_radius=r)).size))
    swept = sweep(radii)
    with count_compiles() as again:
        np.asarray(sweep(others))
    assert again.traces == 0 and again.compiles == 0
    for r, row in list(zip(radii, np.asarray(swept), strict=True))[::5]:
        one = detect(cloud, model, CONFIG.replace(filter_radius=float(r))).size
        np.testing.assert_array_equal(row, np.asarray(one))


@pytest.mark.slow
def test_tracker_noise_sweep_equals_the_values_one_by_one(frames):
    from broccoli_jax.track import detect_and_observe, run_sequence, tracker_init
    from broccoli_jax.track.state import stack_frames

    model = _svm(CONFIG, 0)
    tc = TrackerConfig(capacity=4, particles=8, samples=4)
    obs, meas = zip(*(detect_and_observe(f, model, CONFIG) for f in frames), strict=True)
    obs, meas = stack_frames(obs), stack_frames(meas)
    key = jax.random.key(1)

    def boxes(noise):
        cfg = tc.replace(position_noise=noise)
        return run_sequence(key, tracker_init(cfg), obs, meas, config=cfg)[1].box

    noises = np.linspace(0.5, 8.0, 16).astype(np.float32)
    swept = jax.jit(jax.vmap(boxes))
    with count_compiles() as c:
        out = np.asarray(swept(noises))
    assert c.traces >= 1
    with count_compiles() as again:
        np.asarray(swept(noises[::-1].copy()))
    assert again.traces == 0 and again.compiles == 0
    for n in (0, 7, 15):
        np.testing.assert_allclose(out[n], np.asarray(boxes(float(noises[n]))), atol=1e-4)


@pytest.mark.slow
def test_a_second_cnn_training_of_the_same_shapes_compiles_nothing():
    from broccoli_jax.cnn.train import TrainConfig, prepare, train_cnn

    from .cnn.conftest import TINY, crops

    data = prepare(crops(6), config=TINY)
    train, val = data.take(np.arange(4)), data.take(np.arange(4, 6))
    tc = TrainConfig(epochs=1, batch_size=2, learning_rate=1e-3)
    train_cnn(jax.random.key(0), train, val, config=TINY, tc=tc)
    with count_compiles() as c:
        model, rec = train_cnn(jax.random.key(1), train, val, config=TINY,
                               tc=dataclasses.replace(tc, learning_rate=3e-3))
        prepare(crops(6, seed=9), config=TINY)
    assert c.traces == 0 and c.compiles == 0, c
    assert rec["epochs_run"] == 1 and np.isfinite(rec["history"]["loss"][0])


@pytest.mark.slow
def test_mlp_heads_refit_and_detect_without_compiling(frames):
    from broccoli_jax.classify.mlp import fit_mlp
    from broccoli_jax.detect import Detector

    rng = np.random.default_rng(0)
    n = feature_count(CONFIG)
    x = rng.random((60, n)).astype(np.float32)
    y = np.repeat([0, 1], 30)

    def head(seed, lr):
        return fit_mlp(jax.random.key(seed), x + 0.1 * y[:, None], y, hidden=(8,), steps=20,
                       learning_rate=lr, meta={"method": CONFIG.method})

    first = Detector(model=head(0, 3e-3), config=CONFIG).check()
    jax.block_until_ready(first.detect(frames[0]))
    with count_compiles() as c:
        second = Detector(model=head(1, 1e-2), config=CONFIG).check()  # another fit
        jax.block_until_ready(second.detect(frames[0]))
    assert c.traces == 0 and c.compiles == 0, c
    w1, w2 = (jax.tree.leaves(d.model.params)[0] for d in (first, second))
    assert not np.allclose(np.asarray(w1), np.asarray(w2))  # two different heads
