"""The 3D motion model: with the sensor descending, heads grow and speed up in the
image; scaling boxes and velocities by depth predicts them better than the 2D model."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.evaluate.tracking import frame_truth
from broccoli_jax.geometry import normals
from broccoli_jax.track import Measurements, Observation, TrackerConfig, run_sequence, tracker_init
from broccoli_jax.track.learn import prediction_loss

H, W, FX = 120, 120, 200.0
DESCENT = 0.03  # m/frame


def _frame(height, centres, radius=0.05):
    """A plane ``height`` m below the sensor with domes of ``radius`` m at world (x, y)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rx, ry = (u - (W - 1) / 2) / FX, (v - (H - 1) / 2) / FX
    z = np.full((H, W), height)
    label = np.zeros((H, W), np.int32)
    for k, (x0, y0) in enumerate(centres):
        d2 = (rx * height - x0) ** 2 + (ry * height - y0) ** 2
        inside = d2 < radius ** 2
        z = np.where(inside, height - 0.03 * np.sqrt(np.clip(1 - d2 / radius ** 2, 0, 1)), z)
        label[inside] = k + 1
    xyz = np.stack([rx * z, ry * z, z], -1).astype(np.float32)
    return xyz, label


@pytest.fixture(scope="module")
def descending():
    n, every = 13, 3
    xyzs, nrms, labels, boxes, valid = [], [], [], [], []
    for f in range(n):
        height = 0.9 - DESCENT * f              # the sensor comes down 1.8 cm a frame
        xyz, lab = _frame(height, [(-0.04, -0.08 + 0.012 * f), (0.06, -0.1 + 0.012 * f)])
        xyzs.append(xyz)
        nrms.append(np.asarray(normals(xyz).normals))
        labels.append(lab)
        t = frame_truth(lab)
        b = np.zeros((4, 4), np.float32)
        ok = np.zeros(4, bool)
        b[:len(t.ids)], ok[:len(t.ids)] = t.boxes, f % every == 0
        boxes.append(b)
        valid.append(ok)
    obs = Observation(xyz=jnp.asarray(np.stack(xyzs)), normals=jnp.asarray(np.stack(nrms)))
    centroid = jnp.full((n, 4, 3), 0.0).at[..., 2].set(
        jnp.asarray([0.9 - DESCENT * f - 0.02 for f in range(n)])[:, None])
    meas = Measurements(box=jnp.asarray(np.stack(boxes)), centroid=centroid,
                        valid=jnp.asarray(np.stack(valid)),
                        detected=jnp.asarray([f % every == 0 for f in range(n)]))
    truth = np.zeros((n, 4, 4), np.float32)
    tv = np.zeros((n, 4), bool)
    for f, lab in enumerate(labels):
        t = frame_truth(lab)
        truth[f, :len(t.ids)], tv[f, :len(t.ids)] = t.boxes, True
    return obs, meas, jnp.asarray(truth), jnp.asarray(tv)


def _loss(descending, motion, seed):
    obs, meas, tb, tv = descending
    cfg = TrackerConfig(capacity=4, particles=64, velocity=(2.7, 0.0), samples=8,
                        min_window_points=10, motion=motion, position_noise=1.0,
                        velocity_noise=0.3)
    tracks, fr = run_sequence(jax.random.key(seed), tracker_init(cfg), obs, meas, config=cfg)
    between = ~np.asarray(meas.detected)
    return float(prediction_loss(fr.predicted[between], fr.predicted_valid[between],
                                 tb[between], tv[between])), tracks


@pytest.mark.slow
def test_3d_model_predicts_a_descending_sensor_better(descending):
    l2 = np.mean([_loss(descending, "2d", s)[0] for s in range(3)])
    l3 = np.mean([_loss(descending, "3d", s)[0] for s in range(3)])
    assert l3 < l2 - 0.02, (l2, l3)


def test_3d_model_learns_the_depth_rate(descending):
    _, tracks = _loss(descending, "3d", 0)
    alive = np.asarray(tracks.alive)
    assert alive.sum() == 2
    rate = np.asarray(tracks.depth_rate)[alive]
    assert np.allclose(rate, -DESCENT, atol=0.3 * DESCENT), rate


def test_motion_must_be_2d_or_3d():
    with pytest.raises(ValueError, match="motion"):
        TrackerConfig(motion="4d")
