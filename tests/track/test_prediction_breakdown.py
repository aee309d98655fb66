"""scripts/prediction_breakdown.py's counts on a hand-built three-frame sequence."""

import sys
import types
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))

import prediction_breakdown  # noqa: E402

from broccoli_jax.evaluate.tracking import FrameTruth  # noqa: E402


def _truth(*boxes):
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    return FrameTruth(ids=np.arange(len(b)), boxes=b, counted=np.ones(len(b), bool))


def test_confirmed_and_predicted_boxes_are_told_apart():
    # Two tracks moving 10 rows a frame. Track 0 sits on head 0, is detected in frame
    # 0, missed (predicted) in frames 1 and 2; track 1 is a false detection in frame 0,
    # predicted off every head in frame 1 and gone in frame 2.
    head = np.array([0, 0, 19, 19], np.float32)
    step = np.array([10, 0, 10, 0], np.float32)
    truths = [_truth(head + f * step) for f in range(3)]
    far = np.array([100, 100, 119, 119], np.float32)
    box = np.stack([np.stack([head + f * step, far + f * step]) for f in range(3)])
    box[2, 0] += [8, 0, 8, 0]  # the particles drift off the head in frame 2
    frames = types.SimpleNamespace(
        box=box, id=np.array([[0, 1]] * 3), alive=np.array([[1, 1], [1, 1], [1, 0]], bool),
        confirmed=np.array([[1, 1], [0, 0], [0, 0]], bool),
        reported=np.array([[1, 1], [1, 1], [1, 0]], bool))
    b = prediction_breakdown.breakdown(frames, truths, np.array([10.0, 0.0]))
    assert (b["confirmed_tp"], b["confirmed_fp"]) == (1, 1)
    assert (b["predicted_tp"], b["predicted_fp"]) == (1, 2)  # frame 2's box: IoU 0.43
    # Predictions after a true-positive detection: track 0's two (track 1's was false).
    assert b["after_tp"] == 2
    # The last confirmed box moved at 10 rows a frame stays on the head both frames.
    assert b["moved_tp"] == 2
    # Rule (2, 2, 99) reports nothing here (no track was confirmed twice): F1 0.
    assert b["rule 2 2 99"] == 0.0
    # Rule (1, 2, 99), the tracker's, reports a prediction after 2 confirmations: here
    # only the confirmed boxes, 1 TP of 2 boxes against 3 heads.
    assert b["rule 1 2 99"] == pytest.approx(2 * 0.5 * (1 / 3) / (0.5 + 1 / 3))
