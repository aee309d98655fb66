"""Label propagation: exactly scipy's connected components, in few sweeps, compiled once."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

from broccoli_jax import read_pcd
from broccoli_jax.segment import euclidean_connectivity, label_components, segment_table
from broccoli_jax.segment.propagate import connected_to_seeds


def scipy_labels(valid, right, down, down_right=None, down_left=None):
    """Reference: components of the same grid graph (4-neighbour pairs, and the diagonal
    pairs when given), numbered in raster order (0 = invalid)."""
    h, w = valid.shape
    idx = np.arange(h * w).reshape(h, w)
    r = right[:, :-1] & valid[:, :-1] & valid[:, 1:]
    d = down[:-1] & valid[:-1] & valid[1:]
    a = [idx[:, :-1][r], idx[:-1][d]]
    b = [idx[:, 1:][r], idx[1:][d]]
    if down_right is not None:
        e = down_right[:-1, :-1] & valid[:-1, :-1] & valid[1:, 1:]
        a.append(idx[:-1, :-1][e])
        b.append(idx[1:, 1:][e])
    if down_left is not None:
        e = down_left[:-1, 1:] & valid[:-1, 1:] & valid[1:, :-1]
        a.append(idx[:-1, 1:][e])
        b.append(idx[1:, :-1][e])
    a, b = np.concatenate(a), np.concatenate(b)
    g = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(h * w, h * w))
    _, comp = connected_components(g, directed=False)
    out = np.zeros(h * w, np.int32)
    order = {}
    for p in np.flatnonzero(valid.ravel()):
        out[p] = order.setdefault(comp[p], len(order) + 1)
    return out.reshape(h, w)


@st.composite
def grids(draw):
    h, w = draw(st.sampled_from([(1, 1), (1, 13), (9, 1), (8, 11), (14, 14)]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    p = draw(st.floats(0.0, 1.0))
    return (rng.random((h, w)) < draw(st.floats(0.3, 1.0)), rng.random((h, w)) < p,
            rng.random((h, w)) < p)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(grids())
def test_same_partition_as_scipy(g):
    valid, right, down = g
    label, sweeps = label_components(valid, right, down)
    np.testing.assert_array_equal(np.asarray(label), scipy_labels(valid, right, down))
    assert int(sweeps) < 64


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(grids(), st.integers(0, 2**32 - 1), st.booleans(), st.booleans())
def test_same_partition_as_scipy_with_diagonals(g, seed, with_dr, with_dl):
    """8-connectivity (either diagonal or both, as the edges' hysteresis uses), single
    rows and columns included: the diagonal pairs' positions are rebuilt from one
    concatenated mask, so each kind must land on its own pixel pairs."""
    valid, right, down = g
    rng = np.random.default_rng(seed)
    dr = rng.random(valid.shape) < 0.5 if with_dr else None
    dl = rng.random(valid.shape) < 0.5 if with_dl else None
    label, sweeps = label_components(valid, right, down, down_right=dr, down_left=dl)
    np.testing.assert_array_equal(np.asarray(label), scipy_labels(valid, right, down, dr, dl))
    assert int(sweeps) < 64


def test_long_serpentine_converges_in_few_sweeps():
    """A snake through a 424 x 512 frame: one segment ~110k pixels long. A neighbour-min
    sweep would need ~110k sweeps; hooking + pointer jumping needs a few dozen."""
    h, w = 424, 512
    valid = np.ones((h, w), bool)
    right = np.ones((h, w), bool)
    down = np.zeros((h, w), bool)
    down[0::2, -1] = True  # row r joins row r + 1 at alternating ends
    down[1::2, 0] = True
    label, sweeps = label_components(valid, right, down)
    np.testing.assert_array_equal(np.asarray(label), scipy_labels(valid, right, down))
    assert len(np.unique(np.asarray(label))) == 1
    assert int(sweeps) <= 16, int(sweeps)  # measured: 9


def test_real_frame_euclidean_connectivity(test_data):
    """1 cm Euclidean neighbour rule on a real mOSD frame (what FEC will use)."""
    xyz = np.asarray(read_pcd(test_data / "mosd" / "test30.pcd").xyz)
    valid, right, down = (np.asarray(m) for m in euclidean_connectivity(xyz, threshold=0.01))
    assert right[:, :-1].sum() > 100_000
    label, sweeps = label_components(valid, right, down)
    np.testing.assert_array_equal(np.asarray(label), scipy_labels(valid, right, down))
    assert int(sweeps) <= 10, int(sweeps)  # measured: 5


@pytest.mark.slow
def test_compiles_once_and_vmaps():
    rng = np.random.default_rng(0)
    masks = rng.random((3, 3, 20, 30)) < 0.6  # [frame, (valid, right, down), H, W]

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(v, r, d):
        return label_components(v, r, d)[0]

    chex.clear_trace_counter()
    per_frame = [np.asarray(run(*m)) for m in masks]
    batched = np.asarray(jax.vmap(run)(*jnp.moveaxis(jnp.asarray(masks), 1, 0)))
    for t, m in enumerate(masks):
        np.testing.assert_array_equal(per_frame[t], scipy_labels(*m))
        np.testing.assert_array_equal(batched[t], per_frame[t])


@pytest.mark.slow
def test_segment_table_against_numpy():
    rng = np.random.default_rng(1)
    h, w = 30, 40
    xyz = rng.normal(0, 1, (h, w, 3)).astype(np.float32) + np.float32(5.0)
    valid = rng.random((h, w)) < 0.8
    label, _ = label_components(valid, rng.random((h, w)) < 0.7, rng.random((h, w)) < 0.7)
    label = np.asarray(label)
    sizes = np.bincount(label.ravel())[1:]
    keep = np.flatnonzero((sizes >= 3) & (sizes <= 200)) + 1  # old ids that pass
    table = segment_table(label, xyz, capacity=len(keep) + 5, min_size=3, max_size=200)
    assert int(table.valid.sum()) == len(keep) and int(table.dropped) == 0
    for row, old in enumerate(keep):
        m = label == old
        assert int(table.size[row]) == m.sum()
        np.testing.assert_allclose(np.asarray(table.centroid[row]),
                                   xyz[m].astype(np.float64).mean(0), atol=1e-5)
        np.testing.assert_allclose(np.asarray(table.bbox[row]), [xyz[m].min(0), xyz[m].max(0)])
        rr, cc = np.nonzero(m)
        np.testing.assert_array_equal(np.asarray(table.bbox_px[row]),
                                      [rr.min(), cc.min(), rr.max(), cc.max()])
        np.testing.assert_array_equal(np.asarray(table.label) == row + 1, m)
    assert (np.asarray(table.label)[~np.isin(label, keep)] == 0).all()
    assert np.isnan(np.asarray(table.centroid[len(keep):])).all()
    small = segment_table(label, xyz, capacity=2, min_size=3, max_size=200)
    assert int(small.valid.sum()) == 2 and int(small.dropped) == len(keep) - 2
    assert set(np.unique(np.asarray(small.label))) <= {0, 1, 2}


@pytest.mark.slow
def test_centroid_precision_far_from_origin():
    """float32 segment sums of 200k points far from the origin keep sub-millimetre means."""
    h, w = 424, 512
    rng = np.random.default_rng(2)
    xyz = (np.float64(100.0) + rng.normal(0, 0.05, (h, w, 3))).astype(np.float32)
    label = np.ones((h, w), np.int32)
    table = segment_table(label, xyz, capacity=1)
    np.testing.assert_allclose(np.asarray(table.centroid[0]),
                               xyz.astype(np.float64).reshape(-1, 3).mean(0), atol=2e-4)


@pytest.mark.parametrize("name, frame", [
    ("test30", "mosd/test/test30.pcd"),
    ("milk_cartoon_all_small_clorox", "pcl_test/milk_cartoon_all_small_clorox.pcd"),
])
def test_fec_matches_pcl(shared_data, name, frame):
    """PCL's OrganizedConnectedComponentSegmentation + EuclideanClusterComparator (0.01 m):
    every PCL segment of >= 200 points is exactly one of ours, and the same points are
    labelled at all."""
    xyz = np.asarray(read_pcd(shared_data / frame).xyz)
    label = np.asarray(label_components(*euclidean_connectivity(xyz, threshold=0.01))[0])
    ref = np.fromfile(shared_data / "pcl_ref" / f"{name}.fec.u32", "<u4").reshape(label.shape)
    np.testing.assert_array_equal(label > 0, ref != 0xFFFFFFFF)
    ids, counts = np.unique(ref[ref != 0xFFFFFFFF], return_counts=True)
    big = ids[counts >= 200]
    assert len(big) >= 3
    for k in big:
        mask = ref == k
        ours = np.unique(label[mask])
        assert len(ours) == 1 and (label == ours[0]).sum() == mask.sum(), k


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["noise", "blobs"])
def test_both_paths_match_scipy(kind):
    """Noise-like masks (more runs than the compact lists hold: the pixel-level path) and
    blob-like ones (few runs: the run-level path) give scipy's partition."""
    from scipy import ndimage

    rng = np.random.default_rng(3)
    h, w = 96, 128
    if kind == "noise":
        density = 0.5
        valid = rng.random((h, w)) < 0.9
        right, down = rng.random((h, w)) < density, rng.random((h, w)) < density
    else:
        density = 0.02
        valid = ndimage.gaussian_filter(rng.normal(size=(h, w)), 6) > 0
        right = np.ones((h, w), bool)
        right[:, rng.choice(w, 6)] = False  # cut lines
        down = np.ones((h, w), bool)
        down[rng.choice(h, 5)] = False
        runs = (valid & ~np.pad(right[:, :-1] & valid[:, :-1] & valid[:, 1:], ((0, 0), (1, 0)))).sum()
        assert runs < h * w // 4
    label, _ = label_components(valid, right, down)
    np.testing.assert_array_equal(np.asarray(label), scipy_labels(valid, right, down))
    # 8-connectivity too, against scipy on the graph with the diagonal pairs.
    dr, dl = rng.random((h, w)) < density, rng.random((h, w)) < density
    label8, _ = label_components(valid, right, down, down_right=dr, down_left=dl)
    idx = np.arange(h * w).reshape(h, w)
    r = right[:, :-1] & valid[:, :-1] & valid[:, 1:]
    d = down[:-1] & valid[:-1] & valid[1:]
    e1 = dr[:-1, :-1] & valid[:-1, :-1] & valid[1:, 1:]
    e2 = dl[:-1, 1:] & valid[:-1, 1:] & valid[1:, :-1]
    a = np.concatenate([idx[:, :-1][r], idx[:-1][d], idx[:-1, :-1][e1], idx[:-1, 1:][e2]])
    b = np.concatenate([idx[:, 1:][r], idx[1:][d], idx[1:, 1:][e1], idx[1:, :-1][e2]])
    _, comp = connected_components(sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(h * w,) * 2),
                                   directed=False)
    ours = np.asarray(label8).ravel()
    v = valid.ravel()
    # Same partition: a bijection between our labels and scipy's components on valid pixels.
    pairs = set(zip(ours[v].tolist(), comp[v].tolist(), strict=True))
    assert len(pairs) == len(set(ours[v].tolist())) == len(set(comp[v].tolist()))


