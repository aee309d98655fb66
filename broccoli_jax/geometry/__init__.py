"""Stage 3, geometry on the organised grid: filters (normals and edges to come)."""

from broccoli_jax.geometry.filter import quadratic_filter, sphere_filter

__all__ = ["quadratic_filter", "sphere_filter"]
