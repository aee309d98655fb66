"""Stage 5, descriptors: VFH per segment, the chi-square distance, a segment's size and
shape, and a lattice of its points (the point classifier's input)."""

from broccoli_jax.describe.lattice import LATTICE_LAYOUT, lattice_size, segment_lattice
from broccoli_jax.describe.shape import SHAPE_FEATURES, SHAPE_LAYOUT, segment_shape
from broccoli_jax.describe.vfh import BLOCKS, VFH_SIZE, chi_square, soft_bins, vfh, vfh_points

__all__ = ["BLOCKS", "LATTICE_LAYOUT", "SHAPE_FEATURES", "SHAPE_LAYOUT", "VFH_SIZE",
           "chi_square", "lattice_size", "segment_lattice", "segment_shape", "soft_bins", "vfh",
           "vfh_points"]
