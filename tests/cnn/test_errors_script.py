"""experiments.cnn_errors: the error breakdown on a hand-built case, and its command line."""

from __future__ import annotations

import numpy as np
import pytest

from experiments import cnn_errors


def _scene():
    prob = np.zeros((60, 80), np.float32)
    gt = np.zeros((60, 80), np.int32)
    gt[0:20, 0:20] = 1
    prob[0:20, 0:20] = 0.9  # head 1, found whole
    gt[30:50, 0:30] = 2
    prob[30:50, 0:30] = 0.9
    prob[30:50, 10] = 0.0  # head 2 cut by a 1-pixel leaf: 200 + 380 points
    prob[0:20, 40:60] = 0.9  # no head there
    gt[30:50, 50:70] = 3
    prob[30:50, 50:70] = 0.2  # head 3, missed
    return prob, gt


@pytest.mark.slow
def test_breakdown_counts_fragments_spurious_and_missed_heads():
    brk = cnn_errors.breakdown
    prob, gt = _scene()
    c = brk([prob], [gt], radius=0)
    assert {k: c[k] for k in ("heads", "detections", "tp", "fragments", "oversize",
                              "spurious", "partly_found", "not_found")} == dict(
        heads=3, detections=4, tp=2, fragments=1, oversize=0, spurious=1, partly_found=0,
        not_found=1)
    np.testing.assert_allclose([c["precision"], c["recall"]], [2 / 4, 2 / 3])
    # Heads 1 (400 points) and 2 (600) are found, head 3 (400) is not.
    assert (c["found_median_points"], c["partly_found_median_points"],
            c["not_found_median_points"]) == (500, 0, 400)
    # Closing by one pixel joins the two parts of head 2 (its points stay the mask's).
    c = brk([prob], [gt], radius=1)
    assert (c["detections"], c["tp"], c["fragments"], c["spurious"]) == (3, 2, 0, 1)
    # Heads under min_gt_points are not counted (a detection on one is ignored, as in
    # ``evaluate``); detections under min_points are dropped.
    c = brk([prob], [gt], radius=0, min_points=250, min_gt_points=450)
    assert (c["heads"], c["detections"], c["tp"], c["ignored"]) == (1, 2, 1, 1)
    # A component spilling far past a small head is oversize, not a fragment.
    spill = prob.copy()
    spill[30:50, 50:70] = 0.9  # head 3 now above threshold ...
    spill[50:60, 31:80] = 0.9  # ... and joined to 490 pixels of no head: IoU 400 / 890
    c = brk([spill], [gt], radius=0)
    assert (c["oversize"], c["not_found"]) == (1, 0) and c["partly_found"] == 1


@pytest.fixture(scope="module")
def model_and_frames(tmp_path_factory):
    """A tiny random-weight CNN model file and two labelled PCD crops."""
    import json

    import jax
    import jax.numpy as jnp

    from broccoli_jax.cnn.infer import CNNModel, save_cnn
    from broccoli_jax.cnn.model import SegNet
    from broccoli_jax.io import write_pcd

    from .conftest import TINY, crops

    tmp = tmp_path_factory.mktemp("errors")
    params = SegNet(TINY.cnn).init(jax.random.key(0), jnp.zeros((1, 16, 16, 6)))
    model = save_cnn(tmp / "m.npz", CNNModel(params=params, info=json.dumps(
        {"detector_config": TINY.to_dict(), "method": "cnn"})))
    return model, [write_pcd(tmp / f"f{i}.pcd", c) for i, c in enumerate(crops(2))]


@pytest.mark.slow
def test_command_line_on_a_model_and_frames(model_and_frames, capsys):
    model, frames = model_and_frames
    main = cnn_errors.main
    assert main([str(model), *map(str, frames), "--close", "0", "3"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("2 frames") and len(lines) == 6
    rows = [r for r in lines[2:] if r.split()[0].isdigit()]
    assert [int(r.split()[0]) for r in rows] == [0, 3]
    assert sum("median points" in r for r in lines) == 2


def test_thresholds_are_scored_in_turn(model_and_frames, capsys):
    """--threshold scores each threshold; above every probability nothing is detected."""
    model, frames = model_and_frames
    main = cnn_errors.main
    assert main([str(model), *map(str, frames), "--oracle", "--threshold", "0.5", "1.01"]) == 0
    rows = [r.split() for r in capsys.readouterr().out.strip().splitlines()[2:]
            if r.split()[0].isdigit()]
    assert [float(r[1]) for r in rows] == [0.5, 1.01]
    assert int(rows[0][4]) >= 1 and (int(rows[1][3]), int(rows[1][4])) == (0, 0)


def test_oracle_scores_the_ground_truth_mask(model_and_frames, capsys):
    """--oracle feeds the frames' own head points through the instance step: every head
    whose largest 4-connected piece holds most of it is found, whatever the (random)
    network says."""
    from scipy import ndimage

    from broccoli_jax.io import read_pcd

    model, frames = model_and_frames
    main = cnn_errors.main
    assert main([str(model), *map(str, frames), "--oracle"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert "ground-truth mask" in out[0]
    row = out[2].split()
    heads, dets, tp = int(row[2]), int(row[3]), int(row[4])
    # Independent count: heads of >= 200 points whose largest piece holds more than
    # half of their points (IoU > 0.5 with that piece alone).
    expect = 0
    for f in frames:
        c = read_pcd(f)
        lab = np.where(np.asarray(c.valid), np.asarray(c.label), 0)
        for g in np.unique(lab[lab > 0]):
            m = lab == g
            if m.sum() >= 200:
                comp, _ = ndimage.label(m)
                expect += int(np.bincount(comp.ravel())[1:].max() > 0.5 * m.sum())
    assert heads >= 1 and expect >= 1 and tp == expect and dets >= tp
