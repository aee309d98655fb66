"""Integral-image normals: against PCL on real frames, a float64 reference, and geometry."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax import read_pcd
from broccoli_jax.geometry.surface import depth_change_distance, normals, smallest_eigenpair

FRAMES = [("test30", "mosd/test/test30.pcd"),
          ("milk_cartoon_all_small_clorox", "pcl_test/milk_cartoon_all_small_clorox.pcd")]


def angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


@pytest.fixture(scope="module")
def test30(test_data):
    return np.asarray(read_pcd(test_data / "mosd" / "test30.pcd").xyz)


@pytest.mark.parametrize("name, frame", FRAMES)
@pytest.mark.parametrize("method, suffix", [("covariance", "normals"),
                                            ("average_3d_gradient", "normals_grad")])
def test_matches_pcl(shared_data, name, frame, method, suffix):
    xyz = np.asarray(read_pcd(shared_data / frame).xyz)
    ref = np.fromfile(shared_data / "pcl_ref" / f"{name}.{suffix}.f32", "<f4").reshape(
        xyz.shape[:2] + (4,))
    surf = normals(xyz, method=method)
    ours, theirs = np.asarray(surf.normals), ref[..., :3]
    a, b = np.isfinite(ours).all(-1), np.isfinite(theirs).all(-1)
    assert (a == b).mean() > 0.999  # same pixels get a normal (border, NaN, depth edges)
    both = a & b
    ang = angles_deg(ours[both], theirs[both])
    assert np.median(ang) < 1.0 and np.percentile(ang, 95) < 5.0, (
        np.median(ang), np.percentile(ang, 95))
    if method == "covariance":
        c, rc = np.asarray(surf.curvature), ref[..., 3]
        m = both & (rc > 0)
        rel = np.abs(c[m] - rc[m]) / rc[m]
        assert np.median(rel) < 0.05, np.median(rel)
    else:
        assert np.isnan(np.asarray(surf.curvature)).all()  # as PCL: no curvature here


def chamfer_reference(z, factor=0.02):
    """PCL's depth-change map and sequential two-pass chamfer transform, in float64 loops."""
    h, w = z.shape
    change = np.zeros((h, w), bool)
    with np.errstate(invalid="ignore"):
        t = factor * (np.abs(z) + 1) * 2
        r = ~(np.abs(z[:-1, :-1] - z[:-1, 1:]) <= t[:-1, :-1])
        d = ~(np.abs(z[:-1, :-1] - z[1:, :-1]) <= t[:-1, :-1])
    change[:-1, :-1] |= r | d
    change[:-1, 1:] |= r
    change[1:, :-1] |= d
    dist = np.where(change, 0.0, float(w + h))
    for i in range(1, h):
        prev, cur = dist[i - 1], dist[i]
        up = np.minimum(np.minimum(prev[:-2] + 1.4, prev[1:-1] + 1.0), prev[2:] + 1.4)
        cur[1:-1] = np.minimum(cur[1:-1], up)
        for j in range(1, w):
            if cur[j - 1] + 1.0 < cur[j]:
                cur[j] = cur[j - 1] + 1.0
    for i in range(h - 2, -1, -1):
        nxt, cur = dist[i + 1], dist[i]
        low = np.minimum(np.minimum(nxt[:-2] + 1.4, nxt[1:-1] + 1.0), nxt[2:] + 1.4)
        cur[1:-1] = np.minimum(cur[1:-1], low)
        for j in range(w - 2, -1, -1):
            if cur[j + 1] + 1.0 < cur[j]:
                cur[j] = cur[j + 1] + 1.0
    return dist


