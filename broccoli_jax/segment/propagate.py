"""Connected components on the organised grid by hooking and pointer jumping.

One engine for every clustering: a clustering is just a rule that says which
4-neighbour pairs connect (``right[i, j]``: pixel (i, j) joins (i, j + 1);
``down[i, j]``: (i, j) joins (i + 1, j)). A plain neighbour-min sweep needs as many
sweeps as the longest segment is long (hundreds on a 512 x 424 frame). Here:

1. rows are joined first: every run of right-connected pixels is one node, found by a
   running maximum of run starts (no iteration);
2. of the vertical (and diagonal) pairs, only those that link two runs for the first
   time along them are kept, and compacted into a short list;
3. Shiloach-Vishkin style sweeps on the runs: each hooks every tree onto the smaller
   parent of every kept pair (a scatter-min) and halves every path twice (pointer
   jumping), until a sweep changes nothing. A handful of sweeps suffice.

When a frame has more runs or pairs than the compact lists hold (noise-like masks), the
same sweeps run on every pixel and pair instead: slower, same result.

``connected_to_seeds`` (Canny's hysteresis) runs the same sweeps on a compacted list of
sparse pixels, each joined to its forward 8-neighbours, without the runs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = ["label_components", "compact_positions", "connected_to_seeds"]


def _hook_and_jump(parent, ea, eb, max_sweeps):
    """Union-find sweeps over ``parent`` i32[m] for pairs ``(ea, eb)`` (m = dump slot)."""
    m = parent.shape[0]

    def sweep(state):
        par, _, k = state
        ext = jnp.append(par, m)  # the dump slot is its own parent
        pa, pb = ext[ea], ext[eb]
        lo, hi = jnp.minimum(pa, pb), jnp.maximum(pa, pb)
        new = par.at[hi].min(lo, mode="drop")  # hook the larger parent onto the smaller
        new = new[new]
        new = new[new]
        # A sweep that changes nothing has converged: trees are flat, and a pair with
        # two different roots would have been hooked.
        return new, jnp.any(new != par), k + 1

    def cond(state):
        return state[1] & (state[2] < max_sweeps)

    par, _, k = jax.lax.while_loop(cond, sweep, (parent, jnp.bool_(True), jnp.int32(0)))
    return par, k


def compact_positions(mask, size: int):
    """The first ``size`` raster positions of True in bool[R, C] ``mask``, in order,
    0 after them: ``jnp.nonzero(mask.ravel(), size=size, fill_value=0)[0]``, but with
    ``_flat_cumsum``'s running count (``jnp.nonzero`` counts with XLA's cumsum, a
    reduce-window on CPU and several times slower at this size)."""
    count = _flat_cumsum(mask)
    slot = jnp.where(mask.ravel(), count - 1, size)
    return jnp.zeros(size, jnp.int32).at[slot].set(
        jnp.arange(mask.size, dtype=jnp.int32), mode="drop")


def _flat_cumsum(mask):
    """Raster-order running count of a bool[H, W] mask, flattened: i32[H * W]."""
    rows = jax.lax.associative_scan(jnp.add, mask.astype(jnp.int32), axis=1)
    totals = rows[:, -1]
    return (rows + (jnp.cumsum(totals) - totals)[:, None]).ravel()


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
    pad_r = ((0, 0), (0, 1))
    right = jnp.asarray(right, bool) & valid & jnp.pad(valid[:, 1:], pad_r)
    right = right.at[:, -1].set(False)
    down = jnp.asarray(down, bool) & valid & jnp.pad(valid[1:], ((0, 1), (0, 0)))
    down = down.at[-1].set(False)

    # 1. Runs: each pixel points at the first pixel of its run.
    joined_left = jnp.pad(right[:, :-1], ((0, 0), (1, 0)))
    start = jnp.where(joined_left, -1, jnp.arange(w, dtype=jnp.int32)[None, :])
    # (An associative scan along the contiguous axis: 4x faster than lax.cummax on CPU.)
    head = (jnp.arange(h, dtype=jnp.int32)[:, None] * w
            + jax.lax.associative_scan(jnp.maximum, start, axis=1)).ravel()

    # 2. The pairs between rows, as bool masks over the h - 1 upper rows, one per kind
    # (vertical, down-right, down-left), whose pixel pairs are (p, p + w + delta); a
    # vertical pair is dropped when the pair to its left also connects and both of its
    # pixels continue those runs. Only the masks are concatenated: the index arrays are
    # rebuilt from the positions of the kept pairs (concatenating index arrays is
    # evaluated element by element on XLA's CPU backend: ~8 ms of the edges'
    # hysteresis on a 512 x 424 frame).
    v_on = down[:-1]
    again = jnp.pad(v_on[:, :-1] & right[:-1, :-1] & right[1:, :-1], ((0, 0), (1, 0)))
    masks, deltas = [v_on & ~again], [0]
    if down_right is not None:
        dr = jnp.asarray(down_right, bool)[:-1, :-1] & valid[:-1, :-1] & valid[1:, 1:]
        masks.append(jnp.pad(dr, pad_r))
        deltas.append(1)
    if down_left is not None:
        dl = jnp.asarray(down_left, bool)[:-1, 1:] & valid[:-1, 1:] & valid[1:, :-1]
        masks.append(jnp.pad(dl, ((0, 0), (1, 0))))
        deltas.append(-1)
    m = (h - 1) * w
    on2 = jnp.concatenate(masks)  # [kinds * (h - 1), w]
    on = on2.ravel()
    delta = jnp.asarray(deltas, jnp.int32)

    def ends(k):
        """Pixel pairs (a, b) of positions ``k`` in ``on``."""
        a = k % m
        return a, a + w + delta[k // m]

    flat_valid = valid.ravel()
    is_start = flat_valid & (head == jnp.arange(n, dtype=jnp.int32))
    run_id = _flat_cumsum(is_start.reshape(h, w)) - 1  # at run starts: 0..R-1
    n_runs = jnp.sum(is_start)
    n_pairs = jnp.sum(on)
    cap_runs, cap_pairs = max(n // 4, 1), max(n // 16, 1)

    def on_runs(_):
        if not on.shape[0]:  # a single row: no pairs
            ra = rb = keep0
        else:
            keep = compact_positions(on2, cap_pairs)
            live = jnp.arange(cap_pairs) < n_pairs
            a, b = ends(keep)
            ra = jnp.where(live, run_id[head[a]], cap_runs)
            rb = jnp.where(live, run_id[head[b]], cap_runs)
        par, k = _hook_and_jump(jnp.arange(cap_runs, dtype=jnp.int32), ra, rb, max_sweeps)
        # Roots are the smallest run of each component: number them in raster order.
        root = (par == jnp.arange(cap_runs)) & (jnp.arange(cap_runs) < n_runs)
        rank = jnp.cumsum(root.astype(jnp.int32))
        return rank[par[jnp.clip(run_id[head], 0, cap_runs - 1)]], k

    def on_pixels(_):
        a, b = ends(jnp.arange(on.shape[0], dtype=jnp.int32))
        par, k = _hook_and_jump(head, jnp.where(on, a, n), jnp.where(on, b, n), max_sweeps)
        root = flat_valid & (par == jnp.arange(n, dtype=jnp.int32))
        rank = jnp.cumsum(root.astype(jnp.int32))
        return rank[par], k

    keep0 = jnp.full((cap_pairs,), cap_runs, jnp.int32)
    label, sweeps = jax.lax.cond((n_runs <= cap_runs) & (n_pairs <= cap_pairs), on_runs,
                                 on_pixels, None)
    return jnp.where(flat_valid, label, 0).reshape(h, w), sweeps


@functools.partial(jax.jit, static_argnames=("max_sweeps",))
def connected_to_seeds(valid, seeds, *, max_sweeps: int = 64):
    """The valid pixels 8-connected, through valid pixels, to a valid seed (Canny's
    hysteresis).

    Args:
      valid: bool[H, W], the pixels that take part.
      seeds: bool[H, W]; only valid seeds count.
    Returns:
      bool[H, W].

    When the valid pixels are sparse (at most 1/16 of the grid, as edge candidates
    are), they are compacted into a list and joined there, each to its four forward
    neighbours (E, SW, S, SE) found through a grid of list slots; else, or when the
    list's sweeps do not converge within ``max_sweeps``, the components come from
    ``label_components`` on the grid. Same result either way.
    """
    valid = jnp.asarray(valid, bool)
    seeds = jnp.asarray(seeds, bool) & valid
    h, w = valid.shape
    n, cap = h * w, max(h * w // 16, 1)
    count = jnp.sum(valid)

    def on_grid(_):
        ones = jnp.ones((h, w), bool)
        comp, _ = label_components(valid, ones, ones, down_right=ones, down_left=ones,
                                   max_sweeps=max_sweeps)
        hit = jnp.zeros(n + 1, bool).at[comp.ravel()].max(seeds.ravel())
        return valid & hit[comp]

    def on_list(_):
        pos = compact_positions(valid, cap)
        live = jnp.arange(cap) < count
        at = jnp.where(live, pos, n)
        slot = jnp.full(n + 1, cap, jnp.int32).at[jnp.where(live, pos, n + 1)].set(
            jnp.arange(cap, dtype=jnp.int32), mode="drop")  # slot[n]: no neighbour
        r, c = pos // w, pos % w
        ends = []
        for dy, dx in ((0, 1), (1, -1), (1, 0), (1, 1)):
            inside = live & (r + dy < h) & (c + dx >= 0) & (c + dx < w)
            ends.append(slot[jnp.where(inside, pos + dy * w + dx, n)])
        par, sweeps = _hook_and_jump(jnp.arange(cap, dtype=jnp.int32),
                                     jnp.tile(jnp.arange(cap, dtype=jnp.int32), 4),
                                     jnp.concatenate(ends), max_sweeps)
        hit = jnp.zeros(cap, bool).at[par].max(seeds.ravel()[pos] & live)
        out = jnp.zeros(n + 1, bool).at[at].set(hit[par] & live)[:n].reshape(h, w)
        return out, sweeps < max_sweeps

    # Two conds, not one nested in the other: under vmap each becomes a select and runs
    # both sides, and the grid's pass then runs once, not twice.
    out, done = jax.lax.cond(count <= cap, on_list,
                             lambda _: (jnp.zeros((h, w), bool), jnp.bool_(False)), None)
    return jax.lax.cond(done, lambda _: out, on_grid, None)
