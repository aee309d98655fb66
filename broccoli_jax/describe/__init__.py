"""Stage 5, descriptors: VFH per segment and the chi-square distance."""

from broccoli_jax.describe.vfh import BLOCKS, VFH_SIZE, chi_square, soft_bins, vfh, vfh_points

__all__ = ["BLOCKS", "VFH_SIZE", "chi_square", "soft_bins", "vfh", "vfh_points"]