def test_segment_table_compiles_once_and_vmaps():
    rng = np.random.default_rng(5)
    xyz = rng.normal(0, 1, (2, 20, 24, 3)).astype(np.float32)
    labels = rng.integers(0, 5, (2, 20, 24)).astype(np.int32)
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(la, x):
        t = segment_table(la, x, capacity=6, min_size=2)
        return t.size, t.centroid

    one = [run(labels[i], xyz[i]) for i in range(2)]
    both = jax.vmap(run)(labels, xyz)
    for i in range(2):
        np.testing.assert_array_equal(np.asarray(one[i][0]), np.asarray(both[0][i]))
        np.testing.assert_allclose(np.asarray(one[i][1]), np.asarray(both[1][i]), atol=1e-6)


def _scipy_connected_to_seeds(valid, seeds):
    from scipy import ndimage

    comp, _ = ndimage.label(valid, structure=np.ones((3, 3), bool))
    hit = np.unique(comp[seeds & valid])
    return valid & np.isin(comp, hit[hit > 0])


@settings(max_examples=120, deadline=None)
@given(st.sampled_from([(1, 1), (1, 17), (13, 1), (16, 16), (24, 40), (48, 64)]),
       st.one_of(st.floats(0.0, 0.07), st.floats(0.0, 0.9)), st.floats(0.0, 0.3),
       st.integers(0, 2**32 - 1))
