"""Timing of compiled stages: medians of warm runs, with ``block_until_ready``."""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp

__all__ = ["median_ms", "kernel_stages", "stage_times"]


def median_ms(fn, *args, repeats: int = 7, warmup: int = 2) -> float:
    """Median wall time of ``fn(*args)`` in milliseconds, after ``warmup`` calls."""
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def kernel_stages(*, radius: float = 1.5, capacity: int = 32):
    """The chapter-3 stages as jitted functions of one frame's xyz, keyed by PCL's names.

    ``chain`` runs filter -> normals -> edges -> OES -> VFH as one compiled program.
    """
    from broccoli_jax.describe import vfh
    from broccoli_jax.geometry import normals, sphere_filter
    from broccoli_jax.segment import (
        ClusterConfig,
        cluster_labels,
        label_components,
        organized_edges,
        segment_table,
    )
    from broccoli_jax.segment.rules import edge_bounded_connectivity, euclidean_connectivity

    oes_cfg = ClusterConfig(method="oes", capacity=capacity)

    def chain(xyz):
        xyz = sphere_filter(xyz, radius)
        surf = normals(xyz)
        edges = organized_edges(xyz, surf.normals)
        label = cluster_labels(xyz, surf.normals, edges=edges, config=oes_cfg)
        seg = segment_table(label, xyz, capacity=capacity, min_size=200)
        return vfh(xyz, surf.normals, seg.label, capacity=capacity)

    def oes_given(xyz, edges):
        return label_components(*edge_bounded_connectivity(xyz, edges, threshold=0.05))[0]

    return {
        "filter": jax.jit(lambda x: sphere_filter(x, radius)),
        "normals_covariance": jax.jit(lambda x: normals(x).normals),
        "normals_average_3d_gradient": jax.jit(
            lambda x: normals(x, method="average_3d_gradient").normals),
        "edges": jax.jit(organized_edges),
        "fec_clusters": jax.jit(lambda x: label_components(
            *euclidean_connectivity(x, threshold=0.01))[0]),
        "oes_clusters": jax.jit(oes_given),
        "vfh_all_clusters": jax.jit(lambda x, n, la: vfh(x, n, la, capacity=capacity)),
        "chain": jax.jit(chain),
    }


def stage_times(xyz, *, repeats: int = 7, capacity: int = 32) -> dict:
    """Median ms of every chapter-3 stage on one frame ``xyz`` f32[H, W, 3]."""
    from broccoli_jax.geometry import normals
    from broccoli_jax.segment import ClusterConfig, cluster_labels, organized_edges

    xyz = jnp.asarray(xyz, jnp.float32)
    st = kernel_stages(capacity=capacity)
    surf = normals(xyz)
    edges = organized_edges(xyz, surf.normals)
    label = cluster_labels(xyz, surf.normals, edges=edges, config=ClusterConfig(method="oes"))
    out = {}
    for name, fn in st.items():
        if name == "edges":
            args = (xyz, surf.normals)
        elif name == "oes_clusters":
            args = (xyz, edges)
        elif name == "vfh_all_clusters":
            args = (xyz, surf.normals, label)
        else:
            args = (xyz,)
        out[name] = median_ms(fn, *args, repeats=repeats)
    return out
