"""Stage 4, segmentation on the organised grid: edges, label propagation, the four
clusterings (FEC, EAC, ORGS, OES) and fixed-capacity segment tables."""

from broccoli_jax.segment.clusterings import (
    METHODS,
    ClusterConfig,
    cluster,
    cluster_labels,
    region_growing_labels,
)
from broccoli_jax.segment.edges import (
    HIGH_CURVATURE,
    NAN_BOUNDARY,
    OCCLUDED,
    OCCLUDING,
    organized_edges,
)
from broccoli_jax.segment.propagate import label_components
from broccoli_jax.segment.rules import (
    edge_bounded_connectivity,
    euclidean_angle_connectivity,
    euclidean_connectivity,
)
from broccoli_jax.segment.table import Segments, segment_table

__all__ = [
    "HIGH_CURVATURE", "METHODS", "NAN_BOUNDARY", "OCCLUDED", "OCCLUDING", "ClusterConfig",
    "Segments", "cluster", "cluster_labels", "edge_bounded_connectivity",
    "euclidean_angle_connectivity", "euclidean_connectivity", "label_components",
    "organized_edges", "region_growing_labels", "segment_table",
]
