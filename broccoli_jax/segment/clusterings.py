"""The thesis's four organised clusterings (§3.1.2.2) on one label-propagation engine."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from broccoli_jax.geometry.fastmath import norm3
from broccoli_jax.geometry.surface import shift
from broccoli_jax.segment.edges import organized_edges
from broccoli_jax.segment.propagate import label_components
from broccoli_jax.segment.rules import (
    _normal_cos,
    edge_bounded_connectivity,
    euclidean_angle_connectivity,
    euclidean_connectivity,
    pair_values,
)
from broccoli_jax.segment.table import Segments, segment_table
from broccoli_jax.types import config_dataclass, is_concrete, static

__all__ = ["ClusterConfig", "METHODS", "absorb_unlabelled", "cluster_labels", "cluster",
           "region_growing_labels"]

METHODS = ("fec", "eac", "orgs", "oes")


@config_dataclass
class ClusterConfig:
    """Clustering parameters. Distances in metres, angles in degrees.

    ``method``, the size limits, ``capacity`` and ``absorb_passes`` are static (a code
    path, a shape, a loop count); the distances, the angle and the curvature threshold
    are traced values, so editing or sweeping them compiles nothing.

    The thesis does not print its EAC/ORGS thresholds; ``angle_deg`` and ``curvature``
    default to values that separate domes from leaves on the synthetic fields, and the
    FEC/OES distances to those of ../shared/data's PCL reference runs.
    """

    method: str = static("oes")
    fec_distance: float = 0.01
    oes_distance: float = 0.05
    angle_deg: float = 15.0
    curvature: float = 0.05
    min_size: int = static(200)
    max_size: int | None = static(None)
    capacity: int = static(64)
    absorb_passes: int = static(0)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.absorb_passes < 0:
            raise ValueError(f"absorb_passes must be >= 0, got {self.absorb_passes}")
        for name in ("fec_distance", "oes_distance", "angle_deg", "curvature"):
            v = getattr(self, name)
            if is_concrete(v) and not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")

    def replace(self, **changes) -> ClusterConfig:
        return dataclasses.replace(self, **changes)


def absorb_unlabelled(label, xyz, *, threshold: float, passes: int):
    """Gives unlabelled finite points (OES's edge points) to a 4-neighbour's cluster.

    Each pass, a point with label 0 takes the smallest label among its 4-neighbours
    closer than ``threshold`` metres, so ``passes`` rings of edge points around a
    cluster rejoin it (the edges still decided where clusters split). Not in PCL.
    """
    xyz = jnp.asarray(xyz, jnp.float32)
    finite = jnp.isfinite(xyz).all(-1)
    big = jnp.int32(2**30)
    dists = []
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        dists.append(norm3(shift(xyz, dy, dx, jnp.nan) - xyz) < threshold)
    for _ in range(passes):
        cands = [jnp.where(ok & (lab > 0), lab, big) for ok, lab in zip(
            dists, (shift(label, dy, dx, 0) for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0))), strict=True)]
        join = jnp.min(jnp.stack(cands), 0)
        label = jnp.where((label == 0) & finite & (join < big), join, label)
    return label


def region_growing_labels(normals, curvature, *, angle_deg: float, curvature_threshold: float):
    """ORGS: regions grow between neighbours whose normals agree within ``angle_deg``,
    but only through points of curvature below ``curvature_threshold``; a high-curvature
    point joins an adjacent region without spreading it (its smallest qualifying label).
    """
    normals = jnp.asarray(normals, jnp.float32)
    has_normal = jnp.isfinite(normals).all(-1)
    smooth = has_normal & (curvature < curvature_threshold)
    cos_r, cos_d = _normal_cos(normals)
    c = jnp.cos(jnp.deg2rad(jnp.float32(angle_deg)))
    ok_r, ok_d = cos_r >= c, cos_d >= c
    label, _ = label_components(smooth, ok_r, ok_d)
    # Attach rough points to a smooth neighbour with a similar normal.
    big = jnp.int32(2**30)
    smooth_label = jnp.where(smooth, label, 0)
    lab_r, lab_d = pair_values(smooth_label, 0)
    lab_l, lab_u = shift(smooth_label, 0, -1, 0), shift(smooth_label, -1, 0, 0)
    ok_l, ok_u = shift(ok_r, 0, -1, False), shift(ok_d, -1, 0, False)
    cands = jnp.stack([jnp.where(ok_r & (lab_r > 0), lab_r, big),
                       jnp.where(ok_d & (lab_d > 0), lab_d, big),
                       jnp.where(ok_l & (lab_l > 0), lab_l, big),
                       jnp.where(ok_u & (lab_u > 0), lab_u, big)])
    join = jnp.min(cands, 0)
    rough = has_normal & ~smooth & (join < big)
    return jnp.where(smooth, label, jnp.where(rough, join, 0))


def cluster_labels(xyz, normals=None, curvature=None, edges=None, *, config: ClusterConfig):
    """Label map i32[H, W] (0 = no cluster) of one of the four clusterings.

    FEC needs ``xyz``; EAC also ``normals``; ORGS ``normals`` and ``curvature``; OES
    ``edges`` (computed from ``normals`` when not given).
    """
    m = config.method
    if m == "fec":
        return label_components(*euclidean_connectivity(xyz, threshold=config.fec_distance))[0]
    if m == "eac":
        return label_components(*euclidean_angle_connectivity(
            xyz, normals, threshold=config.fec_distance, angle_deg=config.angle_deg))[0]
    if m == "orgs":
        return region_growing_labels(normals, curvature, angle_deg=config.angle_deg,
                                     curvature_threshold=config.curvature)
    if edges is None:
        edges = organized_edges(xyz, normals)
    label = label_components(*edge_bounded_connectivity(xyz, edges,
                                                        threshold=config.oes_distance))[0]
    if config.absorb_passes:
        label = absorb_unlabelled(label, xyz, threshold=config.oes_distance,
                                  passes=config.absorb_passes)
    return label


@jax.jit
def cluster(xyz, normals=None, curvature=None, edges=None, *,
            config: ClusterConfig = ClusterConfig()) -> Segments:
    """Clusters an organised cloud and tabulates the clusters within the size limits.

    Returns Segments with capacity ``config.capacity``.
    """
    label = cluster_labels(xyz, normals, curvature, edges, config=config)
    return segment_table(label, jnp.asarray(xyz, jnp.float32), capacity=config.capacity,
                         min_size=config.min_size, max_size=config.max_size)
