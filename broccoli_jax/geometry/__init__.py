"""Stage 3, geometry on the organised grid: the quadratic filter, normals and curvature."""

from broccoli_jax.geometry.filter import quadratic_filter, sphere_filter
from broccoli_jax.geometry.plane import (
    Plane,
    fit_plane,
    plane_filter,
    remove_support_plane,
    soil_filter,
    soil_plane,
)
from broccoli_jax.geometry.surface import Surface, depth_change_distance, normals, smallest_eigenpair

__all__ = ["Plane", "Surface", "depth_change_distance", "fit_plane", "normals", "plane_filter",
           "quadratic_filter", "remove_support_plane", "smallest_eigenpair", "soil_filter",
           "soil_plane", "sphere_filter"]
