"""CNN training: split, class weights, learning, early stopping, safe resumable checkpoints."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from flax import serialization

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


def test_resumed_run_equals_an_uninterrupted_one(data, tmp_path):
    tc = dict(learning_rate=3e-3, batch_size=3, patience=50)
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
