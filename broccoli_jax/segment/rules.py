"""Neighbour rules: which 4-neighbour pairs of the grid a clustering connects."""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["euclidean_connectivity"]


def _pair_distance(xyz):
    right = jnp.linalg.norm(xyz[:, 1:] - xyz[:, :-1], axis=-1)
    down = jnp.linalg.norm(xyz[1:] - xyz[:-1], axis=-1)
    return jnp.pad(right, ((0, 0), (0, 1)), constant_values=jnp.inf), \
        jnp.pad(down, ((0, 1), (0, 0)), constant_values=jnp.inf)


def euclidean_connectivity(xyz, *, threshold: float = 0.01):
    """FEC's rule (PCL's EuclideanClusterComparator, not depth dependent).

    Two 4-neighbours connect when both are finite and closer than ``threshold`` metres.

    Args:
      xyz: f32[H, W, 3] (NaN = no return).
    Returns:
      (valid, right, down), bool[H, W] each, for ``label_components``.
    """
    xyz = jnp.asarray(xyz, jnp.float32)
    valid = jnp.isfinite(xyz).all(-1)
    d_right, d_down = _pair_distance(xyz)
    return valid, d_right < threshold, d_down < threshold
