"""Stage 4, segmentation on the organised grid: label propagation and segment tables."""

from broccoli_jax.segment.propagate import label_components
from broccoli_jax.segment.table import Segments, segment_table

__all__ = ["Segments", "label_components", "segment_table"]
