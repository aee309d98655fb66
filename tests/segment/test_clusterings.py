"""The four clusterings: OES against PCL, and what each rule separates on simple scenes."""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest

from broccoli_jax import read_pcd
from broccoli_jax.geometry import normals
from broccoli_jax.segment import (
    HIGH_CURVATURE,
    ClusterConfig,
    cluster,
    cluster_labels,
    edge_bounded_connectivity,
    label_components,
    organized_edges,
)

FRAMES = [("test30", "mosd/test/test30.pcd"),
          ("milk_cartoon_all_small_clorox", "pcl_test/milk_cartoon_all_small_clorox.pcd")]


def pcl_segments(path, min_size=200):
    ref = np.fromfile(path, "<u4")
    ids, counts = np.unique(ref[ref != 0xFFFFFFFF], return_counts=True)
    return ref, ids[counts >= min_size]


@pytest.mark.parametrize("name, frame", FRAMES)
def test_oes_matches_pcl(shared_data, name, frame):
    xyz = np.asarray(read_pcd(shared_data / frame).xyz)
    shape = xyz.shape[:2]
    ref, big = pcl_segments(shared_data / "pcl_ref" / f"{name}.oes.u32")
    ref = ref.reshape(shape)
    pcl_edges = np.fromfile(shared_data / "pcl_ref" / f"{name}.edges.u32", "<u4").reshape(shape)
    # PCL's edges in: PCL's segments out, exactly.
    label = np.asarray(label_components(*edge_bounded_connectivity(xyz, pcl_edges,
                                                                   threshold=0.05))[0])
    for k in big:
        mask = ref == k
        ours = np.unique(label[mask])
        assert len(ours) == 1 and (label == ours[0]).sum() == mask.sum()
    # Our whole chain (our normals, our edges): every PCL segment found with IoU > 0.99
    # (measured 0.993-1.0; a handful of high-curvature edge pixels differ).
    label = np.asarray(cluster_labels(xyz, normals(xyz).normals,
                                      config=ClusterConfig(method="oes")))
    for k in big:
        mask = ref == k
        vals, counts = np.unique(label[mask], return_counts=True)
        best = label == vals[np.argmax(counts)]
        assert (mask & best).sum() / (mask | best).sum() > 0.99


def crease_scene(h=60, w=80):
    """Two planes meeting at a ridge (a roof), continuous in depth, seen from above."""
    v, u = np.mgrid[0:h, 0:w]
    x = (u - w / 2) * 0.004
    y = (v - h / 2) * 0.004
    z = 1.0 - 1.5 * (0.08 - np.abs(x))  # slopes of +-1.5 on each side of x = 0
    return np.stack([x, y, z], -1).astype(np.float32)


@pytest.mark.slow
def test_what_each_rule_separates():
    xyz = crease_scene()
    surf = normals(xyz)
    sizes = {m: np.asarray(cluster(xyz, surf.normals, surf.curvature,
                                   config=ClusterConfig(method=m, min_size=50)).size)
             for m in ("fec", "eac", "orgs")}
    counts = {m: int((s > 0).sum()) for m, s in sizes.items()}
    # Distance alone keeps the roof whole; the normals' angle (EAC) and the curved band
    # along the ridge (ORGS) split it into its two faces.
    assert counts == {"fec": 1, "eac": 2, "orgs": 2}, counts
    faces = np.sort(sizes["eac"][sizes["eac"] > 0])
    assert abs(faces[0] - faces[1]) < 0.15 * faces[1]
    # OES: the ridge is a high-curvature edge in every row that has normals, and the
    # edge-bounded clusters of those rows are the two faces. (Rows without normals have
    # no curvature edges, so OES, like PCL's, would join the faces through them.)
    edges = np.asarray(organized_edges(xyz, surf.normals))
    rows = slice(12, -12)
    assert ((edges[rows] & HIGH_CURVATURE) > 0).any(1).all()
    label = np.asarray(label_components(*edge_bounded_connectivity(
        xyz[rows], edges[rows], threshold=0.05))[0])
    sizes = np.bincount(label.ravel())[1:]
    assert (sizes >= 50).sum() == 2


@pytest.mark.slow
def test_orgs_grows_only_through_smooth_points():
    xyz = crease_scene()
    surf = normals(xyz)
    curv = np.asarray(surf.curvature)
    label = np.asarray(cluster_labels(xyz, surf.normals, surf.curvature,
                                      config=ClusterConfig(method="orgs", angle_deg=15.0)))
    rough = np.isfinite(curv) & (curv >= 0.05)
    assert rough.any()
    # A rough point carries the label of one of its smooth 4-neighbours (or none).
    for r, c in np.argwhere(rough & (label > 0)):
        nb = [label[r + dr, c + dc] for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0))
              if not rough[r + dr, c + dc]]
        assert label[r, c] in nb


@pytest.mark.slow
def test_cluster_compiles_once_and_vmaps(test_data):
    xyz = np.asarray(read_pcd(test_data / "mosd" / "test30.pcd").xyz)
    batch = np.stack([xyz, xyz[::-1]])
    chex.clear_trace_counter()
    cfg = ClusterConfig(method="oes", capacity=16)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(x):
        s = normals(x)
        t = cluster(x, s.normals, s.curvature, config=cfg)
        return t.label, t.size

    one = [run(x) for x in batch]
    both = jax.vmap(run)(batch)
    for i in range(2):
        np.testing.assert_array_equal(np.asarray(one[i][0]), np.asarray(both[0][i]))
        np.testing.assert_array_equal(np.asarray(one[i][1]), np.asarray(both[1][i]))
    assert int((np.asarray(one[0][1]) > 0).sum()) >= 3


def test_config_is_checked():
    with pytest.raises(ValueError, match="method must be one of"):
        ClusterConfig(method="dbscan")
    assert organized_edges is not None
