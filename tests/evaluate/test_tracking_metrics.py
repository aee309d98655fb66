"""Tracking metrics: per-frame box matching, py-motmetrics' CLEAR-MOT/IDF1, counting."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.evaluate.tracking import (
    FrameTruth,
    box_counts,
    count_heads,
    counted_tracks,
    frame_truth,
    match_boxes,
    mot_metrics,
)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_frame_truth_boxes_are_each_instances_extent(seed):
    rng = np.random.default_rng(seed)
    label = rng.integers(0, 5, (17, 23)) * (rng.random((17, 23)) < 0.3)
    t = frame_truth(label, min_gt_points=3)
    assert list(t.ids) == sorted(set(np.unique(label)) - {0})
    for k, box in zip(t.ids, t.boxes, strict=True):
        r, c = np.nonzero(label == k)
        assert list(box) == [r.min(), c.min(), r.max(), c.max()]
        assert t.counted[list(t.ids).index(k)] == ((label == k).sum() >= 3)


def truth(boxes, ids=None, counted=None):
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    n = len(boxes)
    return FrameTruth(ids=np.arange(1, n + 1) if ids is None else np.asarray(ids),
                      boxes=boxes, counted=np.ones(n, bool) if counted is None else
                      np.asarray(counted))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_match_boxes_counts_are_consistent_and_order_free(seed):
    rng = np.random.default_rng(seed)
    g, p = rng.integers(0, 5), rng.integers(0, 6)
    gt = rng.integers(0, 60, (g, 2))
    gt = np.concatenate([gt, gt + rng.integers(5, 20, (g, 2))], 1)
    jitter = rng.integers(-4, 5, (p, 4))
    pred = (gt[rng.integers(0, max(g, 1), p)] if g else rng.integers(0, 60, (p, 4))) + jitter
    pred[:, 2:] = np.maximum(pred[:, 2:], pred[:, :2])
    t = truth(gt, counted=rng.random(g) < 0.8)
    tp, fp, fn, pairs = match_boxes(pred, t)
    assert tp + fn == t.counted.sum() and tp <= min(p, t.counted.sum())
    assert tp + fp <= p  # the rest are ignored (on uncounted heads)
    assert len(set(pairs[:, 1])) == len(pairs) == tp
    perm = rng.permutation(p)
    assert match_boxes(pred[perm], t)[:3] == (tp, fp, fn)


def test_match_boxes_examples():
    t = truth([[0, 0, 9, 9], [20, 20, 29, 29]], counted=[True, False])
    # Exact hit, one box on the uncounted head (ignored), one stray box.
    assert match_boxes([[0, 0, 9, 9], [20, 20, 29, 29], [50, 50, 60, 60]], t)[:3] == (1, 1, 0)
    # IoU 0.5 exactly counts: half the rows -> 50 / 100.
    assert match_boxes([[0, 0, 4, 9]], t)[:3] == (1, 0, 0)
    assert match_boxes([[0, 0, 3, 9]], t)[:3] == (0, 1, 1)
    # Two boxes on one head: one true, one false positive.
    assert match_boxes([[0, 0, 9, 9], [0, 0, 9, 8]], t)[:3] == (1, 1, 0)
    c = box_counts([[[0, 0, 9, 9]], np.zeros((0, 4))], [t, t])
    assert (c.tp, c.fp, c.fn) == (1, 0, 1) and c.precision == 1.0 and c.recall == 0.5


def test_mot_metrics_see_an_identity_switch():
    a, b = [0, 0, 9, 9], [0, 30, 9, 39]
    truths = [truth([a, b])] * 4
    ids_ok = [[7, 8]] * 4
    boxes = [[a, b]] * 4
    m = mot_metrics(ids_ok, boxes, truths)
    assert m["mota"] == 1.0 and m["idf1"] == 1.0 and m["num_switches"] == 0
    ids_swap = [[7, 8], [7, 8], [8, 7], [8, 7]]  # the tracker swaps the two heads
    m = mot_metrics(ids_swap, boxes, truths)
    assert m["num_switches"] == 2 and m["mota"] == 0.75 and m["idf1"] == 0.5
    # A miss and a false positive: MOTA = 1 - (1 + 1) / 8.
    m = mot_metrics([[7, 8], [7], [7, 8, 9], [7, 8]],
                    [[a, b], [a], [a, b, [50, 50, 59, 59]], [a, b]], truths)
    assert m["mota"] == 0.75 and m["num_switches"] == 0


def test_count_heads():
    truths = [truth([[0, 0, 9, 9]], ids=[4]), truth([[0, 0, 9, 9], [9, 9, 19, 19]],
                                                   ids=[4, 5], counted=[True, False])]
    assert count_heads([[1, 2], [2, 3]], truths) == {"tracks": 3, "heads": 1, "error": 2.0}


def test_counted_tracks_are_those_reported_on_min_hits_frames():
    from types import SimpleNamespace

    # 3 frames x 3 slots; id 7 reported twice (in two different slots), id 8 once, id 9
    # alive in a slot on every frame but never reported.
    ids = np.array([[7, 8, 9], [9, 7, 8], [9, 8, 7]])
    reported = np.array([[True, True, False], [False, True, False], [False, False, False]])
    frames = SimpleNamespace(id=ids, reported=reported)
    assert counted_tracks(frames, min_hits=1).tolist() == [7, 8]
    assert counted_tracks(frames, min_hits=2).tolist() == [7]
    assert counted_tracks(frames, min_hits=3).tolist() == []


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 4))
def test_counted_tracks_against_a_loop(seed, min_hits):
    from types import SimpleNamespace

    rng = np.random.default_rng(seed)
    ids = rng.integers(0, 6, (8, 4))
    reported = rng.random((8, 4)) < 0.5
    want = sorted(k for k in set(ids.ravel().tolist())
                  if sum(int(ids[f, s] == k and reported[f, s])
                         for f in range(8) for s in range(4)) >= min_hits)
    got = counted_tracks(SimpleNamespace(id=ids, reported=reported), min_hits=min_hits)
    assert got.tolist() == want


def test_detector_counts_take_the_valid_rows():
    from types import SimpleNamespace

    from broccoli_jax.evaluate.tracking import detector_counts

    t = truth([[0, 0, 9, 9]])
    meas = SimpleNamespace(box=np.asarray([[[0, 0, 9, 9], [40, 40, 49, 49]]] * 2, np.float32),
                           valid=np.asarray([[True, True], [False, False]]))
    c = detector_counts(meas, [t, t])
    assert (c.tp, c.fp, c.fn) == (1, 1, 1)
