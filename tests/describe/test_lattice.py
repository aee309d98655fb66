"""The segment lattice against a per-pixel numpy reference, and what it keeps when the
segments come from a decimated grid."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.describe.lattice import (
    BUMP_SCALE,
    LATTICE_CHANNELS,
    XYZ_SCALE,
    segment_lattice,
)
from broccoli_jax.segment.table import segment_table


def _reference(xyz, label, box, centroid, k, side, d, step):
    h, w = xyz.shape[:2]
    out = np.zeros((k, side * side, LATTICE_CHANNELS))
    at = lambda r, c: xyz[min(max(r, 0), h - 1), min(max(c, 0), w - 1)].astype(np.float64)  # noqa: E731
    for s in range(k):
        r0, c0, r1, c1 = box[s]
        if r0 < 0:
            continue
        r0, c0, r1, c1 = r0 * d, c0 * d, r1 * d + d - 1, c1 * d + d - 1
        for i in range(side):
            for j in range(side):
                r = min(r0 + int(np.floor((i + 0.5) / side * (r1 - r0 + 1))), h - 1)
                c = min(c0 + int(np.floor((j + 0.5) / side * (c1 - c0 + 1))), w - 1)
                p = at(r, c)
                nb = [at(r, c + step), at(r, c - step), at(r + step, c), at(r - step, c)]
                n = np.cross(nb[0] - nb[1], nb[2] - nb[3])
                n = n / max(np.linalg.norm(n), 1e-12)
                if n @ p > 0:
                    n = -n
                bump = (p - sum(nb) / 4) @ n / BUMP_SCALE
                row = [*((p - centroid[s]) / XYZ_SCALE), *n, bump, 1.0]
                if label[r // d, c // d] == s + 1 and np.isfinite(row).all():
                    out[s, i * side + j] = row
    return out


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_seg=st.integers(1, 5), side=st.sampled_from([3, 8]),
       d=st.sampled_from([1, 2]), step=st.sampled_from([1, 3]))
def test_matches_a_pixel_by_pixel_reference(seed, n_seg, side, d, step):
    rng = np.random.default_rng(seed)
    h, w, k = 20, 28, 6
    xyz = (rng.normal(size=(h, w, 3)) * 0.05 + [0, 0, 0.8]).astype(np.float32)
    xyz[rng.random((h, w)) < 0.05] = np.nan  # no return: samples reading it are left out
    label = rng.integers(0, n_seg + 1, (h // d, w // d)).astype(np.int32)
    seg = segment_table(label, xyz[::d, ::d][: h // d, : w // d], capacity=k, min_size=1)
    got = np.asarray(segment_lattice(xyz, seg.label, seg.bbox_px, seg.centroid, capacity=k,
                                     side=side, decimate=d, step=step))
    want = _reference(xyz, np.asarray(seg.label), np.asarray(seg.bbox_px),
                      np.asarray(seg.centroid), k, side, d, step)
    assert got.shape == (k, side * side, LATTICE_CHANNELS)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_a_dome_reads_alike_from_the_full_and_the_decimated_grid():
    # A dome 8 cm across at 0.8 m on a 96 x 96 grid, its segment found on the full grid
    # and on every 2nd pixel: both read the same full-grid pixels but at the rim.
    n = 96
    v, u = np.mgrid[0:n, 0:n] / (n - 1) * 2 - 1
    inside = u**2 + v**2 < 0.8
    xyz = np.stack([0.05 * u, 0.05 * v, 0.8 - 0.02 * (1 - u**2 - v**2)], -1).astype(np.float32)
    xyz[~inside] = np.nan
    lattices = []
    for d in (1, 2):
        sub = xyz[::d, ::d]
        label = np.isfinite(sub).all(-1).astype(np.int32)
        seg = segment_table(label, sub, capacity=1, min_size=1)
        lattices.append(np.asarray(segment_lattice(xyz, seg.label, seg.bbox_px, seg.centroid,
                                                   capacity=1, decimate=d)))
    full, half = lattices
    both = (full[..., 7] > 0) & (half[..., 7] > 0)
    assert both.mean() > 0.7 and (full[..., 7] != half[..., 7]).mean() < 0.05
    assert np.abs(full[..., :7] - half[..., :7])[both].max() < 0.05
    # The normals of a dome seen from above point back at the sensor (-z) and tilt
    # outwards with the offsets.
    n = full[0][both[0], 3:6]
    off = full[0][both[0], :2]
    assert (n[:, 2] < -0.8).all() and np.corrcoef(off[:, 0], -n[:, 0])[0, 1] < -0.9
