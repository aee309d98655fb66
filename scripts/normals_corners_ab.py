"""Diagnostic: the covariance normals' window sums read from the summed-area table by
corner gathers (the library) or by selects among static shifts (tried 2026-12-20 and
left out), on one frame: whether both give the same normals and curvature bit for bit,
and their medians of warm compiled runs, ms, in alternating rounds.

    .venv/bin/python scripts/normals_corners_ab.py FRAME.pcd [--rounds 3]

A window's corners lie 1-5 pixels from its pixel (``surface._windows``: side k <= 10,
from -k // 2 to k - k // 2), so each corner is one of five static shifts of the table,
picked per pixel by a select instead of a gather.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax.evaluate.timing import median_ms
from broccoli_jax.geometry import surface as S
from broccoli_jax.geometry.fastmath import computed_once
from broccoli_jax.io import read_pcd


def _box_select(s, y0, y1):
    """Window sums [C, H, W] from a summed-area table s [H + 1, C, W + 1] by selects."""
    h1, c, w1 = s.shape
    h, w = h1 - 1, w1 - 1
    r = jnp.arange(h)[:, None]
    a, b = y1 - r, r - y0  # the window's reach below / above: 1..5 where a normal is defined
    pad = 5
    sp = jnp.pad(s, ((pad, pad), (0, 0), (pad, pad)))

    def at(dy, dx):  # s[r + dy, :, c + dx] as [H, C, W]
        return jax.lax.slice(sp, (pad + dy, 0, pad + dx), (pad + dy + h, c, pad + dx + w))

    def pick(offsets, keys, key):
        out = at(*offsets[0])
        for (dy, dx), k in zip(offsets[1:], keys[1:], strict=True):
            out = jnp.where((key == k)[:, None, :], at(dy, dx), out)
        return out

    ks = list(range(2, 11))
    lo, hi = [k // 2 for k in ks], [k - k // 2 for k in ks]
    five = [1, 2, 3, 4, 5]
    c11 = pick([(v, v) for v in five], five, a)
    c00 = pick([(-v, -v) for v in five], five, b)
    c01 = pick(list(zip([-v for v in lo], hi, strict=True)), ks, a + b)
    c10 = pick(list(zip(hi, [-v for v in lo], strict=True)), ks, a + b)
    return jnp.moveaxis(c11 - c01 - c10 + c00, 1, 0)


def _window_covariance_selects(xyz, finite, y0, x0, y1, x1):
    """``surface._window_covariance`` with the window sums read by ``_box_select``."""
    chans = S._covariance_channels(xyz, finite)  # [H, 10, W]
    s = jax.lax.associative_scan(jnp.add, S._cumsum0(chans), axis=2)
    s = jnp.pad(s, ((1, 0), (0, 0), (1, 0)))
    sums = jax.lax.optimization_barrier(_box_select(s, y0, y1))
    n = sums[0]
    m = tuple(computed_once((n * sums[4 + k] - sums[1 + i] * sums[1 + j]).astype(jnp.float32))
              for k, (i, j) in enumerate(S._PAIRS))
    return jax.lax.optimization_barrier((m, n.astype(jnp.float32)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("frame")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    xyz = jnp.asarray(read_pcd(args.frame).xyz, jnp.float32)
    library = S._window_covariance
    gathers = jax.jit(lambda x: S.normals.__wrapped__(x))
    ref = jax.block_until_ready(gathers(xyz))  # traced with the library's gathers
    S._window_covariance = _window_covariance_selects
    try:
        selects = jax.jit(lambda x: S.normals.__wrapped__(x))
        new = jax.block_until_ready(selects(xyz))
    finally:
        S._window_covariance = library
    for name in ("normals", "curvature"):
        same = np.array_equal(np.asarray(getattr(ref, name)), np.asarray(getattr(new, name)),
                              equal_nan=True)
        print(f"{name} equal bit for bit: {same}")
    for r in range(args.rounds):
        print(f"round {r + 1}: gathers {median_ms(gathers, xyz, repeats=15):.2f} ms, "
              f"selects {median_ms(selects, xyz, repeats=15):.2f} ms", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
