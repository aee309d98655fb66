"""Support-plane fit and filter: against least squares, Open3D's RANSAC on a real frame,
and numpy's half-space test."""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax import read_pcd
from broccoli_jax.geometry import Plane, fit_plane, plane_filter, remove_support_plane, sphere_filter


def angle_deg(a, b):
    """Angle between two unit normals, either sign."""
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(a, b)), 0.0, 1.0))))


def _view(rng, h, w, *, tilt_deg, depth):
    """A plane tilted by a random angle in ``tilt_deg`` and turned at random, ``depth``
    metres away, and the rays of a pinhole camera (f = 1.1 w): (n, d, ray f[H, W, 3])."""
    tilt = np.radians(rng.uniform(*tilt_deg))
    turn = rng.uniform(0, 2 * np.pi)
    n = -np.array([np.sin(tilt) * np.cos(turn), np.sin(tilt) * np.sin(turn), np.cos(tilt)])
    d = rng.uniform(*depth)
    v, u = np.mgrid[0:h, 0:w]
    f = 1.1 * w
    return n, d, np.stack([(u - w / 2) / f, (v - h / 2) / f, np.ones((h, w))], -1)


def tabletop(seed: int, h: int = 120, w: int = 160):
    """A pinhole view (f = 1.1 w) of a plane ``n . p + d = 0`` with 2 mm noise along the
    rays, two boxes standing on it and holes: (xyz f32[H, W, 3], n, d, bool[H, W] the
    plane's pixels)."""
    rng = np.random.default_rng(seed)
    n, d, ray = _view(rng, h, w, tilt_deg=(20, 60), depth=(0.6, 1.2))
    t = -d / (ray @ n)
    xyz = ray * (t + rng.normal(0, 0.002, (h, w)))[..., None]
    on_plane = np.ones((h, w), bool)
    for _ in range(2):  # boxes: pulled 5-15 cm toward the sensor along their rays
        r0, c0 = rng.integers(10, h - 40), rng.integers(10, w - 50)
        blk = (slice(r0, r0 + 30), slice(c0, c0 + 40))
        xyz[blk] *= (1.0 - rng.uniform(0.05, 0.15) / t[blk])[..., None]
        on_plane[blk] = False
    holes = rng.random((h, w)) < 0.1
    xyz[holes] = np.nan
    on_plane &= ~holes
    return xyz.astype(np.float32), n, d, on_plane


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_recovers_a_tilted_plane_under_objects(seed):
    xyz, n, d, on_plane = tabletop(seed)
    pl = fit_plane(xyz, threshold=0.01)
    normal = np.asarray(pl.normal)
    assert bool(pl.valid)
    assert float(pl.offset) >= 0 and abs(np.linalg.norm(normal) - 1) < 1e-5
    # Against the least-squares plane of the true plane's points (float64 SVD).
    p = xyz[on_plane].astype(np.float64)
    c = p.mean(0)
    ref = np.linalg.svd(p - c, full_matrices=False)[2][-1]
    assert angle_deg(normal, ref) < 0.1
    assert angle_deg(normal, n) < 1.0
    assert abs(float(pl.offset) - abs(ref @ c)) < 1e-3
    assert abs(float(pl.inliers) - on_plane.sum() / np.isfinite(xyz[..., 0]).sum()) < 0.02


def test_same_plane_as_open3d_on_a_real_frame(test_data):
    """The shipped mOSD frame (Kinect v1, a table under objects): Open3D's RANSAC
    ``segment_plane`` (same 1 cm threshold, 1000 iterations, fixed seed) finds the same
    plane and the same inliers."""
    import open3d as o3d

    xyz = np.asarray(sphere_filter(read_pcd(test_data / "mosd" / "test30.pcd").xyz, 1.2))
    pl = fit_plane(xyz, threshold=0.01)
    pts = xyz.reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)].astype(np.float64)
    o3d.utility.random.seed(0)
    model, idx = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).segment_plane(
        0.01, 3, 1000)
    ref_n = np.asarray(model[:3]) / np.linalg.norm(model[:3])
    ref_d = model[3] / np.linalg.norm(model[:3])
    assert angle_deg(np.asarray(pl.normal), ref_n) < 0.5
    assert abs(float(pl.offset) - abs(ref_d)) < 0.003
    ours = np.abs(pts @ np.asarray(pl.normal, np.float64) + float(pl.offset)) < 0.01
    theirs = np.zeros(len(pts), bool)
    theirs[idx] = True
    assert (ours & theirs).sum() / (ours | theirs).sum() > 0.98
    assert ours.mean() > 0.5  # the table is most of the frame within 1.2 m


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.05))
def test_filter_keeps_exactly_the_sensor_side_past_the_margin(seed, margin):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 1, (9, 11, 3)).astype(np.float32)
    xyz[rng.random((9, 11)) < 0.2] = np.nan
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    d = abs(rng.normal())
    pl = Plane(normal=np.float32(n), offset=np.float32(d), inliers=np.float32(0.5),
               valid=np.bool_(True))
    out = np.asarray(plane_filter(xyz, pl, margin=margin))
    height = xyz.astype(np.float64) @ n + d
    keep, drop = height > margin + 1e-5, ~(height > margin - 1e-5)
    np.testing.assert_array_equal(out[keep], xyz[keep])
    assert np.isnan(out[drop]).all()


