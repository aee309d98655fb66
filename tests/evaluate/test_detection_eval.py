"""Batched evaluation: equal to frame-by-frame matching, and to itself on two devices."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from broccoli_jax.classify import save_model
from broccoli_jax.detect import detect, detector_config_for, train_detector
from broccoli_jax.evaluate.detection import evaluate_frames
from broccoli_jax.evaluate.metrics import precision_recall_f1, summary
from broccoli_jax.synth import iter_sequence


@pytest.fixture(scope="module")
def setup():
    frames = list(iter_sequence(jax.random.key(3), "uk2", frames=9))
    config = detector_config_for("uk2")
    model = train_detector(frames[:5], config=config)
    return frames[5:], config, model


@pytest.mark.slow
def test_batches_agree_with_a_direct_count(setup):
    frames, config, model = setup
    rec = evaluate_frames(frames, model, config=config, batch=3)  # 4 frames: 3 + 1 padded
    assert rec.tp.shape == (10, len(rec.score))
    # Direct count at IoU 0.5 with numpy: greedy by score over each frame.
    n_tp = n_det = n_gt = 0
    for cloud in frames:
        det = jax.device_get(detect(cloud, model, config))
        gt = np.asarray(cloud.label)
        heads = [g for g in np.unique(gt[gt > 0])]
        n_gt += len(heads)
        free = set(heads)
        for k in np.argsort(-np.nan_to_num(det.score, nan=-1)):
            if not det.valid[k]:
                continue
            p = det.segments == k + 1
            best, arg = 0.0, None
            for g in free:
                iou = (p & (gt == g)).sum() / (p | (gt == g)).sum()
                if iou > best:
                    best, arg = iou, g
            if det.score[k] >= 0.5:
                n_det += 1
            if best >= 0.5:
                free.discard(arg)
                n_tp += det.score[k] >= 0.5
    p, r, _ = precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
    assert rec.n_gt == n_gt
    assert p == pytest.approx(n_tp / max(n_det, 1)) and r == pytest.approx(n_tp / n_gt)


@pytest.mark.slow
def test_frames_in_turn_and_vmapped_agree(setup):
    """``parallel=1`` (a CPU's default: frames in turn in one compiled loop) and
    ``parallel=4`` (all four under vmap, an accelerator's) give the same record."""
    frames, config, model = setup
    a = evaluate_frames(frames, model, config=config, batch=4, parallel=1)
    b = evaluate_frames(frames, model, config=config, batch=4, parallel=4)
    assert a.n_gt == b.n_gt and a.score.shape == b.score.shape
    np.testing.assert_array_equal(a.tp, b.tp)
    # Rounding differs between the two programs: measured up to 1e-4 on the scores.
    # Before the normals' fixed-point coordinates were rounded once, frames in turn
    # scored up to 0.25 away from the same frames alone.
    np.testing.assert_allclose(a.score, b.score, atol=2e-3)
    np.testing.assert_array_equal(a.semantic, b.semantic)


_CHILD = """
import json, sys, jax
from broccoli_jax.classify import load_model
from broccoli_jax.detect import detector_config_for
from broccoli_jax.evaluate.detection import evaluate_frames
from broccoli_jax.evaluate.metrics import summary
from broccoli_jax.synth import iter_sequence
assert len(jax.devices()) == 2, jax.devices()
frames = list(iter_sequence(jax.random.key(3), "uk2", frames=9))[5:]
rec = evaluate_frames(frames, load_model(sys.argv[1]), config=detector_config_for("uk2"), batch=3)
print(json.dumps(summary(rec)))
"""


@pytest.mark.slow
def test_two_host_devices_give_the_same_numbers(setup, tmp_path):
    frames, config, model = setup
    want = summary(evaluate_frames(frames, model, config=config, batch=3))
    path = save_model(tmp_path / "m.npz", model)
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(),
               JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("precision", "recall", "f1", "ap50", "map", "miou", "n_gt", "n_candidates"):
        assert got[key] == pytest.approx(want[key], abs=1e-6), key
