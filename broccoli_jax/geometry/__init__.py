"""Stage 3, geometry on the organised grid: the quadratic filter, normals and curvature."""

from broccoli_jax.geometry.filter import quadratic_filter, sphere_filter
from broccoli_jax.geometry.surface import Surface, depth_change_distance, normals, smallest_eigenpair

__all__ = ["Surface", "depth_change_distance", "normals", "quadratic_filter", "smallest_eigenpair",
           "sphere_filter"]
