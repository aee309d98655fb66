"""CNN training: split, class weights, learning, early stopping, safe resumable checkpoints."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from flax import serialization
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.cnn import train as T
from broccoli_jax.cnn.train import (
    CheckpointError,
    TrainConfig,
    class_weights,
    prepare,
    split_indices,
    train_cnn,
)

from .conftest import TINY

KEY = jax.random.key(0)


@pytest.fixture(scope="module")
def data(tiny_frames):
    d = prepare(tiny_frames, config=TINY)
    tr, va, _ = split_indices(len(d), seed=0)
    return d.take(tr), d.take(va)


@pytest.mark.parametrize("n", [3, 4, 10, 40, 300])
def test_split_is_the_thesis_75_25_then_25(n):
    tr, va, te = split_indices(n, seed=1)
    assert sorted(np.concatenate([tr, va, te]).tolist()) == list(range(n))
    assert len(tr) and len(va) and len(te)
    if n >= 40:
        assert abs(len(te) - 0.25 * n) <= 1
        assert abs(len(va) - 0.25 * (n - len(te))) <= 1


def test_class_weights_balance_the_classes(data):
    d = data[0]
    w = class_weights(d)
    fin = np.isfinite(d.xyz).all(-1)
    pos = np.sum(d.target[fin] == 1)
    neg = np.sum(fin) - pos
    assert pos > 0 and neg > 0
    np.testing.assert_allclose(w[0] * neg, w[1] * pos, rtol=1e-5)
    np.testing.assert_allclose(w[0] * neg + w[1] * pos, np.sum(fin), rtol=1e-5)


def _params_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


@pytest.mark.slow
def test_training_lowers_the_loss(data):
    model, rec = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=12, learning_rate=3e-3,
                                                               batch_size=3, patience=50))
    h = rec["history"]
    assert rec["epochs_run"] == 12 and len(h["loss"]) == 12
    assert np.mean(h["loss"][-3:]) < 0.9 * h["loss"][0]
    assert min(h["val_loss"]) < h["val_loss"][0]
    # The model returned is the epoch with the lowest validation loss.
    assert rec["best_epoch"] == int(np.argmin(h["val_loss"])) + 1
    assert model.meta["train_frames"] == data[0].names


def test_early_stopping_when_validation_stops_improving(data):
    _, rec = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=20, learning_rate=0.0,
                                                          patience=2, batch_size=3))
    assert rec["stopped"] == "early stopping"
    assert rec["epochs_run"] == 3  # the first epoch sets the best; two more without gain


@pytest.mark.slow
@pytest.mark.parametrize("batch_norm", [False, True])
def test_resumed_run_equals_an_uninterrupted_one(data, tmp_path, batch_norm):
    tc = dict(learning_rate=3e-3, batch_size=3, patience=50, batch_norm=batch_norm)
    full, _ = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=4, **tc))
    train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=2, **tc), checkpoint_dir=tmp_path)
    resumed, rec = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=4, **tc),
                             checkpoint_dir=tmp_path)
    assert rec["epochs_run"] == 4 and len(rec["history"]["loss"]) == 4
    assert _params_equal(full.params, resumed.params)
    # The configuration and the data split are recorded beside the checkpoint.
    import json

    meta = json.loads((tmp_path / "checkpoint.json").read_text())
    assert meta["epoch"] == 4 and meta["train_frames"] == data[0].names
    assert meta["val_frames"] == data[1].names and meta["train_config"]["batch_size"] == 3


def test_a_crash_while_writing_keeps_the_last_good_checkpoint(data, tmp_path, monkeypatch):
    tc = TrainConfig(epochs=1, learning_rate=3e-3, batch_size=3)
    train_cnn(KEY, *data, config=TINY, tc=tc, checkpoint_dir=tmp_path)
    good = (tmp_path / T.CHECKPOINT).read_bytes()

    def broken(state):
        raise OSError("disk full")

    monkeypatch.setattr(serialization, "to_bytes", broken)
    with pytest.raises(OSError, match="disk full"):
        train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=2, learning_rate=3e-3,
                                                     batch_size=3),
                  checkpoint_dir=tmp_path)
    assert (tmp_path / T.CHECKPOINT).read_bytes() == good
    # No temporary file left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.json", T.CHECKPOINT]


def test_unusable_checkpoints_are_refused_by_name(data, tmp_path):
    ck = tmp_path / T.CHECKPOINT
    ck.write_bytes(b"\x00 not msgpack")
    with pytest.raises(CheckpointError, match="checkpoint.msgpack"):
        train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=1), checkpoint_dir=tmp_path)
    ck.unlink()
    train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=1, batch_size=3),
              checkpoint_dir=tmp_path)
    with pytest.raises(CheckpointError, match="other settings"):
        train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=2, batch_size=2),
                  checkpoint_dir=tmp_path)


def test_crop_must_be_a_multiple_of_16():
    with pytest.raises(ValueError, match="multiple of 16"):
        TrainConfig(crop=100)


@pytest.mark.parametrize(("decay_every", "n_train", "batch"), [(200, 169, 4), (8, 169, 4),
                                                              (3, 10, 3)])
def test_learning_rate_steps_by_decay_each_decay_every_epochs(decay_every, n_train, batch):
    """Thesis §4.4: the rate is multiplied by 0.7 after every ``decay_every`` epochs and is
    constant within them (an epoch is ceil(n_train / batch) steps)."""
    tc = TrainConfig(learning_rate=1e-3, decay=0.7, decay_every=decay_every, batch_size=batch)
    sched = T.learning_rate_schedule(tc, n_train)
    epoch = -(-n_train // batch)
    for k in range(3):
        start = k * decay_every * epoch
        np.testing.assert_allclose(float(sched(start)), 1e-3 * 0.7 ** k, rtol=1e-5)
        np.testing.assert_allclose(float(sched(start + decay_every * epoch - 1)),
                                   1e-3 * 0.7 ** k, rtol=1e-5)


def test_decay_every_must_be_positive():
    with pytest.raises(ValueError, match="decay_every"):
        TrainConfig(decay_every=0)


def _heads_frame(sizes, shape=(40, 50)):
    """TrainingData of one frame whose heads 1..len(sizes) have the given point counts."""
    inst = np.zeros(shape, np.int32).ravel()
    start = 0
    for g, n in enumerate(sizes, 1):
        inst[start:start + n] = g
        start += n
    xyz = np.ones(shape + (3,), np.float32)
    return T.TrainingData(xyz, xyz, inst.reshape(shape)[None], ["f"])


def test_prepare_keeps_head_ids_where_there_are_points(tiny_frames):
    """Head ids are the label's heads renumbered 1..G in increasing order, 0 where the
    filter or the sensor left no point; ``target`` is their mask."""
    d = prepare(tiny_frames[:3], config=TINY)
    fin = np.isfinite(d.xyz).all(-1)
    assert not np.any(d.instance[~fin]) and d.instance.max() >= 1
    for inst, c, ok in zip(d.instance, tiny_frames, fin, strict=False):
        raw = np.where(ok, np.asarray(c.label), 0)
        heads = np.unique(raw[raw > 0])
        expect = np.searchsorted(heads, raw) + 1
        np.testing.assert_array_equal(inst, np.where(raw > 0, expect, 0))
    np.testing.assert_array_equal(d.target, (d.instance > 0).astype(np.int32))
    np.testing.assert_array_equal(d.head_points()[:, 1:].sum(1), (d.instance > 0).sum((1, 2)))


def test_head_weights_zero_power_is_the_thesis_class_weights_only():
    np.testing.assert_array_equal(T.head_weights(_heads_frame([50, 300, 900]), power=0.0), 1.0)


def test_head_weights_make_every_head_weigh_alike_and_keep_the_broccoli_total():
    d = _heads_frame([50, 300, 900, 600])
    f = T.head_weights(d, power=1.0)[0]
    n = d.head_points()[0]
    np.testing.assert_array_equal(n[:5], [2000 - 1850, 50, 300, 900, 600])
    assert f[0] == 1.0
    per_head = n[1:5] * f[1:5]
    # Heads of >= 200 points weigh the same in total; a smaller one as a 200-point head
    # per pixel, so less in total; the broccoli pixels' total weight is unchanged.
    np.testing.assert_allclose(per_head[1:], per_head[1], rtol=1e-5)
    np.testing.assert_allclose(f[1], per_head[1] / 200, rtol=1e-5)
    np.testing.assert_allclose(np.sum(per_head), 1850, rtol=1e-5)
    # Half power lies in between: small heads up, large ones down, less than at power 1.
    h = T.head_weights(d, power=0.5)[0]
    assert f[3] < h[3] < 1.0 < h[2] < f[2]


def test_head_weights_of_validation_frames_use_the_training_scale():
    train, val = _heads_frame([400, 400]), _heads_frame([100, 800])
    f = T.head_weights(val, power=1.0, reference=train)[0]
    # Training heads are all 400 points: m = 400, so a head of n weighs 400 / max(n, 200).
    np.testing.assert_allclose(f[1:3], [2.0, 0.5], rtol=1e-5)


def test_instance_balance_changes_training_and_is_recorded(data):
    tc = dict(epochs=1, learning_rate=3e-3, batch_size=3, augment=False)
    a, ra = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(**tc))
    b, rb = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(instance_balance=1.0, **tc))
    assert ra["history"]["loss"] != rb["history"]["loss"]
    assert not _params_equal(a.params, b.params)
    assert b.meta["train_config"]["instance_balance"] == 1.0
    with pytest.raises(ValueError, match="instance_balance"):
        TrainConfig(instance_balance=-1.0)


def test_batch_norm_trains_and_its_model_is_the_plain_network(data):
    tc = dict(epochs=6, learning_rate=3e-3, batch_size=3, patience=50)
    model, rec = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(batch_norm=True, **tc))
    plain, _ = train_cnn(KEY, *data, config=TINY, tc=TrainConfig(**tc))
    h = rec["history"]
    assert np.mean(h["loss"][-2:]) < 0.9 * h["loss"][0]
    # The model holds the plain network's parameters (BatchNorm folded away) ...
    shapes = jax.tree.map(lambda a: a.shape, plain.params)
    assert jax.tree.map(lambda a: a.shape, model.params) == shapes
    assert model.meta["train_config"]["batch_norm"] is True
    # ... and they are not the plain run's.
    assert not _params_equal(model.params, plain.params)
    # The recorded validation loss is the folded model's own.
    best = rec["best_epoch"]
    w = class_weights(data[0])
    heads = T.head_weights(data[1], power=0.0)
    val_loss, _ = T._evaluate(model.params, data[1], w, heads, 3, cnn=TINY.cnn)
    np.testing.assert_allclose(val_loss, h["val_loss"][best - 1], rtol=1e-4)


def test_a_checkpoint_from_before_a_setting_existed_still_resumes(data, tmp_path):
    tc = dict(learning_rate=3e-3, batch_size=3, patience=50)
    train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=1, **tc), checkpoint_dir=tmp_path)
    ck = tmp_path / T.CHECKPOINT
    raw = serialization.msgpack_restore(ck.read_bytes())
    import json

    meta = json.loads(bytes(np.asarray(raw["meta_json"])).decode())
    del meta["train_config"]["batch_norm"]  # as written before batch_norm was added
    del meta["detector_config"]["tta"]  # and before tta was
    raw["meta_json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    ck.write_bytes(serialization.msgpack_serialize(raw))
    # tta (how the model is run) does not make it another run either.
    _, rec = train_cnn(KEY, *data, config=TINY.replace(tta=True),
                       tc=TrainConfig(epochs=2, **tc), checkpoint_dir=tmp_path)
    assert rec["epochs_run"] == 2
    with pytest.raises(CheckpointError, match="other settings"):
        train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=3, batch_norm=True, **tc),
                  checkpoint_dir=tmp_path)


@pytest.mark.parametrize("budget, tc, larger", [
    ({"epochs": 400, "minutes": 30.0}, TrainConfig(minutes=20.0), True),
    ({"epochs": 400, "minutes": None}, TrainConfig(minutes=20.0), True),  # no time limit
    ({"epochs": 800, "minutes": 20.0}, TrainConfig(minutes=20.0), True),
    ({"epochs": 400, "minutes": 20.0}, TrainConfig(minutes=30.0), False),
    ({"epochs": 400, "minutes": 20.0}, TrainConfig(minutes=None), False),
    ({"epochs": 400, "minutes": 20.0}, TrainConfig(minutes=20.0), False),
])
def test_exceeds_compares_epochs_and_minutes(budget, tc, larger):
    assert T.exceeds(budget, tc) is larger


def test_a_checkpoint_of_a_longer_run_is_refused(data, tmp_path):
    tc = dict(learning_rate=3e-3, batch_size=3, patience=50)
    train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=2, **tc), checkpoint_dir=tmp_path)
    assert T.checkpoint_budget(tmp_path) == {"epochs": 2, "minutes": None}
    with pytest.raises(CheckpointError, match="larger budget"):
        train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=1, **tc),
                  checkpoint_dir=tmp_path)
    with pytest.raises(CheckpointError, match="larger budget"):  # no limit, then 5 minutes
        train_cnn(KEY, *data, config=TINY, tc=TrainConfig(epochs=2, minutes=5.0, **tc),
                  checkpoint_dir=tmp_path)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 47), st.integers(0, 63), st.integers(16, 48), st.integers(0, 2**31 - 1))
def test_a_head_crop_holds_a_head_pixel_and_stays_on_the_grid(pr, pc, crop, seed):
    inst = np.zeros((48, 64), np.int32)
    inst[pr, pc] = 3
    r, c = (int(v) for v in T.crop_origin(jax.random.key(seed), inst, crop=crop, head_crops=1.0))
    assert 0 <= r <= 48 - crop and 0 <= c <= 64 - crop
    assert r <= pr < r + crop and c <= pc < c + crop


def test_head_crops_share_and_the_uniform_draw_of_earlier_runs():
    inst = np.zeros((64, 64), np.int32)
    inst[60:, 60:] = 1  # a head in a corner most uniform 16 px crops miss
    keys = jax.random.split(jax.random.key(1), 2000)

    def holds(share):
        f = jax.vmap(lambda k: T.crop_origin(k, inst, crop=16, head_crops=share))
        r, c = (np.asarray(v) for v in f(keys))
        return np.mean((r + 16 > 60) & (c + 16 > 60)), r, c

    uniform, r0, c0 = holds(0.0)
    half, _, _ = holds(0.5)
    assert holds(1.0)[0] == 1.0 and uniform < 0.05
    assert abs(half - (0.5 + 0.5 * uniform)) < 0.04
    # Uniform crops are drawn as before head_crops existed (runs resume the same).
    k = keys[0]
    assert (r0[0], c0[0]) == (int(jax.random.randint(k, (), 0, 49)),
                              int(jax.random.randint(jax.random.fold_in(k, 1), (), 0, 49)))
    # No head on the grid: the uniform crop.
    none = np.zeros_like(inst)
    np.testing.assert_array_equal(T.crop_origin(k, none, crop=16, head_crops=1.0),
                                  T.crop_origin(k, none, crop=16))


@pytest.mark.slow
def test_head_crops_put_a_head_in_every_training_crop(data):
    d = data[0]
    has_head = (d.instance > 0).any((1, 2))
    assert has_head.any()

    def heads_in_crops(tc):
        _, inst, valid = T._batch_input(jax.random.key(3), d.xyz, d.normals, d.instance,
                                        augmented=tc.augment, crop=tc.crop,
                                        head_crops=tc.head_crops)
        assert inst.shape[1:] == (16, 16) and valid.shape == inst.shape
        return np.asarray((inst > 0).sum((1, 2)))

    on_heads = heads_in_crops(TrainConfig(crop=16, head_crops=1.0))
    assert (on_heads[has_head] > 0).all()
    assert not np.array_equal(on_heads, heads_in_crops(TrainConfig(crop=16)))
    with pytest.raises(ValueError, match="needs crop"):
        TrainConfig(head_crops=0.5)
    with pytest.raises(ValueError, match="head_crops"):
        TrainConfig(head_crops=1.5, crop=16)