def test_no_hypothesis_keeps_every_point():
    """Too few points for any triple: no plane, and the filter changes nothing."""
    xyz = np.full((40, 50, 3), np.nan, np.float32)
    xyz[5, 5] = (0.0, 0.0, 1.0)
    xyz[30, 40] = (0.1, 0.1, 1.0)
    out, pl = remove_support_plane(xyz, margin=0.01)
    assert not bool(pl.valid) and float(pl.inliers) == 0.0
    np.testing.assert_array_equal(np.asarray(out), xyz)


@pytest.mark.slow
def test_compiles_once_and_vmaps():
    batch = np.stack([tabletop(s, 60, 80)[0] for s in range(3)])
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(x):
        return remove_support_plane(x, margin=0.01)

    one = [run(x) for x in batch]
    both = jax.vmap(run)(batch)
    for i, (xyz, pl) in enumerate(one):
        np.testing.assert_array_equal(np.asarray(xyz), np.asarray(both[0][i]))
        np.testing.assert_allclose(np.asarray(pl.normal), np.asarray(both[1].normal[i]), atol=1e-6)


@pytest.mark.slow
def test_detector_option_removes_the_table(test_data):
    """``DetectorConfig(support_plane=...)``: the table's points are gone before the
    clustering, and the setting survives the model file's JSON."""
    from broccoli_jax.detect import DetectorConfig
    from broccoli_jax.detect.pipeline import filtered_surface

    xyz = read_pcd(test_data / "mosd" / "test30.pcd").xyz
    config = DetectorConfig.thesis(1.2, support_plane=0.01)
    assert DetectorConfig.from_dict(config.to_dict()) == config
    out, _ = filtered_surface(xyz, config=config)
    base, _ = filtered_surface(xyz, config=config.replace(support_plane=None))
    pl = fit_plane(np.asarray(base), threshold=0.01)
    kept = np.isfinite(np.asarray(out)[..., 0])
    height = np.asarray(base) @ np.asarray(pl.normal) + float(pl.offset)
    assert kept.sum() < 0.2 * np.isfinite(np.asarray(base)[..., 0]).sum()
    assert (height[kept] > 0.01 - 1e-5).all()


def crop_field(seed: int, h: int = 120, w: int = 160, canopy: float = 0.6):
    """A camera looking down (tilted up to 8 degrees) at soil ``d`` metres away, with a
    flat canopy ``0.15`` m above the soil covering ``canopy`` of the view (more points
    than the soil: the dominant plane, as crop rows are) and domes on it: (xyz, soil
    normal, soil offset, bool[H, W] the soil's pixels)."""
    rng = np.random.default_rng(seed)
    n, d, ray = _view(rng, h, w, tilt_deg=(0, 8), depth=(0.7, 1.1))
    v, u = np.mgrid[0:h, 0:w]
    t_soil = -d / (ray @ n)
    t_leaf = -(d - 0.15) / (ray @ n)
    leaf = np.zeros((h, w), bool)
    leaf[:, : int(canopy * w)] = True  # a canopy band over most of the view
    t = np.where(leaf, t_leaf, t_soil)
    for _ in range(3):  # domes on the canopy, up to 8 cm higher
        r0, c0, rad = rng.integers(20, h - 20), rng.integers(20, int(canopy * w)), 12
        dome = (v - r0) ** 2 + (u - c0) ** 2 < rad ** 2
        t = np.where(dome, t - 0.08 * np.sqrt(np.clip(1 - ((v - r0) ** 2 + (u - c0) ** 2)
                                                      / rad ** 2, 0, 1)), t)
    xyz = ray * (t + rng.normal(0, 0.002, (h, w)))[..., None]
    holes = rng.random((h, w)) < 0.05
    xyz[holes] = np.nan
    return xyz.astype(np.float32), n, d, ~leaf & ~holes


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_soil_plane_finds_the_soil_under_a_dominant_canopy(seed):
    from broccoli_jax.geometry import soil_plane

    xyz, n, d, soil = crop_field(seed)
    top = jax.device_get(fit_plane(xyz, threshold=0.02))
    assert abs(float(top.offset) - (d - 0.15)) < 0.03  # the dominant plane: the canopy
    plane = jax.device_get(soil_plane(xyz))
    assert bool(plane.valid)
    assert angle_deg(np.asarray(plane.normal), n) < 2.0
    assert abs(float(plane.offset) - d) < 0.01
    # Least squares on the true soil pixels (numpy) agrees with it.
    p = xyz[soil].astype(np.float64)
    c = p.mean(0)
    ls = np.linalg.svd(p - c, full_matrices=False)[2][-1]
    assert angle_deg(np.asarray(plane.normal), ls) < 1.0


def test_soil_filter_drops_the_soil_and_the_margin_above_it():
    from broccoli_jax.geometry import soil_filter

    xyz, n, d, soil = crop_field(3)
    out, plane = jax.device_get(soil_filter(xyz, margin=0.03))
    height = xyz.astype(np.float64) @ n + d  # metres above the true soil
    kept = np.isfinite(out).all(-1)
    fin = np.isfinite(xyz).all(-1)
    assert not kept[soil].any()  # all of the soil goes
    assert kept[fin & (height > 0.05)].all()  # the canopy and domes stay
    np.testing.assert_array_equal(out[kept], xyz[kept])
