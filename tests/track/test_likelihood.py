"""The observation model: fixed-grid windows and eq. 5.10 weights."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.describe import vfh_points
from broccoli_jax.geometry import normals
from broccoli_jax.track import particle_weights, window_features
from broccoli_jax.track.likelihood import window_pixels
from tests.track.conftest import dome_scene


def test_window_pixels_cover_the_box_evenly():
    box = jnp.asarray([10.0, 20.0, 33.0, 31.0])  # 24 rows x 12 columns
    r, c, inside = (np.asarray(a) for a in window_pixels(box, (100, 100), 6))
    assert r.shape == (36,) and inside.all()
    # One sample in each 4-row (2-column) sixth of the box, at its middle.
    rows, cols = np.unique(r), np.unique(c)
    assert len(rows) == len(cols) == 6
    assert ((rows >= 10 + 4 * np.arange(6)) & (rows <= 13 + 4 * np.arange(6))).all()
    assert ((cols >= 20 + 2 * np.arange(6)) & (cols <= 21 + 2 * np.arange(6))).all()
    assert np.abs(rows - (11.5 + 4 * np.arange(6))).max() <= 0.5
    r, c, inside = (np.asarray(a) for a in window_pixels(jnp.asarray([-10.0, 90, 9, 109]),
                                                         (100, 100), 4))
    assert (r >= 0).all() and (c <= 99).all()  # clipped onto the frame ...
    assert inside.sum() == 4  # ... and only the quarter on the frame counts


def test_window_features_are_the_vfh_of_the_sampled_points():
    xyz, _, boxes = dome_scene([(50, 40)])
    nrm = np.asarray(normals(xyz).normals)
    feat, count = window_features(xyz, nrm, jnp.asarray(boxes[0]), samples=8)
    r, c, _ = (np.asarray(a) for a in window_pixels(jnp.asarray(boxes[0]), xyz.shape[:2], 8))
    sig = np.asarray(vfh_points(xyz[r, c], nrm[r, c], np.isfinite(nrm[r, c]).all(-1)))
    kept = np.concatenate([sig[0:45], sig[45:90], sig[90:135], sig[180:308]]) / 100
    np.testing.assert_allclose(np.asarray(feat), kept, atol=1e-6)
    assert int(count) == np.isfinite(nrm[r, c]).all(-1).sum()


@pytest.mark.slow
def test_weights_peak_where_the_reference_was_taken():
    xyz, _, boxes = dome_scene([(60, 48)], radius=16)
    nrm = np.asarray(normals(xyz).normals)
    ref, _ = window_features(xyz, nrm, jnp.asarray(boxes[0]), samples=12)
    shifts = np.arange(-30, 31, 6)
    cand = np.stack([boxes[0] + [d, 0, d, 0] for d in shifts])[None].astype(np.float32)
    w = np.asarray(particle_weights(xyz, nrm, jnp.asarray(cand), ref[None], samples=12,
                                    min_points=10))[0]
    assert shifts[np.argmax(w)] == 0 and np.isclose(w.max(), 1.0)  # chi^2 = 0 there
    assert w[0] < 0.8 * w.max() and w[-1] < 0.8 * w.max()
    sharp = np.asarray(particle_weights(xyz, nrm, jnp.asarray(cand), ref[None], samples=12,
                                        min_points=10, power=5.0))[0]
    np.testing.assert_allclose(sharp, w ** 5, rtol=1e-4)
    # A window off the data weighs 0.
    off = jnp.asarray([[[-60.0, -60.0, -40.0, -40.0]]])
    assert float(particle_weights(xyz, nrm, off, ref[None], samples=12, min_points=10)[0, 0]) == 0


@pytest.mark.slow
@pytest.mark.parametrize("window_batch", [1, 2, 7, 10, 11, 14])
def test_batched_weights_equal_all_at_once(window_batch):
    # 3 tracks x 5 particles: batches of whole tracks (7, 10, 11: the last one padded),
    # pieces of a track's particles (1, 2: padded), and one batch (14 < 15 windows).
    xyz, _, boxes = dome_scene([(40, 30), (80, 60), (60, 90)])
    nrm = np.asarray(normals(xyz).normals)
    rng = np.random.default_rng(0)
    cand = (boxes[:, None] + rng.normal(0, 4, (3, 5, 4))).astype(np.float32)
    ref, _ = window_features(xyz, nrm, jnp.asarray(boxes), samples=8)
    a = particle_weights(xyz, nrm, jnp.asarray(cand), ref, samples=8, min_points=5)
    b = particle_weights(xyz, nrm, jnp.asarray(cand), ref, samples=8, min_points=5,
                         window_batch=window_batch)
    assert b.shape == (3, 5) and np.all(np.asarray(a) > 0)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)


def test_windows_off_the_frame_read_nothing_there():
    # _window reads off-frame samples from an appended NaN pixel; against plain
    # indexing with the inside mask, on boxes partly and wholly off the frame.
    from broccoli_jax.track.likelihood import _window, window_centroid

    xyz, _, _ = dome_scene([(50, 40)])
    nrm = np.asarray(normals(xyz).normals)
    boxes = jnp.asarray([[30.0, 20, 70, 60], [-20, -10, 19, 29], [90, 70, 130, 110],
                         [-80, -80, -41, -41]])
    p, n, ok = (np.asarray(a) for a in _window(xyz, nrm, boxes, 8))
    r, c, inside = (np.asarray(a) for a in window_pixels(boxes, xyz.shape[:2], 8))
    want_ok = inside & np.isfinite(xyz[r, c]).all(-1) & np.isfinite(nrm[r, c]).all(-1)
    np.testing.assert_array_equal(ok, want_ok)
    np.testing.assert_array_equal(p[want_ok], xyz[r, c][want_ok])
    np.testing.assert_array_equal(n[want_ok], nrm[r, c][want_ok])
    assert np.isnan(p[~inside]).all() and ok[3].sum() == 0 and 0 < ok[1].sum() < 64
    cen = np.asarray(window_centroid(xyz, boxes, samples=8))
    pts = xyz[r, c]
    use = inside & np.isfinite(pts).all(-1)
    np.testing.assert_allclose(cen[:3], [pts[i][use[i]].mean(0) for i in range(3)], rtol=1e-5)
    assert np.isnan(cen[3]).all()
