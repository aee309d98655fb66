"""Matching a CandidateSet's scores: any classifier's (``scores_record``) and the SVM's
(``score_candidates_set``) go through the same greedy matching."""

from __future__ import annotations

import numpy as np

from broccoli_jax.evaluate import CandidateSet, score_candidates_set
from broccoli_jax.evaluate.detection import scores_record


def _set(rng=None):
    iou = np.zeros((2, 3, 2), np.float32)
    iou[0, 0, 0], iou[0, 1, 0], iou[0, 2, 1] = 0.8, 0.6, 0.9
    iou[1, 0, 1] = 0.55
    valid = np.array([[True, True, False], [True, True, True]])
    ignored = np.array([[False, False, False], [False, True, False]])
    feats = (rng or np.random.default_rng(0)).random((2, 3, 5)).astype(np.float32)
    return CandidateSet(feats, valid, iou, ignored, np.array([2, 1], np.int32), "oes")


def test_scores_record_matches_greedily_by_score_and_skips_invalid_rows():
    c = _set()
    # Frame 0: row 0 takes head 0 first, row 1 (same head, lower score) is a false
    # positive, row 2 (head 1, IoU 0.9) is not a candidate. Frame 1: row 0 hits head 1;
    # row 1 is ignored (its record row is dropped).
    score = np.array([[0.9, 0.7, 0.99], [0.6, 0.8, 0.1]], np.float32)
    rec = scores_record(c, score)
    assert rec.n_gt == 3
    np.testing.assert_array_equal(rec.score, score[[0, 0, 1, 1], [0, 1, 0, 2]])
    np.testing.assert_array_equal(rec.tp[0], [True, False, True, False])
    # At IoU 0.6 frame 1's 0.55 no longer counts; at 0.9 nothing does.
    thresholds = np.round(np.arange(0.5, 0.96, 0.05), 2).tolist()
    np.testing.assert_array_equal(rec.tp[thresholds.index(0.6)], [True, False, False, False])
    assert not rec.tp[thresholds.index(0.9)].any()
    # Swapping frame 0's scores gives the head to row 1.
    swapped = scores_record(c, score[:, [1, 0, 2]])
    np.testing.assert_array_equal(swapped.tp[0], [False, True, True, False])


def test_score_candidates_set_is_scores_record_of_the_svm():
    from broccoli_jax.classify import fit_svm, svm_score

    rng = np.random.default_rng(1)
    x = rng.random((40, 5)).astype(np.float32)
    model = fit_svm(x, (x[:, 0] > 0.5).astype(int), C=1.0, gamma=1.0, seed=0,
                    meta={"method": "oes"})
    c = _set(rng)
    a = score_candidates_set(c, model)
    b = scores_record(c, np.asarray(svm_score(model, c.features)))
    np.testing.assert_allclose(a.score, b.score, atol=1e-6)
    np.testing.assert_array_equal(a.tp, b.tp)
    assert a.n_gt == b.n_gt
