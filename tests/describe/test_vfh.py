"""VFH against PCL 1.13's VFHSignature308 and an independent float64 reference."""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax import read_pcd
from broccoli_jax.describe import BLOCKS, chi_square, vfh, vfh_points

FRAMES = [("test30", "mosd/test/test30.pcd"),
          ("milk_cartoon_all_small_clorox", "pcl_test/milk_cartoon_all_small_clorox.pcd")]


def l1(a, b):
    return np.abs(a - b).sum() / max(b.sum(), 1e-9)


@pytest.mark.parametrize("name, frame", FRAMES)
def test_matches_pcl_given_pcl_normals_and_segments(shared_data, name, frame):
    xyz = np.asarray(read_pcd(shared_data / frame).xyz)
    shape = xyz.shape[:2]
    ref = np.fromfile(shared_data / "pcl_ref" / f"{name}.oes.u32", "<u4").reshape(shape)
    pcl_n = np.fromfile(shared_data / "pcl_ref" / f"{name}.normals.f32", "<f4").reshape(
        shape + (4,))[..., :3]
    pcl_vfh = np.fromfile(shared_data / "pcl_ref" / f"{name}.vfh.f32", "<f4").reshape(-1, 308)
    ids, counts = np.unique(ref[ref != 0xFFFFFFFF], return_counts=True)
    big = ids[counts >= 200]  # pcl_ref's rule; its rows follow PCL's cluster order
    assert len(big) == len(pcl_vfh) >= 3
    label = np.zeros(shape, np.int32)
    for i, k in enumerate(big):
        label[ref == k] = i + 1
    fixed = np.asarray(vfh(xyz, pcl_n, label, capacity=len(big)))
    regressed = np.asarray(vfh(xyz, pcl_n, label, capacity=len(big), pcl_regression=True))
    for i in range(len(big)):
        # The bar: f1 and viewpoint blocks within 2% L1 of PCL's (measured: 0.0).
        for block in ("f1", "viewpoint"):
            s = BLOCKS[block]
            assert l1(fixed[i, s], pcl_vfh[i, s]) < 0.02, (i, block)
        # With PCL >= 1.10.1's f2/f3 binning, the whole signature is PCL's.
        assert l1(regressed[i], pcl_vfh[i]) < 1e-3, i
        # The fixed f2/f3 blocks keep the mass but spread over all 45 bins.
        for block in ("f2", "f3"):
            s = BLOCKS[block]
            assert abs(fixed[i, s].sum() - pcl_vfh[i, s].sum()) < 0.5
            filled = np.nonzero(pcl_vfh[i, s])[0]
            assert filled.min() >= 15 and filled.max() <= 29  # the regression, visible
            assert np.count_nonzero(fixed[i, s]) > len(filled)
        assert not fixed[i, BLOCKS["f4"]].any()


def reference_vfh(p, n):
    """Float64 loop of PCL's VFHEstimation (PCL <= 1.10.0 binning, homogeneous viewpoint)."""
    c, nc = p.mean(0), n.mean(0)
    hist = np.zeros(308)
    inc_f, inc_v = 100.0 / (len(p) - 1), 100.0 / len(p)
    for q, m in zip(p, n, strict=True):
        dp = q - c
        f4 = np.linalg.norm(dp)
        a1, a2 = nc @ dp / f4, m @ dp / f4
        if np.arccos(abs(a1)) > np.arccos(abs(a2)):
            u, other, dp, f3 = m, nc, -dp, -a2
        else:
            u, other, f3 = nc, m, a1
        v = np.cross(dp, u)
        v /= np.linalg.norm(v)
        w = np.cross(u, v)
        f2, f1 = v @ other, np.arctan2(w @ other, u @ other)
        for off, x in ((0, (f1 + np.pi) / (2 * np.pi)), (45, (f2 + 1) / 2), (90, (f3 + 1) / 2)):
            hist[off + min(max(int(np.floor(45 * x)), 0), 44)] += inc_f
    d = np.append(-c, -1.0)
    d /= np.linalg.norm(d)
    for m in n:
        hist[180 + min(max(int(np.floor((m @ d[:3] + 1) * 0.5 * 128)), 0), 127)] += inc_v
    return hist


