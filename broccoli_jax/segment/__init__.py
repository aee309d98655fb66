"""Stage 4, segmentation on the organised grid: label propagation and segment tables."""

from broccoli_jax.segment.propagate import label_components
from broccoli_jax.segment.rules import euclidean_connectivity
from broccoli_jax.segment.table import Segments, segment_table

__all__ = ["Segments", "euclidean_connectivity", "label_components", "segment_table"]
