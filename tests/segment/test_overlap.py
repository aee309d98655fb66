"""Instance maps and point-set IoU against a direct numpy count."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from broccoli_jax.segment.overlap import MOSD, InstanceScheme, instance_map, iou_matrix


@pytest.mark.slow
def test_mosd_scheme_merges_object_parts():
    lab = np.array([[0, 1, 5, 21], [3, 29, 31, 31], [0, 0, 47, 7]])
    gt, ids, dropped = instance_map(lab, scheme=MOSD, capacity=4)
    np.testing.assert_array_equal(np.asarray(gt), [[0, 0, 0, 1], [0, 1, 2, 2], [0, 0, 3, 0]])
    assert list(np.asarray(ids)) == [2, 3, 4, -1] and int(dropped) == 0


def test_capacity_drops_and_counts_the_largest_ids():
    lab = np.arange(12).reshape(3, 4)
    gt, ids, dropped = instance_map(lab, scheme=InstanceScheme(), capacity=5)
    assert list(np.asarray(ids)) == [1, 2, 3, 4, 5] and int(dropped) == 6
    assert np.asarray(gt).max() == 5 and (np.asarray(gt)[lab > 5] == 0).all()


@given(arrays(np.int32, (6, 7), elements=st.integers(0, 5)),
       arrays(np.int32, (6, 7), elements=st.integers(0, 4)))
def test_iou_matches_a_direct_count(pred, gt):
    iou = np.asarray(iou_matrix(pred, gt, pred_capacity=5, gt_capacity=4))
    for k in range(1, 6):
        for g in range(1, 5):
            p, q = pred == k, gt == g
            union = (p | q).sum()
            want = (p & q).sum() / union if union else 0.0
            assert abs(iou[k - 1, g - 1] - want) < 1e-6