def test_against_float64_reference():
    rng = np.random.default_rng(0)
    h, w = 24, 32
    v, u = np.mgrid[0:h, 0:w]
    xyz = np.stack([(u - 16) * 0.004, (v - 12) * 0.004,
                    0.8 - 0.05 * np.exp(-((u - 10) ** 2 + (v - 12) ** 2) / 40.0)], -1)
    xyz = (xyz + rng.normal(0, 3e-4, xyz.shape)).astype(np.float32)
    nrm = rng.normal(0, 0.2, xyz.shape) + np.array([0, 0, -1.0])
    nrm = (nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)).astype(np.float32)
    label = np.where(u < 16, 1, 2).astype(np.int32)
    label[0, :] = 0
    nrm[5, 5] = np.nan  # a point without a normal takes no part
    ours = np.asarray(vfh(xyz, nrm, label, capacity=3))
    for k in (1, 2):
        m = (label == k) & np.isfinite(nrm).all(-1)
        ref = reference_vfh(xyz[m].astype(np.float64), nrm[m].astype(np.float64))
        assert l1(ours[k - 1], ref) < 1e-3, k
    assert not ours[2].any()  # capacity row without a segment


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_chi_square_properties(seed):
    rng = np.random.default_rng(seed)
    a = rng.random((4, 30)) * (rng.random((4, 30)) < 0.6)
    b = rng.random((4, 30)) * (rng.random((4, 30)) < 0.6)
    d = np.asarray(chi_square(a, b))
    s = a + b
    expect = np.where(s > 0, (a - b) ** 2 / np.where(s > 0, s, 1), 0).sum(-1)
    np.testing.assert_allclose(d, expect, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(d, np.asarray(chi_square(b, a)), rtol=1e-6)
    assert (d >= 0).all() and np.allclose(np.asarray(chi_square(a, a)), 0)
    assert (d <= s.sum(-1) + 1e-5).all()  # each term is at most a + b


def test_compiles_once_and_vmaps():
    rng = np.random.default_rng(1)
    xyz = rng.normal(0, 0.05, (2, 16, 16, 3)).astype(np.float32) + np.float32([0, 0, 1])
    nrm = rng.normal(size=(2, 16, 16, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    lab = rng.integers(0, 4, (2, 16, 16)).astype(np.int32)
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(x, n, la):
        return vfh(x, n, la, capacity=4)

    one = [np.asarray(run(xyz[i], nrm[i], lab[i])) for i in range(2)]
    both = np.asarray(jax.vmap(run)(xyz, nrm, lab))
    for i in range(2):
        np.testing.assert_allclose(one[i], both[i], atol=1e-4)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_vfh_points_is_the_segment_vfh_of_each_set(seed):
    """Batched equal-size sets (the tracker's windows) against the float64 loop and
    against ``vfh`` of the same points labelled as one segment."""
    rng = np.random.default_rng(seed)
    b, n = 3, 40
    xyz = (rng.normal(0, 0.03, (b, n, 3)) + [0, 0, 0.8]).astype(np.float32)
    nrm = rng.normal(0, 0.3, (b, n, 3)) + [0, 0, -1.0]
    nrm = (nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)).astype(np.float32)
    mask = rng.random((b, n)) < 0.7
    mask[2] = False
    mask[2, 0] = True  # a set of one point gives zeros, as ``vfh`` does
    nrm[0, 3] = np.nan
    ours = np.asarray(vfh_points(xyz, nrm, mask))
    assert ours.shape == (b, 308)
    for i in range(b):
        m = mask[i] & np.isfinite(nrm[i]).all(-1)
        seg = np.asarray(vfh(xyz[i][None], nrm[i][None], m[None].astype(np.int32), capacity=1))[0]
        np.testing.assert_allclose(ours[i], seg, atol=1e-3)
        if m.sum() >= 2:
            ref = reference_vfh(xyz[i][m].astype(np.float64), nrm[i][m].astype(np.float64))
            assert l1(ours[i], ref) < 1e-3, i
        else:
            assert not ours[i].any()