@pytest.mark.slow
def test_connected_to_seeds_is_scipys_hysteresis(shape, density, seed_rate, seed):
    """Densities under and over 1/16 of the grid (the list path and the grid path), with
    pixels on the last row and column, whose forward neighbours are off the grid."""
    rng = np.random.default_rng(seed)
    valid = rng.random(shape) < density
    seeds = rng.random(shape) < seed_rate
    got = np.asarray(connected_to_seeds(valid, seeds))
    np.testing.assert_array_equal(got, _scipy_connected_to_seeds(valid, seeds))


@pytest.mark.slow
def test_connected_to_seeds_on_long_thin_curves():
    """Edge-like input, sparse enough for the list path: 1-pixel curves across a 424 x 512
    grid (diagonal steps, gaps), every other one seeded at its end, and a serpentine
    seeded at one end. Then straight lines 500 pixels long: on the list, chains that
    two sweeps cannot join, so with max_sweeps=2 the grid path answers (one run per
    line there, joined in one sweep), the same."""
    h, w = 424, 512
    valid = np.zeros((h, w), bool)
    seeds = np.zeros((h, w), bool)
    t = np.arange(0, 3000)
    for k in range(6):
        rows = (40 + 60 * k + 25 * np.sin(t / (40.0 + 7 * k))).astype(int)
        cols = (t * (w - 1) / t[-1]).astype(int)
        valid[rows, cols] = True
        seeds[rows[-1], cols[-1]] = k % 2 == 0
    valid[400:420:2, 5:500] = True  # rows joined at alternating ends, through odd rows
    valid[401:419:4, 500] = valid[403:419:4, 5] = True
    valid[400:420:4, 500] = valid[402:420:4, 5] = True
    seeds[400, 5] = True
    assert valid.sum() <= h * w // 16
    want = _scipy_connected_to_seeds(valid, seeds)
    assert want[400:420].sum() == valid[400:420].sum() and (valid & ~want).sum() > 1000
    np.testing.assert_array_equal(np.asarray(connected_to_seeds(valid, seeds)), want)

    lines = np.zeros((h, w), bool)
    lines[100:200:10, 5:505] = True
    marks = np.zeros((h, w), bool)
    marks[100:200:20, 300] = True
    want = _scipy_connected_to_seeds(lines, marks)
    assert want.sum() == 5 * 500
    np.testing.assert_array_equal(np.asarray(connected_to_seeds(lines, marks, max_sweeps=2)),
                                  want)
