"""Stage 5, descriptors: VFH per segment, the chi-square distance, and a segment's
size and shape."""

from broccoli_jax.describe.shape import SHAPE_FEATURES, SHAPE_LAYOUT, segment_shape
from broccoli_jax.describe.vfh import BLOCKS, VFH_SIZE, chi_square, soft_bins, vfh, vfh_points

__all__ = ["BLOCKS", "SHAPE_FEATURES", "SHAPE_LAYOUT", "VFH_SIZE", "chi_square", "segment_shape",
           "soft_bins", "vfh", "vfh_points"]
