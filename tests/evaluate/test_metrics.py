"""Detection metrics against scikit-learn and by their defining properties."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from sklearn.metrics import average_precision_score, jaccard_score, precision_recall_fscore_support

from broccoli_jax.evaluate.metrics import (
    average_precision,
    match_greedy,
    mean_iou,
    pr_curve,
    precision_recall_f1,
    semantic_counts,
)


def test_greedy_matching_by_score():
    # Two candidates overlap head 0; the higher-scoring one takes it, the other is a FP
    # even though its IoU is higher. Candidate 2 matches head 1 only at IoU 0.5-0.6.
    iou = np.array([[0.6, 0.0], [0.9, 0.0], [0.0, 0.55], [0.0, 0.0]], np.float32)
    score = np.array([0.9, 0.8, 0.7, 0.99], np.float32)
    valid = np.array([True, True, True, False])
    tp = np.asarray(match_greedy(iou, score, valid))
    assert tp.shape == (10, 4)
    np.testing.assert_array_equal(tp[0], [True, False, True, False])  # IoU 0.50
    np.testing.assert_array_equal(tp[2], [True, False, False, False])  # IoU 0.60
    # IoU 0.65: candidate 0 no longer qualifies, so head 0 is free for candidate 1.
    np.testing.assert_array_equal(tp[3], [False, True, False, False])
    np.testing.assert_array_equal(tp[9], [False, False, False, False])  # IoU 0.95


def test_precision_recall_f1_match_sklearn():
    rng = np.random.default_rng(0)
    score = rng.random(50)
    tp = rng.random(50) < 0.6
    n_gt = int(tp.sum()) + 7  # 7 heads never segmented
    p, r, f1 = precision_recall_f1(score, tp, n_gt, score_threshold=0.4)
    # The same counts as a binary classification: detections vs truth, with the 7
    # missed heads as positives predicted negative.
    y_true = np.r_[tp, np.ones(7, bool)]
    y_pred = np.r_[score >= 0.4, np.zeros(7, bool)]
    # a detection that is not a TP is a FP: its truth is 0
    ps, rs, fs, _ = precision_recall_fscore_support(y_true, y_pred, average="binary")
    assert abs(p - ps) < 1e-12 and abs(r - rs) < 1e-12 and abs(f1 - fs) < 1e-12


@given(st.lists(st.tuples(st.floats(0, 1), st.booleans()), min_size=1, max_size=40),
       st.integers(0, 10))
def test_ap_is_sklearns_scaled_by_the_reachable_recall(rows, missed):
    score = np.array([r[0] for r in rows])
    tp = np.array([r[1] for r in rows])
    n_gt = int(tp.sum()) + missed
    ap = average_precision(score, tp, n_gt)
    assert 0.0 <= ap <= 1.0
    if tp.any():
        want = average_precision_score(tp, score) * tp.sum() / n_gt
        assert abs(ap - want) < 1e-9


def test_perfect_detection_scores_one():
    score = np.array([0.9, 0.8, 0.7])
    tp = np.array([True, True, True])
    assert average_precision(score, tp, 3) == 1.0
    assert precision_recall_f1(score, tp, 3) == (1.0, 1.0, 1.0)


@given(st.lists(st.tuples(st.floats(0, 1), st.booleans()), min_size=1, max_size=30),
       st.floats(0, 1), st.floats(0.01, 1))
def test_a_false_positive_never_raises_precision(rows, fp_score, thr):
    score = np.array([r[0] for r in rows])
    tp = np.array([r[1] for r in rows])
    n_gt = int(tp.sum()) + 1
    p0, r0, _ = precision_recall_f1(score, tp, n_gt, score_threshold=thr)
    p1, r1, _ = precision_recall_f1(np.r_[score, fp_score], np.r_[tp, False], n_gt,
                                    score_threshold=thr)
    assert p1 <= p0 + 1e-12 and r1 == r0
    assert average_precision(np.r_[score, fp_score], np.r_[tp, False], n_gt) <= \
        average_precision(score, tp, n_gt) + 1e-12


def test_pr_curve_groups_tied_scores():
    p, r, t = pr_curve(np.array([0.9, 0.5, 0.5, 0.1]), np.array([True, True, False, True]), 4)
    np.testing.assert_allclose(t, [0.9, 0.5, 0.1])
    np.testing.assert_allclose(p, [1.0, 2 / 3, 3 / 4])
    np.testing.assert_allclose(r, [0.25, 0.5, 0.75])


def test_mean_iou_matches_sklearn_jaccard():
    rng = np.random.default_rng(1)
    pred = rng.random((20, 30)) < 0.3
    gt = rng.random((20, 30)) < 0.25
    valid = rng.random((20, 30)) < 0.9
    sem = np.asarray(semantic_counts(pred, gt, valid))
    want = jaccard_score(gt[valid], pred[valid], average="macro")
    assert abs(mean_iou(sem) - want) < 1e-9


def test_no_candidates_give_an_empty_curve_and_zero_ap():
    p, r, t = pr_curve(np.zeros(0), np.zeros(0, bool), 5)
    assert p.shape == r.shape == t.shape == (0,)
    assert average_precision(np.zeros(0), np.zeros(0, bool), 5) == 0.0
