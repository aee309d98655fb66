"""The segment shape block against numpy's covariance and eigenvalues, per segment."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.describe import SHAPE_FEATURES, segment_shape
from broccoli_jax.segment.table import segment_table


def _reference(xyz, label, k):
    out = np.zeros((k, SHAPE_FEATURES))
    for s in range(1, k + 1):
        pts = xyz[label == s].astype(np.float64)
        if len(pts) == 0:
            continue
        lam = np.linalg.eigvalsh(np.cov(pts.T, bias=True))[::-1]
        sd = np.sqrt(np.clip(lam, 0, None))
        out[s - 1] = [np.log(len(pts)) / 10, *(sd / 0.1), sd[1] / sd[0], sd[2] / sd[0]]
    return out


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_seg=st.integers(1, 5))
def test_matches_numpy_per_segment(seed, n_seg):
    rng = np.random.default_rng(seed)
    h, w, k = 24, 32, 6
    label = rng.integers(0, n_seg + 1, (h, w)).astype(np.int32)
    # Anisotropic blobs far from the origin, as a head 0.8 m from the sensor is: the
    # spreads are millimetres to centimetres on coordinates near 1.
    scale = rng.uniform(0.002, 0.06, (n_seg + 1, 3))
    offset = rng.uniform(-0.3, 0.3, (n_seg + 1, 3)) + [0, 0, 0.8]
    xyz = (offset[label] + scale[label] * rng.normal(size=(h, w, 3))).astype(np.float32)
    seg = segment_table(label, xyz, capacity=k, min_size=1)
    got = np.asarray(segment_shape(xyz, seg.label, seg.centroid, capacity=k))
    want = _reference(xyz, np.asarray(seg.label), k)
    np.testing.assert_allclose(got, want, rtol=2e-3, atol=2e-4)
    assert np.all(got[~np.asarray(seg.valid)] == 0)


def test_a_line_is_elongated_and_a_plane_is_flat():
    h, w = 10, 10
    r, c = np.mgrid[0:h, 0:w].astype(np.float32)
    line = np.stack([0.01 * (r * w + c), 0 * r, 0 * r + 1.0], -1)
    plane = np.stack([0.01 * c, 0.01 * r, 0 * r + 1.0], -1)
    label = np.ones((h, w), np.int32)
    for xyz, s2, s3 in ((line, 0.0, 0.0), (plane, 1.0, 0.0)):
        seg = segment_table(label, xyz, capacity=2)
        f = np.asarray(segment_shape(xyz, seg.label, seg.centroid, capacity=2))[0]
        assert f[0] == pytest.approx(np.log(h * w) / 10, rel=1e-6)
        assert f[4] == pytest.approx(s2, abs=1e-3) and f[5] == pytest.approx(s3, abs=1e-3)
