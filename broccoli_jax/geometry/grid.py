"""The working grid: every ``factor``-th row and column of an organised frame (PCL's
organised decimation), and maps carried back from it to the sensor's full grid.

A detector that works on a decimated grid does a quarter of the work at ``factor=2``;
its label maps and the tracker's view of the frame still come back on the frame's own
H x W grid, so everything downstream (ground truth, boxes, the tracker's windows) reads
full-grid pixel coordinates whatever the factor.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["decimate", "to_full_grid"]


def decimate(x, factor: int):
    """``x[::factor, ::factor]`` of an f32[H, W, ...] map: the working grid, of shape
    (ceil(H / factor), ceil(W / factor), ...). ``factor`` is static."""
    return x if factor == 1 else x[::factor, ::factor]


def to_full_grid(x, shape, factor: int):
    """A working-grid map [h, w, ...] back on the full grid [H, W, ...] (``shape`` =
    (H, W)): full pixel (r, c) takes working pixel (r // factor, c // factor), the
    pixel it was decimated to."""
    if factor == 1:
        return x
    h, w = shape
    return jnp.repeat(jnp.repeat(x, factor, 0), factor, 1)[:h, :w]
