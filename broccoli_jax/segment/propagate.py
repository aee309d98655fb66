"""Connected components on the organised grid by hooking and pointer jumping.

One engine for every clustering: a clustering is just a rule that says which
4-neighbour pairs connect (``right[i, j]``: pixel (i, j) joins (i, j + 1);
``down[i, j]``: (i, j) joins (i + 1, j)). A plain neighbour-min sweep needs as many
sweeps as the longest segment is long (hundreds on a 512 x 424 frame); here each sweep
hooks every tree onto the smallest parent among its connected pairs (a scatter-min)
and then halves every path twice (pointer jumping), which converges in a handful of
sweeps (Shiloach-Vishkin style). Rows are joined before the first sweep by a running
maximum of run starts, so the sweeps only hook the vertical (and diagonal) pairs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = ["label_components"]


@functools.partial(jax.jit, static_argnames=("max_sweeps",))
def label_components(valid, right, down, *, down_right=None, down_left=None,
                     max_sweeps: int = 64):
    """Labels the connected components of the grid graph.

    Args:
      valid: bool[H, W], the pixels that take part (others get label 0).
      right: bool[H, W], pixel (i, j) connects to (i, j + 1); the last column is ignored.
      down: bool[H, W], pixel (i, j) connects to (i + 1, j); the last row is ignored.
        A pair only connects when both of its pixels are valid.
      down_right, down_left: optional bool[H, W] diagonal pairs, (i, j) with (i + 1, j + 1)
        and with (i + 1, j - 1), for 8-connectivity.
      max_sweeps: static bound on the sweeps, so the loop stays bounded under ``vmap``.

    Returns:
      ``(label, sweeps)``: label i32[H, W] with 0 for invalid pixels and 1..K for the
      components, numbered in raster order of their first pixel; sweeps i32, the
      number of hook-and-jump sweeps taken (== max_sweeps means it did not converge).
      Batch with ``jax.vmap``.
    """
    valid = jnp.asarray(valid, bool)
    h, w = valid.shape
    n = h * w
    right = jnp.asarray(right, bool) & valid & jnp.pad(valid[:, 1:], ((0, 0), (0, 1)))
    right = right.at[:, -1].set(False)
    down = jnp.asarray(down, bool) & valid & jnp.pad(valid[1:], ((0, 1), (0, 0)))
    down = down.at[-1].set(False)
    idx = jnp.arange(n, dtype=jnp.int32)
    grid = idx.reshape(h, w)
    # Rows first: every run of right-connected pixels points at its first pixel (a
    # running max of run starts), so only the other pairs need hooking.
    joined_left = jnp.pad(right[:, :-1], ((0, 0), (1, 0)))
    start = jnp.where(joined_left, -1, jnp.arange(w, dtype=jnp.int32)[None, :])
    run = jax.lax.cummax(start, axis=1)
    parent0 = (jnp.arange(h, dtype=jnp.int32)[:, None] * w + run).ravel()
    pairs_a, pairs_b = [grid[:-1].ravel()], [grid[:-1].ravel() + w]
    masks = [down[:-1].ravel()]
    if down_right is not None:
        dr = jnp.asarray(down_right, bool)[:-1, :-1] & valid[:-1, :-1] & valid[1:, 1:]
        pairs_a.append(grid[:-1, :-1].ravel())
        pairs_b.append(grid[:-1, :-1].ravel() + w + 1)
        masks.append(dr.ravel())
    if down_left is not None:
        dl = jnp.asarray(down_left, bool)[:-1, 1:] & valid[:-1, 1:] & valid[1:, :-1]
        pairs_a.append(grid[:-1, 1:].ravel())
        pairs_b.append(grid[:-1, 1:].ravel() + w - 1)
        masks.append(dl.ravel())
    edges_a, edges_b = jnp.concatenate(pairs_a), jnp.concatenate(pairs_b)
    on = jnp.concatenate(masks)
    # Only pairs that connect take part; the rest are pointed at a dump slot.
    edges_a = jnp.where(on, edges_a, n)
    edges_b = jnp.where(on, edges_b, n)

    def sweep(state):
        parent, _, k = state
        ext = jnp.append(parent, n)  # slot n: the dump, its own parent
        pa, pb = ext[edges_a], ext[edges_b]
        lo, hi = jnp.minimum(pa, pb), jnp.maximum(pa, pb)
        # Hook: the larger parent of every connected pair points to the smaller one.
        new = parent.at[hi].min(lo, mode="drop")
        new = new[new]
        new = new[new]
        # A sweep that changes nothing has converged: trees are flat, and a pair with
        # two different roots would have been hooked.
        return new, jnp.any(new != parent), k + 1

    def cond(state):
        return state[1] & (state[2] < max_sweeps)

    parent, _, sweeps = jax.lax.while_loop(cond, sweep,
                                           (parent0, jnp.bool_(True), jnp.int32(0)))
    # Parents only ever decrease, so each component's root is its first pixel in raster
    # order; number the roots 1..K in that order.
    flat_valid = valid.ravel()
    root = flat_valid & (parent == idx)
    rank = jnp.cumsum(root.astype(jnp.int32))
    label = jnp.where(flat_valid, rank[parent], 0)
    return label.reshape(h, w), sweeps
