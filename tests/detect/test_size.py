"""Head sizes against Qhull (scipy.spatial.ConvexHull) and a direct numpy extent."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from broccoli_jax.detect import segment_sizes


def _dome(rng, r, n):
    # Points on a bumpy spherical cap seen from above, as a head's samples.
    a = rng.uniform(0, 2 * np.pi, n)
    rho = r * np.sqrt(rng.uniform(0, 1, n))
    z = 0.7 - 0.5 * r * np.sqrt(1 - (rho / r) ** 2) + rng.normal(0, 0.002, n)
    return np.stack([rho * np.cos(a) + rng.uniform(-.2, .2), rho * np.sin(a), z], -1)


@pytest.mark.slow
@pytest.mark.parametrize("directions", [64, 256])
def test_hull_size_is_close_to_qhulls(directions):
    rng = np.random.default_rng(0)
    segs = [_dome(rng, r, n) for r, n in ((0.06, 900), (0.04, 500), (0.075, 1400))]
    pts = np.concatenate(segs)
    label = np.concatenate([np.full(len(s), i + 1) for i, s in enumerate(segs)])
    cap = 4
    centroid = np.stack([s.mean(0) for s in segs] + [np.full(3, np.nan)])
    width, diam, hull_c = (np.asarray(a) for a in segment_sizes(
        pts.reshape(1, -1, 3), label.reshape(1, -1), centroid, capacity=cap,
        directions=directions))
    for i, s in enumerate(segs):
        hull = ConvexHull(s)
        c = s[hull.vertices].mean(0)  # the hull's centroid as PCL-style code takes it
        want = 2 * np.linalg.norm(s - c, axis=1).mean()
        assert width[i] == pytest.approx(np.ptp(s[:, 0]), abs=1e-6)
        # Support directions find a subset of Qhull's vertices: the centroid moves by
        # millimetres, the diameter by a few percent (less with more directions).
        tol, dc = (0.035, 0.010) if directions == 64 else (0.015, 0.004)
        assert abs(diam[i] - want) < tol * want
        assert np.linalg.norm(hull_c[i] - c) < dc
    assert np.isnan(width[3]) and np.isnan(diam[3])


def test_exact_on_a_polytope():
    # A cube's 8 corners plus interior points: the hull's vertices are the corners,
    # and 64 directions find each of them.
    rng = np.random.default_rng(1)
    corners = np.array([[x, y, z] for x in (0, .1) for y in (0, .1) for z in (.6, .7)])
    pts = np.concatenate([corners, rng.uniform([0.01, 0.01, 0.61], [0.09, 0.09, 0.69], (200, 3))])
    width, diam, hull_c = (np.asarray(a) for a in segment_sizes(
        pts.reshape(1, -1, 3), np.ones((1, len(pts)), int), pts.mean(0, keepdims=True),
        capacity=1, directions=64))
    np.testing.assert_allclose(hull_c[0], [0.05, 0.05, 0.65], atol=1e-6)
    want = 2 * np.linalg.norm(pts - [0.05, 0.05, 0.65], axis=1).mean()
    assert diam[0] == pytest.approx(want, rel=1e-5) and width[0] == pytest.approx(0.1, rel=1e-6)


@pytest.mark.slow
def test_list_path_equals_grid_path():
    """Segments covering at most half the grid are sized from a compacted list of their
    points, the others on the whole grid: the two give the same sizes, bit for bit."""
    rng = np.random.default_rng(2)
    segs = [_dome(rng, r, n) for r, n in ((0.06, 700), (0.05, 600))]
    pts = np.concatenate(segs).astype(np.float32)
    label = np.concatenate([np.full(len(s), i + 1) for i, s in enumerate(segs)])
    centroid = np.stack([s.mean(0) for s in segs] + [np.full(3, np.nan)])
    dense = segment_sizes(pts.reshape(1, -1, 3), label.reshape(1, -1), centroid, capacity=3)
    # The same points in the same order, each followed by two grid cells outside every
    # segment (one without a return, one unlabelled): a third of the grid is labelled.
    grid = np.stack([pts, np.full_like(pts, np.nan), pts + 1.0], 1).reshape(1, -1, 3)
    lab = np.stack([label, label, np.zeros_like(label)], 1).reshape(1, -1)
    sparse = segment_sizes(grid, lab, centroid, capacity=3)
    for a, b in zip(dense, sparse, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.isfinite(np.asarray(dense[1])[:2]).all() and np.isnan(np.asarray(dense[1])[2])