def test_against_float64_reference(test30):
    """Windows from the reference chamfer map, covariance and eigh in float64."""
    xyz = test30
    z = xyz[..., 2].astype(np.float64)
    ref_dist = chamfer_reference(z)
    ours_dist = np.asarray(depth_change_distance(jnp.asarray(z, jnp.float32)))
    k_ref = np.minimum(ref_dist, 10.0).astype(int)
    k_ours = np.minimum(ours_dist, 10.0).astype(int)
    inner = np.zeros(z.shape, bool)
    inner[10:-10, 10:-10] = True
    assert (k_ref[inner] == k_ours[inner]).mean() > 0.999

    surf = normals(xyz)
    n_ours, c_ours = np.asarray(surf.normals), np.asarray(surf.curvature)
    rng = np.random.default_rng(0)
    cand = np.argwhere(inner & np.isfinite(z) & (k_ref > 2) & (k_ref == k_ours))
    picks = cand[rng.choice(len(cand), 3000, replace=False)]
    ang, rel = [], []
    p64 = xyz.astype(np.float64)
    for v, u in picks:
        k = k_ref[v, u]
        win = p64[v - k // 2: v - k // 2 + k, u - k // 2: u - k // 2 + k].reshape(-1, 3)
        win = win[np.isfinite(win).all(-1)]
        cov = (win - win.mean(0)).T @ (win - win.mean(0))
        vals, vecs = np.linalg.eigh(cov)
        n = vecs[:, 0] * (-1 if vecs[:, 0] @ p64[v, u] > 0 else 1)
        ang.append(angles_deg(n_ours[v, u], n))
        if vals[0] > 0:
            rel.append(abs(c_ours[v, u] - vals[0] / vals.sum()) / (vals[0] / vals.sum()))
    # Measured: median 0.07 deg, p99 0.6 deg (fixed-point sums at 0.12 mm); PCL's own
    # output is as far from this float64 reference as ours.
    assert np.median(ang) < 0.15 and np.percentile(ang, 99) < 1.5, (np.median(ang),
                                                                     np.percentile(ang, 99))
    assert np.median(rel) < 0.03, np.median(rel)


@pytest.mark.slow
def test_tilted_plane():
    """A plane seen by a pinhole camera: the analytic normal everywhere, no curvature."""
    h, w, f = 120, 160, 200.0
    n_true = np.array([0.3, -0.2, -1.0])
    n_true /= np.linalg.norm(n_true)
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - w / 2) / f, (v - h / 2) / f, np.ones((h, w))], -1)
    depth = 1.2 * n_true[2] / (rays @ n_true)  # the plane n . p = n . (0, 0, 1.2)
    xyz = (rays * depth[..., None]).astype(np.float32)
    # Measured: covariance median 0.012 deg, max 0.097 deg (fixed-point rounding);
    # gradient max 0.029 deg.
    for method, median, worst in (("covariance", 0.03, 0.2), ("average_3d_gradient", 0.01, 0.06)):
        surf = normals(xyz, method=method)
        nn = np.asarray(surf.normals)
        ok = np.isfinite(nn).all(-1)
        assert ok[10:-10, 10:-10].all() and not ok[:10].any()
        err = angles_deg(nn[ok], n_true)
        assert np.median(err) < median and err.max() < worst, (method, np.median(err), err.max())
    curv = np.asarray(normals(xyz).curvature)
    assert np.nanmax(curv) < 1e-3


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1.0, 1e-2, 1e-4, 1e3]))
def test_smallest_eigenpair_against_eigh(seed, scale):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    vals = np.sort(rng.uniform(0, 1, 3)) * scale
    vals[0] *= rng.choice([1.0, 0.01, 0.0])
    a = (q * vals) @ q.T
    c = np.array([a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2]], np.float32)
    lam, vec = smallest_eigenpair(jnp.asarray(c))
    w, v = np.linalg.eigh(a)
    # float32 closed form (as PCL's eigen33): with three near-equal eigenvalues the cubic
    # is ill-conditioned and the error grows to ~sqrt(eps) = 3.5e-4 of the largest.
    assert abs(float(lam) - w[0]) <= 1.5e-3 * w[2] + 1e-12
    if w[1] - w[0] > 0.1 * w[2]:  # well separated: close to float32 rounding
        assert abs(float(lam) - w[0]) <= 3e-5 * w[2] + 1e-12
    if w[1] - w[0] > 0.1 * w[2]:  # the eigenvector is well defined
        assert angles_deg(np.asarray(vec), v[:, 0] * np.sign(np.asarray(vec) @ v[:, 0])) < 0.5


@pytest.mark.slow
def test_compiles_once_and_vmaps(test30):
    batch = jnp.stack([test30, test30[::-1]])
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(x):
        return normals(x).normals

    one = [np.asarray(run(x)) for x in batch]
    both = np.asarray(jax.vmap(run)(batch))
    for a, b in zip(one, both, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.slow
def test_same_normals_inside_a_loop_body(test30):
    """Frames mapped in one compiled loop (``lax.map``, as the batch evaluation runs them
    on a CPU) and under ``vmap`` get the normals a frame gets alone. Before the fixed
    point coordinates were materialised once, XLA's copies of their rounding inside the
    loop body disagreed on ties, the integer window sums stopped being exact, and a few
    hundred pixels a frame got normals 10-110 degrees off."""
    from broccoli_jax.detect import detector_config_for
    from broccoli_jax.detect.pipeline import candidates
    from broccoli_jax.synth import iter_sequence

    config = detector_config_for("uk2")
    synth = [np.asarray(candidates(f.xyz, config=config).xyz)
             for f in iter_sequence(jax.random.key(3), "uk2", frames=7)][5:]
    run = jax.jit(lambda x: normals(x).normals)
    for frames in (jnp.stack([test30, test30[::-1], test30[:, ::-1]]), jnp.stack(synth * 2)):
        alone = np.stack([np.asarray(run(x)) for x in frames])
        for batched in (jax.jit(lambda xs: jax.lax.map(run, xs))(frames),
                        jax.jit(jax.vmap(run))(frames)):
            batched = np.asarray(batched)
            assert (np.isfinite(batched) == np.isfinite(alone)).all()
            both = np.isfinite(alone).all(-1)
            # Rounding alone moves a few normals of the smallest (2 x 2, 3 x 3) windows by
            # up to 5 degrees under vmap (measured: 12 of 242,510 pixels above 1 degree,
            # each as far from the float64 normal as the frame's own); the bug's were
            # 10-110 degrees off, on 0.02-0.1% of the pixels.
            assert angles_deg(batched[both], alone[both]).max() < 10.0
